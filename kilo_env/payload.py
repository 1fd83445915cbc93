"""The quantised Kilobot message payload: what a neighbour's estimate and signal look like on
the radio, and what a receiver's distance reading looks like (pure numpy, no simulator state).

A kilolib message carries 9 data bytes (``message_t.data``). The firmware that
``kilo-env export`` writes (:mod:`kilo_env.firmware`) fills them as:

======  =====  ==================================================================
byte    type   value
======  =====  ==================================================================
0 - 1   u16    the sender's estimate in units of 1/:data:`ESTIMATE_SCALE` of a sensor
               unit (little endian), 0 .. :data:`ESTIMATE_Q_MAX`
2       u8     the sender's signal symbol
3 - 4   u16    the sender's ``kilo_uid`` (little endian): a receiver counts each
               sender once per control step
5 - 8          unused (zero)
======  =====  ==================================================================

The receiver's distance to the sender is what kilolib's ``estimate_distance()`` returns: a
whole number of mm in a byte (:func:`quantise_distance_mm`).

Every function works elementwise on arrays of any shape; the simulator's radio model can
quantise what it delivers with :func:`quantise_estimate` and :func:`quantise_distance_mm`.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ESTIMATE_Q_MAX",
    "ESTIMATE_SCALE",
    "LIGHT_MAX",
    "PAYLOAD_BYTES",
    "DISTANCE_MAX_MM",
    "decode_estimate",
    "encode_estimate",
    "pack",
    "quantise_distance_mm",
    "quantise_estimate",
    "quantise_light",
    "unpack",
]

LIGHT_MAX = 1023
"""The largest light reading (10-bit ADC)."""
ESTIMATE_SCALE = 32
"""Payload steps per sensor unit: an estimate travels as ``round(32 z)`` (so 1023 fits in 15
bits and the robot's observation holds it in an ``int16``)."""
ESTIMATE_Q_MAX = LIGHT_MAX * ESTIMATE_SCALE
"""The largest encoded estimate (32736)."""
DISTANCE_MAX_MM = 255
"""``estimate_distance()`` returns a byte."""
PAYLOAD_BYTES = 9
"""kilolib's ``message_t.data`` size."""


def encode_estimate(z: np.ndarray | float) -> np.ndarray:
    """Estimates ``z`` [sensor units] as payload integers ``round(32 z)`` clipped to
    ``0 .. ESTIMATE_Q_MAX`` (int64; halves round to even, as numpy does)."""
    q = np.rint(np.asarray(z, dtype=np.float64) * ESTIMATE_SCALE)
    return np.clip(q, 0, ESTIMATE_Q_MAX).astype(np.int64)


def decode_estimate(q: np.ndarray | int) -> np.ndarray:
    """Payload integers back to sensor units (float64, exact)."""
    return np.asarray(q, dtype=np.float64) / ESTIMATE_SCALE


def quantise_estimate(z: np.ndarray | float) -> np.ndarray:
    """What a receiver hears of estimate ``z``: ``decode_estimate(encode_estimate(z))``."""
    return decode_estimate(encode_estimate(z))


def quantise_distance_mm(d_mm: np.ndarray | float) -> np.ndarray:
    """Distances [mm] as ``estimate_distance()`` gives them: whole mm, ``0 .. 255`` (int64)."""
    return np.clip(np.rint(np.asarray(d_mm, dtype=np.float64)), 0, DISTANCE_MAX_MM).astype(
        np.int64)


def quantise_light(s: np.ndarray | float) -> np.ndarray:
    """Light readings as whole ADC units ``0 .. 1023`` (int64)."""
    return np.clip(np.rint(np.asarray(s, dtype=np.float64)), 0, LIGHT_MAX).astype(np.int64)


def pack(estimate_q: np.ndarray | int, signal: np.ndarray | int,
         uid: np.ndarray | int) -> np.ndarray:
    """The 9 payload bytes ``(..., 9)`` uint8 of encoded estimates, signals and senders."""
    q = np.asarray(estimate_q, dtype=np.int64)
    sig = np.asarray(signal, dtype=np.int64)
    uid = np.asarray(uid, dtype=np.int64)
    shape = np.broadcast_shapes(q.shape, sig.shape, uid.shape)
    if (q < 0).any() or (q > 0xFFFF).any() or (sig < 0).any() or (sig > 0xFF).any() \
            or (uid < 0).any() or (uid > 0xFFFF).any():
        raise ValueError("estimate_q and uid must fit in 16 bits and signal in 8 bits")
    out = np.zeros((*shape, PAYLOAD_BYTES), dtype=np.uint8)
    out[..., 0] = q & 0xFF
    out[..., 1] = q >> 8
    out[..., 2] = sig
    out[..., 3] = uid & 0xFF
    out[..., 4] = uid >> 8
    return out


def unpack(data: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(estimate_q, signal, uid)`` (int64) of payloads ``(..., 9)``."""
    b = np.asarray(data, dtype=np.int64)
    if b.shape[-1:] != (PAYLOAD_BYTES,):
        raise ValueError(f"a payload has {PAYLOAD_BYTES} bytes, got shape {b.shape}")
    return b[..., 0] | (b[..., 1] << 8), b[..., 2], b[..., 3] | (b[..., 4] << 8)
