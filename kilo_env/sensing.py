"""Light sensing: each robot's noisy, clipped reading of the field at its position.

Owns: :func:`field_at` (the one way a field is evaluated at robot positions and swarm
times), the sensor's response curve :func:`response`, the numpy reference
:func:`read_light` and the numba kernel :func:`light_kernel`.
The standard normal draws are made by the caller, in the order ``kilo_env.core`` defines.
"""

from __future__ import annotations

import numpy as np

from kilo_env.backend import njit
from kilo_env.fields import LIGHT_MAX, FieldBatch


def field_at(fields: FieldBatch, pos: np.ndarray, times: np.ndarray,
             swarms: np.ndarray | None = None) -> np.ndarray:
    """The noise-free light at ``pos`` ``(M, N, 2)`` of swarms ``swarms`` (default all) of
    ``fields`` (one field per swarm) at their times ``times`` ``(M,)``, float64."""
    const = fields.constant_field if swarms is None else None
    if const is not None and type(pos) is np.ndarray and pos.dtype == np.float64:
        return np.asarray(const.values(pos), dtype=np.float64)  # the hot path
    return fields.values(pos, times, swarms=swarms)


def response(vals: np.ndarray, gamma: float) -> np.ndarray:
    """What the sensor makes of the true light ``vals``: ``LIGHT_MAX (vals / LIGHT_MAX) **
    gamma`` (``SwarmConfig.light_gamma``); ``vals`` itself, not a copy, for a linear sensor."""
    if gamma == 1.0:
        return vals
    return LIGHT_MAX * (np.clip(vals, 0.0, LIGHT_MAX) / LIGHT_MAX) ** gamma


def read_light(vals: np.ndarray, noise: np.ndarray, sigma: float, whole: bool = False
               ) -> np.ndarray:
    """Readings ``clip(vals + sigma * noise, 0, LIGHT_MAX)`` (numpy reference); ``whole``:
    rounded to whole sensor units, as the robot's 10-bit ADC gives them."""
    out = np.clip(vals + sigma * noise, 0.0, LIGHT_MAX)
    return np.rint(out) if whole else out


@njit(cache=True)
def light_kernel(vals, lnoise, sigma, light, light_prev, light_max, whole):
    """``light_prev = light; light = clip(vals + sigma * noise, 0, light_max)``, ``(B, N)``;
    rounded to whole units if ``whole``."""
    for b in range(vals.shape[0]):
        for k in range(vals.shape[1]):
            light_prev[b, k] = light[b, k]
            x = min(max(vals[b, k] + sigma * lnoise[b, k], 0.0), light_max)
            light[b, k] = np.rint(x) if whole else x
