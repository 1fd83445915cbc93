"""Trace one suite episode: the swarm's state every few steps, to see *why* a score is bad.

A suite's JSON keeps one number per episode. This replays one episode exactly as the suite
plays it (the same env keywords and episode seed, :mod:`.suites`) and prints, every
``--every`` steps: the final-score metrics so far (spatial E_A / Var_ROI, robots in the
giant component and in the ROI), the robots' light readings and estimates (min / median /
max), and the share of ``sum_i (reading_i - z_gt)^2`` that the single robot farthest from
``z_gt`` holds (readings include the sensor noise). A share near 1 means one robot makes the
error. ::

    python -m kilo_env.baselines.experiments.trace --suite test --field spike --episode 4 \\
        --policy exported:runs/recipe/seed2
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from kilo_env.baselines.experiments.suites import SUITE_NAMES, Suite, suite
from kilo_env.baselines.experiments.sweep import run_task
from kilo_env.checks import int_at_least

__all__ = ["trace_episode", "main"]

COLUMNS = ("t", "E_A_spatial", "giant", "in_roi", "reading_min", "reading_med", "reading_max",
           "estimate_min", "estimate_med", "estimate_max", "worst_share")


def _swarm(env: Any, t: int, row: dict[str, float]) -> dict[str, float]:
    """The trace's columns beyond ``env.metrics()`` (:func:`~.sweep.run_task`'s ``extra``)."""
    sim = env.unwrapped.sim
    light = np.ravel(np.asarray(sim.light, dtype=np.float64))
    est = np.ravel(np.asarray(sim.estimate, dtype=np.float64))
    sq = (light - float(row["z_gt"])) ** 2
    total = float(sq.sum())
    return {"t": t, "reading_min": float(light.min()), "reading_med": float(np.median(light)),
            "reading_max": float(light.max()), "estimate_min": float(est.min()),
            "estimate_med": float(np.median(est)), "estimate_max": float(est.max()),
            "worst_share": float(sq.max() / total) if total > 0 else 0.0}


def trace_episode(policy: str, suite_name: str | Suite, field_name: str, episode: int,
                  seed: int = 0, every: int = 100,
                  policy_kwargs: dict[str, Any] | None = None) -> list[dict[str, float]]:
    """The rows of one episode (``episode`` of field ``field_name`` of the suite, evaluation
    seed ``seed``) played by ``policy`` (a :func:`kilo_env.baselines.make_policy` spec), every
    ``every`` steps and the last: the suite's own episode task (:meth:`.Suite.episode_task`)."""
    s = suite(suite_name)
    names = [f.name for f in s.fields]
    if field_name not in names:
        raise ValueError(f"suite {s.name!r} has no field {field_name!r}; its fields: "
                         f"{', '.join(names)}")
    episode = int_at_least("episode", episode, 0)
    every = int_at_least("every", every, 1)
    task = s.episode_task(policy, s.fields[names.index(field_name)], seed, episode,
                          policy_kwargs, record_every=every)
    return [{**row, "E_A_spatial": row["spatial_accuracy_error_norm"],
             "giant": row["giant_component"], "in_roi": row["robots_in_roi"]}
            for row in run_task(task, extra=_swarm).rows]


def format_rows(rows: Sequence[dict[str, float]]) -> str:
    """A plain text table of :func:`trace_episode`'s rows."""
    def cell(key: str, v: float) -> str:
        return f"{v:.3f}" if key in ("E_A_spatial", "worst_share") else f"{v:.0f}"

    lines = ["  ".join(f"{c:>12}" for c in COLUMNS)]
    lines += ["  ".join(f"{cell(c, r[c]):>12}" for c in COLUMNS) for r in rows]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m kilo_env.baselines.experiments.trace",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", required=True,
                   help="a make_policy spec: paper, ppo:DIR, exported:DIR, ...")
    p.add_argument("--suite", default="test", choices=SUITE_NAMES)
    p.add_argument("--field", required=True, help="a field of the suite, e.g. spike")
    p.add_argument("--episode", type=int, default=0, help="episode index (default 0)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    p.add_argument("--every", type=int, default=100, help="steps between rows (default 100)")
    args = p.parse_args(argv)
    try:
        rows = trace_episode(args.policy, args.suite, args.field, args.episode, args.seed,
                             args.every)
    except ValueError as err:
        p.error(str(err))
    print(format_rows(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
