"""A stable-baselines3 ``VecEnv`` in which every robot of every swarm is one env slot.

:class:`KiloVecEnv` drives one batched :class:`~kilo_env.core.SwarmSim` of ``n_swarms`` swarms
of ``n_robots`` robots directly: ``num_envs = n_swarms * n_robots`` slots, slot
``b * n_robots + i`` being robot ``i`` of swarm ``b``. A single policy acting on all slots is
a *shared* decentralised policy: each robot decides from its own observation row only.
All swarms advance in one ``SwarmSim.step`` call; nothing loops over robots in Python.

SB3's VecEnv rules, as :class:`~stable_baselines3.common.vec_env.DummyVecEnv` follows them:

- ``reset()`` starts every swarm; it uses the seed given to :meth:`seed` (``PPO(seed=...)``
  calls it), then forgets it; ``reset_infos`` holds one (empty) dict per slot;
- ``step()`` returns ``obs (num_envs, D) float32, rewards (num_envs,) float32,
  dones (num_envs,) bool, infos (list of num_envs dicts)``;
- an episode ends only by the time limit (``max_cycles`` control steps; there are no real
  terminations), so every finished slot has ``infos[i]["TimeLimit.truncated"] = True`` and
  ``infos[i]["terminal_observation"]`` (the last observation of the old episode); the swarm is
  reset at once (``SwarmSim.reset(swarms=...)``, the others untouched) and the returned
  observation is the new episode's first one;
- in the infos of a finished slot, ``"episode_metrics"`` holds the paper's metrics of the
  finished swarm (:func:`kilo_env.measure.swarm_metrics`: final errors, giant component,
  robots in the ROI, coverage, ...), ``"episode_reward_terms"`` the episode sums of every
  unweighted reward term of the swarm, and ``"swarm"`` the swarm's index;
- ``render()`` is an ``rgb_array`` frame of swarm 0;
- the slots share one simulator, so ``get_attr`` / ``set_attr`` / ``env_method`` act on this
  object (one result per requested slot) and ``env_is_wrapped`` is False for every slot.

Rewards follow the ParallelEnv: ``reward="shared"`` gives every robot its swarm's reward,
``"local"`` each robot its own share (see :mod:`kilo_env.reward`).

>>> from stable_baselines3 import PPO
>>> venv = KiloVecEnv(n_swarms=4, n_robots=10, max_cycles=200)
>>> model = PPO("MlpPolicy", venv, seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from kilo_env.actions import N_MOTIONS, N_UPDATES
from kilo_env.config import REWARD_TERMS, EnvConfig, resolve_env_config
from kilo_env.core import SwarmSim
from kilo_env.measure import swarm_metrics
from kilo_env.observation import ObservationLayout, build_observations
from kilo_env.reward import combine, reward_shares

__all__ = ["KiloVecEnv"]


class KiloVecEnv(VecEnv):
    """``n_swarms`` Kilobot swarms as ``n_swarms * n_robots`` SB3 env slots (module docstring).

    Keywords: ``n_swarms`` (default 1) and the ParallelEnv's keywords (any field of
    :class:`~kilo_env.config.EnvConfig` or :class:`~kilo_env.config.SwarmConfig`), or
    ``config=`` an EnvConfig. Bad values raise ``ValueError``.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, n_swarms: int = 1, config: EnvConfig | None = None, **kwargs: Any):
        if isinstance(n_swarms, bool) or not isinstance(n_swarms, int | np.integer) or n_swarms < 1:
            raise ValueError(f"n_swarms must be an integer >= 1, got {n_swarms!r}")
        config = resolve_env_config(config, kwargs)
        if config.render_mode not in (None, "rgb_array"):
            raise ValueError(f"KiloVecEnv renders only 'rgb_array', got {config.render_mode!r}")
        self.config = config
        self.render_mode = config.render_mode
        self.n_swarms = int(n_swarms)
        self.n_robots = config.swarm.n_robots
        self.max_cycles = config.max_cycles
        self.sim = SwarmSim(config.swarm, n_swarms=self.n_swarms,
                            max_neighbours=config.max_neighbours)
        self.layout = ObservationLayout(config.swarm.n_signals, config.max_neighbours)
        self.horizon_s = config.max_cycles * config.swarm.dt_s
        self._weights = {t: w for t, w in config.reward_weights.items() if w != 0.0}
        self._actions: np.ndarray | None = None
        self._renderer = None
        self._term_sums = np.zeros((self.n_swarms, len(REWARD_TERMS)))
        self._has_reset = False
        self.last_shares: dict[str, np.ndarray] = {}
        """Unweighted per-robot shares ``(B, N)`` of every reward term at the last step."""
        obs_space = self.layout.space()
        act_space = spaces.MultiDiscrete([N_MOTIONS, N_UPDATES, config.swarm.n_signals])
        super().__init__(self.n_swarms * self.n_robots, obs_space, act_space)
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        """Start every swarm; returns the first observations ``(num_envs, D)`` float32."""
        seed = self._seeds[0]
        self.sim.reset(seed=None if seed is None else int(seed))
        self._term_sums[:] = 0.0
        self._has_reset = True
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        if self._actions is None:
            raise RuntimeError("call step_async() before step_wait()")
        actions, self._actions = self._actions, None
        if actions.shape[:1] != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {actions.shape}")
        self.sim.step(actions.reshape(self.n_swarms, self.n_robots, -1))
        shares = reward_shares(self.sim, REWARD_TERMS)
        self.last_shares = shares
        per_robot = combine(shares, self._weights)
        if self.config.reward == "shared":
            per_robot = np.repeat(per_robot.sum(axis=1, keepdims=True), self.n_robots, axis=1)
        rewards = per_robot.reshape(-1).astype(np.float32)
        self._term_sums += np.stack([shares[t].sum(axis=1) for t in REWARD_TERMS], axis=-1)
        obs = self._observations()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        finished = np.flatnonzero(self.sim.steps >= self.max_cycles)
        dones = np.zeros((self.n_swarms, self.n_robots), dtype=bool)
        if finished.size:
            dones[finished] = True
            self._finish(finished, obs, infos)
        return obs, rewards, dones.reshape(-1), infos

    def _finish(self, finished: np.ndarray, obs: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """Fill the infos of the finished swarms' slots, reset those swarms and write their new
        first observations into ``obs``."""
        n = self.n_robots
        for b in finished:
            metrics = swarm_metrics(self.sim, int(b))
            terms = dict(zip(REWARD_TERMS, self._term_sums[b].tolist(), strict=True))
            for slot in range(b * n, (b + 1) * n):
                infos[slot].update({
                    "TimeLimit.truncated": True,
                    "terminal_observation": obs[slot].copy(),
                    "episode_metrics": metrics,
                    "episode_reward_terms": terms,
                    "swarm": int(b),
                })
        self.sim.reset(swarms=finished)
        self._term_sums[finished] = 0.0
        fresh = self._observations().reshape(self.n_swarms, n, -1)
        obs.reshape(self.n_swarms, n, -1)[finished] = fresh[finished]

    def close(self) -> None:
        self._renderer = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next :meth:`reset` (the swarms share one generator, seeded with ``seed``);
        returns SB3's per-slot seed list ``seed + slot``."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
            raise ValueError(f"seed must be an integer or None, got {seed!r}")
        return super().seed(None if seed is None else int(seed))

    # ------------------------------------------------------------------ attributes
    def _slots(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int | np.integer):
            return [int(indices)]
        return [int(i) for i in indices] if isinstance(indices, Iterable) else [int(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``getattr(self, attr_name)`` once per requested slot (the slots share this env)."""
        value = getattr(self, attr_name)
        return [value for _ in self._slots(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set ``attr_name`` on this env, which every slot shares."""
        self._slots(indices)
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of this env once per requested slot."""
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._slots(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """No slot is a gymnasium env, so none is wrapped."""
        return [False for _ in self._slots(indices)]

    # ------------------------------------------------------------------ analysis & rendering
    def metrics(self, swarm: int = 0) -> dict[str, float]:
        """The paper's metrics of swarm ``swarm`` now (:func:`kilo_env.measure.swarm_metrics`)."""
        if not self._has_reset:
            raise RuntimeError("call reset() before metrics()")
        return swarm_metrics(self.sim, swarm)

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self._frame(b) for b in range(self.n_swarms)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """An ``(S, S, 3)`` uint8 frame of swarm 0 (``render_mode="rgb_array"``)."""
        mode = mode or self.render_mode
        if mode != "rgb_array":
            import warnings

            warnings.warn("KiloVecEnv.render needs render_mode='rgb_array'", stacklevel=2)
            return None
        return self._frame(0)

    def _frame(self, swarm: int) -> np.ndarray:
        if self._renderer is None:
            from kilo_env.rendering import Renderer

            cfg = self.config
            self._renderer = Renderer(self.sim.field, size_px=cfg.render_size_px,
                                      extent_m=cfg.render_extent_m,
                                      roi_half_width_m=self.sim.field.roi_half_width_m,
                                      r_robot_m=cfg.swarm.radius_m)
        return self._renderer.frame(self.sim.pos[swarm], self.sim.estimate[swarm],
                                    links=self.sim.swarm_links(swarm),
                                    t_s=float(self.sim.time_s[swarm]))

    def _observations(self) -> np.ndarray:
        obs = build_observations(self.sim, self.layout, self.horizon_s)
        return obs.reshape(self.num_envs, self.layout.size)
