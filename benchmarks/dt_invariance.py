"""Do the paper controller's results depend on the control step ``dt_s``? (issue 17)

Every time constant of the simulator and the controllers is in seconds, so a run at
``dt_s = 0.5`` or ``0.25`` must give the same results as at ``dt_s = 1``, up to noise. This
runs the full scenario (Fig. 5: 40 robots, radial field, the paper controller's default
variant) for ``--time`` robot seconds at each ``dt_s``, ``--seeds`` episodes each, records
every quantity of :data:`QUANTITIES` at its time, and checks that the mean at every ``dt_s``
agrees with the mean at the first one within ``--sigmas`` standard errors of their
difference. Exit status 1 if a quantity does not.

    python -m kilo_env.benchmarks.dt_invariance                 # 1 / 0.5 / 0.25 s, 10 seeds
    python -m kilo_env.benchmarks.dt_invariance --variant text --json out.json
    python -m kilo_env.benchmarks.dt_invariance --set motion_noise_tau_s=0.1

A quantity is ``(time_s, function env -> float)``; ``time_s = None`` means the end. Add one
by writing the function and listing it in :data:`QUANTITIES`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from kilo_env.atomic import add_force_argument, apply_force


def dispersion_radius_m(env: Any) -> float:
    """Mean distance of the robots from their centroid [m]."""
    pos = env.sim.pos[0]
    return float(np.hypot(*(pos - pos.mean(axis=0)).T).mean())


def _metric(name: str) -> Callable[[Any], float]:
    def value(env: Any) -> float:
        return float(env.metrics()[name])
    value.__name__ = name
    return value


QUANTITIES: dict[str, tuple[float | None, Callable[[Any], float]]] = {
    "dispersion_radius_m@180s": (180.0, dispersion_radius_m),
    "mean_degree@180s": (180.0, _metric("mean_degree")),
    "precision_error_norm@400s": (400.0, _metric("precision_error_norm")),
    "spatial_trueness_error_norm@end": (None, _metric("spatial_trueness_error_norm")),
    "spatial_precision_error_norm@end": (None, _metric("spatial_precision_error_norm")),
    "z_col@end": (None, _metric("z_col")),
    "coordinate_mean_m@end": (None, _metric("coordinate_mean_m")),
    "giant_component@end": (None, _metric("giant_component")),
}
"""What is measured, by name: ``(robot time [s] or None for the end, function of the env)``."""


def run_one(job: tuple[float, int, float, dict[str, Any], dict[str, Any]]
            ) -> dict[str, float]:
    """Every quantity of one episode ``(dt_s, seed, time_s, env kwargs, PaperParams
    overrides)``."""
    import kilo_env
    from kilo_env.baselines.paper import PaperController

    dt_s, seed, time_s, env_kwargs, paper = job
    cycles = max(1, round(time_s / dt_s))
    env = kilo_env.parallel_env(dt_s=dt_s, max_cycles=cycles, **env_kwargs)
    policy = PaperController.for_env(env, **paper)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed, len(env.possible_agents))
    at = {}  # control step -> the quantities measured after it
    for name, (t, _) in QUANTITIES.items():
        at.setdefault(cycles if t is None else min(cycles, round(t / dt_s)), []).append(name)
    out: dict[str, float] = {}
    step = 0
    while env.agents:
        acts = policy.act(np.stack([obs[a] for a in env.agents]))
        obs, *_ = env.step(dict(zip(env.agents, acts, strict=True)))
        step += 1
        for name in at.get(step, ()):
            out[name] = QUANTITIES[name][1](env)
    env.close()
    return out


def mean_se(values: list[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (sample std / sqrt(n); 0 for one value)."""
    a = np.asarray(values, dtype=float)
    se = float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else 0.0
    return float(a.mean()), se


