"""Value checks shared by every configuration, constructor and command: each raises a
``ValueError`` (``argparse.ArgumentTypeError`` for the argparse types) that names the value,
what it was and what is allowed."""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np


def is_number(value: Any) -> bool:
    """A real number (Python or numpy), not a bool."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool
    )


def is_int(value: Any) -> bool:
    """An integer (Python or numpy), not a bool."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _float(value: Any) -> float:
    """``value`` as a Python float, negative zero made positive."""
    return float(value) + 0.0


def is_finite_number(value: Any) -> bool:
    """A real number (Python or numpy, not a bool) whose float is finite (an int too large for
    a float is not)."""
    if not is_number(value):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def int_at_least(name: str, value: Any, low: int) -> int:
    """``value`` as an ``int`` if it is an integer >= ``low``."""
    if not is_int(value) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def int_in(name: str, value: Any, low: int, high: int) -> int:
    """``value`` as a Python ``int`` if it is an integer (Python or numpy, not a bool) in
    ``[low, high]``. Converting on the way in keeps numpy's fixed-width arithmetic (a uint8
    ``n_robots`` times 6 wraps around) out of every later computation."""
    if not is_int(value) or not low <= int(value) <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return int(value)


def number_above(name: str, value: Any, low: float) -> float:
    """``value`` as a Python float if it is a finite number > ``low``."""
    if not is_finite_number(value) or value <= low:
        raise ValueError(f"{name} must be a finite number > {low:g}, got {value!r}")
    return _float(value)


def number_at_least(name: str, value: Any, low: float) -> float:
    """``value`` as a Python float if it is a finite number >= ``low`` (-0.0 becomes 0.0)."""
    if not is_finite_number(value) or value < low:
        raise ValueError(f"{name} must be a finite number >= {low:g}, got {value!r}")
    return _float(value)


def number_in(name: str, value: Any, low: float, high: float) -> float:
    """``value`` as a Python float if it is a number in ``[low, high]`` (-0.0 becomes 0.0)."""
    if not is_finite_number(value) or not low <= value <= high:
        raise ValueError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")
    return _float(value)


def number_between(name: str, value: Any, low: float, high: float, *,
                   low_open: bool = False) -> float:
    """``value`` as a Python float if it is a finite number in ``[low, high]`` (``(low, high]``
    if ``low_open``); -0.0 becomes 0.0."""
    ok = is_finite_number(value)
    if ok:
        v = float(value)
        ok = (low < v if low_open else low <= v) and v <= high
    if not ok:
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"
        raise ValueError(f"{name} must be a finite number in {interval}, got {value!r}")
    return _float(value)


def seed_or_none(value: Any, name: str = "seed") -> int | None:
    """``value`` as an ``int`` if it is an integer, or None."""
    if value is None:
        return None
    if not is_int(value):
        raise ValueError(f"{name} must be an integer or None, got {value!r}")
    return int(value)


def _int_arg(text: str, low: int, not_int: str, too_low: str) -> int:
    """``int(text)`` if it is >= ``low``, else argparse's error with the given message."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(not_int.format(text=text)) from None
    if value < low:
        raise argparse.ArgumentTypeError(too_low.format(value=value))
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_arg(text, 1, "expected an integer, got {text!r}", "must be >= 1, got {value}")


def seed_arg(text: str) -> int:
    """An argparse type for ``--seed``: an integer >= 0 (numpy's seeds are non-negative)."""
    return _int_arg(text, 0, "invalid int value: {text!r}",
                    "must be an integer >= 0, got {value}")
