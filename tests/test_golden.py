"""Seeded trajectories are bit for bit the recorded ones (``tests/golden.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.golden import GOLDEN, trajectories


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_trajectories_match_the_recording(backend):
    want = np.load(GOLDEN)
    got = trajectories(backend)
    assert sorted(got) == sorted(k.split("/", 1)[1] for k in want if k.startswith(backend))
    for key, value in got.items():
        ref = want[f"{backend}/{key}"]
        assert value.shape == ref.shape, key
        assert value.dtype == ref.dtype, key
        same = np.array_equal(value, ref, equal_nan=value.dtype.kind == "f")  # NaN is NaN
        assert same, f"{key} differs from the recording"
