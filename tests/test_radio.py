"""The radio models (kilo_env.messages): crowding, edge loss and the robot's integer payloads,
the same on both backends, and the message rate in Hz at every dt_s."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.actions import Motion
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.payload import ESTIMATE_SCALE


def _grid_sim(backend="numba", seed=3, **cfg):
    sim = SwarmSim(SwarmConfig(n_robots=40, **cfg), n_swarms=2, backend=backend)
    sim.reset(seed=seed)
    k = np.arange(40)
    sim.pos[:] = np.stack([k % 8, k // 8], axis=-1) * 0.06  # in range: 60 mm and 85 mm
    return sim


def _stop(sim):
    return np.zeros((sim.n_swarms, sim.n_robots, 3), dtype=np.int64)


def _hear_rates(sim, steps=300):
    """Per receiver: messages heard / links, and each receiver's mean sender degree."""
    heard = np.zeros(sim.n_swarms * sim.n_robots)
    for _ in range(steps):
        sim.step(_stop(sim))
        heard += sim.heard_count.reshape(-1)
    return heard / steps


def test_crowded_radio_hears_each_sender_with_p_over_k_plus_1():
    sim = _grid_sim(radio="crowded", p_success=0.8)
    rates = _hear_rates(sim)
    li, lj = sim.links.i, sim.links.j
    n_flat = sim.n_swarms * sim.n_robots
    deg = np.bincount(li, minlength=n_flat) + np.bincount(lj, minlength=n_flat)
    m = sim.config.messages_per_step
    expect = np.zeros(n_flat)  # expected messages heard per step by each receiver
    for a, b in ((li, lj), (lj, li)):
        np.add.at(expect, a, 1.0 - (1.0 - 0.8 / (deg[b] + 1.0)) ** m)
    assert rates.sum() == pytest.approx(expect.sum(), rel=0.03)
    # crowding: far fewer messages than the independent radio in this dense grid
    free = _hear_rates(_grid_sim(p_success=0.8), steps=100)
    assert rates.sum() < 0.45 * free.sum()


def test_edge_loss_falls_linearly_to_zero_at_the_range():
    sim = _grid_sim(radio_edge_start=0.7, p_success=1.0, distance_noise_mm=0.0)
    d = np.hypot(0.06, 0.06) * 1000  # the diagonal neighbours at 84.9 mm
    p_b = (100.0 - d) / 30.0
    m = sim.config.messages_per_step
    steps = 400
    heard_diag = total = 0
    for _ in range(steps):
        sim.step(_stop(sim))
        near = sim.nb_mask & (np.abs(sim.nb_dist_mm - d) < 1.0)
        heard_diag += int(near.sum())
        total += 1
    li, lj = sim.links.i, sim.links.j
    diag = np.abs(sim.links.dist * 1000 - d) < 1.0
    expect = 2 * diag.sum() * (1.0 - (1.0 - p_b) ** m)  # both directions of every diagonal
    # the 8 table slots are not filled up in a grid of <= 8 neighbours: every heard one shows
    assert heard_diag / total == pytest.approx(expect, rel=0.05)
    assert (sim.nb_dist_mm[sim.nb_mask] <= 100.0).all()
    assert li.size == lj.size


def test_robot_integers_deliver_what_the_payload_carries():
    sim = _grid_sim(robot_integers=True)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = _stop(sim)
        a[..., 1] = rng.integers(0, 6, size=a.shape[:2])
        a[..., 0] = Motion.FORWARD
        sim.step(a)
        assert np.array_equal(sim.light, np.rint(sim.light))
        got = sim.nb_mask
        assert np.array_equal(sim.nb_dist_mm[got], np.rint(sim.nb_dist_mm[got]))
        q = sim.nb_estimate[got] * ESTIMATE_SCALE
        assert np.array_equal(q, np.rint(q))


@pytest.mark.parametrize("cfg", [{"radio": "crowded"}, {"radio_edge_start": 0.6},
                                 {"motion_noise_tau_s": 0.1}, {"motion_noise_tau_s": 2.5},
                                 {"robot_integers": True, "radio": "crowded"}])
def test_both_backends_give_the_same_trajectories(cfg):
    sims = [SwarmSim(SwarmConfig(n_robots=30, **cfg), n_swarms=3, backend=b)
            for b in ("numpy", "numba")]
    rng = np.random.default_rng(7)
    for s in sims:
        s.reset(seed=11)
    for _ in range(40):
        a = np.stack([rng.integers(0, 4, (3, 30)), rng.integers(0, 6, (3, 30)),
                      rng.integers(0, 4, (3, 30))], -1)
        for s in sims:
            s.step(a)
    a, b = sims
    for name in ("pos", "estimate", "light", "heard_count", "heard_sum", "nb_mask",
                 "nb_dist_mm", "nb_estimate", "nb_signal"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("bad", [{"radio": "mesh"}, {"radio": None}, {"radio_edge_start": 1.5},
                                 {"motion_noise_tau_s": 0.0},
                                 {"radio_edge_start": -0.1}, {"robot_integers": "yes"}])
def test_bad_radio_settings_are_named(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        SwarmConfig(**bad)


def test_the_message_rate_is_in_hz_at_every_step():
    """Two broadcasts a second: the chance of hearing a neighbour within a second is the same
    at dt_s = 1 and 0.1 (it was ten a second at 0.1 when a step had at least one)."""
    per_second = []
    for dt in (1.0, 0.1):
        cfg = SwarmConfig(dt_s=dt, p_success=0.5)
        per_second.append(1.0 - (1.0 - cfg.p_heard) ** round(1.0 / dt))
    assert per_second[0] == pytest.approx(per_second[1]) == pytest.approx(0.75)
