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

Checks: every field the simulator is given passes :func:`check_field` (``SwarmConfig(field=...)``,
:func:`make_field`, ``FieldBatch``, ``SwarmSim.reset(fields=...)``): it is evaluated on a grid
out to ``PROBE_HALF_WIDTH_M`` (three ROI widths either side of the centre) and must return real,
finite numbers of the points' shape there, and its variance over the ROI must be at least
:data:`VARIANCE_FLOOR` (the error metrics and rewards divide by it). A time-varying field's
:meth:`Field.variance` never returns less than the floor (a moving source may leave the ROI).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from kilo_env.backend import njit, resolve
from kilo_env.checks import is_finite_number, is_number, number_between

LIGHT_MAX = 1023.0
"""Largest Kilobot ambient-light reading (10-bit ADC)."""

ROI_HALF_WIDTH_M = 0.45
"""Half the side of the paper's 0.9 m x 0.9 m arena, the region of interest."""

QUAD_PANELS = 64
QUAD_ORDER = 6

VARIANCE_FLOOR = 1.0
"""Smallest ROI variance of a simulation field [sensor units^2]: a standard deviation of one
step of the Kilobot's 10-bit light ADC (half the default light noise). A field flatter than this
is constant to a robot, and the error metrics and rewards divide by the variance: static fields
below it are rejected by :func:`check_field`; a time-varying field's :meth:`Field.variance` is
clamped to it (so rewards stay finite, at most ~1e6 per term, when e.g. a moving source leaves
the ROI)."""

PROBE_HALF_WIDTH_M = 6 * ROI_HALF_WIDTH_M
""":func:`check_field` evaluates a field on a grid over ``[-2.7 m, 2.7 m]^2`` (the ROI and three
ROI widths around its centre), where the robots of an episode are found."""
PROBE_POINTS = 37
"""Probe grid points per axis (0.15 m apart; the ROI's edges and centre are among them)."""
PROBE_TIMES_S = (0.0, 1.0, 1000.0)
"""Times a time-varying field is probed at (a static one at t = 0 only)."""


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


