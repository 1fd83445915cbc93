"""TrainConfig: validation, files (JSON / TOML), stages, and the CLI's precedence rules."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from kilo_env.training.cli import add_train_arguments, config_from_args
from kilo_env.training.config import Stage, TrainConfig
from kilo_env.training.envs import make_stage_env, transform_observations
from kilo_env.training.recipe import recipe
from tests.training.conftest import tiny_config


def parse(*argv: str) -> argparse.Namespace:
    return add_train_arguments(argparse.ArgumentParser()).parse_args(list(argv))


def test_round_trip_json_and_toml(tmp_path):
    config = tiny_config()
    config.save(tmp_path / "c.json")
    assert TrainConfig.load(tmp_path / "c.json").to_dict() == config.to_dict()
    (tmp_path / "c.toml").write_text(
        'n_slots = 20\ntotal_steps = 500\nseed = 2\n[env]\nfield = "ramp"\n'
        '[[curriculum]]\nn_robots = 10\nmax_cycles = 30\nfraction = 1.0\n'
        '[ppo]\nn_steps = 16\nbatch_size = 80\n')
    cfg = TrainConfig.load(tmp_path / "c.toml")
    assert cfg.env == {"field": "ramp"} and cfg.curriculum == [Stage(10, 30, 1.0)]
    assert cfg.ppo.n_steps == 16 and cfg.seed == 2


@pytest.mark.parametrize("change, message", [
    ({"n_slots": 25}, "must divide"),
    ({"clock": "sometimes"}, "clock"),
    ({"curriculum": []}, "at least one stage"),
    ({"env": {"n_robots": 5}}, "per curriculum stage"),
    ({"env": {"reward": "team"}}, "reward"),
    ({"total_steps": 0}, "total_steps"),
])
def test_bad_configs_are_rejected_before_training(change, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(**change)
    with pytest.raises(ValueError, match="unknown config key"):
        TrainConfig.from_dict({"learning_rate": 1e-3})
    with pytest.raises(ValueError, match="unknown ppo key"):
        TrainConfig.from_dict({"ppo": {"lr": 1e-3}})


def test_stage_bounds_split_the_steps_by_fraction():
    cfg = tiny_config(total_steps=1000, curriculum=[Stage(5, 8, 1), Stage(10, 8, 3)])
    assert cfg.stage_bounds() == [250, 1000]
    assert cfg.stage_env_kwargs(1) == {"field": "radial", "reward": "local", "n_robots": 10,
                                       "max_cycles": 8}


def test_recipe_is_valid_and_cli_flags_override_it(tmp_path):
    base = recipe()
    assert base.curriculum[-1].n_robots == 40 and base.env["field"] == "random"
    assert base.warm_start_settings()["teacher"] == "paper" and base.deploy_sampling == "motion"
    cfg = config_from_args(parse("--out", str(tmp_path), "--robots", "25", "--field", "ramp",
                                 "--total-steps", "1000", "--seed", "7"))
    assert cfg.curriculum[-1].n_robots == 25 and cfg.env["field"] == "ramp"
    assert all(s.n_robots <= 25 for s in cfg.curriculum)
    assert cfg.n_slots % 25 == 0 and cfg.warm_start["n_robots"] == 25
    assert (cfg.total_steps, cfg.seed) == (1000, 7)
    tiny_config().save(tmp_path / "file.json")
    cfg = config_from_args(parse("--out", str(tmp_path), "--config", str(tmp_path / "file.json"),
                                 "--seed", "5"))
    assert cfg.n_slots == 20 and cfg.seed == 5
    with pytest.raises(ValueError, match="nothing to resume"):
        config_from_args(parse("--out", str(tmp_path / "none"), "--resume"))


def test_clock_transform_and_stage_env():
    obs = np.full((2, 40), 0.5, dtype=np.float32)
    assert transform_observations(obs, "mask", 100.0, 1000.0)[:, 3].tolist() == [0.0, 0.0]
    assert np.allclose(transform_observations(obs, "absolute", 100.0, 1000.0)[:, 3], 0.05)
    assert np.allclose(transform_observations(obs, "episode", 100.0, 1000.0), obs)
    cfg = tiny_config(clock="mask")
    venv = make_stage_env(cfg, 1, seed=0)
    assert venv.num_envs == cfg.n_slots
    venv.reset()
    assert np.all(venv.get_original_obs()[:, 3] == 0.0)
    _, rew, _, _ = venv.step(np.zeros((cfg.n_slots, 3), dtype=np.int64))
    assert rew.shape == (cfg.n_slots,)


def test_relative_levels_are_invariant_to_a_level_shift_and_deployed_as_trained(tmp_path):
    """``levels="relative"``: the policy's view does not change when every level (readings,
    own and neighbour estimates) moves by the same amount; absent neighbours stay 0; the
    training env and a saved policy see the same view."""
    cfg = tiny_config(levels="relative", norm_obs=False)
    venv = make_stage_env(cfg, 1, seed=0)
    view = venv.venv.venv
    raw = view.base.reset()
    lay = view.base.layout
    own, nbo = lay.own_offsets, lay.neighbour_offsets
    shifted = raw.copy()
    blocks = shifted[:, lay.own_size:].reshape(len(raw), lay.max_neighbours, -1)
    shifted[:, own["light"]] += 0.1
    shifted[:, own["estimate"]] += 0.1
    blocks[..., nbo["estimate"]] += 0.1 * blocks[..., nbo["present"]]
    shifted[:, lay.own_size:] = blocks.reshape(len(raw), -1)
    a, b = view._view(raw), view._view(shifted)
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert not np.allclose(transform_observations(raw, "episode", 1.0, 1.0),
                           transform_observations(shifted, "episode", 1.0, 1.0))
    assert (a[:, own["estimate"]] == 0).all()
    nb = a[:, lay.own_size:].reshape(len(raw), lay.max_neighbours, -1)
    assert (nb[..., nbo["estimate"]][nb[..., nbo["present"]] == 0] == 0).all()
    with pytest.raises(ValueError, match="levels must be one of"):
        tiny_config(levels="shifted")
    with pytest.raises(ValueError, match="needs the env's observation layout"):
        transform_observations(raw, "episode", 1.0, 1.0, "relative")


def test_shared_reward_terms_add_the_swarm_value_to_every_robot():
    plain = make_stage_env(tiny_config(norm_reward=False), 1, seed=0)
    mixed = make_stage_env(tiny_config(norm_reward=False, shared_reward_weights={"lost": 2.0}),
                           1, seed=0)
    for venv in (plain, mixed):
        venv.reset()
        venv.unwrapped.sim.pos[:, 0] = (1.0, 1.0)  # robot 0 of each swarm is lost
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.integers(0, plain.action_space.nvec, size=(20, 3))
        _, r_plain, _, _ = plain.step(a)
        _, r_mixed, _, _ = mixed.step(a)
    lost = mixed.unwrapped.last_shares["lost"].sum(axis=1)  # fraction lost per swarm
    assert np.all(lost > 0)
    assert np.allclose(r_mixed - r_plain, -2.0 * np.repeat(lost, 10), atol=1e-5)
    with pytest.raises(ValueError, match="shared_reward_weights"):
        tiny_config(shared_reward_weights={"team": 1.0})


def test_the_recipes_actor_fits_the_kilobot():
    """The default recipe is deployable: its actor passes export's flash / RAM check."""
    import kilo_env
    from kilo_env.firmware.build import check_network_fits

    base = recipe()
    env = kilo_env.parallel_env(**base.stage_env_kwargs(0))
    n_in = env.observation_space(env.possible_agents[0]).shape[0]
    n_out = int(sum(env.action_space(env.possible_agents[0]).nvec))
    from kilo_env.firmware.export import footprint_options

    fit = check_network_fits([n_in, *base.ppo.net_arch, n_out], **footprint_options(base))
    assert footprint_options(base)["sampled"] == 1  # the motion is drawn on the robot too
    assert fit.flash_bytes <= 22_864
    assert base.select_episodes > 0 and base.warm_start_settings()["dagger_rounds"] > 0


