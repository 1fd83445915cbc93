"""The BenchMARL task family (kilo_env.benchmarl_tasks): specs, configs, seeding, and a tiny
MAPPO run through BenchMARL's own ``Experiment``.

BenchMARL is in the test extra, so CI runs these (``CI`` set: a missing BenchMARL fails); a
local environment without it skips them.
"""

from __future__ import annotations

import csv
import math
import os

import numpy as np
import pytest

if os.environ.get("CI"):
    import benchmarl  # noqa: F401 - in the test extra: CI must have it
else:
    pytest.importorskip("benchmarl", reason="BenchMARL is not installed (kilo_env[benchmarl])")

import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig
from torchrl.data import Categorical

from kilo_env.benchmarl_tasks import DEFAULT_CONFIGS, KiloTask, KiloTaskClass
from kilo_env.env import REGISTERED
from kilo_env.torchrl_env import GROUP, KiloTorchRLEnv

SMALL = {"n_robots": 4, "max_cycles": 10}


def make_env(task: KiloTaskClass, num_envs: int = 3, seed: int | None = 0) -> KiloTorchRLEnv:
    return task.get_env_fun(num_envs=num_envs, continuous_actions=False, seed=seed,
                            device="cpu")()


def test_every_registered_field_has_a_task():
    fields = {kw.get("field") for kw in REGISTERED.values()}
    assert {c.get("field") for c in DEFAULT_CONFIGS.values()} == fields | {"random"}
    assert set(DEFAULT_CONFIGS) == {t.name for t in KiloTask}
    for member in KiloTask:
        task = member.get_from_yaml()
        assert isinstance(task, KiloTaskClass) and task.config == DEFAULT_CONFIGS[member.name]


def test_specs_match_the_env():
    task = KiloTask.KILOBOTS.get_task(config=dict(SMALL))
    env = make_env(task, num_envs=3)
    assert isinstance(env, KiloTorchRLEnv) and env.batch_size == (3,) and env.flat_actions
    assert task.group_map(env) == {GROUP: [f"kilobot_{i}" for i in range(4)]}
    assert task.max_steps(env) == 10
    obs = task.observation_spec(env)
    assert set(obs.keys(True, True)) == {(GROUP, "observation")}
    assert obs[GROUP, "observation"].shape == (4, env.task.layout.size)
    assert task.state_spec(env)["state"].shape == (6 * 4,)
    info = task.info_spec(env)
    assert (GROUP, "info", "z_gt") in info.keys(True, True)
    assert (GROUP, "observation") not in info.keys(True, True) and "state" not in info.keys()
    action = task.action_spec(env)[GROUP, "action"]
    assert isinstance(action, Categorical) and action.space.n == 96 and action.shape == (4,)
    assert task.action_mask_spec(env) is None and not task.supports_continuous_actions()


def test_seed_and_random_field():
    task = KiloTask.KILOBOTS_RANDOM.get_task(config=dict(SMALL))
    a, b, c = make_env(task, seed=5), make_env(task, seed=5), make_env(task, seed=6)
    ta, tb, tc = a.reset(), b.reset(), c.reset()
    assert torch.equal(ta[GROUP, "observation"], tb[GROUP, "observation"])
    assert not torch.equal(ta[GROUP, "observation"], tc[GROUP, "observation"])
    z = a.task.ground_truth()
    assert len(np.unique(z)) == 3  # a new field per swarm, not the default one for all
    z_default = make_env(KiloTask.KILOBOTS.get_task(config=dict(SMALL))).reset()
    assert len(np.unique(z_default[GROUP, "info", "z_gt"].numpy())) == 1


def test_config_updates_the_default_and_edits_count():
    task = KiloTask.KILOBOTS_RANDOM.get_task(config={"n_robots": 5})
    assert task.config == {"field": "random", "n_robots": 5}
    task.config["n_robots"] = 7  # BenchMARL users edit task.config after get_from_yaml()
    assert make_env(task).n_robots == 7 and len(task.group_map(None)[GROUP]) == 7
    task.config["n_swarms"] = 2
    with pytest.raises(ValueError, match="'n_swarms' is set by the task"):
        task.get_env_fun(num_envs=2, continuous_actions=False, seed=0, device="cpu")


def test_yaml_config(tmp_path):
    path = tmp_path / "kilo.yaml"
    path.write_text("n_robots: 6\nfield: ramp\n")
    task = KiloTask.KILOBOTS.get_from_yaml(str(path))
    assert task.config == {"n_robots": 6, "field": "ramp"}
    assert make_env(task).n_robots == 6
    path.write_text("- 1\n")
    with pytest.raises(ValueError, match="mapping"):
        KiloTask.KILOBOTS.get_from_yaml(str(path))


@pytest.mark.parametrize(("config", "match"), [
    ({"n_swarms": 2}, "'n_swarms' is set by the task"),
    ({"flat_actions": False}, "'flat_actions' is set by the task"),
    ({"n_robot": 4}, "n_robot"),
    ({"max_cycles": 0}, "max_cycles"),
])
def test_bad_config(config, match):
    with pytest.raises(ValueError, match=match):
        KiloTask.KILOBOTS.get_task(config=config)


def test_bad_env_fun_arguments():
    task = KiloTask.KILOBOTS.get_task(config=dict(SMALL))
    with pytest.raises(ValueError, match="discrete actions only"):
        task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")
    with pytest.raises(ValueError, match="sampling_device='cpu'"):
        task.get_env_fun(num_envs=2, continuous_actions=False, seed=0, device="cuda")


def tiny_experiment_config(folder) -> ExperimentConfig:
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_iters, cfg.max_n_frames = 2, None
    cfg.on_policy_collected_frames_per_batch = 80  # 4 swarms x 20 steps: two episodes each
    cfg.on_policy_n_envs_per_worker = 4
    cfg.on_policy_n_minibatch_iters = 1
    cfg.on_policy_minibatch_size = 40
    cfg.evaluation, cfg.render = False, False
    cfg.loggers, cfg.save_folder, cfg.checkpoint_at_end = ["csv"], str(folder), False
    return cfg


def test_mappo_experiment_runs(tmp_path):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: more threads only cost on a busy 2-core machine
    try:
        experiment = Experiment(task=KiloTask.KILOBOTS.get_task(config=dict(SMALL)),
                                algorithm_config=MappoConfig.get_from_yaml(),
                                model_config=MlpConfig.get_from_yaml(), seed=0,
                                config=tiny_experiment_config(tmp_path))
        experiment.run()
    finally:
        torch.set_num_threads(threads)
    assert experiment.total_frames == 160 and experiment.n_iters_performed == 2
    logged = list(tmp_path.glob("*/*/scalars/collection_kilobot_reward_episode_reward_mean.csv"))
    assert len(logged) == 1, logged
    rows = list(csv.reader(logged[0].open()))
    assert [int(float(r[0])) for r in rows] == [0, 1]
    returns = [float(r[1]) for r in rows]
    assert all(math.isfinite(r) and r != 0.0 for r in returns), returns
