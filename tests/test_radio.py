"""The radio models (kilo_env.messages): the ARGoS medium (crowded), the Kilobot's carrier
sense (csma), the per-broadcast crowding bound (aloha), edge loss and the robot's integer
payloads, the same on both backends, and the message rate in Hz at every dt_s."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env import messages
from kilo_env.actions import Motion
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.pairs import Pairs, pairs_within
from kilo_env.payload import ESTIMATE_SCALE


def _grid_sim(backend="numba", seed=3, **cfg):
    sim = SwarmSim(SwarmConfig(n_robots=40, **cfg), n_swarms=2, backend=backend)
    sim.reset(seed=seed)
    k = np.arange(40)
    sim.pos[:] = np.stack([k % 8, k // 8], axis=-1) * 0.06  # in range: 60 mm and 85 mm
    return sim


def _stop(sim):
    return np.zeros((sim.n_swarms, sim.n_robots, 3), dtype=np.int64)


def _patch_hearing(**cfg) -> float:
    """Messages heard over twice the links in 2 start patches of 40 standing robots, 30 s."""
    sim = SwarmSim(SwarmConfig(n_robots=40, **cfg), n_swarms=2)
    sim.reset(seed=5)
    heard = links = 0
    for _ in range(30):
        sim.step(_stop(sim))
        heard += sim.heard_count.sum()
        links += 2 * sim.links.n
    return heard / links


def _hear_rates(sim, steps=300):
    """Per receiver: messages heard / links, and each receiver's mean sender degree."""
    heard = np.zeros(sim.n_swarms * sim.n_robots)
    for _ in range(steps):
        sim.step(_stop(sim))
        heard += sim.heard_count.reshape(-1)
    return heard / steps


def test_aloha_radio_hears_each_sender_with_p_over_k_plus_1():
    sim = _grid_sim(radio="aloha", p_success=0.8)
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


@pytest.mark.parametrize("cfg", [{"radio": "aloha"}, {"radio": "crowded"}, {"radio": "csma"},
                                 {"radio": "crowded", "message_drop_prob": 0.3,
                                  "radio_edge_start": 0.7},
                                 {"radio": "csma", "radio_edge_start": 0.6},
                                 {"radio_edge_start": 0.6},
                                 {"motion_noise_tau_s": 0.1}, {"motion_noise_tau_s": 2.5},
                                 {"robot_integers": True, "radio": "aloha"}])
