"""Run-directory layout and atomic checkpoints (model + VecNormalize statistics + progress).

::

    DIR/config.json                  the TrainConfig of the run
    DIR/model.zip                    the final model (SB3 PPO)
    DIR/vecnormalize.pkl             its VecNormalize statistics
    DIR/train.json                   wall time, steps, stages of the finished run (written last)
    DIR/checkpoints/latest.json      the newest complete checkpoint (written last)
    DIR/checkpoints/model_<steps>.zip, vecnormalize_<steps>.pkl
    DIR/tb/                          TensorBoard events (and progress.csv)
    DIR/.lock                        held (flock) by the process training in DIR

Every file is written to a temporary name beside it (``.<name>.<random>.tmp<suffix>``) and
renamed into place (``os.replace``), and ``latest.json`` only after the files it names exist,
so a run killed at any moment leaves the previous checkpoint intact. The temporary files a
kill leaves behind are removed by the next start in the same directory
(:func:`remove_stale_temp_files`).

stable-baselines3 is imported only by the functions that save or load its objects, so the
layout, ``write_json`` and the lock also serve the RLlib path.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import pickle
import re
import shutil
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from kilo_env.atomic import atomic_path, atomic_write, unguarded
from kilo_env.training.common import missing_module, notice

if TYPE_CHECKING:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

MODEL_FILE = "model.zip"
NORMALIZE_FILE = "vecnormalize.pkl"
CONFIG_FILE = "config.json"
SUMMARY_FILE = "train.json"
CHECKPOINT_DIR = "checkpoints"
LATEST_FILE = "latest.json"
LOCK_FILE = ".lock"
KEEP_CHECKPOINTS = 3

TEMP_FILE = re.compile(r"\.(?:(?:model|vecnormalize|policy)(?:_\d+)?|config|train|imitation|latest"
                       r"|selection)\.[A-Za-z0-9_]+\.tmp\.(?:zip|pkl|json|npz)")
"""Names of the temporary files of our atomic writes (``kilo_env.atomic.atomic_path``:
``.<stem>.<random>.tmp<suffix>``) in a run directory and its ``checkpoints/``."""
TEMP_DIR = re.compile(r"\.rllib(?:_\d+)?\.tmp")
"""Temporary folders of the RLlib path's checkpoints."""
_CHECKPOINT_MODEL = re.compile(r"model_(\d+)\.zip")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (message names the files)."""


class OtherBackendError(CheckpointError):
    """The run directory's checkpoint was written by the other training backend."""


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
    """Write the model and the VecNormalize statistics, each atomically, then the policy as
    data beside them (:mod:`kilo_env.training.policy_data`: what ``ppo:DIR`` loads)."""
    from kilo_env.training.policy_data import write_policy_data

    with atomic_path(model_path) as tmp:
        model.save(tmp)
    if normalize is not None:
        save_normalize(normalize, normalize_path)
    write_policy_data(model, normalize, model_path)


def save_normalize(normalize: VecNormalize, path: Path) -> None:
    """The VecNormalize object without its wrapped env (what ``VecNormalize.load`` reads)."""
    with atomic_write(path, "wb") as fh:
        pickle.dump(normalize, fh)


def load_normalize_stats(path: Path) -> VecNormalize:
    """The pickled VecNormalize (no env attached): ``obs_rms``, ``ret_rms``, clip values;
    ValueError naming ``path`` if it is not one."""
    try:
        with open(path, "rb") as fh:
            stats = pickle.load(fh)
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist") from None
    except ImportError as err:
        if missing_module(err) is not None:  # stable-baselines3 / torch not installed
            raise
        raise ValueError(f"{path} is not a VecNormalize pickle of stable-baselines3 "
                         f"({type(err).__name__}: {err})") from None
    except Exception as err:  # unpickling runs arbitrary code paths: any error means corrupt
        raise ValueError(f"{path} is not a VecNormalize pickle of stable-baselines3 "
                         f"({type(err).__name__}: {err})") from None
    if not all(hasattr(stats, a) for a in ("obs_rms", "ret_rms", "norm_obs", "clip_obs")):
        raise ValueError(f"{path} is not a VecNormalize pickle of stable-baselines3 (it holds "
                         f"a {type(stats).__name__})")
    return stats


