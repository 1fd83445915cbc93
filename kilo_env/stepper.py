"""The fused numba driver of one control step: estimates, motion with contacts, new links.

Owns: :class:`StepParams` (every scalar of the step kernels, built once from a
:class:`~kilo_env.config.SwarmConfig` by :func:`step_params`), :class:`StepState` (the arrays
a step reads and writes) and :func:`step` (:func:`step_kernel` / :func:`step_parallel`),
which run the stage kernels of :mod:`kilo_env.estimates`, :mod:`kilo_env.motion`,
:mod:`kilo_env.contacts` and :mod:`kilo_env.pairs` swarm by swarm in one compiled call
(numba inlines the small ones; the contact passes, :func:`kilo_env.contacts.resolve_one`,
stay one compiled function that the reset's :func:`kilo_env.contacts.resolve_batch` shares,
so a first run compiles them once). It holds no physics of its own; the numpy backend runs
the same stages one after another in :class:`kilo_env.core.SwarmSim`.

Only for speed: a swarm whose positions are those its current links were found at seeds its
first contact candidate list from those links (a superset of the candidates) instead of
searching again; the contact result never depends on the candidate list.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kilo_env import contacts, estimates, motion
from kilo_env.backend import njit, plain, run_chunks
from kilo_env.contacts import ContactParams, new_contact_state, resolve_one, seed_candidates
from kilo_env.estimates import EstimateParams, update_swarm
from kilo_env.motion import MotionParams, substep, swarm_velocities
from kilo_env.pairs import BRUTE_MAX_N, link_mode, pairs_one, swarm_offsets


class StepParams(NamedTuple):
    """Every scalar of one control step, grouped by stage."""

    estimate: EstimateParams
    motion: MotionParams
    contact: ContactParams
    r_comm: float
    link_mode: int  # kilo_env.pairs.MODE_*: link distances as the numpy search computes them
    brute_max: int
    seed_from_links: bool  # the links reach at least as far as the contact candidates
    seed_slack2: float  # squared drift from the links' positions that keeps them a superset


class StepState(NamedTuple):
    """The arrays of one step: read, written in place (pos, leg_noise, signal, last_action,
    links_pos, the inbox)."""

    actions: np.ndarray  # (B, N, 3) int64
    estimate: np.ndarray
    light: np.ndarray
    inbox_count: np.ndarray  # (B, N): kilo_env.inbox, emptied by every rule but HOLD
    inbox_total: np.ndarray
    sample_count: np.ndarray
    pos: np.ndarray
    heading: np.ndarray
    leg_gain: np.ndarray
    leg_noise: np.ndarray  # (B, N, 2) the current per-leg motion noise, redrawn in place
    unoise: np.ndarray  # (B, N, R, 2) this step's leg-noise candidates (motion.noise_draws)
    steps: np.ndarray  # (B,) int64 control steps since each swarm's reset
    signal: np.ndarray
    last_action: np.ndarray
    links_i: np.ndarray  # the current links (flat, sorted) ...
    links_j: np.ndarray
    links_pos: np.ndarray  # ... and the positions they were found at (B, N, 2)


def step_params(cfg) -> StepParams:
    """The :class:`StepParams` of a :class:`~kilo_env.config.SwarmConfig`."""
    cp = contacts.params(cfg.radius_m, cfg.n_robots)
    # Two robots each within m of where the links were found, now closer than the candidate
    # reach, were closer than reach + 2 m < r_comm then: linked (with a margin for rounding).
    slack = 0.5 * (cfg.r_comm_m - cp.reach) * (1.0 - 1e-6)
    return StepParams(estimates.params(cfg), motion.params(cfg), cp, float(cfg.r_comm_m),
                      int(link_mode(cfg.n_robots)), int(BRUTE_MAX_N),
                      bool(cfg.r_comm_m >= cp.reach), float(slack * slack) if slack > 0 else -1.0)


def step(prm: StepParams | tuple, st: StepState, threads: int = 1):
    """One control step of every swarm of ``st``: :func:`step_kernel` (``threads < 2``) or
    :func:`step_parallel`. ``prm``: the :class:`StepParams`, or ``plain(prm)`` made once (what
    the kernels take; :func:`kilo_env.backend.plain`)."""
    args = plain(prm) if isinstance(prm, StepParams) else prm
    if threads < 2:
        return step_kernel(args, tuple(st))
    return step_parallel(args, st, threads)


@njit(cache=True, inline="always")
def _named(prm, st):
    """The :class:`StepParams` and :class:`StepState` of their plain tuples."""
    return (StepParams(EstimateParams(*prm[0]), MotionParams(*prm[1]), ContactParams(*prm[2]),
                       prm[3], prm[4], prm[5], prm[6], prm[7]), StepState(*st))


@njit(cache=True, inline="always")
def _step_chunk(lo, hi, prm, st, offs, new_est, new_cnt, new_head, stats, link_cap):
    """Swarms ``lo .. hi - 1`` of :func:`step_kernel`; returns their links (flat indices, in
    order) as ``(i, j, dist, count)`` buffers."""
    pos = st.pos
    n = pos.shape[1]
    for s in range(lo, hi):
        update_swarm(s, prm.estimate, st.actions, st.estimate, st.light, st.inbox_count,
                     st.inbox_total, st.sample_count, new_est, new_cnt)
        for k in range(n):
            if st.actions[s, k, 1] != 0:  # every rule but HOLD ends the update window
                st.inbox_count[s, k] = 0
                st.inbox_total[s, k] = 0.0
            st.signal[s, k] = st.actions[s, k, 2]
            for q in range(3):
                st.last_action[s, k, q] = st.actions[s, k, q]
    v_lin = np.empty(n)
    omega = np.empty(n)
    arc = np.empty(n)
    turning = np.empty(n, np.bool_)
    th_prev = np.empty(n)
    sin_prev = np.empty(n)
    cos_prev = np.empty(n)
    ints, floats = new_contact_state(n)
    stamp = 0
    cp = prm.contact
    for s in range(lo, hi):
        p = pos[s]
        th = new_head[s]
        ncand = 0
        built = False
        if prm.seed_from_links:
            same = True
            for k in range(n):
                if not (p[k, 0] == st.links_pos[s, k, 0] and p[k, 1] == st.links_pos[s, k, 1]):
                    same = False
                    break
            if same:
                ncand, ints, floats = seed_candidates(p, st.links_i, st.links_j, offs[s],
                                                      offs[s + 1], s * n, cp.reach, ints,
                                                      floats)
                built = True
        seed = (st.links_i, st.links_j, offs[s], offs[s + 1], s * n, st.links_pos[s],
                prm.seed_slack2 if built else -1.0)  # links found elsewhere: no superset
        for k in range(n):
            th[k] = st.heading[s, k]
        # the leg-noise schedule of motion.redraw_slots: a redraw where a tick interval starts
        phase = (st.steps[s] * prm.motion.substeps) % prm.motion.noise_ticks
        slot = 0
        for sub in range(prm.motion.substeps):
            if phase == 0:
                for k in range(n):
                    st.leg_noise[s, k, 0] = st.unoise[s, k, slot, 0]
                    st.leg_noise[s, k, 1] = st.unoise[s, k, slot, 1]
                slot += 1
            if phase == 0 or sub == 0:
                swarm_velocities(s, prm.motion, st.actions, st.leg_gain, st.leg_noise, v_lin,
                                 omega, arc, turning)
            phase += 1
            if phase == prm.motion.noise_ticks:
                phase = 0
            substep(sub, prm.motion, p, th, v_lin, omega, arc, turning, th_prev, sin_prev,
                    cos_prev)
            ncand, built, stamp, ints, floats = resolve_one(p, cp, ncand, built, stamp, ints,
                                                            floats, stats, seed)
    # ---- the new true links of these swarms
    oi = np.empty(link_cap, np.int64)
    oj = np.empty(link_cap, np.int64)
    od = np.empty(link_cap, np.float64)
    cell_of, order, start, tmp_j = ints[10], ints[11], ints[12], ints[13]
    tmp_d, fs = floats[3], floats[4]
    cnt = 0
    for s in range(lo, hi):
        oi, oj, od, cnt, start, tmp_j, tmp_d = pairs_one(
            pos[s], prm.r_comm, prm.link_mode, prm.brute_max, s * n, oi, oj, od, cnt, cell_of,
            order, start, tmp_j, tmp_d, fs
        )
        for k in range(n):
            st.links_pos[s, k, 0] = pos[s, k, 0]
            st.links_pos[s, k, 1] = pos[s, k, 1]
    return oi, oj, od, cnt


def step_kernel(prm_t: tuple, st_t: tuple):
    """Estimate update, motion with contacts after every substep, and the new true links.

    ``prm_t``, ``st_t``: the plain tuples of a :class:`StepParams` and a :class:`StepState`.
    Writes ``pos``, ``signal``, ``last_action`` and ``links_pos`` of ``st`` in place; returns
    the new ``(estimate, sample_count, heading)``, the links ``(i, j, dist)`` and the contact
    counters (:data:`kilo_env.contacts.CONTACT_STATS`). Swarm by swarm, in one thread: one
    :func:`step_chunk` over every swarm (one compiled kernel for the serial and the threaded
    step, a first run compiles it once)."""
    st = StepState(*st_t)
    b, n = st.pos.shape[:2]
    new_est = np.empty((b, n))
    new_cnt = np.empty((b, n), np.int64)
    new_head = np.empty((b, n))
    offs = swarm_offsets(st.links_i, b, n)
    li, lj, ld, stats = step_chunk(0, b, prm_t, st_t, offs, new_est, new_cnt, new_head,
                                   max(64, 4 * b * n))
    return new_est, new_cnt, new_head, li.copy(), lj.copy(), ld.copy(), stats


@njit(cache=True, nogil=True)
def step_chunk(lo, hi, prm_t, st_t, offs, new_est, new_cnt, new_head, link_cap):
    """Swarms ``lo .. hi - 1`` of :func:`step_kernel`, without the GIL: their links
    ``(i, j, dist)`` and contact counters."""
    prm, st = _named(prm_t, st_t)
    stats = np.zeros(8, np.int64)
    oi, oj, od, cnt = _step_chunk(lo, hi, prm, st, offs, new_est, new_cnt, new_head, stats,
                                  link_cap)
    return oi[:cnt], oj[:cnt], od[:cnt], stats


def step_parallel(prm_t: tuple, st: StepState, chunks: int):
    """:func:`step_kernel` with the swarms split into ``chunks`` run on threads (the same
    results: every swarm is computed exactly as in the serial kernel)."""
    b, n = st.pos.shape[:2]
    new_est = np.empty((b, n))
    new_cnt = np.empty((b, n), np.int64)
    new_head = np.empty((b, n))
    offs = swarm_offsets(st.links_i, b, n)
    parts = run_chunks(step_chunk, b, chunks, prm_t, tuple(st), offs, new_est, new_cnt, new_head,
                       max(64, 4 * (b // chunks + 1) * n))
    li, lj, ld = (np.concatenate([p[q] for p in parts]) for q in range(3))
    stats = np.sum([p[3] for p in parts], axis=0)
    return new_est, new_cnt, new_head, li, lj, ld, stats
