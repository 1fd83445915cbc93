"""Typed, validated, frozen configuration of the swarm simulation and of the environment.

Defaults follow ``docs/SOURCES.md``; the docstring of each field names its source:
[K12] Rubenstein et al. 2012 / kilolib, [ARGoS] the ARGoS Kilobot plugin, [fork] the paper's
authors' ARGoS fork, [FW] the authors' firmware for the paper, [Kilombo], [Kilosim], [paper].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kilo_env.checks import int_at_least as _int_at_least
from kilo_env.checks import number_above as _number_above
from kilo_env.checks import number_at_least as _number_at_least
from kilo_env.checks import number_in as _number_in
from kilo_env.fields import (
    Field,
    FieldDistribution,
    field_distribution,
    field_from_dict,
    make_field,
)
from kilo_env.reward import REWARD_TERMS  # declared once, with the terms themselves

REWARD_MODES = ("shared", "local")
RENDER_MODES = ("human", "rgb_array")


@dataclass(frozen=True)
class SwarmConfig:
    """Everything the batched simulation core needs. Units in the names."""

    n_robots: int = 40
    """Robots per swarm [paper: 40]."""
    field: Any = "radial"
    """Light field: a name (see ``kilo_env.fields.FIELD_NAMES``), a Field, a ``field_to_dict``
    dict, an array or a callable ``f(points[..., 2]) -> values[...]`` (stored as a
    :class:`Field`); or ``"random"`` / ``"random:NAME"`` / a FieldDistribution (stored as a
    :class:`FieldDistribution`): every swarm draws a new field at each reset."""
    dt_s: float = 1.0
    """Control step: one decision of every robot [s] ([FW] random-walk choice every ~32 ticks)."""
    substeps: int = 10
    """Physics substeps per control step; contacts are resolved after each ([gym-kilobots])."""
    radius_m: float = 0.0165
    """Body radius [m] [K12: diameter 33 mm]."""
    wheelbase_m: float = 0.025
    """Distance between the two legs that act as wheels [m] [ARGoS: 25 mm]; a turn pivots about
    one of them, so the centre moves on a circle of half this radius."""
    forward_speed_mps: float = 0.01
    """Mean forward speed [m/s] [K12: ~1 cm/s; ARGoS: ~1.1 cm/s]."""
    turn_rate_degps: float = 45.0
    """Mean pivot turn rate [deg/s] [K12: ~45 deg/s; ARGoS: ~41 deg/s]."""
    calibration_spread: float = 0.1
    """Std of each robot's per-leg speed factor around 1 (fixed per robot) [Kilosim: 10 %]."""
    motion_noise: float = 0.5
    """Each leg's speed is multiplied by ``1 + U(-a, a)``, redrawn every control step [fork:
    a = 0.5]. Unequal legs make the heading drift while moving forward."""
    r_comm_m: float = 0.10
    """Communication range [m] [paper, ARGoS: 0.10 m]."""
    message_rate_hz: float = 2.0
    """Broadcasts per second per robot [kilolib: one per 0.5 s]."""
    p_success: float = 0.8
    """Probability that one message from a robot in range is received [Kilombo examples: 0.8]."""
    distance_noise_mm: float = 2.0
    """Std of the distance estimate's Gaussian error [mm] [K12: +-2 mm; Kilombo: 2 mm]."""
    min_distance_mm: float = 33.0
    """Smallest distance a robot reports (touching) [mm] [K12]."""
    light_noise: float = 2.0
    """Std of the light reading's noise [sensor units]; small because the firmware averages
    400 raw readings per sample [FW]."""
    n_signals: int = 4
    """Symbols a message can carry besides the estimate (the paper needs 3: dispersing,
    waiting, sharing)."""
    alpha: float = 0.01
    """Memory of the paper's Eq. 1 [FW: memory 0.01]."""
    neighbour_memory: float = 0.01
    """Memory when averaging neighbours only (phototaxis phase) [FW: 0.01]."""
    firmware_neighbour_weight: float = 0.6
    """Neighbour-mean weight of the firmware's early consensus rule [FW: 0.6]; the rest after
    the memory goes to the own sample."""
    init_spacing_m: float = 0.04
    """Spacing of the dense hexagonal start patch near the centre [m] [paper Fig. 1a]."""
    init_jitter_m: float = 0.004
    """Uniform jitter of each start position [m]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "field", _field_or_error(self.field))
        _int_at_least("n_robots", self.n_robots, 1)
        _int_at_least("substeps", self.substeps, 1)
        _int_at_least("n_signals", self.n_signals, 1)
        for name in ("dt_s", "radius_m", "wheelbase_m", "r_comm_m", "message_rate_hz",
                     "init_spacing_m"):
            _number_above(name, getattr(self, name), 0.0)
        for name in ("forward_speed_mps", "turn_rate_degps", "calibration_spread",
                     "distance_noise_mm", "light_noise", "init_jitter_m"):
            _number_at_least(name, getattr(self, name), 0.0)
        for name in ("alpha", "neighbour_memory", "firmware_neighbour_weight", "p_success"):
            _number_in(name, getattr(self, name), 0.0, 1.0)
        _number_in("motion_noise", self.motion_noise, 0.0, 1.0)
        if self.neighbour_memory + self.firmware_neighbour_weight > 1.0:
            raise ValueError(
                "neighbour_memory + firmware_neighbour_weight must be <= 1, got "
                f"{self.neighbour_memory} + {self.firmware_neighbour_weight}"
            )
        if self.init_spacing_m < 2 * self.radius_m:
            raise ValueError(
                f"init_spacing_m must be >= 2 * radius_m = {2 * self.radius_m} so robots start "
                f"apart, got {self.init_spacing_m}"
            )
        _number_at_least("min_distance_mm", self.min_distance_mm, 0.0)

    @property
    def messages_per_step(self) -> int:
        """Broadcast attempts per robot per control step (at least one)."""
        return max(1, round(self.message_rate_hz * self.dt_s))

    @property
    def turn_rate_radps(self) -> float:
        return math.radians(self.turn_rate_degps)

    @property
    def p_heard(self) -> float:
        """Probability that a robot in range is heard at least once in a control step."""
        return 1.0 - (1.0 - self.p_success) ** self.messages_per_step


@dataclass(frozen=True)
class EnvConfig:
    """The PettingZoo environment around one swarm."""

    swarm: SwarmConfig = field(default_factory=SwarmConfig)
    max_cycles: int = 1200
    """Control steps per episode; the paper's controller needs ~800-1000 s of robot time."""
    max_neighbours: int = 8
    """K: heard neighbours listed in an observation, nearest first."""
    reward: str = "shared"
    """``"shared"``: every agent gets the swarm's reward; ``"local"``: each robot its own
    share, the shares summing to the swarm's reward."""
    reward_weights: Mapping[str, float] = field(
        default_factory=lambda: {"spatial_accuracy": 1.0, "accuracy": 1.0, "lost": 1.0}
    )
    """Weights of the reward terms (each a dimensionless cost, see ``kilo_env.reward``)."""
    render_mode: str | None = None
    render_size_px: int = 480
    render_extent_m: float = 0.7
    """Half-width of the rendered square [m]; robots beyond it are drawn at its edge."""

    def __post_init__(self) -> None:
        if not isinstance(self.swarm, SwarmConfig):
            raise ValueError(f"swarm must be a SwarmConfig, got {type(self.swarm).__name__}")
        _int_at_least("max_cycles", self.max_cycles, 1)
        _int_at_least("max_neighbours", self.max_neighbours, 1)
        _int_at_least("render_size_px", self.render_size_px, 32)
        _number_above("render_extent_m", self.render_extent_m, 0.0)
        if self.reward not in REWARD_MODES:
            raise ValueError(f"reward must be one of {REWARD_MODES}, got {self.reward!r}")
        if self.render_mode is not None and self.render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be None or one of {RENDER_MODES}, got {self.render_mode!r}"
            )
        if not isinstance(self.reward_weights, Mapping):
            raise ValueError(
                f"reward_weights must be a mapping of term -> weight, got {self.reward_weights!r}"
            )
        weights = dict(self.reward_weights)
        for term, w in weights.items():
            if term not in REWARD_TERMS:
                raise ValueError(
                    f"reward_weights has unknown term {term!r}; allowed terms: {REWARD_TERMS}"
                )
            _number_at_least(f"reward_weights[{term!r}]", w, 0.0)
        object.__setattr__(self, "reward_weights", weights)