def compare(values: dict[float, dict[str, list[float]]], sigmas: float
            ) -> list[dict[str, Any]]:
    """One row per ``(dt_s, quantity)`` after the first ``dt_s``: its difference from the
    first ``dt_s``'s mean, the standard error of that difference, and whether it is within
    ``sigmas`` of them."""
    dts = list(values)
    ref = values[dts[0]]
    rows = []
    for dt in dts[1:]:
        for name, v in values[dt].items():
            (m0, s0), (m1, s1) = mean_se(ref[name]), mean_se(v)
            se = math.hypot(s0, s1)
            diff = m1 - m0
            rows.append({"dt_s": dt, "quantity": name, "diff": diff, "se": se,
                         "ok": bool(abs(diff) <= sigmas * se or diff == 0.0)})
    return rows


def measure(dts: list[float], seeds: int, time_s: float = 1000.0,
            env_kwargs: dict[str, Any] | None = None, paper: dict[str, Any] | None = None,
            workers: int = 2) -> dict[float, dict[str, list[float]]]:
    """``{dt_s: {quantity: [value per seed]}}``; seeds ``0..seeds-1`` at every ``dt_s``."""
    jobs = [(dt, s, time_s, dict(env_kwargs or {}), dict(paper or {}))
            for dt in dts for s in range(seeds)]
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            results = list(pool.map(run_one, jobs))
    else:
        results = [run_one(j) for j in jobs]
    out: dict[float, dict[str, list[float]]] = {}
    for (dt, *_), r in zip(jobs, results, strict=True):
        for name, value in r.items():
            out.setdefault(dt, {}).setdefault(name, []).append(value)
    return out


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--dt", type=float, nargs="+", default=[1.0, 0.5, 0.25],
                    help="control steps dt_s to compare [s]; the first is the reference")
    ap.add_argument("--seeds", type=int, default=10, help="episodes (seeds 0..S-1) per dt_s")
    ap.add_argument("--time", type=float, default=1000.0, help="robot time per episode [s]")
    ap.add_argument("--variant", choices=("firmware", "text"), default="firmware",
                    help="the paper controller's variant")
    ap.add_argument("--sigmas", type=float, default=3.0,
                    help="allowed difference in standard errors of the difference")
    ap.add_argument("--workers", type=int, default=2, help="processes")
    ap.add_argument("--set", type=_setting, action="append", default=[], metavar="KEY=VALUE",
                    help="extra parallel_env keyword (repeatable), e.g. motion_noise=0")
    ap.add_argument("--json", metavar="PATH", help="also write every value as JSON")
    add_force_argument(ap)
    args = ap.parse_args(argv)
    if args.seeds < 2 or args.time <= 0 or args.workers < 1 or any(d <= 0 for d in args.dt):
        ap.error("--seeds must be >= 2, --time, --workers and every --dt > 0")
    env_kwargs = dict(args.set)
    t0 = time.perf_counter()
    values = measure(args.dt, args.seeds, args.time, env_kwargs, {"variant": args.variant},
                     args.workers)
    for dt, per in values.items():
        cells = "  ".join("{} {:.4g} +- {:.2g}".format(q, *mean_se(v)) for q, v in per.items())
        print(f"dt_s {dt:<5g} {cells}")
    rows = compare(values, args.sigmas)
    for r in rows:
        print(f"dt_s {r['dt_s']:<5g} {r['quantity']:<36} diff {r['diff']:+.4g} "
              f"(se {r['se']:.2g}) {'ok' if r['ok'] else 'DIFFERS'}")
    print(f"{args.seeds} seeds per dt_s, {time.perf_counter() - t0:.0f} s")
    if args.json:
        from kilo_env.atomic import atomic_write

        with apply_force(args), atomic_write(args.json, "w") as f:
            json.dump({"args": {"dt": args.dt, "seeds": args.seeds, "time_s": args.time,
                                "variant": args.variant, "env": env_kwargs,
                                "sigmas": args.sigmas},
                       "values": {str(k): v for k, v in values.items()},
                       "compare": rows}, f, indent=1)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
