"""The batched Kilobot simulation core: B independent swarms of N robots as ``(B, N, ...)`` arrays.

Owns: :class:`SwarmSim`, the orchestrator of the stages, and the one definition of the order
of the random draws. It knows no agents, spaces or rewards. One :meth:`SwarmSim.step` is one
control step of every robot of every swarm:

1. each robot updates its estimate with the rule its action names (:mod:`kilo_env.estimates`)
   from the sample and the neighbour estimates it observed, and sets the signal symbol it
   will broadcast;
2. it runs its motion primitive for ``dt_s`` seconds in ``substeps`` physics substeps
   (:mod:`kilo_env.motion`; disk contacts, :mod:`kilo_env.contacts`, are resolved after every
   substep, so bodies never overlap; the leg noise is redrawn at the substeps where a new
   ``motion_noise_tau_s`` interval starts); the plane is unbounded;
3. it senses: a noisy light reading (:mod:`kilo_env.sensing`), and the messages of robots
   within ``r_comm_m`` (:mod:`kilo_env.pairs`) that got through, each with the sender's
   estimate, its signal and a noisy distance estimate in mm (:mod:`kilo_env.messages`).

Nothing here loops over robots in Python. All randomness comes from one seeded
``numpy.random.Generator``, drawn by numpy in one order for both backends (see
:meth:`SwarmSim._draw_step_noise`): motion noise, light noise, then (``radio="crowded"``
only) the ARGoS contention draws, then per message the loss and the distance noise.

Two backends (:mod:`kilo_env.backend`): ``numpy`` runs the stages' reference functions one
after another; ``numba`` runs their kernels in one compiled call per step
(:mod:`kilo_env.stepper`). Same seed, same backend: the same trajectory bit for bit; the two
backends agree up to floating-point rounding of the math library (bit for bit where it
matches numpy's, as on the machines tested).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from kilo_env import backend as _backend
from kilo_env import estimates, inbox, messages, motion, sensing, stepper
from kilo_env.actions import N_MOTIONS, N_UPDATES, in_range_kernel
from kilo_env.backend import plain
from kilo_env.checks import is_int
from kilo_env.config import SwarmConfig
from kilo_env.contacts import CONTACT_STATS, resolve_contacts
from kilo_env.fields import LIGHT_MAX, Field, FieldBatch, FieldDistribution, check_field
from kilo_env.pairs import Pairs, pairs_within

__all__ = ["FIELD_STREAM", "SwarmSim", "resolve_contacts"]

FIELD_STREAM = 0x6669656C64
"""Seed stream of the field draws: ``reset(seed)`` seeds them with ``[seed, FIELD_STREAM]``,
so a swarm's start, noise and motion are the same whichever field it is given."""


