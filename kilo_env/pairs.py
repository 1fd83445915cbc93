"""Pair search over a batch of swarms: all pairs of robots closer than a radius.

Owns: :class:`Pairs`, :func:`pairs_within` (the numpy reference searches and the dispatch),
and the numba cell-list kernel (:func:`pairs_batch`, :func:`pairs_one`) that the contact,
link and message stages call.

Pairs are returned as flat robot indices ``b * N + i`` so that every later step (collision
pushes, message delivery, component labelling) works on one edge list for the whole batch.
Three methods find the same pairs, always returned sorted by ``(i, j)`` (so that everything
downstream -- random draws per link, push sums -- is independent of the method):

``dense``  numpy, all ``N (N - 1) / 2`` pairs of each swarm at once; the numpy backend uses it
           for ``N <= DENSE_MAX_N`` (``dx*dx + dy*dy < r*r``, distance ``sqrt``);
``tree``   a scipy ``cKDTree`` per swarm, the numpy backend's choice for larger swarms
           (``hypot(dx, dy) < r``); no ``N x N`` array;
``cells``  the numba kernel below (numba backend): all pairs for tiny swarms
           (``BRUTE_MAX_N``), a cell list otherwise; ``O(N)`` time and memory per swarm. It
           computes the distances as the numpy backend would for that ``N`` (``sqrt`` up to
           ``DENSE_MAX_N``, ``hypot`` above), so both backends give the same pairs and
           distances bit for bit.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from kilo_env import backend as _backend
from kilo_env.backend import njit

DENSE_MAX_N = 256
"""Largest swarm for which the numpy backend uses the dense search."""
METHODS = ("dense", "tree", "cells")
BRUTE_MAX_N = 48
"""Largest swarm searched by testing all pairs in the numba kernels (a cell list above)."""
GRID_CELLS_PER_ROBOT = 16
"""The cell list never has more than this many cells per robot (+1024); cells grow instead
(for swarms spread over huge areas), which keeps memory ``O(N)``."""


class Pairs(NamedTuple):
    """Unordered pairs ``i < j`` within a radius; ``i``, ``j`` are flat indices ``b * N + k``."""

    i: np.ndarray
    j: np.ndarray
    dist: np.ndarray

    @property
    def n(self) -> int:
        return len(self.i)


def default_method(n: int, backend: str | None = None) -> str:
    """The search :func:`pairs_within` uses for swarms of ``n`` robots with ``backend``
    (default: the current backend, see :mod:`kilo_env.backend`)."""
    if _backend.resolve(backend) == "numba":
        return "cells"
    return "dense" if n <= DENSE_MAX_N else "tree"


def pairs_within(pos: np.ndarray, radius: float, dense: bool | None = None, *,
                 method: str | None = None, backend: str | None = None) -> Pairs:
    """All pairs of robots of the same swarm closer than ``radius``, sorted by ``(i, j)``.

    Args:
        pos: positions ``(B, N, 2)`` [m].
        radius: search radius [m].
        dense: force the dense (True) or tree (False) search; default by swarm size.
        method: ``"dense"``, ``"tree"`` or ``"cells"`` (overrides ``dense``); default
            :func:`default_method` of the swarm size and ``backend``.
        backend: ``"numpy"`` or ``"numba"``; default the current backend.
    """
    b, n, _ = pos.shape
    if method is None:
        if dense is None:
            method = default_method(n, backend)
        else:
            method = "dense" if dense else "tree"
    elif method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return Pairs(empty, empty, np.zeros(0))
    if method == "dense":
        return _pairs_dense(pos, radius)
    if method == "tree":
        return _pairs_tree(pos, radius)
    return _pairs_cells(pos, radius)


def _pairs_cells(pos: np.ndarray, radius: float) -> Pairs:
    if not _backend.HAVE_NUMBA:
        raise ImportError("method='cells' needs numba (pip install numba)")
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    i, j, d = pairs_batch(pos, float(radius), link_mode(pos.shape[1]), BRUTE_MAX_N)
    return Pairs(i, j, d)


@lru_cache(maxsize=16)
def _upper_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    iu, ju = np.triu_indices(n, k=1)
    iu.setflags(write=False)
    ju.setflags(write=False)
    return iu, ju


def _pairs_dense(pos: np.ndarray, radius: float) -> Pairs:
    b, n, _ = pos.shape
    iu, ju = _upper_pairs(n)
    diff = pos[:, iu, :] - pos[:, ju, :]
    d2 = np.einsum("bpk,bpk->bp", diff, diff)
    bb, pp = np.nonzero(d2 < radius * radius)
    offset = bb * n
    return Pairs(offset + iu[pp], offset + ju[pp], np.sqrt(d2[bb, pp]))


def _pairs_tree(pos: np.ndarray, radius: float) -> Pairs:
    from scipy.spatial import cKDTree

    b, n, _ = pos.shape
    i_parts, j_parts = [], []
    for s in range(b):
        pairs = cKDTree(pos[s]).query_pairs(radius, output_type="ndarray")
        i_parts.append(pairs[:, 0] + s * n)
        j_parts.append(pairs[:, 1] + s * n)
    i = np.concatenate(i_parts).astype(np.intp)
    j = np.concatenate(j_parts).astype(np.intp)
    order = np.lexsort((j, i))  # the tree's own order depends on its build: sort by (i, j)
    i, j = i[order], j[order]
    flat = pos.reshape(-1, 2)
    dist = np.hypot(*(flat[i] - flat[j]).T)
    keep = dist < radius
    return Pairs(i[keep], j[keep], dist[keep])


# =========================================================================== numba kernels
# Pair modes: how "closer than r" and the distance are computed, to match the numpy path.
MODE_SQRT = 0
"""``dx*dx + dy*dy < r*r``, distance ``sqrt`` of it (numpy's dense search)."""
MODE_HYPOT = 1
"""``hypot(dx, dy) < r``, distance ``hypot`` (numpy's KD-tree search)."""
MODE_NODIST = 2
"""``dx*dx + dy*dy < r*r``, no distance (contact candidates)."""


@njit(cache=True)
def _grow(a, need):
    """``a`` with room for ``need`` entries (doubling), its contents kept; any dtype."""
    if need <= a.shape[0]:
        return a
    b = np.empty(max(need, 2 * a.shape[0]), a.dtype)
    for k in range(a.shape[0]):  # a loop: a slice assignment compiles numba's shape-error text
        b[k] = a[k]
    return b


@njit(cache=True, inline="always")
def _accept(dx, dy, d2, r, r2, mode):
    """(closer than r, distance) in the given mode, for a pair with ``d2 = dx*dx + dy*dy``
    (callers first skip pairs with ``d2 > r2_hi``)."""
    if mode == MODE_HYPOT:
        d = math.hypot(dx, dy)
        return d < r, d
    if d2 < r2:
        if mode == MODE_SQRT:
            return True, math.sqrt(d2)
        return True, 0.0
    return False, 0.0


@njit(cache=True)
def _bin_cells(p, radius, cell_of, order, start):
    """Counting sort of the robots of ``p`` into square cells of side >= ``radius``.

    Returns ``(gx, gy, start)``: robot ``order[start[c]:start[c + 1]]`` lie in cell ``c``
    (``c = cx * gy + cy``), in increasing index order; ``cell_of[k]`` is robot k's cell, -1
    for a robot with a non-finite coordinate (it pairs with nothing, as in numpy, where its
    distances are NaN).
    """
    n = p.shape[0]
    x0 = np.inf
    y0 = np.inf
    x1 = -np.inf
    y1 = -np.inf
    for k in range(n):
        x = p[k, 0]
        y = p[k, 1]
        if np.isfinite(x) and np.isfinite(y):
            x0 = min(x0, x)
            x1 = max(x1, x)
            y0 = min(y0, y)
            y1 = max(y1, y)
    if x0 > x1:  # no finite robot
        for k in range(n):
            cell_of[k] = -1
        return 0, 0, start
    cell = radius
    wx = x1 - x0
    wy = y1 - y0
    cap = GRID_CELLS_PER_ROBOT * n + 1024
    if not (np.isfinite(wx) and np.isfinite(wy)):
        gx = 1
        gy = 1
        cell = np.inf
    else:
        fx = wx / cell + 1.0
        fy = wy / cell + 1.0
        if fx * fy > cap:
            cell = cell * math.sqrt(fx * fy / cap) * 1.01
            fx = wx / cell + 1.0
            fy = wy / cell + 1.0
        gx = max(1, min(int(fx), cap))
        gy = max(1, min(int(fy), cap))
        while gx * gy > 2 * cap:  # rounding guard
            cell *= 1.5
            gx = max(1, int(wx / cell + 1.0))
            gy = max(1, int(wy / cell + 1.0))
    ncell = gx * gy
    if start.shape[0] < ncell + 1:
        start = np.empty(max(ncell + 1, 2 * start.shape[0]), np.int64)
    for c in range(ncell + 1):
        start[c] = 0
    for k in range(n):
        x = p[k, 0]
        y = p[k, 1]
        if np.isfinite(x) and np.isfinite(y):
            if gx == 1 and gy == 1:
                c = 0
            else:
                cx = min(int((x - x0) / cell), gx - 1)
                cy = min(int((y - y0) / cell), gy - 1)
                c = cx * gy + cy
            cell_of[k] = c
            start[c + 1] += 1
        else:
            cell_of[k] = -1
    for c in range(ncell):
        start[c + 1] += start[c]
    # start[c] .. start[c + 1] is now cell c's range; fill it in increasing robot index
    cursor = start[:ncell].copy()
    for k in range(n):
        c = cell_of[k]
        if c >= 0:
            order[cursor[c]] = k
            cursor[c] += 1
    return gx, gy, start


@njit(cache=True)
def pairs_one(p, radius, mode, brute_max, offset, oi, oj, od, cnt, cell_of, order, start, tmp_j,
               tmp_d, fs):
    """Append the pairs ``i < j`` of swarm ``p`` ``(N, 2)`` closer than ``radius`` to the
    output buffers (flat indices ``offset + i``), in lexicographic order. ``fs``: float
    scratch ``(3, >= N)``."""
    n = p.shape[0]
    r2 = radius * radius
    r2_hi = r2 * (1.0 + 1e-9)  # hypot and sqrt(d2) differ by an ulp at most
    if n <= brute_max:
        xs = fs[0]
        ys = fs[1]
        d2b = fs[2]
        for k in range(n):
            xs[k] = p[k, 0]
            ys[k] = p[k, 1]
        for i in range(n):
            xi = xs[i]
            yi = ys[i]
            for j in range(i + 1, n):  # a loop the compiler vectorises
                dx = xi - xs[j]
                dy = yi - ys[j]
                d2b[j] = dx * dx + dy * dy
            if cnt + n - i > oi.shape[0]:
                oi = _grow(oi, cnt + n - i)
                oj = _grow(oj, cnt + n - i)
                if mode != MODE_NODIST:
                    od = _grow(od, cnt + n - i)
            if mode == MODE_HYPOT:
                for j in range(i + 1, n):
                    d2 = d2b[j]
                    if not d2 <= r2_hi:
                        continue
                    ok, d = _accept(xi - xs[j], yi - ys[j], d2, radius, r2, mode)
                    if ok:
                        oi[cnt] = offset + i
                        oj[cnt] = offset + j
                        od[cnt] = d
                        cnt += 1
            elif mode == MODE_SQRT:  # branch-free: write every pair, count the near ones
                for j in range(i + 1, n):
                    d2 = d2b[j]
                    oi[cnt] = offset + i
                    oj[cnt] = offset + j
                    od[cnt] = math.sqrt(d2)
                    cnt += d2 < r2
            else:
                for j in range(i + 1, n):
                    oi[cnt] = offset + i
                    oj[cnt] = offset + j
                    cnt += d2b[j] < r2
        return oi, oj, od, cnt, start, tmp_j, tmp_d
    gx, gy, start = _bin_cells(p, radius, cell_of, order, start)
    xs = fs[0]  # coordinates in cell order: each row of 3 cells is one contiguous range
    ys = fs[1]
    for q in range(start[gx * gy]):
        k = order[q]
        xs[q] = p[k, 0]
        ys[q] = p[k, 1]
    for i in range(n):
        c = cell_of[i]
        if c < 0:
            continue
        cx = c // gy
        cy = c - cx * gy
        xi = p[i, 0]
        yi = p[i, 1]
        y_lo = max(cy - 1, 0)
        y_hi = min(cy + 1, gy - 1)
        m = 0
        for ax in range(max(cx - 1, 0), min(cx + 2, gx)):
            lo = start[ax * gy + y_lo]
            hi = start[ax * gy + y_hi + 1]
            if m + hi - lo > tmp_j.shape[0]:
                tmp_j = _grow(tmp_j, m + hi - lo)
                tmp_d = _grow(tmp_d, m + hi - lo)
            for q in range(lo, hi):  # branch-free: keep q, count it only if j > i and near
                dx = xi - xs[q]
                dy = yi - ys[q]
                d2 = dx * dx + dy * dy
                tmp_j[m] = q
                tmp_d[m] = d2
                m += (order[q] > i) & (d2 <= r2_hi)
        kept = 0
        for t in range(m):  # the exact test, then insertion in increasing j
            q = tmp_j[t]
            ok, d = _accept(xi - xs[q], yi - ys[q], tmp_d[t], radius, r2, mode)
            if ok:
                j = order[q]
                w = kept
                while w > 0 and tmp_j[w - 1] > j:
                    tmp_j[w] = tmp_j[w - 1]
                    tmp_d[w] = tmp_d[w - 1]
                    w -= 1
                tmp_j[w] = j
                tmp_d[w] = d
                kept += 1
        m = kept
        if m:
            if cnt + m > oi.shape[0]:
                oi = _grow(oi, cnt + m)
                oj = _grow(oj, cnt + m)
                if mode != MODE_NODIST:
                    od = _grow(od, cnt + m)
            for q in range(m):
                oi[cnt + q] = offset + i
                oj[cnt + q] = offset + tmp_j[q]
                if mode != MODE_NODIST:
                    od[cnt + q] = tmp_d[q]
            cnt += m
    return oi, oj, od, cnt, start, tmp_j, tmp_d


@njit(cache=True)
def pairs_batch(pos, radius, mode, brute_max):
    """All pairs of the same swarm of ``pos`` ``(B, N, 2)`` closer than ``radius``:
    ``(i, j, dist)``, flat indices ``b * N + k``, sorted by ``(i, j)``."""
    b = pos.shape[0]
    n = pos.shape[1]
    cap = max(64, 4 * b * n)
    oi = np.empty(cap, np.int64)
    oj = np.empty(cap, np.int64)
    od = np.empty(cap if mode != MODE_NODIST else 1, np.float64)
    cell_of = np.empty(n, np.int64)
    order = np.empty(n, np.int64)
    start = np.empty(64, np.int64)
    tmp_j = np.empty(64, np.int64)
    tmp_d = np.empty(64, np.float64)
    fs = np.empty((3, n))
    cnt = 0
    for s in range(b):
        oi, oj, od, cnt, start, tmp_j, tmp_d = pairs_one(
            pos[s], radius, mode, brute_max, s * n, oi, oj, od, cnt, cell_of, order, start, tmp_j,
            tmp_d, fs
        )
    if mode == MODE_NODIST:
        return oi[:cnt].copy(), oj[:cnt].copy(), np.zeros(cnt)
    return oi[:cnt].copy(), oj[:cnt].copy(), od[:cnt].copy()


def link_mode(n: int) -> int:
    """How the numba kernels compute link distances for swarms of ``n`` robots: as the numpy
    backend's search for that size does."""
    return MODE_SQRT if n <= DENSE_MAX_N else MODE_HYPOT


@njit(cache=True)
def swarm_offsets(li, m_sw, n):
    """``offs[s]``: the first pair of swarm s (``li`` sorted, flat indices ``b * n + k``)."""
    offs = np.empty(m_sw + 1, np.int64)
    e = 0
    for s in range(m_sw + 1):
        while e < li.shape[0] and li[e] < s * n:
            e += 1
        offs[s] = e
    return offs
