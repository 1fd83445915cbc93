"""Checkpoint selection on the ``train`` suite: the final model is the run's checkpoint with
the lowest mean spatial E_A on the fields of the training distribution, never one chosen on
``test``.

Why: PPO's fine-tune does not improve the judged metric monotonically; in the recipe's runs
the error on training fields fell, then rose again as the swarm learned to huddle
(docs/TRAINING.md). Selection makes the run's result the best point of its own curve,
measured on episodes the run never trained on, with seeds of their own
(:data:`SELECT_SEED`: the suites' reported ``train`` results use evaluation seed 0, so the
episodes that choose a checkpoint are not the ones that report it).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from kilo_env.training.checkpoint import (
    CHECKPOINT_DIR,
    MODEL_FILE,
    NORMALIZE_FILE,
    copy_atomic,
)
from kilo_env.training.common import notice
from kilo_env.training.policy import normalize_path_of
from kilo_env.training.policy_data import copy_policy_data, data_paths

__all__ = ["SELECT_FILE", "SELECT_SEED", "SELECT_SUITE", "candidates", "select_checkpoint"]

SELECT_SUITE = "train"
SELECT_SEED = 0x5E1EC7
"""Evaluation seed of the selection episodes (``Suite.field_seed`` derives every field's)."""
SELECT_FILE = "selection.json"
"""Every candidate's score and the choice."""

_STEPS = re.compile(r"model_(\d+)\.zip$")


def candidates(run_dir: Path) -> list[tuple[int, Path]]:
    """``(agent-steps, model path)`` of every numbered checkpoint with its statistics file,
    in step order."""
    out = []
    for path in sorted((Path(run_dir) / CHECKPOINT_DIR).glob("model_*.zip")):
        m = _STEPS.search(path.name)
        if m and normalize_path_of(path).is_file():
            out.append((int(m.group(1)), path))
    return out


def select_checkpoint(run_dir: Path, episodes: int, max_cycles: int | None = None,
                      workers: int | None = 1, progress: bool = False) -> dict[str, Any]:
    """Score every checkpoint of ``run_dir`` on :data:`SELECT_SUITE` (``episodes`` per
    field of ``max_cycles`` steps, default the suite's; evaluation seed :data:`SELECT_SEED`),
    copy the best one (the later one on a tie) onto ``DIR/model.zip``,
    ``DIR/vecnormalize.pkl`` and ``DIR/policy.json`` / ``.npz`` (each atomically) and return
    the report the caller writes: ``{"suite", "episodes", "seed", "scores": {steps: score},
    "selected_steps", "selected": file name, ...}``. ValueError if there is no checkpoint."""
    from kilo_env.baselines.experiments.suites import PolicySpec, run_suites, suite

    found = candidates(run_dir)
    if not found:
        raise ValueError(f"no checkpoint to select from in {Path(run_dir) / CHECKPOINT_DIR}")
    s = suite(SELECT_SUITE).with_overrides(episodes=episodes, max_cycles=max_cycles)
    specs = [PolicySpec(f"steps={steps}", f"ppo:{path}") for steps, path in found]
    results = run_suites(specs, [s], seed=SELECT_SEED, workers=workers,
                         progress=progress)[s.name]
    scores = {steps: results[f"steps={steps}"].score() for steps, _ in found}
    best_steps, best = min(found, key=lambda c: (scores[c[0]], -c[0]))
    copy_atomic(best, Path(run_dir) / MODEL_FILE)
    copy_atomic(normalize_path_of(best), Path(run_dir) / NORMALIZE_FILE)
    if data_paths(best)[0].is_file():  # what ppo:DIR reads
        copy_policy_data(best, Path(run_dir) / MODEL_FILE)
    notice(f"checkpoint selection on the {SELECT_SUITE} suite ({episodes} episodes per "
           f"field): {best.name} at {best_steps:,} agent-steps, mean spatial E_A "
           f"{scores[best_steps]:.3f} (last checkpoint {scores[found[-1][0]]:.3f})")
    return {"suite": SELECT_SUITE, "suite_version": s.version, "episodes": episodes,
            "max_cycles": s.max_cycles,
            "seed": SELECT_SEED, "metric": "spatial_accuracy_error_norm",
            "scores": {str(k): v for k, v in scores.items()},
            "selected_steps": best_steps, "selected": best.name}
