"""The backend switch: which implementation (``numpy`` or ``numba``) runs, on how many threads.

Owns: the backend choice (``KILO_ENV_BACKEND``: ``numpy``, ``numba`` or ``auto``, default
``auto``; :func:`get_backend` / :func:`set_backend` / :func:`use_backend`),
the thread count of the parallel kernels (``KILO_ENV_THREADS``, default 1, ``auto``: the CPUs;
:func:`get_threads` / :func:`set_threads`), the ``njit`` / ``prange`` stand-ins used when numba
is missing, and :func:`chunk_bounds` (how a batch of swarms is split over threads).

Every stage module (:mod:`kilo_env.pairs`, :mod:`kilo_env.contacts`, :mod:`kilo_env.motion`,
:mod:`kilo_env.estimates`, :mod:`kilo_env.messages`, :mod:`kilo_env.sensing`) holds its numpy
reference and its numba kernel side by side; the kernels repeat the reference operation for
operation, so both backends give the same trajectories (bit for bit where the compiled math
library matches numpy's, as on the machines tested). Results never depend on the threads.

``auto`` is the quick first run: numba where its compiled kernels are already cached on this
machine (:func:`kernels_cached`); on a machine where they are not, a process runs the numpy
backend (a few times slower per step, nothing to compile: its first step comes in about a
second) while one background process (:mod:`kilo_env.warmup`) compiles the kernels into
numba's cache, so later processes start compiled. A process keeps the backend it started
with. Long commands (training, suites) call :func:`prefer_compiled`: they compile in-process
at once, which pays within a minute of stepping.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

BACKENDS = ("numpy", "numba")
ENV_VAR = "KILO_ENV_BACKEND"
THREADS_VAR = "KILO_ENV_THREADS"

try:  # pragma: no cover - exercised by whichever environment runs the tests
    import numba
    from numba import njit as _numba_njit
    from numba import prange
    from numba.core import errors as _numba_errors
    from numba.core import types as _numba_types

    HAVE_NUMBA = True
    NUMBA_VERSION = numba.__version__

    def _unliteral_calls(dispatcher):
        """Let ``dispatcher``, called from compiled code, compile for plain types only.

        numba types a constant argument (``f(x, 0)``, or a counter that starts at 0 and is
        carried round a loop) as a literal and compiles the callee once for the literal and
        again for ``int64``: on a cold start about a third of the compile time went to such
        copies. The literal is dropped before compiling (a literal converts to its plain
        type, so the one compiled copy serves every caller); a callee that needs the literal
        to type (a tuple index) still gets it."""
        typed = dispatcher.get_call_template

        def get_call_template(args, kws):
            plain_args = tuple(_numba_types.unliteral(a) for a in args)
            plain_kws = {k: _numba_types.unliteral(v) for k, v in kws.items()}
            if plain_args == tuple(args) and plain_kws == kws:
                return typed(args, kws)
            try:
                return typed(plain_args, plain_kws)
            except _numba_errors.TypingError:
                return typed(args, kws)

        dispatcher.get_call_template = get_call_template
        return dispatcher

    def njit(*args, **kwargs):
        """``numba.njit``, with the callee typed for plain (non-literal) arguments when
        called from compiled code (:func:`_unliteral_calls`)."""
        if args and callable(args[0]):
            return _unliteral_calls(_numba_njit(*args, **kwargs))
        return lambda f: _unliteral_calls(_numba_njit(*args, **kwargs)(f))
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False
    NUMBA_VERSION = None

    def njit(*args, **kwargs):  # noqa: D103 - a stand-in so the module still imports
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

    prange = range



_COMPILE_NOTICE = ("kilo_env: compiling the simulation's kernels (first run on this "
                   "machine, about 40 s of CPU; cached for later runs)")
_WARMUP_NOTICE = ("kilo_env: first run on this machine: this process runs the numpy backend "
                  "(same results, slower per step) while a background process compiles the "
                  "numba kernels for later runs (about 40 s of CPU; KILO_ENV_BACKEND=numba "
                  "compiles them here instead)")
_noticed = False
_warmup_started = False
STAMP_NAME = "kilo_env-kernels.json"
"""Written beside numba's cache once :mod:`kilo_env.warmup` has compiled the kernels."""
WARMUP_LOCK = "kilo_env-kernels.lock"
"""Held (pid inside) by the one warm-up process running for a cache."""


