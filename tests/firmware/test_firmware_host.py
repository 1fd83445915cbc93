"""The whole firmware (main.c with the host shim) on a scripted world, against its Python
twin and the paper's controller."""

from __future__ import annotations

import numpy as np

from kilo_env.baselines.paper import PaperController
from kilo_env.firmware.build import run_firmware_host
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


def test_firmware_builds_the_contract_observation(paper_project):
    need_host()
    rng = np.random.default_rng(0)
    steps = _script(rng, 400)
    trace = run_firmware_host(paper_project.out, script_text(7, 480, steps))
    assert len(trace) == len(steps)
    twin = RobotTwin(paper_project.contract, _weights(paper_project))
    twin.start(480)
    ctl = PaperController(paper_project.replay_params, paper_project.contract.layout)
    ctl.reset(0, 1)
    ctl.rng = _Fixed()
    updates = set()
    for st, (light, msgs) in zip(trace, steps, strict=True):
        np.testing.assert_array_equal(st["obs"], twin.observe(light, msgs))
        assert st["estimate_q"] == twin.estimate_q
        ctl.rng.u = (st["u"] / 65536.0)[None, :]
        act = ctl.act(paper_project.contract.from_robot(st["obs"][None, :]))[0]
        np.testing.assert_array_equal(st["action"], act)
        twin.act(st["action"])
        updates.add(int(act[1]))
    assert updates >= {1, 2, 3, 4}  # restart, sample mean, Eq. 1, neighbours: all phases
