"""The inbox: what each robot averages with, collected over its whole update window.

Owns: :data:`MAX_SENDERS` (the size of the exported firmware's table,
``kilo_env.firmware.contract``, and the default of ``SwarmConfig.max_senders``, the limit on
the senders a robot remembers), :class:`Inbox` and the merge of a step's delivered messages
into it (numpy reference :func:`merge_numpy`, numba kernel
:func:`merge_kernel`).

A Kilobot collects the messages it hears between two averaging iterations (the authors'
firmware keeps the latest value of every sender in a table and clears it when it averages
[FW]); so does the simulator: a robot's inbox holds the latest estimate of each distinct
sender heard since the robot last changed its estimate (any update rule but ``HOLD``), the
first ``max_senders`` senders only (later new senders are dropped; a listed sender's
later message replaces its value). The averaging rules (:mod:`kilo_env.estimates`) read the
inbox's count and sum, and every rule but ``HOLD`` empties it. Within one control step the
arrival order of the messages is their loss draw ``u`` (uniform, independent of everything
else), so which senders fill the last places is random, as on the robots.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kilo_env.backend import njit

MAX_SENDERS = 12
"""Distinct senders a robot remembers per update window: the exported firmware's table
(``kilo_env.firmware.contract.NB_CAP``), sized for the ATmega328P's 2 KiB of RAM."""


class Inbox(NamedTuple):
    """Every robot's inbox, ``(M, N)`` and ``(M, N, C)`` with ``C = max_senders``."""

    count: np.ndarray  # (M, N) int64: senders listed
    total: np.ndarray  # (M, N) float: the sum of their values
    sender: np.ndarray  # (M, N, C) int64: robot index within the swarm
    value: np.ndarray  # (M, N, C) float: its latest estimate


def empty_inbox(m: int, n: int, c: int = MAX_SENDERS) -> Inbox:
    """Empty inboxes of ``m`` swarms of ``n`` robots, ``c`` senders each."""
    return Inbox(np.zeros((m, n), np.int64), np.zeros((m, n)), np.zeros((m, n, c), np.int64),
                 np.zeros((m, n, c)))


def merge_numpy(box: Inbox, recv: np.ndarray, send: np.ndarray, u: np.ndarray,
                est: np.ndarray) -> Inbox:
    """``box`` after the delivered messages ``send -> recv`` (flat indices ``b * N + k``
    over the ``(M, N)`` swarms of ``box``), arriving in the order of ``u``, carrying
    ``est`` (the senders' broadcast estimates, ``(M, N)``). Numpy reference."""
    m, n, c = box.sender.shape
    n_flat = m * n
    old = np.arange(c)[None, :] < box.count.reshape(-1, 1)  # (n_flat, C)
    old_recv = np.nonzero(old)[0]
    old_slot = np.nonzero(old)[1]
    old_send = box.sender.reshape(n_flat, c)[old] + (old_recv // n) * n
    recv_all = np.concatenate([old_recv, recv])
    send_all = np.concatenate([old_send, send])
    # listed senders first, in slot order; then the step's messages by arrival
    key = np.concatenate([old_slot - float(c), u])
    value = np.concatenate([box.value.reshape(n_flat, c)[old], est.reshape(-1)[send]])
    order = np.lexsort((key, recv_all))
    recv_all, send_all, value = recv_all[order], send_all[order], value[order]
    pair = recv_all * n_flat + send_all
    _, first = np.unique(pair, return_index=True)
    _, last_rev = np.unique(pair[::-1], return_index=True)
    latest = value[len(pair) - 1 - last_rev]  # the latest value of each pair (np.unique order)
    keep = np.zeros(len(pair), bool)
    keep[first] = True
    latest_at = np.empty(len(pair))
    latest_at[first] = latest
    r, s, v = recv_all[keep], send_all[keep], latest_at[keep]
    rank = np.arange(len(r)) - np.searchsorted(r, r, side="left")
    fit = rank < c
    r, s, v, rank = r[fit], s[fit], v[fit], rank[fit]
    count = np.bincount(r, minlength=n_flat)
    sender = np.zeros(n_flat * c, np.int64)
    values = np.zeros(n_flat * c)
    sender[r * c + rank] = s % n
    values[r * c + rank] = v
    total = np.zeros(n_flat)
    np.add.at(total, r, v)  # in slot order, as the kernel sums
    return Inbox(count.reshape(m, n).astype(np.int64), total.reshape(m, n),
                 sender.reshape(m, n, c), values.reshape(m, n, c))


def clear_numpy(box: Inbox, used: np.ndarray) -> None:
    """Empty the inboxes of the robots in the ``(M, N)`` mask ``used`` (in place)."""
    box.count[used] = 0
    box.total[used] = 0.0


@njit(cache=True)
def merge_kernel(li, lj, u, got, est, count, total, sender, value):
    """:func:`merge_numpy` in place over the messages ``e`` with ``got[e]`` of the links
    ``(li, lj)`` (flat indices, ``est`` ``(M, N)``): message ``e < L`` is ``lj[e] -> li[e]``,
    message ``L + e`` is ``li[e] -> lj[e]`` (``kilo_env.messages``' order)."""
    m, n, c = sender.shape
    n_links = li.shape[0]
    old_n = count.copy()
    keys = np.empty((m, n, c))
    for e in range(2 * n_links):
        if not got[e]:
            continue
        if e < n_links:
            r, s = li[e], lj[e]
        else:
            r, s = lj[e - n_links], li[e - n_links]
        b = r // n
        rk = r - b * n
        sk = s - b * n
        v = est[b, sk]
        f0 = old_n[b, rk]
        listed = False
        for q in range(f0):
            if sender[b, rk, q] == sk:
                value[b, rk, q] = v
                listed = True
                break
        if listed:
            continue
        f = count[b, rk]
        w = f  # insert among this step's new senders by arrival
        while w > f0 and keys[b, rk, w - 1] > u[e]:
            w -= 1
        if w >= c:
            continue
        last = f if f < c else c - 1
        for q in range(last, w, -1):
            sender[b, rk, q] = sender[b, rk, q - 1]
            value[b, rk, q] = value[b, rk, q - 1]
            keys[b, rk, q] = keys[b, rk, q - 1]
        sender[b, rk, w] = sk
        value[b, rk, w] = v
        keys[b, rk, w] = u[e]
        if f < c:
            count[b, rk] = f + 1
    for b in range(m):
        for k in range(n):
            t = 0.0
            for q in range(c):
                if q < count[b, k]:
                    t += value[b, k, q]
                else:  # unlisted places hold zeros, as the reference leaves them
                    sender[b, k, q] = 0
                    value[b, k, q] = 0.0
            total[b, k] = t
