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
types, so a result read back from the cache equals the one computed. Reading a cache file
never imports or runs anything named in it: :func:`decode` builds only the dataclasses
registered with :func:`register_cache_type` (this module's results and tasks, Fig. 4's
chunks), and a file that does not decode to a plausible result of its task (unknown type,
bad JSON, wrong fields, truncated) is a cache miss -- the task runs again, with a warning.
Cache files are named ``episode-NNNNN-HASH.json`` / ``KIND-HASH.json``;
:func:`clear_cache` (``--fresh``, the clean-up after a run) removes only files so named.

Interrupts: when the caller is interrupted (Ctrl-C, or SIGTERM turned into an exception by
the command line), the worker processes are terminated at once rather than left to finish
their episodes; workers ignore SIGINT themselves, so a Ctrl-C in a terminal (sent to the
whole process group) stops the sweep in the caller only, without worker tracebacks.

Command lines add the options with :func:`add_sweep_arguments` and read them back with
:func:`sweep_options` (see docs/SCALING.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import re
import signal
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.checks import int_at_least, positive_int, seed_arg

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
    "is_cache_file",
    "max_local_workers",
    "policy_fingerprint",
    "register_cache_type",
    "run_task",
    "path_arg",
    "run_tasks",
    "seed_arg",
    "sweep_options",
]

BACKENDS = ("process", "ray")
CACHE_DIR_NAME = ".episodes"
"""Default cache folder inside a command's ``--out`` folder."""


RADIAL_BINS = np.linspace(0.0, 0.7, 29)
"""Radius bins [m] of :attr:`EpisodeTask.radial` (``metrics.radial_distribution``'s default,
2.5 cm wide; the paper's Fig. 5a)."""


_CACHE_TYPES: dict[str, type] = {}
"""The dataclasses :func:`decode` may build, by their tag ``"module:qualname"`` (the allow-list;
nothing else named in a cache file is ever imported or constructed)."""


