"""Sweeps on a pool of workers (experiments.sweep): the same results bit for bit for every
backend and worker count, resume from the episode cache, the command-line options."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np
import pytest

from kilo_env.baselines import make_policy
from kilo_env.baselines.experiments import studies as ex
from kilo_env.baselines.experiments.harness import evaluate
from kilo_env.baselines.experiments.sweep import (
    CACHE_DIR_NAME,
    EpisodeTask,
    add_sweep_arguments,
    clear_cache,
    decode,
    encode,
    policy_fingerprint,
    register_cache_type,
    run_task,
    run_tasks,
    sweep_options,
)

ENV = {"n_robots": 6, "max_cycles": 12}


@register_cache_type  # the cache decodes only registered types
@dataclass(frozen=True)
class _Point:
    x: float
    tag: tuple


def test_cache_encoding_round_trips_exactly():
    value = {
        "f": 0.1 + 0.2, "nan": math.nan, "inf": -math.inf, "i": 3, "b": True, "s": "x",
        "none": None, "np_f": np.float64(1 / 3), "np_i": np.int64(7), "np_b": np.bool_(True),
        "arr": np.array([[1.5, np.nan], [2.0, 1e-300]]), "ints": np.arange(4, dtype=np.int32),
        "bools": np.array([True, False]), "tup": (1, ("a", 2.5)), "list": [1, [2.0]],
        "dc": _Point(0.7, ("k", 1)),
    }
    back = decode(encode(value))
    assert set(back) == set(value)
    for key in ("f", "i", "b", "s", "none", "tup", "list", "dc"):
        assert back[key] == value[key] and type(back[key]) is type(value[key]), key
    assert math.isnan(back["nan"]) and back["inf"] == -math.inf
    for key in ("np_f", "np_i", "np_b"):
        assert back[key] == value[key] and back[key].dtype == value[key].dtype, key
    for key in ("arr", "ints", "bools"):
        assert back[key].dtype == value[key].dtype and back[key].shape == value[key].shape
        np.testing.assert_array_equal(back[key], value[key])
    with pytest.raises(TypeError):
        encode({1: "non-string key"})
    with pytest.raises(TypeError):
        encode(object())


def test_named_policy_on_workers_equals_the_in_process_factory():
    kwargs = {"t_sw": 4}
    inline = evaluate(lambda env: make_policy("individual", env=env, **kwargs), "ind", ENV,
                      episodes=3, seed=5, record_every=3, progress=False)
    one = evaluate("individual", "ind", ENV, episodes=3, seed=5, record_every=3,
                   progress=False, policy_kwargs=kwargs, workers=1)
    two = evaluate("individual", "ind", ENV, episodes=3, seed=5, record_every=3,
                   progress=False, policy_kwargs=kwargs, workers=2)
    assert inline.finals == one.finals == two.finals
    assert inline.timeseries == one.timeseries == two.timeseries
    assert inline.summary() == one.summary() == two.summary()
    assert {r["episode"] for r in two.timeseries} == {0, 1, 2}


def test_factories_run_in_process_only():
    factory = lambda env: make_policy("paper", env=env)  # noqa: E731
    with pytest.raises(ValueError, match="in this process only"):
        evaluate(factory, "paper", ENV, episodes=2, workers=2, progress=False)
    with pytest.raises(ValueError, match="policy_name is required"):
        evaluate(factory, None, ENV, episodes=2, progress=False)
    with pytest.raises(ValueError, match="backend"):
        run_tasks([], backend="dask")
    with pytest.raises(ValueError, match="address"):
        run_tasks([], address="auto")
    with pytest.raises(ValueError, match="workers"):
        run_tasks([], workers=0)


CALLS: list[int] = []


def _counting(task: EpisodeTask):
    CALLS.append(task.index)
    if task.index in FAIL_AT:
        raise KeyboardInterrupt("interrupted")
    return run_task(task)


FAIL_AT: set[int] = set()


def test_an_interrupted_sweep_resumes_without_redoing_finished_episodes(tmp_path):
    tasks = [EpisodeTask("random", ENV, 3, k) for k in range(5)]
    reference = run_tasks(tasks, workers=1)
    CALLS.clear()
    FAIL_AT.clear()
    FAIL_AT.add(3)
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, workers=1, cache_dir=tmp_path, fn=_counting)
    assert CALLS == [0, 1, 2, 3]
    assert len(list(tmp_path.glob("episode-*.json"))) == 3
    CALLS.clear()
    FAIL_AT.clear()
    seen = []
    again = run_tasks(tasks, workers=1, cache_dir=tmp_path, fn=_counting,
                      on_done=lambda task, out: seen.append(task.index))
    assert CALLS == [3, 4], "finished episodes were run again"
    assert sorted(seen) == [0, 1, 2, 3, 4]
    assert [o.final for o in again] == [o.final for o in reference]
    assert [o.rows for o in again] == [o.rows for o in reference]
    CALLS.clear()
    assert [o.rows for o in run_tasks(tasks, cache_dir=tmp_path, fn=_counting)] == [
        o.rows for o in reference]
    assert CALLS == []
    # another task (here: another seed) never takes a cached result
    other = run_tasks([EpisodeTask("random", ENV, 4, 0)], cache_dir=tmp_path, fn=_counting)
    assert CALLS == [0] and other[0].final != reference[0].final
    assert clear_cache(tmp_path) == 6 and not tmp_path.exists()


def test_evaluate_resumes_from_its_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    first = evaluate("paper", None, ENV, episodes=3, seed=1, progress=False, cache_dir=cache)
    files = sorted(cache.glob("episode-*.json"))
    assert len(files) == 3
    files[1].unlink()
    from kilo_env.baselines.experiments import sweep

    stored = []
    original = sweep._Cache.store
    monkeypatch.setattr(sweep._Cache, "store",
                        lambda self, task, out: (stored.append(task.index),
                                                 original(self, task, out)))
    again = evaluate("paper", None, ENV, episodes=3, seed=1, progress=False, cache_dir=cache,
                     workers=2)
    assert stored == [1]
    assert again.finals == first.finals and again.timeseries == first.timeseries


def test_policy_fingerprint_follows_the_model_files(tmp_path):
    assert policy_fingerprint("paper") == ""
    assert policy_fingerprint(f"ppo:{tmp_path / 'missing'}") == ""
    (tmp_path / "model.zip").write_bytes(b"1")
    (tmp_path / ".episodes").mkdir()
    a = policy_fingerprint(f"ppo:{tmp_path}")
    (tmp_path / ".episodes" / "x.json").write_text("{}")  # the cache itself does not count
    assert policy_fingerprint(f"ppo:{tmp_path}") == a
    (tmp_path / "model.zip").write_bytes(b"22")
    assert policy_fingerprint(f"ppo:{tmp_path}") != a


def test_figure_tasks_give_the_same_data_on_any_worker_count():
    runner = ex.ExperimentRunner(2)
    chunks = ex.fig4_plan(runner, (10,), (0.1, 0.5), runs=3, max_steps=20)
    specs = [s for _, s in ex.fig7_plan(runner, 2, 15, n_robots=8)]
    one = ex.ExperimentRunner(2, workers=1).run(chunks + specs)
    two = ex.ExperimentRunner(2, workers=2).run(chunks + specs)
    for a, b in zip(one[:2], two[:2], strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    for a, b in zip(one[2:], two[2:], strict=True):
        assert a.rows == b.rows and a.final == b.final
        np.testing.assert_array_equal(a.positions, b.positions)


def test_figures_resume_from_the_cache(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from kilo_env.baselines.experiments import figures

    parser = argparse.ArgumentParser()
    figures.add_arguments(parser)
    argv = ["--smoke", "--figures", "3,4", "--out", str(tmp_path), "--no-progress"]
    assert figures.run(parser.parse_args(argv + ["--workers", "1", "--keep-episodes"])) == 0
    before = {p.name: p.read_bytes() for p in tmp_path.glob("*.csv")}
    assert (tmp_path / CACHE_DIR_NAME).is_dir()
    calls = []
    monkeypatch.setattr(ex, "simulate", lambda spec: calls.append(spec))
    monkeypatch.setattr(ex, "consensus_on_static_graphs", lambda *a, **k: calls.append(a))
    assert figures.run(parser.parse_args(argv + ["--workers", "1"])) == 0
    assert calls == [], "cached tasks were simulated again"
    assert {p.name: p.read_bytes() for p in tmp_path.glob("*.csv")} == before
    assert not (tmp_path / CACHE_DIR_NAME).exists(), "the cache is removed after success"


def test_sweep_command_line_options(tmp_path):
    parser = add_sweep_arguments(argparse.ArgumentParser())
    args = parser.parse_args([])
    opts = sweep_options(args, tmp_path)
    assert (opts.workers, opts.backend, opts.address) == (None, "process", None)
    assert opts.cache_dir == tmp_path / CACHE_DIR_NAME and not opts.keep
    opts.cache_dir.mkdir()
    (opts.cache_dir / "episode-00000-abc.json").write_text("{}")
    opts.cleanup()
    assert not opts.cache_dir.exists()
    given = sweep_options(parser.parse_args(["--cache-dir", str(tmp_path / "c"), "--workers",
                                             "3", "--backend", "ray", "--address", "auto"]),
                          tmp_path)
    assert given.keep and given.workers == 3 and given.address == "auto"
    assert given.kwargs() == {"workers": 3, "backend": "ray", "address": "auto",
                              "cache_dir": tmp_path / "c"}
    with pytest.raises(ValueError, match="--address needs --backend ray"):
        sweep_options(parser.parse_args(["--address", "auto"]), tmp_path)
    stale = tmp_path / CACHE_DIR_NAME
    stale.mkdir()
    (stale / "episode-00001-x.json").write_text("{}")
    sweep_options(parser.parse_args(["--fresh"]), tmp_path)
    assert not stale.exists()
    for bad in (["--workers", "0"], ["--backend", "dask"]):
        with pytest.raises(SystemExit):
            parser.parse_args(bad)


def test_bad_policy_specs_fail_before_any_worker_starts(tmp_path):
    with pytest.raises(ValueError, match="unknown keyword"):
        evaluate("paper", None, ENV, episodes=2, workers=2, progress=False,
                 policy_kwargs={"no_such_param": 1})
    with pytest.raises(ValueError, match="does not exist"):
        evaluate(f"ppo:{tmp_path / 'missing'}", None, ENV, episodes=2, workers=2,
                 progress=False)
    with pytest.raises(ValueError, match="unknown policy"):
        evaluate("nope", None, ENV, episodes=2, workers=2, progress=False)


def test_interrupted_figures_continue_where_they_stopped(tmp_path, monkeypatch, capsys):
    pytest.importorskip("matplotlib")
    from kilo_env.baselines.experiments import figures

    parser = argparse.ArgumentParser()
    figures.add_arguments(parser)
    ref, out = tmp_path / "ref", tmp_path / "out"
    argv = ["--smoke", "--figures", "3", "--no-progress", "--workers", "1"]
    assert figures.run(parser.parse_args(argv + ["--out", str(ref)])) == 0
    real = ex.simulate
    calls = []

    def flaky(spec):
        calls.append(spec)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(spec)

    monkeypatch.setattr(ex, "simulate", flaky)
    assert figures.run(parser.parse_args(argv + ["--out", str(out)])) == 130
    assert "run the same command again" in capsys.readouterr().err
    assert len(list((out / CACHE_DIR_NAME).glob("*.json"))) == 2
    calls.clear()
    monkeypatch.setattr(ex, "simulate", lambda spec: (calls.append(spec), real(spec))[1])
    assert figures.run(parser.parse_args(argv + ["--out", str(out)])) == 0
    assert len(calls) == len(ex.fig3_plan(ex.ExperimentRunner(0), (6, 10), 1, 30)) - 2
    for csv_file in ref.glob("*.csv"):
        assert (out / csv_file.name).read_bytes() == csv_file.read_bytes(), csv_file.name


def test_the_cache_key_covers_every_file_a_ppo_policy_loads(tmp_path):
    """Issue 19: the key of ``ppo:RUN/model.zip`` covered model.zip only, so after the
    VecNormalize statistics beside it were swapped a rerun on the same cache reported the old
    model's numbers. The key now hashes the content of every file the policy loads (model,
    statistics, config): a swap is seen even with the size and time kept."""
    import os
    import shutil

    pytest.importorskip("stable_baselines3")
    from kilo_env.training.train import train
    from tests.training.conftest import tiny_config

    a, b = tmp_path / "a", tmp_path / "b"
    train(tiny_config(seed=0), a, progress=False, tensorboard=False)
    train(tiny_config(seed=1), b, progress=False, tensorboard=False)
    spec = f"ppo:{a / 'model.zip'}"
    env = {"n_robots": 6, "max_cycles": 16}
    cache = tmp_path / "cache"

    def run(cache_dir):
        return evaluate(spec, None, env, episodes=2, seed=3, progress=False, workers=1,
                        cache_dir=cache_dir).finals

    key = policy_fingerprint(spec)
    before = run(cache)
    # the policy reads its data-only files (policy.json: the statistics; policy.npz)
    for name in ("policy.json", "policy.npz", "vecnormalize.pkl"):
        st = (a / name).stat()
        shutil.copyfile(b / name, a / name)
        os.utime(a / name, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert policy_fingerprint(spec) != key
    fresh = run(None)
    assert fresh != before  # the statistics matter to this model
    assert run(cache) == fresh
    # the config it is read with counts too; a file it does not read does not
    key = policy_fingerprint(spec)
    (a / "tb").mkdir(exist_ok=True)
    (a / "tb" / "notes.txt").write_text("not read by the policy\n")
    assert policy_fingerprint(spec) == key
    (a / "config.json").write_text((a / "config.json").read_text() + "\n")
    assert policy_fingerprint(spec) != key
