"""Dimensionless reward terms built from the paper's error metrics, with per-robot shares.

Every term is a cost >= 0 (trueness may be negative per robot), computed for every swarm of the
batch as per-robot shares ``(B, N)`` that sum over the robots to the swarm's value. The terms
are declared once, in :data:`REWARD_TERM_SPECS`; ``REWARD_TERMS``, the table below and
the allowed keys of ``reward_weights`` all derive from it:

{table}

``lost`` is ``robots_outside_giant / N`` of ``env.metrics()``: a robot in a smaller component
counts although it is not lost (``robots_isolated`` counts the ones with no neighbour at all).
The name stays: saved training configs and the results in docs/TRAINING.md weigh it by it.

The reward is ``-sum_k w_k * term_k``: per robot (``"local"``, shares) or the swarm's sum for
every robot (``"shared"``).

To add a term, append a :class:`RewardTerm` (name, doc, shares function) to
:data:`REWARD_TERM_SPECS`; both backends compute it with its function (the compiled kernel
computes only the built-in terms of ``_KERNEL_TERMS``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from kilo_env.backend import njit
from kilo_env.metrics import connected_component_labels, error_shares, union_find_labels

# ``sim`` below is a :class:`kilo_env.core.SwarmSim` (not imported: the terms read only its
# arrays, so any object with the same attributes will do).
Sim = Any


class ShareInputs:
    """What the terms of one step are computed from: the simulator, the ground truth of every
    swarm, and quantities several terms share (computed once, on first use)."""

    def __init__(self, sim: Sim, truth: tuple[np.ndarray, np.ndarray] | None = None):
        self.sim = sim
        z_gt, var = ground_truth(sim) if truth is None else truth
        self.z_gt = z_gt
        """``(B,)`` the field's mean over the ROI."""
        self.var = var[:, None]
        """``(B, 1)`` the field's variance over the ROI."""

    @cached_property
    def estimate_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-robot (trueness, precision, accuracy) shares of the estimates, / Var."""
        return tuple(s / self.var for s in error_shares(self.sim.estimate, self.z_gt))

    @cached_property
    def spatial_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The same with z_i = the field at robot i's true position."""
        return tuple(s / self.var for s in error_shares(self.sim.true_field(), self.z_gt))

    @cached_property
    def giant(self) -> np.ndarray:
        """``(B, N)`` whether each robot is in its swarm's giant link component."""
        return in_giant_component(self.sim)


@dataclass(frozen=True)
class RewardTerm:
    """One reward term: ``shares(inputs) -> (B, N)`` per-robot shares of a dimensionless cost."""

    name: str
    doc: str
    shares: Callable[[ShareInputs], np.ndarray]


def _outside_roi(x: ShareInputs) -> np.ndarray:
    h = x.sim.field.roi_half_width_m
    return np.any(np.abs(x.sim.pos) > h, axis=-1) / x.sim.n_robots


REWARD_TERM_SPECS: tuple[RewardTerm, ...] = (
    RewardTerm("accuracy", "information-domain E_A / Var_ROI(field); share "
               "(z_i - z_gt)^2 / (N Var)", lambda x: x.estimate_errors[2]),
    RewardTerm("trueness", "E_T / Var; share (z_i - z_gt)(z_col - z_gt) / (N Var)",
               lambda x: x.estimate_errors[0]),
    RewardTerm("precision", "E_P / Var; share (z_i - z_col)^2 / (N Var)",
               lambda x: x.estimate_errors[1]),
    RewardTerm("spatial_accuracy", "accuracy with z_i = the field at robot i's true position",
               lambda x: x.spatial_errors[2]),
    RewardTerm("spatial_trueness", "trueness with z_i = the field at robot i's true position",
               lambda x: x.spatial_errors[0]),
    RewardTerm("spatial_precision", "precision with z_i = the field at robot i's true "
               "position", lambda x: x.spatial_errors[1]),
    RewardTerm("lost", "fraction of robots outside the giant component of the r_comm link "
               "graph", lambda x: (~x.giant) / x.sim.n_robots),
    RewardTerm("outside_roi", "fraction of robots outside the region of interest",
               _outside_roi),
)
"""The reward terms, declared once (see the module docstring)."""

REWARD_TERMS: tuple[str, ...] = tuple(t.name for t in REWARD_TERM_SPECS)
"""Names of every reward term, in declaration order (the allowed keys of
``kilo_env.env_config.EnvConfig.reward_weights``)."""
_SPECS = {t.name: t for t in REWARD_TERM_SPECS}
if len(_SPECS) != len(REWARD_TERM_SPECS):
    raise ValueError(f"REWARD_TERM_SPECS has duplicate names: {REWARD_TERMS}")

_KERNEL_TERMS = ("accuracy", "trueness", "precision", "spatial_accuracy", "spatial_trueness",
                 "spatial_precision", "lost", "outside_roi")
"""The terms :func:`shares_kernel` computes, in its output order."""
_KERNEL_INDEX = {name: k for k, name in enumerate(_KERNEL_TERMS)}


def swarm_values(shares: Mapping[str, np.ndarray]) -> np.ndarray:
    """Every term's swarm value ``(B, T)`` (the shares summed over the robots), in
    ``REWARD_TERMS`` order; one reduction when the shares are rows of the kernel's array."""
    base = shares[REWARD_TERMS[0]].base
    if (base is not None and _KERNEL_TERMS == REWARD_TERMS and base.ndim == 3
            and base.shape[0] == len(REWARD_TERMS)
            and all(shares[t].base is base for t in REWARD_TERMS)):
        return base.sum(axis=-1).T
    return np.stack([shares[t] for t in REWARD_TERMS]).sum(axis=-1).T


