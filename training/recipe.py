"""The default recipe: random fields, 40 robots, a warm start by imitation of the paper's
controller (its firmware variant with the paper text's nearest-neighbour distance rule) with
DAgger, then PPO, then checkpoint selection on the ``train`` suite; a robot-sized network.
Under 30 minutes per seed on 2 CPU cores.

Design (docs/TRAINING.md has the protocol tables behind every choice):

- **fields**: ``field="random"`` -- every swarm draws a new field from the ``train``
  distribution (cones, ridges, ramps, 1-4 Gaussians on a random background and gain; ground
  truth 120..900) at every reset, so no light level is the answer: a policy must estimate;
- **warm start**: the network first imitates the paper's controller (3 teacher episodes of
  1000 s per swarm, 10 epochs), then 2 DAgger rounds (the student plays 3 episodes, the
  teacher labels its states, 3 epochs on all the data): cloning alone only sees the
  teacher's states. The teacher is the firmware variant with ``distance_rule="nearest"``
  (:data:`RECIPE_TEACHER`): of the scripted variants tried on the ``train`` and ``paper``
  suites (never on ``test``), the simplest one better than the text variant on both; the firmware
  variant itself is better on ``train`` but twice as bad on ``paper``, and so was its student;
- **observation**: every slot, the clock as robot time / 1000 s (``clock="absolute"``): the
  teacher's phases are timed, so the student needs the time;
- **reward**: ``reward="local"``, terms information accuracy, spatial accuracy and lost
  (weight 1.5), shares x N, VecNormalize'd returns;
- **PPO**: a fine-tune at a small learning rate (2e-5, clip 0.1, no entropy bonus);
- **selection**: every 2M agent-steps a checkpoint (and one after the imitation); the final
  model is the one with the lowest mean spatial E_A on the ``train`` suite (2 episodes per
  field, seeds of their own), never chosen on ``test``;
- **network**: MLP 64 x 64 (actor and critic): the actor fits the Kilobot (``kilo-env export
  --policy ppo:DIR``: 18,642 B of the 22,864 B of flash left beside kilolib);
- **acting**: ``deploy_sampling="motion"``: the motion is sampled (the teacher's random walk
  is random), the update rule and signal are the most likely ones; the exported firmware
  draws the motion the same way (docs/FIRMWARE.md).
"""

from __future__ import annotations

from kilo_env.training.config import PPOSettings, Stage, TrainConfig

RECIPE_WEIGHTS = {"spatial_accuracy": 1.0, "accuracy": 1.0, "lost": 1.5}
RECIPE_TEACHER = {"variant": "firmware", "distance_rule": "nearest"}
"""The warm start's teacher: :class:`~kilo_env.baselines.paper.PaperParams` keywords."""


def recipe() -> TrainConfig:
    """The default recipe as a :class:`TrainConfig`."""
    return TrainConfig(
        env={"field": "random", "reward": "local", "reward_weights": dict(RECIPE_WEIGHTS)},
        curriculum=[Stage(n_robots=40, max_cycles=1000, fraction=1.0)],
        n_slots=640,
        total_steps=8_028_160,  # 98 whole rollouts of 640 slots x 128 steps
        seed=0,
        checkpoint_every=2_000_000,
        torch_threads=1,
        clock="absolute",
        clock_horizon_s=1000.0,
        norm_obs=True,
        norm_reward=True,
        reward_scale_by_n=True,
        warm_start={"teacher": "paper", "teacher_kwargs": dict(RECIPE_TEACHER), "rounds": 3,
                    "epochs": 10, "learning_rate": 1e-3, "n_robots": 40, "max_cycles": 1000,
                    "dagger_rounds": 2, "dagger_epochs": 3},
        deploy_sampling="motion",
        select_episodes=2,
        ppo=PPOSettings(learning_rate=2e-5, n_steps=128, batch_size=8192, n_epochs=4,
                        gamma=0.99, gae_lambda=0.95, clip_range=0.1, ent_coef=0.0,
                        vf_coef=0.5, max_grad_norm=0.5, target_kl=None, net_arch=[64, 64]),
    )
