"""The env inside real RL clients: TorchRL's PettingZooWrapper (its own spec check and a rollout
that carries the step infos), with the MultiDiscrete and the flat Discrete action spaces."""

from __future__ import annotations

import numpy as np
import pytest
import torchrl.envs.libs.pettingzoo as torchrl_pz  # in the test extra: CI runs this
from torchrl.envs.utils import check_env_specs

import kilo_env
from kilo_env.env import INFO_KEYS


@pytest.mark.parametrize("flat", [False, True])
def test_torchrl_check_env_specs_and_infos(flat):
    base = kilo_env.parallel_env(n_robots=5, max_cycles=20, flat_actions=flat)
    env = torchrl_pz.PettingZooWrapper(env=base, return_state=True, use_mask=False,
                                       categorical_actions=True, seed=0)
    check_env_specs(env)
    rollout = env.rollout(6)
    group = rollout["next", "kilobot"]
    assert group["observation"].shape == (6, 5, 75)
    assert set(group["info"].keys()) == set(INFO_KEYS)  # step infos reach the learner
    z_gt = group["info", "z_gt"].numpy()
    assert np.allclose(z_gt, float(base.unwrapped.task.ground_truth()[0]), rtol=1e-6)
    terms = group["info", "reward_swarm"].numpy()
    assert np.allclose(terms, group["reward"].numpy()[..., 0].sum(-1, keepdims=True) / 5,
                       rtol=1e-5)
    assert rollout["kilobot", "action"].shape == ((6, 5) if flat else (6, 5, 3))
