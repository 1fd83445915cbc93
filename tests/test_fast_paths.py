"""The compiled (numba) paths against the numpy reference paths.

No timings here (benchmarks/bench.py measures): every test checks that a fast path gives the
same result as the reference -- pairs, contacts, neighbour tables, observations, rewards,
components, whole trajectories -- and that large swarms never take an ``N x N`` path.
"""

from __future__ import annotations

import json
import os
import tracemalloc

import numpy as np
import pytest

from kilo_env import backend as kb
from kilo_env import pairs as nb
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim, resolve_contacts
from kilo_env.metrics import connected_component_labels
from kilo_env.observation import ObservationLayout, build_observations
from kilo_env.pairs import DENSE_MAX_N, default_method, pairs_within
from kilo_env.reward import REWARD_TERMS, in_giant_component, reward_shares

pytestmark = pytest.mark.skipif(not kb.HAVE_NUMBA, reason="numba is not installed")

STATE = ("pos", "heading", "leg_gain", "leg_noise", "estimate", "sample_count", "signal", "light",
         "light_prev", "last_action", "steps", "heard_count", "heard_sum", "nb_mask",
         "nb_dist_mm", "nb_estimate", "nb_signal")
RTOL = 1e-9
"""The backends may differ by floating-point rounding of the math library (on the machines
tested they agree bit for bit); a tolerance this tight still catches any real difference."""


def assert_close(a, b, name=""):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, name
    if a.dtype.kind in "biu":
        np.testing.assert_array_equal(a, b, err_msg=name)
    else:
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=1e-12, err_msg=name)


def random_actions(rng, b, n, n_signals=4):
    return np.stack([rng.integers(0, hi, size=(b, n)) for hi in (4, 6, n_signals)], -1)


def twin_sims(b, n, seed, **cfg):
    sims = {}
    for backend in ("numpy", "numba"):
        sim = SwarmSim(SwarmConfig(n_robots=n, **cfg), n_swarms=b, backend=backend)
        sim.reset(seed=seed)
        sims[backend] = sim
    return sims["numpy"], sims["numba"]


def assert_same_state(x: SwarmSim, y: SwarmSim) -> None:
    for name in STATE:
        assert_close(getattr(x, name), getattr(y, name), name)
    for u, v, name in zip(x.links, y.links, ("i", "j", "dist"), strict=True):
        assert_close(u, v, f"links.{name}")


# --------------------------------------------------------------------------- backend switch


def test_backend_switch_and_validation(monkeypatch, tmp_path):
    assert kb.get_backend() in kb.BACKENDS
    with kb.use_backend("numpy"):
        assert SwarmSim(SwarmConfig(n_robots=5)).backend == "numpy"
        assert default_method(10_000) == "tree" and default_method(40) == "dense"
    with kb.use_backend("numba"):
        assert SwarmSim(SwarmConfig(n_robots=5)).backend == "numba"
        assert default_method(40) == default_method(10_000) == "cells"
    with pytest.raises(ValueError, match="backend"):
        kb.set_backend("fortran")
    with pytest.raises(ValueError, match="backend"):
        SwarmSim(SwarmConfig(n_robots=5), backend="gpu")
    monkeypatch.setenv(kb.ENV_VAR, "numpy")
    assert kb._backend_from_env() == "numpy"
    monkeypatch.setenv(kb.ENV_VAR, "auto")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # no compiled kernels here
    assert kb._backend_from_env() == "numpy"
    if kb.HAVE_NUMBA:
        (tmp_path / kb.STAMP_NAME).write_text(json.dumps({"key": "another version's"}))
        assert kb._backend_from_env() == "numpy"
        (tmp_path / kb.STAMP_NAME).write_text(json.dumps({"key": kb.kernels_key()}))
        assert kb.kernels_cached() and kb._backend_from_env() == "numba"
    monkeypatch.setenv(kb.ENV_VAR, "cuda")
    with pytest.raises(ValueError, match=kb.ENV_VAR):
        kb._backend_from_env()
    monkeypatch.setenv(kb.THREADS_VAR, "0")
    with pytest.raises(ValueError, match=kb.THREADS_VAR):
        kb._threads_from_env()
    with pytest.raises(ValueError, match="threads"):
        kb.set_threads(0)


