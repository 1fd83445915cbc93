"""Dimensionless reward terms built from the paper's error metrics, with per-robot shares.

Every term is a cost >= 0, computed for every swarm of the batch as per-robot shares
``(B, N)`` that sum over the robots to the swarm's value:

================== ==========================================================================
accuracy           information-domain E_A / Var_ROI(field); share (z_i - z_gt)^2 / (N Var)
trueness           E_T / Var; share (z_i - z_gt)(z_col - z_gt) / (N Var)
precision          E_P / Var; share (z_i - z_col)^2 / (N Var)
spatial_*          the same with z_i = the field at robot i's true position
lost               fraction of robots outside the giant component of the r_comm link graph
outside_roi        fraction of robots outside the region of interest
================== ==========================================================================

The reward is ``-sum_k w_k * term_k``: per robot (``"local"``, shares) or the swarm's sum for
every robot (``"shared"``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from kilo_env._fast import njit
from kilo_env.config import REWARD_TERMS
from kilo_env.core import SwarmSim
from kilo_env.metrics import connected_component_labels, error_shares, union_find_labels


def reward_shares(sim: SwarmSim, terms: tuple[str, ...] = REWARD_TERMS) -> dict[str, np.ndarray]:
    """Per-robot shares ``(B, N)`` of the requested reward terms (computed by
    ``sim.backend``; both backends give the same values)."""
    field = sim.field
    if field.time_varying:
        times = [float(t) for t in sim.time_s]
        z_gt = np.array([field.z_gt(t) for t in times])
        var = np.array([field.variance(t) for t in times])[:, None]
    else:
        z_gt = np.full(sim.n_swarms, field.z_gt())
        var = np.full((sim.n_swarms, 1), field.variance())
    if sim.backend == "numba":
        return _shares_numba(sim, terms, z_gt, var)
    out: dict[str, np.ndarray] = {}
    for prefix, values in (("", sim.estimate), ("spatial_", None)):
        wanted = [f"{prefix}{name}" for name in ("trueness", "precision", "accuracy")]
        if not any(w in terms for w in wanted):
            continue
        if values is None:
            values = sim.true_field()
        shares = error_shares(values, z_gt)
        for name, share in zip(wanted, shares, strict=True):
            if name in terms:
                out[name] = share / var
    n = sim.n_robots
    if "lost" in terms:
        out["lost"] = (~in_giant_component(sim)) / n
    if "outside_roi" in terms:
        h = field.roi_half_width_m
        outside = np.any(np.abs(sim.pos) > h, axis=-1)
        out["outside_roi"] = outside / n
    return out


def _shares_numba(sim: SwarmSim, terms: tuple[str, ...], z_gt: np.ndarray,
                  var: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`reward_shares` with one compiled kernel; the means are numpy's, so every share
    is bit for bit the numpy path's. The shares are views of one ``(8, B, N)`` array."""
    b, n = sim.n_swarms, sim.n_robots
    want_est = any(t in terms for t in ("accuracy", "trueness", "precision"))
    want_sp = any(t in terms for t in ("spatial_accuracy", "spatial_trueness",
                                       "spatial_precision"))
    want_lost = "lost" in terms
    est = sim.estimate
    zc_est = est.mean(axis=-1) if want_est and n else np.zeros(b)
    spatial = np.asarray(sim.true_field(), dtype=np.float64) if want_sp else est
    zc_sp = spatial.mean(axis=-1) if want_sp and n else np.zeros(b)
    giant = in_giant_component(sim) if want_lost else np.zeros((b, n), dtype=bool)
    out = np.empty((len(REWARD_TERMS), b, n))
    shares_kernel(out, est, zc_est, spatial, zc_sp, np.asarray(z_gt, dtype=np.float64),
                        np.asarray(var, dtype=np.float64).reshape(b), giant, sim.pos,
                        float(sim.field.roi_half_width_m), want_est, want_sp, want_lost,
                        "outside_roi" in terms)
    return {name: out[_TERM_INDEX[name]] for name in _NUMPY_ORDER if name in terms}


