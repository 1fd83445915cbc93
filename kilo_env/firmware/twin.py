"""The exported network as a swarm policy: ``make_policy("exported:DIR")`` acts as the
firmware of ``kilo-env export --policy ppo:DIR`` would, so a suite scores what the robots run.

Every control step it rounds each robot's observation to the robot's integers
(:meth:`~kilo_env.firmware.contract.Contract.to_robot`, the light change as the difference of
consecutive rounded readings), runs the integer network (:class:`~kilo_env.firmware.qnet.
QuantNet`, which the C matches bit for bit) and draws a sampled component with 16-bit
uniforms from its own seeded generator, as the firmware draws them from ``rand_soft()``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.baselines.policy import check_observations, policy_rng
from kilo_env.firmware.contract import DRAW_SCALE, DRAWS, Contract
from kilo_env.firmware.qnet import QuantNet
from kilo_env.payload import LIGHT_MAX

__all__ = ["ExportedPolicy"]

UNIFORM_STREAM = 0x4B45_5857
"""The stream of the policy's uniforms (:func:`~kilo_env.baselines.policy.policy_rng`)."""


class ExportedPolicy:
    """The integer network of a PPO run as a decentralised swarm policy (module docstring).

    Args:
        path: the run directory or model ``.zip`` (as for ``ppo:PATH``).
        env: the kilo_env ParallelEnv it acts in (its contract: layout, r_comm, dt, episode
            length); the export's checks apply (whole-mm r_comm, the firmware's sender cap).
        trust_pickle: as for :class:`~kilo_env.training.policy.PPOPolicy`.
        network: ``"integer"`` (the firmware's network) or ``"float"``: the float policy,
            acting as deployed, on the robot's integer observations decoded back to floats
            (what the rounding alone changes).
    """

    @classmethod
    def loaded_files(cls, path: str | os.PathLike) -> list[Path]:
        """The files ``ppo:PATH`` reads (cache keys)."""
        from kilo_env.training.policy import PPOPolicy

        return PPOPolicy.loaded_files(path)

    @classmethod
    def for_env(cls, path: str | os.PathLike, env: Any = None, **kwargs: Any) -> ExportedPolicy:
        if env is None:
            raise ValueError("exported:PATH needs the env it acts in (the firmware's contract "
                             "is the env's)")
        return cls(path, env, **kwargs)

    def __init__(self, path: str | os.PathLike, env: Any, trust_pickle: bool | None = None,
                 network: str = "integer"):
        from kilo_env.firmware.build import check_network_fits
        from kilo_env.firmware.export import footprint_options
        from kilo_env.firmware.qnet import actor_widths
        from kilo_env.training.policy import PPOPolicy

        if network not in ("integer", "float"):
            raise ValueError(f"network must be 'integer' or 'float', got {network!r}")
        actor = PPOPolicy.for_env(path, env, sampling="none", trust_pickle=trust_pickle)
        check_network_fits(actor_widths(actor), **footprint_options(actor.train_config))
        self.contract = Contract.for_env(env)
        self.qnet = QuantNet.from_policy(actor, self.contract)
        self.path = actor.path
        self.float_policy = (PPOPolicy.for_env(path, env, trust_pickle=trust_pickle)
                             if network == "float" else None)
        self._light = self.contract.layout.own_offsets["light"]
        self._change = self.contract.layout.own_offsets["light_change"]
        self.n_agents = 0
        self._rng: np.random.Generator | None = None
        self._previous: np.ndarray | None = None

    def reset(self, seed: int | None, n_agents: int) -> None:
        self.n_agents = int(n_agents)
        self._rng = policy_rng(seed, UNIFORM_STREAM)
        self._previous = None
        if self.float_policy is not None:
            self.float_policy.reset(seed, n_agents)

    def robot_observations(self, observations: np.ndarray) -> np.ndarray:
        """The robots' integer observations ``(n, D)`` int64 of env observations, the light
        change from the previous step's rounded reading (the first step's as the env's)."""
        q = self.contract.to_robot(observations).astype(np.int64)
        light = q[:, self._light].copy()
        if self._previous is not None and self._previous.shape == light.shape:
            q[:, self._change] = np.clip(light - self._previous, -LIGHT_MAX, LIGHT_MAX)
        self._previous = light
        return q

    def act(self, observations: np.ndarray) -> np.ndarray:
        obs = check_observations(observations, self.n_agents, self.contract.layout.size)
        if self._rng is None:
            self.reset(None, self.n_agents)
        if self.n_agents == 0:
            return np.zeros((0, 3), dtype=np.int64)
        q = self.robot_observations(obs)
        if self.float_policy is not None:
            return self.float_policy.act(self.contract.from_robot(q))
        u = self._rng.integers(0, DRAW_SCALE, size=(self.n_agents, DRAWS), dtype=np.int64)
        return self.qnet.act(q, u)
