"""A trained shared PPO model behind the :class:`~kilo_env.baselines.policy.Policy` protocol.

``PPOPolicy(path)`` loads ``model.zip`` with its VecNormalize statistics and run config, and
acts for every robot from that robot's observation row (deterministic: the most likely
action of each MultiDiscrete component), after the same observation transform as in training
(clock mode, observation normalisation). So a trained model runs through the same harness and
seeds as the scripted policies::

    make_policy("ppo:runs/radial", env=env)       # a run directory, or
    make_policy("ppo:runs/radial/model.zip", env=env)
    kilo-env evaluate --policy ppo:runs/radial
"""

from __future__ import annotations

import abc
import os
import re
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from kilo_env.baselines.policy import check_observations
from kilo_env.checks import int_at_least
from kilo_env.observation import ObservationLayout
from kilo_env.training.checkpoint import (
    CONFIG_FILE,
    MODEL_FILE,
    NORMALIZE_FILE,
    load_model,
    load_normalize_stats,
)
from kilo_env.training.common import (
    missing_module,
    training_extra_message,
    transform_observations,
)
from kilo_env.training.config import SAMPLING_MODES, TrainConfig
from kilo_env.training.policy_data import data_paths, load_policy_data
from kilo_env.trust import TRUST_ENV, trust_pickle_enabled

__all__ = ["SAMPLING_MODES", "TRUST_ENV", "PPOPolicy", "normalize_path_of", "resolve_run_files",
           "trust_pickle_enabled"]

SAMPLING_STREAM = 0x5A
"""Seed stream of a policy's action sampling (its own generator, seeded by ``reset``)."""


def resolve_run_files(path: str | os.PathLike) -> tuple[Path, Path | None, Path | None]:
    """``(model, vecnormalize or None, config or None)`` for a run directory, a final
    ``model.zip`` or a checkpoint ``checkpoints/model_<steps>.zip``."""
    path = Path(path)
    if path.is_dir():
        path = path / MODEL_FILE
    if not path.exists() and path.suffix != ".zip" and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.is_file():
        raise ValueError(f"no PPO model at {path} (give a run directory or a model .zip)")
    norm = normalize_path_of(path)
    config = next((p for p in (path.parent / CONFIG_FILE, path.parent.parent / CONFIG_FILE)
                   if p.is_file()), None)
    return path, norm if norm.is_file() else None, config


def normalize_path_of(model_path: Path) -> Path:
    """Where the VecNormalize statistics of ``model_path`` are (or would be):
    ``vecnormalize_<steps>.pkl`` beside a checkpoint ``model_<steps>.zip``, else
    ``vecnormalize.pkl`` beside the model."""
    match = re.fullmatch(r"model_(\d+)\.zip", model_path.name)
    return model_path.parent / (f"vecnormalize_{match.group(1)}.pkl" if match
                                else NORMALIZE_FILE)


def sampled_parts(sampling: str, n_parts: int) -> tuple[bool, ...]:
    """Which of ``n_parts`` action components ``sampling`` draws (:data:`SAMPLING_MODES`:
    ``"all"`` every one, ``"motion"`` the first); the others take their most likely value."""
    return tuple(sampling == "all" or (sampling == "motion" and k == 0) for k in range(n_parts))


def policy_actions(policy: Any, obs: Any, sampling: str, generator: Any) -> np.ndarray:
    """``(n, parts)`` int64 actions of an SB3 policy for the float32 tensor ``obs``: each
    MultiDiscrete part sampled from ``generator`` (a torch Generator) where ``sampling``
    says (``"all"``: every part, ``"motion"``: the first), else its most likely value."""
    import torch

    with torch.no_grad():
        dist = policy.get_distribution(obs)
        drawn = sampled_parts(sampling, len(dist.distribution))
        parts = []
        for k, d in enumerate(dist.distribution):
            if drawn[k]:
                parts.append(torch.multinomial(d.probs, 1, generator=generator)[:, 0])
            else:
                parts.append(d.probs.argmax(dim=-1))
    return torch.stack(parts, dim=-1).numpy().astype(np.int64)


def check_n_agents(n_agents: Any) -> int:
    """``n_agents`` as an int, or ValueError."""
    return int_at_least("n_agents", n_agents, 0)


