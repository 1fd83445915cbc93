"""Messages: who hears whom this step, and the neighbour tables built from what was heard.

Owns: the radio models, the distance reading (``distance_scale`` times the true distance
plus ``distance_noise_mm``, floored at ``min_distance_mm``), the heard counts and sums, and
the K-nearest neighbour tables: the numpy reference :func:`deliver_numpy`,
:class:`MessageParams`, :class:`Tables` and the numba kernels :func:`deliver_kernel` /
:func:`deliver_parallel`, with the per-step inputs of the radio models
(:func:`contend_numpy` / :func:`contend_kernel`: the ARGoS ticks;
:func:`common_neighbours_numpy` / :func:`common_neighbours_kernel`: the hidden terminals).
The random draws (``ut``: the ARGoS contention, one per robot and tick; ``u``: loss, ``g``:
distance noise, one of each per message) are made by the caller, in the order
``kilo_env.core`` defines.

The sim delivers once per control step: a receiver's table lists the senders it heard at
least once in the step. With ``m = message_rate_hz * dt_s`` broadcasts per step and ``p_b``
the chance that one broadcast reaches the receiver, ``P(heard) = 1 - (1 - p_b) ** n`` with

=========== ===================== ===========================================================
radio       ``p_b``               ``n`` (broadcasts of the sender in the step)
=========== ===================== ===========================================================
independent ``p_success``         ``m``
crowded     ``1 - drop``          the sender's sends that got through the ARGoS channel this
                                  step, simulated tick by tick (below)
csma        ``p_success * q_h **  ``m``
            H * q_x ** (C + 1)``
aloha       ``p_success / (k+1)`` ``m``
=========== ===================== ===========================================================

``radio_edge_start < 1`` multiplies ``p_b`` by a factor falling linearly from 1 at
``radio_edge_start * r_comm_m`` to 0 at ``r_comm_m`` (no source gives the shape; off by
default, for sensitivity studies). ``robot_integers=True`` delivers what a Kilobot's 9-byte
payload and ``estimate_distance()`` carry: estimates in steps of 1/32
(:mod:`kilo_env.payload`) and distances in whole mm.

**independent** (the default): every broadcast is received with ``p_success``, independently
[Kilombo's success rate; a Kilobot's carrier sense keeps collisions rare, K12, kilolib].

**crowded**: the ARGoS Kilobot plugin [ARGoS: ``kilobot_communication_medium.cpp``,
``CKilobotCommunicationMedium::Update``, and its kilolib shim
``control_interface/kilolib.c``, ilpincy/argos3-kilobot]. In every ARGoS tick the medium
takes the robots whose send is due; each of them, with ``k`` other robots *in range that are
also trying in this tick*, gets through with probability ``1 / (k + 1)`` (one draw per
sender, so two contenders may both get through); a robot that got through is received by
every robot in range, each dropping it with ``message_drop_prob`` (the medium's attribute,
default 0); a robot that did not get through tries again at the next tick (a delay, not a
loss), until it does. After getting through, a robot's next send is due one period later.
This is simulated exactly on the tick grid: ``radio_tick_s`` (default 0.1 s, the 10 ticks a
second of the plugin's examples; the shim converts the tick to ``kilo_ticks`` at 31 a
second), ``T = round(dt_s / radio_tick_s)`` ticks a step and one period
``I = round(1 / (message_rate_hz * radio_tick_s))`` ticks (5 by default). Each robot carries
``SwarmSim.tx_wait``, the ticks until its next send is due, across steps, so a send still
contending at the end of a step goes on in the next and arrives there. Every robot is due at
the first tick after a reset (ARGoS starts all robots together). Differences from ARGoS,
stated: the message carries the sender's estimate of the step it arrives in (ARGoS copies
it at the first try; the robot asks ``kilo_message_tx`` at every try); it reaches the
controller in that step (ARGoS: the next tick); the shim's "clock exceeds the period" test
adds one or two ticks to the period and its default period is 100 ms, here the period is
``1 / message_rate_hz``; ARGoS hands a robot at most 4 messages a tick, not modelled; the
drop is drawn once per message and step as ``1 - drop ** n`` (exact for "heard at least
once"). ``ignore_conflicts`` of the medium is ``radio="independent"`` with ``p_success=1``.

**csma**: the Kilobot's own MAC [K12; kilolib, acornejo/kilolib: ``kilolib.c`` (the timer
interrupt that sends when ``tx_clock`` passes ``kilo_tx_period`` = 3906 timer cycles of
128 us, 0.5 s, and the receiver is not busy, else after a back-off of ``rand() & 0xFF`` timer
cycles, up to :data:`KILOBOT_BACKOFF_MAX_S`), ``message_send.S`` (a start pulse, a 2-bit
gap, a 7-bit carrier-sense window that aborts the send if another carrier is heard, then 12
bytes of 10 bits) and ``message.h``]. A message holds the channel for
:data:`KILOBOT_AIRTIME_S`; carrier sense keeps two senders in range of each other from
overlapping unless they start within :data:`KILOBOT_CS_MISS_S` of each other; a sender
cannot hear a robot out of its own range, so a broadcast is lost at a receiver if it overlaps
one from such a *hidden terminal* in range of the receiver. With every robot sending
``message_rate_hz = r`` times a second at a uniformly random phase, a broadcast of ``j``
survives each of the ``H = deg(i) - 1 - C`` hidden terminals of receiver ``i`` with
``q_h = 1 - 2 r airtime`` and each of the ``C`` robots in range of both (and ``i`` itself,
which cannot receive while it sends) with ``q_x = 1 - 2 r miss``, independently, on top of
the ``p_success`` reception loss. This is derived, not simulated: the collision chances are
exact for senders with independent uniform phases (each neighbour sends once a period and
overlaps a given broadcast with probability ``2 r airtime``); successive broadcasts of a step
are treated as independent (the phases drift by the back-offs and the robots' clock spread).
Carrier-sense delays are not simulated: a send deferred by a busy channel or receiver waits
a back-off of at most ~33 ms (the channel is ~12 % busy in the 40-robot start patch, so about
one broadcast in eight waits ~16 ms); it stays in its step unless it was due in the last
back-off of it, which moves ~0.2 % of the broadcasts into the next step at ``dt_s = 1``; the
waits lengthen the period by ~0.3 %, which is not modelled either. ``C`` comes from
:func:`common_neighbours_numpy` (no ``N x N`` array).

**aloha**: ``p_b = p_success / (k + 1)``, ``k`` every robot in range of the sender, a failed
broadcast lost (this project's former ``"crowded"``: ARGoS's contention formula applied as if
every neighbour contended for every broadcast and a failure were final; no source does this,
it is a pessimistic bound: ~11 % of the neighbours heard a second in the start patch).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kilo_env.backend import njit, run_chunks
from kilo_env.config import RADIO_MODELS
from kilo_env.pairs import Pairs, swarm_offsets
from kilo_env.payload import quantise_estimate
from kilo_env.timing import steps_of

KILOBOT_BIT_S = 269 / 8e6
"""One IR bit: 269 cycles of the 8 MHz clock, ~34 us [kilolib: ``rx_bitcycles`` in
``kilolib.c``; ``message_send.S`` times it as 256 cycles]."""
KILOBOT_AIRTIME_S = 130 * KILOBOT_BIT_S
"""Channel time of one message, ~4.4 ms: a start pulse, a 2-bit gap, the 7-bit carrier-sense
window, a second start pulse and 12 bytes of 10 bits (``message_send.S``) [kilolib]."""
KILOBOT_CS_MISS_S = 2 * KILOBOT_BIT_S
"""Two senders in range of each other both transmit (and collide) only if they start within
about this of each other: a pulse in the other's 2-bit gap before its sensing window goes
unseen (``message_send.S``) [kilolib]."""
KILOBOT_BACKOFF_MAX_S = 255 * 1024 / 8e6
"""Longest back-off after a busy channel, ~33 ms: ``rand() & 0xFF`` cycles of the timer at
the 8 MHz clock / 1024 (``kilolib.c``) [kilolib]."""

RADIO_CODES = {name: code for code, name in enumerate(RADIO_MODELS)}
"""``SwarmConfig.radio`` as the integer the kernels read (``independent`` is 0)."""
CROWDED, CSMA, ALOHA = RADIO_CODES["crowded"], RADIO_CODES["csma"], RADIO_CODES["aloha"]


_NEVER_S = 1e9
"""A send period longer than this (~32 years; ``message_rate_hz`` may be as low as a float
allows) is counted as this, so its tick count stays an int64."""


class MessageParams(NamedTuple):
    """The scalars of the message model."""

    p_heard: float  # independent, no edge: P(heard in a step), the same for every message
    noise_mm: float
    min_mm: float
    model: int  # RADIO_CODES
    p_success: float  # per broadcast (independent, csma, aloha)
    per_step: float  # broadcasts per step
    edge_mm: float  # p_b falls linearly from here ...
    r_comm_mm: float  # ... to 0 here
    int_mm: bool  # distances in whole mm
    p_keep: float  # crowded: 1 - message_drop_prob
    ticks: int  # crowded: ARGoS ticks per step
    interval: int  # crowded: ticks from a send that got through to the next due one
    q_hidden: float  # csma: a broadcast survives one hidden terminal
    q_exposed: float  # csma: ... one robot in range of both ends
    distance_scale: float  # a reported distance is this times the true one (plus the noise)


def params(cfg) -> MessageParams:
    """The message model parameters of a :class:`~kilo_env.config.SwarmConfig`."""
    r_mm = float(cfg.r_comm_m) * 1000.0
    rate = float(cfg.message_rate_hz)
    tick = float(cfg.radio_tick_s)
    return MessageParams(
        float(cfg.p_heard), float(cfg.distance_noise_mm), float(cfg.min_distance_mm),
        RADIO_CODES[cfg.radio], float(cfg.p_success), float(cfg.messages_per_step),
        float(cfg.radio_edge_start) * r_mm, r_mm, bool(cfg.robot_integers),
        1.0 - float(cfg.message_drop_prob), steps_of(float(cfg.dt_s), tick),
        steps_of(min(1.0 / rate, _NEVER_S), tick), max(0.0, 1.0 - 2.0 * rate * KILOBOT_AIRTIME_S),
        max(0.0, 1.0 - 2.0 * rate * KILOBOT_CS_MISS_S), float(cfg.distance_scale))


@njit(cache=True)
def simple(prm: MessageParams | tuple) -> bool:
    """Whether every message has the same success probability ``p_heard`` (the default
    model: independent, no edge loss); compiled, so the kernels use it too."""
    return prm[3] == 0 and not prm[6] < prm[7]


def payload_estimates(cfg, est: np.ndarray) -> np.ndarray:
    """The estimates as the receivers get them: quantised with ``robot_integers``."""
    return quantise_estimate(est) if cfg.robot_integers else est


def sender_degrees(links: Pairs, n_flat: int) -> np.ndarray:
    """How many robots are in range of each robot (flat over swarms), int64."""
    return (np.bincount(links.i, minlength=n_flat) + np.bincount(links.j, minlength=n_flat)
            ).astype(np.int64)


# ------------------------------------------------------------------ crowded: the ARGoS ticks


def contend_numpy(li: np.ndarray, lj: np.ndarray, wait: np.ndarray, ut: np.ndarray,
                  interval: int) -> tuple[np.ndarray, np.ndarray]:
    """One step of the ARGoS medium over links ``(li, lj)`` (flat): ``wait`` (flat int64, the
    ticks until each robot's send is due; <= 0: due), ``ut`` ``(T, n_flat)`` uniform draws,
    one per tick and robot. Per tick, a due robot with ``k`` due robots in range gets
    through when ``ut < 1 / (k + 1)``; then its next send is due ``interval`` ticks later,
    else it stays due. Returns ``(sends that got through per robot, wait after the step)``.
    Numpy reference."""
    n = wait.shape[0]
    got = np.zeros(n, np.int64)
    for t in range(ut.shape[0]):
        due = wait <= 0
        both = due[li] & due[lj]
        k = np.bincount(li[both], minlength=n) + np.bincount(lj[both], minlength=n)
        ok = due & (ut[t] * (k + 1.0) < 1.0)
        got += ok
        wait = np.where(ok, interval - 1, np.where(due, 0, wait - 1))
    return got, wait


@njit(cache=True)
def contend_kernel(li, lj, wait, ut, interval):
    """:func:`contend_numpy`, compiled (``wait`` is not changed; a new array is returned)."""
    n = wait.shape[0]
    got = np.zeros(n, np.int64)
    w = wait.copy()
    k = np.zeros(n, np.int64)
    for t in range(ut.shape[0]):
        for r in range(n):
            k[r] = 0
        for e in range(li.shape[0]):
            if w[li[e]] <= 0 and w[lj[e]] <= 0:
                k[li[e]] += 1
                k[lj[e]] += 1
        for r in range(n):
            if w[r] <= 0:
                if ut[t, r] * (k[r] + 1.0) < 1.0:
                    got[r] += 1
                    w[r] = interval - 1
                else:
                    w[r] = 0
            else:
                w[r] -= 1
    return got, w


# ------------------------------------------------------------------ csma: hidden terminals


COMMON_CHUNK = 1 << 22
"""Paths through a common neighbour that :func:`common_neighbours_numpy` holds at once (its
memory is ~40 bytes each, ~170 MB, whatever the swarm)."""


def common_neighbours_numpy(links: Pairs, n_flat: int, chunk: int = COMMON_CHUNK
                            ) -> np.ndarray:
    """Per link ``(i, j)``: how many robots are in range of both (int64): every path
    ``a - h - b`` through a common neighbour ``h``, matched to its link by sorted key, in
    chunks of at most ~``chunk`` paths. Numpy reference; no ``N x N`` array."""
    li, lj = np.asarray(links.i, np.int64), np.asarray(links.j, np.int64)
    n_links = li.shape[0]
    out = np.zeros(n_links, np.int64)
    if n_links == 0:
        return out
    src = np.concatenate([li, lj])
    dst = np.concatenate([lj, li])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    deg = np.bincount(src, minlength=n_flat)
    start = np.concatenate([[0], np.cumsum(deg)])
    width = deg[src]  # edge h -> a pairs with each of h's edges h -> b
    ends = np.cumsum(width)
    link_key = li * n_flat + lj  # sorted: the links are sorted by (i, j)
    cuts = np.searchsorted(ends, np.arange(chunk, ends[-1], chunk), side="right")
    for x0, x1 in zip(np.r_[0, cuts], np.r_[cuts, src.shape[0]], strict=True):
        w = width[x0:x1]
        first = np.repeat(np.arange(x0, x1), w)
        within = np.arange(first.shape[0]) - np.repeat(np.cumsum(w) - w, w)
        a, b = dst[first], dst[start[src[first]] + within]
        keep = a < b
        key = a[keep] * n_flat + b[keep]
        at = np.minimum(np.searchsorted(link_key, key), n_links - 1)
        hit = link_key[at] == key
        out += np.bincount(at[hit], minlength=n_links)
    return out


@njit(cache=True)
def common_neighbours_kernel(li, lj, n_flat):
    """:func:`common_neighbours_numpy`, compiled: each link's two neighbour lists compared
    by marking one of them."""
    n_links = li.shape[0]
    deg = np.zeros(n_flat + 1, np.int64)
    for e in range(n_links):
        deg[li[e] + 1] += 1
        deg[lj[e] + 1] += 1
    for r in range(n_flat):
        deg[r + 1] += deg[r]
    adj = np.empty(2 * n_links, np.int64)
    fill = deg[:n_flat].copy()
    for e in range(n_links):
        adj[fill[li[e]]] = lj[e]
        fill[li[e]] += 1
        adj[fill[lj[e]]] = li[e]
        fill[lj[e]] += 1
    mark = np.full(n_flat, -1, np.int64)
    out = np.zeros(n_links, np.int64)
    for e in range(n_links):
        i, j = li[e], lj[e]
        for q in range(deg[i], deg[i + 1]):
            mark[adj[q]] = e
        c = 0
        for q in range(deg[j], deg[j + 1]):
            if mark[adj[q]] == e:
                c += 1
        out[e] = c
    return out


# ------------------------------------------------------------------ delivery


@njit(cache=True, inline="always")
def _p_message(prm, d_mm, k_recv, k_send, n_sent, common):
    """P(a receiver at ``d_mm`` with ``k_recv`` robots in range hears a sender with
    ``k_send`` in range, ``n_sent`` sends through the ARGoS channel (crowded) and ``common``
    robots in range of both) in a step."""
    model = prm[3]
    p_success, per_step, edge_mm, r_mm = prm[4], prm[5], prm[6], prm[7]
    if simple(prm):
        return prm[0]
    n = per_step
    if model == CROWDED:
        pb = prm[9]
        n = float(n_sent)
    elif model == CSMA:
        pb = p_success * (prm[12] ** float(k_recv - 1 - common)
                          * prm[13] ** float(common + 1))
    elif model == ALOHA:
        pb = p_success / (k_send + 1.0)
    else:
        pb = p_success
    if edge_mm < r_mm and d_mm > edge_mm:
        pb = pb * max(0.0, (r_mm - d_mm) / (r_mm - edge_mm))
    return 1.0 - (1.0 - pb) ** n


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


class RadioInputs(NamedTuple):
    """What the radio models read besides the links (empty arrays where unused):
    ``deg`` robots in range per robot (csma, aloha), ``sent`` sends through the ARGoS
    channel this step per robot (crowded), ``common`` robots in range of both ends per link
    (csma)."""

    deg: np.ndarray
    sent: np.ndarray
    common: np.ndarray


NO_INPUT = np.zeros(0, dtype=np.int64)


def deliver_numpy(links: Pairs, u: np.ndarray, g: np.ndarray, prm: MessageParams,
                  est: np.ndarray, sig: np.ndarray, k: int,
                  radio: RadioInputs | tuple | None = None,
                  got_out: np.ndarray | None = None) -> Tables:
    """The tables of ``M`` swarms (``est``, ``sig`` ``(M, N)``: what the senders broadcast)
    after the messages over ``links`` (flat over those swarms) with draws ``u``, ``g``
    (``2 L`` each); ``radio``: :class:`RadioInputs` (any model but the default);
    ``got_out`` (``2 L`` bools), if given, receives which messages got through. Numpy
    reference."""
    m, n = est.shape
    recv = np.concatenate([links.i, links.j])
    send = np.concatenate([links.j, links.i])
    dist_mm = np.concatenate([links.dist, links.dist]) * 1000.0
    p_heard, noise_mm, min_mm, model, p_success, per_step, edge_mm, r_mm, int_mm = prm[:9]
    if simple(prm):
        got = u < p_heard
    else:
        deg, sent, common = radio
        n_b = per_step
        if model == CROWDED:
            pb = np.full(len(recv), prm[9])
            n_b = sent[send].astype(np.float64)
        elif model == CSMA:
            both = np.concatenate([common, common])
            pb = p_success * (prm[12] ** (deg[recv] - 1 - both).astype(np.float64)
                              * prm[13] ** (both + 1).astype(np.float64))
        elif model == ALOHA:
            pb = p_success / (deg[send] + 1.0)
        else:
            pb = np.full(len(recv), p_success)
        if edge_mm < r_mm:
            pb = np.where(dist_mm > edge_mm,
                          pb * np.maximum(0.0, (r_mm - dist_mm) / (r_mm - edge_mm)), pb)
        got = u < 1.0 - (1.0 - pb) ** n_b
    if got_out is not None:
        got_out[:] = got
    noise = g * noise_mm
    recv, send = recv[got], send[got]
    dist_mm = np.maximum(dist_mm[got] * prm[14] + noise[got], min_mm)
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


@njit(cache=True, inline="always")
def _deliver_swarms(lo, hi, offs, li, lj, ld, u, g, prm, est, sig, tables, radio, got):
    """:func:`deliver_kernel` for swarms ``lo .. hi - 1``; their links are
    ``offs[s] .. offs[s + 1]`` (both robots of a link are in one swarm)."""
    heard_count, heard_sum, nb_mask, nb_dist, nb_est, nb_sig = tables
    deg, sent, common = radio
    p_heard, noise_mm, min_mm, model = prm[0], prm[1], prm[2], prm[3]
    scale = prm[14]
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
                    k_recv = deg[rk + base] if model == CSMA else 0
                    k_send = deg[s] if model == ALOHA else 0
                    n_sent = sent[s] if model == CROWDED else 0
                    both = common[e0] if model == CSMA else 0
                    ok = u[e] < _p_message(prm, ld[e0] * 1000.0, k_recv, k_send, n_sent, both)
                got[e] = ok
                if not ok:
                    continue
                sk = s - base
                heard_count[b, rk] += 1
                heard_sum[b, rk] += est[b, sk]
                dmm = max(ld[e0] * 1000.0 * scale + g[e] * noise_mm, min_mm)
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


def deliver_kernel(li, lj, ld, u, g, prm, est, sig, tables, radio, got) -> None:
    """Deliver messages over links ``(li, lj, ld)`` (flat indices ``b * N + k`` over the
    swarms of the ``(M, N)`` arrays, sorted) and fill ``tables`` (:class:`Tables`) in place,
    as :func:`deliver_numpy`.

    Message ``e`` of the numpy path is ``(recv, send) = (li[e], lj[e])`` for ``e < L`` and
    ``(lj[e - L], li[e - L])`` after; it gets through when ``u[e] < p_heard`` with distance
    ``max(1000 d distance_scale + g[e] noise_mm, min_mm)``. Each receiver's table lists its
    K nearest by that distance, ties in message order (numpy's stable lexsort). ``prm`` and
    ``tables`` may be plain tuples (cheaper to call: :func:`kilo_env.backend.plain`). ``radio``:
    :class:`RadioInputs` as a plain tuple (read by the models other than the default).
    ``got`` (``2 L`` bools) receives which messages got through. One :func:`deliver_chunk`
    over every swarm (the serial and the threaded delivery share one compiled kernel)."""
    m_sw = tables[0].shape[0]
    offs = swarm_offsets(li, m_sw, tables[0].shape[1])
    deliver_chunk(0, m_sw, offs, li, lj, ld, u, g, prm, est, sig, tables, radio, got)


@njit(cache=True, nogil=True)
def deliver_chunk(lo, hi, offs, li, lj, ld, u, g, prm, est, sig, tables, radio, got):
    """Swarms ``lo .. hi - 1`` of :func:`deliver_kernel`, without the GIL."""
    _deliver_swarms(lo, hi, offs, li, lj, ld, u, g, prm, est, sig, tables, radio, got)


def deliver_parallel(li, lj, ld, u, g, prm, est, sig, tables, radio, got, chunks: int) -> None:
    """:func:`deliver_kernel` with the swarms split into ``chunks`` run on threads."""
    m_sw, n = tables[0].shape
    offs = swarm_offsets(li, m_sw, n)
    run_chunks(deliver_chunk, m_sw, chunks, offs, li, lj, ld, u, g, prm, est, sig, tables,
               radio, got)
