"""The light sensor's response curve (SwarmConfig.light_gamma), on both backends."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.fields import LIGHT_MAX


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_bent_sensor_reads_the_curve_of_the_true_light(backend):
    readings = {}
    for gamma in (1.0, 2.0):
        sim = SwarmSim(SwarmConfig(n_robots=20, light_noise=0.0, light_gamma=gamma),
                       backend=backend)
        sim.reset(seed=1)
        sim.step(np.zeros((1, 20, 3), np.int64))
        readings[gamma] = (sim.light.copy(), sim.true_field())
    light, true = readings[2.0]
    np.testing.assert_allclose(light, LIGHT_MAX * (true / LIGHT_MAX) ** 2, rtol=1e-12)
    np.testing.assert_array_equal(readings[1.0][0], readings[1.0][1])  # linear: the field
    np.testing.assert_array_equal(true, readings[1.0][1])  # the truth does not bend


def test_backends_agree_with_a_bent_sensor():
    out = []
    for backend in ("numpy", "numba"):
        sim = SwarmSim(SwarmConfig(n_robots=30, light_gamma=0.6), n_swarms=2, backend=backend)
        sim.reset(seed=2)
        for _ in range(5):
            sim.step(np.ones((2, 30, 3), np.int64))
        out.append(sim.light.copy())
    np.testing.assert_array_equal(*out)


@pytest.mark.parametrize("gamma", [0.0, -1.0, 6.0, float("nan")])
def test_bad_gamma_is_rejected(gamma):
    with pytest.raises(ValueError, match="light_gamma"):
        SwarmConfig(light_gamma=gamma)
