"""Parametric light models and batches of fields, one field per swarm.

A :class:`LightModel` is ``clip(background + gain * sum_k component_k(p - v t), 0, LIGHT_MAX)``
with components from a small fixed set of kinds (all non-negative):

========  ==================================================  ==============================
kind      value at ``p`` (``s = n . p - offset``, ``n``      parameters
          the unit normal at ``angle_rad``)
========  ==================================================  ==============================
cone      ``peak * max(0, 1 - |p - c| / radius)``             centre, radius, peak
ridge     ``peak * max(0, 1 - |s| / width)``                  angle, offset, width, peak
ramp      ``peak * clip(0.5 - s / width, 0, 1)``              angle, offset, width, peak
gaussian  ``amplitude * exp(-|p - c|^2 / (2 sigma^2))``       centre, sigma, amplitude
ring      ``peak * max(0, 1 - ||p - c| - radius| / width)``   centre, radius, width, peak
stripes   ``peak * tri(s / period)``                          angle, offset, period, peak
checker   ``peak * (0.5 + 0.5 c(s / P) c(s' / P))``           angle, offset, period, peak
          (``tri(u) = |1 - 2 frac(u)|``, a triangle wave
          0..1; ``c = 2 tri - 1``; ``s'`` along the line)
========  ==================================================  ==============================

``v`` is an optional drift velocity (the whole pattern moves; off by default). The training
distributions (:mod:`kilo_env.fields.distributions`) draw cones, ridges, ramps and gaussians;
rings, stripes and checkers exist for held-out test fields.

A :class:`FieldBatch` holds one :class:`~kilo_env.fields.Field` per swarm of a batch and
evaluates ``values(pos (B, N, 2), t_s (B,)) -> (B, N)``. Light models are packed into padded
per-swarm arrays (kinds ``(B, C)``, parameters ``(B, C, 5)``) and evaluated without a Python loop
over swarms, by numpy or by a numba kernel (:func:`kilo_env.backend.get_backend`); both give the
same values bit for bit (gaussian ``exp`` is taken by numpy in both paths, since numpy's SIMD exp
and the C library's differ in the last bit). Other fields are evaluated swarm by swarm (swarms
sharing one field object in one call). A batch whose swarms all share one field evaluates it
exactly as a lone field does, ``field(pos)``.

Ground truth: a light model's ROI mean and variance are exact for a single unclipped cone centred
in the ROI covering it (the paper's radial field); otherwise composite Gauss-Legendre quadrature
computed once per model and cached on it (``LIGHT_QUAD_PANELS`` = 32 panels x ``QUAD_ORDER`` = 6
points per axis; 24 panels for drifting models, which integrate at every time asked; the held-out
fields use 64). The fields are piecewise linear or smooth, with kinks (cone tips, ridge lines,
the clip at 0 and LIGHT_MAX) cutting panels; measured against a 3000 x 3000 midpoint grid the
relative error is <= 1.3e-6 (mean) and 1.2e-5 (variance) over 40 training draws and <= 6e-7 and
2.2e-6 for the held-out fields; the tests allow 2e-5 and 1e-4
(``tests/test_field_distributions.py``). One quadrature costs ~1 ms (numba) per field.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from kilo_env.backend import HAVE_NUMBA, njit, resolve
from kilo_env.checks import is_finite_number
from kilo_env.fields.base import (
    LIGHT_MAX,
    QUAD_ORDER,
    ROI_HALF_WIDTH_M,
    Field,
    GaussianMixtureField,
    ImageField,
    MovingSourceField,
    RadialField,
    RampField,
    _quadrature_grid,
)

# Kind codes of the packed arrays (-1: padding).
CONE, RIDGE, RAMP, GAUSSIAN, RING, STRIPES, CHECKER = range(7)
N_PARAMS = 5
LIGHT_QUAD_PANELS = 32
"""Quadrature panels per axis of a static light model (x ``QUAD_ORDER`` = 192 points)."""
DRIFT_QUAD_PANELS = 24
"""... of a drifting one, which integrates at every time asked."""


# =========================================================================== components
def _finite(owner: str, name: str, value: Any) -> float:
    if not is_finite_number(value):
        raise ValueError(f"{owner}.{name} must be a finite number, got {value!r}")
    return float(value) + 0.0


def _positive(owner: str, name: str, value: Any) -> float:
    v = _finite(owner, name, value)
    if v <= 0:
        raise ValueError(f"{owner}.{name} must be > 0, got {value!r}")
    return v


def _non_negative(owner: str, name: str, value: Any) -> float:
    v = _finite(owner, name, value)
    if v < 0:
        raise ValueError(f"{owner}.{name} must be >= 0, got {value!r}")
    return v


def _point(owner: str, name: str, value: Any) -> tuple[float, float]:
    try:
        x, y = value
    except (TypeError, ValueError):
        raise ValueError(f"{owner}.{name} must be an (x, y) pair, got {value!r}") from None
    return (_finite(owner, name, x), _finite(owner, name, y))


class Component(ABC):
    """Base of the light-model components (frozen dataclasses)."""

    kind: ClassVar[str]
    code: ClassVar[int]

    @abstractmethod
    def packed(self) -> tuple[float, ...]:
        """The five packed parameters of the kernel."""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": self.kind}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            name = f.name
            out[name] = list(v) if isinstance(v, tuple) else v
        return out


def _normal(angle: float) -> tuple[float, float]:
    return math.cos(angle), math.sin(angle)


@dataclass(frozen=True)
class Cone(Component):
    """``peak * max(0, 1 - |p - center| / radius)``."""

    center_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = ROI_HALF_WIDTH_M * math.sqrt(2.0)
    peak: float = 1.0
    kind: ClassVar[str] = "cone"
    code: ClassVar[int] = CONE

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", _point("Cone", "center_m", self.center_m))
        object.__setattr__(self, "radius_m", _positive("Cone", "radius_m", self.radius_m))
        object.__setattr__(self, "peak", _non_negative("Cone", "peak", self.peak))

    def packed(self) -> tuple[float, ...]:
        return (*self.center_m, float(self.radius_m), float(self.peak), 0.0)


@dataclass(frozen=True)
class _Lined(Component):
    angle_rad: float = 0.0
    offset_m: float = 0.0
    width_m: float = 0.3
    peak: float = 1.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        object.__setattr__(self, "angle_rad", _finite(name, "angle_rad", self.angle_rad))
        object.__setattr__(self, "offset_m", _finite(name, "offset_m", self.offset_m))
        object.__setattr__(self, "width_m", _positive(name, "width_m", self.width_m))
        object.__setattr__(self, "peak", _non_negative(name, "peak", self.peak))

    def packed(self) -> tuple[float, ...]:
        return (*_normal(float(self.angle_rad)), float(self.offset_m), float(self.width_m),
                float(self.peak))


@dataclass(frozen=True)
class Ridge(_Lined):
    """``peak * max(0, 1 - |s| / width)``, ``s = n . p - offset`` the signed distance to the
    line of normal ``n = (cos angle, sin angle)``."""

    kind: ClassVar[str] = "ridge"
    code: ClassVar[int] = RIDGE


@dataclass(frozen=True)
class Ramp(_Lined):
    """``peak * clip(0.5 - s / width, 0, 1)``: ``peak`` on the side ``s < -width/2``, 0 beyond
    ``s > width/2``, linear across the band of ``width`` centred on the line."""

    kind: ClassVar[str] = "ramp"
    code: ClassVar[int] = RAMP


@dataclass(frozen=True)
class Gaussian(Component):
    """``amplitude * exp(-|p - center|^2 / (2 sigma^2))``."""

    center_m: tuple[float, float] = (0.0, 0.0)
    sigma_m: float = 0.2
    amplitude: float = 1.0
    kind: ClassVar[str] = "gaussian"
    code: ClassVar[int] = GAUSSIAN

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", _point("Gaussian", "center_m", self.center_m))
        object.__setattr__(self, "sigma_m", _positive("Gaussian", "sigma_m", self.sigma_m))
        object.__setattr__(self, "amplitude",
                           _non_negative("Gaussian", "amplitude", self.amplitude))

    def packed(self) -> tuple[float, ...]:
        return (*self.center_m, float(self.sigma_m), float(self.amplitude), 0.0)


@dataclass(frozen=True)
class Ring(Component):
    """An annulus: ``peak * max(0, 1 - ||p - center| - radius| / width)``."""

    center_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.3
    width_m: float = 0.1
    peak: float = 1.0
    kind: ClassVar[str] = "ring"
    code: ClassVar[int] = RING

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", _point("Ring", "center_m", self.center_m))
        object.__setattr__(self, "radius_m", _non_negative("Ring", "radius_m", self.radius_m))
        object.__setattr__(self, "width_m", _positive("Ring", "width_m", self.width_m))
        object.__setattr__(self, "peak", _non_negative("Ring", "peak", self.peak))

    def packed(self) -> tuple[float, ...]:
        return (*self.center_m, float(self.radius_m), float(self.width_m), float(self.peak))


@dataclass(frozen=True)
class Stripes(_Lined):
    """Triangular stripes: ``peak * tri(s / width)``, ``tri(u) = |1 - 2 frac(u)|`` (peak on
    the lines ``s = k width``, 0 half-way; ``width_m`` is the period)."""

    kind: ClassVar[str] = "stripes"
    code: ClassVar[int] = STRIPES


@dataclass(frozen=True)
class Checker(_Lined):
    """A soft (continuous) checkerboard: ``peak * (0.5 + 0.5 c(s / width) c(s' / width))``,
    ``c(u) = 2 |1 - 2 frac(u)| - 1`` a triangle wave -1..1, ``s'`` the coordinate along the
    line (``width_m``: the period)."""

    kind: ClassVar[str] = "checker"
    code: ClassVar[int] = CHECKER


COMPONENT_TYPES: dict[str, type[Component]] = {
    c.kind: c for c in (Cone, Ridge, Ramp, Gaussian, Ring, Stripes, Checker)
}


def component_from_dict(data: Any) -> Component:
    """A component from :meth:`Component.to_dict` output (only the kinds above)."""
    return _from_dict(COMPONENT_TYPES, data, "component")


def _from_dict(registry: dict[str, type], data: Any, what: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{what} must be a dict, got {type(data).__name__}")
    data = dict(data)
    kind = data.pop("type", None)
    if kind not in registry:
        raise ValueError(f"unknown {what} type {kind!r}; expected one of {sorted(registry)}")
    cls = registry[kind]
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown {kind} parameter(s) {sorted(unknown)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


# =========================================================================== numpy reference
def _component_np(kind: int, x: np.ndarray, y: np.ndarray, p: Sequence[Any]) -> np.ndarray:
    """One component at ``x, y``; ``p``: the five packed parameters (floats or arrays
    broadcasting against ``x``). The numba kernel repeats these formulas operation for
    operation."""
    if kind == CONE:
        r = np.hypot(x - p[0], y - p[1])
        return p[3] * np.maximum(0.0, 1.0 - r / p[2])
    if kind == GAUSSIAN:
        return p[3] * np.exp(_gauss_arg_np(x, y, p))
    if kind == RING:
        r = np.hypot(x - p[0], y - p[1])
        return p[4] * np.maximum(0.0, 1.0 - np.abs(r - p[2]) / p[3])
    s = x * p[0] + y * p[1] - p[2]
    if kind == RIDGE:
        return p[4] * np.maximum(0.0, 1.0 - np.abs(s) / p[3])
    if kind == RAMP:
        return p[4] * np.minimum(1.0, np.maximum(0.0, 0.5 - s / p[3]))
    u = s / p[3]
    tu = np.abs(1.0 - 2.0 * (u - np.floor(u)))
    if kind == STRIPES:
        return p[4] * tu
    if kind == CHECKER:
        v = (y * p[0] - x * p[1] - p[2]) / p[3]
        tv = np.abs(1.0 - 2.0 * (v - np.floor(v)))
        return p[4] * (0.5 + 0.5 * ((2.0 * tu - 1.0) * (2.0 * tv - 1.0)))
    raise ValueError(f"unknown component kind code {kind}")


def _gauss_arg_np(x, y, p):
    dx = x - p[0]
    dy = y - p[1]
    d2 = dx * dx + dy * dy
    return -0.5 * d2 / (p[2] * p[2])


# =========================================================================== numba kernels
@njit(cache=True)
def _gauss_args_kernel(pos, t, rows, kinds, params, ncomp, velocity, args):
    """``args[i, j, c]``: the exponent of gaussian component ``c`` (0 elsewhere)."""
    for i in range(pos.shape[0]):
        r = rows[i]
        shx = velocity[r, 0] * t[i]
        shy = velocity[r, 1] * t[i]
        for c in range(ncomp[r]):
            if kinds[r, c] != 3:
                continue
            cx = params[r, c, 0]
            cy = params[r, c, 1]
            s2 = params[r, c, 2] * params[r, c, 2]
            for j in range(pos.shape[1]):
                dx = (pos[i, j, 0] - shx) - cx
                dy = (pos[i, j, 1] - shy) - cy
                d2 = dx * dx + dy * dy
                args[i, j, c] = -0.5 * d2 / s2


@njit(cache=True)
def _light_kernel(pos, t, rows, kinds, params, ncomp, background, gain, velocity, expo, hi,
                  out):
    """``out[i, j]``: the light model of row ``rows[i]`` at ``pos[i, j]``, time ``t[i]``;
    ``expo``: ``exp`` of :func:`_gauss_args_kernel`'s exponents."""
    for i in range(pos.shape[0]):
        r = rows[i]
        shx = velocity[r, 0] * t[i]
        shy = velocity[r, 1] * t[i]
        for j in range(pos.shape[1]):
            x = pos[i, j, 0] - shx
            y = pos[i, j, 1] - shy
            acc = 0.0
            for c in range(ncomp[r]):
                k = kinds[r, c]
                p0 = params[r, c, 0]
                p1 = params[r, c, 1]
                p2 = params[r, c, 2]
                p3 = params[r, c, 3]
                p4 = params[r, c, 4]
                if k == 0:
                    d = math.hypot(x - p0, y - p1)
                    v = p3 * max(0.0, 1.0 - d / p2)
                elif k == 3:
                    v = p3 * expo[i, j, c]
                elif k == 4:
                    d = math.hypot(x - p0, y - p1)
                    v = p4 * max(0.0, 1.0 - abs(d - p2) / p3)
                else:
                    s = x * p0 + y * p1 - p2
                    if k == 1:
                        v = p4 * max(0.0, 1.0 - abs(s) / p3)
                    elif k == 2:
                        v = p4 * min(1.0, max(0.0, 0.5 - s / p3))
                    else:
                        u = s / p3
                        tu = abs(1.0 - 2.0 * (u - math.floor(u)))
                        if k == 5:
                            v = p4 * tu
                        else:
                            w = (y * p0 - x * p1 - p2) / p3
                            tv = abs(1.0 - 2.0 * (w - math.floor(w)))
                            v = p4 * (0.5 + 0.5 * ((2.0 * tu - 1.0) * (2.0 * tv - 1.0)))
                acc += v
            z = background[r] + gain[r] * acc
            out[i, j] = min(max(z, 0.0), hi)


# =========================================================================== packed models
@dataclass
class _Packed:
    """Padded per-row arrays of light models (rows without a model have ``ncomp == 0``)."""

    kinds: np.ndarray  # (B, C) int64, -1 padding
    params: np.ndarray  # (B, C, 5)
    ncomp: np.ndarray  # (B,) int64
    background: np.ndarray  # (B,)
    gain: np.ndarray  # (B,)
    velocity: np.ndarray  # (B, 2)

    @classmethod
    def empty(cls, b: int, c: int) -> _Packed:
        return cls(np.full((b, c), -1, dtype=np.int64), np.zeros((b, c, N_PARAMS)),
                   np.zeros(b, dtype=np.int64), np.zeros(b), np.zeros(b), np.zeros((b, 2)))

    def widen(self, c: int) -> None:
        if c <= self.kinds.shape[1]:
            return
        b, old = self.kinds.shape
        kinds = np.full((b, c), -1, dtype=np.int64)
        kinds[:, :old] = self.kinds
        params = np.zeros((b, c, N_PARAMS))
        params[:, :old] = self.params
        self.kinds, self.params = kinds, params

    def set_row(self, r: int, model: LightModel | None) -> None:
        self.kinds[r] = -1
        self.params[r] = 0.0
        if model is None:
            self.ncomp[r] = 0
            self.background[r] = self.gain[r] = 0.0
            self.velocity[r] = 0.0
            return
        self.widen(len(model.components))
        k = len(model.components)
        self.kinds[r, :k] = model._kinds
        self.params[r, :k] = model._params
        self.ncomp[r] = k
        self.background[r] = model.background
        self.gain[r] = model.gain
        self.velocity[r] = model.velocity_mps


def _evaluate(packed: _Packed, pos: np.ndarray, t: np.ndarray, rows: np.ndarray,
              backend: str) -> np.ndarray:
    """Light of the packed models ``rows`` at ``pos (k, N, 2)``, times ``t (k,)`` -> ``(k, N)``."""
    k, n = pos.shape[:2]
    if backend == "numba":
        c = int(packed.ncomp[rows].max(initial=0))
        has_gauss = bool(np.any(packed.kinds[rows, :c] == GAUSSIAN))
        if has_gauss:
            expo = np.zeros((k, n, c))
            _gauss_args_kernel(pos, t, rows, packed.kinds, packed.params, packed.ncomp,
                               packed.velocity, expo)
            np.exp(expo, out=expo)
        else:
            expo = np.zeros((0, 0, 0))
        out = np.empty((k, n))
        _light_kernel(pos, t, rows, packed.kinds, packed.params, packed.ncomp,
                      packed.background, packed.gain, packed.velocity, expo, LIGHT_MAX, out)
        return out
    vel = packed.velocity[rows]
    x = pos[..., 0] - vel[:, 0:1] * t[:, None]
    y = pos[..., 1] - vel[:, 1:2] * t[:, None]
    acc = np.zeros((k, n))
    kinds = packed.kinds[rows]
    for c in range(kinds.shape[1]):
        contrib = np.zeros((k, n))
        for code in np.unique(kinds[:, c]):
            if code < 0:
                continue
            sel = np.flatnonzero(kinds[:, c] == code)
            p = packed.params[rows[sel], c].T[:, :, None]  # (5, m, 1)
            contrib[sel] = _component_np(int(code), x[sel], y[sel], p)
        acc = acc + contrib
    z = packed.background[rows][:, None] + packed.gain[rows][:, None] * acc
    return np.clip(z, 0.0, LIGHT_MAX)


# =========================================================================== LightModel
@dataclass(frozen=True, eq=False)
class LightModel(Field):
    """``clip(background + gain * sum(components)(p - velocity t), 0, LIGHT_MAX)``.

    A :class:`~kilo_env.fields.Field`; ``time_varying`` when ``velocity_mps`` is not zero.
    """

    components: tuple[Component, ...] = (Cone(peak=LIGHT_MAX),)
    background: float = 0.0
    gain: float = 1.0
    velocity_mps: tuple[float, float] = (0.0, 0.0)
    name: str = "light_model"
    quad_panels: int | None = None
    """Quadrature panels per axis (None: ``LIGHT_QUAD_PANELS``, ``DRIFT_QUAD_PANELS`` if
    drifting)."""

    def __post_init__(self) -> None:
        comps = tuple(self.components) if isinstance(self.components, list | tuple) else None
        if not comps or not all(isinstance(c, Component) for c in comps):
            raise ValueError(f"LightModel.components must be a non-empty sequence of components "
                             f"({sorted(COMPONENT_TYPES)}), got {self.components!r}")
        object.__setattr__(self, "components", comps)
        object.__setattr__(self, "background", _finite("LightModel", "background",
                                                       self.background))
        object.__setattr__(self, "gain", _non_negative("LightModel", "gain", self.gain))
        vel = _point("LightModel", "velocity_mps", self.velocity_mps)
        object.__setattr__(self, "velocity_mps", vel)
        if not isinstance(self.name, str):
            raise ValueError(f"LightModel.name must be a string, got {self.name!r}")
        drifting = vel != (0.0, 0.0)
        object.__setattr__(self, "time_varying", drifting)
        panels = self.quad_panels
        if panels is None:
            panels = DRIFT_QUAD_PANELS if drifting else LIGHT_QUAD_PANELS
        if isinstance(panels, bool) or not isinstance(panels, int) or panels < 1:
            raise ValueError(f"LightModel.quad_panels must be an integer >= 1, got {panels!r}")
        object.__setattr__(self, "quad_panels", panels)
        kinds = np.array([c.code for c in comps], dtype=np.int64)
        params = np.array([c.packed() for c in comps], dtype=np.float64)
        kinds.setflags(write=False)
        params.setflags(write=False)
        object.__setattr__(self, "_kinds", kinds)
        object.__setattr__(self, "_params", params)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64)
        x = points[..., 0] - self.velocity_mps[0] * t_s
        y = points[..., 1] - self.velocity_mps[1] * t_s
        acc = np.zeros(points.shape[:-1])
        for code, p in zip(self._kinds, self._params, strict=True):
            acc = acc + _component_np(int(code), x, y, tuple(float(v) for v in p))
        return np.clip(self.background + self.gain * acc, 0.0, LIGHT_MAX)

    def _packed(self) -> _Packed:
        packed = getattr(self, "_packed_cache", None)
        if packed is None:
            packed = _Packed.empty(1, len(self.components))
            packed.set_row(0, self)
            object.__setattr__(self, "_packed_cache", packed)
        return packed

    def _quadrature_stats(self, t_s: float) -> tuple[float, float]:
        pts, w = _quadrature_grid(self.roi_half_width_m, self.quad_panels, QUAD_ORDER)
        backend = resolve(None)
        v = _evaluate(self._packed(), pts[None], np.array([float(t_s)]),
                      np.zeros(1, dtype=np.intp), backend)[0]
        # np.sum, not BLAS (w @ v): the same pairwise sum on every machine, never threaded
        mean = float(np.sum(w * v))
        return mean, float(np.sum(w * (v - mean) ** 2))

    def _closed_form_stats(self) -> tuple[float, float] | None:
        if self.time_varying or len(self.components) != 1:
            return None
        (c,) = self.components
        a = self.roi_half_width_m
        if (not isinstance(c, Cone) or c.center_m != (0.0, 0.0)
                or c.radius_m < a * math.sqrt(2.0) or self.background < 0.0
                or self.background + self.gain * c.peak > LIGHT_MAX):
            return None
        mean_r = a * (math.sqrt(2.0) + math.asinh(1.0)) / 3.0
        mean_r2 = 2.0 * a * a / 3.0
        k = self.gain * c.peak / c.radius_m
        return self.background + self.gain * c.peak - k * mean_r, k * k * (mean_r2 - mean_r**2)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description; :meth:`from_dict` rebuilds the model."""
        return {"type": "light_model", "name": self.name, "background": self.background,
                "gain": self.gain, "velocity_mps": list(self.velocity_mps),
                "quad_panels": self.quad_panels,
                "components": [c.to_dict() for c in self.components]}

    @classmethod
    def from_dict(cls, data: Any) -> LightModel:
        if not isinstance(data, dict) or data.get("type") != "light_model":
            raise ValueError(f"not a light_model dict: {data!r}")
        data = dict(data)
        data.pop("type")
        unknown = set(data) - {"name", "background", "gain", "velocity_mps", "quad_panels",
                               "components"}
        if unknown:
            raise ValueError(f"unknown light_model parameter(s) {sorted(unknown)}")
        comps = data.pop("components", None)
        if not isinstance(comps, list):
            raise ValueError("light_model components must be a list")
        if "velocity_mps" in data:
            data["velocity_mps"] = tuple(data["velocity_mps"])
        return cls(components=tuple(component_from_dict(c) for c in comps), **data)


def as_light_model(field: Field) -> LightModel:
    """The same field as a :class:`LightModel`: a LightModel itself, a :class:`RadialField`
    or a :class:`GaussianMixtureField` (values equal bit for bit). Else ValueError."""
    if isinstance(field, LightModel):
        return field
    if isinstance(field, RadialField):
        return LightModel(components=(Cone(tuple(field.center_m), field.radius_m, field.peak),),
                          name=field.name)
    if isinstance(field, GaussianMixtureField):
        comps = tuple(Gaussian(tuple(m), s, w) for m, s, w in
                      zip(field.means_m, field.sigmas_m, field.weights, strict=True))
        return LightModel(components=comps, gain=field.peak, name=field.name)
    raise ValueError(f"no light-model form for {type(field).__name__}")


# =========================================================================== FieldBatch
def can_fail(field: Field) -> bool:
    """Whether evaluating ``field`` may raise: False for kilo_env's own field types (their
    parameters are checked when they are made and their values are plain arithmetic on
    them), True for anything else (a callable, a user's Field subclass, a moving source over
    one)."""
    if type(field) is MovingSourceField:
        return can_fail(field.base)
    return type(field) not in (RadialField, RampField, GaussianMixtureField, ImageField,
                               LightModel)


class FieldBatch:
    """One :class:`~kilo_env.fields.Field` per swarm of a batch of ``B`` swarms.

    ``values(pos (B, N, 2), t_s (B,)) -> (B, N)``; ``z_gt(t_s) -> (B,)``;
    ``variance(t_s) -> (B,)``; ``replace(swarms, fields)``; ``batch[b] -> Field``.
    ``backend``: ``"numpy"``, ``"numba"`` or None (the current default of
    :mod:`kilo_env.backend`, looked up at every call).

    A container: it does not probe its fields. The simulator's entry points do
    (:func:`~kilo_env.fields.check_field` in ``SwarmConfig(field=...)``, ``make_field`` and
    ``SwarmSim.reset(fields=...)``; distribution draws are redrawn below the variance floor).
    """

    def __init__(self, fields: Iterable[Field], backend: str | None = None) -> None:
        fields = list(fields)
        if not fields:
            raise ValueError("FieldBatch needs at least one field")
        for b, f in enumerate(fields):
            if not isinstance(f, Field):
                raise ValueError(f"fields[{b}] must be a Field, got {type(f).__name__}")
        self.backend = None if backend is None else resolve(backend)
        self._fields = fields
        cmax = max((len(f.components) for f in fields if isinstance(f, LightModel)), default=1)
        self._packed = _Packed.empty(len(fields), cmax)
        self._z = np.zeros(len(fields))
        self._var = np.zeros(len(fields))
        self._refresh(np.arange(len(fields)))

    @classmethod
    def shared(cls, field: Field, n_swarms: int, backend: str | None = None) -> FieldBatch:
        """``n_swarms`` swarms sharing ``field`` (today's case; values exactly ``field(pos)``)."""
        if isinstance(n_swarms, bool) or not isinstance(n_swarms, int) or n_swarms < 1:
            raise ValueError(f"n_swarms must be an integer >= 1, got {n_swarms!r}")
        return cls([field] * n_swarms, backend=backend)

    # ------------------------------------------------------------------ container
    def __len__(self) -> int:
        return len(self._fields)

    @property
    def n_swarms(self) -> int:
        return len(self._fields)

    def __getitem__(self, b: int) -> Field:
        return self._fields[b]

    def __iter__(self) -> Iterator[Field]:
        return iter(self._fields)

    @property
    def fields(self) -> tuple[Field, ...]:
        return tuple(self._fields)

    @property
    def time_varying(self) -> bool:
        """True if any swarm's field depends on time."""
        return bool(self._tv.any())

    @property
    def constant_field(self) -> Field | None:
        """The one field of every swarm if they share it and it does not vary in time (its
        ``values(pos)`` is then every swarm's light, the simulator's fast path), else None."""
        return self._fields[0] if self._shared and not self._any_tv else None

    @property
    def is_shared(self) -> bool:
        """True if every swarm has the same field object."""
        return self._shared

    def __repr__(self) -> str:
        names = sorted({f.name for f in self._fields})
        return f"FieldBatch(n_swarms={len(self)}, fields={names})"

    # ------------------------------------------------------------------ replace
    def replace(self, swarms: Any, fields: Field | Sequence[Field]) -> None:
        """Give swarms ``swarms`` (indices) the fields ``fields`` (one per index, or one Field
        for all of them); the other swarms keep theirs."""
        idx = self._rows(swarms)
        if isinstance(fields, Field):
            fields = [fields] * len(idx)
        fields = list(fields)
        if len(fields) != len(idx):
            raise ValueError(f"replace got {len(fields)} fields for {len(idx)} swarms")
        if len(np.unique(idx)) != len(idx):
            raise ValueError(f"replace got repeated swarm indices {idx.tolist()}")
        for f in fields:
            if not isinstance(f, Field):
                raise ValueError(f"fields must be Fields, got {type(f).__name__}")
        for b, f in zip(idx.tolist(), fields, strict=True):
            self._fields[b] = f
        self._refresh(idx)

    def _refresh(self, idx: np.ndarray) -> None:
        for b in idx.tolist():
            f = self._fields[b]
            self._packed.set_row(b, f if isinstance(f, LightModel) else None)
            if not f.time_varying:  # quadrature once per field (cached on the field)
                self._z[b], self._var[b] = f.z_gt(), f.variance()
        first = self._fields[0]
        self._shared = all(f is first for f in self._fields)
        self._is_model = np.array([isinstance(f, LightModel) for f in self._fields])
        self._tv = np.array([f.time_varying for f in self._fields])
        self._any_tv = bool(self._tv.any())
        self._can_fail = any(can_fail(f) for f in ({id(f): f for f in self._fields}.values()))

    @property
    def can_fail(self) -> bool:
        """True if evaluating some swarm's field may raise (:func:`can_fail`)."""
        return self._can_fail

    def _rows(self, swarms: Any) -> np.ndarray:
        if swarms is None:
            return np.arange(len(self._fields))
        idx = np.asarray(swarms)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise ValueError(f"a boolean swarm mask must have shape ({len(self)},)")
            return np.flatnonzero(idx)
        idx = np.atleast_1d(idx)
        if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
            raise ValueError(f"swarms must be a 1-D array of indices, got {swarms!r}")
        idx = idx.astype(np.intp)
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise ValueError(f"swarm index out of range for {len(self)} swarms: {swarms!r}")
        return np.where(idx < 0, idx + len(self), idx)

    # ------------------------------------------------------------------ evaluation
    def values(self, pos: np.ndarray, t_s: Any = 0.0, swarms: Any = None) -> np.ndarray:
        """Light at ``pos (k, N, 2)`` [m] of swarms ``swarms`` (default all, ``k = B``) at
        times ``t_s`` (scalar or ``(k,)``) [s] -> ``(k, N)`` float64."""
        if swarms is None and self._shared and not self._any_tv and type(pos) is np.ndarray:
            if pos.ndim == 3 and pos.shape[0] == len(self._fields) and pos.shape[2] == 2:
                return np.asarray(self._fields[0](pos), dtype=np.float64)  # the hot path
        rows = self._rows(swarms)
        pos = np.asarray(pos, dtype=np.float64)
        k = len(rows)
        if pos.ndim != 3 or pos.shape[0] != k or pos.shape[2] != 2:
            raise ValueError(f"pos must have shape ({k}, N, 2), got {pos.shape}")
        t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), (k,))
        if self._shared:  # today's path, bit for bit
            f = self._fields[0]
            if not f.time_varying:
                return np.asarray(f(pos), dtype=np.float64)
            return f.values_batch(pos, t, self.backend)
        model = self._is_model[rows]
        if model.all():
            return _evaluate(self._packed, np.ascontiguousarray(pos), np.ascontiguousarray(t),
                             rows, resolve(self.backend))
        out = np.empty(pos.shape[:2])
        if model.any():
            sel = np.flatnonzero(model)
            backend = resolve(self.backend)
            out[sel] = _evaluate(self._packed, np.ascontiguousarray(pos[sel]),
                                 np.ascontiguousarray(t[sel]), rows[sel], backend)
        if not model.all():
            groups: dict[int, list[int]] = {}
            for i in np.flatnonzero(~model).tolist():
                groups.setdefault(id(self._fields[rows[i]]), []).append(i)
            for members in groups.values():
                f = self._fields[rows[members[0]]]
                if f.time_varying:
                    out[members] = f.values_batch(pos[members], t[members], self.backend)
                else:
                    out[members] = f(pos[members])
        return out

    def __call__(self, pos: np.ndarray, t_s: Any = 0.0, swarms: Any = None) -> np.ndarray:
        return self.values(pos, t_s, swarms)

    def _stats(self, t_s: Any, swarms: Any, which: int) -> np.ndarray:
        if swarms is None and not self._any_tv:  # the hot path: cached per field
            return (self._z if which == 0 else self._var).copy()
        if swarms is None and self._shared:  # one time-varying field
            return self._shared_stats(t_s, len(self._fields), which)
        rows = self._rows(swarms)
        base = self._z if which == 0 else self._var
        out = base[rows].copy()
        tv = self._tv[rows]
        if tv.any():
            if self._shared:
                return self._shared_stats(t_s, len(rows), which)
            t = np.broadcast_to(np.asarray(0.0 if t_s is None else t_s, dtype=np.float64),
                                (len(rows),))
            for i in np.flatnonzero(tv).tolist():
                f = self._fields[rows[i]]
                out[i] = f.z_gt(float(t[i])) if which == 0 else f.variance(float(t[i]))
        return out

    def _shared_stats(self, t_s: Any, k: int, which: int) -> np.ndarray:
        """The shared time-varying field's ROI mean or variance at ``k`` swarms' times, once
        per distinct time."""
        stat = self._fields[0].z_gt if which == 0 else self._fields[0].variance
        t = np.asarray(0.0 if t_s is None else t_s, dtype=np.float64)
        if t.ndim == 0 or t.size == 1:
            return np.full(k, stat(float(t.reshape(-1)[0])))
        t = np.broadcast_to(t, (k,))
        if bool((t == t[0]).all()):
            return np.full(k, stat(float(t[0])))
        times, inverse = np.unique(t, return_inverse=True)
        return np.array([stat(float(u)) for u in times.tolist()])[inverse.ravel()]

    def z_gt(self, t_s: Any = None, swarms: Any = None) -> np.ndarray:
        """Ground truth (ROI mean) per swarm ``(k,)``; ``t_s`` matters for time-varying fields
        only (default 0)."""
        return self._stats(t_s, swarms, 0)

    def variance(self, t_s: Any = None, swarms: Any = None) -> np.ndarray:
        """ROI variance per swarm ``(k,)`` (the error normaliser)."""
        return self._stats(t_s, swarms, 1)


