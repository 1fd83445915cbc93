"""The ParallelEnv against PettingZoo's own test suite, and its validation, rewards and state."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    state_test,
)

import kilo_env
from kilo_env.measure import METRIC_KEYS
from kilo_env.metrics import estimation_errors
from kilo_env.reward import REWARD_TERMS


def small_env(**kwargs):
    kwargs.setdefault("n_robots", 12)
    kwargs.setdefault("max_cycles", 60)
    return kilo_env.parallel_env(**kwargs)


def test_parallel_api():
    parallel_api_test(small_env(), num_cycles=100)


def test_parallel_seed():
    parallel_seed_test(lambda: small_env(max_cycles=50), num_cycles=50)


def test_max_cycles():
    max_cycles_test(sys.modules["kilo_env"])


def test_aec_api():
    api_test(kilo_env.env(n_robots=8, max_cycles=30), num_cycles=40)


def test_render(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    render_test(lambda render_mode=None: kilo_env.env(n_robots=6, max_cycles=20,
                                                      render_mode=render_mode))


def test_render_headless_does_not_crash(monkeypatch):
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(var, raising=False)
    env = small_env(render_mode="human")
    with pytest.warns(RuntimeWarning):
        env.reset(seed=0)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    env.close()


def test_state():
    state_test(kilo_env.env(n_robots=8, max_cycles=30), small_env(n_robots=8, max_cycles=30))


def test_rgb_array_shows_robots():
    env = small_env(render_mode="rgb_array", render_size_px=200)
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (200, 200, 3) and frame.dtype == np.uint8
    empty = small_env(render_mode="rgb_array", render_size_px=200, n_robots=1)
    empty.reset(seed=1)
    assert np.abs(frame.astype(int) - empty.render().astype(int)).sum() > 0


def test_spaces_cached_and_identical():
    env = small_env()
    a0, a1 = env.possible_agents[:2]
    assert env.observation_space(a0) is env.observation_space(a0)
    assert env.action_space(a0) is env.action_space(a0)
    assert env.observation_space(a0) == env.observation_space(a1)
    assert list(env.action_space(a0).nvec) == [4, 6, 4]
    assert env.possible_agents == [f"kilobot_{i}" for i in range(12)]


def test_observation_matches_true_state():
    env = small_env(n_robots=20)
    obs, _ = env.reset(seed=3)
    sim = env.sim
    o = obs["kilobot_5"]
    assert o[0] == pytest.approx(sim.light[0, 5] / 1023, abs=1e-6)
    assert o[2] == pytest.approx(sim.estimate[0, 5] / 1023, abs=1e-6)
    assert o[3] == 0.0
    layout = env.layout
    names = layout.names()
    assert len(names) == layout.size == o.shape[0]
    k = names.index("nb0_present")
    n_present = int(sum(o[k + i * layout.neighbour_size] for i in range(layout.max_neighbours)))
    assert n_present == min(sim.heard_count[0, 5], layout.max_neighbours)
    assert n_present > 0  # the start patch is dense
    # Nearest first.
    d = [o[k + 1 + i * layout.neighbour_size] for i in range(n_present)]
    assert d == sorted(d)


def test_clock_and_last_action_in_observation():
    env = small_env()
    env.reset(seed=0)
    actions = {a: np.array([1, 3, 2]) for a in env.agents}
    obs, *_ = env.step(actions)
    names = env.layout.names()
    o = obs["kilobot_0"]
    assert o[names.index("clock")] == pytest.approx(1 / 60)
    assert o[names.index("last_motion_1")] == 1.0
    assert o[names.index("last_update_3")] == 1.0
    assert o[names.index("last_signal_2")] == 1.0
    assert o[names.index("last_motion_0")] == 0.0


def test_truncation_at_max_cycles():
    env = small_env(max_cycles=5)
    env.reset(seed=0)
    for t in range(5):
        *_, term, trunc, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (t == 4)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


@pytest.mark.parametrize("mode", ["shared", "local"])
def test_reward_modes_and_terms(mode):
    weights = {"spatial_accuracy": 1.0, "accuracy": 0.5, "lost": 2.0}
    env = small_env(reward=mode, reward_weights=weights)
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    info = infos["kilobot_0"]
    terms = {k: info[f"term_{k}"] for k in REWARD_TERMS}
    expected = -sum(w * terms[k] for k, w in weights.items())
    assert info["reward_swarm"] == pytest.approx(expected)
    values = np.array(list(rewards.values()))
    if mode == "shared":
        assert np.allclose(values, expected)
    else:
        assert values.sum() == pytest.approx(expected)
        assert not np.allclose(values, values[0])
    m = env.metrics()
    assert terms["accuracy"] == pytest.approx(m["accuracy_error_norm"])
    assert terms["spatial_precision"] == pytest.approx(m["spatial_precision_error_norm"])
    assert terms["lost"] == pytest.approx(m["robots_outside_giant"] / 12)


def test_metrics_keys_and_consistency():
    env = small_env()
    env.reset(seed=0)
    m = env.metrics()
    required = {"time_s", "trueness_error", "precision_error", "accuracy_error",
                "spatial_trueness_error", "spatial_precision_error", "spatial_accuracy_error",
                "coverage_area_m2", "mean_degree", "giant_component", "robots_in_roi"}
    assert required <= set(m) and set(METRIC_KEYS) <= set(m)
    e_t, e_p, e_a = estimation_errors(env.estimates, env.sim.field.z_gt())
    assert m["accuracy_error"] == pytest.approx(e_a)
    assert m["accuracy_error"] == pytest.approx(m["trueness_error"] + m["precision_error"])
    assert m["giant_component"] == 12  # the start patch is connected
    assert m["robots_in_roi"] == 12
    assert "coordinate_accuracy_error" in m  # the radial field maps robots to radii


def test_true_state_copies_are_read_only_views():
    env = small_env()
    env.reset(seed=0)
    p = env.positions
    p += 10.0
    assert not np.allclose(env.positions, p)
    assert env.headings.shape == (12,) and env.estimates.shape == (12,)


def _bad_env_kwargs():
    return [
        ({"n_robots": 0}, "n_robots"),
        ({"n_robots": 2.5}, "n_robots"),
        ({"field": "nope"}, "field"),
        ({"field": 3}, "field"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"dt_s": -1.0}, "dt_s"),
        ({"dt_s": float("nan")}, "dt_s"),
        ({"r_comm_m": 0}, "r_comm_m"),
        ({"reward": "team"}, "reward"),
        ({"reward_weights": {"speed": 1.0}}, "speed"),
        ({"reward_weights": {"accuracy": -1.0}}, "accuracy"),
        ({"reward_weights": [1, 2]}, "reward_weights"),
        ({"render_mode": "ansi"}, "render_mode"),
        ({"p_success": 1.5}, "p_success"),
        ({"motion_noise": 2.0}, "motion_noise"),
        ({"max_neighbours": 0}, "max_neighbours"),
        ({"substeps": 0}, "substeps"),
        ({"n_signals": 0}, "n_signals"),
        ({"init_spacing_m": 0.01}, "init_spacing_m"),
        ({"alpha": -0.1}, "alpha"),
        ({"neighbour_memory": 0.5, "firmware_neighbour_weight": 0.6}, "neighbour_memory"),
        ({"bogus": 1}, "bogus"),
    ]


@pytest.mark.parametrize(("kwargs", "word"), _bad_env_kwargs())
def test_bad_config_raises_value_error_naming_it(kwargs, word):
    with pytest.raises(ValueError, match=word):
        kilo_env.parallel_env(**kwargs)


def _bad_actions(env):
    good = {a: np.array([1, 0, 0]) for a in env.agents}
    cases = []
    cases.append(({**good, "kilobot_99": np.array([1, 0, 0])}, "unknown"))
    missing = dict(good)
    missing.pop("kilobot_3")
    cases.append((missing, "missing"))
    cases.append(({**good, "kilobot_0": np.array([4, 0, 0])}, "allowed"))
    cases.append(({**good, "kilobot_0": np.array([-1, 0, 0])}, "allowed"))
    cases.append(({**good, "kilobot_0": np.array([1, 6, 0])}, "allowed"))
    cases.append(({**good, "kilobot_0": np.array([1, 0, 4])}, "allowed"))
    cases.append(({**good, "kilobot_0": np.array([1.5, 0, 0])}, "integer"))
    cases.append(({**good, "kilobot_0": np.array([np.nan, 0, 0])}, "NaN"))
    cases.append(({**good, "kilobot_0": np.array([1, 0])}, "shape"))
    cases.append(({**good, "kilobot_0": 1}, "shape"))
    cases.append(({**good, "kilobot_0": np.array(["a", "b", "c"])}, "integer"))
    cases.append(([1, 2, 3], "dict"))
    return cases


def test_bad_actions_raise_before_any_state_change():
    env = small_env()
    env.reset(seed=0)
    before = (env.positions, env.estimates, env.sim.rng.bit_generator.state, env.sim.steps.copy())
    for actions, word in _bad_actions(env):
        with pytest.raises(ValueError, match=word):
            env.step(actions)
    assert np.array_equal(env.positions, before[0])
    assert np.array_equal(env.estimates, before[1])
    assert env.sim.rng.bit_generator.state == before[2]
    assert np.array_equal(env.sim.steps, before[3])
    # Integral floats are accepted, as are plain lists.
    env.step({a: [1.0, 0.0, 0.0] for a in env.agents})


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        small_env().step({})


def test_same_seed_same_episode_different_seed_differs():
    def run(seed):
        env = small_env(max_cycles=300)
        env.reset(seed=seed)
        rng = np.random.default_rng(123)
        for _ in range(300):
            env.step({a: rng.integers(0, [4, 6, 4]) for a in env.agents})
        return env.positions, env.estimates

    p1, e1 = run(7)
    p2, e2 = run(7)
    p3, _ = run(8)
    assert np.array_equal(p1, p2) and np.array_equal(e1, e2)
    assert not np.array_equal(p1, p3)


@pytest.mark.parametrize("field", ["ramp", "gaussian", "bimodal", "moving"])
def test_other_fields_run(field):
    env = small_env(field=field, max_cycles=20)
    env.reset(seed=0)
    for _ in range(20):
        _, rewards, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert np.isfinite(list(rewards.values())).all()
    m = env.metrics()
    assert m.pop("time_precision_below_threshold_s") == np.inf  # 20 random steps: E_P big
    m.pop("time_to_consensus_s")  # inf, unless E_P happens to hold still (finite then)
    assert np.isfinite(list(m.values())).all()


def test_user_callable_and_image_fields():
    env = small_env(field=lambda p: 1023.0 * np.exp(-(p[..., 0] ** 2) / 0.05))
    env.reset(seed=0)
    assert env.metrics()["z_gt"] > 0
    img = np.zeros((20, 20))
    img[:10] = 1.0
    env = small_env(field=img)
    env.reset(seed=0)
    assert env.metrics()["z_gt"] == pytest.approx(1023 / 2, rel=0.06)


# ---------------------------------------------------------------------- AEC actions (issue 19)
def test_aec_stepping_a_truncated_agent_with_an_action_is_a_clear_error():
    """PettingZoo removes a finished agent with a None action; any other action raised a
    bare ``AssertionError('')`` deep inside PettingZoo. Now a ValueError names the agent and
    says what to do; None still works, and the episode ends as before."""
    aec = kilo_env.env(n_robots=3, max_cycles=2)
    aec.reset(seed=0)
    for _ in range(2 * 3):  # two cycles of three agents: every agent truncated
        aec.step(np.array([1, 0, 0]))
    agent = aec.agent_selection
    assert aec.truncations[agent]
    with pytest.raises(ValueError, match=rf"{agent} is truncated .*step it with None") as err:
        aec.step(np.array([1, 0, 0]))
    assert "\n" not in str(err.value)
    while aec.agents:
        aec.step(None)
    assert aec.agents == []


@pytest.mark.parametrize("bad", [3.0, np.float64(3.0), np.array(3.0), 96, -1, True,
                                 [1, 2, 3], "3"])
def test_aec_flat_actions_follow_the_flat_parallel_rule_at_once(bad):
    """``flat_actions=True``: the AEC check accepted ``3.0``, which the ParallelEnv's
    FlatActions rejects, so the error came a cycle later for another agent. Both faces now
    apply one rule (an integer in 0..95), and the AEC env raises at once for the agent that
    acted."""
    par = kilo_env.parallel_env(n_robots=3, max_cycles=5, flat_actions=True)
    par.reset(seed=0)
    with pytest.raises(ValueError, match="must be an integer in 0..95"):
        par.step(dict.fromkeys(par.agents, bad))
    aec = kilo_env.env(n_robots=3, max_cycles=5, flat_actions=True)
    aec.reset(seed=0)
    with pytest.raises(ValueError, match="the action of kilobot_0 must be an integer in 0..95"):
        aec.step(bad)
    for good in (3, np.int64(95), np.array([7])):  # what the ParallelEnv takes, the AEC too
        aec.step(good)


# ---------------------------------------------------------------------- AEC rewards (issue 20)
@pytest.mark.parametrize("flat", [False, True])
def test_aec_last_gives_every_robot_its_own_rewards_and_observations(flat):
    """PettingZoo's AEC reading: ``last()`` at a robot's turn is its observation and the
    reward since its previous turn (the dead step after truncation included). Over a whole
    episode every robot's summed ``last()`` reward equals its summed ParallelEnv reward for
    the same seed and actions, and each turn's observation is that robot's (issue 20)."""
    n, cycles, seed = 5, 30, 3
    kwargs = dict(n_robots=n, max_cycles=cycles, reward="local", flat_actions=flat)
    rng = np.random.default_rng(0)
    actions = (rng.integers(0, 96, size=(cycles, n)) if flat
               else rng.integers(0, [4, 6, 4], size=(cycles, n, 3)))
    par = kilo_env.parallel_env(**kwargs)
    obs, _ = par.reset(seed=seed)
    names = list(par.possible_agents)
    par_obs, par_sums = [obs], dict.fromkeys(names, 0.0)
    for c in range(cycles):
        obs, rewards, *_ = par.step({a: actions[c, i] for i, a in enumerate(names)})
        par_obs.append(obs)
        for a in names:
            par_sums[a] += rewards[a]
    assert len({round(s, 6) for s in par_sums.values()}) == n  # local shares: all differ

    aec = kilo_env.env(**kwargs)
    aec.reset(seed=seed)
    sums, turns = dict.fromkeys(names, 0.0), dict.fromkeys(names, 0)
    for agent in aec.agent_iter():
        observation, reward, termination, truncation, _ = aec.last()
        c = turns[agent]
        np.testing.assert_array_equal(observation, par_obs[c][agent])
        sums[agent] += reward
        turns[agent] += 1
        done = termination or truncation
        aec.step(None if done else actions[c, names.index(agent)])
    assert turns == dict.fromkeys(names, cycles + 1)  # every cycle and the dead step
    assert sums == pytest.approx(par_sums, rel=1e-12, abs=0)


# ---------------------------------------------------------------------- copies (issue 19)
def _copies(env):
    import copy
    import pickle

    return {"deepcopy": copy.deepcopy(env), "pickle": pickle.loads(pickle.dumps(env))}


@pytest.mark.parametrize("field", ["radial", "random", "moving"])
def test_a_copied_parallel_env_continues_the_episode_bit_for_bit(field):
    """``copy.deepcopy`` / pickle of a ParallelEnv mid-episode gave an env that was never
    reset (EzPickle rebuilt it from its arguments). The copy now holds the episode -- state,
    generators, step count, agents -- and continues exactly as the original, past the
    episode's end and into the next one (a random field: its own generator too)."""
    env = small_env(n_robots=6, max_cycles=8, field=field)
    env.reset(seed=4)
    rng = np.random.default_rng(0)

    def acts(e):
        return {a: rng.integers(0, [4, 6, 4]) for a in e.agents}

    for _ in range(5):
        env.step(acts(env))
    copies = _copies(env)
    for copy_ in copies.values():
        assert copy_.agents == env.agents and copy_ is not env
        assert copy_.sim is not env.sim and copy_.sim.pos is not env.sim.pos
    for _ in range(3):  # to the end of the episode (8 steps)
        a = acts(env)
        out = env.step(a)
        for copy_ in copies.values():
            again = copy_.step(a)
            assert again[1:] == out[1:]
            for agent in out[0]:
                np.testing.assert_array_equal(again[0][agent], out[0][agent])
    assert env.agents == [] and all(c.agents == [] for c in copies.values())
    assert all(c.metrics() == env.metrics() for c in copies.values())
    obs, _ = env.reset()  # unseeded: the generators continue, in the copies alike
    for copy_ in copies.values():
        again, _ = copy_.reset()
        for agent in obs:
            np.testing.assert_array_equal(again[agent], obs[agent])
        np.testing.assert_array_equal(copy_.positions, env.positions)


def test_a_copied_aec_env_continues_the_episode_bit_for_bit():
    env = kilo_env.env(n_robots=4, max_cycles=6)
    env.reset(seed=2)
    rng = np.random.default_rng(1)
    for _ in range(9):  # mid-cycle: two cycles and one agent of the third
        env.step(rng.integers(0, [4, 6, 4]))
    copies = _copies(env)
    while env.agents:
        agent = env.agent_selection
        last = env.last()
        action = None if last[2] or last[3] else rng.integers(0, [4, 6, 4])
        env.step(action)
        for copy_ in copies.values():
            assert copy_.agent_selection == agent
            theirs = copy_.last()
            np.testing.assert_array_equal(theirs[0], last[0])
            assert theirs[1:] == last[1:]
            copy_.step(action)
            assert copy_.agents == env.agents
            assert copy_.rewards == env.rewards
    assert all(c.agents == [] for c in copies.values())
