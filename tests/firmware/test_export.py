"""kilo-env export: the project it writes and the command line."""

from __future__ import annotations

import argparse
import json
import subprocess

import pytest

from kilo_env.firmware.cli import add_export_parser, run_export
from kilo_env.firmware.export import export_policy
from tests.firmware.conftest import need


def _parse(argv):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    add_export_parser(sub)
    return parser.parse_args(argv)


def test_paper_project_files(paper_project):
    out = paper_project.out
    for name in ("ke_config.h", "ke_contract.h", "main.c", "paper.c", "ke_obs.c",
                 "ke_estimate.c", "Makefile", "README.md", "export.json", "shim/kilolib.h"):
        assert (out / name).is_file(), name
    assert not (out / "ke_weights.h").exists()
    assert "#define KE_POLICY_PAPER 1" in (out / "ke_config.h").read_text()
    meta = json.loads((out / "export.json").read_text())
    assert meta["policy"] == "paper" and meta["constants"]["THRESHOLD_MM"] == 60
    readme = (out / "README.md").read_text()
    assert "KILOLIB" in readme and "phototaxis" in readme


def test_robot_build_asks_for_kilolib(tmp_path, env):
    from kilo_env.firmware.export import export_paper

    need("make")
    project = export_paper(tmp_path / "paper", env=env)  # fresh: no hex built by other tests
    proc = subprocess.run(["make", "-C", str(project.out), "hex"], capture_output=True,
                          text=True)
    assert proc.returncode != 0
    assert "KILOLIB=path/to/kilolib" in proc.stdout + proc.stderr


def test_cli_export(tmp_path):
    args = _parse(["export", "--policy", "paper", "--out", str(tmp_path / "p"),
                   "--set", "distance_rule=last", "--set", "threshold_mm=55"])
    assert run_export(args) == 0
    text = (tmp_path / "p" / "ke_config.h").read_text()
    assert "#define KE_PAPER_DISTANCE_LAST 1" in text
    assert "#define KE_PAPER_THRESHOLD_MM 55" in text
    assert "#define KE_PAPER_WEIGHTS_FIRMWARE 1" in text  # the firmware variant by default
    args = _parse(["export", "--policy", "paper", "--out", str(tmp_path / "t"),
                   "--set", "variant=text"])
    assert run_export(args) == 0
    text = (tmp_path / "t" / "ke_config.h").read_text()
    assert "#define KE_PAPER_WEIGHTS_FIRMWARE 0" in text
    assert "#define KE_PAPER_FIRST_CREDIT_MS 1000L" in text
    meta = json.loads((tmp_path / "t" / "export.json").read_text())
    assert meta["params"]["variant"] == "text" and meta["params"]["lost_s"] == 8.0


def test_cli_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="paper' or 'ppo:DIR"):
        export_policy("diffusion", tmp_path / "x")
    with pytest.raises(ValueError, match="NAME=VALUE"):
        run_export(_parse(["export", "--policy", "paper", "--out", str(tmp_path / "y"),
                           "--set", "oops"]))
    with pytest.raises(ValueError, match="turn_s"):  # more steps than a uint16 holds
        run_export(_parse(["export", "--policy", "paper", "--out", str(tmp_path / "w"),
                           "--set", "turn_s=1e6"]))
    with pytest.raises(ValueError, match="paper only"):
        run_export(_parse(["export", "--policy", "ppo:somewhere", "--out",
                           str(tmp_path / "z"), "--set", "threshold_mm=50"]))


def test_ppo_project_files(ppo_project):
    out = ppo_project.out
    assert (out / "mlp.c").is_file() and (out / "ke_weights.h").is_file()
    w = (out / "ke_weights.h").read_text()
    assert "KE_ROM" in w and "#define KE_MLP_N_IN 75" in w
    assert json.loads((out / "export.json").read_text())["parameters"] == 9934


def test_cli_replay_reports_the_agreement(tmp_path, capsys, ppo_run):
    """``--check --replay``: the host build replays recorded episodes of the policy; the line
    counts every robot-step (episodes x steps x robots)."""
    from tests.firmware.conftest import require_tools

    require_tools("cc", "make", "avr-gcc")
    assert run_export(_parse(["export", "--policy", "paper", "--out", str(tmp_path / "p"),
                              "--check", "--replay", "1", "--replay-steps", "20"])) == 0
    out = capsys.readouterr().out
    assert "replay: 800 of 800 robot-steps the C took PaperController's action" in out
    assert run_export(_parse(["export", "--policy", f"ppo:{ppo_run}", "--out",
                              str(tmp_path / "q"), "--check", "--replay", "2",
                              "--replay-steps", "10"])) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    cfg = json.loads((ppo_run / "config.json").read_text())
    robots = cfg["curriculum"][-1]["n_robots"]
    assert line.startswith(f"replay: {2 * 10 * robots:,} of {2 * 10 * robots:,} robot-steps")
    assert "integer network took the float policy's on" in line


def test_cli_replay_needs_check(tmp_path):
    with pytest.raises(ValueError, match="--replay needs --check"):
        run_export(_parse(["export", "--policy", "paper", "--out", str(tmp_path / "p"),
                           "--replay", "1"]))
    with pytest.raises(ValueError, match="--replay must be >= 0"):
        run_export(_parse(["export", "--policy", "paper", "--out", str(tmp_path / "p"),
                           "--check", "--replay", "-1"]))
