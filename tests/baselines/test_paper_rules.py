"""Unit tests of the paper controller's rules on hand-built observation rows."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.actions import Motion, Update
from kilo_env.baselines import PaperController, PaperParams, Phase, Signal
from kilo_env.baselines.motion import CBPT

M, U, S = 0, 1, 2  # action columns
D, W, SH = int(Signal.DISPERSING), int(Signal.WAITING), int(Signal.SHARING)


def controller(n: int, seed: int = 0, variant: str = "text", **params) -> PaperController:
    """The rules of the paper's text unless ``variant="firmware"`` (the default controller)."""
    c = PaperController(PaperParams(variant=variant, **params))
    c.reset(seed, n)
    return c


def far_sharing(light=600.0, estimate=500.0):
    """A row whose only neighbour is 80 mm away and sharing."""
    return {"light": light, "estimate": estimate, "neighbours": [(80.0, 500.0, SH)]}


def to_phototaxis(c: PaperController, obs_builder, n: int, **row) -> int:
    """Feed far, sharing neighbours until every robot is in phototaxis; returns steps."""
    obs = obs_builder([far_sharing(**row)] * n)
    for t in range(1, 400):
        c.act(obs)
        if (c.phase == Phase.PHOTOTAXIS).all():
            return t
    raise AssertionError(f"not in phototaxis after 400 steps: {c.phase_counts()}")


# ---------------------------------------------------------------- dispersion
def test_no_neighbour_stops_and_keeps_phase(obs_builder):
    c = controller(5)
    obs = obs_builder([{"light": 900.0}] * 5)
    for _ in range(3):
        a = c.act(obs)
        assert (a[:, M] == Motion.STOP).all()
        assert (a[:, S] == D).all()
        assert (a[:, U] == Update.SAMPLE_RESTART).all()  # estimate tracks the sample
        assert (c.phase == Phase.DISPERSING).all()


def test_close_nearest_neighbour_makes_a_random_walk_step(obs_builder):
    n = 4000
    c = controller(n, seed=1)
    obs = obs_builder([{"neighbours": [(40.0, 500.0, D), (90.0, 500.0, W)]}] * n)
    a = c.act(obs)
    assert (a[:, S] == D).all()
    assert (c.phase == Phase.DISPERSING).all()
    freq = np.bincount(a[:, M], minlength=4) / n
    assert freq[Motion.STOP] == 0.0
    np.testing.assert_allclose(freq[1:], [0.5, 0.25, 0.25], atol=0.03)


def test_far_nearest_neighbour_stops_and_waits(obs_builder):
    c = controller(3)
    a = c.act(obs_builder([{"neighbours": [(80.0, 500.0, D)]}] * 3))
    assert (a[:, M] == Motion.STOP).all()
    assert (a[:, S] == W).all()
    assert (c.phase == Phase.WAITING).all()


def test_threshold_is_60_mm(obs_builder):
    c = controller(2, seed=3)
    a = c.act(obs_builder([{"neighbours": [(59.0, 500.0, D)]},
                           {"neighbours": [(61.0, 500.0, D)]}]))
    assert c.phase.tolist() == [Phase.DISPERSING, Phase.WAITING]
    assert a[1, M] == Motion.STOP


def test_waiting_robot_with_dispersing_neighbour_keeps_waiting(obs_builder):
    c = controller(2)
    far_dispersing = obs_builder([{"neighbours": [(80.0, 500.0, D), (95.0, 500.0, W)]}] * 2)
    for _ in range(5):
        a = c.act(far_dispersing)
        assert (a[:, M] == Motion.STOP).all()
        assert (a[:, S] == W).all()
        assert (c.phase == Phase.WAITING).all()
    # the neighbour stops dispersing: consensus starts with the first own sample
    a = c.act(obs_builder([{"neighbours": [(80.0, 500.0, W)]}] * 2))
    assert (c.phase == Phase.INIT_SAMPLES).all()
    assert (a[:, S] == SH).all()
    assert (a[:, U] == Update.SAMPLE_RESTART).all()
    assert (a[:, M] == Motion.STOP).all()


def test_waiting_robot_too_close_goes_back_to_dispersing(obs_builder):
    c = controller(1)
    c.act(obs_builder([{"neighbours": [(80.0, 500.0, D)]}]))
    assert c.phase[0] == Phase.WAITING
    a = c.act(obs_builder([{"neighbours": [(45.0, 500.0, D)]}]))
    assert c.phase[0] == Phase.DISPERSING
    assert a[0, S] == D


