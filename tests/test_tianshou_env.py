"""The swarm inside Tianshou (issue 20): :class:`kilo_env.tianshou_env.KiloTianshouEnv` gives
every robot its own rewards and next observations, through Tianshou's own collector, replay
buffer and DQN targets; Tianshou's ``PettingZooEnv`` over the AEC env cannot (pinned here, as
the module docstring explains)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tianshou.algorithm import DQN  # in the test extra: CI runs this
from tianshou.algorithm.modelfree.dqn import DiscreteQLearningPolicy
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.algorithm.random import MARLRandomDiscreteMaskedOffPolicyAlgorithm
from tianshou.data import Collector, VectorReplayBuffer
from tianshou.env import PettingZooEnv
from tianshou.utils.net.common import Net
from tianshou.utils.torch_utils import policy_within_training_step

import kilo_env
from kilo_env.env import INFO_KEYS
from kilo_env.tianshou_env import KiloTianshouEnv

N, CYCLES, SEED = 5, 30, 3
KWARGS = dict(n_robots=N, max_cycles=CYCLES, reward="local")
NAMES = [f"kilobot_{i}" for i in range(N)]


def fixed_actions(flat: bool) -> np.ndarray:
    rng = np.random.default_rng(0)
    if flat:
        return rng.integers(0, 96, size=(CYCLES, N))
    return rng.integers(0, [4, 6, 4], size=(CYCLES, N, 3))


def parallel_episode(actions: np.ndarray, flat: bool):
    """The ParallelEnv's episode for ``actions``: observations ``(C + 1, N, D)`` and
    rewards ``(C, N)``, robot ``i`` in column ``i``."""
    env = kilo_env.parallel_env(flat_actions=flat, **KWARGS)
    obs, _ = env.reset(seed=SEED)
    observations, rewards = [[obs[a] for a in NAMES]], []
    for c in range(len(actions)):
        obs, rew, *_ = env.step({a: actions[c, i] for i, a in enumerate(NAMES)})
        observations.append([obs[a] for a in NAMES])
        rewards.append([rew[a] for a in NAMES])
    return np.array(observations), np.array(rewards)


def robot_indices(buffer: VectorReplayBuffer, robot: int, length: int) -> np.ndarray:
    """The buffer indices of the first ``length`` transitions of slot ``robot``'s sub-buffer
    (the sub-buffers lie one after another)."""
    start = sum(b.maxsize for b in buffer.buffers[:robot])
    return np.arange(start, start + length)


def robot_transitions(buffer: VectorReplayBuffer, robot: int, length: int):
    """The first ``length`` transitions of slot ``robot``'s sub-buffer."""
    return buffer[robot_indices(buffer, robot, length)]


# ---------------------------------------------------------------------- direct stepping
@pytest.mark.parametrize("flat", [False, True])
def test_every_slot_is_its_robot_over_a_whole_episode(flat):
    actions = fixed_actions(flat)
    par_obs, par_rew = parallel_episode(actions, flat)
    assert len(set(np.round(par_rew.sum(0), 6))) == N  # local shares: every robot differs
    env = KiloTianshouEnv(flat_actions=flat, **KWARGS)
    assert len(env) == N and env.agents == NAMES
    obs, infos = env.reset(seed=SEED)
    np.testing.assert_array_equal(obs, par_obs[0])
    assert set(infos[0]) == set(INFO_KEYS)
    sums = np.zeros(N)
    for c in range(CYCLES):
        obs, rew, term, trunc, infos = env.step(actions[c])
        np.testing.assert_array_equal(obs, par_obs[c + 1])  # each slot's next obs: its own
        np.testing.assert_array_equal(rew, par_rew[c])
        sums += rew
        assert not term.any() and trunc.all() == (c == CYCLES - 1) == trunc.any()
        assert [i["env_id"] for i in infos] == list(range(N))
    np.testing.assert_array_equal(sums, par_rew.sum(0))


def test_slots_given_in_another_order_are_answered_in_that_order():
    actions = fixed_actions(True)
    par_obs, par_rew = parallel_episode(actions[:1], True)
    env = KiloTianshouEnv(flat_actions=True, **KWARGS)
    env.reset(seed=SEED)
    order = np.array([4, 2, 0, 1, 3])
    obs, rew, _, _, infos = env.step(actions[0][order], id=order)
    np.testing.assert_array_equal(obs, par_obs[1][order])
    np.testing.assert_array_equal(rew, par_rew[0][order])
    assert [i["env_id"] for i in infos] == order.tolist()


# ---------------------------------------------------------------------- Tianshou's machinery
def collect_one_episode(flat: bool):
    """One episode through Tianshou's ``Collector`` with random actions; returns the
    buffer and the collector's statistics."""
    env = KiloTianshouEnv(flat_actions=flat, **KWARGS)
    env.action_space[0].seed(0)  # one space object for all slots
    buffer = VectorReplayBuffer(N * (CYCLES + 5), buffer_num=len(env))
    policy = MARLRandomDiscreteMaskedOffPolicyAlgorithm(env.action_space[0])
    collector = Collector(policy, env, buffer)
    collector.reset(gym_reset_kwargs={"seed": SEED})
    stats = collector.collect(n_episode=N, random=True)
    return buffer, stats


