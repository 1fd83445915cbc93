"""Recorded env trajectories through the host build of the firmware's C."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.baselines.paper import PaperController
from kilo_env.firmware.build import run_host_replay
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


@pytest.mark.parametrize("variant", ["firmware", "text"])
def test_paper_at_another_control_step(tmp_path, variant):
    """dt_s = 0.3: CBPT's durations become other step counts (text: 3-step decisions, a
    random turn after 9 of them), the credit and sampling time other ms sums."""
    need_host()
    import kilo_env

    env = kilo_env.parallel_env(n_robots=N_ROBOTS, max_cycles=900, dt_s=0.3)  # 270 s
    project = export_paper(tmp_path / "p", env=env, variant=variant)
    assert project.constants["DT_MS"] == 300
    rec = record(env, PaperController.for_env(env, variant=variant), (3,), 900)
    agreement, _, _ = replay_paper(project, rec)
    assert agreement.c_vs_ref == agreement.robot_steps == 36_000
    assert _phototaxis_decisions(agreement)[1] > 0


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


def test_a_sampling_relative_policy_matches_with_the_same_uniforms(tmp_path):
    """The recipe's kind of export: motion sampled, relative levels. The C, its integer
    reference and the float policy draw the motion with the same uniforms."""
    need_host()
    import kilo_env
    from kilo_env.firmware.export import export_ppo
    from kilo_env.training.policy import PPOPolicy
    from tests.firmware.conftest import _random_run

    run = _random_run(tmp_path / "run", clock="absolute", levels="relative",
                      deploy_sampling="motion")
    env = kilo_env.parallel_env(n_robots=N_ROBOTS, max_cycles=STEPS, field="radial")
    project = export_ppo(tmp_path / "fw", run, env=env)
    assert project.qnet.sampled == (True, False, False) and project.qnet.relative
    rec = record(env, PPOPolicy.for_env(run, env), SEEDS, 150)  # as deployed: sampled
    agreement, _ = replay_ppo(project, rec)
    assert agreement.c_vs_ref == agreement.robot_steps == 12_000
    assert agreement.ref_vs_float >= FLOAT_AGREEMENT, agreement.per_part()
    motions = np.bincount(agreement.c[..., 0].ravel(), minlength=4)
    assert (motions > 0).all()  # a sampled walk: every motion occurs
    other, _ = replay_ppo(project, rec, seed=1)  # other uniforms, other motions
    assert (other.c[..., 0] != agreement.c[..., 0]).any()
    np.testing.assert_array_equal(other.c[..., 1:], agreement.c[..., 1:])


def _tie_trajectory(project, variant_seed: int, steps: int):
    """One robot's integer observations built step by step against ``PaperController`` so
    that the comparisons land on the C's integer thresholds: a neighbour exactly
    ``THRESHOLD_MM`` away, and at CBPT's decisions an error exactly at the stop band (or one
    below), a light change of exactly ``CHANGE_T`` (or one more), an error rise of exactly
    ``RISE_Q`` (or one either side). ``(q (T, 1, D), u (T, 1, 3), actions, ties)``."""
    from kilo_env.baselines.paper import Phase
    from kilo_env.firmware.contract import QuantisedDraws

    contract, c = project.contract, project.constants
    lay = contract.layout
    own, nbo = lay.own_offsets, lay.neighbour_offsets
    rng = np.random.default_rng(variant_seed)
    ctl = PaperController(project.replay_params, lay)
    ctl.reset(variant_seed, 1)
    ctl.rng = draws = QuantisedDraws(ctl.rng)
    light, zq, prev = 600, 400 * 32, 600
    rows, acts, ties = [], [], 0
    for t in range(steps):
        cb = ctl.cbpt
        deciding = (ctl.phase[0] == Phase.PHOTOTAXIS and not cb.fresh[0]
                    and cb.a_left[0] <= 0 and cb.b_left[0] <= 0)
        if deciding:
            s_last, e_last = int(round(cb.s_last[0])), int(round(cb.e_last[0] * 32))
            kind = rng.integers(4)
            if kind == 0:  # on the stop band's edge
                light = s_last
                zq = 32 * light - int(c["STOP_BAND_Q"]) + int(rng.integers(0, 2))
            elif kind == 1:  # the light changed by exactly the threshold, or one more
                light = s_last + (1 if s_last < 600 else -1) * (c["CHANGE_T"]
                                                               + int(rng.integers(0, 2)))
            else:  # a change with an error rise on the tolerance (or a fall)
                light = s_last + (1 if s_last < 600 else -1) * (c["CHANGE_T"] + 1)
                rise = c["RISE_Q"] + int(rng.integers(-1, 2)) if kind == 2 else -400
                e = max(e_last + rise, c["STOP_BAND_Q"] + 1)
                zq = 32 * light - e
                ties += kind == 2 and e == e_last + c["RISE_Q"]
            zq = int(np.clip(zq, 0, 32736))
        q = np.zeros(lay.size, dtype=np.int64)
        q[own["light"]], q[own["light_change"]], q[own["estimate"]] = light, light - prev, zq
        q[own["heard"]] = 1
        base = lay.own_size  # one sharing neighbour, exactly at the dispersion threshold
        q[base + nbo["present"]] = 1
        q[base + nbo["distance"]] = c["THRESHOLD_MM"] if t else c["THRESHOLD_MM"] - 1
        q[base + nbo["estimate"]] = zq
        q[base + nbo["signal"] + 2] = 1
        acts.append(ctl.act(contract.from_robot(q[None, :]))[0])
        rows.append(q)
        prev = light
    q = np.stack(rows)[:, None, :].astype(np.int16)
    return q, np.stack(draws.log), np.stack(acts)[:, None, :], ties


@pytest.mark.parametrize("variant", ["firmware", "text"])
def test_paper_integer_ties(tmp_path, env, variant):
    """Exact ties on every integer threshold of CBPT and the distance rule: the C takes the
    Python controller's action on each."""
    need_host()
    project = export_paper(tmp_path / "p", env=env, variant=variant, consensus_iterations=2)
    q, u, ref, ties = _tie_trajectory(project, 11, 600)
    assert ties >= 20
    np.testing.assert_array_equal(run_host_replay(project.out, q, u), ref)
    assert set(np.unique(ref[:, 0, 0])) >= {0, 1, 3}  # stops, forward, turns right
