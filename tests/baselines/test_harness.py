"""The evaluation harness and ``kilo-env evaluate``."""

from __future__ import annotations

import csv
import json

import pytest

from kilo_env.atomic import RECORD_NAME, atomic_write
from kilo_env.baselines import make_policy
from kilo_env.baselines.experiments.harness import episode_seed, evaluate, summarise, write_results
from kilo_env.cli import main
from kilo_env.measure import METRIC_KEYS

ENV = {"n_robots": 8, "max_cycles": 15}


def run(episodes, seed=0, name="paper"):
    return evaluate(lambda env: make_policy(name, env=env), name, ENV, episodes=episodes,
                    seed=seed, progress=False)


def test_episode_results_depend_only_on_run_seed_and_index():
    two, three = run(2), run(3)
    assert two.finals == three.finals[:2]
    assert run(2, seed=1).finals != two.finals
    assert episode_seed(0, 1) != episode_seed(1, 0)


def test_summary_statistics_and_files(tmp_path):
    result = run(3, name="diffusion")
    summary = result.summary()
    assert summary["policy"] == "diffusion" and summary["episodes"] == 3
    assert summary["config"] == ENV
    acc = [f["spatial_accuracy_error"] for f in result.finals]
    st = summary["final"]["spatial_accuracy_error"]
    assert st["mean"] == pytest.approx(sum(acc) / 3)
    assert st["min"] == min(acc) and st["max"] == max(acc)
    assert set(METRIC_KEYS) <= set(summary["final"])
    summary_path, csv_path = write_results(result, tmp_path / "r")
    assert json.loads(summary_path.read_text()) == json.loads(json.dumps(summary))
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * (ENV["max_cycles"] + 1)
    assert {r["episode"] for r in rows} == {"0", "1", "2"}
    assert sorted(p.name for p in (tmp_path / "r").iterdir() if p.name != RECORD_NAME) == [
        "summary.json", "timeseries.csv"]


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "x.json"
    with atomic_write(target) as fh:  # a file kilo-env wrote
        fh.write("old")
    with pytest.raises(RuntimeError), atomic_write(target) as fh:
        fh.write("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir() if p.name != RECORD_NAME] == ["x.json"]


def test_bad_arguments():
    with pytest.raises(ValueError, match="episodes"):
        run(0)
    assert summarise([]) == {}


def test_cli_evaluate(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["evaluate", "--policy", "individual", "--t-sw", "5", "--robots", "6",
                 "--episodes", "2", "--max-cycles", "10", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "individual(t_sw=5)" in printed and "spatial_accuracy_error" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= {"policy", "config", "episodes", "final"}
    assert summary["final"]["time_s"]["mean"] == 10.0


def test_summarise_a_metric_only_some_episodes_reach(recwarn):
    """``time_to_consensus_s`` is inf in an episode that never agrees: mixed with finite
    ones its spread is inf (not NaN with a numpy warning)."""
    import math

    out = summarise([{"t": math.inf}, {"t": 3.0}])
    assert out["t"] == {"mean": math.inf, "std": math.inf, "min": 3.0, "max": math.inf}
    assert summarise([{"t": math.inf}, {"t": math.inf}])["t"]["std"] == 0.0
    assert summarise([{"t": 1.0}, {"t": 3.0}])["t"]["std"] == 1.0
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_evaluate_writes_its_two_files_as_one_unit(tmp_path):
    """A full disk (a file-size limit here) while ``evaluate --seed 1`` writes into the
    folder of a seed-0 run: one line naming the file, and seed 0's pair is left as it was."""
    import os
    import subprocess
    import sys
    import textwrap

    out = tmp_path / "ev"
    args = ["evaluate", "--policy", "random", "--robots", "6", "--episodes", "2",
            "--max-cycles", "40", "--out", str(out)]
    assert main([*args, "--seed", "0"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    cache = tmp_path / "cache"  # seed 1's episodes, played once: the limited run only writes
    assert main([*args[:-1], str(tmp_path / "elsewhere"), "--seed", "1", "--cache-dir",
                 str(cache)]) == 0
    args += ["--cache-dir", str(cache)]
    limit = (out / "timeseries.csv").stat().st_size // 2  # the CSV cannot be written again
    code = textwrap.dedent(f"""
        import resource, signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, resource.RLIM_INFINITY))
        from kilo_env.cli import main
        main({[*args, "--seed", "1", "--no-progress"]!r})
        """)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert str(out / "timeseries.csv") in proc.stderr and "Traceback" not in proc.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
