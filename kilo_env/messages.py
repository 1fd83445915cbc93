"""Messages: who hears whom this step, and the neighbour tables built from what was heard.

Owns: the radio model, the distance noise (``distance_noise_mm``, floored at
``min_distance_mm``), the heard counts and sums, and the K-nearest neighbour tables: the
numpy reference :func:`deliver_numpy`, :class:`MessageParams`, :class:`Tables` and the numba
kernels :func:`deliver_kernel` / :func:`deliver_parallel`. The random draws (``u``:
loss, ``g``: distance noise, one of each per message) are made by the caller, in the order
``kilo_env.core`` defines.

The radio (``SwarmConfig.radio``): each robot broadcasts ``m = message_rate_hz * dt_s`` times
per step; a receiver in range hears a sender if at least one broadcast gets through:
``p = 1 - (1 - p_b) ** m`` with, per broadcast,

============ ==============================================================================
independent  ``p_b = p_success`` (the default: on a real Kilobot carrier sense with back-off
             keeps collisions rare at ~2 messages a second [K12, kilolib])
crowded      ``p_b = p_success / (k + 1)``, ``k`` the other robots in range of the sender,
             all broadcasting at the same rate: no carrier sense [ARGoS Kilobot plugin]
============ ==============================================================================

``radio_edge_start < 1`` makes ``p_b`` fall linearly from ``radio_edge_start * r_comm_m`` to
0 at ``r_comm_m`` (no source gives the shape; off by default, for sensitivity studies).
``robot_integers=True`` delivers what a Kilobot's 9-byte payload and ``estimate_distance()``
carry: estimates in steps of 1/32 (:mod:`kilo_env.payload`) and distances in whole mm.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kilo_env.backend import njit, run_chunks
from kilo_env.pairs import Pairs, swarm_offsets
from kilo_env.payload import quantise_estimate


class MessageParams(NamedTuple):
    """The scalars of the message model."""

    p_heard: float  # independent, no edge: P(heard in a step), the same for every message
    noise_mm: float
    min_mm: float
    crowded: bool
    p_success: float  # per broadcast
    per_step: float  # broadcasts per step
    edge_mm: float  # p_b falls linearly from here ...
    r_comm_mm: float  # ... to 0 here
    int_mm: bool  # distances in whole mm


def params(cfg) -> MessageParams:
    """The message model parameters of a :class:`~kilo_env.config.SwarmConfig`."""
    r_mm = float(cfg.r_comm_m) * 1000.0
    return MessageParams(float(cfg.p_heard), float(cfg.distance_noise_mm),
                         float(cfg.min_distance_mm), cfg.radio == "crowded",
                         float(cfg.p_success), float(cfg.messages_per_step),
                         float(cfg.radio_edge_start) * r_mm, r_mm, bool(cfg.robot_integers))


@njit(cache=True)
def simple(prm: MessageParams | tuple) -> bool:
    """Whether every message has the same success probability ``p_heard`` (the default
    model: no crowding, no edge loss); compiled, so the kernels use it too."""
    return not prm[3] and not prm[6] < prm[7]


def payload_estimates(cfg, est: np.ndarray) -> np.ndarray:
    """The estimates as the receivers get them: quantised with ``robot_integers``."""
    return quantise_estimate(est) if cfg.robot_integers else est


def sender_degrees(links: Pairs, n_flat: int) -> np.ndarray:
    """How many robots are in range of each robot (flat over swarms), int64."""
    return (np.bincount(links.i, minlength=n_flat) + np.bincount(links.j, minlength=n_flat)
            ).astype(np.int64)


@njit(cache=True, inline="always")
def _p_message(prm, d_mm, k_sender):
    """P(a receiver at ``d_mm`` hears a sender with ``k_sender`` robots in range) in a step."""
    p_heard, _, _, crowded, p_success, per_step, edge_mm, r_mm, _ = prm
    if simple(prm):
        return p_heard
    pb = p_success
    if crowded:
        pb = pb / (k_sender + 1.0)
    if edge_mm < r_mm and d_mm > edge_mm:
        pb = pb * max(0.0, (r_mm - d_mm) / (r_mm - edge_mm))
    return 1.0 - (1.0 - pb) ** per_step


class Tables(NamedTuple):
    """What each robot heard: ``heard_*`` ``(M, N)``, ``nb_*`` ``(M, N, K)``."""

    heard_count: np.ndarray
    heard_sum: np.ndarray
    nb_mask: np.ndarray
    nb_dist_mm: np.ndarray
    nb_estimate: np.ndarray
    nb_signal: np.ndarray


def empty_tables(m: int, n: int, k: int) -> Tables:
    """Uninitialised tables for ``m`` swarms of ``n`` robots, ``k`` slots."""
    return Tables(np.empty((m, n), np.int64), np.empty((m, n)), np.empty((m, n, k), bool),
                  np.empty((m, n, k)), np.empty((m, n, k)), np.empty((m, n, k), np.int64))


def deliver_numpy(links: Pairs, u: np.ndarray, g: np.ndarray, prm: MessageParams,
                  est: np.ndarray, sig: np.ndarray, k: int, deg: np.ndarray | None = None,
                  got_out: np.ndarray | None = None) -> Tables:
    """The tables of ``M`` swarms (``est``, ``sig`` ``(M, N)``: what the senders broadcast)
    after the messages over ``links`` (flat over those swarms) with draws ``u``, ``g``
    (``2 L`` each); ``deg``: :func:`sender_degrees` (for the crowded radio); ``got_out``
    (``2 L`` bools), if given, receives which messages got through. Numpy reference."""
    m, n = est.shape
    recv = np.concatenate([links.i, links.j])
    send = np.concatenate([links.j, links.i])
    dist_mm = np.concatenate([links.dist, links.dist]) * 1000.0
    p_heard, noise_mm, min_mm, crowded, p_success, per_step, edge_mm, r_mm, int_mm = prm
    if simple(prm):
        got = u < p_heard
    else:
        pb = np.full(len(recv), p_success)
        if crowded:
            pb = pb / (deg[send] + 1.0)
        if edge_mm < r_mm:
            pb = np.where(dist_mm > edge_mm,
                          pb * np.maximum(0.0, (r_mm - dist_mm) / (r_mm - edge_mm)), pb)
        got = u < 1.0 - (1.0 - pb) ** per_step
    if got_out is not None:
        got_out[:] = got
    noise = g * noise_mm
    recv, send = recv[got], send[got]
    dist_mm = np.maximum(dist_mm[got] + noise[got], min_mm)
    if int_mm:
        dist_mm = np.rint(dist_mm)
    est = est.reshape(-1)
    n_flat = m * n
    heard_count = np.bincount(recv, minlength=n_flat).reshape(m, n)
    heard_sum = np.bincount(recv, est[send], minlength=n_flat).reshape(m, n)
    order = np.lexsort((dist_mm, recv))
    recv, send, dist_mm = recv[order], send[order], dist_mm[order]
    rank = np.arange(len(recv)) - np.searchsorted(recv, recv, side="left")
    keep = rank < k
    slot = recv[keep] * k + rank[keep]
    sender = send[keep]
    mask = np.zeros(n_flat * k, dtype=bool)
    mask[slot] = True
    out = []
    for values, dtype in ((dist_mm[keep], np.float64), (est[sender], np.float64),
                          (sig.reshape(-1)[sender], np.int64)):
        flat = np.zeros(n_flat * k, dtype=dtype)
        flat[slot] = values
        out.append(flat.reshape(m, n, k))
    return Tables(heard_count, heard_sum, mask.reshape(m, n, k), *out)


# =========================================================================== numba kernels


@njit(cache=True)
def _deliver_swarms(lo, hi, offs, li, lj, ld, u, g, prm, est, sig, tables, deg, got):
    """:func:`deliver_kernel` for swarms ``lo .. hi - 1``; their links are
    ``offs[s] .. offs[s + 1]`` (both robots of a link are in one swarm)."""
    heard_count, heard_sum, nb_mask, nb_dist, nb_est, nb_sig = tables
    p_heard, noise_mm, min_mm = prm[0], prm[1], prm[2]
    uniform = simple(prm)
    int_mm = prm[8]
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
                if side == 0:
                    rk = li[e0] - base
                    s = lj[e0]
                else:
                    rk = lj[e0] - base
                    s = li[e0]
                if uniform:
                    ok = u[e] < p_heard
                else:
                    ok = u[e] < _p_message(prm, ld[e0] * 1000.0, deg[s])
                got[e] = ok
                if not ok:
                    continue
                sk = s - base
                heard_count[b, rk] += 1
                heard_sum[b, rk] += est[b, sk]
                dmm = max(ld[e0] * 1000.0 + g[e] * noise_mm, min_mm)
                if int_mm:
                    dmm = np.rint(dmm)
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
def deliver_kernel(li, lj, ld, u, g, prm, est, sig, tables, deg, got):
    """Deliver messages over links ``(li, lj, ld)`` (flat indices ``b * N + k`` over the
    swarms of the ``(M, N)`` arrays, sorted) and fill ``tables`` (:class:`Tables`) in place,
    as :func:`deliver_numpy`.

    Message ``e`` of the numpy path is ``(recv, send) = (li[e], lj[e])`` for ``e < L`` and
    ``(lj[e - L], li[e - L])`` after; it gets through when ``u[e] < p_heard`` with distance
    ``max(1000 d + g[e] noise_mm, min_mm)``. Each receiver's table lists its K nearest by
    that distance, ties in message order (numpy's stable lexsort). ``prm`` and ``tables``
    may be plain tuples (cheaper to call: :func:`kilo_env.backend.plain`). ``deg``:
    :func:`sender_degrees` (read by the crowded radio only). ``got`` (``2 L`` bools) receives
    which messages got through."""
    m_sw = tables[0].shape[0]
    offs = swarm_offsets(li, m_sw, tables[0].shape[1])
    _deliver_swarms(0, m_sw, offs, li, lj, ld, u, g, prm, est, sig, tables, deg, got)


@njit(cache=True, nogil=True)
def deliver_chunk(lo, hi, offs, li, lj, ld, u, g, prm, est, sig, tables, deg, got):
    """Swarms ``lo .. hi - 1`` of :func:`deliver_kernel`, without the GIL."""
    _deliver_swarms(lo, hi, offs, li, lj, ld, u, g, prm, est, sig, tables, deg, got)


def deliver_parallel(li, lj, ld, u, g, prm, est, sig, tables, deg, got, chunks: int) -> None:
    """:func:`deliver_kernel` with the swarms split into ``chunks`` run on threads."""
    m_sw, n = tables[0].shape
    offs = swarm_offsets(li, m_sw, n)
    run_chunks(deliver_chunk, m_sw, chunks, offs, li, lj, ld, u, g, prm, est, sig, tables,
               deg, got)
