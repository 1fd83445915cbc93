"""Convert a run trained before kilo_env wrote the data-only policy files
(:mod:`kilo_env.training.policy_data`): ``python -m kilo_env.training.convert --trust-pickle
RUN`` loads its pickles once (only for runs you trust) and writes ``policy.json`` / ``.npz``
beside its final model and every checkpoint, so that ``ppo:RUN`` loads without any pickle
from then on."""

from __future__ import annotations

from pathlib import Path

from kilo_env.atomic import atomic_unit
from kilo_env.training.checkpoint import CHECKPOINT_DIR, load_model, load_normalize_stats
from kilo_env.training.policy import normalize_path_of, resolve_run_files
from kilo_env.training.policy_data import write_policy_data
from kilo_env.trust import (
    TRUST_ENV,
    add_trust_pickle_argument,
    apply_trust_pickle,
    trust_pickle_enabled,
)

__all__ = ["convert_run", "main"]


def convert_run(path: Path) -> list[Path]:
    """Write the data-only form of a run made before it existed (its final model and every
    checkpoint), loading their pickles: only for runs you trust (needs the opt-in,
    :data:`kilo_env.trust.TRUST_ENV`). Returns the JSON files written."""
    if not trust_pickle_enabled():
        raise ValueError(f"converting {path} unpickles its model and statistics, which runs "
                         f"any code in them: pass --trust-pickle ({TRUST_ENV}=1) for a run "
                         "you trust")
    model_path = resolve_run_files(path)[0]
    models = [model_path, *sorted((model_path.parent / CHECKPOINT_DIR).glob("model_*.zip"))]
    written = []
    with atomic_unit():  # the run's policy files as one unit
        for m in models:
            norm = normalize_path_of(m)
            stats = load_normalize_stats(norm) if norm.is_file() else None
            written.append(write_policy_data(load_model(m), stats, m)[0])
    return written


def main(argv: list[str] | None = None) -> int:
    """``python -m kilo_env.training.convert --trust-pickle RUN ...``: convert runs."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m kilo_env.training.convert",
        description="Write the data-only policy files (policy.json / .npz) of runs trained "
        "before kilo_env wrote them, so that ppo:RUN loads without any pickle from then on.")
    parser.add_argument("runs", nargs="+", type=Path, help="run directories")
    add_trust_pickle_argument(parser)
    args = parser.parse_args(argv)
    apply_trust_pickle(args)
    for run in args.runs:
        try:
            files = convert_run(run)
        except ValueError as err:
            parser.exit(2, f"{parser.prog}: error: {err}\n")
        print(f"{run}: wrote {len(files)} policy files ({files[0].name}, ...)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
