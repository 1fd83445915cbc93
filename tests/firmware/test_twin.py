"""``exported:DIR``: the integer network as a swarm policy acts as the firmware's C does."""

from __future__ import annotations

import numpy as np
import pytest

import kilo_env
from kilo_env.baselines import make_policy
from kilo_env.baselines.policy import policy_rng
from kilo_env.firmware.build import run_host_replay
from kilo_env.firmware.contract import DRAW_SCALE, DRAWS
from kilo_env.firmware.export import export_ppo
from kilo_env.firmware.twin import UNIFORM_STREAM, ExportedPolicy
from tests.firmware.conftest import _random_run, need_host


def test_the_twin_acts_as_the_host_build_of_the_export(tmp_path):
    need_host()
    run = _random_run(tmp_path / "run", clock="absolute", levels="relative",
                      deploy_sampling="motion")
    env = kilo_env.parallel_env(n_robots=12, max_cycles=120, field="radial")
    project = export_ppo(tmp_path / "fw", run, env=env)
    twin = make_policy(f"exported:{run}", env)
    assert isinstance(twin, ExportedPolicy)
    obs, _ = env.reset(seed=4)
    twin.reset(4, 12)
    seen, acts = [], []
    while env.agents:
        o = np.stack([obs[a] for a in env.agents])
        a = twin.act(o)
        seen.append(o)
        acts.append(a)
        obs, *_ = env.step(dict(zip(env.agents, a, strict=True)))
    acts = np.stack(acts)
    rng = policy_rng(4, UNIFORM_STREAM)  # the twin's uniforms, drawn in its order
    u = np.stack([rng.integers(0, DRAW_SCALE, size=(12, DRAWS), dtype=np.int64)
                  for _ in acts])
    q = project.contract.robot_trajectory(np.stack(seen))
    np.testing.assert_array_equal(run_host_replay(project.out, q, u), acts)
    assert len(np.unique(acts[..., 0])) == 4  # the motion is drawn


def test_the_twin_needs_its_env_and_a_network_that_fits(tmp_path):
    env = kilo_env.parallel_env(n_robots=4, max_cycles=10, field="radial")
    run = _random_run(tmp_path / "run")
    with pytest.raises(ValueError, match="needs the env"):
        ExportedPolicy.for_env(run)
    big = _random_run(tmp_path / "big", net_arch=(256, 256))
    with pytest.raises(ValueError, match="does not fit the Kilobot"):
        ExportedPolicy.for_env(big, env)
    assert [p.name for p in ExportedPolicy.loaded_files(run)][:3] == [
        "policy.json", "policy.npz", "model.zip"]


def test_the_float_network_on_the_robots_rounded_observations(tmp_path):
    """``network="float"`` separates the rounding from the quantisation: the float policy,
    acting as deployed, on the robot's integer observations decoded back to floats."""
    from kilo_env.training.policy import PPOPolicy

    run = _random_run(tmp_path / "run", deploy_sampling="motion")
    env = kilo_env.parallel_env(n_robots=6, max_cycles=20, field="radial")
    with pytest.raises(ValueError, match="network must be 'integer' or 'float'"):
        ExportedPolicy(run, env, network="half")
    twin = ExportedPolicy(run, env, network="float")
    ref = PPOPolicy.for_env(run, env)
    obs, _ = env.reset(seed=2)
    twin.reset(2, 6)
    ref.reset(2, 6)
    o = np.stack([obs[a] for a in env.agents])
    rounded = twin.contract.from_robot(twin.contract.to_robot(o))
    np.testing.assert_array_equal(twin.act(o), ref.act(rounded))
