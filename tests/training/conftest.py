"""Tiny training configs: a run of a few thousand agent-steps takes about a second."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

from kilo_env.training.config import PPOSettings, Stage, TrainConfig  # noqa: E402


class InterruptAt(BaseCallback):
    """Raises KeyboardInterrupt (what Ctrl-C does) once the run passes ``steps``."""

    def __init__(self, steps: int):
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.steps:
            raise KeyboardInterrupt
        return True


def tiny_config(total_steps: int = 1280, seed: int = 0, **overrides) -> TrainConfig:
    """Two stages (5 then 10 robots, 8-step episodes) on 20 slots, 16-step rollouts."""
    data = {
        "env": {"field": "radial", "reward": "local"},
        "curriculum": [Stage(n_robots=5, max_cycles=8, fraction=1.0),
                       Stage(n_robots=10, max_cycles=8, fraction=1.0)],
        "n_slots": 20,
        "total_steps": total_steps,
        "seed": seed,
        "checkpoint_every": 320,
        "ppo": PPOSettings(n_steps=16, batch_size=80, n_epochs=2, net_arch=[16, 16]),
        **overrides,
    }
    return TrainConfig(**data)


@pytest.fixture
def tiny():
    return tiny_config


@pytest.fixture(autouse=True)
def _trust_own_pickles(monkeypatch):
    """The training tests resume runs they made themselves, which loads pickles: they opt in
    (``--trust-pickle``) as a user would for their own run. The tests of the default path
    (``test_policy_data.py``) remove the opt-in."""
    from kilo_env.trust import TRUST_ENV

    monkeypatch.setenv(TRUST_ENV, "1")
