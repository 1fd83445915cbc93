"""Named, de-normalised views of stacked kilo_env observations (one row per robot).

Offsets are looked up by slot name in :meth:`ObservationLayout.names`, so a controller never
hard-codes positions. Everything here is vectorised over robots and reads row ``i`` only
for robot ``i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kilo_env.fields import LIGHT_MAX
from kilo_env.observation import ObservationLayout

__all__ = ["ObsView", "SlotIndex"]


@dataclass(frozen=True)
class SlotIndex:
    """Column indices of the slots a controller reads, for one layout."""

    light: int
    light_change: int
    estimate: int
    clock: int
    heard: int
    nb_present: np.ndarray  # (K,)
    nb_distance: np.ndarray  # (K,)
    nb_estimate: np.ndarray  # (K,)
    nb_signal: np.ndarray  # (K, S)

    @classmethod
    def of(cls, layout: ObservationLayout) -> SlotIndex:
        col = {name: i for i, name in enumerate(layout.names())}
        k, s = layout.max_neighbours, layout.n_signals
        return cls(
            light=col["light"],
            light_change=col["light_change"],
            estimate=col["estimate"],
            clock=col["clock"],
            heard=col["heard"],
            nb_present=np.array([col[f"nb{j}_present"] for j in range(k)]),
            nb_distance=np.array([col[f"nb{j}_distance"] for j in range(k)]),
            nb_estimate=np.array([col[f"nb{j}_estimate"] for j in range(k)]),
            nb_signal=np.array([[col[f"nb{j}_signal_{q}"] for q in range(s)]
                                for j in range(k)]),
        )


class ObsView:
    """De-normalised fields of stacked observations ``(n, obs_dim)``.

    ``light``, ``estimate``, ``nb_estimate`` in sensor units (0..1023); ``nb_distance_mm`` in
    mm (``r_comm_mm`` times the normalised slot; 0 where absent); ``nb_present`` bool
    ``(n, K)``; ``nb_signal`` int ``(n, K)``, -1 where absent.
    """

    def __init__(self, obs: np.ndarray, index: SlotIndex, r_comm_mm: float):
        obs = np.asarray(obs, dtype=np.float64)
        self.light = obs[:, index.light] * LIGHT_MAX
        self.light_change = obs[:, index.light_change] * LIGHT_MAX
        self.estimate = obs[:, index.estimate] * LIGHT_MAX
        self.clock = obs[:, index.clock]
        self.nb_present = obs[:, index.nb_present] > 0.5
        self.nb_distance_mm = np.where(self.nb_present, obs[:, index.nb_distance] * r_comm_mm,
                                       0.0)
        self.nb_estimate = obs[:, index.nb_estimate] * LIGHT_MAX
        hot = obs[:, index.nb_signal]  # (n, K, S)
        self.nb_signal = np.where(self.nb_present & (hot.max(axis=-1) > 0.5),
                                  hot.argmax(axis=-1), -1)
        self.heard_any = self.nb_present.any(axis=1)

    def hears_signal(self, symbol: int) -> np.ndarray:
        """Whether each robot hears at least one neighbour signalling ``symbol``, ``(n,)``."""
        return (self.nb_signal == symbol).any(axis=1)

    def nearest_distance_mm(self) -> np.ndarray:
        """Distance of the nearest heard neighbour (slot 0: nearest first) [mm]; inf if none."""
        d = np.where(self.nb_present, self.nb_distance_mm, np.inf)
        return d.min(axis=1)

    def random_present_distance_mm(self, u: np.ndarray) -> np.ndarray:
        """Distance of one uniformly chosen present slot per robot (``u`` in [0, 1), one per
        robot) [mm]; inf if none heard."""
        count = self.nb_present.sum(axis=1)
        pick = np.minimum((u * count).astype(np.int64), np.maximum(count - 1, 0))
        rank = np.cumsum(self.nb_present, axis=1) - 1
        chosen = self.nb_present & (rank == pick[:, None])
        d = np.where(chosen, self.nb_distance_mm, np.inf)
        return d.min(axis=1)
