"""The one opt-in to unpickling: trained models without a data-only form are pickles, and
unpickling a file runs whatever code its author put in it.

``--trust-pickle`` on the commands that load models (:func:`add_trust_pickle_argument`) sets
:data:`TRUST_ENV`, which worker processes inherit; ``trust_pickle=True`` does the same for one
policy in Python. Nothing else in kilo_env reads a pickle a user may have received.
"""

from __future__ import annotations

import argparse
import os

__all__ = ["TRUST_ENV", "TRUST_HELP", "add_trust_pickle_argument", "apply_trust_pickle",
           "trust_pickle_enabled"]

TRUST_ENV = "KILO_ENV_TRUST_PICKLE"
"""``1``: ``ppo:`` / ``rllib:`` policies (and ``train --resume``) may unpickle their files."""
TRUST_HELP = ("also load trained models that have no data-only policy file (runs from before "
              "kilo_env's policy.json / .npz, SB3 or RLlib; checkpoints to resume) from "
              "their pickles. UNPICKLING RUNS ANY CODE THE FILE'S AUTHOR PUT IN IT: use it only "
              "for files you made yourself or trust")


def trust_pickle_enabled(trust_pickle: bool | None = None) -> bool:
    """``trust_pickle`` if given, else whether :data:`TRUST_ENV` is ``1``."""
    if trust_pickle is not None:
        return bool(trust_pickle)
    return os.environ.get(TRUST_ENV, "") == "1"


def add_trust_pickle_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--trust-pickle`` to ``parser`` (once: a parser built from shared pieces may ask
    twice)."""
    if "--trust-pickle" not in parser._option_string_actions:
        parser.add_argument("--trust-pickle", action="store_true", help=TRUST_HELP)


def apply_trust_pickle(args: argparse.Namespace) -> None:
    """Set :data:`TRUST_ENV` for this process and its workers if ``--trust-pickle`` was
    given."""
    if getattr(args, "trust_pickle", False):
        os.environ[TRUST_ENV] = "1"
