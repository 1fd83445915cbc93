"""Shared-policy PPO (stable-baselines3) for kilo_env: one MLP acts for every robot.

Modules (none imports stable-baselines3 or torch at package import):

- :mod:`~kilo_env.training.config` -- ``TrainConfig`` (env, curriculum, PPO, run)
- :mod:`~kilo_env.training.recipe` -- the default recipe
- :mod:`~kilo_env.training.envs` -- the training env of a curriculum stage
- :mod:`~kilo_env.training.train` -- ``train()``: the loop, checkpoints, resume
- :mod:`~kilo_env.training.callbacks` -- TensorBoard metrics, progress bar, periodic checkpoints
- :mod:`~kilo_env.training.checkpoint` -- run-directory layout, atomic checkpoint files, the
  run lock, stale temporary files, resume fallback
- :mod:`~kilo_env.training.common` -- what both backends share without SB3 / torch
  (observation transform, logged metrics, wall clock, the missing-extra message)
- :mod:`~kilo_env.training.policy` -- ``PPOPolicy`` (``make_policy("ppo:PATH")``)
- :mod:`~kilo_env.training.compare` -- all policies on the same episodes
- :mod:`~kilo_env.training.protocol` -- the recipe on K seeds; mean, IQM and probability of
  improvement with stratified-bootstrap intervals (``kilo-env protocol``)
- :mod:`~kilo_env.training.supersuit_compat` -- the SuperSuit path and its repairs
- :mod:`~kilo_env.training.cli` -- ``kilo-env train`` / ``compare`` / ``protocol``
- ``kilo_env.training.rllib_*`` -- the RLlib path (separate modules)

See docs/TRAINING.md.
"""
