"""The warm start: a tiny real run on random fields imitates the paper's controller first."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kilo_env.training.config import TrainConfig
from kilo_env.training.envs import make_stage_env
from kilo_env.training.imitation import collect
from kilo_env.training.train import IMITATION_FILE, train
from tests.training.conftest import tiny_config


def test_tiny_run_on_random_fields_with_a_warm_start(tmp_path):
    config = tiny_config(env={"field": "random", "reward": "local"}, clock="absolute",
                         warm_start={"rounds": 1, "epochs": 3, "max_cycles": 30,
                                     "n_robots": 10})
    train(config, tmp_path, progress=False)
    report = json.loads((tmp_path / IMITATION_FILE).read_text())
    assert report["teacher"] == "paper" and report["samples"] == 30 * 20
    assert len(report["accuracy"]) == 3
    assert report["policy_loss"][-1] < report["policy_loss"][0]  # it learns the teacher
    assert TrainConfig.load(tmp_path / "config.json").warm_start == config.warm_start


def test_collect_records_the_teachers_actions_on_the_policys_view():
    from kilo_env.baselines import make_policy
    from kilo_env.vec_env import KiloVecEnv

    config = tiny_config(env={"field": "random", "reward": "local"}, clock="absolute")
    env = make_stage_env(config, 1, seed=3)
    data = collect(env, "paper", rounds=1, seed=4)
    assert data.obs.shape == (8, 20, 75) and data.actions.shape == (8, 20, 3)
    assert data.dones[-1].all() and not data.dones[:-1].any()
    # the same teacher on the same seeded env picks the same actions
    base = KiloVecEnv(n_swarms=2, n_robots=10, max_cycles=8, field="random", reward="local")
    base.seed(4)
    raw = base.reset()
    teacher = make_policy("paper", env=_View(base))
    teacher.reset(int(np.random.SeedSequence([4, 0]).generate_state(1)[0]), 20)
    assert np.array_equal(teacher.act(raw), data.actions[0])


def test_teacher_kwargs_pick_the_teachers_variant():
    from kilo_env.baselines import make_policy
    from kilo_env.vec_env import KiloVecEnv

    config = tiny_config(env={"field": "random", "reward": "local"}, clock="absolute")
    env = make_stage_env(config, 1, seed=3)
    data = collect(env, "paper", rounds=1, seed=4, teacher_kwargs={"variant": "text"})
    base = KiloVecEnv(n_swarms=2, n_robots=10, max_cycles=8, field="random", reward="local")
    base.seed(4)
    raw = base.reset()
    for variant in ("text", "firmware"):
        teacher = make_policy("paper", env=_View(base), variant=variant)
        teacher.reset(int(np.random.SeedSequence([4, 0]).generate_state(1)[0]), 20)
        same = np.array_equal(teacher.act(raw), data.actions[0])
        assert same == (variant == "text")  # the variants differ in the first step's rules


class _View:
    def __init__(self, base):
        self.layout, self.config, self.horizon_s = base.layout, base.config, base.horizon_s


def test_dagger_rounds_add_the_students_states_labelled_by_the_teacher(tmp_path):
    config = tiny_config(env={"field": "random", "reward": "local"}, clock="absolute",
                         warm_start={"rounds": 1, "epochs": 2, "max_cycles": 30,
                                     "n_robots": 10, "dagger_rounds": 2, "dagger_epochs": 1})
    train(config, tmp_path, progress=False)
    report = json.loads((tmp_path / IMITATION_FILE).read_text())
    assert report["samples"] == 3 * 30 * 20  # the teacher's episode and two of the student's
    assert len(report["accuracy"]) == 2 + 2 * 1
    assert report["dagger_rounds"] == 2


def test_a_student_drives_the_env_while_the_teacher_labels():
    from kilo_env.actions import Motion

    config = tiny_config(env={"field": "random", "reward": "local"}, clock="absolute")
    env = make_stage_env(config, 1, seed=3)
    teacher_only = collect(env, "paper", rounds=1, seed=4)
    stops = collect(env, "paper", rounds=1, seed=4,
                    student=lambda view: np.zeros((len(view), 3), dtype=np.int64))
    layout = env.venv.venv.base.layout
    first = layout.own_offsets["last_motion"]
    last_motion = stops.obs[1:, :, first:first + 4].argmax(axis=-1)
    assert (last_motion == Motion.STOP).all()  # the env did what the student said
    assert (stops.actions[:, :, 0] != Motion.STOP).any()  # the labels are the teacher's
    assert np.array_equal(stops.obs[0], teacher_only.obs[0])
    assert not np.array_equal(stops.obs, teacher_only.obs)


@pytest.mark.parametrize("bad, match", [
    ({"teacher": "ppo:x"}, "teacher"), ({"rounds": 0}, "rounds"), ({"epochs": 1.5}, "epochs"),
    ({"dagger_rounds": -1}, "dagger_rounds"), ({"dagger_epochs": 0}, "dagger_epochs"),
    ({"teacher_kwargs": {"nope": 1}}, "teacher_kwargs.*nope"),
    ({"teacher_kwargs": {"variant": "draft"}}, "teacher_kwargs.*variant"),
    ({"learning_rate": -1.0}, "learning_rate"), ({"nope": 1}, "unknown"),
    ({"n_robots": 7}, "divide"),
])
def test_bad_warm_start_settings(bad, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(warm_start=bad)
