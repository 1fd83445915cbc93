"""The configuration of one training run: env, curriculum, PPO and run settings.

One :class:`TrainConfig` (plain dataclasses, JSON/TOML-able) describes a run completely and is
saved beside it as ``DIR/config.json``; ``kilo-env train --config FILE`` reads the same format
(JSON, or TOML with the same keys), and CLI flags override single values.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.checks import is_number
from kilo_env.env_config import env_config_from_kwargs
from kilo_env.observation import ObservationLayout
from kilo_env.reward import REWARD_TERMS
from kilo_env.training.common import LEVEL_MODES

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


def _teacher_names() -> tuple[str, ...]:
    """The scripted policies a warm start can imitate."""
    from kilo_env.baselines import POLICY_NAMES

    return (*POLICY_NAMES, "level")


# ------------------------------------------------------------------------------ checks
# Each converts a valid value (int() / float() / bool) and raises TypeError for a value of
# the wrong kind, ValueError for one out of range, naming the field.
def _int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if not is_number(value):
        raise TypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    if not math.isfinite(value) or int(value) != value:
        raise ValueError(f"{name} must be an integer, got {value!r}")
    out = int(value)
    if out < low or (high is not None and out > high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be an integer {allowed}, got {value!r}")
    return out


def _float(name: str, value: Any, low: float, high: float = math.inf,
           low_open: bool = False, high_open: bool = False) -> float:
    if not is_number(value):
        raise TypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    out = float(value)
    inside = ((low < out if low_open else low <= out)
              and (out < high if high_open else out <= high))
    if not math.isfinite(out) or not inside:
        if high == math.inf:
            allowed = f"> {low:g}" if low_open else f">= {low:g}"
        else:
            allowed = (f"in {'(' if low_open else '['}{low:g}, {high:g}"
                       f"{')' if high_open else ']'}")
        raise ValueError(f"{name} must be a finite number {allowed}, got {value!r}")
    return out


def _bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be true or false, got {value!r} ({type(value).__name__})")
    return bool(value)


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def _mapping(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise TypeError(f"{name} must be a mapping (a JSON object / TOML table), got "
                        f"{value!r} ({type(value).__name__})")
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise TypeError(f"{name}: keys must be strings, got {bad!r}")
    return dict(value)


def _build(cls: type, value: Any, name: str) -> Any:
    """``value`` (a ``cls`` or a mapping of its fields) as a validated ``cls``; errors name
    ``name``."""
    if isinstance(value, cls):
        value.validate(name)
        return value
    data = _mapping(name, value)
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"{name}: unknown key(s) {unknown}; allowed: {known}")
    obj = cls.__new__(cls)
    for f in dataclasses.fields(cls):
        default = (f.default_factory() if f.default_factory is not dataclasses.MISSING
                   else f.default)
        setattr(obj, f.name, data.get(f.name, default))
    obj.validate(name)
    return obj


SEED_MAX = 2**32 - 1
"""Largest run seed (numpy's legacy seeding, which SB3 uses, takes 32-bit seeds)."""


@dataclass
class Stage:
    """One curriculum stage: swarm size and episode length for a share of the steps."""

    n_robots: int = 40
    max_cycles: int = 400
    fraction: float = 1.0
    """Share of ``total_steps`` spent in this stage (the shares are normalised)."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, name: str = "Stage") -> None:
        """Convert and check every field (TypeError / ValueError naming it)."""
        self.n_robots = _int(f"{name}.n_robots", self.n_robots, 1)
        self.max_cycles = _int(f"{name}.max_cycles", self.max_cycles, 1)
        self.fraction = _float(f"{name}.fraction", self.fraction, 0.0, low_open=True)


@dataclass
class PPOSettings:
    """Keywords of :class:`stable_baselines3.PPO` (and the MLP's layer sizes)."""

    learning_rate: float = 3e-4
    """A constant (schedules are not supported: the config is plain JSON/TOML)."""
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

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, name: str = "ppo") -> None:
        """Convert and check every field (TypeError / ValueError naming it)."""
        self.learning_rate = _float(f"{name}.learning_rate", self.learning_rate, 0.0,
                                    low_open=True)
        self.n_steps = _int(f"{name}.n_steps", self.n_steps, 1)
        # SB3 normalises the advantages of every minibatch: a minibatch of 1 gives NaN
        self.batch_size = _int(f"{name}.batch_size", self.batch_size, 2)
        self.n_epochs = _int(f"{name}.n_epochs", self.n_epochs, 1)
        self.gamma = _float(f"{name}.gamma", self.gamma, 0.0, 1.0, low_open=True)
        self.gae_lambda = _float(f"{name}.gae_lambda", self.gae_lambda, 0.0, 1.0)
        self.clip_range = _float(f"{name}.clip_range", self.clip_range, 0.0, low_open=True)
        self.ent_coef = _float(f"{name}.ent_coef", self.ent_coef, 0.0)
        self.vf_coef = _float(f"{name}.vf_coef", self.vf_coef, 0.0)
        self.max_grad_norm = _float(f"{name}.max_grad_norm", self.max_grad_norm, 0.0,
                                    low_open=True)
        if self.target_kl is not None:
            self.target_kl = _float(f"{name}.target_kl", self.target_kl, 0.0, low_open=True)
        arch = self.net_arch
        if isinstance(arch, str | bytes | Mapping) or not isinstance(arch, Sequence):
            raise TypeError(f"{name}.net_arch must be a list of layer sizes, got {arch!r}")
        if not arch:
            raise ValueError(f"{name}.net_arch must list at least one hidden layer, got []")
        if len(arch) > MAX_HIDDEN_LAYERS:
            raise ValueError(f"{name}.net_arch has {len(arch)} hidden layers; at most "
                             f"{MAX_HIDDEN_LAYERS} (a per-robot controller; a Kilobot holds "
                             "two layers of at most 84 units, docs/FIRMWARE.md)")
        self.net_arch = [_int(f"{name}.net_arch[{i}]", n, 1, MAX_LAYER_WIDTH)
                         for i, n in enumerate(arch)]


MAX_LAYER_WIDTH = 4096
"""Widest hidden layer ``net_arch`` accepts: 4096 x 4096 float32 weights are already 64 MB
per layer for a controller of one robot's 75 inputs (the Kilobot holds 84 units)."""
MAX_HIDDEN_LAYERS = 8

WARM_START_KEYS = ("teacher", "rounds", "epochs", "learning_rate", "n_robots", "max_cycles",
                   "dagger_rounds", "dagger_epochs", "teacher_kwargs")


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
    """Run seed, 0 .. 2**32 - 1."""
    checkpoint_every: int = 200_000
    """Agent-steps between checkpoints (one is also written at the end of every stage)."""
    torch_threads: int = 1
    clock: str = "mask"
    """See :data:`CLOCK_MODES`."""
    clock_horizon_s: float = 1000.0
    levels: str = "absolute"
    """How the policy sees light levels, see :data:`~kilo_env.training.common.LEVEL_MODES`."""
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
    last stage's robots and 1000 steps), ``dagger_rounds`` (DAgger rounds after the cloning,
    each ``rounds`` episodes of the student labelled by the teacher; default 0) and
    ``dagger_epochs`` (passes over all the data after each, default 3) and
    ``teacher_kwargs`` (the teacher's keywords, e.g. ``{"variant": "text"}``)."""
    deploy_sampling: str = "none"
    """How ``ppo:DIR`` policies act after training, see :data:`SAMPLING_MODES`."""
    select_episodes: int = 0
    """Checkpoint selection (:mod:`kilo_env.training.select`): > 0 keeps every checkpoint
    and makes the final model the one with the lowest mean spatial E_A on the ``train``
    suite, ``select_episodes`` episodes per field; 0: the final model is the last one."""
    select_max_cycles: int | None = None
    """Length of the selection episodes; None: the suite's (1000 steps). Shorter ones are for
    tests and quick runs."""
    ppo: PPOSettings = field(default_factory=PPOSettings)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Convert and check every field, the nested ones (stages, PPO settings, warm start,
        env keywords) too, and their consistency, before any training starts: TypeError for a
        value of the wrong kind, ValueError for one out of range, each naming the field.
        Runs at construction; :func:`~kilo_env.training.train.train` runs it again (a field
        may have been changed since)."""
        self.env = _mapping("env", self.env)
        curriculum = self.curriculum
        if isinstance(curriculum, str | bytes | Mapping) or not isinstance(curriculum,
                                                                           Sequence):
            raise TypeError(f"curriculum must be a list of stages, got {curriculum!r}")
        if not curriculum:
            raise ValueError("curriculum needs at least one stage")
        self.curriculum = [_build(Stage, s, f"curriculum[{k}]")
                           for k, s in enumerate(curriculum)]
        self.ppo = _build(PPOSettings, self.ppo, "ppo")
        for name in ("n_slots", "total_steps", "checkpoint_every", "torch_threads"):
            setattr(self, name, _int(name, getattr(self, name), 1))
        self.seed = _int("seed", self.seed, 0, SEED_MAX)
        self.select_episodes = _int("select_episodes", self.select_episodes, 0)
        if self.select_max_cycles is not None:
            self.select_max_cycles = _int("select_max_cycles", self.select_max_cycles, 1)
        self.deploy_sampling = _choice("deploy_sampling", self.deploy_sampling,
                                       SAMPLING_MODES)
        self.clock = _choice("clock", self.clock, CLOCK_MODES)
        self.clock_horizon_s = _float("clock_horizon_s", self.clock_horizon_s, 0.0,
                                      low_open=True)
        self.levels = _choice("levels", self.levels, LEVEL_MODES)
        for name in ("norm_obs", "norm_reward", "reward_scale_by_n"):
            setattr(self, name, _bool(name, getattr(self, name)))
        weights = _mapping("shared_reward_weights", self.shared_reward_weights)
        for term, w in weights.items():
            if term not in REWARD_TERMS:
                raise ValueError(f"shared_reward_weights: unknown term {term!r}; allowed: "
                                 f"{REWARD_TERMS}")
            weights[term] = _float(f"shared_reward_weights[{term!r}]", w, 0.0)
        self.shared_reward_weights = weights
        for key in ("n_robots", "max_cycles"):
            if key in self.env:
                raise ValueError(f"set {key} per curriculum stage, not in env")
        for k, stage in enumerate(self.curriculum):
            if self.n_slots % stage.n_robots:
                raise ValueError(f"curriculum[{k}].n_robots={stage.n_robots} must divide "
                                 f"n_slots={self.n_slots}")
            try:  # validates the env keywords
                env_config_from_kwargs(**self.stage_env_kwargs(k))
            except (TypeError, ValueError) as err:
                raise type(err)(f"env (stage {k}): {err}") from None
        self.warm_start = _mapping("warm_start", self.warm_start)
        self.warm_start_settings()
        rollout = self.n_slots * self.ppo.n_steps
        if self.ppo.batch_size > rollout:
            raise ValueError(f"ppo.batch_size {self.ppo.batch_size} exceeds the rollout size "
                             f"{rollout} (n_slots {self.n_slots} x ppo.n_steps "
                             f"{self.ppo.n_steps})")

    def warm_start_settings(self) -> dict[str, Any] | None:
        """The imitation settings with their defaults filled in, or None (no warm start);
        ValueError naming a bad key or value."""
        if not isinstance(self.warm_start, Mapping):
            raise TypeError(f"warm_start must be a mapping, got {self.warm_start!r}")
        if not self.warm_start:
            return None
        defaults = {"teacher": "paper", "rounds": 2, "epochs": 6, "learning_rate": 1e-3,
                    "n_robots": self.curriculum[-1].n_robots, "max_cycles": 1000,
                    "dagger_rounds": 0, "dagger_epochs": 3, "teacher_kwargs": {}}
        unknown = sorted(set(self.warm_start) - set(defaults))
        if unknown:
            raise ValueError(f"warm_start: unknown key(s) {unknown}; allowed: {sorted(defaults)}")
        out = {**defaults, **self.warm_start}
        teachers = _teacher_names()
        if not isinstance(out["teacher"], str) or out["teacher"] not in teachers:
            raise ValueError(f"warm_start.teacher must be a scripted policy name, one of "
                             f"{teachers}, got {out['teacher']!r}")
        for key in ("rounds", "epochs", "n_robots", "max_cycles"):
            out[key] = _int(f"warm_start.{key}", out[key], 1)
        out["teacher_kwargs"] = _mapping("warm_start.teacher_kwargs", out["teacher_kwargs"])
        try:  # the teacher's own checks, e.g. an unknown PaperParams field
            from kilo_env.baselines import make_policy

            make_policy(out["teacher"], **out["teacher_kwargs"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"warm_start.teacher_kwargs: {err}") from None
        out["dagger_rounds"] = _int("warm_start.dagger_rounds", out["dagger_rounds"], 0)
        out["dagger_epochs"] = _int("warm_start.dagger_epochs", out["dagger_epochs"], 1)
        out["learning_rate"] = _float("warm_start.learning_rate", out["learning_rate"], 0.0,
                                      low_open=True)
        if self.n_slots % out["n_robots"]:
            raise ValueError(f"warm_start.n_robots={out['n_robots']} must divide "
                             f"n_slots={self.n_slots}")
        return out

    # ------------------------------------------------------------------ stages
    def stage_env_kwargs(self, k: int) -> dict[str, Any]:
        """The ParallelEnv keywords of stage ``k``."""
        stage = self.curriculum[k]
        return {**self.env, "n_robots": stage.n_robots, "max_cycles": stage.max_cycles}

    def observation_layout(self) -> ObservationLayout:
        """The observation layout of the policy's env (the last stage's)."""
        cfg = env_config_from_kwargs(**self.stage_env_kwargs(len(self.curriculum) - 1))
        return ObservationLayout(cfg.swarm.n_signals, cfg.max_neighbours)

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
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        data = _mapping("config", data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config key(s) {unknown}; allowed: {sorted(known)}")
        if isinstance(data.get("ppo"), Mapping):
            ppo_known = {f.name for f in dataclasses.fields(PPOSettings)}
            bad = sorted(set(data["ppo"]) - ppo_known)
            if bad:
                raise ValueError(f"unknown ppo key(s) {bad}; allowed: {sorted(ppo_known)}")
        return cls(**data)

    @classmethod
    def load(cls, path: str | os.PathLike) -> TrainConfig:
        """Read a JSON or TOML (``.toml``) config file; ValueError / TypeError naming the file
        for one that does not parse or holds a bad config."""
        path = Path(path)
        try:
            if path.suffix == ".toml":
                with open(path, "rb") as fh:
                    data = tomllib.load(fh)
            else:
                with open(path, encoding="utf-8") as fh:
                    data = json.load(fh)
        except (ValueError, UnicodeDecodeError) as err:  # JSONDecodeError, TOMLDecodeError
            raise ValueError(f"{path} is not a valid {'TOML' if path.suffix == '.toml' else 'JSON'}"
                             f" config file: {err}") from None
        try:
            return cls.from_dict(data)
        except (TypeError, ValueError) as err:
            raise type(err)(f"{path}: {err}") from None

    def save(self, path: str | os.PathLike) -> None:
        """Write the config as JSON, atomically (a temporary file renamed into place)."""
        from kilo_env.atomic import atomic_write

        with atomic_write(path) as fh:
            json.dump(self.to_dict(), fh, indent=2)
            fh.write("\n")


def check_resume_config(config: TrainConfig, run_dir: Path,
                        config_file: str = "config.json") -> TrainConfig:
    """The saved config of the run in ``run_dir``, after checking that ``config`` matches it in
    everything but ``total_steps`` (ValueError naming what differs). Writes nothing."""
    path = Path(run_dir) / config_file
    if not path.is_file():
        raise ValueError(f"resume: {path} does not exist (nothing to resume)")
    saved = TrainConfig.load(path)
    saved_dict, wanted = saved.to_dict(), config.to_dict()
    differ = sorted(k for k in wanted if k != "total_steps" and wanted[k] != saved_dict[k])
    if differ:
        raise ValueError(f"resume: {differ} differ from {path}; resume "
                         "with the saved config (only total_steps may change)")
    return saved


def save_for_run(config: TrainConfig, run_dir: Path, resume: bool,
                 config_file: str = "config.json") -> None:
    """Write ``config`` to ``run_dir``; when resuming, first check that it matches the saved
    config in everything but ``total_steps`` (ValueError naming what differs)."""
    if resume:
        check_resume_config(config, run_dir, config_file)
    config.save(Path(run_dir) / config_file)
