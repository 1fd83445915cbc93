"""Shared-policy PPO on Kilobot swarms: one MLP acts for every robot of every swarm.

The loop, CleanRL-style in plain sight:

1. fix the seeds and torch's thread count; save ``DIR/config.json``;
2. for every curriculum stage (swarm size, episode length) build its env
   (:func:`~kilo_env.training.envs.make_stage_env`, VecNormalize statistics carried over) and
   let SB3's
   PPO learn until the stage's share of the agent-steps is done;
3. checkpoint every ``checkpoint_every`` agent-steps, at the end of every stage and on
   Ctrl-C / SIGTERM; ``resume=True`` continues from the newest checkpoint;
4. write ``DIR/model.zip``, ``DIR/vecnormalize.pkl`` and ``DIR/train.json`` (one unit,
   :func:`~kilo_env.atomic.atomic_unit`; ``train.json`` last: it marks the final model
   complete).

Faults: the process holds ``DIR/.lock`` (a second run in the same directory is refused);
temporary files of writes a kill interrupted are removed at the next start; a fresh run
refuses a directory with checkpoints (use ``resume``); ``resume`` falls back to the newest
intact checkpoint when ``latest.json`` is broken, refuses (:class:`NothingToDo`) when the
checkpoint already reaches ``total_steps``, and writes the final model from the checkpoint
when a kill came between the last checkpoint and the final files; NaN / inf in the policy
raise :class:`TrainingDiverged` with the last checkpoint kept.

Determinism: the same config and seed give the same weights (SB3 seeds python, numpy, torch and
the env; torch runs with a fixed number of threads; every stage's env is seeded from the run
seed and the stage). A resumed run is not bit-identical to an uninterrupted one: its swarms
restart their episodes at the checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import signal
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecNormalize

from kilo_env.atomic import adopt, atomic_unit, recover_units
from kilo_env.training.callbacks import (
    CheckpointCallback,
    EpisodeMetricsCallback,
    ProgressBarCallback,
)
from kilo_env.training.checkpoint import (
    CHECKPOINT_DIR,
    CONFIG_FILE,
    KEEP_CHECKPOINTS,
    MODEL_FILE,
    NORMALIZE_FILE,
    SUMMARY_FILE,
    CheckpointState,
    copy_atomic,
    existing_checkpoints,
    load_model,
    load_normalize_stats,
    read_json,
    remove_stale_temp_files,
    resume_checkpoint,
    run_lock,
    save_model,
    write_checkpoint,
    write_json,
)
from kilo_env.training.common import WallClock, notice
from kilo_env.training.config import Stage, TrainConfig, check_resume_config
from kilo_env.training.envs import make_stage_env
from kilo_env.training.policy_data import copy_policy_data, data_paths
from kilo_env.trust import TRUST_ENV, trust_pickle_enabled


class TrainingInterrupted(Exception):
    """Raised by :func:`train` after it checkpointed an interrupted run (``state``), or when it
    was interrupted before any PPO step (``state`` None: nothing was saved)."""

    def __init__(self, state: CheckpointState | None):
        if state is None:
            msg = ("interrupted before the first PPO step of this session (set-up or warm "
                   "start); nothing new to save")
        else:
            msg = f"interrupted at {state.num_timesteps} agent-steps; checkpoint written"
        super().__init__(msg)
        self.state = state


class NothingToDo(ValueError):
    """``resume`` of a run whose checkpoint already reaches ``total_steps``."""


class TrainingDiverged(ValueError):
    """PPO's parameters or action distributions became NaN / inf (no checkpoint of them is
    written; the previous one stays the newest)."""


def _finite(model: PPO) -> bool:
    """Are all of the policy's parameters finite?"""
    return all(bool(torch.isfinite(p).all()) for p in model.policy.parameters())


RESUME_STREAM = 1_000_000
"""Seed stream of the torch/numpy generators of a resumed run."""
IMITATION_STREAM = 2_000_000
"""Seed stream of the warm start's teacher episodes."""
IMITATION_FILE = "imitation.json"


