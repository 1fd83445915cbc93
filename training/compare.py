"""``kilo-env compare``: the scripted baselines and trained PPO models on the same episodes.

Every policy runs through :func:`kilo_env.baselines.experiments.harness.evaluate` with the
same env keywords,
episode count and seed, so episode ``k`` starts from the same swarm for every policy. The
output (written as one unit, :func:`kilo_env.atomic.atomic_unit`: all new or all as
before):

- ``DIR/compare.md``  -- the table (mean +- std over episodes of the final-step metrics);
- ``DIR/compare.json`` -- the same numbers with min/max, the env keywords and the seed;
- ``DIR/error_curves.png`` -- mean error curves over time (needs matplotlib);
- ``DIR/<policy>/summary.json`` and ``timeseries.csv`` -- the harness's own files.

With named evaluation suites (:func:`run_suite_compare`, ``kilo-env compare --suite NAME``)
every policy plays the suite's fixed episodes
(:mod:`kilo_env.baselines.experiments.suites`), all in one pool of workers, and the output is
``DIR/suite_NAME.json`` and ``DIR/suite_NAME.png`` per suite.
"""

from __future__ import annotations

import csv
import json
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import atomic_path, atomic_unit, atomic_write
from kilo_env.baselines.experiments.harness import Evaluation, evaluate, write_results
from kilo_env.baselines.experiments.suites import (
    PolicySpec,
    SuiteResult,
    parse_suite_names,
    run_suites,
    suite,
    write_suite_outputs,
)

COMPARE_FILES = ("compare.json", "compare.md", "error_curves.png")
"""The files of a comparison (without ``--suite``) beside each policy's harness files."""

COLUMNS = (
    ("accuracy_error_norm", "E_A info"),
    ("trueness_error_norm", "E_T info"),
    ("precision_error_norm", "E_P info"),
    ("spatial_accuracy_error_norm", "E_A spatial"),
    ("spatial_trueness_error_norm", "E_T spatial"),
    ("spatial_precision_error_norm", "E_P spatial"),
    ("giant_component", "kept (giant)"),
    ("robots_in_roi", "in ROI"),
    ("coverage_area_m2", "coverage m^2"),
)
"""``(metric, column title)`` of the table; errors are normalised by the field's variance."""


@dataclass
class Entry:
    """One policy of the comparison: a display name and a factory ``env -> Policy``."""

    name: str
    make: Callable[[Any], Any]


def default_entries(t_sw: int = 80, ppo: Sequence[str] = ()) -> list[Entry]:
    """paper (the firmware variant), paper(text), individual(t_sw), diffusion, random, then
    one entry per PPO model path."""
    from kilo_env.baselines import make_policy

    entries = [
        Entry("paper", lambda env: make_policy("paper", env=env)),
        Entry("paper(text)", lambda env: make_policy("paper", env=env, variant="text")),
        Entry(f"individual(t_sw={t_sw})", lambda env: make_policy("individual", env=env,
                                                                   t_sw=t_sw)),
        Entry("diffusion", lambda env: make_policy("diffusion", env=env)),
        Entry("random", lambda env: make_policy("random", env=env)),
    ]
    for label, path in zip(ppo_labels(ppo), ppo, strict=True):
        entries.append(Entry(label, lambda env, p=path: make_policy(f"ppo:{p}", env=env)))
    return entries


def ppo_labels(paths: Sequence[str | os.PathLike]) -> list[str]:
    """One distinct row label per PPO path: ``ppo(NAME)``, NAME the last part of the path,
    or as many of its last parts as tell it from the other paths (``/a/run`` and ``/b/run``
    are ``ppo(a/run)`` and ``ppo(b/run)``). ValueError naming a path given twice (the same
    folder or file, however written)."""
    seen: dict[Path, str] = {}
    for p in paths:
        key = Path(p).resolve()
        if key in seen:
            raise ValueError(f"--ppo {p}: the same model as --ppo {seen[key]} (give each "
                             "model once)")
        seen[key] = str(p)
    parts = [Path(os.path.abspath(p)).parts for p in paths]

    def tail(ps: tuple[str, ...], k: int) -> tuple[str, ...]:
        return ps[max(len(ps) - k, 0):]

    labels = []
    for i, ps in enumerate(parts):
        k = 1
        while k < len(ps) and any(tail(other, k) == tail(ps, k)
                                  for j, other in enumerate(parts) if j != i):
            k += 1
        labels.append(f"ppo({Path(*tail(ps, k))})")
    return labels