def test_prefer_compiled_takes_numba_in_auto_mode_only(monkeypatch):
    monkeypatch.setattr(kb, "_backend", "numpy")
    monkeypatch.setattr(kb, "_auto", True)
    monkeypatch.delenv(kb.ENV_VAR, raising=False)
    expected = "numba" if kb.HAVE_NUMBA else "numpy"
    assert kb.prefer_compiled() == expected and kb.get_backend() == expected
    assert os.environ.get(kb.ENV_VAR) == ("numba" if kb.HAVE_NUMBA else None)  # workers too
    monkeypatch.setattr(kb, "_auto", False)  # a backend the user chose is kept
    monkeypatch.setattr(kb, "_backend", "numpy")
    assert kb.prefer_compiled() == "numpy"


# --------------------------------------------------------------------------- pair search


@pytest.mark.parametrize("n", [2, 40, 48, 49, 120, DENSE_MAX_N, DENSE_MAX_N + 1, 700])
@pytest.mark.parametrize("radius", [0.037, 0.1, 0.3])
def test_cells_equal_the_numpy_search_bit_for_bit(n, radius):
    pos = np.random.default_rng(n).uniform(-0.6, 0.6, size=(3, n, 2))
    ref = pairs_within(pos, radius, method="dense" if n <= DENSE_MAX_N else "tree")
    got = pairs_within(pos, radius, method="cells")
    np.testing.assert_array_equal(got.i, ref.i)
    np.testing.assert_array_equal(got.j, ref.j)
    np.testing.assert_array_equal(got.dist, ref.dist)  # same formula as numpy for this N
    assert got.i.dtype == np.intp
    other = pairs_within(pos, radius, method="tree" if n <= DENSE_MAX_N else "dense")
    np.testing.assert_array_equal(other.i, ref.i)  # every method: the same (i, j) order
    np.testing.assert_allclose(other.dist, ref.dist, rtol=1e-12)


@pytest.mark.parametrize("brute_max", [0, 10_000])
def test_cell_list_and_all_pairs_kernels_agree(brute_max):
    # the kernel's two strategies (cell list / all pairs) at the same sizes
    pos = np.random.default_rng(7).uniform(-0.3, 0.3, size=(4, 90, 2))
    for mode in (nb.MODE_SQRT, nb.MODE_HYPOT):
        i, j, d = nb.pairs_batch(pos, 0.05, mode, brute_max)
        i0, j0, d0 = nb.pairs_batch(pos, 0.05, mode, 48)
        np.testing.assert_array_equal(i, i0)
        np.testing.assert_array_equal(j, j0)
        np.testing.assert_array_equal(d, d0)


def test_cells_with_outliers_coincident_and_non_finite_robots():
    rng = np.random.default_rng(3)
    pos = rng.uniform(-0.2, 0.2, size=(2, 300, 2))
    pos[0, 5] = (1e6, -3e5)  # far away: the grid grows its cells instead of its size
    pos[0, 7] = pos[0, 8]  # coincident
    pos[1, 9] = (np.nan, 0.0)  # pairs with nothing (its distances are NaN in numpy)
    pos[1, 11] = (np.inf, 0.0)
    finite = pos.copy()
    finite[1, [9, 11]] = (50.0, 50.0)
    for method, where in (("cells", pos), ("tree", finite), ("cells", finite)):
        p = pairs_within(where, 0.05, method=method)  # (the KD-tree refuses non-finite data)
        ref = pairs_within(where, 0.05, method="dense")
        np.testing.assert_array_equal(p.i, ref.i)
        np.testing.assert_array_equal(p.j, ref.j)
        np.testing.assert_allclose(p.dist, ref.dist, rtol=1e-12)
    p = pairs_within(pos, 0.05, method="cells")
    assert not np.isin([300 + 9, 300 + 11], np.concatenate([p.i, p.j])).any()
    assert (7, 8) in set(zip(p.i.tolist(), p.j.tolist(), strict=True))


# --------------------------------------------------------------------------- contacts


