"""The paper's metrics of one swarm of a :class:`SwarmSim`, from its true state.

The network metrics link two robots closer than the radio range ``r_comm_m`` (the paper's
10 cm by default): the same links as the robots' radio and the reward's ``lost`` term, so the
three never disagree when the range changes.

No metric builds an N x N array: the network metrics and the coverage use the link list the
simulation already has (``sim.links``, the pairs closer than ``r_comm_m``, found at the
current positions by every reset and step; the coverage only when the range is >= the
coverage disks' diameter, else its own cell-list search). Cost O(N log N) time, O(N + links)
memory.

``time_to_consensus_s``: the first time from which the normalised precision error of the
estimates has stayed below :data:`CONSENSUS_THRESHOLD` (the paper's 1e-4) up to now; inf
while it is above (not reached; inf, unlike NaN, compares equal to itself). The
:class:`kilo_env.task.Task` tracks it step by step (a snapshot of the state cannot know it);
:func:`swarm_metrics` reports what it is given.
"""

from __future__ import annotations

import numpy as np

from kilo_env.core import SwarmSim
from kilo_env.metrics import (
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
"""Time to consensus: E_P / Var_ROI of the estimates below this [paper]."""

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
    "robots_lost",
    "time_to_consensus_s",
)
"""Keys of :func:`swarm_metrics` for every field; fields with a camera mapping (radial: the
radius, ramp: the distance to the diagonal) add ``coordinate_{trueness,precision,accuracy}_error``
[m^2] and ``coordinate_mean_m``."""


def swarm_metrics(sim: SwarmSim, swarm: int = 0,
                  time_to_consensus_s: float = float("inf")) -> dict[str, float]:
    """All metrics of swarm ``swarm``. Errors are in sensor units^2 (``*_norm``: divided by the
    field's variance over the ROI), coverage in m^2, counts as ints; ``time_to_consensus_s``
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
    net = network_metrics(pos, float(sim.config.r_comm_m), pairs=links)
    out["mean_degree"] = float(net["mean_degree"])
    out["giant_component"] = int(net["giant_component"])
    out["n_components"] = int(net["n_components"])
    out["lambda2"] = float(net["lambda2"])
    out["robots_in_roi"] = int(robots_in_roi(pos, field.roi_half_width_m))
    out["robots_lost"] = sim.n_robots - out["giant_component"]
    out["time_to_consensus_s"] = float(time_to_consensus_s)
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