class SwarmSim:
    """State and dynamics of ``n_swarms`` swarms of ``config.n_robots`` robots.

    State (``B = n_swarms``, ``N = n_robots``, ``K = max_neighbours``):

    ============== ============ ============================================================
    pos            (B, N, 2)    true positions [m]
    heading        (B, N)       true headings [rad]
    leg_gain       (B, N, 2)    fixed per-robot calibration factor of each leg
    leg_noise      (B, N, 2)    current leg noise U(-a, a), held ``motion_noise_tau_s``
    estimate       (B, N)       on-board estimate [sensor units]
    sample_count   (B, N)       samples in the running mean of own samples
    signal         (B, N)       symbol broadcast with the messages
    light          (B, N)       latest light reading [sensor units]
    light_prev     (B, N)       the reading before it
    last_action    (B, N, 3)    the action the robot took last (zeros after reset)
    steps          (B,)         control steps since reset
    heard_count    (B, N)       neighbours heard in the last control step
    heard_sum      (B, N)       sum of their estimates
    inbox          Inbox        what each robot averages with: the latest estimate of each
                                sender heard since its last estimate change, at most
                                ``config.max_senders`` (:mod:`kilo_env.inbox`)
    nb_mask        (B, N, K)    which of the K listed neighbour slots are filled
    nb_dist_mm     (B, N, K)    distance estimates of the K nearest heard neighbours [mm]
    nb_estimate    (B, N, K)    their estimates [sensor units]
    nb_signal      (B, N, K)    their signals
    tx_wait        (B, N)       ``radio="crowded"``: ARGoS ticks until the robot's next send
                                is due (<= 0: due, still contending); 0 after reset
    links          Pairs        true pairs closer than ``r_comm_m`` (flat indices; empty
                                before the first reset)
    fields         FieldBatch   every swarm's light field (its own ground truth)
    ============== ============ ============================================================

    Fields: ``config.field`` is one :class:`~kilo_env.fields.Field` for every swarm, or a
    :class:`~kilo_env.fields.FieldDistribution` from which every swarm draws a new field at
    each of its resets (generator ``field_rng``, seeded by ``reset(seed)``);
    ``reset(fields=...)`` gives chosen swarms chosen fields for their next episode instead.

    ``backend`` (``"numpy"`` or ``"numba"``, default :func:`kilo_env.backend.get_backend`)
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
        self.backend = _backend.resolve(backend)
        _backend.prepare(self.backend)
        self.config = config
        self.n_swarms = int(n_swarms)
        self.n_robots = config.n_robots
        self.max_neighbours = int(max_neighbours)
        self.rng = np.random.default_rng()
        self.field_rng = np.random.default_rng()
        """The generator of the field draws (``config.field`` a distribution)."""
        source = config.field
        self.distribution: FieldDistribution | None = (
            source if isinstance(source, FieldDistribution) else None)
        first = source if self.distribution is None else source.sample_one(
            np.random.default_rng(FIELD_STREAM))  # a placeholder until the first reset
        self.fields = FieldBatch.shared(first, self.n_swarms)
        b, n, k = self.n_swarms, self.n_robots, self.max_neighbours
        self.pos = np.zeros((b, n, 2))
        self.heading = np.zeros((b, n))
        self.leg_gain = np.ones((b, n, 2))
        self.leg_noise = np.zeros((b, n, 2))
        self.estimate = np.zeros((b, n))
        self.sample_count = np.zeros((b, n), dtype=np.int64)
        self.signal = np.zeros((b, n), dtype=np.int64)
        self.light = np.zeros((b, n))
        self.light_prev = np.zeros((b, n))
        self.last_action = np.zeros((b, n, 3), dtype=np.int64)
        self.steps = np.zeros(b, dtype=np.int64)
        self.heard_count = np.zeros((b, n), dtype=np.int64)
        self.heard_sum = np.zeros((b, n))
        self.inbox = inbox.empty_inbox(b, n, config.max_senders)
        self.nb_mask = np.zeros((b, n, k), dtype=bool)
        self.nb_dist_mm = np.zeros((b, n, k))
        self.nb_estimate = np.zeros((b, n, k))
        self.nb_signal = np.zeros((b, n, k), dtype=np.int64)
        self.tx_wait = np.zeros((b, n), dtype=np.int64)
        empty = np.zeros(0, dtype=np.intp)
        self.links = Pairs(empty, empty, np.zeros(0))  # all robots at the origin until reset
        self.action_nvec = np.array([N_MOTIONS, N_UPDATES, config.n_signals], dtype=np.int64)
        self._links_pos = np.full((b, n, 2), np.nan)  # the positions self.links were found at
        self._step_params: tuple | None = None  # plain(stepper.StepParams), made at the first step
        self._message_params = plain(messages.params(config))
        self._no_radio = (messages.NO_INPUT,) * 3  # the default radio reads no inputs
        self._contact_stats = np.zeros(len(CONTACT_STATS), dtype=np.int64)
        self._true_light = np.zeros((b, n))  # the noise-free field of the last light reading
        self._all_swarms = np.arange(b)
        self._in_atomic = False

    # ------------------------------------------------------------------ time
    @property
    def field(self) -> Field:
        """Swarm 0's field (the only swarm of a ParallelEnv); ``fields[b]`` for swarm ``b``."""
        return self.fields[0]

    @property
    def time_s(self) -> np.ndarray:
        """Robot time since reset of every swarm [s], shape ``(B,)``."""
        return self.steps * self.config.dt_s

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, swarms: np.ndarray | None = None,
              fields: Field | list[Field] | None = None) -> None:
        """Start swarms ``swarms`` (indices or a boolean mask; default all) afresh: a dense
        hexagonal patch near the centre with random rotation, offset, jitter and headings,
        new calibrations, estimates initialised to the first light reading. ``seed`` reseeds
        the generators first. Their fields: ``fields`` (one Field, or one per swarm) if
        given, else a new draw of ``config.field`` if it is a distribution, else
        ``config.field``. Every argument is checked before anything changes (ValueError
        naming it); ``fields`` must pass :func:`kilo_env.fields.check_field`."""
        if seed is not None and (not is_int(seed) or seed < 0):
            raise ValueError(f"seed must be an integer >= 0 or None, got {seed!r}")
        idx = self._swarm_indices(swarms)
        if fields is not None:
            fields = self._reset_fields(fields, len(idx))
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self.field_rng = np.random.default_rng([seed, FIELD_STREAM])
        if idx.size == 0:
            return
        self._set_fields(idx, fields)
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
        self.leg_noise[idx] = 0.0  # redrawn at the first tick (a new interval starts there)
        self.sample_count[idx] = 0
        self.signal[idx] = 0
        self.last_action[idx] = 0
        self.steps[idx] = 0
        for part in self.inbox[:2]:
            part[idx] = 0
        self.tx_wait[idx] = 0  # every robot's first send is due at once, as ARGoS starts them
        resolve_contacts(pos, cfg.radius_m, backend=self.backend)
        self.pos[idx] = pos
        self._sense_light(idx, self._draw_light_noise(m))
        self.light_prev[idx] = self.light[idx]
        self.estimate[idx] = self.light[idx]
        self.sample_count[idx] = 1
        # The first messages carry the initialised estimates; the other swarms keep theirs.
        self._sense_messages(idx)

    def _reset_fields(self, fields: object, m: int) -> list[Field]:
        """``reset``'s ``fields`` as ``m`` checked Fields, or ValueError."""
        if isinstance(fields, type):
            check_field(fields)  # a class, not a field: says "did you mean RadialField()?"
        if isinstance(fields, Field):
            out = [fields] * m
        elif isinstance(fields, list | tuple):
            out = list(fields)
        else:
            raise ValueError(f"fields must be a Field or a list of {m} Fields (one per swarm "
                             f"reset), got {type(fields).__name__}")
        if len(out) != m or not all(isinstance(f, Field) for f in out):
            raise ValueError(f"fields must be a Field or {m} Fields (one per swarm reset), "
                             f"got {fields!r}")
        for f in out:
            check_field(f)
        return out

    def _swarm_indices(self, swarms: np.ndarray | None) -> np.ndarray:
        """``swarms`` as distinct swarm indices (integers in ``0..B-1``) or a boolean mask of
        shape ``(B,)`` (a numpy array, or a list/tuple of bools), or ValueError."""
        b = self.n_swarms
        if swarms is None:
            return np.arange(b)
        if isinstance(swarms, list | tuple):
            flags = [isinstance(s, bool | np.bool_) for s in swarms]
            if any(flags) and not all(flags):
                raise ValueError("swarms must be all indices or all booleans (a mask), got "
                                 f"{swarms!r}")
        try:
            arr = np.asarray(swarms)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"swarms must be swarm indices or a boolean mask, got {swarms!r}"
                             ) from None
        if arr.dtype == bool:
            if arr.shape != (b,):
                raise ValueError(f"a boolean swarms mask must have shape ({b},), got {arr.shape}")
            return np.flatnonzero(arr)
        arr = np.atleast_1d(arr)
        if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
            raise ValueError(f"swarms must be swarm indices or a boolean mask, got {swarms!r}")
        if arr.size and (arr.min() < 0 or arr.max() >= b):
            raise ValueError(f"swarms must be in 0..{b - 1}, got {arr.tolist()}")
        if len(np.unique(arr)) != len(arr):
            raise ValueError(f"swarms must not repeat, got {arr.tolist()}")
        return arr.astype(np.intp)

    def _set_fields(self, idx: np.ndarray, fields: list[Field] | None) -> None:
        """The fields of the next episode of swarms ``idx`` (see :meth:`reset`)."""
        if fields is None and self.distribution is not None:
            fields = self.distribution.sample(self.field_rng, len(idx))
        elif fields is None:
            base = self.config.field
            if all(self.fields[int(b)] is base for b in idx):
                return
            fields = [base] * len(idx)
        self.fields.replace(idx, fields)

    # ------------------------------------------------------------------ step
    def check_actions(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` as an int64 ``(B, N, 3)`` array, or ValueError naming what is wrong."""
        try:
            a = np.asarray(actions)
        except (ValueError, TypeError) as err:  # e.g. ragged nested lists
            raise ValueError(f"actions must be a (B, N, 3) array of integers: {err}") from None
        shape = (self.n_swarms, self.n_robots, 3)
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        if a.dtype == np.int64:  # the common case: no dtype checks, no conversion
            a = np.ascontiguousarray(a)
            if self.backend == "numba":
                ok = in_range_kernel(a, self.action_nvec)
            else:
                ok = a.min() >= 0 and bool((a < self.action_nvec).all())
            if not ok:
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
        if (a < 0).any() or (a >= self.action_nvec).any():  # before the cast: 1e20 stays 1e20
            self._raise_bad_action(a)
        return a.astype(np.int64)

    def _raise_bad_action(self, a: np.ndarray) -> None:
        bad = (a < 0) | (a >= self.action_nvec)
        b, n, k = np.argwhere(bad)[0]
        raise ValueError(
            f"action component {k} of robot {n} (swarm {b}) is {a[b, n, k]}, "
            f"allowed 0..{self.action_nvec[k] - 1}"
        )

    def step(self, actions: np.ndarray, *, validated: bool = False) -> None:
        """Advance every swarm one control step. ``actions``: ``(B, N, 3)`` integers
        (motion, update, signal), validated by :meth:`check_actions` before any state changes
        unless ``validated`` (its result already).

        The step is atomic (:meth:`atomic`) when a swarm has a field that can fail (a
        callable or a Field class of the user's, evaluated at the robots' new positions): if
        it raises, every swarm is left exactly as before the step -- positions, estimates,
        time, the generator's state -- so the same step can be retried, and a ValueError
        names the control step and robot time at which the field was evaluated."""
        a = actions if validated else self.check_actions(actions)
        with self.atomic():
            self._advance(a)

    # every array a step changes (in place or by a new array), restored by atomic()
    _STEP_ARRAYS = ("pos", "heading", "leg_noise", "estimate", "sample_count", "signal",
                    "light", "light_prev", "last_action", "steps", "heard_count",
                    "heard_sum", "nb_mask", "nb_dist_mm", "nb_estimate", "nb_signal",
                    "tx_wait", "_links_pos", "_true_light")

    @contextmanager
    def atomic(self) -> Iterator[None]:
        """A block after which the simulation has either done all of it or none of it: on
        an exception, every state array, the inbox, the links and the generator's state are
        put back as they were at its start (the same array objects, their old values), and
        a ValueError gains the control step and time it happened at. Nested blocks act as
        one (the outermost restores); :meth:`step` runs in one, and ``Task.step`` runs its
        step and the ground truth of the new state in one. Only a field can fail in a step,
        and kilo_env's own fields cannot (``FieldBatch.can_fail``): with those the block
        saves nothing (a step's 14 us at 10 robots, ~5 %, not spent)."""
        if self._in_atomic or not self.fields.can_fail:
            yield
            return
        saved = [(name, getattr(self, name)) for name in self._STEP_ARRAYS]
        copies = [arr.copy() for _, arr in saved]
        box = self.inbox
        box_copies = [part.copy() for part in box]
        refs = (self.links, self._contact_stats)
        rng_state = self.rng.bit_generator.state
        steps = self.steps.copy()
        self._in_atomic = True
        try:
            yield
        except BaseException as err:
            for (name, arr), old in zip(saved, copies, strict=True):
                np.copyto(arr, old)
                setattr(self, name, arr)
            for part, old in zip(box, box_copies, strict=True):
                np.copyto(part, old)
            self.inbox = box
            self.links, self._contact_stats = refs
            self.rng.bit_generator.state = rng_state
            if isinstance(err, ValueError) and not getattr(err, "_kilo_step_context", False):
                raise _in_step(err, steps + 1, self.config.dt_s) from err
            raise
        finally:
            self._in_atomic = False

    def _advance(self, a: np.ndarray) -> None:
        """The body of :meth:`step` (``a`` checked)."""
        unoise, lnoise = self._draw_step_noise()
        links = None
        if self.backend == "numba":
            links = self._advance_numba(a, unoise)
        else:
            self._update_estimates(a[..., 1])
            self.signal[:] = a[..., 2]
            self.heading = motion.drive(self.config, self.pos, self.heading, a[..., 0],
                                        self.leg_gain, self.leg_noise, unoise, self.steps)
            self.last_action[:] = a
        self.steps += 1
        self._sense_light(None, lnoise)
        self._sense_messages(None, links)

    def _step_checked(self, a: np.ndarray) -> None:
        """``step(a, validated=True)`` (kept until every caller uses that)."""
        self.step(a, validated=True)

    # ------------------------------------------------------------------ randomness
    # The one order of the draws, both backends: per step motion noise, light noise, then
    # (radio="crowded" only) one contention draw per ARGoS tick and robot, then per message
    # (2 per link: i -> j for every link, then j -> i) loss, then distance noise.
    def _draw_step_noise(self) -> tuple[np.ndarray, np.ndarray]:
        """A step's first draws: the per-leg motion noise candidates ``U(-a, a)``
        ``(B, N, R, 2)`` (``R = motion.noise_draws(config)``, the same every step: a swarm
        uses those its redraws in this step need, in tick order, and the rest go unused),
        then the light noise ``(B, N)``."""
        cfg, b, n = self.config, self.n_swarms, self.n_robots
        unoise = self.rng.uniform(-cfg.motion_noise, cfg.motion_noise,
                                  size=(b, n, motion.noise_draws(cfg), 2))
        return unoise, self._draw_light_noise(b)

    def _draw_light_noise(self, m: int) -> np.ndarray:
        """Standard normal light noise of ``m`` swarms, ``(m, N)``."""
        return self.rng.standard_normal((m, self.n_robots))

    def _draw_contention(self, n_flat: int) -> np.ndarray:
        """``radio="crowded"``: ``U(0, 1)`` draws ``(T, n_flat)``, one per ARGoS tick of the step
        and robot of the swarms delivered to (:func:`kilo_env.messages.contend_numpy`)."""
        return self.rng.uniform(size=(self._message_params[10], n_flat))

    def _draw_message_noise(self, n_messages: int) -> tuple[np.ndarray, np.ndarray]:
        """Per message: ``U(0, 1)`` loss draws, then standard normal distance noise."""
        return self.rng.uniform(size=n_messages), self.rng.standard_normal(n_messages)

    # ------------------------------------------------------------------ stages
    def _update_estimates(self, rule: np.ndarray) -> None:
        box = self.inbox
        self.estimate, self.sample_count = estimates.update_estimates(
            self.config, rule, self.estimate, self.light, box.count, box.total,
            self.sample_count)
        inbox.clear_numpy(box, rule != 0)  # every rule but HOLD ends the update window

    def _advance_numba(self, a: np.ndarray, unoise: np.ndarray) -> Pairs:
        """Estimates, signals, motion with contacts and the new links in one compiled call."""
        if self._step_params is None:
            self._step_params = plain(stepper.step_params(self.config))
        links = self.links
        st = stepper.StepState(a, self.estimate, self.light, self.inbox.count, self.inbox.total,
                               self.sample_count, self.pos, self.heading, self.leg_gain,
                               self.leg_noise, unoise, self.steps,
                               self.signal, self.last_action,
                               np.asarray(links.i, dtype=np.int64),
                               np.asarray(links.j, dtype=np.int64), self._links_pos)
        result = stepper.step(self._step_params, st, min(_backend.get_threads(), self.n_swarms))
        est, count, heading, li, lj, ld, self._contact_stats = result
        self.estimate, self.sample_count, self.heading = est, count, heading
        return Pairs(li, lj, ld)

    def _sense_light(self, swarms: np.ndarray | None, noise: np.ndarray) -> None:
        """The light readings of ``swarms`` (None: all) with standard normal ``noise``."""
        vals = self._field_values(swarms)
        idx = slice(None) if swarms is None else swarms
        self._true_light[idx] = vals
        sigma = float(self.config.light_noise)
        whole = bool(self.config.robot_integers)
        seen = sensing.response(self._true_light[idx], self.config.light_gamma)
        if swarms is None and self.backend == "numba":
            sensing.light_kernel(seen, noise, sigma, self.light, self.light_prev, LIGHT_MAX,
                                 whole)
            return
        vals = seen
        self.light_prev[idx] = self.light[idx]
        self.light[idx] = sensing.read_light(vals, noise, self.config.light_noise, whole)

    def _sense_messages(self, swarms: np.ndarray | None = None, links: Pairs | None = None
                        ) -> None:
        """Deliver this step's messages to the robots of ``swarms`` (default all) and fill
        their neighbour tables; refresh the true link list. ``links``: the pairs of those
        swarms if already found (flat over them)."""
        r_comm = self.config.r_comm_m
        idx = self._all_swarms if swarms is None else swarms
        if links is None:
            links = pairs_within(self.pos[idx], r_comm, backend=self.backend)
            self._links_pos[:] = self.pos
        self.links = links if swarms is None else pairs_within(self.pos, r_comm,
                                                               backend=self.backend)
        radio = self._radio_inputs(idx, links)
        u, g = self._draw_message_noise(2 * links.n)
        prm, k = self._message_params, self.max_neighbours
        names = messages.Tables._fields
        est = messages.payload_estimates(
            self.config, self.estimate if swarms is None else self.estimate[idx])
        got = np.empty(2 * links.n, dtype=bool)
        if self.backend == "numba":
            if swarms is None:  # the kernels write the tables and the inbox in place
                tables = (self.heard_count, self.heard_sum, self.nb_mask, self.nb_dist_mm,
                          self.nb_estimate, self.nb_signal)  # messages.Tables, as a plain tuple
                threads = min(_backend.get_threads(), self.n_swarms)
                args = (links.i, links.j, links.dist, u, g, prm, est, self.signal, tables, radio,
                        got)
                if threads < 2:
                    messages.deliver_kernel(*args)
                else:
                    messages.deliver_parallel(*args, threads)
                inbox.merge_kernel(links.i, links.j, u, got, est, *self.inbox)
                return
            tables = messages.empty_tables(len(idx), self.n_robots, k)
            messages.deliver_kernel(links.i, links.j, links.dist, u, g, prm, est,
                                    self.signal[idx], tuple(tables), radio, got)
            box = inbox.Inbox(*(part[idx] for part in self.inbox))
            inbox.merge_kernel(links.i, links.j, u, got, est, *box)
        else:
            tables = messages.deliver_numpy(links, u, g, prm, est, self.signal[idx], k, radio,
                                            got_out=got)
            recv, send = _message_ends(links)
            box = inbox.merge_numpy(inbox.Inbox(*(part[idx] for part in self.inbox)),
                                    recv[got], send[got], u[got], est)
        for name, values in zip(names, tables, strict=True):
            getattr(self, name)[idx] = values
        for part, values in zip(self.inbox, box, strict=True):
            part[idx] = values

    def _radio_inputs(self, idx: np.ndarray, links: Pairs) -> tuple:
        """The radio model's inputs for swarms ``idx`` (:class:`kilo_env.messages.RadioInputs`
        as a plain tuple); ``radio="crowded"`` draws its contention here and advances
        ``tx_wait`` by one step of ARGoS ticks."""
        prm = self._message_params
        if messages.simple(prm):
            return self._no_radio
        model, n_flat, none = prm[3], len(idx) * self.n_robots, messages.NO_INPUT
        numba = self.backend == "numba"
        if model == messages.CROWDED:
            ut = self._draw_contention(n_flat)
            wait = self.tx_wait[idx].reshape(-1)
            step = messages.contend_kernel if numba else messages.contend_numpy
            sent, wait = step(np.asarray(links.i, np.int64), np.asarray(links.j, np.int64),
                              wait, ut, prm[11])
            self.tx_wait[idx] = wait.reshape(len(idx), self.n_robots)
            return (none, sent, none)
        deg = messages.sender_degrees(links, n_flat)
        if model == messages.CSMA:
            common = (messages.common_neighbours_kernel(np.asarray(links.i, np.int64),
                                                        np.asarray(links.j, np.int64), n_flat)
                      if numba else messages.common_neighbours_numpy(links, n_flat))
            return (deg, none, common)
        return (deg, none, none)

    # ------------------------------------------------------------------ truth
    def _field_values(self, swarms: np.ndarray | None = None) -> np.ndarray:
        """The noise-free field at the robots of ``swarms`` (None: all) at their swarms'
        times: the one place the simulator evaluates its field(s)."""
        if swarms is not None:
            return sensing.field_at(self.fields, self.pos[swarms], self.time_s[swarms], swarms)
        return sensing.field_at(self.fields, self.pos, self.steps * self.config.dt_s)

    def true_field(self) -> np.ndarray:
        """The noise-free field at every robot at its last light reading (the last reset or
        step), ``(B, N)`` [sensor units]: what the readings ``light`` are noisy versions of."""
        return self._true_light.copy()

    @property
    def true_light(self) -> np.ndarray:
        """:meth:`true_field` without the copy (read it, do not write it)."""
        return self._true_light

    def ground_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """``(z_gt, variance)``, each ``(B,)``: every swarm's field's true mean over the ROI and
        its variance, at the swarm's current time."""
        t = self.time_s
        return self.fields.z_gt(t), self.fields.variance(t)

    def swarm_links(self, swarm: int) -> tuple[np.ndarray, np.ndarray]:
        """True links ``(i, j)`` of one swarm, as robot indices within it."""
        links: Pairs = self.links
        lo, hi = swarm * self.n_robots, (swarm + 1) * self.n_robots
        keep = (links.i >= lo) & (links.i < hi)
        return links.i[keep] - lo, links.j[keep] - lo


def _in_step(err: ValueError, steps: np.ndarray, dt_s: float) -> ValueError:
    """``err`` with the control step(s) ``steps`` ``(B,)`` (counted from 1 after a reset)
    and their times appended, saying the step was not taken."""
    lo, hi = int(steps.min()), int(steps.max())
    where = (f"control step {lo} (t = {lo * dt_s:g} s)" if lo == hi else
             f"control steps {lo}..{hi} of the swarms (t = {lo * dt_s:g}..{hi * dt_s:g} s)")
    out = ValueError(f"{err} [in {where}; the step was not taken: every swarm is as before "
                     "it]")
    out._kilo_step_context = True  # type: ignore[attr-defined]
    return out


def _message_ends(links: Pairs) -> tuple[np.ndarray, np.ndarray]:
    """``(recv, send)`` of the ``2 L`` messages over ``links`` in the delivery order: every
    ``i -> j`` message (``j`` sends), then every ``j -> i``."""
    return np.concatenate([links.i, links.j]), np.concatenate([links.j, links.i])


def _hex_patch(n: int, spacing_m: float) -> np.ndarray:
    """The ``n`` points of a hexagonal lattice nearest the origin, centred, ``(n, 2)``."""
    rings = int(np.ceil(np.sqrt(n))) + 2
    a, b = np.meshgrid(np.arange(-rings, rings + 1), np.arange(-rings, rings + 1))
    pts = np.stack([a + 0.5 * b, b * np.sqrt(3) / 2], -1).reshape(-1, 2) * spacing_m
    order = np.lexsort((pts[:, 1], pts[:, 0], np.round(np.hypot(*pts.T) / spacing_m, 9)))
    pts = pts[order[:n]]
    return pts - pts.mean(axis=0)
