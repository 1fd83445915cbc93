"""Named evaluation suites (kilo_env.baselines.experiments.suites), fields as data, the
constant-level (memorising) controller, and ``--suite`` on the command lines."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest

import kilo_env
from kilo_env.actions import Motion, Update
from kilo_env.baselines import ConstantLevelController, make_policy, run_episode
from kilo_env.baselines.experiments import suites as S
from kilo_env.baselines.experiments.sweep import EpisodeTask, encode
from kilo_env.cli import main
from kilo_env.fields import (
    LIGHT_MAX,
    ImageField,
    LightModel,
    field_distribution,
    field_from_dict,
    field_to_dict,
    held_out_fields,
)
from tests.baselines.conftest import LAYOUT, build_obs

TINY = {"episodes": 1, "max_cycles": 100}
LEVELS = (200.0, 350.0, 500.0, 650.0, 800.0)


def _finals(result: S.SuiteResult) -> dict[str, list[dict[str, float]]]:
    return {name: ev.finals for name, ev in result.evaluations.items()}


# ------------------------------------------------------------------------- suites as data
def test_presets_are_named_versioned_and_describable():
    for name in S.SUITE_NAMES:
        s = S.suite(name)
        assert s.name == name and s.version >= 1 and s.robots == 40 and s.max_cycles == 1000
        assert 1 <= s.episodes <= 5
        text = s.describe()
        assert name in text and all(f.name in text and f.reason in text for f in s.fields)
        assert [f.index for f in s.fields] == list(range(len(s.fields)))
        json.dumps(s.to_dict())  # every field is data
    assert S.suite("paper").field_names == ("radial", "ramp")
    with pytest.raises(ValueError, match="paper, train, test"):
        S.suite("nope")
    assert S.parse_suite_names(["paper,test", "paper"]) == ["paper", "test"]


def test_test_suite_is_the_held_out_fields_outside_the_training_support():
    from tests.test_field_distributions import (
        test_held_out_fields_are_outside_the_training_support as claims,
    )

    claims()  # the fields module's own claims, checked on held_out_fields()
    test = S.suite("test")
    held = held_out_fields()
    assert len(test.fields) >= 8
    assert [f.name for f in test.fields] == [h.name for h in held]
    pts = np.random.default_rng(3).uniform(-0.5, 0.5, size=(200, 2))
    for f, h in zip(test.fields, held, strict=True):
        assert f.reason == h.reason
        built = f.build()
        assert type(built) is type(h.field)
        np.testing.assert_array_equal(built(pts), h.field(pts))
        assert built.z_gt() == h.field.z_gt() and built.variance() == h.field.variance()
    lo, hi = field_distribution("train").z_gt_range
    assert any(f.build().z_gt() < lo for f in test.fields)
    assert any(f.build().z_gt() > hi for f in test.fields)


def test_train_suite_is_fixed_and_in_distribution():
    train = S.suite("train")
    again = S._train()  # rebuilt from scratch: the same draws
    assert train.to_dict() == again.to_dict() and len(train.fields) >= 8
    dist = field_distribution("train")
    for f in train.fields:
        model = f.build()
        assert isinstance(model, LightModel)
        assert dist.z_gt_range[0] <= model.z_gt() <= dist.z_gt_range[1]
        assert {c.kind for c in model.components} <= {"cone", "ridge", "ramp", "gaussian"}


def test_fields_round_trip_as_data_and_nothing_else_is_built():
    for h in held_out_fields():
        data = field_to_dict(h.field)
        assert json.loads(json.dumps(data)) == data
        again = field_from_dict(json.loads(json.dumps(data)))
        assert again.z_gt() == h.field.z_gt()
    assert isinstance(field_from_dict(field_to_dict(held_out_fields()[-1].field)), ImageField)
    for bad in ({"type": "os:system"}, {"__dataclass__": "os:system", "fields": {}},
                {"type": "light_model", "components": [{"type": "subprocess"}]},
                {"type": "image", "image": [[1.0, 2.0], [3.0, 4.0]], "cls": "x"}, "radial"):
        with pytest.raises(ValueError):
            field_from_dict(bad)
    env = kilo_env.parallel_env(n_robots=5, max_cycles=3, field=S.suite("test").fields[0].spec)
    assert isinstance(env.config.swarm.field, LightModel)
    env.close()


def test_episode_tasks_carry_fields_as_plain_json():
    s = S.suite("test")
    f = s.fields[0]
    task = EpisodeTask("paper", s.env_kwargs(f), s.field_seed(0, f.index), 0)
    text = json.dumps(encode(task)["fields"]["env_kwargs"])
    assert "__" not in text and '"light_model"' in text


# ------------------------------------------------------------------------- seeds
def test_fixed_seeds_give_identical_results_on_any_worker_count():
    small = S.suite("test").with_overrides(fields=["ring", "image"], **TINY)
    a = S.run_suite("paper", small, seed=5, workers=1, progress=False)
    b = S.run_suite("paper", small, seed=5, workers=2, progress=False)
    assert _finals(a) == _finals(b)
    assert a.mean() == b.mean()
    c = S.run_suite("paper", small, seed=6, workers=1, progress=False)
    assert _finals(c) != _finals(a)


def test_episodes_are_seeded_independently_of_other_fields_and_policies(tmp_path):
    test = S.suite("test")
    seeds = {test.field_seed(0, f.index) for f in test.fields}
    assert len(seeds) == len(test.fields)  # every field its own seed
    assert test.field_seed(0, 0) != S.suite("paper").field_seed(0, 0)
    bumped = dataclasses.replace(test, version=test.version + 1)
    assert bumped.field_seed(0, 0) != test.field_seed(0, 0)  # a new version, new episodes
    alone = S.run_suite("paper", test.with_overrides(fields=["dark"], **TINY), seed=1,
                        progress=False)
    both = S.run_suites(["random", "paper"], [test.with_overrides(fields=["ring", "dark"],
                                                                   **TINY)],
                        seed=1, progress=False, cache_dir=tmp_path / "cache")
    assert _finals(both["test"]["paper"])["dark"] == _finals(alone)["dark"]
    # read back from the episode cache: the same numbers
    cached = S.run_suites(["paper"], [test.with_overrides(fields=["ring", "dark"], **TINY)],
                          seed=1, progress=False, cache_dir=tmp_path / "cache")
    assert _finals(cached["test"]["paper"]) == _finals(both["test"]["paper"])
    assert list((tmp_path / "cache").rglob("*.json"))


def test_tables_json_and_plot(tmp_path):
    small = S.suite("paper").with_overrides(**TINY)
    results = S.run_suites(["paper", S.PolicySpec("L500", "level", {"level": 500.0})],
                           [small], progress=False)["paper"]
    table = S.format_suite_tables(results)
    for word in ("E_A spatial", "E_A info", "giant", "in ROI", "radial", "ramp", "mean",
                 "L500"):
        assert word in table
    one = S.format_suite_table(results["paper"])
    assert "z_gt" in one and one.count("\n") >= 6
    json_path, png_path = S.write_suite_outputs(results, tmp_path)
    data = json.loads(json_path.read_text())
    assert data["suite"]["name"] == "paper" and set(data["policies"]) == {"paper", "L500"}
    mean = data["policies"]["paper"]["mean"]
    assert mean["spatial_accuracy_error_norm"] == results["paper"].score()
    assert set(data["policies"]["L500"]["fields"]) == {"radial", "ramp"}
    assert png_path.stat().st_size > 5000
    assert not list(tmp_path.glob("*.tmp*"))


# ------------------------------------------------------------------------- memorisation
def test_constant_level_controller_samples_once_at_its_level_then_holds():
    pol = ConstantLevelController(level=500.0, tolerance=20.0, layout=LAYOUT)
    pol.reset(0, 3)
    act = pol.act(build_obs([{"light": 510.0}, {"light": 700.0}, {"light": 470.0}]))
    assert act[:, 1].tolist() == [Update.SAMPLE_RESTART, Update.HOLD, Update.HOLD]
    assert act[0, 0] == Motion.STOP and act[1, 0] != Motion.STOP and act[2, 0] != Motion.STOP
    act = pol.act(build_obs([{"light": 100.0}, {"light": 495.0}, {"light": 900.0}]))
    assert act[:, 1].tolist() == [Update.HOLD, Update.SAMPLE_RESTART, Update.HOLD]
    assert act[0, 0] == Motion.STOP and act[1, 0] == Motion.STOP
    assert np.all(act[:, 2] == 0)
    with pytest.raises(ValueError, match="level"):
        ConstantLevelController(level=float("nan"))
    env = kilo_env.parallel_env(n_robots=20, max_cycles=300)
    run_episode(env, make_policy("level", env=env, level=400.0), seed=0)
    held = env.estimates[np.abs(env.estimates - 400.0) <= 25.0 + 1e-9]
    assert len(held) >= 10  # most robots found the level and memorised it
    assert np.all(env.estimates >= 0) and np.all(env.estimates <= LIGHT_MAX)


def test_test_suite_defeats_memorising_a_level():
    """For every single level L, memorising L scores far worse on ``test`` than the paper's
    controller (full 1000-step episodes, 1 per field)."""
    test = S.suite("test").with_overrides(episodes=1)
    policies = [S.PolicySpec("paper", "paper")] + [
        S.PolicySpec(f"level({L:g})", "level", {"level": L}) for L in LEVELS]
    results = S.run_suites(policies, [test], seed=0, workers=2, progress=False)["test"]
    paper = results["paper"].score()
    scores = {label: r.score() for label, r in results.items()}
    print(scores)
    assert paper < 1.0
    for L in LEVELS:
        assert scores[f"level({L:g})"] >= 1.5 * paper, scores


# ------------------------------------------------------------------------- command lines
def test_cli_evaluate_suite_writes_json_png_and_prints_the_table(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["evaluate", "--suite", "paper", "--policy", "random", "--episodes", "1",
                 "--max-cycles", "20", "--workers", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "suite paper v1" in text and "E_A spatial" in text and "radial" in text
    data = json.loads((out / "suite_paper.json").read_text())
    assert data["suite"]["episodes"] == 1 and data["suite"]["max_cycles"] == 20
    assert list(data["policies"]) == ["random"]
    assert (out / "suite_paper.png").stat().st_size > 5000
    assert not (out / ".episodes").exists()  # the default cache is removed after success


def test_cli_compare_suite(tmp_path, capsys):
    from kilo_env.training.cli import add_compare_arguments, run_compare

    out = tmp_path / "cmp"
    args = add_compare_arguments(argparse.ArgumentParser()).parse_args(
        ["--suite", "paper", "--episodes", "1", "--max-cycles", "20", "--workers", "1",
         "--out", str(out), "--no-progress"])
    assert run_compare(args) == 0
    text = capsys.readouterr().out
    for word in ("paper", "individual(t_sw=80)", "diffusion", "random", "E_A spatial",
                 "giant"):
        assert word in text
    data = json.loads((out / "suite_paper.json").read_text())
    assert set(data["policies"]) == {"paper", "paper(text)", "individual(t_sw=80)",
                                     "diffusion", "random"}
    assert (out / "suite_paper.png").stat().st_size > 5000


def test_cli_bad_suite_name_lists_the_suites(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        main(["evaluate", "--suite", "nope", "--policy", "random", "--out", str(tmp_path)])
    assert err.value.code == 2
    assert "unknown suite 'nope'" in capsys.readouterr().err
    from kilo_env.training.cli import add_compare_arguments, run_compare

    args = add_compare_arguments(argparse.ArgumentParser()).parse_args(
        ["--suite", "paper,nope", "--out", str(tmp_path), "--no-progress"])
    assert run_compare(args) == 2
    assert "paper, train, test" in capsys.readouterr().err
