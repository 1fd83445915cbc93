"""Scalar light fields over the plane, each with its ground truth over the region of interest.

(``kilo_env.fields.base``; everything here is importable from ``kilo_env.fields``.)

A field maps points ``(..., 2)`` in metres (and a time in seconds) to light values ``(...)``
in Kilobot sensor units (0..1023). Every field knows its ground-truth mean ``z_gt`` over the
region of interest (ROI, the paper's 0.9 m x 0.9 m arena centred at the origin) and the
variance over the ROI that normalises the error metrics. Closed forms are used where they
exist (``radial`` with its default radius, ``ramp``); everything else uses composite
Gauss-Legendre quadrature (``QUAD_PANELS`` x ``QUAD_ORDER`` points per axis; for smooth
fields the error is at round-off level; for piecewise-linear ones with a kink inside the ROI
it is ~1e-8 relative for the cone and ~1e-5 for the ramp, whose kink cuts panels diagonally;
see ``tests/test_fields.py``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

LIGHT_MAX = 1023.0
"""Largest Kilobot ambient-light reading (10-bit ADC)."""

ROI_HALF_WIDTH_M = 0.45
"""Half the side of the paper's 0.9 m x 0.9 m arena, the region of interest."""

QUAD_PANELS = 64
QUAD_ORDER = 6


