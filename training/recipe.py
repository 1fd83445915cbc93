"""The default training recipe: random fields, 40 robots, a warm start by imitation of the
paper's controller, then PPO; under 30 minutes on 2 CPU cores.

Design (docs/TRAINING.md has the measurements behind it):

- **fields**: ``field="random"`` -- every swarm draws a new field from the ``train``
  distribution (cones, ridges, ramps, 1-4 Gaussians on a random background and gain; ground
  truth 120..900) at every reset, so no light level is the answer: a policy must estimate;
- **warm start**: the network first imitates the paper's controller (3 teacher episodes of
  1000 s per swarm, 1.9M robot-steps, 10 epochs of maximum likelihood; the critic fits the
  teacher's returns). From scratch, PPO on random fields learns a typical level instead of
  this field's mean (docs/TRAINING.md); imitation puts it where estimation already happens;
- **observation**: every slot, the clock as robot time / 1000 s (``clock="absolute"``): the
  teacher's phases are timed, so the student needs the time;
- **reward**: ``reward="local"``, terms information accuracy, spatial accuracy and lost
  (weight 1.5), shares x N, VecNormalize'd returns;
- **PPO**: a short fine-tune at a small learning rate (2e-5, clip 0.1, no entropy bonus) --
  larger steps undo the imitation faster than they improve on it (docs/TRAINING.md);
- **network**: MLP 256 x 256 (actor and critic): 64 x 64 imitates the teacher far worse;
- **acting**: ``deploy_sampling="motion"``: the motion is sampled (the teacher's random walk
  is random), the update rule and signal are the most likely ones.
"""

from __future__ import annotations

from kilo_env.training.config import PPOSettings, Stage, TrainConfig

RECIPE_WEIGHTS = {"spatial_accuracy": 1.0, "accuracy": 1.0, "lost": 1.5}


def recipe() -> TrainConfig:
    """The default recipe as a :class:`TrainConfig`."""
    return TrainConfig(
        env={"field": "random", "reward": "local", "reward_weights": dict(RECIPE_WEIGHTS)},
        curriculum=[Stage(n_robots=40, max_cycles=1000, fraction=1.0)],
        n_slots=640,
        total_steps=8_000_000,
        seed=0,
        checkpoint_every=2_000_000,
        torch_threads=1,
        clock="absolute",
        clock_horizon_s=1000.0,
        norm_obs=True,
        norm_reward=True,
        reward_scale_by_n=True,
        warm_start={"teacher": "paper", "rounds": 3, "epochs": 10, "learning_rate": 1e-3,
                    "n_robots": 40, "max_cycles": 1000},
        deploy_sampling="motion",
        ppo=PPOSettings(learning_rate=2e-5, n_steps=128, batch_size=8192, n_epochs=4,
                        gamma=0.99, gae_lambda=0.95, clip_range=0.1, ent_coef=0.0,
                        vf_coef=0.5, max_grad_norm=0.5, target_kl=None, net_arch=[256, 256]),
    )
