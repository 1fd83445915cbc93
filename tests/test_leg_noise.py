"""The leg-noise correlation time ``motion_noise_tau_s`` (issue 17): which physics ticks redraw
the noise, that the noise a robot sees does not depend on ``dt_s``, that it persists across
control steps and restarts with each swarm's reset, and that both backends agree."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from kilo_env import backend as kb
from kilo_env import motion
from kilo_env.actions import Motion
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim

BACKENDS = ["numpy"] + (["numba"] if kb.HAVE_NUMBA else [])

# (dt_s, substeps, tau_s, ticks between redraws): the rounding to whole ticks, halves up
SCHEDULES = [
    (1.0, 10, 1.0, 10),  # the default: one redraw at the start of every step
    (0.5, 10, 1.0, 20),  # every other step
    (0.25, 10, 1.0, 40),  # every fourth step
    (1.0, 10, 0.1, 1),  # every tick (the authors' fork)
    (1.0, 10, 0.01, 1),  # shorter than a tick: every tick
    (1.0, 10, 2.5, 25),  # not a multiple of dt_s: mid-step redraws
    (1.0, 10, 0.35, 4),  # 3.5 ticks: rounds up
    (0.3, 4, 1.0, 13),  # 13.33 ticks
    (1.0, 3, 0.5, 2),  # 1.5 ticks: rounds up, so 2 redraws in some steps, 1 in others
]


def redraw_ticks(steps_since_reset: int, substeps: int, ticks: int) -> list[int]:
    """The expected redraws of one step, as tick offsets in it: ticks ``t`` since the reset
    with ``t % ticks == 0`` (written out independently of ``motion.redraw_slots``)."""
    first = steps_since_reset * substeps
    return [t - first for t in range(first, first + substeps) if t % ticks == 0]


def noisy_sim(backend: str, n_swarms: int = 3, n_robots: int = 4, **cfg) -> SwarmSim:
    sim = SwarmSim(SwarmConfig(n_robots=n_robots, **cfg), n_swarms=n_swarms, backend=backend)
    sim.reset(seed=3)
    return sim


def stop(sim: SwarmSim) -> np.ndarray:
    return np.zeros((sim.n_swarms, sim.n_robots, 3), dtype=np.int64)


@pytest.mark.parametrize(("dt", "substeps", "tau", "ticks"), SCHEDULES)
def test_tau_is_rounded_to_whole_ticks(dt, substeps, tau, ticks):
    cfg = SwarmConfig(dt_s=dt, substeps=substeps, motion_noise_tau_s=tau)
    assert cfg.motion_noise_ticks == ticks
    assert motion.noise_draws(cfg) == -(-substeps // ticks)


@pytest.mark.parametrize(("dt", "substeps", "tau", "ticks"), SCHEDULES)
def test_redraw_slots_follow_the_tick_schedule(dt, substeps, tau, ticks):
    cfg = SwarmConfig(dt_s=dt, substeps=substeps, motion_noise_tau_s=tau)
    steps = np.arange(60)  # 60 swarms, each at a different time since its reset
    slots = motion.redraw_slots(cfg, steps)
    assert slots.shape == (60, substeps)
    for s in steps:
        want = redraw_ticks(int(s), substeps, ticks)
        assert np.flatnonzero(slots[s] >= 0).tolist() == want
        assert slots[s][slots[s] >= 0].tolist() == list(range(len(want)))  # in tick order
        assert len(want) <= motion.noise_draws(cfg)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("dt", "substeps", "tau", "ticks"), SCHEDULES)
def test_the_sim_redraws_from_this_steps_candidates_as_scheduled(backend, dt, substeps, tau,
                                                                 ticks):
    """After each step every swarm holds the candidate of its last redraw in the step (drawn
    first, in the documented order), or its old noise if it had none; a partial reset
    restarts its swarm's schedule."""
    sim = noisy_sim(backend, dt_s=dt, substeps=substeps, motion_noise_tau_s=tau)
    a = 0.5  # the default motion_noise
    for step in range(12):
        if step == 5:
            sim.reset(swarms=[1])
        if step == 8:
            sim.reset(swarms=np.array([True, False, True]))
        since = sim.steps.copy()
        before = sim.leg_noise.copy()
        rng = copy.deepcopy(sim.rng)
        cand = rng.uniform(-a, a, size=(3, sim.n_robots, motion.noise_draws(sim.config), 2))
        sim.step(stop(sim))
        for s in range(3):
            n_redraws = len(redraw_ticks(int(since[s]), substeps, ticks))
            want = cand[s, :, n_redraws - 1] if n_redraws else before[s]
            assert np.array_equal(sim.leg_noise[s], want), (step, s)
    assert sim.steps.tolist() == [4, 7, 4]


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_noise_persists_across_steps_and_restarts_at_reset(backend):
    sim = noisy_sim(backend, dt_s=0.25, motion_noise_tau_s=1.0)  # one redraw per 4 steps
    seen = []
    for _ in range(8):
        sim.step(stop(sim))
        seen.append(sim.leg_noise.copy())
    for k in (1, 2, 3, 5, 6, 7):
        assert np.array_equal(seen[k], seen[k - 1])
    assert not np.array_equal(seen[4], seen[3])
    sim.step(stop(sim))  # step 9 starts the third interval
    held = sim.leg_noise.copy()
    sim.reset(swarms=[2])
    sim.step(stop(sim))  # swarm 2 starts a new interval; the others are mid-interval
    assert np.array_equal(sim.leg_noise[:2], held[:2])
    assert not np.array_equal(sim.leg_noise[2], held[2])


