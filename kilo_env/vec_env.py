"""A stable-baselines3 ``VecEnv`` in which every robot of every swarm is one env slot.

:class:`KiloVecEnv` drives one batched :class:`~kilo_env.core.SwarmSim` of ``n_swarms`` swarms
of ``n_robots`` robots directly: ``num_envs = n_swarms * n_robots`` slots, slot
``b * n_robots + i`` being robot ``i`` of swarm ``b``. A single policy acting on all slots is
a *shared* decentralised policy: each robot decides from its own observation row only.
All swarms advance in one ``Task.step`` call; nothing loops over robots in Python.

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
- actions are ``(num_envs, 3)`` (a wrong shape is reported as given); after ``close()``,
  ``reset()`` and ``step()`` raise ``RuntimeError``;
- the slots share one simulator, so ``get_attr`` / ``set_attr`` / ``env_method`` act on this
  object (one result per requested slot) and ``env_is_wrapped`` is False for every slot.

Observations, rewards, the time limit and the infos' values come from one
:class:`kilo_env.task.Task` of ``n_swarms`` swarms, as in the ParallelEnv (a face of the same
task for one swarm); this class only lays them out as slots. stable-baselines3 is an optional
extra: without it, importing this module raises an ``ImportError`` naming
``pip install 'kilo_env[training]'``.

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

try:
    from stable_baselines3.common.vec_env import VecEnv
    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn
except ImportError as err:  # an optional extra
    raise ImportError(
        "kilo_env.vec_env.KiloVecEnv needs stable-baselines3, an optional extra: "
        "pip install 'kilo_env[training]' (a CPU torch first: pip install torch --index-url "
        "https://download.pytorch.org/whl/cpu)"
    ) from err

from kilo_env.env_config import EnvConfig, resolve_env_config
from kilo_env.task import Task

__all__ = ["KiloVecEnv"]


class KiloVecEnv(VecEnv):
    """``n_swarms`` Kilobot swarms as ``n_swarms * n_robots`` SB3 env slots (module docstring).

    Keywords: ``n_swarms`` (default 1) and the ParallelEnv's keywords (any field of
    :class:`~kilo_env.env_config.EnvConfig` or :class:`~kilo_env.config.SwarmConfig`), or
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
        self.task = Task(config, n_swarms=int(n_swarms))
        self.n_swarms = self.task.n_swarms
        self.n_robots = self.task.n_robots
        self.max_cycles = self.task.max_cycles
        self.sim = self.task.sim
        self.layout = self.task.layout
        self.horizon_s = self.task.horizon_s
        self._actions: np.ndarray | None = None
        self._has_reset = False
        self._closed = False
        super().__init__(self.n_swarms * self.n_robots, self.task.observation_space,
                         self.task.action_space)
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    @property
    def last_shares(self) -> dict[str, np.ndarray]:
        """Unweighted per-robot shares ``(B, N)`` of every reward term at the last step."""
        return self.task.last_shares

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        """Start every swarm; returns the first observations ``(num_envs, D)`` float32."""
        self._check_open("reset()")
        seed = self._seeds[0]
        obs = self.task.reset(seed=None if seed is None else int(seed))
        self._has_reset = True
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs.reshape(self.num_envs, self.layout.size)

    def step_async(self, actions: np.ndarray) -> None:
        self._check_open("step()")
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        self._check_open("step()")
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        if self._actions is None:
            raise RuntimeError("call step_async() before step_wait()")
        actions, self._actions = self._actions, None
        shape = (self.num_envs, len(self.action_space.nvec))
        if actions.shape != shape:
            raise ValueError(f"actions must have shape {shape} (one (motion, update, signal) "
                             f"row per slot), got {actions.shape}")
        res = self.task.step(actions.reshape(self.n_swarms, self.n_robots, shape[1]))
        rewards = res.rewards.reshape(-1).astype(np.float32)
        obs = res.observations.reshape(self.num_envs, self.layout.size)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        finished = np.flatnonzero(res.truncated)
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
            episode = self.task.episode_info(int(b))
            for slot in range(b * n, (b + 1) * n):
                infos[slot].update({
                    "TimeLimit.truncated": True,
                    "terminal_observation": obs[slot].copy(),
                    **episode,
                })
        fresh = self.task.reset(swarms=finished)
        obs.reshape(self.n_swarms, n, -1)[finished] = fresh[finished]

    def close(self) -> None:
        """Release the renderer; afterwards :meth:`reset` and :meth:`step` raise (make a new
        env). Closing twice is fine."""
        self.task.close()
        self._closed = True

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise RuntimeError(f"{what} after close(): this KiloVecEnv is closed; make a new "
                               "one")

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
        return self.task.metrics(swarm)

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.task.frame(b) for b in range(self.n_swarms)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """An ``(S, S, 3)`` uint8 frame of swarm 0 (``render_mode="rgb_array"``)."""
        mode = mode or self.render_mode
        if mode != "rgb_array":
            import warnings

            warnings.warn("KiloVecEnv.render needs render_mode='rgb_array'", stacklevel=2)
            return None
        return self.task.frame(0)
