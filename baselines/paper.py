"""The paper's controller (Raoufi, Romanczuk & Hamann, ICRA 2023) as a decentralised policy.

Every robot runs the same state machine on its own observation row only -- its light, its
estimate, and its neighbour table (presence, distance estimate, neighbour estimate, signal) --
and acts only through the env's action (motion, estimate-update rule, signal). The per-robot
state lives in numpy arrays and every step is vectorised over robots.

Phases (the signal each robot broadcasts in brackets):

``DISPERSING`` [0] -> ``WAITING`` [1] -> ``INIT_SAMPLES`` [2] -> ``CONSENSUS`` [2]
-> ``PHOTOTAXIS`` [2]

Dispersion (threshold random walk), for robots dispersing or waiting, once per step:

- no neighbour heard this step: STOP (*disconnected*); the phase does not change;
- the distance ``d`` (the nearest heard neighbour, slot ``nb0``, or with
  ``distance_rule="last"`` a uniformly chosen heard neighbour, standing in for the firmware's
  "last message heard" since messages arrive in random order) is below ``threshold_mm``:
  random-walk step (FORWARD 1/2, LEFT 1/4, RIGHT 1/4), phase DISPERSING; moving discards any
  consensus progress (samples and iterations restart later);
- ``d >= threshold_mm`` while dispersing: STOP, phase WAITING;
- ``d >= threshold_mm`` while waiting: stay WAITING if a heard neighbour signals DISPERSING,
  else start (or resume) consensus this very step.

A robot in ``INIT_SAMPLES`` or ``CONSENSUS`` that hears a dispersing neighbour goes back to
WAITING (it holds its estimate and keeps its counters: consensus resumes where it stopped
unless the distance rule makes it move). While dispersing or waiting before any consensus
progress, a robot's estimate tracks its latest sample (``SAMPLE_RESTART``), so the estimate it
broadcasts is a fresh local reading rather than its reading at the start position.

Consensus: ``init_samples`` samples averaged where the robot stands (``SAMPLE_RESTART`` then
``SAMPLE_MEAN``), then ``consensus_iterations`` averaging iterations: ``Update.EQ1`` (the
paper's Eq. 1, ``weights="paper"``) or ``FIRMWARE_MIX`` for ``firmware_mix_iterations`` then
``NEIGHBOURS`` (``weights="firmware"``). **Timing choice**: one iteration per
``consensus_period_s`` of robot time (firmware: 40 ticks ~ 1.25 s), realised with a per-robot
time credit -- with ``dt_s = 1`` a robot iterates on 4 of every 5 steps (``HOLD`` on the
fifth), so 100 iterations take 125 s as on the robots.

Phototaxis: CBPT (:class:`kilo_env.baselines.motion.CBPT`) towards the robot's own estimate, which
keeps being averaged with ``Update.NEIGHBOURS`` on the same iteration schedule -- except on
steps when a heard neighbour does not signal *sharing* (its estimate is not a consensus
value), when the robot holds. Phototaxis is never interrupted by dispersing neighbours.

``dispersion_only=True`` (the paper's Fig. 3 experiment): a waiting robot never starts
consensus, so the dispersion rule runs for the whole episode.

Not used: the clock, the light-change slot, the ``last_*`` slots and the heard count (a
neighbour beyond the K listed slots is invisible to the rules, but still enters the env's
averaging rules).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Any

import numpy as np

from kilo_env.actions import Motion, Update
from kilo_env.baselines.motion import (
    CBPT,
    CBPTParams,
    random_walk,
)
from kilo_env.baselines.obs import ObsView, SlotIndex
from kilo_env.baselines.policy import check_observations, policy_rng
from kilo_env.checks import int_at_least, number_above, number_at_least
from kilo_env.observation import ObservationLayout
from kilo_env.timing import steps_of

__all__ = ["DISTANCE_RULES", "WEIGHTS", "PaperController", "PaperParams", "Phase", "Signal"]

DISTANCE_RULES = ("nearest", "last")
RNG_STREAM = 1
WEIGHTS = ("paper", "firmware")


class Phase(IntEnum):
    """Controller phase of one robot."""

    DISPERSING = 0
    WAITING = 1
    INIT_SAMPLES = 2
    CONSENSUS = 3
    PHOTOTAXIS = 4


class Signal(IntEnum):
    """The sub-state a robot broadcasts (the env's signal symbol)."""

    DISPERSING = 0
    WAITING = 1
    SHARING = 2


_PHASE_SIGNAL = np.array([Signal.DISPERSING, Signal.WAITING, Signal.SHARING, Signal.SHARING,
                          Signal.SHARING], dtype=np.int64)


@dataclass(frozen=True)
class PaperParams:
    """Parameters of :class:`PaperController`; defaults from the paper and the authors'
    firmware [FW]. The averaging weights (alpha, memories) belong to the env's config."""

    threshold_mm: float = 60.0
    """Dispersion distance threshold [mm] [FW: 60]."""
    distance_rule: str = "nearest"
    """``"nearest"`` (paper: nearest heard neighbour) or ``"last"`` (firmware: last message
    heard; here a uniformly random heard neighbour)."""
    r_comm_mm: float = 100.0
    """The env's ``r_comm_m`` in mm: the observation's distances are divided by it."""
    dt_s: float = 1.0
    """The env's control step [s]: every duration below is converted to steps of it
    (:func:`kilo_env.timing.steps_of`)."""
    walk_period_s: float = 1.0
    """How often the dispersion rule decides [s] [FW: about every 32 ticks, ~1 s]; between
    decisions a walking robot keeps its motion, and a decision uses what was heard since the
    last one (the nearest distance, or with the "last" rule the latest)."""
    init_samples: int = 20
    """Own samples averaged to initialise the estimate [FW: 20]."""
    sample_period_s: float = 1.0
    """Time between those samples [s] (this project: one per second, as at ``dt_s = 1``)."""
    consensus_iterations: int = 100
    """Averaging iterations before phototaxis [paper: t_comm = 100]."""
    consensus_period_s: float = 1.25
    """Robot time per averaging iteration [s] [FW: 40 ticks]."""
    weights: str = "paper"
    """``"paper"``: Eq. 1 (``Update.EQ1``); ``"firmware"``: ``FIRMWARE_MIX`` then
    ``NEIGHBOURS``."""
    firmware_mix_iterations: int = 20
    """Iterations of ``FIRMWARE_MIX`` before ``NEIGHBOURS`` with ``weights="firmware"`` [FW: 20]."""
    stop_band: float = 50.0
    """CBPT: stop while ``|light - estimate| <`` this [sensor units] [FW: 50]."""
    change_threshold: float = 20.0
    """CBPT: light change that counts as a change [sensor units] [FW: 20]."""
    turn_s: float = 2.0
    """CBPT: every turn [s] [FW: ~2 s]."""
    forward_after_turn_s: float = 0.2
    """CBPT: forward motion after the turn made because the error rose [s] [FW: one 200 ms
    burst]; at least one step."""
    lost_s: float = 8.0
    """CBPT: unchanged-light forward motion before a random turn [s] [FW: 40 unchanged
    steps of 200 ms bursts]."""
    p_turn_right: float = 180.0 / 256.0
    """CBPT: probability that the random turn goes right [FW: 180/256]."""
    dispersion_only: bool = False
    """Only disperse (the paper's Fig. 3 experiment): a waiting robot never starts consensus,
    so robots keep dispersing and waiting (and go back to dispersing when a neighbour comes
    closer than the threshold) for the whole episode; the estimate tracks the latest sample."""

    def __post_init__(self) -> None:
        for name in ("threshold_mm", "r_comm_mm", "dt_s", "consensus_period_s",
                     "walk_period_s", "sample_period_s"):
            number_above(name, getattr(self, name), 0)
        if self.distance_rule not in DISTANCE_RULES:
            raise ValueError(f"distance_rule must be one of {DISTANCE_RULES}, "
                             f"got {self.distance_rule!r}")
        if self.weights not in WEIGHTS:
            raise ValueError(f"weights must be one of {WEIGHTS}, got {self.weights!r}")
        int_at_least("init_samples", self.init_samples, 1)
        int_at_least("consensus_iterations", self.consensus_iterations, 0)
        int_at_least("firmware_mix_iterations", self.firmware_mix_iterations, 0)
        number_at_least("stop_band", self.stop_band, 0)
        if not isinstance(self.dispersion_only, bool | np.bool_):
            raise ValueError(f"dispersion_only must be a bool, got {self.dispersion_only!r}")
        self.cbpt()  # validates the CBPT fields

    def cbpt(self) -> CBPTParams:
        """The CBPT part of these parameters."""
        return CBPTParams(
            stop_band=self.stop_band,
            change_threshold=self.change_threshold,
            turn_s=self.turn_s,
            forward_after_turn_s=self.forward_after_turn_s,
            lost_s=self.lost_s,
            p_turn_right=self.p_turn_right,
            dt_s=self.dt_s,
        )

    @classmethod
    def for_env(cls, env: Any, **overrides: Any) -> PaperParams:
        """Parameters with ``r_comm_mm`` and ``dt_s`` taken from a kilo_env env."""
        swarm = env.config.swarm
        values = {"r_comm_mm": swarm.r_comm_m * 1000.0, "dt_s": swarm.dt_s}
        values.update(overrides)
        return cls(**values)


PAPER_PARAM_NAMES = tuple(f.name for f in fields(PaperParams))


class PaperController:
    """The paper's controller for a swarm (see the module docstring).

    Args:
        params: :class:`PaperParams`.
        layout: the env's observation layout (``env.layout``); default: the env's default
            (4 signals, 8 neighbour slots).

    Use :meth:`for_env` to take the layout, ``r_comm`` and ``dt_s`` from an env. ``phase`` is
    a copy of every robot's phase (:class:`Phase`) for analysis.
    """

    def __init__(self, params: PaperParams | None = None,
                 layout: ObservationLayout | None = None):
        params = PaperParams() if params is None else params
        if not isinstance(params, PaperParams):
            raise ValueError(f"params must be a PaperParams, got {type(params).__name__}")
        layout = ObservationLayout(4, 8) if layout is None else layout
        if not isinstance(layout, ObservationLayout):
            raise ValueError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
        if layout.n_signals < len(Signal):
            raise ValueError(f"the paper's controller needs n_signals >= {len(Signal)}, "
                             f"got {layout.n_signals}")
        self.params = params
        self.layout = layout
        self._index = SlotIndex.of(layout)
        self.reset(None, 0)

    @classmethod
    def for_env(cls, env: Any, params: PaperParams | None = None,
                **overrides: Any) -> PaperController:
        """A controller matching ``env`` (layout, r_comm, dt); ``overrides`` are PaperParams
        fields (or pass ``params`` to use as is)."""
        if params is None:
            params = PaperParams.for_env(env, **overrides)
        elif overrides:
            raise ValueError("pass either params= or PaperParams keywords, not both")
        return cls(params, env.layout)

    # ------------------------------------------------------------------ Policy
    def reset(self, seed: int | None, n_agents: int) -> None:
        n = int_at_least("n_agents", n_agents, 0)
        self.n_agents = n
        self.rng = policy_rng(seed, RNG_STREAM)
        self._phase = np.full(n, int(Phase.DISPERSING), dtype=np.int64)
        self.samples_taken = np.zeros(n, dtype=np.int64)
        self.iterations = np.zeros(n, dtype=np.int64)
        self.credit_s = np.zeros(n)
        self.cbpt = CBPT(self.params.cbpt(), n)
        p = self.params
        self._walk_steps = steps_of(p.walk_period_s, p.dt_s)
        self._sample_steps = steps_of(p.sample_period_s, p.dt_s)
        self._t = 0  # control steps since reset
        self._walk_motion = np.full(n, int(Motion.STOP), dtype=np.int64)
        # what was heard since the last dispersion decision
        self._heard_acc = np.zeros(n, dtype=bool)
        self._d_acc = np.full(n, np.inf)
        self._dispersing_acc = np.zeros(n, dtype=bool)

    def act(self, observations: np.ndarray) -> np.ndarray:
        p, n = self.params, self.n_agents
        obs = check_observations(observations, n, self.layout.size)
        v = ObsView(obs, self._index, p.r_comm_mm)
        u = self.rng.random((n, 3))  # walk, turn side, distance slot: fixed-size every step
        s, z = v.light, v.estimate

        if p.distance_rule == "nearest":
            d = v.nearest_distance_mm()
        else:
            d = v.random_present_distance_mm(u[:, 2])
        heard_now = v.heard_any
        nb_dispersing = v.hears_signal(Signal.DISPERSING)
        nb_not_sharing = (v.nb_present & (v.nb_signal != Signal.SHARING)).any(axis=1)
        # the dispersion rule decides once per walk period on what was heard since the last
        # decision (with a period of one step: exactly this step's messages)
        self._heard_acc |= heard_now
        if p.distance_rule == "nearest":
            self._d_acc = np.where(heard_now, np.minimum(self._d_acc, d), self._d_acc)
        else:
            self._d_acc = np.where(heard_now, d, self._d_acc)
        self._dispersing_acc |= nb_dispersing
        decide = self._t % self._walk_steps == 0
        self._t += 1
        heard = self._heard_acc & decide
        close = heard & (self._d_acc < p.threshold_mm)
        far = heard & ~close
        dispersing_heard = self._dispersing_acc
        if decide:
            self._heard_acc = np.zeros(n, dtype=bool)
            self._d_acc = np.full(n, np.inf)
            self._dispersing_acc = np.zeros(n, dtype=bool)

        phase0 = self._phase
        phase = phase0.copy()
        motion = np.full(n, int(Motion.STOP), dtype=np.int64)
        update = np.full(n, int(Update.HOLD), dtype=np.int64)

        # --- dispersion rule (dispersing or waiting robots) ---
        dw = (phase0 == Phase.DISPERSING) | (phase0 == Phase.WAITING)
        move = dw & close
        phase[move] = Phase.DISPERSING
        self.samples_taken[move] = 0
        self.iterations[move] = 0
        if decide:
            self._walk_motion = np.where(move, random_walk(u[:, 0]), int(Motion.STOP))
        else:  # between decisions a walking robot keeps its motion
            move = (phase0 == Phase.DISPERSING) & (self._walk_motion != Motion.STOP)
        motion[move] = self._walk_motion[move]
        phase[dw & far & (phase0 == Phase.DISPERSING)] = Phase.WAITING
        start = dw & far & (phase0 == Phase.WAITING) & ~dispersing_heard
        if p.dispersion_only:
            start[:] = False
        phase[start] = np.where(self.samples_taken[start] < p.init_samples,
                                Phase.INIT_SAMPLES, Phase.CONSENSUS)
        pristine = (self.samples_taken == 0) & (self.iterations == 0)
        update[dw & ~start & pristine] = Update.SAMPLE_RESTART

        # --- a dispersing neighbour pauses averaging ---
        averaging0 = (phase0 == Phase.INIT_SAMPLES) | (phase0 == Phase.CONSENSUS)
        phase[averaging0 & nb_dispersing] = Phase.WAITING

        # --- initial samples ---
        init = phase == Phase.INIT_SAMPLES
        if self._sample_steps > 1:  # one sample per sample period
            init &= (self._t - 1) % self._sample_steps == 0
        update[init] = np.where(self.samples_taken[init] == 0, Update.SAMPLE_RESTART,
                                Update.SAMPLE_MEAN)
        self.samples_taken[init] += 1
        init_done = init & (self.samples_taken >= p.init_samples)
        phase[init_done] = Phase.CONSENSUS
        self.credit_s[init_done] = p.dt_s  # dt = 1 s: iterate, iterate, iterate, iterate, hold

        # --- consensus iterations ---
        cons = (phase == Phase.CONSENSUS) & ~init_done
        iterate = self._tick(cons)
        if p.weights == "paper":
            rule = np.full(n, int(Update.EQ1), dtype=np.int64)
        else:
            rule = np.where(self.iterations < p.firmware_mix_iterations, Update.FIRMWARE_MIX,
                            Update.NEIGHBOURS).astype(np.int64)
        update[iterate] = rule[iterate]
        self.iterations[iterate] += 1
        cons_done = cons & (self.iterations >= p.consensus_iterations)
        phase[cons_done] = Phase.PHOTOTAXIS
        self.cbpt.start(cons_done)
        self.credit_s[cons_done] = p.dt_s

        # --- phototaxis (robots that were already in it) ---
        photo = phase0 == Phase.PHOTOTAXIS
        photo_motion = self.cbpt.step(photo, s, z, u[:, 1])
        motion[photo] = photo_motion[photo]
        average = self._tick(photo) & ~nb_not_sharing
        update[average] = Update.NEIGHBOURS

        self._phase = phase
        signal = _PHASE_SIGNAL[phase]
        return np.stack([motion, update, signal], axis=1)

    # ------------------------------------------------------------------ helpers
    def _tick(self, robots: np.ndarray) -> np.ndarray:
        """Advance the iteration clock of ``robots``; which of them iterate this step."""
        p = self.params
        self.credit_s[robots] += p.dt_s
        due = robots & (self.credit_s >= p.consensus_period_s - 1e-9)
        self.credit_s[due] = np.minimum(self.credit_s[due] - p.consensus_period_s,
                                        p.consensus_period_s)
        return due

    @property
    def phase(self) -> np.ndarray:
        """Every robot's phase, ``(n_agents,)`` int64 (values of :class:`Phase`); a copy."""
        return self._phase.copy()

    def phase_counts(self) -> dict[str, int]:
        """How many robots are in each phase."""
        counts = np.bincount(self._phase, minlength=len(Phase))
        return {ph.name: int(counts[ph]) for ph in Phase}
