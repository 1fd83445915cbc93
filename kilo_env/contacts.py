"""Disk contacts: push overlapping robots apart until none overlaps.

Owns: the contact constants, :func:`resolve_contacts` (the numpy reference passes and the
dispatch), :class:`ContactParams` and the numba kernels (:func:`resolve_one` for one swarm,
:func:`resolve_batch`, :func:`seed_candidates`) that the step driver calls after every
substep.

Simultaneous over-relaxed pushes along the centre lines over a candidate pair list. The
pushes depend only on the overlapping pairs (taken in ``(i, j)`` order), never on which
candidate list held them, so the numba kernels may keep, reseed and rebuild their lists as
they like (each swarm keeps its own, rebuilt when one of its robots has moved more than half
the margin since it was built).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from kilo_env import backend as _backend
from kilo_env.backend import njit
from kilo_env.pairs import BRUTE_MAX_N, MODE_NODIST, pairs_one, pairs_within

CONTACT_PASSES = 500
"""Most contact-resolution passes per substep; passes stop as soon as no pair overlaps."""
CONTACT_RELAXATION = 1.5
"""Over-relaxation of the simultaneous (Jacobi) contact pushes: a jam of 40 robots settles in
~8 passes instead of ~100 at 1.0; below 2 the passes do not oscillate."""
CONTACT_TOLERANCE_M = 1e-9
CONTACT_MARGIN_M = 0.002
"""Extra search radius of the numpy contact candidate list [m]."""
CANDIDATE_MARGIN_M = 0.008
"""Extra radius of the numba contact candidate lists [m]; a list is rebuilt when one of its
swarm's robots has moved more than half of it (robots move ~1 mm per substep). Tuned, with
``SMALL_SWARM_MARGIN_M`` for swarms of at most ``BRUTE_MAX_N`` robots, whose lists are cheap
to scan but cost all pairs to rebuild; the results do not depend on either."""
SMALL_SWARM_MARGIN_M = 0.016


class ContactParams(NamedTuple):
    """The scalars of the numba contact kernels, built once per swarm size (:func:`params`)."""

    diameter: float
    reach: float  # candidate radius: diameter + margin
    half_margin2: float  # a list is stale once a robot moved farther than this, squared
    passes: int
    tol: float
    k_push: float  # 0.5 * relaxation
    brute_max: int


def candidate_margin(n: int) -> float:
    """The contact candidate margin for swarms of ``n`` robots [m]."""
    return SMALL_SWARM_MARGIN_M if n <= BRUTE_MAX_N else CANDIDATE_MARGIN_M


def params(radius_m: float, n: int) -> ContactParams:
    """The contact kernel parameters for disks of ``radius_m`` in swarms of ``n`` robots."""
    margin = candidate_margin(n)
    diameter = 2.0 * radius_m
    return ContactParams(float(diameter), float(diameter + margin), float((0.5 * margin) ** 2),
                         int(CONTACT_PASSES), float(CONTACT_TOLERANCE_M),
                         float(0.5 * CONTACT_RELAXATION), int(BRUTE_MAX_N))


def resolve_contacts(pos: np.ndarray, radius_m: float, backend: str | None = None) -> None:
    """Push overlapping disks of ``pos`` ``(B, N, 2)`` apart, in place, until none overlaps.

    The numpy reference: the list is rebuilt whenever a robot has moved more than half its
    margin since it was built, so pairs that come into contact during the passes are never
    missed. ``backend``: ``"numpy"`` or ``"numba"`` (default the current one).
    """
    if _backend.resolve(backend) == "numba":
        work = pos
        if (type(pos) is not np.ndarray or pos.dtype != np.float64
                or not pos.flags.c_contiguous or not pos.flags.writeable):
            work = np.array(pos, dtype=np.float64, order="C")
        resolve_batch(work, params(radius_m, pos.shape[1]))
        if work is not pos:
            pos[...] = work
        return
    diameter = 2.0 * radius_m
    half_margin2 = (0.5 * CONTACT_MARGIN_M) ** 2
    flat = pos.reshape(-1, 2)  # a view: updates land in pos
    n_flat = len(flat)
    cand, anchor = None, None
    for _ in range(CONTACT_PASSES):
        if cand is None or _max_moved2(flat, anchor) > half_margin2:
            cand = pairs_within(pos, diameter + CONTACT_MARGIN_M, backend="numpy")
            anchor = flat.copy()
            if cand.n == 0:
                return
        i, j = cand.i, cand.j
        d = flat[i] - flat[j]
        dist = np.hypot(d[:, 0], d[:, 1])
        overlap = diameter - dist
        hit = overlap > CONTACT_TOLERANCE_M
        if not hit.any():
            return
        d, dist, overlap = d[hit], dist[hit], overlap[hit]
        coincident = dist < 1e-12
        unit = np.where(coincident[:, None], np.array([1.0, 0.0]),
                        d / np.where(coincident, 1.0, dist)[:, None])
        push = unit * (0.5 * CONTACT_RELAXATION * (overlap + CONTACT_TOLERANCE_M))[:, None]
        ih, jh = i[hit], j[hit]
        for axis in (0, 1):
            flat[:, axis] += np.bincount(ih, push[:, axis], n_flat)
            flat[:, axis] -= np.bincount(jh, push[:, axis], n_flat)


def _max_moved2(flat: np.ndarray, anchor: np.ndarray) -> float:
    """Largest squared displacement of a robot since ``anchor``."""
    d = flat - anchor
    return float(np.max(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]))


# =========================================================================== numba kernels
GATHER_RATIO = 16
"""A contact pass after the first looks at the candidates of the robots pushed in the pass
before (gathered and sorted) when they are fewer than 1 / GATHER_RATIO of all, else scans
all candidates with a test of both robots' marks."""
CONTACT_STATS = ("calls", "passes", "rebuilds", "pairs_looked_at", "pairs_near", "pushes")
"""The counters the contact kernels return (``stats[k]``, k in this order)."""