@pytest.mark.parametrize("rule", ["nearest", "last"])
def test_distance_rule(obs_builder, rule):
    n = 4000
    c = controller(n, seed=2, distance_rule=rule)
    obs = obs_builder([{"neighbours": [(40.0, 0, W), (80.0, 0, W), (85.0, 0, W),
                                       (90.0, 0, W)]}] * n)
    c.act(obs)
    moving = (c.phase == Phase.DISPERSING).mean()
    if rule == "nearest":
        assert moving == 1.0
    else:  # one of the four heard neighbours, uniformly: 1/4 are closer than 60 mm
        assert abs(moving - 0.25) < 0.03


# ---------------------------------------------------------------- consensus
@pytest.mark.parametrize("weights", ["paper", "firmware"])
def test_consensus_schedule(obs_builder, weights):
    c = controller(3, weights=weights)
    obs = obs_builder([far_sharing()] * 3)
    c.act(obs)  # DISPERSING -> WAITING
    updates, phases = [], []
    for _ in range(20 + 124 + 10):
        a = c.act(obs)
        assert (a[:, U:] == a[0, U:]).all()  # identical rows -> identical updates and signals
        assert (a[:, M] == Motion.STOP).all() or phases[-1] == Phase.PHOTOTAXIS
        updates.append(int(a[0, U]))
        phases.append(int(c.phase[0]))
    init = updates[:20]
    assert init == [Update.SAMPLE_RESTART] + [Update.SAMPLE_MEAN] * 19
    cons = updates[20:144]  # 100 iterations in 124 steps: 4 of every 5 (1.25 s each)
    iterations = [u for u in cons if u != Update.HOLD]
    assert len(iterations) == 100
    assert [i for i, u in enumerate(cons) if u == Update.HOLD] == list(range(4, 124, 5))
    if weights == "paper":
        assert set(iterations) == {Update.EQ1}
    else:
        assert iterations == [Update.FIRMWARE_MIX] * 19 + [Update.NEIGHBOURS] * 81
    assert phases[143] == Phase.PHOTOTAXIS and phases[142] == Phase.CONSENSUS
    photo = updates[144:]
    assert set(photo) == {Update.NEIGHBOURS, Update.HOLD}
    assert photo.count(Update.NEIGHBOURS) == 8  # 4 of every 5 steps


def test_dispersing_neighbour_pauses_consensus_which_then_resumes(obs_builder):
    c = controller(1)
    calm = obs_builder([far_sharing()])
    c.act(calm)
    for _ in range(20 + 10):
        c.act(calm)
    assert c.phase[0] == Phase.CONSENSUS
    done = int(c.iterations[0])
    assert done == 8
    disturbed = obs_builder([{"neighbours": [(80.0, 500.0, SH), (90.0, 500.0, D)]}])
    for _ in range(7):
        a = c.act(disturbed)
        assert c.phase[0] == Phase.WAITING
        assert a[0, U] == Update.HOLD and a[0, S] == W and a[0, M] == Motion.STOP
    assert c.iterations[0] == done
    steps = 0
    while c.phase[0] != Phase.PHOTOTAXIS:
        c.act(calm)
        steps += 1
    assert c.iterations[0] == 100
    assert steps <= 92 * 1.25 + 1  # resumed (92 iterations left), not restarted (125 steps)


def test_moving_again_restarts_consensus(obs_builder):
    c = controller(1)
    calm = obs_builder([far_sharing()])
    for _ in range(1 + 25):
        c.act(calm)
    assert c.phase[0] == Phase.CONSENSUS
    c.act(obs_builder([{"neighbours": [(80.0, 500.0, D)]}]))  # pause
    c.act(obs_builder([{"neighbours": [(40.0, 500.0, D)]}]))  # too close: disperse
    assert c.phase[0] == Phase.DISPERSING
    assert c.samples_taken[0] == 0 and c.iterations[0] == 0


# ---------------------------------------------------------------- phototaxis (CBPT)
def test_cbpt_stop_band(obs_builder):
    c = controller(2)
    to_phototaxis(c, obs_builder, 2)
    a = c.act(obs_builder([far_sharing(light=530.0, estimate=500.0),
                           far_sharing(light=560.0, estimate=500.0)]))
    assert a[0, M] == Motion.STOP  # error 30 < 50
    assert a[1, M] == Motion.FORWARD  # error 60, no light change
    assert (a[:, S] == SH).all()


def test_cbpt_error_rose_turns_right_two_steps_then_forward(obs_builder):
    c = controller(1)
    to_phototaxis(c, obs_builder, 1, light=600.0, estimate=500.0)
    assert c.act(obs_builder([far_sharing(600.0)]))[0, M] == Motion.FORWARD  # remembers 600
    # the light rose by 30 (> 20): the error rose from 100 to 130 -> turn right
    brighter = obs_builder([far_sharing(630.0)])
    motions = [int(c.act(brighter)[0, M]) for _ in range(4)]
    assert motions == [Motion.RIGHT, Motion.RIGHT, Motion.FORWARD, Motion.FORWARD]