_RECENT_TIMES = 64
"""ROI statistics a time-varying field keeps, for its most recently asked times."""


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

    def values_batch(self, points: np.ndarray, t_s: np.ndarray, backend: str | None = None
                     ) -> np.ndarray:
        """Light at ``points`` ``(B, ..., 2)`` [m], row ``b`` at time ``t_s[b]`` [s], shape
        ``(B, ...)``: ``self(points[b], t_s[b])`` stacked (a subclass may compile it)."""
        return np.stack([self(p, float(tt)) for p, tt in zip(points, t_s, strict=True)])

    @property
    def label(self) -> str:
        """How error messages name this field: ``field 'radial' (RadialField)``."""
        return f"field {getattr(self, 'name', '?')!r} ({type(self).__name__})"

    def _quadrature_stats(self, t_s: float) -> tuple[float, float]:
        pts, w = _quadrature_grid(self.roi_half_width_m, self.quad_panels, QUAD_ORDER)
        v = _checked_values(self.label, self.values(pts, t_s), pts, t_s, where=" inside the ROI")
        # np.sum, not BLAS (w @ v): the same pairwise sum on every machine, never threaded;
        # a threaded BLAS dot woke its threads at every step of a time-varying field, 5-14 ms
        # each on a busy machine (the moving preset's steps were ~20x a radial one's)
        mean = float(np.sum(w * v))
        var = float(np.sum(w * (v - mean) ** 2))
        return mean, var

    def _stats(self, t_s: float) -> tuple[float, float]:
        if self.time_varying:  # the last few times asked (swarms of a batch at their times)
            recent = getattr(self, "_recent_stats", None)
            if recent is None:
                recent = {}
                object.__setattr__(self, "_recent_stats", recent)
            stats = recent.get(t_s)
            if stats is None:
                stats = self._quadrature_stats(t_s)
                if len(recent) >= _RECENT_TIMES:
                    del recent[next(iter(recent))]  # the oldest
                recent[t_s] = stats
            return stats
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
        """Variance of the field over the ROI [sensor units^2], the error normaliser; for a
        time-varying field at least :data:`VARIANCE_FLOOR` (static fields are checked against it
        once, by :func:`check_field`)."""
        var = self._stats(t_s)[1]
        return max(var, VARIANCE_FLOOR) if self.time_varying else var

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
        own = type(self).__name__
        object.__setattr__(self, "center_m", _check_point(f"{own}.center_m", self.center_m))
        object.__setattr__(self, "radius_m", _check_positive(f"{own}.radius_m", self.radius_m))
        object.__setattr__(self, "peak", _check_peak(f"{own}.peak", self.peak))
        _check_name(self.name)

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
        own = type(self).__name__
        object.__setattr__(self, "falloff_m", _check_positive(f"{own}.falloff_m", self.falloff_m))
        object.__setattr__(self, "peak", _check_peak(f"{own}.peak", self.peak))
        _check_name(self.name)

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
        own = type(self).__name__
        try:
            means = tuple(_check_point(f"{own}.means_m", m) for m in self.means_m)
        except (TypeError, ValueError):
            means = ()
        if not means:
            raise ValueError(
                f"means_m must be a non-empty list of finite (x, y) pairs, got {self.means_m!r}"
            )
        try:
            sigmas, weights = tuple(self.sigmas_m), tuple(self.weights)
        except TypeError:
            raise ValueError("sigmas_m and weights must be sequences of numbers, got "
                             f"{self.sigmas_m!r} and {self.weights!r}") from None
        if len(sigmas) != len(means) or len(weights) != len(means):
            raise ValueError(
                f"sigmas_m ({len(sigmas)}) and weights ({len(weights)}) must have one "
                f"entry per mean ({len(means)})"
            )
        sigmas = tuple(_check_positive(f"{own}.sigmas_m", s) for s in sigmas)
        weights = tuple(number_between(f"{own}.weights", w, 0.0, 1e6) for w in weights)
        if sum(weights) <= 0:
            raise ValueError(f"weights must not all be 0 (a dark field), got {self.weights!r}")
        object.__setattr__(self, "means_m", means)
        object.__setattr__(self, "sigmas_m", sigmas)
        object.__setattr__(self, "weights", weights)
        object.__setattr__(self, "peak", _check_peak(f"{own}.peak", self.peak))
        _check_name(self.name)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        out = np.zeros(points.shape[:-1])
        for (mx, my), s, w in zip(self.means_m, self.sigmas_m, self.weights, strict=True):
            d2 = (points[..., 0] - mx) ** 2 + (points[..., 1] - my) ** 2
            out += w * np.exp(-0.5 * d2 / (s * s))
        return np.clip(self.peak * out, 0.0, LIGHT_MAX)


IMAGE_MAX_PIXELS = 4096 * 4096
"""The most pixels an :class:`ImageField` takes (4096 x 4096: 64 MiB as float32; over the
0.9 m ROI a pixel is then 0.2 mm, far below a Kilobot's 33 mm body). A larger image is a
ValueError: downsample it."""


