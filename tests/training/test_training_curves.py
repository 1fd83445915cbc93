"""The training curve: episode metrics logged by a real run, read back and plotted."""

from __future__ import annotations

import numpy as np

from kilo_env.training.compare import plot_training_curves, read_progress
from kilo_env.training.train import train
from tests.training.conftest import tiny_config


def test_curves_of_a_real_run(tmp_path):
    run = tmp_path / "run"
    config = tiny_config()
    train(config, run, progress=False)
    data = read_progress(run)
    steps = data["time/total_timesteps"]
    assert steps[-1] >= config.total_steps and np.all(np.diff(steps) > 0)
    logged = data["episode/spatial_accuracy_error_norm"]
    assert np.isfinite(logged).any() and np.nanmin(logged) >= 0
    out = plot_training_curves({"tiny": run}, tmp_path / "curves.png")
    assert out is not None and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot_training_curves({"none": tmp_path / "missing"}, tmp_path / "no.png") is None
    assert not (tmp_path / "no.png").exists()
