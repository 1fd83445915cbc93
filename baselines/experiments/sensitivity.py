"""Sensitivity of the two headline results to the model choices no source pins down.

The paper's Fig. 3c (dispersion only, N = 40: the giant component at the end of 300 s) and
its Fig. 5 end state (the full scenario on the radial field: trueness and precision errors of
the positions, the swarm's mean radius, robots outside the giant component) under each
choice, one at a time from the default (the firmware variant of the paper controller):

=================== ===================================== ==============================
choice              values                                source of each value
=================== ===================================== ==============================
controller          firmware / text variant               authors' firmware / paper
radio               independent / crowded / csma / aloha  Kilombo, kilolib / ARGoS medium /
                                                          Kilobot MAC / a bound, no source
range ``r_comm_m``  0.10 / 0.11 / 0.12 m                  paper, ARGoS / Kilobot spread
leg-noise redraw    every 1 s / every 0.1 s tick          this project / authors' fork
distance readings   x 1 / 0.8 / 1.2 (``distance_scale``)  unbiased / IR reflections: none
light sensor        gamma 1 / 0.7 / 1.5 (``light_gamma``) linear / no source
motor spread        10 % / 30 % / 0 (``calibration_spread``) Kilosim / no source
=================== ===================================== ==============================

The last three are robot effects no simulator here has a measured value for: candidates for
what no variant reproduces (docs/RESULTS.md).

:func:`run_radio_study` compares the radio models (``SwarmConfig.radio``) on what a robot
hears in the start patch and on the key numbers of Fig. 3 and Fig. 5, with the same seeds for
every model (``python -m kilo_env.baselines.experiments.sensitivity --radio``).

``run_sensitivity`` returns one row per condition (means and standard deviations over the
runs); :func:`write_sensitivity` writes ``sensitivity.csv``, ``sensitivity.json`` and a
two-panel ``sensitivity.png`` atomically. ``kilo-env figures --sensitivity`` runs it.
Episode ``k`` of condition ``c`` is seeded with
``episode_seed(seed, 8_000_000 + c * 1_000 + k)``: rows depend only on their own label.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import (
    add_force_argument,
    apply_force,
    atomic_path,
    atomic_unit,
    atomic_write,
)

__all__ = ["CONDITIONS", "RADIO_COLUMNS", "RADIO_CONDITIONS", "Condition",
           "argos_channel_in_start_patch", "run_radio_study",
           "run_sensitivity", "start_patch_hearing", "write_radio_study", "write_sensitivity"]

PAPER_GIANT_FIG3C = 35.0
"""The paper's Fig. 3c: about 35 of 40 robots in the giant component after dispersion (read
off the figure: "a few" pairs drift off)."""
PAPER_RADIUS_FIG5_M = 0.25
"""The paper's Fig. 5a: the swarm gathers at a radius of about 25 cm."""


@dataclass(frozen=True)
class Condition:
    """One model configuration: env keywords and paper-controller keywords."""

    name: str
    env: dict[str, Any] = field(default_factory=dict)
    paper: dict[str, Any] = field(default_factory=dict)


CONDITIONS: tuple[Condition, ...] = (
    Condition("default: firmware variant (independent radio, 10 cm, 1 s leg noise)"),
    Condition("text variant (the paper's description)", paper={"variant": "text"}),
    Condition("crowded radio (ARGoS medium, 10 ticks/s)", env={"radio": "crowded"}),
    Condition("csma radio (Kilobot MAC)", env={"radio": "csma"}),
    Condition("aloha radio (per-broadcast bound)", env={"radio": "aloha"}),
    Condition("range 11 cm", env={"r_comm_m": 0.11}),
    Condition("range 12 cm", env={"r_comm_m": 0.12}),
    Condition("leg noise every 0.1 s tick", env={"motion_noise_tau_s": 0.1}),
    # robot effects no source measures (docs/RESULTS.md, "What no variant reproduces")
    Condition("robot: distances read 20 % short (IR off the table)",
              env={"distance_scale": 0.8}),
    Condition("robot: distances read 20 % long", env={"distance_scale": 1.2}),
    Condition("robot: light sensor gamma 0.7", env={"light_gamma": 0.7}),
    Condition("robot: light sensor gamma 1.5", env={"light_gamma": 1.5}),
    Condition("robot: motor spread 30 % (10 % default)", env={"calibration_spread": 0.3}),
    Condition("robot: no motor spread", env={"calibration_spread": 0.0}),
    Condition("text variant, distances 20 % short", env={"distance_scale": 0.8},
              paper={"variant": "text"}),
)
"""The conditions of the study (the first is the default configuration; a condition's seeds
depend on its place in this list, so new ones go at the end)."""