def run_files(run_dir: Path) -> list[Path]:
    """The top-level files a run writes in ``run_dir`` (checkpoints aside)."""
    from kilo_env.training.select import SELECT_FILE

    model = run_dir / MODEL_FILE
    names = (NORMALIZE_FILE, CONFIG_FILE, SUMMARY_FILE, IMITATION_FILE, SELECT_FILE)
    return [model, *data_paths(model), *(run_dir / n for n in names)]
"""What the warm start did (settings, samples, action accuracy and losses per epoch)."""


def _keep(config: TrainConfig) -> int | None:
    """Checkpoints to keep: all of them when the run selects one at the end."""
    return None if config.select_episodes else KEEP_CHECKPOINTS


def _saver(run_dir: Path, model: PPO, env: VecNormalize, stage: int,
           clock: WallClock, keep: int | None) -> Callable[[], None]:
    def save() -> None:
        write_checkpoint(run_dir, model, env, stage, clock.elapsed(), keep)

    return save


def stage_seed(seed: int, stage: int, start_step: int) -> int:
    """The env seed of a stage that starts at agent-step ``start_step``."""
    return int(np.random.SeedSequence([seed, stage, start_step]).generate_state(1)[0])


def build_model(config: TrainConfig, env: VecNormalize, tensorboard: bool = True) -> PPO:
    p = config.ppo
    return PPO(
        "MlpPolicy",
        env,
        learning_rate=p.learning_rate,
        n_steps=p.n_steps,
        batch_size=p.batch_size,
        n_epochs=p.n_epochs,
        gamma=p.gamma,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_range,
        ent_coef=p.ent_coef,
        vf_coef=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        target_kl=p.target_kl,
        policy_kwargs={"net_arch": list(p.net_arch)},
        seed=config.seed,
        device="cpu",
        verbose=0,
    )


class StopRequest(BaseCallback):
    """Ends ``learn()`` cleanly at the next env step after SIGINT (Ctrl-C) or SIGTERM
    (``kill``) arrived; a second SIGINT interrupts at once.

    The handlers only set a flag: raising KeyboardInterrupt from a handler could surface in
    the middle of a compiled kernel (numba turns it into a SystemError) or a file write.
    """

    def __init__(self) -> None:
        super().__init__()
        self.requested = False
        self.rollout_start: int | None = None

    def handle(self, signum: int, frame: Any) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True

    def _on_rollout_start(self) -> None:
        self.rollout_start = int(self.model.num_timesteps)

    def _on_step(self) -> bool:
        return not self.requested

    def discard_partial_rollout(self, model: PPO) -> None:
        """An interrupted rollout is never trained on: count only the steps the weights
        learned from, so a resumed run ends where an uninterrupted one does."""
        if self.rollout_start is not None:
            model.num_timesteps = self.rollout_start


