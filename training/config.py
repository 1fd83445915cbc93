"""The configuration of one training run: env, curriculum, PPO and run settings.

One :class:`TrainConfig` (plain dataclasses, JSON/TOML-able) describes a run completely and is
saved beside it as ``DIR/config.json``; ``kilo-env train --config FILE`` reads the same format
(JSON, or TOML with the same keys), and CLI flags override single values.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kilo_env.checks import int_at_least, number_above, number_at_least
from kilo_env.env_config import env_config_from_kwargs
from kilo_env.reward import REWARD_TERMS

SAMPLING_MODES = ("none", "motion", "all")
"""How a deployed policy picks actions from its distributions: ``none`` the most likely of
every component, ``motion`` samples the motion and takes the most likely update rule and
signal (a random walk stays random while the estimation decisions are firm), ``all``
samples every component."""
CLOCK_MODES = ("mask", "absolute", "episode")
"""How the policy sees the observation's clock slot: ``mask`` zeroes it (a time-invariant
policy, the same whatever the episode length), ``absolute`` rescales it to robot time /
``clock_horizon_s`` (clipped to 1) so it means the same in every episode length, ``episode``
keeps the env's time / episode length."""


@dataclass
class Stage:
    """One curriculum stage: swarm size and episode length for a share of the steps."""

    n_robots: int = 40
    max_cycles: int = 400
    fraction: float = 1.0
    """Share of ``total_steps`` spent in this stage (the shares are normalised)."""


@dataclass
class PPOSettings:
    """Keywords of :class:`stable_baselines3.PPO` (and the MLP's layer sizes)."""

    learning_rate: float = 3e-4
    n_steps: int = 128
    batch_size: int = 8192
    n_epochs: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.005
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    net_arch: list[int] = field(default_factory=lambda: [64, 64])


