"""Hardening of the light fields: every field the simulator is given is probed once, when the
config (or ``make_field``, or ``SwarmSim.reset(fields=...)``) receives it -- real, finite
values of the right shape in and around the ROI, an ROI variance of at least VARIANCE_FLOOR --
and a time-varying field's variance never drops below the floor, so rewards and metrics never
divide by ~0 (on either backend)."""

from __future__ import annotations

import numpy as np
import pytest

import kilo_env
from kilo_env import backend as kb
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.fields import (
    LIGHT_MAX,
    PROBE_HALF_WIDTH_M,
    ROI_HALF_WIDTH_M,
    VARIANCE_FLOOR,
    CallableField,
    ConeFamily,
    Field,
    FieldDistribution,
    GaussianMixtureField,
    ImageField,
    LightModel,
    MovingSourceField,
    RadialField,
    RampFamily,
    RampField,
    check_field,
    make_field,
)

BACKENDS = ["numpy", "numba"] if kb.HAVE_NUMBA else ["numpy"]
A = ROI_HALF_WIDTH_M


def flat(value: float = 5.0):
    return lambda p: np.full(p.shape[:-1], value)


def nan_outside_roi(p):
    inside = (np.abs(p[..., 0]) <= A) & (np.abs(p[..., 1]) <= A)
    return np.where(inside, 500.0 + 400.0 * p[..., 0], np.nan)


def run_env(field, backend: str, steps: int, **kwargs) -> list[float]:
    with kb.use_backend(backend):
        env = kilo_env.parallel_env(n_robots=6, field=field, max_cycles=steps, **kwargs)
        env.reset(seed=0)
        rewards = []
        while env.agents:
            acts = {a: np.array([1, 0, 0]) for a in env.agents}
            obs, rew, *_ = env.step(acts)
            assert all(np.isfinite(o).all() for o in obs.values())
            rewards.append(next(iter(rew.values())))
        m = env.metrics()
        assert m.pop("time_to_consensus_s") >= 0  # HOLD: E_P may stand still from the start
        assert m.pop("time_precision_below_threshold_s") > 0  # inf: the samples disagree
        assert np.isfinite(list(m.values())).all()
    return rewards


# --------------------------------------------------------------------------- zero variance


@pytest.mark.parametrize(("build", "word"), [
    (lambda: ImageField(image=np.zeros((4, 4))), "'image' (ImageField) is (nearly) constant"),
    (lambda: ImageField(image=np.full((5, 5), -3.0)), "constant"),
    (lambda: CallableField(fn=flat()), "'callable' (CallableField) is (nearly) constant"),
    (lambda: CallableField(fn=lambda p: 500.0 + 1e-12 * p[..., 0]), "constant"),
    (lambda: flat(300.0), "constant"),
    (lambda: np.zeros((3, 3)), "constant"),
    (lambda: LightModel(gain=0.0, background=300.0), "'light_model' (LightModel)"),
    (lambda: RadialField(radius_m=1e300), "constant"),
])
def test_zero_variance_fields_are_rejected_at_construction(build, word):
    with pytest.raises(ValueError, match=word.replace("(", r"\(").replace(")", r"\)")):
        SwarmConfig(field=build())
    with pytest.raises(ValueError, match="VARIANCE_FLOOR"):
        make_field(build()) if not isinstance(build(), Field) else check_field(build())


@pytest.mark.parametrize("build", [lambda: RadialField(peak=0), lambda: RampField(peak=0.0),
                                   lambda: GaussianMixtureField(peak=0),
                                   lambda: GaussianMixtureField(weights=(0.0,))])
def test_dark_parametric_fields_are_rejected_by_their_constructor(build):
    with pytest.raises(ValueError, match=r"peak must be in \(0, 1023\]|must not all be 0"):
        build()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_moving_source_that_leaves_the_roi_keeps_finite_rewards(backend):
    # Straight drift (travel_m=None): the cone has left the ROI after ~2170 s; the variance
    # is the floor there, not 0 (was ZeroDivisionError on numba, NaN on numpy).
    field = MovingSourceField(travel_m=None)
    assert field.variance(3000.0) == VARIANCE_FLOOR and field.z_gt(3000.0) == 0.0
    rewards = run_env(field, backend, steps=60, dt_s=60.0)
    assert np.isfinite(rewards).all() and max(abs(r) for r in rewards) < 1e7


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_moving_preset_runs_past_its_old_failure_time(backend):
    rewards = run_env("moving", backend, steps=45, dt_s=60.0)  # 2700 s > 2171 s
    assert np.isfinite(rewards).all() and max(abs(r) for r in rewards) < 100.0


