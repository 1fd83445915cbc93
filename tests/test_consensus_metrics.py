"""Consensus and component metrics on hand-made configurations with known answers.

``time_to_consensus`` (the paper's first passage of the change of E_P), the giant
component's E_P, the components that disagree with it, the robots outside the giant
component and the isolated ones -- on real ``SwarmSim`` states, at scale, and in the CSVs.
"""

from __future__ import annotations

import csv
import math
import tracemalloc

import numpy as np
import pytest

import kilo_env
from kilo_env.actions import Motion, Update
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.measure import (
    COMPONENT_GAP_THRESHOLD,
    CONSENSUS_THRESHOLD,
    METRIC_KEYS,
    swarm_metrics,
)
from kilo_env.metrics import (
    component_agreement,
    connected_component_labels,
    time_to_consensus,
    time_to_threshold,
    track_below,
)

# --------------------------------------------------------------------------- time to consensus


def test_time_to_consensus_is_the_first_passage_of_the_change():
    t = np.arange(6.0)
    ep = np.array([1.0, 0.5, 0.3, 0.29995, 0.29992, 0.2999])  # changes 0.5, 0.2, then < 1e-4
    assert time_to_consensus(t, ep, 1e-4) == 2.0
    assert time_to_threshold(t, ep, 1e-4) != time_to_threshold(t, ep, 1e-4)  # E_P stays big
    flat_then_drop = np.array([1.0, 1.0, 1.0, 0.5, 0.5])  # a plateau is not the steady state
    assert time_to_consensus(np.arange(5.0), flat_then_drop, 1e-4) == 3.0
    assert math.isnan(time_to_consensus(t, np.arange(6.0), 1e-4))  # still changing
    assert math.isnan(time_to_consensus([0.0], [0.2], 1e-4))  # no change yet
    with pytest.raises(ValueError, match="differ in shape"):
        time_to_consensus([0.0, 1.0], [0.2], 1e-4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_track_below_online_is_time_to_threshold_offline(seed):
    rng = np.random.default_rng(seed)
    b, steps = 5, 40
    ep = np.abs(np.cumsum(rng.normal(0.0, 1e-4, (steps + 1, b)), axis=0)) * np.linspace(
        1.0, 0.0, steps + 1)[:, None]
    ep[7, 1] = np.nan  # NaN counts as not below
    times = np.arange(steps + 1) * 0.5
    change_since = np.full(b, np.inf)
    below_since = np.full(b, np.inf)
    for k in range(1, steps + 1):
        track_below(change_since, times[k - 1], np.abs(ep[k] - ep[k - 1]), 1e-4)
        track_below(below_since, times[k], ep[k], 1e-4)
        for s in range(b):
            want = time_to_consensus(times[:k + 1], ep[:k + 1, s], 1e-4)
            assert change_since[s] == (np.inf if math.isnan(want) else want)
            want = time_to_threshold(times[1:k + 1], ep[1:k + 1, s], 1e-4)
            assert below_since[s] == (np.inf if math.isnan(want) else want)


def test_fig4_takes_its_steady_state_from_the_same_definition():
    from kilo_env.baselines.experiments.studies import (
        CONSENSUS_DELTA,
        consensus_on_static_graphs,
        sample_square,
    )

    assert CONSENSUS_DELTA is CONSENSUS_THRESHOLD
    pos = np.stack([sample_square(np.random.default_rng(k), 25) for k in range(3)])
    res = consensus_on_static_graphs(pos, 0.3, 60)
    steps = np.arange(res["ep"].shape[0], dtype=float)
    want = [time_to_consensus(steps, res["ep"][:, s], CONSENSUS_THRESHOLD) for s in range(3)]
    np.testing.assert_array_equal(res["t_ss"], want)


# --------------------------------------------------------------------------- components


def test_component_agreement_known_gaps_and_ties():
    values = np.array([10, 10, 10, 10, 12, 13, 13, 13, 10.5], dtype=float)
    labels = np.array([0, 0, 0, 0, 0, 5, 5, 5, 8])
    g_mean, g_ep, n_dis = component_agreement(values, labels, 1.0)
    assert g_mean == pytest.approx(10.4)
    assert g_ep == pytest.approx((4 * 0.4**2 + 1.6**2) / 5)
    assert n_dis == 1  # the component at 13 (gap 2.6); the one at 10.5 (gap 0.1) agrees
    assert component_agreement(values, labels, 3.0)[2] == 0
    assert component_agreement(values, labels, 0.0)[2] == 2
    # two components of equal size: the giant one holds the smallest robot index
    tie = component_agreement([1.0, 1.0, 5.0, 5.0], [2, 2, 0, 0], 0.5)
    assert tie[0] == 5.0 and tie[1] == 0.0 and tie[2] == 1
    assert component_agreement([], [], 1.0)[2] == 0
    with pytest.raises(ValueError, match="gap_tol"):
        component_agreement(values, labels, -1.0)
    with pytest.raises(ValueError, match="differ in shape"):
        component_agreement(values, labels[:3], 1.0)


def _placed_sim(pos: np.ndarray, r_comm_m: float = 0.10) -> SwarmSim:
    """A real SwarmSim with its robots placed at ``pos`` (links found by one STOP step)."""
    cfg = SwarmConfig(n_robots=pos.shape[0], field="radial", r_comm_m=r_comm_m,
                      p_success=1.0, distance_noise_mm=0.0, light_noise=0.0, substeps=1)
    sim = SwarmSim(cfg, n_swarms=1, max_neighbours=1)
    sim.reset(seed=0)
    sim.pos[0] = pos
    actions = np.zeros((1, pos.shape[0], 3), dtype=np.int64)
    actions[..., 0] = Motion.STOP
    actions[..., 1] = Update.HOLD
    sim.step(actions)
    np.testing.assert_array_equal(sim.pos[0], pos)  # nothing touched: nothing moved
    return sim


def test_swarm_metrics_of_two_components_and_two_isolated_robots():
    chain = np.c_[np.arange(5) * 0.05, np.zeros(5)]  # 5 linked robots: the giant component
    pair = np.c_[np.arange(3) * 0.05, np.ones(3)]  # 3 more, 1 m away
    alone = np.array([[2.0, 2.0], [-2.0, 2.0]])
    sim = _placed_sim(np.vstack([chain, pair, alone]))
    var = sim.fields[0].variance(float(sim.time_s[0]))
    tol = math.sqrt(COMPONENT_GAP_THRESHOLD * var)  # ~2 sensor units on the radial field
    assert 1.0 < tol < 3.0
    sim.estimate[0] = [400, 400, 400, 400, 410,  # mean 402, E_P (4 * 4 + 64) / 5 = 16
                       502, 502, 502,  # 100 above: disagrees
                       402 + 0.5 * tol,  # within the tolerance: agrees
                       402 - 2.0 * tol]  # disagrees
    m = swarm_metrics(sim, 0)
    assert m["giant_component"] == 5 and m["n_components"] == 4
    assert m["robots_outside_giant"] == 5
    assert m["robots_isolated"] == 2
    assert m["giant_precision_error"] == pytest.approx(16.0)
    assert m["giant_precision_error_norm"] == pytest.approx(16.0 / var)
    assert m["components_disagreeing"] == 2
    assert m["precision_error"] > 100 * m["giant_precision_error"]  # E_P mixes the gaps in
    assert set(METRIC_KEYS) <= set(m)


def test_env_metrics_report_the_new_names_and_no_old_one():
    env = kilo_env.parallel_env(n_robots=12, max_cycles=5)
    env.reset(seed=0)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    m = env.metrics()
    assert "robots_lost" not in m
    for key in ("robots_outside_giant", "robots_isolated", "giant_precision_error_norm",
                "components_disagreeing", "time_to_consensus_s",
                "time_precision_below_threshold_s"):
        assert key in m
    assert m["robots_outside_giant"] == 12 - m["giant_component"]
    assert 0 <= m["robots_isolated"] <= m["robots_outside_giant"] + (m["giant_component"] == 1)
    assert 0 <= m["components_disagreeing"] <= m["n_components"] - 1


# --------------------------------------------------------------------------- scale


def test_component_metrics_of_a_million_robots_stay_linear():
    n = 1_000_000
    rng = np.random.default_rng(0)
    i = np.arange(0, n - 1, dtype=np.int64)
    i = i[rng.random(n - 1) < 0.9]  # a chain broken at random: ~100,000 components
    j = i + 1
    values = rng.normal(500.0, 50.0, n)
    labels = connected_component_labels(i, j, n)  # compile first
    tracemalloc.start()
    try:
        labels = connected_component_labels(i, j, n)
        g_mean, g_ep, n_dis = component_agreement(values, labels, 2.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    sizes = np.bincount(labels, minlength=n)
    assert 0 < n_dis < np.count_nonzero(sizes) - 1
    assert np.isfinite(g_mean) and g_ep > 0
    assert peak < 200 * 2**20, peak  # a handful of N-long arrays; N x N would be 8 TB


def test_swarm_metrics_of_20000_robots_without_n_by_n_memory():
    n = 20_000
    side = int(math.ceil(math.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
    pos = grid * 0.04 - side * 0.02
    pos[::50] += 30.0 + grid[::50] * 0.5  # every 50th robot far off and alone
    sim = _placed_sim(pos.astype(float))
    swarm_metrics(sim, 0)  # compile first
    tracemalloc.start()
    try:
        m = swarm_metrics(sim, 0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert m["robots_isolated"] == n // 50
    assert m["robots_outside_giant"] == n // 50
    assert m["components_disagreeing"] >= 0
    assert peak < 150 * 2**20, peak  # one 20,000 x 20,000 float64 array alone is 3 GiB


# --------------------------------------------------------------------------- CSVs


def test_evaluation_csv_and_fig3_columns_carry_the_new_names(tmp_path):
    from kilo_env.baselines.experiments import studies
    from kilo_env.baselines.experiments.harness import evaluate, write_results

    result = evaluate("random", env_kwargs={"n_robots": 8, "max_cycles": 3}, episodes=1,
                      progress=False)
    _, csv_path = write_results(result, tmp_path)
    with open(csv_path, newline="") as fh:
        header = next(csv.reader(fh))
    for key in ("robots_outside_giant", "robots_isolated", "giant_precision_error",
                "giant_precision_error_norm", "components_disagreeing", "time_to_consensus_s",
                "time_precision_below_threshold_s"):
        assert key in header
    assert "robots_lost" not in header
    assert {"robots_outside_giant", "robots_isolated"} <= set(studies.FIG3_KEYS)
    assert {"robots_outside_giant", "robots_isolated", "giant_precision_error_norm",
            "components_disagreeing", "time_to_consensus_s",
            "time_precision_below_threshold_s"} <= set(studies.FIG6_FINAL_KEYS)
