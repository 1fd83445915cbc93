"""The task, for all ``B`` swarms at once: observations, rewards, time limit, infos, metrics.

A :class:`Task` (like a VMAS scenario) owns one batched :class:`~kilo_env.core.SwarmSim` and
turns its state into what a learner sees, as arrays over swarms and robots:

============== =============== ==============================================================
observations   (B, N, D) f32   :func:`kilo_env.observation.build_observations`
rewards        (B, N) f64      ``reward="shared"``: the swarm's reward for every robot;
                               ``"local"``: each robot its own share (see ``kilo_env.reward``)
swarm_reward   (B,) f64        ``-sum_k w_k term_k`` of each swarm (the shares' sum)
terms          (B, T) f64      every unweighted reward term's swarm value this step
truncated      (B,) bool       the swarm reached ``max_cycles`` control steps
============== =============== ==============================================================

The env faces only convert: :class:`kilo_env.env.raw_env` (PettingZoo ParallelEnv, one swarm,
dicts keyed by agent) and :class:`kilo_env.vec_env.KiloVecEnv` (SB3 VecEnv, one slot per robot
of every swarm, auto-reset of finished swarms).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces

from kilo_env.actions import N_MOTIONS, N_UPDATES
from kilo_env.checks import is_int
from kilo_env.config import field_of
from kilo_env.core import SwarmSim
from kilo_env.env_config import EnvConfig
from kilo_env.fields import LIGHT_MAX
from kilo_env.measure import CONSENSUS_THRESHOLD, swarm_metrics
from kilo_env.metrics import track_below
from kilo_env.observation import ObservationLayout, build_observations
from kilo_env.reward import REWARD_TERMS, combine, reward_shares, swarm_values

__all__ = ["StepResult", "Task"]

_PRECISION = REWARD_TERMS.index("precision")  # the share sum is E_P / Var of the estimates


class StepResult(NamedTuple):
    """What :meth:`Task.step` returns (shapes in the module docstring); a named tuple, cheap
    to build every step."""

    observations: np.ndarray
    rewards: np.ndarray
    swarm_reward: np.ndarray
    terms: np.ndarray
    truncated: np.ndarray
    shares: dict[str, np.ndarray]
    """Unweighted per-robot shares ``(B, N)`` of every reward term."""
    z_gt: np.ndarray
    """``(B,)`` every swarm's ground truth after the step."""

    def reward_terms(self, swarm: int) -> dict[str, float]:
        """Every unweighted reward term's value for swarm ``swarm``, by name."""
        return dict(zip(REWARD_TERMS, self.terms[swarm].tolist(), strict=True))


