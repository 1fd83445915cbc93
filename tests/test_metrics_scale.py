"""The sparse metrics (no N x N array) against the dense definitions they replace.

The dense references live here, not in the package: the adjacency matrix, ``eigvalsh`` of
D^-1/2 (I + A) D^-1/2 (and ``eigvals`` of the averaging matrix itself), NetworkX components,
and the vectorised union-of-disks area on all pairs. Every sparse path is compared on small
random swarms, with the edge cases (1 robot, no links, several components, duplicate
centres, graphs whose most negative eigenvalue decides lambda2).
"""

from __future__ import annotations

import math
import tracemalloc

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp

from kilo_env import backend as kb
from kilo_env import metrics as km
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.measure import COVER_RADIUS_M, LINK_RANGE_M, swarm_link_pairs, swarm_metrics

R = 0.05

# --------------------------------------------------------------------------- dense references


def dense_adjacency(pts: np.ndarray, r: float = 0.1) -> np.ndarray:
    diff = pts[:, None, :] - pts[None, :, :]
    adj = np.einsum("ijk,ijk->ij", diff, diff) < r * r
    np.fill_diagonal(adj, False)
    return adj


def dense_lambda2(adj: np.ndarray) -> float:
    """The definition: second largest eigenvalue modulus of D^-1 (I + A), via its symmetric
    similar matrix (as metrics.second_eigenvalue did before it went sparse)."""
    n = adj.shape[0]
    if n <= 1:
        return 0.0
    m = adj.astype(float)
    np.fill_diagonal(m, 1.0)
    s = 1.0 / np.sqrt(m.sum(axis=1))
    eig = np.linalg.eigvalsh(s[:, None] * m * s[None, :])
    return float(np.sort(np.abs(eig))[::-1][1])


def direct_lambda2(adj: np.ndarray) -> float:
    """The same from the non-symmetric averaging matrix itself."""
    m = adj.astype(float)
    np.fill_diagonal(m, 1.0)
    w = m / m.sum(axis=1, keepdims=True)
    return float(np.sort(np.abs(np.linalg.eigvals(w)))[::-1][1])


def dense_union_area(pts: np.ndarray, r: float) -> float:
    """Green's theorem on all pairs (an N x N distance matrix), identical centres merged."""
    pts = np.unique(pts, axis=0)
    n = len(pts)
    diff = pts[None, :, :] - pts[:, None, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    total = 0.0
    for a in range(n):
        near = np.flatnonzero((dist[a] < 2 * r) & (np.arange(n) != a))
        if near.size == 0:
            total += math.pi * r * r
            continue
        half = np.arccos(dist[a, near] / (2 * r))
        phi = np.arctan2(diff[a, near, 1], diff[a, near, 0])
        start = np.mod(phi - half, 2 * np.pi)
        end = start + 2 * half
        wrap = end > 2 * np.pi
        start = np.concatenate([start, np.zeros(wrap.sum())])
        end = np.concatenate([np.minimum(end, 2 * np.pi), end[wrap] - 2 * np.pi])
        order = np.argsort(start)
        merged = []
        for s, e in zip(start[order], end[order], strict=True):
            if merged and s <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], e)
            else:
                merged.append([s, e])
        cx, cy = pts[a]
        covered = sum(0.5 * (r * r * (e - s) + r * (cx * (math.sin(e) - math.sin(s))
                                                    - cy * (math.cos(e) - math.cos(s))))
                      for s, e in merged)
        total += math.pi * r * r - covered
    return float(total)


def nx_components(adj: np.ndarray) -> list[int]:
    return sorted((len(c) for c in nx.connected_components(nx.from_numpy_array(adj))),
                  reverse=True)


def pairs_of(adj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.nonzero(np.triu(adj, 1))
    return i.astype(np.int64), j.astype(np.int64)


def geometric(n: int, seed: int, mean_degree: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    side = math.sqrt(n * math.pi * 0.1**2 / mean_degree)
    return rng.uniform(-side / 2, side / 2, size=(n, 2))


def hex_patch(n: int, spacing: float, seed: int) -> np.ndarray:
    k = int(math.ceil(math.sqrt(n))) + 2
    a, b = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1))
    pts = np.c_[(a + 0.5 * b).ravel(), (b * math.sqrt(3) / 2).ravel()] * spacing
    pts = pts[np.argsort(np.hypot(*pts.T), kind="stable")[:n]]
    return pts + np.random.default_rng(seed).uniform(-0.004, 0.004, pts.shape)


def giant(pts: np.ndarray) -> np.ndarray:
    adj = dense_adjacency(pts)
    comps = list(nx.connected_components(nx.from_numpy_array(adj)))
    keep = np.sort(np.fromiter(max(comps, key=len), dtype=np.int64))
    return pts[keep]


