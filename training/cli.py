"""Command-line pieces of ``kilo-env train`` and ``kilo-env compare``.

``kilo_env.cli`` wires them as sub-commands::

    train = sub.add_parser("train", ...); add_train_arguments(train)      -> run_train(args)
    comp = sub.add_parser("compare", ...); add_compare_arguments(comp)    -> run_compare(args)

Both also run stand-alone: ``python -m kilo_env.training.cli train ...``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from kilo_env.atomic import add_force_argument, atomic_unit
from kilo_env.checks import int_at_least, positive_int, seed_arg
from kilo_env.config import FIELD_CHOICES
from kilo_env.trust import add_trust_pickle_argument, apply_trust_pickle

CPU_TORCH_INDEX = "https://download.pytorch.org/whl/cpu"
"""PyTorch's index of CPU-only wheels (a torch from PyPI is a multi-GB CUDA build)."""


# ---------------------------------------------------------------------------------- train
def add_train_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Flags of ``kilo-env train``; a flag left out keeps the config file's (or the default
    recipe's) value."""
    parser.description = (
        "Train one shared PPO policy (stable-baselines3) for every robot. Settings: the "
        "default recipe, overridden by --config FILE (JSON or TOML, the keys of "
        "DIR/config.json), overridden by the flags. Writes DIR/config.json, DIR/model.zip, "
        "DIR/vecnormalize.pkl, checkpoints in DIR/checkpoints and TensorBoard logs in DIR/tb.")
    parser.add_argument("--seed", type=int, default=None, help="run seed (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its newest checkpoint")
    return _add_run_flags(parser)