@dataclass
class TrainConfig:
    """Everything a training run needs; see the field docs."""

    env: dict[str, Any] = field(default_factory=lambda: {"field": "radial"})
    """ParallelEnv keywords shared by every stage (a stage sets n_robots and max_cycles)."""
    curriculum: list[Stage] = field(default_factory=lambda: [Stage()])
    """Stages run in order; the last one should be the target swarm size."""
    n_slots: int = 640
    """Env slots (robots) per rollout step; every stage runs ``n_slots // n_robots`` swarms,
    so ``n_robots`` of every stage must divide it (SB3 cannot change num_envs mid-run)."""
    total_steps: int = 1_000_000
    """Agent-steps (samples) to train for, over all stages."""
    seed: int = 0
    checkpoint_every: int = 200_000
    """Agent-steps between checkpoints (one is also written at the end of every stage)."""
    torch_threads: int = 1
    clock: str = "mask"
    """See :data:`CLOCK_MODES`."""
    clock_horizon_s: float = 1000.0
    norm_obs: bool = True
    norm_reward: bool = True
    reward_scale_by_n: bool = True
    """Multiply rewards by the swarm size, so that a robot's local share (which sums over the
    robots to the swarm's value) has the same scale in every stage."""
    shared_reward_weights: dict[str, float] = field(default_factory=dict)
    """Extra shared terms on top of the env's reward: every robot also pays ``w`` times its
    swarm's (unweighted) value of the term, e.g. ``{"lost": 2.0}`` = 2 x the fraction of the
    swarm outside the giant component -- local credit for accuracy, shared credit for
    keeping the swarm together."""
    warm_start: dict[str, Any] = field(default_factory=dict)
    """Imitation before PPO (:mod:`kilo_env.training.imitation`); empty: none. Keys (all
    optional): ``teacher`` (a scripted policy name, default ``"paper"``), ``rounds``
    (teacher episodes per swarm, default 2), ``epochs`` (default 6), ``learning_rate``
    (default 1e-3), ``n_robots`` and ``max_cycles`` of the teacher's episodes (default: the
    last stage's robots and 1000 steps)."""
    deploy_sampling: str = "none"
    """How ``ppo:DIR`` policies act after training, see :data:`SAMPLING_MODES`."""
    ppo: PPOSettings = field(default_factory=PPOSettings)

    def __post_init__(self) -> None:
        self.curriculum = [s if isinstance(s, Stage) else Stage(**s) for s in self.curriculum]
        if isinstance(self.ppo, dict):
            self.ppo = PPOSettings(**self.ppo)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError on an inconsistent config (before any training starts)."""
        if not self.curriculum:
            raise ValueError("curriculum needs at least one stage")
        if self.deploy_sampling not in SAMPLING_MODES:
            raise ValueError(f"deploy_sampling must be one of {SAMPLING_MODES}, got "
                             f"{self.deploy_sampling!r}")
        if self.clock not in CLOCK_MODES:
            raise ValueError(f"clock must be one of {CLOCK_MODES}, got {self.clock!r}")
        for name in ("n_slots", "total_steps", "checkpoint_every", "torch_threads"):
            int_at_least(name, getattr(self, name), 1)
        for term, w in self.shared_reward_weights.items():
            if term not in REWARD_TERMS:
                raise ValueError(f"shared_reward_weights: unknown term {term!r}; allowed: "
                                 f"{REWARD_TERMS}")
            number_at_least(f"shared_reward_weights[{term!r}]", w, 0)
        for key in ("n_robots", "max_cycles"):
            if key in self.env:
                raise ValueError(f"set {key} per curriculum stage, not in env")
        for k, stage in enumerate(self.curriculum):
            if stage.fraction <= 0:
                raise ValueError(f"stage {k}: fraction must be > 0, got {stage.fraction}")
            if self.n_slots % stage.n_robots:
                raise ValueError(f"stage {k}: n_robots={stage.n_robots} must divide "
                                 f"n_slots={self.n_slots}")
            env_config_from_kwargs(**self.stage_env_kwargs(k))  # validates the env keywords
        self.warm_start_settings()
        if self.ppo.batch_size > self.n_slots * self.ppo.n_steps:
            raise ValueError(f"ppo.batch_size {self.ppo.batch_size} exceeds the rollout size "
                             f"{self.n_slots * self.ppo.n_steps}")

    def warm_start_settings(self) -> dict[str, Any] | None:
        """The imitation settings with their defaults filled in, or None (no warm start);
        ValueError naming a bad key or value."""
        if not isinstance(self.warm_start, dict):
            raise ValueError(f"warm_start must be a dict, got {self.warm_start!r}")
        if not self.warm_start:
            return None
        defaults = {"teacher": "paper", "rounds": 2, "epochs": 6, "learning_rate": 1e-3,
                    "n_robots": self.curriculum[-1].n_robots, "max_cycles": 1000}
        unknown = sorted(set(self.warm_start) - set(defaults))
        if unknown:
            raise ValueError(f"warm_start: unknown key(s) {unknown}; allowed: {sorted(defaults)}")
        out = {**defaults, **self.warm_start}
        if not isinstance(out["teacher"], str) or ":" in out["teacher"]:
            raise ValueError(f"warm_start.teacher must be a scripted policy name, got "
                             f"{out['teacher']!r}")
        for key in ("rounds", "epochs", "n_robots", "max_cycles"):
            int_at_least(f"warm_start.{key}", out[key], 1)
        number_above("warm_start.learning_rate", out["learning_rate"], 0.0)
        if self.n_slots % out["n_robots"]:
            raise ValueError(f"warm_start.n_robots={out['n_robots']} must divide "
                             f"n_slots={self.n_slots}")
        return out

    # ------------------------------------------------------------------ stages
    def stage_env_kwargs(self, k: int) -> dict[str, Any]:
        """The ParallelEnv keywords of stage ``k``."""
        stage = self.curriculum[k]
        return {**self.env, "n_robots": stage.n_robots, "max_cycles": stage.max_cycles}

    def stage_bounds(self) -> list[int]:
        """Cumulative agent-step at which every stage ends (the last equals total_steps)."""
        total = sum(s.fraction for s in self.curriculum)
        bounds, acc = [], 0.0
        for stage in self.curriculum:
            acc += stage.fraction
            bounds.append(round(self.total_steps * acc / total))
        bounds[-1] = self.total_steps
        return bounds

    # ------------------------------------------------------------------ (de)serialise
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config key(s) {unknown}; allowed: {sorted(known)}")
        data = dict(data)
        if "ppo" in data:
            ppo_known = {f.name for f in dataclasses.fields(PPOSettings)}
            bad = sorted(set(data["ppo"]) - ppo_known)
            if bad:
                raise ValueError(f"unknown ppo key(s) {bad}; allowed: {sorted(ppo_known)}")
        return cls(**data)

    @classmethod
    def load(cls, path: str | os.PathLike) -> TrainConfig:
        """Read a JSON or TOML (``.toml``) config file."""
        path = Path(path)
        if path.suffix == ".toml":
            with open(path, "rb") as fh:
                return cls.from_dict(tomllib.load(fh))
        with open(path) as fh:
            return cls.from_dict(json.load(fh))

    def save(self, path: str | os.PathLike) -> None:
        from kilo_env.atomic import atomic_write

        with atomic_write(path) as fh:
            json.dump(self.to_dict(), fh, indent=2)
            fh.write("\n")


def save_for_run(config: TrainConfig, run_dir: Path, resume: bool,
                 config_file: str = "config.json") -> None:
    """Write ``config`` to ``run_dir``; when resuming, first check that it matches the saved
    config in everything but ``total_steps`` (ValueError naming what differs)."""
    path = Path(run_dir) / config_file
    if resume:
        if not path.is_file():
            raise ValueError(f"resume: {path} does not exist")
        saved = TrainConfig.load(path).to_dict()
        wanted = config.to_dict()
        differ = sorted(k for k in wanted if k != "total_steps" and wanted[k] != saved[k])
        if differ:
            raise ValueError(f"resume: {differ} differ from {path}; resume "
                             "with the saved config (only total_steps may change)")
    config.save(path)
