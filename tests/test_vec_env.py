"""KiloVecEnv against SB3's VecEnv expectations (real SB3 classes, no mocks)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize  # noqa: E402

import kilo_env  # noqa: E402
from kilo_env.baselines import make_policy  # noqa: E402
from kilo_env.vec_env import KiloVecEnv  # noqa: E402

B, N, T = 3, 5, 6


def make(**kwargs) -> KiloVecEnv:
    kw = {"n_swarms": B, "n_robots": N, "max_cycles": T, **kwargs}
    return KiloVecEnv(**kw)


def random_actions(venv: VecEnv, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, venv.action_space.nvec, size=(venv.num_envs, 3))


def test_spaces_shapes_and_dtypes():
    venv = make()
    assert isinstance(venv, VecEnv)
    assert venv.num_envs == B * N
    env = kilo_env.parallel_env(n_robots=N, max_cycles=T)
    assert venv.observation_space == env.observation_space(env.possible_agents[0])
    assert venv.action_space == env.action_space(env.possible_agents[0])
    obs = venv.reset()
    assert obs.shape == (B * N, venv.observation_space.shape[0]) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs[0])
    assert len(venv.reset_infos) == B * N and all(i == {} for i in venv.reset_infos)
    obs, rew, done, infos = venv.step(random_actions(venv, np.random.default_rng(0)))
    assert obs.shape == (B * N, venv.observation_space.shape[0]) and obs.dtype == np.float32
    assert rew.shape == (B * N,) and rew.dtype == np.float32
    assert done.shape == (B * N,) and done.dtype == bool
    assert isinstance(infos, list) and len(infos) == B * N
    assert np.all(rew <= 0) and np.all(np.isfinite(rew))


def test_truncation_terminal_observation_and_auto_reset():
    venv = make()
    venv.seed(3)
    venv.reset()
    rng = np.random.default_rng(0)
    for t in range(1, T + 1):
        obs, _, done, infos = venv.step(random_actions(venv, rng))
        if t < T:
            assert not done.any()
            assert all("TimeLimit.truncated" not in i for i in infos)
    assert done.all()
    for slot, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        term = info["terminal_observation"]
        assert term.shape == obs[slot].shape and term.dtype == np.float32
        assert info["swarm"] == slot // N
        m = info["episode_metrics"]
        assert m["time_s"] == T * 1.0
        for key in ("accuracy_error_norm", "spatial_accuracy_error_norm", "giant_component",
                    "robots_in_roi", "coverage_area_m2"):
            assert key in m
        assert set(info["episode_reward_terms"]) >= {"accuracy", "lost"}
    # the terminal observation's clock is the end of the episode, the new one's its start
    assert np.allclose(np.stack([i["terminal_observation"] for i in infos])[:, 3], 1.0)
    assert np.allclose(obs[:, 3], 0.0)
    assert np.all(venv.sim.steps == 0)
    # the auto-reset swarm starts in a dense patch again
    assert np.max(np.abs(venv.sim.pos)) < 0.2


def test_partial_reset_of_finished_swarms_only():
    venv = make()
    venv.reset()
    venv.sim.steps[1] = T - 1  # swarm 1 is one step from its time limit
    before = venv.sim.pos[[0, 2]].copy()
    obs, _, done, infos = venv.step(np.zeros((B * N, 3), dtype=np.int64))  # all STOP
    assert done.tolist() == [False] * N + [True] * N + [False] * N
    assert [i.get("swarm") for i in infos[N:2 * N]] == [1] * N
    assert all(i == {} for i in infos[:N] + infos[2 * N:])
    assert venv.sim.steps.tolist() == [1, 0, 1]
    assert np.allclose(venv.sim.pos[[0, 2]], before, atol=1e-9)


def test_observations_and_rewards_match_the_parallel_env_shared_and_local():
    for mode in ("shared", "local"):
        venv = KiloVecEnv(n_swarms=1, n_robots=N, max_cycles=T, reward=mode)
        env = kilo_env.parallel_env(n_robots=N, max_cycles=T, reward=mode)
        venv.seed(11)
        venv.reset()
        env.reset(seed=11)
        rng = np.random.default_rng(1)
        for _ in range(3):
            a = random_actions(venv, rng)
            obs, rew, _, _ = venv.step(a)
            obs_d, rewards, *_ = env.step({ag: a[i] for i, ag in enumerate(env.agents)})
            assert np.allclose(rew, [rewards[ag] for ag in env.possible_agents], atol=1e-5)
            assert np.array_equal(obs, np.stack([obs_d[ag] for ag in env.possible_agents]))
        if mode == "shared":
            assert np.allclose(rew, rew[0])


def test_seed_determinism():
    def rollout(seed):
        venv = make()
        venv.seed(seed)
        out = [venv.reset()]
        rng = np.random.default_rng(5)
        for _ in range(T + 2):
            out.append(venv.step(random_actions(venv, rng))[0])
        return np.stack(out)

    assert np.array_equal(rollout(4), rollout(4))
    assert not np.array_equal(rollout(4), rollout(5))
    venv = make()
    assert venv.seed(7) == [7 + i for i in range(B * N)]
    venv.reset()
    assert venv._seeds == [None] * (B * N)  # used once, as SB3's DummyVecEnv does


def test_vec_monitor_and_vec_normalize_wrap_it():
    venv = VecNormalize(VecMonitor(make()), gamma=0.9)
    venv.seed(0)
    obs = venv.reset()
    assert obs.shape == (B * N, venv.observation_space.shape[0])
    rng = np.random.default_rng(0)
    for _ in range(T):
        obs, rew, done, infos = venv.step(random_actions(venv, rng))
    assert done.all()
    ep = infos[0]["episode"]
    assert ep["l"] == T and np.isfinite(ep["r"])
    assert infos[0]["terminal_observation"].shape == obs[0].shape
    assert venv.get_attr("n_robots") == [N] * (B * N)
    assert venv.env_is_wrapped(Monitor) == [False] * (B * N)
    assert venv.env_method("metrics", 0, indices=[0])[0]["time_s"] == 0.0
    venv.set_attr("max_cycles", 2 * T)
    assert venv.unwrapped.max_cycles == 2 * T


def test_ppo_learns_on_it_with_a_seed():
    venv = VecNormalize(VecMonitor(make()))
    model = PPO("MlpPolicy", venv, seed=0, n_steps=8, batch_size=60, n_epochs=1, device="cpu")
    model.learn(2 * B * N * 8)
    assert model.num_timesteps >= 2 * B * N * 8


def test_render_rgb_array_of_swarm_zero():
    venv = make(render_mode="rgb_array")
    venv.reset()
    frame = venv.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    with pytest.warns(UserWarning):
        assert make().render() is None
    with pytest.raises(ValueError):
        make(render_mode="human")


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_swarms"):
        KiloVecEnv(n_swarms=0)
    with pytest.raises(ValueError, match="unknown config keyword"):
        KiloVecEnv(n_swarms=1, bogus=3)
    venv = make()
    with pytest.raises(RuntimeError):
        venv.step(np.zeros((B * N, 3), dtype=np.int64))
    venv.reset()
    with pytest.raises(ValueError):
        venv.step(np.zeros((B * N - 1, 3), dtype=np.int64))
    with pytest.raises(ValueError):
        venv.seed("x")


def test_scripted_policy_runs_on_the_vec_env_slots():
    """The slots of one swarm are the robots of one ParallelEnv: a scripted policy acting on
    the VecEnv's observation rows gives valid actions for every slot."""
    venv = make()
    env = kilo_env.parallel_env(n_robots=N, max_cycles=T)
    policy = make_policy("paper", env=env)
    policy.reset(0, B * N)
    obs = venv.reset()
    for _ in range(T):
        obs, *_ = venv.step(policy.act(obs))


