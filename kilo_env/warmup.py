"""``python -m kilo_env.warmup``: compile the numba kernels of a default run into numba's
cache, in the background, then write the stamp that makes later processes start compiled.

Started by :func:`kilo_env.backend.start_warmup` when a process in ``auto`` mode finds no
compiled kernels (that process runs the numpy backend meanwhile). At most one runs per cache:
it holds :data:`~kilo_env.backend.WARMUP_LOCK` (its pid) while it compiles. It plays what a
default run calls: a few steps of the default ParallelEnv and of a small :class:`KiloVecEnv`
(the training env), their observations, rewards and metrics. The stamp
(:data:`~kilo_env.backend.STAMP_NAME`) holds :func:`~kilo_env.backend.kernels_key` and the
compile's wall and CPU seconds.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["main"]


def _take_lock(folder: Path) -> Path | None:
    """The lock file, created with this pid; None if a live warm-up holds it."""
    from kilo_env import backend as kb

    lock = folder / kb.WARMUP_LOCK
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            if kb.warmup_running():
                return None
            lock.unlink(missing_ok=True)  # a stale lock: its process is gone
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        return lock
    return None


def compile_default_run() -> None:
    """Build and step what a default run uses, on the numba backend."""
    import numpy as np

    import kilo_env
    from kilo_env.vec_env import KiloVecEnv

    env = kilo_env.parallel_env()
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    env.metrics()
    vec = KiloVecEnv(n_swarms=2, field="random")
    vec.reset()
    for _ in range(3):
        vec.step(np.zeros((vec.num_envs, 3), dtype=np.int64))


def main() -> int:
    from kilo_env import backend as kb

    if not kb.HAVE_NUMBA:
        return 0
    kb.set_backend("numba")
    folder = kb.stamp_dir()
    folder.mkdir(parents=True, exist_ok=True)
    lock = _take_lock(folder)
    if lock is None:
        return 0
    try:
        try:
            os.nice(10)  # the user's own process first
        except (OSError, AttributeError):  # no nice on this system
            pass
        t0, c0 = time.perf_counter(), time.process_time()
        compile_default_run()
        stamp = {"key": kb.kernels_key(), "numba": kb.NUMBA_VERSION,
                 "wall_s": round(time.perf_counter() - t0, 3),
                 "cpu_s": round(time.process_time() - c0, 3)}
        fd, name = tempfile.mkstemp(dir=folder, prefix=".kilo_env-kernels.", suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            json.dump(stamp, fh)
        os.replace(name, folder / kb.STAMP_NAME)
        print(f"kilo_env: kernels compiled in {stamp['wall_s']:.1f} s", file=sys.stderr)
    finally:
        lock.unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
