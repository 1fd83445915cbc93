"""Shared fixtures: exported projects, recorded trajectories, a small PPO run.

Tests that build C need a host compiler; those that build for the ATmega328P or run simavr
need the AVR toolchain. A missing tool FAILS the test (it does not skip), with the Debian
packages to install in the message.
"""

from __future__ import annotations

import numpy as np
import pytest

import kilo_env
from kilo_env.firmware.build import ToolchainMissing, require_tools

N_ROBOTS = 40
STEPS = 300
SEEDS = (1, 2)


def need(*tools: str) -> None:
    """Fail (not skip) the calling test unless every tool is installed."""
    try:
        require_tools(*tools)
    except ToolchainMissing as err:
        pytest.fail(str(err), pytrace=False)


def need_host() -> None:
    need("make", "cc")


def need_avr() -> None:
    need("make", "avr-gcc", "avr-size", "avr-objdump")


@pytest.fixture(scope="session")
def env():
    return kilo_env.parallel_env(n_robots=N_ROBOTS, max_cycles=STEPS)


@pytest.fixture(scope="session")
def paper_project(tmp_path_factory, env):
    from kilo_env.firmware.export import export_paper

    return export_paper(tmp_path_factory.mktemp("paper"), env=env)


@pytest.fixture(scope="session")
def paper_recording(env):
    from kilo_env.baselines.paper import PaperController
    from kilo_env.firmware.replay import record

    return record(env, PaperController.for_env(env), SEEDS, STEPS)


def _random_run(path, clock: str = "mask", net_arch: tuple[int, ...] = (64, 64), **config):
    """A real SB3 PPO run directory with random weights: the project's training env (so the
    VecNormalize statistics are the env's), an action head re-initialised with gain 1 (a
    decided policy, as after training, rather than SB3's near-uniform initial one)."""
    import torch
    from stable_baselines3 import PPO

    from kilo_env.training.checkpoint import save_model
    from kilo_env.training.config import PPOSettings, Stage, TrainConfig
    from kilo_env.training.envs import make_stage_env

    cfg = TrainConfig(env={"field": "radial", "reward": "local"},
                      curriculum=[Stage(n_robots=10, max_cycles=300, fraction=1.0)],
                      n_slots=40, total_steps=1000, clock=clock, clock_horizon_s=300.0,
                      **config, ppo=PPOSettings(n_steps=16, batch_size=80, n_epochs=1,
                                      net_arch=list(net_arch)))
    venv = make_stage_env(cfg, 0, seed=0)
    torch.manual_seed(0)
    model = PPO("MlpPolicy", venv, policy_kwargs={"net_arch": list(net_arch)}, device="cpu",
                seed=0, n_steps=16, batch_size=80)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(60):  # observation statistics of the env under random actions
        venv.step(np.stack([rng.integers(0, n, venv.num_envs)
                            for n in venv.action_space.nvec], axis=1))
    torch.nn.init.orthogonal_(model.policy.action_net.weight, gain=1.0)
    path.mkdir(parents=True, exist_ok=True)
    save_model(model, venv, path / "model.zip", path / "vecnormalize.pkl")
    cfg.save(path / "config.json")
    return path


@pytest.fixture(scope="session")
def ppo_run(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    return _random_run(tmp_path_factory.mktemp("ppo_run") / "run")


@pytest.fixture(scope="session")
def ppo_project(tmp_path_factory, ppo_run):
    from kilo_env.firmware.export import export_ppo

    env = kilo_env.parallel_env(n_robots=N_ROBOTS, max_cycles=STEPS, field="radial")
    return export_ppo(tmp_path_factory.mktemp("ppo"), ppo_run, env=env)