@dataclass(frozen=True, eq=False)
class ImageField(Field):
    """A 2-D array mapped onto the ROI, bilinearly interpolated.

    ``image[row, col]``: row 0 is the top edge (y = +h), column 0 the left edge (x = -h), as
    an image is displayed. Values are scaled so that ``image.max()`` maps to ``peak`` unless
    ``scale=False``. Outside the ROI the field is ``outside`` (default 0).

    The image is stored as float32 (the scaling computed in float64, then rounded; light
    values are at most 1023, so float32 keeps them to ~6e-5 sensor units), at most
    :data:`IMAGE_MAX_PIXELS` pixels (4096 x 4096): an 8000 x 8000 image is a ValueError,
    not 488 MiB of float64.
    """

    image: np.ndarray = None  # type: ignore[assignment]
    peak: float = LIGHT_MAX
    scale: bool = True
    outside: float = 0.0
    name: str = "image"

    def __post_init__(self) -> None:
        own = type(self).__name__
        if self.image is None:
            raise ValueError(f"{own}.image must be a 2-D array (H, W) or (H, W, C), got None")
        try:
            img = np.asarray(self.image)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{own}.image must be an array, got {type(self.image).__name__}: "
                             f"{err}") from None
        if img.dtype.kind not in "biuf":
            raise ValueError(f"{own}.image must hold real numbers (or booleans), got dtype "
                             f"{img.dtype}")
        if img.ndim == 3:
            channels = img.shape[-1]
            if channels not in (1, 3, 4):
                hint = ("; it looks channels-first (C, H, W): pass image.transpose(1, 2, 0)"
                        if img.shape[0] in (1, 3, 4) else "")
                raise ValueError(
                    f"{own}.image: a 3-D image must be (H, W, C) with C = 1 (grey), 3 (RGB) or 4 "
                    f"(RGBA, the alpha channel ignored), got shape {img.shape}{hint}"
                )
        plane = img.shape[:2] if img.ndim == 3 else img.shape
        if img.ndim not in (2, 3) or min(plane) < 2:
            raise ValueError(f"{own}.image must be a 2-D array of at least 2x2 (or (H, W, C)), "
                             f"got shape {img.shape}")
        pixels = int(plane[0]) * int(plane[1])
        if pixels > IMAGE_MAX_PIXELS:
            raise ValueError(f"{own}.image has {plane[0]} x {plane[1]} = {pixels:,} pixels, "
                             f"more than the {IMAGE_MAX_PIXELS:,} (4096 x 4096) an ImageField "
                             "takes: downsample it (at the cap a pixel is 0.2 mm of the ROI)")
        if not isinstance(self.scale, bool | np.bool_):
            raise ValueError(f"{own}.scale must be True or False, got {self.scale!r}")
        object.__setattr__(self, "scale", bool(self.scale))
        object.__setattr__(self, "peak", _check_light(f"{own}.peak", self.peak))
        object.__setattr__(self, "image", _image_float32(own, img, self.scale, self.peak))
        object.__setattr__(self, "outside", _check_light(f"{own}.outside", self.outside))
        _check_name(self.name)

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


_IMAGE_ROWS = 512
"""Rows converted at a time by :func:`_image_float32` (bounds its float64 scratch)."""


def _image_float32(own: str, img: np.ndarray, scale: bool, peak: float) -> np.ndarray:
    """A checked image ``(H, W)`` or ``(H, W, C)`` as the float32 ``(H, W)`` light an
    ImageField keeps: the mean of the first 3 channels, scaled so that its maximum is
    ``peak`` (``scale``), clipped to 0..1023. Computed in float64 a block of rows at a
    time, so the scratch memory stays small whatever the image's size; ValueError naming
    ``own`` for a non-finite value."""
    rows = img.shape[0]

    def block(r: int) -> np.ndarray:
        part = img[r:r + _IMAGE_ROWS].astype(np.float64)
        return part[..., :3].mean(axis=-1) if part.ndim == 3 else part

    top = -np.inf
    for r in range(0, rows, _IMAGE_ROWS):
        part = block(r)
        if not np.all(np.isfinite(part)):
            raise ValueError(f"{own}.image must contain only finite values")
        top = max(top, float(part.max()))
    factor = 1.0
    if scale and top > 0:
        factor = peak / top  # inf only if top is subnormal
    out = np.empty(img.shape[:2], dtype=np.float32)
    for r in range(0, rows, _IMAGE_ROWS):
        part = block(r)
        if factor != 1.0:
            part = part * factor if math.isfinite(factor) else part / top * peak
        out[r:r + _IMAGE_ROWS] = np.clip(part, 0.0, LIGHT_MAX)
    return out


