"""The Task behind both env faces, the slot and reward-term registries, PettingZoo naming and
registration, and SB3 as an optional extra."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import kilo_env
from kilo_env import backend, observation, reward
from kilo_env.actions import N_MOTIONS, N_UPDATES
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.env_config import EnvConfig
from kilo_env.observation import ObservationLayout, Slot, build_observations
from kilo_env.reward import REWARD_TERMS
from kilo_env.task import Task

env_module = sys.modules["kilo_env.env"]  # ``kilo_env.env`` is the AEC factory function


def small_config(**kwargs) -> EnvConfig:
    swarm = SwarmConfig(n_robots=kwargs.pop("n_robots", 8), field=kwargs.pop("field", "radial"))
    return EnvConfig(swarm=swarm, max_cycles=kwargs.pop("max_cycles", 5), **kwargs)


# ---------------------------------------------------------------------- the task


@pytest.mark.parametrize("mode", ["shared", "local"])
def test_task_is_what_the_parallel_env_shows(mode):
    cfg = small_config(reward=mode, max_cycles=4)
    task = Task(cfg, n_swarms=1)
    env = kilo_env.parallel_env(config=cfg)
    obs_t = task.reset(seed=2)
    obs_e, _ = env.reset(seed=2)
    assert obs_t.shape == (1, 8, task.layout.size) and obs_t.dtype == np.float32
    assert np.array_equal(obs_t[0], np.stack(list(obs_e.values())))
    rng = np.random.default_rng(0)
    sums = np.zeros(len(REWARD_TERMS))
    for t in range(4):
        a = rng.integers(0, task.action_space.nvec, size=(1, 8, 3))
        res = task.step(a)
        sums += res.terms[0]
        obs, rew, _, trunc, infos = env.step(dict(zip(env.agents, a[0], strict=True)))
        assert np.array_equal(res.observations[0], np.stack(list(obs.values())))
        assert res.rewards.shape == (1, 8)
        assert res.rewards[0].tolist() == list(rew.values())
        assert res.reward_terms(0) == {t: infos["kilobot_0"][f"term_{t}"] for t in REWARD_TERMS}
        assert float(res.swarm_reward[0]) == infos["kilobot_0"]["reward_swarm"]
        assert bool(res.truncated[0]) == all(trunc.values()) == (t == 3)
    assert np.array_equal(task.term_sums[0], sums)
    assert task.metrics(0) == env.metrics()
    assert np.array_equal(task.state(0), env.state())


def test_task_batches_swarms_and_resets_some():
    task = Task(small_config(max_cycles=3), n_swarms=3)
    task.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(3):
        res = task.step(rng.integers(0, task.action_space.nvec, size=(3, 8, 3)))
    assert res.truncated.all() and res.terms.shape == (3, len(REWARD_TERMS))
    assert np.allclose(res.shares["lost"].sum(axis=1), res.terms[:, REWARD_TERMS.index("lost")])
    sums = task.term_sums.copy()
    info = task.episode_info(1)
    assert info["swarm"] == 1 and set(info) == {"episode_metrics", "episode_reward_terms", "swarm"}
    assert list(info["episode_reward_terms"].values()) == sums[1].tolist()
    task.reset(swarms=np.array([1]))
    assert task.sim.steps.tolist() == [3, 0, 3]
    assert task.term_sums[1].tolist() == [0.0] * len(REWARD_TERMS)
    assert np.array_equal(task.term_sums[[0, 2]], sums[[0, 2]])


def test_task_rejects_bad_input():
    cfg = small_config()
    for bad, word in [(("x",), "EnvConfig"), ((cfg, 0), "n_swarms"), ((cfg, True), "n_swarms")]:
        with pytest.raises(ValueError, match=word):
            Task(*bad)
    task = Task(cfg, n_swarms=2)
    with pytest.raises(ValueError, match="seed"):
        task.reset(seed=1.5)
    task.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        task.step(np.zeros((1, 8, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="swarm"):
        task.metrics(2)
    with pytest.raises(ValueError, match="swarm"):
        task.frame(-1)
    with pytest.raises(ValueError, match="unknown reward term"):
        reward.reward_shares(task.sim, ("speed",))


# ---------------------------------------------------------------------- registries


def test_layout_derives_from_the_slot_registry():
    layout = ObservationLayout(3, 2)
    assert layout.own_size == 5 + N_MOTIONS + N_UPDATES + 3
    assert layout.neighbour_size == 3 + 3 and layout.size == layout.own_size + 2 * 6
    names = layout.names()
    assert len(names) == len(set(names)) == layout.size
    assert names[:5] == [s.name for s in observation.OWN_SLOTS[:5]]
    assert names[layout.own_size:layout.own_size + 4] == ["nb0_present", "nb0_distance",
                                                          "nb0_estimate", "nb0_signal_0"]
    box = layout.space()
    assert box.low[names.index("light_change")] == -1.0
    assert box.high[names.index("nb1_distance")] == observation.DIST_MAX
    for bad in [(0, 8), (4, 0), (2.5, 8)]:
        with pytest.raises(ValueError, match="n_signals|max_neighbours"):
            ObservationLayout(*bad)


def test_docstring_tables_match_the_registries():
    assert observation.slot_table() in observation.__doc__
    assert reward.term_table() in reward.__doc__
    assert observation.slot_table() in env_module.__doc__
    assert reward.term_table() in env_module.__doc__
    assert f"Box(float32, ({observation.size_formula()},))" in env_module.__doc__
    assert f"MultiDiscrete([{N_MOTIONS}, {N_UPDATES}, n_signals])" in env_module.__doc__
    for slot in observation.OWN_SLOTS + observation.NEIGHBOUR_SLOTS:
        assert slot.doc in observation.__doc__
    s, k = 4, 8  # the formula gives the layout's size
    formula = observation.size_formula().replace("S", str(s)).replace("K (", f"{k} * (")
    assert eval(formula) == ObservationLayout(s, k).size  # noqa: S307 - our own formula
    assert REWARD_TERMS == tuple(t.name for t in reward.REWARD_TERM_SPECS)


def _moved_sim(backend_name: str) -> SwarmSim:
    sim = SwarmSim(SwarmConfig(n_robots=30, field="gaussian"), n_swarms=2, backend=backend_name)
    sim.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(20):
        sim.step(rng.integers(0, sim.action_nvec, size=(2, 30, 3)))
    return sim


def test_an_added_observation_slot_is_filled_by_both_backends(monkeypatch):
    ref = {b: build_observations(_moved_sim(b), ObservationLayout(4, 8), 100.0)
           for b in backend.BACKENDS}
    mid = Slot("battery", 1, 0.0, 1.0, "charge", lambda x: np.full(x.sim.light.shape, 0.25))
    nb_extra = Slot("age", 2, 0.0, 1.0, "age one-hot", lambda x: x.sim.nb_mask.astype(int),
                    one_hot=True)
    own = list(observation.OWN_SLOTS)
    own.insert(2, mid)
    monkeypatch.setattr(observation, "OWN_SLOTS", tuple(own))
    monkeypatch.setattr(observation, "NEIGHBOUR_SLOTS", observation.NEIGHBOUR_SLOTS + (nb_extra,))
    layout = ObservationLayout(4, 8)
    names = layout.names()
    assert names[2] == "battery" and "nb3_age_1" in names
    got = {b: build_observations(_moved_sim(b), layout, 100.0) for b in backend.BACKENDS}
    assert np.array_equal(got["numpy"], got["numba"])
    o = got["numpy"]
    assert np.all(o[..., 2] == 0.25)
    keep = [i for i, n in enumerate(names) if n != "battery" and "_age_" not in n]
    assert np.array_equal(o[..., keep], ref["numpy"])
    present = o[..., [names.index(f"nb{k}_present") for k in range(8)]]
    age1 = o[..., [names.index(f"nb{k}_age_1") for k in range(8)]]
    assert np.array_equal(present, age1)


def test_an_added_reward_term_is_computed_by_both_backends(monkeypatch):
    spread = reward.RewardTerm("spread", "mean square distance / N", lambda x: (
        (x.sim.pos ** 2).sum(axis=-1) / x.sim.n_robots))
    specs = reward.REWARD_TERM_SPECS + (spread,)
    monkeypatch.setattr(reward, "REWARD_TERMS", tuple(t.name for t in specs))
    monkeypatch.setattr(reward, "_SPECS", {t.name: t for t in specs})
    got = {b: reward.reward_shares(_moved_sim(b), ("spread", "lost", "accuracy"))
           for b in backend.BACKENDS}
    assert list(got["numba"]) == ["accuracy", "lost", "spread"]
    for name in got["numpy"]:
        assert np.array_equal(got["numpy"][name], got["numba"][name]), name


# ---------------------------------------------------------------------- PettingZoo names


def test_pettingzoo_names():
    par = kilo_env.parallel_env(n_robots=4)
    assert isinstance(par, kilo_env.raw_env) and isinstance(par, pettingzoo.ParallelEnv)
    aec = kilo_env.env(n_robots=4)
    assert isinstance(aec, pettingzoo.AECEnv) and isinstance(aec.unwrapped, kilo_env.raw_env)
    assert type(aec).__name__ == "OrderEnforcingWrapper"


def test_aec_rejects_a_bad_action_at_once_with_a_value_error():
    aec = kilo_env.env(n_robots=4, max_cycles=5)
    aec.reset(seed=0)
    with pytest.raises(ValueError, match="kilobot_0"):
        aec.step(np.array([9, 0, 0]))
    aec.step([1.0, 0, 0])  # integral floats pass, as in the ParallelEnv
    with pytest.raises(ValueError, match="kilobot_1"):
        aec.step(np.array([1.5, 0, 0]))


HAS_REGISTRY = hasattr(pettingzoo, "register")  # PettingZoo >= 1.28
needs_registry = pytest.mark.skipif(not HAS_REGISTRY, reason="this PettingZoo has no registry")


def test_registration_follows_pettingzoo():
    assert HAS_REGISTRY == all(e in getattr(pettingzoo, "parallel_registry", {})
                               for e in env_module.REGISTERED)


@needs_registry
@pytest.mark.parametrize("env_id", sorted(env_module.REGISTERED))
def test_registered_with_pettingzoo(env_id):
    par = pettingzoo.make("parallel", env_id, n_robots=6, max_cycles=20)
    assert isinstance(par.unwrapped, kilo_env.raw_env)
    flat = env_module.REGISTERED[env_id].get("flat_actions", False)
    assert isinstance(par, kilo_env.wrappers.FlatActions) == flat
    field = env_module.REGISTERED[env_id].get("field", "radial")
    assert par.config.swarm.field.name == field
    parallel_api_test(par, num_cycles=25)
    aec = pettingzoo.make("aec", env_id, n_robots=5, max_cycles=10)
    api_test(aec, num_cycles=15)


@needs_registry
def test_registered_env_seeding():
    parallel_seed_test(lambda: pettingzoo.make("parallel", "kilo_env/kilobots_ramp-v0",
                                               n_robots=6, max_cycles=20), num_cycles=20)


# ---------------------------------------------------------------------- optional SB3


def test_works_without_stable_baselines3():
    code = """
