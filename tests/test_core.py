"""Physics tests of kilo_env.core.SwarmSim against the model and the facts of docs/SOURCES.md.

Every number checked here is a real measurement of the simulation (no mocks): speeds, turn
rates, contact distances, communication range, distance noise, message loss, the estimate
update rules, determinism and validation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.distance import cdist, pdist

from kilo_env.actions import N_UPDATES, Motion, Update
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.fields import LIGHT_MAX
from kilo_env.inbox import MAX_SENDERS

QUIET = {"motion_noise": 0.0, "calibration_spread": 0.0}
"""Noise-free motion: every leg runs at exactly its nominal speed."""

STATE = (
    "pos",
    "heading",
    "leg_gain",
    "leg_noise",
    "estimate",
    "sample_count",
    "signal",
    "light",
    "light_prev",
    "last_action",
    "steps",
    "heard_count",
    "heard_sum",
    "nb_mask",
    "nb_dist_mm",
    "nb_estimate",
    "nb_signal",
)
"""Every per-swarm state array of SwarmSim (first axis = swarm)."""


# --------------------------------------------------------------------------- helpers


def make_sim(n_swarms: int = 1, max_neighbours: int = 8, seed: int = 0, **cfg) -> SwarmSim:
    sim = SwarmSim(SwarmConfig(**cfg), n_swarms=n_swarms, max_neighbours=max_neighbours)
    sim.reset(seed=seed)
    return sim


def actions(sim: SwarmSim, motion=0, update=0, signal=0) -> np.ndarray:
    """A full ``(B, N, 3)`` action array (scalars or arrays broadcast to ``(B, N)``)."""
    shape = (sim.n_swarms, sim.n_robots)
    return np.stack(
        [np.broadcast_to(np.asarray(x, dtype=np.int64), shape) for x in (motion, update, signal)],
        axis=-1,
    )


def random_actions(sim: SwarmSim, rng: np.random.Generator) -> np.ndarray:
    shape = (sim.n_swarms, sim.n_robots)
    return np.stack(
        [rng.integers(0, hi, size=shape) for hi in sim.action_nvec], axis=-1
    ).astype(np.int64)


def spread_out(sim: SwarmSim, spacing_m: float = 1.0) -> None:
    """Place the robots of every swarm on a square grid far apart (no contacts, no links)."""
    n = sim.n_robots
    side = math.ceil(math.sqrt(n))
    k = np.arange(n)
    grid = np.stack([k % side, k // side], axis=-1) * spacing_m
    sim.pos[:] = grid[None]


def wrap(angle: np.ndarray) -> np.ndarray:
    return np.mod(angle + np.pi, 2 * np.pi) - np.pi


def min_centre_distance(sim: SwarmSim) -> float:
    return min(float(pdist(p).min()) for p in sim.pos)


def snapshot(sim: SwarmSim) -> dict[str, np.ndarray]:
    return {name: np.array(getattr(sim, name), copy=True) for name in STATE}


def in_range_table(pos: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """True centre distances ``(N, N)`` and who is within ``r`` of whom (no self)."""
    d = cdist(pos, pos)
    near = d < r
    np.fill_diagonal(near, False)
    return d, near


# --------------------------------------------------------------------------- motion


def test_forward_speed_exact_without_noise():
    sim = make_sim(n_robots=5, **QUIET)
    spread_out(sim)
    for _ in range(20):
        p0, h0 = sim.pos.copy(), sim.heading.copy()
        sim.step(actions(sim, Motion.FORWARD))
        step = sim.pos - p0
        path = np.hypot(step[..., 0], step[..., 1]) / sim.config.dt_s
        np.testing.assert_allclose(path, sim.config.forward_speed_mps, rtol=0, atol=1e-9)
        # straight along the heading, heading unchanged
        np.testing.assert_allclose(step[..., 0], 0.01 * np.cos(h0), atol=1e-12)
        np.testing.assert_allclose(step[..., 1], 0.01 * np.sin(h0), atol=1e-12)
        np.testing.assert_allclose(wrap(sim.heading - h0), 0.0, atol=1e-12)
    assert sim.config.forward_speed_mps == pytest.approx(0.01)  # docs/SOURCES.md: ~1 cm/s


def _forward_spread(tau_s):
    # 2000 one-robot swarms: robots can never collide.
    sim = make_sim(n_swarms=2000, n_robots=1, seed=1, motion_noise_tau_s=tau_s)
    speeds, turns = [], []
    for _ in range(10):
        p0, h0 = sim.pos.copy(), sim.heading.copy()
        sim.step(actions(sim, Motion.FORWARD))
        d = sim.pos - p0
        speeds.append(np.hypot(d[..., 0], d[..., 1]) / sim.config.dt_s)
        turns.append(wrap(sim.heading - h0))
    return np.concatenate(speeds).ravel(), np.concatenate(turns).ravel()


@pytest.mark.parametrize("tau_s", [0.1, 1.0, 3.0])
def test_forward_speed_with_default_noise_is_about_1_cm_per_s(tau_s):
    speeds, turns = _forward_spread(tau_s)
    assert speeds.mean() == pytest.approx(0.01, rel=0.03)
    # robots differ and the legs are noisy: speeds spread, headings drift while moving
    assert speeds.std() > 0.0008
    assert turns.std() > 0.05
    assert abs(turns.mean()) < 0.02  # no systematic drift to one side


def test_leg_noise_redrawn_every_tick_averages_within_the_step():
    """Ten independent draws per second (the fork's 0.1 s tick) turn a robot's heading less in
    one second than one draw held for the whole second: by about sqrt(10) for the noise part."""
    _, turns_sub = _forward_spread(0.1)
    _, turns_step = _forward_spread(1.0)
    assert turns_sub.std() < 0.75 * turns_step.std()


@pytest.mark.parametrize(("motion", "sign"), [(Motion.LEFT, +1), (Motion.RIGHT, -1)])
def test_turn_rate_and_pivot_about_the_stopped_leg(motion, sign):
    sim = make_sim(n_robots=5, **QUIET)
    spread_out(sim)
    half = sim.config.wheelbase_m / 2
    start_pos, start_heading = sim.pos.copy(), sim.heading.copy()

    def stopped_leg(pos, heading):
        # LEFT pivots about the left leg (to the left of the heading), RIGHT about the right.
        side = heading + sign * np.pi / 2
        return pos + half * np.stack([np.cos(side), np.sin(side)], axis=-1)

    pivot = stopped_leg(sim.pos, sim.heading)
    for _ in range(8):
        h0 = sim.heading.copy()
        sim.step(actions(sim, motion))
        dh = wrap(sim.heading - h0)
        # LEFT = counter-clockwise (+), RIGHT = clockwise (-), 45 deg per 1 s step
        np.testing.assert_allclose(dh, sign * math.radians(45.0), atol=1e-12)
        np.testing.assert_allclose(np.degrees(dh) / sim.config.dt_s,
                                   sign * sim.config.turn_rate_degps, atol=1e-9)
        # the stopped leg does not move; the centre stays wheelbase/2 from it
        np.testing.assert_allclose(stopped_leg(sim.pos, sim.heading), pivot, atol=1e-12)
        r = np.hypot(*(sim.pos - pivot).transpose(2, 0, 1))
        np.testing.assert_allclose(r, half, atol=1e-12)
    # eight 45 deg turns: a full circle, back where it started
    np.testing.assert_allclose(sim.pos, start_pos, atol=1e-12)
    np.testing.assert_allclose(wrap(sim.heading - start_heading), 0.0, atol=1e-11)


@pytest.mark.parametrize(("motion", "sign"), [(Motion.LEFT, +1), (Motion.RIGHT, -1)])
def test_turn_rate_with_default_noise_is_about_45_deg_per_s(motion, sign):
    sim = make_sim(n_swarms=2000, n_robots=1, seed=2)
    turns = []
    for _ in range(5):
        h0 = sim.heading.copy()
        sim.step(actions(sim, motion))
        turns.append(wrap(sim.heading - h0))
    rate = np.degrees(np.concatenate(turns).ravel()) / sim.config.dt_s
    assert sign * rate.mean() == pytest.approx(45.0, rel=0.03)
    assert np.all(sign * rate > 0)  # a pivot never turns the wrong way


def test_stop_does_not_move_an_isolated_robot():
    sim = make_sim(n_robots=5, seed=3)  # default calibration spread and motion noise
    spread_out(sim)
    p0, h0 = sim.pos.copy(), sim.heading.copy()
    for _ in range(20):
        sim.step(actions(sim, Motion.STOP))
    assert np.array_equal(sim.pos, p0)
    np.testing.assert_allclose(wrap(sim.heading - h0), 0.0, atol=1e-12)


# --------------------------------------------------------------------------- contacts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_overlap_right_after_reset(seed):
    sim = make_sim(n_swarms=10, n_robots=40, seed=seed)
    assert min_centre_distance(sim) >= 2 * sim.config.radius_m - 1e-7


def test_no_overlap_when_driven_towards_each_other():
    sim = make_sim(n_robots=40, seed=4)
    diameter = 2 * sim.config.radius_m
    worst = min_centre_distance(sim)
    for _ in range(200):
        centre = sim.pos.mean(axis=1, keepdims=True)
        to_centre = centre - sim.pos
        sim.heading[:] = np.arctan2(to_centre[..., 1], to_centre[..., 0])
        sim.step(actions(sim, Motion.FORWARD))
        worst = min(worst, min_centre_distance(sim))
    # they really pressed together: the patch is jammed near contact
    assert worst < diameter + 1e-4
    assert worst >= diameter - 1e-7, f"bodies overlap by {diameter - worst:.3g} m"


def test_no_overlap_with_random_actions_in_a_dense_patch():
    sim = make_sim(n_robots=40, seed=5)
    rng = np.random.default_rng(5)
    diameter = 2 * sim.config.radius_m
    worst = min_centre_distance(sim)
    for _ in range(300):
        sim.step(random_actions(sim, rng))
        worst = min(worst, min_centre_distance(sim))
    assert worst >= diameter - 1e-7, f"bodies overlap by {diameter - worst:.3g} m"


def test_no_overlap_after_reset_with_tight_start_patch():
    # init_spacing_m == 2 * radius_m is allowed by SwarmConfig; the jitter makes the start
    # positions overlap and reset() must push them apart.
    sim = make_sim(n_swarms=5, n_robots=40, seed=6, init_spacing_m=0.033)
    worst = min_centre_distance(sim)
    assert worst >= 2 * sim.config.radius_m - 1e-7, f"bodies overlap by {0.033 - worst:.3g} m"


# --------------------------------------------------------------------------- communication


def test_range_cut_off():
    sim = make_sim(n_robots=3, p_success=1.0, seed=7)
    sim.pos[0] = [[0.0, 0.0], [0.099, 0.0], [-0.101, 0.0]]
    for _ in range(50):
        sim.step(actions(sim, Motion.STOP))
        assert sim.heard_count[0].tolist() == [1, 1, 0]
        assert sim.nb_mask[0, :, 0].tolist() == [True, True, False]
        assert not sim.nb_mask[0, :, 1:].any()
        i, j = sim.swarm_links(0)
        assert sorted(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 1)]
        # distance estimate of the 99 mm neighbour: 99 mm plus ~2 mm noise
        assert abs(sim.nb_dist_mm[0, 0, 0] - 99.0) < 12.0


def _pairs_at(sim: SwarmSim, separation_m: float) -> None:
    """Robots 2k and 2k+1 ``separation_m`` apart, pairs 0.5 m from each other."""
    n = sim.n_robots
    centres = np.stack([np.arange(n // 2) * 0.5, np.zeros(n // 2)], axis=-1)
    pos = np.repeat(centres, 2, axis=0)
    pos[1::2, 0] += separation_m
    sim.pos[:] = pos[None]


def test_distance_noise_statistics():
    sim = make_sim(n_robots=40, p_success=1.0, seed=8)
    _pairs_at(sim, 0.060)
    errors = []
    for _ in range(500):
        sim.step(actions(sim, Motion.STOP))
        assert np.all(sim.heard_count == 1)
        errors.append(sim.nb_dist_mm[..., 0] - 60.0)
    errors = np.concatenate(errors).ravel()
    assert errors.size == 20000
    assert abs(errors.mean()) < 0.07  # 5 standard errors of the mean
    assert errors.std() == pytest.approx(sim.config.distance_noise_mm, rel=0.03)
    assert sim.config.distance_noise_mm == pytest.approx(2.0)  # docs/SOURCES.md: +-2 mm


def test_distance_never_below_touching():
    sim = make_sim(n_robots=40, p_success=1.0, seed=9)
    _pairs_at(sim, 0.033 + 1e-9)  # touching
    reported = []
    for _ in range(300):
        sim.step(actions(sim, Motion.STOP))
        reported.append(sim.nb_dist_mm[..., 0])
    reported = np.concatenate(reported).ravel()
    assert reported.min() >= sim.config.min_distance_mm == 33.0
    # about half of the noisy readings fall below 33 mm and are reported as 33 mm (the
    # fraction varies with the seed's layout by +-0.05; seeds 9-13 give 0.425-0.525)
    assert np.mean(reported == 33.0) == pytest.approx(0.5, abs=0.1)


@pytest.mark.parametrize(("p_success", "dt_s"), [(0.5, 1.0), (0.8, 1.0), (0.5, 0.5),
                                                 (0.8, 0.1)])
def test_message_loss_rate(p_success, dt_s):
    """Two broadcasts a second at every dt_s: P(heard in a step) = 1 - (1 - p) ** (2 dt)."""
    sim = make_sim(n_robots=40, p_success=p_success, dt_s=dt_s, seed=10)
    k = np.arange(40)
    sim.pos[0] = np.stack([k % 8, k // 8], axis=-1) * 0.06  # in range: 60 mm and 85 mm
    m = 2.0 * dt_s  # broadcasts per step, a fraction below 0.5 s
    expected = 1.0 - (1.0 - p_success) ** m
    assert sim.config.messages_per_step == m
    assert sim.config.p_heard == pytest.approx(expected)
    heard = trials = 0
    for _ in range(200):
        sim.step(actions(sim, Motion.STOP))
        heard += int(sim.heard_count.sum())
        trials += 2 * sim.links.n
    assert sim.links.n == 7 * 5 + 8 * 4 + 2 * 7 * 4  # the grid's links did not change
    rate = heard / trials
    sigma = math.sqrt(expected * (1 - expected) / trials)
    assert abs(rate - expected) < 5 * sigma, (rate, expected, sigma)


def test_neighbour_tables_nearest_first_and_at_most_k():
    k = 3
    sim = make_sim(n_robots=40, max_neighbours=k, seed=11)
    rng = np.random.default_rng(11)
    for _ in range(20):
        sim.step(random_actions(sim, rng))
        mask, dist = sim.nb_mask, sim.nb_dist_mm
        assert mask.shape == dist.shape == (1, 40, k)
        assert np.array_equal(mask.sum(-1), np.minimum(sim.heard_count, k))
        assert not np.any(mask[..., 1:] & ~mask[..., :-1])  # filled slots come first
        both = mask[..., 1:] & mask[..., :-1]
        assert np.all(np.diff(dist, axis=-1)[both] >= 0)  # nearest first
        assert np.all(dist[~mask] == 0) and np.all(sim.nb_estimate[~mask] == 0)
    assert sim.heard_count.max() > k  # the cap was exercised


def test_neighbour_tables_list_the_k_nearest_true_distances():
    k = 4
    sim = make_sim(n_robots=40, max_neighbours=k, seed=12, p_success=1.0, distance_noise_mm=0.0)
    rng = np.random.default_rng(12)
    for _ in range(10):
        sim.step(random_actions(sim, rng))
        d, near = in_range_table(sim.pos[0], sim.config.r_comm_m)
        for i in range(40):
            true = np.sort(d[i, near[i]])[:k] * 1000.0
            true = np.maximum(true, 33.0)
            got = sim.nb_dist_mm[0, i][sim.nb_mask[0, i]]
            np.testing.assert_allclose(got, true, atol=1e-9)
            assert sim.heard_count[0, i] == near[i].sum()


def test_heard_count_and_sum_match_tables_when_fewer_than_k():
    sim = make_sim(n_robots=40, max_neighbours=40, seed=13)  # default p_success = 0.8
    rng = np.random.default_rng(13)
    for _ in range(30):
        sim.step(random_actions(sim, rng))
        assert np.array_equal(sim.heard_count, sim.nb_mask.sum(-1))
        np.testing.assert_allclose(
            sim.heard_sum, np.where(sim.nb_mask, sim.nb_estimate, 0.0).sum(-1), rtol=1e-12
        )


def test_messages_carry_current_estimate_and_signal():
    sim = make_sim(n_robots=40, max_neighbours=40, seed=14, p_success=1.0)
    rng = np.random.default_rng(14)
    for _ in range(5):
        signal = rng.integers(0, sim.config.n_signals, size=(1, 40))
        sim.step(actions(sim, Motion.FORWARD, Update.SAMPLE_RESTART, signal))
        _, near = in_range_table(sim.pos[0], sim.config.r_comm_m)
        for i in range(40):
            m = sim.nb_mask[0, i]
            np.testing.assert_array_equal(np.sort(sim.nb_estimate[0, i][m]),
                                          np.sort(sim.estimate[0][near[i]]))
            np.testing.assert_array_equal(np.sort(sim.nb_signal[0, i][m]),
                                          np.sort(signal[0][near[i]]))


# --------------------------------------------------------------------------- estimates


def test_every_update_rule_matches_its_docstring():
    sim = make_sim(n_robots=12, alpha=0.01, neighbour_memory=0.01,
                   firmware_neighbour_weight=0.6)
    # robots 0..5: heard n = 2 neighbours with sum 500; robots 6..11: heard nobody
    sim.light[:] = 200.0
    sim.estimate[:] = 100.0
    sim.sample_count[:] = 3
    sim.inbox.count[:] = [[2] * 6 + [0] * 6]
    sim.inbox.total[:] = [[500.0] * 6 + [0.0] * 6]
    rule = np.array([list(range(N_UPDATES)) * 2])
    sim._update_estimates(rule)
    expected = [
        100.0,  # HOLD
        200.0,  # SAMPLE_RESTART: z = s
        125.0,  # SAMPLE_MEAN: count 4, 100 + (200 - 100) / 4
        232.0,  # EQ1: 0.01 * 100 + 0.99 / 3 * (200 + 500)
        248.5,  # NEIGHBOURS: 0.01 * 100 + 0.99 * 250
        229.0,  # FIRMWARE_MIX: 0.01 * 100 + 0.6 * 250 + 0.39 * 200
        100.0,  # HOLD, nobody heard
        200.0,  # SAMPLE_RESTART
        125.0,  # SAMPLE_MEAN
        199.0,  # EQ1 with n = 0: 0.01 * 100 + 0.99 * 200
        100.0,  # NEIGHBOURS, nobody heard: hold
        199.0,  # FIRMWARE_MIX, nobody heard: 0.01 * 100 + 0.99 * 200
    ]
    np.testing.assert_allclose(sim.estimate[0], expected, rtol=1e-12)
    np.testing.assert_array_equal(sim.sample_count[0], [3, 1, 4, 3, 3, 3] * 2)


def test_firmware_mix_with_full_neighbour_weight_is_neighbours():
    sim = make_sim(n_robots=4, neighbour_memory=0.2, firmware_neighbour_weight=0.8)
    sim.light[:] = [[10.0, 20.0, 30.0, 40.0]]
    sim.estimate[:] = [[500.0, 600.0, 700.0, 800.0]]
    sim.inbox.count[:] = [[1, 2, 3, 4]]
    sim.inbox.total[:] = [[100.0, 300.0, 900.0, 1000.0]]
    a = sim.estimate.copy()
    sim._update_estimates(np.full((1, 4), Update.NEIGHBOURS))
    neighbours = sim.estimate.copy()
    sim.estimate[:] = a
    sim.inbox.count[:] = [[1, 2, 3, 4]]  # the update emptied the inbox
    sim.inbox.total[:] = [[100.0, 300.0, 900.0, 1000.0]]
    sim._update_estimates(np.full((1, 4), Update.FIRMWARE_MIX))
    np.testing.assert_allclose(sim.estimate, neighbours, rtol=1e-12)
    # 0.2 * z + 0.8 * mean_j z_j
    np.testing.assert_allclose(neighbours[0], [180.0, 240.0, 380.0, 360.0], rtol=1e-12)


def test_running_mean_of_own_samples():
    sim = make_sim(n_robots=1)
    samples = [300.0, 100.0, 500.0, 700.0]
    sim.light[:] = samples[0]
    sim._update_estimates(np.array([[Update.SAMPLE_RESTART]]))
    for s in samples[1:]:
        sim.light[:] = s
        sim._update_estimates(np.array([[Update.SAMPLE_MEAN]]))
    assert sim.estimate[0, 0] == pytest.approx(np.mean(samples), rel=1e-12)
    assert sim.sample_count[0, 0] == 4


def test_step_updates_with_what_the_robot_observed():
    sim = make_sim(n_robots=40, seed=15)
    z, s = sim.estimate.copy(), sim.light.copy()
    n, total = sim.inbox.count.copy(), sim.inbox.total.copy()
    assert n.sum() > 0
    # what it averages: the senders heard, at most MAX_SENDERS of them (the start patch has more)
    np.testing.assert_array_equal(n, np.minimum(sim.heard_count, MAX_SENDERS))
    assert (sim.heard_count > MAX_SENDERS).any()
    sim.step(actions(sim, Motion.STOP, Update.EQ1))
    a = sim.config.alpha
    np.testing.assert_allclose(sim.estimate, a * z + (1 - a) * (s + total) / (1 + n), rtol=1e-12)


def test_light_reading_is_field_plus_small_noise():
    sim = make_sim(n_robots=40, seed=16)
    errors, prev_ok = [], True
    for _ in range(100):
        before = sim.light.copy()
        sim.step(actions(sim, Motion.STOP))
        prev_ok &= np.array_equal(sim.light_prev, before)
        errors.append(sim.light - sim.true_field())
    errors = np.concatenate(errors).ravel()
    assert prev_ok
    assert abs(errors.mean()) < 0.1
    assert errors.std() == pytest.approx(sim.config.light_noise, rel=0.05)
    assert np.all((sim.light >= 0) & (sim.light <= LIGHT_MAX))


# --------------------------------------------------------------------------- determinism


def _run(seed: int, steps: int) -> list[np.ndarray]:
    sim = make_sim(n_robots=40, seed=seed)
    rng = np.random.default_rng(1234)
    for _ in range(steps):
        sim.step(random_actions(sim, rng))
    return [sim.pos, sim.heading, sim.estimate, sim.nb_dist_mm, sim.light]


def test_same_seed_is_bit_for_bit_identical():
    a, b = _run(21, 1000), _run(21, 1000)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)


def test_different_seeds_differ():
    a, b = _run(21, 50), _run(22, 50)
    assert not np.array_equal(a[0], b[0])
    assert not np.array_equal(a[1], b[1])
    assert not np.array_equal(a[2], b[2])


def test_reset_with_same_seed_restarts_identically():
    sim = make_sim(n_robots=40, seed=23)
    first = snapshot(sim)
    sim.step(actions(sim, Motion.FORWARD))
    sim.reset(seed=23)
    for name, value in first.items():
        assert np.array_equal(getattr(sim, name), value), name


def test_long_random_run_stays_finite():
    sim = make_sim(n_robots=40, seed=24)
    rng = np.random.default_rng(24)
    arrays = ("pos", "heading", "estimate", "light", "heard_sum", "nb_dist_mm", "nb_estimate")
    for _ in range(10_000):
        sim.step(random_actions(sim, rng))
        for name in arrays:
            assert np.all(np.isfinite(getattr(sim, name))), name
    assert np.hypot(sim.pos[0, :, 0], sim.pos[0, :, 1]).max() > 0.5  # they wandered off
    assert np.all((sim.estimate >= 0) & (sim.estimate <= LIGHT_MAX))
    assert np.all((sim.heading >= -np.pi) & (sim.heading < np.pi))
    assert int(sim.steps[0]) == 10_000
    assert float(sim.time_s[0]) == pytest.approx(10_000.0)


# --------------------------------------------------------------------------- batching


def test_batch_shapes():
    b, n, k = 3, 40, 8
    sim = make_sim(n_swarms=b, n_robots=n, max_neighbours=k, seed=25)
    rng = np.random.default_rng(25)
    for _ in range(5):
        sim.step(random_actions(sim, rng))
    shapes = {
        "pos": (b, n, 2), "heading": (b, n), "leg_gain": (b, n, 2), "estimate": (b, n),
        "sample_count": (b, n), "signal": (b, n), "light": (b, n), "light_prev": (b, n),
        "last_action": (b, n, 3), "steps": (b,), "heard_count": (b, n), "heard_sum": (b, n),
        "nb_mask": (b, n, k), "nb_dist_mm": (b, n, k), "nb_estimate": (b, n, k),
        "nb_signal": (b, n, k),
    }
    for name, shape in shapes.items():
        assert getattr(sim, name).shape == shape, name
    assert sim.time_s.shape == (b,) and np.all(sim.time_s == 5.0)
    assert sim.true_field().shape == (b, n)
    links = sim.links
    assert np.all(links.i // n == links.j // n)  # links never cross swarms
    total = 0
    for s in range(b):
        i, j = sim.swarm_links(s)
        assert np.all((0 <= i) & (i < j) & (j < n))
        d, near = in_range_table(sim.pos[s], sim.config.r_comm_m)
        assert len(i) == near.sum() // 2
        total += len(i)
    assert total == links.n
    # each swarm started from its own random patch
    assert not np.array_equal(sim.pos[0], sim.pos[1])


def test_coincident_swarms_do_not_interact():
    sim = make_sim(n_swarms=3, n_robots=40, seed=26, **QUIET)
    sim.pos[:] = sim.pos[0]
    sim.heading[:] = sim.heading[0]
    p0 = sim.pos.copy()
    sim.step(actions(sim, Motion.STOP))
    assert np.array_equal(sim.pos, p0)  # no pushes between swarms
    motion = np.random.default_rng(26).integers(0, 4, size=40)
    for _ in range(30):
        sim.step(actions(sim, motion[None].repeat(3, 0)))
    np.testing.assert_allclose(sim.pos[1], sim.pos[0], atol=1e-12)
    np.testing.assert_allclose(sim.pos[2], sim.pos[0], atol=1e-12)


def _stepped_batch() -> SwarmSim:
    sim = make_sim(n_swarms=3, n_robots=40, seed=27)
    rng = np.random.default_rng(27)
    for _ in range(5):
        sim.step(random_actions(sim, rng))
    return sim


def test_partial_reset_reinitialises_only_that_swarm():
    sim = _stepped_batch()
    before = snapshot(sim)
    sim.reset(swarms=[1])
    for name in ("pos", "heading", "leg_gain", "estimate", "sample_count", "signal", "light",
                 "light_prev", "last_action", "steps"):
        now = getattr(sim, name)
        assert np.array_equal(now[[0, 2]], before[name][[0, 2]]), name
    assert sim.steps.tolist() == [5, 0, 5]
    assert np.all(sim.last_action[1] == 0) and np.all(sim.sample_count[1] == 1)
    assert np.array_equal(sim.estimate[1], sim.light[1])
    assert np.array_equal(sim.light_prev[1], sim.light[1])
    assert not np.array_equal(sim.pos[1], before["pos"][1])
    assert not np.array_equal(sim.leg_gain[1], before["leg_gain"][1])
    assert np.hypot(*sim.pos[1].mean(axis=0)) < sim.config.init_spacing_m  # back at centre
    sim.reset(swarms=[])  # nothing to do
    assert sim.steps.tolist() == [5, 0, 5]


def test_partial_reset_keeps_other_swarms_messages():
    # What the other swarms heard (their observations) must not be redrawn by a reset of
    # swarm 1: their next estimate update uses heard_count / heard_sum.
    sim = _stepped_batch()
    before = snapshot(sim)
    sim.reset(swarms=[1])
    for name in ("heard_count", "heard_sum", "nb_mask", "nb_dist_mm", "nb_estimate",
                 "nb_signal"):
        assert np.array_equal(getattr(sim, name)[[0, 2]], before[name][[0, 2]]), name


# --------------------------------------------------------------------------- validation


def _valid(sim: SwarmSim) -> np.ndarray:
    return actions(sim, Motion.FORWARD, Update.EQ1, 1)


BAD_ACTIONS = {
    "shape_last_axis": lambda a: a[..., :2],
    "shape_no_batch": lambda a: a[0],
    "shape_extra_robot": lambda a: np.concatenate([a, a[:, :1]], axis=1),
    "motion_too_big": lambda a: _set(a, 0, 4),
    "update_too_big": lambda a: _set(a, 1, N_UPDATES),
    "signal_too_big": lambda a: _set(a, 2, 4),
    "negative": lambda a: _set(a, 2, -1),
    "nan": lambda a: _set(a.astype(float), 0, np.nan),
    "inf": lambda a: _set(a.astype(float), 1, np.inf),
    "non_integer_float": lambda a: _set(a.astype(float), 0, 1.5),
    "bool_dtype": lambda a: a.astype(bool),
    "string_dtype": lambda a: a.astype(str),
    "object_dtype": lambda a: a.astype(object),
}


def _set(a: np.ndarray, component: int, value) -> np.ndarray:
    a = a.copy()
    a[0, 3, component] = value
    return a


@pytest.mark.parametrize("case", sorted(BAD_ACTIONS))
def test_bad_actions_raise_and_leave_state_unchanged(case):
    sim = make_sim(n_robots=10, seed=28)
    sim.step(_valid(sim))
    bad = BAD_ACTIONS[case](_valid(sim))
    before = snapshot(sim)
    rng_state = sim.rng.bit_generator.state
    with pytest.raises(ValueError):
        sim.check_actions(bad)
    with pytest.raises(ValueError):
        sim.step(bad)
    for name, value in before.items():
        assert np.array_equal(getattr(sim, name), value), name
    assert sim.rng.bit_generator.state == rng_state


def test_integer_valued_floats_and_lists_are_accepted():
    sim = make_sim(n_robots=10, seed=29)
    a = _valid(sim)
    out = sim.check_actions(a.astype(np.float32))
    assert out.dtype == np.int64 and np.array_equal(out, a)
    assert np.array_equal(sim.check_actions(a.tolist()), a)
    assert np.array_equal(sim.check_actions(a.astype(np.uint8)), a)
    top = np.broadcast_to(sim.action_nvec - 1, a.shape)
    assert np.array_equal(sim.check_actions(top), top)  # the largest values are allowed


@pytest.mark.parametrize(
    "kwargs",
    [
        {"config": {"n_robots": 4}},
        {"config": None},
        {"n_swarms": 0},
        {"n_swarms": -2},
        {"n_swarms": 1.5},
        {"n_swarms": "2"},
        {"n_swarms": None},
        {"max_neighbours": 0},
        {"max_neighbours": 2.5},
        {"max_neighbours": "8"},
    ],
)
def test_constructor_errors(kwargs):
    kwargs = {"config": SwarmConfig(n_robots=4), **kwargs}
    with pytest.raises(ValueError):
        SwarmSim(**kwargs)


@pytest.mark.parametrize("kwargs", [{"n_swarms": True}, {"max_neighbours": True}])
def test_constructor_rejects_bools(kwargs):
    # SwarmConfig rejects bools for its integer fields; SwarmSim should be consistent.
    with pytest.raises(ValueError):
        SwarmSim(SwarmConfig(n_robots=4), **kwargs)


def test_constructor_accepts_numpy_integers():
    sim = SwarmSim(SwarmConfig(n_robots=4), n_swarms=np.int64(2), max_neighbours=np.int32(3))
    sim.reset(seed=0)
    assert sim.pos.shape == (2, 4, 2) and sim.nb_mask.shape == (2, 4, 3)


def test_step_validated_skips_the_check_and_matches_step():
    cfg = SwarmConfig(n_robots=12)
    x, y = SwarmSim(cfg, n_swarms=2), SwarmSim(cfg, n_swarms=2)
    x.reset(seed=4)
    y.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(5):
        a = np.stack([rng.integers(0, hi, size=(2, 12)) for hi in x.action_nvec], -1)
        x.step(a)
        y.step(y.check_actions(a), validated=True)
    np.testing.assert_array_equal(x.pos, y.pos)
    np.testing.assert_array_equal(x.estimate, y.estimate)
    y._step_checked(y.check_actions(a))  # the old name, kept for callers not yet switched
    assert y.steps[0] == 6


def test_ground_truth_is_per_swarm():
    sim = SwarmSim(SwarmConfig(n_robots=5), n_swarms=3)
    sim.reset(seed=1)
    z_gt, var = sim.ground_truth()
    assert z_gt.shape == (3,) and var.shape == (3,)
    np.testing.assert_allclose(z_gt, sim.field.z_gt())
    np.testing.assert_allclose(var, sim.field.variance())
