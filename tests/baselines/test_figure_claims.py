"""The paper's qualitative claims behind Figs. 3, 4, 6 and 7, at small scale, seeded.

These use the episodes of ``kilo-env figures --seed 0`` (same seeds, fewer runs), so the
numbers printed here are the first runs of docs/RESULTS.md. Seen when written (runs 0-2):

- Fig. 4 (N = 50, 20 graphs per range): steady-state E_P/Var 1.00, 0.95, 0.46, 0.079,
  0.0075, 0.0004 at mean degree 0, 1.4, 5.1, 10.2, 19.7, 45.1; iterations to steady state
  0, 9.4, 26.6, 29.2, 11.0, 3.0 (peak at the first range where every graph is connected;
  10 % are at degree 5.1).
- Fig. 6: final spatial accuracy error (normalised) 0.37, 0.86, 0.85 for the paper's
  controller vs 3.12, 3.37, 3.18 for the control with t_sw = 20; robots in the ROI 40, 40, 40
  vs 38, 38, 37 for t_sw = 170.
- Fig. 7: 93-100 % of the robots end > 5 cm off the diagonal, split 50/50 between its sides.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from kilo_env.baselines.experiments import studies as ex
from kilo_env.baselines.paper import Phase

RUNS = 3
STEPS = 1000


@cache
def runner(variant: str = "firmware") -> ex.ExperimentRunner:
    return ex.ExperimentRunner(seed=0, variant=variant)


@cache
def control_finals(variant: str) -> dict[tuple[str, int], list[dict]]:
    _, finals = ex.fig6_control(runner(variant), t_sws=(20, 170), runs=RUNS, steps=STEPS,
                                collective_runs=RUNS)
    out: dict[tuple[str, int], list[dict]] = {}
    for f in finals:
        out.setdefault((f["controller"], f["t_sw"]), []).append(f)
    return out


@cache
def consensus_settings() -> list[dict]:
    _, settings = ex.fig4_consensus(runner(), sizes=(50,),
                                    range_ratios=(0.03, 0.1, 0.2, 0.3, 0.45, 0.9), runs=20,
                                    max_steps=300)
    return settings


def test_fig3_dispersion_only_spreads_and_never_starts_averaging():
    """Fig. 3 setup, both variants: with ``dispersion_only`` no robot ever samples, averages
    or does phototaxis (the firmware's robots may stop in consensus and hold, the text's never
    start it); coverage rises and the mean degree falls (paper: both converge to steady
    values), and by 200 s at most a tenth of the swarm is still dispersing."""
    plan = ex.fig3_plan(runner(), sizes=(40,), runs=2, steps=200)
    seen = set()
    for labels, spec in plan:
        if labels["condition"] != "dispersion":
            continue
        variant = spec.policy_kwargs["variant"]
        seen.add(variant)
        rows = runner().episode(spec).rows
        phases = (Phase.INIT_SAMPLES, Phase.PHOTOTAXIS) + (
            (Phase.CONSENSUS,) if variant == "text" else ())
        busy = sum(r[f"n_{ph.name.lower()}"] for r in rows for ph in phases)
        assert busy == 0, variant
        first, last = rows[0], rows[-1]
        print(f"{variant} run {labels['run']}: coverage {first['coverage_area_m2']:.3f} -> "
              f"{last['coverage_area_m2']:.3f} m^2, degree {first['mean_degree']:.1f} -> "
              f"{last['mean_degree']:.1f}")
        assert last["coverage_area_m2"] > 2 * first["coverage_area_m2"]
        assert last["mean_degree"] < 0.5 * first["mean_degree"]
        assert last["n_dispersing"] <= 4, "dispersion should have come to rest by 200 s"
    assert seen == {"firmware", "text"}


def test_fig4_steady_state_precision_error_falls_with_mean_degree():
    settings = consensus_settings()
    degree = np.array([s["mean_degree"] for s in settings])
    steady = np.array([s["ep_steady"] for s in settings])
    print("mean degree", degree.round(2), "steady E_P", steady.round(4))
    assert np.all(np.diff(degree) > 0)
    assert np.all(np.diff(steady) <= 0.01 * steady[:-1]), "steady E_P must not rise"
    assert steady[-1] < 0.01 * steady[0]


def test_fig4_time_to_steady_state_peaks_at_an_intermediate_degree():
    settings = consensus_settings()
    t_ss = np.array([s["t_ss_mean"] for s in settings])
    connected = np.array([s["frac_connected"] for s in settings])
    peak = int(np.argmax(t_ss))
    print("t_ss", t_ss.round(1), "connected", connected.round(2))
    assert 0 < peak < len(t_ss) - 1
    assert t_ss[peak] > 2 * t_ss[0] and t_ss[peak] > 2 * t_ss[-1]
    assert not np.isnan(t_ss).any() and sum(s["t_ss_censored"] for s in settings) == 0
    # near where the graphs become connected: within one range step of the first range at
    # which at least half of the graphs are connected
    first_connected = int(np.flatnonzero(connected >= 0.5)[0])
    assert abs(peak - first_connected) <= 1


@pytest.mark.parametrize("variant", ["text", "firmware"])
def test_fig6_collective_ends_more_accurate_than_short_exploration(variant):
    """The text variant by a wide margin (the paper's claim); the firmware variant, whose
    estimate is more biased (docs/RESULTS.md), still beats the short exploration."""
    finals = control_finals(variant)
    paper = [f["spatial_accuracy_error_norm"] for f in finals[("collective", 0)]]
    short = [f["spatial_accuracy_error_norm"] for f in finals[("individual", 20)]]
    print(f"final spatial E_A/Var: collective {np.round(paper, 3)}, t_sw=20 {np.round(short, 3)}")
    assert np.mean(paper) < (0.5 if variant == "text" else 1.0) * np.mean(short)
    if variant == "text":
        assert max(paper) < min(short)


@pytest.mark.parametrize("variant", ["text", "firmware"])
def test_fig6_collective_keeps_more_robots_in_the_roi_than_long_exploration(variant):
    """Fig. 6d counts the robots remaining within the area of interest at the end."""
    finals = control_finals(variant)
    paper = [f["robots_in_roi"] for f in finals[("collective", 0)]]
    long_ = [f["robots_in_roi"] for f in finals[("individual", 170)]]
    print(f"robots in the ROI at the end: collective {paper}, t_sw=170 {long_}")
    assert np.mean(paper) >= np.mean(long_) + 1.0


@pytest.mark.parametrize("variant", ["text", "firmware"])
def test_fig7_ramp_swarm_splits_into_two_clusters_beside_the_diagonal(variant):
    _, positions = ex.fig7_ramp(runner(variant), runs=RUNS, steps=STEPS)
    for k in range(RUNS):
        xy = np.array([[p["x_m"], p["y_m"]] for p in positions if p["run"] == k])
        split = ex.ramp_split(xy, min_offset_m=0.05)
        print(f"run {k}: {split}")
        # most robots off the diagonal (the firmware's bands sit close to it: its estimate
        # is brighter, so its contour is nearer the peak line)
        assert split["off_diagonal"] >= (0.8 if variant == "text" else 0.6)
        assert split["side_x_gt_y"] >= 0.25 and split["side_x_lt_y"] >= 0.25
