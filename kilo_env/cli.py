"""The ``kilo-env`` command line (also ``python -m kilo_env``)."""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kilo_env.atomic import atomic_write
from kilo_env.baselines import POLICY_NAMES as POLICIES
from kilo_env.checks import positive_int
from kilo_env.config import FIELD_CHOICES


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kilo-env",
        description="Kilobot swarms estimating the mean of a light field (Raoufi et al., "
        "ICRA 2023) as a PettingZoo environment.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser(
        "run",
        help="run one episode, write a GIF, a picture and the metrics",
        description="Run one episode with a policy (default: the paper's controller), record "
        "a GIF of it, a picture of the final swarm with the error curves, the metrics of every "
        "step as CSV, and print the final metrics.",
    )
    _add_episode_arguments(run)
    run.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out)")

    render = sub.add_parser(
        "render",
        help="record a video of one episode (.gif, .mp4 or .png)",
        description="Record one episode as a video: .gif always works, .mp4 needs imageio "
        "with ffmpeg (pip install imageio-ffmpeg), .png writes the last frame.",
    )
    _add_episode_arguments(render)
    render.add_argument("--fps", type=positive_int, default=10,
                        help="frames per second of the video (default 10)")
    render.add_argument("--out", type=Path, default=Path("episode.gif"),
                        help="video file (default episode.gif)")

    ev = sub.add_parser(
        "evaluate",
        help="run a policy for several seeded episodes and summarise the final metrics",
        description="Run POLICY for EPISODES seeded episodes (episode k seeded from (SEED, k)) "
        "and write DIR/summary.json (final-step mean/std/min/max of every metric) and "
        "DIR/timeseries.csv (the metrics of every step of every episode). With --suite NAME: "
        "score POLICY on a named suite of fixed fields with fixed episode seeds (paper, train, "
        "test) and write DIR/suite_NAME.json and DIR/suite_NAME.png. Units: light in sensor "
        "units 0..1023, errors divided by the field's variance over the ROI, time in 1 s "
        "control steps.",
    )
    ev.add_argument("--policy", default="paper", type=_policy_name,
                    help=f"one of {', '.join(POLICIES)}, ppo:PATH, rllib:PATH (default paper)")
    ev.add_argument("--t-sw", type=positive_int, default=80,
                    help="exploration samples of the individual control (default 80)")
    ev.add_argument("--field", default="radial", choices=FIELD_CHOICES, help="default radial")
    ev.add_argument("--robots", type=positive_int, default=None,
                    help="swarm size (default 40)")
    ev.add_argument("--episodes", type=positive_int, default=None,
                    help="default 8; with --suite: episodes per field (default: the suite's, 3)")
    ev.add_argument("--max-cycles", type=positive_int, default=None,
                    help="control steps (1 s each) per episode (default 1000; with --suite "
                    "the suite's, 1000)")
    ev.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    ev.add_argument("--out", type=Path, default=Path("out/evaluate"),
                    help="output folder (default out/evaluate)")
    ev.add_argument("--suite", action="append", default=None, metavar="NAME",
                    help="score POLICY on a named evaluation suite instead of --field: paper, "
                    "train or test (fixed fields, fixed seeds; repeat or 'paper,test' for "
                    "several); prints one table per suite (final-step spatial and information "
                    "E_A / Var_ROI, robots in the giant component and in the ROI, per field "
                    "and mean) and writes DIR/suite_NAME.json and DIR/suite_NAME.png. "
                    "--robots keeps the suite's 40 unless given")
    from kilo_env.baselines.experiments.sweep import add_sweep_arguments

    add_sweep_arguments(ev)
    from kilo_env.baselines.experiments import figures

    fig = sub.add_parser(
        "figures",
        help="reproduce the paper's Figures 3-7 (CSV + PNG per figure)",
        description="Reproduce the paper's Figures 3-7: a CSV of the data and a PNG laid out "
        "like the paper's panels per figure, and summary.json. --quick uses fewer repetitions "
        "(about a minute on 2 cores); the default uses the paper's repetition counts.",
    )
    figures.add_arguments(fig)

    from kilo_env.benchmarks import bench

    bench.add_arguments(sub.add_parser(
        "bench", help="measure speed against the targets and the peers (mpe2, VMAS)"))

    from kilo_env.training.cli import (
        add_compare_arguments,
        add_rllib_arguments,
        add_train_arguments,
    )

    train = sub.add_parser("train", help="train one shared PPO policy for all robots")
    add_train_arguments(train)
    add_rllib_arguments(train)
    add_compare_arguments(sub.add_parser(
        "compare", help="paper, controls, random and PPO on the same episodes, one table"))
    return parser