@pytest.mark.parametrize("n", [40, 300])
def test_contacts_numba_equal_numpy(n):
    rng = np.random.default_rng(n)
    side = 0.028 * np.sqrt(n)  # a jam: robots overlap everywhere
    pos = rng.uniform(-side / 2, side / 2, size=(3, n, 2))
    a, b = pos.copy(), pos.copy()
    resolve_contacts(a, 0.0165, backend="numpy")
    resolve_contacts(b, 0.0165, backend="numba")
    assert_close(a, b, "pos")
    for p in b:
        d = np.hypot(*(p[:, None] - p[None]).transpose(2, 0, 1))
        np.fill_diagonal(d, 1.0)
        assert d.min() >= 0.033 - 1e-8


def test_contacts_on_a_non_contiguous_view_land_in_place():
    pos = np.random.default_rng(1).uniform(-0.05, 0.05, size=(2, 20, 2))
    ref = pos.copy()
    resolve_contacts(ref, 0.0165, backend="numpy")
    big = np.zeros((2, 20, 4))
    big[..., ::2] = pos
    view = big[..., ::2]
    resolve_contacts(view, 0.0165, backend="numba")
    assert_close(view, ref)


# --------------------------------------------------------------------------- whole steps


@pytest.mark.parametrize(("b", "n", "steps"), [(2, 40, 300), (1, 300, 60), (3, 7, 200)])
def test_trajectories_match_over_many_steps(b, n, steps):
    x, y = twin_sims(b, n, seed=b + n)
    assert_same_state(x, y)
    rng = np.random.default_rng(n)
    layout = ObservationLayout(4, 8)
    for t in range(steps):
        a = random_actions(rng, b, n)
        x.step(a)
        y.step(a)
        if t % 25 == 0 or t == steps - 1:
            assert_same_state(x, y)
            assert_close(build_observations(x, layout, 300.0),
                         build_observations(y, layout, 300.0), "observations")
            rx, ry = reward_shares(x), reward_shares(y)
            assert list(rx) == list(ry)
            for k in rx:
                assert_close(rx[k], ry[k], k)


def test_ties_at_the_touching_distance_keep_numpy_order():
    # no distance noise: touching robots all report exactly min_distance_mm, and the K-nearest
    # tables must break the ties as numpy's stable lexsort does
    x, y = twin_sims(2, 30, seed=4, distance_noise_mm=0.0, init_spacing_m=0.033,
                     init_jitter_m=0.0, min_distance_mm=45.0)
    assert (x.nb_dist_mm == 45.0).sum() > 50
    assert_same_state(x, y)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = random_actions(rng, 2, 30)
        x.step(a)
        y.step(a)
    assert_same_state(x, y)


def test_partial_reset_and_fields_match():
    for field in ("radial", "moving", "bimodal"):
        x, y = twin_sims(3, 40, seed=9, field=field)
        rng = np.random.default_rng(1)
        for t in range(30):
            a = random_actions(rng, 3, 40)
            x.step(a)
            y.step(a)
            if t == 10:
                x.reset(swarms=[1])
                y.reset(swarms=[1])
        assert_same_state(x, y)


def test_backend_can_change_between_steps():
    x, y = twin_sims(2, 40, seed=5)
    rng = np.random.default_rng(5)
    for t in range(40):
        y.backend = "numba" if t % 2 else "numpy"
        a = random_actions(rng, 2, 40)
        x.step(a)
        y.step(a)
    assert_same_state(x, y)


def test_parallel_kernel_equals_serial():
    x, y = twin_sims(5, 40, seed=6)
    x.backend = "numba"
    rng = np.random.default_rng(6)
    old = kb.get_threads()
    try:
        for t in range(30):
            a = random_actions(rng, 5, 40)
            kb.set_threads(1)
            x.step(a)
            kb.set_threads(3 if t % 2 else 2)
            y.step(a)
    finally:
        kb.set_threads(old)
    assert_same_state(x, y)


