"""Seeded distributions of light fields (one field per swarm, redrawn at every reset), and a
fixed set of held-out test fields outside the training distribution.

A :class:`FieldDistribution` is data: frozen, validated, printable (:meth:`~FieldDistribution.
describe`), JSON-able (:meth:`~FieldDistribution.to_dict` / :func:`distribution_from_dict`,
which builds only the types of this module). A draw picks a family by ``weights``, draws the
family's shape (unit-peak components), then the light level ``background + gain * shape``
(clipped to 0..LIGHT_MAX) and, if ``drift_speed_range_mps`` is not zero, a drift velocity of
random direction. Draws whose ground truth ``z_gt`` (at t = 0) falls outside ``z_gt_range`` are
redrawn (at most ``max_tries`` times), so every field of the distribution has
``z_gt_range[0] <= z_gt <= z_gt_range[1]``.

All randomness comes from the ``numpy.random.Generator`` passed in: the same seed gives the
same fields bit for bit, and ``sample(rng, n)`` equals ``[sample_one(rng) for _ in range(n)]``.

Preset ``"train"`` (the training distribution): cones, ridges, ramps and mixtures of 1-4
gaussians with equal weights; background 0..450, gain 250..1023, z_gt kept in 120..900 (~2 % of
the draws are redrawn). Measured over 2000 draws (seed 11): z_gt 120.5..890.8, 5/50/95 %
198 / 465 / 766. ``"train_drift"`` is the same with a slow drift of 0..0.5 mm/s in a random
direction. ``"cones"``, ``"ridges"``, ``"ramps"`` and ``"gaussians"`` are its families alone;
over 300 draws each spans about 130..850-890 (tested: every family reaches below 200-250 and
above 650-750, and stays within 120..900).

:func:`held_out_fields` returns ten fixed test fields the training distribution never produces
(ring, stripes, checker, two crossing ridges, a dark and a bright field, a 1 cm step, a narrow
spike on a gentle slope, a plane tilted beyond the training levels, an image), each with the
reason. Their levels spread over the range, so that memorising one light level fits at most two
of them: z_gt dark 52.6, spike 177.5, tilt 250.0, ring 311.3, checker 380.4, image 464.7,
crossing_ridges 559.4, stripes 645.3, step 719.5, bright 1014.9 (tested: at most two fields
within 60 of any level, every ROI standard deviation > 15: bright, mostly clipped, 17.7).
"""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from kilo_env.fields.base import LIGHT_MAX, ROI_HALF_WIDTH_M, VARIANCE_FLOOR, Field, ImageField
from kilo_env.fields.light import (
    Checker,
    Component,
    Cone,
    FieldBatch,
    Gaussian,
    LightModel,
    Ramp,
    Ridge,
    Ring,
    Stripes,
)

A = ROI_HALF_WIDTH_M


# =========================================================================== validation
def _range(owner: str, name: str, value: Any, *, low: float = -math.inf,
           high: float = math.inf, positive: bool = False, integer: bool = False
           ) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be a (low, high) pair, got {value!r}") from None
    for v in (lo, hi):
        ok = (isinstance(v, int) if integer else isinstance(v, int | float))
        if isinstance(v, bool) or not ok or not math.isfinite(v):
            kind = "integers" if integer else "finite numbers"
            raise ValueError(f"{owner}.{name} must be two {kind}, got {value!r}")
    if lo > hi:
        raise ValueError(f"{owner}.{name} must have low <= high, got {value!r}")
    if lo < low or hi > high:
        raise ValueError(f"{owner}.{name} must lie within [{low:g}, {high:g}], got {value!r}")
    if positive and lo <= 0:
        raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")
    return (int(lo), int(hi)) if integer else (float(lo), float(hi))


class _Family(ABC):
    """Base of the shape families: frozen dataclasses of parameter ranges."""

    type: ClassVar[str]
    _checks: ClassVar[dict[str, dict[str, Any]]] = {}

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in fields(self):  # type: ignore[arg-type]
            opts = self._checks.get(f.name, {})
            object.__setattr__(self, f.name, _range(owner, f.name, getattr(self, f.name),
                                                    **opts))

    @abstractmethod
    def sample(self, rng: np.random.Generator) -> tuple[Component, ...]:
        """The components of one draw."""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": self.type}
        out.update({f.name: list(getattr(self, f.name)) for f in fields(self)})  # type: ignore
        return out

    def describe(self) -> str:
        parts = ", ".join(f"{f.name}={_fmt(getattr(self, f.name))}"
                          for f in fields(self))  # type: ignore[arg-type]
        return f"{self.type}({parts})"


