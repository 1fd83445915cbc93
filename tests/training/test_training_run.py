"""A tiny real training run: trains, checkpoints, is interrupted, resumes, reloads, evaluates."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from kilo_env.baselines import make_policy
from kilo_env.baselines.experiments.harness import evaluate
from kilo_env.training.checkpoint import read_checkpoint
from kilo_env.training.config import TrainConfig
from kilo_env.training.train import TrainingInterrupted, train
from tests.training.conftest import InterruptAt, tiny_config

ENV = {"n_robots": 10, "field": "radial", "max_cycles": 12}


def weights(path: Path) -> dict[str, torch.Tensor]:
    return PPO.load(path, device="cpu").policy.state_dict()


def test_train_writes_model_config_checkpoints_and_metrics(tmp_path):
    config = tiny_config()
    model_path = train(config, tmp_path, progress=False)
    assert model_path == tmp_path / "model.zip" and model_path.is_file()
    assert (tmp_path / "vecnormalize.pkl").is_file()
    assert TrainConfig.load(tmp_path / "config.json").to_dict() == config.to_dict()
    state = read_checkpoint(tmp_path)
    assert state is not None and state.num_timesteps >= config.total_steps
    assert state.stage == 1
    assert (tmp_path / "checkpoints" / state.model).is_file()
    assert (tmp_path / "checkpoints" / state.vecnormalize).is_file()
    summary = json.loads((tmp_path / "train.json").read_text())
    assert summary["num_timesteps"] >= config.total_steps and summary["wall_time_s"] > 0
    header = (tmp_path / "tb" / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("episode/accuracy_error_norm", "episode/spatial_accuracy_error_norm",
                "episode/kept_giant_fraction", "episode/robots_in_roi",
                "episode/coverage_area_m2", "reward_terms/lost", "curriculum/stage"):
        assert key in header
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert not list(tmp_path.rglob("*.tmp*"))  # atomic writes leave no temporary files


def test_same_seed_same_weights_other_seed_other_weights(tmp_path):
    a = weights(train(tiny_config(seed=3), tmp_path / "a", progress=False, tensorboard=False))
    b = weights(train(tiny_config(seed=3), tmp_path / "b", progress=False, tensorboard=False))
    c = weights(train(tiny_config(seed=4), tmp_path / "c", progress=False, tensorboard=False))
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_interrupt_checkpoints_and_resume_finishes_the_run(tmp_path):
    config = tiny_config(total_steps=1920)
    with pytest.raises(TrainingInterrupted) as stop:
        train(config, tmp_path, progress=False, callbacks=[InterruptAt(700)])
    state = stop.value.state
    assert state.num_timesteps == 640  # the whole rollouts trained on before step 700
    assert read_checkpoint(tmp_path) == state
    assert not (tmp_path / "model.zip").exists()
    train(config, tmp_path, resume=True, progress=False)
    final = PPO.load(tmp_path / "model.zip", device="cpu")
    assert final.num_timesteps == config.total_steps
    # a resumed run must use the saved config (only total_steps may change)
    with pytest.raises(ValueError, match="differ"):
        train(tiny_config(total_steps=1920, seed=9), tmp_path, resume=True, progress=False)
    # an extended run goes on from the final checkpoint
    train(tiny_config(total_steps=2560), tmp_path, resume=True, progress=False)
    assert PPO.load(tmp_path / "model.zip", device="cpu").num_timesteps >= 2560


def test_sigterm_checkpoints_and_cli_resume(tmp_path):
    """``kill`` of a running ``train`` process: it checkpoints and exits 130; ``--resume``
    (with a shorter --total-steps here, to keep the test fast) finishes the run."""
    config = tiny_config(total_steps=10_000_000, checkpoint_every=320)
    cfg_file = tmp_path / "tiny.json"
    config.save(cfg_file)
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "kilo_env.training.cli", "train", "--config",
                             str(cfg_file), "--out", str(run), "--no-progress"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while read_checkpoint(run) is None:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "--resume" in err
    state = read_checkpoint(run)
    from kilo_env.training.cli import main

    assert main(["train", "--out", str(run), "--resume", "--no-progress",
                 "--total-steps", str(state.num_timesteps + 320)]) == 0
    assert (run / "model.zip").is_file()


def test_trained_model_runs_through_the_harness(tmp_path):
    train(tiny_config(), tmp_path, progress=False, tensorboard=False)
    for path in (tmp_path, tmp_path / "model.zip"):
        result = evaluate(lambda env, p=path: make_policy(f"ppo:{p}", env=env), "ppo", ENV,
                          episodes=2, seed=0, progress=False)
        assert len(result.finals) == 2
    again = evaluate(lambda env: make_policy(f"ppo:{tmp_path}", env=env), "ppo", ENV,
                     episodes=2, seed=0, progress=False)
    assert result.finals == again.finals  # deterministic actions, seeded episodes
    # a checkpoint loads too, with its own VecNormalize statistics
    state = read_checkpoint(tmp_path)
    policy = make_policy(f"ppo:{tmp_path / 'checkpoints' / state.model}")
    policy.reset(0, 3)
    actions = policy.act(np.zeros((3, policy.obs_dim), dtype=np.float32))
    assert actions.shape == (3, 3) and actions.dtype == np.int64


def test_ppo_policy_rejects_a_mismatched_env_and_missing_models(tmp_path):
    import kilo_env

    train(tiny_config(total_steps=320), tmp_path, progress=False, tensorboard=False)
    with pytest.raises(ValueError, match="observation values"):
        make_policy(f"ppo:{tmp_path}", env=kilo_env.parallel_env(n_robots=4, n_signals=3))
    with pytest.raises(ValueError, match="no PPO model"):
        make_policy(f"ppo:{tmp_path / 'nothing'}")
    policy = make_policy(f"ppo:{tmp_path}")
    policy.reset(0, 2)
    with pytest.raises(ValueError, match="shape"):
        policy.act(np.zeros((3, policy.obs_dim), dtype=np.float32))


def test_the_run_ends_at_the_planned_whole_rollouts_even_after_a_mid_rollout_resume(tmp_path):
    """SB3 trains whole rollouts (20 slots x 16 steps = 320 agent-steps here): a run ends at
    :func:`planned_steps` and says so; an interruption inside a rollout counts only the
    trained steps, so the resumed run ends where the uninterrupted one does."""
    from kilo_env.training.checkpoint import SUMMARY_FILE
    from kilo_env.training.train import TrainingInterrupted, planned_steps
    from tests.training.conftest import InterruptAt

    config = tiny_config(total_steps=1300)
    assert planned_steps(config) == 1600  # stage 1 ends at 960 (>= 650), stage 2 at 1600
    assert planned_steps(tiny_config(total_steps=1280)) == 1280
    whole = tmp_path / "whole"
    train(config, whole, progress=False)
    assert json.loads((whole / SUMMARY_FILE).read_text())["num_timesteps"] == 1600
    cut = tmp_path / "cut"
    with pytest.raises(TrainingInterrupted) as info:
        train(config, cut, progress=False, callbacks=[InterruptAt(1100)])
    assert info.value.state.num_timesteps == 960  # the rollout 960..1280 was not trained on
    train(config, cut, resume=True, progress=False)
    assert json.loads((cut / SUMMARY_FILE).read_text())["num_timesteps"] == 1600
