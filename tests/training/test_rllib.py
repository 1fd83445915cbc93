"""``kilo-env train --backend rllib``: RLlib's PPO through ParallelPettingZooEnv on a tiny
config (2 then 4 robots, 8-step episodes), checkpoints, metrics, resume, and the trained
policy through the evaluation harness (``rllib:PATH``). Single process: num_env_runners=0."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

import kilo_env  # noqa: E402
from kilo_env.baselines import make_policy  # noqa: E402
from kilo_env.baselines.experiments.harness import evaluate  # noqa: E402
from kilo_env.training.cli import (  # noqa: E402
    add_rllib_arguments,
    add_train_arguments,  # noqa: E402
    run_rllib_train,
)
from kilo_env.training.config import PPOSettings, Stage, TrainConfig  # noqa: E402

ENV = {"n_robots": 4, "max_cycles": 10}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    add_rllib_arguments(parser)
    return parser


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    tmp = tmp_path_factory.mktemp("rllib")
    config = TrainConfig(
        env={"field": "radial", "reward": "local"},
        curriculum=[Stage(n_robots=2, max_cycles=8, fraction=1.0),
                    Stage(n_robots=4, max_cycles=8, fraction=1.0)],
        n_slots=8, total_steps=256, seed=0, checkpoint_every=128,
        ppo=PPOSettings(n_steps=16, batch_size=64, n_epochs=1, net_arch=[16, 16]))
    config.save(tmp / "tiny.json")
    run = tmp / "run"
    args = _parser().parse_args(["--config", str(tmp / "tiny.json"), "--out", str(run),
                                 "--backend", "rllib", "--no-progress"])
    assert run_rllib_train(args) == 0
    yield run
    if started:
        ray.shutdown()


def test_run_directory_checkpoints_and_metrics(run_dir):
    summary = json.loads((run_dir / "train.json").read_text())
    assert summary["backend"] == "rllib" and summary["num_timesteps"] >= 256
    assert summary["stage_bounds"] == [128, 256]
    assert TrainConfig.load(run_dir / "config.json").n_slots == 8
    assert (run_dir / "rllib" / "rllib_checkpoint.json").is_file()
    latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    assert latest["backend"] == "rllib" and latest["stage"] == 1
    assert (run_dir / "checkpoints" / latest["model"] / "rllib_checkpoint.json").is_file()
    with open(run_dir / "tb" / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 2
    assert {"episode/accuracy_error_norm", "episode/kept_giant_fraction",
            "reward_terms/accuracy", "curriculum/stage", "train/value_loss",
            "time/total_timesteps"} <= set(rows[0])
    assert [r["curriculum/stage"] for r in rows][-1] == "1"  # the 4-robot stage ran
    assert float(rows[-1]["episode/giant_component"]) <= 4
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))


def test_trained_policy_runs_through_the_harness(run_dir):
    env = kilo_env.parallel_env(**ENV)
    policy = make_policy(f"rllib:{run_dir}", env=env)
    policy.reset(0, 4)
    actions = policy.act(np.zeros((4, env.layout.size), dtype=np.float32))
    assert actions.shape == (4, 3) and actions.dtype == np.int64
    assert (actions >= 0).all() and (actions < policy.nvec).all()
    by_name = evaluate(f"rllib:{run_dir}", "rllib", ENV, episodes=2, seed=0, progress=False)
    by_factory = evaluate(lambda e: make_policy(f"rllib:{run_dir}", env=e), "rllib", ENV,
                          episodes=2, seed=0, progress=False)
    assert by_name.finals == by_factory.finals  # deterministic actions, seeded episodes
    assert by_name.timeseries == by_factory.timeseries
    latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    ckpt = make_policy(f"rllib:{run_dir / 'checkpoints' / latest['model']}", env=env)
    assert ckpt.obs_dim == env.layout.size
    sampled = make_policy(f"rllib:{run_dir}", env=env, deterministic=False)
    obs = np.random.default_rng(0).random((4, env.layout.size), dtype=np.float32)
    draws = []
    for _ in range(2):
        sampled.reset(3, 4)
        draws.append(sampled.act(obs))
    np.testing.assert_array_equal(*draws)  # seeded sampling


def test_mismatched_env_and_missing_checkpoint(run_dir, tmp_path):
    with pytest.raises(ValueError, match="observation values"):
        make_policy(f"rllib:{run_dir}", env=kilo_env.parallel_env(n_robots=4, n_signals=3))
    with pytest.raises(ValueError, match="no RLlib checkpoint"):
        make_policy(f"rllib:{tmp_path}")


def test_resume_continues_from_the_newest_checkpoint(run_dir):
    args = _parser().parse_args(["--out", str(run_dir), "--resume", "--backend", "rllib",
                                 "--total-steps", "384", "--no-progress"])
    assert run_rllib_train(args) == 0
    summary = json.loads((run_dir / "train.json").read_text())
    assert summary["num_timesteps"] >= 384
    checkpoints = sorted(p.name for p in (run_dir / "checkpoints").glob("rllib_*"))
    assert len(checkpoints) <= 3 and checkpoints[-1] == f"rllib_{summary['num_timesteps']:010d}"