def load_model(path: Path, env: Any = None) -> PPO:
    """``PPO.load(path)`` on the CPU; ValueError naming ``path`` if it is not an SB3 PPO
    model (SB3 itself raises AssertionError, KeyError, ... for a foreign zip)."""
    from stable_baselines3 import PPO

    if not Path(path).is_file():
        raise ValueError(f"{path} does not exist")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not a stable-baselines3 model (not a zip file)")
    try:
        return PPO.load(path, env=env, device="cpu")
    except Exception as err:
        raise ValueError(f"{path} is not a stable-baselines3 PPO model "
                         f"({type(err).__name__}: {err})") from None


def write_checkpoint(run_dir: Path, model: PPO, normalize: VecNormalize | None, stage: int,
                     wall_time_s: float, keep: int | None = KEEP_CHECKPOINTS) -> CheckpointState:
    """A numbered checkpoint, then ``latest.json`` pointing at it; all but the ``keep``
    newest are pruned (None: none is)."""
    ckpt = run_dir / CHECKPOINT_DIR
    steps = int(model.num_timesteps)
    state = CheckpointState(steps, stage, f"model_{steps:010d}.zip",
                            f"vecnormalize_{steps:010d}.pkl", float(wall_time_s))
    with unguarded():  # the run's own folder of checkpoints: a damaged one is replaced
        save_model(model, normalize, ckpt / state.model, ckpt / state.vecnormalize)
        write_json(ckpt / LATEST_FILE, asdict(state))
    if keep is not None:
        _prune(ckpt, {state.model, state.vecnormalize}, keep)
    return state


def _intact(ckpt: Path, model: str, vecnormalize: str) -> list[Path]:
    """The files of a checkpoint that are missing or not what they should be."""
    bad = []
    if not (ckpt / model).is_file() or not zipfile.is_zipfile(ckpt / model):
        bad.append(ckpt / model)
    norm = ckpt / vecnormalize
    if not norm.is_file() or norm.stat().st_size == 0:
        bad.append(norm)
    return bad


def read_checkpoint(run_dir: Path) -> CheckpointState | None:
    """The checkpoint ``latest.json`` of ``run_dir`` names, or None if there is none;
    :class:`CheckpointError` naming the files if it is unreadable, of the RLlib backend, or
    names files that are missing or damaged."""
    ckpt = Path(run_dir) / CHECKPOINT_DIR
    path = ckpt / LATEST_FILE
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"{path} is unreadable ({err})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path} is not a checkpoint record: {data!r}")
    if data.get("backend", "sb3") != "sb3":
        raise OtherBackendError(f"{path} is a checkpoint of --backend {data['backend']}; resume "
                              f"it with --backend {data['backend']}")
    names = [f.name for f in dataclasses.fields(CheckpointState)]
    missing = [n for n in names if n not in data]
    if missing:
        raise CheckpointError(f"{path} lacks {missing}")
    try:
        state = CheckpointState(int(data["num_timesteps"]), int(data["stage"]),
                                str(data["model"]), str(data["vecnormalize"]),
                                float(data["wall_time_s"]))
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{path} holds a bad value ({err})") from None
    bad = _intact(ckpt, state.model, state.vecnormalize)
    if bad:
        raise CheckpointError(f"{path} names {' and '.join(map(str, bad))}, which "
                              f"{'is' if len(bad) == 1 else 'are'} missing or damaged")
    return state


def intact_checkpoints(run_dir: Path) -> list[tuple[int, str, str]]:
    """``(steps, model, vecnormalize)`` of every numbered checkpoint whose two files are
    present and look complete, newest first."""
    ckpt = Path(run_dir) / CHECKPOINT_DIR
    found = []
    for path in ckpt.glob("model_*.zip"):
        match = _CHECKPOINT_MODEL.fullmatch(path.name)
        if match is None:
            continue
        norm = f"vecnormalize_{match.group(1)}.pkl"
        if not _intact(ckpt, path.name, norm):
            found.append((int(match.group(1)), path.name, norm))
    return sorted(found, reverse=True)


