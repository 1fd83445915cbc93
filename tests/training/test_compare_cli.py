"""``kilo-env compare`` (training.cli.run_compare) on tiny episodes, with a trained model."""

from __future__ import annotations

import argparse
import json

from kilo_env.training.cli import add_compare_arguments, run_compare
from kilo_env.training.train import train
from tests.training.conftest import tiny_config


def test_compare_writes_table_json_and_plot(tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_config(), run, progress=False, tensorboard=False)
    out = tmp_path / "cmp"
    args = add_compare_arguments(argparse.ArgumentParser()).parse_args(
        ["--robots", "6", "--max-cycles", "10", "--episodes", "2", "--record-every", "5",
         "--ppo", str(run), "--out", str(out), "--no-progress"])
    assert run_compare(args) == 0
    table = (out / "compare.md").read_text()
    for name in ("paper", "individual(t_sw=80)", "diffusion", "random", "ppo(run)"):
        assert f"| {name}" in table
    data = json.loads((out / "compare.json").read_text())
    assert data["episodes"] == 2 and data["env"]["n_robots"] == 6
    assert set(data["final"]) == {"paper", "paper(text)", "individual(t_sw=80)", "diffusion",
                                  "random", "ppo(run)"}
    assert (out / "error_curves.png").stat().st_size > 1000
    assert (out / "ppo_run" / "summary.json").is_file()
    assert "E_A info" in capsys.readouterr().out
    assert not list(out.rglob("*.tmp*"))
