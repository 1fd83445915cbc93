"""Typed, validated, frozen configuration of the swarm simulation (:class:`SwarmConfig`) and
the conversion of ``field=`` values. Simulation level: knows no reward, observation or task
(those settings are :class:`kilo_env.env_config.EnvConfig`).

Defaults follow ``docs/SOURCES.md``; the docstring of each field names its source:
[K12] Rubenstein et al. 2012 / kilolib, [ARGoS] the ARGoS Kilobot plugin, [fork] the paper's
authors' ARGoS fork, [FW] the authors' firmware for the paper, [Kilombo], [Kilosim], [paper].

Every numeric setting is checked at construction against :data:`SWARM_BOUNDS` (generous but
finite bounds, each with its reason) and stored as a Python ``int``/``float``; ``field=`` is
probed there too (:func:`kilo_env.fields.check_field`). Bad values raise ValueError naming them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from kilo_env.checks import int_in as _int_in
from kilo_env.checks import number_between as _number_between
from kilo_env.fields import (
    FIELD_NAMES,
    LIGHT_MAX,
    Field,
    FieldDistribution,
    check_field,
    field_distribution,
    field_from_dict,
    make_field,
)
from kilo_env.inbox import MAX_SENDERS
from kilo_env.timing import per_step, steps_of

RADIO_MODELS = ("independent", "crowded", "csma", "aloha")
"""The values of ``SwarmConfig.radio`` (described in ``kilo_env.messages``)."""


class Bound(NamedTuple):
    """The allowed values of one numeric :class:`SwarmConfig` field: ``[low, high]``
    (``(low, high]`` if ``low_open``), and why."""

    low: float
    high: float
    low_open: bool
    why: str


SWARM_BOUNDS: dict[str, Bound] = {
    # integers
    "n_robots": Bound(1, 100_000, False,
                      "the largest real swarm has 1024 Kilobots [Rubenstein 2014]; ~100x that "
                      "still fits the (B, N, K) arrays in memory"),
    "substeps": Bound(1, 1_000, False,
                      "10 by default; 1000 resolves contacts every ms of a 1 s step"),
    "n_signals": Bound(1, 256, False, "one byte of the 9-byte Kilobot message payload [K12]"),
    "max_senders": Bound(1, 1024, False,
                         "12 [the exported firmware's table]; 1024 keeps the (B, N, C) inbox "
                         "far from N x N at large N"),
    # lengths [m]
    "radius_m": Bound(1e-3, 1.0, False, "a Kilobot is 16.5 mm [K12]; 1 mm .. 1 m"),
    "wheelbase_m": Bound(1e-3, 1.0, False, "25 mm [ARGoS]; 1 mm .. 1 m"),
    "r_comm_m": Bound(1e-3, 10.0, False,
                      "IR range ~0.10 m [K12]; 10 m already means all-to-all for any swarm "
                      "that starts in a dense patch"),
    "init_spacing_m": Bound(2e-3, 10.0, False,
                            "40 mm; at least twice the smallest radius (>= 2 radius_m is "
                            "checked too)"),
    "init_jitter_m": Bound(0.0, 1.0, False, "4 mm"),
    # time, speeds, rates
    "dt_s": Bound(1e-3, 60.0, False,
                  "1 s [FW]; 1 ms is far below the Kilobot's ~31 ms clock tick, 60 s far above "
                  "the firmware's decision period (and keeps steps * dt_s exact)"),
    "forward_speed_mps": Bound(0.0, 1.0, False, "~1 cm/s [K12]; 100x that"),
    "turn_rate_degps": Bound(0.0, 3600.0, False, "~45 deg/s [K12]; 10 turns a second"),
    "message_rate_hz": Bound(0.0, 100.0, True,
                             "2 Hz [kilolib]; the IR channel carries a few tens of messages a "
                             "second at most"),
    # noise and probabilities
    "calibration_spread": Bound(0.0, 1.0, False,
                                "10 % [Kilosim]; the leg factors are clipped to 0.2..2 anyway"),
    "motion_noise": Bound(0.0, 1.0, False, "0.5 [fork]; > 1 would reverse a leg"),
    "motion_noise_tau_s": Bound(0.0, 1e5, True,
                                "1 s (the figures), 0.1 s [fork: every tick]; anything up "
                                "to one physics tick means every tick; 1e5 s outlasts any "
                                "episode (one draw per episode)"),
    "p_success": Bound(0.0, 1.0, False, "a probability"),
    "radio_edge_start": Bound(0.0, 1.0, False, "a fraction of r_comm_m; 1 = no edge loss"),
    "message_drop_prob": Bound(0.0, 1.0, False, "a probability"),
    "radio_tick_s": Bound(1e-3, 1.0, False,
                          "0.1 s [ARGoS examples]; 1 ms (finer than any ARGoS run) .. 1 s (one "
                          "tick a control step)"),
    "distance_noise_mm": Bound(0.0, 1000.0, False, "2 mm [K12]; a 1 m error is meaningless"),
    "min_distance_mm": Bound(0.0, 1000.0, False, "33 mm (touching) [K12]"),
    "distance_scale": Bound(0.1, 10.0, False,
                            "1 = unbiased; a tenth to ten times the true distance"),
    "light_noise": Bound(0.0, LIGHT_MAX, False,
                         "2 sensor units [FW]; the reading itself spans 0..1023"),
    "light_gamma": Bound(0.2, 5.0, False,
                         "1 = a linear sensor; 0.2 .. 5 bends the response far beyond any "
                         "photodiode's"),
    "alpha": Bound(0.0, 1.0, False, "a memory weight"),
    "neighbour_memory": Bound(0.0, 1.0, False, "a memory weight"),
    "firmware_neighbour_weight": Bound(0.0, 1.0, False, "a weight"),
}
"""Every numeric field of :class:`SwarmConfig` and its allowed values, with the reason. The
bounds are generous (one to two orders of magnitude around the Kilobot's values) but finite,
so no setting overflows (``dt_s=1e308``) or makes a model meaningless (``wheelbase_m=1e300``).
Integers are stored as Python ``int``, the rest as Python ``float`` (numpy scalars are
converted, ``-0.0`` becomes ``0.0``); bools, strings, NaN and infinities are rejected."""

INT_FIELDS = ("n_robots", "substeps", "n_signals", "max_senders")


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
    """Each leg's speed is multiplied by ``1 + U(-a, a)``, redrawn every
    ``motion_noise_tau_s`` [fork: a = 0.5]. Unequal legs make the heading drift while moving
    forward."""
    motion_noise_tau_s: float = 1.0
    """Time between leg-noise redraws [s]: the noise is piecewise constant, redrawn at the
    physics ticks (``dt_s / substeps``) where a new interval of this length starts, counted
    from the swarm's reset; rounded to the nearest whole number of ticks (halves up, at least
    one: :attr:`motion_noise_ticks`). The authors' ARGoS fork redraws every tick, 0.1 s
    [fork]; 1 s (the default) is what the figures were made with. 0.1 s changes the Fig. 5
    end state (docs/RESULTS.md, "Sensitivity") and draws ten times the numbers."""
    r_comm_m: float = 0.10
    """Communication range [m] [paper, ARGoS: 0.10 m]."""
    message_rate_hz: float = 2.0
    """Broadcasts per second per robot [kilolib: one per 0.5 s]."""
    p_success: float = 0.8
    """Probability that one broadcast from a robot in range is received, apart from collisions
    (radios ``independent``, ``csma``, ``aloha``; ``crowded`` uses ``message_drop_prob``)
    [Kilombo examples: 0.8]."""
    radio: str = "independent"
    """The radio model (``kilo_env.messages`` gives the details and sources):

    - ``"independent"`` (the default): every broadcast is received with ``p_success``,
      independently; a Kilobot's carrier sense keeps collisions rare at ~2 messages a second
      [K12, kilolib].
    - ``"crowded"``: the ARGoS Kilobot medium, tick by tick (``radio_tick_s``): a robot whose
      send is due tries every tick until it gets through; among ``k`` other robots in range
      trying in the same tick it gets through with ``1 / (k + 1)``, and then each robot in
      range receives it unless dropped with ``message_drop_prob`` [ARGoS]. A neighbourhood
      passes about one send a tick, so at the default tick the start patch queues its sends
      (docs/RESULTS.md, "Radio models").
    - ``"csma"``: the Kilobot's own MAC: carrier sense with random back-off, ~4.4 ms of
      airtime a message; a broadcast is lost to a receiver with ``1 - p_success``, when it
      overlaps one from a robot the sender cannot hear (a hidden terminal) or when it starts
      within ~70 us of one the sender can hear [K12, kilolib].
    - ``"aloha"``: ``p_success / (k + 1)`` per broadcast, ``k`` every robot in range of the
      sender, a failure final (this project's former ``"crowded"``; no source does this: a
      pessimistic bound)."""
    message_drop_prob: float = 0.0
    """``radio="crowded"``: probability that a receiver drops a message that got through the
    channel [ARGoS: the medium's ``message_drop_prob``, default 0]."""
    radio_tick_s: float = 0.1
    """``radio="crowded"``: the ARGoS tick, in which the medium resolves who sends [s] ([ARGoS]:
    its Kilobot examples run 10 ticks a second; its kilolib counts 31 ``kilo_ticks`` a second,
    so 1/31 s is the tick at which its robot clock is exact); rounded to a whole number of ticks
    per control step (at least 1)."""
    radio_edge_start: float = 1.0
    """Fraction of ``r_comm_m`` beyond which a broadcast's success falls linearly to 0 at
    ``r_comm_m``; 1 = no edge loss (the default: no source gives the shape)."""
    robot_integers: bool = False
    """The robot's integer semantics: light in whole ADC units, distances in whole mm, and
    neighbour estimates in the 1/32 steps of the message payload (``kilo_env.payload``), as
    the exported firmware sees them (``kilo-env export``)."""
    distance_noise_mm: float = 2.0
    """Std of the distance estimate's Gaussian error [mm] [K12: +-2 mm; Kilombo: 2 mm]."""
    min_distance_mm: float = 33.0
    """Smallest distance a robot reports (touching) [mm] [K12]."""
    distance_scale: float = 1.0
    """A reported distance is this times the true one, before the noise and the floor: 1
    (the default) is unbiased; below 1 models readings that come out short, e.g. from IR
    reflected by the table (no source measures it; for sensitivity studies)."""
    light_noise: float = 2.0
    """Std of the light reading's noise [sensor units]; small because the firmware averages
    400 raw readings per sample [FW]."""
    light_gamma: float = 1.0
    """The light sensor's response: a robot reads ``1023 (L / 1023) ** light_gamma`` of the
    true light ``L`` (before the noise). 1 (the default) is a linear sensor; no source gives
    the Kilobot's curve, so other values are for sensitivity studies (the metrics always use
    the true field)."""
    max_senders: int = MAX_SENDERS
    """Distinct senders a robot averages per update window (:mod:`kilo_env.inbox`): by
    default the exported firmware's table (``MAX_SENDERS`` = 12), so the simulated robot
    and the real one average the same; the paper's model simulation (Fig. 4) lifts it."""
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
        for name, bound in SWARM_BOUNDS.items():
            value = getattr(self, name)
            if name in INT_FIELDS:
                value = _int_in(name, value, int(bound.low), int(bound.high))
            else:
                value = _number_between(name, value, bound.low, bound.high,
                                        low_open=bound.low_open)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "field", _field_or_error(self.field))
        if self.radio not in RADIO_MODELS:
            raise ValueError(f"radio must be one of {RADIO_MODELS}, got {self.radio!r}")
        if not isinstance(self.robot_integers, bool | np.bool_):
            raise ValueError(f"robot_integers must be True or False, got {self.robot_integers!r}")
        object.__setattr__(self, "robot_integers", bool(self.robot_integers))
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

    @property
    def messages_per_step(self) -> float:
        """Broadcasts per robot per control step, ``message_rate_hz * dt_s`` (may be a
        fraction: at ``dt_s = 0.1`` and 2 Hz a robot broadcasts in one step of five)."""
        return per_step(self.message_rate_hz, self.dt_s)

    @property
    def physics_tick_s(self) -> float:
        """One physics substep, ``dt_s / substeps`` [s]: the finest grain of time."""
        return self.dt_s / self.substeps

    @property
    def motion_noise_ticks(self) -> int:
        """``motion_noise_tau_s`` in whole physics ticks: the nearest (halves up), >= 1."""
        return steps_of(self.motion_noise_tau_s, self.physics_tick_s)

    @property
    def turn_rate_radps(self) -> float:
        return math.radians(self.turn_rate_degps)

    @property
    def p_heard(self) -> float:
        """Probability that a robot in range is heard at least once in a control step:
        ``1 - (1 - p_success) ** (message_rate_hz * dt_s)``, so that the chance of hearing a
        neighbour within one second is the same at every ``dt_s`` (the rate is in Hz)."""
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


