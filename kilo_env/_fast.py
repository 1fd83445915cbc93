"""Compiled (numba) kernels of the simulator's hot paths, and the backend switch.

Two backends compute the same thing:

``numpy``  the reference path: whole-array numpy operations (``kilo_env.core`` et al.);
``numba``  the kernels below, compiled on first use (and cached on disk).

The backend is chosen by the environment variable ``KILO_ENV_BACKEND`` (``numpy``,
``numba`` or ``auto``; default ``auto`` = numba if it can be imported), and can be changed
at run time with :func:`set_backend` / :func:`use_backend`. ``KILO_ENV_THREADS`` (default
1; ``auto``: the CPUs) or :func:`set_threads` sets the threads the numba kernels split a batch
of swarms over (results do not depend on it; worth it only on an otherwise idle machine). A
:class:`~kilo_env.core.SwarmSim` takes the backend current when it is built (its ``backend``
attribute may be changed later).

The kernels reproduce the numpy path operation for operation -- the same formulas in the
same order, pairs in the same (lexicographic) order, pushes and sums accumulated in the same
order, random numbers drawn by numpy in the same order -- so both backends give the same
trajectories; the only difference allowed is floating-point rounding where the compiled
math library and numpy's disagree (on the machines tested they agree bit for bit).

What the numba path does differently, only for speed:

- neighbour search: all pairs for small swarms (``BRUTE_MAX_N``), a cell list otherwise
  (cells of the search radius, a 3 x 3 stencil; ``O(N)`` per search, no ``N x N`` array);
- contacts: loops swarm by swarm, each swarm keeping its own candidate list (pairs within
  ``2 r + CANDIDATE_MARGIN_M``) across substeps until one of its robots has moved more than
  half the margin; the result does not depend on the candidate list, only on the pairs that
  overlap, which every list contains;
- message delivery and the K-nearest tables: one pass over the received messages with an
  insertion into each receiver's sorted top-K (stable, as numpy's ``lexsort``).
"""

from __future__ import annotations

import math
import os
from contextlib import contextmanager

import numpy as np

BACKENDS = ("numpy", "numba")
ENV_VAR = "KILO_ENV_BACKEND"
THREADS_VAR = "KILO_ENV_THREADS"

try:  # pragma: no cover - exercised by whichever environment runs the tests
    import numba
    from numba import njit, prange

    HAVE_NUMBA = True
    NUMBA_VERSION = numba.__version__
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False
    NUMBA_VERSION = None

    def njit(*args, **kwargs):  # noqa: D103 - a stand-in so the module still imports
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

    prange = range


BRUTE_MAX_N = 48
"""Largest swarm searched by testing all pairs in the numba kernels (a cell list above)."""
CANDIDATE_MARGIN_M = 0.008
"""Extra radius of the numba contact candidate lists [m]; a list is rebuilt when one of its
swarm's robots has moved more than half of it (robots move ~1 mm per substep). Tuned, with
``SMALL_SWARM_MARGIN_M`` for swarms of at most ``BRUTE_MAX_N`` robots, whose lists are cheap
to scan but cost all pairs to rebuild; the results do not depend on either."""
SMALL_SWARM_MARGIN_M = 0.016
GRID_CELLS_PER_ROBOT = 16
"""The cell list never has more than this many cells per robot (+1024); cells grow instead
(for swarms spread over huge areas), which keeps memory ``O(N)``."""


def candidate_margin(n: int) -> float:
    """The contact candidate margin for swarms of ``n`` robots [m]."""
    return SMALL_SWARM_MARGIN_M if n <= BRUTE_MAX_N else CANDIDATE_MARGIN_M


def _check(name: str) -> str:
    if not isinstance(name, str) or name.strip().lower() not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    name = name.strip().lower()
    if name == "numba" and not HAVE_NUMBA:
        raise ImportError("the numba backend needs numba (pip install numba)")
    return name


