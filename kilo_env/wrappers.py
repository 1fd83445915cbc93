"""Env faces for libraries with narrower action spaces than the env's ``MultiDiscrete``.

:class:`FlatActions` turns every agent's ``MultiDiscrete([4, 6, S])`` action into one
``Discrete(4 * 6 * S)`` index (96 with the default 4 signals), for libraries that take only
``Discrete`` actions (BenchMARL, AgileRL's MADDPG, Tianshou's DQN family). Index ``a`` is the
action ``(motion, update, signal) = numpy.unravel_index(a, (4, 6, S))``, i.e.
``a = (motion * 6 + update) * S + signal``. Observations, rewards and infos are unchanged.

``kilo_env.parallel_env(flat_actions=True)`` and ``kilo_env.env(flat_actions=True)`` build the
env with it; ``pettingzoo.make("parallel", "kilo_env/kilobots_discrete-v0")`` too.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from kilo_env.checks import is_int

__all__ = ["FlatActions", "action_table", "check_flat_action", "flat_index", "unflatten"]


def check_flat_action(agent: str, action: Any, n_actions: int) -> int:
    """The ``Discrete(n_actions)`` action of ``agent`` as an int: an integer (a Python or
    numpy integer, or an integer array of shape ``()`` or ``(1,)``) in ``0 .. n_actions -
    1``; ValueError naming the agent otherwise (a float such as ``3.0`` too). The one rule of
    the ParallelEnv (:class:`FlatActions`) and the AEC env's action check."""
    a = action
    if isinstance(a, np.ndarray) and a.shape in ((), (1,)):
        a = a.reshape(()).item()
    if isinstance(a, bool) or not is_int(a) or not 0 <= int(a) < n_actions:
        raise ValueError(f"invalid action: the action of {agent} must be an integer in "
                         f"0..{n_actions - 1}, got {action!r}")
    return int(a)


def flat_index(action: Any, nvec: np.ndarray) -> int:
    """The ``Discrete`` index of a ``MultiDiscrete(nvec)`` action."""
    return int(np.ravel_multi_index(tuple(int(x) for x in action), tuple(int(n) for n in nvec)))


def action_table(nvec: np.ndarray) -> np.ndarray:
    """Every ``Discrete`` index's ``MultiDiscrete(nvec)`` action at once: int64
    ``(prod(nvec), len(nvec))``, row ``a`` the action of index ``a``."""
    shape = tuple(int(n) for n in nvec)
    return np.stack(np.unravel_index(np.arange(int(np.prod(shape))), shape), -1).astype(np.int64)


def unflatten(index: Any, nvec: np.ndarray) -> np.ndarray:
    """The ``MultiDiscrete(nvec)`` action of a ``Discrete`` index, int64 ``(len(nvec),)``."""
    return np.array(np.unravel_index(int(index), tuple(int(n) for n in nvec)), dtype=np.int64)


class FlatActions(BaseParallelWrapper):
    """A ParallelEnv whose agents act with one ``Discrete(prod(nvec))`` index each (see the
    module docstring); ``env`` is a kilo_env ParallelEnv (or any ParallelEnv whose action
    spaces are one ``MultiDiscrete``)."""

    def __init__(self, env: ParallelEnv):
        super().__init__(env)
        nvecs = {tuple(env.action_space(a).nvec.tolist()) for a in env.possible_agents}
        if len(nvecs) != 1:
            raise ValueError("FlatActions needs every agent to have the same MultiDiscrete "
                             f"action space, got {sorted(nvecs)}")
        self.nvec = np.array(nvecs.pop(), dtype=np.int64)
        self.n_actions = int(np.prod(self.nvec))
        space = spaces.Discrete(self.n_actions)
        self.action_spaces = dict.fromkeys(env.possible_agents, space)
        self._table = action_table(self.nvec)  # row a: the MultiDiscrete action of index a
        self.metadata = dict(env.metadata, name=f"{env.metadata.get('name', 'env')}_flat")

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    @property
    def agents(self) -> list[str]:
        return self.env.agents

    @property
    def possible_agents(self) -> list[str]:
        return self.env.possible_agents

    def step(self, actions: dict[str, Any]):
        """``actions``: agent -> an integer in ``0 .. n_actions - 1``."""
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> action, got "
                             f"{type(actions).__name__}")
        out = {agent: self._table[check_flat_action(agent, a, self.n_actions)]
               for agent, a in actions.items()}
        return self.env.step(out)

    def __repr__(self) -> str:
        return f"FlatActions({self.env!r})"