def _fmt(r: tuple[float, float]) -> str:
    return f"{r[0]:g}..{r[1]:g}"


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


@dataclass(frozen=True)
class ConeFamily(_Family):
    """One cone of unit peak, centre uniform in ``center_range_m`` (both axes)."""

    center_range_m: tuple[float, float] = (-A, A)
    radius_range_m: tuple[float, float] = (0.3, 0.9)
    type: ClassVar[str] = "cone"
    _checks: ClassVar[dict[str, dict[str, Any]]] = {"radius_range_m": {"positive": True}}

    def sample(self, rng: np.random.Generator) -> tuple[Component, ...]:
        cx, cy = _u(rng, self.center_range_m), _u(rng, self.center_range_m)
        return (Cone((cx, cy), _u(rng, self.radius_range_m), 1.0),)


@dataclass(frozen=True)
class RidgeFamily(_Family):
    """One ridge of unit peak: a bright line at ``angle`` (normal), ``offset`` from the
    centre, falling linearly to 0 at ``width`` from it."""

    angle_range_rad: tuple[float, float] = (0.0, math.pi)
    offset_range_m: tuple[float, float] = (-0.25, 0.25)
    width_range_m: tuple[float, float] = (0.2, 0.7)
    type: ClassVar[str] = "ridge"
    _checks: ClassVar[dict[str, dict[str, Any]]] = {"width_range_m": {"positive": True}}

    def sample(self, rng: np.random.Generator) -> tuple[Component, ...]:
        return (Ridge(_u(rng, self.angle_range_rad), _u(rng, self.offset_range_m),
                      _u(rng, self.width_range_m), 1.0),)


@dataclass(frozen=True)
class RampFamily(_Family):
    """One ramp of unit peak: bright half-plane, linear band of ``width`` around the line.
    With the default ranges (``|offset| + width / 2 <= 0.45``) both plateaus (0 and peak)
    always lie inside the ROI."""

    angle_range_rad: tuple[float, float] = (0.0, 2.0 * math.pi)
    offset_range_m: tuple[float, float] = (-0.15, 0.15)
    width_range_m: tuple[float, float] = (0.2, 0.6)
    type: ClassVar[str] = "ramp"
    _checks: ClassVar[dict[str, dict[str, Any]]] = {"width_range_m": {"positive": True}}

    def sample(self, rng: np.random.Generator) -> tuple[Component, ...]:
        return (Ramp(_u(rng, self.angle_range_rad), _u(rng, self.offset_range_m),
                     _u(rng, self.width_range_m), 1.0),)


@dataclass(frozen=True)
class GaussianMixtureFamily(_Family):
    """``count`` (uniform integer) gaussians, each of amplitude in ``amplitude_range``."""

    count_range: tuple[int, int] = (1, 4)
    center_range_m: tuple[float, float] = (-A, A)
    sigma_range_m: tuple[float, float] = (0.08, 0.3)
    amplitude_range: tuple[float, float] = (0.3, 1.0)
    type: ClassVar[str] = "gaussians"
    _checks: ClassVar[dict[str, dict[str, Any]]] = {
        "count_range": {"integer": True, "low": 1, "high": 16},
        "sigma_range_m": {"positive": True},
        "amplitude_range": {"low": 0.0},
    }

    def sample(self, rng: np.random.Generator) -> tuple[Component, ...]:
        n = int(rng.integers(self.count_range[0], self.count_range[1] + 1))
        out = []
        for _ in range(n):
            cx, cy = _u(rng, self.center_range_m), _u(rng, self.center_range_m)
            out.append(Gaussian((cx, cy), _u(rng, self.sigma_range_m),
                                _u(rng, self.amplitude_range)))
        return tuple(out)


FAMILY_TYPES: dict[str, type[_Family]] = {
    c.type: c for c in (ConeFamily, RidgeFamily, RampFamily, GaussianMixtureFamily)
}