def _backend_from_env() -> str:
    raw = os.environ.get(ENV_VAR, "").strip().lower()
    if raw in ("", "auto"):
        return "numba" if HAVE_NUMBA else "numpy"
    if raw not in BACKENDS:
        raise ValueError(f"{ENV_VAR} must be one of numpy, numba, auto; got {raw!r}")
    return _check(raw)


_backend = _backend_from_env()


def _cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover
        return max(1, os.cpu_count() or 1)


def _threads_from_env() -> int:
    raw = os.environ.get(THREADS_VAR, "").strip().lower()
    if raw == "":
        return 1
    if raw == "auto":
        return _cpu_count() if HAVE_NUMBA else 1
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"{THREADS_VAR} must be an integer >= 1, got {raw!r}") from None
    if value < 1:
        raise ValueError(f"{THREADS_VAR} must be an integer >= 1, got {raw!r}")
    return value


_threads = _threads_from_env()


def get_threads() -> int:
    """Threads the numba kernels split a batch of swarms over (default 1: serial)."""
    return _threads


def set_threads(k: int) -> None:
    """Split batches of swarms over ``k`` threads in the numba kernels (1: serial).

    Every swarm is computed exactly as in the serial kernel, so the results do not depend on
    ``k``. A single swarm always runs serially. On a machine busy with other jobs a parallel
    step waits for its slowest thread; ``set_threads(1)`` (or ``KILO_ENV_THREADS=1``) avoids
    that."""
    global _threads
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"threads must be an integer >= 1, got {k!r}")
    _threads = k


def get_backend() -> str:
    """The current default backend, ``"numpy"`` or ``"numba"``."""
    return _backend


def set_backend(name: str) -> None:
    """Make ``name`` (``"numpy"`` or ``"numba"``) the default backend."""
    global _backend
    _backend = _check(name)


@contextmanager
def use_backend(name: str):
    """``with use_backend("numpy"): ...`` -- the default backend inside the block."""
    global _backend
    old, _backend = _backend, _check(name)
    try:
        yield
    finally:
        _backend = old


def resolve(name: str | None) -> str:
    """``name`` checked, or the default backend when None."""
    return _backend if name is None else _check(name)


# =========================================================================== neighbour search
# Pair modes: how "closer than r" and the distance are computed, to match the numpy path.
MODE_SQRT = 0
"""``dx*dx + dy*dy < r*r``, distance ``sqrt`` of it (numpy's dense search)."""
MODE_HYPOT = 1
"""``hypot(dx, dy) < r``, distance ``hypot`` (numpy's KD-tree search)."""
MODE_NODIST = 2
"""``dx*dx + dy*dy < r*r``, no distance (contact candidates)."""


@njit(cache=True)
def _grow_int(a, need):
    if need <= a.shape[0]:
        return a
    b = np.empty(max(need, 2 * a.shape[0]), a.dtype)
    b[: a.shape[0]] = a
    return b


