"""Pieces shared by the SB3 and the RLlib paths that need neither stable-baselines3 nor torch:
the observation transform of the policy's view, the logged episode metrics, the run's wall
clock, short notices on stderr, and the message for a missing optional dependency."""

from __future__ import annotations

import sys
import time

import numpy as np

from kilo_env.observation import ObservationLayout

TRAINING_EXTRA = ("pip install 'kilo_env[training]' (a CPU torch first: pip install torch "
                  "--index-url https://download.pytorch.org/whl/cpu)")
"""How to install what ``kilo-env train`` (SB3 backend) and ``ppo:PATH`` policies need."""
TRAINING_MODULES = ("torch", "stable_baselines3", "tensorboard", "supersuit")
"""Top-level modules of the training extra."""

CLOCK_SLOT = 3
"""Index of the clock in the observation vector (see kilo_env.observation)."""

LOGGED_METRICS = (
    "accuracy_error_norm",
    "trueness_error_norm",
    "precision_error_norm",
    "spatial_accuracy_error_norm",
    "spatial_trueness_error_norm",
    "spatial_precision_error_norm",
    "coordinate_accuracy_error",
    "giant_component",
    "robots_outside_giant",
    "robots_isolated",
    "robots_in_roi",
    "coverage_area_m2",
    "mean_degree",
    "n_components",
)
"""Final-step metrics of every finished episode logged under ``episode/`` (mean over the
swarms that finished during the rollout); fractions of robots kept are added as
``episode/kept_giant_fraction`` and ``episode/kept_roi_fraction``."""


LEVEL_MODES = ("absolute", "relative")
"""How the policy sees light levels: ``absolute`` as the env gives them; ``relative`` every
level against the robot's own estimate ``z``: the light slot holds ``(reading - z) / 1023``,
each listed neighbour's estimate slot ``(z_j - z) / 1023`` (0 where no neighbour is listed)
and the own estimate slot 0. A shift of the whole field (away from the sensor's 0 and 1023
limits) then leaves what the policy sees unchanged, as it leaves the paper's controller's
decisions: a robot computes these differences from what it senses and holds."""


def transform_observations(obs: np.ndarray, clock: str, horizon_s: float,
                           clock_horizon_s: float, levels: str = "absolute",
                           layout: ObservationLayout | None = None) -> np.ndarray:
    """The observations ``(..., D)`` as the policy sees them (a new array): the clock slot
    masked (``"mask"``), rescaled to robot time / ``clock_horizon_s`` (``"absolute"``) or kept
    (``"episode"``), and the levels as ``levels`` says (:data:`LEVEL_MODES`; ``"relative"``
    needs the env's ``layout``). ``horizon_s``: the env's episode length in robot time."""
    out = np.array(obs, dtype=np.float32, copy=True)
    if clock == "mask":
        out[..., CLOCK_SLOT] = 0.0
    elif clock == "absolute":
        out[..., CLOCK_SLOT] = np.minimum(out[..., CLOCK_SLOT] * (horizon_s / clock_horizon_s),
                                          1.0)
    elif clock != "episode":
        raise ValueError(f"unknown clock mode {clock!r}")
    if levels == "relative":
        if layout is None:
            raise ValueError("levels='relative' needs the env's observation layout")
        relative_levels(out, layout)
    elif levels != "absolute":
        raise ValueError(f"unknown levels mode {levels!r}; allowed: {LEVEL_MODES}")
    return out


def relative_levels(out: np.ndarray, layout: ObservationLayout) -> None:
    """Rewrite the level slots of ``out`` ``(..., D)`` in place as ``levels="relative"``."""
    own, nbo = layout.own_offsets, layout.neighbour_offsets
    z = out[..., own["estimate"]].copy()
    out[..., own["light"]] -= z
    out[..., own["estimate"]] = 0.0
    blocks = out[..., layout.own_size:].reshape(*out.shape[:-1], layout.max_neighbours,
                                                layout.neighbour_size)
    est = blocks[..., nbo["estimate"]]
    blocks[..., nbo["estimate"]] = (est - z[..., None]) * blocks[..., nbo["present"]]
    out[..., layout.own_size:] = blocks.reshape(*out.shape[:-1], -1)


class WallClock:
    """Robot-independent wall time of a run, carried over across resumes."""

    def __init__(self, offset_s: float = 0.0):
        self.offset_s = offset_s
        self._t0 = time.perf_counter()

    def elapsed(self) -> float:
        return self.offset_s + time.perf_counter() - self._t0


def notice(message: str) -> None:
    """One line on stderr about what a run did on its own (a fallback, a cleanup)."""
    print(f"kilo-env train: {message}", file=sys.stderr, flush=True)


def missing_module(err: ImportError, modules: tuple[str, ...] = TRAINING_MODULES) -> str | None:
    """The top-level name of the missing module of ``err`` if it is one of ``modules``
    (an optional dependency that is not installed), else None (a genuine import error)."""
    name = getattr(err, "name", None) or ""
    top = name.partition(".")[0]
    return top if top in modules else None


def training_extra_message(what: str, err: ImportError) -> str:
    """``"<what> needs the training extra: pip install 'kilo_env[training]' (...)"``."""
    return (f"{what} needs the training extra: {TRAINING_EXTRA} "
            f"({missing_module(err) or err.name} is not installed)")
