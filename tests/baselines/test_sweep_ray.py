"""The Ray backend of experiments.sweep gives exactly the results of local processes and of one
worker, and resumes from the same cache (a local Ray with 2 CPUs)."""

from __future__ import annotations

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from kilo_env.baselines.experiments import studies as ex  # noqa: E402
from kilo_env.baselines.experiments import sweep  # noqa: E402
from kilo_env.baselines.experiments.harness import evaluate  # noqa: E402

ENV = {"n_robots": 6, "max_cycles": 12}


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    if started:
        ray.shutdown()


def test_ray_backend_equals_processes_and_one_worker():
    runs = {}
    for label, kwargs in (("one", {"workers": 1}), ("processes", {"workers": 2}),
                          ("ray", {"backend": "ray"}), ("ray1", {"backend": "ray",
                                                                 "workers": 1})):
        runs[label] = evaluate("paper", None, ENV, episodes=4, seed=9, record_every=4,
                               progress=False, **kwargs)
    ref = runs["one"]
    for label, result in runs.items():
        assert result.finals == ref.finals, label
        assert result.timeseries == ref.timeseries, label


def test_figure_tasks_on_ray_equal_one_worker():
    runner = ex.ExperimentRunner(4)
    tasks = (ex.fig4_plan(runner, (12,), (0.2,), runs=3, max_steps=15)
             + [s for _, s in ex.fig5_plan(runner, 2, 12, n_robots=6)])
    local = ex.ExperimentRunner(4, workers=1).run(tasks)
    on_ray = ex.ExperimentRunner(4, backend="ray").run(tasks)
    for key in local[0]:
        np.testing.assert_array_equal(local[0][key], on_ray[0][key])
    for a, b in zip(local[1:], on_ray[1:], strict=True):
        assert a.rows == b.rows and a.final == b.final
        np.testing.assert_array_equal(a.estimates, b.estimates)
        assert all(np.array_equal(x, y) for x, y in zip(a.radial, b.radial, strict=True))


def test_ray_resumes_from_the_cache(tmp_path, monkeypatch):
    first = evaluate("random", None, ENV, episodes=4, seed=2, progress=False, workers=1,
                     cache_dir=tmp_path)
    files = sorted(tmp_path.glob("episode-*.json"))
    for path in files[2:]:
        path.unlink()
    stored = []
    original = sweep._Cache.store
    monkeypatch.setattr(sweep._Cache, "store",
                        lambda self, task, out: (stored.append(task.index),
                                                 original(self, task, out)))
    again = evaluate("random", None, ENV, episodes=4, seed=2, progress=False, backend="ray",
                     cache_dir=tmp_path)
    assert sorted(stored) == [2, 3]
    assert again.finals == first.finals and again.timeseries == first.timeseries
