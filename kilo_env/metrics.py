"""Swarm metrics (as in the paper): estimation errors, coverage, network and ROI statistics.

All functions are pure and vectorised over robots. Units: metres for positions and
distances, m^2 for areas; estimation errors are in the squared units of the values passed
in (sensor units^2, or dimensionless if the caller normalises first).

With individual values ``z_i`` and ``z_col = mean_i z_i``::

    E_T = (z_col - z_gt)^2          (truthfulness / collective error)
    E_P = mean_i (z_i - z_col)^2    (precision / disagreement)
    E_A = mean_i (z_i - z_gt)^2     (accuracy) = E_T + E_P

Scale: nothing here is O(N^2) in memory or worse than ~O(N log N) in time for the swarms
the simulator runs (1,000,000 robots: ~7 s for all of ``env.metrics()``, see the ``metrics``
row of ``kilo-env bench``). The pairs come from a cell list (or the simulation's own link
list), the components from union-find, the coverage from one compiled pass over each
circle's neighbours, lambda2 from a multigrid-preconditioned sparse eigensolver. Small swarms
keep the dense reference computations (bit for bit the values recorded before):
lambda2 up to :data:`DENSE_EIG_MAX_N` robots, the coverage up to
:data:`DENSE_COVERAGE_MAX_N`.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import numpy as np

from kilo_env import backend as kb
from kilo_env.backend import njit

__all__ = [
    "averaging_matrix",
    "component_agreement",
    "connected_component_labels",
    "coverage_area",
    "error_shares",
    "estimation_errors",
    "giant_component_size",
    "link_pairs",
    "network_metrics",
    "radial_distribution",
    "robots_in_roi",
    "second_eigenvalue",
    "second_eigenvalue_of_pairs",
    "time_to_consensus",
    "time_to_threshold",
    "track_below",
]

TWO_PI = 2.0 * np.pi
DENSE_PAIR_LIMIT = 2000
"""Above this many points :func:`link_pairs` uses a cell list (numba) or cKDTree (numpy)."""
DENSE_EIG_MAX_N = 512
"""Largest graph whose lambda2 comes from the dense eigvalsh (the reference); sparse above."""
DENSE_COVERAGE_MAX_N = 256
"""Largest swarm whose coverage runs the vectorised reference (sorting its centres)."""
_DEFAULT_RADIAL_BINS = np.linspace(0.0, 0.7, 29)


def _scalar_or_array(x: np.ndarray) -> float | np.ndarray:
    return float(x) if np.ndim(x) == 0 else x


def _as_points(positions) -> np.ndarray:
    pts = np.asarray(positions, dtype=float)
    if pts.size == 0:
        return pts.reshape(0, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {pts.shape}")
    return pts


# --------------------------------------------------------------------------- estimation


def estimation_errors(values, z_gt):
    """Return ``(E_T, E_P, E_A)`` for estimates ``values``.

    values: shape (N,) or batched (..., N); robots on the last axis.
    z_gt: scalar, or array broadcastable to the batch shape (...).
    Returns three floats for 1-D input, else three arrays shaped (...). NaN when N == 0.
    E_A equals E_T + E_P up to float rounding.
    """
    v = np.asarray(values, dtype=float)
    z = np.asarray(z_gt, dtype=float)
    if v.shape[-1:] == (0,):
        nan = np.full(v.shape[:-1], np.nan)
        return _scalar_or_array(nan), _scalar_or_array(nan.copy()), _scalar_or_array(nan.copy())
    z_col = v.mean(axis=-1)
    e_t = (z_col - z) ** 2
    e_p = np.mean((v - z_col[..., None]) ** 2, axis=-1)
    e_a = np.mean((v - z[..., None]) ** 2, axis=-1)
    e_t, e_p, e_a = (np.array(x) for x in np.broadcast_arrays(e_t, e_p, e_a))
    return _scalar_or_array(e_t), _scalar_or_array(e_p), _scalar_or_array(e_a)


def error_shares(values, z_gt):
    """Per-robot shares ``(t_share, p_share, a_share)`` of E_T, E_P, E_A.

    Each has the shape of ``values`` ((N,) or (..., N)) and sums over the last axis to the
    corresponding total of :func:`estimation_errors`::

        a_share_i = (z_i - z_gt)^2 / N
        p_share_i = (z_i - z_col)^2 / N
        t_share_i = (z_i - z_gt) * (z_col - z_gt) / N   (may be negative)
    """
    v = np.asarray(values, dtype=float)
    z = np.asarray(z_gt, dtype=float)[..., None]
    n = v.shape[-1]
    z_col = v.mean(axis=-1, keepdims=True) if n else np.zeros(v.shape[:-1] + (1,))
    dev_gt = v - z
    a_share = dev_gt**2 / max(n, 1)
    p_share = (v - z_col) ** 2 / max(n, 1)
    t_share = dev_gt * (z_col - z) / max(n, 1)
    shares = np.broadcast_arrays(t_share, p_share, a_share)
    return tuple(np.array(x) for x in shares)


# --------------------------------------------------------------------------- coverage


def coverage_area(positions, radius_m: float = 0.05, pairs=None) -> float:
    """Exact area (m^2) of the union of disks of radius ``radius_m`` around ``positions``.

    positions: (N, 2) in metres. Uses Green's theorem: the union's boundary is made of the
    arcs of each circle not covered by any other disk; each uncovered arc [t1, t2] of the
    circle centred (cx, cy) contributes
    0.5 * (r^2 (t2 - t1) + r (cx (sin t2 - sin t1) - cy (cos t2 - cos t1))).
    Identical centres are merged first.

    pairs: optional ``(i, j)`` index arrays of (at least) every pair of centres closer than
    ``2 * radius_m`` (e.g. the link list of the simulation when its range is >= 2 r); pairs
    farther apart are ignored. Without it the pairs are searched (:func:`link_pairs`).

    Cost: O(N + P log P) time, O(N + P) memory for P intersecting pairs, never N x N. Up to
    :data:`DENSE_COVERAGE_MAX_N` centres the vectorised reference below runs (bit for bit the
    values recorded before); above, one compiled pass over the pairs of each circle (numba
    backend) or the same vectorised code on the given pairs (numpy backend).
    """
    pts = _as_points(positions)
    r = float(radius_m)
    if pts.shape[0] == 0 or r <= 0.0:
        return 0.0
    if pts.shape[0] <= DENSE_COVERAGE_MAX_N:
        return _coverage_reference(pts, r)
    if pairs is None:
        i, j = link_pairs(pts, 2.0 * r)
    else:
        i = np.ascontiguousarray(pairs[0], dtype=np.int64)
        j = np.ascontiguousarray(pairs[1], dtype=np.int64)
    if kb.get_backend() == "numba":
        x = np.ascontiguousarray(pts[:, 0])
        y = np.ascontiguousarray(pts[:, 1])
        return float(coverage_kernel(x, y, i, j, r))
    return _coverage_from_pairs(pts, i, j, r)


def _coverage_reference(pts: np.ndarray, r: float) -> float:
    """The vectorised union-of-disks area (small N: merges identical centres by sorting)."""
    pts = np.unique(pts, axis=0)
    i, j = link_pairs(pts, 2.0 * r)
    return _green_union(pts, i, j, r, pts.shape[0])


def _coverage_from_pairs(pts: np.ndarray, i: np.ndarray, j: np.ndarray, r: float) -> float:
    """:func:`_green_union` on given pairs; identical centres merged through the pairs
    (a centre equal to one of lower index is dropped with its pairs)."""
    same = np.all(pts[i] == pts[j], axis=1)
    n_unique = pts.shape[0]
    if same.any():
        dup = np.zeros(pts.shape[0], dtype=bool)
        dup[j[same]] = True
        n_unique -= int(np.count_nonzero(dup))
        keep = ~(dup[i] | dup[j])
        i, j = i[keep], j[keep]
    return _green_union(pts - pts.mean(axis=0), i, j, r, n_unique)


def _green_union(pts: np.ndarray, i: np.ndarray, j: np.ndarray, r: float,
                 n_unique: int) -> float:
    full = n_unique * np.pi * r * r  # Green integral over every full circle
    if i.size == 0:
        return float(full)
    d_vec = pts[j] - pts[i]
    d = np.hypot(d_vec[:, 0], d_vec[:, 1])
    if pts.shape[0] > DENSE_COVERAGE_MAX_N:  # given pairs may include farther ones
        near = d < 2.0 * r
        i, j, d_vec, d = i[near], j[near], d_vec[near], d[near]
        if i.size == 0:
            return float(full)
    half = np.arccos(np.clip(d / (2.0 * r), 0.0, 1.0))  # half-width of covered arc, <= pi/2
    phi = np.arctan2(d_vec[:, 1], d_vec[:, 0])  # direction i -> j, seen from circle i
    owner = np.concatenate([i, j])
    centre = np.concatenate([phi, phi + np.pi])
    half = np.concatenate([half, half])

    start = np.mod(centre - half, TWO_PI)
    end = start + 2.0 * half
    wrap = end > TWO_PI  # split intervals crossing 2*pi into [start, 2pi] + [0, end - 2pi]
    owner = np.concatenate([owner, owner[wrap]])
    start = np.concatenate([start, np.zeros(np.count_nonzero(wrap))])
    end = np.concatenate([np.minimum(end, TWO_PI), end[wrap] - TWO_PI])

    # Merge the intervals of each circle: sort by (owner, start); offsetting each circle's
    # angles by 4*pi*owner lets one running maximum serve all circles at once.
    order = np.lexsort((start, owner))
    owner, start, end = owner[order], start[order], end[order]
    offset = 2.0 * TWO_PI * owner
    run_end = np.maximum.accumulate(end + offset)
    new = np.ones(owner.size, dtype=bool)
    new[1:] = (owner[1:] != owner[:-1]) | (start[1:] + offset[1:] > run_end[:-1])
    first = np.flatnonzero(new)
    m_owner = owner[first]
    m_start = start[first]
    m_end = np.maximum.reduceat(end, first)

    cx, cy = pts[m_owner, 0], pts[m_owner, 1]
    covered = 0.5 * (
        r * r * (m_end - m_start)
        + r * (cx * (np.sin(m_end) - np.sin(m_start)) - cy * (np.cos(m_end) - np.cos(m_start)))
    )
    return float(full - covered.sum())


# --------------------------------------------------------------------------- network


def link_pairs(positions, r_link_m: float = 0.10) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i, j)`` (int64, i < j, sorted) of all pairs closer than ``r_link_m``.

    positions: (N, 2) metres. Strict inequality (``dx*dx + dy*dy < r_link^2``). Dense
    O(N^2) for N <= 2000; beyond, the numba cell list of :mod:`kilo_env.pairs` (numba
    backend, O(N) time and memory) or scipy's cKDTree (numpy backend).
    """
    pts = _as_points(positions)
    n = pts.shape[0]
    r2 = float(r_link_m) ** 2
    empty = np.zeros(0, dtype=np.int64)
    if n < 2 or r_link_m <= 0:
        return empty, empty.copy()
    if n > DENSE_PAIR_LIMIT:
        if kb.get_backend() == "numba":
            from kilo_env.pairs import BRUTE_MAX_N, MODE_NODIST, pairs_batch

            i, j, _ = pairs_batch(np.ascontiguousarray(pts[None], dtype=np.float64),
                                  float(r_link_m), MODE_NODIST, BRUTE_MAX_N)
            return i, j
        from scipy.spatial import cKDTree

        pairs = cKDTree(pts).query_pairs(float(r_link_m), output_type="ndarray")
        pairs = np.sort(pairs.astype(np.int64).reshape(-1, 2), axis=1)
        diff = pts[pairs[:, 0]] - pts[pairs[:, 1]]
        pairs = pairs[np.einsum("ij,ij->i", diff, diff) < r2]
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        return pairs[:, 0].copy(), pairs[:, 1].copy()
    dx = pts[:, 0, None] - pts[None, :, 0]
    dy = pts[:, 1, None] - pts[None, :, 1]
    close = np.triu(dx * dx + dy * dy < r2, k=1)
    i, j = np.nonzero(close)
    return i.astype(np.int64), j.astype(np.int64)


