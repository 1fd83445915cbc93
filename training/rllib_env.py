"""The RLlib side of ``kilo-env train --backend rllib`` (needs Ray RLlib, the ``scale`` extra):
the training env, the shared observation filter and the episode-metrics callback.

They live at module level so that RLlib can pickle them by reference into checkpoints and
ship them to remote env runners (every node needs this package installed).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils import BaseParallelWrapper
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.connectors.env_to_module.mean_std_filter import MeanStdFilter
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.rllib.utils.filter import MeanStdFilter as _RunningFilter

from kilo_env.training.config import TrainConfig

__all__ = ["EpisodeMetrics", "KiloRLlibEnv", "SharedObsFilter", "TrainingView",
           "obs_filter_connector"]


class TrainingView(BaseParallelWrapper):
    """The kilo_env ParallelEnv as the policy trains on it, as the SB3 path's
    :class:`kilo_env.training.envs.PolicyView`: observations through
    :func:`kilo_env.training.envs.transform_observations`; rewards times the swarm size (local
    rewards with ``reward_scale_by_n``) minus the shared terms (``w * swarm value`` per term
    of ``shared_reward_weights``), with ``norm_reward`` divided by a running estimate of the
    discounted return's standard deviation (VecNormalize's rule, this env's statistics).
    At the end of an episode ``final_metrics`` (``env.metrics()``) and
    ``final_reward_terms`` (episode sums of the unweighted swarm terms) are set."""

    def __init__(self, env: Any, config: TrainConfig):
        super().__init__(env)
        self.train_config = config
        self.scale = (float(env.config.swarm.n_robots)
                      if config.reward_scale_by_n and env.config.reward == "local" else 1.0)
        self.shared = {t: w for t, w in config.shared_reward_weights.items() if w}
        self.final_metrics: dict[str, float] | None = None
        self.final_reward_terms: dict[str, float] | None = None
        self._terms: dict[str, float] = {}
        self._ret = np.zeros(len(env.possible_agents))
        self._ret_mean, self._ret_var, self._ret_count = 0.0, 1.0, 1e-4

    def _view(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        from kilo_env.training.common import transform_observations

        if not obs:
            return obs
        agents = list(obs)
        stacked = transform_observations(np.stack([obs[a] for a in agents]),
                                         self.train_config.clock, self.env.horizon_s,
                                         self.train_config.clock_horizon_s,
                                         self.train_config.levels, self.env.layout)
        return dict(zip(agents, stacked, strict=True))

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._terms = {}
        self._ret = np.zeros(len(self.env.possible_agents))
        return self._view(obs), infos

    def step(self, actions: dict[str, Any]):
        agents = list(self.env.agents)
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        info = next(iter(infos.values()), {})
        swarm_terms = {k[len("term_"):]: v for k, v in info.items() if k.startswith("term_")}
        for term, value in swarm_terms.items():
            self._terms[term] = self._terms.get(term, 0.0) + float(value)
        extra = sum(w * swarm_terms.get(t, 0.0) for t, w in self.shared.items())
        r = np.array([rewards[a] for a in agents], dtype=np.float64) * self.scale - extra
        if self.train_config.norm_reward:
            r = self._normalise(r)
        if not self.env.agents:
            self.final_metrics = self.env.metrics()
            self.final_reward_terms = dict(self._terms)
        return (self._view(obs), dict(zip(agents, r.tolist(), strict=True)), terms, truncs,
                infos)

    def _normalise(self, r: np.ndarray) -> np.ndarray:
        """VecNormalize's return normalisation: ``r / sqrt(Var[return] + 1e-8)``, clipped to
        +-10, with the running variance of the robots' discounted returns."""
        self._ret = self._ret * self.train_config.ppo.gamma + r
        batch_mean, batch_var, n = float(self._ret.mean()), float(self._ret.var()), len(r)
        delta, total = batch_mean - self._ret_mean, self._ret_count + n
        m2 = (self._ret_var * self._ret_count + batch_var * n
              + delta ** 2 * self._ret_count * n / total)
        self._ret_mean += delta * n / total
        self._ret_var, self._ret_count = m2 / total, total
        return np.clip(r / np.sqrt(self._ret_var + 1e-8), -10.0, 10.0)


def stage_env(config: TrainConfig, stage: int) -> TrainingView:
    """The :class:`TrainingView` of curriculum stage ``stage``."""
    import kilo_env

    return TrainingView(kilo_env.parallel_env(**config.stage_env_kwargs(stage)), config)


