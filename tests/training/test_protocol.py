"""``kilo-env protocol train`` (K seeds, resumable) and ``kilo-env protocol evaluate`` end to
end: real SB3 training of the tiny config, real suite episodes, the written table, JSON and
plot."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kilo_env.cli import main
from kilo_env.training.protocol import (
    aggregate_iqm,
    aggregate_mean,
    parse_policy,
    parse_seeds,
    ppo_runs,
    probability_of_improvement,
    train_seeds,
)
from kilo_env.training.train import TrainingInterrupted
from tests.training.conftest import InterruptAt, tiny_config


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as stop:
        code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def seed_runs(tmp_path_factory):
    """The tiny config trained on seeds 0 and 1 (1,280 agent-steps each)."""
    out = tmp_path_factory.mktemp("recipe")
    train_seeds(tiny_config(), [0, 1], out, progress=False, tensorboard=False,
                say=lambda _: None)
    return out


def test_parse_seeds_and_policies():
    assert parse_seeds("0, 1,2") == [0, 1, 2]
    for bad, match in (("", "at least one"), ("0,0", "given twice"), ("0,x", "'x'"),
                       ("-1", "'-1'")):
        with pytest.raises(ValueError, match=match):
            parse_seeds(bad)
    assert parse_policy("paper").label == "paper"
    assert parse_policy("paper:variant=text").label == "paper(text)"
    assert parse_policy("individual:t_sw=40").runs == (("-", "individual", (("t_sw", 40),)),)
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        parse_policy("nope")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_policy("paper:variant")


def test_multi_seed_training_resumes_and_skips(tmp_path, capsys):
    out = tmp_path / "recipe"
    lines: list[str] = []
    with pytest.raises(TrainingInterrupted):  # Ctrl-C in seed 0 at 640 of 1,280 steps
        train_seeds(tiny_config(), [0, 1], out, progress=False, tensorboard=False,
                    say=lines.append, callbacks=[InterruptAt(640)])
    assert (out / "seed0" / "checkpoints" / "latest.json").is_file()
    assert not (out / "seed0" / "model.zip").exists() and not (out / "seed1").exists()
    config = tmp_path / "tiny.json"
    tiny_config().save(config)
    code, text, err = _cli(capsys, "protocol", "train", "--seeds", "0,1", "--out", str(out),
                           "--config", str(config), "--no-progress")
    assert code == 0, err
    assert "seed 0 (1/2): resuming 1,280 agent-steps" in text
    assert "seed 1 (2/2): training 1,280 agent-steps" in text
    for s in (0, 1):
        summary = json.loads((out / f"seed{s}" / "train.json").read_text())
        assert summary["num_timesteps"] >= 1280
        assert json.loads((out / f"seed{s}" / "config.json").read_text())["seed"] == s
    code, text, _ = _cli(capsys, "protocol", "train", "--seeds", "0,1", "--out", str(out),
                         "--config", str(config), "--no-progress")
    assert code == 0 and text.count("finished before, skipped") == 2
    runs = ppo_runs(out)
    assert [r[0] for r in runs.runs] == ["seed0", "seed1"] and runs.label == "ppo(recipe)"


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "", "--out", "{d}/r"], "--seeds: give at least one seed, e.g. --seeds 0,1,2"),
    (["--seeds", "1,2,1", "--out", "{d}/r"], "--seeds: seed(s) 1 given twice"),
    (["--seeds", "0,1", "--out", "{d}/file"], "--out {d}/file is a file, not a folder"),
])
def test_multi_seed_training_refuses_bad_input_in_one_line(tmp_path, capsys, argv, message):
    (tmp_path / "file").write_text("x")
    argv = [a.format(d=tmp_path) for a in argv]
    code, _, err = _cli(capsys, "protocol", "train", *argv, "--no-progress")
    assert code == 2
    assert err.strip() == f"kilo-env protocol: error: {message.format(d=tmp_path)}"
    assert not (tmp_path / "r").exists()


def test_protocol_evaluate_end_to_end(seed_runs, tmp_path, capsys):
    out = tmp_path / "protocol"
    code, text, err = _cli(
        capsys, "protocol", "evaluate", "--suite", "paper", "--fields", "radial",
        "--policy", "paper", "--policy", "paper:variant=text", "--ppo", str(seed_runs),
        "--episodes", "5", "--max-cycles", "20", "--robots", "10", "--workers", "1",
        "--reps", "500", "--seed", "3", "--out", str(out), "--no-progress")
    assert code == 0, err
    table = (out / "protocol_paper.md").read_text()
    label = f"ppo({seed_runs.name})"
    for row in ("| paper ", "| paper(text) ", f"| {label} "):
        assert row in table and row in text
    assert "(reference)" in table and "PoI vs paper" in table
    data = json.loads((out / "protocol_paper.json").read_text())
    rows = data["episodes"]
    assert len(rows) == (1 + 1 + 2) * 1 * 5  # runs x fields x episodes
    assert {r["run"] for r in rows if r["policy"] == label} == {"seed0", "seed1"}
    # recompute from the per-episode scores
    def table_of(policy):
        return np.array([[r["value"]] for r in rows if r["policy"] == policy])

    ppo, paper = table_of(label), table_of("paper")
    st = data["stats"]
    assert st[label]["samples_per_field"] == 10 and st[label]["runs"] == 2
    assert st[label]["mean"] == pytest.approx(aggregate_mean(ppo))
    assert st[label]["iqm"] == pytest.approx(aggregate_iqm(ppo))
    assert st[label]["poi"] == pytest.approx(probability_of_improvement(ppo, paper))
    for key in ("mean", "iqm", "poi"):
        lo, hi = st[label][f"{key}_ci"]
        assert lo <= st[label][key] <= hi
    assert st["paper"]["poi"] is None
    # the training seeds played the same episodes: the evaluation seed alone sets them
    assert data["field_seeds"] == {"radial": data["field_seeds"]["radial"]}
    assert (out / "protocol_paper.png").stat().st_size > 1000
    assert not list(out.glob(".*tmp*"))


def test_protocol_evaluate_writes_its_files_as_one_unit(tmp_path, capsys):
    """Issue 19: a file kilo-env did not write is refused unless --force, never written
    through; a full disk (a file-size limit) while ``protocol evaluate --seed 1`` writes the
    plot over seed 0's results: one line naming the file, and seed 0's table and JSON
    (written before the plot) as they were."""
    from tests.outputs import main_with_file_size_limit, refuses_foreign_files, tree

    out = tmp_path / "protocol"
    out.mkdir()
    args = ["protocol", "evaluate", "--suite", "paper", "--fields", "radial", "--policy",
            "paper", "--policy", "random", "--episodes", "5", "--max-cycles", "10",
            "--robots", "5", "--workers", "1", "--reps", "100", "--no-progress", "--out",
            str(out)]
    refuses_foreign_files(main, args, out, "protocol_paper.json", capsys)
    before = tree(out)
    png = out / "protocol_paper.png"
    limit = png.stat().st_size // 2
    assert max(len(v) for k, v in before.items() if k != png.name) < limit
    proc = main_with_file_size_limit([*args, "--seed", "1"], limit)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(png) in lines[0], proc.stderr
    assert tree(out) == before


def test_protocol_evaluate_refuses_bad_input(seed_runs, tmp_path, capsys):
    base = ["protocol", "evaluate", "--suite", "paper", "--out", str(tmp_path / "o"),
            "--no-progress"]
    for extra, message in ((["--episodes", "4"], "--episodes must be >= 5"),
                           (["--policy", "paper", "--policy", "paper"], "given once"),
                           (["--ppo", str(tmp_path)], "no PPO model"),
                           (["--policy", "bogus"], "unknown policy 'bogus'"),
                           (["--suite", "test", "--fields", "radial"],
                            "suite 'test' has no field(s) ['radial']")):
        code, _, err = _cli(capsys, *base, *extra)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_ppo_sampling_picks_how_the_runs_act(seed_runs, tmp_path, capsys):
    """``--ppo-sampling none`` scores the runs by the most likely action of every part: its
    own label, the mode in every run's keywords."""
    runs = ppo_runs(seed_runs, sampling="none")
    assert runs.label.endswith("[none]")
    assert all(dict(kw) == {"sampling": "none"} for _, _, kw in runs.runs)
    with pytest.raises(ValueError, match="--ppo-sampling"):
        ppo_runs(seed_runs, sampling="greedy")
    out = tmp_path / "p"
    code, text, err = _cli(
        capsys, "protocol", "evaluate", "--suite", "paper", "--fields", "radial",
        "--policy", "paper", "--ppo", str(seed_runs), "--ppo-sampling", "none",
        "--episodes", "5", "--max-cycles", "10", "--robots", "10", "--workers", "1",
        "--reps", "200", "--out", str(out), "--no-progress")
    assert code == 0, err
    assert f"| ppo({seed_runs.name})[none] " in (out / "protocol_paper.md").read_text()


