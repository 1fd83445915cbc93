"""The ATmega328P build: sizes, stack use, and simavr runs against the host build. Needs the
AVR toolchain and simavr (the tests fail, naming the Debian packages, without them)."""

from __future__ import annotations

import numpy as np

import kilo_env
from kilo_env.firmware.build import (
    FLASH_FREE,
    KILOLIB_BLANK_TEXT,
    RAM_BUDGET,
    run_host_replay,
    run_simavr,
    sizes,
    stack_usage,
    worst_stack,
)
from kilo_env.firmware.replay import record
from tests.firmware.conftest import need, need_avr, need_host


def test_paper_fits(paper_project):
    need_avr()
    s = sizes(paper_project.out)
    assert s.own_text <= FLASH_FREE - KILOLIB_BLANK_TEXT
    assert s.robot_ram <= RAM_BUDGET
    frames = stack_usage(paper_project.out)
    assert frames["ke_ctl_act"] > 0 and "ke_build_obs" in frames
    depth, chain = worst_stack(paper_project.out)
    assert chain[0] == "main" and 0 < depth < 256


def test_ppo_fits(ppo_project):
    need_avr()
    s = sizes(ppo_project.out)
    assert s.own_text <= FLASH_FREE - KILOLIB_BLANK_TEXT
    assert s.robot_ram <= RAM_BUDGET
    depth, _ = worst_stack(ppo_project.out)
    assert 0 < depth < 512


def test_simavr_paper_gives_the_host_outputs(paper_project, paper_recording):
    need_host()
    need_avr()
    need("simavr")
    from kilo_env.firmware.replay import replay_paper

    _, q, u = replay_paper(paper_project, paper_recording)
    q, u = q[0, :40, :3], u[0, :40, :3]
    run = run_simavr(paper_project.out, q, u)
    np.testing.assert_array_equal(run.actions, run_host_replay(paper_project.out, q, u))
    assert 0 < run.stack_bytes < 1024 and run.worst_ms < 50


def test_simavr_paper_phototaxis_gives_the_host_outputs(tmp_path, env):
    """CBPT on the ATmega328P: a quick export (2 iterations, a 34 mm threshold) so that two
    robots spend most of a 60-step window (what fits in flash) in phototaxis."""
    need_host()
    need_avr()
    need("simavr")
    from kilo_env.baselines.paper import PaperController
    from kilo_env.firmware.export import export_paper
    from kilo_env.firmware.replay import replay_paper

    quick = {"consensus_iterations": 2, "threshold_mm": 34.0}
    project = export_paper(tmp_path / "quick", env=env, **quick)
    rec = record(env, PaperController.for_env(env, **quick), (7,), 60)
    agreement, q, u = replay_paper(project, rec)
    ref = agreement.ref[0]
    moves = ((ref[..., 2] == 2) & (ref[..., 0] != 0)).sum(axis=0)  # sharing and moving
    pick = np.argsort(-moves, kind="stable")[:2]
    assert moves[pick].min() >= 30
    sharing = ref[:, pick, 2] == 2
    assert set(np.unique(ref[:, pick, 0][sharing])) == {0, 1, 2, 3}  # CBPT: every motion
    run = run_simavr(project.out, q[0][:, pick], u[0][:, pick])
    np.testing.assert_array_equal(run.actions, ref[:, pick])
    np.testing.assert_array_equal(run.actions, agreement.c[0][:, pick])


def test_simavr_ppo_gives_the_host_outputs(ppo_project):
    need_host()
    need_avr()
    need("simavr")
    env = kilo_env.parallel_env(n_robots=4, max_cycles=20, field="radial")
    rec = record(env, ppo_project.ppo_policy, (5,), 6)
    q = ppo_project.contract.robot_trajectory(rec.obs[0])[:, :2]
    run = run_simavr(ppo_project.out, q)
    host = run_host_replay(ppo_project.out, q)
    np.testing.assert_array_equal(run.actions, host)
    np.testing.assert_array_equal(host.reshape(-1, 3), ppo_project.qnet.act(q.reshape(-1, 75)))
    assert run.worst_ms < 1000  # one control step


def test_robot_build_rule_links_a_kilolib_archive(tmp_path, paper_project):
    """`make KILOLIB=path` with a stand-in kilolib (the shim's header and its empty
    stand-ins archived as build/kilolib.a): the robot rule compiles, links and makes a hex."""
    import shutil
    import subprocess

    need_avr()
    need("avr-ar", "avr-objcopy")
    lib = tmp_path / "kilolib"
    (lib / "build").mkdir(parents=True)
    shutil.copyfile(paper_project.out / "shim" / "kilolib.h", lib / "kilolib.h")
    obj = lib / "build" / "kilolib.o"
    subprocess.run(["avr-gcc", "-mmcu=atmega328p", "-Os", "-c", "-I", str(lib), "-o", str(obj),
                    str(paper_project.out / "shim" / "kilolib_avr.c")], check=True)
    subprocess.run(["avr-ar", "rcs", str(lib / "build" / "kilolib.a"), str(obj)], check=True)
    out = make_robot(paper_project.out, lib)
    assert (paper_project.out / "build" / "kilo_env.hex").is_file(), out


def make_robot(project, kilolib):
    from kilo_env.firmware.build import make

    return make(project, "hex", f"KILOLIB={kilolib}")