def _add_episode_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", default="paper", type=_policy_name,
                   help=f"one of {', '.join(POLICIES)}, ppo:PATH, rllib:PATH (default paper)")
    p.add_argument("--t-sw", type=positive_int, default=80,
                   help="exploration samples of the individual control (default 80)")
    p.add_argument("--robots", type=positive_int, default=40, help="swarm size N (default 40)")
    p.add_argument("--field", default="radial", choices=FIELD_CHOICES,
                   help="light field (default radial)")
    p.add_argument("--steps", type=positive_int, default=1000,
                   help="control steps of dt_s = 1 s robot time each (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    p.add_argument("--frame-every", type=positive_int, default=10,
                   help="record a frame every this many steps (default 10)")


def _policy_name(text: str) -> str:
    if text in POLICIES or any(text.startswith(p) and len(text) > len(p)
                               for p in ("ppo:", "rllib:")):
        return text
    raise argparse.ArgumentTypeError(
        f"unknown policy {text!r}; choose one of {', '.join(POLICIES)}, ppo:PATH or rllib:PATH")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return _dispatch(args)
    except ValueError as err:
        parser.exit(2, f"kilo-env {args.command}: error: {err}\n")


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "run":
        return run_episode(args)
    if args.command == "render":
        return render_episode(args)
    if args.command == "evaluate":
        return evaluate_policy(args)
    if args.command == "figures":
        from kilo_env.baselines.experiments import figures

        return figures.run(args)
    if args.command == "bench":
        from kilo_env.benchmarks import bench

        return bench.run(args)
    if args.command == "train" and args.backend == "rllib":
        from kilo_env.training.cli import run_rllib_train

        return run_rllib_train(args)
    if args.command in ("train", "compare"):
        from kilo_env.training import cli as training_cli

        return (training_cli.run_train if args.command == "train"
                else training_cli.run_compare)(args)
    return 2  # pragma: no cover - argparse enforces a command


def play_episode(args: argparse.Namespace):
    """One rendered episode: ``(env, frames, metrics rows, wall time [s])``."""
    import kilo_env
    from kilo_env.baselines import act_dict

    env = kilo_env.parallel_env(n_robots=args.robots, field=args.field, max_cycles=args.steps,
                                render_mode="rgb_array")
    obs, _ = env.reset(seed=args.seed)
    policy = _make_policy(args, env)
    policy.reset(args.seed, len(env.possible_agents))
    rows = [env.metrics()]
    frames = [env.render()]
    t0 = time.perf_counter()
    progress = _progress(args.steps, "episode")
    while env.agents:
        obs, *_ = env.step(act_dict(policy, obs, env.agents))
        rows.append(env.metrics())
        if len(rows) % args.frame_every == 1 or not env.agents:
            frames.append(env.render())
        progress.update(1)
    progress.close()
    return env, frames, rows, time.perf_counter() - t0


def run_episode(args: argparse.Namespace) -> int:
    from kilo_env.rendering import save_animation

    env, frames, rows, wall = play_episode(args)
    out: Path = args.out
    gif = save_animation(frames, out / "episode.gif", fps=env.metadata["render_fps"])
    csv_path = _write_csv(rows, out / "metrics.csv")
    picture = _write_summary_picture(frames[-1], rows, out / "final.png")
    print(f"{args.steps} steps of {args.robots} robots on the {args.field} field "
          f"({args.policy} policy) in {wall:.1f} s wall time")
    print(format_metrics(rows[-1]))
    print(f"wrote {gif}, {csv_path}, {picture}")
    return 0


def render_episode(args: argparse.Namespace) -> int:
    from kilo_env.rendering import save_animation

    if args.out.suffix.lower() not in (".gif", ".mp4", ".png"):
        raise ValueError(f"--out must end in .gif, .mp4 or .png, got {args.out}")
    _, frames, _, wall = play_episode(args)
    path = save_animation(frames, args.out, fps=args.fps)
    print(f"{len(frames)} frames of {args.steps} steps ({args.policy} policy, {wall:.1f} s) "
          f"-> {path}")
    return 0


