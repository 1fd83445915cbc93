"""Shared-policy PPO with Ray RLlib (``kilo-env train --backend rllib``): the same run as
:mod:`kilo_env.training.train` (SB3), on RLlib's distributed sampling.

The same :class:`~kilo_env.training.config.TrainConfig` describes the run: env keywords, curriculum
(swarm size and episode length per stage), PPO settings, clock mode, reward scaling and
shared reward terms, observation / return normalisation, checkpoint interval, seed. What
RLlib does with it:

- **env**: every RLlib env is a :class:`kilo_env.training.rllib_env.KiloRLlibEnv`, a
  ``ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv`` around
  :class:`kilo_env.training.rllib_env.TrainingView` (the kilo_env ParallelEnv with the SB3 path's
  observation transform, reward scale and shared terms, see
  :class:`~kilo_env.training.envs.PolicyView`). Every robot maps to one RLModule, ``"shared"``; an
  env
  runner steps ``n_slots // n_robots`` swarms (of the last stage) as a vector env, batches
  count agent-steps, so a rollout is ``n_slots * ppo.n_steps`` samples as in the SB3 path,
  and a stage switch rebuilds the envs.
- **normalisation**: observations by :class:`kilo_env.training.rllib_env.SharedObsFilter` (RLlib's
  MeanStdFilter with one running mean/std for all robots, kept in every checkpoint and
  applied by :class:`kilo_env.training.rllib_policy.RLlibPolicy`); returns by a running estimate per
  env, as VecNormalize does (training only).
- **PPO**: ``ppo.*`` map to RLlib's names (lr, gamma, lambda, clip, entropy and value
  coefficients, global-norm gradient clipping, minibatch size, epochs, an MLP of
  ``net_arch`` with tanh, separate value net, no KL penalty, no value clipping);
  ``target_kl`` is not used.

Run directory (as the SB3 path, with RLlib checkpoints in place of ``model.zip``)::

    DIR/config.json                   the TrainConfig
    DIR/rllib/                        the final RLlib checkpoint (Algorithm.save_to_path),
                                      with its policy as data (policy.json / policy.npz,
                                      kilo_env.training.rllib_policy_data), as every
                                      checkpoint
    DIR/train.json                    backend, steps, wall time, stage bounds
    DIR/checkpoints/latest.json       the newest complete checkpoint (written last)
    DIR/checkpoints/rllib_<steps>/    numbered checkpoints (the last 3 kept)
    DIR/tb/                           TensorBoard events and progress.csv (SB3's logger): the
                                      episode/*, reward_terms/*, curriculum/stage keys of the
                                      SB3 path plus train/*, time/*

A run on a Ray cluster: ``--address HEAD:6379 --env-runners N`` (docs/SCALING.md). RLlib
training is not bit-reproducible (sampling is asynchronous across env runners).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.training.common import TRAINING_EXTRA
from kilo_env.training.config import TrainConfig, save_for_run

ENV_NAME = "kilo_env_rllib"
MODULE_ID = "shared"
FINAL_DIR = "rllib"
CHECKPOINT_PREFIX = "rllib_"
KEEP_CHECKPOINTS = 3

__all__ = ["TrainingInterruptedRLlib", "build_algorithm_config", "train_rllib"]


# --------------------------------------------------------------------------------- config
def build_algorithm_config(config: TrainConfig, env_runners: int = 0, stage: int = 0):
    """The RLlib ``PPOConfig`` of a run (see the module docstring for the mapping)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    from kilo_env.training.rllib_env import EpisodeMetrics, KiloRLlibEnv, obs_filter_connector

    register_env(ENV_NAME, KiloRLlibEnv)
    p = config.ppo
    last = config.curriculum[-1]
    batch = config.n_slots * p.n_steps
    algo = (
        PPOConfig()
        .environment(ENV_NAME, env_config={"train_config": config.to_dict(), "stage": stage},
                     disable_env_checking=True)
        .env_runners(num_env_runners=int(env_runners),
                     num_envs_per_env_runner=max(1, config.n_slots // last.n_robots),
                     env_to_module_connector=(obs_filter_connector if config.norm_obs
                                              else None),
                     rollout_fragment_length="auto")
        .multi_agent(policies={MODULE_ID}, policy_mapping_fn=_map_to_shared,
                     count_steps_by="agent_steps")
        .training(lr=p.learning_rate, gamma=p.gamma, lambda_=p.gae_lambda,
                  clip_param=p.clip_range, entropy_coeff=p.ent_coef, vf_loss_coeff=p.vf_coef,
                  grad_clip=p.max_grad_norm, grad_clip_by="global_norm",
                  train_batch_size_per_learner=batch, minibatch_size=min(p.batch_size, batch),
                  num_epochs=p.n_epochs, use_kl_loss=False, vf_clip_param=float("inf"))
        .rl_module(model_config={"fcnet_hiddens": list(p.net_arch),
                                 "fcnet_activation": "tanh", "vf_share_layers": False})
        .callbacks(EpisodeMetrics)
        .debugging(seed=config.seed)
        .reporting(metrics_num_episodes_for_smoothing=1)
    )
    return algo


def _map_to_shared(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    return MODULE_ID


def _set_stage(algo: Any, config: TrainConfig, stage: int) -> None:
    """Rebuild every env runner's envs for curriculum stage ``stage``."""

    def switch(runner: Any) -> None:
        runner.config.env_config["stage"] = stage
        runner.make_env()

    algo.env_runner_group.foreach_env_runner(switch, local_env_runner=True)


# ------------------------------------------------------------------------------ training
class TrainingInterruptedRLlib(Exception):
    """Raised by :func:`train_rllib` after checkpointing an interrupted run."""

    def __init__(self, steps: int):
        super().__init__(f"interrupted at {steps} agent-steps; checkpoint written")
        self.steps = steps


@contextlib.contextmanager
def _stop_flag() -> Iterator[dict[str, bool]]:
    flag = {"stop": False}

    def handle(signum: int, frame: Any) -> None:
        if flag["stop"] and signum == signal.SIGINT:
            raise KeyboardInterrupt
        flag["stop"] = True

    previous = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handle)
    except ValueError:  # not the main thread
        pass
    try:
        yield flag
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _iteration_steps(result: dict[str, Any]) -> int:
    """Agent-steps (samples of the shared module) sampled in one training iteration."""
    sampled = result.get("env_runners", {}).get("num_module_steps_sampled", {})
    if isinstance(sampled, dict) and MODULE_ID in sampled:
        return int(sampled[MODULE_ID])
    raise RuntimeError("RLlib reported no sampled steps of the shared module")


def _save(algo: Any, config: TrainConfig, target: Path) -> None:
    """``algo``'s checkpoint with its data-only policy
    (:func:`kilo_env.training.rllib_policy_data.write_rllib_policy_data`) as the folder
    ``target``: both written into a temporary folder beside it, which then replaces it."""
    from kilo_env.training.rllib_policy_data import write_rllib_policy_data

    tmp = target.parent / f".{target.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    algo.save_to_path(str(tmp.resolve()))
    write_rllib_policy_data(tmp, config, MODULE_ID)
    shutil.rmtree(target, ignore_errors=True)
    tmp.rename(target)


def _write_checkpoint(run_dir: Path, algo: Any, config: TrainConfig, steps: int, stage: int,
                      wall: float) -> Path:
    from kilo_env.training.checkpoint import CHECKPOINT_DIR, LATEST_FILE, write_json

    ckpt = run_dir / CHECKPOINT_DIR
    name = f"{CHECKPOINT_PREFIX}{steps:010d}"
    if not (ckpt / name).is_dir():  # the same steps: the same state, already saved whole
        _save(algo, config, ckpt / name)
    write_json(ckpt / LATEST_FILE, {"num_timesteps": int(steps), "stage": int(stage),
                                    "model": name, "vecnormalize": "",
                                    "wall_time_s": float(wall), "backend": "rllib"})
    old = sorted(p for p in ckpt.glob(f"{CHECKPOINT_PREFIX}*") if p.is_dir())
    for path in old[:-KEEP_CHECKPOINTS]:
        if path.name != name:
            shutil.rmtree(path, ignore_errors=True)
    return ckpt / name


def _read_latest(run_dir: Path) -> dict[str, Any] | None:
    from kilo_env.training.checkpoint import CHECKPOINT_DIR, LATEST_FILE

    path = run_dir / CHECKPOINT_DIR / LATEST_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{path} is unreadable ({err})") from None
    if not isinstance(data, dict) or data.get("backend") != "rllib":
        raise ValueError(f"{path} is not a checkpoint of --backend rllib (resume a run of the "
                         "default backend without --backend rllib)")
    folder = run_dir / CHECKPOINT_DIR / str(data.get("model", ""))
    if not data.get("model") or not folder.is_dir():
        raise ValueError(f"{path} names {folder}, which does not exist")
    return data


def _log(logger: Any, result: dict[str, Any], steps: int, stage: int, iteration: int,
         wall: float) -> dict[str, float]:
    """Record one iteration with SB3's logger (TensorBoard + progress.csv, as the SB3
    path); returns the episode metrics for the progress bar."""
    runners = result.get("env_runners", {})
    learner = result.get("learners", {}).get(MODULE_ID, {})
    logger.record("curriculum/stage", stage)
    latest = {}
    for key, value in runners.items():
        if key.startswith(("episode/", "reward_terms/")) and np.isscalar(value):
            logger.record(key, float(value))
            latest[key] = float(value)
    if "episode_return_mean" in runners:
        logger.record("rollout/ep_rew_mean", float(runners["episode_return_mean"]))
    for ours, theirs in (("policy_gradient_loss", "policy_loss"), ("value_loss", "vf_loss"),
                         ("entropy_loss", "entropy"), ("approx_kl", "mean_kl_loss"),
                         ("explained_variance", "vf_explained_var"),
                         ("learning_rate", "default_optimizer_learning_rate"),
                         ("loss", "total_loss")):
        if np.isscalar(learner.get(theirs)):
            value = float(learner[theirs])
            logger.record(f"train/{ours}", -value if ours == "entropy_loss" else value)
    logger.record("time/iterations", iteration)
    logger.record("time/total_timesteps", steps)
    logger.record("time/time_elapsed", round(wall, 1))
    logger.dump(steps)
    return latest


def _init_ray(address: str | None) -> None:
    import ray

    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)