# =========================================================================== distribution
@dataclass(frozen=True)
class FieldDistribution:
    """A distribution of :class:`LightModel` fields (see the module docstring)."""

    families: tuple[_Family, ...] = (ConeFamily(), RidgeFamily(), RampFamily(),
                                     GaussianMixtureFamily())
    weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    background_range: tuple[float, float] = (0.0, 450.0)
    gain_range: tuple[float, float] = (250.0, LIGHT_MAX)
    z_gt_range: tuple[float, float] = (120.0, 900.0)
    drift_speed_range_mps: tuple[float, float] = (0.0, 0.0)
    max_tries: int = 1000
    name: str = "custom"

    def __post_init__(self) -> None:
        own = "FieldDistribution"
        fams = self.families
        if (not isinstance(fams, list | tuple) or not fams
                or not all(isinstance(f, _Family) for f in fams)):
            raise ValueError(f"{own}.families must be a non-empty sequence of families "
                             f"({sorted(FAMILY_TYPES)}), got {fams!r}")
        object.__setattr__(self, "families", tuple(fams))
        w = self.weights
        if (not isinstance(w, list | tuple) or len(w) != len(fams)
                or any(isinstance(x, bool) or not isinstance(x, int | float)
                       or not math.isfinite(x) or x < 0 for x in w) or sum(w) <= 0):
            raise ValueError(f"{own}.weights must be {len(fams)} finite numbers >= 0 with a "
                             f"positive sum (one per family), got {w!r}")
        object.__setattr__(self, "weights", tuple(float(x) for x in w))
        object.__setattr__(self, "background_range",
                           _range(own, "background_range", self.background_range,
                                  low=-LIGHT_MAX, high=LIGHT_MAX))
        object.__setattr__(self, "gain_range", _range(own, "gain_range", self.gain_range,
                                                      low=0.0, high=4.0 * LIGHT_MAX))
        object.__setattr__(self, "z_gt_range", _range(own, "z_gt_range", self.z_gt_range,
                                                      low=0.0, high=LIGHT_MAX))
        if self.z_gt_range[0] >= self.z_gt_range[1]:
            raise ValueError(f"{own}.z_gt_range must have low < high, got {self.z_gt_range}")
        object.__setattr__(self, "drift_speed_range_mps",
                           _range(own, "drift_speed_range_mps", self.drift_speed_range_mps,
                                  low=0.0, high=0.1))
        if isinstance(self.max_tries, bool) or not isinstance(self.max_tries, int) \
                or self.max_tries < 1:
            raise ValueError(f"{own}.max_tries must be an integer >= 1, got {self.max_tries!r}")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"{own}.name must be a non-empty string, got {self.name!r}")

    # ------------------------------------------------------------------ sampling
    def sample_one(self, rng: np.random.Generator) -> LightModel:
        """One field; redraws until its z_gt is within ``z_gt_range`` (and its ROI variance at
        least ``VARIANCE_FLOOR``)."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        cum = np.cumsum(self.weights) / sum(self.weights)
        lo, hi = self.z_gt_range
        for _ in range(self.max_tries):
            i = min(int(np.searchsorted(cum, rng.random(), side="right")), len(cum) - 1)
            family = self.families[i]
            comps = family.sample(rng)
            background = _u(rng, self.background_range)
            gain = _u(rng, self.gain_range)
            velocity = (0.0, 0.0)
            if self.drift_speed_range_mps[1] > 0:
                speed = _u(rng, self.drift_speed_range_mps)
                heading = float(rng.uniform(0.0, 2.0 * math.pi))
                velocity = (speed * math.cos(heading), speed * math.sin(heading))
            model = LightModel(components=comps, background=background, gain=gain,
                               velocity_mps=velocity, name=family.type)
            # a draw flatter than the variance floor would be rejected by check_field (never
            # seen in the presets' draws: the least ROI variance over 300 draws of each is 436)
            if lo <= model.z_gt(0.0) <= hi and model._stats(0.0)[1] >= VARIANCE_FLOOR:
                return model
        raise RuntimeError(f"no field with z_gt in {self.z_gt_range} and ROI variance >= "
                           f"{VARIANCE_FLOOR:g} after {self.max_tries} draws of distribution "
                           f"{self.name!r}")

    def sample(self, rng: np.random.Generator, n: int) -> list[LightModel]:
        """``n`` fields (one per swarm), drawn in order."""
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        return [self.sample_one(rng) for _ in range(int(n))]

    def sample_batch(self, rng: np.random.Generator, n: int,
                     backend: str | None = None) -> FieldBatch:
        """A :class:`FieldBatch` of ``n`` fresh fields."""
        return FieldBatch(self.sample(rng, n), backend=backend)

    # ------------------------------------------------------------------ data
    def to_dict(self) -> dict[str, Any]:
        """JSON-able (``json.dumps`` works); :func:`distribution_from_dict` inverts it."""
        return {
            "type": "field_distribution",
            "name": self.name,
            "families": [f.to_dict() for f in self.families],
            "weights": list(self.weights),
            "background_range": list(self.background_range),
            "gain_range": list(self.gain_range),
            "z_gt_range": list(self.z_gt_range),
            "drift_speed_range_mps": list(self.drift_speed_range_mps),
            "max_tries": self.max_tries,
        }

    @classmethod
    def from_dict(cls, data: Any) -> FieldDistribution:
        return distribution_from_dict(data)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def describe(self) -> str:
        """A readable, multi-line description."""
        total = sum(self.weights)
        lines = [f"FieldDistribution {self.name!r}:"]
        for f, w in zip(self.families, self.weights, strict=True):
            lines.append(f"  {w / total:5.1%}  {f.describe()}")
        lines += [
            f"  level: background {_fmt(self.background_range)} + gain "
            f"{_fmt(self.gain_range)} x shape, clipped to 0..{LIGHT_MAX:g}",
            f"  z_gt kept in {_fmt(self.z_gt_range)} (redraw, at most {self.max_tries} tries)",
            "  drift: " + ("off" if self.drift_speed_range_mps[1] == 0 else
                           f"{_fmt(self.drift_speed_range_mps)} m/s, random heading"),
        ]
        return "\n".join(lines)


def distribution_from_dict(data: Any) -> FieldDistribution:
    """A :class:`FieldDistribution` from :meth:`FieldDistribution.to_dict` output. Only this
    module's family types are built (by name lookup); anything else raises ValueError."""
    if not isinstance(data, dict) or data.get("type") != "field_distribution":
        raise ValueError(f"not a field_distribution dict: {data!r}")
    data = dict(data)
    data.pop("type")
    names = {f.name for f in fields(FieldDistribution)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown FieldDistribution parameter(s) {sorted(unknown)}")
    fams = data.pop("families", None)
    if not isinstance(fams, list):
        raise ValueError("FieldDistribution.families must be a list of family dicts")
    built = []
    for f in fams:
        if not isinstance(f, dict):
            raise ValueError(f"a family must be a dict, got {type(f).__name__}")
        f = dict(f)
        kind = f.pop("type", None)
        if kind not in FAMILY_TYPES:
            raise ValueError(f"unknown family type {kind!r}; expected one of "
                             f"{sorted(FAMILY_TYPES)}")
        cls = FAMILY_TYPES[kind]
        allowed = {x.name for x in fields(cls)}
        bad = set(f) - allowed
        if bad:
            raise ValueError(f"unknown {kind} family parameter(s) {sorted(bad)}")
        built.append(cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in f.items()}))
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return FieldDistribution(families=tuple(built), **kwargs)


