"""The dt_s-invariance check (benchmarks/dt_invariance.py): its statistics, its report, and
the check itself on the paper controller."""

from __future__ import annotations

import json

import pytest

from kilo_env.benchmarks import dt_invariance


def test_it_reports_every_quantity_per_dt(tmp_path, capsys):
    out = tmp_path / "dt.json"
    dt_invariance.main(["--dt", "1", "0.5", "--seeds", "2", "--time", "6", "--workers", "1",
                        "--set", "motion_noise_tau_s=0.1", "--json", str(out)])
    data = json.loads(out.read_text())
    assert data["args"]["env"] == {"motion_noise_tau_s": 0.1}
    assert set(data["values"]) == {"1.0", "0.5"}
    for per_dt in data["values"].values():
        assert set(per_dt) == set(dt_invariance.QUANTITIES)
        assert all(len(v) == 2 for v in per_dt.values())
    assert len(data["compare"]) == len(dt_invariance.QUANTITIES)
    assert "dispersion_radius_m@180s" in capsys.readouterr().out


def test_mean_se_and_compare():
    assert dt_invariance.mean_se([1.0, 3.0]) == (2.0, 1.0)
    assert dt_invariance.mean_se([5.0]) == (5.0, 0.0)
    rows = dt_invariance.compare({1.0: {"q": [1.0, 3.0]}, 0.5: {"q": [9.0, 11.0]}}, 3.0)
    assert rows == [{"dt_s": 0.5, "quantity": "q", "diff": 8.0, "se": pytest.approx(2 ** 0.5),
                     "ok": False}]  # 8 > 3 * sqrt(2)
    assert dt_invariance.compare({1.0: {"q": [1.0, 3.0]}, 0.5: {"q": [2.0, 4.0]}},
                                 3.0)[0]["ok"]


def test_bad_arguments_are_refused():
    with pytest.raises(SystemExit):
        dt_invariance.main(["--seeds", "1"])
