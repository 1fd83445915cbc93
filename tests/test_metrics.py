"""Tests for kilo_env.metrics against closed forms, brute force, NetworkX and scipy."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from scipy.spatial.distance import pdist, squareform

from kilo_env.metrics import (
    averaging_matrix,
    connected_component_labels,
    coverage_area,
    error_shares,
    estimation_errors,
    giant_component_size,
    link_pairs,
    network_metrics,
    radial_distribution,
    robots_in_roi,
    second_eigenvalue,
    time_to_threshold,
)

R = 0.05


# --------------------------------------------------------------------------- helpers


def grid_union_area(pts: np.ndarray, r: float, cell: float = 2e-4) -> float:
    """Brute-force union area: count grid-cell centres inside any disk."""
    lo = pts.min(axis=0) - r - cell
    hi = pts.max(axis=0) + r + cell
    xs = np.arange(lo[0] + cell / 2, hi[0], cell)
    ys = np.arange(lo[1] + cell / 2, hi[1], cell)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    inside = np.zeros(gx.shape, dtype=bool)
    for cx, cy in pts:
        inside |= (gx - cx) ** 2 + (gy - cy) ** 2 <= r * r
    return float(inside.sum() * cell * cell)


def lens_union(d: float, r: float) -> float:
    """Closed-form area of the union of two radius-r disks at centre distance d."""
    if d >= 2 * r:
        return 2 * math.pi * r * r
    lens = 2 * r * r * math.acos(d / (2 * r)) - 0.5 * d * math.sqrt(4 * r * r - d * d)
    return 2 * math.pi * r * r - lens


def random_geometric_positions(n: int, seed: int, mean_degree: float) -> np.ndarray:
    """Uniform points in a square sized so that the expected degree is ~mean_degree."""
    rng = np.random.default_rng(seed)
    side = math.sqrt(n * math.pi * 0.1**2 / max(mean_degree, 1e-3))
    return rng.uniform(-side / 2, side / 2, size=(n, 2))


def nx_rgg(pos: np.ndarray, r: float = 0.1) -> nx.Graph:
    return nx.random_geometric_graph(len(pos), r, pos={k: tuple(p) for k, p in enumerate(pos)})


# --------------------------------------------------------------------------- estimation errors


def test_estimation_errors_hand_example():
    e_t, e_p, e_a = estimation_errors(np.array([1.0, 3.0]), 0.0)
    assert (e_t, e_p, e_a) == (4.0, 1.0, 5.0)
    assert all(isinstance(x, float) for x in (e_t, e_p, e_a))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_accuracy_is_truthfulness_plus_precision(seed):
    rng = np.random.default_rng(seed)
    values = rng.normal(500.0, 80.0, size=40)
    z_gt = rng.uniform(300, 700)
    e_t, e_p, e_a = estimation_errors(values, z_gt)
    assert e_a == pytest.approx(e_t + e_p, rel=1e-12)
    assert e_t == pytest.approx((values.mean() - z_gt) ** 2, rel=1e-12)
    assert e_p == pytest.approx(values.var(), rel=1e-12)
    assert e_a == pytest.approx(np.mean((values - z_gt) ** 2), rel=1e-12)


def test_estimation_errors_batched_matches_loop():
    rng = np.random.default_rng(7)
    values = rng.normal(0.0, 1.0, size=(3, 5, 25))
    z_batch = rng.normal(0.0, 1.0, size=(3, 5))
    for z_gt in (0.3, z_batch):
        e_t, e_p, e_a = estimation_errors(values, z_gt)
        assert e_t.shape == e_p.shape == e_a.shape == (3, 5)
        np.testing.assert_allclose(e_a, e_t + e_p, rtol=1e-12, atol=1e-15)
        zz = np.broadcast_to(z_gt, (3, 5))
        for a in range(3):
            for b in range(5):
                single = estimation_errors(values[a, b], zz[a, b])
                np.testing.assert_allclose((e_t[a, b], e_p[a, b], e_a[a, b]), single, rtol=1e-12)


@pytest.mark.parametrize("shape", [(40,), (6, 40), (2, 3, 17)])
def test_error_shares_sum_to_totals(shape):
    rng = np.random.default_rng(11)
    values = rng.uniform(0, 1023, size=shape)
    z_gt = 400.0
    t_s, p_s, a_s = error_shares(values, z_gt)
    assert t_s.shape == p_s.shape == a_s.shape == shape
    e_t, e_p, e_a = estimation_errors(values, z_gt)
    np.testing.assert_allclose(t_s.sum(axis=-1), e_t, rtol=1e-10)
    np.testing.assert_allclose(p_s.sum(axis=-1), e_p, rtol=1e-10)
    np.testing.assert_allclose(a_s.sum(axis=-1), e_a, rtol=1e-10)
    n = shape[-1]
    np.testing.assert_allclose(a_s, (values - z_gt) ** 2 / n, rtol=1e-12)


def test_error_shares_hand_example():
    t_s, p_s, a_s = error_shares([1.0, 3.0], 0.0)  # z_col = 2
    np.testing.assert_allclose(a_s, [0.5, 4.5])
    np.testing.assert_allclose(p_s, [0.5, 0.5])
    np.testing.assert_allclose(t_s, [1.0, 3.0])


# --------------------------------------------------------------------------- coverage


def test_coverage_empty_and_single():
    assert coverage_area(np.zeros((0, 2))) == 0.0
    assert coverage_area([[0.3, -0.2]]) == pytest.approx(math.pi * R * R, rel=1e-12)
    assert coverage_area([[0.0, 0.0]], radius_m=0.1) == pytest.approx(math.pi * 0.01, rel=1e-12)


@pytest.mark.parametrize("d", [0.0, 1e-9, 0.003, 0.02, 0.05, 0.0731, 0.0999, 0.1, 0.2])
@pytest.mark.parametrize("angle", [0.0, 0.7, math.pi / 2, math.pi, -2.5])
def test_coverage_two_disks_matches_lens_formula(d, angle):
    c = np.array([0.11, -0.07])
    pts = np.array([c, c + d * np.array([math.cos(angle), math.sin(angle)])])
    assert coverage_area(pts, R) == pytest.approx(lens_union(d, R), rel=1e-9, abs=1e-15)


def test_coverage_coincident_centres_are_merged():
    pts = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.06, 0.0], [0.06, 0.0]])
    assert coverage_area(pts) == pytest.approx(lens_union(0.06, R), rel=1e-12)


def test_coverage_far_apart_is_sum_of_disks():
    g = np.arange(6) * 0.25
    pts = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    assert coverage_area(pts) == pytest.approx(len(pts) * math.pi * R * R, rel=1e-12)


def test_coverage_three_disks_vs_grid():
    pts = np.array([[0.0, 0.0], [0.06, 0.01], [0.025, 0.055]])
    exact = coverage_area(pts)
    assert exact == pytest.approx(grid_union_area(pts, R), rel=1e-3)
    assert exact < 3 * math.pi * R * R


def test_coverage_fully_covered_circle_vs_grid():
    # A centre disk whose boundary is entirely covered by six neighbours at 4 cm.
    ang = np.arange(6) * np.pi / 3
    pts = np.vstack([[0.0, 0.0], 0.04 * np.c_[np.cos(ang), np.sin(ang)]])
    assert coverage_area(pts) == pytest.approx(grid_union_area(pts, R), rel=1e-3)
    # removing the centre disk must not change the area
    assert coverage_area(pts) == pytest.approx(coverage_area(pts[1:]), rel=1e-12)


@pytest.mark.parametrize(("seed", "n", "side"), [(0, 10, 0.2), (1, 30, 0.3), (2, 40, 0.5)])
def test_coverage_random_vs_grid(seed, n, side):
    pts = np.random.default_rng(seed).uniform(0, side, size=(n, 2))
    assert coverage_area(pts) == pytest.approx(grid_union_area(pts, R), rel=1e-3)


def test_coverage_invariant_to_translation_and_order():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-0.15, 0.15, size=(25, 2))
    a = coverage_area(pts)
    assert coverage_area(pts[rng.permutation(25)]) == pytest.approx(a, rel=1e-12)
    assert coverage_area(pts + [0.3, -0.4]) == pytest.approx(a, rel=1e-10)


# --------------------------------------------------------------------------- links / network


@pytest.mark.parametrize("n", [5, 50, 300, 2500])
def test_link_pairs_matches_pdist(n):
    rng = np.random.default_rng(n)
    side = math.sqrt(n) * 0.06
    pts = rng.uniform(0, side, size=(n, 2))
    i, j = link_pairs(pts, 0.1)
    assert np.all(i < j)
    expect = np.argwhere(np.triu(squareform(pdist(pts)) < 0.1, k=1))
    np.testing.assert_array_equal(np.c_[i, j], expect)


@pytest.mark.parametrize("n_extra", [0, 2500])
def test_link_pairs_is_strict(n_extra):
    far = 100.0 + np.arange(n_extra)[:, None] * np.array([[1.0, 0.0]])
    pts = np.vstack([[[0.0, 0.0], [0.1, 0.0], [0.0, 0.0999]], far])
    i, j = link_pairs(pts, 0.1)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == [(0, 2)]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("n", "k"), [(10, 2.0), (40, 4.0), (100, 1.5), (400, 6.0)])
def test_network_metrics_match_networkx(seed, n, k):
    pos = random_geometric_positions(n, seed, k)
    g = nx_rgg(pos)
    m = network_metrics(pos)
    assert m["mean_degree"] == pytest.approx(2 * g.number_of_edges() / n, rel=1e-12)
    assert m["n_edges"] == g.number_of_edges()
    comps = list(nx.connected_components(g))
    assert m["giant_component"] == max(len(c) for c in comps)
    assert m["n_components"] == len(comps)
    assert m["n_outside_giant"] == n - m["giant_component"]
    i, j = link_pairs(pos)
    assert giant_component_size(i, j, n) == m["giant_component"]


def test_network_metrics_degenerate_sizes():
    m0 = network_metrics(np.zeros((0, 2)))
    assert m0["giant_component"] == 0 and m0["n_components"] == 0
    m1 = network_metrics([[0.0, 0.0]])
    assert m1 == {
        "mean_degree": 0.0,
        "n_edges": 0,
        "giant_component": 1,
        "n_components": 1,
        "n_outside_giant": 0,
        "n_isolated": 1,
        "lambda2": 0.0,
    }


def test_averaging_matrix_definition():
    a = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)
    w = averaging_matrix(a)
    expect = np.array([[1 / 2, 1 / 2, 0], [1 / 3, 1 / 3, 1 / 3], [0, 1 / 2, 1 / 2]])
    np.testing.assert_allclose(w, expect, rtol=1e-15)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)


def _direct_lambda2(adj: np.ndarray) -> float:
    mod = np.sort(np.abs(np.linalg.eigvals(averaging_matrix(adj))))[::-1]
    return float(mod[1])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lambda2_connected_below_one_and_matches_eigvals(seed):
    rng = np.random.default_rng(seed)
    # a chain with random offsets: always connected, in random node order
    x = np.cumsum(rng.uniform(0.02, 0.09, size=30))
    pts = np.c_[x, rng.uniform(-0.005, 0.005, 30)][rng.permutation(30)]
    m = network_metrics(pts)
    assert m["n_components"] == 1
    assert m["lambda2"] < 1.0 - 1e-6
    i, j = link_pairs(pts)
    adj = np.zeros((30, 30), dtype=bool)
    adj[i, j] = adj[j, i] = True
    assert m["lambda2"] == pytest.approx(_direct_lambda2(adj), abs=1e-9)
    assert second_eigenvalue(adj) == pytest.approx(m["lambda2"], abs=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lambda2_disconnected_is_one(seed):
    rng = np.random.default_rng(seed)
    pts = np.vstack([rng.uniform(0, 0.1, (8, 2)), rng.uniform(5, 5.1, (6, 2))])
    m = network_metrics(pts)
    assert m["n_components"] >= 2
    assert abs(m["lambda2"] - 1.0) < 1e-9


def test_lambda2_random_geometric_matches_eigvals():
    pos = random_geometric_positions(60, 9, 5.0)
    adj = nx.to_numpy_array(nx_rgg(pos), nodelist=range(60)).astype(bool)
    assert second_eigenvalue(adj) == pytest.approx(_direct_lambda2(adj), abs=1e-9)


def test_lambda2_complete_graph_is_zero():
    adj = ~np.eye(7, dtype=bool)
    assert second_eigenvalue(adj) == pytest.approx(0.0, abs=1e-12)
    assert second_eigenvalue(np.zeros((1, 1), dtype=bool)) == 0.0


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(("n", "p"), [(1, 0.0), (20, 0.02), (80, 0.015), (200, 0.01), (300, 0.05)])
def test_numpy_components_equal_networkx(seed, n, p):
    g = nx.gnp_random_graph(n, p, seed=seed)
    e = np.array(list(g.edges()), dtype=np.int64).reshape(-1, 2)
    labels = connected_component_labels(e[:, 0], e[:, 1], n)
    assert labels.shape == (n,)
    comps = list(nx.connected_components(g))
    assert len(np.unique(labels)) == len(comps)
    for c in comps:
        c = np.fromiter(c, dtype=np.int64)
        assert np.all(labels[c] == c.min())
    assert giant_component_size(e[:, 0], e[:, 1], n) == max(len(c) for c in comps)


def test_numpy_components_long_shuffled_path():
    rng = np.random.default_rng(3)
    order = rng.permutation(500)
    i, j = order[:-1], order[1:]  # one path through all nodes in random order
    labels = connected_component_labels(j, i, 500)
    assert np.all(labels == 0)
    assert giant_component_size(i[:249], j[:249], 500) == 250


# --------------------------------------------------------------------------- ROI / radial / time


def test_robots_in_roi_boundaries():
    h = 0.45
    pts = np.array(
        [
            [0.0, 0.0],
            [h, 0.0],
            [-h, h],
            [h, -h],
            [np.nextafter(h, 1.0), 0.0],
            [0.0, -np.nextafter(h, 1.0)],
            [2.0, 2.0],
        ]
    )
    assert robots_in_roi(pts) == 4
    assert robots_in_roi(pts, half_width_m=0.1) == 1
    assert robots_in_roi(np.zeros((0, 2))) == 0


def test_radial_distribution():
    pts = np.array([[0.01, 0.0], [0.0, 0.03], [0.3, 0.4], [0.69, 0.0], [1.0, 0.0]])
    counts, edges = radial_distribution(pts)
    np.testing.assert_allclose(edges, np.linspace(0, 0.7, 29))
    assert counts.sum() == 4  # 1.0 m is beyond the last edge
    assert counts[0] == 1 and counts[1] == 1 and counts[20] == 1 and counts[27] == 1
    counts, _ = radial_distribution(pts, center=(0.3, 0.4), bins=[0.0, 0.1, 1.0])
    np.testing.assert_array_equal(counts, [1, 4])


def test_time_to_threshold_hand_made():
    t = np.arange(6) * 2.0
    assert time_to_threshold(t, [5, 3, 0.5, 2, 0.5, 0.1], 1.0) == 8.0
    assert time_to_threshold(t, [0.1] * 6, 1.0) == 0.0
    assert time_to_threshold(t, [5, 0.1, 0.1, 0.1, 0.1, 3], 1.0) != time_to_threshold(
        t, [5, 0.1, 0.1, 0.1, 0.1, 0.3], 1.0
    )
    assert math.isnan(time_to_threshold(t, [5, 0.1, 0.1, 0.1, 0.1, 3], 1.0))
    assert time_to_threshold(t, [5, 5, 5, 5, 5, 0.3], 1.0) == 10.0
    assert time_to_threshold(t, [5, 0.1, np.nan, 0.1, 0.1, 0.1], 1.0) == 6.0
    assert time_to_threshold(t, [5, 1.0, 0.5, 0.5, 0.5, 0.5], 1.0) == 4.0  # equal != below
    assert math.isnan(time_to_threshold([], [], 1.0))
    with pytest.raises(ValueError):
        time_to_threshold(t, [1.0, 2.0], 1.0)