def env_config_from_kwargs(**kwargs: Any) -> EnvConfig:
    """An :class:`EnvConfig` from flat keywords (any field of EnvConfig or SwarmConfig)."""
    env_names = {f.name for f in dataclasses.fields(EnvConfig)} - {"swarm"}
    swarm_names = {f.name for f in dataclasses.fields(SwarmConfig)}
    unknown = sorted(set(kwargs) - env_names - swarm_names - {"swarm"})
    if unknown:
        raise ValueError(
            f"unknown config keyword(s) {unknown}; allowed: {sorted(env_names | swarm_names)}"
        )
    swarm = kwargs.pop("swarm", None)
    swarm_kwargs = {k: kwargs.pop(k) for k in list(kwargs) if k in swarm_names}
    if swarm is None:
        swarm = SwarmConfig(**swarm_kwargs)
    elif swarm_kwargs:
        swarm = dataclasses.replace(swarm, **swarm_kwargs)
    return EnvConfig(swarm=swarm, **kwargs)


def resolve_env_config(config: EnvConfig | None, kwargs: dict[str, Any]) -> EnvConfig:
    """``config`` itself, or an EnvConfig from the flat keywords; not both."""
    if config is None:
        return env_config_from_kwargs(**kwargs)
    if kwargs:
        raise ValueError(f"pass either config= or keywords, not both (got {sorted(kwargs)})")
    if not isinstance(config, EnvConfig):
        raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
    return config


def field_of(value: Any) -> Field:
    """One fixed field from anything ``field=`` accepts except distributions, or
    ValueError."""
    field = _field_or_error(value)
    if not isinstance(field, Field):
        raise ValueError(f"expected one field, not a distribution, got {value!r}")
    return field


RANDOM_FIELD = "random"
"""``field="random"`` draws every swarm a new field from the ``train`` distribution at each
reset; ``"random:NAME"`` from the distribution preset ``NAME``."""


def _field_or_error(value: Any) -> Field | FieldDistribution:
    if isinstance(value, Field | FieldDistribution):
        return value
    if isinstance(value, str) and (value == RANDOM_FIELD or value.startswith(RANDOM_FIELD + ":")):
        return field_distribution(value.partition(":")[2] or "train")
    if isinstance(value, dict):  # field_to_dict output: light models and images only
        return field_from_dict(value)
    if isinstance(value, str | np.ndarray) or isinstance(value, Callable):
        return make_field(value)
    raise ValueError(
        "field must be a field name, 'random[:DISTRIBUTION]', a Field, a FieldDistribution, "
        f"an array or a callable, got {type(value).__name__}"
    )
