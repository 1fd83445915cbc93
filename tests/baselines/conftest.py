"""Shared helpers for the baselines tests: hand-built observation rows."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.fields import LIGHT_MAX
from kilo_env.observation import ObservationLayout

LAYOUT = ObservationLayout(4, 8)
R_COMM_MM = 100.0


def build_obs(rows: list[dict], layout: ObservationLayout = LAYOUT,
              r_comm_mm: float = R_COMM_MM) -> np.ndarray:
    """Observations ``(len(rows), layout.size)`` float32 from rows like
    ``{"light": 600, "estimate": 500, "neighbours": [(distance_mm, estimate, signal), ...]}``
    (light and estimates in sensor units; neighbours listed in slot order)."""
    col = {name: i for i, name in enumerate(layout.names())}
    obs = np.zeros((len(rows), layout.size), dtype=np.float32)
    for i, row in enumerate(rows):
        obs[i, col["light"]] = row.get("light", 500.0) / LIGHT_MAX
        obs[i, col["estimate"]] = row.get("estimate", 500.0) / LIGHT_MAX
        nbs = row.get("neighbours", [])
        obs[i, col["heard"]] = min(len(nbs) / layout.max_neighbours, 1.0)
        for k, (dist_mm, est, sig) in enumerate(nbs[:layout.max_neighbours]):
            obs[i, col[f"nb{k}_present"]] = 1.0
            obs[i, col[f"nb{k}_distance"]] = dist_mm / r_comm_mm
            obs[i, col[f"nb{k}_estimate"]] = est / LIGHT_MAX
            obs[i, col[f"nb{k}_signal_{sig}"]] = 1.0
    return obs


@pytest.fixture
def obs_builder():
    return build_obs