def test_the_moving_preset_variance_is_bounded_away_from_zero_over_its_period():
    f = make_field("moving")
    speed = float(np.hypot(*f.velocity_mps))
    period = 4.0 * f.travel_m / speed
    assert period == pytest.approx(3600.0)
    times = np.linspace(0.0, period, 121)
    var = np.array([f._stats(float(t))[1] for t in times])  # raw, before the floor
    assert var.min() > 4.0e4  # the docstring's bound (least with the cone centred)
    # the source stays within travel_m of the centre, and it is periodic
    shifts = np.array([f.shift_m(float(t)) for t in times])
    assert np.abs(shifts).max() == pytest.approx(f.travel_m)
    np.testing.assert_allclose(f.shift_m(period + 123.0), f.shift_m(123.0), atol=1e-12)
    # until the first turn (900 s) it is exactly the straight drift of the old preset
    straight = MovingSourceField(travel_m=None)
    pts = np.random.default_rng(0).uniform(-0.6, 0.6, size=(50, 2))
    for t in (0.0, 10.0, 899.0, 900.0):
        np.testing.assert_array_equal(f(pts, t), straight(pts, t))
    assert not np.array_equal(f(pts, 1500.0), straight(pts, 1500.0))


def test_a_flat_time_varying_field_has_the_floor_not_zero():
    f = CallableField(fn=lambda p, t: 500.0 + np.exp(-t) * p[..., 0] * 1e3, time_varying=True)
    check_field(f)  # varies at t = 0
    assert f.variance(100.0) == VARIANCE_FLOOR  # ~0 raw
    assert f.variance(0.0) > 1e4


def test_distributions_redraw_flat_fields():
    # cones far outside the ROI give a flat field (the background): redrawn, never returned
    dist = FieldDistribution(families=(ConeFamily(center_range_m=(5.0, 6.0)), RampFamily()),
                             weights=(1.0, 1.0), z_gt_range=(0.0, LIGHT_MAX))
    fields = dist.sample(np.random.default_rng(0), 40)
    assert all(f.variance() >= VARIANCE_FLOOR for f in fields)
    assert {f.name for f in fields} == {"ramp"}


# --------------------------------------------------------------------------- probing


def test_a_callable_that_is_nan_outside_the_roi_is_rejected_at_construction():
    with pytest.raises(ValueError, match=r"non-finite values \(NaN or inf\) at \d+ of 1369 "
                                         r"points.*\(x, y\) = \(-2.7, -2.7\) m"):
        SwarmConfig(field=nan_outside_roi)  # was NaN observations from step 37


def test_a_callable_that_is_nan_beyond_the_probe_raises_when_reached():
    far = PROBE_HALF_WIDTH_M + 1.0
    f = make_field(lambda p: np.where(np.abs(p[..., 0]) > far, np.nan, 500.0 + 300 * p[..., 1]))
    with pytest.raises(ValueError, match="'callable' .*non-finite"):
        f(np.array([[far + 1.0, 0.0]]))  # an error naming the field, not a NaN observation


@pytest.mark.parametrize(("fn", "word"), [
    (lambda p: np.zeros(3), r"returned shape \(3,\)"),
    (lambda p: p[..., 0], "constant"),  # fine shape, but 0..0.45 clipped: variance ~0.01
    (lambda p: 500.0 + 100.0 * p[..., 0] + 0j, "dtype complex128"),
    (lambda p: np.full(p.shape[:-1], "a"), "dtype <U1"),
    (lambda p: None, "dtype object"),
    (lambda p: p[..., 0] > 0, "dtype bool"),
    (lambda p: 500.0 + 100.0 * p[:, 0], r"returned shape \(37, 2\)"),  # 2-D points only
    (lambda p: 1 / 0, "ZeroDivisionError"),
    (lambda p, t: p[..., 0], "TypeError"),  # needs t: a time-varying function
    (lambda p: np.where(p[..., 0] > 2.0, np.inf, 500.0 + 300 * p[..., 1]), "non-finite"),
])
def test_bad_callables_are_rejected_at_construction(fn, word):
    with pytest.raises(ValueError, match=r"field 'callable' \(CallableField\)") as err:
        SwarmConfig(field=fn)
    assert err.match(word)


