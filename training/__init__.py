"""Shared-policy PPO (stable-baselines3) for kilo_env: one MLP acts for every robot.

Modules (none imports stable-baselines3 or torch at package import):

- :mod:`training.config` -- :class:`~training.config.TrainConfig` (env, curriculum, PPO, run)
- :mod:`training.recipe` -- the default recipe
- :mod:`training.envs` -- the training env of a curriculum stage
- :mod:`training.train` -- :func:`~training.train.train`: the loop, checkpoints, resume
- :mod:`training.callbacks` -- TensorBoard metrics, progress bar, periodic checkpoints
- :mod:`training.checkpoint` -- run-directory layout, atomic checkpoint files
- :mod:`training.policy` -- :class:`~training.policy.PPOPolicy` (``make_policy("ppo:PATH")``)
- :mod:`training.compare` -- all policies on the same episodes
- :mod:`training.supersuit_compat` -- the SuperSuit path and its repairs
- :mod:`training.cli` -- ``kilo-env train`` / ``kilo-env compare``
- ``training.rllib_*`` -- the RLlib path (separate modules)

See docs/TRAINING.md.
"""
