"""Neighbour search over a batch of swarms: all pairs closer than a radius.

Pairs are returned as flat robot indices ``b * N + i`` so that every later step (collision
pushes, message delivery, component labelling) works on one edge list for the whole batch.
Three methods find the same pairs, always returned sorted by ``(i, j)`` (so that everything
downstream -- random draws per link, push sums -- is independent of the method):

``dense``  numpy, all ``N (N - 1) / 2`` pairs of each swarm at once; the numpy backend uses it
           for ``N <= DENSE_MAX_N`` (``dx*dx + dy*dy < r*r``, distance ``sqrt``);
``tree``   a scipy ``cKDTree`` per swarm, the numpy backend's choice for larger swarms
           (``hypot(dx, dy) < r``); no ``N x N`` array;
``cells``  the compiled kernel of :mod:`kilo_env._fast` (numba backend): all pairs for tiny
           swarms, a cell list otherwise; ``O(N)`` time and memory per swarm. It computes the
           distances as the numpy backend would for that ``N`` (``sqrt`` up to
           ``DENSE_MAX_N``, ``hypot`` above), so both backends give the same pairs and
           distances bit for bit.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from kilo_env import _fast

DENSE_MAX_N = 256
"""Largest swarm for which the numpy backend uses the dense search."""
METHODS = ("dense", "tree", "cells")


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
    (default: the current backend, see :mod:`kilo_env._fast`)."""
    if _fast.resolve(backend) == "numba":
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
    if not _fast.HAVE_NUMBA:
        raise ImportError("method='cells' needs numba (pip install numba)")
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    mode = _fast.MODE_SQRT if pos.shape[1] <= DENSE_MAX_N else _fast.MODE_HYPOT
    i, j, d = _fast.pairs_batch(pos, float(radius), mode, _fast.BRUTE_MAX_N)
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