def _presets() -> dict[str, FieldDistribution]:
    train = FieldDistribution(name="train")
    out = {"train": train,
           "train_drift": FieldDistribution(drift_speed_range_mps=(0.0, 0.0005),
                                            name="train_drift")}
    for fam, key in zip(train.families, ("cones", "ridges", "ramps", "gaussians"), strict=True):
        out[key] = FieldDistribution(families=(fam,), weights=(1.0,), name=key)
    return out


FIELD_DISTRIBUTIONS: dict[str, FieldDistribution] = _presets()
DISTRIBUTION_NAMES = tuple(FIELD_DISTRIBUTIONS)


def field_distribution(spec: str | FieldDistribution | dict) -> FieldDistribution:
    """A preset by name (:data:`DISTRIBUTION_NAMES`), a FieldDistribution, or its dict."""
    if isinstance(spec, FieldDistribution):
        return spec
    if isinstance(spec, dict):
        return distribution_from_dict(spec)
    if isinstance(spec, str) and spec in FIELD_DISTRIBUTIONS:
        return FIELD_DISTRIBUTIONS[spec]
    raise ValueError(f"field distribution must be one of {DISTRIBUTION_NAMES}, a "
                     f"FieldDistribution or its dict, got {spec!r}")


# =========================================================================== held out
@dataclass(frozen=True)
class HeldOutField:
    """A fixed test field and why the training distribution never produces it."""

    name: str
    field: Field
    reason: str