def test_the_field_class_itself_gets_a_clear_message():
    hint = r"got the class RadialField; did you mean RadialField\(\)\?"
    for build in (lambda: SwarmConfig(field=RadialField), lambda: make_field(RadialField),
                  lambda: CallableField(fn=RadialField), lambda: check_field(RadialField),
                  lambda: MovingSourceField(base=RadialField),
                  lambda: SwarmSim(SwarmConfig(n_robots=3)).reset(fields=RadialField)):
        with pytest.raises(ValueError, match=hint):
            build()
    with pytest.raises(ValueError, match="got the class FieldDistribution; did you mean"):
        SwarmConfig(field=FieldDistribution)
    with pytest.raises(ValueError, match="got the class dict$"):
        SwarmConfig(field=dict)


class BadField(Field):
    def __init__(self, out):
        self.out = out

    def values(self, points, t_s=0.0):
        return self.out(points)


@pytest.mark.parametrize(("out", "word"), [
    (lambda p: np.ones(5), "shape"),
    (lambda p: np.full(p.shape[:-1], np.nan), "non-finite"),
    (lambda p: {}[0], "KeyError"),
])
def test_user_field_subclasses_are_probed_too(out, word):
    with pytest.raises(ValueError, match=rf"field 'field' \(BadField\).*{word}"):
        SwarmConfig(field=BadField(out))
    sim = SwarmSim(SwarmConfig(n_robots=3), n_swarms=2)
    sim.reset(seed=0)
    before = sim.pos.copy()
    with pytest.raises(ValueError, match="BadField"):
        sim.reset(seed=1, fields=[RadialField(), BadField(out)])
    np.testing.assert_array_equal(sim.pos, before)


def test_a_good_user_subclass_is_checked_once():
    calls = []

    class Tilt(Field):
        def values(self, points, t_s=0.0):
            calls.append(points.shape)
            return 500.0 + 400.0 * points[..., 0]

    f = Tilt()
    assert SwarmConfig(field=f).field is f
    n = len(calls)
    check_field(f)
    SwarmConfig(field=f)
    assert len(calls) == n  # marked as checked


# --------------------------------------------------------------------------- images


def test_channels_first_images_are_rejected_with_a_hint():
    rgb = np.random.default_rng(0).uniform(0, 255, size=(20, 30, 3))
    with pytest.raises(ValueError, match=r"shape \(3, 20, 30\); it looks channels-first.*"
                                         r"transpose\(1, 2, 0\)"):
        ImageField(image=rgb.transpose(2, 0, 1))  # was accepted as a (3, 20) garbage image
    ok = ImageField(image=rgb)
    assert ok.image.shape == (20, 30)
    np.testing.assert_allclose(ImageField(image=rgb[..., :1]).image,
                               ImageField(image=rgb[..., 0]).image)
    with pytest.raises(ValueError, match=r"C = 1 \(grey\), 3 \(RGB\) or 4"):
        ImageField(image=rgb[..., :2])


@pytest.mark.parametrize(("image", "word"), [
    (np.array([["a", "b"], ["c", "d"]]), "dtype <U1"),
    (np.ones((2, 2), dtype=complex), "dtype complex128"),
    (np.array([[None, 1], [2, 3]], dtype=object), "dtype object"),
    (np.ones((2, 2, 2, 2)), "2-D array"),
    (np.ones((1, 5)), "at least 2x2"),
])
def test_bad_images_name_the_problem(image, word):
    with pytest.raises(ValueError, match=rf"ImageField\.image.*{word}"):
        ImageField(image=image)


