"""KiloTorchRLEnv against TorchRL's own checks and against KiloVecEnv and the ParallelEnv
(real TorchRL objects, no mocks; no timings)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import kilo_env  # noqa: E402
from kilo_env.env import INFO_KEYS  # noqa: E402
from kilo_env.torchrl_env import GROUP, KiloTorchRLEnv  # noqa: E402
from kilo_env.wrappers import action_table  # noqa: E402

try:  # torchrl >= 0.11 names it Collector
    from torchrl.collectors import Collector
except ImportError:  # pragma: no cover - older torchrl
    from torchrl.collectors import SyncDataCollector as Collector

B, N, T = 3, 5, 6
ACTION = (GROUP, "action")


def make(**kwargs) -> KiloTorchRLEnv:
    return KiloTorchRLEnv(**{"n_swarms": B, "n_robots": N, "max_cycles": T, **kwargs})


def random_actions(rng: np.random.Generator, steps: int, b: int = B, n: int = N) -> np.ndarray:
    """``(steps, b, n, 3)`` int64 MultiDiscrete actions."""
    return np.stack([rng.integers(0, hi, size=(steps, b, n)) for hi in (4, 6, 4)], axis=-1)


def flat_of(actions: np.ndarray) -> np.ndarray:
    """The flat indices of MultiDiscrete actions ``(..., 3)``."""
    return np.ravel_multi_index(tuple(np.moveaxis(actions, -1, 0)), (4, 6, 4))


def drive(env: KiloTorchRLEnv, actions: np.ndarray, flat: bool = False):
    """``step_and_maybe_reset`` over ``actions`` (a collector's loop); yields the stepped
    tensordict and the next one (after the resets of done swarms)."""
    td = env.reset()
    for a in actions:
        td.set(ACTION, torch.from_numpy(flat_of(a) if flat else a))
        stepped, td = env.step_and_maybe_reset(td)
        yield stepped, td


def bits(t: torch.Tensor) -> np.ndarray:
    return t.numpy().view(np.uint32)


# ---------------------------------------------------------------------- specs and layout


@pytest.mark.parametrize("flat", [False, True])
def test_check_env_specs_and_layout(flat):
    env = make(flat_actions=flat)
    check_env_specs(env, seed=0, break_when_any_done="both")
    assert env.batch_size == torch.Size([B])
    td = env.rollout(T + 2, break_when_any_done=False)
    group = td["next", GROUP]
    assert group.batch_size == torch.Size([B, T + 2, N])
    assert group["observation"].dtype == torch.float32
    assert group["observation"].shape == (B, T + 2, N, env.task.layout.size)
    assert group["reward"].shape == (B, T + 2, N, 1) and group["reward"].dtype == torch.float32
    assert td[ACTION].shape == ((B, T + 2, N) if flat else (B, T + 2, N, 3))
    assert td[ACTION].dtype == torch.int64
    assert set(group["info"].keys()) == set(INFO_KEYS)
    assert all(group["info", k].shape == (B, T + 2, N, 1) for k in INFO_KEYS)
    assert td["next", "state"].shape == (B, T + 2, 6 * N)
    for key in ("done", "terminated", "truncated"):
        assert td["next", key].shape == (B, T + 2, 1)
        assert group[key].shape == (B, T + 2, N, 1)
    spec = env.full_action_spec[ACTION]
    assert (spec.space.n == 96) if flat else spec.nvec.tolist()[0][0] == [4, 6, 4]


def test_without_state():
    env = make(return_state=False)
    check_env_specs(env, seed=1)
    assert "state" not in env.rollout(2).keys()


# ---------------------------------------------------------------------- the same numbers


@pytest.mark.parametrize("mode", ["shared", "local"])
@pytest.mark.parametrize("flat", [False, True])
def test_rollout_equals_kilo_vec_env_bit_for_bit(mode, flat):
    """Observations, rewards and dones of KiloVecEnv for the same seed and actions, over two
    episodes (its auto-reset is TorchRL's step_and_maybe_reset here)."""
    pytest.importorskip("stable_baselines3")
    from kilo_env.vec_env import KiloVecEnv

    env = make(reward=mode, flat_actions=flat)
    venv = KiloVecEnv(n_swarms=B, n_robots=N, max_cycles=T, reward=mode)
    env.set_seed(11)
    venv.seed(11)
    venv.reset()
    actions = random_actions(np.random.default_rng(2), 2 * T + 1)
    for t, (stepped, td) in enumerate(drive(env, actions, flat)):
        obs, rew, done, infos = venv.step(actions[t].reshape(B * N, 3))
        nxt = stepped["next", GROUP]
        assert np.array_equal(bits(nxt["reward"]).reshape(-1), rew.view(np.uint32))
        assert np.array_equal(nxt["done"].numpy().reshape(-1), done)
        assert np.array_equal(stepped["next", "truncated"].numpy().ravel(), done[::N])
        assert not stepped["next", "terminated"].any() and not nxt["terminated"].any()
        assert np.array_equal(td[GROUP, "observation"].numpy().reshape(B * N, -1), obs)
        if done.any():  # the last observation of the old episode, then the new first one
            term = np.stack([i["terminal_observation"] for i in infos])
            assert np.array_equal(nxt["observation"].numpy().reshape(B * N, -1), term)
        else:
            assert np.array_equal(nxt["observation"].numpy().reshape(B * N, -1), obs)
    assert t == 2 * T


def test_observations_rewards_infos_state_equal_the_parallel_env():
    env = KiloTorchRLEnv(n_swarms=1, n_robots=N, max_cycles=T, reward="local")
    penv = kilo_env.parallel_env(n_robots=N, max_cycles=T, reward="local")
    env.set_seed(5)
    td = env.reset()
    obs_d, infos = penv.reset(seed=5)
    agents = penv.possible_agents

    def same(group: TensorDict, obs_d: dict, infos: dict) -> None:
        assert np.array_equal(group["observation"].numpy()[0],
                              np.stack([obs_d[a] for a in agents]))
        for k in INFO_KEYS:
            want = np.array([infos[a][k] for a in agents], dtype=np.float32)
            assert np.array_equal(group["info", k].numpy()[0, :, 0], want), k

    same(td[GROUP], obs_d, infos)
    assert np.array_equal(td["state"].numpy()[0], penv.state())
    assert td[GROUP, "info", "z_gt"].abs().min() > 0  # the ground truth, not a placeholder
    for a in random_actions(np.random.default_rng(3), T - 1, b=1):
        td.set(ACTION, torch.from_numpy(a))
        td = env.step(td)["next"]
        obs_d, rewards, _, truncs, infos = penv.step(dict(zip(agents, a[0], strict=True)))
        same(td[GROUP], obs_d, infos)
        want = np.array([rewards[ag] for ag in agents], dtype=np.float32)
        assert np.array_equal(td[GROUP, "reward"].numpy()[0, :, 0], want)
        assert np.array_equal(td["state"].numpy()[0], penv.state())
        assert not any(truncs.values()) and not td["done"].any()
    assert len(set(want.tolist())) > 1  # "local": each robot its own share


def test_task_states_are_every_swarms_state():
    env = make()
    env.reset()
    states = env.task.states()
    assert states.shape == (B, 6 * N) and states.dtype == np.float32
    for b in range(B):
        assert np.array_equal(states[b], env.task.state(b))


def test_flat_index_is_the_flat_actions_wrappers_index():
    table = action_table(np.array([4, 6, 4]))
    assert table.shape == (96, 3)
    assert np.array_equal(flat_of(table), np.arange(96))
    penv = kilo_env.parallel_env(n_robots=2, flat_actions=True)
    assert np.array_equal(penv._table, table)


# ---------------------------------------------------------------------- seeds


def rollout_with(seed: int | None, torch_seed: int) -> TensorDict:
    env = make()
    actions = iter(torch.from_numpy(random_actions(np.random.default_rng(7), 2 * T)))

    def policy(td: TensorDict) -> TensorDict:
        return td.set(ACTION, next(actions))

    torch.manual_seed(torch_seed)  # nothing draws from torch's generator
    if seed is not None:
        env.set_seed(seed)
    return env.rollout(2 * T, policy, break_when_any_done=False)


def test_same_seed_same_rollout_bit_for_bit():
    a, b = rollout_with(4, torch_seed=0), rollout_with(4, torch_seed=1)
    keys = a.keys(True, True)
    assert set(keys) == set(b.keys(True, True))
    for key in keys:
        assert torch.equal(a[key], b[key]), key
    c = rollout_with(5, torch_seed=0)
    assert not torch.equal(a["next", GROUP, "observation"], c["next", GROUP, "observation"])


def test_set_seed_seeds_the_next_reset_only():
    env = make()
    assert env.set_seed(3) != 3  # TorchRL's "next seed"
    first = env.reset()[GROUP, "observation"].clone()
    again = env.reset()[GROUP, "observation"]  # the seed was used once
    assert not torch.equal(first, again)
    env.set_seed(3)
    assert torch.equal(env.reset()[GROUP, "observation"], first)
    with pytest.raises(ValueError, match="seed"):
        env.set_seed(-1)


# ---------------------------------------------------------------------- partial resets


def test_partial_reset_resets_only_the_masked_swarms():
    a, b = make(max_cycles=100), make(max_cycles=100)
    for env in (a, b):
        env.set_seed(8)
    actions = random_actions(np.random.default_rng(4), 3)
    *_, (_, td_a) = drive(a, actions)
    *_, (_, td_b) = drive(b, actions)
    mask = torch.tensor([[True], [False], [True]])
    out = a.reset(td_a.clone().set("_reset", mask))
    assert a.task.sim.steps.tolist() == [0, 3, 0] and b.task.sim.steps.tolist() == [3, 3, 3]
    sim_a, sim_b = a.task.sim, b.task.sim
    for name in ("pos", "heading", "estimate", "light", "leg_gain", "sample_count"):
        assert np.array_equal(getattr(sim_a, name)[1], getattr(sim_b, name)[1]), name
        assert not np.array_equal(getattr(sim_a, name)[0], getattr(sim_b, name)[0]), name
    # the other swarm's entries are those of the env that was not reset
    for key in out.keys(True, True):
        assert torch.equal(out[key][1], td_b[key][1]), key
    obs = out[GROUP, "observation"]
    assert torch.all(obs[[0, 2], :, 3] == 0.0) and torch.all(obs[1, :, 3] > 0.0)  # the clock
    assert torch.all(out[GROUP, "info", "reward_swarm"][[0, 2]] == 0.0)
    assert torch.all(out[GROUP, "info", "reward_swarm"][1] != 0.0)
    # the per-robot form: whole swarms
    a.reset(td_a.clone().set((GROUP, "_reset"), torch.tensor([False, True, False])[:, None, None]
                             .expand(B, N, 1).clone()))
    assert a.task.sim.steps.tolist() == [0, 0, 0]


def test_a_finished_swarm_resets_alone_as_in_kilo_vec_env():
    """One swarm reaches the time limit early: step_and_maybe_reset resets it only, and the
    next steps equal KiloVecEnv's (whose auto-reset does the same) bit for bit."""
    pytest.importorskip("stable_baselines3")
    from kilo_env.vec_env import KiloVecEnv

    env = make()
    venv = KiloVecEnv(n_swarms=B, n_robots=N, max_cycles=T)
    env.set_seed(9)
    venv.seed(9)
    td = env.reset()
    venv.reset()
    env.task.sim.steps[1] = venv.sim.steps[1] = T - 1
    actions = random_actions(np.random.default_rng(5), 4)
    for t, a in enumerate(actions):
        td.set(ACTION, torch.from_numpy(a))
        stepped, td = env.step_and_maybe_reset(td)
        obs, rew, done, _ = venv.step(a.reshape(B * N, 3))
        assert np.array_equal(td[GROUP, "observation"].numpy().reshape(B * N, -1), obs)
        assert np.array_equal(bits(stepped["next", GROUP, "reward"]).reshape(-1),
                              rew.view(np.uint32))
        if t == 0:
            assert stepped["next", "done"].squeeze(-1).tolist() == [False, True, False]
            assert env.task.sim.steps.tolist() == [1, 0, 1]


def test_bad_reset_masks_are_value_errors():
    env = make()
    env.reset()
    with pytest.raises(ValueError, match="_reset.*shape"):
        env.reset(TensorDict({"_reset": torch.ones(B, 2, dtype=torch.bool)}, batch_size=[B]))
    with pytest.raises(ValueError, match="_reset.*bool"):
        env.reset(TensorDict({"_reset": torch.ones(B, 1)}, batch_size=[B]))
    mixed = torch.zeros(B, N, 1, dtype=torch.bool)
    mixed[0, 0] = True
    with pytest.raises(ValueError, match="whole swarms"):
        env.reset(TensorDict({GROUP: TensorDict({"_reset": mixed}, batch_size=[B, N])},
                             batch_size=[B]))
    fresh = make()
    with pytest.raises(RuntimeError, match="first reset"):
        fresh.reset(TensorDict({"_reset": torch.ones(B, 1, dtype=torch.bool)}, batch_size=[B]))


# ---------------------------------------------------------------------- episode end


def test_done_and_truncated_at_max_cycles_never_terminated():
    env = make()
    env.set_seed(0)
    td = env.rollout(2 * T, break_when_any_done=False)
    for key in ("done", "truncated"):
        flags = td["next", key].squeeze(-1)
        assert flags[:, [T - 1, 2 * T - 1]].all() and flags.sum() == 2 * B, key
        per_robot = td["next", GROUP, key].squeeze(-1)
        assert torch.equal(per_robot, flags[..., None].expand(B, 2 * T, N))
    assert not td["next", "terminated"].any() and not td["next", GROUP, "terminated"].any()
    assert env.rollout(10 * T).shape == (B, T)  # break_when_any_done: one episode
    clock = td[GROUP, "observation"][:, :, 0, 3]  # the observation's clock restarts
    assert torch.all(clock[:, 0] == 0) and torch.all(clock[:, T] == 0)


def test_a_collector_gathers_whole_batches():
    env = make()
    env.set_seed(1)
    collector = Collector(env, None, frames_per_batch=B * 2 * T, total_frames=B * 4 * T)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].batch_size == torch.Size([B, 2 * T])
    assert batches[1]["next", "truncated"].sum() == 2 * B


# ---------------------------------------------------------------------- bad input


@pytest.mark.parametrize("kwargs, match", [
    ({"n_swarms": 0}, "n_swarms"), ({"n_swarms": -2}, "n_swarms"),
    ({"n_swarms": 1.5}, "n_swarms"), ({"n_swarms": True}, "n_swarms"),
    ({"flat_actions": "yes"}, "flat_actions"), ({"return_state": 1}, "return_state"),
    ({"n_robots": 0}, "n_robots"), ({"no_such_keyword": 1}, "unknown config keyword"),
    ({"render_mode": "human"}, "rgb_array"),
])
def test_bad_construction_is_a_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


def test_config_and_keywords_are_exclusive():
    config = kilo_env.EnvConfig(max_cycles=T)
    assert KiloTorchRLEnv(n_swarms=2, config=config).max_cycles == T
    with pytest.raises(ValueError, match="either config= or keywords"):
        KiloTorchRLEnv(n_swarms=2, config=config, n_robots=4)


@pytest.mark.parametrize("flat", [False, True])
def test_bad_actions_are_value_errors_naming_the_key(flat):
    env = make(flat_actions=flat)
    td = env.reset()
    good = (B, N) if flat else (B, N, 3)
    bad = [
        (torch.zeros((B, N, 2) if not flat else (B, N, 3), dtype=torch.int64), "shape"),
        (torch.full(good, 99, dtype=torch.int64), "0\\.\\.|in 0"),
        (torch.full(good, -1, dtype=torch.int64), "0\\.\\.|in 0"),
        (torch.full(good, 0.5), "integer"),
    ]
    for action, match in bad:
        with pytest.raises(ValueError, match=match) as err:
            env.step(td.clone().set(ACTION, action))
        assert "('kilobot', 'action')" in str(err.value)
    wrong_n = TensorDict({"action": torch.zeros((B, N + 1, 3), dtype=torch.int64)},
                         batch_size=[B])
    with pytest.raises(ValueError, match="shape"):
        env.step(td.clone().set(GROUP, wrong_n))
    with pytest.raises(ValueError, match="no \\('kilobot', 'action'\\)"):
        env.step(TensorDict({}, batch_size=[B]))
    assert env.task.sim.steps.tolist() == [0] * B  # nothing stepped


def test_step_before_reset_partial_step_and_closed_are_runtime_errors():
    env = make()
    action = env.full_action_spec.zero()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(action.clone())
    td = env.reset().update(action)
    with pytest.raises(RuntimeError, match="_step"):
        env.step(td.clone().set("_step", torch.tensor([True, False, True])))
    env.close()
    with pytest.raises(RuntimeError, match="close"):
        env.reset()


def test_import_without_torchrl_names_the_extra():
    code = """
import sys
sys.modules["torchrl"] = None  # as if not installed
import kilo_env
try:
    import kilo_env.torchrl_env
except ImportError as err:
    assert "pip install 'kilo_env[torchrl]'" in str(err), err
    print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# ---------------------------------------------------------------------- the bench rows


def test_bench_torchrl_rows_summary_without_timing():
    import argparse

    from kilo_env.benchmarks import bench

    assert "torchrl" in bench.ROWS
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert parser.parse_args(["--rows", "torchrl"]).rows == ["torchrl"]
    fake = {"torchrl": {"native": {"rate": 6e5}, "vecenv": {"rate": 8e5},
                        "pz_wrapper": {"rate": 5e3}}}
    rows = bench.summarise(fake)
    assert [r["met"] for r in rows] == [True, True]
    assert rows[0]["ratio"] == pytest.approx(0.75 * 2)  # within 2x of KiloVecEnv
    assert rows[1]["ratio"] == pytest.approx(120 / 100)
    fake["torchrl"]["pz_wrapper"] = None  # --no-peers
    assert [r["met"] for r in bench.summarise(fake)] == [True, None]
