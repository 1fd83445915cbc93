"""Every baseline policy through the real ParallelEnv: valid actions, the Policy protocol,
determinism and decentralisation."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import kilo_env
from kilo_env.actions import Motion, Update
from kilo_env.baselines import (
    CBPT,
    POLICY_NAMES,
    DiffusionController,
    IndividualController,
    PaperController,
    PaperParams,
    Policy,
    RandomPolicy,
    act_dict,
    make_policy,
    run_episode,
    stack_observations,
)

VARIANTS = [
    ("paper", {}),
    ("paper", {"weights": "firmware", "distance_rule": "last"}),
    ("individual", {"t_sw": 20}),
    ("diffusion", {}),
    ("random", {}),
]
IDS = ["paper", "paper-firmware-last", "individual", "diffusion", "random"]


def small_env(**kwargs):
    kwargs.setdefault("n_robots", 12)
    kwargs.setdefault("max_cycles", 60)
    return kilo_env.parallel_env(**kwargs)


def rollout(name, kwargs, seed, n_steps=60, n_robots=12):
    """Actions, positions and estimates of every step of one seeded episode."""
    env = small_env(n_robots=n_robots, max_cycles=n_steps)
    policy = make_policy(name, env=env, **kwargs)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed, len(env.possible_agents))
    acts, pos, est = [], [], []
    while env.agents:
        actions = act_dict(policy, obs, env.agents)
        acts.append(np.stack([actions[a] for a in env.possible_agents]))
        obs, *_ = env.step(actions)
        pos.append(env.positions)
        est.append(env.estimates)
    return np.array(acts), np.array(pos), np.array(est)


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_full_short_episode_with_valid_actions(name, kwargs):
    env = small_env(max_cycles=150)
    policy = make_policy(name, env=env, **kwargs)
    assert isinstance(policy, Policy)
    obs, _ = env.reset(seed=3)
    policy.reset(3, len(env.possible_agents))
    steps = 0
    while env.agents:
        actions = act_dict(policy, obs, env.agents)
        assert list(actions) == env.agents
        for agent, a in actions.items():
            assert a.dtype == np.int64 and a.shape == (3,)
            assert env.action_space(agent).contains(a), (agent, a)
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
    assert steps == 150 and all(truncs.values())
    m = env.metrics()
    assert np.isfinite(m["accuracy_error"]) and m["time_s"] == 150.0


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS, ids=IDS)
def test_same_seed_same_trajectory(name, kwargs):
    a1, p1, e1 = rollout(name, kwargs, seed=7)
    a2, p2, e2 = rollout(name, kwargs, seed=7)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(e1, e2)
    a3, p3, _ = rollout(name, kwargs, seed=8)
    assert not np.array_equal(p1, p3)


def test_policy_and_env_seeded_with_one_seed_draw_different_streams():
    c = PaperController()
    c.reset(5, 4)
    assert not np.allclose(c.rng.random(4), np.random.default_rng(5).random(4))


def _live_states(name, n_robots=20, steps=(1, 40, 120, 200, 300), seed=0, **kwargs):
    """(policy, observations) snapshots taken during a real episode, before acting."""
    env = kilo_env.parallel_env(n_robots=n_robots, max_cycles=max(steps) + 1)
    policy = make_policy(name, env=env, **kwargs)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed, n_robots)
    out = []
    for t in range(1, max(steps) + 1):
        stacked = stack_observations(obs, env.agents)
        if t in steps:
            out.append((copy.deepcopy(policy), stacked.copy()))
        obs, *_ = env.step(act_dict(policy, obs, env.agents))
    return env, out


@pytest.mark.parametrize("name", ["paper", "individual", "diffusion"])
def test_robot_action_depends_only_on_its_own_row(name):
    env, snapshots = _live_states(name)
    space = env.observation_space(env.possible_agents[0])
    rng = np.random.default_rng(1)
    for policy, obs in snapshots:
        reference = copy.deepcopy(policy).act(obs)
        for j in (0, 7, 19):
            perturbed = obs.copy()
            perturbed[j] = space.sample()
            perturbed[j, rng.integers(0, obs.shape[1])] = 1.0
            actions = copy.deepcopy(policy).act(perturbed)
            others = np.arange(len(obs)) != j
            np.testing.assert_array_equal(actions[others], reference[others])


class _ReplayRng:
    """Stands in for the policy's generator: returns given draws (permuted)."""

    def __init__(self, draws):
        self.draws = draws

    def random(self, size):
        assert np.shape(self.draws) == tuple(np.atleast_1d(size))
        return self.draws


def _permuted_state(obj, perm, n):
    """Permute every per-robot array attribute of obj (and of its CBPT state)."""
    for key, value in vars(obj).items():
        if isinstance(value, np.ndarray) and value.shape[:1] == (n,):
            setattr(obj, key, value[perm].copy())
        elif isinstance(value, CBPT):
            _permuted_state(value, perm, n)


def test_paper_controller_is_permutation_equivariant():
    """Relabelling the robots (state, observation rows and their random draws) relabels the
    actions: no robot's decision uses another robot's row or position in the batch."""
    n = 20
    env, snapshots = _live_states("paper", n_robots=n)
    perm = np.random.default_rng(2).permutation(n)
    phases_seen = set()
    for policy, obs in snapshots:
        phases_seen |= set(policy.phase.tolist())
        draws = copy.deepcopy(policy.rng).random((n, 3))
        reference = copy.deepcopy(policy).act(obs)
        relabelled = copy.deepcopy(policy)
        _permuted_state(relabelled, perm, n)
        relabelled.rng = _ReplayRng(draws[perm])
        np.testing.assert_array_equal(relabelled.act(obs[perm]), reference[perm])
    assert len(phases_seen) >= 3  # the check covered several phases


