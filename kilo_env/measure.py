"""The paper's metrics of one swarm of a :class:`SwarmSim`, from its true state.

The network metrics link two robots closer than the radio range ``r_comm_m`` (the paper's
10 cm by default): the same links as the robots' radio and the reward's ``lost`` term (the
fraction of robots outside the giant component, ``robots_outside_giant / N``), so the three
never disagree when the range changes.

No metric builds an N x N array: the network metrics and the coverage use the link list the
simulation already has (``sim.links``, the pairs closer than ``r_comm_m``, found at the
current positions by every reset and step; the coverage only when the range is >= the
coverage disks' diameter, else its own cell-list search). Cost O(N log N) time, O(N + links)
memory.

Consensus, from the normalised precision error ``E_P / Var_ROI`` of the estimates (tracked
step by step by :class:`kilo_env.task.Task`: a snapshot of the state cannot know them;
:func:`swarm_metrics` reports what it is given; inf = not reached, unlike NaN equal to itself):

* ``time_to_consensus_s``: the paper's time to consensus (its steady state, Fig. 4c, as the
  project's Fig. 4 code computes it, :func:`kilo_env.metrics.time_to_consensus`): the first
  time ``t_k`` from which every change ``|E_P(t_{k+1}) - E_P(t_k)| / Var`` over one control
  step has stayed below :data:`CONSENSUS_THRESHOLD` (1e-4) up to now. A swarm split into
  components whose estimates no longer move reaches it although they disagree.
* ``time_precision_below_threshold_s``: the first time from which ``E_P / Var`` itself has
  stayed below :data:`CONSENSUS_THRESHOLD` (a stricter test than the paper's: the whole
  swarm agrees).

What the paper's E_P mixes up, per link component (:func:`kilo_env.metrics.component_agreement`):
``giant_precision_error[_norm]`` is E_P inside the giant component (about its own mean;
``_norm``: / Var), ``components_disagreeing`` the components besides the giant whose mean
estimate differs from the giant's by more than :data:`COMPONENT_GAP_THRESHOLD` on the
normalised scale. ``robots_outside_giant`` counts the robots not in the giant component (the
SPEC's "lost"; most sit in smaller components), ``robots_isolated`` those with no other robot
within ``r_comm_m``.
"""

from __future__ import annotations

import numpy as np

from kilo_env.core import SwarmSim
from kilo_env.metrics import (
    component_agreement,
    connected_component_labels,
    coverage_area,
    estimation_errors,
    network_metrics,
    robots_in_roi,
)

COVER_RADIUS_M = 0.05
"""The paper's coverage disk: 3 robot radii, ~half the communication range."""
LINK_RANGE_M = 0.10
"""The paper's link rule for the camera-estimated network: closer than 10 cm (the default
``r_comm_m``; the metrics use the configured ``r_comm_m``)."""
CONSENSUS_THRESHOLD = 1e-4
"""The paper's consensus threshold delta on the normalised scale (/ Var_ROI): the change of
E_P per control step below it is consensus (``time_to_consensus_s``) [paper, Fig. 4c]; E_P
itself below it, ``time_precision_below_threshold_s``."""
COMPONENT_GAP_THRESHOLD = CONSENSUS_THRESHOLD
"""A component disagrees with the giant one when ``(mean_c - mean_giant)^2 / Var_ROI`` exceeds
this: the same scale and value as the paper's consensus test, i.e. its mean is off the giant's
by more than 1 % of the field's standard deviation over the ROI (~2 sensor units on the
radial field), the RMS deviation E_P / Var < 1e-4 allows. A gap that large is not rounding:
within a connected component the estimates converge far closer."""

METRIC_KEYS = (
    "time_s",
    "z_gt",
    "z_col",
    "trueness_error",
    "precision_error",
    "accuracy_error",
    "trueness_error_norm",
    "precision_error_norm",
    "accuracy_error_norm",
    "spatial_trueness_error",
    "spatial_precision_error",
    "spatial_accuracy_error",
    "spatial_trueness_error_norm",
    "spatial_precision_error_norm",
    "spatial_accuracy_error_norm",
    "coverage_area_m2",
    "mean_degree",
    "giant_component",
    "n_components",
    "lambda2",
    "robots_in_roi",
    "robots_outside_giant",
    "robots_isolated",
    "giant_precision_error",
    "giant_precision_error_norm",
    "components_disagreeing",
    "time_to_consensus_s",
    "time_precision_below_threshold_s",
)
"""Keys of :func:`swarm_metrics` for every field; fields with a camera mapping (radial: the
radius, ramp: the distance to the diagonal) add ``coordinate_{trueness,precision,accuracy}_error``
[m^2] and ``coordinate_mean_m``."""


