"""The action vocabulary shared by the core, the environment and the controllers.

An action is three integers: a :class:`Motion` primitive, an :class:`Update` rule for the
robot's estimate, and a signal symbol (``0 .. n_signals-1``) sent with its messages.
"""

from __future__ import annotations

from enum import IntEnum

from kilo_env.backend import njit


class Motion(IntEnum):
    """Kilobot motion primitives: both legs, the right leg only (pivot left), the left only."""

    STOP = 0
    FORWARD = 1
    LEFT = 2
    RIGHT = 3


class Update(IntEnum):
    """How a robot updates its estimate ``z`` from its sample ``s`` and the ``n`` heard
    neighbour estimates ``z_j`` (all from the observation the action answers).

    =============== ===========================================================================
    HOLD            ``z`` unchanged
    SAMPLE_RESTART  restart a running mean of own samples: ``z = s``, count = 1
    SAMPLE_MEAN     add ``s`` to the running mean: count += 1, ``z += (s - z) / count``
    EQ1             the paper's Eq. 1: ``z = a z + (1 - a) / (1 + n) * (s + sum_j z_j)``
    NEIGHBOURS      neighbours only: ``z = m z + (1 - m) mean_j z_j`` (hold if none heard)
    FIRMWARE_MIX    firmware's early rule: ``z = m z + w mean_j z_j + (1 - m - w) s``
                    (``m z + (1 - m) s`` if none heard); with ``w = 1 - m`` it is NEIGHBOURS
    =============== ===========================================================================
    """

    HOLD = 0
    SAMPLE_RESTART = 1
    SAMPLE_MEAN = 2
    EQ1 = 3
    NEIGHBOURS = 4
    FIRMWARE_MIX = 5


N_MOTIONS = len(Motion)
N_UPDATES = len(Update)


@njit(cache=True)
def in_range_kernel(a, nvec):
    """Whether every action ``a`` ``(B, N, 3)`` int64 satisfies ``0 <= a[..., k] < nvec[k]``
    (the compiled form of ``a.min() >= 0 and (a < nvec).all()``)."""
    b, n, m = a.shape
    for s in range(b):
        for i in range(n):
            for k in range(m):
                x = a[s, i, k]
                if x < 0 or x >= nvec[k]:
                    return False
    return True