def run_compare(entries: Sequence[Entry], env_kwargs: dict[str, Any], episodes: int, seed: int,
                out_dir: str | os.PathLike, record_every: int = 10,
                progress: bool = True) -> dict[str, Evaluation]:
    """Evaluate every entry on the same episodes and write the outputs (module docstring)."""
    out = Path(out_dir)
    results = {entry.name: evaluate(entry.make, entry.name, env_kwargs, episodes=episodes,
                                    seed=seed, record_every=record_every, progress=progress)
               for entry in entries}
    summaries = {name: r.summary()["final"] for name, r in results.items()}
    first = next(iter(results.values()))
    table = format_table(summaries)
    header = (f"{episodes} episodes, seed {seed}, env {json.dumps(first.config)}; errors / "
              "Var_ROI(field), mean +- std over episodes of the final step\n\n")
    with atomic_unit():  # every file of the comparison as one unit
        for name, result in results.items():
            write_results(result, out / _slug(name))
        js, md, curves = COMPARE_FILES
        with atomic_write(out / js) as fh:
            json.dump({"env": first.config, "episodes": episodes, "seed": seed,
                       "final": summaries}, fh, indent=2)
            fh.write("\n")
        with atomic_write(out / md) as fh:
            fh.write(header + table + "\n")
        plot_error_curves(results, out / curves)
    return results


def format_table(summaries: dict[str, dict[str, dict[str, float]]]) -> str:
    """A Markdown table: one row per policy, ``mean +- std`` per column."""
    titles = ["policy"] + [t for _, t in COLUMNS]
    rows = []
    for name, final in summaries.items():
        rows.append([name] + ["n/a" if final.get(key) is None else _cell(key, final[key])
                              for key, _ in COLUMNS])
    widths = [max(len(r[c]) for r in [titles, *rows]) for c in range(len(titles))]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths, strict=True))) + " |"

    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(titles), rule, *[line(r) for r in rows]])


def _cell(key: str, st: dict[str, float]) -> str:
    if key in ("giant_component", "robots_in_roi"):
        return f"{st['mean']:.1f} +- {st['std']:.1f}"
    return f"{st['mean']:.3f} +- {st['std']:.3f}"