def test_exported_scores_the_runs_as_their_firmware(seed_runs, tmp_path, capsys):
    runs = ppo_runs(seed_runs, exported=True)
    assert runs.label.endswith("[exported]")
    assert all(spec.startswith("exported:") for _, spec, _ in runs.runs)
    with pytest.raises(ValueError, match="no --ppo-sampling"):
        ppo_runs(seed_runs, sampling="none", exported=True)
    rounded = ppo_runs(seed_runs, rounded=True)
    assert rounded.label.endswith("[rounded]")
    assert all(dict(kw) == {"network": "float"} for _, _, kw in rounded.runs)
    out = tmp_path / "p"
    base = ["protocol", "evaluate", "--suite", "paper", "--fields", "radial", "--policy",
            "paper", "--episodes", "5", "--max-cycles", "10", "--robots", "10", "--workers",
            "1", "--reps", "200", "--out", str(out), "--no-progress"]
    code, _, err = _cli(capsys, *base, "--exported")
    assert code == 2 and "give --ppo DIR" in err
    code, _, err = _cli(capsys, *base, "--ppo", str(seed_runs), "--exported", "--rounded")
    assert code == 0, err
    table = (out / "protocol_paper.md").read_text()
    assert f"| ppo({seed_runs.name}) " in table
    assert f"| ppo({seed_runs.name})[exported] " in table
    assert f"| ppo({seed_runs.name})[rounded] " in table
