"""The default training recipe: radial field, 40 robots, 13-18 minutes on 2 shared CPU cores.

Design (docs/TRAINING.md has the measurements behind it):

- **observation**: everything the env gives except the clock, which is masked
  (``clock="mask"``): the policy is time-invariant, so it behaves the same in the 200-600-step
  training episodes and in the 1000-step evaluation episodes;
- **reward**: ``reward="local"`` -- each robot gets its own share of the swarm's costs, which
  assigns credit where a shared reward of 40 robots would not; terms: information accuracy
  (its estimate vs the truth), spatial accuracy (the light where it stands vs the truth) and
  lost (outside the giant component) weighted 5: more than the spatial error of standing in
  the start patch (~4), so a robot never gains by breaking away to reach the contour (weight 3
  kept 20 of 40 robots, 5 keeps 25, errors alike); shares are multiplied by the swarm size
  and VecNormalize scales the returns;
- **curriculum**: a short first stage with 20 robots and 200-step episodes (it learns to find
  the contour and sample there), then 40 robots with 300-step, then 600-step episodes (holding
  the contour and contact for longer); 640 robot slots in every stage;
- **PPO**: an MLP of 64 x 64 shared by all robots, 128-step rollouts of 640 slots (82k
  samples), minibatches of 8192, 4 epochs, gamma 0.99, lambda 0.95, lr 3e-4, entropy 0.005,
  observation and return normalisation; one torch thread.
"""

from __future__ import annotations

from kilo_env.training.config import PPOSettings, Stage, TrainConfig

RECIPE_WEIGHTS = {"spatial_accuracy": 1.0, "accuracy": 1.0, "lost": 5.0}


def recipe() -> TrainConfig:
    """The default recipe as a :class:`TrainConfig`."""
    return TrainConfig(
        env={"field": "radial", "reward": "local", "reward_weights": dict(RECIPE_WEIGHTS)},
        curriculum=[
            Stage(n_robots=20, max_cycles=200, fraction=0.15),
            Stage(n_robots=40, max_cycles=300, fraction=0.35),
            Stage(n_robots=40, max_cycles=600, fraction=0.50),
        ],
        n_slots=640,
        total_steps=20_000_000,
        seed=0,
        checkpoint_every=2_000_000,
        torch_threads=1,
        clock="mask",
        norm_obs=True,
        norm_reward=True,
        reward_scale_by_n=True,
        ppo=PPOSettings(learning_rate=3e-4, n_steps=128, batch_size=8192, n_epochs=4,
                        gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.005,
                        vf_coef=0.5, max_grad_norm=0.5, target_kl=None, net_arch=[64, 64]),
    )
