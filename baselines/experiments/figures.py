"""``kilo-env figures``: reproduce the paper's Figures 3-7 as CSV data and PNG plots.

Per figure, the data go to CSV files and the plot, laid out like the paper's panels, to a PNG
(matplotlib, Agg; every file written atomically). ``summary.json`` holds the settings, the
wall time of every figure and the key numbers each figure is judged by.

Presets: ``full`` (default; the paper's repetition counts), ``--quick`` (fewer repetitions,
a few minutes on 2 cores) and ``--smoke`` (a tiny run that only checks the pipeline).
The experiments themselves are in :mod:`kilo_env.baselines.experiments.studies`.

The lead wires this module as ``kilo-env figures`` with :func:`add_arguments` and
:func:`run`; it also runs as ``python -m kilo_env.baselines.experiments.figures``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import (
    add_force_argument,
    apply_force,
    atomic_unit,
    atomic_write,
    check_writable_dir,
)
from kilo_env.baselines.experiments import studies as ex
from kilo_env.baselines.experiments.sweep import (
    add_sweep_arguments,
    default_workers,
    path_arg,
    seed_arg,
    sweep_options,
)
from kilo_env.baselines.paper import VARIANTS
from kilo_env.checks import is_int
from kilo_env.fields import ROI_HALF_WIDTH_M, make_field

__all__ = ["FIGURES", "FigureConfig", "add_arguments", "main", "parse_figures", "run",
           "write_csv"]

FIGURES = (3, 4, 5, 6, 7)
C_TRUE, C_PREC, C_ACC = "tab:red", "tab:blue", "black"


@dataclass(frozen=True)
class FigureConfig:
    """Repetitions and lengths of every figure's experiments."""

    fig3_sizes: tuple[int, ...] = (10, 20, 30, 40)
    fig3_runs: int = 5
    fig3_steps: int = 300
    fig4_sizes: tuple[int, ...] = (25, 50, 100)
    fig4_ratios: tuple[float, ...] = tuple(float(x) for x in np.geomspace(0.03, 0.9, 14))
    fig4_runs: int = 1000
    fig4_max_steps: int = 400
    fig5_runs: int = 8
    fig6_runs: int = 5
    fig6_t_sw: tuple[int, ...] = (20, 80, 170)
    fig7_runs: int = 6
    episode_steps: int = 1000
    """Length of the full-scenario episodes (Figs. 5-7) [control steps = s]."""
    record_every: int = 5
    """Figs. 5-7: metrics of every this many seconds go to the CSVs (Fig. 3: every 2 s)."""
    name: str = "full"

    @classmethod
    def full(cls) -> FigureConfig:
        return cls()

    @classmethod
    def quick(cls) -> FigureConfig:
        return cls(fig3_runs=3, fig3_steps=250, fig4_runs=50,
                   fig4_ratios=tuple(float(x) for x in np.geomspace(0.03, 0.9, 12)),
                   fig4_max_steps=300, fig5_runs=4, fig6_runs=3, fig7_runs=3,
                   episode_steps=1000, name="quick")

    @classmethod
    def smoke(cls) -> FigureConfig:
        return cls(fig3_sizes=(6, 10), fig3_runs=1, fig3_steps=30, fig4_sizes=(10, 20),
                   fig4_ratios=(0.05, 0.3, 0.9), fig4_runs=4, fig4_max_steps=40,
                   fig5_runs=2, fig6_runs=1, fig6_t_sw=(5, 20), fig7_runs=2,
                   episode_steps=40, record_every=5, name="smoke")


# --------------------------------------------------------------------------- CLI


def parse_figures(text: str) -> tuple[int, ...]:
    """``"3,5"`` -> ``(3, 5)``; ValueError naming the problem for anything else."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"--figures must list figure numbers from {FIGURES}, e.g. 3,5; "
                         f"got {text!r}")
    out = []
    for part in text.split(","):
        part = part.strip()
        try:
            number = int(part)
        except ValueError:
            raise ValueError(f"--figures: {part!r} is not a figure number; choose from "
                             f"{FIGURES}") from None
        if number not in FIGURES:
            raise ValueError(f"--figures: there is no figure {number} to reproduce; choose "
                             f"from {FIGURES}")
        if number in out:
            raise ValueError(f"--figures: figure {number} is listed twice")
        out.append(number)
    return tuple(sorted(out))


def _figures_arg(text: str) -> tuple[int, ...]:
    try:
        return parse_figures(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("--figures: ")) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``kilo-env figures`` to ``parser``."""
    parser.description = (
        "Reproduce the paper's Figures 3-7: per figure CSV data and a PNG laid out like the "
        "paper's panels, plus summary.json with timings and key numbers.")
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true",
                      help="fewer repetitions (a few minutes on 2 cores) instead of the "
                      "paper's counts")
    size.add_argument("--smoke", action="store_true",
                      help="a tiny run (seconds) that only checks the pipeline")
    parser.add_argument("--out", type=path_arg, default=Path("out/figures"),
                        help="output folder (default out/figures)")
    add_force_argument(parser)
    parser.add_argument("--figures", type=_figures_arg, default=FIGURES,
                        help="comma-separated figures to make, e.g. 3,5 (default 3,4,5,6,7)")
    parser.add_argument("--seed", type=seed_arg, default=0,
                        help="run seed; episode k of every condition is seeded from it "
                        "(default 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--variant", choices=VARIANTS, default="firmware",
                        help="the paper controller's variant: what the robots ran (firmware, "
                        "the default) or the paper's text (docs/FIDELITY.md)")
    parser.add_argument("--sensitivity", action="store_true",
                        help="instead of the figures: the sensitivity study of Fig. 3c and "
                        "Fig. 5 to the model choices (sensitivity.csv/.json/.png; 5 runs per "
                        "condition, --quick 3, --smoke 1 short one; docs/RESULTS.md)")
    add_sweep_arguments(parser)


