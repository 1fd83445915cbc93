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
