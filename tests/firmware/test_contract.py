"""The observation contract between the env and the robot (kilo_env.firmware.contract)."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.baselines.paper import PaperParams
from kilo_env.firmware.contract import (
    Contract,
    QuantisedDraws,
    paper_constants,
    robot_paper_params,
)
from kilo_env.observation import ObservationLayout


def test_round_trip_of_env_observations(env):
    contract = Contract.for_env(env)
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    o = np.stack([obs[a] for a in env.agents])
    q = contract.to_robot(o)
    assert q.dtype == np.int16
    lo, hi = contract.bounds()
    assert (q >= lo).all() and (q <= hi).all()
    back = contract.from_robot(q)
    # half an integer step of every column (the clock: exact)
    assert (np.abs(back - o) <= contract.units() / 2 + 1e-6).all()
    np.testing.assert_array_equal(contract.to_robot(back), q)


def test_decoding_is_the_envs_float_arithmetic(env):
    contract = Contract.for_env(env)
    lay = env.layout
    q = np.zeros((1024, lay.size), dtype=np.int64)
    q[:, lay.own_offsets["light"]] = np.arange(1024)
    q[:, lay.own_offsets["estimate"]] = np.arange(1024) * 31
    q[:, lay.own_size + lay.neighbour_offsets["distance"]] = np.arange(1024) % 151
    f = contract.from_robot(q)
    light = np.arange(1024, dtype=np.float64)
    np.testing.assert_array_equal(f[:, lay.own_offsets["light"]],
                                  (light / 1023).astype(np.float32))
    np.testing.assert_array_equal(f[:, lay.own_offsets["estimate"]],
                                  ((np.arange(1024) * 31 / 32) / 1023).astype(np.float32))
    d = (np.arange(1024) % 151).astype(np.float64)
    np.testing.assert_array_equal(f[:, lay.own_size + lay.neighbour_offsets["distance"]],
                                  np.minimum(d / 100.0, 1.5).astype(np.float32))


def test_robot_trajectory_light_change_is_the_difference_of_readings(env, paper_recording):
    contract = Contract.for_env(env)
    q = contract.robot_trajectory(paper_recording.obs[0])
    o = env.layout.own_offsets
    np.testing.assert_array_equal(q[1:, :, o["light_change"]],
                                  q[1:, :, o["light"]] - q[:-1, :, o["light"]])


def test_paper_constants_and_half_quantum_thresholds():
    p = PaperParams()
    c = paper_constants(p)
    assert c["THRESHOLD_MM"] == 60 and c["STOP_BAND_Q"] == 50 * 32 and c["CHANGE_T"] == 20
    assert c["P_RIGHT_U16"] == 46080 and c["PERIOD_MS"] == 1250 and c["DT_MS"] == 1000
    r = robot_paper_params(p)
    assert (r.threshold_mm, r.stop_band, r.change_threshold) == (59.5, 49.984375, 20.5)
    # on exact integers the shifted comparisons are the original ones
    d = np.arange(0, 200)
    np.testing.assert_array_equal(d < p.threshold_mm, d < r.threshold_mm)
    e = np.arange(0, 3000) / 32
    np.testing.assert_array_equal(e < p.stop_band, e < r.stop_band)
    ds = np.arange(0, 100)
    np.testing.assert_array_equal(ds > p.change_threshold, ds > r.change_threshold)
    with pytest.raises(ValueError, match="whole ms"):
        paper_constants(PaperParams(consensus_period_s=1.2505))


@pytest.mark.parametrize("variant, expect", [
    # firmware: 20 samples 50 ms apart (one step), first iteration 1.6 s later (-350 ms of
    # credit), 2-step turns, a 0.45 s forward tail (0 steps), 1-step decisions, a 3-step stop
    # hold, a random turn after 13 unchanged decisions of 1 s (>= 12.3 s)
    ("firmware", {"SAMPLE_MS": 50, "FIRST_CREDIT_MS": -350, "RISE_Q": 32, "TURN_STEPS": 2,
                  "FORWARD_STEPS": 0, "DECISION_STEPS": 1, "STOP_STEPS": 3,
                  "LOST_DECISIONS": 13, "UNCHANGED_RESETS": 0, "REENTRY_RESTARTS": 1,
                  "PHOTOTAXIS_PAUSES": 1, "DISTANCE_LAST": 1, "WEIGHTS_FIRMWARE": 1,
                  "FMIX_ITERATIONS": 19}),
    # text: one sample a step, a 0.2 s forward tail (the nearest step count: 0 at dt = 1 s),
    # a random turn after 8 unchanged decisions
    ("text", {"SAMPLE_MS": 1000, "FIRST_CREDIT_MS": 1000, "RISE_Q": 0, "TURN_STEPS": 2,
              "FORWARD_STEPS": 0, "DECISION_STEPS": 1, "STOP_STEPS": 1, "LOST_DECISIONS": 8,
              "UNCHANGED_RESETS": 1, "REENTRY_RESTARTS": 0, "PHOTOTAXIS_PAUSES": 0,
              "DISTANCE_LAST": 0, "WEIGHTS_FIRMWARE": 0}),
])
def test_paper_constants_of_each_variant(variant, expect):
    c = paper_constants(PaperParams(variant=variant))
    assert {k: c[k] for k in expect} == expect
    r = robot_paper_params(PaperParams(variant=variant))
    assert r.rise_tolerance == (expect["RISE_Q"] + 0.5) / 32


def test_lost_decisions_follow_the_float_sum():
    # 0.1 s steps: Python's unchanged_s after 3 decisions is 0.30000000000000004 s (and
    # 0.3 - 1e-9 is reached); 0.3 s decisions (3 steps) reach 12.3 s after 41
    c = paper_constants(PaperParams(dt_s=0.1, decision_period_s=0.1, lost_s=0.3))
    assert c["LOST_DECISIONS"] == 3 and c["DECISION_STEPS"] == 1
    c = paper_constants(PaperParams(dt_s=0.1, decision_period_s=0.3, lost_s=12.3))
    assert c["LOST_DECISIONS"] == 41 and c["DECISION_STEPS"] == 3


@pytest.mark.parametrize("overrides, name", [
    ({"turn_s": 70_000.0}, "turn_s"),
    ({"stop_hold_s": 1e5}, "stop_hold_s"),
    ({"decision_period_s": 1e5}, "decision_period_s"),
    ({"forward_after_turn_s": 1e5}, "forward_after_turn_s"),
    ({"lost_s": 1e6}, "lost_s"),
    ({"walk_period_s": 1e5}, "walk_period_s"),
    ({"consensus_iterations": 70_000}, "consensus_iterations"),
    ({"init_samples": 70_000}, "init_samples"),
    ({"sample_period_s": 0.0505}, "sample_period_s"),
    ({"sample_period_s": 0.0004}, "sample_period_s"),
    ({"init_pause_s": 1.6005}, "init_pause_s"),
    ({"dt_s": 0.0005}, "dt_s"),
])
def test_paper_constants_reject_what_the_robot_cannot_hold(overrides, name):
    with pytest.raises(ValueError, match=name):
        paper_constants(PaperParams(**overrides))


def test_quantised_draws_are_16_bit_and_logged():
    d = QuantisedDraws(np.random.default_rng(0))
    u = d.random((5, 3))
    assert u.shape == (5, 3)
    np.testing.assert_array_equal(u * 65536, d.log[0])
    assert (d.log[0] >= 0).all() and (d.log[0] < 65536).all()


def test_bad_contracts():
    lay = ObservationLayout(4, 8)
    with pytest.raises(ValueError, match="whole number of mm"):
        Contract(lay, r_comm_mm=99.5)
    with pytest.raises(ValueError, match="nb_cap"):
        Contract(lay, nb_cap=4)


def test_the_firmware_writes_exactly_the_registrys_built_in_slots():
    """One slot registry: the C (``ke_obs.c``) and its Python twin (``robot.py``) write the
    built-in slots of ``kilo_env.observation`` and no other."""
    import re
    from pathlib import Path

    import kilo_env.firmware as fw
    from kilo_env.observation import (
        BUILT_IN_NEIGHBOUR,
        BUILT_IN_OWN,
        NEIGHBOUR_SLOTS,
        OWN_SLOTS,
    )

    assert BUILT_IN_OWN == tuple(s.name for s in OWN_SLOTS if s.built_in)
    assert BUILT_IN_NEIGHBOUR == tuple(s.name for s in NEIGHBOUR_SLOTS if s.built_in)
    root = Path(fw.__file__).parent
    c = (root / "c" / "ke_obs.c").read_text()
    assert set(re.findall(r"obs\[KE_O_(\w+)", c)) == {n.upper() for n in BUILT_IN_OWN}
    assert set(re.findall(r"b\[KE_NB_(\w+)", c)) == {n.upper() for n in BUILT_IN_NEIGHBOUR}
    twin = (root / "robot.py").read_text()
    assert set(re.findall(r'obs\[own\["(\w+)"\]', twin)) == set(BUILT_IN_OWN)
    assert set(re.findall(r'nbo\["(\w+)"\]', twin)) == set(BUILT_IN_NEIGHBOUR)


def test_a_slot_the_firmware_does_not_build_is_refused(monkeypatch):
    import dataclasses

    import kilo_env.firmware.contract as contract
    import kilo_env.observation as observation

    extra = dataclasses.replace(observation.OWN_SLOTS[0], name="register", built_in=False)
    monkeypatch.setattr(contract, "OWN_SLOTS", (*observation.OWN_SLOTS, extra))
    with pytest.raises(ValueError, match="implement the others"):
        Contract(ObservationLayout(4, 8))


@pytest.mark.parametrize("overrides, name, allowed", [
    ({"threshold_mm": 1e9}, "threshold_mm", "0 to 65535 mm"),
    ({"stop_band": 1e9}, "stop_band", "0 to 1023.97 sensor units"),
    ({"change_threshold": 1e9}, "change_threshold", "0 to 32767 sensor units"),
    ({"rise_tolerance": 1e12}, "rise_tolerance", "sensor units"),
    ({"consensus_period_s": 1e9}, "consensus_period_s", " s"),
    ({"init_pause_s": 1e9}, "init_pause_s", " s"),
    ({"sample_period_s": 1e12}, "sample_period_s", "s (with init_samples=20"),
    ({"init_samples": 100_000}, "init_samples", "0 to 65535"),
    ({"turn_s": 1e6}, "turn_s", "0 to 65535 s"),
])
def test_paper_constants_name_the_value_and_the_range_the_c_type_allows(overrides, name,
                                                                       allowed):
    """Issue 19: a value is checked against the C type it lands in (the distance threshold
    against the uint16_t distance, the stop band against the int16_t light term, the times
    in ms against the int32_t clocks); the one-line error names the parameter, its value
    and the allowed range."""
    with pytest.raises(ValueError) as err:
        paper_constants(PaperParams(**overrides))
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(f"{name}={overrides[name]!r} does not fit the robot")
    assert f"allowed {name}: " in text and allowed in text


def test_paper_constants_at_the_edge_of_the_c_types():
    c = paper_constants(PaperParams(threshold_mm=65535, stop_band=1023.96875,
                                    change_threshold=32767))
    assert (c["THRESHOLD_MM"], c["STOP_BAND_Q"], c["CHANGE_T"]) == (65535, 32767, 32767)
