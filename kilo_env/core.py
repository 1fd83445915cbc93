"""The batched Kilobot simulation core: B independent swarms of N robots as ``(B, N, ...)`` arrays.

One :meth:`SwarmSim.step` is one control step of every robot of every swarm:

1. each robot updates its estimate with the rule its action names (from the sample and the
   neighbour estimates it observed), and sets the signal symbol it will broadcast;
2. it runs its motion primitive for ``dt_s`` seconds in ``substeps`` physics substeps
   (differential leg drive with per-robot calibration and per-step noise; disk contacts are
   resolved after every substep, so bodies never overlap); the plane is unbounded;
3. it senses: a noisy light reading, and the messages of robots within ``r_comm_m`` that got
   through (at least one of ``messages_per_step`` broadcasts, each with ``p_success``), each
   with the sender's estimate, its signal and a noisy distance estimate in mm.

Nothing here loops over robots in Python; loops run over substeps and contact passes.
All randomness comes from one seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

import numpy as np

from kilo_env.actions import N_MOTIONS, N_UPDATES, Motion, Update
from kilo_env.config import SwarmConfig
from kilo_env.fields import LIGHT_MAX
from kilo_env.neighbours import Pairs, pairs_within

CONTACT_PASSES = 500
"""Most contact-resolution passes per substep; passes stop as soon as no pair overlaps."""
CONTACT_RELAXATION = 1.5
"""Over-relaxation of the simultaneous (Jacobi) contact pushes: a jam of 40 robots settles in
~8 passes instead of ~100 at 1.0; below 2 the passes do not oscillate."""
CONTACT_TOLERANCE_M = 1e-9
CONTACT_MARGIN_M = 0.002
"""Extra search radius of the contact candidate list [m]."""


class SwarmSim:
    """State and dynamics of ``n_swarms`` swarms of ``config.n_robots`` robots.

    State (``B = n_swarms``, ``N = n_robots``, ``K = max_neighbours``):

    ============== ============ ============================================================
    pos            (B, N, 2)    true positions [m]
    heading        (B, N)       true headings [rad]
    leg_gain       (B, N, 2)    fixed per-robot calibration factor of each leg
    estimate       (B, N)       on-board estimate [sensor units]
    sample_count   (B, N)       samples in the running mean of own samples
    signal         (B, N)       symbol broadcast with the messages
    light          (B, N)       latest light reading [sensor units]
    light_prev     (B, N)       the reading before it
    last_action    (B, N, 3)    the action the robot took last (zeros after reset)
    steps          (B,)         control steps since reset
    heard_count    (B, N)       neighbours heard in the last control step
    heard_sum      (B, N)       sum of their estimates
    nb_mask        (B, N, K)    which of the K listed neighbour slots are filled
    nb_dist_mm     (B, N, K)    distance estimates of the K nearest heard neighbours [mm]
    nb_estimate    (B, N, K)    their estimates [sensor units]
    nb_signal      (B, N, K)    their signals
    links          Pairs        true pairs closer than ``r_comm_m`` (flat indices)
    ============== ============ ============================================================
    """

    def __init__(self, config: SwarmConfig, n_swarms: int = 1, max_neighbours: int = 8):
        if not isinstance(config, SwarmConfig):
            raise ValueError(f"config must be a SwarmConfig, got {type(config).__name__}")
        if isinstance(n_swarms, bool) or not isinstance(n_swarms, int | np.integer) or n_swarms < 1:
            raise ValueError(f"n_swarms must be an integer >= 1, got {n_swarms!r}")
        if (isinstance(max_neighbours, bool) or not isinstance(max_neighbours, int | np.integer)
                or max_neighbours < 1):
            raise ValueError(f"max_neighbours must be an integer >= 1, got {max_neighbours!r}")
        self.config = config
        self.field = config.field
        self.n_swarms = int(n_swarms)
        self.n_robots = config.n_robots
        self.max_neighbours = int(max_neighbours)
        self.rng = np.random.default_rng()
        b, n, k = self.n_swarms, self.n_robots, self.max_neighbours
        self.pos = np.zeros((b, n, 2))
        self.heading = np.zeros((b, n))
        self.leg_gain = np.ones((b, n, 2))
        self.estimate = np.zeros((b, n))
        self.sample_count = np.zeros((b, n), dtype=np.int64)
        self.signal = np.zeros((b, n), dtype=np.int64)
        self.light = np.zeros((b, n))
        self.light_prev = np.zeros((b, n))
        self.last_action = np.zeros((b, n, 3), dtype=np.int64)
        self.steps = np.zeros(b, dtype=np.int64)
        self.heard_count = np.zeros((b, n), dtype=np.int64)
        self.heard_sum = np.zeros((b, n))
        self.nb_mask = np.zeros((b, n, k), dtype=bool)
        self.nb_dist_mm = np.zeros((b, n, k))
        self.nb_estimate = np.zeros((b, n, k))
        self.nb_signal = np.zeros((b, n, k), dtype=np.int64)
        self.links = pairs_within(self.pos, config.r_comm_m)
        self.action_nvec = np.array([N_MOTIONS, N_UPDATES, config.n_signals], dtype=np.int64)

    # ------------------------------------------------------------------ time
    @property
    def time_s(self) -> np.ndarray:
        """Robot time since reset of every swarm [s], shape ``(B,)``."""
        return self.steps * self.config.dt_s

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, swarms: np.ndarray | None = None) -> None:
        """Start swarms ``swarms`` (default all) afresh: a dense hexagonal patch near the
        centre with random rotation, offset, jitter and headings, new calibrations, estimates
        initialised to the first light reading. ``seed`` reseeds the generator first."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        idx = np.arange(self.n_swarms) if swarms is None else np.asarray(swarms, dtype=np.intp)
        if idx.size == 0:
            return
        cfg, rng, m = self.config, self.rng, len(idx)
        base = _hex_patch(self.n_robots, cfg.init_spacing_m)
        angle = rng.uniform(0, 2 * np.pi, size=m)
        c, s = np.cos(angle), np.sin(angle)
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (m, 2, 2)
        pos = np.einsum("mij,nj->mni", rot, base)
        pos += rng.uniform(-0.5, 0.5, size=(m, 1, 2)) * cfg.init_spacing_m
        r = cfg.init_jitter_m * np.sqrt(rng.uniform(size=(m, self.n_robots)))
        t = rng.uniform(0, 2 * np.pi, size=(m, self.n_robots))
        pos += np.stack([r * np.cos(t), r * np.sin(t)], -1)
        self.pos[idx] = pos
        self.heading[idx] = rng.uniform(-np.pi, np.pi, size=(m, self.n_robots))
        gain = 1.0 + cfg.calibration_spread * rng.standard_normal((m, self.n_robots, 2))
        self.leg_gain[idx] = np.clip(gain, 0.2, 2.0)
        self.sample_count[idx] = 0
        self.signal[idx] = 0
        self.last_action[idx] = 0
        self.steps[idx] = 0
        pos = self.pos[idx]
        resolve_contacts(pos, cfg.radius_m)
        self.pos[idx] = pos
        self._sense_light(idx)
        self.light_prev[idx] = self.light[idx]
        self.estimate[idx] = self.light[idx]
        self.sample_count[idx] = 1
        # The first messages carry the initialised estimates; the other swarms keep theirs.
        self._sense_messages(idx)

    # ------------------------------------------------------------------ step
    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` as an int64 ``(B, N, 3)`` array, or ValueError naming what is wrong."""
        a = np.asarray(actions)
        shape = (self.n_swarms, self.n_robots, 3)
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer)
                                   or np.issubdtype(a.dtype, np.floating)):
            raise ValueError(f"actions must be integers, got dtype {a.dtype}")
        if np.issubdtype(a.dtype, np.floating):
            if not np.all(np.isfinite(a)):
                raise ValueError("actions contain NaN or infinity")
            if np.any(a != np.round(a)):
                raise ValueError("actions must be integer-valued, got non-integer values")
        a = a.astype(np.int64)
        bad = (a < 0) | (a >= self.action_nvec)
        if bad.any():
            b, n, k = np.argwhere(bad)[0]
            raise ValueError(
                f"action component {k} of robot {n} (swarm {b}) is {a[b, n, k]}, "
                f"allowed 0..{self.action_nvec[k] - 1}"
            )
        return a

    def step(self, actions: np.ndarray) -> None:
        """Advance every swarm one control step. ``actions``: ``(B, N, 3)`` integers
        (motion, update, signal); validated before any state changes."""
        a = self.check_actions(actions)
        self._update_estimates(a[..., 1])
        self.signal[:] = a[..., 2]
        self._move(a[..., 0])
        self.last_action[:] = a
        self.steps += 1
        self._sense_light()
        self._sense_messages()

    # ------------------------------------------------------------------ estimates
    def _update_estimates(self, rule: np.ndarray) -> None:
        cfg = self.config
        z, s = self.estimate, self.light
        n = self.heard_count
        heard = n > 0
        nb_mean = np.where(heard, self.heard_sum / np.maximum(n, 1), z)
        restart = rule == Update.SAMPLE_RESTART
        add = rule == Update.SAMPLE_MEAN
        count = np.where(restart, 1, np.where(add, self.sample_count + 1, self.sample_count))
        m, w = cfg.neighbour_memory, cfg.firmware_neighbour_weight
        candidates = (
            z,
            s,
            z + (s - z) / np.maximum(count, 1),
            cfg.alpha * z + (1.0 - cfg.alpha) * (s + self.heard_sum) / (1.0 + n),
            np.where(heard, m * z + (1.0 - m) * nb_mean, z),
            np.where(heard, m * z + w * nb_mean + (1.0 - m - w) * s, m * z + (1.0 - m) * s),
        )
        self.estimate = np.choose(rule, candidates)
        self.sample_count = count

    # ------------------------------------------------------------------ motion
    def _move(self, motion: np.ndarray) -> None:
        cfg = self.config
        v_turn = cfg.turn_rate_radps * cfg.wheelbase_m
        legs = np.zeros(motion.shape + (2,))  # (left, right) leg speeds [m/s]
        legs[motion == Motion.FORWARD] = cfg.forward_speed_mps
        legs[motion == Motion.LEFT] = (0.0, v_turn)
        legs[motion == Motion.RIGHT] = (v_turn, 0.0)
        noise = 1.0 + self.rng.uniform(-cfg.motion_noise, cfg.motion_noise, size=legs.shape)
        legs *= self.leg_gain * noise
        v = legs.mean(axis=-1)
        omega = (legs[..., 1] - legs[..., 0]) / cfg.wheelbase_m
        h = cfg.dt_s / cfg.substeps
        turning = np.abs(omega) > 1e-12
        safe_omega = np.where(turning, omega, 1.0)
        for _ in range(cfg.substeps):
            th0 = self.heading
            th1 = th0 + omega * h
            arc = v / safe_omega
            dx = np.where(turning, arc * (np.sin(th1) - np.sin(th0)), v * h * np.cos(th0))
            dy = np.where(turning, arc * (np.cos(th0) - np.cos(th1)), v * h * np.sin(th0))
            self.pos[..., 0] += dx
            self.pos[..., 1] += dy
            self.heading = np.mod(th1 + np.pi, 2 * np.pi) - np.pi
            resolve_contacts(self.pos, cfg.radius_m)

    # ------------------------------------------------------------------ sensing
    def _sense_light(self, swarms: np.ndarray | None = None) -> None:
        """A noisy light reading for every robot of ``swarms`` (default all)."""
        cfg = self.config
        idx = np.arange(self.n_swarms) if swarms is None else swarms
        vals = self._field_at(self.pos[idx], self.time_s[idx])
        noisy = vals + cfg.light_noise * self.rng.standard_normal(vals.shape)
        self.light_prev[idx] = self.light[idx]
        self.light[idx] = np.clip(noisy, 0.0, LIGHT_MAX)

    def _field_at(self, pos: np.ndarray, times: np.ndarray) -> np.ndarray:
        if self.field.time_varying:
            return np.stack([self.field(p, float(t)) for p, t in zip(pos, times, strict=True)])
        return self.field(pos)

    def _sense_messages(self, swarms: np.ndarray | None = None) -> None:
        """Deliver this step's messages to the robots of ``swarms`` (default all) and fill
        their neighbour tables; refresh the true link list."""
        cfg = self.config
        n, k = self.n_robots, self.max_neighbours
        idx = np.arange(self.n_swarms) if swarms is None else swarms
        m = len(idx)
        links = pairs_within(self.pos[idx], cfg.r_comm_m)
        self.links = links if swarms is None else pairs_within(self.pos, cfg.r_comm_m)
        recv = np.concatenate([links.i, links.j])
        send = np.concatenate([links.j, links.i])
        dist_mm = np.concatenate([links.dist, links.dist]) * 1000.0
        got = self.rng.uniform(size=recv.shape) < cfg.p_heard
        noise = self.rng.standard_normal(recv.shape) * cfg.distance_noise_mm
        recv, send = recv[got], send[got]
        dist_mm = np.maximum(dist_mm[got] + noise[got], cfg.min_distance_mm)
        est = self.estimate[idx].reshape(-1)
        n_flat = m * n
        self.heard_count[idx] = np.bincount(recv, minlength=n_flat).reshape(m, n)
        self.heard_sum[idx] = np.bincount(recv, est[send], minlength=n_flat).reshape(m, n)
        order = np.lexsort((dist_mm, recv))
        recv, send, dist_mm = recv[order], send[order], dist_mm[order]
        rank = np.arange(len(recv)) - np.searchsorted(recv, recv, side="left")
        keep = rank < k
        slot = recv[keep] * k + rank[keep]
        sender = send[keep]
        mask = np.zeros(n_flat * k, dtype=bool)
        mask[slot] = True
        self.nb_mask[idx] = mask.reshape(m, n, k)
        for table, values in ((self.nb_dist_mm, dist_mm[keep]), (self.nb_estimate, est[sender]),
                              (self.nb_signal, self.signal[idx].reshape(-1)[sender])):
            flat = np.zeros(n_flat * k, dtype=table.dtype)
            flat[slot] = values
            table[idx] = flat.reshape(m, n, k)

    # ------------------------------------------------------------------ truth
    def true_field(self) -> np.ndarray:
        """The noise-free field at every robot, ``(B, N)`` [sensor units]."""
        return self._field_at(self.pos, self.time_s)

    def swarm_links(self, swarm: int) -> tuple[np.ndarray, np.ndarray]:
        """True links ``(i, j)`` of one swarm, as robot indices within it."""
        links: Pairs = self.links
        lo, hi = swarm * self.n_robots, (swarm + 1) * self.n_robots
        keep = (links.i >= lo) & (links.i < hi)
        return links.i[keep] - lo, links.j[keep] - lo


def resolve_contacts(pos: np.ndarray, radius_m: float) -> None:
    """Push overlapping disks of ``pos`` ``(B, N, 2)`` apart, in place, until none overlaps.

    Simultaneous over-relaxed pushes along the centre lines over a candidate pair list; the
    list is rebuilt whenever a robot has moved more than half its margin since it was built,
    so pairs that come into contact during the passes are never missed.
    """
    diameter = 2.0 * radius_m
    flat = pos.reshape(-1, 2)  # a view: updates land in pos
    n_flat = len(flat)
    cand, anchor = None, None
    for _ in range(CONTACT_PASSES):
        if cand is None or np.max(np.abs(flat - anchor)) > 0.5 * CONTACT_MARGIN_M:
            cand = pairs_within(pos, diameter + CONTACT_MARGIN_M)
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


def _hex_patch(n: int, spacing_m: float) -> np.ndarray:
    """The ``n`` points of a hexagonal lattice nearest the origin, centred, ``(n, 2)``."""
    rings = int(np.ceil(np.sqrt(n))) + 2
    a, b = np.meshgrid(np.arange(-rings, rings + 1), np.arange(-rings, rings + 1))
    pts = np.stack([a + 0.5 * b, b * np.sqrt(3) / 2], -1).reshape(-1, 2) * spacing_m
    order = np.lexsort((pts[:, 1], pts[:, 0], np.round(np.hypot(*pts.T) / spacing_m, 9)))
    pts = pts[order[:n]]
    return pts - pts.mean(axis=0)
