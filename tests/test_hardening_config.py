"""Hardening of the configurations and of ``SwarmSim.reset``: every numeric setting is
converted on the way in (Python int/float, no numpy fixed-width arithmetic, no negative zero),
finite and within documented bounds; bad values raise ValueError naming the argument at
construction, never later and never deep inside numpy."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import kilo_env
from kilo_env.config import INT_FIELDS, SWARM_BOUNDS, SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.env_config import ENV_BOUNDS, REWARD_WEIGHT_MAX, EnvConfig, env_config_from_kwargs
from kilo_env.fields import RadialField

FLOAT_FIELDS = tuple(name for name in SWARM_BOUNDS if name not in INT_FIELDS)


def swarm_config(**kwargs) -> SwarmConfig:
    """A config that lets one setting reach its bound (the cross-field rules allow it)."""
    base = {"n_robots": 4}
    if "radius_m" in kwargs:
        base["init_spacing_m"] = 10.0
    if "init_spacing_m" in kwargs:
        base["radius_m"] = 1e-3
    if "firmware_neighbour_weight" in kwargs:
        base["neighbour_memory"] = 0.0
    if "neighbour_memory" in kwargs:
        base["firmware_neighbour_weight"] = 0.0
    return SwarmConfig(**{**base, **kwargs})


# --------------------------------------------------------------------------- the reported cases


def test_numpy_uint8_robot_count_is_a_python_int_and_the_env_steps():
    cfg = SwarmConfig(n_robots=np.uint8(200))
    assert cfg.n_robots == 200 and type(cfg.n_robots) is int
    env = kilo_env.parallel_env(n_robots=np.uint8(200), max_cycles=np.uint8(3))
    obs, _ = env.reset(seed=0)
    assert len(obs) == 200
    acts = {a: env.action_space(a).sample() for a in env.agents}
    obs, rewards, *_ = env.step(acts)  # was "cannot reshape array of size 1200 into (176,)"
    assert np.isfinite(list(rewards.values())).all()


def test_huge_dt_is_rejected_at_construction():
    with pytest.raises(ValueError, match=r"^dt_s must be a finite number in \[0.001, 60\]"):
        SwarmConfig(dt_s=1e308)  # was OverflowError at reset


def test_negative_zero_motion_noise_is_zero_and_steps():
    cfg = SwarmConfig(n_robots=5, motion_noise=-0.0)
    assert cfg.motion_noise == 0.0 and math.copysign(1.0, cfg.motion_noise) == 1.0
    sim = SwarmSim(cfg)
    sim.reset(seed=0)
    sim.step(np.zeros((1, 5, 3), dtype=np.int64))  # was "high - low < 0" at step 1
    assert sim.steps.tolist() == [1]


def test_absurd_wheelbase_is_rejected():
    with pytest.raises(ValueError, match=r"^wheelbase_m must be a finite number in \[0.001, 1\]"):
        SwarmConfig(wheelbase_m=1e300)


# --------------------------------------------------------------------------- every field, bounds


@pytest.mark.parametrize("name", list(SWARM_BOUNDS))
def test_every_swarm_setting_accepts_its_bounds_and_rejects_beyond(name):
    bound = SWARM_BOUNDS[name]
    assert bound.why and math.isfinite(bound.high)
    lo, hi = bound.low, bound.high
    if name in INT_FIELDS:
        for ok in (int(lo), int(hi), np.int64(hi), np.uint16(lo)):
            value = getattr(swarm_config(**{name: ok}), name)
            assert value == int(ok) and type(value) is int
        bad = (int(lo) - 1, int(hi) + 1, 10**400, float(lo), True, "4", None, np.float64(hi))
    else:
        accept = [hi, np.float32(hi), np.float64(hi), int(hi)] + ([] if bound.low_open else [lo])
        if bound.low_open:
            accept.append(lo + (hi - lo) * 1e-6)
        for ok in accept:
            value = getattr(swarm_config(**{name: ok}), name)
            assert type(value) is float and value == pytest.approx(float(ok), rel=1e-6)
        bad = (hi * 1.5 + 1.0, lo - 1e-3, math.nan, math.inf, -math.inf, 1e308, 10**400, True,
               "0.5", None, 1j, [hi])
        if bound.low_open:
            bad = (*bad, lo)
    for value in bad:
        with pytest.raises(ValueError, match=rf"^{name} must be "):
            swarm_config(**{name: value})


@pytest.mark.parametrize("name", [n for n in FLOAT_FIELDS
                                  if SWARM_BOUNDS[n].low == 0 and not SWARM_BOUNDS[n].low_open])
def test_negative_zero_is_stored_as_positive_zero(name):
    value = getattr(swarm_config(**{name: -0.0}), name)
    assert value == 0.0 and math.copysign(1.0, value) == 1.0


CHOICE_FIELDS = {"radio": str, "robot_integers": bool}
"""The non-numeric SwarmConfig fields besides ``field`` (checked against their choices)."""


def test_every_numeric_field_has_a_bound():
    numeric = {f.name for f in dataclasses.fields(SwarmConfig)} - {"field", *CHOICE_FIELDS}
    assert set(SWARM_BOUNDS) == numeric
    assert set(ENV_BOUNDS) == {"max_cycles", "max_neighbours", "render_size_px",
                               "render_extent_m"}


def test_defaults_are_unchanged_python_values():
    cfg = SwarmConfig()
    for f in dataclasses.fields(SwarmConfig):
        if f.name != "field":
            assert getattr(cfg, f.name) == f.default, f.name
            want = CHOICE_FIELDS.get(f.name, int if f.name in INT_FIELDS else float)
            assert type(getattr(cfg, f.name)) is want, f.name


def test_replace_checks_again():
    with pytest.raises(ValueError, match="^substeps must be"):
        dataclasses.replace(SwarmConfig(), substeps=np.int64(10**6))


# --------------------------------------------------------------------------- EnvConfig


def test_env_config_bounds_and_conversion():
    cfg = EnvConfig(max_cycles=np.uint8(200), max_neighbours=np.int16(3),
                    render_size_px=np.int32(64), render_extent_m=np.float32(0.5),
                    reward=np.str_("local"),
                    reward_weights={"accuracy": np.float32(2.0), "lost": np.int64(0)})
    assert (cfg.max_cycles, type(cfg.max_cycles)) == (200, int)
    assert type(cfg.max_neighbours) is int and type(cfg.render_size_px) is int
    assert type(cfg.render_extent_m) is float and type(cfg.reward) is str
    assert cfg.reward_weights == {"accuracy": 2.0, "lost": 0.0}
    assert all(type(w) is float for w in cfg.reward_weights.values())
    assert EnvConfig(max_cycles=10**9).max_cycles == 10**9  # the benchmarks' "never"
    for name, bound in ENV_BOUNDS.items():
        for value in (bound.high * 2 + 1, -1, math.nan, math.inf, True, "8", None):
            with pytest.raises(ValueError, match=rf"^{name} must be "):
                EnvConfig(**{name: value})


@pytest.mark.parametrize("weight", [math.nan, math.inf, -math.inf, -1.0, -1e-300,
                                    REWARD_WEIGHT_MAX * 10, 10**400, True, "1", None, 1j])
def test_bad_reward_weights_name_the_term(weight):
    with pytest.raises(ValueError, match=r"^reward_weights\['accuracy'\] must be "):
        EnvConfig(reward_weights={"accuracy": weight})


def test_env_config_types():
    for kwargs, word in [({"reward": ["shared"]}, "reward"), ({"reward": 1}, "reward"),
                         ({"render_mode": 0}, "render_mode"),
                         ({"reward_weights": {1: 1.0}}, "unknown term"),
                         ({"reward_weights": "accuracy"}, "reward_weights"),
                         ({"swarm": {"n_robots": 4}}, "swarm")]:
        with pytest.raises(ValueError, match=word):
            EnvConfig(**kwargs)
    with pytest.raises(ValueError, match="^swarm must be a SwarmConfig or None"):
        env_config_from_kwargs(swarm="x", n_robots=4)  # was a TypeError from dataclasses


def test_negative_zero_reward_weight_is_zero():
    w = EnvConfig(reward_weights={"lost": -0.0}).reward_weights["lost"]
    assert w == 0.0 and math.copysign(1.0, w) == 1.0


# --------------------------------------------------------------------------- SwarmSim.reset


def state_of(sim: SwarmSim) -> dict:
    return {"pos": sim.pos.copy(), "heading": sim.heading.copy(), "steps": sim.steps.copy(),
            "estimate": sim.estimate.copy(), "rng": sim.rng.bit_generator.state,
            "field_rng": sim.field_rng.bit_generator.state, "fields": sim.fields.fields}


def assert_same_state(sim: SwarmSim, before: dict) -> None:
    now = state_of(sim)
    for key in ("pos", "heading", "steps", "estimate"):
        np.testing.assert_array_equal(now[key], before[key], err_msg=key)
    assert now["rng"] == before["rng"] and now["field_rng"] == before["field_rng"]
    assert all(a is b for a, b in zip(now["fields"], before["fields"], strict=True))


def three_swarms() -> SwarmSim:
    sim = SwarmSim(SwarmConfig(n_robots=6), n_swarms=3)
    sim.reset(seed=0)
    for _ in range(3):
        sim.step(np.ones((3, 6, 3), dtype=np.int64))
    return sim


@pytest.mark.parametrize("mask", [[True, False, False], (True, False, False),
                                  [np.True_, np.False_, np.False_], np.array([1, 0, 0], bool)])
def test_a_list_of_bools_is_a_mask(mask):
    sim = three_swarms()
    sim.reset(swarms=mask)
    assert sim.steps.tolist() == [0, 3, 3]  # only swarm 0, not swarms 0 and 1


@pytest.mark.parametrize(("swarms", "word"), [
    ([5], r"swarms must be in 0\.\.2, got \[5\]"),
    ([-1], r"swarms must be in 0\.\.2"),
    (np.array([3]), r"swarms must be in 0\.\.2"),
    ([True, 1], "all indices or all booleans"),
    ([0, False], "all indices or all booleans"),
    ([True, False], r"mask must have shape \(3,\)"),
    ([[0], [1, 2]], "swarm indices or a boolean mask"),
    ([0.5], "swarm indices or a boolean mask"),
    (["0"], "swarm indices or a boolean mask"),
    ([0, 0], "must not repeat"),
    ([[0, 1]], "swarm indices or a boolean mask"),
    ([2**70], "swarm indices or a boolean mask"),
    ({0, 1}, "swarm indices or a boolean mask"),
])
def test_bad_swarms_raise_before_any_change(swarms, word):
    sim = three_swarms()
    before = state_of(sim)
    with pytest.raises(ValueError, match=word):
        sim.reset(seed=1, swarms=swarms)
    assert_same_state(sim, before)


@pytest.mark.parametrize("seed", [-1, 1.5, "7", True, [1, 2], np.float64(3.0), 1j, -(10**400)])
def test_bad_seed_raises_naming_it_before_any_change(seed):
    sim = three_swarms()
    before = state_of(sim)
    with pytest.raises(ValueError, match=r"^seed must be an integer >= 0 or None"):
        sim.reset(seed=seed)
    assert_same_state(sim, before)


@pytest.mark.parametrize("fields", [RadialField, "radial", [RadialField()], {"a": 1},
                                    [RadialField(), RadialField(), RadialField(), RadialField()],
                                    [RadialField(), "ramp", RadialField()]])
def test_bad_reset_fields_raise_before_any_change(fields):
    sim = three_swarms()
    before = state_of(sim)
    with pytest.raises(ValueError, match="field"):
        sim.reset(seed=3, fields=fields)
    assert_same_state(sim, before)


def test_numpy_integer_seed_and_indices_work():
    sim = three_swarms()
    sim.reset(seed=np.uint32(4), swarms=np.array([2], dtype=np.uint8))
    assert sim.steps.tolist() == [3, 3, 0]
    sim.reset(swarms=[])
    assert sim.steps.tolist() == [3, 3, 0]