def test_image_edge_values():
    mask = np.zeros((8, 8), dtype=bool)
    mask[:4] = True
    assert SwarmConfig(field=mask).field.z_gt() == pytest.approx(LIGHT_MAX / 2, rel=0.1)
    tiny = np.array([[0.0, 5e-324], [5e-324, 0.0]])  # peak / max overflows to inf
    f = ImageField(image=tiny)
    assert np.isfinite(f.image).all() and f.image.max() == LIGHT_MAX
    check_field(f)
    big = np.array([[-1e308, 1e308], [0.0, 1e308]])
    assert np.isfinite(ImageField(image=big).image).all()


# --------------------------------------------------------------------------- parameters


@pytest.mark.parametrize("build", [
    lambda: RadialField(center_m=(np.nan, 0.0)),
    lambda: RadialField(center_m=(0.0,)),
    lambda: RadialField(center_m="xy"),
    lambda: RadialField(peak=True),
    lambda: RadialField(name=3),
    lambda: RampField(falloff_m=10**400),
    lambda: GaussianMixtureField(means_m=((np.inf, 0.0),)),
    lambda: GaussianMixtureField(weights=(np.nan,)),
    lambda: MovingSourceField(velocity_mps=(np.nan, 0.0)),
    lambda: MovingSourceField(velocity_mps=(2.0, 0.0)),
    lambda: MovingSourceField(amplitude="0.5"),
    lambda: MovingSourceField(travel_m=0.0),
    lambda: MovingSourceField(time_varying=False),
    lambda: CallableField(fn=lambda p: p[..., 0], time_varying="yes"),
    lambda: ImageField(image=np.eye(3), scale="no"),
])
def test_field_parameters_are_checked(build):
    with pytest.raises(ValueError):  # was accepted (NaN values later) or a TypeError
        build()


def test_numpy_parameters_are_converted():
    f = RadialField(center_m=np.array([0.1, -0.0]), radius_m=np.float32(0.5),
                    peak=np.int64(800))
    assert f.center_m == (pytest.approx(0.1), 0.0) and type(f.radius_m) is float
    assert type(f.peak) is float and all(type(c) is float for c in f.center_m)
    g = GaussianMixtureField(means_m=np.zeros((2, 2)), sigmas_m=np.array([0.1, 0.2]),
                             weights=[np.float32(1), 2])
    assert g.means_m == ((0.0, 0.0), (0.0, 0.0)) and g.weights == (1.0, 2.0)
    check_field(g)


def test_built_in_presets_and_held_out_fields_pass_the_check():
    from kilo_env.fields import FIELD_NAMES, held_out_fields

    for name in FIELD_NAMES:
        check_field(make_field(name))
    for held in held_out_fields():
        check_field(held.field)


# --------------------------------------------------------------------------- a failing step
class _Switch:
    """A field function that raises while ``fail`` is set (``where="robots"``: at the
    robots' positions; ``"roi"``: only on the ROI quadrature grid, i.e. in the ground truth
    of a time-varying field)."""

    def __init__(self, time_varying: bool, where: str = "robots"):
        self.fail, self.time_varying, self.where = False, time_varying, where

    def __call__(self, p, t=0.0):
        grid = p.size > 10_000
        if self.fail and (self.where == "robots") != grid:
            raise RuntimeError("sensor model exploded")
        return 500.0 - 900.0 * np.hypot(p[..., 0], p[..., 1]) + 0.01 * t


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("time_varying", "where"), [(False, "robots"), (True, "robots"),
                                                     (True, "roi")])
