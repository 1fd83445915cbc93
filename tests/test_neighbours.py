"""Tests of kilo_env.pairs.pairs_within: dense and KD-tree paths against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from kilo_env.pairs import DENSE_MAX_N, pairs_within


def as_dict(pairs) -> dict[tuple[int, int], float]:
    out = {(int(i), int(j)): float(d) for i, j, d in zip(pairs.i, pairs.j, pairs.dist, strict=True)}
    assert len(out) == pairs.n  # no duplicates
    return out


def brute_force(pos: np.ndarray, radius: float) -> dict[tuple[int, int], float]:
    b, n, _ = pos.shape
    out = {}
    for s in range(b):
        d = cdist(pos[s], pos[s])
        i, j = np.nonzero(np.triu(d < radius, k=1))
        out.update({(s * n + a, s * n + c): d[a, c] for a, c in zip(i, j, strict=True)})
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("radius", [0.033, 0.1, 0.25])
def test_dense_and_tree_agree_with_brute_force(seed, radius):
    pos = np.random.default_rng(seed).uniform(-0.5, 0.5, size=(2, 300, 2))
    dense = pairs_within(pos, radius, dense=True)
    tree = pairs_within(pos, radius, dense=False)
    auto = pairs_within(pos, radius)  # 300 > DENSE_MAX_N: the tree
    assert 300 > DENSE_MAX_N
    d, t, a, ref = as_dict(dense), as_dict(tree), as_dict(auto), brute_force(pos, radius)
    assert set(d) == set(t) == set(a) == set(ref)
    assert len(ref) > 100
    keys = sorted(ref)
    np.testing.assert_allclose([d[k] for k in keys], [ref[k] for k in keys], rtol=1e-12)
    np.testing.assert_allclose([t[k] for k in keys], [ref[k] for k in keys], rtol=1e-12)
    for p in (dense, tree):
        assert p.i.dtype.kind == p.j.dtype.kind == "i"
        assert np.all(p.i < p.j)
        assert np.all(p.i // 300 == p.j // 300)  # never across swarms
        assert np.all(p.dist < radius)
        assert np.all((p.i >= 0) & (p.j < 600))


@pytest.mark.parametrize("dense", [True, False, None])
def test_identical_swarms_give_identical_pairs_offset_by_n(dense):
    one = np.random.default_rng(3).uniform(-0.3, 0.3, size=(1, 300, 2))
    pos = np.concatenate([one, one, one])  # three swarms on top of each other
    p = pairs_within(pos, 0.05, dense=dense)
    single = pairs_within(one, 0.05, dense=dense)
    assert p.n == 3 * single.n > 0
    swarm = p.i // 300
    assert np.all(swarm == p.j // 300)
    for s in range(3):
        k = swarm == s
        got = sorted(zip((p.i[k] - 300 * s).tolist(), (p.j[k] - 300 * s).tolist(), strict=True))
        assert got == sorted(zip(single.i.tolist(), single.j.tolist(), strict=True))


@pytest.mark.parametrize("dense", [True, False, None])
@pytest.mark.parametrize("n", [0, 1])
def test_fewer_than_two_robots_give_no_pairs(dense, n):
    p = pairs_within(np.zeros((3, n, 2)), 0.1, dense=dense)
    assert p.n == 0 and len(p.j) == 0 and len(p.dist) == 0


@pytest.mark.parametrize("dense", [True, False])
def test_radius_is_strict_and_coincident_points_pair(dense):
    pos = np.array([[[0.0, 0.0], [0.5, 0.0], [0.0, 0.0], [2.0, 2.0]]])
    p = as_dict(pairs_within(pos, 0.5, dense=dense))
    assert p == {(0, 2): 0.0}  # exactly 0.5 apart is not within 0.5
    p = as_dict(pairs_within(pos, 0.5 + 1e-12, dense=dense))
    assert set(p) == {(0, 1), (0, 2), (1, 2)}


@pytest.mark.parametrize("dense", [True, False])
def test_no_pairs_when_far_apart(dense):
    k = np.arange(300)
    grid = np.stack([k % 20, k // 20], axis=-1)[None].astype(float)  # 1 m apart
    assert pairs_within(np.concatenate([grid, grid]), 0.99, dense=dense).n == 0
    assert pairs_within(np.concatenate([grid, grid]), 1.01, dense=dense).n == 2 * (
        19 * 15 + 20 * 14
    )