def test_both_backends_give_the_same_trajectories(cfg):
    sims = [SwarmSim(SwarmConfig(n_robots=30, **cfg), n_swarms=3, backend=b)
            for b in ("numpy", "numba")]
    rng = np.random.default_rng(7)
    for s in sims:
        s.reset(seed=11)
    for t in range(40):
        a = np.stack([rng.integers(0, 4, (3, 30)), rng.integers(0, 6, (3, 30)),
                      rng.integers(0, 4, (3, 30))], -1)
        for s in sims:
            s.step(a)
            if t == 20:  # one swarm starts afresh (as the vector env's auto-reset does)
                s.reset(swarms=[1])
    a, b = sims
    for name in ("pos", "estimate", "light", "heard_count", "heard_sum", "nb_mask",
                 "nb_dist_mm", "nb_estimate", "nb_signal", "tx_wait"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("bad", [{"radio": "mesh"}, {"radio": None}, {"radio_edge_start": 1.5},
                                 {"motion_noise_tau_s": 0.0}, {"radio": "Crowded"},
                                 {"radio_edge_start": -0.1}, {"robot_integers": "yes"},
                                 {"message_drop_prob": 1.5}, {"message_drop_prob": -0.1},
                                 {"message_drop_prob": float("nan")}, {"radio_tick_s": 0.0},
                                 {"radio_tick_s": 2.0}, {"radio_tick_s": "0.1"}])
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


# --------------------------------------------------------------------------- crowded (ARGoS)


def _placed_sim(xy_m, backend="numpy", seed=0, n_swarms=1, **cfg):
    """A swarm of ``len(xy_m)`` robots placed at ``xy_m`` (every swarm alike), not moving."""
    n = len(xy_m)
    sim = SwarmSim(SwarmConfig(n_robots=n, **cfg), n_swarms=n_swarms, backend=backend)
    sim.reset(seed=seed)
    sim.pos[:] = np.asarray(xy_m, dtype=float)
    return sim


def _contend_both(li, lj, wait, ut, interval):
    out = [messages.contend_numpy(li, lj, wait, ut, interval),
           messages.contend_kernel(li, lj, wait, ut, interval)]
    assert all(np.array_equal(a, b) for a, b in zip(*out, strict=True))
    return out[0]


def test_argos_contention_by_hand():
    """Three robots in range of each other, all due: per tick each gets through with
    1 / (k + 1), k the other due robots; the rest retry at the next tick."""
    li, lj = np.array([0, 0, 1]), np.array([1, 2, 2])
    wait = np.zeros(3, np.int64)
    ut = np.array([[0.30, 0.34, 0.90],   # k = 2: 1/3 -> robot 0 only (0.34 * 3 > 1)
                   [0.00, 0.49, 0.51],   # robot 0 waits; k = 1: 1/2 -> robot 1
                   [0.00, 0.00, 0.99],   # robot 2 alone among the due: gets through
                   [0.99, 0.99, 0.99]])  # all waiting (interval 5)
    sent, after = _contend_both(li, lj, wait, ut, 5)
    assert sent.tolist() == [1, 1, 1]
    assert after.tolist() == [1, 2, 3]  # ticks left: got through at ticks 0, 1, 2
    # two robots due in the same tick with nobody in range: both get through at once
    sent, after = _contend_both(np.zeros(0, np.int64), np.zeros(0, np.int64),
                                np.zeros(2, np.int64), np.full((1, 2), 0.999), 5)
    assert sent.tolist() == [1, 1] and after.tolist() == [4, 4]


def test_argos_send_still_contending_at_the_end_of_a_step_goes_on_in_the_next():
    li, lj = np.array([0]), np.array([1])
    ut = np.full((3, 2), 0.9)  # k = 1: nobody gets through in this step
    sent, wait = _contend_both(li, lj, np.zeros(2, np.int64), ut, 5)
    assert sent.tolist() == [0, 0] and wait.tolist() == [0, 0]  # still due
    ut = np.array([[0.1, 0.9], [0.9, 0.9], [0.9, 0.9]])
    sent, wait = _contend_both(li, lj, wait, ut, 5)
    assert sent.tolist() == [1, 1]  # robot 0 at tick 0, then robot 1 alone at tick 1
    assert wait.tolist() == [2, 3]


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_crowded_lone_pair_hears_every_broadcast(backend):
    """A lone pair: every send gets through (at worst a few ticks late), so each robot hears
    the other in every step, with two sends a step at 2 Hz."""
    sim = _placed_sim([[0.0, 0.0], [0.05, 0.0]], backend, radio="crowded", n_swarms=4)
    heard = []
    for _ in range(100):
        sim.step(_stop(sim))
        heard.append(sim.heard_count.copy())
    assert np.mean(heard) >= 0.995
    li, lj = np.array([0]), np.array([1])
    sends, wait = 0, np.zeros(2, np.int64)
    rng = np.random.default_rng(1)
    for _ in range(200):  # the medium alone: two sends a second each, none lost
        got, wait = messages.contend_numpy(li, lj, wait, rng.uniform(size=(10, 2)), 5)
        sends += got.sum()
    assert abs(sends / 200 / 2 - 2.0) <= 0.05


def test_crowded_drop_probability_per_send():
    """With ARGoS's message_drop_prob q and two sends a step, a lone pair hears its
    neighbour in a step with 1 - q ** 2."""
    sim = _placed_sim([[0.0, 0.0], [0.05, 0.0]], radio="crowded", message_drop_prob=0.5,
                      n_swarms=20)
    heard = 0.0
    steps = 200
    for _ in range(steps):
        sim.step(_stop(sim))
        heard += sim.heard_count.mean()
    assert heard / steps == pytest.approx(1 - 0.5 ** 2, abs=0.03)


def test_crowded_dense_patch_delays_but_hears_more_than_aloha():
    """The start patch: the ARGoS channel carries about one send per tick per neighbourhood,
    so sends queue (a delay) and a robot hears more of its neighbours than the per-broadcast
    bound (aloha) but fewer than without contention."""
    rates = {r: _patch_hearing(radio=r, p_success=1.0) for r in ("crowded", "aloha",
                                                                  "independent")}
    assert rates["independent"] == 1.0
    assert rates["aloha"] < 0.2 < rates["crowded"] < 0.9


# --------------------------------------------------------------------------- csma


def test_common_neighbours_by_hand_and_on_both_backends():
    # a square 0-1-2-3 with the diagonal 0-2, and a pendant 4 on 3
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (2, 3), (3, 4)]
    li, lj = (np.array(x) for x in zip(*pairs, strict=True))
    links = Pairs(li, lj, np.zeros(len(pairs)))
    want = [1, 2, 1, 1, 1, 0]  # 0-2 share 1 and 3; 0-1 share 2; ...
    assert messages.common_neighbours_numpy(links, 5).tolist() == want
    assert messages.common_neighbours_kernel(li, lj, 5).tolist() == want
    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 0.4, size=(3, 60, 2))
    links = pairs_within(pos, 0.1, backend="numpy")
    want = messages.common_neighbours_kernel(links.i, links.j, 180)
    assert np.array_equal(messages.common_neighbours_numpy(links, 180), want)
    assert want.sum() > 100  # a graph with triangles
    for chunk in (1, 7, 1000):  # the chunked numpy path counts the same
        assert np.array_equal(messages.common_neighbours_numpy(links, 180, chunk), want)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_csma_hidden_terminal_loses_what_overlaps(backend):
    """A - B - C in a line, A and C out of each other's range: C is a hidden terminal for A's
    broadcasts to B, which survive it with 1 - 2 r airtime; B's own broadcasts only risk the
    carrier-sense miss window (B hears and is heard by both). One broadcast a step (20 Hz,
    dt 0.05 s) so the per-broadcast probability shows."""
    rate, dt = 20.0, 0.05
    sim = _placed_sim([[0.0, 0.0], [0.08, 0.0], [0.16, 0.0]], backend, radio="csma",
                      p_success=1.0, message_rate_hz=rate, dt_s=dt, n_swarms=50,
                      radio_tick_s=0.05)
    q_h = 1 - 2 * rate * messages.KILOBOT_AIRTIME_S
    q_x = 1 - 2 * rate * messages.KILOBOT_CS_MISS_S
    b_total = a_from_b = 0.0
    steps = 300
    for _ in range(steps):
        sim.step(_stop(sim))
        b_total += sim.heard_count[:, 1].mean()  # B hears A and C
        a_from_b += sim.heard_count[:, 0].mean()
    b_from_a = b_total / 2 / steps
    assert b_from_a == pytest.approx(q_h * q_x, abs=0.015)  # 0.823
    # A's only neighbour is B: nothing is hidden from B at A; only A itself may start with B
    assert a_from_b / steps == pytest.approx(q_x, abs=0.01)


