"""A policy trained with ``kilo-env train --backend rllib`` behind the baselines
:class:`~kilo_env.baselines.policy.Policy` protocol.

``RLlibPolicy(path)`` loads the policy of an RLlib checkpoint and acts for every robot from
that robot's observation row after the same observation transform as in training (clock mode,
normalisation); deterministic by default (the most likely value of each MultiDiscrete
component of the module's ``action_dist_inputs``). By default it reads the data-only form
every checkpoint of ``kilo-env train --backend rllib`` holds (``policy.json`` / ``.npz``,
:mod:`kilo_env.training.rllib_policy_data`: the actor, the SharedObsFilter statistics and the
transform; no pickle, no Ray). A checkpoint without it (written before it existed) is loaded
from its pickles (the shared RLModule, the :class:`~kilo_env.training.rllib_env.SharedObsFilter`
connector, the run's ``config.json``) only with the opt-in ``trust_pickle`` /
``--trust-pickle``. So it runs through the same harness and seeds as every other policy::

    make_policy("rllib:runs/rl", env=env)            # a run directory (its final checkpoint),
    make_policy("rllib:runs/rl/checkpoints/rllib_0000200000", env=env)   # or a checkpoint
    kilo-env evaluate --policy rllib:runs/rl
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.baselines.policy import check_observations
from kilo_env.observation import ObservationLayout
from kilo_env.training.policy import SavedPolicy, check_n_agents
from kilo_env.training.rllib_policy_data import DATA_JSON, DATA_NPZ, load_rllib_policy_data
from kilo_env.trust import TRUST_ENV, trust_pickle_enabled

__all__ = ["RLlibPolicy", "resolve_rllib_checkpoint"]

_MARKER = "rllib_checkpoint.json"


def resolve_rllib_checkpoint(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """``(checkpoint folder, config.json or None)`` for a run directory (its final
    ``rllib/`` checkpoint, else its newest numbered one) or an RLlib checkpoint folder."""
    from kilo_env.training.checkpoint import CHECKPOINT_DIR, CONFIG_FILE, LATEST_FILE
    from kilo_env.training.rllib_backend import FINAL_DIR

    path = Path(path)
    ckpt = None
    if (path / _MARKER).is_file():
        ckpt = path
    elif (path / FINAL_DIR / _MARKER).is_file():
        ckpt = path / FINAL_DIR
    elif (path / CHECKPOINT_DIR / LATEST_FILE).is_file():
        latest = json.loads((path / CHECKPOINT_DIR / LATEST_FILE).read_text())
        candidate = path / CHECKPOINT_DIR / str(latest.get("model", ""))
        if latest.get("backend") == "rllib" and (candidate / _MARKER).is_file():
            ckpt = candidate
    if ckpt is None:
        raise ValueError(f"no RLlib checkpoint at {path} (give a run directory of "
                         "kilo-env train --backend rllib, or a checkpoint folder)")
    config = next((p for p in (ckpt.parent / CONFIG_FILE, ckpt.parent.parent / CONFIG_FILE)
                   if p.is_file()), None)
    return ckpt, config


class RLlibPolicy(SavedPolicy):
    """A saved RLlib PPO checkpoint as a decentralised swarm policy (module docstring).

    Args:
        path: run directory or checkpoint folder.
        layout: the env's observation layout (checked against the module's input size).
        horizon_s: the env's episode length in robot time (for the ``absolute`` and
            ``episode`` clock modes; ``make_policy`` passes the env's).
        deterministic: most likely actions (default); False samples them with a generator
            seeded by :meth:`reset`.
        torch_threads: torch's (process-wide) thread count; default 1 (a swarm's batch is
            small); None leaves it alone.
        trust_pickle: a checkpoint without the data-only form is loaded from its pickles only
            if True (default: ``KILO_ENV_TRUST_PICKLE`` is ``1``); unpickling runs any code
            the files' author put in them.
    """

    @classmethod
    def loaded_files(cls, path: str | os.PathLike) -> list[Path]:
        """The data form (``policy.json`` / ``.npz`` in the checkpoint folder) if it is there;
        else every file of the folder (hidden ones left out) and the ``config.json`` it is
        read with (both places one is looked for, if there is none)."""
        from kilo_env.training.checkpoint import CONFIG_FILE

        ckpt, config = resolve_rllib_checkpoint(path)
        if (ckpt / DATA_JSON).is_file():
            return [ckpt / DATA_JSON, ckpt / DATA_NPZ]
        files = sorted(p for p in ckpt.rglob("*") if p.is_file() and not any(
            part.startswith(".") for part in p.relative_to(ckpt).parts))
        return files + ([config] if config is not None else
                        [ckpt.parent / CONFIG_FILE, ckpt.parent.parent / CONFIG_FILE])

    def __init__(self, path: str | os.PathLike, layout: ObservationLayout | None = None,
                 horizon_s: float | None = None, deterministic: bool = True,
                 torch_threads: int | None = 1, trust_pickle: bool | None = None):
        import torch

        if torch_threads is not None:
            torch.set_num_threads(int(torch_threads))
        ckpt, config_path = resolve_rllib_checkpoint(path)
        self.path = ckpt
        self.module = self.actor = self.obs_filter = self.transform = None
        self.train_config = None
        if (ckpt / DATA_JSON).is_file():  # the data form: no pickle, no Ray
            data = load_rllib_policy_data(ckpt / DATA_JSON)
            self.actor, self.obs_filter, self.transform = data.actor, data.obs_filter, \
                data.transform
            self.obs_dim, self.nvec = data.obs_dim, data.nvec
            self.loaded_pickles = False
        else:
            if not trust_pickle_enabled(trust_pickle):
                raise ValueError(
                    f"{ckpt} has no data-only policy ({DATA_JSON} / {DATA_NPZ}, written in "
                    "every checkpoint by kilo-env train --backend rllib since issue 19); its "
                    "module and connector states are pickles, and unpickling runs any code "
                    "their author put in them: only for a checkpoint you trust, pass "
                    f"--trust-pickle (trust_pickle=True, or {TRUST_ENV}=1)")
            self._load_pickles(ckpt, config_path)
            self.loaded_pickles = True
        if layout is not None and layout.size != self.obs_dim:
            raise ValueError(f"the RLlib policy at {ckpt} takes {self.obs_dim} observation "
                             f"values, the env gives {layout.size} (n_signals / "
                             "max_neighbours differ from kilo_env.training)")
        if layout is not None and int(self.nvec[-1]) != layout.n_signals:
            raise ValueError(f"the RLlib policy at {ckpt} emits {self.nvec[-1]} signals, the "
                             f"env has {layout.n_signals}")
        self.layout = layout
        self.horizon_s = horizon_s
        self.deterministic = bool(deterministic)
        self.n_agents = 0
        self._generator = torch.Generator()

    def _load_pickles(self, ckpt: Path, config_path: Path | None) -> None:
        """The RLModule, the SharedObsFilter and the run's config.json (pickles: the
        opt-in path)."""
        from ray.rllib.connectors.env_to_module import EnvToModulePipeline
        from ray.rllib.core.rl_module.rl_module import RLModule

        from kilo_env.training.config import TrainConfig
        from kilo_env.training.rllib_backend import MODULE_ID
        from kilo_env.training.rllib_env import SharedObsFilter

        self.module = RLModule.from_checkpoint(
            ckpt / "learner_group" / "learner" / "rl_module" / MODULE_ID)
        self.module.eval()
        connector_dir = ckpt / "env_runner" / "env_to_module_connector"
        if connector_dir.is_dir():
            pipeline = EnvToModulePipeline.from_checkpoint(connector_dir)
            self.obs_filter = next((c for c in pipeline.connectors
                                    if isinstance(c, SharedObsFilter)), None)
        self.train_config = TrainConfig.load(config_path) if config_path is not None else None
        self.obs_dim = int(self.module.observation_space.shape[0])
        self.nvec = np.asarray(self.module.action_space.nvec, dtype=np.int64)

    def _view_settings(self) -> Any:
        """The data form's transform, else the run's TrainConfig (the pickle path)."""
        return self.transform if self.transform is not None else self.train_config

    def reset(self, seed: int | None, n_agents: int) -> None:
        self.n_agents = check_n_agents(n_agents)
        if seed is not None:
            self._generator.manual_seed(int(seed))
        else:
            self._generator.seed()

    def preprocess(self, observations: np.ndarray) -> np.ndarray:
        """The observations as the network saw them in training."""
        obs = self._training_view(observations)
        if self.obs_filter is not None:
            obs = np.asarray(self.obs_filter.normalise(obs), dtype=np.float32)
        return obs

    def logits(self, observations: np.ndarray) -> Any:
        """The module's ``action_dist_inputs`` (a torch tensor ``(n, sum(nvec))``) for raw
        observations ``(n, D)``."""
        import torch

        x = torch.from_numpy(self.preprocess(observations))
        with torch.no_grad():
            if self.actor is not None:
                return self.actor(x)
            return self.module.forward_inference({"obs": x})["action_dist_inputs"]

    def act(self, observations: np.ndarray) -> np.ndarray:
        import torch

        obs = check_observations(observations, self.n_agents, self.obs_dim)
        if self.n_agents == 0:
            return np.zeros((0, 3), dtype=np.int64)
        logits = self.logits(obs)
        parts = torch.split(logits, [int(k) for k in self.nvec], dim=-1)
        if self.deterministic:
            actions = [p.argmax(dim=-1) for p in parts]
        else:
            actions = [torch.multinomial(torch.softmax(p, dim=-1), 1,
                                         generator=self._generator).squeeze(-1)
                       for p in parts]
        return torch.stack(actions, dim=-1).numpy().astype(np.int64)
