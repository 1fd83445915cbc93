"""trace: one suite episode replayed exactly, row by row."""

from __future__ import annotations

import pytest

from kilo_env.baselines.experiments.suites import run_suite, suite
from kilo_env.baselines.experiments.trace import format_rows, main, trace_episode


def small():
    return suite("test").with_overrides(episodes=2, max_cycles=30, robots=8, fields=["spike"])


def test_the_traced_episode_is_the_suites_episode():
    s = small()
    finals = run_suite("paper", s, workers=1, progress=False).evaluations["spike"].finals
    rows = trace_episode("paper", s, "spike", episode=1, every=10)
    assert [r["t"] for r in rows] == [0, 10, 20, 30]
    assert rows[-1]["E_A_spatial"] == finals[1]["spatial_accuracy_error_norm"]
    assert rows[-1]["E_A_spatial"] != finals[0]["spatial_accuracy_error_norm"]
    assert all(0.0 <= r["worst_share"] <= 1.0 for r in rows)
    assert all(r["reading_min"] <= r["reading_med"] <= r["reading_max"] for r in rows)
    assert format_rows(rows).splitlines()[0].split()[0] == "t"


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="no field 'nope'.*spike"):
        trace_episode("paper", small(), "nope", 0)
    with pytest.raises(ValueError, match="episode must be an integer >= 0"):
        trace_episode("paper", small(), "spike", -1)
    with pytest.raises(SystemExit) as exc:
        main(["--policy", "paper", "--field", "nope"])
    assert exc.value.code == 2
