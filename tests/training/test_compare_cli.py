"""``kilo-env compare`` (training.cli.run_compare) on tiny episodes, with a trained model."""

from __future__ import annotations

import argparse
import json

import pytest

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


def test_compare_two_runs_of_the_same_name_get_two_rows(tmp_path):
    """Issue 19: ``--ppo /a/run --ppo /b/run`` gave one ``ppo(run)`` row (b's). Each path
    now has its own row, named by as many parts of its path as tell them apart, and its own
    harness folder; the same model given twice is a clear error."""
    from kilo_env.training.compare import ppo_labels

    a, b = tmp_path / "a" / "run", tmp_path / "b" / "run"
    train(tiny_config(seed=0), a, progress=False, tensorboard=False)
    train(tiny_config(seed=1), b, progress=False, tensorboard=False)
    out = tmp_path / "cmp"
    args = add_compare_arguments(argparse.ArgumentParser()).parse_args(
        ["--robots", "6", "--max-cycles", "6", "--episodes", "1", "--record-every", "3",
         "--ppo", str(a), "--ppo", str(b), "--out", str(out), "--no-progress"])
    assert run_compare(args) == 0
    data = json.loads((out / "compare.json").read_text())
    assert {"ppo(a/run)", "ppo(b/run)"} <= set(data["final"]) and len(data["final"]) == 7
    table = (out / "compare.md").read_text()
    assert "| ppo(a/run)" in table and "| ppo(b/run)" in table
    assert (out / "ppo_a_run" / "summary.json").is_file()
    assert (out / "ppo_b_run" / "summary.json").is_file()
    # a path unlike the others keeps its short name; deeper paths take what they need
    assert ppo_labels(["/x/a/run", "/y/a/run", "/z/b/run2"]) == [
        "ppo(x/a/run)", "ppo(y/a/run)", "ppo(run2)"]
    assert ppo_labels([str(a / "model.zip"), str(b / "model.zip")]) == [
        "ppo(a/run/model.zip)", "ppo(b/run/model.zip)"]
    with pytest.raises(ValueError, match="the same model as --ppo"):
        ppo_labels([str(a), str(tmp_path / "a" / ".." / "a" / "run")])


def test_compare_writes_its_files_as_one_unit(tmp_path, capsys):
    """Issue 19: a file kilo-env did not write is refused unless --force, never written
    through; a full disk (a file-size limit) while ``compare --seed 1`` writes
    error_curves.png over seed 0's results: one line naming the file, and every file of seed
    0 (the per-policy folders, compare.json and .md, written before the plot) as it was."""
    from kilo_env.cli import main
    from tests.outputs import main_with_file_size_limit, refuses_foreign_files, tree

    out = tmp_path / "cmp"
    out.mkdir()
    args = ["compare", "--robots", "5", "--max-cycles", "10", "--episodes", "1",
            "--no-progress", "--out", str(out)]
    refuses_foreign_files(main, args, out, "compare.md", capsys)
    before = tree(out)
    limit = (out / "error_curves.png").stat().st_size // 2
    assert max(len(v) for k, v in before.items() if k != "error_curves.png") < limit
    proc = main_with_file_size_limit([*args, "--seed", "1"], limit)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out / "error_curves.png") in lines[0], proc.stderr
    assert tree(out) == before
