"""Tests of kilo_env.fields' light models, per-swarm field batches and field distributions."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from kilo_env.backend import HAVE_NUMBA, use_backend
from kilo_env.fields import (
    LIGHT_MAX,
    ROI_HALF_WIDTH_M,
    CallableField,
    Checker,
    Cone,
    ConeFamily,
    FieldBatch,
    FieldDistribution,
    Gaussian,
    GaussianMixtureFamily,
    GaussianMixtureField,
    ImageField,
    LightModel,
    MovingSourceField,
    RadialField,
    Ramp,
    RampFamily,
    RampField,
    Ridge,
    RidgeFamily,
    Ring,
    Stripes,
    as_light_model,
    distribution_from_dict,
    field_distribution,
    held_out_fields,
    make_field,
)

A = ROI_HALF_WIDTH_M
BACKENDS = ["numpy", "numba"] if HAVE_NUMBA else ["numpy"]
TRAIN = field_distribution("train")
TRAIN_KINDS = {"cone", "ridge", "ramp", "gaussian"}


def random_component(rng: np.random.Generator):
    kind = rng.integers(7)
    c = tuple(rng.uniform(-0.6, 0.6, 2))
    ang, off = rng.uniform(-4, 4), rng.uniform(-0.3, 0.3)
    w, peak = rng.uniform(0.01, 0.8), rng.uniform(0, 2)
    return [Cone(c, w, peak), Ridge(ang, off, w, peak), Ramp(ang, off, w, peak),
            Gaussian(c, w, peak), Ring(c, rng.uniform(0, 0.5), w, peak),
            Stripes(ang, off, w, peak), Checker(ang, off, w, peak)][kind]


def random_models(rng: np.random.Generator, n: int, drift: bool = True) -> list[LightModel]:
    out = []
    for _ in range(n):
        comps = tuple(random_component(rng) for _ in range(rng.integers(1, 6)))
        vel = tuple(rng.uniform(-0.01, 0.01, 2)) if drift and rng.random() < 0.3 else (0.0, 0.0)
        out.append(LightModel(components=comps, background=rng.uniform(-200, 600),
                              gain=rng.uniform(0, 1500), velocity_mps=vel))
    return out


def midpoint_stats(field, t_s: float = 0.0, n: int = 2000) -> tuple[float, float]:
    """Mean and variance over the ROI on an ``n x n`` midpoint grid, from ``field.values``
    (numpy), independent of the Gauss-Legendre quadrature and the kernels."""
    x = -A + (np.arange(n) + 0.5) * (2 * A / n)
    total = total2 = 0.0
    for rows in np.array_split(np.arange(n), 8):
        xx, yy = np.meshgrid(x[rows], x, indexing="ij")
        v = field.values(np.stack([xx, yy], axis=-1), t_s)
        total += float(v.sum())
        total2 += float((v * v).sum())
    mean = total / n**2
    return mean, total2 / n**2 - mean**2


# --------------------------------------------------------------------------- evaluation


@pytest.mark.skipif(not HAVE_NUMBA, reason="needs numba")
def test_numpy_and_numba_values_are_identical():
    rng = np.random.default_rng(0)
    models = random_models(rng, 37)
    pos = rng.uniform(-0.8, 0.8, size=(37, 29, 2))
    t = rng.uniform(0, 500, size=37)
    got = {}
    for backend in BACKENDS:
        batch = FieldBatch(models, backend=backend)
        got[backend] = batch.values(pos, t)
        assert got[backend].shape == (37, 29) and got[backend].dtype == np.float64
        sub = np.array([30, 2, 5])
        np.testing.assert_array_equal(batch.values(pos[sub], t[sub], swarms=sub),
                                      got[backend][sub])
    np.testing.assert_array_equal(got["numpy"], got["numba"])
    # each row is that model's own values (numpy, one field at a time)
    for b, m in enumerate(models):
        np.testing.assert_array_equal(got["numba"][b], m.values(pos[b], t[b]))
    assert got["numpy"].min() >= 0.0 and got["numpy"].max() <= LIGHT_MAX
    assert (got["numpy"] == 0.0).any() and (got["numpy"] == LIGHT_MAX).any()  # clipping hit
    # the quadrature ground truth is identical too (same values, same sum)
    zs = {}
    for backend in BACKENDS:
        with use_backend(backend):
            fresh = [LightModel(components=m.components, background=m.background, gain=m.gain)
                     for m in models[:6]]
            zs[backend] = [(f.z_gt(), f.variance()) for f in fresh]
    assert zs["numpy"] == zs["numba"]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("spec", ["radial", "ramp", "gaussian", "bimodal"])
def test_batch_of_one_field_equals_the_field_exactly(spec, backend):
    field = make_field(spec)
    pos = np.random.default_rng(1).uniform(-0.7, 0.7, size=(6, 40, 2))
    batch = FieldBatch.shared(field, 6, backend=backend)
    assert batch.is_shared
    got = batch.values(pos, np.zeros(6))
    assert np.array_equal(got, np.stack([field(p) for p in pos]))
    assert np.array_equal(got, field(pos))
    np.testing.assert_array_equal(batch.z_gt(), np.full(6, field.z_gt()))
    np.testing.assert_array_equal(batch.variance(), np.full(6, field.variance()))


@pytest.mark.parametrize("backend", BACKENDS)
def test_light_model_forms_of_fields_are_exact(backend):
    fields = [RadialField(), RadialField(center_m=(0.1, -0.2), radius_m=0.3, peak=700.0),
              GaussianMixtureField(), make_field("bimodal"),
              GaussianMixtureField(means_m=((0.0, 0.0), (0.0, 0.0)), sigmas_m=(0.1, 0.1),
                                   weights=(1.0, 1.0))]  # clipped at LIGHT_MAX
    pos = np.random.default_rng(2).uniform(-0.7, 0.7, size=(len(fields), 50, 2))
    batch = FieldBatch([as_light_model(f) for f in fields], backend=backend)
    assert not batch.is_shared
    np.testing.assert_array_equal(batch.values(pos), np.stack([f(p) for f, p in
                                                               zip(fields, pos, strict=True)]))
    # the paper's radial field keeps its closed form as a light model
    lm = as_light_model(RadialField())
    assert lm._closed_form_stats() == RadialField()._closed_form_stats()
    lifted = LightModel(components=(Cone(peak=2.0),), background=100.0, gain=400.0)
    mean, var = lifted._closed_form_stats()
    assert mean == pytest.approx(100.0 + 800.0 / LIGHT_MAX * RadialField().z_gt(), rel=1e-12)
    assert var == pytest.approx((800.0 / LIGHT_MAX) ** 2 * RadialField().variance(), rel=1e-12)
    assert LightModel(components=(Cone(peak=3.0),), gain=400.0)._closed_form_stats() is None
    with pytest.raises(ValueError, match="RampField"):
        as_light_model(RampField())


def test_mixed_batch_with_arbitrary_fields():
    img = np.arange(20.0).reshape(4, 5) * 40
    image = ImageField(image=img)
    fields = [LightModel(components=(Ridge(0.3, 0.0, 0.4),), gain=900.0), image,
              CallableField(fn=lambda p: 300.0 + 100.0 * p[..., 0]), MovingSourceField(),
              image, make_field("radial"),
              LightModel(components=(Cone((0.1, 0.0), 0.5),), gain=800.0,
                         velocity_mps=(0.001, 0.0))]
    rng = np.random.default_rng(3)
    pos = rng.uniform(-0.5, 0.5, size=(7, 11, 2))
    t = np.array([0.0, 5.0, 10.0, 200.0, 7.0, 1.0, 300.0])
    for backend in BACKENDS:
        batch = FieldBatch(fields, backend=backend)
        assert batch.time_varying
        got = batch.values(pos, t)
        for b, f in enumerate(fields):
            np.testing.assert_array_equal(got[b], f(pos[b], t[b]))
        z, var = batch.z_gt(t), batch.variance(t)
        for b, f in enumerate(fields):
            assert z[b] == f.z_gt(t[b]) and var[b] == f.variance(t[b])
    assert batch[1] is image and len(batch) == 7 and list(batch) == fields
    assert z[3] < MovingSourceField().z_gt(0.0) and z[6] < fields[6].z_gt(0.0)  # drifted


def test_replace_changes_only_the_chosen_swarms():
    rng = np.random.default_rng(4)
    old = TRAIN.sample(rng, 8)
    batch = FieldBatch(old)
    pos = rng.uniform(-0.45, 0.45, size=(8, 20, 2))
    before, z_before = batch.values(pos), batch.z_gt()
    new = TRAIN.sample(rng, 3) + [GaussianMixtureField()]
    new[0] = LightModel(components=tuple(Gaussian((0.1 * i, 0.0), 0.1, 0.3) for i in range(7)),
                        gain=500.0)  # more components than any before: the arrays widen
    swarms = np.array([6, 1, 3, 7])
    batch.replace(swarms, new)
    after, z_after = batch.values(pos), batch.z_gt()
    keep = np.setdiff1d(np.arange(8), swarms)
    np.testing.assert_array_equal(after[keep], before[keep])
    np.testing.assert_array_equal(z_after[keep], z_before[keep])
    for i, b in enumerate(swarms):
        assert batch[b] is new[i]
        np.testing.assert_array_equal(after[b], new[i](pos[b]))
        assert z_after[b] == new[i].z_gt() != z_before[b]
    batch.replace([0], old[6])  # a single Field for one swarm
    assert batch[0] is old[6]
    for bad in ([8], [1, 1], [[0]], ["a"]):
        with pytest.raises(ValueError):
            batch.replace(bad, [old[0]] * len(bad))
    with pytest.raises(ValueError, match="fields"):
        batch.replace([0, 1], [old[0]])
    with pytest.raises(ValueError, match="shape"):
        batch.values(pos[:3])


# --------------------------------------------------------------------------- ground truth


@pytest.mark.parametrize("which", ["train", "held_out"])
def test_ground_truth_against_a_fine_midpoint_grid(which):
    """Tolerance: 2e-5 relative (mean) and 1e-4 (variance); the Gauss-Legendre quadrature
    (32 panels x 6 points) measured <= 1.3e-6 and 1.2e-5 on 40 training draws, the 2000^2
    midpoint grid itself is good to ~1e-7."""
    if which == "train":
        fields = TRAIN.sample(np.random.default_rng(5), 8)
    else:
        fields = [h.field for h in held_out_fields() if isinstance(h.field, LightModel)]
    for f in fields:
        mean, var = midpoint_stats(f)
        assert f.z_gt() == pytest.approx(mean, rel=2e-5, abs=1e-6), f.to_dict()
        assert f.variance() == pytest.approx(var, rel=1e-4, abs=1e-6), f.to_dict()


def test_drifting_ground_truth_moves_with_the_pattern():
    f = LightModel(components=(Cone((0.0, 0.0), 0.5),), gain=900.0, velocity_mps=(0.001, 0.0))
    assert f.time_varying and f.quad_panels == 24
    still = LightModel(components=(Cone((0.2, 0.0), 0.5),), gain=900.0)
    pts = np.random.default_rng(6).uniform(-0.5, 0.5, size=(50, 2))
    np.testing.assert_allclose(f(pts, 200.0), still(pts), atol=1e-9)
    assert f.z_gt(200.0) == pytest.approx(still.z_gt(), rel=1e-4)
    assert f.z_gt(200.0) == pytest.approx(midpoint_stats(f, 200.0, n=1000)[0], rel=1e-4)
    drift = field_distribution("train_drift").sample(np.random.default_rng(7), 5)
    assert all(0 < math.hypot(*d.velocity_mps) <= 0.0005 for d in drift)


# --------------------------------------------------------------------------- distributions


def test_sampling_is_seeded_and_reproducible():
    a = TRAIN.sample(np.random.default_rng(8), 12)
    b = TRAIN.sample(np.random.default_rng(8), 12)
    c = TRAIN.sample(np.random.default_rng(9), 12)
    assert [f.to_dict() for f in a] == [f.to_dict() for f in b]
    assert [f.to_dict() for f in a] != [f.to_dict() for f in c]
    rng = np.random.default_rng(8)
    one_by_one = [TRAIN.sample_one(rng) for _ in range(12)]
    assert [f.to_dict() for f in one_by_one] == [f.to_dict() for f in a]
    pos = np.random.default_rng(0).uniform(-0.5, 0.5, size=(12, 30, 2))
    ba = TRAIN.sample_batch(np.random.default_rng(8), 12)
    bb = FieldBatch(b)
    np.testing.assert_array_equal(ba.values(pos), bb.values(pos))
    np.testing.assert_array_equal(ba.z_gt(), bb.z_gt())
    assert {f.name for f in a} <= {"cone", "ridge", "ramp", "gaussians"}
    with pytest.raises(ValueError, match="Generator"):
        TRAIN.sample(np.random.RandomState(0), 2)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n must"):
        TRAIN.sample(np.random.default_rng(0), -1)


# Documented (kilo_env/fields/distributions.py): each family alone keeps z_gt within the
# training z_gt_range and spans at least this range over 300 draws.
FAMILY_SPANS = {"cones": (200.0, 650.0), "ridges": (250.0, 750.0), "ramps": (250.0, 750.0),
                "gaussians": (200.0, 650.0)}


@pytest.mark.parametrize("name", list(FAMILY_SPANS))
def test_family_ground_truth_ranges(name):
    dist = field_distribution(name)
    fields = dist.sample(np.random.default_rng(10), 300)
    z = np.array([f.z_gt() for f in fields])
    lo, hi = dist.z_gt_range
    assert z.min() >= lo and z.max() <= hi
    span = FAMILY_SPANS[name]
    assert z.min() <= span[0] and z.max() >= span[1], (z.min(), z.max())
    fam = dist.families[0]
    for f in fields:
        assert TRAIN.background_range[0] <= f.background <= TRAIN.background_range[1]
        assert TRAIN.gain_range[0] <= f.gain <= TRAIN.gain_range[1]
        kinds = {c.kind for c in f.components}
        if isinstance(fam, GaussianMixtureFamily):
            assert kinds == {"gaussian"}
            assert fam.count_range[0] <= len(f.components) <= fam.count_range[1]
            for c in f.components:
                assert fam.sigma_range_m[0] <= c.sigma_m <= fam.sigma_range_m[1]
        else:
            assert len(f.components) == 1 and kinds == {fam.type}
            (c,) = f.components
            if isinstance(fam, ConeFamily):
                assert fam.radius_range_m[0] <= c.radius_m <= fam.radius_range_m[1]
            else:
                assert fam.width_range_m[0] <= c.width_m <= fam.width_range_m[1]
                assert fam.offset_range_m[0] <= c.offset_m <= fam.offset_range_m[1]


def test_train_ground_truth_covers_150_to_850():
    fields = TRAIN.sample(np.random.default_rng(11), 2000)
    z = np.array([f.z_gt() for f in fields])
    assert z.min() <= 150.0 and z.max() >= 850.0, (z.min(), z.max())
    assert TRAIN.z_gt_range[0] <= z.min() and z.max() <= TRAIN.z_gt_range[1]
    counts = np.histogram(z, bins=[150, 300, 450, 600, 750, 850])[0]
    assert np.all(counts >= 50), counts  # spread, not only the ends
    names = [f.name for f in fields]
    assert all(names.count(n) > 300 for n in ("cone", "ridge", "ramp", "gaussians"))


def test_held_out_fields_are_outside_the_training_support():
    held = {h.name: h for h in held_out_fields()}
    assert len(held) >= 8 and all(h.reason for h in held.values())
    cone, ridge, ramp, gauss = TRAIN.families
    z_lo, z_hi = TRAIN.z_gt_range

    def kinds(name):
        return [c.kind for c in held[name].field.components]

    for name in ("ring", "stripes", "checker"):
        assert not set(kinds(name)) & TRAIN_KINDS
    assert kinds("crossing_ridges") == ["ridge", "ridge"]  # training: one ridge, never two
    assert held["dark"].field.z_gt() < z_lo
    assert held["bright"].field.z_gt() > z_hi
    (step,) = held["step"].field.components
    assert step.kind == "ramp" and step.width_m < ramp.width_range_m[0]
    slope, spike = held["spike"].field.components  # a ramp with a gaussian: no training kind
    assert slope.kind == "ramp" and spike.kind == "gaussian"
    assert spike.sigma_m < gauss.sigma_range_m[0]
    assert slope.width_m > ramp.width_range_m[1]  # wider than any training ramp: gentle
    tilt = held["tilt"].field
    assert tilt.background < TRAIN.background_range[0] and tilt.gain > TRAIN.gain_range[1]
    (plane,) = tilt.components
    corners = np.array([[A, A], [A, -A], [-A, A], [-A, -A]])
    s = corners @ np.array([math.cos(plane.angle_rad), math.sin(plane.angle_rad)])
    s -= plane.offset_m
    assert np.all(np.abs(s) < plane.width_m / 2)  # linear over the whole ROI: no plateau
    v = tilt(corners)
    assert 0.0 < v.min() and v.max() < LIGHT_MAX  # and unclipped
    # every training ramp has both plateaus inside the ROI: |offset| + width / 2 < A
    assert max(map(abs, ramp.offset_range_m)) + ramp.width_range_m[1] / 2 < A
    assert not isinstance(held["image"].field, LightModel)
    for h in held.values():  # fields work in a batch and have a finite ground truth
        assert 0.0 <= h.field.z_gt() <= LIGHT_MAX and h.field.variance() > 15.0**2
    # the levels spread over the range: memorising one level fits at most two fields
    z = np.array([h.field.z_gt() for h in held.values()])
    assert all(np.sum(np.abs(z - level) < 60.0) <= 2 for level in np.arange(0.0, 1024.0, 5.0))
    assert z.min() < 100.0 and z.max() > 1000.0, z
    batch = FieldBatch([h.field for h in held.values()])
    pos = np.random.default_rng(12).uniform(-A, A, size=(len(held), 10, 2))
    got = batch.values(pos)
    for b, h in enumerate(held.values()):
        np.testing.assert_array_equal(got[b], h.field(pos[b]))


# --------------------------------------------------------------------------- config as data


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: FieldDistribution(gain_range=(500.0, 100.0)), "gain_range"),
        (lambda: FieldDistribution(gain_range=(-1.0, 100.0)), "gain_range"),
        (lambda: FieldDistribution(background_range=(0.0, math.nan)), "background_range"),
        (lambda: FieldDistribution(z_gt_range=(500.0, 500.0)), "z_gt_range"),
        (lambda: FieldDistribution(z_gt_range=(0.0, 2000.0)), "z_gt_range"),
        (lambda: FieldDistribution(weights=(1.0, 1.0)), "weights"),
        (lambda: FieldDistribution(weights=(0.0, 0.0, 0.0, 0.0)), "weights"),
        (lambda: FieldDistribution(weights=(1.0, -1.0, 1.0, 1.0)), "weights"),
        (lambda: FieldDistribution(families=()), "families"),
        (lambda: FieldDistribution(families=("cone",), weights=(1.0,)), "families"),
        (lambda: FieldDistribution(drift_speed_range_mps=(-0.1, 0.0)), "drift_speed_range_mps"),
        (lambda: FieldDistribution(max_tries=0), "max_tries"),
        (lambda: FieldDistribution(name=""), "name"),
        (lambda: ConeFamily(radius_range_m=(0.0, 0.5)), "radius_range_m"),
        (lambda: ConeFamily(center_range_m=(0.1,)), "center_range_m"),
        (lambda: RidgeFamily(width_range_m=(-0.1, 0.5)), "width_range_m"),
        (lambda: RampFamily(angle_range_rad=(0.0, math.inf)), "angle_range_rad"),
        (lambda: GaussianMixtureFamily(count_range=(0, 3)), "count_range"),
        (lambda: GaussianMixtureFamily(count_range=(1.5, 3)), "count_range"),
        (lambda: GaussianMixtureFamily(sigma_range_m=(0.0, 0.1)), "sigma_range_m"),
        (lambda: Cone(radius_m=-1.0), "radius_m"),
        (lambda: Cone(center_m=(0.0,)), "center_m"),
        (lambda: Ridge(width_m=0.0), "width_m"),
        (lambda: Ramp(peak=-1.0), "peak"),
        (lambda: Gaussian(sigma_m=math.nan), "sigma_m"),
        (lambda: Ring(radius_m=-0.1), "radius_m"),
        (lambda: Stripes(angle_rad=math.inf), "angle_rad"),
        (lambda: LightModel(components=()), "components"),
        (lambda: LightModel(components=(RadialField(),)), "components"),
        (lambda: LightModel(gain=-1.0), "gain"),
        (lambda: LightModel(background=math.inf), "background"),
        (lambda: LightModel(velocity_mps=(0.0, math.nan)), "velocity_mps"),
        (lambda: LightModel(quad_panels=0), "quad_panels"),
        (lambda: FieldBatch([]), "FieldBatch"),
        (lambda: FieldBatch(["radial"]), "Field"),
        (lambda: FieldBatch.shared(RadialField(), 0), "n_swarms"),
        (lambda: field_distribution("test"), "field distribution"),
    ],
)
def test_bad_parameters_raise_value_error_naming_them(build, name):
    with pytest.raises(ValueError, match=name):
        build()


@pytest.mark.parametrize("name", ["train", "train_drift", "cones", "gaussians"])
def test_to_dict_from_dict_round_trip(name):
    dist = field_distribution(name)
    data = json.loads(json.dumps(dist.to_dict()))
    back = distribution_from_dict(data)
    assert back == dist and back.to_dict() == dist.to_dict()
    assert FieldDistribution.from_dict(data) == dist and field_distribution(data) == dist
    a = dist.sample(np.random.default_rng(13), 4)
    b = back.sample(np.random.default_rng(13), 4)
    assert [f.to_dict() for f in a] == [f.to_dict() for f in b]
    text = dist.describe()
    assert name in text and "gain" in text and "z_gt" in text
    for f in a:  # sampled fields are data too
        g = LightModel.from_dict(json.loads(json.dumps(f.to_dict())))
        assert g.to_dict() == f.to_dict()
        pts = np.random.default_rng(0).uniform(-A, A, size=(20, 2))
        np.testing.assert_array_equal(g(pts, 3.0), f(pts, 3.0))


def test_from_dict_rejects_unknown_types_and_keys():
    good = TRAIN.to_dict()
    bad_family = json.loads(json.dumps(good))
    bad_family["families"][0]["type"] = "os.system"
    bad_key = dict(good, shell="rm -rf /")
    bad_family_key = json.loads(json.dumps(good))
    bad_family_key["families"][1]["__class__"] = "x"
    for data, match in [(bad_family, "unknown family type"), (bad_key, "unknown"),
                        (bad_family_key, "unknown"), (dict(good, type="LightModel"), "not a"),
                        ([], "not a"), ("train", "not a")]:
        with pytest.raises(ValueError, match=match):
            distribution_from_dict(data)
    model = LightModel(components=(Cone(), Gaussian()), gain=300.0).to_dict()
    bad_comp = json.loads(json.dumps(model))
    bad_comp["components"][1]["type"] = "subprocess.Popen"
    with pytest.raises(ValueError, match="unknown component type"):
        LightModel.from_dict(bad_comp)
    with pytest.raises(ValueError, match="unknown"):
        LightModel.from_dict(dict(model, evil=1))
