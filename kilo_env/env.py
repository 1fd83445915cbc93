"""The PettingZoo ParallelEnv: one swarm of Kilobots estimating the mean of a light field.

N Kilobots start in a dense patch near the centre of an unbounded plane. Each must help the
swarm agree on the mean of the light field over the 0.9 m x 0.9 m region of interest (ROI)
and gather on the contour line where the light equals that mean -- the task of Raoufi,
Romanczuk & Hamann (ICRA 2023). A robot senses only its light, the messages of neighbours it
hears within ``r_comm_m`` (their estimate, their signal, a noisy distance) and its own state.

==================== ========================================================================
Agents               ``kilobot_0 .. kilobot_{N-1}``, identical spaces (one policy can be shared)
Action               ``MultiDiscrete([4, 6, n_signals])``: motion (STOP, FORWARD, LEFT, RIGHT),
                     estimate update (HOLD, SAMPLE_RESTART, SAMPLE_MEAN, EQ1, NEIGHBOURS,
                     FIRMWARE_MIX; see ``kilo_env.actions.Update``), signal symbol
Observation          ``Box(float32, (5 + 10 + S + K (3 + S),))``, normalised; slots below
Reward               ``-sum_k w_k term_k`` of dimensionless error terms (``kilo_env.reward``):
                     ``reward="shared"`` gives every robot the swarm's value, ``"local"`` each
                     robot its own share (the shares sum to the swarm's value)
Start state          hexagonal patch (40 mm spacing) near the origin, random rotation, jitter
                     and headings; estimates = first light reading
Episode end          no termination; truncation after ``max_cycles`` control steps
State                ``Box((6 N,))``: per robot x / 0.45 m, y / 0.45 m, cos, sin of heading,
                     estimate / 1023, light / 1023 (for centralised critics)
==================== ========================================================================

Observation slots (``S = n_signals`` = 4, ``K = max_neighbours`` = 8 by default):

========================= ====== =========================================================
slot                      size   value
========================= ====== =========================================================
light                     1      light reading / 1023
light_change              1      (reading - previous reading) / 1023, in [-1, 1]
estimate                  1      own estimate / 1023
clock                     1      robot time / (max_cycles * dt_s), in [0, 1]
heard                     1      neighbours heard last step / K, clipped to 1
last_motion               4      one-hot of the last motion primitive
last_update               6      one-hot of the last estimate-update rule
last_signal               S      one-hot of the last signal sent
neighbour k (x K)         3 + S  present (0/1), distance estimate / r_comm (<= 1.5),
                                 neighbour estimate / 1023, one-hot of its signal;
                                 nearest first, zero-padded
========================= ====== =========================================================

``infos[agent]["reward_terms"]`` holds every reward term's swarm value (unweighted) and
``infos[agent]["reward_swarm"]`` the swarm's total reward. ``env.metrics()`` returns the
paper's metrics of the true state; ``env.positions``, ``env.headings`` and ``env.estimates``
are read-only copies of it, for analysis only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo import ParallelEnv

from kilo_env.actions import N_MOTIONS, N_UPDATES
from kilo_env.config import REWARD_TERMS, EnvConfig, resolve_env_config
from kilo_env.core import SwarmSim
from kilo_env.fields import LIGHT_MAX
from kilo_env.measure import swarm_metrics
from kilo_env.observation import ObservationLayout, build_observations
from kilo_env.reward import combine, reward_shares

AGENT_PREFIX = "kilobot_"


class raw_env(ParallelEnv, EzPickle):  # noqa: N801 - PettingZoo's naming convention
    """Kilobot collective estimation as a PettingZoo ParallelEnv (see the module docstring).

    Keywords: any field of :class:`kilo_env.config.EnvConfig` or
    :class:`kilo_env.config.SwarmConfig` (``n_robots``, ``field``, ``max_cycles``, ``dt_s``,
    ``r_comm_m``, ``reward``, ``reward_weights``, ``render_mode``, ...), or ``config=`` an
    EnvConfig. Every value is validated; a bad one raises ``ValueError``.
    """

    metadata = {
        "name": "kilo_env_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, config: EnvConfig | None = None, **kwargs: Any):
        EzPickle.__init__(self, config, **kwargs)
        config = resolve_env_config(config, kwargs)
        self.config = config
        self.render_mode = config.render_mode
        swarm = config.swarm
        self.sim = SwarmSim(swarm, n_swarms=1, max_neighbours=config.max_neighbours)
        self.layout = ObservationLayout(swarm.n_signals, config.max_neighbours)
        self.horizon_s = config.max_cycles * swarm.dt_s
        self.possible_agents = [f"{AGENT_PREFIX}{i}" for i in range(swarm.n_robots)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._all_agents = frozenset(self.possible_agents)
        self.agents: list[str] = []
        obs_space = self.layout.space()
        act_space = spaces.MultiDiscrete([N_MOTIONS, N_UPDATES, swarm.n_signals])
        self.observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, act_space)
        n = swarm.n_robots
        low = np.tile(np.array([-np.inf, -np.inf, -1, -1, 0, 0], dtype=np.float32), n)
        high = np.tile(np.array([np.inf, np.inf, 1, 1, 1, 1], dtype=np.float32), n)
        self.state_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self._renderer = None
        self._window = None
        self._has_reset = False

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.MultiDiscrete:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a new episode; ``seed`` makes it reproducible. ``options`` is accepted for
        API compatibility and currently unused."""
        if seed is not None and not isinstance(seed, int | np.integer):
            raise ValueError(f"seed must be an integer or None, got {seed!r}")
        self.sim.reset(seed=None if seed is None else int(seed))
        self.agents = list(self.possible_agents)
        self._has_reset = True
        obs = self._observations()
        infos = {a: {} for a in self.agents}
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(self, actions: dict[str, Any]):
        """Advance one control step. ``actions`` maps every live agent to 3 integers."""
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over (all agents truncated); call reset()")
        batch = self._actions_to_array(actions)  # checked by sim.check_actions
        self.sim._step_checked(batch)
        shares = reward_shares(self.sim, REWARD_TERMS)
        per_robot = combine(shares, self.config.reward_weights)[0]
        swarm_reward = float(per_robot.sum())
        if self.config.reward == "shared":
            rewards = dict.fromkeys(self.agents, swarm_reward)
        else:
            rewards = dict(zip(self.agents, per_robot.tolist(), strict=True))
        sums = np.stack([share[0] for share in shares.values()]).sum(axis=-1)  # = share[0].sum()
        terms = dict(zip(shares, sums.tolist(), strict=True))
        info = {"reward_terms": terms, "reward_swarm": swarm_reward}
        infos = {a: info for a in self.agents}
        obs = self._observations()
        done = int(self.sim.steps[0]) >= self.config.max_cycles
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, done)
        if done:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _actions_to_array(self, actions: dict[str, Any]) -> np.ndarray:
        if (type(actions) is dict and len(actions) == len(self.agents)
                and len(self.agents) == len(self._all_agents)
                and actions.keys() == self._all_agents):
            # the common case: every agent alive and given an action; one array, checked once
            try:
                batch = np.asarray([actions[a] for a in self.agents])
            except (ValueError, TypeError):
                batch = None
            if batch is not None and batch.shape == (len(self.agents), 3):
                try:
                    return self.sim.check_actions(batch[None])
                except ValueError as err:
                    raise ValueError(f"invalid action: {err}") from None
        return self._actions_to_array_checked(actions)

    def _actions_to_array_checked(self, actions: dict[str, Any]) -> np.ndarray:
        if not isinstance(actions, dict):
            raise ValueError(
                f"actions must be a dict agent -> action, got {type(actions).__name__}"
            )
        unknown = [a for a in actions if a not in self._index or a not in self.agents]
        if unknown:
            raise ValueError(f"actions for unknown or inactive agents: {unknown[:5]}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for {len(missing)} agent(s), e.g. {missing[:5]}")
        rows = []
        for agent in self.agents:
            a = np.asarray(actions[agent])
            if a.shape != (3,):
                raise ValueError(f"action of {agent} must have shape (3,), got {a.shape}")
            rows.append(a)
        try:
            return self.sim.check_actions(np.stack(rows)[None])
        except ValueError as err:
            raise ValueError(f"invalid action: {err}") from None

    def _observations(self) -> dict[str, np.ndarray]:
        obs = build_observations(self.sim, self.layout, self.horizon_s)[0]
        return dict(zip(self.agents, obs, strict=True))

    def state(self) -> np.ndarray:
        """Global state ``(6 N,)`` float32 for centralised critics (see module docstring)."""
        sim, h = self.sim, self.sim.field.roi_half_width_m
        st = np.stack(
            [sim.pos[0, :, 0] / h, sim.pos[0, :, 1] / h, np.cos(sim.heading[0]),
             np.sin(sim.heading[0]), sim.estimate[0] / LIGHT_MAX, sim.light[0] / LIGHT_MAX],
            axis=-1,
        )
        return st.astype(np.float32).reshape(-1)

    # ------------------------------------------------------------------ analysis
    def metrics(self) -> dict[str, float]:
        """The paper's metrics of the current true state (see ``kilo_env.measure``)."""
        if not self._has_reset:
            raise RuntimeError("call reset() before metrics()")
        return swarm_metrics(self.sim, 0)

    @property
    def positions(self) -> np.ndarray:
        """True positions ``(N, 2)`` [m] (a copy; never part of an observation)."""
        return self.sim.pos[0].copy()

    @property
    def headings(self) -> np.ndarray:
        """True headings ``(N,)`` [rad] (a copy)."""
        return self.sim.heading[0].copy()

    @property
    def estimates(self) -> np.ndarray:
        """On-board estimates ``(N,)`` [sensor units] (a copy)."""
        return self.sim.estimate[0].copy()

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an image of field, robots (coloured by estimate), links and ROI;
        ``"human"``: the same in a window (a warning, not a crash, on a headless machine)."""
        if self.render_mode is None:
            import warnings

            warnings.warn("render() called without a render_mode; pass render_mode=...",
                          stacklevel=2)
            return None
        frame = self._frame()
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            from kilo_env.rendering import HumanWindow

            self._window = HumanWindow(title=self.metadata["name"])
        self._window.show(frame)
        return None

    def _frame(self) -> np.ndarray:
        if self._renderer is None:
            from kilo_env.rendering import Renderer

            cfg = self.config
            self._renderer = Renderer(
                self.sim.field,
                size_px=cfg.render_size_px,
                extent_m=cfg.render_extent_m,
                roi_half_width_m=self.sim.field.roi_half_width_m,
                r_robot_m=cfg.swarm.radius_m,
            )
        links = self.sim.swarm_links(0)
        return self._renderer.frame(
            self.sim.pos[0], self.sim.estimate[0], links=links, t_s=float(self.sim.time_s[0])
        )

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None
