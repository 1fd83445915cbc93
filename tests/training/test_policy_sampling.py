"""How a trained policy acts: most likely actions, or sampled motion with firm estimation
decisions, from its own seeded generator."""

from __future__ import annotations

import numpy as np
import pytest

import kilo_env
from kilo_env.baselines import make_policy
from kilo_env.training.train import train
from tests.training.conftest import tiny_config


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("run")
    train(tiny_config(deploy_sampling="motion"), path, progress=False)
    return path


def _obs(env, seed=0):
    obs, _ = env.reset(seed=seed)
    return np.stack([obs[a] for a in env.agents])


def test_motion_sampling_keeps_update_and_signal_most_likely(run_dir):
    env = kilo_env.parallel_env(n_robots=10, field="radial", max_cycles=8)
    obs = _obs(env)
    greedy = make_policy(f"ppo:{run_dir}", env=env, sampling="none")
    sampled = make_policy(f"ppo:{run_dir}", env=env)  # the run's deploy_sampling
    assert sampled.sampling == "motion"
    greedy.reset(0, 10)
    runs = []
    for seed in (1, 1, 2):
        sampled.reset(seed, 10)
        runs.append(np.concatenate([sampled.act(obs) for _ in range(20)]))
    best = np.concatenate([greedy.act(obs) for _ in range(20)])
    assert np.array_equal(runs[0], runs[1])  # seeded: the same samples
    assert not np.array_equal(runs[0][:, 0], runs[2][:, 0])  # another seed, other motions
    for run in runs:
        assert np.array_equal(run[:, 1:], best[:, 1:])


def test_bad_sampling_mode(run_dir):
    env = kilo_env.parallel_env(n_robots=10, field="radial", max_cycles=8)
    with pytest.raises(ValueError, match="sampling"):
        make_policy(f"ppo:{run_dir}", env=env, sampling="some")
    with pytest.raises(ValueError, match="either"):
        make_policy(f"ppo:{run_dir}", env=env, sampling="all", deterministic=True)
    with pytest.raises(ValueError, match="deploy_sampling"):
        tiny_config(deploy_sampling="sometimes")
