"""Recorded env trajectories through the host build of the firmware's C."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.baselines.paper import PaperController
from kilo_env.firmware.export import export_paper
from kilo_env.firmware.replay import record, replay_paper, replay_ppo
from tests.firmware.conftest import N_ROBOTS, SEEDS, STEPS, need_host

FLOAT_AGREEMENT = 0.93


def _phototaxis_decisions(agreement) -> dict[int, int]:
    """Motions of robots in phototaxis in the reference replay (a motion of a sharing robot
    that is not a walk: every FORWARD/LEFT/RIGHT while signalling 2), counted."""
    ref = agreement.ref
    moving = ref[..., 2] == 2
    return {m: int((moving & (ref[..., 0] == m)).sum()) for m in (1, 2, 3)}


def test_paper_controller_matches_action_for_action(paper_project, paper_recording):
    need_host()
    assert paper_project.paper_params.variant == "firmware"  # the default
    agreement, _, _ = replay_paper(paper_project, paper_recording)
    assert agreement.robot_steps == len(SEEDS) * STEPS * N_ROBOTS == 24_000
    assert agreement.c_vs_ref == agreement.robot_steps
    # the replay reached every phase: walks, samples, the firmware's mix then neighbours,
    # phototaxis moves and turns
    ref = agreement.ref
    assert set(np.unique(ref[..., 1])) == {0, 1, 4, 5}
    assert set(np.unique(ref[..., 2])) == {0, 1, 2}
    assert min(_phototaxis_decisions(agreement).values()) > 0


@pytest.mark.parametrize("overrides", [
    {"variant": "text"},
    {"variant": "text", "distance_rule": "last", "weights": "firmware"},
    {"dispersion_only": True},
    {"variant": "text", "dispersion_only": True},
    {"reentry_restarts": False, "phototaxis_pauses": False, "unchanged_resets": True},
])
def test_paper_variants(tmp_path, env, overrides):
    need_host()
    project = export_paper(tmp_path / "p", env=env, **overrides)
    full = overrides == {"variant": "text"}  # long enough for phototaxis
    rec = record(env, PaperController.for_env(env, **overrides), SEEDS if full else (7,),
                 STEPS if full else 200)
    agreement, _, _ = replay_paper(project, rec)
    assert agreement.c_vs_ref == agreement.robot_steps
    rules = set(np.unique(agreement.ref[..., 1]))
    if overrides.get("dispersion_only"):
        assert rules <= {0, 1}
    elif full:  # Eq. 1, the running mean of samples, CBPT's moves and turns
        assert rules == {0, 1, 2, 3, 4}
        assert min(_phototaxis_decisions(agreement).values()) > 0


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