@pytest.mark.parametrize("flat", [False, True])
def test_tianshou_collector_keeps_every_robot_s_own_transitions(flat):
    """Each robot's sub-buffer of the collector replays, action for action, the ParallelEnv's
    episode: its rewards sum to the robot's ParallelEnv sum and every next observation is the
    robot's own."""
    buffer, stats = collect_one_episode(flat)
    assert stats.n_collected_episodes == N and stats.n_collected_steps == N * CYCLES
    per_robot = [robot_transitions(buffer, i, CYCLES) for i in range(N)]
    actions = np.stack([b.act for b in per_robot], axis=1)  # (C, N [, 3])
    par_obs, par_rew = parallel_episode(actions, flat)
    for i, b in enumerate(per_robot):
        np.testing.assert_array_equal(b.obs, par_obs[:-1, i])
        np.testing.assert_array_equal(b.obs_next, par_obs[1:, i])
        np.testing.assert_array_equal(b.rew, par_rew[:, i])
        assert b.rew.sum() == pytest.approx(par_rew[:, i].sum(), rel=1e-12, abs=0)
        assert b.truncated.tolist() == [False] * (CYCLES - 1) + [True]
        assert not b.terminated.any()
    # the collector's episode returns are the robots' sums too
    assert sorted(stats.returns) == pytest.approx(sorted(par_rew.sum(0)), rel=1e-12, abs=0)


def test_dqn_targets_use_each_robot_s_own_rewards_and_next_observations():
    """Tianshou's DQN (3-step returns) on the collected buffer: every target of robot ``i``
    is ``r_i(t) + g r_i(t+1) + g^2 r_i(t+2) + g^3 max_a Q(o_i(t+3), a)``, from the
    ParallelEnv's rewards and observations of that robot."""
    torch.manual_seed(0)
    buffer, _ = collect_one_episode(True)
    env = KiloTianshouEnv(flat_actions=True, **KWARGS)
    net = Net(state_shape=env.observation_space[0].shape, action_shape=96, hidden_sizes=[16])
    policy = DiscreteQLearningPolicy(model=net, action_space=env.action_space[0])
    gamma, horizon = 0.9, 3
    dqn = DQN(policy=policy, optim=AdamOptimizerFactory(lr=1e-3), gamma=gamma,
              n_step_return_horizon=horizon, is_double=False)
    first = CYCLES - horizon  # the transitions whose 3 steps lie inside the episode
    per_robot = [robot_transitions(buffer, i, CYCLES) for i in range(N)]
    actions = np.stack([b.act for b in per_robot], axis=1)
    par_obs, par_rew = parallel_episode(actions, True)
    for i in range(N):
        indices = robot_indices(buffer, i, first)
        batch = dqn._preprocess_batch(buffer[indices], buffer, indices)
        with torch.no_grad():
            q_next = net(torch.as_tensor(par_obs[horizon:horizon + first, i]))[0]
        expected = (par_rew[0:first, i] + gamma * par_rew[1:first + 1, i]
                    + gamma**2 * par_rew[2:first + 2, i]
                    + gamma**3 * q_next.max(-1).values.numpy())
        np.testing.assert_allclose(batch.returns.numpy().ravel(), expected, rtol=1e-5)
    with policy_within_training_step(policy):  # and it learns from them
        stats = dqn.update(buffer=buffer, sample_size=32)
    assert np.isfinite(stats.loss)


def test_tianshou_pettingzoo_env_over_the_aec_env_misattributes_by_construction():
    """Why the adapter exists (module docstring of ``kilo_env.tianshou_env``): Tianshou's own
    ``PettingZooEnv`` over ``kilo_env.env()`` pays robots 0..N-2 nothing in their
    transitions, the last robot its own reward, and every next observation is another
    robot's. If Tianshou changes this, revisit the docs."""
    actions = fixed_actions(True)
    _, par_rew = parallel_episode(actions, True)
    ts = PettingZooEnv(kilo_env.env(flat_actions=True, **KWARGS))
    obs, _ = ts.reset(seed=SEED)
    sums, turns, own_next, done = np.zeros(N), [0] * N, 0, False
    while not done:
        i = ts.agent_idx[obs["agent_id"]]
        nxt, rew, term, trunc, _ = ts.step(int(actions[turns[i], i]))
        turns[i] += 1
        sums[i] += rew[i]  # what Tianshou's multi-agent policy gives robot i
        own_next += nxt["agent_id"] == obs["agent_id"]
        obs, done = nxt, term or trunc
    assert turns == [CYCLES] * N and own_next == 0
    np.testing.assert_array_equal(sums[:-1], 0.0)
    assert sums[-1] == pytest.approx(par_rew[:, -1].sum(), rel=1e-12, abs=0)


# ---------------------------------------------------------------------- bad input
def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="n_robots"):
        KiloTianshouEnv(n_robots=0)
    with pytest.raises(ValueError, match="not both"):
        KiloTianshouEnv(kilo_env.parallel_env(n_robots=3), n_robots=3)
    with pytest.raises(ValueError, match="ParallelEnv"):
        KiloTianshouEnv(kilo_env.env(n_robots=3))
    env = KiloTianshouEnv(flat_actions=True, n_robots=3, max_cycles=2)
    with pytest.raises(ValueError, match="every slot at once.*n_episode a multiple of 3"):
        env.reset(env_id=[0, 1])
    with pytest.raises(ValueError, match="seed and options"):
        env.reset(sead=0)
    with pytest.raises(ValueError, match="one seed"):
        env.seed([1, 2, 3])
    with pytest.raises(ValueError, match="seed must be an integer"):
        env.seed(1.5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, dtype=np.int64))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="every slot at once"):
        env.step(np.zeros(2, dtype=np.int64), id=[0, 2])
    with pytest.raises(ValueError, match="in 0..2"):
        env.step(np.zeros(3, dtype=np.int64), id=[0, 1, 3])
    with pytest.raises(ValueError, match="3 slot.*2 action"):
        env.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match="must be an integer in 0..95"):
        env.step(np.array([0, 96, 0]))
    for _ in range(2):
        env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(np.zeros(3, dtype=np.int64))
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()
