"""The quantised message payload (kilo_env.payload)."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env import payload


def test_estimate_round_trip_within_half_a_step():
    z = np.linspace(0, 1023, 5001)
    back = payload.quantise_estimate(z)
    assert np.abs(back - z).max() <= 0.5 / payload.ESTIMATE_SCALE + 1e-12
    assert payload.encode_estimate(1023.0) == payload.ESTIMATE_Q_MAX < 2 ** 15
    assert payload.encode_estimate(-3.0) == 0 and payload.encode_estimate(2000.0) == 32736


def test_pack_unpack():
    q = np.array([0, 1, 32736, 12345])
    sig = np.array([0, 1, 2, 3])
    uid = np.array([1, 300, 65535, 7])
    data = payload.pack(q, sig, uid)
    assert data.shape == (4, payload.PAYLOAD_BYTES) and data.dtype == np.uint8
    assert (data[:, 5:] == 0).all()
    for got, want in zip(payload.unpack(data), (q, sig, uid), strict=True):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="16 bits"):
        payload.pack(70000, 0, 0)
    with pytest.raises(ValueError, match="9 bytes"):
        payload.unpack(np.zeros(8))


def test_distance_and_light_are_whole_units():
    np.testing.assert_array_equal(payload.quantise_distance_mm([32.4, 32.6, -1, 400]),
                                  [32, 33, 0, 255])
    np.testing.assert_array_equal(payload.quantise_light([0.4, 511.5, 1030]), [0, 512, 1023])