class Task:
    """Collective estimation for ``n_swarms`` swarms of ``config.swarm.n_robots`` robots.

    ``config``: an :class:`~kilo_env.env_config.EnvConfig`; bad values raise ``ValueError``.
    """

    def __init__(self, config: EnvConfig, n_swarms: int = 1):
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
        if isinstance(n_swarms, bool) or not is_int(n_swarms) or n_swarms < 1:
            raise ValueError(f"n_swarms must be an integer >= 1, got {n_swarms!r}")
        self.config = config
        swarm = config.swarm
        self.n_swarms = int(n_swarms)
        self.n_robots = swarm.n_robots
        self.max_cycles = config.max_cycles
        self.sim = SwarmSim(swarm, n_swarms=self.n_swarms, max_neighbours=config.max_neighbours)
        self.layout = ObservationLayout(swarm.n_signals, config.max_neighbours)
        self.horizon_s = config.max_cycles * swarm.dt_s
        """Episode length in robot time [s] (the observation clock's scale)."""
        self.observation_space = self.layout.space()
        self.action_space = spaces.MultiDiscrete([N_MOTIONS, N_UPDATES, swarm.n_signals])
        self.weights = {t: w for t, w in config.reward_weights.items() if w != 0.0}
        """The non-zero reward weights."""
        self.term_sums = np.zeros((self.n_swarms, len(REWARD_TERMS)))
        """Episode sums ``(B, T)`` of every unweighted reward term (``REWARD_TERMS`` order)."""
        self.consensus_since_s = np.full(self.n_swarms, np.inf)
        """Per swarm: the paper's time to consensus so far, since when every change of E_P /
        Var over one control step has stayed below ``kilo_env.measure.CONSENSUS_THRESHOLD``
        (inf while the last change is not: not reached; ``metrics.time_to_consensus``)."""
        self.precision_below_since_s = np.full(self.n_swarms, np.inf)
        """Per swarm: since when E_P / Var itself has stayed below the threshold."""
        self._last_precision = np.full(self.n_swarms, np.nan)
        """E_P / Var of every swarm at its last reset or step (the change's start)."""
        self._last_time_s = np.zeros(self.n_swarms)
        """The time of ``_last_precision``."""
        self.last_shares: dict[str, np.ndarray] = {}
        """Unweighted per-robot shares ``(B, N)`` of every reward term at the last step."""
        self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        """Everything but the renderer (rebuilt at the next frame): ``copy.deepcopy`` and
        ``pickle`` of a task (and of the envs over it) keep the episode."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, swarms: np.ndarray | None = None,
              fields: Any = None) -> np.ndarray:
        """Start swarms ``swarms`` (default all) afresh (``seed`` reseeds the generators
        first); returns the observations ``(B, N, D)`` of every swarm. ``fields``: the field
        of their next episode (anything ``field=`` accepts, or one per swarm), else the
        config's field or a new draw of its distribution."""
        if seed is not None and (isinstance(seed, bool) or not is_int(seed)):
            raise ValueError(f"seed must be an integer or None, got {seed!r}")
        if fields is not None:
            fields = ([field_of(f) for f in fields] if isinstance(fields, list | tuple)
                      else field_of(fields))
        self.sim.reset(seed=None if seed is None else int(seed), swarms=swarms, fields=fields)
        which = slice(None) if swarms is None else swarms
        self.term_sums[which] = 0.0
        self.consensus_since_s[which] = np.inf
        self.precision_below_since_s[which] = np.inf
        precision = reward_shares(self.sim, ("precision",))["precision"].sum(axis=1)
        self._last_precision[which] = precision[which]
        self._last_time_s[which] = self.sim.time_s[which]
        return self.observations()

    def check_actions(self, actions: Any) -> np.ndarray:
        """``actions`` as int64 ``(B, N, 3)``, or ValueError naming what is wrong."""
        return self.sim.check_actions(actions)

    def step(self, actions: np.ndarray, *, validated: bool = False) -> StepResult:
        """Advance every swarm one control step. ``actions``: ``(B, N, 3)`` integers (motion,
        update, signal), checked unless ``validated`` (from :meth:`check_actions`)."""
        a = actions if validated else self.sim.check_actions(actions)
        with self.sim.atomic():  # a field that fails in the step or its truth: no step
            self.sim.step(a, validated=True)
            truth = self.sim.ground_truth()
            shares = reward_shares(self.sim, REWARD_TERMS, truth)
        self.last_shares = shares
        per_robot = combine(shares, self.weights)
        swarm_reward = per_robot.sum(axis=1)
        if self.config.reward == "shared":  # every robot the swarm's reward
            rewards = swarm_reward[:, None].repeat(self.n_robots, axis=1)
        else:
            rewards = per_robot
        terms = swarm_values(shares)
        self.term_sums += terms
        precision = terms[:, _PRECISION]  # E_P / Var of the estimates
        track_below(self.consensus_since_s, self._last_time_s,
                    np.abs(precision - self._last_precision), CONSENSUS_THRESHOLD)
        track_below(self.precision_below_since_s, self.sim.time_s, precision,
                    CONSENSUS_THRESHOLD)
        self._last_precision[:] = precision
        self._last_time_s[:] = self.sim.time_s
        return StepResult(self.observations(), rewards, swarm_reward, terms,
                          self.sim.steps >= self.max_cycles, shares, truth[0])

    def observations(self) -> np.ndarray:
        """Observations ``(B, N, D)`` float32 of every robot now."""
        return build_observations(self.sim, self.layout, self.horizon_s)

    def ground_truth(self) -> np.ndarray:
        """Every swarm's ground truth ``z_gt`` (its field's mean over the ROI) now, ``(B,)``."""
        return self.sim.ground_truth()[0]

    def episode_info(self, swarm: int) -> dict[str, Any]:
        """The end-of-episode info of swarm ``swarm``: its metrics now, the episode sums of
        every reward term and its index."""
        b = int(swarm)
        return {
            "episode_metrics": self._metrics(b),
            "episode_reward_terms": dict(zip(REWARD_TERMS, self.term_sums[b].tolist(),
                                             strict=True)),
            "swarm": b,
        }

    # ------------------------------------------------------------------ analysis
    def metrics(self, swarm: int = 0) -> dict[str, float]:
        """The paper's metrics of swarm ``swarm`` now (:func:`kilo_env.measure.swarm_metrics`)."""
        return self._metrics(self._swarm(swarm))

    def _metrics(self, b: int) -> dict[str, float]:
        return swarm_metrics(self.sim, b, self.consensus_since_s[b],
                             self.precision_below_since_s[b])

    def state(self, swarm: int = 0) -> np.ndarray:
        """Global state ``(6 N,)`` float32 of one swarm: per robot x / h, y / h, cos, sin of
        heading, estimate / 1023, light / 1023 (``h`` the ROI's half-width)."""
        b = self._swarm(swarm)
        return self._states(slice(b, b + 1))[0]

    def states(self) -> np.ndarray:
        """The :meth:`state` of every swarm, ``(B, 6 N)`` float32."""
        return self._states(slice(None))

    def _states(self, which: slice) -> np.ndarray:
        sim, h = self.sim, self.sim.field.roi_half_width_m
        pos, heading = sim.pos[which], sim.heading[which]
        st = np.empty((*heading.shape, 6), dtype=np.float32)  # each column cast once
        st[..., 0] = pos[..., 0] / h
        st[..., 1] = pos[..., 1] / h
        st[..., 2] = np.cos(heading)
        st[..., 3] = np.sin(heading)
        st[..., 4] = sim.estimate[which] / LIGHT_MAX
        st[..., 5] = sim.light[which] / LIGHT_MAX
        return st.reshape(st.shape[0], -1)

    def state_space(self) -> spaces.Box:
        """The Box of :meth:`state`."""
        n = self.n_robots
        low = np.tile(np.array([-np.inf, -np.inf, -1, -1, 0, 0], dtype=np.float32), n)
        high = np.tile(np.array([np.inf, np.inf, 1, 1, 1, 1], dtype=np.float32), n)
        return spaces.Box(low=low, high=high, dtype=np.float32)

    def frame(self, swarm: int = 0) -> np.ndarray:
        """An ``(S, S, 3)`` uint8 image of swarm ``swarm``: field, robots coloured by estimate,
        links, ROI."""
        b = self._swarm(swarm)
        if self._renderer is None:
            from kilo_env.rendering import Renderer

            cfg = self.config
            self._renderer = Renderer(self.sim.fields[b], size_px=cfg.render_size_px,
                                      extent_m=cfg.render_extent_m,
                                      roi_half_width_m=self.sim.field.roi_half_width_m,
                                      r_robot_m=cfg.swarm.radius_m)
        self._renderer.set_field(self.sim.fields[b])
        return self._renderer.frame(self.sim.pos[b], self.sim.estimate[b],
                                    links=self.sim.swarm_links(b), t_s=float(self.sim.time_s[b]))

    def close(self) -> None:
        self._renderer = None

    def _swarm(self, swarm: int) -> int:
        if isinstance(swarm, bool) or not is_int(swarm) or not 0 <= swarm < self.n_swarms:
            raise ValueError(f"swarm must be an integer in 0..{self.n_swarms - 1}, got {swarm!r}")
        return int(swarm)