def test_csma_in_the_start_patch_hears_a_little_less_than_independent():
    rates = {r: _patch_hearing(radio=r) for r in ("csma", "independent")}
    p_heard = SwarmConfig().p_heard
    assert rates["independent"] == pytest.approx(p_heard, abs=0.02)
    assert 0.75 < rates["csma"] < rates["independent"] - 0.01


def test_the_default_radio_draws_nothing_more():
    """The independent radio keeps its draws: no contention draws, whatever the tick."""
    a = SwarmSim(SwarmConfig(n_robots=20), backend="numpy")
    b = SwarmSim(SwarmConfig(n_robots=20, radio_tick_s=0.01, message_drop_prob=0.5),
                 backend="numpy")
    for s in (a, b):
        s.reset(seed=3)
        for _ in range(5):
            s.step(_stop(s))
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.nb_dist_mm, b.nb_dist_mm)
    assert a.rng.uniform() == b.rng.uniform()


def test_argos_delay_of_two_robots_due_together():
    """Two robots in range, both due: each gets through with 1/2 per tick while both are due,
    and alone once the other is through. The delay D (ticks) of one of them has
    E[D] = 1/4 + 1/4 (1 + E[D]), E[D] = 2/3, and P(D = 0) = 1/2; no send is lost."""
    pairs = 20_000
    li = np.arange(0, 2 * pairs, 2)
    lj = li + 1
    wait = np.zeros(2 * pairs, np.int64)
    first = np.full(2 * pairs, -1)
    rng = np.random.default_rng(4)
    for t in range(40):  # one tick per call, so the tick of each robot's send shows
        got, wait = messages.contend_numpy(li, lj, wait, rng.uniform(size=(1, 2 * pairs)), 50)
        first[(first < 0) & (got > 0)] = t
    assert (first >= 0).all()
    assert first.mean() == pytest.approx(2 / 3, abs=0.02)
    assert (first == 0).mean() == pytest.approx(0.5, abs=0.01)


@pytest.mark.parametrize("radio", ["crowded", "csma"])
def test_same_seed_same_trajectory(radio):
    runs = []
    for _ in range(2):
        sim = SwarmSim(SwarmConfig(n_robots=25, radio=radio), n_swarms=2, backend="numpy")
        sim.reset(seed=9)
        rng = np.random.default_rng(0)
        for _ in range(15):
            a = np.stack([rng.integers(0, 4, (2, 25)), rng.integers(0, 6, (2, 25)),
                          rng.integers(0, 4, (2, 25))], -1)
            sim.step(a)
        runs.append((sim.pos.copy(), sim.nb_dist_mm.copy(), sim.tx_wait.copy()))
        sim.reset(seed=1)  # the reset's own step of ticks starts from "all due"
        assert sim.tx_wait.max() < messages.params(sim.config).interval
    assert all(np.array_equal(x, y) for x, y in zip(*runs, strict=True))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_distance_scale_shortens_every_reading(backend):
    out = {}
    for scale in (1.0, 0.8):
        sim = SwarmSim(SwarmConfig(n_robots=40, distance_noise_mm=0.0, min_distance_mm=0.0,
                                   p_success=1.0, distance_scale=scale), backend=backend)
        sim.reset(seed=5)
        out[scale] = sim.nb_dist_mm[sim.nb_mask]
    np.testing.assert_allclose(out[0.8], 0.8 * out[1.0], rtol=1e-12)


def test_bad_distance_scale_is_named():
    with pytest.raises(ValueError, match="distance_scale"):
        SwarmConfig(distance_scale=0.0)
