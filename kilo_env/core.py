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
All randomness comes from one seeded ``numpy.random.Generator``, always drawn by numpy in the
same order (motion noise, light noise, then per link message loss and distance noise).

Two backends (:mod:`kilo_env._fast`): ``numpy`` (the whole-array code below) and ``numba``
(compiled kernels that repeat it operation for operation, swarm by swarm, with cell lists
instead of dense pair searches). Same seed, same backend: the same trajectory bit for bit;
the two backends agree up to floating-point rounding of the math library (bit for bit where
it matches numpy's, as on the machines tested).
"""

from __future__ import annotations

import numpy as np

from kilo_env import _fast
from kilo_env.actions import N_MOTIONS, N_UPDATES, Motion, Update
from kilo_env.config import SwarmConfig
from kilo_env.fields import LIGHT_MAX
from kilo_env.neighbours import DENSE_MAX_N, Pairs, pairs_within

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
    links          Pairs        true pairs closer than ``r_comm_m`` (flat indices; empty
                                before the first reset)
    ============== ============ ============================================================

    ``backend`` (``"numpy"`` or ``"numba"``, default :func:`kilo_env._fast.get_backend`)
    selects the implementation; it may be changed between steps.
    """

    def __init__(self, config: SwarmConfig, n_swarms: int = 1, max_neighbours: int = 8,
                 backend: str | None = None):
        if not isinstance(config, SwarmConfig):
            raise ValueError(f"config must be a SwarmConfig, got {type(config).__name__}")
        if isinstance(n_swarms, bool) or not isinstance(n_swarms, int | np.integer) or n_swarms < 1:
            raise ValueError(f"n_swarms must be an integer >= 1, got {n_swarms!r}")
        if (isinstance(max_neighbours, bool) or not isinstance(max_neighbours, int | np.integer)
                or max_neighbours < 1):
            raise ValueError(f"max_neighbours must be an integer >= 1, got {max_neighbours!r}")
        self.backend = _fast.resolve(backend)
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
        empty = np.zeros(0, dtype=np.intp)
        self.links = Pairs(empty, empty, np.zeros(0))  # all robots at the origin until reset
        self.action_nvec = np.array([N_MOTIONS, N_UPDATES, config.n_signals], dtype=np.int64)
        self._kernel_params: tuple[np.ndarray, np.ndarray] | None = None
        self._contact_stats = np.zeros(len(_fast.CONTACT_STATS), dtype=np.int64)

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
        self.heading[idx] = rng.uniform(-np.pi, np.pi, size=(m, self.n_robots))
        gain = 1.0 + cfg.calibration_spread * rng.standard_normal((m, self.n_robots, 2))
        self.leg_gain[idx] = np.clip(gain, 0.2, 2.0)
        self.sample_count[idx] = 0
        self.signal[idx] = 0
        self.last_action[idx] = 0
        self.steps[idx] = 0
        resolve_contacts(pos, cfg.radius_m, backend=self.backend)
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
        if a.dtype == np.int64:  # the common case: no dtype checks, no conversion
            a = np.array(a, order="C")
            if (a < 0).any() or (a >= self.action_nvec).any():
                self._raise_bad_action(a)
            return a
        if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer)
                                   or np.issubdtype(a.dtype, np.floating)):
            raise ValueError(f"actions must be integers, got dtype {a.dtype}")
        if np.issubdtype(a.dtype, np.floating):
            if not np.all(np.isfinite(a)):
                raise ValueError("actions contain NaN or infinity")
            if np.any(a != np.round(a)):
                raise ValueError("actions must be integer-valued, got non-integer values")
        a = a.astype(np.int64)
        if (a < 0).any() or (a >= self.action_nvec).any():
            self._raise_bad_action(a)
        return a

    def _raise_bad_action(self, a: np.ndarray) -> None:
        bad = (a < 0) | (a >= self.action_nvec)
        b, n, k = np.argwhere(bad)[0]
        raise ValueError(
            f"action component {k} of robot {n} (swarm {b}) is {a[b, n, k]}, "
            f"allowed 0..{self.action_nvec[k] - 1}"
        )

    def step(self, actions: np.ndarray) -> None:
        """Advance every swarm one control step. ``actions``: ``(B, N, 3)`` integers
        (motion, update, signal); validated before any state changes."""
        self._step_checked(self.check_actions(actions))

    def _step_checked(self, a: np.ndarray) -> None:
        """:meth:`step` with actions already checked by :meth:`check_actions`."""
        if self.backend == "numba":
            self._step_numba(a)
            return
        self._update_estimates(a[..., 1])
        self.signal[:] = a[..., 2]
        self._move(a[..., 0])
        self.last_action[:] = a
        self.steps += 1
        self._sense_light()
        self._sense_messages()

    def _step_numba(self, a: np.ndarray) -> None:
        """:meth:`step` with the compiled kernels: the same draws in the same order."""
        cfg = self.config
        b, n = self.n_swarms, self.n_robots
        unoise = self.rng.uniform(-cfg.motion_noise, cfg.motion_noise, size=(b, n, 2))
        lnoise = self.rng.standard_normal((b, n))  # _sense_light's draw, made early
        threads = min(_fast.get_threads(), b)
        if self._kernel_params is None:
            m, w = cfg.neighbour_memory, cfg.firmware_neighbour_weight
            fpar = np.array([
                cfg.alpha, 1.0 - cfg.alpha, m, 1.0 - m, w, 1.0 - m - w, cfg.forward_speed_mps,
                cfg.turn_rate_radps * cfg.wheelbase_m, cfg.wheelbase_m, cfg.dt_s / cfg.substeps,
                2.0 * cfg.radius_m, _fast.candidate_margin(n), CONTACT_TOLERANCE_M,
                0.5 * CONTACT_RELAXATION, cfg.r_comm_m], dtype=np.float64)
            ipar = np.array([cfg.substeps, CONTACT_PASSES, _link_mode(n), _fast.BRUTE_MAX_N],
                            dtype=np.int64)
            self._kernel_params = (fpar, ipar)
        fpar, ipar = self._kernel_params
        state = (a, self.estimate, self.light, self.heard_count, self.heard_sum,
                 self.sample_count, self.pos, self.heading, self.leg_gain, unoise, self.signal,
                 self.last_action, fpar, ipar)
        if threads < 2:
            result = _fast.step_kernel(*state)
        else:
            result = _fast.step_kernel_parallel(*state, threads)
        est, count, heading, li, lj, ld, self._contact_stats = result
        self.estimate, self.sample_count, self.heading = est, count, heading
        self.steps += 1
        self._sense_light(noise=lnoise)
        self.links = Pairs(li, lj, ld)
        self._deliver(None, self.links)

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
    def _sense_light(self, swarms: np.ndarray | None = None,
                     noise: np.ndarray | None = None) -> None:
        """A noisy light reading for every robot of ``swarms`` (default all); ``noise``: the
        standard normal draws if already made."""
        cfg = self.config
        if swarms is None and self.backend == "numba":
            vals = np.asarray(self._field_at(self.pos, self.time_s), dtype=np.float64)
            if noise is None:
                noise = self.rng.standard_normal(vals.shape)
            if vals.shape == self.light.shape:
                _fast.light_kernel(vals, noise, float(cfg.light_noise), self.light,
                                   self.light_prev, LIGHT_MAX)
                return
            noisy = vals + cfg.light_noise * noise
            self.light_prev[:] = self.light
            self.light[:] = np.clip(noisy, 0.0, LIGHT_MAX)
            return
        idx = np.arange(self.n_swarms) if swarms is None else swarms
        vals = self._field_at(self.pos[idx], self.time_s[idx])
        if noise is None:
            noise = self.rng.standard_normal(vals.shape)
        noisy = vals + cfg.light_noise * noise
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
        links = pairs_within(self.pos[idx], cfg.r_comm_m, backend=self.backend)
        self.links = (links if swarms is None
                      else pairs_within(self.pos, cfg.r_comm_m, backend=self.backend))
        if self.backend == "numba":
            self._deliver(None if swarms is None else idx, links)
            return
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

    def _deliver(self, idx: np.ndarray | None, links: Pairs) -> None:
        """The numba path of :meth:`_sense_messages`: ``links`` are the pairs of swarms
        ``idx`` (default all), flat over those swarms."""
        cfg = self.config
        k = self.max_neighbours
        size = 2 * links.n
        u = self.rng.uniform(size=size)
        g = self.rng.standard_normal(size)
        args = (links.i, links.j, links.dist, u, g, cfg.p_heard, float(cfg.distance_noise_mm),
                float(cfg.min_distance_mm))
        if idx is None:  # the kernel writes the tables in place
            tables = (self.estimate, self.signal, self.heard_count, self.heard_sum,
                      self.nb_mask, self.nb_dist_mm, self.nb_estimate, self.nb_signal)
            threads = min(_fast.get_threads(), self.n_swarms)
            if threads < 2:
                _fast.sense_kernel(*args, *tables)
            else:
                _fast.sense_kernel_parallel(*args, *tables, threads)
            return
        m, n = len(idx), self.n_robots
        hc, hs = np.empty((m, n), np.int64), np.empty((m, n))
        mask, dist = np.empty((m, n, k), bool), np.empty((m, n, k))
        est, sig = np.empty((m, n, k)), np.empty((m, n, k), np.int64)
        _fast.sense_kernel(*args, self.estimate[idx], self.signal[idx], hc, hs, mask, dist, est,
                           sig)
        self.heard_count[idx] = hc
        self.heard_sum[idx] = hs
        self.nb_mask[idx] = mask
        self.nb_dist_mm[idx] = dist
        self.nb_estimate[idx] = est
        self.nb_signal[idx] = sig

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