@dataclass(frozen=True, eq=False)
class CallableField(Field):
    """Any user function ``f(points[..., 2]) -> values[...]`` (or ``f(points, t_s)`` when
    ``time_varying``), clipped to 0..1023."""

    fn: Callable[..., np.ndarray] = None  # type: ignore[assignment]
    time_varying: bool = False
    name: str = "callable"

    def __post_init__(self) -> None:
        if isinstance(self.fn, type):
            hint = f"; did you mean {self.fn.__name__}()?" if issubclass(self.fn, Field) else ""
            raise ValueError(f"field must be a function f(points) -> values, got the class "
                             f"{self.fn.__name__}{hint}")
        if not callable(self.fn):
            raise ValueError(f"field must be callable, got {type(self.fn).__name__}")
        if not isinstance(self.time_varying, bool | np.bool_):
            raise ValueError(f"time_varying must be True or False, got {self.time_varying!r}")
        object.__setattr__(self, "time_varying", bool(self.time_varying))
        _check_name(self.name)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        """The function's values, clipped to 0..1023; ValueError naming the field if it fails
        or returns anything but finite real numbers of the points' shape."""
        try:
            out = self.fn(points, t_s) if self.time_varying else self.fn(points)
        except Exception as err:  # a user function: say which field failed, and where
            when = f", t = {t_s:g} s" if self.time_varying else ""  # a static one has no t
            raise ValueError(
                f"{self.label}: its function raised {type(err).__name__}: {err} (points of "
                f"shape {np.shape(points)}{when})"
            ) from err
        return np.clip(_checked_values(self.label, out, points,
                                       t_s if self.time_varying else None), 0.0, LIGHT_MAX)


