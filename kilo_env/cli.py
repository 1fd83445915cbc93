"""The ``kilo-env`` command line (also ``python -m kilo_env``).

Every command runs under :func:`run_command`: SIGINT (Ctrl-C) and SIGTERM stop it cleanly
(worker processes terminated, exit 130 / 143), and the failures a user can cause or fix --
bad values (ValueError), files and folders (OSError), a missing optional extra (ImportError
of torch, stable_baselines3, ray, matplotlib, ...), memory -- end in one line on stderr and a
non-zero exit code, never a traceback. Outputs (``--out``, ``--cache-dir``, ...) are checked
to be writable before any work starts. Exit codes: 0 done, 1 failed (files, extras, memory),
2 bad arguments, 130 interrupted (SIGINT), 143 terminated (SIGTERM).

Flags share one vocabulary across commands: ``--max-cycles`` (control steps per episode; the
env's ``max_cycles``), ``--robots``, ``--episodes``, ``--seed``, ``--out``, ``--no-progress``,
``--workers``. Older spellings still work but are not shown (``--steps`` for
``--max-cycles``).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from kilo_env.atomic import (
    add_force_argument,
    apply_force,
    atomic_unit,
    atomic_write,
    check_writable_dir,
    check_writable_file,
)
from kilo_env.baselines import POLICY_NAMES as POLICIES
from kilo_env.baselines.experiments.sweep import path_arg, seed_arg
from kilo_env.checks import positive_int
from kilo_env.config import FIELD_CHOICES
from kilo_env.trust import add_trust_pickle_argument, apply_trust_pickle

MAX_ROBOTS = 100_000
"""Largest ``--robots``: measured about 4 KB of memory per robot (0.4 GB at 100 000, 3.7 GB at
a million) and 10-20 us per robot and control step (numba, one core: ~1-2 s per step at
100 000); ``--robots 100000000`` would need ~400 GB. The simulator's own bound on
``n_robots`` (``kilo_env.config.SWARM_BOUNDS``) is the same."""
MAX_EPISODES = 100_000
"""Largest ``--episodes`` (per field with ``--suite``): every episode is a task held in
memory until the sweep ends."""
MAX_FRAMES = 2_000
"""Most frames ``run`` / ``render`` keep in memory (0.7 MB each at 480 x 480)."""
MAX_ROWS = 5_000_000
"""Most metrics rows ``evaluate`` keeps in memory (episodes x steps / --record-every)."""

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2

OPTIONAL_EXTRAS = {
    "torch": "training", "stable_baselines3": "training", "sb3_contrib": "training",
    "tensorboard": "training", "supersuit": "training", "rich": "training",
    "ray": "scale", "matplotlib": "plots", "imageio": "plots", "imageio_ffmpeg": "plots",
    "pygame": "human", "mpe2": "bench", "vmas": "bench", "torchrl": "torchrl",
    "tensordict": "torchrl", "tianshou": "tianshou", "benchmarl": "benchmarl",
}
"""Top-level modules of the optional extras (pyproject ``[project.optional-dependencies]``):
a command that needs a missing one says which extra to install."""

TORCH_EXTRAS = frozenset({"training", "scale", "bench", "torchrl", "tianshou", "benchmarl"})
"""The extras that pull torch: their install hint says where the CPU build is."""
CPU_TORCH_HINT = "a CPU torch first: pip install torch --index-url https://download.pytorch.org/whl/cpu"


def robots_arg(text: str) -> int:
    """``--robots``: an integer in 1..:data:`MAX_ROBOTS`."""
    n = positive_int(text)
    if n > MAX_ROBOTS:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_ROBOTS} robots (each needs about 4 KB of memory and 10-20 us per "
            f"step), got {n}")
    return n


def episodes_arg(text: str) -> int:
    """``--episodes``: an integer in 1..:data:`MAX_EPISODES`."""
    n = positive_int(text)
    if n > MAX_EPISODES:
        raise argparse.ArgumentTypeError(f"at most {MAX_EPISODES} episodes, got {n}")
    return n


_ROBOTS_HELP = (f"swarm size N, at most {MAX_ROBOTS} (about 4 KB of memory and 10-20 us per "
                "robot and step; default 40)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kilo-env",
        description="Kilobot swarms estimating the mean of a light field (Raoufi et al., "
        "ICRA 2023) as a PettingZoo environment.",
        epilog="Every command exits 0 when done, 1 when it failed (files, a missing extra, "
        "memory), 2 for bad arguments, 130 on Ctrl-C and 143 on SIGTERM (worker processes "
        "are stopped too); errors are one line on stderr.",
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
    run.add_argument("--out", type=path_arg, default=Path("out"), metavar="DIR",
                     help="output folder (default out)")

    render = sub.add_parser(
        "render",
        help="record a video of one episode (.gif, .mp4 or .png)",
        description="Record one episode as a video: .gif always works, .mp4 needs imageio "
        "with ffmpeg (pip install imageio-ffmpeg), .png writes the last frame.",
    )
    _add_episode_arguments(render)
    render.add_argument("--fps", type=positive_int, default=10, metavar="N",
                        help="frames per second of the video (default 10)")
    render.add_argument("--out", type=path_arg, default=Path("episode.gif"), metavar="FILE",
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
    add_trust_pickle_argument(ev)
    add_force_argument(ev)
    ev.add_argument("--policy", default="paper", type=_policy_name,
                    help=f"one of {', '.join(POLICIES)}, ppo:PATH, rllib:PATH (default paper)")
    ev.add_argument("--t-sw", type=positive_int, default=80, metavar="N",
                    help="exploration samples of the individual control (default 80)")
    ev.add_argument("--field", default="radial", choices=FIELD_CHOICES, help="default radial")
    ev.add_argument("--robots", type=robots_arg, default=None, metavar="N",
                    help=_ROBOTS_HELP + "; with --suite: the suite's, 40")
    ev.add_argument("--episodes", type=episodes_arg, default=None, metavar="N",
                    help=f"default 8, at most {MAX_EPISODES}; with --suite: episodes per field "
                    "(default: the suite's, 3)")
    _add_max_cycles(ev, default=None, extra="; with --suite the suite's, 1000")
    ev.add_argument("--record-every", type=positive_int, default=1, metavar="N",
                    help="keep the metrics of every this many steps in timeseries.csv (and "
                    "the last step; default 1)")
    ev.add_argument("--seed", type=seed_arg, default=0, help="run seed (default 0)")
    ev.add_argument("--out", type=path_arg, default=Path("out/evaluate"), metavar="DIR",
                    help="output folder (default out/evaluate)")
    ev.add_argument("--suite", action="append", default=None, metavar="NAME",
                    help="score POLICY on a named evaluation suite instead of --field: paper, "
                    "train or test (fixed fields, fixed seeds; repeat or 'paper,test' for "
                    "several); prints one table per suite (final-step spatial and information "
                    "E_A / Var_ROI, robots in the giant component and in the ROI, per field "
                    "and mean) and writes DIR/suite_NAME.json and DIR/suite_NAME.png. "
                    "--robots keeps the suite's 40 unless given")
    _add_no_progress(ev)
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
        add_protocol_arguments,
        add_rllib_arguments,
        add_train_arguments,
    )

    train = sub.add_parser("train", help="train one shared PPO policy for all robots")
    add_train_arguments(train)
    add_rllib_arguments(train)
    add_compare_arguments(sub.add_parser(
        "compare", help="paper, controls, random and PPO on the same episodes, one table"))
    add_protocol_arguments(sub)
    from kilo_env.firmware.cli import add_export_parser

    add_export_parser(sub)
    return parser


def _add_max_cycles(p: argparse.ArgumentParser, default: int | None, extra: str = "") -> None:
    """``--max-cycles N`` (the env's ``max_cycles``), with the old ``--steps`` as a hidden
    alias."""
    p.add_argument("--max-cycles", type=positive_int, default=default, metavar="N",
                   help=f"control steps (1 s of robot time each) per episode (default 1000"
                   f"{extra})")
    p.add_argument("--steps", type=positive_int, dest="max_cycles", default=argparse.SUPPRESS,
                   help=argparse.SUPPRESS)


def _add_no_progress(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_episode_arguments(p: argparse.ArgumentParser) -> None:
    add_trust_pickle_argument(p)
    add_force_argument(p)
    p.add_argument("--policy", default="paper", type=_policy_name,
                   help=f"one of {', '.join(POLICIES)}, ppo:PATH, rllib:PATH (default paper)")
    p.add_argument("--t-sw", type=positive_int, default=80, metavar="N",
                   help="exploration samples of the individual control (default 80)")
    p.add_argument("--robots", type=robots_arg, default=40, metavar="N", help=_ROBOTS_HELP)
    p.add_argument("--field", default="radial", choices=FIELD_CHOICES,
                   help="light field (default radial)")
    _add_max_cycles(p, default=1000)
    p.add_argument("--seed", type=seed_arg, default=0, help="episode seed (default 0)")
    p.add_argument("--frame-every", type=positive_int, default=10, metavar="N",
                   help=f"record a frame every this many steps (default 10; at most "
                   f"{MAX_FRAMES} frames in all)")
    _add_no_progress(p)


def _policy_name(text: str) -> str:
    if text in POLICIES or any(text.startswith(p) and len(text) > len(p)
                               for p in ("ppo:", "rllib:")):
        return text
    raise argparse.ArgumentTypeError(
        f"unknown policy {text!r}; choose one of {', '.join(POLICIES)}, ppo:PATH or rllib:PATH")


# ----------------------------------------------------------------------------- running a command


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived while a command ran (raised by :func:`handle_signals`; a
    KeyboardInterrupt, so every ``except KeyboardInterrupt`` clean-up runs for both)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


@contextmanager
def handle_signals() -> Iterator[None]:
    """While in the block, SIGINT and SIGTERM raise :class:`Interrupted` in the main thread
    (once: repeats while the command cleans up are ignored); the old handlers come back
    after. A signal ignored when the block starts (``nohup``, background jobs) stays ignored.
    Outside the main thread nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum: int, frame) -> None:
        if fired:
            return
        fired.append(signum)
        raise Interrupted(signum)

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)