def _cache_roots() -> list[Path]:
    """Where numba keeps kilo_env's cache: ``NUMBA_CACHE_DIR``, else the package's
    ``__pycache__`` folders, and (a package numba cannot write to, as a read-only
    site-packages) numba's user-wide cache directory."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return [Path(os.environ["NUMBA_CACHE_DIR"])]
    package = Path(__file__).resolve().parent
    roots = [package]
    if not os.access(package, os.W_OK):  # numba then caches under the user's cache dir
        from numba.misc.appdirs import AppDirs

        roots.append(Path(AppDirs(appname="numba", appauthor=False).user_cache_dir))
    return roots


def stamp_dir() -> Path:
    """The folder of :data:`STAMP_NAME` and :data:`WARMUP_LOCK`: ``NUMBA_CACHE_DIR``, else
    the package's ``__pycache__`` (where numba writes), else numba's user cache directory."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    roots = _cache_roots()
    return roots[0] / "__pycache__" if len(roots) == 1 else roots[-1] / "kilo_env"


_key: str | None = None


def kernels_key() -> str:
    """What the cached kernels depend on: the package's sources (path, size, mtime, as numba
    checks them), numba, Python and the machine."""
    global _key
    if _key is None:
        package = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for path in sorted(package.rglob("*.py")):
            st = path.stat()
            h.update(f"{path.relative_to(package)}:{st.st_size}:{st.st_mtime_ns};".encode())
        h.update(f"{NUMBA_VERSION}|{sys.version}|{platform.machine()}".encode())
        _key = h.hexdigest()
    return _key


def kernels_cached() -> bool:
    """Whether :mod:`kilo_env.warmup` has compiled this code's kernels into numba's cache."""
    if not HAVE_NUMBA:
        return False
    try:
        data = json.loads((stamp_dir() / STAMP_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("key") == kernels_key()


def warmup_running() -> bool:
    """Whether a warm-up process holds :data:`WARMUP_LOCK` (and is alive)."""
    try:
        pid = int((stamp_dir() / WARMUP_LOCK).read_text().strip() or "0")
    except (OSError, ValueError):
        return False
    from kilo_env.atomic import pid_alive

    return pid_alive(pid)


def start_warmup() -> bool:
    """Start :mod:`kilo_env.warmup` in the background, detached and at low priority, unless
    one runs already (for this cache) or this process started one; True if started."""
    global _warmup_started
    if _warmup_started or not HAVE_NUMBA or warmup_running():
        return False
    _warmup_started = True
    env = dict(os.environ)
    env.pop("PYTEST_CURRENT_TEST", None)
    env[ENV_VAR] = "numba"
    try:
        folder = stamp_dir()
        folder.mkdir(parents=True, exist_ok=True)
        log = open(folder / "kilo_env-kernels.log", "wb")  # noqa: SIM115 - the child's
    except OSError:
        return False
    with log:  # run from beside this package, so the child imports this very code
        subprocess.Popen([sys.executable, "-m", "kilo_env.warmup"], env=env,
                         cwd=Path(__file__).resolve().parents[1], stdin=subprocess.DEVNULL,
                         stdout=log, stderr=log, start_new_session=True, close_fds=True)
    return True


def compile_notice(stream: Any = None) -> bool:
    """Print one line (to stderr) the first time in a process the numba backend is used while
    kilo_env's kernel cache is empty, so a first run does not look hung; True if printed.
    The cache is where numba keeps it (:func:`_cache_roots`). Silent while pytest runs a test
    (``PYTEST_CURRENT_TEST``), where tests assert on stderr, unless ``stream`` is given."""
    global _noticed
    if _noticed or not HAVE_NUMBA or (stream is None and "PYTEST_CURRENT_TEST" in os.environ):
        return False
    _noticed = True
    if kernels_cached() or any(any(root.rglob("*.nbi")) for root in _cache_roots()
                               if root.is_dir()):
        return False
    print(_COMPILE_NOTICE, file=stream or sys.stderr, flush=True)
    return True


def prepare(backend: str, stream: Any = None) -> None:
    """Called when a simulation is built on ``backend``: the compile notice (numba), or, in
    ``auto`` mode on a machine without the compiled kernels, the background warm-up and its
    one-line notice (silent under pytest unless ``stream`` is given)."""
    global _noticed
    if backend == "numba":
        compile_notice(stream)
        return
    if not (_auto and HAVE_NUMBA) or kernels_cached():
        return
    start_warmup()
    quiet = stream is None and "PYTEST_CURRENT_TEST" in os.environ
    if not _noticed and not quiet:
        _noticed = True
        print(_WARMUP_NOTICE, file=stream or sys.stderr, flush=True)


def _check(name: str) -> str:
    if not isinstance(name, str) or name.strip().lower() not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    name = name.strip().lower()
    if name == "numba" and not HAVE_NUMBA:
        raise ImportError("the numba backend needs numba (pip install numba)")
    return name


def _auto_from_env() -> bool:
    """Whether :data:`ENV_VAR` asks for ``auto`` (unset, empty or ``auto``)."""
    return os.environ.get(ENV_VAR, "").strip().lower() in ("", "auto")


def _backend_from_env() -> str:
    """The backend :data:`ENV_VAR` names; ``auto``: numba where its kernels are cached
    (:func:`kernels_cached`), else numpy (module docstring)."""
    raw = os.environ.get(ENV_VAR, "").strip().lower()
    if raw in ("", "auto"):
        return "numba" if HAVE_NUMBA and kernels_cached() else "numpy"
    if raw not in BACKENDS:
        raise ValueError(f"{ENV_VAR} must be one of numpy, numba, auto; got {raw!r}")
    return _check(raw)


_auto = _auto_from_env()
_backend = _backend_from_env()


def _cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover
        return max(1, os.cpu_count() or 1)


def _threads_from_env() -> int:
    raw = os.environ.get(THREADS_VAR, "").strip().lower()
    if raw == "":
        return 1
    if raw == "auto":
        return _cpu_count() if HAVE_NUMBA else 1
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"{THREADS_VAR} must be an integer >= 1, got {raw!r}") from None
    if value < 1:
        raise ValueError(f"{THREADS_VAR} must be an integer >= 1, got {raw!r}")
    return value


_threads = _threads_from_env()


def get_threads() -> int:
    """Threads the numba kernels split a batch of swarms over (default 1: serial)."""
    return _threads


def set_threads(k: int) -> None:
    """Split batches of swarms over ``k`` threads in the numba kernels (1: serial).

    Every swarm is computed exactly as in the serial kernel, so the results do not depend on
    ``k``. A single swarm always runs serially. On a machine busy with other jobs a parallel
    step waits for its slowest thread; ``set_threads(1)`` (or ``KILO_ENV_THREADS=1``) avoids
    that."""
    global _threads
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"threads must be an integer >= 1, got {k!r}")
    _threads = k