import sys
sys.modules["stable_baselines3"] = None  # as if not installed
import kilo_env
env = kilo_env.parallel_env(n_robots=3, max_cycles=2)
env.reset(seed=0)
env.step({a: [1, 0, 0] for a in env.agents})
kilo_env.Task(env.config, n_swarms=2).reset(seed=0)
try:
    import kilo_env.vec_env
except ImportError as err:
    assert "pip install 'kilo_env[training]'" in str(err), err
    print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_the_two_consensus_times_are_their_offline_definitions_of_the_E_P_series():
    """The env's tracked times equal ``time_to_consensus`` (Fig. 4's change of E_P) and
    ``time_to_threshold`` (E_P itself) of the recorded series, reset sample included."""
    from kilo_env.measure import CONSENSUS_THRESHOLD
    from kilo_env.metrics import time_to_consensus, time_to_threshold

    env = kilo_env.parallel_env(n_robots=12, max_cycles=300)  # consensus alone:
    env.reset(seed=2)  # the connected start patch stands still and averages its neighbours
    m = env.metrics()
    times, ep = [m["time_s"]], [m["precision_error_norm"]]
    assert m["time_to_consensus_s"] == np.inf  # not reached
    assert m["time_precision_below_threshold_s"] == np.inf
    while env.agents:
        env.step(dict.fromkeys(env.agents, np.array([0, 4, 0])))  # NEIGHBOURS averaging
        m = env.metrics()
        times.append(m["time_s"])
        ep.append(m["precision_error_norm"])
    t, e = np.array(times), np.array(ep)
    want = time_to_consensus(t, e, CONSENSUS_THRESHOLD)
    assert np.isfinite(want) and m["time_to_consensus_s"] == want
    below = time_to_threshold(t, e, CONSENSUS_THRESHOLD)
    assert np.isfinite(below) and m["time_precision_below_threshold_s"] == below
    assert want <= below  # E_P stops changing before (or when) it is small
    env.reset(seed=3)
    m = env.metrics()
    assert m["time_to_consensus_s"] == np.inf
    assert m["time_precision_below_threshold_s"] == np.inf


def test_metrics_and_the_lost_term_use_one_link_range():
    env = kilo_env.parallel_env(n_robots=30, max_cycles=50, r_comm_m=0.12)
    env.reset(seed=0)
    for _ in range(30):
        _, _, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    m = env.metrics()
    assert infos["kilobot_0"]["term_lost"] == pytest.approx(m["robots_outside_giant"] / 30)