def term_table() -> str:
    """The reST table of :data:`REWARD_TERM_SPECS` (name, doc), as in the module docstring."""
    w = max(len(t.name) for t in REWARD_TERM_SPECS)
    rule = "=" * w + " " + "=" * (99 - w)
    rows = [f"{t.name:<{w}} {t.doc}" for t in REWARD_TERM_SPECS]
    return "\n".join([rule, *rows, rule])


if __doc__:  # None under python -OO
    __doc__ = __doc__.format(table=term_table())  # the table derives from the registry


def check_terms(terms: tuple[str, ...]) -> tuple[str, ...]:
    """``terms`` as a tuple, or ValueError naming an unknown one."""
    terms = tuple(terms)
    unknown = [t for t in terms if t not in _SPECS]
    if unknown:
        raise ValueError(f"unknown reward term(s) {unknown}; allowed terms: {REWARD_TERMS}")
    return terms


def ground_truth(sim: Sim) -> tuple[np.ndarray, np.ndarray]:
    """``(z_gt (B,), variance (B,))`` of every swarm, float64 (``SwarmSim.ground_truth``)."""
    z_gt, var = sim.ground_truth()
    return np.asarray(z_gt, dtype=np.float64), np.asarray(var, dtype=np.float64)


def reward_shares(sim: Sim, terms: tuple[str, ...] = REWARD_TERMS,
                  truth: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Per-robot shares ``(B, N)`` of the requested reward terms, in declaration order
    (computed by ``sim.backend``; both backends give the same values). ``truth``: the
    ``(z_gt, variance)`` of :func:`ground_truth` if already computed."""
    if terms is not REWARD_TERMS:
        wanted = set(check_terms(terms))
        terms = tuple(t for t in REWARD_TERMS if t in wanted)
    inputs = ShareInputs(sim, truth)
    kernel: dict[str, np.ndarray] = {}
    if sim.backend == "numba" and any(t in _KERNEL_INDEX for t in terms):
        kernel = _shares_numba(sim, terms, inputs)
    return {t: kernel[t] if t in kernel else _SPECS[t].shares(inputs) for t in terms}


def _row_means(x: np.ndarray) -> np.ndarray:
    """``x.mean(axis=-1)`` of a float64 ``(B, N)`` array, bit for bit (numpy's mean is this
    sum divided by the count), without ``mean``'s Python overhead."""
    return np.add.reduce(x, axis=-1) / x.shape[-1]


_GROUPS = {"est": ("accuracy", "trueness", "precision"),
           "sp": ("spatial_accuracy", "spatial_trueness", "spatial_precision")}


def _shares_numba(sim: Sim, terms: tuple[str, ...], inputs: ShareInputs) -> dict[str, np.ndarray]:
    """The built-in terms of ``terms`` with one compiled kernel; the means are numpy's, so
    every share is bit for bit the numpy path's. The shares are views of one array."""
    b, n = sim.n_swarms, sim.n_robots
    want_est = terms is REWARD_TERMS or any(t in terms for t in _GROUPS["est"])
    want_sp = terms is REWARD_TERMS or any(t in terms for t in _GROUPS["sp"])
    want_lost = "lost" in terms
    est = sim.estimate
    zc_est = _row_means(est) if want_est and n else np.zeros(b)
    spatial = sim.true_light if want_sp else est  # read only
    zc_sp = _row_means(spatial) if want_sp and n else np.zeros(b)
    giant = inputs.giant if want_lost else np.zeros((b, n), dtype=bool)
    out = np.empty((len(_KERNEL_TERMS), b, n))
    shares_kernel(out, est, zc_est, spatial, zc_sp, inputs.z_gt, inputs.var.reshape(b), giant,
                  sim.pos, float(sim.field.roi_half_width_m), want_est, want_sp, want_lost,
                  "outside_roi" in terms)
    if terms is REWARD_TERMS and _KERNEL_TERMS == REWARD_TERMS:
        return dict(zip(REWARD_TERMS, out, strict=True))
    return {name: out[_KERNEL_INDEX[name]] for name in terms if name in _KERNEL_INDEX}


def in_giant_component(sim: Sim) -> np.ndarray:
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
    ``_KERNEL_TERMS`` (accuracy, trueness, precision, the spatial three, lost,
    outside_roi), as ``reward.reward_shares``; only the wanted groups are written."""
    b = est.shape[0]
    n = est.shape[1]
    nn = max(n, 1)
    for s in range(b):  # one simple loop per group and swarm (the compiler vectorises them)
        z = z_gt[s]
        vv = var[s]
        if want_est:
            zc = zc_est[s]
            for k in range(n):
                dev = est[s, k] - z
                out[0, s, k] = (dev * dev / nn) / vv
                out[1, s, k] = (dev * (zc - z) / nn) / vv
                dc = est[s, k] - zc
                out[2, s, k] = (dc * dc / nn) / vv
        if want_sp:
            zc = zc_sp[s]
            for k in range(n):
                dev = spatial[s, k] - z
                out[3, s, k] = (dev * dev / nn) / vv
                out[4, s, k] = (dev * (zc - z) / nn) / vv
                dc = spatial[s, k] - zc
                out[5, s, k] = (dc * dc / nn) / vv
        if want_lost:
            for k in range(n):
                out[6, s, k] = 0.0 if giant[s, k] else 1.0 / n
        if want_out:
            for k in range(n):
                outside = abs(pos[s, k, 0]) > half_width or abs(pos[s, k, 1]) > half_width
                out[7, s, k] = 1.0 / n if outside else 0.0
