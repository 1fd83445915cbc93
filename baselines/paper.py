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

A robot past dispersion (``INIT_SAMPLES``, ``CONSENSUS``; with ``phototaxis_pauses`` also
``PHOTOTAXIS``) that hears a dispersing neighbour goes back to WAITING and holds its estimate.
With ``reentry_restarts`` (firmware) it measures afresh when it starts consensus again (new
samples, iteration count from 0); without (text) it resumes where it stopped, unless the
distance rule makes it move. While dispersing or waiting before any consensus, a robot's
estimate tracks its latest sample (``SAMPLE_RESTART``), so the estimate it broadcasts is a
fresh local reading rather than its reading at the start position.

Consensus: ``init_samples`` samples averaged where the robot stands (``SAMPLE_RESTART`` then
``SAMPLE_MEAN``; every sample instant ``sample_period_s`` within a control step counts, one
env reading per step: the firmware's 20 back-to-back samples take one step at ``dt_s = 1``),
a pause of ``init_pause_s``, then ``consensus_iterations`` averaging iterations:
``Update.EQ1`` (the paper's Eq. 1, ``weights="paper"``) or ``FIRMWARE_MIX`` for
``firmware_mix_iterations`` then ``NEIGHBOURS`` (``weights="firmware"``). One iteration per
``consensus_period_s`` of robot time (firmware: 40 ticks ~ 1.25 s), realised with a per-robot
time credit: with ``dt_s = 1`` a robot iterates on 4 of every 5 steps (``HOLD`` on the
fifth), so 100 iterations take 125 s as on the robots. Each iteration averages what the
robot heard since its last one (the env's inbox, :mod:`kilo_env.inbox`).

Phototaxis: CBPT (:class:`kilo_env.baselines.motion.CBPT`, durations in seconds) towards the
robot's own estimate, which keeps being averaged with ``Update.NEIGHBOURS`` on the same
iteration schedule -- except on steps when a heard neighbour does not signal *sharing* (its
estimate is not a consensus value), when the robot holds.

``dispersion_only=True`` (the paper's Fig. 3 experiment): firmware, a robot that would start
consensus stops and holds there (until a dispersing neighbour sends it back); text, a
waiting robot never starts consensus, so the dispersion rule runs for the whole episode.

``variant`` (:data:`VARIANTS`) picks the defaults of every field that differs between the
firmware the robots ran and the paper's text (:data:`VARIANT_DEFAULTS`; ``docs/FIDELITY.md``).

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

__all__ = ["DISTANCE_RULES", "VARIANTS", "VARIANT_DEFAULTS", "WEIGHTS", "PaperController",
           "PaperParams", "Phase", "Signal"]

DISTANCE_RULES = ("nearest", "last")
RNG_STREAM = 1
WEIGHTS = ("paper", "firmware")
VARIANTS = ("firmware", "text")
"""``PaperParams.variant``: what the robots ran (the authors' firmware [FW]) or the paper's
text; ``docs/FIDELITY.md`` lists every difference."""

VARIANT_DEFAULTS: dict[str, dict[str, Any]] = {
    "firmware": {
        "distance_rule": "last", "sample_period_s": 0.05, "init_pause_s": 1.6,
        "weights": "firmware", "reentry_restarts": True, "phototaxis_pauses": True,
        "forward_after_turn_s": 0.45, "lost_s": 12.3, "decision_period_s": 0.3,
        "stop_hold_s": 2.6, "rise_tolerance": 1.0, "unchanged_resets": False,
    },
    "text": {
        "distance_rule": "nearest", "sample_period_s": 1.0, "init_pause_s": 0.0,
        "weights": "paper", "reentry_restarts": False, "phototaxis_pauses": False,
        "forward_after_turn_s": 0.2, "lost_s": 8.0, "decision_period_s": 1.0,
        "stop_hold_s": 1.0, "rise_tolerance": 0.0, "unchanged_resets": True,
    },
}
"""The fields whose default depends on the variant (``None`` in :class:`PaperParams` means
"the variant's value"); the one place they are written."""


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
    """Parameters of :class:`PaperController`. ``variant="firmware"`` (the default) is what
    the robots ran [FW]; ``variant="text"`` the paper's description. A field left ``None``
    takes its variant's value (:data:`VARIANT_DEFAULTS`); any field can be set explicitly.
    The averaging weights (alpha, memories) belong to the env's config."""

    variant: str = "firmware"
    """``"firmware"`` or ``"text"`` (:data:`VARIANTS`)."""
    threshold_mm: float = 60.0
    """Dispersion distance threshold [mm] [FW: 60]."""
    distance_rule: str | None = None
    """``"nearest"`` (text: the nearest neighbour heard in the walk period) or ``"last"``
    (firmware: the last message heard; here a uniformly chosen neighbour of the latest step
    with messages, since messages within a step arrive in random order)."""
    r_comm_mm: float = 100.0
    """The env's ``r_comm_m`` in mm: the observation's distances are divided by it."""
    dt_s: float = 1.0
    """The env's control step [s]: every duration below is converted to steps of it
    (:func:`kilo_env.timing.steps_of`)."""
    walk_period_s: float = 1.0
    """How often the dispersion rule decides [s] [FW: about every 32 ticks, ~1 s]; between
    decisions a walking robot keeps its motion, and a decision uses what was heard since the
    last one."""
    init_samples: int = 20
    """Own samples averaged to initialise the estimate [FW: 20]."""
    sample_period_s: float | None = None
    """Time between those samples [s] (firmware: 0.05, back to back, ~1 s in all; text: 1, one
    per second). Samples due within one control step are one reading of the env."""
    init_pause_s: float | None = None
    """Pause between the last initial sample and the first iteration [s] (firmware: 1.6, its
    waits after measuring; text: 0)."""
    consensus_iterations: int = 100
    """Averaging iterations before phototaxis [paper: t_comm = 100]."""
    consensus_period_s: float = 1.25
    """Robot time per averaging iteration [s] [FW: 40 ticks]."""
    weights: str | None = None
    """``"paper"``: Eq. 1 (``Update.EQ1``); ``"firmware"``: ``FIRMWARE_MIX`` (memory 0.01,
    neighbours 0.6, own sample 0.39) then ``NEIGHBOURS`` (memory 0.01, neighbours 0.99)."""
    firmware_mix_iterations: int = 19
    """Iterations of ``FIRMWARE_MIX`` before ``NEIGHBOURS`` with ``weights="firmware"`` [FW:
    its iteration counter starts at 1 and switches at 20]."""
    reentry_restarts: bool | None = None
    """Whether a robot sent back to waiting restarts its samples and iterations when it
    starts consensus again (firmware: yes, it measures afresh; text: it resumes)."""
    phototaxis_pauses: bool | None = None
    """Whether a dispersing neighbour sends a robot in phototaxis back to waiting too
    (firmware: yes, any robot past dispersion does; text: phototaxis is never interrupted)."""
    stop_band: float = 50.0
    """CBPT: stop while ``|light - estimate| <`` this [sensor units] [FW: 50]."""
    change_threshold: float = 20.0
    """CBPT: light change that counts as a change [sensor units] [FW: 20]."""
    turn_s: float = 2.0
    """CBPT: every turn [s] [FW: ~2 s]."""
    forward_after_turn_s: float | None = None
    """CBPT: forward motion after the turn made because the error rose [s] (firmware: 0.45;
    text: 0.2)."""
    lost_s: float | None = None
    """CBPT: unchanged-light forward motion before a random turn [s] (firmware: 12.3, 41
    decisions of ~0.3 s; text: 8, 40 forward bursts of 200 ms)."""
    decision_period_s: float | None = None
    """CBPT: time between decisions while moving [s] (firmware: 0.3; text: 1)."""
    stop_hold_s: float | None = None
    """CBPT: a robot in the stop band decides again after this [s] (firmware: 2.6; text: 1)."""
    rise_tolerance: float | None = None
    """CBPT: the error must rise by more than this for a turn [sensor units] (firmware: 1;
    text: 0)."""
    unchanged_resets: bool | None = None
    """CBPT: a light change restarts the unchanged count (firmware: no; text: yes)."""
    p_turn_right: float = 180.0 / 256.0
    """CBPT: probability that the random turn goes right [FW: 180/256]."""
    dispersion_only: bool = False
    """Only disperse (the paper's Fig. 3 experiment). Firmware: a robot that would start
    consensus stops there and holds, until a dispersing neighbour sends it back to waiting;
    text: a waiting robot never starts consensus, so the dispersion rule runs for the whole
    episode."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        for name, value in VARIANT_DEFAULTS[self.variant].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        for name in ("threshold_mm", "r_comm_mm", "dt_s", "consensus_period_s",
                     "walk_period_s", "sample_period_s"):
            number_above(name, getattr(self, name), 0)
        number_at_least("init_pause_s", self.init_pause_s, 0)
        if self.distance_rule not in DISTANCE_RULES:
            raise ValueError(f"distance_rule must be one of {DISTANCE_RULES}, "
                             f"got {self.distance_rule!r}")
        if self.weights not in WEIGHTS:
            raise ValueError(f"weights must be one of {WEIGHTS}, got {self.weights!r}")
        int_at_least("init_samples", self.init_samples, 1)
        int_at_least("consensus_iterations", self.consensus_iterations, 0)
        int_at_least("firmware_mix_iterations", self.firmware_mix_iterations, 0)
        number_at_least("stop_band", self.stop_band, 0)
        for name in ("dispersion_only", "reentry_restarts", "phototaxis_pauses"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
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
            decision_period_s=self.decision_period_s,
            stop_hold_s=self.stop_hold_s,
            rise_tolerance=self.rise_tolerance,
            unchanged_resets=self.unchanged_resets,
            dt_s=self.dt_s,
        )

    @classmethod
    def for_env(cls, env: Any, **overrides: Any) -> PaperParams:
        """Parameters with ``r_comm_mm`` and ``dt_s`` taken from a kilo_env env."""
        unknown = sorted(set(overrides) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"not a PaperParams field: {', '.join(unknown)}; allowed: "
                             f"{', '.join(f.name for f in fields(cls))}")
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
        self.sampling_s = np.zeros(n)  # time spent taking the initial samples
        self.iterations = np.zeros(n, dtype=np.int64)
        self.credit_s = np.zeros(n)
        self.started = np.zeros(n, dtype=bool)  # has started consensus at least once
        self.reentries = np.zeros(n, dtype=np.int64)  # sent back to waiting after starting
        self.cbpt = CBPT(self.params.cbpt(), n)
        p = self.params
        self._walk_steps = steps_of(p.walk_period_s, p.dt_s)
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
        self._restart_consensus(move)
        if decide:
            self._walk_motion = np.where(move, random_walk(u[:, 0]), int(Motion.STOP))
        else:  # between decisions a walking robot keeps its motion
            move = (phase0 == Phase.DISPERSING) & (self._walk_motion != Motion.STOP)
        motion[move] = self._walk_motion[move]
        phase[dw & far & (phase0 == Phase.DISPERSING)] = Phase.WAITING
        start = dw & far & (phase0 == Phase.WAITING) & ~dispersing_heard
        frozen_start = np.zeros(n, dtype=bool)
        if p.dispersion_only:
            if p.variant == "firmware":  # it stops in consensus and holds
                frozen_start = start
            start = np.zeros(n, dtype=bool)
        phase[frozen_start] = Phase.CONSENSUS
        self.started |= start | frozen_start
        phase[start] = np.where(self.samples_taken[start] < p.init_samples,
                                Phase.INIT_SAMPLES, Phase.CONSENSUS)
        pristine = (self.samples_taken == 0) & (self.iterations == 0)
        if p.reentry_restarts:  # a robot that re-enters holds its estimate until it measures
            pristine &= ~self.started
        update[dw & ~start & pristine] = Update.SAMPLE_RESTART

        # --- a dispersing neighbour sends a robot past dispersion back to waiting ---
        past = (phase0 == Phase.INIT_SAMPLES) | (phase0 == Phase.CONSENSUS)
        if p.phototaxis_pauses:
            past |= phase0 == Phase.PHOTOTAXIS
        back = past & nb_dispersing
        phase[back] = Phase.WAITING
        self.reentries[back] += 1
        if p.reentry_restarts:
            self._restart_consensus(back)

        # --- initial samples: every sample instant within the step, one reading ---
        init = phase == Phase.INIT_SAMPLES
        self.sampling_s[init] += p.dt_s
        due = np.minimum(np.ceil(self.sampling_s / p.sample_period_s - 1e-9), p.init_samples
                         ).astype(np.int64)
        take = init & (due > self.samples_taken)
        update[take] = np.where(self.samples_taken[take] == 0, Update.SAMPLE_RESTART,
                                Update.SAMPLE_MEAN)
        self.samples_taken[take] = due[take]
        init_done = init & (self.samples_taken >= p.init_samples)
        phase[init_done] = Phase.CONSENSUS
        # the first iteration comes init_pause_s after the sampling step (0: the next step
        # if the step is long enough, dt = 1 s: iterate, iterate, iterate, iterate, hold)
        self.credit_s[init_done] = (p.consensus_period_s - p.init_pause_s
                                    if p.init_pause_s > 0 else p.dt_s)

        # --- consensus iterations ---
        cons = (phase == Phase.CONSENSUS) & ~init_done
        if p.dispersion_only:  # the firmware's frozen robots hold
            cons[:] = False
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

        # --- phototaxis (robots that were already in it and stay) ---
        photo = (phase0 == Phase.PHOTOTAXIS) & (phase == Phase.PHOTOTAXIS)
        photo_motion = self.cbpt.step(photo, s, z, u[:, 1])
        motion[photo] = photo_motion[photo]
        average = self._tick(photo) & ~nb_not_sharing
        update[average] = Update.NEIGHBOURS

        self._phase = phase
        signal = _PHASE_SIGNAL[phase]
        return np.stack([motion, update, signal], axis=1)

    def _restart_consensus(self, robots: np.ndarray) -> None:
        """Forget the samples and iterations of ``robots``: consensus starts afresh."""
        self.samples_taken[robots] = 0
        self.sampling_s[robots] = 0.0
        self.iterations[robots] = 0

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