def evaluate_policy(args: argparse.Namespace) -> int:
    from kilo_env.baselines.experiments.harness import evaluate, write_results

    if args.suite:
        return evaluate_suites(args)
    args.episodes = 8 if args.episodes is None else args.episodes
    args.max_cycles = 1000 if args.max_cycles is None else args.max_cycles
    args.robots = 40 if args.robots is None else args.robots
    env_kwargs = {"n_robots": args.robots, "field": args.field, "max_cycles": args.max_cycles}
    name = f"individual(t_sw={args.t_sw})" if args.policy == "individual" else args.policy
    t0 = time.perf_counter()
    from kilo_env.baselines.experiments.sweep import sweep_options

    sweep = sweep_options(args, args.out)
    result = evaluate(args.policy, name, env_kwargs, episodes=args.episodes, seed=args.seed,
                      policy_kwargs=_policy_kwargs(args), **sweep.kwargs())
    summary_path, csv_path = write_results(result, args.out)
    sweep.cleanup()
    final = result.summary()["final"]
    print(f"{name}: {args.episodes} episodes of {args.robots} robots on the {args.field} field, "
          f"{args.max_cycles} steps each, in {time.perf_counter() - t0:.1f} s")
    print(format_summary(final))
    print(f"wrote {summary_path}, {csv_path}")
    return 0


def evaluate_suites(args: argparse.Namespace) -> int:
    """``kilo-env evaluate --suite NAME``: one table, JSON and PNG per suite."""
    from kilo_env.baselines.experiments import suites as S
    from kilo_env.baselines.experiments.sweep import sweep_options

    names = S.parse_suite_names(args.suite)
    chosen = [S.suite(n).with_overrides(episodes=args.episodes, max_cycles=args.max_cycles,
                                        robots=args.robots) for n in names]
    name = f"individual(t_sw={args.t_sw})" if args.policy == "individual" else args.policy
    sweep = sweep_options(args, args.out)
    t0 = time.perf_counter()
    results = S.run_suites([S.PolicySpec(name, args.policy, _policy_kwargs(args))], chosen,
                           seed=args.seed, **sweep.kwargs())
    sweep.cleanup()
    print(f"{name} on suite(s) {', '.join(names)} in {time.perf_counter() - t0:.1f} s")
    for s in chosen:
        print()
        print(S.format_suite_tables(results[s.name]))
        json_path, png_path = S.write_suite_outputs(results[s.name], args.out)
        print(f"wrote {json_path}" + (f", {png_path}" if png_path else ""))
    return 0


def _policy_kwargs(args: argparse.Namespace) -> dict[str, int]:
    """The :func:`~kilo_env.baselines.make_policy` keywords of the ``--policy`` flags."""
    return {"t_sw": args.t_sw} if args.policy == "individual" else {}


def _make_policy(args: argparse.Namespace, env):
    from kilo_env.baselines import make_policy

    return make_policy(args.policy, env=env, **_policy_kwargs(args))


def format_summary(final: dict[str, dict[str, float]]) -> str:
    """A table of final-step statistics across episodes."""
    width = max(len(k) for k in final)
    lines = [f"{'metric':<{width}}  {'mean':>12} {'std':>12} {'min':>12} {'max':>12}",
             "-" * (width + 53)]
    for key, st in final.items():
        lines.append(f"{key:<{width}}  " + " ".join(f"{st[c]:>12.5g}"
                                                    for c in ("mean", "std", "min", "max")))
    return "\n".join(lines)


def format_metrics(metrics: dict[str, float]) -> str:
    """A two-column text table of a metrics dict."""
    width = max(len(k) for k in metrics)
    lines = [f"{'metric':<{width}}  value", f"{'-' * width}  {'-' * 12}"]
    for key, value in metrics.items():
        text = f"{value:d}" if isinstance(value, int) else f"{value:.6g}"
        lines.append(f"{key:<{width}}  {text}")
    return "\n".join(lines)


def _write_csv(rows: list[dict[str, float]], path: Path) -> Path:
    keys = list(rows[0])
    with atomic_write(path, newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    return path


def _write_summary_picture(frame: np.ndarray, rows: list[dict[str, float]], path: Path) -> Path:
    """The final swarm beside the error curves (a plain frame without matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        from PIL import Image

        with atomic_write(path, "wb") as fh:
            Image.fromarray(frame).save(fh, format="PNG")
        return path
    t = np.array([r["time_s"] for r in rows])
    fig, (ax_img, ax_err) = plt.subplots(1, 2, figsize=(11, 4.6))
    ax_img.imshow(frame)
    ax_img.set_axis_off()
    ax_img.set_title("final swarm")
    for key, label in (("trueness_error_norm", "E_T"), ("precision_error_norm", "E_P"),
                       ("accuracy_error_norm", "E_A")):
        ax_err.plot(t, [r[key] for r in rows], label=f"{label} (estimates)")
    ax_err.plot(t, [r["spatial_accuracy_error_norm"] for r in rows], "k--",
                label="E_A (positions)")
    ax_err.set_xlabel("time [s]")
    ax_err.set_ylabel("error / Var(field)")
    ax_err.set_yscale("symlog", linthresh=1e-3)
    ax_err.legend(fontsize=8)
    ax_err.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)
    return path


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
