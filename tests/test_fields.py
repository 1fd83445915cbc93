"""Tests of kilo_env.fields: ground truth against closed forms, quadrature and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from kilo_env.backend import HAVE_NUMBA, use_backend
from kilo_env.fields import (
    FIELD_NAMES,
    LIGHT_MAX,
    ROI_HALF_WIDTH_M,
    CallableField,
    Field,
    GaussianMixtureField,
    ImageField,
    MovingSourceField,
    RadialField,
    RampField,
    make_field,
)

A = ROI_HALF_WIDTH_M


def brute_force_stats(field: Field, t_s: float = 0.0, n: int = 2000) -> tuple[float, float]:
    """Mean and variance over the ROI from an ``n x n`` midpoint grid (in row chunks)."""
    x = -A + (np.arange(n) + 0.5) * (2 * A / n)
    total = total2 = 0.0
    for rows in np.array_split(np.arange(n), 8):
        xx, yy = np.meshgrid(x[rows], x, indexing="ij")
        v = field(np.stack([xx, yy], axis=-1), t_s)
        total += float(v.sum())
        total2 += float((v * v).sum())
    mean = total / n**2
    return mean, total2 / n**2 - mean**2


def gaussian_closed_form(peak: float, w: float, s: float, a: float = A) -> tuple[float, float]:
    """Mean and variance of ``peak w exp(-r^2 / 2 s^2)`` over ``[-a, a]^2`` via math.erf."""
    g1 = s * math.sqrt(2 * math.pi) * math.erf(a / (s * math.sqrt(2))) / (2 * a)
    g2 = s * math.sqrt(math.pi) * math.erf(a / s) / (2 * a)
    mean = peak * w * g1 * g1
    return mean, (peak * w) ** 2 * g2 * g2 - mean**2


# --------------------------------------------------------------------------- ground truth


@pytest.mark.parametrize(
    ("field", "rel_mean", "rel_var"),
    [
        (RadialField(), 1e-6, 1e-6),
        (RadialField(radius_m=1.0), 1e-6, 1e-6),
        (RadialField(peak=500.0), 1e-6, 1e-6),
        # The ramp's kink (the diagonal) cuts the quadrature panels diagonally: the error is
        # O(panels^-2), measured 2.4e-6 (mean) and 1.9e-5 (variance) at 64 panels, as the
        # fields.py docstring states (~1e-5). Its closed form is what z_gt uses.
        (RampField(), 1e-5, 3e-5),
        (RampField(falloff_m=0.9), 1e-5, 3e-5),
    ],
    ids=["radial", "radial_wide", "radial_dim", "ramp", "ramp_wide"],
)
def test_closed_form_equals_quadrature(field, rel_mean, rel_var):
    closed = field._closed_form_stats()
    assert closed is not None
    quad = field._quadrature_stats(0.0)
    assert quad[0] == pytest.approx(closed[0], rel=rel_mean)
    assert quad[1] == pytest.approx(closed[1], rel=rel_var)
    assert field.z_gt() == closed[0] and field.variance() == closed[1]


def test_closed_forms_by_hand():
    # ramp: d = |x - y| / sqrt 2 has mean 2a / (3 sqrt 2) and variance a^2 / 9, so with the
    # default fall-off a sqrt 2 the mean is 1023 * 2 / 3 and the variance 1023^2 / 18
    mean, var = RampField()._closed_form_stats()
    assert mean == pytest.approx(682.0, rel=1e-14)
    assert var == pytest.approx(1023**2 / 18, rel=1e-14)
    # radial: mean distance to the centre of a square of side 2a is a (sqrt 2 + asinh 1) / 3
    mean_r = A * (math.sqrt(2) + math.log(1 + math.sqrt(2))) / 3
    r = RadialField()
    assert r.z_gt() == pytest.approx(1023 * (1 - mean_r / r.radius_m), rel=1e-14)
    k = 1023 / r.radius_m
    assert r.variance() == pytest.approx(k * k * (2 * A * A / 3 - mean_r**2), rel=1e-12)


@pytest.mark.parametrize(
    "field",
    [RadialField(), RampField(), RadialField(radius_m=0.3), RampField(falloff_m=0.3),
     RadialField(center_m=(0.1, -0.2)), GaussianMixtureField(), make_field("bimodal")],
    ids=["radial", "ramp", "radial_clipped", "ramp_clipped", "radial_offset", "gaussian",
         "bimodal"],
)
def test_ground_truth_equals_brute_force_grid(field):
    mean, var = brute_force_stats(field)
    assert field.z_gt() == pytest.approx(mean, rel=1e-4)
    assert field.variance() == pytest.approx(var, rel=1e-4)


def test_clipped_fields_have_no_closed_form():
    assert RadialField(radius_m=0.3)._closed_form_stats() is None
    assert RadialField(center_m=(0.1, 0.0))._closed_form_stats() is None
    assert RampField(falloff_m=0.3)._closed_form_stats() is None


def test_radial_numbers():
    f = RadialField()
    assert f.radius_m == pytest.approx(0.45 * math.sqrt(2))  # ~0.636 m, ROI half-diagonal
    assert f.gt_coordinate() == pytest.approx(0.344, abs=0.001)  # mean contour radius
    # the mean contour radius is the mean distance to the centre over the ROI
    assert f.gt_coordinate() == pytest.approx(0.9 * (math.sqrt(2) + math.asinh(1)) / 6)
    assert f.z_gt() == pytest.approx(1023 * (1 - 0.3443 / 0.6364), rel=1e-3)
    r = np.array([[0.0, 0.0]])
    assert f(r)[0] == 1023.0
    assert f(np.array([f.radius_m, 0.0])) == 0.0
    assert f(np.array([0.0, -f.radius_m])) == 0.0
    assert f(np.array([f.radius_m, f.radius_m]) / math.sqrt(2)) == pytest.approx(0.0, abs=1e-9)
    far = np.array([[1.0, 0.0], [0.0, 5.0], [-3.0, -3.0]])
    assert np.all(f(far) == 0.0)
    assert f(np.array([f.radius_m / 2, 0.0])) == pytest.approx(511.5)
    pts = np.array([[0.1, 0.2], [-0.3, 0.05]])
    np.testing.assert_allclose(f.spatial_coordinate(pts), np.hypot(*pts.T))


def test_ramp_numbers():
    f = RampField()
    assert f.gt_coordinate() == pytest.approx(0.212, abs=0.001)  # contour lines' distance
    assert f.gt_coordinate() == pytest.approx(2 * 0.45 / (3 * math.sqrt(2)))
    assert f(np.array([[0.3, 0.3], [-0.2, -0.2]])).tolist() == [1023.0, 1023.0]
    # zero at the two ROI corners farthest from the diagonal
    np.testing.assert_allclose(f(np.array([[A, -A], [-A, A]])), 0.0, atol=1e-9)
    assert f(np.array([A, A])) == 1023.0
    # each point is 0.2 / sqrt 2 m from the diagonal
    for p in ([0.1, -0.1], [0.3, 0.1], [-0.1, 0.1]):
        assert f(np.array(p)) == pytest.approx(1023 * (1 - 0.2 / math.sqrt(2) / f.falloff_m))
    pts = np.array([[0.2, 0.0], [0.0, 0.2]])
    np.testing.assert_allclose(f.spatial_coordinate(pts), 0.2 / math.sqrt(2))


def test_gaussian_mean_matches_erf_closed_form():
    f = GaussianMixtureField(sigmas_m=(0.2,), weights=(0.5,))
    assert f(np.array([0.0, 0.0])) == pytest.approx(511.5)  # no clipping anywhere
    mean, var = gaussian_closed_form(1023.0, 0.5, 0.2)
    assert f.z_gt() == pytest.approx(mean, rel=1e-9)
    assert f.variance() == pytest.approx(var, rel=1e-9)


def test_gaussian_mixture_is_sum_of_bumps_and_clipped():
    f = GaussianMixtureField(means_m=((0.0, 0.0), (0.1, 0.0)), sigmas_m=(0.1, 0.05),
                             weights=(0.3, 0.2), peak=1000.0)
    p = np.array([0.05, 0.02])
    expected = 1000 * (0.3 * math.exp(-(0.05**2 + 0.02**2) / 0.02)
                       + 0.2 * math.exp(-(0.05**2 + 0.02**2) / 0.005))
    assert f(p) == pytest.approx(expected, rel=1e-12)
    bright = GaussianMixtureField(means_m=((0.0, 0.0), (0.0, 0.0)), sigmas_m=(0.1, 0.1),
                                  weights=(1.0, 1.0))
    assert bright(np.array([0.0, 0.0])) == LIGHT_MAX  # 2046 clipped


# --------------------------------------------------------------------------- image


IMG = np.array([[0.0, 10.0, 20.0, 30.0], [40.0, 50.0, 60.0, 70.0], [80.0, 90.0, 100.0, 110.0]])


def test_image_orientation_and_nodes():
    f = ImageField(image=IMG, scale=False)
    rows, cols = IMG.shape
    xs = np.linspace(-A, A, cols)
    ys = np.linspace(A, -A, rows)  # row 0 is the top, y = +h
    for r in range(rows):
        for c in range(cols):
            assert f(np.array([xs[c], ys[r]])) == pytest.approx(IMG[r, c], abs=1e-9)
    assert f(np.array([-A, A])) == 0.0  # top-left corner = image[0, 0]
    assert f(np.array([A, -A])) == pytest.approx(110.0)  # bottom-right = image[-1, -1]


def test_image_bilinear_interpolation():
    f = ImageField(image=IMG, scale=False)
    rows, cols = IMG.shape
    xs = np.linspace(-A, A, cols)
    ys = np.linspace(A, -A, rows)
    # centre of the top-left cell: mean of its four corners
    assert f(np.array([(xs[0] + xs[1]) / 2, (ys[0] + ys[1]) / 2])) == pytest.approx(25.0)
    # half-way along the top edge between columns 2 and 3
    assert f(np.array([(xs[2] + xs[3]) / 2, A])) == pytest.approx(25.0)
    # a third of the way down column 1
    assert f(np.array([xs[1], ys[0] + (ys[1] - ys[0]) / 3])) == pytest.approx(10 + 40 / 3)
    # random points against scipy's bilinear interpolator
    interp = RegularGridInterpolator((ys[::-1], xs), IMG[::-1], method="linear")
    pts = np.random.default_rng(0).uniform(-A, A, size=(500, 2))
    np.testing.assert_allclose(f(pts), interp(pts[:, ::-1]), rtol=1e-12, atol=1e-9)
    # a linear image integrates to its centre value
    assert f.z_gt() == pytest.approx(55.0, rel=1e-9)


def test_image_outside_value_scaling_and_channels():
    f = ImageField(image=IMG, scale=False, outside=7.0)
    outside = np.array([[A + 1e-6, 0.0], [0.0, -A - 1e-6], [2.0, 2.0], [-0.5, 0.0]])
    assert np.all(f(outside) == 7.0)
    assert f(np.array([A, 0.0])) != 7.0  # the edge is inside
    scaled = ImageField(image=IMG)
    assert scaled.image.max() == LIGHT_MAX
    assert scaled(np.array([A, -A])) == pytest.approx(LIGHT_MAX)
    assert scaled(np.array([-A + 2 * A / 3, A])) == pytest.approx(1023 * 10 / 110)
    rgb = np.stack([IMG, 2 * IMG, 3 * IMG, np.full_like(IMG, 999.0)], axis=-1)  # RGBA
    grey = ImageField(image=rgb, scale=False)
    np.testing.assert_allclose(grey.image, 2 * IMG)
    assert ImageField(image=np.zeros((2, 2))).z_gt() == 0.0  # all-dark image is fine
    assert make_field(IMG).name == "image"


# --------------------------------------------------------------------------- callables


def test_callable_field_with_lambda():
    f = make_field(lambda p: 500.0 + 100.0 * p[..., 0])
    assert isinstance(f, CallableField)
    pts = np.array([[0.1, 0.3], [-0.2, 0.0]])
    np.testing.assert_allclose(f(pts), [510.0, 480.0])
    assert f.z_gt() == pytest.approx(500.0, rel=1e-12)
    assert f.variance() == pytest.approx(100.0**2 * A**2 / 3, rel=1e-9)
    clipped = CallableField(fn=lambda p: 3000.0 - 5000.0 * (p[..., 0] > 0))
    np.testing.assert_array_equal(clipped(np.array([[-0.1, 0.0], [0.1, 0.0]])), [1023.0, 0.0])
    timed = CallableField(fn=lambda p, t: np.full(p.shape[:-1], 10.0 * t), time_varying=True)
    assert timed.z_gt(3.0) == pytest.approx(30.0) and timed.z_gt(5.0) == pytest.approx(50.0)


def test_callable_field_shape_mismatch_and_non_finite():
    f = CallableField(fn=lambda p: np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        f(np.zeros((5, 2)))
    with pytest.raises(ValueError):
        f.z_gt()
    bad = CallableField(fn=lambda p: np.full(p.shape[:-1], np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        bad.z_gt()


# --------------------------------------------------------------------------- moving source


def test_moving_source_is_shifted_radial():
    f = MovingSourceField(velocity_mps=(0.0005, -0.00025))
    assert f.time_varying
    pts = np.random.default_rng(1).uniform(-0.6, 0.6, size=(200, 2))
    for t in (0.0, 100.0, 400.0):
        shifted = RadialField(center_m=(0.0005 * t, -0.00025 * t))
        np.testing.assert_allclose(f(pts, t), shifted(pts), rtol=1e-12, atol=1e-9)
        # the moving field integrates every step, on a coarser quadrature
        assert f.z_gt(t) == pytest.approx(shifted.z_gt(), rel=1e-5)
        assert f.variance(t) == pytest.approx(shifted.variance(), rel=1e-4)
    assert f.z_gt(0.0) == pytest.approx(RadialField().z_gt(), rel=1e-6)
    assert f.z_gt(400.0) < f.z_gt(100.0) < f.z_gt(0.0) - 1.0  # the source leaves the ROI
    assert f.z_gt(400.0) == pytest.approx(brute_force_stats(f, 400.0)[0], rel=1e-4)


def test_changing_brightness():
    base = RadialField(peak=500.0)
    f = MovingSourceField(base=base, velocity_mps=(0.0, 0.0), amplitude=0.5, period_s=100.0)
    assert f.z_gt(25.0) == pytest.approx(1.5 * base.z_gt(), rel=1e-6)  # sin = 1
    assert f.z_gt(75.0) == pytest.approx(0.5 * base.z_gt(), rel=1e-6)  # sin = -1
    assert f.z_gt(50.0) == pytest.approx(base.z_gt(), rel=1e-6)


def _random_moving_fields(rng: np.random.Generator) -> list[MovingSourceField]:
    """The preset and moving cones with random parameters (drifting, turning, pulsing)."""
    out = [make_field("moving"), MovingSourceField(velocity_mps=(0.0, 0.0), amplitude=1.0)]
    for _ in range(10):
        base = RadialField(center_m=tuple(rng.uniform(-0.3, 0.3, 2)),
                           radius_m=float(rng.choice([1e-3, 0.2, 0.636, 3.0])),
                           peak=float(rng.uniform(1.0, LIGHT_MAX)))
        out.append(MovingSourceField(
            base=base, velocity_mps=tuple(rng.uniform(-0.01, 0.01, 2)),
            amplitude=float(rng.choice([0.0, 0.3, 1.0])), period_s=float(rng.uniform(5, 900)),
            travel_m=None if rng.random() < 0.3 else float(rng.uniform(0.01, 0.5))))
    return out


def _random_times(rng: np.random.Generator, b: int) -> np.ndarray:
    return np.concatenate([[0.0, 1.0], rng.uniform(0, 50, b // 2),
                           rng.uniform(0, 1e5, b - b // 2 - 2)])


@pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled path needs numba")
def test_compiled_moving_field_equals_the_numpy_reference_bit_for_bit():
    rng = np.random.default_rng(19)
    for f in _random_moving_fields(rng):
        assert f._kernel_params("numba") is not None  # the compiled path is the one tested
        assert f._kernel_params("numpy") is None
        t = _random_times(rng, 8)
        pos = rng.uniform(-1.5, 1.5, size=(8, 33, 2))
        pos[0, 0] = f.base.center_m  # the cone's tip
        pos[1, :4] = rng.uniform(-1e3, 1e3, size=(4, 2))  # far away
        ref = np.stack([f.values(p, float(tt)) for p, tt in zip(pos, t, strict=True)])
        got = f.values_batch(pos, t, backend="numba")
        assert got.shape == ref.shape and got.tobytes() == ref.tobytes()
        assert got.reshape(8, 3, 11).tobytes() == \
            f.values_batch(pos.reshape(8, 3, 11, 2), t, backend="numba").tobytes()
        for tt in t.tolist():
            with use_backend("numba"):
                fast = f._quadrature_stats(tt)
            assert fast == Field._quadrature_stats(f, tt)  # the numpy reference, exactly


@pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled path needs numba")
def test_the_pairwise_sum_kernel_is_numpys_sum():
    from kilo_env.fields.base import _pairwise_sum

    rng = np.random.default_rng(3)
    for n in (0, 1, 7, 8, 9, 127, 128, 129, 136, 1000, 8193, 20736, 100_003):
        a = rng.standard_normal(n) * rng.uniform(0.0, 1e3, n)
        assert _pairwise_sum(a) == np.sum(a)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_shared_moving_field_at_staggered_times_equals_each_swarm_alone(backend):
    from kilo_env.fields import FieldBatch

    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("needs numba")
    rng = np.random.default_rng(5)
    f = MovingSourceField(velocity_mps=(0.004, -0.001), amplitude=0.4, period_s=70.0,
                          travel_m=0.3)
    batch = FieldBatch.shared(f, 6, backend=backend)
    pos = rng.uniform(-0.6, 0.6, size=(6, 10, 2))
    t = np.array([3.0, 3.0, 250.0, 0.0, 3.0, 99.5])
    ref = np.stack([f.values(p, float(tt)) for p, tt in zip(pos, t, strict=True)])
    assert batch.values(pos, t).tobytes() == ref.tobytes()
    with use_backend("numpy"):
        z_ref = [Field._quadrature_stats(f, float(tt)) for tt in t]
    with use_backend(backend):
        assert batch.z_gt(t).tolist() == [z for z, _ in z_ref]
        assert batch.variance(t).tolist() == [max(v, 1.0) for _, v in z_ref]
        assert batch.z_gt(t[:1]).tolist() == [z_ref[0][0]] * 6  # one time for all swarms


# --------------------------------------------------------------------------- construction


def test_make_field_names():
    expected = {"radial": RadialField, "ramp": RampField, "gaussian": GaussianMixtureField,
                "bimodal": GaussianMixtureField, "moving": MovingSourceField}
    assert set(FIELD_NAMES) == set(expected)
    for name in FIELD_NAMES:
        f = make_field(name)
        assert isinstance(f, expected[name]) and f.name == name
        assert 0.0 < f.z_gt() < LIGHT_MAX and f.variance() > 0.0
    f = RampField()
    assert make_field(f) is f


@pytest.mark.parametrize(
    "build",
    [
        lambda: RadialField(radius_m=0.0),
        lambda: RadialField(radius_m=-0.1),
        lambda: RadialField(radius_m=math.inf),
        lambda: RadialField(radius_m=math.nan),
        lambda: RadialField(radius_m="0.5"),
        lambda: RadialField(peak=-1.0),
        lambda: RadialField(peak=1024.0),
        lambda: RadialField(peak=math.nan),
        lambda: RampField(falloff_m=0.0),
        lambda: RampField(peak=2000.0),
        lambda: GaussianMixtureField(peak=-5.0),
        lambda: GaussianMixtureField(means_m=()),
        lambda: GaussianMixtureField(means_m=((0.0, 0.0, 0.0),)),
        lambda: GaussianMixtureField(sigmas_m=(0.1, 0.2)),
        lambda: GaussianMixtureField(weights=(1.0, 1.0)),
        lambda: GaussianMixtureField(sigmas_m=(0.0,)),
        lambda: GaussianMixtureField(weights=(-1.0,)),
        lambda: GaussianMixtureField(weights=(math.nan,)),
        lambda: ImageField(image=np.ones(5)),
        lambda: ImageField(image=np.ones((1, 5))),
        lambda: ImageField(image=np.ones((2, 2, 3, 1))),
        lambda: ImageField(),
        lambda: ImageField(image=np.array([[1.0, np.nan], [0.0, 1.0]])),
        lambda: ImageField(image=np.array([[1.0, np.inf], [0.0, 1.0]])),
        lambda: ImageField(image=np.ones((2, 2)), outside=-1.0),
        lambda: CallableField(fn=3.0),
        lambda: CallableField(),
        lambda: MovingSourceField(base="radial"),
        lambda: MovingSourceField(amplitude=1.5),
        lambda: MovingSourceField(period_s=0.0),
        lambda: make_field("cone"),
        lambda: make_field(""),
        lambda: make_field(5),
        lambda: make_field(None),
    ],
)
def test_value_errors(build):
    with pytest.raises(ValueError):
        build()


def test_fields_are_frozen():
    f = RadialField()
    with pytest.raises(AttributeError):
        f.radius_m = 0.1  # type: ignore[misc]
