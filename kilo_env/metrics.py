"""Swarm metrics (as in the paper): estimation errors, coverage, network and ROI statistics.

All functions are pure and vectorised over robots. Units: metres for positions and
distances, m^2 for areas; estimation errors are in the squared units of the values passed
in (sensor units^2, or dimensionless if the caller normalises first).

With individual values ``z_i`` and ``z_col = mean_i z_i``::

    E_T = (z_col - z_gt)^2          (truthfulness / collective error)
    E_P = mean_i (z_i - z_col)^2    (precision / disagreement)
    E_A = mean_i (z_i - z_gt)^2     (accuracy) = E_T + E_P
"""

from __future__ import annotations

import networkx as nx
import numpy as np

from kilo_env import backend as kb
from kilo_env.backend import njit

__all__ = [
    "averaging_matrix",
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
    "time_to_threshold",
]

TWO_PI = 2.0 * np.pi
DENSE_PAIR_LIMIT = 2000  # above this many points link_pairs uses scipy's cKDTree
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


def coverage_area(positions, radius_m: float = 0.05) -> float:
    """Exact area (m^2) of the union of disks of radius ``radius_m`` around ``positions``.

    positions: (N, 2) in metres. Uses Green's theorem: the union's boundary is made of the
    arcs of each circle not covered by any other disk; each uncovered arc [t1, t2] of the
    circle centred (cx, cy) contributes
    0.5 * (r^2 (t2 - t1) + r (cx (sin t2 - sin t1) - cy (cos t2 - cos t1))).
    Identical centres are merged first. Cost O(N + P log P) for P intersecting pairs.
    """
    pts = _as_points(positions)
    r = float(radius_m)
    if pts.shape[0] == 0 or r <= 0.0:
        return 0.0
    pts = np.unique(pts, axis=0)
    n = pts.shape[0]
    full = n * np.pi * r * r  # Green integral over every full circle
    i, j = link_pairs(pts, 2.0 * r)
    if i.size == 0:
        return float(full)

    d_vec = pts[j] - pts[i]
    d = np.hypot(d_vec[:, 0], d_vec[:, 1])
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

    positions: (N, 2) metres. Strict inequality (distance < r_link). Dense O(N^2) for
    N <= 2000, scipy.spatial.cKDTree beyond (falls back to dense if scipy is missing).
    """
    pts = _as_points(positions)
    n = pts.shape[0]
    r2 = float(r_link_m) ** 2
    empty = np.zeros(0, dtype=np.int64)
    if n < 2 or r_link_m <= 0:
        return empty, empty.copy()
    if n > DENSE_PAIR_LIMIT:
        try:
            from scipy.spatial import cKDTree
        except ImportError:  # pragma: no cover - scipy is a test dependency only
            cKDTree = None
        if cKDTree is not None:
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
    Returns W, float (N, N).
    """
    a = np.asarray(adjacency).astype(bool)
    n = a.shape[0]
    m = a.astype(float)
    np.fill_diagonal(m, 1.0)
    return m / m.sum(axis=1, keepdims=True) if n else m


def second_eigenvalue(adjacency) -> float:
    """Second largest eigenvalue modulus of :func:`averaging_matrix` (consensus speed).

    adjacency: (N, N) symmetric boolean matrix. Uses the symmetric similar matrix
    D^-1/2 (I + A) D^-1/2 and numpy.linalg.eigvalsh (dense, O(N^3)). Returns 1.0 (to
    rounding) for a disconnected graph and 0.0 for N <= 1.
    """
    a = np.asarray(adjacency).astype(bool)
    n = a.shape[0]
    if n <= 1:
        return 0.0
    m = a.astype(float)
    np.fill_diagonal(m, 1.0)
    s = 1.0 / np.sqrt(m.sum(axis=1))
    eig = np.linalg.eigvalsh(s[:, None] * m * s[None, :])
    mod = np.sort(np.abs(eig))[::-1]
    return float(mod[1])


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


def network_metrics(positions, r_link_m: float = 0.10) -> dict:
    """Network statistics of the link graph (link when closer than ``r_link_m`` metres).

    positions: (N, 2) metres. Returns a dict with ``mean_degree`` (2E/N, float),
    ``n_edges`` (int), ``giant_component`` (int, NetworkX), ``n_components`` (int),
    ``n_lost`` (int, robots outside the giant component) and ``lambda2`` (float, see
    :func:`second_eigenvalue`).
    """
    pts = _as_points(positions)
    n = pts.shape[0]
    i, j = link_pairs(pts, r_link_m)
    if n == 0:
        return {
            "mean_degree": 0.0,
            "n_edges": 0,
            "giant_component": 0,
            "n_components": 0,
            "n_lost": 0,
            "lambda2": 0.0,
        }
    graph = nx.Graph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from(zip(i.tolist(), j.tolist(), strict=True))
    sizes = [len(c) for c in nx.connected_components(graph)]
    giant = max(sizes)
    return {
        "mean_degree": 2.0 * i.size / n,
        "n_edges": int(i.size),
        "giant_component": int(giant),
        "n_components": len(sizes),
        "n_lost": int(n - giant),
        "lambda2": second_eigenvalue(_adjacency_from_pairs(i, j, n)),
    }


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