def test_same_seed_same_trajectory_in_the_numba_backend():
    runs = []
    for _ in range(2):
        sim = SwarmSim(SwarmConfig(n_robots=60), n_swarms=2, backend="numba")
        sim.reset(seed=11)
        rng = np.random.default_rng(11)
        for _ in range(100):
            sim.step(random_actions(rng, 2, 60))
        runs.append({name: getattr(sim, name).copy() for name in STATE})
    for name in STATE:
        np.testing.assert_array_equal(runs[0][name], runs[1][name], err_msg=name)


# --------------------------------------------------------------------------- components, rewards


def test_components_union_find_equals_hook_and_jump():
    rng = np.random.default_rng(2)
    for n, e in ((1, 0), (50, 30), (500, 400), (2000, 2500)):
        i = rng.integers(0, n, size=e)
        j = rng.integers(0, n, size=e)
        with kb.use_backend("numpy"):
            ref = connected_component_labels(i, j, n)
        with kb.use_backend("numba"):
            got = connected_component_labels(i, j, n)
        np.testing.assert_array_equal(got, ref)
        assert got.dtype == ref.dtype == np.int64


def test_giant_component_and_reward_terms_on_the_same_state():
    sim = SwarmSim(SwarmConfig(n_robots=80, field="moving"), n_swarms=3, backend="numpy")
    sim.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(150):  # spread out: several components
        sim.step(random_actions(rng, 3, 80))
    giant = in_giant_component(sim)
    ref = reward_shares(sim, REWARD_TERMS)
    obs = build_observations(sim, ObservationLayout(4, 8), 500.0)
    sim.backend = "numba"
    np.testing.assert_array_equal(in_giant_component(sim), giant)
    assert not giant.all()
    got = reward_shares(sim, REWARD_TERMS)
    assert list(got) == list(ref)
    for k in ref:
        assert_close(got[k], ref[k], k)
    assert_close(build_observations(sim, ObservationLayout(4, 8), 500.0), obs)
    sub = reward_shares(sim, ("lost", "precision"))
    assert list(sub) == ["precision", "lost"]


# --------------------------------------------------------------------------- large swarms


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ten_thousand_robots_never_build_n_by_n(backend, monkeypatch):
    def no_dense(*args, **kwargs):
        raise AssertionError("the dense N x N search was used")

    monkeypatch.setattr(nb, "_pairs_dense", no_dense)
    n = 10_000
    assert default_method(n, backend) == ("cells" if backend == "numba" else "tree")
    sim = SwarmSim(SwarmConfig(n_robots=n), backend=backend)
    rng = np.random.default_rng(0)
    a = random_actions(rng, 1, n)
    sim.reset(seed=0)
    sim.step(a)  # compile / warm up
    tracemalloc.start()
    try:
        sim.step(random_actions(rng, 1, n))
        obs = build_observations(sim, ObservationLayout(4, 8), 1200.0)
        shares = reward_shares(sim)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert obs.shape == (1, n, ObservationLayout(4, 8).size) and np.isfinite(obs).all()
    assert shares["lost"].shape == (1, n)
    assert sim.links.n > 5 * n  # the dense start patch: ~20 links per robot
    assert peak < 200 * 2**20, peak  # an N x N float64 array alone would be 763 MiB


# --------------------------------------------------------------------------- the bench module


def test_bench_arguments_and_summary_without_timing():
    import argparse

    from kilo_env.benchmarks import bench

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(["--rows", "env", "scaling", "--quick", "--no-peers"])
    assert args.rows == ["env", "scaling"] and args.quick and args.no_peers
    fake = {
        "env": {"kilo": {"rate": 2e5}, "mpe2": {"rate": 1e3}},
        "vecenv": {"kilo": {"rate": 5e5, "what": "KiloVecEnv"}, "vmas": None},
        "big": {"kilo": {"rate": 2e5, "peak_rss_bytes": 2**29, "method": "cells"}},
        "scaling": {"growth": 100.0, "nlogn_growth": 200.0},
        "training": {"env_share": 0.1},
    }
    rows = {r["row"].split(",")[0]: r for r in bench.summarise(fake)}
    assert [r["met"] for r in bench.summarise(fake)] == [True, False, None, True, True, True,
                                                         True]
    assert rows["env 1x40 (PettingZoo API)"]["ratio"] == pytest.approx(2.0)
    assert rows["1 swarm x 10"]["ratio"] == pytest.approx(2.0)