@njit(cache=True)
def new_contact_state(n):
    """Scratch of :func:`resolve_one` for swarms of ``n`` robots: ``(ints, floats)``.

    ints: 0 ci, 1 cj (candidate pairs), 2 inc_start (N + 1), 3 inc (candidates of each robot),
    4 cmark (per candidate stamp), 5 act (active candidates), 6 prevmark, 7 curmark (per robot
    stamps), 8 lists (touched robots, two halves of N), 9 unused, 10 cell_of, 11 order,
    12 start, 13 tmp_j;
    floats: 0 anchor, 1 ai, 2 aj (``(N, 2)``; ai, aj zero between calls)."""
    cap = max(16, 4 * n)
    ints = (np.empty(cap, np.int64), np.empty(cap, np.int64), np.zeros(n + 1, np.int64),
            np.empty(2 * cap, np.int64), np.full(cap, -1, np.int64), np.empty(cap, np.int64),
            np.full(n, -1, np.int64), np.full(n, -1, np.int64), np.empty(2 * n, np.int64),
            np.empty(1, np.int64), np.empty(n, np.int64), np.empty(n, np.int64),
            np.empty(64, np.int64), np.empty(64, np.int64))
    floats = (np.empty((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)), np.empty(64),
              np.empty((3, n)))
    return ints, floats


@njit(cache=True)
def _build_candidates(p, reach, brute_max, ints, floats):
    """Rebuild the candidate list (pairs within ``reach``) and each robot's incidence list."""
    (ci, cj, inc_start, inc, cmark, act, prevmark, curmark, l0, l1, cell_of, order, start,
     tmp_j) = ints
    anchor, ai, aj, tmp_d, fs = floats
    ci, cj, _, ncand, start, tmp_j, tmp_d = pairs_one(  # (no distances: od is not written)
        p, reach, MODE_NODIST, brute_max, 0, ci, cj, tmp_d, 0, cell_of, order, start, tmp_j,
        tmp_d, fs
    )
    ints = (ci, cj, inc_start, inc, cmark, act, prevmark, curmark, l0, l1, cell_of, order,
            start, tmp_j)
    floats = (anchor, ai, aj, tmp_d, fs)
    return _index_candidates(p, ncand, ints, floats)


@njit(cache=True)
def seed_candidates(p, li, lj, lo, hi, base, reach, ints, floats):
    """The candidate list of swarm ``p`` from a superset of its pairs within ``reach``: the
    links ``lo .. hi - 1`` (flat indices, ``base`` = the swarm's first, sorted), kept where
    ``d2 < reach**2`` exactly as :func:`kilo_env.pairs.pairs_one` tests. Saves a search when
    the links were found at the current positions."""
    ci, cj = ints[0], ints[1]
    if ci.shape[0] < hi - lo:
        ci = np.empty(2 * (hi - lo), np.int64)
        cj = np.empty(2 * (hi - lo), np.int64)
    r2 = reach * reach
    ncand = 0
    for e in range(lo, hi):
        i = li[e] - base
        j = lj[e] - base
        dx = p[i, 0] - p[j, 0]
        dy = p[i, 1] - p[j, 1]
        ci[ncand] = i
        cj[ncand] = j
        ncand += dx * dx + dy * dy < r2
    ints = (ci, cj) + ints[2:]
    return _index_candidates(p, ncand, ints, floats)