def _check_args(args: argparse.Namespace) -> tuple[FigureConfig, tuple[int, ...], Path, int]:
    quick, smoke = bool(getattr(args, "quick", False)), bool(getattr(args, "smoke", False))
    if quick and smoke:
        raise ValueError("choose at most one of --quick and --smoke")
    config = getattr(args, "config", None)
    if config is None:
        config = (FigureConfig.smoke() if smoke else FigureConfig.quick() if quick
                  else FigureConfig.full())
    elif not isinstance(config, FigureConfig):
        raise ValueError(f"config must be a FigureConfig, got {type(config).__name__}")
    figures = getattr(args, "figures", FIGURES)
    if isinstance(figures, str):
        figures = parse_figures(figures)
    figures = tuple(figures)
    if not figures or any(f not in FIGURES for f in figures) or len(set(figures)) < len(
            figures):
        raise ValueError(f"figures must be distinct numbers from {FIGURES}, got {figures!r}")
    out = getattr(args, "out", None)
    if out is None or (isinstance(out, str) and not out.strip()):
        raise ValueError("--out DIR is required")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    seed = getattr(args, "seed", 0)
    if not is_int(seed) or seed < 0:
        raise ValueError(f"--seed must be an integer >= 0, got {seed!r}")
    return config, figures, out, int(seed)