def mean_curves(result: Evaluation,
                keys: Sequence[str]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Times and the episode-mean of every metric in ``keys`` at each recorded time."""
    rows = result.timeseries
    times = np.array(sorted({r["time_s"] for r in rows}))
    index = {t: i for i, t in enumerate(times)}
    curves = {}
    for key in keys:
        total = np.zeros(len(times))
        count = np.zeros(len(times))
        for r in rows:
            i = index[r["time_s"]]
            total[i] += r[key]
            count[i] += 1
        curves[key] = total / np.maximum(count, 1)
    return times, curves


def plot_error_curves(results: dict[str, Evaluation], path: Path) -> Path | None:
    """Mean information/spatial accuracy error and giant component over time, one line per
    policy; None (nothing written) without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        import warnings

        warnings.warn("matplotlib is not installed: no error_curves.png", stacklevel=2)
        return None
    panels = (("accuracy_error_norm", "E_A (estimates) / Var"),
              ("spatial_accuracy_error_norm", "E_A (positions) / Var"),
              ("precision_error_norm", "E_P (estimates) / Var"),
              ("giant_component", "robots in giant component"))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8))
    for name, result in results.items():
        times, curves = mean_curves(result, [k for k, _ in panels])
        for ax, (key, _) in zip(axes, panels, strict=True):
            ax.plot(times, curves[key], label=name)
    for ax, (key, title) in zip(axes, panels, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        if key != "giant_component":
            ax.set_yscale("symlog", linthresh=1e-2)
    return _save(fig, axes, path)


def _save(fig, axes, path: Path) -> Path:
    """Legend on the first panel, tight layout, an atomic PNG write; closes ``fig``."""
    import matplotlib.pyplot as plt

    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    return path


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", name).strip("_")


def suite_policies(t_sw: int = 80, ppo: Sequence[str] = ()) -> list[PolicySpec]:
    """paper (the firmware variant), paper(text), individual(t_sw), diffusion, random, then
    one spec per PPO model path (the same line-up as :func:`default_entries`, as specs that
    run on workers)."""
    specs = [PolicySpec("paper", "paper"),
             PolicySpec("paper(text)", "paper", {"variant": "text"}),
             PolicySpec(f"individual(t_sw={t_sw})", "individual", {"t_sw": int(t_sw)}),
             PolicySpec("diffusion", "diffusion"), PolicySpec("random", "random")]
    for label, path in zip(ppo_labels(ppo), ppo, strict=True):
        specs.append(PolicySpec(label, f"ppo:{path}"))
    return specs


def run_suite_compare(suites: Sequence[str], t_sw: int = 80, ppo: Sequence[str] = (),
                      out_dir: str | os.PathLike = "out/compare", seed: int = 0,
                      episodes: int | None = None, max_cycles: int | None = None,
                      robots: int | None = None, workers: int | None = None,
                      progress: bool = True) -> dict[str, dict[str, SuiteResult]]:
    """Every policy of :func:`suite_policies` on the named suites (``["paper,test"]`` works),
    the same episodes for each; writes ``out_dir/suite_NAME.{json,png}`` per suite.
    ``episodes`` / ``max_cycles`` / ``robots`` override the suites' own."""
    names = parse_suite_names(suites)
    chosen = [suite(n).with_overrides(episodes=episodes, max_cycles=max_cycles, robots=robots)
              for n in names]
    results = run_suites(suite_policies(t_sw, ppo), chosen, seed=seed, workers=workers,
                         progress=progress)
    runs = {label: Path(p) for label, p in zip(ppo_labels(ppo), ppo, strict=True)
            if Path(p).is_dir()}
    with atomic_unit():  # every suite's files and the training curves as one unit
        for by_policy in results.values():
            write_suite_outputs(by_policy, out_dir)
        if runs:
            plot_training_curves(runs, Path(out_dir) / "training_curves.png")
    return results


CURVE_PANELS = (("episode/spatial_accuracy_error_norm", "E_A (positions) / Var"),
                ("episode/accuracy_error_norm", "E_A (estimates) / Var"),
                ("episode/giant_component", "robots in giant component"))
"""``(progress.csv column, title)`` of :func:`plot_training_curves`."""


def read_progress(run_dir: Path) -> dict[str, np.ndarray]:
    """The logged columns of a run's ``tb/progress.csv`` as float arrays (NaN where a row
    has no value), with ``time/total_timesteps``; empty without the file."""
    path = Path(run_dir) / "tb" / "progress.csv"
    if not path.is_file():
        return {}
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    keys = rows[0].keys() if rows else []
    return {k: np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows])
            for k in keys}


def plot_training_curves(runs: dict[str, Path], path: Path) -> Path | None:
    """The episode metrics logged during training (final step of every finished training
    episode, mean over the swarms that finished) against agent-steps, one line per run;
    None when no run has a ``tb/progress.csv`` or matplotlib is missing."""
    data = {name: read_progress(d) for name, d in runs.items()}
    data = {name: d for name, d in data.items() if "time/total_timesteps" in d}
    if not data:
        return None
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(1, len(CURVE_PANELS), figsize=(4.2 * len(CURVE_PANELS), 3.6))
    for name, d in data.items():
        x = d["time/total_timesteps"]
        for ax, (key, _) in zip(axes, CURVE_PANELS, strict=True):
            if key in d:
                keep = ~np.isnan(d[key])
                ax.plot(x[keep] / 1e6, d[key][keep], marker=".", label=name)
    for ax, (_, title) in zip(axes, CURVE_PANELS, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("PPO agent-steps [M] (training fields)")
        ax.grid(alpha=0.3)
    return _save(fig, axes, path)
