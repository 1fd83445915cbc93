"""The RL clients table of docs/CLIENTS.md: for each client the version installed, the glue
(the class to use, lines of user code) and the speed of a short run on this machine.

    nice -n 19 python -m kilo_env.benchmarks.clients --write docs/CLIENTS.md

Rows with a stepping loop (random actions, no learning) time ``--seconds`` of stepping after
a warm-up and report agent-steps/s (robot transitions) and env-steps/s (swarm steps). The two
BenchMARL rows run the same tiny MAPPO ``Experiment`` (collection and training) through the
native task (:mod:`kilo_env.benchmarl_tasks`) and through TorchRL's ``PettingZooWrapper`` in
BenchMARL's ``SerialEnv``, and report its frames/s (a frame is one swarm step). A client that
is not installed is listed as "not installed". torch runs on one thread (``--threads``): the
networks are tiny, and more threads only cost on a busy 2-core machine.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import atomic_write

BEGIN, END = "<!-- clients:begin (benchmarks/clients.py) -->", "<!-- clients:end -->"
N_ROBOTS = 40
SWARMS = 16
"""Swarms of the batched faces (KiloTorchRLEnv, KiloVecEnv); SuperSuit concatenates 4."""


class Missing(Exception):
    """The client (or a package it needs) is not installed."""


def version(*dists: str) -> str:
    """``"name X.Y"`` of each installed distribution; raise :class:`Missing` otherwise."""
    out = []
    for dist in dists:
        try:
            out.append(f"{dist} {importlib.metadata.version(dist)}")
        except importlib.metadata.PackageNotFoundError:
            raise Missing(dist) from None
    return ", ".join(out)


def _import(*names: str) -> None:
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise Missing(name) from err


def time_loop(step: Callable[[], int], seconds: float, warmup: int = 3) -> tuple[float, int]:
    """``(env-steps/s, env steps)`` of calling ``step`` (it returns the env steps it did)
    for about ``seconds`` after ``warmup`` calls."""
    for _ in range(warmup):
        step()
    done, t0 = 0, time.perf_counter()
    while True:
        done += step()
        wall = time.perf_counter() - t0
        if wall >= seconds:
            return done / wall, done


# ------------------------------------------------------------------------ stepping clients
def torchrl_native(seconds: float) -> dict[str, Any]:
    _import("torchrl")
    from kilo_env.torchrl_env import KiloTorchRLEnv

    env = KiloTorchRLEnv(n_swarms=SWARMS, n_robots=N_ROBOTS, flat_actions=True)
    env.set_seed(0)
    td = env.reset()

    def step() -> int:
        nonlocal td
        _, td = env.step_and_maybe_reset(env.rand_action(td))
        return SWARMS

    return {"version": version("torchrl", "tensordict"), "robots": N_ROBOTS,
            "rate": time_loop(step, seconds)[0], "what": f"{SWARMS} swarms, step_and_maybe_reset"}


def torchrl_wrapper(seconds: float) -> dict[str, Any]:
    _import("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    import kilo_env

    env = PettingZooWrapper(kilo_env.parallel_env(n_robots=N_ROBOTS, flat_actions=True),
                            categorical_actions=True, return_state=True, use_mask=False, seed=0)
    td = env.reset()

    def step() -> int:
        nonlocal td
        _, td = env.step_and_maybe_reset(env.rand_action(td))
        return 1

    return {"version": version("torchrl", "tensordict"), "robots": N_ROBOTS,
            "rate": time_loop(step, seconds)[0], "what": "1 swarm, step_and_maybe_reset"}


def tianshou(seconds: float) -> dict[str, Any]:
    _import("tianshou")
    from tianshou.algorithm.random import MARLRandomDiscreteMaskedOffPolicyAlgorithm
    from tianshou.data import Collector, VectorReplayBuffer

    from kilo_env.tianshou_env import KiloTianshouEnv

    env = KiloTianshouEnv(flat_actions=True, n_robots=N_ROBOTS)
    env.action_space[0].seed(0)
    collector = Collector(MARLRandomDiscreteMaskedOffPolicyAlgorithm(env.action_space[0]), env,
                          VectorReplayBuffer(N_ROBOTS * 200, buffer_num=len(env)))
    collector.reset(gym_reset_kwargs={"seed": 0})

    def step() -> int:
        collector.collect(n_step=20 * N_ROBOTS, random=True)  # 20 swarm steps
        return 20

    return {"version": version("tianshou"), "robots": N_ROBOTS,
            "rate": time_loop(step, seconds, warmup=1)[0],
            "what": "1 swarm, Collector.collect(random=True) into a VectorReplayBuffer"}


def _vec_stepper(venv, n_envs: int, swarms: int) -> Callable[[], int]:
    rng = np.random.default_rng(0)
    space = venv.action_space  # Discrete, or KiloVecEnv's MultiDiscrete
    high = np.asarray(space.nvec) if hasattr(space, "nvec") else int(space.n)
    size = (n_envs, len(high)) if hasattr(space, "nvec") else n_envs
    venv.reset()

    def step() -> int:
        venv.step(rng.integers(0, high, size=size))
        return swarms

    return step


def sb3_vecenv(seconds: float) -> dict[str, Any]:
    _import("stable_baselines3")
    from kilo_env.vec_env import KiloVecEnv

    venv = KiloVecEnv(n_swarms=SWARMS, n_robots=N_ROBOTS)
    return {"version": version("stable_baselines3"), "robots": N_ROBOTS,
            "rate": time_loop(_vec_stepper(venv, venv.num_envs, SWARMS), seconds)[0],
            "what": f"{SWARMS} swarms, VecEnv.step"}


def supersuit_sb3(seconds: float) -> dict[str, Any]:
    _import("supersuit", "stable_baselines3")
    from kilo_env.training.supersuit_compat import supersuit_path

    swarms = 4
    venv = supersuit_path(swarms, n_robots=N_ROBOTS, flat_actions=True)
    return {"version": version("SuperSuit", "stable_baselines3"), "robots": N_ROBOTS,
            "rate": time_loop(_vec_stepper(venv, venv.num_envs, swarms), seconds)[0],
            "what": f"{swarms} swarms, concat_vec_envs_v1 VecEnv.step"}


def rllib(seconds: float) -> dict[str, Any]:
    _import("ray.rllib.env.wrappers.pettingzoo_env")
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import kilo_env

    env = ParallelPettingZooEnv(kilo_env.parallel_env(n_robots=N_ROBOTS, flat_actions=True))
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    agents = list(env.possible_agents)

    def step() -> int:
        acts = dict(zip(agents, rng.integers(0, 96, size=len(agents)).tolist(), strict=True))
        _, _, terminated, truncated, _ = env.step(acts)
        if terminated["__all__"] or truncated["__all__"]:
            env.reset()
        return 1

    return {"version": version("ray"), "robots": N_ROBOTS, "rate": time_loop(step, seconds)[0],
            "what": "1 swarm, ParallelPettingZooEnv.step (the env runner's env, no Ray)"}


# ------------------------------------------------------------------------ BenchMARL (MAPPO)
MAPPO = {"n_robots": 10, "max_cycles": 50}
MAPPO_ENVS, MAPPO_ITERS = 8, 2


def _wrapper_task_class():
    """BenchMARL's task over ``PettingZooWrapper(kilo_env.parallel_env(...))``: the route a
    user takes without :mod:`kilo_env.benchmarl_tasks` (BenchMARL adds the ``SerialEnv``)."""
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    import kilo_env
    from kilo_env.benchmarl_tasks import KiloTaskClass

    class WrapperTask(KiloTaskClass):
        def get_env_fun(self, num_envs, continuous_actions, seed, device):
            config = dict(self.config)
            return lambda: PettingZooWrapper(kilo_env.parallel_env(flat_actions=True, **config),
                                             categorical_actions=True, return_state=True,
                                             use_mask=False, seed=seed, device=device)

    # BenchMARL pickles the task: make the class findable as kilo_env.benchmarks.clients.X
    WrapperTask.__qualname__ = WrapperTask.__name__ = "BenchmarlWrapperTask"
    globals()["BenchmarlWrapperTask"] = WrapperTask
    return WrapperTask


def mappo_frames_per_s(task) -> tuple[float, float, int]:
    """``(frames/s of the whole run, frames/s of its collection, frames)`` of a tiny MAPPO
    Experiment on ``task``."""
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    with tempfile.TemporaryDirectory() as folder:
        cfg = ExperimentConfig.get_from_yaml()
        cfg.max_n_iters, cfg.max_n_frames = MAPPO_ITERS, None
        cfg.on_policy_collected_frames_per_batch = MAPPO_ENVS * MAPPO["max_cycles"]
        cfg.on_policy_n_envs_per_worker = MAPPO_ENVS
        cfg.on_policy_n_minibatch_iters = 1
        cfg.on_policy_minibatch_size = MAPPO_ENVS * MAPPO["max_cycles"] // 2
        cfg.evaluation, cfg.render, cfg.checkpoint_at_end = False, False, False
        cfg.loggers, cfg.save_folder = ["csv"], folder
        exp = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                         model_config=MlpConfig.get_from_yaml(), seed=0, config=cfg)
        t0 = time.perf_counter()
        exp.run()
        wall = time.perf_counter() - t0
        timers = next(Path(folder).glob("*/*/scalars/timers_collection_time.csv"))
        collect = sum(float(line.split(",")[1]) for line in timers.read_text().split())
    return exp.total_frames / wall, exp.total_frames / collect, exp.total_frames


def benchmarl_native(seconds: float) -> dict[str, Any]:
    _import("benchmarl")
    from kilo_env.benchmarl_tasks import KiloTask

    rate, collect, frames = mappo_frames_per_s(KiloTask.KILOBOTS.get_task(config=dict(MAPPO)))
    return {"version": version("benchmarl"), "robots": MAPPO["n_robots"], "rate": rate,
            "collect": collect, "what": f"MAPPO, {MAPPO_ENVS} swarms, {frames} frames"}


def benchmarl_wrapper(seconds: float) -> dict[str, Any]:
    _import("benchmarl")
    task = _wrapper_task_class()("KILOBOTS", dict(MAPPO))
    rate, collect, frames = mappo_frames_per_s(task)
    return {"version": version("benchmarl"), "robots": MAPPO["n_robots"], "rate": rate,
            "collect": collect,
            "what": f"MAPPO, SerialEnv of {MAPPO_ENVS} wrapped swarms, {frames} frames"}


CLIENTS: tuple[tuple[str, str, Callable[[float], dict[str, Any]]], ...] = (
    ("TorchRL, native", "1 line: `KiloTorchRLEnv(n_swarms=B, **config)` "
     "(`kilo_env.torchrl_env`)", torchrl_native),
    ("TorchRL, PettingZooWrapper", "1 line: `PettingZooWrapper(kilo_env.parallel_env("
     "**config), categorical_actions=True)`", torchrl_wrapper),
    ("BenchMARL, native task", "1 line: `KiloTask.KILOBOTS.get_task(config)` "
     "(`kilo_env.benchmarl_tasks`), then BenchMARL's `Experiment`", benchmarl_native),
    ("BenchMARL, PettingZooWrapper", "~40 lines: a `Task` enum and a `TaskClass` (12 "
     "methods) around `PettingZooWrapper(kilo_env.parallel_env(flat_actions=True))` (measured: "
     "`KiloTaskClass` with that `get_env_fun`)", benchmarl_wrapper),
    ("Tianshou", "1 line: `KiloTianshouEnv(flat_actions=True, **config)` "
     "(`kilo_env.tianshou_env`; not `tianshou.env.PettingZooEnv`)", tianshou),
    ("SB3, KiloVecEnv", "1 line: `KiloVecEnv(n_swarms=B, **config)` (`kilo_env.vec_env`)",
     sb3_vecenv),
    ("SuperSuit + SB3", "2 lines: `pettingzoo_env_to_vec_env_v1`, `concat_vec_envs_v1` "
     "(`kilo_env.training.supersuit_compat.supersuit_vec_env` repairs seed and truncation)",
     supersuit_sb3),
    ("RLlib", "1 line + `register_env`: `ParallelPettingZooEnv(kilo_env.parallel_env("
     "**config))` (`kilo_env.training.rllib_env.KiloRLlibEnv` for `kilo-env train "
     "--backend rllib`)", rllib),
)


def measure_all(seconds: float, only: list[str] | None = None) -> list[dict[str, Any]]:
    """One row per client of :data:`CLIENTS` (``only``: the names to run)."""
    rows = []
    for name, glue, fn in CLIENTS:
        if only and name not in only:
            continue
        try:
            row = fn(seconds)
        except Missing as err:
            row = {"version": f"not installed ({err})"}
        rows.append({"client": name, "glue": glue, **row})
    return rows


def _fmt(x: float | None) -> str:
    return "" if x is None else f"{x:,.0f}"


def table(rows: list[dict[str, Any]]) -> str:
    """The markdown table of ``rows``."""
    lines = ["| client | version tested | glue (user code) | run | env-steps/s | "
             "agent-steps/s |", "|---|---|---|---|---:|---:|"]
    for r in rows:
        rate = r.get("rate")
        speed = _fmt(rate)
        if r.get("collect") is not None:
            speed += f" (collection {_fmt(r['collect'])})"
        agents = _fmt(None if rate is None else rate * r["robots"])
        what = r.get("what", "")
        if "robots" in r:
            what = f"{r['robots']} robots, {what}"
        lines.append(f"| {r['client']} | {r['version']} | {r['glue']} | {what} | {speed} | "
                     f"{agents} |")
    return "\n".join(lines)


def write_between_markers(path: Path, text: str) -> None:
    """Replace what lies between :data:`BEGIN` and :data:`END` in ``path`` by ``text``."""
    old = path.read_text()
    if old.count(BEGIN) != 1 or old.count(END) != 1 or old.index(BEGIN) > old.index(END):
        raise ValueError(f"{path} must hold the markers {BEGIN!r} and {END!r} once each, "
                         "in that order")
    head, rest = old.split(BEGIN)
    _, tail = rest.split(END)
    with atomic_write(path, newline="", guard=False) as fh:  # the rest of the file kept
        fh.write(f"{head}{BEGIN}\n{text}\n{END}{tail}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m kilo_env.benchmarks.clients",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0,
                        help="stepping time per row (default 2 s; BenchMARL runs its MAPPO)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--only", nargs="+", choices=[c[0] for c in CLIENTS], metavar="CLIENT",
                        help="measure these clients only")
    parser.add_argument("--write", metavar="MD", type=Path,
                        help="write the table between the markers of this markdown file")
    args = parser.parse_args(argv)
    if not args.seconds > 0 or args.threads < 1:
        parser.error("--seconds must be > 0 and --threads >= 1")
    with contextlib.suppress(ImportError):
        import torch

        torch.set_num_threads(args.threads)
    import os

    load = os.getloadavg()[0]
    text = table(measure_all(args.seconds, args.only))
    note = (f"\nMeasured by `python -m kilo_env.benchmarks.clients --seconds {args.seconds:g}` "
            f"on {os.cpu_count()} CPUs, load average {load:.1f} at the start, torch threads "
            f"{args.threads}.")
    print(text + note)
    if args.write:
        write_between_markers(args.write, text + "\n" + note)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