_TERM_INDEX = {name: k for k, name in enumerate(REWARD_TERMS)}
_NUMPY_ORDER = tuple(f"{p}{name}" for p in ("", "spatial_")
                     for name in ("trueness", "precision", "accuracy")) + ("lost", "outside_roi")
"""The key order of the numpy path's dict."""


def in_giant_component(sim: SwarmSim) -> np.ndarray:
    """Whether each robot is in its swarm's largest link component, ``(B, N)`` bool
    (ties go to the component with the smallest robot index)."""
    b, n = sim.n_swarms, sim.n_robots
    if sim.backend == "numba":
        links = sim.links
        return giant_kernel(np.asarray(links.i, dtype=np.int64),
                                  np.asarray(links.j, dtype=np.int64), b, n).reshape(b, n)
    labels = connected_component_labels(sim.links.i, sim.links.j, b * n)
    sizes = np.bincount(labels, minlength=b * n)[labels].reshape(b, n)
    labels = labels.reshape(b, n)
    biggest = sizes.max(axis=1, keepdims=True)
    first = np.where(sizes == biggest, labels, b * n).min(axis=1, keepdims=True)
    return labels == first


def combine(shares: Mapping[str, np.ndarray], weights: Mapping[str, float]) -> np.ndarray:
    """Per-robot reward ``(B, N)``: ``-sum_k w_k share_k`` over the weighted terms."""
    total = None
    for term, w in weights.items():
        if w == 0.0:
            continue
        part = -w * shares[term]
        total = part if total is None else total + part
    if total is None:
        first = next(iter(shares.values()))
        return np.zeros_like(first)
    return total


# ---------------------------------------------------------------------- compiled (numba)


@njit(cache=True)
def giant_kernel(li, lj, b, n):
    """Whether each robot is in its swarm's largest component (ties: smallest robot index),
    ``(B * N,)``; as ``reward.in_giant_component``."""
    labels = union_find_labels(li, lj, b * n)
    size = np.zeros(b * n, np.int64)
    for x in range(b * n):
        size[labels[x]] += 1
    out = np.empty(b * n, np.bool_)
    for s in range(b):
        best = -1
        first = 0
        for k in range(s * n, (s + 1) * n):
            sz = size[labels[k]]
            if sz > best:  # increasing k: the first maximum has the smallest label
                best = sz
                first = labels[k]
        for k in range(s * n, (s + 1) * n):
            out[k] = labels[k] == first
    return out


@njit(cache=True)
def shares_kernel(out, est, zc_est, spatial, zc_sp, z_gt, var, giant, pos, half_width,
                  want_est, want_sp, want_lost, want_out):
    """Every reward term's per-robot shares into ``out`` ``(8, B, N)``, in the order of
    ``config.REWARD_TERMS`` (accuracy, trueness, precision, the spatial three, lost,
    outside_roi), as ``reward.reward_shares``; only the wanted groups are written."""
    b = est.shape[0]
    n = est.shape[1]
    nn = max(n, 1)
    for s in range(b):
        z = z_gt[s]
        vv = var[s]
        for k in range(n):
            if want_est:
                dev = est[s, k] - z
                out[0, s, k] = (dev * dev / nn) / vv
                out[1, s, k] = (dev * (zc_est[s] - z) / nn) / vv
                dc = est[s, k] - zc_est[s]
                out[2, s, k] = (dc * dc / nn) / vv
            if want_sp:
                dev = spatial[s, k] - z
                out[3, s, k] = (dev * dev / nn) / vv
                out[4, s, k] = (dev * (zc_sp[s] - z) / nn) / vv
                dc = spatial[s, k] - zc_sp[s]
                out[5, s, k] = (dc * dc / nn) / vv
            if want_lost:
                out[6, s, k] = 0.0 if giant[s, k] else 1.0 / n
            if want_out:
                outside = abs(pos[s, k, 0]) > half_width or abs(pos[s, k, 1]) > half_width
                out[7, s, k] = 1.0 / n if outside else 0.0
