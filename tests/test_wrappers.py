"""The flat-action face (kilo_env.wrappers) and the infos' contract, with PettingZoo's tests."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import kilo_env
from kilo_env.env import INFO_KEYS
from kilo_env.wrappers import FlatActions, flat_index, unflatten


def test_flat_actions_pass_pettingzoo_tests():
    env = kilo_env.parallel_env(flat_actions=True, n_robots=6, max_cycles=30)
    assert env.action_space("kilobot_0") == spaces.Discrete(96)
    parallel_api_test(env, num_cycles=40)
    parallel_seed_test(lambda: kilo_env.parallel_env(flat_actions=True, n_robots=6,
                                                     max_cycles=30))
    api_test(kilo_env.env(flat_actions=True, n_robots=6, max_cycles=30), num_cycles=20)


def test_flat_index_is_the_same_trajectory_as_the_multidiscrete_action():
    nvec = np.array([4, 6, 4])
    flat = kilo_env.parallel_env(flat_actions=True, n_robots=8, max_cycles=20)
    base = kilo_env.parallel_env(n_robots=8, max_cycles=20)
    flat.reset(seed=3)
    base.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        idx = rng.integers(0, 96, size=8)
        assert all(flat_index(unflatten(i, nvec), nvec) == i for i in idx)
        assert all(unflatten(i, nvec).tolist() == [i // 24, (i // 4) % 6, i % 4] for i in idx)
        o1, r1, *_ = flat.step(dict(zip(flat.agents, idx.tolist(), strict=True)))
        o2, r2, *_ = base.step({a: unflatten(i, nvec) for a, i in zip(base.agents, idx,
                                                                       strict=True)})
        assert r1 == r2
        assert all(np.array_equal(o1[a], o2[a]) for a in o1)
    assert np.array_equal(flat.unwrapped.positions, base.positions)


@pytest.mark.parametrize("bad", [96, -1, 1.5, "3", None, True, np.array([1, 2])])
def test_flat_actions_reject_bad_indices_before_any_change(bad):
    env = kilo_env.parallel_env(flat_actions=True, n_robots=4, max_cycles=20)
    env.reset(seed=0)
    before = env.unwrapped.positions
    actions = dict.fromkeys(env.agents, 0)
    actions["kilobot_2"] = bad
    with pytest.raises(ValueError, match="kilobot_2"):
        env.step(actions)
    assert np.array_equal(env.unwrapped.positions, before)
    assert env.unwrapped.sim.steps[0] == 0


def test_flat_actions_need_one_multidiscrete_space():
    with pytest.raises(ValueError, match="flat_actions"):
        kilo_env.parallel_env(flat_actions="yes")
    assert isinstance(kilo_env.parallel_env(flat_actions=True, n_robots=3), FlatActions)


def test_infos_have_the_same_flat_keys_at_reset_and_step_one_dict_per_agent():
    env = kilo_env.parallel_env(n_robots=5, max_cycles=10)
    _, infos = env.reset(seed=1)
    assert set(infos) == set(env.agents)
    for step in range(3):
        assert all(tuple(info) == INFO_KEYS for info in infos.values())
        assert all(isinstance(v, float) for info in infos.values() for v in info.values())
        ids = {id(info) for info in infos.values()}
        assert len(ids) == len(infos)  # one dict per agent
        infos["kilobot_0"]["z_gt"] = -1.0  # a consumer may write into its own dict
        assert infos["kilobot_1"]["z_gt"] != -1.0
        if step == 0:
            assert infos["kilobot_1"]["reward_swarm"] == 0.0
        _, rewards, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert infos["kilobot_3"]["reward_swarm"] == pytest.approx(sum(rewards.values()) / 5)
