"""The dt_s-invariance measurement script (benchmarks/dt_invariance.py) runs and reports."""

from __future__ import annotations

import json

import numpy as np

from kilo_env.benchmarks import dt_invariance


def test_it_reports_every_quantity_per_dt(tmp_path, capsys):
    out = tmp_path / "dt.json"
    assert dt_invariance.main(["--dt", "1", "0.5", "--seeds", "2", "--time", "4",
                               "--set", "motion_noise_tau_s=0.1", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["args"]["env"] == {"motion_noise_tau_s": 0.1}
    assert set(data["values"]) == {"1.0", "0.5"}
    for per_dt in data["values"].values():
        assert set(per_dt) == set(dt_invariance.QUANTITIES)
        assert all(np.isfinite(v) and v > 0 for v in per_dt["dispersion_radius_m"])
    assert capsys.readouterr().out.count("dispersion_radius_m") == 2


def test_mean_se():
    assert dt_invariance.mean_se([1.0, 3.0]) == (2.0, 1.0)
    assert dt_invariance.mean_se([5.0]) == (5.0, 0.0)
