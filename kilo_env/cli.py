"""The ``kilo-env`` command line (also ``python -m kilo_env``)."""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kilo_env.fields import FIELD_NAMES


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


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
        description="Run one episode with uniformly random actions (the floor any policy "
        "must clear), record a GIF of it, a picture of the final swarm with the error curves, "
        "the metrics of every step as CSV, and print the final metrics.",
    )
    run.add_argument("--robots", type=_positive_int, default=40, help="swarm size N (default 40)")
    run.add_argument("--field", default="radial", choices=FIELD_NAMES,
                     help="light field (default radial)")
    run.add_argument("--steps", type=_positive_int, default=300,
                     help="control steps of dt_s = 1 s robot time each (default 300)")
    run.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    run.add_argument("--frame-every", type=_positive_int, default=5,
                     help="record a GIF frame every this many steps (default 5)")
    run.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "run":
        return run_episode(args)
    return 2  # pragma: no cover - argparse enforces a command


def run_episode(args: argparse.Namespace) -> int:
    import kilo_env
    from kilo_env.rendering import save_animation

    env = kilo_env.parallel_env(n_robots=args.robots, field=args.field, max_cycles=args.steps,
                                render_mode="rgb_array")
    env.reset(seed=args.seed)
    rng = np.random.default_rng(args.seed)
    nvec = env.action_space(env.possible_agents[0]).nvec
    rows = [env.metrics()]
    frames = [env.render()]
    t0 = time.perf_counter()
    progress = _progress(args.steps, "episode")
    while env.agents:
        acts = rng.integers(0, nvec, size=(len(env.agents), len(nvec)))
        env.step(dict(zip(env.agents, acts, strict=True)))
        rows.append(env.metrics())
        if len(rows) % args.frame_every == 1 or not env.agents:
            frames.append(env.render())
        progress.update(1)
    progress.close()
    wall = time.perf_counter() - t0
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    gif = save_animation(frames, out / "episode.gif", fps=env.metadata["render_fps"])
    csv_path = _write_csv(rows, out / "metrics.csv")
    picture = _write_summary_picture(frames[-1], rows, out / "final.png")
    print(f"{args.steps} steps of {args.robots} robots on the {args.field} field "
          f"(random actions) in {wall:.1f} s wall time")
    print(format_metrics(rows[-1]))
    print(f"wrote {gif}, {csv_path}, {picture}")
    return 0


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
    with _atomic(path, "w", newline="") as fh:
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

        with _atomic(path, "wb") as fh:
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
    with _atomic(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)
    return path


class _atomic:
    """Write to a temporary file beside ``path`` and rename it into place on success."""

    def __init__(self, path: Path, mode: str, **kwargs):
        self.path, self.mode, self.kwargs = Path(path), mode, kwargs

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.")
        self.fh = os.fdopen(fd, self.mode, **self.kwargs)
        return self.fh

    def __exit__(self, exc_type, exc, tb):
        self.fh.close()
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            os.unlink(self.tmp)
        return False


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