@njit(cache=True)
def _index_candidates(p, ncand, ints, floats):
    """Each robot's incidence list of candidates ``0 .. ncand - 1``; the anchor is ``p``."""
    n = p.shape[0]
    (ci, cj, inc_start, inc, cmark, act, prevmark, curmark, l0, l1, cell_of, order, start,
     tmp_j) = ints
    anchor, ai, aj, tmp_d, fs = floats
    if cmark.shape[0] < ci.shape[0]:
        cmark = np.full(ci.shape[0], -1, np.int64)
        act = np.empty(ci.shape[0], np.int64)
    if inc.shape[0] < 2 * ncand:
        inc = np.empty(2 * ci.shape[0], np.int64)
    for r in range(n + 1):
        inc_start[r] = 0
    for c in range(ncand):
        inc_start[ci[c] + 1] += 1
        inc_start[cj[c] + 1] += 1
    for r in range(n):
        inc_start[r + 1] += inc_start[r]
    cursor = cell_of  # free scratch of N after the search
    for r in range(n):
        cursor[r] = inc_start[r]
    for c in range(ncand):  # increasing c: each robot's list is sorted
        inc[cursor[ci[c]]] = c
        cursor[ci[c]] += 1
        inc[cursor[cj[c]]] = c
        cursor[cj[c]] += 1
    for r in range(n):
        anchor[r, 0] = p[r, 0]
        anchor[r, 1] = p[r, 1]
    ints = (ci, cj, inc_start, inc, cmark, act, prevmark, curmark, l0, l1, cell_of, order,
            start, tmp_j)
    floats = (anchor, ai, aj, tmp_d, fs)
    return ncand, ints, floats


@njit(cache=True)
def _moved_within(p, q, slack2):
    """Whether every robot of ``p`` is within ``sqrt(slack2)`` of its position in ``q``."""
    for k in range(p.shape[0]):
        dx = p[k, 0] - q[k, 0]
        dy = p[k, 1] - q[k, 1]
        if dx * dx + dy * dy > slack2:
            return False
    return True


@njit(cache=True)
def no_seed():
    """The ``seed`` of :func:`resolve_one` that never seeds (every rebuild searches)."""
    empty = np.empty(0, np.int64)
    return (empty, empty, 0, 0, 0, np.empty((0, 2)), -1.0)