def _add_run_flags(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The config flags ``train`` and ``protocol train`` share."""
    parser.add_argument("--robots", type=positive_int, default=None,
                        help="swarm size of the final curriculum stage (default 40)")
    parser.add_argument("--field", choices=FIELD_CHOICES, default=None,
                        help="light field (default: the recipe's, random: a new field from "
                        "the training distribution at every reset)")
    parser.add_argument("--total-steps", type=positive_int, default=None,
                        help="agent-steps (samples) to train for")
    parser.add_argument("--config", type=Path, default=None,
                        help="a JSON or TOML config file (see DIR/config.json of any run)")
    parser.add_argument("--checkpoint-every", type=positive_int, default=None,
                        help="agent-steps between checkpoints")
    parser.add_argument("--threads", type=positive_int, default=None,
                        help="torch threads (default 1: fastest on 2 shared cores)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_trust_pickle_argument(parser)
    add_force_argument(parser)
    return parser


def config_from_args(args: argparse.Namespace):
    """The TrainConfig of ``args`` (resume: the run's saved config plus explicit flags)."""
    from kilo_env.training.checkpoint import CONFIG_FILE
    from kilo_env.training.config import TrainConfig
    from kilo_env.training.recipe import recipe

    if args.resume:
        if args.config is not None:
            raise ValueError("--resume uses the run's saved config; drop --config")
        saved = args.out / CONFIG_FILE
        if not saved.exists():
            raise ValueError(f"--resume: {saved} does not exist (nothing to resume)")
        config = TrainConfig.load(saved)
    elif args.config is not None:
        config = TrainConfig.load(args.config)
    else:
        config = recipe()
    data = config.to_dict()
    if args.field is not None:
        data["env"] = {**data["env"], "field": args.field}
    if args.total_steps is not None:
        data["total_steps"] = args.total_steps
    if args.seed is not None:
        data["seed"] = args.seed
    if args.checkpoint_every is not None:
        data["checkpoint_every"] = args.checkpoint_every
    if args.threads is not None:
        data["torch_threads"] = args.threads
    if args.robots is not None:
        stages = data["curriculum"]
        for stage in stages[:-1]:
            stage["n_robots"] = min(stage["n_robots"], args.robots)
        stages[-1]["n_robots"] = args.robots
        if data["warm_start"]:  # the teacher's episodes are the final swarm size too
            data["warm_start"] = {**data["warm_start"], "n_robots": args.robots}
        data["n_slots"] = _slots_for([s["n_robots"] for s in stages], data["n_slots"])
    return TrainConfig.from_dict(data)


def _slots_for(sizes: Sequence[int], wanted: int) -> int:
    """The smallest multiple of every swarm size that is >= ``wanted``."""
    step = math.lcm(*sizes)
    return step * max(1, math.ceil(wanted / step))


def _config_or_none(args: argparse.Namespace):
    """``config_from_args(args)``, or None after printing the error."""
    try:
        return config_from_args(args)
    except (ValueError, TypeError, OSError) as err:
        print(f"kilo-env train: error: {err}", file=sys.stderr)
        return None


def _missing_extra(what: str, err: ImportError) -> int:
    """Print the one line that says which extra to install; exit status 2. Re-raises an
    ImportError that is not a missing optional dependency (a genuine bug)."""
    from kilo_env.training.common import missing_module, training_extra_message

    if missing_module(err) is None:
        raise err
    print(training_extra_message(what, err), file=sys.stderr)
    return 2


def run_train(args: argparse.Namespace) -> int:
    apply_trust_pickle(args)
    try:
        from kilo_env.training.train import TrainingInterrupted, train
    except ImportError as err:
        return _missing_extra("kilo-env train", err)

    config = _config_or_none(args)
    if config is None:
        return 2
    return run_training(
        lambda: train(config, args.out, resume=args.resume, progress=not args.no_progress),
        TrainingInterrupted, args.out, _trained_message)


def _trained_message(written: Path) -> str:
    from kilo_env.training.checkpoint import SUMMARY_FILE, read_json

    summary = read_json(Path(written).parent / SUMMARY_FILE) or {}
    steps = summary.get("num_timesteps")
    return f"trained to {steps:,} agent-steps" if isinstance(steps, int) else "trained"


def run_training(start, interrupted: type[BaseException], out, done) -> int:
    """Run ``start()`` as a command: exit 130 with a resume hint when ``interrupted`` (or a
    KeyboardInterrupt) is raised, 2 with the message on ValueError / TypeError, 1 on OSError,
    0 after printing ``done`` (a string, or a function of the written path) and the wall
    time. The path ``start()`` returns must exist: it is printed as written."""
    t0 = time.perf_counter()
    try:
        written = start()
    except interrupted as stop:
        print(f"kilo-env train: {stop}; continue with --resume --trust-pickle --out {out}",
              file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"kilo-env train: interrupted; the newest complete checkpoint is kept; continue "
              f"with --resume --trust-pickle --out {out}", file=sys.stderr)
        return 130
    except (ValueError, TypeError) as err:
        print(f"kilo-env train: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # --out not writable, disk full, ...: the last checkpoint is intact
        print(f"kilo-env train: error: {err}", file=sys.stderr)
        return 1
    if written is None or not Path(written).exists():
        print(f"kilo-env train: error: the run ended but {written} was not written",
              file=sys.stderr)
        return 1
    message = done(written) if callable(done) else done
    print(f"{message} in {time.perf_counter() - t0:.0f} s; wrote {written}")
    return 0


# ---------------------------------------------------------------------------------- rllib
def add_rllib_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--backend {sb3,rllib}``, ``--env-runners`` and ``--address`` for ``kilo-env train``
    (next to :func:`kilo_env.training.cli.add_train_arguments`)."""
    group = parser.add_argument_group("backend", "which library trains (docs/SCALING.md)")
    group.add_argument("--backend", choices=("sb3", "rllib"), default="sb3",
                       help="sb3: stable-baselines3 in this process (default); rllib: Ray "
                       "RLlib's PPO (pip install -e '.[scale]'; a CPU torch: pip install torch "
                       "--index-url https://download.pytorch.org/whl/cpu)")
    group.add_argument("--env-runners", type=int, default=0,
                       help="rllib: remote env runners sampling in parallel (default 0: "
                       "sample in this process)")
    group.add_argument("--address", default=None,
                       help="rllib: Ray cluster address, e.g. auto or HEAD_IP:6379 "
                       "(default: a local Ray)")
    return parser


def run_rllib_train(args: argparse.Namespace) -> int:
    """``kilo-env train --backend rllib``: the same flags and config as the SB3 path."""
    apply_trust_pickle(args)
    from kilo_env.training.rllib_backend import TrainingInterruptedRLlib, train_rllib

    try:
        import ray  # noqa: F401
        import ray.rllib  # noqa: F401
    except ImportError as err:
        print(f"kilo-env train: error: --backend rllib needs Ray RLlib: pip install "
              f"'kilo_env[scale]' ({err.name} is not installed; a CPU torch first: pip install "
              f"torch --index-url {CPU_TORCH_INDEX})", file=sys.stderr)
        return 2
    try:
        import torch  # noqa: F401
    except ImportError as err:
        print(f"kilo-env train: error: --backend rllib needs torch (RLlib's PPO runs on it): "
              f"pip install torch --index-url {CPU_TORCH_INDEX} ({err.name} is not installed)",
              file=sys.stderr)
        return 2
    try:
        env_runners = int_at_least("--env-runners", getattr(args, "env_runners", 0) or 0, 0)
    except ValueError as err:
        print(f"kilo-env train: error: {err}", file=sys.stderr)
        return 2
    config = _config_or_none(args)
    if config is None:
        return 2
    return run_training(
        lambda: train_rllib(config, args.out, resume=args.resume, progress=not args.no_progress,
                            env_runners=env_runners, address=getattr(args, "address", None)),
        TrainingInterruptedRLlib, args.out, _trained_message)


# ---------------------------------------------------------------------------------- compare
def add_compare_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.description = (
        "Run the paper's controller (both variants: paper = the firmware, paper(text) = the "
        "paper's text), the individualistic control (t_sw), diffusion, random "
        "and any given PPO models on the same seeded episodes; write DIR/compare.md (table), "
        "DIR/compare.json, DIR/error_curves.png and each policy's harness files. With "
        "--suite NAME: the same policies on a named suite of fixed fields and episode seeds "
        "(paper, train, test); one table per metric, DIR/suite_NAME.json and "
        "DIR/suite_NAME.png.")
    parser.add_argument("--ppo", action="append", default=[], metavar="PATH",
                        help="a trained run directory or model.zip (repeatable); its row is "
                        "ppo(NAME), NAME the last part of PATH, or as many last parts as "
                        "tell two paths apart (ppo(a/run), ppo(b/run))")
    parser.add_argument("--robots", type=positive_int, default=None, help="default 40")
    parser.add_argument("--field", choices=FIELD_CHOICES, default="radial", help="default radial")
    parser.add_argument("--episodes", type=positive_int, default=None,
                        help="default 8; with --suite: episodes per field (default: the "
                        "suite's, 3)")
    parser.add_argument("--max-cycles", type=positive_int, default=None,
                        help="control steps (1 s each) per episode (default 1000; with "
                        "--suite the suite's, 1000)")
    parser.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    parser.add_argument("--t-sw", type=positive_int, default=80,
                        help="exploration samples of the individual control (default 80)")
    parser.add_argument("--record-every", type=positive_int, default=10,
                        help="keep the metrics of every this many steps (default 10)")
    parser.add_argument("--out", type=Path, default=Path("out/compare"),
                        help="output folder (default out/compare)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_force_argument(parser)
    parser.add_argument("--suite", action="append", default=None, metavar="NAME",
                        help="score every policy on a named evaluation suite instead of "
                        "--field: paper, train or test (fixed fields, fixed seeds, the same "
                        "episodes for every policy; repeat or 'paper,test' for several); "
                        "prints per suite one table per metric (final-step spatial and "
                        "information E_A / Var_ROI, robots in the giant component and in the "
                        "ROI; rows: fields and mean, columns: policies) and writes "
                        "DIR/suite_NAME.json and DIR/suite_NAME.png")
    parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help="with --suite: parallel worker processes (default: all local "
                        "cores; 1 runs in this process)")
    add_trust_pickle_argument(parser)
    return parser


def run_compare(args: argparse.Namespace) -> int:
    apply_trust_pickle(args)
    try:
        return _run_compare(args)
    except ImportError as err:  # a ppo:PATH model without the training extra
        return _missing_extra("kilo-env compare --ppo", err)


def _run_compare(args: argparse.Namespace) -> int:
    from kilo_env.training import compare

    if getattr(args, "suite", None):
        return run_suite_compare(args)
    args.episodes = 8 if args.episodes is None else args.episodes
    args.max_cycles = 1000 if args.max_cycles is None else args.max_cycles
    args.robots = 40 if args.robots is None else args.robots
    env_kwargs = {"n_robots": args.robots, "field": args.field, "max_cycles": args.max_cycles}
    try:
        entries = compare.default_entries(args.t_sw, args.ppo)
        t0 = time.perf_counter()
        results = compare.run_compare(entries, env_kwargs, args.episodes, args.seed, args.out,
                                      record_every=args.record_every,
                                      progress=not args.no_progress)
    except ValueError as err:
        print(f"kilo-env compare: error: {err}", file=sys.stderr)
        return 2
    summaries = {name: r.summary()["final"] for name, r in results.items()}
    print(f"{args.episodes} episodes of {args.robots} robots on the {args.field} field, "
          f"{args.max_cycles} steps each, in {time.perf_counter() - t0:.0f} s")
    print(compare.format_table(summaries))
    print(f"wrote {args.out / 'compare.md'}, {args.out / 'compare.json'}, "
          f"{args.out / 'error_curves.png'}")
    return 0


def run_suite_compare(args: argparse.Namespace) -> int:
    """``kilo-env compare --suite NAME``: every policy on the same suite episodes."""
    from kilo_env.baselines.experiments.suites import format_suite_tables
    from kilo_env.training import compare

    try:
        t0 = time.perf_counter()
        results = compare.run_suite_compare(
            args.suite, args.t_sw, args.ppo, args.out, seed=args.seed, episodes=args.episodes,
            max_cycles=args.max_cycles, robots=args.robots, workers=args.workers,
            progress=not args.no_progress)
    except ValueError as err:
        print(f"kilo-env compare: error: {err}", file=sys.stderr)
        return 2
    print(f"{len(next(iter(results.values())))} policies on suite(s) {', '.join(results)} in "
          f"{time.perf_counter() - t0:.0f} s")
    for name, by_policy in results.items():
        print()
        print(format_suite_tables(by_policy))
        print(f"wrote {args.out / f'suite_{name}.json'}, {args.out / f'suite_{name}.png'}")
    if (args.out / "training_curves.png").is_file() and args.ppo:
        print(f"wrote {args.out / 'training_curves.png'} (the PPO runs' training curves)")
    return 0


# ---------------------------------------------------------------------------------- protocol
def add_protocol_arguments(subparsers: Any) -> argparse.ArgumentParser:
    """``kilo-env protocol train`` (the recipe on K seeds) and ``kilo-env protocol evaluate``
    (mean, IQM and probability of improvement with intervals), on ``subparsers``."""
    from kilo_env.training.protocol import MIN_EPISODES

    proto = subparsers.add_parser(
        "protocol", help="train on K seeds; evaluate with intervals (mean, IQM, PoI)",
        description="The evaluation protocol of docs/TRAINING.md (Agarwal et al. 2021): "
        "'protocol train' trains one recipe on several seeds, 'protocol evaluate' scores "
        "policies on a suite with intervals.")
    sub = proto.add_subparsers(dest="protocol_command", required=True)
    tr = sub.add_parser(
        "train", help="train the recipe on K seeds into OUT/seed<S>",
        description="Train the default recipe (or --config FILE, with the flags' overrides) "
        "once per seed, one after another, into OUT/seed<S> (each a `kilo-env train` run "
        "directory). A rerun skips the seeds whose final model is written and resumes a "
        "partial one from its newest checkpoint. One line per seed when it starts and ends.")
    tr.add_argument("--seeds", required=True, metavar="S,S,...",
                    help="training seeds, e.g. 0,1,2 (integers >= 0, no repeats)")
    tr.add_argument("--out", type=Path, required=True, metavar="DIR",
                    help="folder of the seed runs (DIR/seed0, DIR/seed1, ...)")
    _add_run_flags(tr)
    add_trust_pickle_argument(tr)
    ev = sub.add_parser(
        "evaluate", help="mean, IQM and probability of improvement with 95 %% intervals",
        description="Play every policy on the fixed episodes of a suite and report per policy "
        "the mean and the interquartile mean (IQM) of the final spatial E_A / Var_ROI over "
        "(training seed x field x episode), each with a stratified-bootstrap percentile "
        "interval (strata = fields), and the probability of improvement (PoI, lower E_A is "
        "better) over the reference policy with its interval. A directory of seed runs "
        "(--ppo DIR with DIR/seed<S>/model.zip) is one policy whose runs are its seeds. "
        "Episode seeds come from --seed and the suite, never from a training seed. Writes "
        "OUT/protocol_SUITE.md (the table), .json (every per-episode score) and .png.")
    ev.add_argument("--suite", action="append", default=None, metavar="NAME",
                    help="paper, train or test (repeat or 'paper,test' for several; "
                    "default test)")
    add_trust_pickle_argument(ev)
    add_force_argument(ev)
    ev.add_argument("--policy", action="append", default=None, metavar="NAME[:K=V,...]",
                    help="a scripted policy with its keywords, e.g. paper, paper:variant=text, "
                    "individual:t_sw=80 (repeatable; default paper and paper:variant=text)")
    ev.add_argument("--ppo", action="append", default=[], metavar="DIR",
                    help="a PPO model: a folder of seed runs DIR/seed<S> (one policy, its "
                    "seeds as runs), a run directory or a model .zip (repeatable); labelled "
                    "as in compare: ppo(NAME), with as many last parts of the path as tell "
                    "two apart")
    ev.add_argument("--ppo-sampling", default=None, choices=("none", "motion", "all"),
                    help="how the --ppo policies act (default: each run's deploy_sampling, "
                    "as the firmware export acts too); the label gets [MODE]")
    ev.add_argument("--exported", action="store_true",
                    help="also score every --ppo policy as its firmware export acts: the "
                    "integer network on the robots' integer observations, sampled parts "
                    "drawn from 16-bit uniforms (label [exported]; kilo_env.firmware.twin)")
    ev.add_argument("--rounded", action="store_true",
                    help="also score every --ppo policy as the float network acting on the "
                    "robots' rounded integer observations (label [rounded]): the part of "
                    "--exported's difference that the rounding alone makes")
    ev.add_argument("--reference", default="paper", metavar="LABEL",
                    help="the policy the probability of improvement is against (default "
                    "paper, the firmware variant; added if not given)")
    ev.add_argument("--episodes", type=positive_int, default=MIN_EPISODES, metavar="N",
                    help=f"episodes per field and run, at least {MIN_EPISODES} (default "
                    f"{MIN_EPISODES})")
    ev.add_argument("--max-cycles", type=positive_int, default=None, metavar="N",
                    help="control steps per episode (default: the suite's, 1000)")
    ev.add_argument("--robots", type=positive_int, default=None, metavar="N",
                    help="swarm size (default: the suite's, 40)")
    ev.add_argument("--fields", default=None, metavar="NAME,...",
                    help="only these fields of the suite (each keeps its seeds)")
    ev.add_argument("--seed", type=seed_arg, default=0,
                    help="evaluation seed, an integer >= 0: the episodes' and the "
                    "bootstrap's (default 0)")
    ev.add_argument("--reps", type=positive_int, default=10_000, metavar="N",
                    help="bootstrap resamples, at least 100 (default 10000)")
    ev.add_argument("--workers", type=positive_int, default=None, metavar="N",
                    help="parallel worker processes (default: all local cores; 1 runs in "
                    "this process)")
    ev.add_argument("--out", type=Path, default=Path("out/protocol"), metavar="DIR",
                    help="output folder (default out/protocol)")
    ev.add_argument("--no-progress", action="store_true", help="no progress bar")
    return proto


def check_protocol_arguments(args: argparse.Namespace) -> None:
    """What ``kilo-env protocol`` can check before any work: ValueError naming the flag."""
    from kilo_env.training.protocol import MIN_EPISODES, parse_seeds

    if args.protocol_command == "train":
        parse_seeds(args.seeds)
        if args.out.exists() and not args.out.is_dir():
            raise ValueError(f"--out {args.out} is a file, not a folder")
    else:
        if args.episodes < MIN_EPISODES:
            raise ValueError(f"--episodes must be >= {MIN_EPISODES} (the protocol's minimum "
                             f"per field), got {args.episodes}")
        if args.reps < 100:
            raise ValueError(f"--reps must be >= 100, got {args.reps}")


def run_protocol(args: argparse.Namespace) -> int:
    """``kilo-env protocol train`` / ``evaluate``; ValueError (one line, exit 2) for bad
    input."""
    apply_trust_pickle(args)
    check_protocol_arguments(args)
    if args.protocol_command == "train":
        return _protocol_train(args)
    return _protocol_evaluate(args)


def _protocol_train(args: argparse.Namespace) -> int:
    from kilo_env.training.protocol import parse_seeds, train_seeds
    from kilo_env.training.train import TrainingInterrupted

    seeds = parse_seeds(args.seeds)
    ns = argparse.Namespace(**{**vars(args), "resume": False, "seed": None})
    config = config_from_args(ns)  # ValueError names a bad --config / flag
    t0 = time.perf_counter()
    try:
        models = train_seeds(config, seeds, args.out, progress=not args.no_progress)
    except (TrainingInterrupted, KeyboardInterrupt) as stop:
        print(f"kilo-env protocol train: {stop or 'interrupted'}; run the same command "
              f"again to continue ({args.out})", file=sys.stderr)
        return 130
    print(f"{len(models)} seed(s) done in {time.perf_counter() - t0:.0f} s; models: "
          + ", ".join(str(m) for m in models))
    return 0


def _protocol_evaluate(args: argparse.Namespace) -> int:
    from kilo_env.baselines.experiments.suites import parse_suite_names, suite
    from kilo_env.training.protocol import (
        evaluate_protocol,
        format_protocol_table,
        parse_policy,
        ppo_runs,
        write_protocol_outputs,
    )

    names = parse_suite_names(args.suite or ["test"])
    texts = args.policy if args.policy is not None else ["paper", "paper:variant=text"]
    policies = [parse_policy(t) for t in texts]
    from kilo_env.training.compare import ppo_labels

    policies += [ppo_runs(p, label, args.ppo_sampling)
                 for p, label in zip(args.ppo, ppo_labels(args.ppo), strict=True)]
    for flag in ("exported", "rounded"):
        if getattr(args, flag):
            if not args.ppo:
                raise ValueError(f"--{flag} scores the --ppo policies as deployed: give --ppo DIR")
            policies += [ppo_runs(p, label, **{flag: True})
                         for p, label in zip(args.ppo, ppo_labels(args.ppo), strict=True)]
    labels = [p.label for p in policies]
    if len(set(labels)) != len(labels):
        raise ValueError(f"each policy may be given once, got {labels}")
    if args.reference not in labels:
        ref = parse_policy(args.reference)  # ValueError for an unknown reference
        if ref.label != args.reference:
            raise ValueError(f"--reference {args.reference!r}: give the policy's label "
                             f"({ref.label})")
        policies.insert(0, ref)
    fields = None if args.fields is None else [f.strip() for f in args.fields.split(",")
                                               if f.strip()]
    for name in names:  # every suite's --fields checked before any episode runs
        suite(name).with_overrides(fields=fields)
    t0 = time.perf_counter()
    results = []
    for name in names:
        results.append(evaluate_protocol(
            policies, name, seed=args.seed, episodes=args.episodes, reference=args.reference,
            max_cycles=args.max_cycles, robots=args.robots, fields=fields, reps=args.reps,
            workers=args.workers, progress=not args.no_progress))
        print(format_protocol_table(results[-1]))
        print()
    with atomic_unit():  # every suite's files as one unit
        written = [write_protocol_outputs(result, args.out) for result in results]
    for md, js, png in written:
        print(f"wrote {md}, {js}" + (f", {png}" if png else ""))
    print(f"{len(policies)} policies on suite(s) {', '.join(names)} in "
          f"{time.perf_counter() - t0:.0f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m kilo_env.training.cli")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_arguments(sub.add_parser("train", help="train shared-policy PPO"))
    add_compare_arguments(sub.add_parser("compare", help="compare policies"))
    args = parser.parse_args(argv)
    return run_train(args) if args.command == "train" else run_compare(args)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())


__all__ = ["add_compare_arguments", "add_protocol_arguments", "add_train_arguments",
           "config_from_args", "main", "run_compare", "run_protocol", "run_train"]
