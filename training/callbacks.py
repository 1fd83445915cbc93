"""SB3 callbacks of a training run: the paper's metrics to TensorBoard, a tqdm progress bar and
periodic atomic checkpoints."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from kilo_env.training.common import LOGGED_METRICS, WallClock

__all__ = ["LOGGED_METRICS", "CheckpointCallback", "EpisodeMetricsCallback",
           "ProgressBarCallback", "WallClock"]


class EpisodeMetricsCallback(BaseCallback):
    """Logs the ``episode_metrics`` / ``episode_reward_terms`` infos of :class:`KiloVecEnv` once
    per rollout, and keeps the latest means in :attr:`latest` (for the progress bar)."""

    def __init__(self, stage: int = 0):
        super().__init__()
        self.stage = stage
        self._rows: list[dict[str, float]] = []
        self.latest: dict[str, float] = {}

    def _on_step(self) -> bool:
        seen: set[int] = set()
        for info in self.locals["infos"]:
            metrics = info.get("episode_metrics")
            if metrics is None or info["swarm"] in seen:
                continue
            seen.add(info["swarm"])
            row = {k: float(metrics[k]) for k in LOGGED_METRICS if k in metrics}
            n = metrics["robots_outside_giant"] + metrics["giant_component"]
            row["kept_giant_fraction"] = metrics["giant_component"] / n
            row["kept_roi_fraction"] = metrics["robots_in_roi"] / n
            for term, value in info["episode_reward_terms"].items():
                row[f"term_{term}"] = float(value)
            self._rows.append(row)
        return True

    def _on_rollout_end(self) -> None:
        self.logger.record("curriculum/stage", self.stage)
        if not self._rows:
            return
        keys = self._rows[0].keys()
        self.latest = {k: float(np.mean([r[k] for r in self._rows])) for k in keys}
        for key, value in self.latest.items():
            group = "reward_terms" if key.startswith("term_") else "episode"
            self.logger.record(f"{group}/{key.removeprefix('term_')}", value)
        self.logger.record("episode/swarms_finished", len(self._rows))
        self._rows = []


class ProgressBarCallback(BaseCallback):
    """A tqdm bar over the run's agent-steps, with the latest episode metrics as postfix."""

    def __init__(self, total: int, metrics: EpisodeMetricsCallback | None = None,
                 enabled: bool = True):
        super().__init__()
        self.total = total
        self.metrics = metrics
        self.enabled = enabled
        self.bar: Any = None
        self._shown = 0

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self._shown = int(self.model.num_timesteps)
        self.bar = tqdm(total=self.total, initial=self._shown, unit="step", unit_scale=True,
                        desc="train", disable=not self.enabled, mininterval=2.0,
                        dynamic_ncols=True)

    def _on_step(self) -> bool:
        now = int(self.model.num_timesteps)
        self.bar.update(now - self._shown)
        self._shown = now
        return True

    def _on_rollout_end(self) -> None:
        if self.metrics is not None and self.metrics.latest:
            m = self.metrics.latest
            self.bar.set_postfix(E_A=f"{m.get('accuracy_error_norm', np.nan):.3f}",
                                 spatial=f"{m.get('spatial_accuracy_error_norm', np.nan):.3f}",
                                 kept=f"{m.get('kept_giant_fraction', np.nan):.2f}",
                                 refresh=False)

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


class CheckpointCallback(BaseCallback):
    """Calls ``save()`` whenever the run passes a multiple of ``every`` agent-steps."""

    def __init__(self, every: int, save: Callable[[], None]):
        super().__init__()
        self.every = every
        self.save = save
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (int(self.model.num_timesteps) // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self._next:
            self.save()
            self._next = (int(self.model.num_timesteps) // self.every + 1) * self.every
        return True
