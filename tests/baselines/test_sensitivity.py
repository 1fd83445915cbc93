"""The sensitivity study (kilo_env.baselines.experiments.sensitivity): rows, files, seeding."""

from __future__ import annotations

import json

import pytest

from kilo_env.baselines.experiments.sensitivity import (
    COLUMNS,
    CONDITIONS,
    Condition,
    run_sensitivity,
    write_sensitivity,
)


def test_every_condition_is_a_valid_configuration():
    import kilo_env
    from kilo_env.baselines import make_policy

    for c in CONDITIONS:  # builds env and controller: a typo in a keyword fails here
        env = kilo_env.parallel_env(n_robots=4, max_cycles=2, **c.env)
        make_policy("paper", env=env, **c.paper)
    assert len({c.name for c in CONDITIONS}) == len(CONDITIONS)


def test_rows_files_and_seeding(tmp_path):
    conds = (CONDITIONS[0], Condition("crowded", env={"radio": "crowded"}))
    rows = run_sensitivity(runs=2, disperse_s=30, full_s=40, conditions=conds, workers=1,
                           progress=False)
    assert [r["name"] for r in rows] == [CONDITIONS[0].name, "crowded"]
    assert CONDITIONS[0].env == {} and CONDITIONS[0].paper == {}  # the first is the default
    assert all(f"{c}_mean" in r and f"{c}_std" in r for r in rows for c in COLUMNS)
    assert rows[0] != rows[1]  # the radio changes the episodes
    again = run_sensitivity(runs=2, disperse_s=30, full_s=40, conditions=conds[:1], workers=1,
                            progress=False)
    assert again[0] == rows[0]  # a row depends only on its own label and the seed
    paths = write_sensitivity(rows, tmp_path)
    assert {p.name for p in paths} == {"sensitivity.csv", "sensitivity.json", "sensitivity.png"}
    data = json.loads((tmp_path / "sensitivity.json").read_text())
    assert data["rows"][1]["env"] == {"radio": "crowded"}
    assert (tmp_path / "sensitivity.csv").read_text().count("\n") == 3


@pytest.mark.parametrize("bad", [{"runs": 0}, {"workers": 0}, {"full_s": 2.5}])
def test_bad_arguments_are_named(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        run_sensitivity(**bad, progress=False)


def test_radio_study_rows(tmp_path):
    from kilo_env.baselines.experiments.sensitivity import (
        RADIO_COLUMNS,
        RADIO_CONDITIONS,
        run_radio_study,
        write_radio_study,
    )

    conds = [c for c in RADIO_CONDITIONS if c.name in ("independent", "aloha")]
    rows = run_radio_study(runs=1, disperse_s=12, full_s=12, conditions=conds, workers=1,
                           progress=False)
    assert [r["name"] for r in rows] == ["independent", "aloha"]
    assert all(f"{c}_mean" in r for r in rows for c in RADIO_COLUMNS)
    heard = [r["heard_per_s_mean"] for r in rows]
    assert heard[0] > 0.9 > 0.2 > heard[1]  # p_heard 0.96; p / (k + 1) in the dense patch
    paths = write_radio_study(rows, tmp_path)
    assert (tmp_path / "radio.csv").read_text().count("\n") == 3 and len(paths) == 2
    with pytest.raises(ValueError, match="runs"):
        run_radio_study(runs=0, progress=False)


def test_argos_channel_in_the_start_patch_depends_on_the_tick():
    from kilo_env.baselines.experiments.sensitivity import argos_channel_in_start_patch

    slow = argos_channel_in_start_patch({"radio_tick_s": 0.1}, seed=0, seconds=10, swarms=1)
    fast = argos_channel_in_start_patch({"radio_tick_s": 1 / 31}, seed=0, seconds=10,
                                        swarms=1)
    assert slow[0] < 1.2 < 1.6 < fast[0] <= 2.0  # sends through per robot and second
    assert slow[1] > 0.3 > 0.1 > fast[1]  # mean delay [s]