@pytest.fixture
def sparse_always(monkeypatch):
    """Every lambda2 takes the sparse path (even for a handful of nodes)."""
    monkeypatch.setattr(km, "DENSE_EIG_MAX_N", 1)


# --------------------------------------------------------------------------- lambda2


@pytest.mark.parametrize(("n", "seed", "k"), [(600, 0, 8.0), (800, 1, 20.0), (700, 2, 45.0),
                                              (1000, 3, 12.0)])
def test_sparse_lambda2_matches_dense_on_random_geometric_graphs(n, seed, k):
    pts = giant(geometric(n, seed, k))
    m = len(pts)
    assert m > km.DENSE_EIG_MAX_N  # the sparse path
    adj = dense_adjacency(pts)
    i, j = km.link_pairs(pts, 0.1)
    got = km.second_eigenvalue_of_pairs(i, j, m)
    assert got == pytest.approx(dense_lambda2(adj), abs=1e-10)
    assert km.network_metrics(pts)["lambda2"] == got
    assert km.second_eigenvalue(adj) == got  # dense input beyond the dense size: sparse too
    assert km.second_eigenvalue(sp.csr_matrix(adj)) == got


@pytest.mark.parametrize("seed", [0, 1])
def test_sparse_lambda2_matches_dense_on_a_start_patch(seed):
    pts = hex_patch(700, 0.04, seed)
    adj = dense_adjacency(pts)
    got = km.second_eigenvalue_of_pairs(*pairs_of(adj), len(pts))
    assert got == pytest.approx(dense_lambda2(adj), abs=1e-10)


def _graphs() -> dict[str, np.ndarray]:
    out = {}
    out["path"] = nx.to_numpy_array(nx.path_graph(40)).astype(bool)
    out["cycle"] = nx.to_numpy_array(nx.cycle_graph(31)).astype(bool)
    out["star"] = nx.to_numpy_array(nx.star_graph(30)).astype(bool)
    out["complete"] = nx.to_numpy_array(nx.complete_graph(25)).astype(bool)
    out["bipartite"] = nx.to_numpy_array(nx.complete_bipartite_graph(12, 12)).astype(bool)
    out["grid"] = nx.to_numpy_array(nx.grid_2d_graph(9, 11)).astype(bool)
    out["barbell"] = nx.to_numpy_array(nx.barbell_graph(15, 6)).astype(bool)
    out["two_nodes"] = np.array([[False, True], [True, False]])
    out["tree"] = nx.to_numpy_array(nx.random_labeled_tree(60, seed=3)).astype(bool)
    out["gnp"] = nx.to_numpy_array(nx.gnp_random_graph(80, 0.2, seed=4)).astype(bool)
    return out


@pytest.mark.parametrize("name", sorted(_graphs()))
def test_sparse_lambda2_matches_dense_on_special_graphs(name, sparse_always):
    adj = _graphs()[name]
    assert nx.is_connected(nx.from_numpy_array(adj))
    got = km.second_eigenvalue_of_pairs(*pairs_of(adj), adj.shape[0])
    want = dense_lambda2(adj)
    assert got == pytest.approx(want, abs=1e-10)
    assert got == pytest.approx(direct_lambda2(adj), abs=1e-9)


def test_lambda2_the_negative_end_decides_complete_bipartite(sparse_always):
    # K_{m,m}: D^-1 (I + A) has eigenvalues 1, 1/(m+1) and (1-m)/(m+1): the modulus of the
    # negative one is lambda2, and mu2 * max(D) > 2 sends it to the eigsh branch.
    m = 12
    adj = nx.to_numpy_array(nx.complete_bipartite_graph(m, m)).astype(bool)
    got = km.second_eigenvalue_of_pairs(*pairs_of(adj), 2 * m)
    assert got == pytest.approx((m - 1) / (m + 1), abs=1e-10)


def test_sparse_lambda2_of_a_big_star_and_a_long_path():
    # a star does not coarsen by matching (the neighbourhood aggregation takes over); its
    # lambda2 is exactly 1/2 (D^-1 (I + A): 1, 1/2 (m - 1 times), 1/(m + 1) - 1/2)
    m = 2000
    leaves = np.arange(1, m + 1)
    assert km.second_eigenvalue_of_pairs(np.zeros(m, dtype=np.int64), leaves, m + 1) == (
        pytest.approx(0.5, abs=1e-9))
    adj = nx.to_numpy_array(nx.path_graph(1200)).astype(bool)  # mu2 ~ 1e-6
    got = km.second_eigenvalue_of_pairs(*pairs_of(adj), 1200)
    assert got == pytest.approx(dense_lambda2(adj), abs=1e-12)


