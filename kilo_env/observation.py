"""What a Kilobot senses, as one flat, normalised float32 vector per robot.

The layout (``n_signals = S``, ``max_neighbours = K``):

========================= ====== =========================================================
slot                      size   value
========================= ====== =========================================================
light                     1      light reading / 1023
light_change              1      (reading - previous reading) / 1023, in [-1, 1]
estimate                  1      own estimate / 1023
clock                     1      robot time / episode length, in [0, 1]
heard                     1      neighbours heard last step / K, clipped to 1
last_motion               4      one-hot of the last motion primitive
last_update               6      one-hot of the last estimate-update rule
last_signal               S      one-hot of the last signal sent
neighbour k (x K)         3 + S  present (0/1), distance estimate / r_comm (0 if absent,
                                 at most ``DIST_MAX``), neighbour estimate / 1023, one-hot
                                 of its signal; nearest first, zero-padded
========================= ====== =========================================================

No slot holds a position, a heading or the field: a robot does not know them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from kilo_env import _fast
from kilo_env._fast import njit, prange
from kilo_env.actions import N_MOTIONS, N_UPDATES
from kilo_env.core import SwarmSim
from kilo_env.fields import LIGHT_MAX

DIST_MAX = 1.5
"""Upper bound of the normalised distance slot (noise can push a reading past r_comm)."""


@dataclass(frozen=True)
class ObservationLayout:
    """Slot offsets of the observation vector for ``n_signals`` and ``max_neighbours``."""

    n_signals: int
    max_neighbours: int

    @property
    def own_size(self) -> int:
        return 5 + N_MOTIONS + N_UPDATES + self.n_signals

    @property
    def neighbour_size(self) -> int:
        return 3 + self.n_signals

    @property
    def size(self) -> int:
        return self.own_size + self.max_neighbours * self.neighbour_size

    def names(self) -> list[str]:
        """A name for every slot, e.g. ``"nb2_distance"``."""
        own = ["light", "light_change", "estimate", "clock", "heard"]
        own += [f"last_motion_{k}" for k in range(N_MOTIONS)]
        own += [f"last_update_{k}" for k in range(N_UPDATES)]
        own += [f"last_signal_{k}" for k in range(self.n_signals)]
        for k in range(self.max_neighbours):
            own += [f"nb{k}_present", f"nb{k}_distance", f"nb{k}_estimate"]
            own += [f"nb{k}_signal_{s}" for s in range(self.n_signals)]
        return own

    def space(self) -> spaces.Box:
        low = np.zeros(self.size, dtype=np.float32)
        high = np.ones(self.size, dtype=np.float32)
        low[1] = -1.0
        nb = self.own_size + np.arange(self.max_neighbours) * self.neighbour_size
        high[nb + 1] = DIST_MAX
        return spaces.Box(low=low, high=high, dtype=np.float32)


def build_observations(sim: SwarmSim, layout: ObservationLayout, horizon_s: float) -> np.ndarray:
    """Observations of every robot of every swarm, ``(B, N, layout.size)`` float32
    (computed by ``sim.backend``; both backends give the same values)."""
    b, n = sim.n_swarms, sim.n_robots
    k, s = layout.max_neighbours, layout.n_signals
    if sim.backend == "numba" and k == sim.max_neighbours:
        out = np.empty((b, n, layout.size), dtype=np.float32)
        clock = np.minimum(sim.time_s / horizon_s, 1.0)
        args = (out, sim.light, sim.light_prev, sim.estimate, clock, sim.heard_count,
                sim.last_action, sim.nb_mask, sim.nb_dist_mm, sim.nb_estimate, sim.nb_signal,
                N_MOTIONS, N_UPDATES, s, sim.config.r_comm_m * 1000.0, DIST_MAX, LIGHT_MAX)
        threads = min(_fast.get_threads(), b)
        if threads < 2:
            observation_kernel(*args)
        else:
            observation_kernel_parallel(*args, threads)
        return out
    out = np.zeros((b, n, layout.size), dtype=np.float32)
    out[..., 0] = sim.light / LIGHT_MAX
    out[..., 1] = (sim.light - sim.light_prev) / LIGHT_MAX
    out[..., 2] = sim.estimate / LIGHT_MAX
    out[..., 3] = np.minimum(sim.time_s / horizon_s, 1.0)[:, None]
    out[..., 4] = np.minimum(sim.heard_count / k, 1.0)
    o = 5
    for size, column in ((N_MOTIONS, 0), (N_UPDATES, 1), (s, 2)):
        _one_hot_into(out[..., o:o + size], sim.last_action[..., column])
        o += size
    nb = out[..., o:].reshape(b, n, k, layout.neighbour_size)
    mask = sim.nb_mask
    nb[..., 0] = mask
    r_comm_mm = sim.config.r_comm_m * 1000.0
    nb[..., 1] = np.where(mask, np.minimum(sim.nb_dist_mm / r_comm_mm, DIST_MAX), 0.0)
    nb[..., 2] = np.where(mask, sim.nb_estimate / LIGHT_MAX, 0.0)
    _one_hot_into(nb[..., 3:], sim.nb_signal, mask)
    return out


def _one_hot_into(dst: np.ndarray, index: np.ndarray, where: np.ndarray | None = None) -> None:
    """Set ``dst[..., index] = 1`` (only where ``where``), ``dst`` zero on entry."""
    hot = np.arange(dst.shape[-1]) == index[..., None]
    if where is not None:
        hot &= where[..., None]
    dst[hot] = 1.0


# ---------------------------------------------------------------------- compiled (numba)


@njit(cache=True)
def _observe_swarms(lo, hi, out, light, light_prev, estimate, clock, heard_count, last_action,
                    nb_mask, nb_dist, nb_est, nb_sig, n_motions, n_updates, n_signals,
                    r_comm_mm, dist_max, light_max):
    """:func:`observation_kernel` for swarms ``lo .. hi - 1``."""
    n = out.shape[1]
    k_max = nb_mask.shape[2]
    nbs = 3 + n_signals
    own = 5 + n_motions + n_updates + n_signals
    for s in range(lo, hi):
        c = clock[s]
        for i in range(n):
            o = out[s, i]
            lt = light[s, i]
            o[0] = lt / light_max
            o[1] = (lt - light_prev[s, i]) / light_max
            o[2] = estimate[s, i] / light_max
            o[3] = c
            o[4] = min(heard_count[s, i] / k_max, 1.0)
            for q in range(5, own):
                o[q] = 0.0
            o[5 + last_action[s, i, 0]] = 1.0
            o[5 + n_motions + last_action[s, i, 1]] = 1.0
            o[5 + n_motions + n_updates + last_action[s, i, 2]] = 1.0
            for q in range(k_max):
                base = own + q * nbs
                for t in range(nbs):
                    o[base + t] = 0.0
                if nb_mask[s, i, q]:
                    o[base] = 1.0
                    o[base + 1] = min(nb_dist[s, i, q] / r_comm_mm, dist_max)
                    o[base + 2] = nb_est[s, i, q] / light_max
                    o[base + 3 + nb_sig[s, i, q]] = 1.0


@njit(cache=True)
def observation_kernel(out, light, light_prev, estimate, clock, heard_count, last_action,
                       nb_mask, nb_dist, nb_est, nb_sig, n_motions, n_updates, n_signals,
                       r_comm_mm, dist_max, light_max):
    """``observation.build_observations`` into ``out`` ``(B, N, D)`` float32 (every slot)."""
    _observe_swarms(0, out.shape[0], out, light, light_prev, estimate, clock, heard_count,
                    last_action, nb_mask, nb_dist, nb_est, nb_sig, n_motions, n_updates,
                    n_signals, r_comm_mm, dist_max, light_max)


@njit(cache=True, parallel=True)
def observation_kernel_parallel(out, light, light_prev, estimate, clock, heard_count,
                                last_action, nb_mask, nb_dist, nb_est, nb_sig, n_motions,
                                n_updates, n_signals, r_comm_mm, dist_max, light_max, chunks):
    """:func:`observation_kernel` with the swarms split into ``chunks`` run in parallel."""
    bounds = _fast.chunk_bounds(out.shape[0], chunks)
    for c in prange(chunks):
        _observe_swarms(bounds[c], bounds[c + 1], out, light, light_prev, estimate, clock,
                        heard_count, last_action, nb_mask, nb_dist, nb_est, nb_sig, n_motions,
                        n_updates, n_signals, r_comm_mm, dist_max, light_max)
