"""Tianshou's face of the swarm: every robot is one slot of a Tianshou vector env.

Why not ``tianshou.env.PettingZooEnv(kilo_env.env())``: Tianshou's ``PettingZooEnv`` (2.1)
records one transition per AEC turn. ``step(action)`` steps the acting robot, then returns
``last()`` of the *next* robot to act (its observation, which is also the next policy input,
and its termination and truncation) and the dict ``env.rewards`` read at that moment as a
vector; Tianshou's multi-agent policy gives each robot the transitions it acted in, with its
own entry of that vector as the reward. The robots of a swarm act simultaneously: the AEC
env (PettingZoo's ``parallel_to_aec``) steps the swarm when the last robot has acted, and
``env.rewards`` holds the rewards of that step only until the first robot's next turn. So
through ``PettingZooEnv`` robots ``0 .. N-2`` get 0 in every transition, the last robot its
own reward, and every transition's next observation is another robot's. No AEC env can do
better for such a client: a robot's reward for a cycle exists only once the last robot has
acted, and the next observation is by construction the next robot's. (PettingZoo's own
``last()``, the reward since the agent's last turn, is right; ``PettingZooEnv`` does not read
its reward.)

:class:`KiloTianshouEnv` runs the ParallelEnv instead and lays its robots out as the slots of
a vector env, as :class:`kilo_env.vec_env.KiloVecEnv` does for stable-baselines3. Slot ``i``
is ``kilobot_i``: its transitions (observation, action, reward, next observation,
termination, truncation, info) are that robot's, and Tianshou's collector keeps each slot in
its own sub-buffer (``VectorReplayBuffer(size, buffer_num=len(env))``), so n-step returns stay
within one robot. One Tianshou policy on all slots is a shared decentralised policy (every
robot has the same spaces); ``flat_actions=True`` gives the ``Discrete(96)`` actions of
Tianshou's DQN family.

- ``reset(env_id=None, seed=..., options=...)`` starts the swarm (every slot: its robots
  start together); ``seed(s)`` seeds the next reset.
- ``step(actions, id=None)``: one action per slot; ``id`` may name every slot in any order.
  A subset of the slots is a ``ValueError`` (the robots act together): collect with
  ``n_step``, or ``n_episode`` a multiple of ``len(env)``.
- Rewards are the ParallelEnv's (``reward="shared"`` or ``"local"``), infos its per-robot
  dicts plus Tianshou's ``"env_id"``. The episode ends by truncation after ``max_cycles``
  steps; the collector then resets every slot.

Tianshou is an optional extra: without it, importing this module raises an ``ImportError``
naming ``pip install 'kilo_env[tianshou]'``.

>>> from tianshou.data import Collector, VectorReplayBuffer
>>> env = KiloTianshouEnv(flat_actions=True, n_robots=10, max_cycles=200)
>>> buffer = VectorReplayBuffer(20_000, buffer_num=len(env))
>>> collector = Collector(dqn, env, buffer)  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

try:
    from tianshou.env import BaseVectorEnv
except ImportError as err:  # an optional dependency
    raise ImportError("kilo_env.tianshou_env.KiloTianshouEnv needs Tianshou, an optional "
                      "extra: pip install 'kilo_env[tianshou]' (a CPU torch first: pip "
                      "install torch --index-url https://download.pytorch.org/whl/cpu)"
                      ) from err

from kilo_env.checks import is_int
from kilo_env.env import parallel_env

__all__ = ["KiloTianshouEnv"]

_SPACES = ("action_space", "observation_space")


class KiloTianshouEnv(BaseVectorEnv):
    """One swarm as ``n_robots`` Tianshou env slots (module docstring).

    ``env``: a kilo_env ParallelEnv (``kilo_env.parallel_env(...)``, flat or not), or none
    and the keywords of :func:`kilo_env.parallel_env` (``flat_actions``, ``n_robots``,
    ``max_cycles``, ``reward``, ...). Bad values raise ``ValueError``.

    The slots share one simulator, so this class implements Tianshou's vector-env methods
    itself and has no workers (``BaseVectorEnv`` is its interface).
    """

    def __init__(self, env: ParallelEnv | None = None, **kwargs: Any):
        if env is None:
            env = parallel_env(**kwargs)
        elif kwargs:
            raise ValueError(f"give an env or keywords for one, not both: got env and "
                             f"{sorted(kwargs)}")
        elif not isinstance(env, ParallelEnv):
            raise ValueError(f"env must be a PettingZoo ParallelEnv (kilo_env.parallel_env()), "
                             f"got {type(env).__name__}")
        self.env = env
        self.agents = list(env.possible_agents)
        """Slot ``i`` is robot ``agents[i]``."""
        self.agent_idx = {a: i for i, a in enumerate(self.agents)}
        # the attributes BaseVectorEnv's users read (Tianshou's collector, its wrappers)
        self.env_num = len(self.agents)
        self.wait_num = self.env_num
        self.timeout = None
        self.is_async = False
        self.waiting_conn = []
        self.waiting_id = []
        self.ready_id = list(range(self.env_num))
        self.is_closed = False
        self._seed: int | None = None

    # ------------------------------------------------------------------ attributes
    def get_env_attr(self, key: str, id: Any = None) -> list[Any]:
        """One value per requested slot: the robot's space for ``action_space`` and
        ``observation_space`` (``env.action_space`` is this list, as in Tianshou's vector
        envs), else the ParallelEnv's attribute, which every slot shares."""
        self._check_open(f"get_env_attr({key!r})")
        slots = self._slots(id)
        if key in _SPACES:
            space_of = getattr(self.env, key)
            return [space_of(self.agents[i]) for i in slots]
        value = getattr(self.env, key)
        return [value for _ in slots]

    def set_env_attr(self, key: str, value: Any, id: Any = None) -> None:
        """Set ``key`` on the ParallelEnv, which every slot shares."""
        self._check_open(f"set_env_attr({key!r})")
        self._slots(id)
        setattr(self.env, key, value)

    # ------------------------------------------------------------------ episode
    def seed(self, seed: int | list[int] | None = None) -> list[int | None]:
        """Seed the next :meth:`reset` (one swarm, one seed: a list must be one value, or
        one per slot all equal); returns the seed once per slot."""
        self._check_open("seed()")
        if isinstance(seed, list | tuple):
            if len(set(seed)) != 1:
                raise ValueError(f"the slots share one swarm and so one seed; got {seed!r}")
            seed = seed[0]
        if seed is not None and (isinstance(seed, bool) or not is_int(seed)):
            raise ValueError(f"seed must be an integer or None, got {seed!r}")
        self._seed = None if seed is None else int(seed)
        return [self._seed] * self.env_num

    def reset(self, env_id: Any = None, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        """Start the swarm: ``env_id`` must be every slot (or None); keywords ``seed`` and
        ``options`` as the ParallelEnv's ``reset``. Returns the observations ``(N, D)`` and
        one info dict per slot, in the order of ``env_id``."""
        self._check_open("reset()")
        slots = self._slots(env_id)
        self._check_every_slot(slots, "reset")
        unknown = sorted(set(kwargs) - {"seed", "options"})
        if unknown:
            raise ValueError(f"reset takes the keywords seed and options, got {unknown}")
        seed = kwargs.get("seed", self._seed)
        self._seed = None
        obs, infos = self.env.reset(seed=seed, options=kwargs.get("options"))
        names = [self.agents[i] for i in slots]
        return (np.stack([obs[a] for a in names]),
                np.array([dict(infos[a]) for a in names], dtype=object))

    def step(self, action: Any, id: Any = None) -> tuple[np.ndarray, ...]:
        """Step the swarm with one action per slot of ``id`` (every slot, in any order).
        Returns ``obs (N, D), rew (N,), terminated (N,), truncated (N,), info (N,)``, each
        row the robot of that slot."""
        self._check_open("step()")
        slots = self._slots(id)
        self._check_every_slot(slots, "step")
        if action is None:
            raise ValueError("step needs one action per slot, got None")
        if len(action) != len(slots):
            raise ValueError(f"step needs one action per slot: {len(slots)} slot(s), "
                             f"{len(action)} action(s)")
        names = [self.agents[i] for i in slots]
        obs, rew, term, trunc, infos = self.env.step(dict(zip(names, action, strict=True)))
        info = [dict(infos[a], env_id=int(i)) for a, i in zip(names, slots, strict=True)]
        return (np.stack([obs[a] for a in names]),
                np.array([rew[a] for a in names], dtype=np.float64),
                np.array([term[a] for a in names], dtype=bool),
                np.array([trunc[a] for a in names], dtype=bool),
                np.array(info, dtype=object))

    # ------------------------------------------------------------------ rendering, close
    def render(self, **kwargs: Any) -> list[Any]:
        """The ParallelEnv's frame (its ``render_mode``), once per slot (they share it)."""
        self._check_open("render()")
        frame = self.env.render()
        return [frame] * self.env_num

    def close(self) -> None:
        """Close the ParallelEnv; afterwards the other methods raise ``RuntimeError``.
        Closing twice is fine."""
        if not self.is_closed:
            self.env.close()
        self.is_closed = True

    # ------------------------------------------------------------------ helpers
    def _check_open(self, what: str) -> None:
        if self.is_closed:
            raise RuntimeError(f"{what} after close(): this KiloTianshouEnv is closed; make a "
                               "new one")

    def _slots(self, id: Any) -> list[int]:
        if id is None:
            return list(range(self.env_num))
        ids = np.atleast_1d(np.asarray(id))
        if ids.ndim != 1 or ids.dtype.kind not in "iu":
            raise ValueError(f"env ids must be integers, got {id!r}")
        bad = [int(i) for i in ids if not 0 <= i < self.env_num]
        if bad:
            raise ValueError(f"env ids must be in 0..{self.env_num - 1}, got {bad}")
        return [int(i) for i in ids]

    def _check_every_slot(self, slots: list[int], what: str) -> None:
        if sorted(slots) != list(range(self.env_num)):
            raise ValueError(
                f"{what} takes every slot at once (the {self.env_num} robots of the swarm act "
                f"and start together), got the slots {slots}; with Tianshou's collector "
                f"collect n_step, or n_episode a multiple of {self.env_num}")