def planned_steps(config: TrainConfig, start: int = 0) -> int:
    """The agent-step count a run from ``start`` ends at: SB3 trains whole rollouts
    (``n_slots * ppo.n_steps`` agent-steps), so every stage ends at the first rollout
    boundary at or past its share of ``total_steps``."""
    rollout = config.n_slots * config.ppo.n_steps
    pos = start
    for end in config.stage_bounds():
        if pos < end:
            pos += -(-(end - pos) // rollout) * rollout
    return pos


@contextlib.contextmanager
def _stop_on_signals(stop: StopRequest) -> Iterator[None]:
    previous = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, stop.handle)
    except ValueError:  # not the main thread: no handlers, Ctrl-C raises as usual
        pass
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def train(config: TrainConfig, out_dir: str | Path, resume: bool = False,
          progress: bool = True, tensorboard: bool = True,
          callbacks: Sequence[BaseCallback] = ()) -> Path:
    """Train, or with ``resume`` continue, the run in ``out_dir``; returns the path of the
    final model, which it has written.

    ``resume``: the config must equal the saved ``DIR/config.json`` except for
    ``total_steps`` (a run may be extended or shortened); it continues from the checkpoint
    ``checkpoints/latest.json`` names (or, if that is broken, the newest intact one, saying
    so). A resume whose checkpoint already reaches ``total_steps`` raises
    :class:`NothingToDo` (a ValueError), unless the run reached its own ``total_steps`` but
    was killed before it wrote the final model: then the final model is written from that
    checkpoint. A fresh run (no ``resume``) refuses a directory that holds checkpoints.
    Temporary files left by a run killed during a write are removed first. ``callbacks``:
    extra SB3 callbacks, run after the built-in ones in every stage. Raises
    :class:`TrainingInterrupted` after checkpointing on Ctrl-C or SIGTERM (see
    :class:`StopRequest`) or a KeyboardInterrupt. ValueError / TypeError for a bad config.
    """
    config.validate()  # again: a field may have been changed since construction
    run_dir = Path(out_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_lock(run_dir):
        recover_units(run_dir)  # first: a unit's journaled temporary files are not stale
        for path in remove_stale_temp_files(run_dir):
            notice(f"removed {path} (left by a run killed while writing it)")
        state = None
        if resume:
            saved = check_resume_config(config, run_dir, CONFIG_FILE)
            adopt(run_files(run_dir))  # its own run, perhaps from before the record existed
            state = resume_checkpoint(run_dir, config.stage_bounds())
            if state is None:
                notice(f"no checkpoint in {run_dir / CHECKPOINT_DIR}; starting from step 0")
            elif state.num_timesteps >= config.total_steps:
                return _already_done(config, saved, run_dir, state)
        else:
            found = existing_checkpoints(run_dir)
            if found:
                raise ValueError(f"{run_dir} already holds checkpoints of a run ({found[-1]}): "
                                 "continue it with --resume (resume=True), or choose another "
                                 "--out")
        config.save(run_dir / CONFIG_FILE)
        return _run(config, run_dir, state, progress, tensorboard, callbacks)


def _already_done(config: TrainConfig, saved: TrainConfig, run_dir: Path,
                  state: CheckpointState) -> Path:
    """A resume whose checkpoint reaches ``total_steps``: write the final model from it if the
    run reached its own target but has no final model of that checkpoint (killed before it
    was written), else :class:`NothingToDo`."""
    ckpt = run_dir / CHECKPOINT_DIR
    steps = state.num_timesteps
    final = run_dir / MODEL_FILE
    summary = read_json(run_dir / SUMMARY_FILE) or {}
    if final.is_file() and summary.get("num_timesteps") == steps:
        raise NothingToDo(
            f"the run in {run_dir} is finished: it is at {steps:,} agent-steps, already >= "
            f"total_steps {config.total_steps:,}; nothing to do (its model is {final}; pass a "
            f"--total-steps above {steps:,} to train on)")
    if config.total_steps != saved.total_steps:
        raise NothingToDo(
            f"checkpoint {ckpt / state.model} is at {steps:,} agent-steps, already >= "
            f"total_steps {config.total_steps:,}; nothing to do (pass a --total-steps above "
            f"{steps:,} to train on, or none to finish the run at its "
            f"{saved.total_steps:,})")
    with atomic_unit():  # the final files as one unit, train.json last
        copy_atomic(ckpt / state.model, final)
        copy_atomic(ckpt / state.vecnormalize, run_dir / NORMALIZE_FILE)
        if data_paths(ckpt / state.model)[0].is_file():
            copy_policy_data(ckpt / state.model, final)
        summary = {
            "num_timesteps": int(steps),
            "wall_time_s": float(state.wall_time_s),
            "stage_bounds": config.stage_bounds(),
            "torch_threads": config.torch_threads,
            "final_from_checkpoint": state.model,
        }
        if config.select_episodes:  # the kill may have come during the selection
            summary["selection"] = _select(config, run_dir, progress=False)
        write_json(run_dir / SUMMARY_FILE, summary)
    notice(f"checkpoint {ckpt / state.model} already reaches total_steps "
           f"{config.total_steps:,} ({steps:,} agent-steps); wrote the final model from it")
    return final


def _run(config: TrainConfig, run_dir: Path, state: CheckpointState | None, progress: bool,
         tensorboard: bool, callbacks: Sequence[BaseCallback]) -> Path:
    """The training loop of :func:`train` (lock held, config saved)."""
    torch.set_num_threads(config.torch_threads)
    set_random_seed(config.seed)
    clock = WallClock(state.wall_time_s if state else 0.0)
    start = state.num_timesteps if state else 0
    planned = planned_steps(config, start)
    if planned != config.total_steps:
        notice(f"total_steps {config.total_steps:,} is not a whole number of rollouts "
               f"({config.n_slots} slots x {config.ppo.n_steps} steps = "
               f"{config.n_slots * config.ppo.n_steps:,} agent-steps): this run trains to "
               f"{planned:,}")
    bounds = config.stage_bounds()
    model: PPO | None = None
    env: VecNormalize | None = None
    logger: Logger | None = None
    stage = 0
    stepped = False  # has PPO taken a step in this session (else nothing new to save)
    stop = StopRequest()
    try:
        with _stop_on_signals(stop):
            try:
                for stage, end in enumerate(bounds):
                    done = model.num_timesteps if model is not None else start
                    if done >= end:
                        continue
                    previous = env
                    env = make_stage_env(config, stage, stage_seed(config.seed, stage, done),
                                         previous)
                    if previous is not None:
                        previous.close()
                    if model is None:
                        model = _new_or_resumed(config, env, state, run_dir)
                        if state is None and config.warm_start_settings() is not None:
                            _warm_start(config, model, env, run_dir, progress, stop)
                            if config.select_episodes:  # the imitation is a candidate too
                                write_checkpoint(run_dir, model, env, stage,
                                                 clock.elapsed(), None)
                    else:
                        model.set_env(env)
                    if stop.requested:
                        raise KeyboardInterrupt
                    if logger is None:
                        logger = _logger(run_dir, tensorboard, start)
                    model.set_logger(logger)
                    metrics = EpisodeMetricsCallback(stage)
                    stage_callbacks = CallbackList([
                        metrics,
                        ProgressBarCallback(config.total_steps, metrics, progress),
                        CheckpointCallback(config.checkpoint_every,
                                           _saver(run_dir, model, env, stage, clock,
                                                  _keep(config))),
                        *callbacks,
                        stop,
                    ])
                    stepped = True
                    try:
                        model.learn(end - model.num_timesteps, callback=stage_callbacks,
                                    reset_num_timesteps=False)
                    except (ValueError, RuntimeError) as err:  # torch raises either
                        text = str(err)
                        non_finite = ("invalid values" in text
                                      or re.search(r"\b(inf|nan)\b", text) is not None)
                        if _finite(model) and not non_finite:
                            raise
                        raise TrainingDiverged(
                            f"training diverged at {model.num_timesteps:,} agent-steps: the "
                            "policy's parameters or outputs are not finite (NaN / inf); the "
                            f"last checkpoint in {run_dir / CHECKPOINT_DIR} is kept; lower "
                            "ppo.learning_rate or ppo.max_grad_norm in a new run (a resume "
                            "keeps the config)") from err
                    if stop.requested:
                        raise KeyboardInterrupt
                    write_checkpoint(run_dir, model, env, stage, clock.elapsed(),
                                     _keep(config))
            except KeyboardInterrupt:
                if model is None or not stepped:
                    raise TrainingInterrupted(None) from None
                stop.discard_partial_rollout(model)
                state = write_checkpoint(run_dir, model, env, stage, clock.elapsed(),
                                         _keep(config))
                raise TrainingInterrupted(state) from None
        if model is None:  # pragma: no cover - train() returns before when nothing is left
            raise NothingToDo(f"nothing to train in {run_dir}")
        # the final files as one unit; train.json last: it marks the final model complete
        with atomic_unit():
            save_model(model, env, run_dir / MODEL_FILE, run_dir / NORMALIZE_FILE)
            summary = {
                "num_timesteps": int(model.num_timesteps),
                "wall_time_s": clock.elapsed(),
                "stage_bounds": bounds,
                "torch_threads": config.torch_threads,
            }
            if config.select_episodes:
                summary["selection"] = _select(config, run_dir, progress)
                summary["wall_time_s"] = clock.elapsed()
            write_json(run_dir / SUMMARY_FILE, summary)
    finally:
        if env is not None:
            env.close()
        if logger is not None:
            logger.close()
    return run_dir / MODEL_FILE


def _select(config: TrainConfig, run_dir: Path, progress: bool) -> dict[str, Any]:
    """Checkpoint selection (:mod:`kilo_env.training.select`); writes ``DIR/selection.json``
    and returns it."""
    from kilo_env.training.select import SELECT_FILE, select_checkpoint

    report = select_checkpoint(run_dir, config.select_episodes, config.select_max_cycles,
                               progress=progress)
    write_json(run_dir / SELECT_FILE, report)
    return report


def _warm_start(config: TrainConfig, model: PPO, env: VecNormalize, run_dir: Path,
                progress: bool, stop: StopRequest | None = None) -> None:
    """Imitate the teacher (``config.warm_start``) on full-length episodes of the run's env,
    then hand the normalisation statistics to the first stage's ``env``; writes
    ``DIR/imitation.json``."""
    from kilo_env.training.imitation import warm_start

    ws = config.warm_start_settings()
    assert ws is not None
    teacher_cfg = dataclasses.replace(
        config, curriculum=[Stage(n_robots=ws["n_robots"], max_cycles=ws["max_cycles"])],
        warm_start={})
    teacher_env = make_stage_env(teacher_cfg, 0, stage_seed(config.seed, IMITATION_STREAM, 0))
    result = warm_start(model, teacher_env, teacher=ws["teacher"], rounds=ws["rounds"],
                        epochs=ws["epochs"], learning_rate=ws["learning_rate"],
                        seed=config.seed, progress=progress,
                        should_stop=(lambda: stop.requested) if stop is not None else None,
                        dagger_rounds=ws["dagger_rounds"], dagger_epochs=ws["dagger_epochs"],
                        sampling=config.deploy_sampling,
                        teacher_kwargs=ws["teacher_kwargs"])
    env.obs_rms = teacher_env.obs_rms.copy()
    env.ret_rms = teacher_env.ret_rms.copy()
    teacher_env.close()
    write_json(run_dir / IMITATION_FILE, {**ws, **result.to_dict()})


def _logger(run_dir: Path, tensorboard: bool, start: int) -> Logger:
    """TensorBoard events and ``progress.csv`` in ``DIR/tb``; a resumed run keeps the earlier
    CSV as ``progress_<steps>.csv``."""
    if not tensorboard:
        return configure(None, [])
    tb = run_dir / "tb"
    csv = tb / "progress.csv"
    if start and csv.exists():
        os.replace(csv, tb / f"progress_{start:010d}.csv")
    return configure(str(tb), ["tensorboard", "csv"])


def _new_or_resumed(config: TrainConfig, env: VecNormalize, state: CheckpointState | None,
                    run_dir: Path) -> PPO:
    if state is None:
        return build_model(config, env)
    ckpt = run_dir / CHECKPOINT_DIR
    if not trust_pickle_enabled():
        raise ValueError(
            f"resuming loads {ckpt / state.model} and {ckpt / state.vecnormalize}, which are "
            "pickles (SB3's optimiser state has no data-only form): unpickling runs any code "
            "their author put in them; for a run of your own pass --trust-pickle "
            f"({TRUST_ENV}=1)")
    stats = load_normalize_stats(ckpt / state.vecnormalize)
    env.obs_rms, env.ret_rms = stats.obs_rms, stats.ret_rms
    model = load_model(ckpt / state.model, env=env)
    set_random_seed(stage_seed(config.seed, RESUME_STREAM, state.num_timesteps))
    return model