COLUMNS = ("fig3c_giant", "fig5_spatial_trueness", "fig5_spatial_precision", "fig5_radius_m",
           "fig5_outside_giant", "fig5_z_col")


def _episode(job: tuple[Condition, int, int, int]) -> list[float]:
    """``[fig3c giant, fig5 E_T, E_P, radius, robots outside the giant, z_col]`` of one seeded
    pair of episodes."""
    import kilo_env
    from kilo_env.baselines import make_policy, run_episode

    cond, seed, disperse_s, full_s = job
    env = kilo_env.parallel_env(n_robots=40, field="radial", max_cycles=disperse_s, **cond.env)
    m3 = run_episode(env, make_policy("paper", env=env, dispersion_only=True, **cond.paper),
                     seed=seed)
    env = kilo_env.parallel_env(n_robots=40, field="radial", max_cycles=full_s, **cond.env)
    m5 = run_episode(env, make_policy("paper", env=env, **cond.paper), seed=seed)
    radius = float(np.hypot(*env.positions.T).mean())
    return [float(m3["giant_component"]), float(m5["spatial_trueness_error_norm"]),
            float(m5["spatial_precision_error_norm"]), radius, float(m5["robots_outside_giant"]),
            float(m5["z_col"])]


def run_sensitivity(runs: int = 5, seed: int = 0, workers: int = 2, disperse_s: int = 300,
                    full_s: int = 1000, conditions: Sequence[Condition] = CONDITIONS,
                    progress: bool = True) -> list[dict[str, Any]]:
    """One row per condition: ``name``, ``env``, ``paper``, ``runs`` and ``<column>_mean`` /
    ``<column>_std`` for every :data:`COLUMNS` entry (at ``dt_s = 1``: steps = seconds)."""
    from kilo_env.baselines import episode_seed

    _check_study(runs, workers, disperse_s, full_s)
    jobs = [(c, episode_seed(seed, 8_000_000 + ci * 1_000 + k), disperse_s, full_s)
            for ci, c in enumerate(conditions) for k in range(runs)]
    results = _run_jobs(_episode, jobs, workers, progress)
    return _study_rows(conditions, results, runs, COLUMNS, with_paper=True)


