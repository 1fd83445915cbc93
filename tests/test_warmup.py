"""``kilo_env.warmup`` and the ``auto`` backend: a first run on a machine without compiled
kernels steps at once on numpy while one background process compiles them; later processes
start compiled, on the same trajectory bit for bit (issue 20, the quick first run)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from kilo_env import backend as kb

CHILD = """
import hashlib, time
import numpy as np
t0 = time.perf_counter()
import kilo_env
from kilo_env import backend
env = kilo_env.parallel_env(field="random")
obs, _ = env.reset(seed=3)
first = time.perf_counter() - t0
rng = np.random.default_rng(0)
h = hashlib.sha256()
for _ in range(30):
    obs, rewards, *_ = env.step({a: np.array([rng.integers(4), rng.integers(6), rng.integers(4)])
                                for a in env.agents})
    for a in env.agents:
        h.update(obs[a].tobytes()); h.update(np.float64(rewards[a]).tobytes())
print(backend.get_backend(), h.hexdigest(), round(first, 3))
"""


def _child(cache):
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}
    env.update(NUMBA_CACHE_DIR=str(cache), KILO_ENV_BACKEND="auto")
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True,
                          text=True, timeout=600, check=True)
    backend, digest, _ = proc.stdout.split()
    return backend, digest, proc.stderr


@pytest.mark.skipif(not kb.HAVE_NUMBA, reason="the warm-up compiles numba kernels")
def test_a_cold_machine_runs_numpy_now_and_compiled_later_on_the_same_trajectory(tmp_path):
    backend, cold, err = _child(tmp_path)
    assert backend == "numpy"
    assert "background process compiles the numba kernels" in err
    assert len(err.strip().splitlines()) == 1
    backend, again, err = _child(tmp_path)  # while it compiles: numpy, no second warm-up
    assert backend == "numpy" and again == cold
    t0 = time.perf_counter()
    stamp = tmp_path / kb.STAMP_NAME
    while not stamp.is_file() and time.perf_counter() - t0 < 900:
        time.sleep(0.5)
    data = json.loads(stamp.read_text())
    assert data["cpu_s"] > 0 and data["key"] == kb.kernels_key()
    log = (tmp_path / "kilo_env-kernels.log").read_text()
    assert log.count("kernels compiled") == 1  # one warm-up, not one per process
    t0 = time.perf_counter()
    while (tmp_path / kb.WARMUP_LOCK).exists() and time.perf_counter() - t0 < 60:
        time.sleep(0.1)
    assert not (tmp_path / kb.WARMUP_LOCK).exists()
    backend, warm, err = _child(tmp_path)
    assert backend == "numba" and err == ""
    assert warm == cold  # bit for bit: observations and rewards of 30 steps


def test_a_stale_lock_does_not_stop_a_warm_up(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    (tmp_path / kb.WARMUP_LOCK).write_text(str(proc.pid))
    assert not kb.warmup_running()  # its process is gone
    (tmp_path / kb.WARMUP_LOCK).write_text(str(os.getpid()))
    assert kb.warmup_running()