@njit(cache=True)
def _grow_float(a, need):
    if need <= a.shape[0]:
        return a
    b = np.empty(max(need, 2 * a.shape[0]), a.dtype)
    b[: a.shape[0]] = a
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
def _pairs_one(p, radius, mode, brute_max, offset, oi, oj, od, cnt, cell_of, order, start, tmp_j,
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
                oi = _grow_int(oi, cnt + n - i)
                oj = _grow_int(oj, cnt + n - i)
                if mode != MODE_NODIST:
                    od = _grow_float(od, cnt + n - i)
            for j in range(i + 1, n):
                d2 = d2b[j]
                if not d2 <= r2_hi:
                    continue
                ok, d = _accept(xi - xs[j], yi - ys[j], d2, radius, r2, mode)
                if ok:
                    oi[cnt] = offset + i
                    oj[cnt] = offset + j
                    if mode != MODE_NODIST:
                        od[cnt] = d
                    cnt += 1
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
                tmp_j = _grow_int(tmp_j, m + hi - lo)
                tmp_d = _grow_float(tmp_d, m + hi - lo)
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
                oi = _grow_int(oi, cnt + m)
                oj = _grow_int(oj, cnt + m)
                if mode != MODE_NODIST:
                    od = _grow_float(od, cnt + m)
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
        oi, oj, od, cnt, start, tmp_j, tmp_d = _pairs_one(
            pos[s], radius, mode, brute_max, s * n, oi, oj, od, cnt, cell_of, order, start, tmp_j,
            tmp_d, fs
        )
    if mode == MODE_NODIST:
        return oi[:cnt].copy(), oj[:cnt].copy(), np.zeros(cnt)
    return oi[:cnt].copy(), oj[:cnt].copy(), od[:cnt].copy()


# =========================================================================== contacts
GATHER_RATIO = 16
"""A contact pass after the first looks at the candidates of the robots pushed in the pass
before (gathered and sorted) when they are fewer than 1 / GATHER_RATIO of all, else scans
all candidates with a test of both robots' marks."""
CONTACT_STATS = ("calls", "passes", "rebuilds", "pairs_looked_at", "pairs_near", "pushes")
"""The counters the contact kernels return (``stats[k]``, k in this order)."""


@njit(cache=True)
def _new_contact_state(n):
    """Scratch of :func:`_resolve_one` for swarms of ``n`` robots: ``(ints, floats)``.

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
    n = p.shape[0]
    (ci, cj, inc_start, inc, cmark, act, prevmark, curmark, l0, l1, cell_of, order, start,
     tmp_j) = ints
    anchor, ai, aj, tmp_d, fs = floats
    ci, cj, _, ncand, start, tmp_j, tmp_d = _pairs_one(  # (no distances: od is not written)
        p, reach, MODE_NODIST, brute_max, 0, ci, cj, tmp_d, 0, cell_of, order, start, tmp_j,
        tmp_d, fs
    )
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


@njit(cache=True, inline="always")
def _resolve_one(p, diameter, reach, half_margin2, passes, tol, k_push, brute_max,
                 ncand, built, stamp, ints, floats, stats):
    """Contact passes of one swarm ``p`` ``(N, 2)``, in place (see ``core.resolve_contacts``).

    ``ncand, built`` and the candidate list in ``ints`` persist between calls for one swarm
    (``built=False`` for a new swarm); ``stamp`` is a pass counter that only grows. Returns
    ``(ncand, built, stamp, ints, floats)``.

    Exactly the numpy passes: a pass pushes every overlapping pair, in ``(i, j)`` order. After
    the first pass only pairs with a robot pushed in the previous pass can overlap (the
    others have not moved), so only those are looked at -- in ``(i, j)`` order again.
    """
    n = p.shape[0]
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
def resolve_batch(pos, diameter, margin, passes, tol, k_push, brute_max):
    """``core.resolve_contacts`` for every swarm of ``pos`` ``(B, N, 2)``, in place."""
    b = pos.shape[0]
    n = pos.shape[1]
    ints, floats = _new_contact_state(n)
    reach = diameter + margin
    half2 = (0.5 * margin) ** 2
    stamp = 0
    stats = np.zeros(8, np.int64)
    for s in range(b):
        _, _, stamp, ints, floats = _resolve_one(
            pos[s], diameter, reach, half2, passes, tol, k_push, brute_max, 0, False, stamp,
            ints, floats, stats
        )
    return stats


# =========================================================================== one control step
STEP_FLOAT_PARAMS = ("alpha", "1 - alpha", "neighbour_memory", "1 - memory", "neighbour_weight",
                     "1 - memory - weight", "forward_speed", "turn_leg_speed", "wheelbase",
                     "substep_s", "diameter", "candidate_margin", "contact_tolerance",
                     "push_factor", "r_comm")
STEP_INT_PARAMS = ("substeps", "contact_passes", "link_mode", "brute_max")


@njit(cache=True)
def _step_chunk(lo, hi, actions, estimate, light, heard_count, heard_sum, sample_count,
                pos, heading, leg_gain, unoise, signal, last_action,
                alpha, c_alpha, mem, c_mem, w_nb, c_mw,
                forward, v_turn, wheelbase, h, substeps,
                diameter, margin, passes, tol, k_push, r_comm, link_mode, brute_max,
                new_est, new_cnt, new_head, stats, link_cap):
    """Swarms ``lo .. hi - 1`` of :func:`step_kernel`; returns their links (flat indices, in
    order) as ``(i, j, dist, count)`` buffers."""
    n = pos.shape[1]
    # ---- estimates (the candidates of core.SwarmSim._update_estimates)
    for s in range(lo, hi):
        for k in range(n):
            rule = actions[s, k, 1]
            z = estimate[s, k]
            sv = light[s, k]
            nh = heard_count[s, k]
            hs = heard_sum[s, k]
            cnt = sample_count[s, k]
            if rule == 1:
                cnt = 1
            elif rule == 2:
                cnt = cnt + 1
            if rule == 0:
                v = z
            elif rule == 1:
                v = sv
            elif rule == 2:
                v = z + (sv - z) / max(cnt, 1)
            elif rule == 3:
                v = alpha * z + c_alpha * (sv + hs) / (1.0 + nh)
            elif rule == 4:
                if nh > 0:
                    v = mem * z + c_mem * (hs / max(nh, 1))
                else:
                    v = z
            else:
                if nh > 0:
                    v = mem * z + w_nb * (hs / max(nh, 1)) + c_mw * sv
                else:
                    v = mem * z + c_mem * sv
            new_est[s, k] = v
            new_cnt[s, k] = cnt
            signal[s, k] = actions[s, k, 2]
            for q in range(3):
                last_action[s, k, q] = actions[s, k, q]
    # ---- motion and contacts, swarm by swarm
    v_lin = np.empty(n)
    omega = np.empty(n)
    arc = np.empty(n)
    turning = np.empty(n, np.bool_)
    th_prev = np.empty(n)
    sin_prev = np.empty(n)
    cos_prev = np.empty(n)
    ints, floats = _new_contact_state(n)
    stamp = 0
    reach = diameter + margin
    half2 = (0.5 * margin) ** 2
    two_pi = 2 * np.pi
    for s in range(lo, hi):
        p = pos[s]
        th = new_head[s]
        for k in range(n):
            m = actions[s, k, 0]
            if m == 1:
                l0 = forward
                l1 = forward
            elif m == 2:
                l0 = 0.0
                l1 = v_turn
            elif m == 3:
                l0 = v_turn
                l1 = 0.0
            else:
                l0 = 0.0
                l1 = 0.0
            l0 = l0 * (leg_gain[s, k, 0] * (1.0 + unoise[s, k, 0]))
            l1 = l1 * (leg_gain[s, k, 1] * (1.0 + unoise[s, k, 1]))
            v_lin[k] = (l0 + l1) / 2.0
            om = (l1 - l0) / wheelbase
            omega[k] = om
            t = abs(om) > 1e-12
            turning[k] = t
            arc[k] = v_lin[k] / (om if t else 1.0)
            th[k] = heading[s, k]
        ncand = 0
        built = False
        for step in range(substeps):
            for k in range(n):
                th0 = th[k]
                th1 = th0 + omega[k] * h
                if turning[k]:
                    if step == 0 or th0 != th_prev[k]:
                        s0 = np.sin(th0)
                        c0 = np.cos(th0)
                    else:  # th0 is last substep's th1: reuse its sine and cosine
                        s0 = sin_prev[k]
                        c0 = cos_prev[k]
                    s1 = np.sin(th1)
                    c1 = np.cos(th1)
                    p[k, 0] += arc[k] * (s1 - s0)
                    p[k, 1] += arc[k] * (c0 - c1)
                    th_prev[k] = th1
                    sin_prev[k] = s1
                    cos_prev[k] = c1
                elif v_lin[k] != 0.0:
                    vh = v_lin[k] * h
                    p[k, 0] += vh * np.cos(th0)
                    p[k, 1] += vh * np.sin(th0)
                # else: a stopped robot moves by exactly 0 (x + 0.0 == x)
                t = th1 + np.pi
                if not (t >= 0.0 and t < two_pi):  # np.mod(t, 2 pi) is t itself there
                    t = np.mod(t, two_pi)
                th[k] = t - np.pi
            ncand, built, stamp, ints, floats = _resolve_one(
                p, diameter, reach, half2, passes, tol, k_push, brute_max, ncand, built, stamp,
                ints, floats, stats
            )
    # ---- the new true links of these swarms
    oi = np.empty(link_cap, np.int64)
    oj = np.empty(link_cap, np.int64)
    od = np.empty(link_cap, np.float64)
    ints, floats = _new_contact_state(n)
    cell_of, order, start, tmp_j = ints[10], ints[11], ints[12], ints[13]
    tmp_d, fs = floats[3], floats[4]
    cnt = 0
    for s in range(lo, hi):
        oi, oj, od, cnt, start, tmp_j, tmp_d = _pairs_one(
            pos[s], r_comm, link_mode, brute_max, s * n, oi, oj, od, cnt, cell_of, order, start,
            tmp_j, tmp_d, fs
        )
    return oi, oj, od, cnt


@njit(cache=True)
def chunk_bounds(b, chunks):
    bounds = np.empty(chunks + 1, np.int64)
    for c in range(chunks + 1):
        bounds[c] = (b * c) // chunks
    return bounds


@njit(cache=True)
def step_kernel(actions, estimate, light, heard_count, heard_sum, sample_count,
                pos, heading, leg_gain, unoise, signal, last_action, fpar, ipar):
    """Estimate update, motion with contacts after every substep, and the new true links.

    Writes ``pos``, ``signal`` and ``last_action`` in place; returns the new
    ``(estimate, sample_count, heading)``, the links ``(i, j, dist)`` and the contact
    counters (:data:`CONTACT_STATS`). Swarm by swarm, in one thread. ``fpar``, ``ipar``: the
    float and integer parameters (:data:`STEP_FLOAT_PARAMS`, :data:`STEP_INT_PARAMS`)."""
    (alpha, c_alpha, mem, c_mem, w_nb, c_mw, forward, v_turn, wheelbase, h, diameter, margin,
     tol, k_push, r_comm) = (fpar[0], fpar[1], fpar[2], fpar[3], fpar[4], fpar[5], fpar[6],
                             fpar[7], fpar[8], fpar[9], fpar[10], fpar[11], fpar[12],
                             fpar[13], fpar[14])
    substeps, passes, link_mode, brute_max = ipar[0], ipar[1], ipar[2], ipar[3]
    b = pos.shape[0]
    n = pos.shape[1]
    new_est = np.empty((b, n))
    new_cnt = np.empty((b, n), np.int64)
    new_head = np.empty((b, n))
    stats = np.zeros(8, np.int64)
    li, lj, ld, cnt = _step_chunk(
        0, b, actions, estimate, light, heard_count, heard_sum, sample_count, pos, heading,
        leg_gain, unoise, signal, last_action, alpha, c_alpha, mem, c_mem, w_nb, c_mw,
        forward, v_turn, wheelbase, h, substeps, diameter, margin, passes, tol, k_push, r_comm,
        link_mode, brute_max, new_est, new_cnt, new_head, stats, max(64, 4 * b * n))
    return new_est, new_cnt, new_head, li[:cnt].copy(), lj[:cnt].copy(), ld[:cnt].copy(), stats


@njit(cache=True, parallel=True)
def step_kernel_parallel(actions, estimate, light, heard_count, heard_sum, sample_count,
                         pos, heading, leg_gain, unoise, signal, last_action, fpar, ipar,
                         chunks):
    """:func:`step_kernel` with the swarms split into ``chunks`` run in parallel (the same
    results: every swarm is computed exactly as in the serial kernel)."""
    (alpha, c_alpha, mem, c_mem, w_nb, c_mw, forward, v_turn, wheelbase, h, diameter, margin,
     tol, k_push, r_comm) = (fpar[0], fpar[1], fpar[2], fpar[3], fpar[4], fpar[5], fpar[6],
                             fpar[7], fpar[8], fpar[9], fpar[10], fpar[11], fpar[12],
                             fpar[13], fpar[14])
    substeps, passes, link_mode, brute_max = ipar[0], ipar[1], ipar[2], ipar[3]
    b = pos.shape[0]
    n = pos.shape[1]
    new_est = np.empty((b, n))
    new_cnt = np.empty((b, n), np.int64)
    new_head = np.empty((b, n))
    bounds = chunk_bounds(b, chunks)
    all_stats = np.zeros((chunks, 8), np.int64)
    cap = max(64, 8 * (b // chunks + 1) * n)
    buf_i = np.empty((chunks, cap), np.int64)
    buf_j = np.empty((chunks, cap), np.int64)
    buf_d = np.empty((chunks, cap), np.float64)
    counts = np.zeros(chunks, np.int64)
    for c in prange(chunks):
        lo = bounds[c]
        hi = bounds[c + 1]
        oi, oj, od, cnt = _step_chunk(
            lo, hi, actions, estimate, light, heard_count, heard_sum, sample_count, pos,
            heading, leg_gain, unoise, signal, last_action, alpha, c_alpha, mem, c_mem, w_nb,
            c_mw, forward, v_turn, wheelbase, h, substeps, diameter, margin, passes, tol,
            k_push, r_comm, link_mode, brute_max, new_est, new_cnt, new_head, all_stats[c],
            cap)
        counts[c] = cnt
        if cnt <= cap:
            buf_i[c, :cnt] = oi[:cnt]
            buf_j[c, :cnt] = oj[:cnt]
            buf_d[c, :cnt] = od[:cnt]
    overflow = False
    for c in range(chunks):
        overflow = overflow or counts[c] > cap
    if overflow:  # denser than 8 links per robot on average: search again, serially
        li, lj, ld = pairs_batch(pos, r_comm, link_mode, brute_max)
    else:
        total = 0
        for c in range(chunks):
            total += counts[c]
        li = np.empty(total, np.int64)
        lj = np.empty(total, np.int64)
        ld = np.empty(total, np.float64)
        at = 0
        for c in range(chunks):
            m = counts[c]
            li[at:at + m] = buf_i[c, :m]
            lj[at:at + m] = buf_j[c, :m]
            ld[at:at + m] = buf_d[c, :m]
            at += m
    stats = np.zeros(8, np.int64)
    for c in range(chunks):
        for q in range(8):
            stats[q] += all_stats[c, q]
    return new_est, new_cnt, new_head, li, lj, ld, stats


@njit(cache=True)
def _sense_swarms(lo, hi, offs, li, lj, ld, u, g, p_heard, noise_mm, min_mm, est, sig,
                  heard_count, heard_sum, nb_mask, nb_dist, nb_est, nb_sig):
    """:func:`sense_kernel` for swarms ``lo .. hi - 1``; their links are
    ``offs[s] .. offs[s + 1]`` (both robots of a link are in one swarm)."""
    n = heard_count.shape[1]
    k_max = nb_mask.shape[2]
    n_links = li.shape[0]
    filled = np.zeros(n, np.int64)
    sender = np.empty((n, k_max), np.int64)
    for b in range(lo, hi):
        base = b * n
        for k in range(n):
            heard_count[b, k] = 0
            heard_sum[b, k] = 0.0
            filled[k] = 0
        for side in range(2):  # the numpy order: every (i -> j) message, then every (j -> i)
            for e0 in range(offs[b], offs[b + 1]):
                e = e0 + side * n_links
                if not u[e] < p_heard:
                    continue
                if side == 0:
                    rk = li[e0] - base
                    s = lj[e0]
                else:
                    rk = lj[e0] - base
                    s = li[e0]
                sk = s - base
                heard_count[b, rk] += 1
                heard_sum[b, rk] += est[b, sk]
                dmm = max(ld[e0] * 1000.0 + g[e] * noise_mm, min_mm)
                f = filled[rk]
                # insert after every listed entry with distance <= dmm
                w = f
                while w > 0 and nb_dist[b, rk, w - 1] > dmm:
                    w -= 1
                if w >= k_max:
                    continue
                last = f if f < k_max else k_max - 1
                for q in range(last, w, -1):
                    nb_dist[b, rk, q] = nb_dist[b, rk, q - 1]
                    sender[rk, q] = sender[rk, q - 1]
                nb_dist[b, rk, w] = dmm
                sender[rk, w] = sk
                if f < k_max:
                    filled[rk] = f + 1
        for k in range(n):
            f = filled[k]
            for q in range(k_max):
                if q < f:
                    sk = sender[k, q]
                    nb_mask[b, k, q] = True
                    nb_est[b, k, q] = est[b, sk]
                    nb_sig[b, k, q] = sig[b, sk]
                else:
                    nb_mask[b, k, q] = False
                    nb_dist[b, k, q] = 0.0
                    nb_est[b, k, q] = 0.0
                    nb_sig[b, k, q] = 0


@njit(cache=True)
def _link_offsets(li, m_sw, n):
    """``offs[s]``: the first link of swarm s (links sorted by their first robot)."""
    offs = np.empty(m_sw + 1, np.int64)
    e = 0
    for s in range(m_sw + 1):
        while e < li.shape[0] and li[e] < s * n:
            e += 1
        offs[s] = e
    return offs


@njit(cache=True)
def sense_kernel(li, lj, ld, u, g, p_heard, noise_mm, min_mm, est, sig,
                 heard_count, heard_sum, nb_mask, nb_dist, nb_est, nb_sig):
    """Deliver messages over links ``(li, lj, ld)`` (flat indices ``b * N + k`` over the
    swarms of the ``(M, N)`` arrays, sorted) and fill the tables (``heard_*`` ``(M, N)``,
    ``nb_*`` ``(M, N, K)``) in place, as ``core._sense_messages``.

    Message ``e`` of the numpy path is ``(recv, send) = (li[e], lj[e])`` for ``e < L`` and
    ``(lj[e - L], li[e - L])`` after; it gets through when ``u[e] < p_heard`` with distance
    ``max(1000 d + g[e] noise_mm, min_mm)``. Each receiver's table lists its K nearest by
    that distance, ties in message order (numpy's stable lexsort)."""
    m_sw = heard_count.shape[0]
    offs = _link_offsets(li, m_sw, heard_count.shape[1])
    _sense_swarms(0, m_sw, offs, li, lj, ld, u, g, p_heard, noise_mm, min_mm, est, sig,
                  heard_count, heard_sum, nb_mask, nb_dist, nb_est, nb_sig)


@njit(cache=True, parallel=True)
def sense_kernel_parallel(li, lj, ld, u, g, p_heard, noise_mm, min_mm, est, sig,
                          heard_count, heard_sum, nb_mask, nb_dist, nb_est, nb_sig, chunks):
    """:func:`sense_kernel` with the swarms split into ``chunks`` run in parallel."""
    m_sw = heard_count.shape[0]
    offs = _link_offsets(li, m_sw, heard_count.shape[1])
    bounds = chunk_bounds(m_sw, chunks)
    for c in prange(chunks):
        _sense_swarms(bounds[c], bounds[c + 1], offs, li, lj, ld, u, g, p_heard, noise_mm,
                      min_mm, est, sig, heard_count, heard_sum, nb_mask, nb_dist, nb_est,
                      nb_sig)


@njit(cache=True)
def light_kernel(vals, lnoise, sigma, light, light_prev, light_max):
    """``light_prev = light; light = clip(vals + sigma * noise, 0, light_max)``, ``(B, N)``."""
    for b in range(vals.shape[0]):
        for k in range(vals.shape[1]):
            light_prev[b, k] = light[b, k]
            x = vals[b, k] + sigma * lnoise[b, k]
            light[b, k] = min(max(x, 0.0), light_max)