def _check_study(runs: int, workers: int, disperse_s: int, full_s: int) -> None:
    for name, value, low in (("runs", runs, 1), ("workers", workers, 1),
                             ("disperse_s", disperse_s, 1), ("full_s", full_s, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def _run_jobs(fn, jobs: list, workers: int, progress: bool) -> list:
    """``fn`` of every job, in order, on ``workers`` processes."""
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            return list(_progress(pool.map(fn, jobs), len(jobs), progress))
    return list(_progress(map(fn, jobs), len(jobs), progress))


def _study_rows(conditions: Sequence[Condition], results: list, runs: int,
                columns: Sequence[str], with_paper: bool) -> list[dict[str, Any]]:
    """One row per condition: its labels and the mean and std over its runs per column."""
    rows = []
    for ci, c in enumerate(conditions):
        a = np.array(results[ci * runs:(ci + 1) * runs])
        row: dict[str, Any] = {"name": c.name, "env": c.env,
                               **({"paper": c.paper} if with_paper else {}), "runs": runs}
        for j, col in enumerate(columns):
            row[f"{col}_mean"] = float(a[:, j].mean())
            row[f"{col}_std"] = float(a[:, j].std(ddof=1)) if runs > 1 else 0.0
        rows.append(row)
    return rows


def _progress(it, total: int, enabled: bool):
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, total=total, desc="sensitivity", unit="episode pair")


def _write_study_csv(path: Path, rows: list[dict[str, Any]], columns: Sequence[str],
                     quote_names: bool) -> None:
    """One line per row: its name, runs, then the mean and std of every column."""
    cols = ["name", "runs"] + [f"{c}_{s}" for c in columns for s in ("mean", "std")]
    with atomic_write(path) as f:
        f.write(",".join(cols) + "\n")
        for r in rows:
            name = f'"{r["name"]}"' if quote_names else r["name"]
            f.write(",".join([name, str(r["runs"])] + [f"{r[c]:.6g}" for c in cols[2:]])
                    + "\n")


@atomic_unit()
def write_sensitivity(rows: list[dict[str, Any]], out_dir: str | os.PathLike) -> list[Path]:
    """``sensitivity.csv``, ``sensitivity.json`` and ``sensitivity.png`` in ``out_dir``, as
    one unit (:func:`~kilo_env.atomic.atomic_unit`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_study_csv(out / "sensitivity.csv", rows, COLUMNS, quote_names=True)
    with atomic_write(out / "sensitivity.json") as f:
        json.dump({"rows": rows, "paper": {"fig3c_giant": PAPER_GIANT_FIG3C,
                                           "fig5_radius_m": PAPER_RADIUS_FIG5_M}}, f, indent=1)
    paths = [out / "sensitivity.csv", out / "sensitivity.json"]
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # the plots extra is optional
        return paths
    names = [r["name"] for r in rows]
    y = np.arange(len(rows))
    fig, axes = plt.subplots(1, 2, figsize=(11, 0.45 * len(rows) + 1.5), sharey=True)
    for ax, col, ref, label in ((axes[0], "fig3c_giant", PAPER_GIANT_FIG3C,
                                 "Fig. 3c: giant component after 300 s (of 40)"),
                                (axes[1], "fig5_radius_m", PAPER_RADIUS_FIG5_M,
                                 "Fig. 5: mean radius at the end [m]")):
        ax.barh(y, [r[f"{col}_mean"] for r in rows], xerr=[r[f"{col}_std"] for r in rows],
                color="tab:blue", alpha=0.7)
        ax.axvline(ref, color="k", ls="--", lw=1, label="paper")
        ax.set_xlabel(label)
        ax.legend(loc="lower right")
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    fig.tight_layout()
    with atomic_path(out / "sensitivity.png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return paths + [out / "sensitivity.png"]


# --------------------------------------------------------------------------- radio models

RADIO_CONDITIONS: tuple[Condition, ...] = (
    *(Condition(r, env={"radio": r}) for r in ("independent", "crowded", "csma", "aloha")),
    Condition("crowded, 31 ticks/s", env={"radio": "crowded", "radio_tick_s": 1 / 31}),
)
"""One condition per radio model (``kilo_env.messages``), and the ARGoS medium at the tick
where its kilolib clock is exact (31 ticks a second) besides its examples' 10."""

RADIO_COLUMNS = ("heard_per_s", "fig3_giant_180s", "fig3_giant_end", "fig3_mean_degree_end",
                 "fig5_spatial_accuracy", "fig5_spatial_precision", "fig5_radius_m")
"""The radio study's numbers: the fraction of in-range neighbours heard per second in the
40-robot start patch (robots standing still, seconds 2..31 after reset); Fig. 3 (dispersion
only): the giant component at 180 s and at the end, the mean degree at the end; Fig. 5 (the
full scenario): the normalised spatial accuracy and precision errors of the positions and
the mean distance from the centre at the end."""


def start_patch_hearing(env: dict[str, Any], seed: int, seconds: int = 30,
                        swarms: int = 4) -> float:
    """Heard messages / (2 x links) over ``seconds`` one-second steps after the first, robots
    of ``swarms`` start patches of 40 standing still: the fraction of in-range neighbours a
    robot hears per second."""
    from kilo_env.config import SwarmConfig
    from kilo_env.core import SwarmSim

    sim = SwarmSim(SwarmConfig(n_robots=40, field="radial", **env), n_swarms=swarms)
    sim.reset(seed=seed)
    stop = np.zeros((swarms, 40, 3), dtype=np.int64)
    sim.step(stop)  # the synchronised start of the crowded (ARGoS) radio is not counted
    heard = links = 0
    for _ in range(seconds):
        sim.step(stop)
        heard += int(sim.heard_count.sum())
        links += 2 * sim.links.n
    return heard / links


def argos_channel_in_start_patch(env: dict[str, Any], seed: int, seconds: int = 30,
                                 swarms: int = 4) -> tuple[float, float]:
    """``radio="crowded"`` in ``swarms`` start patches of 40 standing still, tick by tick
    (:func:`kilo_env.messages.contend_numpy`, one tick a call, its own generator seeded with
    ``seed``; the first second not counted): ``(sends through the channel per robot and
    second, mean delay from a send falling due to getting through [s])``."""
    from kilo_env import messages
    from kilo_env.config import SwarmConfig
    from kilo_env.core import SwarmSim

    cfg = SwarmConfig(n_robots=40, field="radial", **{**env, "radio": "crowded"})
    prm = messages.params(cfg)
    sim = SwarmSim(cfg, n_swarms=swarms)
    sim.reset(seed=seed)
    n = swarms * 40
    rng = np.random.default_rng(seed)
    wait = np.zeros(n, np.int64)
    due_since = np.full(n, -1)
    sends, delays = 0, []
    for t in range(prm.ticks * (seconds + 1)):
        due_since[(wait <= 0) & (due_since < 0)] = t
        got, wait = messages.contend_numpy(sim.links.i, sim.links.j, wait,
                                           rng.uniform(size=(1, n)), prm.interval)
        if t >= prm.ticks:
            sends += int(got.sum())
            delays.extend((t - due_since[got > 0]).tolist())
        due_since[got > 0] = -1
    return sends / n / seconds, float(np.mean(delays)) * cfg.dt_s / prm.ticks


def _radio_episode(job: tuple[Condition, int, int, int]) -> list[float]:
    """:data:`RADIO_COLUMNS` of one seeded start patch, dispersion and full episode."""
    import kilo_env
    from kilo_env.baselines import make_policy, run_episode

    cond, seed, disperse_s, full_s = job
    at_180: dict[str, float] = {}

    def _giant_180(env, t):
        if t == min(180, disperse_s):
            at_180["giant"] = float(env.metrics()["giant_component"])

    env = kilo_env.parallel_env(n_robots=40, field="radial", max_cycles=disperse_s, **cond.env)
    m3 = run_episode(env, make_policy("paper", env=env, dispersion_only=True), seed=seed,
                     on_step=_giant_180)
    env = kilo_env.parallel_env(n_robots=40, field="radial", max_cycles=full_s, **cond.env)
    m5 = run_episode(env, make_policy("paper", env=env), seed=seed)
    return [start_patch_hearing(cond.env, seed), at_180["giant"], float(m3["giant_component"]),
            float(m3["mean_degree"]), float(m5["spatial_accuracy_error_norm"]),
            float(m5["spatial_precision_error_norm"]),
            float(np.hypot(*env.positions.T).mean())]


def run_radio_study(runs: int = 3, seed: int = 0, workers: int = 2, disperse_s: int = 300,
                    full_s: int = 1000, conditions: Sequence[Condition] = RADIO_CONDITIONS,
                    progress: bool = True) -> list[dict[str, Any]]:
    """One row per radio model: ``name``, ``env``, ``runs`` and ``<column>_mean`` /
    ``<column>_std`` of every :data:`RADIO_COLUMNS` entry. Run ``k`` of every model is seeded
    with ``episode_seed(seed, 9_000_000 + k)``: the models are compared on the same starts."""
    from kilo_env.baselines import episode_seed

    _check_study(runs, workers, disperse_s, full_s)
    jobs = [(c, episode_seed(seed, 9_000_000 + k), disperse_s, full_s)
            for c in conditions for k in range(runs)]
    results = _run_jobs(_radio_episode, jobs, workers, progress)
    return _study_rows(conditions, results, runs, RADIO_COLUMNS, with_paper=False)


@atomic_unit()
def write_radio_study(rows: list[dict[str, Any]], out_dir: str | os.PathLike) -> list[Path]:
    """``radio.csv`` and ``radio.json`` in ``out_dir``, as one unit."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_study_csv(out / "radio.csv", rows, RADIO_COLUMNS, quote_names=False)
    with atomic_write(out / "radio.json") as f:
        json.dump({"rows": rows}, f, indent=1)
    return [out / "radio.csv", out / "radio.json"]


def _main(argv: Sequence[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--radio", action="store_true", required=True,
                        help="the radio-model study (the only one run from here)")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--disperse-s", type=int, default=300)
    parser.add_argument("--full-s", type=int, default=1000)
    parser.add_argument("--out", default="out/radio")
    add_force_argument(parser)
    args = parser.parse_args(argv)
    rows = run_radio_study(runs=args.runs, seed=args.seed, workers=args.workers,
                           disperse_s=args.disperse_s, full_s=args.full_s)
    with apply_force(args):
        paths = write_radio_study(rows, args.out)
    print(f"| radio | {' | '.join(RADIO_COLUMNS)} |")
    print("|---" * (len(RADIO_COLUMNS) + 1) + "|")
    for r in rows:
        cells = [f"{r[c + '_mean']:.3g} ± {r[c + '_std']:.2g}" for c in RADIO_COLUMNS]
        print(f"| {r['name']} | {' | '.join(cells)} |")
    for c in conditions_crowded():
        rate, delay = argos_channel_in_start_patch(c.env, args.seed)
        print(f"{c.name}: {rate:.2f} sends through per robot and second in the start patch, "
              f"mean delay {delay * 1000:.0f} ms")
    print("wrote", ", ".join(str(p) for p in paths))


def conditions_crowded() -> list[Condition]:
    """The :data:`RADIO_CONDITIONS` of the ARGoS medium."""
    return [c for c in RADIO_CONDITIONS if c.env.get("radio") == "crowded"]


if __name__ == "__main__":
    _main()