def test_sparse_lambda2_edge_cases(sparse_always):
    assert km.second_eigenvalue_of_pairs([], [], 0) == 0.0
    assert km.second_eigenvalue_of_pairs([], [], 1) == 0.0
    assert km.second_eigenvalue_of_pairs([], [], 700) == 1.0  # no links at all
    # several components: exactly 1 (the eigenvalue 1 once per component)
    adj = np.zeros((30, 30), dtype=bool)
    adj[:10, :10] = adj[10:, 10:] = True
    np.fill_diagonal(adj, False)
    assert km.second_eigenvalue_of_pairs(*pairs_of(adj), 30) == 1.0
    assert dense_lambda2(adj) == pytest.approx(1.0, abs=1e-12)
    # duplicate and reversed edges count once, as in the adjacency matrix
    i, j = pairs_of(nx.to_numpy_array(nx.cycle_graph(20)).astype(bool))
    once = km.second_eigenvalue_of_pairs(i, j, 20)
    assert km.second_eigenvalue_of_pairs(np.r_[i, j, i], np.r_[j, i, j], 20) == pytest.approx(
        once, abs=1e-12)


def test_dense_and_sparse_agree_at_the_threshold():
    pts = giant(geometric(900, 7, 10.0))[: km.DENSE_EIG_MAX_N + 40]
    pts = giant(pts)
    adj = dense_adjacency(pts)
    i, j = pairs_of(adj)
    n = len(pts)
    if n <= km.DENSE_EIG_MAX_N:
        pytest.skip("the cut swarm fell apart below the threshold")
    assert km.second_eigenvalue_of_pairs(i, j, n) == pytest.approx(dense_lambda2(adj), abs=1e-10)


def test_dense_path_is_bit_for_bit_the_reference():
    pts = geometric(300, 5, 9.0)
    adj = dense_adjacency(pts)
    assert km.second_eigenvalue_of_pairs(*pairs_of(adj), 300) == dense_lambda2(adj)
    assert km.second_eigenvalue(adj) == dense_lambda2(adj)


# --------------------------------------------------------------------------- components


@pytest.mark.parametrize(("n", "seed", "k"), [(1, 0, 1.0), (50, 1, 0.5), (900, 2, 3.0),
                                              (2600, 3, 4.0)])