def test_permutation_without_random_draws(obs_builder):
    """Rows whose rule draws nothing (no neighbour, far neighbour, waiting next to a
    dispersing one) give permuted actions for permuted rows, with the same rng."""
    rows = [{"light": 800.0}, {"neighbours": [(80.0, 500.0, 0)]},
            {"neighbours": [(70.0, 500.0, 2)]}, {"neighbours": [(99.0, 500.0, 1)]},
            {"light": 100.0, "neighbours": [(61.0, 300.0, 0), (90.0, 500.0, 2)]}]
    obs = obs_builder(rows)
    second = obs_builder([rows[0], rows[0], rows[1], rows[2], rows[4]])
    perm = np.array([3, 0, 4, 1, 2])
    a, b = PaperController(), PaperController()
    a.reset(0, 5)
    b.reset(0, 5)
    for o in (obs, second):
        np.testing.assert_array_equal(b.act(o[perm]), a.act(o)[perm])


def test_act_dict_and_run_episode():
    env = small_env(max_cycles=20)
    policy = make_policy("diffusion", env=env)
    obs, _ = env.reset(seed=0)
    policy.reset(0, 12)
    actions = act_dict(policy, obs, env.agents)
    assert set(actions) == set(env.agents)
    with pytest.raises(ValueError, match="no observation"):
        act_dict(policy, {}, env.agents)
    seen = []
    final = run_episode(env, policy, seed=0, on_step=lambda e, t: seen.append(t))
    assert seen == list(range(21)) and final["time_s"] == 20.0


def test_make_policy():
    env = small_env()
    assert isinstance(make_policy("paper"), PaperController)
    p = make_policy("paper", env=kilo_env.parallel_env(n_robots=5, r_comm_m=0.12, dt_s=0.5),
                    threshold_mm=55.0)
    assert (p.params.r_comm_mm, p.params.dt_s, p.params.threshold_mm) == (120.0, 0.5, 55.0)
    assert make_policy("paper", params=PaperParams(weights="firmware")).params.weights == "firmware"
    assert make_policy("individual", env=env, t_sw=170).t_sw == 170
    assert isinstance(make_policy("diffusion", env=env), DiffusionController)
    assert isinstance(make_policy("random", env=env), RandomPolicy)
    assert set(POLICY_NAMES) == {"paper", "individual", "diffusion", "random"}
    for bad in (lambda: make_policy("ppo"), lambda: make_policy("paper", thresh=3),
                lambda: make_policy("paper", params=PaperParams(), weights="paper"),
                lambda: make_policy("individual", t_sw=-1),
                lambda: make_policy("random", env=env, layout=env.layout)):
        with pytest.raises(ValueError):
            bad()


def test_random_policy_covers_the_action_space():
    env = small_env(n_signals=5)
    policy = RandomPolicy(env.layout)
    policy.reset(0, 2000)
    a = policy.act(np.zeros((2000, env.layout.size), dtype=np.float32))
    assert a.dtype == np.int64 and a.shape == (2000, 3)
    assert [np.unique(a[:, k]).tolist() for k in range(3)] == [
        list(range(4)), list(range(6)), list(range(5))]


def test_individual_controller_never_reads_neighbour_slots(obs_builder):
    env, snapshots = _live_states("individual", steps=(1, 60, 150))
    own = env.layout.own_size
    rng = np.random.default_rng(0)
    for policy, obs in snapshots:
        scrambled = obs.copy()
        scrambled[:, own:] = rng.random(scrambled[:, own:].shape)
        np.testing.assert_array_equal(copy.deepcopy(policy).act(scrambled),
                                      copy.deepcopy(policy).act(obs))


def test_individual_controller_explores_then_does_cbpt(obs_builder):
    n, t_sw = 500, 30
    c = IndividualController(t_sw=t_sw)
    c.reset(0, n)
    obs = obs_builder([{"light": 600.0, "estimate": 580.0, "neighbours": [(40.0, 0, 0)]}] * n)
    updates, motions = [], []
    for _ in range(t_sw + 5):
        a = c.act(obs)
        updates.append(a[:, 1])
        motions.append(a[:, 0])
        assert (a[:, 2] == 0).all()
    updates, motions = np.array(updates), np.array(motions)
    assert (updates[0] == Update.SAMPLE_RESTART).all()
    assert (updates[1:t_sw] == Update.SAMPLE_MEAN).all()
    assert (updates[t_sw:] == Update.HOLD).all()
    freq = np.bincount(motions[:t_sw].ravel(), minlength=4) / motions[:t_sw].size
    np.testing.assert_allclose(freq, [0.0, 0.5, 0.25, 0.25], atol=0.02)
    assert (motions[t_sw:] == Motion.STOP).all()  # |600 - 580| < 50: on its contour


def test_diffusion_controller_walks_and_averages(obs_builder):
    c = DiffusionController()
    c.reset(0, 300)
    obs = obs_builder([{"neighbours": [(90.0, 0, 0)]}] * 300)
    first, second = c.act(obs), c.act(obs)
    assert (first[:, 1] == Update.SAMPLE_RESTART).all()
    assert (second[:, 1] == Update.SAMPLE_MEAN).all()
    assert (first[:, 0] != Motion.STOP).all() and (second[:, 0] != Motion.STOP).all()