# =========================================================================== fields as data
_IMAGE_KEYS = ("image", "peak", "scale", "outside", "name")


def field_to_dict(field: Field) -> dict[str, Any]:
    """A JSON-able description of a :class:`LightModel` (:meth:`LightModel.to_dict`) or an
    :class:`~kilo_env.fields.ImageField` (its stored, already scaled image as nested lists,
    ``scale=False``); :func:`field_from_dict` rebuilds an equal field. Else ValueError."""
    if isinstance(field, LightModel):
        return field.to_dict()
    if isinstance(field, ImageField):
        return {"type": "image", "name": field.name, "image": field.image.tolist(),
                "peak": float(field.peak), "scale": False, "outside": float(field.outside)}
    raise ValueError(f"no data form for a {type(field).__name__} (light models and image "
                     "fields only)")


def field_from_dict(data: Any) -> Field:
    """The field of :func:`field_to_dict` output. Only two types are built, by name:
    ``"light_model"`` (:meth:`LightModel.from_dict`, its own component types only) and
    ``"image"``; anything else raises ValueError -- no class named in data is imported."""
    if not isinstance(data, dict):
        raise ValueError(f"a field dict must be a dict, got {type(data).__name__}")
    kind = data.get("type")
    if kind == "light_model":
        return LightModel.from_dict(data)
    if kind == "image":
        unknown = set(data) - {"type", *_IMAGE_KEYS}
        if unknown:
            raise ValueError(f"unknown image field parameter(s) {sorted(unknown)}")
        if not isinstance(data.get("image"), list):
            raise ValueError("an image field's image must be a list of rows")
        kwargs = {k: data[k] for k in _IMAGE_KEYS if k in data}
        kwargs["image"] = np.asarray(kwargs["image"], dtype=np.float64)
        return ImageField(**kwargs)
    raise ValueError(f"unknown field dict type {kind!r}; expected 'light_model' or 'image'")


__all__ = [
    "CHECKER", "COMPONENT_TYPES", "CONE", "GAUSSIAN", "HAVE_NUMBA", "RAMP", "RIDGE", "RING",
    "STRIPES", "Checker", "Component", "Cone", "FieldBatch", "Gaussian", "LightModel", "Ramp",
    "Ridge", "Ring", "Stripes", "as_light_model", "component_from_dict", "field_from_dict",
    "field_to_dict",
]