def test_a_field_that_raises_mid_step_leaves_the_env_where_it_was(backend, time_varying, where):
    """Issue 19: the env had already moved (positions, estimates, time) when the field raised
    at the new positions, so a retry diverged; and the error said t = 0 s at step 9. Now the
    step is all or nothing: after the error the env is as before it, retrying gives exactly
    the uninterrupted run, and the error names the true step and time."""
    actions = [np.random.default_rng(k).integers(0, [4, 6, 4], size=(6, 3)) for k in range(12)]

    def make(fn):
        field = CallableField(fn, time_varying=time_varying)
        env = kilo_env.parallel_env(n_robots=6, field=field, max_cycles=50)
        env.reset(seed=3)
        return env

    def act(env, k):
        return dict(zip(env.agents, actions[k], strict=True))

    with kb.use_backend(backend):
        switch = _Switch(time_varying, where)
        env, ref = make(switch), make(_Switch(time_varying))
        for k in range(8):
            env.step(act(env, k))
            ref.step(act(ref, k))
        before = (env.positions, env.headings, env.estimates, env.sim.steps.copy(),
                  env.sim.light.copy(), env.sim.rng.bit_generator.state)
        switch.fail = True
        with pytest.raises(ValueError) as err:
            env.step(act(env, 8))
        text = str(err.value)
        assert "sensor model exploded" in text and "control step 9 (t = 9 s)" in text
        assert "t = 0 s" not in text and "\n" not in text
        after = (env.positions, env.headings, env.estimates, env.sim.steps,
                 env.sim.light, env.sim.rng.bit_generator.state)
        for x, y in zip(before[:5], after[:5], strict=True):
            np.testing.assert_array_equal(x, y)
        assert before[5] == after[5]
        switch.fail = False
        for k in range(8, 12):
            obs, rew, *_ = env.step(act(env, k))
            obs_ref, rew_ref, *_ = ref.step(act(ref, k))
            assert rew == rew_ref
            for agent in obs:
                np.testing.assert_array_equal(obs[agent], obs_ref[agent])
        np.testing.assert_array_equal(env.positions, ref.positions)
        np.testing.assert_array_equal(env.estimates, ref.estimates)


# --------------------------------------------------------------------------- image size
def test_images_are_stored_as_float32_with_the_values_kept():
    """Issue 19: an image was kept as float64 (an 8000^2 uint8 image: 488 MiB). It is
    float32 now, scaled in float64 and then rounded, so the peak is exact and the field's
    values match the float64 computation to float32 precision."""
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 256, size=(300, 200, 3), dtype=np.uint8)
    f = ImageField(image=raw)
    assert f.image.dtype == np.float32 and f.image.shape == (300, 200)
    assert f.image.max() == LIGHT_MAX
    expect = raw[..., :3].astype(np.float64).mean(axis=-1)
    expect *= LIGHT_MAX / expect.max()
    np.testing.assert_allclose(f.image, expect, rtol=1e-7, atol=0)
    pts = rng.uniform(-A, A, size=(1000, 2))
    assert f.values(pts).dtype == np.float64
    exact = ImageField(image=np.array([[40.0, 1000.0], [500.0, 0.0]]), scale=False)
    assert exact.image.dtype == np.float32 and exact.image.tolist() == [[40, 1000], [500, 0]]


def test_an_image_past_the_size_cap_is_one_clear_error():
    from kilo_env.fields import IMAGE_MAX_PIXELS

    assert IMAGE_MAX_PIXELS == 4096 * 4096
    big = np.broadcast_to(np.uint8(7), (4097, 4096))  # no memory for the pixels themselves
    with pytest.raises(ValueError) as err:
        ImageField(image=big)
    text = str(err.value)
    assert "4097 x 4096" in text and "4096 x 4096" in text and "downsample" in text
    assert "\n" not in text
    with pytest.raises(ValueError, match="8000 x 8000"):
        ImageField(image=np.broadcast_to(np.uint8(1), (8000, 8000, 3)))
    edge = ImageField(image=np.broadcast_to(np.arange(4096, dtype=np.uint8), (4096, 4096)))
    assert edge.image.shape == (4096, 4096) and edge.image.nbytes == 64 * 2**20


def test_a_time_varying_fields_statistics_are_a_pairwise_sum_not_a_blas_dot():
    """The ROI mean and variance of a time-varying field are computed at every step. They
    were a BLAS dot (``w @ v``), which on a busy machine woke BLAS's threads at every step
    (the moving preset: 4-16 ms a step against 0.25 ms for radial at 10 robots) and whose
    summation order may follow BLAS's thread count. They are numpy's pairwise sum now, as for
    light models: exactly ``np.sum(w * v)``."""
    from kilo_env.fields import QUAD_ORDER, _quadrature_grid

    field = make_field("moving")
    for t in (0.0, 37.0, 1234.5):
        pts, w = _quadrature_grid(field.roi_half_width_m, field.quad_panels, QUAD_ORDER)
        v = field.values(pts, t)
        mean = float(np.sum(w * v))
        assert field.z_gt(t) == mean
        assert field.variance(t) == max(float(np.sum(w * (v - mean) ** 2)), VARIANCE_FLOOR)