@pytest.mark.parametrize("dt", [1.0, 0.5, 0.25])
def test_the_noise_seen_over_2_s_does_not_depend_on_dt(dt):
    """tau = 1 s: two noise values in 2 s at every dt_s (at 0.25 it was eight)."""
    steps = round(2.0 / dt)
    sim = noisy_sim("numpy", dt_s=dt, motion_noise_tau_s=1.0)
    values = []
    for _ in range(steps):
        sim.step(stop(sim))
        values.append(sim.leg_noise[0, 0, 0])
    assert len(set(values)) == 2
    slots = motion.redraw_slots(sim.config, np.arange(steps))
    assert (slots >= 0).sum() == 2


def _heading_turn_over_2_s(dt: float) -> np.ndarray:
    # 4000 one-robot swarms going straight: only the legs' noise turns them (no calibration).
    sim = SwarmSim(SwarmConfig(n_robots=1, dt_s=dt, calibration_spread=0.0,
                               motion_noise_tau_s=1.0), n_swarms=4000, backend="numpy")
    sim.reset(seed=5)
    h0 = sim.heading.copy()
    for _ in range(round(2.0 / dt)):
        sim.step(np.full((4000, 1, 3), (Motion.FORWARD, 0, 0), dtype=np.int64))
    return np.angle(np.exp(1j * (sim.heading - h0))).ravel()


def test_the_heading_drift_over_2_s_does_not_depend_on_dt():
    """The drift is a sum of one constant turn rate per interval: the same law at every dt_s
    (with a redraw per step its spread fell by half from dt_s = 1 to 0.25)."""
    spread = {dt: _heading_turn_over_2_s(dt).std() for dt in (1.0, 0.5, 0.25)}
    assert spread[0.5] == pytest.approx(spread[1.0], rel=0.06)
    assert spread[0.25] == pytest.approx(spread[1.0], rel=0.06)


@pytest.mark.skipif(not kb.HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize(("dt", "substeps", "tau"), [(1.0, 10, 2.5), (0.25, 10, 0.35),
                                                     (1.0, 3, 0.5), (0.5, 10, 1.0)])
def test_numpy_and_numba_agree_with_partial_resets(dt, substeps, tau):
    sims = [SwarmSim(SwarmConfig(n_robots=25, dt_s=dt, substeps=substeps,
                                 motion_noise_tau_s=tau), n_swarms=3, backend=b)
            for b in ("numpy", "numba")]
    rng = np.random.default_rng(2)
    for s in sims:
        s.reset(seed=9)
    for t in range(30):
        a = np.stack([rng.integers(0, 4, (3, 25)), rng.integers(0, 6, (3, 25)),
                      rng.integers(0, 4, (3, 25))], -1)
        for s in sims:
            if t in (7, 19):
                s.reset(swarms=[t % 3])
            s.step(a)
    for name in ("pos", "heading", "leg_noise", "estimate", "nb_dist_mm"):
        assert np.array_equal(getattr(sims[0], name), getattr(sims[1], name)), name


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), 1e6, "1", True, None])
def test_bad_tau_is_rejected_by_name(bad):
    with pytest.raises(ValueError, match="^motion_noise_tau_s must be"):
        SwarmConfig(motion_noise_tau_s=bad)
