"""Time in seconds, converted to control steps in this one place.

Every duration of the physics and the controllers is configured in seconds (``*_s`` fields)
and every rate in Hz; :func:`steps_of` and :func:`per_step` turn them into what a simulation
with control step ``dt_s`` counts, so changing ``dt_s`` keeps every time constant.
"""

from __future__ import annotations

import math

__all__ = ["per_step", "steps_of"]


def steps_of(duration_s: float, dt_s: float, *, minimum: int = 1) -> int:
    """The whole number of control steps of ``dt_s`` seconds nearest ``duration_s`` (halves
    round up), and at least ``minimum``: a positive duration lasts at least one step."""
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"a duration must be a finite number of seconds >= 0, got {duration_s!r}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be a finite number of seconds > 0, got {dt_s!r}")
    n = math.floor(duration_s / dt_s + 0.5 + 1e-9)  # 1e-9: 0.3 / 0.1 is 2.9999999999999996
    return max(int(minimum), n)


def per_step(rate_hz: float, dt_s: float) -> float:
    """Events per control step of ``dt_s`` seconds at ``rate_hz``."""
    if not (math.isfinite(rate_hz) and rate_hz >= 0):
        raise ValueError(f"a rate must be a finite number of Hz >= 0, got {rate_hz!r}")
    return rate_hz * dt_s