def test_cbpt_error_fell_goes_forward(obs_builder):
    c = controller(1)
    to_phototaxis(c, obs_builder, 1, light=600.0, estimate=500.0)
    c.act(obs_builder([far_sharing(600.0)]))
    a = c.act(obs_builder([far_sharing(570.0)]))  # error 100 -> 70
    assert a[0, M] == Motion.FORWARD
    a = c.act(obs_builder([far_sharing(600.0)]))  # back up: error 70 -> 100
    assert a[0, M] == Motion.RIGHT


@pytest.mark.parametrize("dt_s", [1.0, 0.5, 0.1])
@pytest.mark.parametrize("variant", ["text", "firmware"])
def test_cbpt_random_turn_after_the_lost_time_whatever_the_step(dt_s, variant):
    """Text: 8 s of unchanged forward motion (40 bursts of 200 ms), then a ~2 s turn;
    firmware: 41 unchanged decisions of ~0.3 s (12.3 s, on the grain of the step's
    decisions), then the turn. The same times at every control step."""
    n = 4000
    cb = PaperParams(variant=variant, dt_s=dt_s).cbpt()
    cbpt = CBPT(cb, n)
    rng = np.random.default_rng(0)
    everyone = np.ones(n, dtype=bool)
    s, ref = np.full(n, 700.0), np.full(n, 500.0)
    per_decision_s = cb.decision_steps * dt_s
    forward_steps = int(np.ceil(cb.lost_s / per_decision_s - 1e-9)) * cb.decision_steps
    forward_s = forward_steps * dt_s
    assert abs(forward_s - cb.lost_s) <= per_decision_s  # the lost time, in seconds
    for _ in range(forward_steps):  # the first step also remembers s
        m = cbpt.step(everyone, s, ref, rng.random(n))
        assert (m == Motion.FORWARD).all()
    turn = [cbpt.step(everyone, s, ref, rng.random(n)) for _ in range(round(2.0 / dt_s))]
    after = cbpt.step(everyone, s, ref, rng.random(n))
    assert np.isin(turn[0], [Motion.LEFT, Motion.RIGHT]).all()
    for m in turn[1:]:
        np.testing.assert_array_equal(m, turn[0])  # one 2 s turn
    assert (after == Motion.FORWARD).all()  # count restarted
    assert abs((turn[0] == Motion.RIGHT).mean() - 180 / 256) < 0.03


def test_firmware_cbpt_keeps_counting_across_light_changes():
    """The firmware's unchanged count is reset only by the random turn, not by a change."""
    n = 10
    everyone = np.ones(n, dtype=bool)
    ref = np.full(n, 500.0)
    for variant, resets in (("firmware", False), ("text", True)):
        cbpt = CBPT(PaperParams(variant=variant).cbpt(), n)
        cbpt.step(everyone, np.full(n, 700.0), ref, np.zeros(n))
        cbpt.step(everyone, np.full(n, 700.0), ref, np.zeros(n))
        before = cbpt.unchanged_s.copy()
        cbpt.step(everyone, np.full(n, 650.0), ref, np.zeros(n))  # a change, error fell
        assert (before > 0).all()
        assert (cbpt.unchanged_s == 0).all() == resets


def test_phototaxis_holds_estimate_next_to_non_sharing_neighbour(obs_builder):
    c = controller(2)
    to_phototaxis(c, obs_builder, 2, light=600.0, estimate=500.0)
    rows = [{"light": 600.0, "estimate": 500.0,
             "neighbours": [(45.0, 500.0, SH), (50.0, 500.0, D)]}, far_sharing()]
    obs = obs_builder(rows)
    updates = np.array([c.act(obs)[:, U] for _ in range(5)])
    assert (updates[:, 0] == Update.HOLD).all()
    assert (updates[:, 1] == Update.NEIGHBOURS).sum() == 4
    assert (c.phase == Phase.PHOTOTAXIS).all()  # phototaxis is not interrupted


