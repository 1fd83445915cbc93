"""The paper's qualitative claims at small scale, seeded (N = 40, radial field).

Numbers seen when these tests were written (seeds 0, 1, 2): giant component after 180 s of
dispersion 27, 15, 16 of 40 for the paper's controller (nearest-neighbour rule) against 6, 6,
4 for diffusion; a full 1000-step episode takes the swarm from a normalised spatial accuracy
error of ~4.0 to 0.90, 1.07, 1.20 (the individualistic control, t_sw = 80: 2.17, 2.02, 2.21),
with >= 95 % of the robots stopped inside the stop band of their own estimate.

About the mean contour: the collective estimate can only average what the robots sample
where they stop. A *connected* swarm of 40 robots with a 10 cm range covers at most a disk of
~0.33 m radius (hexagonal lattice at 99 mm: mean light 671, whose contour has radius 0.22 m),
so it cannot estimate the ROI mean (469, contour 0.344 m) without losing connectivity. The
robots do gather on the contour of their *collective estimate* (~650), at 0.24, 0.28, 0.22 m
(seeds 0-5: mean 0.235 m, range 0.20-0.28), as the paper's real robots did (~25 cm, Fig. 5a),
not on the ground-truth contour at 0.344 m.
"""

from __future__ import annotations

from functools import cache

import numpy as np

import kilo_env
from kilo_env.baselines import (
    DiffusionController,
    IndividualController,
    PaperController,
    run_episode,
)

N = 40
SEEDS = (0, 1, 2)
DISPERSION_S = 180
EPISODE_STEPS = 1000


def _env(max_cycles):
    return kilo_env.parallel_env(n_robots=N, field="radial", max_cycles=max_cycles)


@cache
def giant_after_dispersion(policy_name: str, seed: int) -> int:
    env = _env(DISPERSION_S)
    policy = (PaperController.for_env(env) if policy_name == "paper"
              else DiffusionController(env.layout))
    return run_episode(env, policy, seed=seed)["giant_component"]


@cache
def episode(policy_name: str, seed: int, variant: str = "firmware") -> dict:
    """Start and final metrics of one full episode, plus the final per-robot gap between the
    light at the robot and its estimate (``variant``: the paper controller's)."""
    env = _env(EPISODE_STEPS)
    policy = (PaperController.for_env(env, variant=variant) if policy_name == "paper"
              else IndividualController(t_sw=80, layout=env.layout))
    start = {}

    def record(e, t):
        if t == 0:
            start.update(e.metrics())

    final = run_episode(env, policy, seed=seed, on_step=record)
    gap = np.abs(env.sim.true_field()[0] - env.estimates)
    return {"start": start, "final": final, "gap": gap}


def test_dispersion_keeps_more_robots_connected_than_diffusion():
    paper = np.mean([giant_after_dispersion("paper", s) for s in SEEDS])
    diffusion = np.mean([giant_after_dispersion("diffusion", s) for s in SEEDS])
    print(f"giant component at {DISPERSION_S} s: paper {paper:.1f}, diffusion {diffusion:.1f}")
    assert paper > diffusion + 5


def test_full_episode_lowers_the_spatial_accuracy_error():
    for seed in SEEDS:
        run = episode("paper", seed)
        start = run["start"]["spatial_accuracy_error_norm"]
        final = run["final"]["spatial_accuracy_error_norm"]
        print(f"seed {seed}: spatial accuracy error {start:.3f} -> {final:.3f}")
        assert final < start
    mean_start = np.mean([episode("paper", s)["start"]["spatial_accuracy_error_norm"]
                          for s in SEEDS])
    mean_final = np.mean([episode("paper", s)["final"]["spatial_accuracy_error_norm"]
                          for s in SEEDS])
    assert mean_final < 0.5 * mean_start


def test_robots_stop_on_the_contour_of_their_estimate():
    """CBPT works: at the end nearly every robot sees light within the stop band (50) of its
    own estimate (margin 10 for sensor noise and the estimate's late drift)."""
    for seed in SEEDS:
        gap = episode("paper", seed)["gap"]
        assert (gap < 60).mean() >= 0.9, (seed, np.sort(gap)[-5:])


def _coordinates(variant: str = "text"):
    target = _env(1).sim.field.gt_coordinate()
    starts = [episode("paper", s, variant)["start"]["coordinate_mean_m"] for s in SEEDS]
    finals = [episode("paper", s, variant)["final"]["coordinate_mean_m"] for s in SEEDS]
    print(f"coordinate_mean_m start {np.round(starts, 3)} final {np.round(finals, 3)}, "
          f"mean contour {target:.3f}")
    return target, np.array(starts), np.array(finals)


def test_robots_move_towards_the_mean_contour():
    """The text variant (the firmware's gathers smaller, docs/RESULTS.md): every swarm ends
    closer to the mean contour (in its mean radius) than it started from
    the dense central patch, and on average over the seeds at least twice as close. (With
    the firmware's 8 s before a random CBPT turn one seed of three ends 0.131 m from it
    after starting 0.254 m away: 1.9 x closer.)"""
    target, starts, finals = _coordinates()
    gap_end, gap_start = np.abs(finals - target), np.abs(starts - target)
    assert (gap_end < gap_start).all()
    assert gap_end.mean() < 0.5 * gap_start.mean()


def test_robots_contract_around_25_cm_like_the_paper():
    """Fig. 5a, the text variant: the real swarm's radial distribution contracts around
    ~25 cm (160 px), inside the ground-truth contour (0.344 m), because the collective
    estimate is biased high (see the module docstring). Mean over the seeds within 6 cm of
    0.25 m."""
    _, _, finals = _coordinates("text")
    print(f"final mean radius per seed: {finals}")
    assert abs(finals.mean() - 0.25) < 0.06


def test_the_firmware_variant_gathers_on_a_smaller_contour():
    """What docs/RESULTS.md says of Fig. 5: the firmware's swarm rests denser, its estimate
    ends brighter and it gathers inside the text variant's contour."""
    _, _, text = _coordinates("text")
    _, _, firmware = _coordinates("firmware")
    z = {v: np.mean([episode("paper", s, v)["final"]["z_col"] for s in SEEDS])
         for v in ("firmware", "text")}
    print(f"final mean radius: firmware {firmware}, text {text}; z_col {z}")
    assert firmware.mean() < text.mean() - 0.03
    assert z["firmware"] > z["text"]


def test_collective_beats_the_individualistic_control():
    """Fig. 6d: the collective method ends with a lower accuracy error than the control
    experiment (t_sw = 80)."""
    paper = np.mean([episode("paper", s)["final"]["spatial_accuracy_error_norm"] for s in SEEDS])
    indiv = np.mean([episode("individual", s)["final"]["spatial_accuracy_error_norm"]
                     for s in SEEDS])
    print(f"final spatial accuracy error: paper {paper:.3f}, individual(t_sw=80) {indiv:.3f}")
    assert paper < indiv
