"""Run many seeded episodes on a pool of workers: in-process, local processes, or Ray.

Every episode is an :class:`EpisodeTask` (policy spec, env keywords, run seed, episode index)
and is seeded from ``(seed, index)`` alone, so its result is the same bit for bit whatever
the backend, the worker count or the order episodes finish in. With ``cache_dir`` every
finished episode is written there atomically, and a sweep restarted after an interruption
only runs the episodes that are missing.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

BACKENDS = ("process", "ray")


@dataclass(frozen=True)
class EpisodeTask:
    """One seeded episode of a named policy on an env configuration (all JSON-able)."""

    policy: str
    env_kwargs: dict[str, Any]
    seed: int
    index: int
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    record_every: int = 1

    def key(self) -> str:
        """A stable name for the task's cached result."""
        text = json.dumps(asdict(self), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass
class EpisodeOutcome:
    """The final metrics and the recorded metrics rows of one episode."""

    final: dict[str, float]
    rows: list[dict[str, float]]


def run_task(task: EpisodeTask) -> EpisodeOutcome:
    """Play one episode (in whatever process this runs)."""
    import kilo_env
    from baselines import make_policy
    from baselines.harness import episode_seed
    from baselines.policy import run_episode

    env = kilo_env.parallel_env(**task.env_kwargs)
    policy = make_policy(task.policy, env=env, **task.policy_kwargs)
    rows: list[dict[str, float]] = []

    def record(env_: Any, t: int) -> None:
        if t % task.record_every == 0 or not env_.agents:
            rows.append({"episode": task.index, **env_.metrics()})

    final = run_episode(env, policy, seed=episode_seed(task.seed, task.index), on_step=record)
    env.close()
    return EpisodeOutcome(final, rows)


def default_workers() -> int:
    """All local cores."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


def run_tasks(
    tasks: Sequence[EpisodeTask],
    workers: int | None = None,
    backend: str = "process",
    address: str | None = None,
    cache_dir: str | os.PathLike | None = None,
    on_done: Callable[[EpisodeTask, EpisodeOutcome], None] | None = None,
) -> list[EpisodeOutcome]:
    """Outcomes of ``tasks``, in task order.

    Args:
        workers: parallel workers (default all local cores; 1 runs in this process).
        backend: ``"process"`` (local processes) or ``"ray"`` (``ray.init(address=address)``;
            a running local Ray is reused).
        cache_dir: where finished episodes are kept, so an interrupted sweep resumes.
        on_done: called in this process as each episode finishes (progress bars).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if address is not None and backend != "ray":
        raise ValueError("address is only used with backend='ray'")
    cache = _Cache(cache_dir)
    results: dict[int, EpisodeOutcome] = {}
    todo = []
    for k, task in enumerate(tasks):
        hit = cache.load(task)
        if hit is None:
            todo.append(k)
        else:
            results[k] = hit
            if on_done is not None:
                on_done(task, hit)

    def finish(k: int, outcome: EpisodeOutcome) -> None:
        results[k] = outcome
        cache.store(tasks[k], outcome)
        if on_done is not None:
            on_done(tasks[k], outcome)

    n_workers = default_workers() if workers is None else workers
    if not todo:
        pass
    elif backend == "ray":
        _run_ray(tasks, todo, n_workers, address, finish)
    elif n_workers == 1 or len(todo) == 1:
        for k in todo:
            finish(k, run_task(tasks[k]))
    else:
        with ProcessPoolExecutor(max_workers=min(n_workers, len(todo)),
                                 mp_context=get_context("spawn")) as pool:
            pending = {pool.submit(run_task, tasks[k]): k for k in todo}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    finish(pending.pop(fut), fut.result())
    return [results[k] for k in range(len(tasks))]


def _run_ray(tasks, todo, n_workers, address, finish) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("backend='ray' needs Ray: pip install -e '.[scale]'") from None
    if not ray.is_initialized():
        ray.init(address=address, **({} if address else {"num_cpus": n_workers}),
                 log_to_driver=False)
    remote = ray.remote(run_task)
    pending = {remote.remote(tasks[k]): k for k in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            finish(pending.pop(ref), ray.get(ref))


class _Cache:
    """Finished episodes as JSON files under ``root`` (no-op without a root)."""

    def __init__(self, root: str | os.PathLike | None):
        self.root = None if root is None else Path(root)

    def _path(self, task: EpisodeTask) -> Path:
        return self.root / f"episode-{task.index:05d}-{task.key()}.json"

    def load(self, task: EpisodeTask) -> EpisodeOutcome | None:
        if self.root is None:
            return None
        path = self._path(task)
        if not path.exists():
            return None
        data = json.loads(path.read_text())
        return EpisodeOutcome(data["final"], data["rows"])

    def store(self, task: EpisodeTask, outcome: EpisodeOutcome) -> None:
        if self.root is None:
            return
        from kilo_env.atomic import atomic_write

        with atomic_write(self._path(task)) as fh:
            json.dump({"task": asdict(task), "final": outcome.final, "rows": outcome.rows}, fh)
