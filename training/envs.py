"""The training env of a stage: KiloVecEnv -> observation/reward adapter -> VecMonitor ->
VecNormalize, and the observation transform that the deployed policy repeats."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor, VecNormalize

from kilo_env.training.common import CLOCK_SLOT, transform_observations
from kilo_env.training.config import TrainConfig
from kilo_env.vec_env import KiloVecEnv

__all__ = ["CLOCK_SLOT", "PolicyView", "make_stage_env", "transform_observations"]


class PolicyView(VecEnvWrapper):
    """Applies :func:`transform_observations` (also to ``terminal_observation``), scales the
    rewards by ``reward_scale``, then adds the shared terms: every robot also pays
    ``w * (its swarm's value of the term)`` for each ``term: w`` of ``shared_weights``."""

    def __init__(self, venv: KiloVecEnv, clock: str, clock_horizon_s: float,
                 reward_scale: float = 1.0, shared_weights: dict[str, float] | None = None,
                 levels: str = "absolute"):
        super().__init__(venv)
        self.base = venv
        self.clock = clock
        self.clock_horizon_s = clock_horizon_s
        self.levels = levels
        self.reward_scale = float(reward_scale)
        self.shared_weights = {t: w for t, w in (shared_weights or {}).items() if w}
        self._horizon_s = venv.horizon_s

    def _view(self, obs: np.ndarray) -> np.ndarray:
        return transform_observations(obs, self.clock, self._horizon_s, self.clock_horizon_s,
                                      self.levels, self.base.layout)

    def reset(self) -> np.ndarray:
        return self._view(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = self._view(infos[i]["terminal_observation"])
        return self._view(obs), self.scale_rewards(rewards), dones, infos

    def scale_rewards(self, rewards: np.ndarray) -> np.ndarray:
        """The base env's last rewards ``(num_envs,)`` as the policy is trained on them."""
        rewards = rewards * self.reward_scale
        if self.shared_weights:
            shares = self.base.last_shares
            extra = sum(w * shares[t].sum(axis=1, keepdims=True)
                        for t, w in self.shared_weights.items())
            n = self.base.n_robots
            rewards = rewards - np.repeat(extra, n, axis=1).reshape(-1).astype(np.float32)
        return rewards


def make_stage_env(config: TrainConfig, stage: int, seed: int | None,
                   normalize: VecNormalize | None = None) -> VecNormalize:
    """The wrapped training env of curriculum stage ``stage``, seeded for its first reset.

    ``normalize``: the previous stage's VecNormalize, whose running statistics carry over.
    """
    kwargs = config.stage_env_kwargs(stage)
    n_robots = kwargs["n_robots"]
    base = KiloVecEnv(n_swarms=config.n_slots // n_robots, **kwargs)
    scale = float(n_robots) if (config.reward_scale_by_n and base.config.reward == "local") else 1.0
    venv: VecEnv = VecMonitor(PolicyView(base, config.clock, config.clock_horizon_s, scale,
                                         config.shared_reward_weights, config.levels))
    wrapped = VecNormalize(venv, norm_obs=config.norm_obs, norm_reward=config.norm_reward,
                           gamma=config.ppo.gamma)
    if normalize is not None:
        wrapped.obs_rms = normalize.obs_rms.copy()
        wrapped.ret_rms = normalize.ret_rms.copy()
    wrapped.seed(seed)
    return wrapped

