"""Benchmarks of kilo_env against its performance targets and its peers (``kilo-env bench``).

Every row is measured in one run, as the median of several repetitions after a warm-up,
with random actions drawn before the timed loop (for kilo_env and the peers alike):

============ ===========================================================================
env          the ParallelEnv, 1 swarm of 40 robots, full PettingZoo API (dict in, dicts out)
             -- against mpe2 ``simple_spread`` (the newest version mpe2 ships) with N = 40
             (target: >= 100 x)
vecenv       the SB3 VecEnv ``KiloVecEnv``, 64 swarms x 40 robots, over whole episodes from
             reset (the start-patch contact jam included), as training sees them -- against
             VMAS ``dispersion`` (CPU, 64 envs, 40 agents) (targets: >= 1e6 agent-steps/s and
             >= 40 x VMAS)
big          1 swarm of 10,000 robots: core + observations + rewards, in a fresh process
             (targets: >= 1e5 agent-steps/s, peak memory < 1 GiB)
scaling      per-step time of 1 swarm (core + observations + rewards) for N = 100 .. 10,000
             (target: grows no worse than N log N from 100 to 10,000)
training     the default PPO recipe (``kilo_env.training.recipe``), a few rollouts: the wall share
             time spent in ``KiloVecEnv.step`` / ``reset`` (target: <= 20 %)
metrics      ``env.metrics()`` (``kilo_env.measure.swarm_metrics``: errors, coverage, network,
             lambda2) of 1 swarm of 10,000 robots after reset and one step, in a fresh
             process; ``--metrics-1m`` adds 1,000,000 robots (targets: <= 0.5 s at 10,000,
             <= 10 s and peak memory < 4 GiB at 1,000,000)
coldstart    a first run in a fresh process with an empty numba cache (``NUMBA_CACHE_DIR`` a
             new directory): ``import kilo_env``, then the first ``reset`` + ``step`` of the
             default ParallelEnv, in the default ``auto`` mode (numpy while a background
             process compiles; ``--backend numba``: compiling in the process); then, once the
             background compile is done (its time reported), the same with that cache filled
             (warm) (target: <= 15 s cold)
torchrl      the native TorchRL env ``KiloTorchRLEnv``, 64 swarms x 40 robots, whole episodes
             from reset through ``step_and_maybe_reset`` (a collector's loop) -- against
             ``KiloVecEnv`` (the same episodes) and TorchRL's ``PettingZooWrapper`` route (the
             ParallelEnv, 1 swarm of 40 robots: it is one env per swarm), the three interleaved
             rep by rep (targets: >= 0.5 x KiloVecEnv, >= 100 x the wrapper)
moving       step time with ``field="moving"`` against ``field="radial"`` in the same run,
             interleaved rep by rep: the ParallelEnv 1 x 10 and 1 x 40 and KiloVecEnv 16 x 40,
             no resets (every step at a new time) (target: <= 2 x radial)
============ ===========================================================================

The machine may be shared: the peers are measured in the same run (the ratios are what the
targets are about), and the load average before and after each row is reported. A peer
that is asked for (the default; ``--no-peers`` skips them) but not installed is an error.
Rates are agent-steps per second (robots x steps / s); ``cpu`` rates divide by the process's
CPU time instead of the wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import add_force_argument, apply_force

TARGETS = {
    "env_vs_mpe2": 100.0,
    "vecenv_rate": 1_000_000.0,
    "vecenv_vs_vmas": 40.0,
    "big_rate": 100_000.0,
    "big_memory_bytes": 1024**3,
    "scaling_vs_nlogn": 1.0,
    "training_env_share": 0.20,
    "metrics_10k_s": 0.5,
    "metrics_1m_s": 10.0,
    "metrics_1m_memory_bytes": 4 * 1024**3,
    "torchrl_vs_vecenv": 0.5,
    "torchrl_vs_pz_wrapper": 100.0,
    "coldstart_s": 15.0,
    "moving_vs_radial": 2.0,
}
SCALING_N = (100, 200, 500, 1000, 2000, 5000, 10_000)
METRICS_N = (10_000,)
METRICS_BIG_N = 1_000_000
MOVING_CASES = ((1, 10, 200), (1, 40, 200), (16, 40, 50))
"""``(swarms, robots, steps per rep)`` of the moving row (1 swarm: the ParallelEnv)."""
ROWS = ("env", "vecenv", "big", "scaling", "training", "metrics", "torchrl", "moving", "coldstart")


# =========================================================================== helpers


def _load() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:  # pragma: no cover
        return float("nan")


def measure(step: Callable[[], Any], agents_per_step: int, warmup: int, reps: int,
            steps: int) -> dict[str, float]:
    """Median over ``reps`` repetitions of ``steps`` calls of ``step`` (after ``warmup``)."""
    for _ in range(warmup):
        step()
    walls, cpus = [], []
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            step()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    return {
        "rate": agents_per_step * steps / wall,
        "rate_cpu": agents_per_step * steps / max(cpu, 1e-12),
        "step_s": wall / steps,
        "reps": reps,
        "steps": steps,
        "spread": (max(walls) - min(walls)) / wall,
    }


def measure_interleaved(runs: dict[str, tuple[Callable[[], Any], int]], reps: int
                        ) -> dict[str, dict[str, float]]:
    """Median over ``reps`` rounds of one call of every ``runs[name] = (call, agent_steps)``,
    the calls interleaved round by round (a load change hits them all alike)."""
    walls: dict[str, list[float]] = {k: [] for k in runs}
    cpus: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(reps):
        for name, (call, _) in runs.items():
            w0, c0 = time.perf_counter(), time.process_time()
            call()
            walls[name].append(time.perf_counter() - w0)
            cpus[name].append(time.process_time() - c0)
    out = {}
    for name, (_, agent_steps) in runs.items():
        wall, cpu = statistics.median(walls[name]), statistics.median(cpus[name])
        out[name] = {"rate": agent_steps / wall, "rate_cpu": agent_steps / max(cpu, 1e-12),
                     "call_s": wall, "reps": reps,
                     "spread": (max(walls[name]) - min(walls[name])) / wall}
    return out


def machine() -> dict[str, Any]:
    """nproc, CPU model, versions."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:  # pragma: no cover
        pass
    from kilo_env import backend as kb

    info = {
        "nproc": os.cpu_count(),
        "cpu": model,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": kb.NUMBA_VERSION,
        "backend": kb.get_backend(),
        "load_start": _load(),
    }
    for name in ("scipy", "torch", "torchrl", "vmas", "mpe2", "pettingzoo",
                 "stable_baselines3"):
        try:
            module = __import__(name)
            info[name] = getattr(module, "__version__", "?")
        except Exception:  # noqa: BLE001 - optional peers
            info[name] = None
    return info


