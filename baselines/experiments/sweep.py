"""Run many seeded tasks (episodes, Monte Carlo chunks) on a pool of workers: in this process,
local processes, or a Ray cluster.

Every episode -- of the evaluation harness, of the figure studies and of the figures -- is an
:class:`EpisodeTask` (policy spec, env keywords, run seed, episode index) played by
:func:`run_task`, and is seeded from ``(seed, index)`` alone, so its result is the same bit for
bit whatever the backend, the worker count or the order in which episodes finish.
:func:`run_tasks` also runs other frozen-dataclass tasks through any picklable module-level
function (Fig. 4's chunks of swarms, :mod:`kilo_env.baselines.experiments.studies`).

Resume: with ``cache_dir`` every finished task is written there atomically as one JSON file
(named by a hash of the task and of the function that runs it), and a sweep restarted after
an interruption only runs the tasks that are missing. JSON keeps floats exactly (``repr``
round-trips), and numpy arrays, numpy scalars, tuples and dataclasses are tagged with their
types, so a result read back from the cache equals the one computed.

Command lines add the options with :func:`add_sweep_arguments` and read them back with
:func:`sweep_options` (see docs/SCALING.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import importlib
import json
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.checks import int_at_least, positive_int

__all__ = [
    "BACKENDS",
    "CACHE_DIR_NAME",
    "RADIAL_BINS",
    "EpisodeResult",
    "EpisodeTask",
    "SweepOptions",
    "add_sweep_arguments",
    "clear_cache",
    "decode",
    "default_workers",
    "encode",
    "policy_fingerprint",
    "run_task",
    "run_tasks",
    "sweep_options",
]

BACKENDS = ("process", "ray")
CACHE_DIR_NAME = ".episodes"
"""Default cache folder inside a command's ``--out`` folder."""


RADIAL_BINS = np.linspace(0.0, 0.7, 29)
"""Radius bins [m] of :attr:`EpisodeTask.radial` (``metrics.radial_distribution``'s default,
2.5 cm wide; the paper's Fig. 5a)."""


@dataclass(frozen=True)
class EpisodeTask:
    """One seeded episode of a named policy on an env configuration (all JSON-able): the one
    episode task of the harness, the figure studies and the figures.

    The env is ``kilo_env.parallel_env(**env_kwargs)``, the policy
    ``make_policy(policy, env=env, **policy_kwargs)`` (:func:`kilo_env.baselines.make_policy`),
    and env and policy are seeded with ``episode_seed(seed, index)``."""

    policy: str
    """A :func:`kilo_env.baselines.make_policy` name: ``paper``, ..., ``ppo:PATH``."""
    env_kwargs: dict[str, Any]
    seed: int
    """The run seed; the episode is seeded with ``episode_seed(seed, index)``."""
    index: int
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    record_every: int = 1
    """Keep the metrics of every this many steps (and of the last step)."""
    policy_fingerprint: str = ""
    """Sizes and times of a trained model's files (:func:`policy_fingerprint`), so that a
    cached episode of an older model is never reused."""
    phases: bool = False
    """Add the paper's controller's phase counts (``n_dispersing``, ...) to every row."""
    radial: bool = False
    """Also record the radial distribution of the positions (:data:`RADIAL_BINS`) at every
    recorded step."""

    def __hash__(self) -> int:  # the dict fields are compared by value
        return hash(json.dumps(encode(self), sort_keys=True))

    def key(self) -> str:
        """A stable name for the task's cached result."""
        return _task_key(self, run_task)


@dataclass
class EpisodeResult:
    """What one episode recorded."""

    final: dict[str, float]
    """``env.metrics()`` of the final state."""
    rows: list[dict[str, float]]
    """The metrics of every recorded step (plus phase counts if :attr:`EpisodeTask.phases`)."""
    positions: np.ndarray | None = None
    """Final true positions ``(N, 2)`` [m]."""
    estimates: np.ndarray | None = None
    """Final estimates ``(N,)``."""
    radial: list[np.ndarray] = field(default_factory=list)
    """Radial histogram counts at every recorded step (if :attr:`EpisodeTask.radial`)."""


_POLICY_CACHE: dict[str, Any] = {}
"""Trained models loaded in this process (keyed by spec + fingerprint; at most 2 kept)."""


