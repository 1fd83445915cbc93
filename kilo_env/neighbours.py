"""Neighbour search over a batch of swarms: all pairs closer than a radius.

Pairs are returned as flat robot indices ``b * N + i`` so that every later step (collision
pushes, message delivery, component labelling) works on one edge list for the whole batch.
Small swarms use dense distance matrices (fastest below a few hundred robots); large ones use
a KD-tree per swarm, so no ``N x N`` array is ever built for them.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

DENSE_MAX_N = 256
"""Largest swarm for which the dense ``(B, N, N)`` search is used."""


class Pairs(NamedTuple):
    """Unordered pairs ``i < j`` within a radius; ``i``, ``j`` are flat indices ``b * N + k``."""

    i: np.ndarray
    j: np.ndarray
    dist: np.ndarray

    @property
    def n(self) -> int:
        return len(self.i)


def pairs_within(pos: np.ndarray, radius: float, dense: bool | None = None) -> Pairs:
    """All pairs of robots of the same swarm closer than ``radius``.

    Args:
        pos: positions ``(B, N, 2)`` [m].
        radius: search radius [m].
        dense: force the dense (True) or tree (False) search; default by swarm size.
    """
    b, n, _ = pos.shape
    if dense is None:
        dense = n <= DENSE_MAX_N
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return Pairs(empty, empty, np.zeros(0))
    if dense:
        return _pairs_dense(pos, radius)
    return _pairs_tree(pos, radius)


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
    flat = pos.reshape(-1, 2)
    dist = np.hypot(*(flat[i] - flat[j]).T)
    keep = dist < radius
    return Pairs(i[keep], j[keep], dist[keep])