def test_a_config_file_replaces_the_recipe_it_is_not_merged(tmp_path):
    """docs/TRAINING.md: a key the file leaves out takes TrainConfig's default."""
    from kilo_env.training.config import TrainConfig

    (tmp_path / "few.json").write_text('{"total_steps": 1000}')
    cfg = config_from_args(parse("--out", str(tmp_path / "r"), "--config",
                                 str(tmp_path / "few.json")))
    assert cfg.total_steps == 1000
    assert cfg.warm_start == TrainConfig().warm_start == {} != recipe().warm_start
    assert cfg.env == TrainConfig().env


def test_every_documented_config_loads_and_the_chosen_variant_is_the_recipe():
    """docs/TRAINING.md's variant configs are valid TrainConfigs, and R4's (the recipe's
    measured runs) is the default recipe itself, so its protocol numbers are the recipe's."""
    from pathlib import Path

    from kilo_env.baselines.paper import PaperParams
    from kilo_env.training.recipe import RECIPE_TEACHER

    configs = sorted((Path(__file__).parents[2] / "docs" / "configs").glob("*.json"))
    assert len(configs) >= 10
    loaded = {path.stem: TrainConfig.load(path) for path in configs}
    assert loaded["issue18_r4_teacher_nearest"].to_dict() == recipe().to_dict()
    assert loaded["issue18_v3"].to_dict() != recipe().to_dict()  # the previous recipe
    teacher = PaperParams(**recipe().warm_start_settings()["teacher_kwargs"])
    assert (teacher.variant, teacher.distance_rule) == ("firmware", "nearest") == (
        RECIPE_TEACHER["variant"], RECIPE_TEACHER["distance_rule"])
    assert teacher.weights == "firmware"  # every other field keeps the firmware's value