def _cached_policy(task: EpisodeTask, env: Any) -> Any:
    """``make_policy(task.policy, env=env, **task.policy_kwargs)``; a trained model is loaded
    once per process (:data:`_POLICY_CACHE`)."""
    from kilo_env.baselines import make_policy

    if ":" not in task.policy:  # scripted policies are cheap: a fresh one every episode
        return make_policy(task.policy, env=env, **task.policy_kwargs)
    key = json.dumps([task.policy, task.policy_kwargs, task.policy_fingerprint,
                      task.env_kwargs], sort_keys=True, default=str)
    if key not in _POLICY_CACHE:
        while len(_POLICY_CACHE) >= 2:
            _POLICY_CACHE.pop(next(iter(_POLICY_CACHE)))
        _POLICY_CACHE[key] = make_policy(task.policy, env=env, **task.policy_kwargs)
    return _POLICY_CACHE[key]


def run_task(task: EpisodeTask) -> EpisodeResult:
    """Play one episode (in whatever process this runs)."""
    import kilo_env
    from kilo_env.baselines.paper import Phase
    from kilo_env.baselines.policy import episode_seed, run_episode
    from kilo_env.metrics import radial_distribution

    env = kilo_env.parallel_env(**task.env_kwargs)
    policy = _cached_policy(task, env)
    rows: list[dict[str, float]] = []
    radial: list[np.ndarray] = []

    def record(env_: Any, t: int) -> None:
        if t % task.record_every and env_.agents:
            return
        row = env_.metrics()
        if task.phases:
            counts = np.bincount(policy.phase, minlength=len(Phase))
            for ph in Phase:
                row[f"n_{ph.name.lower()}"] = int(counts[ph])
        rows.append(row)
        if task.radial:
            radial.append(radial_distribution(env_.positions, bins=RADIAL_BINS)[0])

    final = run_episode(env, policy, seed=episode_seed(task.seed, task.index), on_step=record)
    result = EpisodeResult(final, rows, env.positions, env.estimates, radial)
    env.close()
    return result


def policy_fingerprint(spec: str) -> str:
    """For ``ppo:PATH`` / ``rllib:PATH``: a hash of the names, sizes and modification times of
    the files at PATH (a folder: every file below it, hidden ones left out); ``""`` for
    scripted policies or a missing path."""
    if ":" not in spec:
        return ""
    path = Path(spec.split(":", 1)[1])
    if not path.exists():
        return ""
    files = [path] if path.is_file() else sorted(
        p for p in path.rglob("*")
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(path).parts))
    digest = hashlib.sha256()
    for p in files:
        st = p.stat()
        digest.update(f"{p.relative_to(path) if p != path else p.name}:{st.st_size}:"
                      f"{st.st_mtime_ns};".encode())
    return digest.hexdigest()[:16]