def _image() -> np.ndarray:
    """A 9 x 9 'L' of bright pixels with a dim square, on a dark ground (rows top-down)."""
    img = np.full((9, 9), 40.0)
    img[1:8, 1:3] = 1000.0
    img[6:8, 1:8] = 1000.0
    img[1:4, 5:8] = 500.0
    return img


HELD_OUT_QUAD_PANELS = 64
"""The held-out fields' sharp or curved kinks (1 cm step, ring) take finer quadrature than
the training draws (fixed fields: computed once)."""


def held_out_fields() -> list[HeldOutField]:
    """At least eight fixed, named test fields outside the ``"train"`` distribution (each
    ``reason`` says how; ``tests/test_field_distributions.py`` checks each claim)."""
    lo, hi = FIELD_DISTRIBUTIONS["train"].z_gt_range
    return [
        HeldOutField("ring", LightModel(
            components=(Ring((0.0, 0.0), 0.3, 0.12, 1.0),), background=60.0, gain=900.0,
            name="ring", quad_panels=HELD_OUT_QUAD_PANELS),
            "an annulus (ring component): training draws cones, ridges, ramps, gaussians only"),
        HeldOutField("stripes", LightModel(
            components=(Stripes(0.4, 0.0, 0.25, 1.0),), background=260.0, gain=760.0,
            name="stripes", quad_panels=HELD_OUT_QUAD_PANELS),
            "periodic triangular stripes (stripes component), not a training kind"),
        HeldOutField("checker", LightModel(
            components=(Checker(0.3, 0.05, 0.3, 1.0),), background=30.0, gain=700.0,
            name="checker", quad_panels=HELD_OUT_QUAD_PANELS),
            "a soft checkerboard (checker component), not a training kind"),
        HeldOutField("crossing_ridges", LightModel(
            components=(Ridge(0.5, 0.05, 0.25, 1.0), Ridge(0.5 + math.pi / 2, -0.1, 0.25, 1.0)),
            background=140.0, gain=700.0, name="crossing_ridges",
            quad_panels=HELD_OUT_QUAD_PANELS),
            "two ridges crossing: the ridge family draws exactly one ridge, and only the "
            "gaussian family has several components"),
        HeldOutField("dark", LightModel(
            components=(Gaussian((0.1, -0.1), 0.2, 1.0),), background=10.0, gain=150.0,
            name="dark", quad_panels=HELD_OUT_QUAD_PANELS),
            f"very dark: z_gt < {lo:g}, the training z_gt range's low end"),
        HeldOutField("bright", LightModel(
            components=(Cone((-0.1, 0.1), 0.8, 1.0),), background=900.0, gain=300.0,
            name="bright", quad_panels=HELD_OUT_QUAD_PANELS),
            f"very bright: z_gt > {hi:g}, the training z_gt range's high end"),
        HeldOutField("step", LightModel(
            components=(Ramp(0.3, 0.05, 0.01, 1.0),), background=340.0, gain=680.0,
            name="step", quad_panels=HELD_OUT_QUAD_PANELS),
            "a sharp edge: a ramp 1 cm wide, training ramps are >= 20 cm wide"),
        HeldOutField("spike", LightModel(
            components=(Ramp(-0.6, 0.0, 3.0, 0.35), Gaussian((0.15, 0.2), 0.02, 0.8)),
            background=0.0, gain=1000.0, name="spike", quad_panels=HELD_OUT_QUAD_PANELS),
            "a narrow spike (sigma 2 cm, training sigmas >= 8 cm) on a gentle dark slope "
            "across the whole ROI: a ramp with a gaussian, while training ramps come alone "
            "and training gaussians only with gaussians"),
        HeldOutField("tilt", LightModel(
            components=(Ramp(2.2, 0.0, 3.0, 1.0),), background=-300.0, gain=1100.0,
            name="tilt", quad_panels=HELD_OUT_QUAD_PANELS),
            "a plane tilted across the whole ROI (no plateau inside it; every training ramp "
            "has both plateaus inside) with background < 0 and gain > 1023, outside the "
            "training level ranges"),
        HeldOutField("image", ImageField(image=_image(), scale=False, name="image"),
                     "an image (blocky 'L'): not a light model, the only kind training draws"),
    ]


__all__ = [
    "DISTRIBUTION_NAMES", "FAMILY_TYPES", "FIELD_DISTRIBUTIONS", "ConeFamily",
    "FieldDistribution", "GaussianMixtureFamily", "HeldOutField", "RampFamily", "RidgeFamily",
    "distribution_from_dict", "field_distribution", "held_out_fields",
]