def _random_actions(rng: np.random.Generator, shape: tuple[int, ...], n_signals: int = 4
                    ) -> np.ndarray:
    return np.stack([rng.integers(0, hi, size=shape) for hi in (4, 6, n_signals)], axis=-1)


# =========================================================================== rows


def bench_env(reps: int, steps: int, peers: bool) -> dict[str, Any]:
    """ParallelEnv 1 x 40 against mpe2 simple_spread (its newest version, N = 40)."""
    import kilo_env

    out: dict[str, Any] = {"load_before": _load()}
    env = kilo_env.parallel_env(n_robots=40, max_cycles=10**9)
    env.reset(seed=0)
    agents = list(env.agents)
    total = steps * (reps + 1)
    acts = _random_actions(np.random.default_rng(0), (total, 40))
    it = iter(range(10**12))

    def step() -> None:
        t = next(it) % total
        env.step(dict(zip(agents, acts[t], strict=True)))

    out["kilo"] = measure(step, 40, warmup=steps, reps=reps, steps=steps)
    if peers:
        name, spread = mpe2_peer()
        out["mpe2_env"] = name
        penv = spread.parallel_env(N=40, max_cycles=10**9, continuous_actions=False)
        penv.reset(seed=0)
        pagents = list(penv.agents)
        psteps = max(5, steps // 50)
        pacts = np.random.default_rng(0).integers(0, 5, size=(psteps * (reps + 1), 40))
        pit = iter(range(10**12))

        def pstep() -> None:
            t = next(pit) % len(pacts)
            penv.step(dict(zip(pagents, pacts[t].tolist(), strict=True)))

        out["mpe2"] = measure(pstep, 40, warmup=2, reps=reps, steps=psteps)
    out["load_after"] = _load()
    return out


class PeerMissing(RuntimeError):
    """A peer the bench was asked to measure is not installed."""


def mpe2_peer() -> tuple[str, Any]:
    """``(name, module)`` of mpe2's newest ``simple_spread_v*``, found in mpe2 itself (its
    versions change: v3 became v4); PeerMissing when mpe2 or the env is absent."""
    try:
        import mpe2
    except ImportError as exc:
        raise PeerMissing("the mpe2 peer is not installed: pip install 'kilo_env[bench]' "
                          "(or pass --no-peers; a CPU torch first: pip install torch "
                          "--index-url https://download.pytorch.org/whl/cpu)") from exc
    import importlib
    import pkgutil

    names = {m.name for m in pkgutil.iter_modules(mpe2.__path__)}
    names |= {k for k in vars(mpe2) if k.startswith("simple_spread_v")}
    versions = sorted((int(k.rsplit("_v", 1)[1]), k) for k in names
                      if k.startswith("simple_spread_v") and k.rsplit("_v", 1)[1].isdigit())
    if not versions:
        raise PeerMissing(f"mpe2 {getattr(mpe2, '__version__', '?')} has no simple_spread_v* "
                          "environment")
    name = versions[-1][1]
    module = getattr(mpe2, name, None) or importlib.import_module(f"mpe2.{name}")
    return name, module


def _episode_runner(venv, acts: np.ndarray, length: int) -> Callable[[], None]:
    """One whole episode from reset: ``reset()``, then ``length`` steps (the last one
    auto-resets every swarm)."""
    def episode() -> None:
        venv.seed(0)
        venv.reset()
        for t in range(length):
            venv.step(acts[t % len(acts)])

    return episode


def bench_vecenv(reps: int, steps: int, peers: bool) -> dict[str, Any]:
    """KiloVecEnv 64 x 40 over whole episodes from reset, against VMAS dispersion (CPU, 64
    envs, 40 agents). ``steps``: VMAS steps per repetition are derived from it."""
    out: dict[str, Any] = {"load_before": _load()}
    b, n = 64, 40
    from kilo_env.vec_env import KiloVecEnv

    venv = KiloVecEnv(n_swarms=b, n_robots=n)
    length = int(venv.max_cycles)
    acts = _random_actions(np.random.default_rng(1), (min(length, 1200), b * n))
    venv.seed(0)
    venv.reset()
    for t in range(20):  # compile the kernels
        venv.step(acts[t])
    episode = _episode_runner(venv, acts, length)
    res = measure(episode, b * n * length, warmup=0, reps=reps, steps=1)
    res.update(steps=length, step_s=res["step_s"] / length, what="KiloVecEnv, whole episodes")
    out["kilo"] = res
    from kilo_env import backend as kb

    cpus = kb._cpu_count()
    if kb.HAVE_NUMBA and cpus > 1 and kb.get_threads() == 1:
        # the same, with the swarms split over every CPU (information, not a target row)
        kb.set_threads(cpus)
        try:
            res = measure(episode, b * n * length, warmup=0, reps=1, steps=1)
            res.update(steps=length, threads=cpus)
            out["kilo_threads"] = res
        finally:
            kb.set_threads(1)
    if peers:
        out["vmas"] = _bench_vmas(b, n, reps, max(3, steps // 10))
    out["load_after"] = _load()
    return out


def _bench_vmas(num_envs: int, n_agents: int, reps: int, steps: int) -> dict[str, Any] | None:
    try:
        import torch
        import vmas
    except ImportError as exc:
        raise PeerMissing("the VMAS peer is not installed: pip install 'kilo_env[bench]' "
                          "(or pass --no-peers; a CPU torch first: pip install torch "
                          "--index-url https://download.pytorch.org/whl/cpu)") from exc
    env = vmas.make_env("dispersion", num_envs=num_envs, device="cpu",
                        continuous_actions=True, n_agents=n_agents, seed=0)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    total = steps * (reps + 1) + 2
    pool = [[2 * torch.rand((num_envs, 2), generator=gen) - 1 for _ in range(n_agents)]
            for _ in range(total)]
    it = iter(range(10**12))

    def step() -> None:
        env.step(pool[next(it) % total])

    with torch.no_grad():
        res = measure(step, num_envs * n_agents, warmup=2, reps=reps, steps=steps)
    res["torch_threads"] = torch.get_num_threads()
    return res


def bench_torchrl(reps: int, peers: bool, length: int = 1200) -> dict[str, Any]:
    """KiloTorchRLEnv 64 x 40 against KiloVecEnv 64 x 40 (whole episodes of ``length`` steps
    from reset) and TorchRL's PettingZooWrapper over the ParallelEnv 1 x 40 (``length // 6``
    steps per round), interleaved round by round."""
    try:
        import torch
        from torchrl.envs.libs.pettingzoo import PettingZooWrapper

        from kilo_env.torchrl_env import GROUP, KiloTorchRLEnv
    except ImportError as exc:
        raise PeerMissing("the torchrl row needs torchrl: pip install 'kilo_env[torchrl]' "
                          "(a CPU torch first: pip install torch --index-url "
                          "https://download.pytorch.org/whl/cpu)") from exc
    import warnings

    import kilo_env
    from kilo_env.vec_env import KiloVecEnv

    out: dict[str, Any] = {"load_before": _load(), "length": length}
    b, n = 64, 40
    key = (GROUP, "action")
    env = KiloTorchRLEnv(n_swarms=b, n_robots=n, max_cycles=length)
    venv = KiloVecEnv(n_swarms=b, n_robots=n, max_cycles=length)
    acts = _random_actions(np.random.default_rng(1), (min(length, 1200), b * n))
    tacts = torch.from_numpy(acts.reshape(len(acts), b, n, 3))

    def native_episode() -> None:
        env.set_seed(0)
        td = env.reset()
        for t in range(length):
            td.set(key, tacts[t % len(tacts)])
            _, td = env.step_and_maybe_reset(td)

    venv.seed(0)
    venv.reset()
    td = env.reset()
    for t in range(20):  # compile the kernels, warm both paths
        venv.step(acts[t])
        td.set(key, tacts[t])
        _, td = env.step_and_maybe_reset(td)
    runs = {"native": (native_episode, b * n * length),
            "vecenv": (_episode_runner(venv, acts, length), b * n * length)}
    if peers:
        with warnings.catch_warnings():  # "tested with PettingZoo 1.24.3"
            warnings.simplefilter("ignore", UserWarning)
            penv = PettingZooWrapper(env=kilo_env.parallel_env(n_robots=n, max_cycles=10**9),
                                     categorical_actions=True, use_mask=False, seed=0)
        psteps = max(20, length // 6)
        pacts = torch.from_numpy(_random_actions(np.random.default_rng(2), (psteps, n)))
        state = {"td": penv.reset()}

        def pz_steps() -> None:
            td = state["td"]
            for t in range(psteps):
                td.set(key, pacts[t])
                _, td = penv.step_and_maybe_reset(td)
            state["td"] = td

        pz_steps()  # warm-up
        runs["pz_wrapper"] = (pz_steps, n * psteps)
    with torch.no_grad():
        res = measure_interleaved(runs, reps)
    out.update(native=res["native"], vecenv=res["vecenv"], pz_wrapper=res.get("pz_wrapper"),
               torch_threads=torch.get_num_threads(), load_after=_load())
    return out


def _field_steps(field: str, b: int, n: int, steps: int) -> Callable[[], None]:
    """``steps`` steps of random actions (drawn beforehand) of the ParallelEnv (``b == 1``) or
    KiloVecEnv (``b`` swarms) of ``n`` robots on ``field``, never reset; warmed up."""
    import kilo_env
    from kilo_env.vec_env import KiloVecEnv

    pool = 256
    acts = _random_actions(np.random.default_rng(3), (pool, b * n))
    it = iter(range(10**12))
    if b == 1:
        env = kilo_env.parallel_env(n_robots=n, field=field, max_cycles=10**9)
        env.reset(seed=0)
        agents = list(env.agents)

        def one() -> None:
            env.step(dict(zip(agents, acts[next(it) % pool], strict=True)))
    else:
        venv = KiloVecEnv(n_swarms=b, n_robots=n, field=field, max_cycles=10**9)
        venv.seed(0)
        venv.reset()

        def one() -> None:
            venv.step(acts[next(it) % pool])

    for _ in range(20):  # compile the kernels
        one()

    def run() -> None:
        for _ in range(steps):
            one()

    return run


def bench_moving(reps: int, scale: float = 1.0) -> dict[str, Any]:
    """Per-step time on the ``moving`` field against ``radial``, interleaved rep by rep, for
    every case of :data:`MOVING_CASES`; ``ratio`` = the moving median over the radial one."""
    out: dict[str, Any] = {"load_before": _load(), "cases": []}
    for b, n, steps in MOVING_CASES:
        steps = max(10, int(steps * scale))
        runs = {f: (_field_steps(f, b, n, steps), b * n * steps) for f in ("radial", "moving")}
        res = measure_interleaved(runs, reps)
        radial, moving = (res[f]["call_s"] / steps for f in ("radial", "moving"))
        cpu = {f: b * n / res[f]["rate_cpu"] for f in res}  # CPU seconds a step
        out["cases"].append({"swarms": b, "robots": n, "steps": steps, "reps": reps,
                             "radial_step_s": radial, "moving_step_s": moving,
                             "ratio": moving / radial, "cpu_ratio": cpu["moving"] / cpu["radial"],
                             "radial_cpu_step_s": cpu["radial"], "moving_cpu_step_s": cpu["moving"],
                             "spread": {f: res[f]["spread"] for f in res}})
    out["load_after"] = _load()
    return out


def _core_stepper(b: int, n: int, seed: int = 0, motion: bool = True
                  ) -> tuple[Callable[[], None], Any]:
    """One step of the batched core as the VecEnv uses it: SwarmSim.step, observations and
    every reward term. ``motion=False``: every robot STOPs (no new contacts)."""
    from kilo_env.config import SwarmConfig
    from kilo_env.core import SwarmSim
    from kilo_env.observation import ObservationLayout, build_observations
    from kilo_env.reward import REWARD_TERMS, combine, reward_shares

    cfg = SwarmConfig(n_robots=n)
    sim = SwarmSim(cfg, n_swarms=b)
    sim.reset(seed=seed)
    layout = ObservationLayout(cfg.n_signals, 8)
    weights = {"spatial_accuracy": 1.0, "accuracy": 1.0, "lost": 1.0}
    pool = _random_actions(np.random.default_rng(seed + 1), (64, b, n))
    if not motion:
        pool[..., 0] = 0
    it = iter(range(10**12))
    stats = getattr(sim, "_contact_stats", None)
    sim.pushes = 0  # contact pushes summed over the steps (numba backend)

    def step() -> None:
        sim.step(pool[next(it) % 64])
        if stats is not None:
            sim.pushes += int(sim._contact_stats[5])
        build_observations(sim, layout, 1200.0)
        combine(reward_shares(sim, REWARD_TERMS), weights)

    return step, sim


def _bench_core(b: int, n: int, reps: int, steps: int, warmup: int) -> dict[str, Any]:
    step, _ = _core_stepper(b, n)
    return measure(step, b * n, warmup=warmup, reps=reps, steps=steps)


def _big_child(n: int, reps: int, steps: int, queue) -> None:  # pragma: no cover - subprocess
    import resource

    from kilo_env.pairs import default_method

    step, sim = _core_stepper(1, n)
    res = measure(step, n, warmup=max(2, steps // 2), reps=reps, steps=steps)
    res["peak_rss_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    res["method"] = default_method(n, sim.backend)
    res["backend"] = sim.backend
    queue.put(res)


def bench_big(reps: int, steps: int, n: int = 10_000) -> dict[str, Any]:
    """1 swarm of ``n`` robots in a fresh process (so its peak RSS is its own)."""
    import multiprocessing as mp

    out: dict[str, Any] = {"load_before": _load()}
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_big_child, args=(n, reps, steps, queue))
    proc.start()
    out["kilo"] = queue.get(timeout=3600)
    proc.join()
    out["load_after"] = _load()
    return out


_COLDSTART_CHILD = """
import json, resource, sys, time
t0 = time.perf_counter()
import kilo_env
t1 = time.perf_counter()
env = kilo_env.parallel_env()
env.reset(seed=0)
env.step({a: env.action_space(a).sample() for a in env.agents})
t2 = time.perf_counter()
ru = resource.getrusage(resource.RUSAGE_SELF)
from kilo_env import backend
print(json.dumps({"import_s": t1 - t0, "first_step_s": t2 - t1,
                  "cpu_s": ru.ru_utime + ru.ru_stime, "backend": backend.get_backend()}))
"""


def _coldstart_run(cache_dir: str, mode: str) -> dict[str, Any]:
    """One fresh process of :data:`_COLDSTART_CHILD` with ``NUMBA_CACHE_DIR=cache_dir`` and
    ``KILO_ENV_BACKEND=mode``."""
    import subprocess

    from kilo_env import backend as kb

    env = {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}
    env["NUMBA_CACHE_DIR"] = cache_dir
    env[kb.ENV_VAR] = mode
    w0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _COLDSTART_CHILD], env=env, check=True,
                          capture_output=True, text=True)
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["wall_s"] = time.perf_counter() - w0  # with the interpreter's own start
    res["notice"] = "compiling" in proc.stderr or "compiles" in proc.stderr
    return res


def _wait_for_warmup(cache_dir: str, timeout_s: float = 3600.0) -> dict[str, Any] | None:
    """The stamp :mod:`kilo_env.warmup` writes in ``cache_dir`` once the background compile
    is done (its wall and CPU seconds), waiting for it; None when no warm-up runs."""
    from kilo_env import backend as kb

    stamp = Path(cache_dir) / kb.STAMP_NAME
    lock = Path(cache_dir) / kb.WARMUP_LOCK
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        if stamp.is_file():
            try:
                return json.loads(stamp.read_text())
            except ValueError:
                pass  # being written
        elif not lock.exists() and time.perf_counter() - t0 > 30.0:
            return None  # no warm-up started, or it failed
        time.sleep(0.5)
    return None


def bench_coldstart(reps: int = 1, mode: str = "auto") -> dict[str, Any]:
    """Import and first ``reset`` + ``step`` in fresh processes: ``reps`` times with an empty
    numba cache (cold; the median is reported), then once with the cache filled (warm).
    ``mode`` is the children's ``KILO_ENV_BACKEND``: ``auto`` (the default a user gets: a
    cold process runs numpy while a background process compiles; the warm run waits for it
    and ``warmup`` gives its time) or ``numba`` (the process compiles what it uses)."""
    import tempfile

    out: dict[str, Any] = {"load_before": _load(), "mode": mode}
    colds = []
    with tempfile.TemporaryDirectory(prefix="kilo_env_cold_") as root:
        for r in range(reps):
            cache = os.path.join(root, str(r))
            os.mkdir(cache)
            colds.append(_coldstart_run(cache, mode))
            if mode == "auto":
                out.setdefault("warmups", []).append(_wait_for_warmup(cache))
        out["warm"] = _coldstart_run(cache, mode)
    out["cold_runs"] = colds
    out["cold"] = {k: statistics.median(c[k] for c in colds)
                   for k in ("import_s", "first_step_s", "cpu_s", "wall_s")}
    out["cold"]["notice"] = all(c["notice"] for c in colds)
    out["cold"]["backend"] = "/".join(sorted({c["backend"] for c in colds}))
    out["load_after"] = _load()
    return out


def _swarm_config(n: int):
    """``SwarmConfig(n_robots=n)``; above the config's bound on ``n_robots`` (a memory guard
    for the (B, N, K) arrays of training) that bound is lifted for this measurement only."""
    from kilo_env.config import SWARM_BOUNDS, SwarmConfig

    high = int(SWARM_BOUNDS["n_robots"].high)
    if n <= high:
        return SwarmConfig(n_robots=n)
    cfg = SwarmConfig(n_robots=high)
    object.__setattr__(cfg, "n_robots", n)
    return cfg


def _metrics_child(n: int, reps: int, queue) -> None:  # pragma: no cover - subprocess
    import resource
    import tracemalloc

    from kilo_env.core import SwarmSim
    from kilo_env.measure import swarm_metrics

    t0 = time.perf_counter()
    sim = SwarmSim(_swarm_config(n), n_swarms=1)
    sim.reset(seed=0)
    sim.step(_random_actions(np.random.default_rng(0), (1, n)))
    res: dict[str, Any] = {"n": n, "setup_s": time.perf_counter() - t0, "links": int(sim.links.n)}
    res["rss_before_bytes"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    hwm_reset = _reset_peak_rss()
    tracemalloc.start()
    w0 = time.perf_counter()
    m = swarm_metrics(sim, 0)  # the first call (loads the compiled kernels from numba's cache)
    res["first_s"] = time.perf_counter() - w0
    res["traced_peak_bytes"] = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    walls, cpus = [], []
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        m = swarm_metrics(sim, 0)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    res.update(median_s=statistics.median(walls), median_cpu_s=statistics.median(cpus),
               min_s=min(walls), max_s=max(walls), reps=reps, backend=sim.backend)
    # the process's peak while only the metrics ran (Linux: VmHWM after resetting it; the
    # reset also resets ru_maxrss, so the lifetime peak is the larger of the two marks)
    res["metrics_peak_rss_bytes"] = _vm_hwm() if hwm_reset else None
    res["peak_rss_bytes"] = max(res["rss_before_bytes"], resource.getrusage(
        resource.RUSAGE_SELF).ru_maxrss * 1024)
    res["values"] = {k: m[k] for k in ("coverage_area_m2", "mean_degree", "giant_component",
                                       "n_components", "lambda2", "robots_outside_giant")}
    queue.put(res)


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark of this process (Linux ``clear_refs``)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return _vm_hwm() is not None
    except OSError:
        return False


def _vm_hwm() -> int | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def bench_metrics(reps: int, sizes: tuple[int, ...] = METRICS_N) -> dict[str, Any]:
    """``swarm_metrics`` of 1 swarm of each size, each in a fresh process (its own peak RSS:
    the simulation's and the metrics')."""
    import multiprocessing as mp

    out: dict[str, Any] = {"load_before": _load(), "runs": []}
    ctx = mp.get_context("spawn")
    for n in sizes:
        queue = ctx.Queue()
        proc = ctx.Process(target=_metrics_child, args=(n, reps, queue))
        proc.start()
        out["runs"].append(queue.get(timeout=3600))
        proc.join()
    out["load_after"] = _load()
    return out


def bench_scaling(reps: int, sizes: tuple[int, ...] = SCALING_N, budget_s: float = 0.3
                  ) -> dict[str, Any]:
    """Per-step time of 1 swarm for every size (core + observations + rewards)."""
    out: dict[str, Any] = {"load_before": _load(), "n": [], "step_s": [], "stop_step_s": [],
                           "pushes_per_robot_step": []}
    for n in sizes:
        for motion in (True, False):
            step, sim = _core_stepper(1, n, motion=motion)
            for _ in range(3):
                step()
            t0 = time.perf_counter()
            step()
            one = max(time.perf_counter() - t0, 1e-6)
            steps = max(3, min(2000, int(budget_s / one)))
            for _ in range(steps // 2):  # warm-up
                step()
            sim.pushes = 0
            res = measure(step, n, warmup=0, reps=reps, steps=steps)
            if motion:
                out["n"].append(n)
                out["step_s"].append(res["step_s"])
                out["pushes_per_robot_step"].append(sim.pushes / (reps * steps * n))
            else:
                out["stop_step_s"].append(res["step_s"])
    n0, n1 = out["n"][0], out["n"][-1]
    growth = out["step_s"][-1] / out["step_s"][0]
    nlogn = (n1 * math.log(n1)) / (n0 * math.log(n0))
    slope = np.polyfit(np.log(out["n"]), np.log(out["step_s"]), 1)[0]
    stop_growth = out["stop_step_s"][-1] / out["stop_step_s"][0]
    out.update(growth=growth, nlogn_growth=nlogn, loglog_slope=float(slope),
               stop_growth=stop_growth, load_after=_load())
    return out


def bench_training(total_rollouts: int = 3) -> dict[str, Any] | None:
    """The default PPO recipe for a few rollouts; the share of wall time in env stepping."""
    try:
        from kilo_env.training.recipe import recipe
        from kilo_env.training.train import train
    except ImportError:
        return None
    import tempfile

    from kilo_env.vec_env import KiloVecEnv

    cfg = recipe()
    cfg.total_steps = cfg.n_slots * cfg.ppo.n_steps * total_rollouts
    cfg.checkpoint_every = cfg.total_steps * 10
    cfg.warm_start = {}  # PPO rollouts only: the row measures the env share of PPO
    spent = {"env": 0.0, "calls": 0}
    orig_step, orig_reset = KiloVecEnv.step_wait, KiloVecEnv.reset

    def timed_step(self):
        t0 = time.perf_counter()
        try:
            return orig_step(self)
        finally:
            spent["env"] += time.perf_counter() - t0
            spent["calls"] += 1

    def timed_reset(self):
        t0 = time.perf_counter()
        try:
            return orig_reset(self)
        finally:
            spent["env"] += time.perf_counter() - t0

    out: dict[str, Any] = {"load_before": _load()}
    KiloVecEnv.step_wait, KiloVecEnv.reset = timed_step, timed_reset
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            train(cfg, Path(tmp) / "run", progress=False, tensorboard=False)
            wall = time.perf_counter() - t0
    finally:
        KiloVecEnv.step_wait, KiloVecEnv.reset = orig_step, orig_reset
    out.update(wall_s=wall, env_s=spent["env"], env_share=spent["env"] / wall,
               agent_steps=cfg.total_steps, samples_per_s=cfg.total_steps / wall,
               n_slots=cfg.n_slots, n_steps=cfg.ppo.n_steps, load_after=_load())
    return out


# =========================================================================== report


def _fmt_rate(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:,.0f}"


def summarise(res: dict[str, Any]) -> list[dict[str, Any]]:
    """Rows ``{row, measured, reference, target, ratio, met}``: ratio = measured / target."""
    rows: list[dict[str, Any]] = []
    t = TARGETS
    if "env" in res:
        r = res["env"]
        kilo, peer = r["kilo"]["rate"], (r.get("mpe2") or {}).get("rate")
        rows.append({"row": "env 1x40 (PettingZoo API), agent-steps/s", "measured": kilo,
                     "reference": peer, "target": f">= {t['env_vs_mpe2']:.0f} x mpe2",
                     "ratio": None if peer is None else kilo / peer / t["env_vs_mpe2"]})
    if "vecenv" in res:
        r = res["vecenv"]
        kilo, peer = r["kilo"]["rate"], (r.get("vmas") or {}).get("rate")
        rows.append({"row": f"vecenv 64x40 ({r['kilo'].get('what')}), agent-steps/s",
                     "measured": kilo, "reference": None, "target": ">= 1,000,000",
                     "ratio": kilo / t["vecenv_rate"]})
        rows.append({"row": "vecenv 64x40 vs VMAS dispersion 64 envs", "measured": kilo,
                     "reference": peer, "target": f">= {t['vecenv_vs_vmas']:.0f} x VMAS",
                     "ratio": None if peer is None else kilo / peer / t["vecenv_vs_vmas"]})
    if "big" in res:
        r = res["big"]["kilo"]
        rows.append({"row": f"1 swarm x 10,000 ({r['method']}), agent-steps/s",
                     "measured": r["rate"], "reference": None, "target": ">= 100,000",
                     "ratio": r["rate"] / t["big_rate"]})
        rows.append({"row": "1 swarm x 10,000, peak RSS [MiB]",
                     "measured": r["peak_rss_bytes"] / 2**20, "reference": None,
                     "target": "< 1024", "ratio": t["big_memory_bytes"] / r["peak_rss_bytes"]})
    if "scaling" in res:
        r = res["scaling"]
        rows.append({"row": "step time growth N=100 -> 10,000 (x)", "measured": r["growth"],
                     "reference": r["nlogn_growth"], "target": "<= N log N growth",
                     "ratio": r["nlogn_growth"] / r["growth"]})
    for run in (res.get("metrics") or {}).get("runs", []):
        n = run["n"]
        if n == 10_000:
            rows.append({"row": "metrics() 1 swarm x 10,000 [ms]",
                         "measured": 1e3 * run["median_s"], "reference": None,
                         "target": "<= 500",
                         "ratio": t["metrics_10k_s"] / max(run["median_s"], 1e-9)})
        elif n == METRICS_BIG_N:
            rows.append({"row": "metrics() 1 swarm x 1,000,000 [s]", "measured": run["median_s"],
                         "reference": None, "target": "<= 10",
                         "ratio": t["metrics_1m_s"] / max(run["median_s"], 1e-9)})
            rows.append({"row": "metrics() 1 swarm x 1,000,000, peak RSS [MiB]",
                         "measured": run["peak_rss_bytes"] / 2**20, "reference": None,
                         "target": "< 4096",
                         "ratio": t["metrics_1m_memory_bytes"] / run["peak_rss_bytes"]})
        else:
            rows.append({"row": f"metrics() 1 swarm x {n:,} [ms]",
                         "measured": 1e3 * run["median_s"], "reference": None, "target": "-",
                         "ratio": None})
    if "torchrl" in res:
        r = res["torchrl"]
        native, vec = r["native"]["rate"], r["vecenv"]["rate"]
        peer = (r.get("pz_wrapper") or {}).get("rate")
        rows.append({"row": "torchrl native 64x40 vs KiloVecEnv 64x40, agent-steps/s",
                     "measured": native, "reference": vec,
                     "target": f">= {t['torchrl_vs_vecenv']:.1f} x KiloVecEnv",
                     "ratio": native / vec / t["torchrl_vs_vecenv"]})
        rows.append({"row": "torchrl native 64x40 vs PettingZooWrapper 1x40",
                     "measured": native, "reference": peer,
                     "target": f">= {t['torchrl_vs_pz_wrapper']:.0f} x wrapper",
                     "ratio": None if peer is None else native / peer
                     / t["torchrl_vs_pz_wrapper"]})
    if "coldstart" in res:
        r = res["coldstart"]["cold"]
        total = r["import_s"] + r["first_step_s"]
        rows.append({"row": "cold start: import + first reset and step [s]", "measured": total,
                     "reference": None, "target": "<= 15",
                     "ratio": t["coldstart_s"] / max(total, 1e-9)})
    for case in (res.get("moving") or {}).get("cases", []):
        what = "ParallelEnv" if case["swarms"] == 1 else "KiloVecEnv"
        rows.append({"row": f"moving vs radial field, {what} {case['swarms']}x{case['robots']},"
                            " step time (x)", "measured": case["ratio"], "reference": None,
                     "target": f"<= {t['moving_vs_radial']:.0f} x radial",
                     "ratio": t["moving_vs_radial"] / case["ratio"]})
    if res.get("training"):
        r = res["training"]
        rows.append({"row": "training: env share of PPO wall time [%]",
                     "measured": 100 * r["env_share"], "reference": None, "target": "<= 20 %",
                     "ratio": t["training_env_share"] / max(r["env_share"], 1e-9)})
    for row in rows:
        row["met"] = None if row["ratio"] is None else bool(row["ratio"] >= 1.0)
    return rows


def print_report(res: dict[str, Any], file=sys.stdout) -> None:
    m = res["machine"]
    print(f"machine: {m['nproc']} CPUs, {m['cpu']}; python {m['python']}, numpy {m['numpy']}, "
          f"numba {m['numba']}, backend {m['backend']}; load average at start "
          f"{m['load_start']:.2f}", file=file)
    for name in ROWS:
        if name in res and res[name]:
            r = res[name]
            print(f"  {name}: load {r.get('load_before', float('nan')):.2f} -> "
                  f"{r.get('load_after', float('nan')):.2f}", file=file)
    if "env" in res:
        r = res["env"]
        print(f"  env: kilo {_fmt_rate(r['kilo']['rate'])} agent-steps/s "
              f"(cpu {_fmt_rate(r['kilo']['rate_cpu'])}), mpe2 {r.get('mpe2_env', '')} "
              f"{_fmt_rate((r.get('mpe2') or {}).get('rate'))}", file=file)
    if "vecenv" in res:
        r = res["vecenv"]
        vm = r.get("vmas") or {}
        print(f"  vecenv: kilo {_fmt_rate(r['kilo']['rate'])} (cpu "
              f"{_fmt_rate(r['kilo']['rate_cpu'])}), VMAS {_fmt_rate(vm.get('rate'))} "
              f"(cpu {_fmt_rate(vm.get('rate_cpu'))}, torch threads {vm.get('torch_threads')})",
              file=file)
        if r.get("kilo_threads"):
            kt = r["kilo_threads"]
            print(f"  vecenv with KILO_ENV_THREADS={kt['threads']}: {_fmt_rate(kt['rate'])} "
                  f"(cpu {_fmt_rate(kt['rate_cpu'])}; not the default: a busy machine "
                  "stalls it)", file=file)
    if "scaling" in res:
        r = res["scaling"]
        pairs = ", ".join(f"{n}: {1e3 * s:.3f} ms" for n, s in zip(r["n"], r["step_s"],
                                                                 strict=True))
        print(f"  scaling: {pairs}; log-log slope {r['loglog_slope']:.2f}", file=file)
        stops = ", ".join(f"{n}: {1e3 * s:.3f} ms" for n, s in zip(r["n"], r["stop_step_s"],
                                                                 strict=True))
        pushes = ", ".join(f"{n}: {p:.1f}" for n, p in zip(r["n"], r["pushes_per_robot_step"],
                                                         strict=True))
        print(f"  scaling, all robots STOP (no contact passes): {stops}; growth "
              f"{r['stop_growth']:.0f} x", file=file)
        print(f"  scaling, contact pushes per robot and step: {pushes}", file=file)
    for run in (res.get("metrics") or {}).get("runs", []):
        print(f"  metrics {run['n']:,} robots ({run['links']:,} links, {run['backend']}): "
              f"median {run['median_s']:.3f} s (cpu {run['median_cpu_s']:.3f} s, "
              f"{run['min_s']:.3f} .. {run['max_s']:.3f}, {run['reps']} reps), first call "
              f"{run['first_s']:.3f} s; peak RSS {run['peak_rss_bytes'] / 2**20:,.0f} MiB "
              f"({run['rss_before_bytes'] / 2**20:,.0f} before the metrics"
              + (f", {run['metrics_peak_rss_bytes'] / 2**20:,.0f} while they ran"
                 if run.get("metrics_peak_rss_bytes") else "")
              + f"), numpy's traced peak of one call {run['traced_peak_bytes'] / 2**20:,.0f} "
              "MiB", file=file)
    if "torchrl" in res:
        r = res["torchrl"]
        pz = r.get("pz_wrapper") or {}
        native, vec = r["native"], r["vecenv"]
        line = (f"  torchrl ({r['length']}-step episodes, interleaved, {native['reps']} rounds):"
                f" native {_fmt_rate(native['rate'])} (cpu {_fmt_rate(native['rate_cpu'])}), "
                f"KiloVecEnv {_fmt_rate(vec['rate'])} (cpu {_fmt_rate(vec['rate_cpu'])}), "
                f"PettingZooWrapper 1x40 {_fmt_rate(pz.get('rate'))} "
                f"(cpu {_fmt_rate(pz.get('rate_cpu'))}); native / KiloVecEnv "
                f"{native['rate'] / vec['rate']:.2f}")
        if pz:
            line += f", native / wrapper {native['rate'] / pz['rate']:.0f}"
        print(line, file=file)
    if "coldstart" in res:
        r = res["coldstart"]
        for name in ("cold", "warm"):
            c = r[name]
            print(f"  coldstart ({r.get('mode', 'numba')}), {name} cache: import "
                  f"{c['import_s']:.2f} s, first reset + step {c['first_step_s']:.2f} s on "
                  f"{c.get('backend', 'numba')} (process cpu {c['cpu_s']:.2f} s, wall with the "
                  f"interpreter's start {c['wall_s']:.2f} s)"
                  + (f", median of {len(r['cold_runs'])}" if name == "cold" else ""), file=file)
        for w in r.get("warmups") or []:
            print("  coldstart: the background compile " + (
                f"took {w['wall_s']:.1f} s ({w['cpu_s']:.1f} s of CPU)" if w else
                "did not finish"), file=file)
    for case in (res.get("moving") or {}).get("cases", []):
        print(f"  moving {case['swarms']}x{case['robots']} ({case['steps']} steps x "
              f"{case['reps']} reps, interleaved): radial {1e3 * case['radial_step_s']:.3f} ms, "
              f"moving {1e3 * case['moving_step_s']:.3f} ms a step, moving / radial "
              f"{case['ratio']:.2f} (CPU time: {1e3 * case['radial_cpu_step_s']:.3f} and "
              f"{1e3 * case['moving_cpu_step_s']:.3f} ms, {case['cpu_ratio']:.2f})", file=file)
    if res.get("training"):
        r = res["training"]
        print(f"  training: {r['agent_steps']:,} agent-steps in {r['wall_s']:.1f} s "
              f"({_fmt_rate(r['samples_per_s'])} samples/s), env {r['env_s']:.2f} s", file=file)
    rows = summarise(res)
    width = max(len(r["row"]) for r in rows) if rows else 10
    print(f"\n{'row':<{width}}  {'measured':>12}  {'reference':>12}  {'target':>18}  "
          f"{'ratio':>6}  met", file=file)
    for r in rows:
        ref = "-" if r["reference"] is None else f"{r['reference']:,.1f}"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        met = "?" if r["met"] is None else ("yes" if r["met"] else "NO")
        print(f"{r['row']:<{width}}  {r['measured']:>12,.1f}  {ref:>12}  {r['target']:>18}  "
              f"{ratio:>6}  {met}", file=file)


def plot_scaling(res: dict[str, Any], path: str | os.PathLike) -> None:
    """Per-step time against N, log-log, with an N log N line through the first point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = res["scaling"]
    n = np.array(r["n"], dtype=float)
    t = np.array(r["step_s"]) * 1e3
    fig, ax = plt.subplots(figsize=(6, 4.2), dpi=120)
    ax.loglog(n, t, "o-", label=f"random actions ({res['machine']['backend']})")
    if r.get("stop_step_s"):
        ax.loglog(n, np.array(r["stop_step_s"]) * 1e3, "s-", label="all robots STOP")
    ref = t[0] * (n * np.log(n)) / (n[0] * np.log(n[0]))
    ax.loglog(n, ref, "--", color="gray", label="N log N (through N = 100)")
    ax.loglog(n, t[0] * n / n[0], ":", color="lightgray", label="N")
    ax.set_xlabel("robots N")
    ax.set_ylabel("time per step [ms]")
    ax.set_title("SwarmSim.step + observations + rewards")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    from kilo_env.atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


# =========================================================================== CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``kilo-env bench``."""
    parser.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS),
                        help="which rows to measure (default: all)")
    parser.add_argument("--reps", type=int, default=5, help="repetitions per row (median)")
    parser.add_argument("--quick", action="store_true",
                        help="fewer steps per repetition (a smoke run, noisier)")
    add_force_argument(parser)
    parser.add_argument("--no-peers", action="store_true", help="skip mpe2 and VMAS")
    parser.add_argument("--json", metavar="PATH", help="write all results as JSON")
    parser.add_argument("--plot", metavar="PATH", help="write the scaling plot (PNG)")
    parser.add_argument("--backend", choices=("numpy", "numba"),
                        help="the kilo_env backend (default: numba, unless KILO_ENV_BACKEND "
                        "names one)")
    parser.add_argument("--training-rollouts", type=int, default=3,
                        help="PPO rollouts of the training row")
    parser.add_argument("--coldstart-reps", type=int, default=1,
                        help="cold runs of the coldstart row (median; each compiles everything)")
    parser.add_argument("--metrics-1m", action="store_true",
                        help="the metrics row also at 1,000,000 robots (~2 GiB, a few minutes)")


def run(args: argparse.Namespace) -> int:
    """Measure the rows of ``args``, print the report; 0 when done (targets missed or not),
    2 when a requested peer is not installed."""
    from kilo_env import backend as kb

    if args.backend:
        kb.set_backend(args.backend)
        os.environ[kb.ENV_VAR] = args.backend  # the subprocess of the big row
    else:
        kb.prefer_compiled()  # the rates are the compiled kernels'; the coldstart row unsets it
    reps = max(1, int(args.reps))
    scale = 0.2 if args.quick else 1.0
    res: dict[str, Any] = {"machine": machine()}
    peers = not args.no_peers
    try:
        if "env" in args.rows:
            res["env"] = bench_env(reps, max(20, int(200 * scale)), peers)
        if "vecenv" in args.rows:
            res["vecenv"] = bench_vecenv(reps, max(10, int(50 * scale)), peers)
    except PeerMissing as exc:
        print(f"kilo-env bench: error: {exc}", file=sys.stderr)
        return 2
    if "big" in args.rows:
        res["big"] = bench_big(reps, max(3, int(10 * scale)))
    if "scaling" in args.rows:
        res["scaling"] = bench_scaling(reps, budget_s=0.3 * scale)
    if "training" in args.rows:
        res["training"] = bench_training(max(1, int(args.training_rollouts)))
    if "metrics" in args.rows:
        sizes = METRICS_N + ((METRICS_BIG_N,) if getattr(args, "metrics_1m", False) else ())
        res["metrics"] = bench_metrics(reps, sizes)
    if "coldstart" in args.rows:
        res["coldstart"] = bench_coldstart(max(1, int(args.coldstart_reps)),
                                           args.backend or "auto")
    if "torchrl" in args.rows:
        try:
            res["torchrl"] = bench_torchrl(reps, peers, length=240 if args.quick else 1200)
        except PeerMissing as exc:
            print(f"kilo-env bench: error: {exc}", file=sys.stderr)
            return 2
    if "moving" in args.rows:
        res["moving"] = bench_moving(reps, scale)
    res["machine"]["load_end"] = _load()
    print_report(res)
    from kilo_env.atomic import atomic_unit, atomic_write

    with atomic_unit():  # --json and --plot as one unit
        if args.json:
            with atomic_write(args.json) as fh:
                json.dump({"results": res, "summary": summarise(res)}, fh, indent=2,
                          default=str)
        if args.plot and "scaling" in res:
            plot_scaling(res, args.plot)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kilo-env bench", description=__doc__.split("\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    with apply_force(args):
        return run(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