@njit(cache=True)
def resolve_one(p, prm, ncand, built, stamp, ints, floats, stats, seed):
    """Contact passes of one swarm ``p`` ``(N, 2)``, in place (see :func:`resolve_contacts`).

    ``ncand, built`` and the candidate list in ``ints`` persist between calls for one swarm
    (``built=False`` for a new swarm); ``stamp`` is a pass counter that only grows. Returns
    ``(ncand, built, stamp, ints, floats)``.

    ``seed = (li, lj, lo, hi, base, q, slack2)``: the swarm's links ``lo .. hi - 1`` found
    at positions ``q`` (see :func:`seed_candidates`), a superset of the candidates while every
    robot is within ``sqrt(slack2)`` of ``q``; a rebuild then filters them instead of
    searching (the same list). ``slack2 < 0``: always search (:func:`no_seed`).

    Exactly the numpy passes: a pass pushes every overlapping pair, in ``(i, j)`` order. After
    the first pass only pairs with a robot pushed in the previous pass can overlap (the
    others have not moved), so only those are looked at -- in ``(i, j)`` order again.
    """
    n = p.shape[0]
    diameter, reach, half_margin2 = prm.diameter, prm.reach, prm.half_margin2
    passes, tol, k_push, brute_max = prm.passes, prm.tol, prm.k_push, prm.brute_max
    hit_d2 = diameter * diameter * (1.0 + 1e-9)  # beyond: hypot > diameter, no overlap
    (ci, cj, inc_start, inc, cmark, act, prevmark, curmark, lists, _, cell_of, order, start,
     tmp_j) = ints
    anchor, ai, aj, tmp_d, fs = floats
    n_prev = -1  # robots pushed in the previous pass (in lists[prev:]); -1: all may have moved
    prev = 0
    stats[0] += 1
    for _ in range(passes):
        stamp += 1
        stats[1] += 1
        need = not built
        if built:
            count = n if n_prev < 0 else n_prev
            for q in range(count):
                r = q if n_prev < 0 else lists[prev + q]
                dx = p[r, 0] - anchor[r, 0]
                dy = p[r, 1] - anchor[r, 1]
                if dx * dx + dy * dy > half_margin2:
                    need = True
                    break
        if need:
            stats[2] += 1
            li, lj, lo, hi, base, q_links, slack2 = seed
            if slack2 >= 0.0 and _moved_within(p, q_links, slack2):
                ncand, ints, floats = seed_candidates(p, li, lj, lo, hi, base, reach, ints,
                                                      floats)
            else:
                ncand, ints, floats = _build_candidates(p, reach, brute_max, ints, floats)
            (ci, cj, inc_start, inc, cmark, act, prevmark, curmark, lists, _, cell_of, order,
             start, tmp_j) = ints
            anchor, ai, aj, tmp_d, fs = floats
            built = True
            if ncand == 0:
                return ncand, built, stamp, ints, floats
        # which candidates to look at: all (first pass), or those of the robots pushed in the
        # previous pass: few -> gathered and sorted; many -> marked, then all scanned
        n_act = -1  # all
        marked = False
        if n_prev >= 0:
            deg = 0
            for q in range(n_prev):
                r = lists[prev + q]
                deg += inc_start[r + 1] - inc_start[r]
            gather = GATHER_RATIO * deg < ncand
            n_act = 0
            for q in range(n_prev):
                r = lists[prev + q]
                for t in range(inc_start[r], inc_start[r + 1]):
                    c = inc[t]
                    if cmark[c] != stamp:
                        cmark[c] = stamp
                        if gather:
                            act[n_act] = c
                            n_act += 1
            if gather:
                act[:n_act].sort()
            else:
                n_act = -1
                marked = True
        cur = n - prev  # the other half of lists
        n_cur = 0
        count = ncand if n_act < 0 else n_act
        stats[3] += count
        for q in range(count):
            c = q if n_act < 0 else act[q]
            if marked and cmark[c] != stamp:
                continue
            i = ci[c]
            j = cj[c]
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            if not dx * dx + dy * dy <= hit_d2:
                continue
            stats[4] += 1
            dist = math.hypot(dx, dy)
            overlap = diameter - dist
            if overlap > tol:
                stats[5] += 1
                if dist < 1e-12:
                    ux = 1.0
                    uy = 0.0
                else:
                    ux = dx / dist
                    uy = dy / dist
                sc = k_push * (overlap + tol)
                px = ux * sc
                py = uy * sc
                if curmark[i] != stamp:
                    curmark[i] = stamp
                    lists[cur + n_cur] = i
                    n_cur += 1
                if curmark[j] != stamp:
                    curmark[j] = stamp
                    lists[cur + n_cur] = j
                    n_cur += 1
                ai[i, 0] += px
                ai[i, 1] += py
                aj[j, 0] += px
                aj[j, 1] += py
        if n_cur == 0:
            return ncand, built, stamp, ints, floats
        # numpy adds the bincounts to every robot; adding 0.0 to the others changes nothing
        for q in range(n_cur):
            r = lists[cur + q]
            p[r, 0] = (p[r, 0] + ai[r, 0]) - aj[r, 0]
            p[r, 1] = (p[r, 1] + ai[r, 1]) - aj[r, 1]
            ai[r, 0] = 0.0
            ai[r, 1] = 0.0
            aj[r, 0] = 0.0
            aj[r, 1] = 0.0
        n_prev = n_cur
        prev = cur
    return ncand, built, stamp, ints, floats


@njit(cache=True)
def resolve_batch(pos, prm):
    """:func:`resolve_contacts` for every swarm of ``pos`` ``(B, N, 2)``, in place; returns
    the counters (:data:`CONTACT_STATS`)."""
    b = pos.shape[0]
    n = pos.shape[1]
    ints, floats = new_contact_state(n)
    stamp = 0
    stats = np.zeros(8, np.int64)
    seed = no_seed()
    for s in range(b):
        _, _, stamp, ints, floats = resolve_one(pos[s], prm, 0, False, stamp, ints, floats,
                                                stats, seed)
    return stats