# ---------------------------------------------------------------------- issue 19
def test_a_wrong_shape_action_is_reported_as_given():
    """A ``(num_envs,)`` action was reported as "got (3, 5, 1)", the reshaped shape."""
    venv = make()
    venv.reset()
    for shape in [(B * N,), (B * N, 2), (B * N, 3, 1), (B * N * 3,)]:
        with pytest.raises(ValueError) as err:
            venv.step(np.zeros(shape, dtype=np.int64))
        assert f"got {shape}" in str(err.value)
        assert f"must have shape ({B * N}, 3)" in str(err.value)
    obs, *_ = venv.step(np.zeros((B * N, 3), dtype=np.int64))  # nothing was consumed
    assert obs.shape == (B * N, venv.observation_space.shape[0])


def test_step_and_reset_after_close_raise():
    venv = make()
    venv.reset()
    venv.close()
    with pytest.raises(RuntimeError, match=r"step\(\) after close\(\)"):
        venv.step(np.zeros((B * N, 3), dtype=np.int64))
    with pytest.raises(RuntimeError, match=r"reset\(\) after close\(\)"):
        venv.reset()
    venv.close()  # twice is fine


def test_a_copied_vec_env_continues_bit_for_bit_through_auto_resets():
    """deepcopy / pickle of a KiloVecEnv mid-episode: the copy steps exactly as the
    original, through the auto-reset of finished swarms (random fields: their generator
    too) and the terminal observations in the infos."""
    import copy
    import pickle

    venv = make(field="random")
    venv.seed(3)
    venv.reset()
    rng = np.random.default_rng(5)
    for _ in range(4):
        venv.step(random_actions(venv, rng))
    copies = [copy.deepcopy(venv), pickle.loads(pickle.dumps(venv))]
    for _ in range(2 * T):  # two auto-resets
        actions = random_actions(venv, rng)
        obs, rew, done, infos = venv.step(actions)
        for c in copies:
            obs2, rew2, done2, infos2 = c.step(actions)
            np.testing.assert_array_equal(obs2, obs)
            np.testing.assert_array_equal(rew2, rew)
            np.testing.assert_array_equal(done2, done)
            for i, j in zip(infos, infos2, strict=True):
                assert i.keys() == j.keys()
                if "terminal_observation" in i:
                    np.testing.assert_array_equal(i["terminal_observation"],
                                                  j["terminal_observation"])
                    assert i["episode_metrics"] == j["episode_metrics"]
    for c in copies:
        np.testing.assert_array_equal(c.sim.pos, venv.sim.pos)
