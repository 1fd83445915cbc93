"""Typed, validated, frozen configuration of the swarm simulation (:class:`SwarmConfig`) and
the conversion of ``field=`` values. Simulation level: knows no reward, observation or task
(those settings are :class:`kilo_env.env_config.EnvConfig`).

Defaults follow ``docs/SOURCES.md``; the docstring of each field names its source:
[K12] Rubenstein et al. 2012 / kilolib, [ARGoS] the ARGoS Kilobot plugin, [fork] the paper's
authors' ARGoS fork, [FW] the authors' firmware for the paper, [Kilombo], [Kilosim], [paper].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from kilo_env.checks import int_at_least as _int_at_least
from kilo_env.checks import number_above as _number_above
from kilo_env.checks import number_at_least as _number_at_least
from kilo_env.checks import number_in as _number_in
from kilo_env.fields import (
    FIELD_NAMES,
    Field,
    FieldDistribution,
    field_distribution,
    field_from_dict,
    make_field,
)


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
FIELD_CHOICES = (*FIELD_NAMES, RANDOM_FIELD)
"""The ``--field`` values of the commands: the fixed presets, or a new random field per reset."""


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