def _run_sensitivity(args: argparse.Namespace, config: FigureConfig, out: Path,
                     seed: int) -> int:
    """``kilo-env figures --sensitivity`` (:mod:`kilo_env.baselines.experiments.sensitivity`)."""
    from kilo_env.baselines.experiments.sensitivity import run_sensitivity, write_sensitivity

    runs = {"smoke": 1, "quick": 3}.get(config.name, 5)
    lengths = {"disperse_s": 20, "full_s": 40} if config.name == "smoke" else {}
    workers = getattr(args, "workers", None) or default_workers()
    t0 = time.perf_counter()
    try:
        rows = run_sensitivity(runs=runs, seed=seed, workers=int(workers),
                               progress=not getattr(args, "no_progress", False), **lengths)
    except KeyboardInterrupt as err:
        print("kilo-env figures: interrupted", file=sys.stderr)
        return int(getattr(err, "exit_code", 130))
    paths = write_sensitivity(rows, out)
    print(f"sensitivity study ({config.name} preset, {runs} runs per condition, seed {seed}) "
          f"in {time.perf_counter() - t0:.1f} s")
    for path in paths:
        print(f"wrote {path}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Make the selected figures (``args`` from a parser set up by :func:`add_arguments`).
    Returns 0 (130 if interrupted while simulating, 143 on SIGTERM under ``kilo-env``); raises
    ValueError for bad arguments and unwritable outputs (checked before any work).

    Every episode (and every chunk of Fig. 4's Monte Carlo runs) of the selected figures is
    simulated first, on ``--workers`` (local processes, or Ray with ``--backend ray``); each
    finished one is kept in ``OUT/.episodes`` until the figures are written, so a run that
    was interrupted continues where it stopped. The data do not depend on the workers."""
    config, figures, out, seed = _check_args(args)
    _require_matplotlib()
    check_writable_dir(out, "--out")  # before any work (and before --fresh deletes anything)
    if getattr(args, "sensitivity", False):
        return _run_sensitivity(args, config, out, seed)
    if getattr(args, "cache_dir", None) is not None:
        check_writable_dir(args.cache_dir, "--cache-dir")
    sweep = sweep_options(args, out)
    out.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    variant = getattr(args, "variant", "firmware")
    runner = ex.ExperimentRunner(seed, variant=variant, **sweep.kwargs())
    tasks = _planned_tasks(runner, config, figures)
    total = sum(ex.task_weight(t) for t in tasks)
    bar = tqdm(total=total, desc="simulate", unit="episode", file=sys.stderr,
               disable=bool(getattr(args, "no_progress", False)), dynamic_ncols=True)
    runner.on_episode = bar.update
    summary: dict[str, Any] = {"preset": config.name, "seed": seed, "figures": list(figures),
                               "variant": variant,
                               "config": _jsonable(asdict(config)), "wall_time_s": {},
                               "key_numbers": {}}
    written: list[Path] = []
    t_start = time.perf_counter()
    try:
        runner.run(tasks)
    except KeyboardInterrupt as err:  # Ctrl-C, or SIGTERM raised by kilo_env.cli
        bar.close()
        where = (f"; the finished ones are kept in {sweep.cache_dir}, run the same command "
                 "again to continue" if sweep.cache_dir is not None else "")
        if not sys.stderr.isatty():
            sys.stderr.write("\n")  # the bar's last line may lack its newline
        print(f"kilo-env figures: interrupted{where}", file=sys.stderr)
        return int(getattr(err, "exit_code", 130))
    summary["wall_time_s"]["simulate"] = round(time.perf_counter() - t_start, 2)
    with atomic_unit():  # every figure's files and summary.json as one unit
        makers = {3: _figure3, 4: _figure4, 5: _figure5, 6: _figure6, 7: _figure7}
        for number in figures:
            bar.set_description(f"figure {number}")
            t0 = time.perf_counter()
            files, numbers = makers[number](runner, config, out)
            summary["wall_time_s"][f"fig{number}"] = round(time.perf_counter() - t0, 2)
            summary["key_numbers"][f"fig{number}"] = numbers
            written += files
        bar.close()
        wall = time.perf_counter() - t_start
        summary["wall_time_s"]["total"] = round(wall, 2)
        summary["cpu_count"] = os.cpu_count()
        summary["backend"] = _backend()
        summary["workers"] = {"backend": sweep.backend, "workers": sweep.workers or (
            default_workers() if sweep.backend == "process" else "cluster")}
        summary_path = out / "summary.json"
        with atomic_write(summary_path) as fh:
            json.dump(_jsonable(summary), fh, indent=2)
            fh.write("\n")
        written.append(summary_path)
    sweep.cleanup()
    times = ", ".join(f"fig {k[3:]} {v:.0f} s" for k, v in summary["wall_time_s"].items()
                      if k.startswith("fig"))
    print(f"figures {','.join(map(str, figures))} ({config.name} preset, seed {seed}) in "
          f"{wall:.1f} s wall time (simulation {summary['wall_time_s']['simulate']:.0f} s on "
          f"{summary['workers']['workers']} {sweep.backend} worker(s); figures: {times})")
    for path in written:
        print(f"wrote {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kilo-env figures")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        with apply_force(args):
            return run(args)
    except ValueError as err:
        parser.error(str(err))
    return 2  # pragma: no cover


def _planned_tasks(runner: ex.ExperimentRunner, c: FigureConfig,
                   figures: Sequence[int]) -> list[Any]:
    """Every distinct task of the selected figures, the costliest first (so that the pool's
    last tasks are short ones; the order never changes a result)."""
    specs: list[ex.EpisodeTask] = []
    if 3 in figures:
        specs += [s for _, s in ex.fig3_plan(runner, c.fig3_sizes, c.fig3_runs, c.fig3_steps)]
    if 5 in figures:
        specs += [s for _, s in ex.fig5_plan(runner, c.fig5_runs, c.episode_steps,
                                             record_every=c.record_every)]
    if 6 in figures:
        specs += [s for _, s in ex.fig6_plan(runner, c.fig6_t_sw, c.fig6_runs,
                                             c.episode_steps, min(c.fig6_runs, c.fig5_runs),
                                             record_every=c.record_every)]
    if 7 in figures:
        specs += [s for _, s in ex.fig7_plan(runner, c.fig7_runs, c.episode_steps,
                                             record_every=c.record_every)]
    tasks: list[Any] = list(dict.fromkeys(specs))
    if 4 in figures:
        tasks += ex.fig4_plan(runner, c.fig4_sizes, c.fig4_ratios, c.fig4_runs,
                              c.fig4_max_steps)
    return sorted(tasks, key=_cost, reverse=True)


def _cost(task: Any) -> float:
    """Rough relative run time of a task (robot-steps; Fig. 4's vectorised static swarms
    cost about a tenth of an episode's robot-step)."""
    if isinstance(task, ex.ConsensusChunk):
        return 0.1 * task.n_robots * (task.hi - task.lo) * task.max_steps
    return float(task.env_kwargs["n_robots"] * task.env_kwargs["max_cycles"])


def _backend() -> str:
    """The simulation backend in use (``numpy`` unless a faster one is available)."""
    try:
        from kilo_env import backend as kb
    except ImportError:
        return "numpy"
    get = getattr(kb, "get_backend", None)
    return str(get()) if callable(get) else "numpy"


def _require_matplotlib() -> None:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ValueError("kilo-env figures needs matplotlib: pip install 'kilo_env[plots]'"
                         ) from None


# --------------------------------------------------------------------------- files


def write_csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    """``rows`` as CSV (columns: every key, in order of first appearance; floats to 7
    significant digits), atomically."""
    keys = list(dict.fromkeys(k for row in rows for k in row))
    with atomic_write(path, newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows({k: _cell(v) for k, v in row.items()} for row in rows)
    return path


def _cell(value: Any) -> Any:
    """Floats with 7 significant digits (plenty for plots, half the size of repr)."""
    if isinstance(value, float | np.floating):
        return f"{float(value):.7g}"
    return value


def _new_figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    return path


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return None if not math.isfinite(v) else round(v, 6)
    return value


# --------------------------------------------------------------------------- helpers


def _select(rows: list[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    return [r for r in rows if all(r.get(k) == v for k, v in match.items())]


def _matrix(rows: list[dict[str, Any]], key: str, run_key: str = "run"
            ) -> tuple[np.ndarray, np.ndarray]:
    """Times ``(T,)`` and values ``(runs, T)`` of ``key`` (runs share their record times)."""
    runs = sorted({r[run_key] for r in rows})
    per_run = [[r for r in rows if r[run_key] == k] for k in runs]
    length = min(len(p) for p in per_run)
    t = np.array([r["time_s"] for r in per_run[0][:length]], dtype=float)
    values = np.array([[r[key] for r in p[:length]] for p in per_run], dtype=float)
    return t, values


def _mean_and_runs(ax, t, values, color, label, ls="-", alpha=0.18, lw=1.8):
    for v in values:
        ax.plot(t, v, color=color, alpha=alpha, lw=0.8, ls=ls)
    ax.plot(t, values.mean(axis=0), color=color, lw=lw, ls=ls, label=label)


def _at(t: np.ndarray, values: np.ndarray, when: float) -> np.ndarray:
    """Column of ``values`` at the recorded time closest to ``when``."""
    return values[:, int(np.argmin(np.abs(t - when)))]


def _panel_label(ax, letter: str) -> None:
    ax.set_title(f"{letter})", loc="left", fontsize=10, fontweight="bold")


def _error_panel(ax, rows: list[dict[str, Any]], title: str, info: bool = True) -> None:
    """E_T, E_P, E_A (spatial domain, normalised) vs time, information domain dashed."""
    for key, color, name in (("trueness", C_TRUE, "E_T"), ("precision", C_PREC, "E_P"),
                             ("accuracy", C_ACC, "E_A")):
        t, v = _matrix(rows, f"spatial_{key}_error_norm")
        _mean_and_runs(ax, t, v, color, f"{name} (positions)")
        if info:
            t, v = _matrix(rows, f"{key}_error_norm")
            ax.plot(t, v.mean(axis=0), color=color, lw=1.2, ls="--",
                    label=f"{name} (estimates)")
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("error / Var(field over ROI)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both", lw=0.4)


# --------------------------------------------------------------------------- Figure 3


def _figure3(runner, c: FigureConfig, out: Path):
    rows, finals = ex.fig3_dispersion(runner, c.fig3_sizes, c.fig3_runs, c.fig3_steps)
    files = [write_csv(out / "fig3_dispersion.csv", rows),
             write_csv(out / "fig3_final_network.csv", finals)]
    import matplotlib as mpl

    fig = _new_figure(17, 4.2)
    axes = fig.subplots(1, 4)
    colors = mpl.colormaps["viridis"](np.linspace(0.0, 0.85, len(c.fig3_sizes)))
    numbers: dict[str, Any] = {}
    main, other = runner.variant, ex.other_variant(runner.variant)
    main_rule, other_rule = ex.variant_rule(main), ex.variant_rule(other)
    for n, color in zip(c.fig3_sizes, colors, strict=True):
        sel = _select(rows, condition="dispersion", distance_rule=main_rule, n_robots=n)
        t, cov = _matrix(sel, "coverage_area_m2")
        _, deg = _matrix(sel, "mean_degree")
        _, giant = _matrix(sel, "giant_component")
        _, comps = _matrix(sel, "n_components")
        _mean_and_runs(axes[0], t, cov, color, f"N={n}")
        _mean_and_runs(axes[1], t, deg, color, f"N={n}")
        _mean_and_runs(axes[2], t, giant, color, None)
        for v_cov, v_deg in zip(cov, deg, strict=True):
            axes[3].plot(v_deg, v_cov, color=color, alpha=0.18, lw=0.8)
        axes[3].plot(deg.mean(0), cov.mean(0), color=color, lw=1.8, label=f"N={n}")
        axes[3].plot(deg.mean(0)[-1], cov.mean(0)[-1], "o", color=color, ms=5)
        numbers[f"N{n}"] = _fig3_numbers(t, cov, deg, giant, comps)
    n_max = max(c.fig3_sizes)
    for cond, rule, color, ls, label in (
            ("diffusion", "", "tab:orange", "-", f"diffusion N={n_max}"),
            ("dispersion", other_rule, "tab:red", "--", f"{other} variant N={n_max}")):
        sel = _select(rows, condition=cond, distance_rule=rule)
        t, giant = _matrix(sel, "giant_component")
        _, cov = _matrix(sel, "coverage_area_m2")
        _, deg = _matrix(sel, "mean_degree")
        _, comps = _matrix(sel, "n_components")
        _mean_and_runs(axes[2], t, giant, color, label, ls=ls, alpha=0.12)
        numbers["diffusion" if cond == "diffusion" else f"N{n_max}_{other}_variant"] = (
            _fig3_numbers(t, cov, deg, giant, comps))
    _panel_label(axes[0], "a")
    axes[0].set(xlabel="time [s]", ylabel="covered area [m$^2$]")
    _panel_label(axes[1], "b")
    axes[1].set(xlabel="time [s]", ylabel="mean node degree")
    _panel_label(axes[2], "c")
    axes[2].set(xlabel="time [s]", ylabel="giant component [robots]",
                ylim=(0, 1.3 * n_max))
    _panel_label(axes[3], "d")
    axes[3].set(xlabel="mean node degree", ylabel="covered area [m$^2$]")
    axes[3].set_title("coverage vs connectivity (dot: end)", fontsize=9)
    axes[2].set_title(f"colours as in a): the {main} variant", fontsize=9)
    for ax in axes:
        ax.grid(alpha=0.3, lw=0.4)
    axes[0].legend(fontsize=8)
    axes[2].legend(fontsize=7, loc="upper center", ncol=2)
    fig.suptitle(f"Fig. 3 - dispersion only ({c.fig3_runs} runs per size; link < 10 cm, "
                 f"coverage disks 5 cm)", fontsize=11)
    files.append(_save(fig, out / "fig3_dispersion.png"))
    for key, cond, rule in ((f"{main}_variant", "dispersion", main_rule),
                            (f"{other}_variant", "dispersion", other_rule),
                            ("diffusion", "diffusion", "")):
        sel = [f for f in finals if f["condition"] == cond and f["distance_rule"] == rule
               and f["n_robots"] == n_max]
        numbers[f"final_network_N{n_max}_{key}"] = {
            k: _nanmean([f[k] for f in sel]) for k in sel[0]
            if k.startswith(("giant_", "n_components", "isolated", "gap_", "nn_"))}
    return files, numbers


def _fig3_numbers(t, cov, deg, giant, comps=None) -> dict[str, Any]:
    extra = {} if comps is None else {"n_components_end_mean": float(comps[:, -1].mean())}
    return {**extra,"coverage_end_m2": float(cov[:, -1].mean()),
            "mean_degree_start": float(deg[:, 0].mean()),
            "mean_degree_end": float(deg[:, -1].mean()),
            "giant_180s_mean": float(_at(t, giant, 180.0).mean()),
            "giant_end_mean": float(giant[:, -1].mean()),
            "giant_end_per_run": [int(g) for g in giant[:, -1]]}


# --------------------------------------------------------------------------- Figure 4


def _figure4(runner, c: FigureConfig, out: Path):
    curves, settings = ex.fig4_consensus(runner, c.fig4_sizes, c.fig4_ratios, c.fig4_runs,
                                         c.fig4_max_steps)
    files = [write_csv(out / "fig4_consensus_curves.csv", curves),
             write_csv(out / "fig4_consensus_summary.csv", settings)]
    import matplotlib as mpl

    fig = _new_figure(15, 4.4)
    ax_a, ax_b, ax_c = fig.subplots(1, 3)
    ax_l = ax_c.twinx()
    n_show = c.fig4_sizes[len(c.fig4_sizes) // 2]
    greys = mpl.colormaps["Greys"]
    show = [s for s in settings if s["n_robots"] == n_show]
    for k, s in enumerate(show):
        cur = [r for r in curves if r["n_robots"] == n_show and r["range_ratio"] == s[
            "range_ratio"]]
        steps = np.array([r["step"] for r in cur])
        ep = np.array([r["ep_mean"] for r in cur])
        last = int(min(len(ep) - 1, max(s["steps_simulated"], 1)))
        ax_a.plot(steps[:last + 1], ep[:last + 1],
                  color=greys(0.95 - 0.7 * k / max(len(show) - 1, 1)), lw=1.3,
                  label=f"<k>={s['mean_degree']:.1f}" if k % 2 == 0 else None)
    _panel_label(ax_a, "a")
    ax_a.set(xlabel="iteration (1 s each)", ylabel="E_P / Var(field)", yscale="log")
    ax_a.set_title(f"N={n_show}, mean of runs; darker = lower degree", fontsize=9)
    ax_a.legend(fontsize=7, ncol=2)
    colors = mpl.colormaps["viridis"](np.linspace(0.0, 0.8, len(c.fig4_sizes)))
    numbers: dict[str, Any] = {}
    for n, color in zip(c.fig4_sizes, colors, strict=True):
        sel = [s for s in settings if s["n_robots"] == n]
        deg = np.array([s["mean_degree"] for s in sel])
        steady = np.array([s["ep_steady"] for s in sel])
        t_ss = np.array([s["t_ss_mean"] for s in sel])
        lam = np.array([s["lambda2_mean"] for s in sel])
        conn = np.array([s["frac_connected"] for s in sel])
        x = deg
        ax_b.plot(x, steady, "o-", color=color, ms=3.5, label=f"N={n}")
        ax_c.plot(x, t_ss, "o-", color=color, ms=3.5, label=f"N={n}")
        ax_l.plot(x, lam, ":", color=color, lw=1.6)
        peak = int(np.nanargmax(t_ss))
        ax_c.plot(x[peak], t_ss[peak], "*", color=color, ms=10)
        half = np.flatnonzero(conn >= 0.5)
        if half.size:
            ax_c.axvline(deg[half[0]], color=color, ls="--", lw=0.8, alpha=0.7)
        numbers[f"N{n}"] = {
            "mean_degree": [round(float(d), 3) for d in deg],
            "ep_steady": [float(v) for v in steady],
            "t_ss_mean": [float(v) for v in t_ss],
            "lambda2_mean": [float(v) for v in lam],
            "frac_connected": [float(v) for v in conn],
            "peak_mean_degree": float(deg[peak]), "peak_t_ss": float(t_ss[peak]),
            "frac_connected_at_peak": float(conn[peak]),
            "mean_degree_half_connected": float(deg[half[0]]) if half.size else None,
        }
    _panel_label(ax_b, "b")
    ax_b.set(xlabel="mean node degree", ylabel="steady-state E_P / Var(field)", yscale="log")
    ax_b.set_xscale("symlog", linthresh=0.1)
    max_degree = max(s["mean_degree"] for s in settings)
    ax_b.set_xlim(0, 1.4 * max_degree)
    ax_b.set_title("last iteration, mean of runs", fontsize=9)
    ax_b.legend(fontsize=8)
    _panel_label(ax_c, "c")
    ax_c.set(xlabel="mean node degree", ylabel="iterations to steady state (solid, *: peak)")
    ax_c.set_xscale("symlog", linthresh=0.1)
    ax_c.set_xlim(0, 1.4 * max_degree)
    ax_c.set_title(f"|dE_P| < {ex.CONSENSUS_DELTA:g} for good; dashed: half connected",
                   fontsize=9)
    ax_l.set_ylabel("second largest eigenvalue (dotted)")
    ax_l.set_ylim(0, 1.05)
    for ax in (ax_a, ax_b, ax_c):
        ax.grid(alpha=0.3, which="both", lw=0.4)
    fig.suptitle(f"Fig. 4 - Eq. 1 on static random geometric graphs ({c.fig4_runs} Monte "
                 f"Carlo runs per point; 0.9 m square, range swept)", fontsize=11)
    files.append(_save(fig, out / "fig4_consensus.png"))
    return files, numbers


# --------------------------------------------------------------------------- Figure 5


def _figure5(runner, c: FigureConfig, out: Path):
    series, radial = ex.fig5_radial(runner, c.fig5_runs, c.episode_steps,
                                    record_every=c.record_every)
    files = [write_csv(out / "fig5_radial_timeseries.csv", series),
             write_csv(out / "fig5_radial_distribution.csv", radial)]
    field = make_field("radial")
    fig = _new_figure(16, 4.4)
    ax_a, ax_b, ax_c = fig.subplots(1, 3)
    run0 = [r for r in radial if r["run"] == 0]
    times = [r["time_s"] for r in run0]
    edges = ex.RADIAL_BINS
    grid = np.array([[r[ex.radial_column(b)] for r in run0] for b in range(len(edges) - 1)],
                    dtype=float)
    dt = times[1] - times[0] if len(times) > 1 else 1.0
    mesh = ax_a.pcolormesh(np.r_[times, times[-1] + dt] - dt / 2, edges * 100, grid,
                           cmap="magma", shading="flat")
    fig.colorbar(mesh, ax=ax_a, label="robots per 2.5 cm ring", pad=0.01)
    ax_a.axhline(field.gt_coordinate() * 100, color="cyan", ls="--", lw=1.2,
                 label=f"mean contour {field.gt_coordinate() * 100:.1f} cm")
    s0 = [r for r in series if r["run"] == 0]
    z_col_end = s0[-1]["z_col"]
    r_est = field.radius_m * (1 - z_col_end / field.peak) * 100
    ax_a.axhline(r_est, color="white", ls=":", lw=1.2,
                 label=f"contour of the swarm's estimate {r_est:.1f} cm")
    ax_a.set(xlabel="time [s]", ylabel="distance to the centre [cm]")
    _panel_label(ax_a, "a")
    ax_a.set_title("radial distribution, run 0", fontsize=9)
    ax_a.legend(fontsize=7, loc="upper right", framealpha=0.6)
    _error_panel(ax_b, series, "positions (solid) and estimates (dashed)")
    _panel_label(ax_b, "b")
    ax_b.legend(fontsize=7, ncol=2, loc="lower left")
    t, cov = _matrix(series, "coverage_area_m2")
    _, deg = _matrix(series, "mean_degree")
    ax_d = ax_c.twinx()
    _mean_and_runs(ax_c, t, cov, "tab:green", "covered area")
    _mean_and_runs(ax_d, t, deg, "tab:purple", "mean degree")
    ax_c.set(xlabel="time [s]", ylabel="covered area [m$^2$] (green)")
    ax_d.set_ylabel("mean node degree (purple)")
    _panel_label(ax_c, "c")
    ax_c.grid(alpha=0.3, lw=0.4)
    _, photo = _matrix(series, "n_phototaxis")
    _, cons = _matrix(series, "n_consensus")
    phase_t = {"consensus_half": _first_time(t, (cons + photo).mean(0) >= 20),
               "phototaxis_half": _first_time(t, photo.mean(0) >= 20)}
    for ax in (ax_b, ax_c):
        for key, ls in (("consensus_half", "-."), ("phototaxis_half", ":")):
            if phase_t[key] is not None:
                ax.axvline(phase_t[key], color="grey", ls=ls, lw=1)
    ax_c.set_title("grey: half the swarm averaging (-.) / in phototaxis (:)", fontsize=9)
    fig.suptitle(f"Fig. 5 - full scenario, radial field, N=40 ({c.fig5_runs} runs)",
                 fontsize=11)
    files.append(_save(fig, out / "fig5_radial.png"))
    numbers = {"phase_times_s": phase_t, **_errors_numbers(series)}
    t, cov = _matrix(series, "coverage_area_m2")
    numbers.update({
        "coverage_max_m2": float(cov.mean(0).max()), "coverage_end_m2": float(cov[:, -1].mean()),
        "mean_degree_min": float(deg.mean(0).min()), "mean_degree_end": float(deg[:, -1].mean()),
        "corr_coverage_degree": float(np.corrcoef(cov.mean(0), deg.mean(0))[0, 1]),
    })
    return files, numbers


def _nanmean(values) -> float | None:
    v = np.asarray(values, dtype=float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else None


def _first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else None


def _errors_numbers(series: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in ("spatial_trueness_error_norm", "spatial_precision_error_norm",
                "spatial_accuracy_error_norm", "trueness_error_norm", "precision_error_norm",
                "accuracy_error_norm", "coordinate_mean_m", "z_col", "robots_in_roi",
                "giant_component"):
        if key not in series[0]:
            continue
        t, v = _matrix(series, key)
        out[key] = {"start": float(v[:, 0].mean()),
                    "t200": float(_at(t, v, 200).mean()),
                    "t400": float(_at(t, v, 400).mean()),
                    "end": float(v[:, -1].mean()),
                    "end_per_run": [round(float(x), 4) for x in v[:, -1]]}
    return out


# --------------------------------------------------------------------------- Figure 6


def _figure6(runner, c: FigureConfig, out: Path):
    collective_runs = min(c.fig6_runs, c.fig5_runs)
    series, finals = ex.fig6_control(runner, c.fig6_t_sw, c.fig6_runs, c.episode_steps,
                                     collective_runs, record_every=c.record_every)
    files = [write_csv(out / "fig6_control_timeseries.csv", series),
             write_csv(out / "fig6_control_final.csv", finals)]
    n_panels = len(c.fig6_t_sw) + 1
    fig = _new_figure(4.2 * n_panels, 4.4)
    axes = fig.subplots(1, n_panels)
    letters = "abcdefgh"
    numbers: dict[str, Any] = {}
    for ax, t_sw, letter in zip(axes, c.fig6_t_sw, letters, strict=False):
        sel = _select(series, controller="individual", t_sw=t_sw)
        _error_panel(ax, sel, f"individual control, t_sw = {t_sw} s ({c.fig6_runs} runs)")
        ax.axvline(t_sw, color="grey", ls=":", lw=1)
        _panel_label(ax, letter)
    ymin = max(1e-3, min(ax.get_ylim()[0] for ax in axes[:-1]))
    ymax = max(ax.get_ylim()[1] for ax in axes[:-1])
    for ax in axes[:-1]:
        ax.set_ylim(ymin, ymax)
    axes[0].legend(fontsize=7, ncol=2, loc="lower left")
    groups = [("collective", 0, "collective")] + [("individual", t, f"t_sw={t}")
                                                   for t in c.fig6_t_sw]
    ax = axes[-1]
    ax_r = ax.twinx()
    pos = np.arange(len(groups), dtype=float)
    roi = [[f["robots_in_roi"] for f in _select(finals, controller=g, t_sw=t)]
           for g, t, _ in groups]
    err = [[f["spatial_accuracy_error_norm"] for f in _select(finals, controller=g, t_sw=t)]
           for g, t, _ in groups]
    _boxes(ax, roi, pos - 0.18, "black")
    _boxes(ax_r, err, pos + 0.18, "tab:red")
    ax.set_xticks(pos, [label for *_, label in groups], fontsize=8)
    ax.set_ylabel("robots in the ROI at the end (black)")
    ax.set_ylim(0, 41)
    ax_r.set_ylabel("final E_A (positions) / Var (red)", color="tab:red")
    ax_r.set_ylim(bottom=0)
    _panel_label(ax, letters[n_panels - 1])
    ax.set_title(f"collective: {collective_runs} runs of Fig. 5", fontsize=9)
    ax.grid(alpha=0.3, lw=0.4, axis="y")
    for (g, t, label), r, e in zip(groups, roi, err, strict=True):
        giant = [f["giant_component"] for f in _select(finals, controller=g, t_sw=t)]
        numbers[label] = {"robots_in_roi_mean": float(np.mean(r)),
                          "robots_in_roi": [int(x) for x in r],
                          "spatial_accuracy_error_norm_mean": float(np.mean(e)),
                          "spatial_accuracy_error_norm": [round(float(x), 4) for x in e],
                          "giant_component_mean": float(np.mean(giant))}
    for t_sw in c.fig6_t_sw:
        numbers[f"t_sw={t_sw}"]["errors"] = _errors_numbers(
            _select(series, controller="individual", t_sw=t_sw))
    fig.suptitle("Fig. 6 - individualistic control experiment (no communication), radial "
                 "field, N=40", fontsize=11)
    files.append(_save(fig, out / "fig6_control.png"))
    return files, numbers


def _boxes(ax, data, positions, color) -> None:
    ax.boxplot(data, positions=positions, widths=0.3, patch_artist=False,
               boxprops={"color": color}, whiskerprops={"color": color},
               capprops={"color": color}, medianprops={"color": color, "lw": 2},
               flierprops={"markeredgecolor": color, "markersize": 3}, manage_ticks=False)
    for p, d in zip(positions, data, strict=True):
        ax.plot(np.full(len(d), p), d, ".", color=color, alpha=0.5, ms=4)


# --------------------------------------------------------------------------- Figure 7


def _figure7(runner, c: FigureConfig, out: Path):
    series, positions = ex.fig7_ramp(runner, c.fig7_runs, c.episode_steps,
                                     record_every=c.record_every)
    files = [write_csv(out / "fig7_ramp_timeseries.csv", series),
             write_csv(out / "fig7_ramp_final_positions.csv", positions)]
    field = make_field("ramp")
    finals = {r["run"]: r for r in series}  # last row of each run wins
    runs = sorted(finals)
    errors = np.array([finals[k]["spatial_accuracy_error_norm"] for k in runs])
    rep = runs[int(np.argsort(errors)[len(errors) // 2])]
    fig = _new_figure(11.5, 4.8)
    ax_a, ax_b = fig.subplots(1, 2, width_ratios=[1.0, 1.25])
    ext = 0.55
    xs = np.linspace(-ext, ext, 300)
    xx, yy = np.meshgrid(xs, xs)
    img = field(np.stack([xx, yy], -1))
    im = ax_a.imshow(img, origin="lower", extent=(-ext, ext, -ext, ext), cmap="Greys_r",
                     vmin=0, vmax=1023, alpha=0.9)
    fig.colorbar(im, ax=ax_a, label="light [sensor units]", pad=0.01, shrink=0.85)
    h = ROI_HALF_WIDTH_M
    ax_a.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], color="tab:orange", lw=1, ls="--")
    ax_a.plot([-ext, ext], [-ext, ext], color="gold", lw=1.2, label="diagonal (peak)")
    d_gt = field.gt_coordinate()
    z_col = finals[rep]["z_col"]
    d_est = field.falloff_m * (1 - z_col / field.peak)
    for d, ls, col, label in ((d_gt, "--", "cyan", f"mean contour ({d_gt * 100:.1f} cm)"),
                              (d_est, ":", "magenta",
                               f"contour of the estimate ({d_est * 100:.1f} cm)")):
        off = d * math.sqrt(2.0)
        for sign in (1, -1):
            ax_a.plot(xs, xs + sign * off, color=col, ls=ls, lw=1.3,
                      label=label if sign == 1 else None)
    pts = [p for p in positions if p["run"] == rep]
    from matplotlib.patches import Circle

    for p in pts:
        side = "tab:blue" if p["offset_m"] > 0 else "tab:red"
        ax_a.add_patch(Circle((p["x_m"], p["y_m"]), 0.0165, facecolor=side, edgecolor="white",
                              lw=0.5))
    ax_a.set(xlim=(-ext, ext), ylim=(-ext, ext), xlabel="x [m]", ylabel="y [m]",
             aspect="equal")
    _panel_label(ax_a, "a")
    ax_a.set_title(f"final positions, run {rep} (median final E_A)", fontsize=9)
    ax_a.legend(fontsize=7, loc="lower right", framealpha=0.7)
    _error_panel(ax_b, series, f"{c.fig7_runs} runs; spatial (solid), information (dashed)")
    _panel_label(ax_b, "b")
    ax_b.legend(fontsize=7, ncol=2, loc="lower left")
    fig.suptitle("Fig. 7 - full scenario, ramp (inverted V) field, N=40", fontsize=11)
    files.append(_save(fig, out / "fig7_ramp.png"))
    splits = []
    for k in runs:
        xy = np.array([[p["x_m"], p["y_m"]] for p in positions if p["run"] == k])
        splits.append(ex.ramp_split(xy))
    numbers = {"representative_run": rep, "contour_of_estimate_m": d_est,
               "splits": splits, **_errors_numbers(series)}
    return files, numbers


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