def test_bench_coldstart_row_summary_and_report_without_timing():
    """The coldstart row (``--rows coldstart``) is summarised against its 15 s target and
    printed with both caches; no process is started here."""
    import io

    from kilo_env.benchmarks import bench

    run = {"import_s": 1.0, "first_step_s": 9.0, "cpu_s": 10.5, "wall_s": 10.2, "notice": True}
    fake = {"machine": {"nproc": 2, "cpu": "x", "python": "3", "numpy": "2", "numba": "0",
                        "backend": "numba", "load_start": 1.0},
            "coldstart": {"cold": dict(run), "warm": dict(run, first_step_s=0.5),
                          "cold_runs": [run]}}
    (row,) = bench.summarise(fake)
    assert row["row"].startswith("cold start") and row["ratio"] == pytest.approx(1.5)
    assert row["met"] is True
    fake["coldstart"]["cold"]["first_step_s"] = 20.0
    assert bench.summarise(fake)[0]["met"] is False
    out = io.StringIO()
    bench.print_report(fake, file=out)
    assert "coldstart (numba), cold cache" in out.getvalue()
    assert "coldstart (numba), warm cache" in out.getvalue()
    fake["coldstart"].update(mode="auto", warmups=[{"wall_s": 50.0, "cpu_s": 41.0}, None])
    fake["coldstart"]["cold"]["backend"] = "numpy"
    out = io.StringIO()
    bench.print_report(fake, file=out)
    text = out.getvalue()
    assert "coldstart (auto), cold cache" in text and "s on numpy" in text
    assert "background compile took 50.0 s (41.0 s of CPU)" in text
    assert "background compile did not finish" in text


def test_a_kernel_called_with_constants_compiles_once():
    """A kernel called from compiled code with a constant argument, or a counter that starts
    at 0 and goes round a loop, is compiled once for the plain type (numba alone compiles a
    literal copy too: a third of the cold start); one that needs the literal still gets it."""
    from kilo_env.backend import njit

    @njit
    def add(a, k):
        return a, a[0] + k

    @njit
    def constant(a):
        return add(a, 0)[1]

    @njit
    def counter(a):
        c = 0
        for _ in range(a.shape[0]):
            a, c = add(a, c)
        return c

    @njit
    def pick(t, k):
        return t[k]

    @njit
    def mixed():
        return pick((1, 2.5), 1)

    a = np.ones(3, np.int64)
    assert constant(a) == 1 and counter(a) == 3
    assert [str(sig[1]) for sig in add.signatures] == ["int64"]
    assert mixed() == 2.5  # a heterogeneous tuple index must stay a literal
def test_bench_moving_row_summary_without_timing():
    from kilo_env.benchmarks import bench

    assert "moving" in bench.ROWS
    cases = [{"swarms": 1, "robots": 10, "ratio": 1.6}, {"swarms": 16, "robots": 40, "ratio": 2.5}]
    rows = bench.summarise({"moving": {"cases": cases}})
    assert [r["met"] for r in rows] == [True, False]
    assert rows[0]["ratio"] == pytest.approx(2.0 / 1.6)
    assert "ParallelEnv 1x10" in rows[0]["row"] and "KiloVecEnv 16x40" in rows[1]["row"]


def test_a_cold_kernel_cache_gets_one_notice(tmp_path, monkeypatch):
    """The first numba use in a process with an empty kernel cache prints one line (the
    first run compiles for about a minute and would look hung); a warm cache prints none."""
    import io

    from kilo_env import backend

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(backend, "_noticed", False)
    out = io.StringIO()
    assert backend.compile_notice(out) is backend.HAVE_NUMBA
    assert backend.compile_notice(out) is False  # once per process
    if backend.HAVE_NUMBA:
        assert out.getvalue().count("compiling the simulation's kernels") == 1
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "core.step-1.py311.nbi").write_bytes(b"")
    monkeypatch.setattr(backend, "_noticed", False)
    warm = io.StringIO()
    assert backend.compile_notice(warm) is False and warm.getvalue() == ""