def get_backend() -> str:
    """The current default backend, ``"numpy"`` or ``"numba"``."""
    return _backend


def set_backend(name: str) -> None:
    """Make ``name`` (``"numpy"`` or ``"numba"``) the default backend."""
    global _backend, _auto
    _backend, _auto = _check(name), False


def prefer_compiled() -> str:
    """In ``auto`` mode, make numba the backend of this process and of the workers it starts
    (:data:`ENV_VAR`): a long run compiles the kernels at once rather than stepping in numpy.
    No change when a backend was chosen or numba is missing. Returns the backend."""
    global _backend, _auto
    if _auto and HAVE_NUMBA:
        _backend, _auto = "numba", False
        os.environ[ENV_VAR] = "numba"
    return _backend


@contextmanager
def use_backend(name: str):
    """``with use_backend("numpy"): ...`` -- the default backend inside the block."""
    global _backend, _auto
    old, _backend = (_backend, _auto), _check(name)
    _auto = False
    try:
        yield
    finally:
        _backend, _auto = old


def resolve(name: str | None) -> str:
    """``name`` checked, or the default backend when None."""
    return _backend if name is None else _check(name)


@njit(cache=True)
def chunk_bounds(b, chunks):
    """Bounds ``(chunks + 1,)`` that split ``b`` swarms into ``chunks`` near-equal ranges."""
    bounds = np.empty(chunks + 1, np.int64)
    for c in range(chunks + 1):
        bounds[c] = (b * c) // chunks
    return bounds


def plain(x):
    """``x`` with every (nested) NamedTuple turned into a plain tuple.

    The kernels take their named structures as plain tuples and rebuild the names inside:
    numba types plain tuples of arrays and scalars in its compiled fast path, but a NamedTuple
    argument through Python on every call (several microseconds per call and structure)."""
    if isinstance(x, tuple):
        return tuple(plain(v) for v in x)
    return x


_pool: ThreadPoolExecutor | None = None
_pool_size = 0


def run_chunks(kernel, b: int, chunks: int, *args) -> list:
    """``[kernel(lo, hi, *args) for each of `chunks` ranges of b swarms]``, run on threads.

    ``kernel`` is compiled with ``nogil=True`` and writes only its own swarms' rows, so the
    chunks run in parallel and the results equal one serial call's. Threads rather than
    ``prange``: the kernels take named tuples, which numba's parallel loops do not."""
    global _pool, _pool_size
    if _pool is None or _pool_size < chunks:
        _pool, _pool_size = ThreadPoolExecutor(chunks, thread_name_prefix="kilo_env"), chunks
    bounds = chunk_bounds(b, chunks)
    futures = [_pool.submit(kernel, int(bounds[c]), int(bounds[c + 1]), *args)
               for c in range(chunks)]
    return [f.result() for f in futures]