def _missing_extra(err: ImportError) -> tuple[str, str] | None:
    """``(module, extra)`` if ``err`` is a missing optional dependency, else None (a bug)."""
    name = (getattr(err, "name", None) or "").split(".")[0]
    return (name, OPTIONAL_EXTRAS[name]) if name in OPTIONAL_EXTRAS else None


def _end_progress_line() -> None:
    """Close any progress bar still drawn and end its line, so that a message printed next
    starts a line of its own."""
    std = sys.modules.get("tqdm.std")
    if std is None:
        return
    for bar in list(getattr(std.tqdm, "_instances", ())):
        try:
            bar.close()
        except Exception:  # noqa: BLE001 - a broken bar must not hide the message
            pass
    try:
        if not sys.stderr.isatty():
            sys.stderr.write("\n")
    except (AttributeError, ValueError, OSError):
        pass


def _say(command: str, text: str, err: BaseException | None = None) -> None:
    notes = [str(n) for n in getattr(err, "__notes__", ()) or ()]
    prefix = f"kilo-env {command}" if command else "kilo-env"
    line = "; ".join([f"{prefix}: {text}".rstrip(), *notes])
    _end_progress_line()
    try:
        print(line.replace("\n", " "), file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


def _os_error_text(err: OSError) -> str:
    text = err.strerror or str(err) or type(err).__name__
    names = [str(n) for n in (err.filename, err.filename2) if n is not None]
    return f"{text}: {' -> '.join(names)}" if names else text


def run_command(command: str, fn: Callable[[], int | None]) -> int:
    """Run ``fn()`` as the command ``kilo-env COMMAND`` and return its exit code (``None``
    counts as 0). While it runs, SIGINT and SIGTERM raise :class:`Interrupted`
    (:func:`handle_signals`), so ``finally`` blocks run and worker pools are terminated.
    What a user can cause ends in one line on stderr, ``kilo-env COMMAND: ...`` (plus the
    exception's notes, ``err.add_note``), and an exit code, never in a traceback:

    - ValueError (bad values, checked inputs): ``error: MESSAGE``, 2;
    - OSError (files, folders, disk full): ``error: REASON: FILE``, 1;
    - ImportError of an optional extra (:data:`OPTIONAL_EXTRAS`): ``error: needs MODULE
      (pip install -e '.[EXTRA]')``, 1;
    - MemoryError: ``error: out of memory``, 1;
    - SIGINT / KeyboardInterrupt: ``interrupted``, 130; SIGTERM: ``terminated``, 143.

    Any other exception is a bug and keeps its traceback. Shared by every sub-command
    (:func:`main` runs each one under it)."""
    return _run(lambda: command, fn)


def _run(command_of: Callable[[], str], fn: Callable[[], int | None]) -> int:
    """:func:`run_command` with the command's name known only once ``fn`` has parsed it."""
    try:
        with handle_signals():
            code = fn()
        return EXIT_OK if code is None else int(code)
    except Interrupted as err:
        _say(command_of(), "interrupted" if err.signum == signal.SIGINT else "terminated",
             err)
        return err.exit_code
    except KeyboardInterrupt as err:
        _say(command_of(), "interrupted", err)
        return 128 + signal.SIGINT
    except BrokenPipeError:  # the reader of stdout went away (| head): stop quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        return EXIT_FAILED
    except ValueError as err:
        _say(command_of(), f"error: {err}", err)
        return EXIT_USAGE
    except ImportError as err:
        missing = _missing_extra(err)
        if missing is None:
            raise
        module, extra = missing
        cpu = f" ({CPU_TORCH_HINT})" if extra in TORCH_EXTRAS else ""
        _say(command_of(), f"error: this needs {module}, which is not installed: "
             f"pip install -e '.[{extra}]'{cpu}", err)
        return EXIT_FAILED
    except OSError as err:
        _say(command_of(), f"error: {_os_error_text(err)}", err)
        return EXIT_FAILED
    except MemoryError as err:
        _say(command_of(), "error: out of memory (try fewer robots, episodes or workers)", err)
        return EXIT_FAILED


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the command: returns 0 when it succeeded, else raises
    ``SystemExit`` with its exit code (as argparse does for bad arguments) after one line on
    stderr (:func:`run_command`)."""
    command: list[str] = []

    def parse_and_run() -> int:
        args = build_parser().parse_args(argv)
        command.append(args.command)
        return _dispatch(args)

    # signals are handled from here on (the imports before main() are not covered)
    code = _run(lambda: command[0] if command else "", parse_and_run)
    if code != EXIT_OK:
        raise SystemExit(code)
    return EXIT_OK


QUICK_COMMANDS = ("run", "render", "export")
"""Commands that step a few episodes at most: on a machine without the compiled kernels they
run the numpy backend (``auto``, :mod:`kilo_env.backend`); the others compile at once."""


def _dispatch(args: argparse.Namespace) -> int:
    with apply_force(args):  # before the checks: they refuse files kilo-env did not write
        return _dispatch_checked(args)


def _dispatch_checked(args: argparse.Namespace) -> int:
    if args.command not in QUICK_COMMANDS:
        from kilo_env import backend

        backend.prefer_compiled()
    check_arguments(args)
    apply_trust_pickle(args)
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
    if args.command == "protocol":
        from kilo_env.training import cli as training_cli

        return training_cli.run_protocol(args)
    if args.command == "export":
        from kilo_env.firmware.cli import run_export

        return run_export(args)
    return EXIT_USAGE  # pragma: no cover - argparse enforces a command


def check_arguments(args: argparse.Namespace) -> None:
    """What can be checked before any work: sizes the machine can hold, the outputs can be
    written, a config file can be read. ValueError naming the flag otherwise."""
    robots = getattr(args, "robots", None)
    if robots is not None and robots > MAX_ROBOTS:  # train / compare take plain integers
        raise ValueError(f"--robots: at most {MAX_ROBOTS} robots, got {robots}")
    episodes = getattr(args, "episodes", None)
    if episodes is not None and episodes > MAX_EPISODES:
        raise ValueError(f"--episodes: at most {MAX_EPISODES} episodes, got {episodes}")
    command = args.command
    if command in ("run", "render"):
        frames = 2 + args.max_cycles // args.frame_every
        if frames > MAX_FRAMES:
            raise ValueError(
                f"--max-cycles {args.max_cycles} with --frame-every {args.frame_every} keeps "
                f"{frames} frames in memory (about {frames * 0.7 / 1000:.1f} GB); at most "
                f"{MAX_FRAMES}: use --frame-every "
                f"{math.ceil(args.max_cycles / (MAX_FRAMES - 2))} or more")
    if command == "run":
        check_writable_dir(args.out, "--out", RUN_FILES)
    elif command == "render":
        if args.out.suffix.lower() not in (".gif", ".mp4", ".png"):
            raise ValueError(f"--out must end in .gif, .mp4 or .png, got {args.out}")
        check_writable_file(args.out, "--out")
        if args.out.suffix.lower() == ".mp4":
            try:
                import imageio.v2  # noqa: F401
                import imageio_ffmpeg  # noqa: F401
            except ImportError:
                raise ValueError("--out .mp4 needs imageio with ffmpeg: pip install -e "
                                 "'.[plots]' (or write a .gif)") from None
    elif command == "evaluate":
        if not args.suite:
            rows = (8 if args.episodes is None else args.episodes) * (
                (1000 if args.max_cycles is None else args.max_cycles) // args.record_every + 2)
            if rows > MAX_ROWS:
                raise ValueError(f"--episodes x --max-cycles / --record-every keeps {rows} "
                                 f"metrics rows in memory; at most {MAX_ROWS}: raise "
                                 "--record-every")
        check_writable_dir(args.out, "--out", output_names(args))
        if args.cache_dir is not None:
            check_writable_dir(args.cache_dir, "--cache-dir")
    elif command in ("train", "compare") and getattr(args, "out", None) is not None:
        check_writable_dir(args.out, "--out", output_names(args))
        if command == "train" and getattr(args, "config", None) is not None and not getattr(
                args, "resume", False):
            check_config_file(args.config)
    elif command == "protocol":
        from kilo_env.training.cli import check_protocol_arguments

        check_protocol_arguments(args)
        check_writable_dir(args.out, "--out", output_names(args))
        if args.protocol_command == "train" and args.config is not None:
            check_config_file(args.config)
    elif command == "export":
        check_writable_dir(args.out, "--out")
    elif command == "bench":
        for flag in ("json", "plot"):
            if getattr(args, flag, None):
                check_writable_file(Path(getattr(args, flag)), f"--{flag}")


def output_names(args: argparse.Namespace) -> list[str]:
    """The files in ``--out`` that ``evaluate``, ``compare`` and ``protocol evaluate`` will
    write (checked before the work: none may be a file kilo-env did not write); the others'
    files are checked when written."""
    from kilo_env.baselines.experiments.harness import RESULT_FILES
    from kilo_env.baselines.experiments.suites import parse_suite_names, suite_output_names

    if args.command == "protocol":
        if args.protocol_command != "evaluate":
            return []
        from kilo_env.training.protocol import protocol_output_names

        return [n for s in parse_suite_names(args.suite or ["test"])
                for n in protocol_output_names(s)]
    if args.command not in ("evaluate", "compare"):
        return []
    if args.suite:
        return [n for s in parse_suite_names(args.suite) for n in suite_output_names(s)]
    if args.command == "evaluate":
        return list(RESULT_FILES)
    from kilo_env.training.compare import COMPARE_FILES

    return list(COMPARE_FILES)


def check_config_file(path: Path) -> None:
    """``--config FILE`` of ``train`` can be read and parsed, and its keys are a training
    config's; ValueError naming the file and what is wrong otherwise."""
    import json
    import tomllib

    from kilo_env.training.config import TrainConfig

    path = Path(path)
    kind = "TOML" if path.suffix == ".toml" else "JSON"
    if not path.is_file():
        raise ValueError(f"--config {path}: " + (
            "is a folder, not a file" if path.is_dir() else "no such file"))
    try:
        TrainConfig.load(path)
    except OSError as err:
        raise ValueError(f"--config {path}: cannot read it ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"--config {path}: not a text file ({err.reason})") from None
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"--config {path}: not valid {kind} ({err})") from None
    except RecursionError:
        raise ValueError(f"--config {path}: nested too deeply") from None
    except (ValueError, TypeError, KeyError, AttributeError) as err:
        text = str(err)
        for named in (f"{path}: ", f"{path} "):  # the file is named once
            text = text.removeprefix(named)
        raise ValueError(f"--config {path}: {text}") from None


def play_episode(args: argparse.Namespace):
    """One rendered episode: ``(env, frames, metrics rows, wall time [s])``."""
    import kilo_env
    from kilo_env.baselines import act_dict

    env = kilo_env.parallel_env(n_robots=args.robots, field=args.field,
                                max_cycles=args.max_cycles, render_mode="rgb_array")
    obs, _ = env.reset(seed=args.seed)
    policy = _make_policy(args, env)
    policy.reset(args.seed, len(env.possible_agents))
    rows = [env.metrics()]
    frames = [env.render()]
    t0 = time.perf_counter()
    with _progress(args.max_cycles, "episode", getattr(args, "no_progress", False)) as bar:
        while env.agents:
            obs, *_ = env.step(act_dict(policy, obs, env.agents))
            rows.append(env.metrics())
            if (len(rows) - 1) % args.frame_every == 0 or not env.agents:
                frames.append(env.render())
            bar.update(1)
    return env, frames, rows, time.perf_counter() - t0


RUN_FILES = ("episode.gif", "metrics.csv", "final.png")
"""What ``kilo-env run`` writes in ``--out``."""


def run_episode(args: argparse.Namespace) -> int:
    from kilo_env.rendering import save_animation

    env, frames, rows, wall = play_episode(args)
    gif, csv_path, picture = (args.out / name for name in RUN_FILES)
    with atomic_unit():  # the three files as one unit: all new, or all as they were
        gif = save_animation(frames, gif, fps=env.metadata["render_fps"])
        csv_path = _write_csv(rows, csv_path)
        picture = _write_summary_picture(frames[-1], rows, picture)
    print(f"{args.max_cycles} steps of {args.robots} robots on the {args.field} field "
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
    print(f"{len(frames)} frames of {args.max_cycles} steps ({args.policy} policy, "
          f"{wall:.1f} s) -> {path}")
    return 0


def _resume_note(err: BaseException, cache_dir: Path | None) -> None:
    """Tell an interrupted user where the finished episodes are (run again to continue)."""
    from kilo_env.baselines.experiments.sweep import is_cache_file

    if cache_dir is not None and cache_dir.is_dir() and any(
            is_cache_file(p) for p in cache_dir.iterdir()):
        err.add_note(f"the finished episodes are kept in {cache_dir}: run the same command "
                     "again to continue")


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
    try:
        result = evaluate(args.policy, name, env_kwargs, episodes=args.episodes,
                          seed=args.seed, record_every=args.record_every,
                          progress=not args.no_progress, policy_kwargs=_policy_kwargs(args),
                          **sweep.kwargs())
    except KeyboardInterrupt as err:
        _resume_note(err, sweep.cache_dir)
        raise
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
    try:
        results = S.run_suites([S.PolicySpec(name, args.policy, _policy_kwargs(args))],
                               chosen, seed=args.seed, progress=not args.no_progress,
                               **sweep.kwargs())
    except KeyboardInterrupt as err:
        _resume_note(err, sweep.cache_dir)
        raise
    print(f"{name} on suite(s) {', '.join(names)} in {time.perf_counter() - t0:.1f} s")
    for s in chosen:
        print()
        print(S.format_suite_tables(results[s.name]))
    with atomic_unit():  # every suite's files as one unit
        written = [S.write_suite_outputs(results[s.name], args.out) for s in chosen]
    for json_path, png_path in written:
        print(f"wrote {json_path}" + (f", {png_path}" if png_path else ""))
    sweep.cleanup()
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
        print(f"kilo-env run: {path} holds the final frame only: its error-curve panel needs "
              "matplotlib (pip install 'kilo_env[plots]')", file=sys.stderr)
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


def _progress(total: int, desc: str, disable: bool = False):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, disable=disable)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