def resolve_contacts(pos: np.ndarray, radius_m: float, backend: str | None = None) -> None:
    """Push overlapping disks of ``pos`` ``(B, N, 2)`` apart, in place, until none overlaps.

    Simultaneous over-relaxed pushes along the centre lines over a candidate pair list; the
    list is rebuilt whenever a robot has moved more than half its margin since it was built,
    so pairs that come into contact during the passes are never missed. The pushes depend
    only on the overlapping pairs (taken in ``(i, j)`` order), not on the candidate list.
    ``backend``: ``"numpy"`` or ``"numba"`` (default the current one).
    """
    if _fast.resolve(backend) == "numba":
        work = pos
        if (type(pos) is not np.ndarray or pos.dtype != np.float64
                or not pos.flags.c_contiguous or not pos.flags.writeable):
            work = np.array(pos, dtype=np.float64, order="C")
        _fast.resolve_batch(work, 2.0 * radius_m, _fast.candidate_margin(pos.shape[1]),
                            CONTACT_PASSES,
                            CONTACT_TOLERANCE_M, 0.5 * CONTACT_RELAXATION, _fast.BRUTE_MAX_N)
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


def _link_mode(n: int) -> int:
    """How the numba kernels compute link distances for swarms of ``n`` robots: as the numpy
    backend's search for that size does."""
    return _fast.MODE_SQRT if n <= DENSE_MAX_N else _fast.MODE_HYPOT


def _hex_patch(n: int, spacing_m: float) -> np.ndarray:
    """The ``n`` points of a hexagonal lattice nearest the origin, centred, ``(n, 2)``."""
    rings = int(np.ceil(np.sqrt(n))) + 2
    a, b = np.meshgrid(np.arange(-rings, rings + 1), np.arange(-rings, rings + 1))
    pts = np.stack([a + 0.5 * b, b * np.sqrt(3) / 2], -1).reshape(-1, 2) * spacing_m
    order = np.lexsort((pts[:, 1], pts[:, 0], np.round(np.hypot(*pts.T) / spacing_m, 9)))
    pts = pts[order[:n]]
    return pts - pts.mean(axis=0)