@dataclass(frozen=True, eq=False)
class MovingSourceField(Field):
    """A time-varying field: a ``base`` field whose pattern moves at ``velocity_mps`` (back and
    forth within ``travel_m`` of its start, see below) and whose brightness is scaled by
    ``1 + amplitude * sin(2 pi t / period_s)`` (the paper's future work: a moving or changing
    source). Ground truth is recomputed for every time; the variance is never below
    :data:`VARIANCE_FLOOR` (e.g. ``amplitude=1`` darkens the field at ``3/4 period_s``)."""

    base: Field = field(default_factory=lambda: RadialField())
    velocity_mps: tuple[float, float] = (0.0005, 0.0)
    amplitude: float = 0.0
    period_s: float = 600.0
    travel_m: float | None = ROI_HALF_WIDTH_M
    """The source turns back after moving this far from its start, and oscillates between
    ``-travel_m`` and ``+travel_m`` along ``velocity_mps`` (a triangle wave of period
    ``4 travel_m / |velocity|``; until the first turn the shift is exactly ``velocity t``).
    None: it drifts on for ever, and once the pattern has left the ROI the variance is the
    floor. The default preset (radial cone, 0.5 mm/s, 0.45 m: turns at 900 s, period 3600 s)
    keeps its ROI variance >= 4.2e4 over the whole period (least with the cone centred)."""
    time_varying: bool = True
    name: str = "moving"
    quad_panels: int = 24

    def __post_init__(self) -> None:
        own = type(self).__name__
        if isinstance(self.base, type) and issubclass(self.base, Field):
            raise ValueError(f"base must be a Field instance, got the class "
                             f"{self.base.__name__}; did you mean {self.base.__name__}()?")
        if not isinstance(self.base, Field):
            raise ValueError(f"base must be a Field, got {type(self.base).__name__}")
        vel = _check_point(f"{own}.velocity_mps", self.velocity_mps)
        if math.hypot(*vel) > 1.0:
            raise ValueError(f"velocity_mps must have a speed <= 1 m/s, got {self.velocity_mps!r}")
        object.__setattr__(self, "velocity_mps", vel)
        amplitude = number_between(f"{own}.amplitude", self.amplitude, 0.0, 1.0)
        object.__setattr__(self, "amplitude", amplitude)
        object.__setattr__(self, "period_s", _check_positive(f"{own}.period_s", self.period_s))
        if self.travel_m is not None:
            travel = number_between(f"{own}.travel_m", self.travel_m, 0.0, 100.0,
                                    low_open=True)
            object.__setattr__(self, "travel_m", travel)
        if self.time_varying is not True:
            raise ValueError(f"a MovingSourceField is time-varying, got time_varying="
                             f"{self.time_varying!r}")
        _check_name(self.name)

    def shift_m(self, t_s: float) -> np.ndarray:
        """How far the pattern has moved at ``t_s`` [m], ``(2,)``."""
        vel = np.asarray(self.velocity_mps, dtype=np.float64)
        speed = math.hypot(*self.velocity_mps)
        if self.travel_m is None or speed == 0.0:
            return vel * t_s
        turn_s = self.travel_m / speed  # time to the first turn
        if t_s <= turn_s:
            return vel * t_s
        u = (t_s / turn_s) % 4.0  # quarter periods: out, back through the start, out, back
        s = u if u <= 1.0 else (2.0 - u if u <= 3.0 else u - 4.0)
        return vel * (s * turn_s)

    def values(self, points: np.ndarray, t_s: float = 0.0) -> np.ndarray:
        """The numpy reference; :meth:`values_batch` and the ROI statistics use a compiled
        kernel instead for a cone base on the numba backend (equal bit for bit)."""
        shift = self.shift_m(t_s)
        gain = 1.0 + self.amplitude * math.sin(2.0 * math.pi * t_s / self.period_s)
        return np.clip(gain * self.base.values(points - shift, t_s), 0.0, LIGHT_MAX)

    def _kernel_params(self, backend: str | None) -> np.ndarray | None:
        """The packed parameters of :func:`_moving_cone_values`, or None when the kernel does
        not apply (the numpy backend, a subclass, a base other than a RadialField)."""
        if (resolve(backend) != "numba" or type(self) is not MovingSourceField
                or type(self.base) is not RadialField):
            return None
        params = getattr(self, "_packed_params", None)
        if params is None:
            b = self.base
            travel = -1.0 if self.travel_m is None else self.travel_m
            params = np.array([*self.velocity_mps, math.hypot(*self.velocity_mps), travel,
                               self.amplitude, self.period_s, *b.center_m, b.radius_m, b.peak])
            object.__setattr__(self, "_packed_params", params)
        return params

    def values_batch(self, points: np.ndarray, t_s: np.ndarray, backend: str | None = None
                     ) -> np.ndarray:
        params = self._kernel_params(backend)
        if params is None:
            return super().values_batch(points, t_s)
        pts = np.ascontiguousarray(points, dtype=np.float64)
        t = np.ascontiguousarray(t_s, dtype=np.float64)
        if pts.ndim < 2 or pts.shape[-1] != 2 or t.shape != pts.shape[:1]:
            return super().values_batch(points, t_s)
        flat = pts.reshape(pts.shape[0], -1, 2)
        out = np.empty(flat.shape[:2])
        _moving_cone_values(flat, t, params, LIGHT_MAX, out)
        return out.reshape(pts.shape[:-1])

    def _quadrature_stats(self, t_s: float) -> tuple[float, float]:
        params = self._kernel_params(None)
        if params is None:
            return super()._quadrature_stats(t_s)
        grid = getattr(self, "_quad_axis", None)
        if grid is None:
            pts, w = _quadrature_grid(self.roi_half_width_m, self.quad_panels, QUAD_ORDER)
            grid = (np.ascontiguousarray(pts[:self.quad_panels * QUAD_ORDER, 1]), w)  # its axis
            object.__setattr__(self, "_quad_axis", grid)
        mean, var = _moving_cone_stats(grid[0], grid[1], float(t_s), params, LIGHT_MAX)
        if not (math.isfinite(mean) and math.isfinite(var)):  # the reference names the problem
            return super()._quadrature_stats(t_s)
        return mean, var