def swarm_metrics(sim: SwarmSim, swarm: int = 0,
                  time_to_consensus_s: float = float("inf"),
                  time_precision_below_threshold_s: float = float("inf")) -> dict[str, float]:
    """All metrics of swarm ``swarm``. Errors are in sensor units^2 (``*_norm``: divided by the
    field's variance over the ROI), coverage in m^2, counts as ints; the two consensus times
    as tracked by the caller (see the module docstring)."""
    field = sim.fields[swarm]
    t = float(sim.time_s[swarm])
    z_gt, var = field.z_gt(t), field.variance(t)
    pos = sim.pos[swarm]
    est = sim.estimate[swarm]
    out: dict[str, float] = {"time_s": t, "z_gt": z_gt, "z_col": float(est.mean())}
    spatial = field(pos, t)
    for prefix, values in (("", est), ("spatial_", spatial)):
        errors = estimation_errors(values, z_gt)
        for name, value in zip(("trueness", "precision", "accuracy"), errors, strict=True):
            out[f"{prefix}{name}_error"] = float(value)
            out[f"{prefix}{name}_error_norm"] = float(value) / var
    coord = field.spatial_coordinate(pos)
    if coord is not None:
        errors = estimation_errors(coord, field.gt_coordinate(t))
        for name, value in zip(("trueness", "precision", "accuracy"), errors, strict=True):
            out[f"coordinate_{name}_error"] = float(value)
        out["coordinate_mean_m"] = float(coord.mean())
    links = swarm_link_pairs(sim, swarm)
    cover_pairs = links if sim.config.r_comm_m >= 2.0 * COVER_RADIUS_M else None
    out["coverage_area_m2"] = float(coverage_area(pos, COVER_RADIUS_M, pairs=cover_pairs))
    labels = connected_component_labels(links[0], links[1], sim.n_robots)
    net = network_metrics(pos, float(sim.config.r_comm_m), pairs=links, labels=labels)
    out["mean_degree"] = float(net["mean_degree"])
    out["giant_component"] = int(net["giant_component"])
    out["n_components"] = int(net["n_components"])
    out["lambda2"] = float(net["lambda2"])
    out["robots_in_roi"] = int(robots_in_roi(pos, field.roi_half_width_m))
    out["robots_outside_giant"] = int(net["n_outside_giant"])
    out["robots_isolated"] = int(net["n_isolated"])
    gap_tol = float(np.sqrt(COMPONENT_GAP_THRESHOLD * var))
    _, giant_ep, n_dis = component_agreement(est, labels, gap_tol)
    out["giant_precision_error"] = giant_ep
    out["giant_precision_error_norm"] = giant_ep / var
    out["components_disagreeing"] = n_dis
    out["time_to_consensus_s"] = float(time_to_consensus_s)
    out["time_precision_below_threshold_s"] = float(time_precision_below_threshold_s)
    return out


def swarm_link_pairs(sim: SwarmSim, swarm: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The true links ``(i, j)`` (i < j, sorted) of one swarm as robot indices within it: a
    slice of the sorted flat ``sim.links`` (no copy of the other swarms' links)."""
    links = sim.links
    n = sim.n_robots
    lo, hi = np.searchsorted(links.i, [swarm * n, (swarm + 1) * n])
    off = swarm * n
    i = np.asarray(links.i[lo:hi], dtype=np.int64)
    j = np.asarray(links.j[lo:hi], dtype=np.int64)
    return (i - off, j - off) if off else (i, j)


def radii(sim: SwarmSim, swarm: int = 0, center_m: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Distances of the robots of one swarm to ``center_m`` [m] (the paper's Fig. 5a)."""
    return np.hypot(*(sim.pos[swarm] - np.asarray(center_m)).T)