def test_params_validation():
    for bad in ({"threshold_mm": -1.0}, {"distance_rule": "first"}, {"weights": "mine"},
                {"init_samples": 0}, {"turn_s": 0}, {"p_turn_right": 1.5},
                {"consensus_period_s": 0.0}, {"lost_s": -2.5}, {"r_comm_mm": float("nan")},
                {"walk_period_s": 0.0}, {"sample_period_s": float("inf")},
                {"forward_after_turn_s": -0.2}, {"dt_s": 0.0}, {"variant": "robot"},
                {"init_pause_s": -1.0}, {"decision_period_s": 0.0}, {"reentry_restarts": 1},
                {"unchanged_resets": "no"}, {"rise_tolerance": -1.0}):
        with pytest.raises(ValueError):
            PaperParams(**bad)
    p = PaperParams()
    assert p.variant == "firmware"
    assert (p.threshold_mm, p.init_samples, p.consensus_iterations, p.stop_band,
            p.change_threshold, p.turn_s, p.lost_s) == (60.0, 20, 100, 50.0, 20.0, 2.0, 12.3)
    assert (p.distance_rule, p.weights, p.firmware_mix_iterations) == ("last", "firmware", 19)
    assert p.reentry_restarts and p.phototaxis_pauses and not p.unchanged_resets
    cb = p.cbpt()  # at dt_s = 1: 2-step turns, no forward step after (0.45 s), 3-step stops
    assert (cb.turn_steps, cb.forward_after_turn_steps, cb.decision_steps,
            cb.stop_steps) == (2, 0, 1, 3)
    cb = PaperParams(dt_s=0.1).cbpt()  # the same times at dt_s = 0.1
    assert (cb.turn_steps, cb.forward_after_turn_steps, cb.decision_steps,
            cb.stop_steps) == (20, 5, 3, 26)
    t = PaperParams(variant="text")
    assert (t.distance_rule, t.weights, t.lost_s, t.sample_period_s) == ("nearest", "paper",
                                                                         8.0, 1.0)
    assert PaperParams(variant="text", distance_rule="last").distance_rule == "last"
    assert p.p_turn_right == 180 / 256
    with pytest.raises(ValueError):
        PaperController(layout="not a layout")


def test_wrong_observation_shape_is_an_error(obs_builder):
    c = controller(3)
    with pytest.raises(ValueError, match="shape"):
        c.act(obs_builder([far_sharing()] * 2))


# ---------------------------------------------------------------- the firmware variant
def test_firmware_samples_back_to_back_then_pauses(obs_builder):
    for dt_s, sampling_steps in ((1.0, 1), (0.25, 4)):
        c = controller(2, variant="firmware", dt_s=dt_s)
        obs = obs_builder([far_sharing()] * 2)
        c.act(obs)  # DISPERSING -> WAITING
        while True:  # consensus starts at the next dispersion decision (once a second)
            a = c.act(obs)
            if c.phase[0] != Phase.WAITING:
                break
        updates = [int(a[0, U])] + [int(c.act(obs)[0, U]) for _ in range(sampling_steps + 12)]
        assert updates[:sampling_steps] == [Update.SAMPLE_RESTART] + [Update.SAMPLE_MEAN] * (
            sampling_steps - 1)  # 20 samples 50 ms apart: 1 s of sensing
        first = next(i for i, u in enumerate(updates) if u == Update.FIRMWARE_MIX)
        pause_s = (first - sampling_steps + 1) * dt_s
        assert 1.6 <= pause_s < 1.6 + dt_s  # the first iteration 1.6 s after the samples


@pytest.mark.parametrize("variant", ["firmware", "text"])
def test_reentry_restarts_consensus_in_the_firmware(obs_builder, variant):
    c = controller(1, variant=variant)
    far = obs_builder([far_sharing()])
    for _ in range(40):
        c.act(far)
    assert c.phase[0] == Phase.CONSENSUS and c.iterations[0] > 5
    disp = obs_builder([{"neighbours": [(80.0, 500.0, D)]}])
    c.act(disp)
    assert c.phase[0] == Phase.WAITING and c.reentries[0] == 1
    a = c.act(far)
    if variant == "firmware":  # measures afresh
        assert c.iterations[0] == 0 and a[0, U] == Update.SAMPLE_RESTART
    else:  # resumes
        assert c.iterations[0] > 5 and a[0, U] != Update.SAMPLE_RESTART


@pytest.mark.parametrize("variant", ["firmware", "text"])
def test_a_dispersing_neighbour_interrupts_phototaxis_only_in_the_firmware(obs_builder,
                                                                           variant):
    c = controller(1, variant=variant)
    to_phototaxis(c, obs_builder, 1)
    c.act(obs_builder([{"light": 600.0, "neighbours": [(80.0, 500.0, D)]}]))
    assert (c.phase[0] == Phase.WAITING) == (variant == "firmware")


def test_firmware_dispersion_only_freezes_in_consensus(obs_builder):
    c = controller(1, variant="firmware", dispersion_only=True)
    far = obs_builder([far_sharing()])
    for _ in range(200):
        a = c.act(far)
        assert a[0, M] == Motion.STOP
    assert c.phase[0] == Phase.CONSENSUS and c.iterations[0] == 0 and a[0, U] == Update.HOLD
    t = controller(1, variant="text", dispersion_only=True)
    for _ in range(200):
        t.act(far)
    assert t.phase[0] == Phase.WAITING  # the text's rule: never starts consensus