def test_network_metrics_match_dense_references(n, seed, k):
    pts = geometric(n, seed, k)
    adj = dense_adjacency(pts)
    m = km.network_metrics(pts)
    comps = nx_components(adj)
    assert m["n_edges"] == int(adj.sum() // 2)
    assert m["mean_degree"] == pytest.approx(adj.sum() / n, rel=1e-12)
    assert m["giant_component"] == comps[0]
    assert m["n_components"] == len(comps)
    assert m["n_outside_giant"] == n - comps[0]
    want = dense_lambda2(adj) if n <= 1000 else 1.0  # the big ones are disconnected
    assert m["lambda2"] == pytest.approx(want, abs=1e-10)
    given = km.network_metrics(pts, pairs=pairs_of(adj))
    assert given == m


def test_network_metrics_no_links():
    pts = np.arange(700)[:, None] * np.array([[1.0, 0.0]])
    m = km.network_metrics(pts)
    assert m == {"mean_degree": 0.0, "n_edges": 0, "giant_component": 1, "n_components": 700,
                 "n_outside_giant": 699, "n_isolated": 700, "lambda2": 1.0}


@pytest.mark.skipif(not kb.HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("n", [2100, 4000])
def test_link_pairs_cell_list_matches_tree(n):
    pts = geometric(n, n, 6.0)
    with kb.use_backend("numba"):
        i, j = km.link_pairs(pts, 0.1)
    with kb.use_backend("numpy"):
        i2, j2 = km.link_pairs(pts, 0.1)
    np.testing.assert_array_equal(i, i2)
    np.testing.assert_array_equal(j, j2)
    assert i.dtype == j.dtype == np.int64


# --------------------------------------------------------------------------- coverage


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize(("n", "seed", "k"), [(300, 0, 4.0), (600, 1, 20.0), (1200, 2, 8.0)])
def test_coverage_matches_dense_union(backend, n, seed, k):
    if backend == "numba" and not kb.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    pts = geometric(n, seed, k)
    assert n > km.DENSE_COVERAGE_MAX_N  # the sparse path
    want = dense_union_area(pts, R)
    with kb.use_backend(backend):
        got = km.coverage_area(pts, R)
        assert got == pytest.approx(want, rel=1e-12)
        # the simulation's link list as pairs: a superset (range 0.12 > 2 r) is fine
        assert km.coverage_area(pts, R, pairs=km.link_pairs(pts, 0.12)) == pytest.approx(
            want, rel=1e-12)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_coverage_merges_duplicates_and_covers_patches(backend):
    if backend == "numba" and not kb.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    pts = hex_patch(400, 0.04, 1)
    dup = np.vstack([pts, pts[:50], pts[:10]])  # 60 repeated centres
    with kb.use_backend(backend):
        a = km.coverage_area(pts, R)
        assert a == pytest.approx(dense_union_area(pts, R), rel=1e-12)
        assert km.coverage_area(dup, R) == pytest.approx(a, rel=1e-12)
        far = np.arange(300)[:, None] * np.array([[1.0, 0.0]])  # no pair intersects
        assert km.coverage_area(far, R) == pytest.approx(300 * math.pi * R * R, rel=1e-12)


def test_small_coverage_is_the_reference():
    pts = geometric(200, 3, 6.0)
    assert km.coverage_area(pts, R) == km._coverage_reference(pts, R)


# --------------------------------------------------------------------------- measure


def _sim(n: int, steps: int, seed: int = 0, **cfg) -> SwarmSim:
    sim = SwarmSim(SwarmConfig(n_robots=n, **cfg), n_swarms=2)
    sim.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        a = np.stack([rng.integers(0, hi, size=(2, n)) for hi in (4, 6, 4)], axis=-1)
        sim.step(a)
    return sim


@pytest.mark.parametrize(("n", "steps"), [(40, 3), (300, 2), (600, 2)])
def test_swarm_metrics_match_the_dense_definitions(n, steps):
    sim = _sim(n, steps)
    for swarm in (0, 1):
        pos = sim.pos[swarm]
        adj = dense_adjacency(pos, LINK_RANGE_M)
        i, j = swarm_link_pairs(sim, swarm)
        np.testing.assert_array_equal(np.c_[i, j], np.c_[pairs_of(adj)])
        m = swarm_metrics(sim, swarm)
        comps = nx_components(adj)
        assert m["mean_degree"] == pytest.approx(adj.sum() / n, rel=1e-12)
        assert m["giant_component"] == comps[0]
        assert m["n_components"] == len(comps)
        assert m["robots_outside_giant"] == n - comps[0]
        assert m["robots_isolated"] == int(np.count_nonzero(adj.sum(axis=1) == 0))
        assert m["lambda2"] == pytest.approx(dense_lambda2(adj), abs=1e-10)
        assert m["coverage_area_m2"] == pytest.approx(dense_union_area(pos, COVER_RADIUS_M),
                                                      rel=1e-12)


def test_swarm_metrics_link_at_the_comm_range_and_cover_with_their_own_search():
    sim = _sim(300, 1, r_comm_m=0.07)  # links at 7 cm: the network is the 7 cm graph, the
    pos = sim.pos[1]  # coverage (disks of 5 cm, touching at 10 cm) searches its own pairs
    assert LINK_RANGE_M == 0.10
    adj = dense_adjacency(pos, 0.07)
    m = swarm_metrics(sim, 1)
    assert m["mean_degree"] == pytest.approx(adj.sum() / 300, rel=1e-12)
    assert m["lambda2"] == pytest.approx(dense_lambda2(adj), abs=1e-10)
    assert m["coverage_area_m2"] == pytest.approx(dense_union_area(pos, COVER_RADIUS_M),
                                                  rel=1e-12)


# --------------------------------------------------------------------------- memory


def test_network_metrics_of_a_big_connected_swarm_stay_sparse():
    pts = hex_patch(20_000, 0.04, 2)
    i, j = km.link_pairs(pts, 0.1)
    km.network_metrics(pts[:600], pairs=km.link_pairs(pts[:600], 0.1))  # compile first
    km.coverage_area(pts[:600], R)
    tracemalloc.start()
    try:
        net = km.network_metrics(pts, pairs=(i, j))
        cov = km.coverage_area(pts, R, pairs=(i, j))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert net["n_components"] == 1 and 0.99 < net["lambda2"] < 1.0
    assert cov > 0.5 * 20_000 * 0.04**2
    assert peak < 80 * 2**20, peak  # one 20,000 x 20,000 float64 array alone is 3 GiB


# --------------------------------------------------------------------------- the bench row


def test_bench_metrics_row_summary_and_flag():
    import argparse

    from kilo_env.benchmarks import bench

    assert "metrics" in bench.ROWS
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--rows", "metrics", "--metrics-1m"])
    assert args.rows == ["metrics"] and args.metrics_1m
    fake = {"metrics": {"runs": [
        {"n": 10_000, "median_s": 0.1, "peak_rss_bytes": 2**28},
        {"n": 1_000_000, "median_s": 20.0, "peak_rss_bytes": 2**31},
    ]}}
    rows = bench.summarise(fake)
    assert [r["met"] for r in rows] == [True, False, True]
    assert rows[0]["ratio"] == pytest.approx(5.0) and rows[1]["ratio"] == pytest.approx(0.5)