def resume_checkpoint(run_dir: Path, stage_bounds: Sequence[int]) -> CheckpointState | None:
    """The checkpoint to resume from: the one ``latest.json`` names, or, when that is
    missing, unreadable or names missing / damaged files, the newest intact numbered
    checkpoint (saying so on stderr); None if there is none at all. CheckpointError naming
    the files when latest.json is broken and no intact checkpoint is left."""
    ckpt = Path(run_dir) / CHECKPOINT_DIR
    problem = None
    try:
        state = read_checkpoint(run_dir)
    except OtherBackendError:
        raise
    except CheckpointError as err:
        state, problem = None, str(err)
    if state is not None:
        return state
    found = intact_checkpoints(run_dir)
    if not found:
        if problem is not None:
            raise CheckpointError(f"{problem}; no other intact checkpoint in {ckpt} to resume "
                                  "from")
        return None
    steps, model, norm = found[0]
    stage = next((k for k, end in enumerate(stage_bounds) if steps < end),
                 len(stage_bounds) - 1)
    notice(f"{problem or f'{ckpt / LATEST_FILE} does not exist'}; resuming from the newest "
           f"intact checkpoint {ckpt / model} ({steps:,} agent-steps) instead")
    return CheckpointState(steps, stage, model, norm, 0.0)


def existing_checkpoints(run_dir: Path) -> list[Path]:
    """``latest.json`` and the numbered checkpoint models of ``run_dir``, if any."""
    ckpt = Path(run_dir) / CHECKPOINT_DIR
    return sorted([*ckpt.glob(LATEST_FILE), *ckpt.glob("model_*.zip")])


def remove_stale_temp_files(run_dir: Path) -> list[Path]:
    """Delete the temporary files (and RLlib's temporary checkpoint folders) that a run killed
    during a write left in ``run_dir`` and ``run_dir/checkpoints``; only names of our own
    atomic writes (:data:`TEMP_FILE`, :data:`TEMP_DIR`) are touched. Call it while holding
    :func:`run_lock`. Returns what was removed."""
    removed = []
    for folder in (Path(run_dir), Path(run_dir) / CHECKPOINT_DIR):
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            if path.is_file() and not path.is_symlink() and TEMP_FILE.fullmatch(path.name):
                path.unlink(missing_ok=True)
                removed.append(path)
            elif path.is_dir() and not path.is_symlink() and TEMP_DIR.fullmatch(path.name):
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path)
    return sorted(removed)


@contextlib.contextmanager
def run_lock(run_dir: Path) -> Iterator[None]:
    """Hold ``run_dir/.lock`` (an flock, released by the kernel even on ``kill -9``) while
    training in ``run_dir``; ValueError if another process holds it."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    path = Path(run_dir) / LOCK_FILE
    fh = open(path, "a")  # noqa: SIM115 - held for the whole block
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(f"another training run is using {run_dir} ({path} is locked); "
                             "wait for it to end or choose another --out") from None
        yield
    finally:
        fh.close()  # closing releases the lock


def _prune(ckpt: Path, keep: set[str], n: int) -> None:
    for pattern in ("model_*.zip", "vecnormalize_*.pkl"):
        files = sorted(ckpt.glob(pattern))
        for old in files[:-n]:
            if old.name not in keep:
                old.unlink(missing_ok=True)


def read_json(path: Path) -> dict[str, Any] | None:
    """A JSON object from ``path``, or None if it is missing or not one."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def write_json(path: Path, data: dict[str, Any]) -> None:
    """``data`` as JSON, atomically."""
    with atomic_write(path) as fh:
        json.dump(data, fh, indent=2)
        fh.write("\n")


def copy_atomic(source: Path, target: Path) -> None:
    """Copy ``source`` onto ``target`` atomically (temporary file, then rename)."""
    with atomic_path(target) as tmp:
        shutil.copyfile(source, tmp)


__all__ = ["CHECKPOINT_DIR", "CONFIG_FILE", "LATEST_FILE", "LOCK_FILE", "MODEL_FILE",
           "NORMALIZE_FILE", "SUMMARY_FILE", "CheckpointError", "CheckpointState",
           "OtherBackendError",
           "copy_atomic", "existing_checkpoints", "intact_checkpoints", "load_model",
           "load_normalize_stats", "read_checkpoint", "read_json", "remove_stale_temp_files",
           "resume_checkpoint", "run_lock", "save_model", "save_normalize", "write_checkpoint",
           "write_json"]