def default_workers() -> int:
    """All local cores (the ones this process may run on)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


# ----------------------------------------------------------------------------- running


def run_tasks(
    tasks: Sequence[Any],
    workers: int | None = None,
    backend: str = "process",
    address: str | None = None,
    cache_dir: str | os.PathLike | None = None,
    on_done: Callable[[Any, Any], None] | None = None,
    fn: Callable[[Any], Any] = run_task,
) -> list[Any]:
    """``fn(task)`` for every task, in task order.

    Args:
        tasks: frozen dataclasses (JSON-able fields), e.g. :class:`EpisodeTask`.
        workers: parallel workers. Process backend: default all local cores, 1 runs in this
            process. Ray backend: at most this many tasks at once (default: as many as the
            cluster's CPUs take).
        backend: ``"process"`` (local processes, spawned) or ``"ray"``
            (``ray.init(address=address)``; a Ray already initialised in this process is
            reused; without an address a local Ray with ``workers`` CPUs is started).
        cache_dir: where finished tasks are kept, so an interrupted sweep resumes.
        on_done: called in this process with ``(task, result)`` as each task finishes, cached
            ones first (progress bars).
        fn: a module-level (picklable) function that runs one task.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None:
        workers = int_at_least("workers", workers, 1)
    if address is not None and backend != "ray":
        raise ValueError("address is only used with backend='ray'")
    cache = _Cache(cache_dir, fn)
    results: dict[int, Any] = {}
    todo = []
    for k, task in enumerate(tasks):
        hit = cache.load(task)
        if hit is None:
            todo.append(k)
        else:
            results[k] = hit
            if on_done is not None:
                on_done(task, hit)

    def finish(k: int, outcome: Any) -> None:
        results[k] = outcome
        cache.store(tasks[k], outcome)
        if on_done is not None:
            on_done(tasks[k], outcome)

    if not todo:
        pass
    elif backend == "ray":
        _run_ray(fn, tasks, todo, workers, address, finish)
    else:
        n_workers = min(default_workers() if workers is None else workers, len(todo))
        if n_workers == 1:
            for k in todo:
                finish(k, fn(tasks[k]))
        else:
            _run_processes(fn, tasks, todo, n_workers, finish)
    return [results[k] for k in range(len(tasks))]


def _sim_backend() -> str:
    from kilo_env import backend as kb

    return kb.get_backend()


def _call(fn: Callable[[Any], Any], task: Any, sim_backend: str) -> Any:
    """Run ``fn(task)`` in a worker with this process's simulation backend (numba/numpy)."""
    from kilo_env import backend as kb

    with kb.use_backend(sim_backend):
        return fn(task)


def _run_processes(fn, tasks, todo, n_workers, finish) -> None:
    backend = _sim_backend()
    pool = ProcessPoolExecutor(max_workers=n_workers, mp_context=get_context("spawn"))
    try:
        pending = {pool.submit(_call, fn, tasks[k], backend): k for k in todo}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                finish(pending.pop(fut), fut.result())
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_ray(fn, tasks, todo, workers, address, finish) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("backend='ray' needs Ray: pip install -e '.[scale]'") from None
    if not ray.is_initialized():
        options: dict[str, Any] = {"log_to_driver": False, "include_dashboard": False}
        if address is None:
            options["num_cpus"] = workers or default_workers()
        ray.init(address=address, **options)
    window = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    remote = ray.remote(num_cpus=1, max_retries=2)(_call)
    backend = _sim_backend()
    queue = list(todo)
    pending: dict[Any, int] = {}
    try:
        while queue or pending:
            while queue and len(pending) < window:
                k = queue.pop(0)
                pending[remote.remote(fn, tasks[k], backend)] = k
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                finish(pending.pop(ref), ray.get(ref))
    finally:
        for ref in pending:  # interrupted: stop what is still running
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - already finished or gone
                pass


# ----------------------------------------------------------------------------- the cache


def _task_key(task: Any, fn: Callable[[Any], Any]) -> str:
    text = json.dumps({"fn": f"{fn.__module__}.{fn.__qualname__}", "task": encode(task)},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _task_name(task: Any) -> str:
    index = getattr(task, "index", None)
    kind = type(task).__name__.lower()
    return f"episode-{index:05d}" if isinstance(index, int) else kind


class _Cache:
    """Finished tasks as JSON files under ``root`` (no-op without a root)."""

    def __init__(self, root: str | os.PathLike | None, fn: Callable[[Any], Any]):
        self.root = None if root is None else Path(root)
        self.fn = fn

    def _path(self, task: Any) -> Path:
        return self.root / f"{_task_name(task)}-{_task_key(task, self.fn)}.json"

    def load(self, task: Any) -> Any | None:
        if self.root is None:
            return None
        path = self._path(task)
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):  # missing, or unreadable: run the task again
            return None
        if data.get("task") != json.loads(json.dumps(encode(task))):
            return None  # a hash collision or a stale file: never trust it
        return decode(data["result"])

    def store(self, task: Any, result: Any) -> None:
        if self.root is None:
            return
        from kilo_env.atomic import atomic_write

        self.root.mkdir(parents=True, exist_ok=True)
        with atomic_write(self._path(task)) as fh:
            json.dump({"task": encode(task), "result": encode(result)}, fh)


def clear_cache(root: str | os.PathLike) -> int:
    """Remove the cached task files in ``root`` (and ``root`` if then empty); returns how
    many files were removed. Other files are left alone."""
    root = Path(root)
    if not root.is_dir():
        return 0
    removed = 0
    for path in root.glob("*.json"):
        path.unlink(missing_ok=True)
        removed += 1
    try:
        root.rmdir()
    except OSError:
        pass
    return removed


def encode(value: Any) -> Any:
    """``value`` as JSON-able data that :func:`decode` turns back into an equal value
    (dicts with string keys, lists, tuples, numpy arrays and scalars, dataclasses)."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.generic):
        return {"__np__": value.dtype.str, "v": encode(value.item())}
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else {"__float__": repr(value)}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise TypeError(f"cannot cache arrays of dtype {value.dtype}")
        return {"__ndarray__": value.dtype.str, "shape": list(value.shape),
                "data": [encode(x) for x in value.ravel().tolist()]}
    if isinstance(value, tuple):
        return {"__tuple__": [encode(v) for v in value]}
    if isinstance(value, list):
        return [encode(v) for v in value]
    if isinstance(value, dict):
        if not all(isinstance(k, str) for k in value):
            raise TypeError("cannot cache dicts with non-string keys")
        if any(k.startswith("__") for k in value):
            raise TypeError("cannot cache dicts with keys starting with '__'")
        return {k: encode(v) for k, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        cls = type(value)
        return {"__dataclass__": f"{cls.__module__}:{cls.__qualname__}",
                "fields": {f.name: encode(getattr(value, f.name))
                           for f in dataclasses.fields(value)}}
    raise TypeError(f"cannot cache a {type(value).__name__}")


def decode(data: Any) -> Any:
    """The inverse of :func:`encode`."""
    if isinstance(data, list):
        return [decode(v) for v in data]
    if not isinstance(data, dict):
        return data
    if "__np__" in data:
        return np.dtype(data["__np__"]).type(decode(data["v"]))
    if "__float__" in data:
        return float(data["__float__"])
    if "__ndarray__" in data:
        flat = [decode(x) for x in data["data"]]
        return np.array(flat, dtype=np.dtype(data["__ndarray__"])).reshape(data["shape"])
    if "__tuple__" in data:
        return tuple(decode(v) for v in data["__tuple__"])
    if "__dataclass__" in data:
        module, name = data["__dataclass__"].split(":")
        cls: Any = importlib.import_module(module)
        for part in name.split("."):
            cls = getattr(cls, part)
        return cls(**{k: decode(v) for k, v in data["fields"].items()})
    return {k: decode(v) for k, v in data.items()}


# ----------------------------------------------------------------------------- command lines


def add_sweep_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--workers``, ``--backend``, ``--address``, ``--cache-dir``, ``--keep-episodes`` and
    ``--fresh`` (read back with :func:`sweep_options`)."""
    group = parser.add_argument_group(
        "workers", "Episodes run in parallel; results are identical for any backend and "
        "worker count. Finished episodes are cached (OUT/.episodes), so an interrupted run "
        "continues where it stopped when started again with the same --out.")
    group.add_argument("--workers", type=positive_int, default=None, metavar="N",
                       help="parallel workers (default: all local cores for --backend "
                       "process; all the cluster's CPUs for --backend ray); 1 runs in this "
                       "process")
    group.add_argument("--backend", choices=BACKENDS, default="process",
                       help="process: local processes (default); ray: a Ray cluster "
                       "(pip install -e '.[scale]')")
    group.add_argument("--address", default=None, metavar="ADDR",
                       help="Ray cluster address for --backend ray, e.g. auto or "
                       "HEAD_IP:6379 (default: start a local Ray)")
    group.add_argument("--cache-dir", type=Path, default=None, metavar="DIR",
                       help=f"where finished episodes are kept (default OUT/{CACHE_DIR_NAME}, "
                       "removed after a successful run; a given folder is kept)")
    group.add_argument("--keep-episodes", action="store_true",
                       help="keep the episode cache after a successful run")
    group.add_argument("--fresh", action="store_true",
                       help="ignore and delete cached episodes of an earlier run first")
    return parser


@dataclass
class SweepOptions:
    """The worker / resume options of one command (see :func:`sweep_options`)."""

    workers: int | None = None
    backend: str = "process"
    address: str | None = None
    cache_dir: Path | None = None
    keep: bool = False
    """Keep ``cache_dir`` after :meth:`cleanup`."""

    def kwargs(self) -> dict[str, Any]:
        """Keywords for :func:`~.harness.evaluate` and :func:`run_tasks`."""
        return {"workers": self.workers, "backend": self.backend, "address": self.address,
                "cache_dir": self.cache_dir}

    def cleanup(self) -> None:
        """After a successful run: remove the episode cache unless it is to be kept."""
        if self.cache_dir is not None and not self.keep:
            clear_cache(self.cache_dir)


def sweep_options(args: argparse.Namespace, out_dir: str | os.PathLike | None
                  ) -> SweepOptions:
    """The :class:`SweepOptions` of ``args`` (parsed with :func:`add_sweep_arguments`;
    missing attributes take their defaults). The cache defaults to ``out_dir/.episodes``
    (removed by :meth:`SweepOptions.cleanup`); ``--fresh`` empties it now. Raises ValueError
    for inconsistent options."""
    workers = getattr(args, "workers", None)
    backend = getattr(args, "backend", "process") or "process"
    address = getattr(args, "address", None)
    if backend not in BACKENDS:
        raise ValueError(f"--backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None:
        workers = int_at_least("--workers", workers, 1)
    if address is not None and backend != "ray":
        raise ValueError("--address needs --backend ray")
    cache = getattr(args, "cache_dir", None)
    keep = bool(getattr(args, "keep_episodes", False)) or cache is not None
    if cache is None and out_dir is not None:
        cache = Path(out_dir) / CACHE_DIR_NAME
    if cache is not None and getattr(args, "fresh", False):
        clear_cache(cache)
    return SweepOptions(workers, backend, address, None if cache is None else Path(cache),
                        keep)