# --------------------------------------------------------------------------- moving kernels
# The moving cone (the ``moving`` preset) compiled: they repeat MovingSourceField.shift_m,
# .values and RadialField.values operation for operation (np.maximum, np.clip as ternaries,
# zero signs included) and numpy's pairwise summation, so they equal the numpy path bit for bit
# (tests/test_fields.py).
@njit(cache=True)
def _pairwise_block(a, lo, n):
    """``np.sum(a[lo:lo + n])`` for ``n <= 128``, as numpy sums it (8 lanes)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _pairwise_sum(a):
    """``np.sum(a)`` of a 1-D float64 array bit for bit: numpy's pairwise summation (halves
    cut at multiples of 8 down to blocks of <= 128), walked with a stack (numba's cache
    cannot reload a recursive function)."""
    node_lo = np.empty(192, np.int64)
    node_n = np.empty(192, np.int64)
    node_open = np.empty(192, np.bool_)
    sums = np.empty(192)
    top, nsum = 0, 0
    node_lo[0], node_n[0], node_open[0] = 0, a.shape[0], True
    while top >= 0:
        lo, n, fresh = node_lo[top], node_n[top], node_open[top]
        if n <= 128:
            sums[nsum] = _pairwise_block(a, lo, n)
            nsum += 1
            top -= 1
        elif fresh:  # visit the left half, then the right half, then come back to add them
            n2 = n // 2
            n2 -= n2 % 8
            node_open[top] = False
            node_lo[top + 1], node_n[top + 1], node_open[top + 1] = lo + n2, n - n2, True
            node_lo[top + 2], node_n[top + 2], node_open[top + 2] = lo, n2, True
            top += 2
        else:
            sums[nsum - 2] = sums[nsum - 2] + sums[nsum - 1]
            nsum -= 1
            top -= 1
    return 0.0 + sums[0]


@njit(cache=True)
def _moving_shift_gain(t, params):
    """``(shift x, shift y, gain)`` of the packed moving source at time ``t``."""
    vx, vy, speed, travel = params[0], params[1], params[2], params[3]
    if travel < 0.0 or speed == 0.0:
        sx, sy = vx * t, vy * t
    else:
        turn = travel / speed
        if t <= turn:
            sx, sy = vx * t, vy * t
        else:
            u = (t / turn) % 4.0
            s = u if u <= 1.0 else (2.0 - u if u <= 3.0 else u - 4.0)
            st = s * turn
            sx, sy = vx * st, vy * st
    gain = 1.0 + params[4] * math.sin(2.0 * math.pi * t / params[5])
    return sx, sy, gain


@njit(cache=True)
def _moving_cone_at(x, y, sx, sy, gain, params, hi):
    """The moving cone's light at ``(x, y)`` with shift ``(sx, sy)`` and ``gain``."""
    r = math.hypot((x - sx) - params[6], (y - sy) - params[7])
    a = 1.0 - r / params[8]
    v = gain * (params[9] * (0.0 if 0.0 >= a else a))
    v = v if v > 0.0 else 0.0
    return v if v < hi else hi


@njit(cache=True)
def _moving_cone_values(pos, t, params, hi, out):
    """``out[b, j]``: the moving cone at ``pos[b, j]`` at time ``t[b]``."""
    for b in range(pos.shape[0]):
        sx, sy, gain = _moving_shift_gain(t[b], params)
        for j in range(pos.shape[1]):
            out[b, j] = _moving_cone_at(pos[b, j, 0], pos[b, j, 1], sx, sy, gain, params, hi)