class SavedPolicy(abc.ABC):
    """Shared by the policies that load a trained model from a run directory."""

    @classmethod
    @abc.abstractmethod
    def loaded_files(cls, path: str | os.PathLike) -> list[Path]:
        """Every file the policy at ``path`` reads (a missing optional one where it would be
        read), for cache keys (:func:`kilo_env.baselines.experiments.sweep.policy_fingerprint`);
        ValueError when there is no model at ``path``."""

    @classmethod
    def for_env(cls, path: str | os.PathLike, env: Any = None, **kwargs: Any):
        """A policy for ``env`` (a kilo_env ParallelEnv; None: no layout/horizon checks)."""
        if env is not None:
            kwargs.setdefault("layout", env.layout)
            kwargs.setdefault("horizon_s", env.horizon_s)
        return cls(path, **kwargs)

    def _view_settings(self) -> Any:
        """What :meth:`_training_view` reads the transform from (``clock``,
        ``clock_horizon_s``, ``levels``, ``observation_layout()``): the run's TrainConfig,
        or None (no transform)."""
        return self.train_config

    def _training_view(self, observations: np.ndarray) -> np.ndarray:
        """The observations as the policy saw them in training (clock and levels)."""
        obs = np.asarray(observations, dtype=np.float32)
        cfg = self._view_settings()
        if cfg is not None:
            if cfg.clock != "mask" and self.horizon_s is None:
                raise ValueError(f"clock mode {cfg.clock!r} needs horizon_s (the env's episode "
                                 "length); build the policy with for_env(path, env)")
            layout = self.layout
            if cfg.levels != "absolute" and layout is None:
                layout = cfg.observation_layout()
            obs = transform_observations(obs, cfg.clock, self.horizon_s or 1.0,
                                         cfg.clock_horizon_s, cfg.levels, layout)
        return obs