def train_rllib(config: TrainConfig, out_dir: str | Path, resume: bool = False,
                progress: bool = True, tensorboard: bool = True, env_runners: int = 0,
                address: str | None = None) -> Path:
    """Train (or with ``resume`` continue) the run in ``out_dir`` with RLlib's PPO; returns
    the final checkpoint folder ``DIR/rllib``. ``env_runners``: remote env runners (0:
    sample in this process); ``address``: a Ray cluster (default: the Ray already
    initialised in this process, or a new local one). Raises
    :class:`TrainingInterruptedRLlib` after checkpointing on Ctrl-C / SIGTERM.

    Needs Ray RLlib and torch; stable-baselines3 only for the TensorBoard / progress.csv
    logs (without it the run logs nothing, saying so). Holds ``DIR/.lock`` and removes the
    temporary checkpoint folders a killed run left, as the SB3 path does."""
    from kilo_env.training.checkpoint import remove_stale_temp_files, run_lock
    from kilo_env.training.common import notice

    config.validate()
    run_dir = Path(out_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_lock(run_dir):
        for path in remove_stale_temp_files(run_dir):
            notice(f"removed {path} (left by a run killed while writing it)")
        return _train_rllib(config, run_dir, resume, progress, tensorboard, env_runners,
                            address)


def _logger_or_none(run_dir: Path, tensorboard: bool) -> Any:
    """SB3's logger (TensorBoard + progress.csv in ``DIR/tb``) if stable-baselines3 is
    installed, else one that drops everything (saying so)."""
    from kilo_env.training.common import missing_module, notice

    try:
        from stable_baselines3.common.logger import configure
    except ImportError as err:
        if missing_module(err) is None:
            raise
        notice(f"no TensorBoard / progress.csv logs: they need stable-baselines3 "
               f"({err.name} is not installed; {TRAINING_EXTRA})")
        return _NullLogger()
    if not tensorboard:
        return configure(None, [])
    try:
        return configure(str(run_dir / "tb"), ["tensorboard", "csv"])
    except (AssertionError, ImportError):  # SB3 asserts that tensorboard is installed
        notice("tensorboard is not installed: logging progress.csv only")
        return configure(str(run_dir / "tb"), ["csv"])


class _NullLogger:
    """The part of SB3's Logger that :func:`_log` uses, doing nothing."""

    def record(self, key: str, value: Any, exclude: Any = None) -> None:
        pass

    def dump(self, step: int = 0) -> None:
        pass

    def close(self) -> None:
        pass


def _train_rllib(config: TrainConfig, run_dir: Path, resume: bool, progress: bool,
                 tensorboard: bool, env_runners: int, address: str | None) -> Path:
    import torch
    from tqdm import tqdm

    from kilo_env.training.checkpoint import CHECKPOINT_DIR, CONFIG_FILE, SUMMARY_FILE, write_json
    from kilo_env.training.common import WallClock
    from kilo_env.trust import TRUST_ENV, trust_pickle_enabled

    state = _read_latest(run_dir) if resume else None
    if state and not trust_pickle_enabled():
        raise ValueError(
            f"resuming loads {run_dir / CHECKPOINT_DIR / state['model']}, an RLlib checkpoint "
            "whose learner and optimiser states exist only as pickles: unpickling runs any "
            f"code their author put in them; for a run of your own pass --trust-pickle "
            f"({TRUST_ENV}=1)")
    save_for_run(config, run_dir, resume, CONFIG_FILE)
    torch.set_num_threads(config.torch_threads)
    _init_ray(address)
    bounds = config.stage_bounds()
    steps = int(state["num_timesteps"]) if state else 0
    stage = next((k for k, end in enumerate(bounds) if steps < end), len(bounds) - 1)
    algo = build_algorithm_config(config, env_runners, stage).build_algo()
    if state:
        algo.restore_from_path(str((run_dir / CHECKPOINT_DIR / state["model"]).resolve()))
    clock = WallClock(float(state["wall_time_s"]) if state else 0.0)
    logger = _logger_or_none(run_dir, tensorboard)
    bar = tqdm(total=config.total_steps, initial=steps, unit="step", unit_scale=True,
               desc="train (rllib)", disable=not progress, mininterval=2.0,
               dynamic_ncols=True, file=sys.stderr)
    next_ckpt = (steps // config.checkpoint_every + 1) * config.checkpoint_every
    iteration = 0
    try:
        with _stop_flag() as flag:
            try:
                for k, end in enumerate(bounds):
                    if steps >= end:
                        continue
                    if k != stage:
                        stage = k
                        _set_stage(algo, config, stage)
                    while steps < end:
                        result = algo.train()
                        iteration += 1
                        new = _iteration_steps(result)
                        bar.update(new)
                        steps += new
                        latest = _log(logger, result, steps, stage, iteration, clock.elapsed())
                        if latest:
                            bar.set_postfix(
                                E_A=f"{latest.get('episode/accuracy_error_norm', np.nan):.3f}",
                                kept=f"{latest.get('episode/kept_giant_fraction', np.nan):.2f}",
                                refresh=False)
                        if steps >= next_ckpt:
                            _write_checkpoint(run_dir, algo, config, steps, stage, clock.elapsed())
                            next_ckpt = (steps // config.checkpoint_every + 1) * \
                                config.checkpoint_every
                        if flag["stop"]:
                            raise KeyboardInterrupt
                    _write_checkpoint(run_dir, algo, config, steps, stage, clock.elapsed())
            except KeyboardInterrupt:
                _write_checkpoint(run_dir, algo, config, steps, stage, clock.elapsed())
                raise TrainingInterruptedRLlib(steps) from None
        final = run_dir / FINAL_DIR
        _save(algo, config, final)
        write_json(run_dir / SUMMARY_FILE, {
            "backend": "rllib",
            "num_timesteps": int(steps),
            "iterations": iteration,
            "wall_time_s": clock.elapsed(),
            "stage_bounds": bounds,
            "torch_threads": config.torch_threads,
            "env_runners": int(env_runners),
        })
        return final
    finally:
        bar.close()
        logger.close()
        algo.stop()
