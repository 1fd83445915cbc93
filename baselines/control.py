"""The paper's control experiments and a random baseline, as decentralised policies.

- :class:`IndividualController` -- the individualistic control experiment: no communication
  (the neighbour slots are never read), a random walk without connectivity rule while
  averaging its own samples for ``t_sw`` samples, then CBPT towards its own estimate
  (``Update.HOLD``: the estimate is frozen). Signal: always 0.
- :class:`DiffusionController` -- the diffusion reference: a pure random walk forever.
  **Estimate choice**: it keeps a running mean of its own samples (``SAMPLE_RESTART`` on the
  first step, then ``SAMPLE_MEAN``), i.e. the individualistic exploration that never
  switches, so its information-domain metrics are meaningful. Signal: always 0.
- :class:`RandomPolicy` -- uniform over the MultiDiscrete action ``[4, 6, n_signals]``.
- :class:`ConstantLevelController` -- the memorising strategy: a random walk until the light
  reading is within ``tolerance`` of a fixed ``level``, one sample there
  (``SAMPLE_RESTART``), then ``STOP`` and ``HOLD`` for good. Its estimate is ~``level`` on
  any field that reaches it, whatever the field's mean: a test suite of fields with varied
  means (:mod:`kilo_env.baselines.experiments.suites`) must score it badly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kilo_env.actions import Motion, Update
from kilo_env.baselines.motion import CBPT, CBPTParams, random_walk
from kilo_env.baselines.obs import ObsView, SlotIndex
from kilo_env.baselines.policy import action_nvec, check_observations, policy_rng
from kilo_env.checks import int_at_least, number_above
from kilo_env.observation import ObservationLayout
from kilo_env.timing import steps_of

__all__ = ["ConstantLevelController", "DiffusionController", "IndividualController",
           "RandomPolicy"]


def _layout(layout: ObservationLayout | None) -> ObservationLayout:
    layout = ObservationLayout(4, 8) if layout is None else layout
    if not isinstance(layout, ObservationLayout):
        raise ValueError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
    return layout


def _n_agents(n_agents: Any) -> int:
    return int_at_least("n_agents", n_agents, 0)


class _RandomWalkSampler:
    """Random walk with a running mean of own samples; shared by the controllers below.

    ``dt_s``: the env's control step; ``walk_period_s``: a random-walk choice every this many
    seconds (the motion is kept in between) [FW: ~32 ticks, ~1 s]; ``sample_period_s``: one
    own sample every this many seconds (this project: 1 s). Both are whole steps of
    ``dt_s`` (:func:`kilo_env.timing.steps_of`); at ``dt_s = 1`` every step."""

    rng_stream = 0

    def __init__(self, layout: ObservationLayout | None, dt_s: float = 1.0,
                 walk_period_s: float = 1.0, sample_period_s: float = 1.0):
        self.layout = _layout(layout)
        self._index = SlotIndex.of(self.layout)
        self.dt_s = number_above("dt_s", dt_s, 0)
        self._walk_steps = steps_of(number_above("walk_period_s", walk_period_s, 0), self.dt_s)
        self._sample_steps = steps_of(number_above("sample_period_s", sample_period_s, 0),
                                      self.dt_s)
        self.reset(None, 0)

    def reset(self, seed: int | None, n_agents: int) -> None:
        self.n_agents = _n_agents(n_agents)
        self.rng = policy_rng(seed, self.rng_stream)
        self.samples_taken = np.zeros(self.n_agents, dtype=np.int64)
        self._t = 0
        self._walk_motion = np.full(self.n_agents, int(Motion.STOP), dtype=np.int64)

    def _tick(self) -> tuple[bool, bool]:
        """``(walk decision due, sample due)`` this step; advances the step counter."""
        t = self._t
        self._t += 1
        return t % self._walk_steps == 0, t % self._sample_steps == 0

    def _walk(self, u: np.ndarray, decide: bool) -> np.ndarray:
        """The random-walk motions (a new choice from ``u`` when ``decide``, else kept)."""
        if decide:
            self._walk_motion = random_walk(u)
        return self._walk_motion.copy()

    def _view(self, observations: np.ndarray) -> ObsView:
        obs = check_observations(observations, self.n_agents, self.layout.size)
        # r_comm is irrelevant: no neighbour slot is read.
        return ObsView(obs, self._index, 1.0)

    def _sample_update(self, robots: np.ndarray) -> np.ndarray:
        update = np.where(self.samples_taken == 0, Update.SAMPLE_RESTART, Update.SAMPLE_MEAN)
        self.samples_taken[robots] += 1
        return update.astype(np.int64)


class IndividualController(_RandomWalkSampler):
    """The individualistic control experiment (see the module docstring).

    Args:
        t_sw: own samples (= steps) of the exploring random walk [paper: 20, 80, 170].
        cbpt: CBPT parameters (the paper's defaults).
        layout: the env's observation layout (default: the env's default layout).
    """

    rng_stream = 2

    def __init__(self, t_sw: int = 80, cbpt: CBPTParams | None = None,
                 layout: ObservationLayout | None = None, dt_s: float = 1.0,
                 walk_period_s: float = 1.0, sample_period_s: float = 1.0):
        int_at_least("t_sw", t_sw, 0)
        self.t_sw = int(t_sw)
        dt = number_above("dt_s", dt_s, 0)
        self.cbpt_params = CBPTParams(dt_s=dt) if cbpt is None else cbpt
        if not isinstance(self.cbpt_params, CBPTParams):
            raise ValueError(f"cbpt must be a CBPTParams, got {type(cbpt).__name__}")
        if self.cbpt_params.dt_s != dt:
            raise ValueError(f"cbpt.dt_s ({self.cbpt_params.dt_s}) must equal dt_s ({dt})")
        super().__init__(layout, dt, walk_period_s, sample_period_s)

    def reset(self, seed: int | None, n_agents: int) -> None:
        super().reset(seed, n_agents)
        self.cbpt = CBPT(self.cbpt_params, self.n_agents)

    @property
    def exploring(self) -> np.ndarray:
        """Which robots are still exploring (a copy)."""
        return self.samples_taken < self.t_sw

    def act(self, observations: np.ndarray) -> np.ndarray:
        v = self._view(observations)
        n = self.n_agents
        u = self.rng.random((n, 2))  # walk, turn side
        decide, sample = self._tick()
        explore = self.samples_taken < self.t_sw
        take = explore & sample
        update = np.where(take, self._sample_update(take), Update.HOLD).astype(np.int64)
        motion = self._walk(u[:, 0], decide)
        exploit = ~explore
        motion[exploit] = self.cbpt.step(exploit, v.light, v.estimate, u[:, 1])[exploit]
        return np.stack([motion, update, np.zeros(n, dtype=np.int64)], axis=1)


class DiffusionController(_RandomWalkSampler):
    """Pure random walk (FORWARD 1/2, LEFT 1/4, RIGHT 1/4), no connectivity rule; the estimate
    is a running mean of own samples (see the module docstring)."""

    rng_stream = 3

    def __init__(self, layout: ObservationLayout | None = None, dt_s: float = 1.0,
                 walk_period_s: float = 1.0, sample_period_s: float = 1.0):
        super().__init__(layout, dt_s, walk_period_s, sample_period_s)

    def act(self, observations: np.ndarray) -> np.ndarray:
        self._view(observations)  # validates the shape
        n = self.n_agents
        u = self.rng.random(n)
        decide, sample = self._tick()
        take = np.full(n, sample)
        update = np.where(take, self._sample_update(take), Update.HOLD).astype(np.int64)
        return np.stack([self._walk(u, decide), update, np.zeros(n, dtype=np.int64)], axis=1)


class RandomPolicy:
    """Uniformly random actions over ``MultiDiscrete([4, 6, n_signals])``."""

    def __init__(self, layout: ObservationLayout | None = None):
        self.layout = _layout(layout)
        self.nvec = action_nvec(self.layout)
        self.reset(None, 0)

    def reset(self, seed: int | None, n_agents: int) -> None:
        self.n_agents = _n_agents(n_agents)
        self.rng = policy_rng(seed, 4)

    def act(self, observations: np.ndarray) -> np.ndarray:
        check_observations(observations, self.n_agents, self.layout.size)
        return self.rng.integers(0, self.nvec, size=(self.n_agents, 3), dtype=np.int64)


class ConstantLevelController(_RandomWalkSampler):
    """The memorising strategy (see the module docstring).

    Args:
        level: the light level to look for [sensor units, 0..1023].
        tolerance: a reading within this of ``level`` counts as found [sensor units].
        layout: the env's observation layout (default: the env's default layout).

    Until a robot has found the level it random-walks and holds its estimate; at the first
    reading with ``|light - level| <= tolerance`` it takes that sample (``SAMPLE_RESTART``)
    and from then on stops (``Motion.STOP``, ``Update.HOLD``). Signal: always 0.
    """

    rng_stream = 5

    def __init__(self, level: float = 500.0, tolerance: float = 25.0,
                 layout: ObservationLayout | None = None, dt_s: float = 1.0,
                 walk_period_s: float = 1.0):
        for name, value, low in (("level", level, 0.0), ("tolerance", tolerance, 0.0)):
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not np.isfinite(value) or value < low:
                raise ValueError(f"{name} must be a finite number >= {low:g}, got {value!r}")
        self.level = float(level)
        self.tolerance = float(tolerance)
        super().__init__(layout, dt_s, walk_period_s)

    def reset(self, seed: int | None, n_agents: int) -> None:
        super().reset(seed, n_agents)
        self.found = np.zeros(self.n_agents, dtype=bool)

    def act(self, observations: np.ndarray) -> np.ndarray:
        v = self._view(observations)
        n = self.n_agents
        decide, _ = self._tick()
        motion = self._walk(self.rng.random(n), decide)
        hit = ~self.found & (np.abs(v.light - self.level) <= self.tolerance)
        update = np.where(hit, Update.SAMPLE_RESTART, Update.HOLD).astype(np.int64)
        self.found |= hit
        motion[self.found] = Motion.STOP
        return np.stack([motion, update, np.zeros(n, dtype=np.int64)], axis=1)
