"""The standard SuperSuit path (pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1) on our
ParallelEnv: its known limits under SB3 2.9.2, and the repaired path (training.supersuit_compat)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("supersuit")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecMonitor  # noqa: E402

from kilo_env.training.supersuit_compat import supersuit_path, supersuit_vec_env  # noqa: E402

ENV = {"n_robots": 5, "max_cycles": 6}


def test_plain_supersuit_path_trains_without_a_seed_and_lacks_truncation_flags():
    venv = supersuit_path(2, **ENV)
    assert venv.num_envs == 10
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=40, n_epochs=1, device="cpu")
    model.learn(3 * 80)  # a few PPO updates
    assert model.num_timesteps >= 240
    venv.reset()
    for _ in range(ENV["max_cycles"]):
        _, _, dones, infos = venv.step(np.zeros((10, 3), dtype=np.int64))
    assert dones.all()
    # known limit (docs/TRAINING.md): time-limit ends look like real terminations to SB3
    assert all("TimeLimit.truncated" not in info for info in infos)
    assert all("terminal_observation" in info for info in infos)


def test_plain_supersuit_path_cannot_be_seeded_by_ppo():
    """Known limit (docs/TRAINING.md); if this starts passing, SuperSuit fixed it."""
    with pytest.raises(AttributeError, match="seed"):
        PPO("MlpPolicy", supersuit_path(1, **ENV), seed=0, device="cpu")


def test_repaired_path_seeds_flags_truncation_and_trains():
    def rollout():
        venv = supersuit_vec_env(2, **ENV)
        venv.seed(5)
        out = [venv.reset()]
        for _ in range(ENV["max_cycles"]):
            obs, rew, dones, infos = venv.step(np.ones((10, 3), dtype=np.int64))
            out.append(obs)
        return np.stack(out), dones, infos

    a, dones, infos = rollout()
    b, _, _ = rollout()
    assert np.array_equal(a, b)
    assert dones.all() and all(info["TimeLimit.truncated"] is True for info in infos)
    venv = VecMonitor(supersuit_vec_env(2, **ENV))
    model = PPO("MlpPolicy", venv, seed=0, n_steps=8, batch_size=40, n_epochs=1, device="cpu")
    model.learn(3 * 80)
    assert model.num_timesteps >= 240