_FIELD_KINDS = ("a field name, 'random[:DISTRIBUTION]', a Field instance, a FieldDistribution, "
                "a field_to_dict dict, an image array or a callable f(points) -> values")


def _field_or_error(value: Any) -> Field | FieldDistribution:
    """``value`` as a checked Field (:func:`kilo_env.fields.check_field`: probed in and around
    the ROI, its variance above the floor) or a FieldDistribution, or ValueError."""
    if isinstance(value, type):  # a class is callable, but never a field
        hint = (f"; did you mean {value.__name__}()?"
                if issubclass(value, Field | FieldDistribution) else "")
        raise ValueError(f"field must be {_FIELD_KINDS}; got the class {value.__name__}{hint}")
    if isinstance(value, FieldDistribution):
        return value
    if isinstance(value, Field):
        return check_field(value)
    if isinstance(value, str) and (value == RANDOM_FIELD or value.startswith(RANDOM_FIELD + ":")):
        return field_distribution(value.partition(":")[2] or "train")
    if isinstance(value, dict):  # field_to_dict output: light models and images only
        return check_field(field_from_dict(value))
    if isinstance(value, str | np.ndarray) or isinstance(value, Callable):
        return make_field(value)  # checked there
    raise ValueError(f"field must be {_FIELD_KINDS}; got {type(value).__name__}")
