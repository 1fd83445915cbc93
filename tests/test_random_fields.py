"""A field per swarm: random fields drawn at every reset, fixed by seed, per-swarm ground truth,
the same on both backends, never observed."""

from __future__ import annotations

import numpy as np
import pytest

import kilo_env
from kilo_env import backend as _backend
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.fields import ROI_HALF_WIDTH_M, FieldDistribution, LightModel, field_distribution
from kilo_env.observation import ObservationLayout


def _run(backend: str, steps: int = 30) -> dict[str, np.ndarray]:
    with _backend.use_backend(backend):
        sim = SwarmSim(SwarmConfig(n_robots=25, field="random"), n_swarms=4)
        sim.reset(seed=5)
        rng = np.random.default_rng(0)
        lights = []
        for t in range(steps):
            sim.step(rng.integers(0, sim.action_nvec, size=(4, 25, 3)))
            if t == 10:
                sim.reset(swarms=[2])
            lights.append(sim.light.copy())
        return {"light": np.stack(lights), "pos": sim.pos.copy(), "est": sim.estimate.copy(),
                "z_gt": sim.ground_truth()[0]}


def test_random_fields_numpy_equals_numba():
    a, b = _run("numpy"), _run("numba")
    for key in a:
        assert np.array_equal(a[key], b[key]), key


def test_every_swarm_has_its_own_field_and_ground_truth():
    sim = SwarmSim(SwarmConfig(n_robots=10, field="random"), n_swarms=6)
    sim.reset(seed=1)
    z_gt, var = sim.ground_truth()
    assert z_gt.shape == var.shape == (6,)
    assert len(np.unique(z_gt)) == 6
    assert all(isinstance(f, LightModel) for f in sim.fields)
    # the ground truth against an independent midpoint grid over the ROI
    h = ROI_HALF_WIDTH_M
    c = -h + (np.arange(600) + 0.5) * (2 * h / 600)
    grid = np.stack(np.meshgrid(c, c), -1).reshape(1, -1, 2)
    for b in range(6):
        values = sim.fields[b](grid[0])
        assert z_gt[b] == pytest.approx(values.mean(), abs=0.05)
        assert var[b] == pytest.approx(values.var(), rel=2e-3)
    # and the light the robots read is their own swarm's field
    for b in range(6):
        assert np.allclose(sim.true_field()[b], sim.fields[b](sim.pos[b]))


def test_same_seed_same_fields_and_robots_unaffected_by_the_field():
    a = SwarmSim(SwarmConfig(n_robots=10, field="random"), n_swarms=3)
    b = SwarmSim(SwarmConfig(n_robots=10, field="random"), n_swarms=3)
    c = SwarmSim(SwarmConfig(n_robots=10, field="radial"), n_swarms=3)
    for sim in (a, b, c):
        sim.reset(seed=42)
    assert [f.to_dict() for f in a.fields] == [f.to_dict() for f in b.fields]
    assert np.array_equal(a.pos, c.pos)  # the field draws have their own generator
    a.reset(seed=43)
    assert [f.to_dict() for f in a.fields] != [f.to_dict() for f in b.fields]


def test_resetting_one_swarm_redraws_only_its_field():
    sim = SwarmSim(SwarmConfig(n_robots=10, field="random"), n_swarms=4)
    sim.reset(seed=0)
    before = list(sim.fields)
    sim.reset(swarms=np.array([1]))
    after = list(sim.fields)
    assert [after[i] is before[i] for i in range(4)] == [True, False, True, True]
    sim.reset(swarms=np.array([False, False, True, False]))
    assert list(sim.fields)[2] is not after[2] and list(sim.fields)[3] is after[3]


@pytest.mark.parametrize("swarms", [[5], [-1], [1, 1], [True, False], [0.5]])
def test_bad_swarm_indices_are_rejected(swarms):
    sim = SwarmSim(SwarmConfig(n_robots=5), n_swarms=3)
    with pytest.raises(ValueError, match="swarms"):
        sim.reset(seed=0, swarms=swarms)


def test_fixed_field_for_one_episode_then_back_to_the_distribution():
    env = kilo_env.parallel_env(n_robots=10, field="random", max_cycles=3)
    _, infos = env.reset(seed=3)
    drawn = env.field
    assert infos["kilobot_0"]["z_gt"] == pytest.approx(drawn.z_gt())
    _, infos = env.reset(seed=3, options={"field": "ramp"})
    assert env.field.name == "ramp" and infos["kilobot_0"]["z_gt"] == pytest.approx(682.0)
    env.reset(seed=3)
    assert env.field.to_dict() == drawn.to_dict()
    fixed = kilo_env.parallel_env(n_robots=10, field="radial", max_cycles=3)
    fixed.reset(seed=0, options={"field": "ramp"})
    fixed.reset(seed=0)
    assert fixed.field.name == "radial"
    with pytest.raises(ValueError, match="not a distribution"):
        fixed.reset(seed=0, options={"field": "random"})


def test_a_distribution_object_and_a_preset_name():
    dist = field_distribution("cones")
    assert isinstance(dist, FieldDistribution)
    env = kilo_env.parallel_env(n_robots=10, field=dist, max_cycles=3)
    env.reset(seed=0)
    assert env.field.name.startswith("cone")
    env = kilo_env.parallel_env(n_robots=10, field="random:ridges", max_cycles=3)
    env.reset(seed=0)
    assert "ridge" in env.field.name
    with pytest.raises(ValueError, match="distribution"):
        kilo_env.parallel_env(field="random:nope")


def test_vec_env_draws_a_new_field_when_a_swarm_auto_resets():
    from kilo_env.vec_env import KiloVecEnv

    venv = KiloVecEnv(n_swarms=3, n_robots=8, max_cycles=4, field="random")
    venv.seed(0)
    venv.reset()
    first = venv.task.ground_truth().copy()
    zero = np.zeros((venv.num_envs, 3), dtype=np.int64)
    for _ in range(4):
        _, _, dones, infos = venv.step(zero)
    assert dones.all()
    assert [infos[b * 8]["episode_metrics"]["z_gt"] for b in range(3)] == pytest.approx(first)
    assert not np.any(venv.task.ground_truth() == first)


def test_observations_hold_nothing_of_the_field():
    names = ObservationLayout(4, 8).names()
    assert not any(word in name for name in names for word in ("z_gt", "field", "truth"))
    # a random field adds no slot: the spaces of fixed- and random-field envs are equal
    fixed = kilo_env.parallel_env(n_robots=10, field="radial")
    rand = kilo_env.parallel_env(n_robots=10, field="random")
    assert fixed.observation_space("kilobot_0") == rand.observation_space("kilobot_0")
