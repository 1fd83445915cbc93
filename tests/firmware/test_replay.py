"""Recorded env trajectories through the host build of the firmware's C."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.baselines.paper import PaperController
from kilo_env.firmware.export import export_paper
from kilo_env.firmware.replay import record, replay_paper, replay_ppo
from tests.firmware.conftest import N_ROBOTS, SEEDS, STEPS, need_host

FLOAT_AGREEMENT = 0.93


def test_paper_controller_matches_action_for_action(paper_project, paper_recording):
    need_host()
    agreement, _, _ = replay_paper(paper_project, paper_recording)
    assert agreement.robot_steps == len(SEEDS) * STEPS * N_ROBOTS == 24_000
    assert agreement.c_vs_ref == agreement.robot_steps
    # the replay reached every phase: walks, samples, consensus rules and phototaxis moves
    ref = agreement.ref
    assert set(np.unique(ref[..., 1])) >= {0, 1, 2, 3, 4}
    assert set(np.unique(ref[..., 2])) == {0, 1, 2}


@pytest.mark.parametrize("overrides", [{"distance_rule": "last", "weights": "firmware"},
                                       {"dispersion_only": True}])
def test_paper_variants(tmp_path, env, overrides):
    need_host()
    project = export_paper(tmp_path / "p", env=env, **overrides)
    rec = record(env, PaperController.for_env(env, **overrides), (7,), 200)
    agreement, _, _ = replay_paper(project, rec)
    assert agreement.c_vs_ref == agreement.robot_steps


def test_learned_policy_matches_integer_reference_and_float(ppo_project):
    need_host()
    import kilo_env

    env = kilo_env.parallel_env(n_robots=N_ROBOTS, max_cycles=STEPS, field="radial")
    rec = record(env, ppo_project.ppo_policy, SEEDS, STEPS)
    agreement, _ = replay_ppo(ppo_project, rec)
    assert agreement.c_vs_ref == agreement.robot_steps == 24_000
    np.testing.assert_array_equal(agreement.float, rec.actions)
    assert agreement.ref_vs_float >= FLOAT_AGREEMENT, agreement.per_part()


def test_learned_policy_with_an_absolute_clock(tmp_path):
    need_host()
    import kilo_env
    from kilo_env.firmware.export import export_ppo
    from tests.firmware.conftest import _random_run

    run = _random_run(tmp_path / "run", clock="absolute")
    env = kilo_env.parallel_env(n_robots=10, max_cycles=400, field="radial")
    project = export_ppo(tmp_path / "fw", run, env=env)
    rec = record(env, project.ppo_policy, (3,), 400)  # past clock_horizon_s = 300 s
    agreement, _ = replay_ppo(project, rec)
    assert agreement.c_vs_ref == agreement.robot_steps
    assert agreement.ref_vs_float >= FLOAT_AGREEMENT, agreement.per_part()