@njit(cache=True)
def _moving_cone_stats(nodes, w, t, params, hi):
    """``(mean, variance)`` of the moving cone at time ``t`` under the tensor quadrature of
    :func:`_quadrature_grid` (point ``i P + j`` at ``(nodes[i], nodes[j])``, weights ``w``), as
    ``Field._quadrature_stats`` sums them. Points surely outside the cone (``dx^2 + dy^2`` a
    margin of 1e-9 above ``radius^2``, where ``hypot >= radius``) are 0 without a ``hypot``
    (``r = inf``)."""
    p = nodes.shape[0]
    sx, sy, gain = _moving_shift_gain(t, params)
    dx = np.empty(p)
    dy = np.empty(p)
    for i in range(p):
        dx[i] = (nodes[i] - sx) - params[6]
        dy[i] = (nodes[i] - sy) - params[7]
    radius = params[8]
    outside = radius * radius * (1.0 + 1e-9) if 1e-100 < radius < 1e100 else np.inf
    r = np.empty(p * p)
    for i in range(p):  # the hypot calls alone, so the loop below vectorises
        for j in range(p):
            d2 = dx[i] * dx[i] + dy[j] * dy[j]
            r[i * p + j] = np.inf if d2 >= outside else math.hypot(dx[i], dy[j])
    v = np.empty(p * p)
    wv = np.empty(p * p)
    peak = params[9]
    for k in range(p * p):  # inf: 1 - inf / radius = -inf, a value of 0 as for any r >= radius
        a = 1.0 - r[k] / radius
        z = gain * (peak * (0.0 if 0.0 >= a else a))
        z = z if z > 0.0 else 0.0
        v[k] = z if z < hi else hi
        wv[k] = w[k] * v[k]
    mean = _pairwise_sum(wv)
    for k in range(p * p):
        d = v[k] - mean
        wv[k] = w[k] * (d * d)
    return mean, _pairwise_sum(wv)


FIELD_NAMES = ("radial", "ramp", "gaussian", "bimodal", "moving")


def make_field(spec: str | Field | Callable[..., np.ndarray] | np.ndarray) -> Field:
    """A :class:`Field` from a name in :data:`FIELD_NAMES`, a Field, an image array, or a
    callable ``f(points) -> values``, checked by :func:`check_field`."""
    if isinstance(spec, type):
        hint = f"; did you mean {spec.__name__}()?" if issubclass(spec, Field) else ""
        raise ValueError(f"field must be one of {FIELD_NAMES}, a Field instance, an array or a "
                         f"callable, got the class {spec.__name__}{hint}")
    if isinstance(spec, Field):
        return check_field(spec)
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
        return check_field(presets[spec]())
    if isinstance(spec, np.ndarray):
        return check_field(ImageField(image=spec))
    if callable(spec):
        return check_field(CallableField(fn=spec))
    raise ValueError(
        f"field must be one of {FIELD_NAMES}, a Field, an array or a callable, "
        f"got {type(spec).__name__}"
    )


# --------------------------------------------------------------------------- checks
def check_field(field: Field) -> Field:
    """``field`` itself if the simulator can use it, else ValueError naming the field and the
    problem: it must be a :class:`Field` instance (not the class); on the probe grid
    (``PROBE_POINTS`` x ``PROBE_POINTS`` points over ``+-PROBE_HALF_WIDTH_M``, at t = 0 and, if
    time-varying, at ``PROBE_TIMES_S``) it must return real, finite numbers of the points'
    shape; its variance over the ROI at t = 0 must be >= :data:`VARIANCE_FLOOR`. A field that
    passed is marked and not probed again."""
    if isinstance(field, type):
        hint = f"; did you mean {field.__name__}()?" if issubclass(field, Field) else ""
        raise ValueError(f"field must be a Field instance, got the class {field.__name__}{hint}")
    if not isinstance(field, Field):
        raise ValueError(f"field must be a Field instance, got {type(field).__name__}")
    if getattr(field, "_field_checked", False):
        return field
    label = field.label
    grid = _probe_grid()
    for t in PROBE_TIMES_S if field.time_varying else (0.0,):
        pts = grid.copy()  # a function that writes into its input cannot spoil the grid
        try:
            out = field.values(pts, t)
        except Exception as err:
            if isinstance(field, CallableField) and isinstance(err, ValueError):
                raise ValueError(f"{err} (found by probing it on a {PROBE_POINTS}x{PROBE_POINTS}"
                                 f" grid over +-{PROBE_HALF_WIDTH_M:g} m)") from err
            raise ValueError(f"{label} failed on the probe points (shape {grid.shape}, "
                             f"t = {t:g} s): {type(err).__name__}: {err}") from err
        _checked_values(label, out, grid, t, where=" on the probe grid (+-"
                        f"{PROBE_HALF_WIDTH_M:g} m)")
    try:
        mean, var = field._stats(0.0)
    except ValueError:
        raise
    except Exception as err:
        raise ValueError(f"{label}: its ROI statistics failed: {type(err).__name__}: "
                         f"{err}") from err
    if not (math.isfinite(mean) and math.isfinite(var)):
        raise ValueError(f"{label} has a non-finite ROI mean or variance ({mean}, {var})")
    if var < VARIANCE_FLOOR:
        raise ValueError(
            f"{label} is (nearly) constant over the ROI: its variance there is {var:.3g} "
            f"sensor units^2 (mean {mean:.4g}), below VARIANCE_FLOOR = {VARIANCE_FLOOR:g}; the "
            "error metrics and rewards divide by this variance"
        )
    try:
        object.__setattr__(field, "_field_checked", True)
    except (AttributeError, TypeError):  # e.g. a user subclass with __slots__: check again later
        pass
    return field


