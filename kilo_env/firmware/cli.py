"""``kilo-env export``: write a kilolib project of a policy.

``kilo_env.cli`` wires it as a sub-command::

    add_export_parser(sub)              # in build_parser
    if args.command == "export":        # in _dispatch
        from kilo_env.firmware.cli import run_export
        return run_export(args)

It also runs stand-alone: ``python -m kilo_env.firmware.cli export --policy paper --out DIR``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from kilo_env.trust import add_trust_pickle_argument, apply_trust_pickle

__all__ = ["add_export_parser", "main", "run_export"]


def add_export_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``export`` sub-command to ``subparsers`` (of ``argparse``); the parser."""
    p = subparsers.add_parser(
        "export", help="write a kilolib project (C firmware) of a policy",
        description="Write a ready kilolib project of a policy: the controller in C, the "
        "observation contract, generated headers, a Makefile (make KILOLIB=path builds the "
        "robot's .hex; make host / make size build without kilolib) and a README. See "
        "docs/FIRMWARE.md.")
    p.add_argument("--policy", required=True,
                   help="'paper' (the paper's controller) or 'ppo:DIR' (a trained SB3 PPO run "
                   "directory or model .zip; refused before anything is written when its "
                   "actor does not fit the ATmega328P: 22,864 B of own flash, 1,536 B of "
                   "data + bss, see docs/FIRMWARE.md)")
    p.add_argument("--out", type=Path, required=True,
                   help="project folder to write, as one unit (a temporary folder beside it "
                   "takes its place when complete): a new or empty folder, or an earlier "
                   "export (a folder with export.json), which is replaced with everything "
                   "in it; never a symlink")
    p.add_argument("--force", action="store_true",
                   help="also replace a non-empty --out folder that is not an earlier "
                   "export (the folder as it was is kept beside as OUT.before-export)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a PaperParams field for --policy paper (repeatable), e.g. "
                   "--set distance_rule=last; refused when the robot's C type cannot hold "
                   "it (the error gives the allowed range)")
    p.add_argument("--ticks-per-step", type=int, default=None,
                   help="kilo_ticks per control step on the robot (default 32, ~1 s)")
    p.add_argument("--check", action="store_true",
                   help="also build the project for the host and for the ATmega328P (without "
                   "kilolib) and print the sizes")
    add_trust_pickle_argument(p)
    p.add_argument("--replay", type=int, default=0, metavar="EPISODES",
                   help="with --check: record EPISODES seeded episodes (seeds 0, 1, ...) of "
                   "the policy on its env and replay every robot's observations through the "
                   "host build; print how often the C took its Python reference's action "
                   "(and, for ppo, how often the integer network took the float one's)")
    p.add_argument("--replay-steps", type=int, default=300, metavar="T",
                   help="control steps per replayed episode (default 300)")
    return p


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def _overrides(pairs: Sequence[str]) -> dict[str, Any]:
    """``--set NAME=VALUE`` pairs as PaperParams keywords; ValueError naming an unknown
    NAME and listing the allowed ones."""
    from kilo_env.baselines.paper import PAPER_PARAM_NAMES

    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--set takes NAME=VALUE, got {pair!r}")
        if name not in PAPER_PARAM_NAMES:
            raise ValueError(f"--set {name}: not a parameter of the paper's controller; "
                             f"allowed: {', '.join(PAPER_PARAM_NAMES)}")
        out[name] = _value(value.strip())
    return out


def run_export(args: argparse.Namespace) -> int:
    """Export; 0 on success (ValueError for a bad policy or setting)."""
    apply_trust_pickle(args)
    from kilo_env.firmware.export import export_policy

    overrides = _overrides(args.set)
    if overrides and args.policy != "paper":
        raise ValueError("--set applies to --policy paper only")
    kwargs: dict[str, Any] = dict(overrides, force=bool(getattr(args, "force", False)))
    if args.ticks_per_step is not None:
        if args.ticks_per_step < 1:
            raise ValueError(f"--ticks-per-step must be >= 1, got {args.ticks_per_step}")
        kwargs["ticks_per_step"] = args.ticks_per_step
    if args.replay < 0 or args.replay_steps < 1:
        raise ValueError(f"--replay must be >= 0 and --replay-steps >= 1, got {args.replay} "
                         f"and {args.replay_steps}")
    if args.replay and not args.check:
        raise ValueError("--replay needs --check (it runs the host build)")
    project = export_policy(args.policy, args.out, **kwargs)
    print(f"kilo-env export: wrote {project.out} ({project.policy}); build the robot program "
          f"with: make -C {project.out} KILOLIB=/path/to/kilolib")
    if args.check:
        from kilo_env.firmware.build import make, sizes

        make(project.out, "host")
        s = sizes(project.out)
        print(f"host build: ok; ATmega328P without kilolib: text {s.text} B, data {s.data} B, "
              f"bss {s.bss} B (own part {s.own_text} B of {s.text_budget} B; with kilolib "
              f"~{s.robot_text} B of flash, ~{s.robot_ram} B of data + bss)")
    if args.replay:
        print(replay_report(project, args.replay, args.replay_steps))
    return 0


def replay_report(project: Any, episodes: int, steps: int) -> str:
    """One line: the agreement of ``project``'s host build with its Python reference on
    ``episodes`` recorded episodes of ``steps`` steps (seeds 0 ..)."""
    from kilo_env.firmware.replay import record, replay_paper, replay_ppo

    seeds = tuple(range(episodes))
    if project.policy == "paper":
        from kilo_env.baselines.paper import PaperController

        ref = PaperController(project.replay_params, project.contract.layout)
        agreement = replay_paper(project, record(project.env, ref, seeds, steps))[0]
        return (f"replay: {agreement.c_vs_ref:,} of {agreement.robot_steps:,} robot-steps the "
                "C took PaperController's action")
    from kilo_env.training.policy import PPOPolicy

    deployed = PPOPolicy.for_env(project.ppo_policy.path, project.env)  # acts as deployed
    agreement = replay_ppo(project, record(project.env, deployed, seeds, steps))[0]
    names = ("motion", "update", "signal")
    parts = ", ".join(f"{name} {100 * v:.1f} %" for name, v in
                      zip(names, agreement.per_part(), strict=True))
    drawn = [n for n, s in zip(names, project.qnet.sampled, strict=True) if s]
    how = f"; {' and '.join(drawn)} drawn with the same uniforms" if drawn else ""
    return (f"replay: {agreement.c_vs_ref:,} of {agreement.robot_steps:,} robot-steps the C "
            f"took the integer network's action; the integer network took the float "
            f"policy's on {100 * agreement.ref_vs_float:.1f} % ({parts}{how})")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m kilo_env.firmware.cli")
    sub = parser.add_subparsers(dest="command", required=True)
    add_export_parser(sub)
    args = parser.parse_args(argv)
    try:
        return run_export(args)
    except (ValueError, RuntimeError) as err:
        print(f"kilo-env export: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
