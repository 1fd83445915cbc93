"""Does a quantity depend on the control step ``dt_s``? (issue 17: time constants in seconds)

Runs the paper's controller (``PaperController.for_env(env, dispersion_only=True)`` by
default: the Fig. 3 dispersion) for a fixed robot time at each ``dt_s`` (``max_cycles =
round(time_s / dt_s)``), a few seeds each, and prints every quantity of :data:`QUANTITIES` at
the end as mean +- standard error over the seeds. A quantity is a function ``env -> float`` of
the final state; add one by writing it and listing it in :data:`QUANTITIES`.

    python -m kilo_env.benchmarks.dt_invariance --dt 1 0.5 0.25 --seeds 10
    python -m kilo_env.benchmarks.dt_invariance --set motion_noise_tau_s=0.1 --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np


def dispersion_radius_m(env: Any) -> float:
    """Mean distance of the robots from their centroid [m]."""
    pos = env.sim.pos[0]
    return float(np.hypot(*(pos - pos.mean(axis=0)).T).mean())


QUANTITIES: dict[str, Callable[[Any], float]] = {
    "dispersion_radius_m": dispersion_radius_m,
}
"""The quantities measured at the end of every episode, by name."""


def _value(text: str) -> Any:
    """``--set`` value: JSON (numbers, true/false, quoted strings), else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _setting(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    return key, _value(value)


def run_one(dt_s: float, seed: int, time_s: float, env_kwargs: dict[str, Any],
            dispersion_only: bool) -> dict[str, float]:
    """Every quantity at the end of one episode of ``time_s`` robot seconds at ``dt_s``."""
    import kilo_env
    from kilo_env.baselines.paper import PaperController
    from kilo_env.baselines.policy import run_episode

    cycles = max(1, round(time_s / dt_s))
    env = kilo_env.parallel_env(dt_s=dt_s, max_cycles=cycles, **env_kwargs)
    policy = PaperController.for_env(env, dispersion_only=dispersion_only)
    run_episode(env, policy, seed=seed)
    out = {name: fn(env) for name, fn in QUANTITIES.items()}
    env.close()
    return out


def mean_se(values: list[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (sample std / sqrt(n); 0 for one value)."""
    a = np.asarray(values, dtype=float)
    se = float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else 0.0
    return float(a.mean()), se


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--dt", type=float, nargs="+", default=[1.0, 0.5, 0.25],
                    help="control steps dt_s to compare [s]")
    ap.add_argument("--seeds", type=int, default=10, help="episodes (seeds 0..S-1) per dt_s")
    ap.add_argument("--time", type=float, default=180.0, help="robot time per episode [s]")
    ap.add_argument("--full-controller", action="store_true",
                    help="the whole paper controller instead of dispersion only")
    ap.add_argument("--set", type=_setting, action="append", default=[], metavar="KEY=VALUE",
                    help="extra parallel_env keyword (repeatable), e.g. motion_noise=0")
    ap.add_argument("--quantities", nargs="+", choices=list(QUANTITIES),
                    default=list(QUANTITIES), help="what to report")
    ap.add_argument("--json", metavar="PATH", help="also write every value as JSON")
    args = ap.parse_args(argv)
    env_kwargs = dict(args.set)
    rows: dict[str, dict[str, list[float]]] = {}
    for dt in args.dt:
        t0 = time.perf_counter()
        per = [run_one(dt, seed, args.time, env_kwargs, not args.full_controller)
               for seed in range(args.seeds)]
        rows[str(dt)] = {q: [p[q] for p in per] for q in args.quantities}
        cells = "  ".join("{} {:.4f} +- {:.4f}".format(q, *mean_se(v))
                          for q, v in rows[str(dt)].items())
        print(f"dt_s {dt:<6g} {cells}   ({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": {"dt": args.dt, "seeds": args.seeds, "time_s": args.time,
                                "dispersion_only": not args.full_controller,
                                "env": env_kwargs}, "values": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
