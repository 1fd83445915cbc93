"""The standard PettingZoo -> SB3 path (SuperSuit 3.11) on our ParallelEnv, and its repairs.

The tutorial path is::

    venv = ss.pettingzoo_env_to_vec_env_v1(kilo_env.parallel_env(...))
    venv = ss.concat_vec_envs_v1(venv, n_envs, num_cpus=0, base_class="stable_baselines3")

It runs on kilo_env (every agent becomes a slot), with these known limits under SB3 2.9.2
(docs/TRAINING.md):

1. ``PPO(..., seed=...)`` crashes: SB3 calls ``venv.seed()``, which SuperSuit's
   ``SB3VecEnvWrapper`` forwards to ``ConcatVecEnv``, which has no ``seed``
   (``AttributeError``). Without a seed the run is not reproducible: SB3's ``reset()`` passes
   no seed either.
2. ``TimeLimit.truncated`` is never set: the wrapper merges ``terminations | truncations``
   into ``dones``, so SB3 treats every time-limit end (the only way a kilo_env episode ends)
   as a terminal state and does not bootstrap the value there.
3. ``reset_infos`` and ``get_attr`` are shallow (``get_attr`` ignores ``indices``), and
   ``render(mode)`` only warns.
4. Speed: it steps one ParallelEnv per swarm through per-agent dicts; :class:`KiloVecEnv`
   steps all swarms in one batched call.

:class:`SuperSuitFix` repairs 1 and 2 (it replaces SuperSuit's SB3 wrapper over the same
``ConcatVecEnv``); :func:`supersuit_vec_env` builds the repaired path.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices


def supersuit_path(n_envs: int = 1, **env_kwargs: Any):
    """SuperSuit's own SB3 VecEnv of ``n_envs`` kilo_env ParallelEnvs (unrepaired)."""
    import supersuit as ss

    import kilo_env

    venv = ss.pettingzoo_env_to_vec_env_v1(kilo_env.parallel_env(**env_kwargs))
    return ss.concat_vec_envs_v1(venv, n_envs, num_cpus=0, base_class="stable_baselines3")


def supersuit_vec_env(n_envs: int = 1, **env_kwargs: Any) -> SuperSuitFix:
    """The SuperSuit path with :class:`SuperSuitFix` applied."""
    return SuperSuitFix(supersuit_path(n_envs, **env_kwargs))


class SuperSuitFix(VecEnvWrapper):
    """Seeding and ``TimeLimit.truncated`` for SuperSuit's SB3 VecEnv (module docstring).

    ``venv``: the ``SB3VecEnvWrapper`` that ``concat_vec_envs_v1(..., base_class=
    "stable_baselines3")`` returns; this wrapper talks to the ``ConcatVecEnv`` inside it, which
    still reports terminations and truncations separately.
    """

    def __init__(self, venv: Any):
        self.concat = getattr(venv, "venv", venv)
        super().__init__(venv)
        self._pending_seed: int | None = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next reset (sub-env ``i`` gets ``seed + i``, as ConcatVecEnv does)."""
        self._pending_seed = None if seed is None else int(seed)
        return [None if seed is None else int(seed) + i for i in range(self.num_envs)]

    def reset(self) -> np.ndarray:
        seed, self._pending_seed = self._pending_seed, None
        obs, infos = self.concat.reset(seed=seed)
        self.reset_infos = list(infos) if isinstance(infos, list) else [{}] * self.num_envs
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self.concat.step_async(actions)

    def step_wait(self):
        obs, rewards, terminations, truncations, infos = self.concat.step_wait()
        terminations = np.asarray(terminations, dtype=bool)
        truncations = np.asarray(truncations, dtype=bool)
        dones = terminations | truncations
        infos = list(infos)
        for i in np.flatnonzero(dones):
            infos[i] = {**infos[i], "TimeLimit.truncated": bool(truncations[i]
                                                              and not terminations[i])}
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            return [self.venv.render_mode] * self.num_envs
        return self.venv.get_attr(attr_name, indices)

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False] * self.num_envs
