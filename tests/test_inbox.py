"""The inbox (kilo_env.inbox): a robot averages what it heard over its whole update window,
at most MAX_SENDERS senders, the same on both backends."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env import inbox
from kilo_env.actions import Update
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.firmware.contract import NB_CAP
from kilo_env.inbox import MAX_SENDERS


def _merge_both(box, recv, send, u, est):
    """The merge by the numpy reference and by the kernel (on copies)."""
    ref = inbox.merge_numpy(box, recv, send, u, est)
    k = inbox.Inbox(*(a.copy() for a in box))
    # the kernel reads messages as links: message e < L is lj[e] -> li[e]; none after
    li, lj = np.asarray(recv, np.int64), np.asarray(send, np.int64)
    got = np.concatenate([np.ones(len(li), bool), np.zeros(len(li), bool)])
    inbox.merge_kernel(li, lj, np.concatenate([u, u]), got, est, *k)
    return ref, k


def test_the_firmware_table_and_the_simulator_share_one_limit():
    assert NB_CAP == MAX_SENDERS == 12


def test_a_hand_counted_window_keeps_the_first_senders_and_their_latest_values():
    box = inbox.empty_inbox(1, 20)
    est = np.arange(20, dtype=float)[None, :] * 10.0
    # step 1: robot 0 hears robots 1..3, arriving 3, 1, 2
    ref, k = _merge_both(box, np.zeros(3, np.int64), np.array([1, 2, 3]),
                         np.array([0.5, 0.9, 0.1]), est)
    for b in (ref, k):
        assert b.count[0, 0] == 3
        assert list(b.sender[0, 0, :3]) == [3, 1, 2]
        assert b.total[0, 0] == 60.0
    # step 2: robot 2 again with a new value, and 14 new senders: only 9 places are left
    est2 = est.copy()
    est2[0, 2] = 500.0
    senders = np.array([2, *range(4, 18)])
    u = np.linspace(0.9, 0.05, len(senders))  # the later senders arrive first
    ref2, k2 = _merge_both(ref, np.zeros(len(senders), np.int64), senders, u, est2)
    for b in (ref2, k2):
        assert b.count[0, 0] == MAX_SENDERS
        listed = list(b.sender[0, 0])
        assert listed[:3] == [3, 1, 2]  # the earlier window keeps its places
        assert sorted(listed[3:]) == list(range(9, 18))  # the 9 earliest of this step
        assert b.value[0, 0, 2] == 500.0  # a listed sender's latest value
        assert b.total[0, 0] == pytest.approx(30 + 10 + 500 + sum(10.0 * s for s in range(9, 18)))
    for a, c in zip(ref2, k2, strict=True):
        np.testing.assert_array_equal(a, c)


def test_numpy_and_the_kernel_agree_on_random_windows():
    rng = np.random.default_rng(0)
    m, n = 3, 30
    box = inbox.empty_inbox(m, n)
    for _ in range(6):
        n_msg = 400
        b = rng.integers(0, m, n_msg)
        r = rng.integers(0, n, n_msg)
        s = (r + 1 + rng.integers(0, n - 1, n_msg)) % n
        pair = np.unique((b * n + r) * n + s)  # one message per (receiver, sender) per step
        b, rem = pair // (n * n), pair % (n * n)
        recv, send = b * n + rem // n, b * n + rem % n
        u = rng.random(len(recv))
        est = rng.random((m, n)) * 1000
        ref, k = _merge_both(box, recv, send, u, est)
        for a, c in zip(ref, k, strict=True):
            np.testing.assert_array_equal(a, c)
        used = rng.random((m, n)) < 0.3
        inbox.clear_numpy(ref, used)
        box = ref


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_holding_robot_averages_everything_heard_since_its_last_update(backend):
    sim = SwarmSim(SwarmConfig(n_robots=3, p_success=1.0, light_noise=0.0), backend=backend)
    sim.reset(seed=0)
    sim.pos[0] = [[0.0, 0.0], [0.05, 0.0], [-0.05, 0.0]]  # 1 and 2 hear 0 only; 0 hears both
    sim._sense_messages()
    stop = np.zeros((1, 3, 3), np.int64)

    def step(rule_0, signal=0):
        a = stop.copy()
        a[0, :, 1] = Update.SAMPLE_RESTART  # the others track their own light
        a[0, 0, 1] = rule_0
        sim.step(a)

    step(Update.SAMPLE_RESTART)
    assert sim.inbox.count[0, 0] == 2
    step(Update.HOLD)
    step(Update.HOLD)
    assert sim.inbox.count[0, 0] == 2  # distinct senders, not messages
    want = sim.estimate[0, 1:].sum()  # their latest broadcasts
    assert sim.inbox.total[0, 0] == pytest.approx(want)
    z, s = sim.estimate[0, 0], sim.light[0, 0]
    step(Update.EQ1)
    alpha = sim.config.alpha
    assert sim.estimate[0, 0] == pytest.approx(alpha * z + (1 - alpha) * (s + want) / 3)
    # the update emptied the window; the step's own messages start the next one
    assert sim.inbox.count[0, 0] == 2


def test_both_backends_step_the_same_inboxes():
    runs = []
    for backend in ("numpy", "numba"):
        sim = SwarmSim(SwarmConfig(n_robots=40), n_swarms=2, backend=backend)
        sim.reset(seed=4)
        rng = np.random.default_rng(1)
        for _ in range(15):
            a = rng.integers(0, sim.action_nvec, size=(2, 40, 3))
            sim.step(a)
        sim.reset(seed=None, swarms=[1])
        sim.step(rng.integers(0, sim.action_nvec, size=(2, 40, 3)))
        runs.append((sim.estimate.copy(), *(p.copy() for p in sim.inbox)))
    for a, c in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, c)
    assert runs[0][1].max() <= MAX_SENDERS


def test_max_senders_is_a_setting_and_the_export_refuses_another_table():
    import kilo_env
    from kilo_env.firmware.contract import Contract

    sim = SwarmSim(SwarmConfig(n_robots=40, max_senders=39), backend="numpy")
    sim.reset(seed=0)
    assert sim.inbox.sender.shape == (1, 40, 39)
    np.testing.assert_array_equal(sim.inbox.count, sim.heard_count)  # nobody left out
    assert SwarmConfig().max_senders == MAX_SENDERS
    with pytest.raises(ValueError, match="max_senders"):
        SwarmConfig(max_senders=0)
    with pytest.raises(ValueError, match="max_senders=12"):
        Contract.for_env(kilo_env.parallel_env(n_robots=5, max_senders=20))
