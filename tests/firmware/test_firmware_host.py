"""The whole firmware (main.c with the host shim) on a scripted world, against its Python
twin, the paper's controller and the env's inbox and update rules."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env import estimates, inbox
from kilo_env.baselines.paper import PaperController
from kilo_env.firmware.build import run_firmware_host
from kilo_env.firmware.export import export_paper
from kilo_env.firmware.robot import Message, RobotTwin, script_text
from tests.firmware.conftest import need_host


class _Fixed:
    """A generator that returns the draws the firmware made."""

    u = None

    def random(self, size=None):
        return self.u


def _script(rng, steps):
    out, light = [], 500
    for t in range(steps):
        light = int(np.clip(light + rng.integers(-25, 26), 0, 1023))
        msgs = []
        for _ in range(int(rng.integers(0, 15))):  # up to 14: more than the 12 counted
            close = t < 40 and rng.random() < 0.3
            signal = int(rng.integers(0, 3)) if t < 40 else 2
            msgs.append(Message(int(rng.integers(1, 17)),
                                int(rng.integers(33, 60) if close else rng.integers(60, 200)),
                                int(rng.integers(0, 32737)), signal))
        out.append((light, msgs))
    return out


def _weights(project):
    text = (project.out / "ke_config.h").read_text()
    return tuple(int(text.split(f"#define KE_{n} ")[1].split()[0])
                 for n in ("W_ALPHA", "W_MEMORY", "W_NEIGHBOUR"))


@pytest.fixture(scope="module")
def text_project(tmp_path_factory, env):
    return export_paper(tmp_path_factory.mktemp("paper_text"), env=env, variant="text")


# the update rules each variant reaches on the script: the firmware's 20 back-to-back samples
# are one reading (no SAMPLE_MEAN) and it mixes then averages neighbours (no Eq. 1)
VARIANT_RULES = {"firmware": {0, 1, 4, 5}, "text": {0, 1, 2, 3, 4}}


@pytest.mark.parametrize("variant", ["firmware", "text"])
def test_firmware_builds_the_contract_observation(request, variant):
    need_host()
    project = request.getfixturevalue("paper_project" if variant == "firmware"
                                      else "text_project")
    assert project.paper_params.variant == variant
    rng = np.random.default_rng(0)
    steps = _script(rng, 400)
    trace = run_firmware_host(project.out, script_text(7, 480, steps))
    assert len(trace) == len(steps)
    twin = RobotTwin(project.contract, _weights(project))
    twin.start(480)
    ctl = PaperController(project.replay_params, project.contract.layout)
    ctl.reset(0, 1)
    ctl.rng = _Fixed()
    updates = set()
    for st, (light, msgs) in zip(trace, steps, strict=True):
        np.testing.assert_array_equal(st["obs"], twin.observe(light, msgs))
        assert st["estimate_q"] == twin.estimate_q
        assert st["inbox_n"] == len(twin.inbox)
        ctl.rng.u = (st["u"] / 65536.0)[None, :]
        act = ctl.act(project.contract.from_robot(st["obs"][None, :]))[0]
        np.testing.assert_array_equal(st["action"], act)
        twin.act(st["action"])
        updates.add(int(act[1]))
    assert updates == VARIANT_RULES[variant]  # every phase reached


def _distinct_script(rng, steps):
    """Like :func:`_script`, but every sender at most once a step (as in the env)."""
    out, light = [], 500
    for t in range(steps):
        light = int(np.clip(light + rng.integers(-25, 26), 0, 1023))
        uids = rng.choice(np.arange(1, 17), size=int(rng.integers(0, 15)), replace=False)
        msgs = []
        for uid in uids:  # up to 14 senders: more than the inbox's 12
            close = t < 40 and rng.random() < 0.3
            signal = int(rng.integers(0, 3)) if t < 40 else 2
            msgs.append(Message(int(uid),
                                int(rng.integers(33, 60) if close else rng.integers(60, 200)),
                                int(rng.integers(0, 32737)), signal))
        out.append((light, msgs))
    return out


@pytest.mark.parametrize("variant", ["firmware", "text"])
def test_the_estimate_averages_the_inbox_across_holds_like_the_env(request, env, variant):
    """The whole firmware on a scripted world against the env's own inbox
    (kilo_env.inbox.merge_numpy / clear_numpy) and update rules (kilo_env.estimates): the
    same senders every step (exactly) and the same estimate (to the fixed point's grain),
    with the rules the firmware's controller chose, HOLD steps included."""
    need_host()
    project = request.getfixturevalue("paper_project" if variant == "firmware"
                                      else "text_project")
    cfg = env.config.swarm
    steps = _distinct_script(np.random.default_rng(1), 400)
    trace = run_firmware_host(project.out, script_text(0, 480, steps))
    n = 17  # robot 0 hears the senders 1..16
    box = inbox.empty_inbox(1, n)
    z, count = np.full((1, 1), 480.0), np.ones((1, 1), dtype=np.int64)
    z_last = z.copy()  # the rules on the step's messages only (before the inbox)
    err, err_last, carried = [], [], 0
    for t, (st, (light, msgs)) in enumerate(zip(trace, steps, strict=True)):
        if t:  # the estimate before this step's update
            err.append(abs(st["estimate_q"] / 32 - z[0, 0]))
            err_last.append(abs(st["estimate_q"] / 32 - z_last[0, 0]))
        est = np.zeros((1, n))
        send = np.array([m.uid for m in msgs], dtype=np.int64)
        est[0, send] = [m.estimate_q / 32 for m in msgs]
        arrival = np.arange(len(msgs), dtype=np.float64)  # the script's order
        box = inbox.merge_numpy(box, np.zeros(len(msgs), np.int64), send, arrival, est)
        assert st["inbox_n"] == box.count[0, 0], t
        rule = np.full((1, 1), st["action"][1])
        s = np.full((1, 1), float(light))
        if rule[0, 0] not in (0, 1, 2) and box.count[0, 0] > min(len(msgs), 12):
            carried += 1  # an average over senders heard before a HOLD
        z, count = estimates.update_estimates(cfg, rule, z, s, box.count[:, :1],
                                              box.total[:, :1], count)
        step_n = np.full((1, 1), min(len(msgs), 12))
        step_sum = np.full((1, 1), sum(m.estimate_q / 32 for m in msgs[:12]))
        z_last, _ = estimates.update_estimates(cfg, rule, z_last, s, step_n, step_sum, count)
        used = np.zeros((1, n), dtype=bool)
        used[0, 0] = rule[0, 0] != 0  # every rule but HOLD ends the window
        inbox.clear_numpy(box, used)
    assert carried >= 10
    assert max(err) < 0.1, max(err)
    assert max(err_last) > 5  # the inbox is what makes them agree