class PPOPolicy(SavedPolicy):
    """A saved SB3 PPO model as a decentralised swarm policy (see the module docstring).

    Args:
        path: run directory or model ``.zip`` (VecNormalize statistics and ``config.json`` are
            found beside it).
        layout: the env's observation layout (checked against the model's input size).
        horizon_s: the env's episode length in robot time (needed by the ``absolute`` and
            ``episode`` clock modes; ``make_policy`` passes the env's).
        deterministic: True: the most likely action of every component (``sampling="none"``);
            False: sample every component (``"all"``).
        sampling: ``"none"``, ``"motion"`` (sample the motion, the most likely update rule and
            signal) or ``"all"``; default: the run's ``deploy_sampling`` (``"none"`` for runs
            without it). Samples come from the policy's own generator, seeded by
            :meth:`reset`, so seeded episodes repeat exactly.
        torch_threads: sets torch's (process-wide) thread count; default 1, because on a swarm's
            small batch more threads only add contention (7x slower on 2 busy cores); None
            leaves it alone.
        trust_pickle: a run without the data-only policy (``policy.json`` / ``.npz``,
            :mod:`kilo_env.training.policy_data`) is loaded from its pickles only if True
            (default: the ``KILO_ENV_TRUST_PICKLE`` environment variable is ``1``); never
            for files you did not make yourself: unpickling runs their code.
    """

    @classmethod
    def loaded_files(cls, path: str | os.PathLike) -> list[Path]:
        """The policy data (``policy.json`` / ``.npz``), the model ``.zip``, the VecNormalize
        ``.pkl`` beside it and the ``config.json`` it is read with (both places one is looked
        for, if there is none)."""
        model, _, config = resolve_run_files(path)
        configs = [config] if config is not None else [model.parent / CONFIG_FILE,
                                                       model.parent.parent / CONFIG_FILE]
        return [*data_paths(model), model, normalize_path_of(model), *configs]

    def __init__(self, path: str | os.PathLike, layout: ObservationLayout | None = None,
                 horizon_s: float | None = None, deterministic: bool | None = None,
                 torch_threads: int | None = 1, sampling: str | None = None,
                 trust_pickle: bool | None = None):
        try:
            import stable_baselines3  # noqa: F401
            import torch
        except ImportError as err:
            if missing_module(err) is None:
                raise
            raise ImportError(training_extra_message("a ppo:PATH policy", err),
                              name=err.name) from None

        if torch_threads is not None:
            torch.set_num_threads(int(torch_threads))
        model_path, norm_path, config_path = resolve_run_files(path)
        self.path = model_path
        self.train_config = TrainConfig.load(config_path) if config_path is not None else None
        cfg = self.train_config
        if norm_path is None and cfg is not None and cfg.norm_obs:
            raise ValueError(
                f"{normalize_path_of(model_path)} is missing: {config_path} says the model "
                f"{model_path} was trained on normalised observations (norm_obs), and without "
                "the statistics it would act on observations it never saw; copy the .pkl "
                "beside the model")
        data_json = data_paths(model_path)[0]
        if data_json.is_file():  # the data-only policy: no pickle is read
            data = load_policy_data(data_json)
            self.model = SimpleNamespace(policy=data.policy,
                                         observation_space=data.observation_space,
                                         action_space=data.action_space)
            self.normalize = data.normalize
            if self.normalize is None and cfg is not None and cfg.norm_obs:
                raise ValueError(f"{data_json} holds no normalisation statistics, but "
                                 f"{config_path} says the model was trained on normalised "
                                 "observations (norm_obs)")
            self.loaded_pickles = False
        else:
            if not trust_pickle_enabled(trust_pickle):
                raise ValueError(
                    f"{model_path} has no data-only policy ({data_json.name} and its .npz, "
                    "written by kilo-env train since issue 19); loading the .zip and the "
                    ".pkl beside it unpickles them, which runs any code their author put "
                    "in: only for files you trust, pass --trust-pickle (trust_pickle=True, "
                    f"or {TRUST_ENV}=1)")
            self.model = load_model(model_path)
            if norm_path is None and cfg is None:
                warnings.warn(f"no {CONFIG_FILE} and no {NORMALIZE_FILE} beside {model_path}: "
                              "running the model on unnormalised observations (right only if "
                              "it was trained without VecNormalize)", stacklevel=3)
            self.normalize = (load_normalize_stats(norm_path) if norm_path is not None
                              else None)
            self.loaded_pickles = True
        obs_space = self.model.observation_space
        if getattr(obs_space, "shape", None) is None or len(obs_space.shape) != 1:
            raise ValueError(f"{model_path} takes observations of shape "
                             f"{getattr(obs_space, 'shape', None)}, not a kilo_env "
                             "observation vector")
        self.obs_dim = int(obs_space.shape[0])
        if getattr(self.model.action_space, "nvec", None) is None:
            raise ValueError(f"{model_path} acts in {self.model.action_space}, not kilo_env's "
                             "MultiDiscrete actions")
        if self.normalize is not None and np.shape(self.normalize.obs_rms.mean) != (
                self.obs_dim,):
            raise ValueError(f"{norm_path} holds statistics of "
                             f"{np.shape(self.normalize.obs_rms.mean)} observations, the model "
                             f"{model_path} takes {self.obs_dim}")
        if layout is not None and layout.size != self.obs_dim:
            raise ValueError(f"the model at {model_path} takes {self.obs_dim} observation "
                             f"values, the env gives {layout.size} (n_signals / "
                             "max_neighbours differ from kilo_env.training)")
        self.layout = layout
        self.horizon_s = horizon_s
        if deterministic is not None and sampling is not None:
            raise ValueError("pass either deterministic= or sampling=, not both")
        if sampling is None:
            if deterministic is not None:
                sampling = "none" if deterministic else "all"
            else:
                cfg = self.train_config
                sampling = cfg.deploy_sampling if cfg is not None else "none"
        if sampling not in SAMPLING_MODES:
            raise ValueError(f"sampling must be one of {SAMPLING_MODES}, got {sampling!r}")
        self.sampling = sampling
        self.deterministic = sampling == "none"
        self.n_agents = 0
        self._generator = None

    def reset(self, seed: int | None, n_agents: int) -> None:
        import torch

        self.n_agents = check_n_agents(n_agents)
        self._generator = torch.Generator()
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(int(np.random.SeedSequence([int(seed), SAMPLING_STREAM])
                                            .generate_state(1)[0]))

    def preprocess(self, observations: np.ndarray) -> np.ndarray:
        """The observations as the network saw them in training."""
        obs = self._training_view(observations)
        norm = self.normalize
        if norm is not None and norm.norm_obs:
            rms = norm.obs_rms
            obs = np.clip((obs - rms.mean) / np.sqrt(rms.var + norm.epsilon),
                          -norm.clip_obs, norm.clip_obs).astype(np.float32)
        return obs

    def probabilities(self, observations: np.ndarray) -> list[np.ndarray]:
        """The network's distribution of every action component for observations ``(n, D)``:
        one ``(n, n_k)`` float64 array of probabilities per component."""
        import torch

        obs = np.atleast_2d(np.asarray(observations, dtype=np.float32))
        with torch.no_grad():
            dist = self.model.policy.get_distribution(torch.as_tensor(self.preprocess(obs)))
        return [d.probs.numpy().astype(np.float64) for d in dist.distribution]

    def act(self, observations: np.ndarray) -> np.ndarray:
        obs = check_observations(observations, self.n_agents, self.obs_dim)
        if self.n_agents == 0:
            return np.zeros((0, 3), dtype=np.int64)
        if self.sampling == "none":
            actions, _ = self.model.policy.predict(self.preprocess(obs), deterministic=True)
            return np.asarray(actions, dtype=np.int64).reshape(self.n_agents, -1)
        import torch

        if self._generator is None:
            self.reset(None, self.n_agents)
        return policy_actions(self.model.policy, torch.as_tensor(self.preprocess(obs)),
                              self.sampling, self._generator)