class KiloRLlibEnv(ParallelPettingZooEnv):
    """``ParallelPettingZooEnv(TrainingView(kilo_env.parallel_env(...)))`` of one curriculum
    stage. ``env_config``: ``{"train_config": TrainConfig.to_dict(), "stage": k}``.

    The spaces list the robots of the largest stage in every stage (the robots of a smaller
    swarm are a prefix of them), so RLlib's connectors, built once per env runner, stay valid
    when a stage switch rebuilds the env."""

    def __init__(self, env_config: dict[str, Any]):
        import gymnasium as gym

        from kilo_env.env import AGENT_PREFIX

        self.train_config = TrainConfig.from_dict(dict(env_config["train_config"]))
        self.stage = int(env_config.get("stage", 0))
        view = stage_env(self.train_config, self.stage)
        super().__init__(view)
        n_max = max(s.n_robots for s in self.train_config.curriculum)
        ids = [f"{AGENT_PREFIX}{i}" for i in range(max(n_max, len(view.possible_agents)))]
        first = view.possible_agents[0]
        obs_space, act_space = view.observation_space(first), view.action_space(first)
        self.possible_agents = ids
        self.observation_space = gym.spaces.Dict(dict.fromkeys(ids, obs_space))
        self.action_space = gym.spaces.Dict(dict.fromkeys(ids, act_space))

    @property
    def view(self) -> TrainingView:
        return self.par_env


class SharedObsFilter(MeanStdFilter):
    """RLlib's MeanStdFilter connector with one running mean / std for every robot (RLlib's
    own keeps one per agent ID, which breaks when the swarm size changes). Its statistics
    are synchronised across env runners and saved in every checkpoint, and
    :class:`kilo_env.training.rllib_policy.RLlibPolicy` applies them when it acts."""

    KEY = "shared"

    def _init_new_filters(self) -> None:
        space = self.input_observation_space
        if hasattr(space, "spaces") and isinstance(space.spaces, dict):
            space = next(iter(space.spaces.values()))
        self._filters = {self.KEY: _RunningFilter(np.array(space.shape),
                                                  demean=self.de_mean_to_zero,
                                                  destd=self.de_std_to_one,
                                                  clip=self.clip_by_value)}

    def __call__(self, *, rl_module: Any, batch: dict[str, Any], episodes: list[Any],
                 explore: bool | None = None, persistent_data: dict | None = None,
                 **kwargs: Any) -> Any:
        if self._filters is None:
            self._init_new_filters()
        flt = self._filters[self.KEY]
        for sa_episode in self.single_agent_episode_iterator(episodes):
            obs = sa_episode.get_observations(indices=-1)
            sa_episode.set_observations(at_indices=-1,
                                        new_data=flt(obs, update=self._update_stats))
        return batch

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """Observations ``(n, D)`` normalised with the current statistics (no update)."""
        if self._filters is None:
            self._init_new_filters()
        return self._filters[self.KEY](np.asarray(obs, dtype=np.float32), update=False)


def obs_filter_connector(env: Any = None, spaces: Any = None, device: Any = None
                         ) -> SharedObsFilter:
    """``env_to_module_connector`` of the config: the shared observation filter."""
    return SharedObsFilter(multi_agent=True)


class EpisodeMetrics(RLlibCallback):
    """Logs the final metrics and reward-term sums of every finished episode (the SB3 path's
    ``episode/<metric>``, ``episode/kept_*_fraction`` and ``reward_terms/<term>``, means
    over the iteration; ``episode/swarms_finished`` counts them)."""

    def on_episode_end(self, *, episode: Any, env_runner: Any = None,
                       metrics_logger: Any = None, env: Any = None, env_index: int = 0,
                       rl_module: Any = None, **kwargs: Any) -> None:
        from kilo_env.training.common import LOGGED_METRICS

        if metrics_logger is None or env is None:
            return
        view = getattr(env.envs[env_index].unwrapped, "par_env", None)
        metrics = getattr(view, "final_metrics", None)
        if not metrics:
            return
        row = {k: float(metrics[k]) for k in LOGGED_METRICS if k in metrics}
        n = metrics["robots_outside_giant"] + metrics["giant_component"]
        row["kept_giant_fraction"] = metrics["giant_component"] / n
        row["kept_roi_fraction"] = metrics["robots_in_roi"] / n
        for key, value in row.items():
            metrics_logger.log_value(f"episode/{key}", value, reduce="mean")
        for term, value in (view.final_reward_terms or {}).items():
            metrics_logger.log_value(f"reward_terms/{term}", float(value), reduce="mean")
        metrics_logger.log_value("episode/swarms_finished", 1, reduce="sum")