@lru_cache(maxsize=8)
def _quadrature_grid(half_width_m: float, panels: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(P, 2)`` and weights ``(P,)`` of composite Gauss-Legendre on the square."""
    nodes, weights = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(-half_width_m, half_width_m, panels + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[:-1] + edges[1:])
    x = (mid[:, None] + half[:, None] * nodes[None, :]).ravel()
    w = (half[:, None] * weights[None, :]).ravel()
    xx, yy = np.meshgrid(x, x, indexing="ij")
    ww = np.outer(w, w).ravel() / (2.0 * half_width_m) ** 2
    pts = np.stack([xx.ravel(), yy.ravel()], axis=-1)
    pts.setflags(write=False)
    ww.setflags(write=False)
    return pts, ww


class Field(ABC):
    """Base class: a light field over the plane.

    Subclasses implement :meth:`values`. ``time_varying`` fields depend on ``t_s``; the others
    ignore it and cache their ROI statistics.
    """

    name: str = "field"
    time_varying: bool = False
    roi_half_width_m: float = ROI_HALF_WIDTH_M
    quad_panels: int = QUAD_PANELS
    """Quadrature panels per axis; time-varying fields use fewer, as they integrate every step."""

    @abstractmethod
    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        """Light at ``points`` ``(..., 2)`` [m] and time ``t_s`` [s], shape ``(...)``."""

    def __call__(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        return self.values(np.asarray(points, dtype=np.float64), t_s)

    def _quadrature_stats(self, t_s: float) -> tuple[float, float]:
        pts, w = _quadrature_grid(self.roi_half_width_m, self.quad_panels, QUAD_ORDER)
        v = np.asarray(self.values(pts, t_s), dtype=np.float64)
        if v.shape != (len(pts),):
            raise ValueError(
                f"field {self.name!r} returned shape {v.shape} for points of shape {pts.shape}; "
                f"expected {(len(pts),)}"
            )
        if not np.all(np.isfinite(v)):
            raise ValueError(f"field {self.name!r} returned non-finite values inside the ROI")
        mean = float(w @ v)
        var = float(w @ (v - mean) ** 2)
        return mean, var

    def _stats(self, t_s: float) -> tuple[float, float]:
        if self.time_varying:
            last = getattr(self, "_last_stats", None)
            if last is None or last[0] != t_s:
                last = (t_s, self._quadrature_stats(t_s))
                object.__setattr__(self, "_last_stats", last)
            return last[1]
        cached = getattr(self, "_cached_stats", None)
        if cached is None:
            cached = self._closed_form_stats() or self._quadrature_stats(0.0)
            object.__setattr__(self, "_cached_stats", cached)
        return cached

    def _closed_form_stats(self) -> tuple[float, float] | None:
        """(mean, variance) over the ROI in closed form, or None to use quadrature."""
        return None

    def z_gt(self, t_s: float = 0.0) -> float:
        """Ground truth: the mean of the field over the ROI [sensor units]."""
        return self._stats(t_s)[0]

    def variance(self, t_s: float = 0.0) -> float:
        """Variance of the field over the ROI [sensor units^2], the error normaliser."""
        return self._stats(t_s)[1]

    def spatial_coordinate(self, points: np.ndarray) -> np.ndarray | None:
        """The paper's camera mapping of positions to a 1-D coordinate (None if it has none)."""
        return None

    def gt_coordinate(self, t_s: float = 0.0) -> float | None:
        """The coordinate of the mean contour in the mapping above (None if none)."""
        return None


@dataclass(frozen=True, eq=False)
class RadialField(Field):
    """The paper's cone: ``peak`` at ``center_m``, falling linearly to 0 at ``radius_m``.

    With the default radius (the ROI's half-diagonal, ~0.636 m) the mean contour is a circle
    of radius ~0.344 m.
    """

    center_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = ROI_HALF_WIDTH_M * math.sqrt(2.0)
    peak: float = LIGHT_MAX
    name: str = "radial"

    def __post_init__(self) -> None:
        _check_positive("radius_m", self.radius_m)
        _check_light("peak", self.peak)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        r = np.hypot(points[..., 0] - self.center_m[0], points[..., 1] - self.center_m[1])
        return self.peak * np.maximum(0.0, 1.0 - r / self.radius_m)

    def _closed_form_stats(self) -> tuple[float, float] | None:
        a = self.roi_half_width_m
        if tuple(self.center_m) != (0.0, 0.0) or self.radius_m < a * math.sqrt(2.0):
            return None
        # Over a square of half-side a: E[r] = a (sqrt 2 + asinh 1) / 3, E[r^2] = 2 a^2 / 3.
        mean_r = a * (math.sqrt(2.0) + math.asinh(1.0)) / 3.0
        mean_r2 = 2.0 * a * a / 3.0
        k = self.peak / self.radius_m
        return self.peak - k * mean_r, k * k * (mean_r2 - mean_r**2)

    def spatial_coordinate(self, points: np.ndarray) -> np.ndarray:
        """Distance to the centre [m], the paper's ``r_i = m(x_i, y_i)``."""
        points = np.asarray(points, dtype=np.float64)
        return np.hypot(points[..., 0] - self.center_m[0], points[..., 1] - self.center_m[1])

    def gt_coordinate(self, t_s: float = 0.0) -> float:
        """Radius of the mean contour [m]."""
        return self.radius_m * (1.0 - self.z_gt(t_s) / self.peak)


@dataclass(frozen=True, eq=False)
class RampField(Field):
    """The paper's inverted V: ``peak`` on the diagonal y = x, linear fall-off to 0 at the two
    ROI corners farthest from it (``falloff_m`` ~0.636 m). The mean contour is two lines
    parallel to the diagonal, ~0.212 m away."""

    falloff_m: float = ROI_HALF_WIDTH_M * math.sqrt(2.0)
    peak: float = LIGHT_MAX
    name: str = "ramp"

    def __post_init__(self) -> None:
        _check_positive("falloff_m", self.falloff_m)
        _check_light("peak", self.peak)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        d = np.abs(points[..., 0] - points[..., 1]) / math.sqrt(2.0)
        return self.peak * np.maximum(0.0, 1.0 - d / self.falloff_m)

    def _closed_form_stats(self) -> tuple[float, float] | None:
        a = self.roi_half_width_m
        if self.falloff_m < a * math.sqrt(2.0):
            return None
        # d = |x - y| / sqrt 2 with x - y triangular on [-2a, 2a]: E[d] = 2a/(3 sqrt 2),
        # Var[d] = a^2 / 9.
        k = self.peak / self.falloff_m
        return self.peak - k * 2.0 * a / (3.0 * math.sqrt(2.0)), k * k * a * a / 9.0

    def spatial_coordinate(self, points: np.ndarray) -> np.ndarray:
        """Distance to the diagonal [m]."""
        points = np.asarray(points, dtype=np.float64)
        return np.abs(points[..., 0] - points[..., 1]) / math.sqrt(2.0)

    def gt_coordinate(self, t_s: float = 0.0) -> float:
        """Distance of the two mean contour lines to the diagonal [m]."""
        return self.falloff_m * (1.0 - self.z_gt(t_s) / self.peak)


@dataclass(frozen=True, eq=False)
class GaussianMixtureField(Field):
    """Sum of isotropic Gaussian bumps, ``peak * sum_k w_k exp(-|p - mu_k|^2 / (2 s_k^2))``,
    clipped to 0..1023. One component is uni-modal; several give a multi-modal field."""

    means_m: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    sigmas_m: tuple[float, ...] = (0.2,)
    weights: tuple[float, ...] = (1.0,)
    peak: float = LIGHT_MAX
    name: str = "gaussian"

    def __post_init__(self) -> None:
        means = np.asarray(self.means_m, dtype=np.float64)
        if means.ndim != 2 or means.shape[1] != 2 or len(means) == 0:
            raise ValueError(
                f"means_m must be a non-empty list of (x, y) pairs, got {self.means_m}"
            )
        if len(self.sigmas_m) != len(means) or len(self.weights) != len(means):
            raise ValueError(
                f"sigmas_m ({len(self.sigmas_m)}) and weights ({len(self.weights)}) must have one "
                f"entry per mean ({len(means)})"
            )
        for s in self.sigmas_m:
            _check_positive("sigmas_m", s)
        if any(not math.isfinite(w) or w < 0 for w in self.weights):
            raise ValueError(f"weights must be finite and >= 0, got {self.weights}")
        _check_light("peak", self.peak)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        out = np.zeros(points.shape[:-1])
        for (mx, my), s, w in zip(self.means_m, self.sigmas_m, self.weights, strict=True):
            d2 = (points[..., 0] - mx) ** 2 + (points[..., 1] - my) ** 2
            out += w * np.exp(-0.5 * d2 / (s * s))
        return np.clip(self.peak * out, 0.0, LIGHT_MAX)


@dataclass(frozen=True, eq=False)
class ImageField(Field):
    """A 2-D array mapped onto the ROI, bilinearly interpolated.

    ``image[row, col]``: row 0 is the top edge (y = +h), column 0 the left edge (x = -h), as
    an image is displayed. Values are scaled so that ``image.max()`` maps to ``peak`` unless
    ``scale=False``. Outside the ROI the field is ``outside`` (default 0).
    """

    image: np.ndarray = None  # type: ignore[assignment]
    peak: float = LIGHT_MAX
    scale: bool = True
    outside: float = 0.0
    name: str = "image"

    def __post_init__(self) -> None:
        img = np.asarray(self.image, dtype=np.float64)
        if img.ndim == 3:
            img = img[..., :3].mean(axis=-1)
        if img.ndim != 2 or min(img.shape) < 2:
            raise ValueError(f"image must be a 2-D array of at least 2x2, got shape {img.shape}")
        if not np.all(np.isfinite(img)):
            raise ValueError("image must contain only finite values")
        if self.scale:
            top = img.max()
            img = img * (self.peak / top) if top > 0 else img
        object.__setattr__(self, "image", np.clip(img, 0.0, LIGHT_MAX))
        _check_light("outside", self.outside)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        h = self.roi_half_width_m
        rows, cols = self.image.shape
        u = (points[..., 0] + h) / (2 * h) * (cols - 1)
        v = (h - points[..., 1]) / (2 * h) * (rows - 1)
        inside = (u >= 0) & (u <= cols - 1) & (v >= 0) & (v <= rows - 1)
        u = np.clip(u, 0, cols - 1)
        v = np.clip(v, 0, rows - 1)
        c0 = np.minimum(np.floor(u).astype(np.intp), cols - 2)
        r0 = np.minimum(np.floor(v).astype(np.intp), rows - 2)
        fu, fv = u - c0, v - r0
        img = self.image
        top = img[r0, c0] * (1 - fu) + img[r0, c0 + 1] * fu
        bottom = img[r0 + 1, c0] * (1 - fu) + img[r0 + 1, c0 + 1] * fu
        return np.where(inside, top * (1 - fv) + bottom * fv, self.outside)


@dataclass(frozen=True, eq=False)
class CallableField(Field):
    """Any user function ``f(points[..., 2]) -> values[...]`` (or ``f(points, t_s)`` when
    ``time_varying``), clipped to 0..1023."""

    fn: Callable[..., np.ndarray] = None  # type: ignore[assignment]
    time_varying: bool = False
    name: str = "callable"

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise ValueError(f"field must be callable, got {type(self.fn).__name__}")

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        out = self.fn(points, t_s) if self.time_varying else self.fn(points)
        out = np.asarray(out, dtype=np.float64)
        if out.shape != points.shape[:-1]:
            raise ValueError(
                f"field callable returned shape {out.shape} for points of shape {points.shape}; "
                f"expected {points.shape[:-1]}"
            )
        return np.clip(out, 0.0, LIGHT_MAX)


@dataclass(frozen=True, eq=False)
class MovingSourceField(Field):
    """A time-varying field: a ``base`` field whose pattern moves at ``velocity_mps`` and whose
    brightness is scaled by ``1 + amplitude * sin(2 pi t / period_s)`` (the paper's future
    work: a moving or changing source). Ground truth is recomputed for every time."""

    base: Field = field(default_factory=lambda: RadialField())
    velocity_mps: tuple[float, float] = (0.0005, 0.0)
    amplitude: float = 0.0
    period_s: float = 600.0
    time_varying: bool = True
    name: str = "moving"
    quad_panels: int = 24

    def __post_init__(self) -> None:
        if not isinstance(self.base, Field):
            raise ValueError(f"base must be a Field, got {type(self.base).__name__}")
        if not 0.0 <= self.amplitude <= 1.0:
            raise ValueError(f"amplitude must be in [0, 1], got {self.amplitude}")
        _check_positive("period_s", self.period_s)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        shift = np.asarray(self.velocity_mps, dtype=np.float64) * t_s
        gain = 1.0 + self.amplitude * math.sin(2.0 * math.pi * t_s / self.period_s)
        return np.clip(gain * self.base.values(points - shift, t_s), 0.0, LIGHT_MAX)


FIELD_NAMES = ("radial", "ramp", "gaussian", "bimodal", "moving")


def make_field(spec: str | Field | Callable[..., np.ndarray] | np.ndarray) -> Field:
    """A :class:`Field` from a name in :data:`FIELD_NAMES`, a Field, an image array, or a
    callable ``f(points) -> values``."""
    if isinstance(spec, Field):
        return spec
    if isinstance(spec, str):
        presets: dict[str, Callable[[], Field]] = {
            "radial": RadialField,
            "ramp": RampField,
            "gaussian": lambda: GaussianMixtureField(),
            "bimodal": lambda: GaussianMixtureField(
                means_m=((-0.2, -0.15), (0.22, 0.18)), sigmas_m=(0.12, 0.15), weights=(1.0, 0.8),
                name="bimodal",
            ),
            "moving": MovingSourceField,
        }
        if spec not in presets:
            raise ValueError(f"field must be one of {FIELD_NAMES}, a Field, an array or a "
                             f"callable, got {spec!r}")
        return presets[spec]()
    if isinstance(spec, np.ndarray):
        return ImageField(image=spec)
    if callable(spec):
        return CallableField(fn=spec)
    raise ValueError(
        f"field must be one of {FIELD_NAMES}, a Field, an array or a callable, "
        f"got {type(spec).__name__}"
    )


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def _check_light(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and 0.0 <= value <= LIGHT_MAX):
        raise ValueError(f"{name} must be in [0, {LIGHT_MAX:g}], got {value!r}")
