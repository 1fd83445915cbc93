"""Run-directory layout and atomic checkpoints (model + VecNormalize statistics + progress).

::

    DIR/config.json                  the TrainConfig of the run
    DIR/model.zip                    the final model (SB3 PPO)
    DIR/vecnormalize.pkl             its VecNormalize statistics
    DIR/train.json                   wall time, steps, stages of the finished run
    DIR/checkpoints/latest.json      the newest complete checkpoint (written last)
    DIR/checkpoints/model_<steps>.zip, vecnormalize_<steps>.pkl
    DIR/tb/                          TensorBoard events (and progress.csv)

Every file is written to a temporary name beside it and renamed into place (``os.replace``),
and ``latest.json`` only after the files it names exist, so a run killed at any moment leaves
the previous checkpoint intact.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from kilo_env.atomic import atomic_path, atomic_write

MODEL_FILE = "model.zip"
NORMALIZE_FILE = "vecnormalize.pkl"
CONFIG_FILE = "config.json"
SUMMARY_FILE = "train.json"
CHECKPOINT_DIR = "checkpoints"
LATEST_FILE = "latest.json"
KEEP_CHECKPOINTS = 3


@dataclass
class CheckpointState:
    """What ``latest.json`` records."""

    num_timesteps: int
    stage: int
    model: str
    vecnormalize: str
    wall_time_s: float


def save_model(model: PPO, normalize: VecNormalize | None, model_path: Path,
               normalize_path: Path) -> None:
    """Write the model and the VecNormalize statistics, each atomically."""
    with atomic_path(model_path) as tmp:
        model.save(tmp)
    if normalize is not None:
        save_normalize(normalize, normalize_path)


def save_normalize(normalize: VecNormalize, path: Path) -> None:
    """The VecNormalize object without its wrapped env (what ``VecNormalize.load`` reads)."""
    with atomic_write(path, "wb") as fh:
        pickle.dump(normalize, fh)


def load_normalize_stats(path: Path) -> VecNormalize:
    """The pickled VecNormalize (no env attached): ``obs_rms``, ``ret_rms``, clip values."""
    with open(path, "rb") as fh:
        return pickle.load(fh)


def write_checkpoint(run_dir: Path, model: PPO, normalize: VecNormalize | None, stage: int,
                     wall_time_s: float) -> CheckpointState:
    """A numbered checkpoint, then ``latest.json`` pointing at it; old ones are pruned."""
    ckpt = run_dir / CHECKPOINT_DIR
    steps = int(model.num_timesteps)
    state = CheckpointState(steps, stage, f"model_{steps:010d}.zip",
                            f"vecnormalize_{steps:010d}.pkl", float(wall_time_s))
    save_model(model, normalize, ckpt / state.model, ckpt / state.vecnormalize)
    with atomic_write(ckpt / LATEST_FILE) as fh:
        json.dump(asdict(state), fh, indent=2)
        fh.write("\n")
    _prune(ckpt, keep={state.model, state.vecnormalize})
    return state


def read_checkpoint(run_dir: Path) -> CheckpointState | None:
    """The newest complete checkpoint of ``run_dir``, or None."""
    path = run_dir / CHECKPOINT_DIR / LATEST_FILE
    if not path.exists():
        return None
    with open(path) as fh:
        return CheckpointState(**json.load(fh))


def _prune(ckpt: Path, keep: set[str]) -> None:
    for pattern in ("model_*.zip", "vecnormalize_*.pkl"):
        files = sorted(ckpt.glob(pattern))
        for old in files[:-KEEP_CHECKPOINTS]:
            if old.name not in keep:
                old.unlink(missing_ok=True)


def write_json(path: Path, data: dict[str, Any]) -> None:
    with atomic_write(path) as fh:
        json.dump(data, fh, indent=2)
        fh.write("\n")
