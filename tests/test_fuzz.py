"""Property-based fuzzing (Hypothesis) of everything a user hands the simulator: SwarmConfig and
EnvConfig values, fields (images of odd shapes and dtypes, callables that misbehave, parametric
fields), and actions to ``SwarmSim.step`` and ``env.step``.

The property everywhere: an input either works (and then the stored values are plain, finite,
in bounds, and the simulation stays finite) or raises ValueError/TypeError whose message names
the argument; a rejected step changes nothing. Deterministic (``derandomize=True``, no example
database) and fast (a few hundred examples, ~20-30 s in all).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

import kilo_env  # noqa: E402
from kilo_env import backend as kb  # noqa: E402
from kilo_env.config import INT_FIELDS, SWARM_BOUNDS, SwarmConfig  # noqa: E402
from kilo_env.core import SwarmSim  # noqa: E402
from kilo_env.env_config import ENV_BOUNDS, REWARD_WEIGHT_MAX, EnvConfig  # noqa: E402
from kilo_env.fields import (  # noqa: E402
    LIGHT_MAX,
    PROBE_HALF_WIDTH_M,
    VARIANCE_FLOOR,
    GaussianMixtureField,
    RadialField,
    RampField,
)
from kilo_env.reward import REWARD_TERMS  # noqa: E402
from tests.test_hardening_config import swarm_config as bounded_swarm_config  # noqa: E402

BACKENDS = ["numpy", "numba"] if kb.HAVE_NUMBA else ["numpy"]


def fuzz(n: int):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


# --------------------------------------------------------------------------- value strategies

SPECIAL = [0, 1, -1, 0.0, -0.0, 1e308, -1e308, 5e-324, math.nan, math.inf, -math.inf, 2**63,
           10**400, -(10**400), True, False, None, "", "1", "nan", 1j, [1.0], (), {}]

numpy_scalars = st.one_of(
    st.integers(-128, 127).map(np.int8), st.integers(0, 255).map(np.uint8),
    st.integers(-(2**63), 2**63 - 1).map(np.int64), st.integers(0, 2**64 - 1).map(np.uint64),
    st.floats(width=16).map(np.float16), st.floats(width=32).map(np.float32),
    st.floats().map(np.float64), st.booleans().map(np.bool_),
    st.floats(allow_nan=False, allow_infinity=False).map(np.longdouble),
)

any_value = st.one_of(
    st.sampled_from(SPECIAL), st.integers(-(10**6), 10**6), st.integers(), st.floats(),
    st.floats(-10.0, 10.0), numpy_scalars, st.text(max_size=3), st.complex_numbers(max_magnitude=5),
    st.lists(st.floats(-1, 1), max_size=2),
)


def in_bounds(name: str, bounds=SWARM_BOUNDS) -> st.SearchStrategy:
    b = bounds[name]
    if name in INT_FIELDS or name in ("max_cycles", "max_neighbours", "render_size_px"):
        return st.integers(int(b.low), int(b.high))
    return st.floats(b.low, b.high, exclude_min=b.low_open)


def values_for(name: str, bounds=SWARM_BOUNDS) -> st.SearchStrategy:
    edge = bounds[name]
    near = st.sampled_from([edge.low, edge.high, -edge.high, 2 * edge.high + 1, edge.low - 1e-9])
    return st.one_of(any_value, in_bounds(name, bounds), near)


def swarm_config(**kwargs) -> SwarmConfig:
    """The one setting fuzzed alone, with partners that let it reach its bounds (3 robots)."""
    return bounded_swarm_config(**{"n_robots": 3, **kwargs})


def assert_stored(value, name: str, bound) -> None:
    kind = int if name in INT_FIELDS or isinstance(bound.low, int) and name != "render_extent_m" \
        else float
    assert type(value) is kind, (name, value, type(value))
    assert math.isfinite(value) and bound.low <= value <= bound.high, (name, value)
    if bound.low_open:
        assert value > bound.low
    assert math.copysign(1.0, value) == 1.0 or value < 0, (name, value)


def expect_error_naming(err: BaseException, *names: str) -> None:
    assert isinstance(err, ValueError | TypeError), repr(err)
    msg = str(err)
    assert any(n in msg for n in names), (names, msg)


# --------------------------------------------------------------------------- SwarmConfig


@fuzz(400)
@given(name=st.sampled_from(list(SWARM_BOUNDS)), data=st.data())
def test_swarm_config_accepts_or_names_the_value(name, data):
    value = data.draw(values_for(name), label=name)
    try:
        cfg = swarm_config(**{name: value})
    except Exception as err:  # noqa: BLE001 - the property is about what is raised
        event(f"rejected: {type(err).__name__}")
        expect_error_naming(err, name)
        return
    event("accepted")
    stored = getattr(cfg, name)
    assert_stored(stored, name, SWARM_BOUNDS[name])
    assert stored == value  # converted, not changed


optional_in_bounds = st.fixed_dictionaries(
    {"n_robots": st.integers(1, 12), "substeps": st.integers(1, 4),
     "n_signals": st.integers(1, 6), "max_senders": st.integers(1, 16)},
    optional={n: in_bounds(n) for n in SWARM_BOUNDS if n not in INT_FIELDS},
)


@fuzz(60)
@given(kwargs=optional_in_bounds, backend=st.sampled_from(BACKENDS), seed=st.integers(0, 99))
def test_every_in_bounds_config_runs_and_stays_finite(kwargs, backend, seed):
    try:
        cfg = SwarmConfig(**kwargs)
    except ValueError as err:  # only the documented cross-field rules may refuse
        event("rejected: cross-field rule")
        assert "init_spacing_m" in str(err) or "neighbour_memory" in str(err), str(err)
        return
    event("accepted")
    sim = SwarmSim(cfg, n_swarms=2, max_neighbours=3, backend=backend)
    sim.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        sim.step(rng.integers(0, sim.action_nvec, size=(2, cfg.n_robots, 3)))
    for name in ("pos", "heading", "estimate", "light", "nb_dist_mm", "nb_estimate"):
        assert np.isfinite(getattr(sim, name)).all(), name
    assert (sim.light >= 0).all() and (sim.light <= LIGHT_MAX).all()
    z, var = sim.ground_truth()
    assert np.isfinite(z).all() and (var >= VARIANCE_FLOOR).all()


# --------------------------------------------------------------------------- EnvConfig


@fuzz(150)
@given(name=st.sampled_from(list(ENV_BOUNDS)), data=st.data())
def test_env_config_accepts_or_names_the_value(name, data):
    value = data.draw(values_for(name, ENV_BOUNDS), label=name)
    try:
        cfg = EnvConfig(**{name: value})
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        expect_error_naming(err, name)
        return
    event("accepted")
    assert_stored(getattr(cfg, name), name, ENV_BOUNDS[name])


@fuzz(150)
@given(weights=st.one_of(
    st.dictionaries(st.sampled_from(REWARD_TERMS),
                    st.one_of(st.floats(0, REWARD_WEIGHT_MAX), st.integers(0, 10)), max_size=4),
    st.dictionaries(st.one_of(st.sampled_from(REWARD_TERMS), st.text(max_size=4), st.integers()),
                    st.one_of(any_value, st.floats(0, REWARD_WEIGHT_MAX)), max_size=4),
    any_value))
def test_reward_weights_accept_or_name_the_term(weights):
    try:
        cfg = EnvConfig(reward_weights=weights)
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        expect_error_naming(err, "reward_weights")
        return
    event("accepted")
    assert set(cfg.reward_weights) <= set(REWARD_TERMS)
    for w in cfg.reward_weights.values():
        assert type(w) is float and 0.0 <= w <= REWARD_WEIGHT_MAX and math.copysign(1, w) == 1


@fuzz(60)
@given(value=any_value, which=st.sampled_from(["reward", "render_mode", "swarm"]))
def test_env_config_choices_accept_or_name_the_value(value, which):
    try:
        EnvConfig(**{which: value})
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        expect_error_naming(err, which)
    else:
        event("accepted")


# --------------------------------------------------------------------------- fields


def check_accepted_field(cfg: SwarmConfig) -> None:
    f = cfg.field
    assert f.variance() >= VARIANCE_FLOOR
    x = np.linspace(-PROBE_HALF_WIDTH_M, PROBE_HALF_WIDTH_M, 11)
    pts = np.stack(np.meshgrid(x, x), axis=-1)
    v = f(pts)
    assert v.shape == (11, 11) and np.isfinite(v).all()
    assert (v >= 0).all() and (v <= LIGHT_MAX).all()


image_dtypes = st.one_of(hnp.boolean_dtypes(), hnp.integer_dtypes(),
                         hnp.unsigned_integer_dtypes(), hnp.floating_dtypes(),
                         hnp.complex_number_dtypes(), hnp.unicode_string_dtypes(max_len=2),
                         hnp.datetime64_dtypes())
images = st.one_of(
    hnp.arrays(dtype=image_dtypes,
               shape=hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=6)),
    hnp.arrays(dtype=st.sampled_from([np.float64, np.float32, np.int32]),
               shape=st.tuples(st.integers(2, 8), st.integers(2, 8)),
               elements=st.integers(0, 1000)),
    hnp.arrays(dtype=np.uint8, shape=st.tuples(st.integers(2, 6), st.integers(2, 6),
                                               st.sampled_from([1, 2, 3, 4]))),
    hnp.arrays(dtype=np.uint8, shape=st.tuples(st.sampled_from([1, 3, 4]), st.integers(5, 8),
                                               st.integers(5, 8))),  # channels-first
)


@fuzz(120)
@given(image=images)
def test_images_are_accepted_or_rejected_naming_the_image(image):
    try:
        cfg = SwarmConfig(n_robots=3, field=image)
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        expect_error_naming(err, "image", "ImageField")
        return
    event("accepted")
    check_accepted_field(cfg)


KINDS = ["ok", "const", "nan_beyond", "inf_beyond", "wrong_shape", "scalar", "flat", "complex",
         "text", "none", "raises", "list", "ints", "rows_only", "huge", "negative", "tiny"]


def make_callable(kind: str, r: float, level: float):
    def fn(p):
        good = level + 300.0 * np.tanh(p[..., 0] - 0.5 * p[..., 1])
        d = np.hypot(p[..., 0], p[..., 1])
        if kind == "ok":
            return good
        if kind == "const":
            return np.full(p.shape[:-1], level)
        if kind == "nan_beyond":
            return np.where(d > r, np.nan, good)
        if kind == "inf_beyond":
            return np.where(d > r, -np.inf, good)
        if kind == "wrong_shape":
            return good[..., None]
        if kind == "scalar":
            return level
        if kind == "flat":
            return good.ravel()
        if kind == "complex":
            return good + 1j
        if kind == "text":
            return np.full(p.shape[:-1], "x")
        if kind == "none":
            return None
        if kind == "raises":
            raise RuntimeError("user bug")
        if kind == "list":
            return good.tolist()
        if kind == "ints":
            return good.astype(np.int16)
        if kind == "rows_only":
            return level + 300.0 * p[:, 0]
        if kind == "huge":
            return good + np.inf  # an overflow
        if kind == "negative":
            return -good
        return level + 1e-9 * p[..., 0]  # tiny: variance ~1e-20

    return fn


@fuzz(150)
@given(kind=st.sampled_from(KINDS), r=st.floats(0.0, 6.0), level=st.floats(-500, 1500))
def test_callables_are_accepted_or_rejected_naming_the_field(kind, r, level):
    fn = make_callable(kind, r, level)
    try:
        cfg = SwarmConfig(n_robots=3, field=fn)
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        expect_error_naming(err, "'callable' (CallableField)")
        return
    event("accepted")
    check_accepted_field(cfg)
    assert kind in ("ok", "list", "ints", "negative", "nan_beyond", "inf_beyond"), kind
    if kind in ("nan_beyond", "inf_beyond"):  # the probe grid reaches 2.7 sqrt(2) = 3.82 m
        assert r > PROBE_HALF_WIDTH_M, r
    # reached beyond the probe, a NaN is an error naming the field, never a NaN reading
    if kind in ("nan_beyond", "inf_beyond"):
        with pytest.raises(ValueError, match="'callable'"):
            cfg.field(np.array([[r + 0.1, 0.0]]))


@fuzz(120)
@given(kind=st.sampled_from(["radial", "ramp", "gaussian"]), data=st.data())
def test_parametric_fields_are_accepted_or_rejected(kind, data):
    sensible = (st.floats(0.05, 2.0), st.floats(-1.0, 1.0), st.floats(0, 1100))
    wild = (values_for("radius_m"), any_value, any_value)
    # all sensible, or each parameter sensible or wild: both sides of the check are exercised
    all_sensible = data.draw(st.booleans())
    a, b, c = (data.draw(s if all_sensible or data.draw(st.booleans()) else w)
               for s, w in zip(sensible, wild, strict=True))
    try:
        if kind == "radial":
            field = RadialField(center_m=(b, 0.0) if not isinstance(b, list) else b,
                                radius_m=a, peak=c)
        elif kind == "ramp":
            field = RampField(falloff_m=a, peak=c)
        else:
            field = GaussianMixtureField(means_m=((b, 0.0),), sigmas_m=(a,), weights=(1.0,),
                                         peak=c)
        cfg = SwarmConfig(n_robots=3, field=field)
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        expect_error_naming(err, "center_m", "radius_m", "falloff_m", "peak", "means_m",
                            "sigmas_m", "constant", "field")
        return
    event("accepted")
    check_accepted_field(cfg)


# --------------------------------------------------------------------------- actions


def snapshot(sim: SwarmSim) -> dict:
    return {k: getattr(sim, k).copy() for k in ("pos", "heading", "estimate", "steps", "signal",
                                                "last_action", "light", "nb_mask")} | {
        "rng": sim.rng.bit_generator.state}


def same(a: dict, b: dict) -> bool:
    return all((a[k] == b[k]) if k == "rng" else np.array_equal(a[k], b[k]) for k in a)


def valid_actions(actions, shape, nvec) -> bool:
    """The oracle: integers (or integral floats) of ``shape`` with component k in
    ``0..nvec[k]-1``; bools, strings, objects, NaN are not actions."""
    try:
        a = np.asarray(actions)
    except (ValueError, TypeError):
        return False
    if a.shape != shape or a.dtype.kind not in "iuf":
        return False
    with np.errstate(invalid="ignore"):
        if a.dtype.kind == "f" and not (np.isfinite(a).all() and (a == np.round(a)).all()):
            return False
        return bool((a >= 0).all() and (a < nvec).all())


action_dtypes = st.one_of(hnp.integer_dtypes(), hnp.unsigned_integer_dtypes(),
                          hnp.floating_dtypes(), hnp.boolean_dtypes(),
                          hnp.complex_number_dtypes(), hnp.unicode_string_dtypes(max_len=1))


def action_arrays(shape) -> st.SearchStrategy:
    right = st.one_of(
        hnp.arrays(np.int64, shape, elements=st.integers(-1, 6)),
        hnp.arrays(np.float64, shape, elements=st.one_of(st.integers(0, 3).map(float),
                                                         st.floats(-1, 7))),
        hnp.arrays(action_dtypes, shape),
    )
    wrong = hnp.arrays(action_dtypes, hnp.array_shapes(min_dims=0, max_dims=4, max_side=5))
    other = st.one_of(any_value, st.just([[1, 0], [0]]))
    arrays = st.one_of(right, right, wrong)
    return st.one_of(arrays, arrays.map(lambda a: a.tolist()), other)


@pytest.fixture(scope="module", params=BACKENDS)
def sim(request):
    s = SwarmSim(SwarmConfig(n_robots=4), n_swarms=2, backend=request.param)
    s.reset(seed=0)
    return s


@fuzz(200)
@given(data=st.data())
def test_swarm_sim_step_accepts_valid_actions_only_and_rejects_without_change(sim, data):
    shape = (2, 4, 3)
    actions = data.draw(action_arrays(shape), label="actions")
    before = snapshot(sim)
    ok = valid_actions(actions, shape, sim.action_nvec)
    try:
        sim.step(actions)
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        assert not ok, f"valid actions rejected: {err}"
        assert isinstance(err, ValueError), repr(err)
        ragged = isinstance(actions, list) and "inhomogeneous" in str(err)
        # a ragged nested list: numpy's own ValueError, raised by np.asarray before the check
        # (kilo_env/core.py check_actions, outside this change; reported)
        assert ragged or "action" in str(err), str(err)
        assert same(snapshot(sim), before), "a rejected step changed the state"
        return
    event("accepted")
    assert ok, f"invalid actions accepted: {actions!r}"
    assert (sim.steps == before["steps"] + 1).all()
    assert np.isfinite(sim.pos).all() and np.isfinite(sim.estimate).all()


@pytest.fixture(scope="module")
def penv():
    env = kilo_env.parallel_env(n_robots=4, max_cycles=10**6)
    env.reset(seed=0)
    return env


def env_snapshot(env) -> tuple:
    return (env.positions.copy(), env.estimates.copy(), env.sim.rng.bit_generator.state,
            env.sim.steps.copy())


per_agent = st.one_of(
    st.tuples(st.integers(0, 3), st.integers(0, 5), st.integers(0, 3)).map(np.array),
    st.tuples(st.integers(0, 3), st.integers(0, 5), st.integers(0, 3)).map(list),
    hnp.arrays(st.one_of(hnp.integer_dtypes(), hnp.floating_dtypes(), hnp.boolean_dtypes(),
                         hnp.unicode_string_dtypes(max_len=1)),
               st.sampled_from([(3,), (2,), (4,), (), (1, 3)])),
    any_value,
)


good_agent = st.tuples(st.integers(0, 3), st.integers(0, 5), st.integers(0, 3)).map(np.array)


@fuzz(150)
@given(data=st.data())
def test_env_step_accepts_valid_actions_only_and_rejects_without_change(penv, data):
    agents = list(penv.agents)
    acts = {a: data.draw(good_agent, label=a) for a in agents}
    for a in data.draw(st.lists(st.sampled_from(agents), max_size=2), label="bad agents"):
        acts[a] = data.draw(per_agent, label=a)
    shape = data.draw(st.sampled_from(["all", "missing", "extra", "not a dict"]), label="keys")
    if shape == "missing":
        acts.pop(agents[0])
    elif shape == "extra":
        acts["kilobot_99"] = np.array([1, 0, 0])
    elif shape == "not a dict":
        acts = list(acts.values())
    before = env_snapshot(penv)
    ok = shape == "all" and all(
        valid_actions(a, (3,), penv.sim.action_nvec)
        and np.asarray(a).dtype.kind in "iuf" for a in acts.values())
    # bools mixed into int arrays stack to ints (env.py); only all-bool steps are rejected
    mixed_bools = shape == "all" and any(np.asarray(a).dtype == bool and np.shape(a) == (3,)
                                         for a in acts.values())
    try:
        penv.step(acts)
    except Exception as err:  # noqa: BLE001
        event(f"rejected: {type(err).__name__}")
        assert not ok, f"valid actions rejected: {err}"
        expect_error_naming(err, "action")
        after = env_snapshot(penv)
        assert np.array_equal(after[0], before[0]) and np.array_equal(after[1], before[1])
        assert after[2] == before[2] and np.array_equal(after[3], before[3])
        return
    event("accepted")
    assert ok or mixed_bools, f"invalid actions accepted: {acts!r}"
