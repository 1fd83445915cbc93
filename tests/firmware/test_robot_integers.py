"""``robot_integers=True``: the env observes exactly what the firmware's integer observation
holds (light in whole units, distances in whole mm, neighbour estimates in 1/32 steps), so the
observation contract is lossless for those slots; with the float semantics it is not."""

from __future__ import annotations

import numpy as np
import pytest

import kilo_env
from kilo_env.baselines import make_policy
from kilo_env.firmware.contract import Contract


def _observations(robot_integers: bool) -> tuple[np.ndarray, Contract]:
    env = kilo_env.parallel_env(n_robots=20, max_cycles=60, robot_integers=robot_integers)
    policy = make_policy("paper", env=env)
    obs, _ = env.reset(seed=4)
    policy.reset(4, 20)
    rows = []
    while env.agents:
        o = np.stack([obs[a] for a in env.agents])
        rows.append(o)
        obs, *_ = env.step(dict(zip(env.agents, policy.act(o), strict=True)))
    return np.stack(rows), Contract.for_env(env)


def _lossless_columns(c: Contract) -> np.ndarray:
    own, nb = c.layout.own_offsets, c.layout.neighbour_offsets
    cols = [own["light"]]
    for k in range(c.layout.max_neighbours):
        base = c.layout.own_size + k * c.layout.neighbour_size
        cols += [base + nb["distance"], base + nb["estimate"]]
    return np.array(cols)


@pytest.mark.parametrize("robot_integers", [True, False])
def test_the_contract_is_lossless_with_robot_integers(robot_integers):
    obs, c = _observations(robot_integers)
    cols = _lossless_columns(c)
    back = c.from_robot(c.to_robot(obs))
    same = np.array_equal(back[..., cols], obs[..., cols])
    assert same == robot_integers