@lru_cache(maxsize=1)
def _probe_grid() -> np.ndarray:
    x = np.linspace(-PROBE_HALF_WIDTH_M, PROBE_HALF_WIDTH_M, PROBE_POINTS)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    grid = np.stack([xx, yy], axis=-1)
    grid.setflags(write=False)
    return grid


def _checked_values(label: str, out: object, points: np.ndarray, t_s: float | None,
                    where: str = "") -> np.ndarray:
    """``out`` (a field's values at ``points``) as float64, or ValueError naming ``label``:
    real numbers, of shape ``points.shape[:-1]``, finite (``t_s`` None: a static field, no
    time named)."""
    arr = np.asarray(out)
    expected = np.shape(points)[:-1]
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{label} returned values of dtype {arr.dtype}{where}; light values "
                         "must be real numbers")
    if arr.shape != expected:
        raise ValueError(f"{label} returned shape {arr.shape} for points of shape "
                         f"{np.shape(points)}; expected {expected}")
    arr = arr.astype(np.float64, copy=False)
    bad = ~np.isfinite(arr)
    if bad.any():
        first = np.unravel_index(int(np.argmax(bad)), bad.shape) if bad.ndim else ()
        x, y = np.asarray(points, dtype=np.float64)[first][:2]
        raise ValueError(
            f"{label} returned non-finite values (NaN or inf) at {int(bad.sum())} of {bad.size} "
            f"points{where}, e.g. at (x, y) = ({x:.3g}, {y:.3g}) m"
            + ("" if t_s is None else f", t = {t_s:g} s")
        )
    return arr


def _check_positive(name: str, value: float) -> float:
    """``value`` as a float if it is a finite number > 0 (not a bool)."""
    if not (is_finite_number(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _check_light(name: str, value: float) -> float:
    """``value`` as a float if it is a light level in ``[0, LIGHT_MAX]`` (not a bool)."""
    if not (is_number(value) and 0.0 <= value <= LIGHT_MAX):
        raise ValueError(f"{name} must be in [0, {LIGHT_MAX:g}], got {value!r}")
    return float(value) + 0.0


def _check_peak(name: str, value: float) -> float:
    """A peak light level in ``(0, LIGHT_MAX]``: a peak of 0 is a dark, constant field."""
    if not (is_number(value) and 0.0 < value <= LIGHT_MAX):
        raise ValueError(f"{name} must be in (0, {LIGHT_MAX:g}] (a peak of 0 is a dark, "
                         f"constant field), got {value!r}")
    return float(value)


def _check_point(name: str, value: object) -> tuple[float, float]:
    """``value`` as an ``(x, y)`` pair of finite floats."""
    try:
        x, y = value  # type: ignore[misc]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (x, y) pair of finite numbers, got {value!r}") \
            from None
    if not all(is_finite_number(v) for v in (x, y)):
        raise ValueError(f"{name} must be an (x, y) pair of finite numbers, got {value!r}")
    return (float(x) + 0.0, float(y) + 0.0)


def _check_name(name: object) -> None:
    if not isinstance(name, str):
        raise ValueError(f"a field's name must be a string, got {name!r}")
