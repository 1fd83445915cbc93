"""Evaluation harness: any policy, R seeded episodes, metrics time series and a summary.

Episode ``k`` of a run with seed ``s`` is seeded from ``(s, k)`` alone (env and policy), so an
episode's result does not depend on which other episodes run with it, or in what order -- nor
on where it runs: a policy given by name runs its episodes on a pool of workers (local
processes or Ray, :mod:`kilo_env.baselines.experiments.sweep`) with the same results bit for bit.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import kilo_env
from kilo_env.atomic import atomic_unit, atomic_write
from kilo_env.baselines.policy import Policy, episode_seed, run_episode
from kilo_env.checks import int_at_least


@dataclass
class Evaluation:
    """Everything one evaluation run produced."""

    policy: str
    config: dict[str, Any]
    episodes: int
    seed: int
    finals: list[dict[str, float]] = field(default_factory=list)
    """``env.metrics()`` at the last step of every episode."""
    timeseries: list[dict[str, float]] = field(default_factory=list)
    """One row per recorded step: ``episode``, then the metrics."""

    def summary(self) -> dict[str, Any]:
        """The JSON summary: policy, config, episodes, seed and ``final`` statistics."""
        return {
            "policy": self.policy,
            "config": self.config,
            "episodes": self.episodes,
            "seed": self.seed,
            "final": summarise(self.finals),
        }


def summarise(finals: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """``{metric: {"mean", "std", "min", "max"}}`` across episodes (std: population; 0 when
    every episode is the same infinity, e.g. ``time_to_consensus_s`` = inf: not reached, and
    inf when only some are infinite)."""
    if not finals:
        return {}
    out = {}
    for key in finals[0]:
        values = np.array([f[key] for f in finals], dtype=np.float64)
        same_inf = bool(np.isinf(values[0]) and (values == values[0]).all())
        if same_inf:
            std = 0.0
        elif np.isinf(values).any():
            std = math.inf
        else:
            std = float(values.std())
        out[key] = {"mean": float(values.mean()),
                    "std": std,
                    "min": float(values.min()), "max": float(values.max())}
    return out


def evaluate(
    policy: str | Callable[[Any], Policy],
    policy_name: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    episodes: int = 8,
    seed: int = 0,
    record_every: int = 1,
    progress: bool = True,
    *,
    policy_kwargs: dict[str, Any] | None = None,
    workers: int | None = 1,
    backend: str = "process",
    address: str | None = None,
    cache_dir: str | os.PathLike | None = None,
) -> Evaluation:
    """Run ``episodes`` seeded episodes of a policy on ``parallel_env(**env_kwargs)``.

    ``policy``: a policy spec -- a :func:`kilo_env.baselines.make_policy` name (``"paper"``, ...,
    ``"ppo:PATH"``, ``"rllib:PATH"``) with ``policy_kwargs`` -- whose episodes can run on a
    pool of workers; or a factory ``env -> Policy``, run in this process (``workers=1``, no
    cache). Both give the same results for the same policy: episode ``k`` is seeded from
    ``(seed, k)`` alone.

    ``policy_name``: the name in the summary (default: the spec). ``record_every``: keep every
    this many steps of the metrics time series (the last step of an episode is always kept).
    ``workers`` / ``backend`` / ``address``: see
    :func:`~kilo_env.baselines.experiments.sweep.run_tasks`
    (``workers=None``: all local cores). ``cache_dir``: finished episodes are kept there and
    not run again (resume).
    """
    episodes = int_at_least("episodes", episodes, 1)
    record_every = int_at_least("record_every", record_every, 1)
    env_kwargs = dict(env_kwargs or {})
    if isinstance(policy, str):
        return _evaluate_spec(policy, policy_name or policy, env_kwargs, episodes, seed,
                              record_every, progress, dict(policy_kwargs or {}), workers,
                              backend, address, cache_dir)
    if not callable(policy):
        raise ValueError(f"policy must be a policy name or a factory env -> Policy, got "
                         f"{policy!r}")
    if policy_name is None:
        raise ValueError("policy_name is required with a policy factory")
    if policy_kwargs:
        raise ValueError("policy_kwargs go with a policy name, not a factory")
    if workers != 1 or backend != "process" or address is not None or cache_dir is not None:
        raise ValueError("a policy factory runs in this process only (workers=1, no cache); "
                         "pass a policy name (and policy_kwargs) to use workers")
    make_policy = policy
    env = kilo_env.parallel_env(**env_kwargs)
    policy = make_policy(env)
    result = Evaluation(policy_name, _jsonable(env_kwargs), episodes, seed)
    total = episodes * env.config.max_cycles
    with _progress(total, f"{policy_name}", progress) as bar:  # closed on errors too
        for k in range(episodes):
            rows: list[dict[str, float]] = []

            def record(env_: Any, t: int, rows: list = rows, k: int = k) -> None:
                if t % record_every == 0 or not env_.agents:
                    rows.append({"episode": k, **env_.metrics()})
                if t:
                    bar.update(1)

            result.finals.append(run_episode(env, policy, seed=episode_seed(seed, k),
                                             on_step=record))
            result.timeseries.extend(rows)
    env.close()
    return result


def _evaluate_spec(policy: str, name: str, env_kwargs: dict[str, Any], episodes: int,
                   seed: int, record_every: int, progress: bool, policy_kwargs: dict[str, Any],
                   workers: int | None, backend: str, address: str | None,
                   cache_dir: str | os.PathLike | None) -> Evaluation:
    from kilo_env.baselines import make_policy, policy_kinds
    from kilo_env.baselines.experiments.sweep import EpisodeTask, policy_fingerprint, run_tasks

    # bad env keywords, policy names or keywords fail here, not in a worker
    env = kilo_env.parallel_env(**env_kwargs)
    if ":" in policy:
        kind, path = policy.split(":", 1)
        if kind not in policy_kinds():
            raise ValueError(f"unknown policy {policy!r}")
        if not path or not Path(path).exists():
            raise ValueError(f"policy {policy!r}: {path!r} does not exist")
    else:
        make_policy(policy, env=env, **policy_kwargs)
    env.close()
    fingerprint = policy_fingerprint(policy)
    tasks = [EpisodeTask(policy, env_kwargs, int(seed), k, policy_kwargs, record_every,
                         fingerprint) for k in range(episodes)]
    with _progress(episodes, name, progress, unit="episode") as bar:  # closed on errors too
        outcomes = run_tasks(tasks, workers=workers, backend=backend, address=address,
                             cache_dir=cache_dir, on_done=lambda task, out: bar.update(1))
    result = Evaluation(name, _jsonable(env_kwargs), episodes, seed)
    for task, outcome in zip(tasks, outcomes, strict=True):
        result.finals.append(outcome.final)
        result.timeseries.extend({"episode": task.index, **row} for row in outcome.rows)
    return result


RESULT_FILES = ("summary.json", "timeseries.csv")
"""The files :func:`write_results` writes in its folder."""


def write_results(result: Evaluation, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """``out_dir/summary.json`` and ``out_dir/timeseries.csv`` as one unit
    (:func:`~kilo_env.atomic.atomic_unit`): an error (a full disk) leaves the previous pair
    as it was, and the OSError names the file being written."""
    out = Path(out_dir)
    summary_path, csv_path = (out / name for name in RESULT_FILES)
    keys = list(dict.fromkeys(k for row in result.timeseries for k in row))
    with atomic_unit():
        with atomic_write(csv_path, newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=keys)
            writer.writeheader()
            writer.writerows(result.timeseries)
        with atomic_write(summary_path) as fh:
            json.dump(result.summary(), fh, indent=2)
            fh.write("\n")
    return summary_path, csv_path


def _jsonable(config: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for key, value in config.items():
        if isinstance(value, str | int | float | bool) or value is None:
            out[key] = value
        elif isinstance(value, dict):
            out[key] = _jsonable(value)
        else:
            out[key] = getattr(value, "name", type(value).__name__)
    return out


def _progress(total: int, desc: str, enabled: bool, unit: str = "step"):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, leave=False)


__all__ = ["Evaluation", "episode_seed", "evaluate", "summarise", "write_results"]
