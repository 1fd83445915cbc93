"""kilo-env export: the project it writes and the command line."""

from __future__ import annotations

import argparse
import json
import subprocess

import pytest

from kilo_env.firmware.cli import add_export_parser, run_export
from kilo_env.firmware.export import export_policy
from tests.firmware.conftest import need
from tests.outputs import tree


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


# ---------------------------------------------------------------------- one unit (issue 19)
def _export(out, *extra):
    return run_export(_parse(["export", "--policy", "paper", "--out", str(out), *extra]))


def test_export_refuses_a_folder_that_is_not_an_earlier_export(tmp_path):
    """A folder of the user's (their own Makefile and README) is never written over, and
    nothing is written beside it; ``--force`` replaces it."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / "Makefile").write_text("my build\n")
    (out / "README.md").write_text("my notes\n")
    before = tree(out)
    with pytest.raises(ValueError, match=r"not an earlier export .*--force") as err:
        _export(out)
    assert "\n" not in str(err.value) and str(out) in str(err.value)
    assert tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]  # no temporary left
    # an export.json that is not this tool's does not make it an export
    (out / "export.json").write_text('{"something": "else"}\n')
    with pytest.raises(ValueError, match="not an earlier export"):
        _export(out)
    assert _export(out, "--force") == 0
    assert (out / "paper.c").is_file() and "my notes" not in (out / "README.md").read_text()
    assert not (out / "Makefile").read_text().startswith("my build")


def test_export_replaces_an_earlier_export_as_a_whole(tmp_path):
    """Re-exporting into the same folder works (an empty folder, then an earlier export):
    the new constants are in, what the earlier project had and this one has not is gone."""
    out = tmp_path / "fw"
    out.mkdir()  # an empty folder is fine
    assert _export(out, "--set", "threshold_mm=55") == 0
    (out / "ke_weights.h").write_text("/* a stale header of an earlier ppo export */\n")
    (out / "build").mkdir()
    (out / "build" / "replay_host").write_bytes(b"old binary")
    assert _export(out, "--set", "threshold_mm=42") == 0
    assert "#define KE_PAPER_THRESHOLD_MM 42" in (out / "ke_config.h").read_text()
    assert not (out / "ke_weights.h").exists() and not (out / "build").exists()
    assert json.loads((out / "export.json").read_text())["constants"]["THRESHOLD_MM"] == 42
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]


def test_export_never_writes_through_a_symlink(tmp_path):
    """``DIR/main.c -> notes.txt`` in an earlier export: the re-export replaces the link
    with the C file and leaves ``notes.txt`` alone; ``--out`` itself a symlink is refused."""
    out = tmp_path / "fw"
    assert _export(out) == 0
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    (out / "main.c").unlink()
    (out / "main.c").symlink_to(notes)
    (out / "shim").rename(tmp_path / "real_shim")
    (out / "shim").symlink_to(tmp_path / "real_shim", target_is_directory=True)
    (tmp_path / "real_shim" / "kilolib.h").write_text("mine\n")
    shim_before = tree(tmp_path / "real_shim")
    assert _export(out) == 0
    assert notes.read_text() == "my notes\n"
    assert not (out / "main.c").is_symlink() and "kilolib" in (out / "main.c").read_text()
    assert not (out / "shim").is_symlink() and tree(tmp_path / "real_shim") == shim_before
    link = tmp_path / "link"
    link.symlink_to(out, target_is_directory=True)
    with pytest.raises(ValueError, match="symlink"):
        _export(link)


def test_export_failing_mid_write_keeps_the_previous_project(tmp_path):
    """A write that fails half-way (a real EFBIG: the file-size limit of the process, as a
    full disk would) leaves the earlier export byte for byte as it was, no temporary folder
    behind, and an error that names the file."""
    import os
    import sys
    import textwrap

    out = tmp_path / "fw"
    assert _export(out, "--set", "threshold_mm=55") == 0
    before = tree(out)
    limit = 8192  # paper.c (about 10 kB) cannot be written; the files before it can
    assert (out / "paper.c").stat().st_size > limit > (out / "main.c").stat().st_size
    code = textwrap.dedent(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, resource.RLIM_INFINITY))
        from kilo_env.cli import main
        main(["export", "--policy", "paper", "--out", {str(out)!r},
              "--set", "threshold_mm=42"])
        """)
    env = dict(os.environ, KILO_ENV_BACKEND="numpy", PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out / "paper.c") in lines[0], proc.stderr
    assert tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]


def test_set_unknown_parameter_is_one_line_listing_the_allowed(tmp_path, env):
    from kilo_env.baselines.paper import PaperParams

    with pytest.raises(ValueError) as err:
        _export(tmp_path / "p", "--set", "nosuchparam=1")
    text = str(err.value)
    assert "\n" not in text and "nosuchparam" in text
    assert "allowed: variant, threshold_mm" in text and "dispersion_only" in text
    with pytest.raises(ValueError, match="env"):  # not taken for export_paper's own keyword
        _export(tmp_path / "p", "--set", "env=1")
    assert not (tmp_path / "p").exists()
    with pytest.raises(ValueError, match="not a PaperParams field: nosuchparam; allowed"):
        PaperParams.for_env(env, nosuchparam=1)


def test_set_out_of_range_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match=r"threshold_mm=1000000000.0 .*uint16_t.*allowed"):
        _export(tmp_path / "p", "--set", "threshold_mm=1e9")
    assert not (tmp_path / "p").exists()


def test_replacing_a_folder_keeps_the_files_no_export_wrote(tmp_path, capsys):
    """A file a user added to an earlier export, or a folder replaced with ``--force``, is
    not deleted: the folder as it was is kept beside as ``OUT.before-export``."""
    out = tmp_path / "fw"
    assert _export(out) == 0
    (out / "my_notes.txt").write_text("mine\n")
    assert _export(out) == 0
    assert "kept as" in capsys.readouterr().err
    assert not (out / "my_notes.txt").exists()
    assert (tmp_path / "fw.before-export" / "my_notes.txt").read_text() == "mine\n"
    other = tmp_path / "project"
    other.mkdir()
    (other / "main.c").write_text("int main(void) { return 0; }\n")
    assert _export(other, "--force") == 0
    assert (tmp_path / "project.before-export" / "main.c").read_text().startswith("int main")
    assert (other / "export.json").is_file()
    assert _export(out) == 0  # an export with nothing foreign in it: nothing kept
    assert not (tmp_path / "fw.before-export-2").exists()