def _adjacency_from_pairs(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    adj = np.zeros((n, n), dtype=bool)
    adj[i, j] = True
    adj[j, i] = True
    return adj


def averaging_matrix(adjacency) -> np.ndarray:
    """Row-stochastic averaging matrix ``W = D^-1 (I + A)``, ``D = diag(1 + degree)``.

    adjacency: (N, N) symmetric boolean (or 0/1) matrix; the diagonal is ignored.
    Returns W, float (N, N). The definition, dense: the metrics never build it
    (:func:`second_eigenvalue_of_pairs` works on the link list).
    """
    a = np.asarray(adjacency).astype(bool)
    n = a.shape[0]
    m = a.astype(float)
    np.fill_diagonal(m, 1.0)
    return m / m.sum(axis=1, keepdims=True) if n else m


def second_eigenvalue(adjacency) -> float:
    """Second largest eigenvalue modulus of :func:`averaging_matrix` (consensus speed).

    adjacency: (N, N) symmetric boolean matrix, dense or ``scipy.sparse``. The eigenvalues of
    ``W = D^-1 (I + A)`` are those of the symmetric similar matrix D^-1/2 (I + A) D^-1/2.
    Returns 1.0 (to rounding) for a disconnected graph and 0.0 for N <= 1. See
    :func:`second_eigenvalue_of_pairs` (what runs: dense eigvalsh for small N, sparse
    beyond).
    """
    if _is_sparse(adjacency):
        a = adjacency.tocoo()
        keep = a.row < a.col
        rows = np.concatenate([a.row[keep], a.col[a.row > a.col]])
        cols = np.concatenate([a.col[keep], a.row[a.row > a.col]])
        nz = np.concatenate([a.data[keep], a.data[a.row > a.col]]) != 0
        return second_eigenvalue_of_pairs(rows[nz], cols[nz], a.shape[0])
    a = np.asarray(adjacency).astype(bool)
    n = a.shape[0]
    if n <= DENSE_EIG_MAX_N:
        return _second_eigenvalue_dense(a)
    i, j = np.nonzero(np.triu(a | a.T, 1))
    return second_eigenvalue_of_pairs(i, j, n)


def _is_sparse(x) -> bool:
    try:
        import scipy.sparse as sp
    except ImportError:  # pragma: no cover - scipy is a dependency
        return False
    return sp.issparse(x)


def _second_eigenvalue_dense(a: np.ndarray) -> float:
    """The reference: numpy.linalg.eigvalsh of D^-1/2 (I + A) D^-1/2 (O(N^2) memory,
    O(N^3) time)."""
    n = a.shape[0]
    if n <= 1:
        return 0.0
    m = a.astype(float)
    np.fill_diagonal(m, 1.0)
    s = 1.0 / np.sqrt(m.sum(axis=1))
    eig = np.linalg.eigvalsh(s[:, None] * m * s[None, :])
    mod = np.sort(np.abs(eig))[::-1]
    return float(mod[1])


def second_eigenvalue_of_pairs(i, j, n: int, labels: np.ndarray | None = None) -> float:
    """:func:`second_eigenvalue` of the graph with ``n`` nodes and edges ``(i, j)``.

    The second largest eigenvalue modulus (SLEM) of ``W = D^-1 (I + A)``: 0.0 for n <= 1;
    for n <= :data:`DENSE_EIG_MAX_N` the dense reference (eigvalsh, as before: 1.0 to
    rounding for a disconnected graph); beyond, no N x N array is made:

    * disconnected (``labels``: the component labels if known): exactly 1.0, the
      eigenvalue 1 has one eigenvector per component;
    * connected: lambda2 = 1 - mu2 from the smallest nonzero eigenvalue mu2 of the pencil
      ``(D - I - A) x = mu D x`` (the same spectrum as ``I - W``), by LOBPCG with an
      aggregation multigrid preconditioner (see the "sparse lambda2" section below; ARPACK
      if that fails). The most negative eigenvalue of W is >= 2 / max(D) - 1 (``I + A + D``
      is ``2 I`` plus the signless Laplacian, positive semidefinite), so it only has to be
      computed (ARPACK) when mu2 > 2 / max(D), which only small, dense graphs reach.

    Accuracy: on swarm graphs the sparse values agree with the dense reference to ~1e-13
    (the tests ask for 1e-10). Cost ~O(N + E) per LOBPCG iteration, ~10 iterations whatever
    N (1,000,000 robots: ~4 s). Edges may repeat or come in either order.
    """
    i = np.asarray(i, dtype=np.int64).ravel()
    j = np.asarray(j, dtype=np.int64).ravel()
    n = int(n)
    if n <= 1:
        return 0.0
    if n <= DENSE_EIG_MAX_N:
        return _second_eigenvalue_dense(_adjacency_from_pairs(i, j, n))
    if labels is None:
        labels = connected_component_labels(i, j, n)
    if np.any(labels != labels[0]):
        return 1.0
    return _second_eigenvalue_sparse(i, j, n)


def connected_component_labels(i, j, n: int) -> np.ndarray:
    """Component label of each of ``n`` nodes given the edge list ``(i, j)``; pure numpy.

    Hook-and-jump (Shiloach-Vishkin style) label propagation. Each label is the smallest
    node index of its component. Returns int64 array (n,).
    """
    i = np.asarray(i, dtype=np.int64).ravel()
    j = np.asarray(j, dtype=np.int64).ravel()
    parent = np.arange(n, dtype=np.int64)
    if i.size == 0:
        return parent
    if (kb.get_backend() == "numba" and i.size == j.size
            and min(i.min(), j.min()) >= 0 and max(i.max(), j.max()) < n):
        return union_find_labels(i, j, n)  # union-find, the same labels
    while True:
        pi, pj = parent[i], parent[j]
        differ = pi != pj
        if not differ.any():
            return parent
        pi, pj = pi[differ], pj[differ]
        # hook each root onto the smallest root it touches (parent[x] <= x always holds)
        np.minimum.at(parent, pi, pj)
        np.minimum.at(parent, pj, pi)
        while True:  # pointer jumping until every node points at a root
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand


def giant_component_size(i, j, n: int) -> int:
    """Size of the largest connected component of the graph with ``n`` nodes, edges (i, j)."""
    if n <= 0:
        return 0
    return int(np.bincount(connected_component_labels(i, j, n), minlength=n).max())


def network_metrics(positions, r_link_m: float = 0.10, pairs=None,
                    labels: np.ndarray | None = None) -> dict:
    """Network statistics of the link graph (link when closer than ``r_link_m`` metres).

    positions: (N, 2) metres. pairs: optional ``(i, j)`` (i < j, each pair once) of exactly
    the pairs closer than ``r_link_m`` (e.g. the simulation's link list); searched with
    :func:`link_pairs` if not given. labels: optional component labels of that graph
    (:func:`connected_component_labels`), computed if not given. Returns a dict with
    ``mean_degree`` (2E/N, float), ``n_edges`` (int), ``giant_component`` (int),
    ``n_components`` (int), ``n_outside_giant`` (int, robots not in the giant component:
    ``N - giant_component``; they may well be in other components), ``n_isolated`` (int,
    robots with no link at all: the components of size 1) and ``lambda2`` (float, see
    :func:`second_eigenvalue_of_pairs`). Components by union-find (numba) or label
    propagation (numpy), O(N + E); nothing is N x N beyond the dense lambda2 of small N.
    """
    pts = _as_points(positions)
    n = pts.shape[0]
    if n == 0:
        return {
            "mean_degree": 0.0,
            "n_edges": 0,
            "giant_component": 0,
            "n_components": 0,
            "n_outside_giant": 0,
            "n_isolated": 0,
            "lambda2": 0.0,
        }
    if pairs is None:
        i, j = link_pairs(pts, r_link_m)
    else:
        i = np.asarray(pairs[0], dtype=np.int64).ravel()
        j = np.asarray(pairs[1], dtype=np.int64).ravel()
    if labels is None:
        labels = connected_component_labels(i, j, n)
    sizes = np.bincount(labels, minlength=n)
    giant = int(sizes.max())
    return {
        "mean_degree": 2.0 * i.size / n,
        "n_edges": int(i.size),
        "giant_component": giant,
        "n_components": int(np.count_nonzero(sizes)),
        "n_outside_giant": int(n - giant),
        "n_isolated": int(np.count_nonzero(sizes == 1)),
        "lambda2": second_eigenvalue_of_pairs(i, j, n, labels),
    }


def component_agreement(values, labels, gap_tol: float) -> tuple[float, float, int]:
    """How far the link components agree: ``(giant_mean, giant_E_P, n_disagreeing)``.

    values: (N,) the robots' estimates; labels: (N,) their component labels
    (:func:`connected_component_labels`: a label is the smallest robot index of its
    component). The giant component is the largest, ties to the smallest label (as
    ``kilo_env.reward.in_giant_component``). ``giant_E_P = mean_{i in giant} (z_i -
    giant_mean)^2``, the precision error inside the giant component (units of ``values``
    squared). ``n_disagreeing``: the components other than the giant whose mean estimate
    differs from ``giant_mean`` by strictly more than ``gap_tol`` (units of ``values``).
    NaN, NaN, 0 for N == 0. O(N) time and memory (bincounts over the labels).
    """
    v = np.asarray(values, dtype=float).ravel()
    lab = np.asarray(labels, dtype=np.int64).ravel()
    if v.shape != lab.shape:
        raise ValueError(f"values and labels differ in shape: {v.shape} vs {lab.shape}")
    if not gap_tol >= 0.0:
        raise ValueError(f"gap_tol must be a number >= 0, got {gap_tol!r}")
    n = v.size
    if n == 0:
        return math.nan, math.nan, 0
    sizes = np.bincount(lab, minlength=n)
    g = int(np.argmax(sizes))  # the first maximum: the smallest label
    means = np.bincount(lab, weights=v, minlength=n)[sizes > 0] / sizes[sizes > 0]
    comp = np.flatnonzero(sizes)
    g_mean = float(means[comp == g][0])
    inside = v[lab == g]
    giant_ep = float(np.mean((inside - inside.mean()) ** 2))
    n_dis = int(np.count_nonzero((np.abs(means - g_mean) > gap_tol) & (comp != g)))
    return g_mean, giant_ep, n_dis


# --------------------------------------------------------------------------- sparse lambda2
#
# lambda2 of a connected graph beyond DENSE_EIG_MAX_N nodes, without any N x N array:
# the smallest nonzero eigenvalue mu2 of the pencil  L x = mu D x  (L = Deg - A the
# combinatorial Laplacian, D = I + Deg) has the eigenvalues of I - D^-1 (I + A), so
# lambda2 = 1 - mu2. mu2 comes from LOBPCG (block of 2, the constants projected out) with an
# aggregation multigrid preconditioner: levels of weighted graphs, each node of a coarse
# graph an aggregate of <= 4 nodes (two rounds of matching along the strongest edges), the
# coarse Laplacian the Galerkin one of piecewise constant interpolation (its edge weights:
# the edges between two aggregates), damped Jacobi smoothing, a W-cycle with over-correction,
# the coarsest graph (<= 120 nodes) by a dense pseudo-inverse; its lowest modes are the
# start vectors. Every O(N) step runs in the serial compiled kernels at the end of this
# module (no BLAS threads on tall arrays: the results do not depend on the thread count);
# LAPACK only sees the coarsest graph and the 6 x 6 Rayleigh-Ritz matrices.

_STATS: dict[str, int] = {}
"""LOBPCG iterations of the last sparse lambda2 (diagnostics)."""
_COARSEST_N = 120
"""The hierarchy stops at this many coarse nodes (dense pseudo-inverse)."""
_COARSEST_MAX_N = 1500
"""A graph that does not coarsen below this (none seen) takes the ARPACK fallback."""
_LOBPCG_BLOCK = 2
_LOBPCG_MAXITER = 60
_STEP_TOL = 1e-9
"""LOBPCG converged when an iteration lowers mu by at most this much relatively ..."""
_RESIDUAL_TOL = 1e-4
"""... and the residual norm is at most this times mu."""
_OVER_CORRECTION = 1.5
"""The coarse correction is scaled by this (piecewise constant interpolation undershoots)."""
_W_LEVELS = 99
"""Levels (from the finest) that repeat their coarse correction (W-cycle); V below."""
_JACOBI = 2.0 / 3.0
"""Damped Jacobi weight (the spectral radius of Deg^-1 L is <= 2)."""


class _Graph(NamedTuple):
    """Weighted graph in CSR form without the diagonal; ``w`` empty: unit weights.
    ``deg``: weighted degree (the Laplacian's diagonal)."""

    indptr: np.ndarray
    indices: np.ndarray
    w: np.ndarray
    deg: np.ndarray


class _Hierarchy:
    """The multigrid levels of a connected graph (see the comment above)."""

    def __init__(self, graph: _Graph, mass: np.ndarray):
        self.graphs = [graph]
        self.w_levels = _W_LEVELS
        self.over = _OVER_CORRECTION
        self.aggs: list[np.ndarray] = []
        self.mass = [mass]
        g = graph
        while g.deg.shape[0] > _COARSEST_N:
            n = g.deg.shape[0]
            first, n1 = match_pairs(g.indptr, g.indices, g.w, n)
            g1 = _coarsen(g, first, n1)
            second, n2 = match_pairs(g1.indptr, g1.indices, g1.w, n1)
            agg = second[first]
            if n2 > 0.75 * n:  # matchings hardly coarsen star-like graphs: neighbourhoods do
                agg, n2 = neighbourhood_aggregates(g.indptr, g.indices, n)
                if n2 > 0.75 * n:
                    break
                g = _coarsen(g, agg, n2)
            else:
                g = _coarsen(g1, second, n2)
            self.aggs.append(agg)
            self.graphs.append(g)
            self.mass.append(np.bincount(agg, weights=self.mass[-1], minlength=n2))
        self.complete = g.deg.shape[0] <= _COARSEST_MAX_N
        if not self.complete:  # no hierarchy for this graph: the caller falls back
            return
        self.coarse = _dense_laplacian(g)
        e, v = np.linalg.eigh(self.coarse)
        keep = e > 1e-9 * max(e[-1], 1e-300)
        self.coarse_pinv = (v[:, keep] / e[keep]) @ v[:, keep].T

    def start_vectors(self, k: int) -> np.ndarray:
        """The ``k`` lowest nonconstant modes of the coarsest pencil, interpolated (seeded
        random vectors where the coarsest graph has too few nodes)."""
        b = self.mass[-1]
        if b.shape[0] <= k:
            n = self.graphs[0].deg.shape[0]
            return np.random.default_rng(0).standard_normal((n, k))
        s = 1.0 / np.sqrt(b)
        e, v = np.linalg.eigh(s[:, None] * self.coarse * s[None, :])
        x = s[:, None] * v[:, 1:k + 1]
        for agg in reversed(self.aggs):
            x = x[agg]
        return np.ascontiguousarray(x)

    def apply(self, rhs: np.ndarray, level: int = 0) -> np.ndarray:
        """One W-cycle for ``L x = rhs`` (rhs ``(n, k)``): symmetric positive semidefinite."""
        if level == len(self.aggs):
            return dense_times(self.coarse_pinv, rhs)
        g, agg = self.graphs[level], self.aggs[level]
        x = jacobi_start(g.deg, rhs, _JACOBI)
        res = segment_sum(residual(g.indptr, g.indices, g.w, g.deg, x, rhs), agg,
                          self.graphs[level + 1].deg.shape[0])
        e = self.apply(res, level + 1)
        if level < self.w_levels and level + 1 < len(self.aggs):
            c = self.graphs[level + 1]
            e += self.apply(residual(c.indptr, c.indices, c.w, c.deg, e, res), level + 1)
        add_gathered(x, e, agg, self.over)
        jacobi_step(g.indptr, g.indices, g.w, g.deg, x, rhs, _JACOBI)
        return x


def _coarsen(g: _Graph, agg: np.ndarray, nagg: int) -> _Graph:
    indptr, indices, w = coarse_graph(g.indptr, g.indices, g.w, agg, nagg)
    return _Graph(indptr, indices, w, row_sums(indptr, w))


def _dense_laplacian(g: _Graph) -> np.ndarray:
    n = g.deg.shape[0]
    lap = np.zeros((n, n))
    rows = np.repeat(np.arange(n), np.diff(g.indptr))
    w = g.w if g.w.shape[0] else np.ones(g.indices.shape[0])
    np.add.at(lap, (rows, g.indices), -w)
    lap[np.arange(n), np.arange(n)] += g.deg
    return lap


def _second_eigenvalue_sparse(i: np.ndarray, j: np.ndarray, n: int) -> float:
    """SLEM of ``D^-1 (I + A)`` of a connected graph of n > DENSE_EIG_MAX_N nodes (see
    :func:`second_eigenvalue_of_pairs`)."""
    indptr, indices = csr_graph(i, j, n)
    deg = np.diff(indptr).astype(np.float64)
    graph = _Graph(indptr, indices, np.zeros(0), deg)
    d = 1.0 + deg
    mu2 = _mu2(graph, d)
    lam2 = 1.0 - mu2
    if mu2 * float(d.max()) <= 2.0:  # then the most negative eigenvalue is > -lam2
        return lam2
    return max(lam2, -_lowest_eigenvalue(graph, d))


def _mu2(graph: _Graph, d: np.ndarray) -> float:
    """Smallest eigenvalue of ``L x = mu D x`` on the D-orthogonal complement of the
    constants (see :func:`_lobpcg`): first with the fast preconditioner (W-cycle,
    over-correction); if that stagnates, with the plain V-cycle (positive definite for any
    graph); if that fails too, ARPACK."""
    h = _Hierarchy(graph, d)
    if not h.complete:
        return _mu2_arpack(graph, d)
    k = min(_LOBPCG_BLOCK, d.shape[0] - 1)
    for w_levels, over, maxiter in ((_W_LEVELS, _OVER_CORRECTION, _LOBPCG_MAXITER),
                                    (0, 1.0, 10 * _LOBPCG_MAXITER)):
        h.w_levels, h.over = w_levels, over
        mu = _lobpcg(graph, d, h, k, maxiter)
        if mu is not None:
            return mu
    warnings.warn("lambda2: LOBPCG did not converge; using ARPACK (slow)", RuntimeWarning,
                  stacklevel=3)
    return _mu2_arpack(graph, d)


def _lobpcg(graph: _Graph, d: np.ndarray, h: _Hierarchy, k: int, maxiter: int
            ) -> float | None:
    """LOBPCG for the lowest eigenvalue of ``L x = mu D x`` with x D-orthogonal to the
    constants (basis: the Ritz vectors X, the preconditioned residuals W, the last update P;
    the Rayleigh-Ritz step in the small space; preconditioner ``h.apply``). Every Ritz value
    is an upper bound of mu2. Converged when an iteration lowered mu by <= 1e-9 mu and the
    residual ``|L x - mu D x|_{D^-1}`` is <= 1e-4 mu (then mu - mu2 <~ 1e-8 mu^2 / gap).
    None when not converged within ``maxiter`` iterations."""
    ones = np.full(d.shape[0], 1.0 / math.sqrt(d.sum()))  # D-normalised constants
    dones = d * ones

    def lap(x):
        return laplacian_times(graph.indptr, graph.indices, graph.w, graph.deg, x)

    x = subtract_outer(h.start_vectors(k), ones, dones)
    ax = lap(x)
    zero = np.zeros_like(x)
    x, ax, _, _, e = _rayleigh_ritz(x, zero, zero, ax, zero, zero, d, k)
    p, ap = zero, zero
    mu_old = float(e[0])
    for it in range(1, maxiter + 1):
        res, norm2 = ritz_residual(ax, x, d, e)
        if it > 1 and mu_old - float(e[0]) <= _STEP_TOL * abs(mu_old) + 1e-16:
            if math.sqrt(norm2) <= _RESIDUAL_TOL * abs(float(e[0])) + 1e-14:
                _STATS["iterations"] = it - 1
                return float(e[0])
        mu_old = float(e[0])
        w = subtract_outer(h.apply(res), ones, dones)
        aw = lap(w)
        x, ax, p, ap, e = _rayleigh_ritz(x, w, p, ax, aw, ap, d, k)
    return None


def _mu2_arpack(graph: _Graph, d: np.ndarray) -> float:
    """1 - the largest eigenvalue of D^-1/2 (I + A) D^-1/2 with its top eigenvector
    ``sqrt(d)`` projected out (ARPACK; slow for large graphs)."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    n = d.shape[0]
    s = 1.0 / np.sqrt(d)
    top = np.sqrt(d) / math.sqrt(d.sum())

    def times(v):
        v = np.asarray(v, dtype=np.float64).reshape(n, -1)
        y = v - s[:, None] * laplacian_times(graph.indptr, graph.indices, graph.w, graph.deg,
                                             np.ascontiguousarray(s[:, None] * v))
        y -= np.outer(top, top @ v)
        return y.reshape(-1) if y.shape[1] == 1 else y

    op = LinearOperator((n, n), matvec=times, dtype=np.float64)
    return 1.0 - float(eigsh(op, k=1, which="LA", tol=1e-13, return_eigenvectors=False)[0])


def _symmetric(h: np.ndarray) -> np.ndarray:
    return 0.5 * (h + h.T)


def _rayleigh_ritz(x, w, p, ax, aw, ap, d, k):
    """The ``k`` lowest Ritz pairs of ``L x = mu D x`` on span(x, w, p) (D-orthonormalised in
    the small space, near-dependent directions dropped) and the next LOBPCG direction
    ``p`` (the w, p part of the new x). Returns ``(x, Lx, p, Lp, mu)``."""
    g_a, g_b = gram_pair(x, w, p, ax, aw, ap, d)
    g_a, g_b = _symmetric(g_a), _symmetric(g_b)
    scale = np.sqrt(np.maximum(np.diag(g_b), 0.0))
    live = scale > 1e-300
    scale = np.where(live, 1.0 / np.where(live, scale, 1.0), 0.0)
    g_a = scale[:, None] * g_a * scale[None, :]
    g_b = scale[:, None] * g_b * scale[None, :]
    eb, vb = np.linalg.eigh(g_b)
    keep = eb > 1e-12 * eb[-1]
    c = vb[:, keep] / np.sqrt(eb[keep])
    ea, va = np.linalg.eigh(_symmetric(c.T @ g_a @ c))
    y = np.ascontiguousarray(scale[:, None] * (c @ va[:, :k]))
    x, ax, p, ap = combine(x, w, p, ax, aw, ap, y)
    return x, ax, p, ap, ea[:k]


def _lowest_eigenvalue(graph: _Graph, d: np.ndarray) -> float:
    """Smallest eigenvalue of D^-1/2 (I + A) D^-1/2 (ARPACK), when the bound is not enough."""
    from scipy.sparse.linalg import LinearOperator, eigsh

    n = d.shape[0]
    s = 1.0 / np.sqrt(d)

    def times(v):
        v = np.asarray(v, dtype=np.float64).reshape(n, -1)
        y = laplacian_times(graph.indptr, graph.indices, graph.w, graph.deg,
                            np.ascontiguousarray(s[:, None] * v))
        return (v - s[:, None] * y).reshape(-1) if y.shape[1] == 1 else v - s[:, None] * y

    op = LinearOperator((n, n), matvec=times, dtype=np.float64)
    return float(eigsh(op, k=1, which="SA", tol=1e-13, return_eigenvectors=False)[0])


# --------------------------------------------------------------------------- spatial / time


def robots_in_roi(positions, half_width_m: float = 0.45) -> int:
    """Number of robots with |x| <= h and |y| <= h (ROI centred at the origin, metres)."""
    pts = _as_points(positions)
    return int(np.count_nonzero(np.all(np.abs(pts) <= half_width_m, axis=1)))


def radial_distribution(positions, center=(0.0, 0.0), bins=None):
    """Histogram of robot distances (m) to ``center``: returns ``(counts, edges)``.

    positions: (N, 2). Default bins: np.linspace(0, 0.7, 29) (28 bins of 2.5 cm); robots
    beyond the last edge are not counted (as numpy.histogram).
    """
    pts = _as_points(positions)
    if bins is None:
        bins = _DEFAULT_RADIAL_BINS
    dist = np.hypot(pts[:, 0] - center[0], pts[:, 1] - center[1])
    return np.histogram(dist, bins=bins)


def time_to_threshold(times, series, threshold: float) -> float:
    """First time from which ``series`` stays strictly below ``threshold`` to the end.

    times, series: shape (T,). Returns times[k] for the smallest k with
    series[k:] < threshold everywhere, NaN if the last value is not below (or T == 0).
    NaN samples count as not below.
    """
    t = np.asarray(times, dtype=float).ravel()
    s = np.asarray(series, dtype=float).ravel()
    if t.shape != s.shape:
        raise ValueError(f"times and series differ in shape: {t.shape} vs {s.shape}")
    below = s < threshold
    if below.size == 0 or not below[-1]:
        return float("nan")
    above = np.flatnonzero(~below)
    k = 0 if above.size == 0 else above[-1] + 1
    return float(t[k])


def time_to_consensus(times, precision, threshold: float) -> float:
    """The paper's time to consensus (steady state, Fig. 4c): first passage of the change.

    times: (T,) the sample times (one control step apart); precision: (T,) the normalised
    precision error E_P / Var_ROI at those times. The change of step k is
    ``|E_P(t_{k+1}) - E_P(t_k)|``, the change over one control step; the result is the
    first ``t_k`` from which every change is strictly below ``threshold`` to the end of the
    series (:func:`time_to_threshold` of the changes at ``times[:-1]``), NaN if the last
    change is not below (or T < 2). ``kilo_env.task.Task`` tracks the same quantity step by
    step (:func:`track_below`), and Fig. 4 (``baselines.experiments.studies``) takes it from
    here.
    """
    t = np.asarray(times, dtype=float).ravel()
    ep = np.asarray(precision, dtype=float).ravel()
    if t.shape != ep.shape:
        raise ValueError(f"times and precision differ in shape: {t.shape} vs {ep.shape}")
    return time_to_threshold(t[:-1], np.abs(np.diff(ep)), threshold)


def track_below(since, time, value, threshold: float) -> None:
    """One step of :func:`time_to_threshold`, online, in place over a batch.

    since: (B,) float, the first time from which ``value`` has stayed strictly below
    ``threshold`` (inf: not below now); time: scalar or (B,), the time this sample is
    labelled with; value: (B,) this sample (NaN counts as not below). After the call
    ``since`` holds ``time_to_threshold`` of the series so far, inf where it is NaN.
    """
    np.minimum(since, time, out=since)
    since[~(np.asarray(value) < threshold)] = np.inf


# ---------------------------------------------------------------------- compiled (numba)
@njit(cache=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:  # path compression
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@njit(cache=True)
def union_find_labels(i, j, n):
    """Union-find: each node's label is the smallest node index of its component."""
    parent = np.arange(n)
    for e in range(i.shape[0]):
        a = _find(parent, i[e])
        c = _find(parent, j[e])
        if a < c:
            parent[c] = a
        elif c < a:
            parent[a] = c
    for x in range(n):
        parent[x] = _find(parent, x)
    return parent


@njit(cache=True, inline="always")
def _overlapping(x, y, dup, a, b, r2x4):
    """Whether the disks of distinct centres ``a`` and ``b`` (neither a duplicate) overlap."""
    if dup[a] or dup[b]:
        return False
    dx = x[b] - x[a]
    dy = y[b] - y[a]
    return dx * dx + dy * dy < r2x4


@njit(cache=True)
def coverage_kernel(x, y, i, j, r):
    """Union area of the disks of radius ``r`` at ``(x, y)`` (see :func:`coverage_area`)
    from the pairs ``(i, j)`` (a superset of the intersecting ones), ``O(N + P log deg)``.

    Per circle: the arcs its neighbours cover, as unit vectors of their ends (a rotation of
    the direction to the neighbour by +-acos(d / 2r): no trigonometry), sorted and merged by
    a pseudo-angle (monotone in the angle); each uncovered gap [t1, t2] adds Green's
    0.5 * (r^2 (t2 - t1) + r (cx (sin t2 - sin t1) - cy (cos t2 - cos t1))) with the gap's
    angle from one atan2 (a fully covered circle costs no transcendental call)."""
    n = x.shape[0]
    r2x4 = 4.0 * r * r
    dup = np.zeros(n, np.bool_)
    for e in range(i.shape[0]):
        if x[i[e]] == x[j[e]] and y[i[e]] == y[j[e]]:
            dup[max(i[e], j[e])] = True
    cnt = np.zeros(n + 1, np.int64)
    for e in range(i.shape[0]):
        if _overlapping(x, y, dup, i[e], j[e], r2x4):
            cnt[i[e] + 1] += 1
            cnt[j[e] + 1] += 1
    for v in range(n):
        cnt[v + 1] += cnt[v]
    nb = np.empty(cnt[n], np.int32)
    fill = cnt[:n].copy()
    for e in range(i.shape[0]):
        a = i[e]
        b = j[e]
        if _overlapping(x, y, dup, a, b, r2x4):
            nb[fill[a]] = b
            fill[a] += 1
            nb[fill[b]] = a
            fill[b] += 1
    x0 = 0.0
    y0 = 0.0
    n_unique = 0
    deg_max = 0
    for v in range(n):
        deg_max = max(deg_max, cnt[v + 1] - cnt[v])
        if not dup[v]:
            x0 += x[v]
            y0 += y[v]
            n_unique += 1
    x0 /= max(n_unique, 1)
    y0 /= max(n_unique, 1)
    inv_2r = 0.5 / r
    size = 2 * deg_max + 1
    ps = np.empty(size)  # pseudo-angles of the arcs' starts and ends
    pe = np.empty(size)
    sc = np.empty(size)  # unit vectors of the starts and ends
    ss = np.empty(size)
    ec = np.empty(size)
    es = np.empty(size)
    order = np.empty(size, np.int64)
    uncovered = np.zeros(n)
    for v in range(n):
        if dup[v]:
            continue
        m = 0
        for t in range(cnt[v], cnt[v + 1]):
            b = nb[t]
            dx = x[b] - x[v]
            dy = y[b] - y[v]
            d = math.sqrt(dx * dx + dy * dy)
            ux = dx / d
            uy = dy / d
            ch = min(d * inv_2r, 1.0)  # cos and sin of the half-width
            sh = math.sqrt(max(1.0 - ch * ch, 0.0))
            c1 = ch * ux + sh * uy  # the start: u rotated by -half
            s1 = ch * uy - sh * ux
            c2 = ch * ux - sh * uy  # the end: u rotated by +half
            s2 = ch * uy + sh * ux
            p1 = _pseudo_angle(c1, s1)
            p2 = _pseudo_angle(c2, s2)
            if p2 < p1:  # crosses angle 0: split there
                ps[m], pe[m], sc[m], ss[m], ec[m], es[m] = p1, 4.0, c1, s1, 1.0, 0.0
                m += 1
                p1, c1, s1 = 0.0, 1.0, 0.0
            ps[m], pe[m], sc[m], ss[m], ec[m], es[m] = p1, p2, c1, s1, c2, s2
            m += 1
        cx = x[v] - x0
        cy = y[v] - y0
        if m == 0:
            uncovered[v] = np.pi * r * r
            continue
        for a in range(m):  # insertion sort of the arcs by their start
            order[a] = a
            w = a
            while w > 0 and ps[order[w - 1]] > ps[a]:
                order[w] = order[w - 1]
                w -= 1
            order[w] = a
        acc = 0.0
        first = order[0]
        end = pe[first]
        end_c = ec[first]
        end_s = es[first]
        for a in range(1, m):
            q = order[a]
            if ps[q] > end:  # a gap from the merged end to this start
                acc += _gap_term(end_c, end_s, sc[q], ss[q], cx, cy, r)
                end, end_c, end_s = pe[q], ec[q], es[q]
            elif pe[q] > end:
                end, end_c, end_s = pe[q], ec[q], es[q]
        if end < 4.0 or ps[first] > 0.0:  # the gap across angle 0
            acc += _gap_term(end_c, end_s, sc[first], ss[first], cx, cy, r)
        uncovered[v] = acc
    return np.sum(uncovered)


@njit(cache=True, inline="always")
def _pseudo_angle(c, s):
    """A monotone stand-in in [0, 4) for the angle in [0, 2 pi) of the unit vector (c, s)."""
    f = c / (abs(c) + abs(s))
    return 1.0 - f if s >= 0.0 else 3.0 + f


@njit(cache=True, inline="always")
def _gap_term(c1, s1, c2, s2, cx, cy, r):
    """Green's integral 0.5 * (x dy - y dx) over the arc of the circle centred (cx, cy) from
    the direction (c1, s1) counter-clockwise to (c2, s2)."""
    dt = math.atan2(c1 * s2 - s1 * c2, c1 * c2 + s1 * s2)
    if dt < 0.0:
        dt += 2.0 * np.pi
    return 0.5 * (r * r * dt + r * (cx * (s2 - s1) - cy * (c2 - c1)))


@njit(cache=True)
def csr_graph(i, j, n):
    """Symmetric CSR adjacency ``(indptr, indices)`` of the edges ``(i, j)``: rows sorted,
    duplicate edges and self-loops dropped. int64 indptr, int32 indices. Edges sorted by
    ``(i, j)`` with ``i < j`` (a link list) fill sorted rows directly; others are sorted."""
    cnt = np.zeros(n + 1, np.int64)
    ordered = True
    for e in range(i.shape[0]):
        if i[e] != j[e]:
            cnt[i[e] + 1] += 1
            cnt[j[e] + 1] += 1
        if i[e] >= j[e] or (e > 0 and (i[e] < i[e - 1]
                                       or (i[e] == i[e - 1] and j[e] <= j[e - 1]))):
            ordered = False
    for v in range(n):
        cnt[v + 1] += cnt[v]
    idx = np.empty(cnt[n], np.int32)
    fill = cnt[:n].copy()
    for e in range(i.shape[0]):  # the lower neighbours first, in increasing order if ordered
        if i[e] != j[e]:
            b = max(i[e], j[e])
            idx[fill[b]] = min(i[e], j[e])
            fill[b] += 1
    for e in range(i.shape[0]):  # then the upper ones
        if i[e] != j[e]:
            a = min(i[e], j[e])
            idx[fill[a]] = max(i[e], j[e])
            fill[a] += 1
    if ordered:
        return cnt, idx
    indptr = np.zeros(n + 1, np.int64)
    out = 0
    for v in range(n):
        row = np.sort(idx[cnt[v]:cnt[v + 1]])
        prev = -1
        for q in range(row.shape[0]):
            if row[q] != prev:
                idx[out] = row[q]
                out += 1
                prev = row[q]
        indptr[v + 1] = out
    return indptr, idx[:out].copy()


@njit(cache=True)
def match_pairs(indptr, indices, weight, n):
    """Greedy matching of a weighted graph (CSR; ``weight`` empty: unit weights): every free
    node in index order is paired with its free neighbour of the largest weight, or stays
    alone. Returns ``(pair of each node, number of pairs)``."""
    agg = np.full(n, -1, np.int64)
    unit = weight.shape[0] == 0
    nagg = 0
    for v in range(n):
        if agg[v] >= 0:
            continue
        agg[v] = nagg
        best = -1
        best_w = -np.inf
        for q in range(indptr[v], indptr[v + 1]):
            u = indices[q]
            wq = 1.0 if unit else weight[q]
            if u != v and agg[u] < 0 and wq > best_w:
                best = u
                best_w = wq
        if best >= 0:
            agg[best] = nagg
        nagg += 1
    return agg, nagg


@njit(cache=True)
def neighbourhood_aggregates(indptr, indices, n):
    """Aggregates of a graph (CSR): every node whose neighbours are all free, with them;
    each node left joins a neighbouring aggregate, else forms one with its free neighbours.
    Returns ``(aggregate of each node, number of aggregates)``."""
    agg = np.full(n, -1, np.int64)
    nagg = 0
    for v in range(n):
        if agg[v] >= 0:
            continue
        free = True
        for q in range(indptr[v], indptr[v + 1]):
            if agg[indices[q]] >= 0:
                free = False
                break
        if free:
            agg[v] = nagg
            for q in range(indptr[v], indptr[v + 1]):
                agg[indices[q]] = nagg
            nagg += 1
    first = agg.copy()
    for v in range(n):
        if agg[v] < 0:
            for q in range(indptr[v], indptr[v + 1]):
                if first[indices[q]] >= 0:
                    agg[v] = first[indices[q]]
                    break
    for v in range(n):
        if agg[v] < 0:
            agg[v] = nagg
            for q in range(indptr[v], indptr[v + 1]):
                if agg[indices[q]] < 0:
                    agg[indices[q]] = nagg
            nagg += 1
    return agg, nagg


@njit(cache=True)
def coarse_graph(indptr, indices, weight, agg, nagg):
    """The graph of the aggregates ``agg``: edge weight = summed weights of the edges
    between two aggregates (``T^T W T`` off its diagonal). Returns CSR ``(indptr, indices,
    weights)``."""
    n = agg.shape[0]
    unit = weight.shape[0] == 0
    start = np.zeros(nagg + 1, np.int64)
    for v in range(n):
        start[agg[v] + 1] += 1
    for c in range(nagg):
        start[c + 1] += start[c]
    members = np.empty(n, np.int64)
    fill = start[:nagg].copy()
    for v in range(n):
        members[fill[agg[v]]] = v
        fill[agg[v]] += 1
    marker = np.full(nagg, -1, np.int64)
    out_ptr = np.zeros(nagg + 1, np.int64)
    out_idx = np.empty(indices.shape[0], np.int32)
    out_w = np.empty(indices.shape[0], np.float64)
    pos = 0
    for c in range(nagg):
        row_start = pos
        for m in range(start[c], start[c + 1]):
            v = members[m]
            for q in range(indptr[v], indptr[v + 1]):
                cu = agg[indices[q]]
                if cu == c:
                    continue
                wq = 1.0 if unit else weight[q]
                if marker[cu] < row_start:
                    marker[cu] = pos
                    out_idx[pos] = cu
                    out_w[pos] = wq
                    pos += 1
                else:
                    out_w[marker[cu]] += wq
        out_ptr[c + 1] = pos
    return out_ptr, out_idx[:pos].copy(), out_w[:pos].copy()


@njit(cache=True)
def row_sums(indptr, weight):
    n = indptr.shape[0] - 1
    out = np.zeros(n)
    for v in range(n):
        for q in range(indptr[v], indptr[v + 1]):
            out[v] += weight[q]
    return out


@njit(cache=True)
def laplacian_times(indptr, indices, weight, deg, x):
    """``(Deg - W) x`` for a block ``x`` ``(n, k)`` (``weight`` empty: unit weights)."""
    n, k = x.shape
    y = np.empty((n, k))
    if k == 2 and weight.shape[0] == 0:
        for v in range(n):
            s0 = 0.0
            s1 = 0.0
            for q in range(indptr[v], indptr[v + 1]):
                u = indices[q]
                s0 += x[u, 0]
                s1 += x[u, 1]
            y[v, 0] = deg[v] * x[v, 0] - s0
            y[v, 1] = deg[v] * x[v, 1] - s1
        return y
    if k == 2:
        for v in range(n):
            s0 = 0.0
            s1 = 0.0
            for q in range(indptr[v], indptr[v + 1]):
                u = indices[q]
                s0 += weight[q] * x[u, 0]
                s1 += weight[q] * x[u, 1]
            y[v, 0] = deg[v] * x[v, 0] - s0
            y[v, 1] = deg[v] * x[v, 1] - s1
        return y
    unit = weight.shape[0] == 0
    for v in range(n):
        for c in range(k):
            y[v, c] = deg[v] * x[v, c]
        for q in range(indptr[v], indptr[v + 1]):
            u = indices[q]
            wq = 1.0 if unit else weight[q]
            for c in range(k):
                y[v, c] -= wq * x[u, c]
    return y


@njit(cache=True)
def residual(indptr, indices, weight, deg, x, b):
    """``b - (Deg - W) x``."""
    y = laplacian_times(indptr, indices, weight, deg, x)
    n, k = x.shape
    for v in range(n):
        for c in range(k):
            y[v, c] = b[v, c] - y[v, c]
    return y


@njit(cache=True)
def jacobi_start(deg, b, omega):
    n, k = b.shape
    x = np.empty((n, k))
    for v in range(n):
        s = omega / deg[v]
        for c in range(k):
            x[v, c] = s * b[v, c]
    return x


@njit(cache=True)
def jacobi_step(indptr, indices, weight, deg, x, b, omega):
    """``x += omega Deg^-1 (b - L x)`` in place."""
    r = residual(indptr, indices, weight, deg, x, b)
    n, k = x.shape
    for v in range(n):
        s = omega / deg[v]
        for c in range(k):
            x[v, c] += s * r[v, c]


@njit(cache=True)
def segment_sum(x, agg, nagg):
    """``T^T x``: the sums of the rows of ``x`` over each aggregate."""
    n, k = x.shape
    out = np.zeros((nagg, k))
    for v in range(n):
        for c in range(k):
            out[agg[v], c] += x[v, c]
    return out


@njit(cache=True)
def add_gathered(x, e, agg, scale):
    """``x += scale T e`` in place."""
    n, k = x.shape
    for v in range(n):
        for c in range(k):
            x[v, c] += scale * e[agg[v], c]


@njit(cache=True, fastmath={"reassoc", "contract"})
def gram_pair(x, w, p, ax, aw, ap, d):
    """``S^T (L S)`` and ``S^T D S`` for ``S = [x, w, p]`` (``L S = [ax, aw, ap]``, blocks
    ``(n, k)``), one pass; the upper triangles (both are symmetric)."""
    n, k = x.shape
    m = 3 * k
    g_a = np.zeros((m, m))
    g_b = np.zeros((m, m))
    for a in range(m):
        sa = x if a < k else (w if a < 2 * k else p)
        ca = a % k
        for b in range(a, m):
            sb = x if b < k else (w if b < 2 * k else p)
            tb = ax if b < k else (aw if b < 2 * k else ap)
            cb = b % k
            acc_a = 0.0
            acc_b = 0.0
            for v in range(n):
                acc_a += sa[v, ca] * tb[v, cb]
                acc_b += d[v] * sa[v, ca] * sb[v, cb]
            g_a[a, b] = acc_a
            g_a[b, a] = acc_a
            g_b[a, b] = acc_b
            g_b[b, a] = acc_b
    return g_a, g_b


@njit(cache=True)
def combine(x, w, p, ax, aw, ap, y):
    """``x' = S y``, ``p' = [w, p] y[k:]`` and their L-images, ``S = [x, w, p]``."""
    n, k = x.shape
    q = y.shape[1]
    xo = np.empty((n, q))
    axo = np.empty((n, q))
    po = np.empty((n, q))
    apo = np.empty((n, q))
    if k == 2 and q == 2:
        x00, x10, w00, w10, p00, p10 = y[0, 0], y[1, 0], y[2, 0], y[3, 0], y[4, 0], y[5, 0]
        x01, x11, w01, w11, p01, p11 = y[0, 1], y[1, 1], y[2, 1], y[3, 1], y[4, 1], y[5, 1]
        for v in range(n):
            a0, a1, b0, b1, c0, c1 = x[v, 0], x[v, 1], w[v, 0], w[v, 1], p[v, 0], p[v, 1]
            s0 = b0 * w00 + b1 * w10 + c0 * p00 + c1 * p10
            s1 = b0 * w01 + b1 * w11 + c0 * p01 + c1 * p11
            po[v, 0] = s0
            po[v, 1] = s1
            xo[v, 0] = a0 * x00 + a1 * x10 + s0
            xo[v, 1] = a0 * x01 + a1 * x11 + s1
            a0, a1, b0, b1, c0, c1 = ax[v, 0], ax[v, 1], aw[v, 0], aw[v, 1], ap[v, 0], ap[v, 1]
            s0 = b0 * w00 + b1 * w10 + c0 * p00 + c1 * p10
            s1 = b0 * w01 + b1 * w11 + c0 * p01 + c1 * p11
            apo[v, 0] = s0
            apo[v, 1] = s1
            axo[v, 0] = a0 * x00 + a1 * x10 + s0
            axo[v, 1] = a0 * x01 + a1 * x11 + s1
        return xo, axo, po, apo
    for v in range(n):
        for t in range(q):
            sx = 0.0
            sax = 0.0
            sp = 0.0
            sap = 0.0
            for c in range(k):
                sx += x[v, c] * y[c, t]
                sax += ax[v, c] * y[c, t]
                sp += w[v, c] * y[k + c, t] + p[v, c] * y[2 * k + c, t]
                sap += aw[v, c] * y[k + c, t] + ap[v, c] * y[2 * k + c, t]
            xo[v, t] = sx + sp
            axo[v, t] = sax + sap
            po[v, t] = sp
            apo[v, t] = sap
    return xo, axo, po, apo


@njit(cache=True)
def dense_times(a, b):
    """``a @ b`` (serial loops: small matrices, no BLAS threads)."""
    n, m = a.shape
    k = b.shape[1]
    out = np.zeros((n, k))
    for v in range(n):
        for q in range(m):
            av = a[v, q]
            for c in range(k):
                out[v, c] += av * b[q, c]
    return out


@njit(cache=True)
def subtract_outer(x, u, w):
    """``x - u (w^T x)``."""
    n, k = x.shape
    coef = np.zeros(k)
    for v in range(n):
        for c in range(k):
            coef[c] += w[v] * x[v, c]
    out = np.empty((n, k))
    for v in range(n):
        for c in range(k):
            out[v, c] = x[v, c] - u[v] * coef[c]
    return out


@njit(cache=True)
def ritz_residual(ax, x, d, e):
    """``R = L x - diag(d) x diag(e)`` for the Ritz values ``e`` and ``|R[:, 0]|^2_{D^-1}``."""
    n, k = x.shape
    out = np.empty((n, k))
    norm2 = 0.0
    for v in range(n):
        for c in range(k):
            out[v, c] = ax[v, c] - d[v] * x[v, c] * e[c]
        norm2 += out[v, 0] * out[v, 0] / d[v]
    return out, norm2