def _type_tag(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def register_cache_type(cls: type) -> type:
    """Allow :func:`decode` to build the dataclass ``cls`` (a class decorator; returns ``cls``).

    Only this project's own result and task types are registered (:class:`EpisodeResult`,
    :class:`EpisodeTask`, ``studies.ConsensusChunk``); a cache file naming any other type is
    a cache miss."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"only dataclasses can be cached, got {cls!r}")
    _CACHE_TYPES[_type_tag(cls)] = cls
    return cls


@register_cache_type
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
    """A hash of every file a trained policy loads (:func:`policy_fingerprint`), so that a
    cached episode of another model, or of other statistics beside it, is never reused."""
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

    def valid_result(self, result: Any) -> bool:
        """Whether ``result`` (read from a cache file) has the shape of this task's
        :class:`EpisodeResult`."""
        return (isinstance(result, EpisodeResult) and _is_metrics(result.final)
                and isinstance(result.rows, list) and all(map(_is_metrics, result.rows))
                and all(a is None or isinstance(a, np.ndarray)
                        for a in (result.positions, result.estimates))
                and isinstance(result.radial, list)
                and all(isinstance(a, np.ndarray) for a in result.radial))


def _is_metrics(value: Any) -> bool:
    return isinstance(value, dict) and all(
        isinstance(k, str) and isinstance(v, int | float | np.number) for k, v in value.items())


@register_cache_type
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


def run_task(task: EpisodeTask,
             extra: Callable[[Any, int, dict[str, float]], dict[str, float]] | None = None,
             ) -> EpisodeResult:
    """Play one episode (in whatever process this runs). ``extra(env, t, row)``: more columns
    for every recorded row of metrics (:mod:`.trace`)."""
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
        if extra is not None:
            row.update(extra(env_, t, row))
        rows.append(row)
        if task.radial:
            radial.append(radial_distribution(env_.positions, bins=RADIAL_BINS)[0])

    final = run_episode(env, policy, seed=episode_seed(task.seed, task.index), on_step=record)
    result = EpisodeResult(final, rows, env.positions, env.estimates, radial)
    env.close()
    return result


def policy_fingerprint(spec: str) -> str:
    """For ``KIND:PATH`` policies (``ppo:``, ``rllib:``): a hash of the content of every file
    the policy loads, as its kind lists them (``loaded_files(PATH)`` of the factory's class:
    for ``ppo:`` the model ``.zip``, the VecNormalize ``.pkl`` beside it and ``config.json``;
    a missing one counts as missing). A kind that does not list them: the names, sizes and
    modification times of the files at PATH (a folder: every file below it, hidden ones left
    out). ``""`` for scripted policies or a missing path."""
    if ":" not in spec:
        return ""
    kind, _, arg = spec.partition(":")
    path = Path(arg)
    if not path.exists():
        return ""
    digest = hashlib.sha256()
    files = _loaded_files(kind, arg)
    if files is not None:
        for p in files:
            digest.update(f"{p}:".encode())
            digest.update(_content_hash(p).encode() + b";")
        return digest.hexdigest()[:16]
    files = [path] if path.is_file() else sorted(
        p for p in path.rglob("*")
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(path).parts))
    for p in files:
        st = p.stat()
        digest.update(f"{p.relative_to(path) if p != path else p.name}:{st.st_size}:"
                      f"{st.st_mtime_ns};".encode())
    return digest.hexdigest()[:16]


def _loaded_files(kind: str, arg: str) -> list[Path] | None:
    """The files the policy ``KIND:ARG`` loads (its factory's ``loaded_files``, or that of
    the class the factory is a method of), or None when the kind does not say (or cannot
    load: an extra missing, no model at ``arg``)."""
    from kilo_env.baselines.policy import policy_kind

    try:
        factory = policy_kind(kind)
    except ValueError:
        return None
    lister = getattr(factory, "loaded_files", None) or getattr(
        getattr(factory, "__self__", None), "loaded_files", None)
    if lister is None:
        return None
    try:
        return [Path(p) for p in lister(arg)]
    except (ValueError, NotImplementedError):
        return None


def _content_hash(path: Path) -> str:
    """sha256 of a file's bytes; ``"missing"`` when there is no file."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                digest.update(chunk)
    except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
        return "missing"
    return digest.hexdigest()


def default_workers() -> int:
    """All local cores (the ones this process may run on)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def max_local_workers() -> int:
    """Most local worker processes a command line may ask for: 8 per core (more only
    thrash; every process holds its own simulator and interpreter)."""
    return 8 * default_workers()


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


def _worker_init() -> None:
    """In every worker process: a Ctrl-C (SIGINT to the terminal's whole process group) is
    for the caller, which stops the pool; SIGTERM keeps its default (end the process)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextmanager
def _new_processes_ignore_sigint() -> Iterator[None]:
    """Processes started in the block ignore SIGINT from their first instruction (an ignored
    signal stays ignored across exec; a blocked one does not, subprocesses reset the mask),
    so a Ctrl-C cannot reach a worker before :func:`_worker_init`. This process holds a
    SIGINT that arrives meanwhile back (blocked, so Linux keeps it pending) and gets it
    after the block. Only in the main thread (elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    can_block = hasattr(signal, "pthread_sigmask")
    if can_block:
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL if old is None else old)
        if can_block:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


def _stop_pool(pool: ProcessPoolExecutor, grace_s: float = 3.0) -> None:
    """Interrupted: terminate the workers now (SIGTERM, then SIGKILL after ``grace_s``)
    instead of waiting for their episodes to finish."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.join(grace_s)
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)


def _run_processes(fn, tasks, todo, n_workers, finish) -> None:
    backend = _sim_backend()
    pool = None
    try:
        with _new_processes_ignore_sigint():  # the workers start during the submits
            pool = ProcessPoolExecutor(max_workers=n_workers, mp_context=get_context("spawn"),
                                       initializer=_worker_init)
            pending = {pool.submit(_call, fn, tasks[k], backend): k for k in todo}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                finish(pending.pop(fut), fut.result())
    except BaseException:  # interrupted, or a task failed: do not wait for the others
        if pool is not None:
            _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _run_ray(fn, tasks, todo, workers, address, finish) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("backend='ray' needs Ray: pip install -e '.[scale]' (a CPU torch "
                         "first: pip install torch --index-url "
                         "https://download.pytorch.org/whl/cpu)") from None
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


_CACHE_STEM = r"(?:episode-\d{5,}-[0-9a-z]+|[a-z][a-z0-9_]*-[0-9a-f]{24})"
_CACHE_FILE = re.compile(rf"{_CACHE_STEM}\.json")
_CACHE_TEMP = re.compile(rf"\.{_CACHE_STEM}\..+\.tmp\.json")
"""Names of cache files (``episode-00012-<hash>.json``, ``consensuschunk-<hash>.json``) and of
the temporary files :func:`kilo_env.atomic.atomic_write` leaves if killed mid-write."""


def is_cache_file(path: str | os.PathLike) -> bool:
    """Whether ``path``'s name is one this module gives cached results (or their temporary
    files); :func:`clear_cache` removes only these."""
    name = Path(path).name
    return bool(_CACHE_FILE.fullmatch(name) or _CACHE_TEMP.fullmatch(name))


class _Cache:
    """Finished tasks as JSON files under ``root`` (no-op without a root)."""

    def __init__(self, root: str | os.PathLike | None, fn: Callable[[Any], Any]):
        self.root = None if root is None else Path(root)
        self.fn = fn

    def _path(self, task: Any) -> Path:
        return self.root / f"{_task_name(task)}-{_task_key(task, self.fn)}.json"

    def load(self, task: Any) -> Any | None:
        """The cached result of ``task``, or None (a miss) -- also for any file that does not
        decode to a plausible result of ``task``: it is never trusted, the task runs again."""
        if self.root is None:
            return None
        path = self._path(task)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as err:
            return _ignore(path, f"cannot read it ({err})")
        try:
            data = json.loads(text)
            if not isinstance(data, dict) or set(data) != {"task", "result"}:
                raise CacheDecodeError("not a cached task: expected the keys 'task' and "
                                       "'result'")
            if data["task"] != json.loads(json.dumps(encode(task))):
                return None  # a hash collision or a stale file: never trust it
            result = decode(data["result"])
        except Exception as err:  # noqa: BLE001 - anything wrong with the file is a miss
            return _ignore(path, f"{type(err).__name__}: {err}")
        check = getattr(task, "valid_result", None)
        if check is not None and not check(result):
            return _ignore(path, f"not a result of a {type(task).__name__}")
        return result

    def store(self, task: Any, result: Any) -> None:
        if self.root is None:
            return
        from kilo_env.atomic import atomic_write

        self.root.mkdir(parents=True, exist_ok=True)
        path = self._path(task)
        try:
            with atomic_write(path, guard=False) as fh:  # the cache's own entries
                json.dump({"task": encode(task), "result": encode(result)}, fh)
        except OSError as err:
            if err.filename is not None:
                raise
            raise OSError(err.errno, f"cannot cache a finished episode ({err.strerror or err})",
                          str(path)) from err


def _ignore(path: Path, why: str) -> None:
    text = why if len(why) <= 200 else why[:200] + "..."
    warnings.warn(f"ignoring the cache file {path} ({text}); running its task again",
                  RuntimeWarning, stacklevel=3)
    return None


def clear_cache(root: str | os.PathLike) -> int:
    """Remove the cached task files in ``root`` (and ``root`` if then empty); returns how
    many files were removed. Only files named like cache files (:func:`is_cache_file`) are
    touched: anything else in ``root`` (notes, summaries, other results) is left alone."""
    root = Path(root)
    if not root.is_dir():
        return 0
    removed = 0
    for path in root.iterdir():
        # a link is removed itself, never what it points to; folders are never touched
        if is_cache_file(path) and (path.is_symlink() or path.is_file()):
            path.unlink(missing_ok=True)
            removed += 1
    try:
        root.rmdir()
    except OSError:
        pass
    return removed


def encode(value: Any) -> Any:
    """``value`` as JSON-able data that :func:`decode` turns back into an equal value
    (dicts with string keys, lists, tuples, numpy arrays and scalars, and the dataclasses
    registered with :func:`register_cache_type`)."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.generic):
        if value.dtype.kind not in _NUMERIC_KINDS:
            raise TypeError(f"cannot cache numpy scalars of dtype {value.dtype}")
        return {"__np__": value.dtype.str, "v": encode(value.item())}
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else {"__float__": repr(value)}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _NUMERIC_KINDS:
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
        return {"__dataclass__": _type_tag(cls),
                "fields": {f.name: encode(getattr(value, f.name))
                           for f in dataclasses.fields(value)}}
    raise TypeError(f"cannot cache a {type(value).__name__}")


_NUMERIC_KINDS = "biuf"


class CacheDecodeError(ValueError):
    """Data that :func:`encode` cannot have written (or a type that is not allowed)."""


def _tagged(data: dict[str, Any], tag: str, *others: str) -> None:
    if set(data) != {tag, *others}:
        raise CacheDecodeError(f"a {tag!r} entry needs exactly the keys "
                               f"{sorted({tag, *others})}, got {sorted(data)}")


def _numeric_dtype(text: Any) -> np.dtype:
    if not isinstance(text, str) or len(text) > 8:
        raise CacheDecodeError(f"bad dtype {text!r}")
    dtype = np.dtype(text)
    if dtype.kind not in _NUMERIC_KINDS:
        raise CacheDecodeError(f"dtype {text!r} is not a number type")
    return dtype


def _scalar(value: Any) -> Any:
    if isinstance(value, dict) and set(value) == {"__float__"}:
        return decode(value)
    if value is None or not isinstance(value, bool | int | float):
        raise CacheDecodeError(f"not a number: {value!r}")
    return value


def decode(data: Any) -> Any:
    """The inverse of :func:`encode`, for data it wrote: builds only plain values, numpy
    numbers and arrays of numbers, tuples and the dataclasses registered with
    :func:`register_cache_type` -- never imports or calls anything named in ``data``.
    Raises :class:`CacheDecodeError` (a ValueError) for anything else."""
    if isinstance(data, list):
        return [decode(v) for v in data]
    if data is None or isinstance(data, bool | int | float | str):
        return data
    if not isinstance(data, dict):
        raise CacheDecodeError(f"not JSON data: {type(data).__name__}")
    if "__np__" in data:
        _tagged(data, "__np__", "v")
        return _numeric_dtype(data["__np__"]).type(_scalar(data["v"]))
    if "__float__" in data:
        _tagged(data, "__float__")
        text = data["__float__"]
        if text not in ("nan", "inf", "-inf"):
            raise CacheDecodeError(f"bad non-finite float {text!r}")
        return float(text)
    if "__ndarray__" in data:
        _tagged(data, "__ndarray__", "shape", "data")
        dtype = _numeric_dtype(data["__ndarray__"])
        shape, flat = data["shape"], data["data"]
        if not (isinstance(shape, list) and len(shape) <= 32
                and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                        for d in shape)):
            raise CacheDecodeError(f"bad array shape {shape!r}")
        if not isinstance(flat, list) or len(flat) != math.prod(shape):
            raise CacheDecodeError(f"array data do not fill the shape {shape}")
        return np.array([_scalar(x) for x in flat], dtype=dtype).reshape(shape)
    if "__tuple__" in data:
        _tagged(data, "__tuple__")
        if not isinstance(data["__tuple__"], list):
            raise CacheDecodeError("a tuple must be a list of items")
        return tuple(decode(v) for v in data["__tuple__"])
    if "__dataclass__" in data:
        _tagged(data, "__dataclass__", "fields")
        cls = _CACHE_TYPES.get(data["__dataclass__"]) if isinstance(
            data["__dataclass__"], str) else None
        if cls is None:
            raise CacheDecodeError(f"type {data['__dataclass__']!r} is not a cached result "
                                   "type of kilo_env (register_cache_type)")
        fields = data["fields"]
        names = {f.name for f in dataclasses.fields(cls) if f.init}
        if not isinstance(fields, dict):
            raise CacheDecodeError(f"{cls.__name__}: fields must be a dict")
        if not set(fields) <= names:
            raise CacheDecodeError(f"{cls.__name__} has no field(s) {sorted(set(fields) - names)}")
        return cls(**{k: decode(v) for k, v in fields.items()})
    if any(k.startswith("__") for k in data):
        raise CacheDecodeError(f"unknown tag(s) {sorted(k for k in data if k.startswith('__'))}")
    return {k: decode(v) for k, v in data.items()}


# ----------------------------------------------------------------------------- command lines


def path_arg(text: str) -> Path:
    """An argparse type for output paths: not empty (``--out ""`` from an unset shell
    variable would otherwise mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return Path(text)


def add_sweep_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--workers``, ``--backend``, ``--address``, ``--cache-dir``, ``--keep-episodes`` and
    ``--fresh`` (read back with :func:`sweep_options`)."""
    group = parser.add_argument_group(
        "workers", "Episodes run in parallel; results are identical for any backend and "
        "worker count. Finished episodes are cached (OUT/.episodes), so an interrupted run "
        "continues where it stopped when started again with the same --out.")
    group.add_argument("--workers", type=positive_int, default=None, metavar="N",
                       help="parallel workers (default: all local cores for --backend "
                       "process, at most 8 per core; all the cluster's CPUs for --backend "
                       "ray); 1 runs in this process")
    group.add_argument("--backend", choices=BACKENDS, default="process",
                       help="process: local processes (default); ray: a Ray cluster "
                       "(pip install -e '.[scale]'; a CPU torch: pip install torch --index-url "
                       "https://download.pytorch.org/whl/cpu)")
    group.add_argument("--address", default=None, metavar="ADDR",
                       help="Ray cluster address for --backend ray, e.g. auto or "
                       "HEAD_IP:6379 (default: start a local Ray)")
    group.add_argument("--cache-dir", type=path_arg, default=None, metavar="DIR",
                       help=f"where finished episodes are kept (default OUT/{CACHE_DIR_NAME}, "
                       "removed after a successful run; a given folder is kept)")
    group.add_argument("--keep-episodes", action="store_true",
                       help="keep the episode cache after a successful run")
    group.add_argument("--fresh", action="store_true",
                       help="ignore and delete cached episodes of an earlier run first (only "
                       "the cache's own episode-*.json files; nothing else in the folder)")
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
        most = max_local_workers()
        if backend == "process" and workers > most:
            raise ValueError(f"--workers: at most {most} local worker processes (8 per core "
                             f"of this machine), got {workers}")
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
