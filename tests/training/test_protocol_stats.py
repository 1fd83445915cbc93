"""The protocol's statistics (kilo_env.training.protocol): a hand computation on a tiny table,
the bootstrap's coverage on a synthetic distribution, seeding and bad input. No SB3 needed."""

from __future__ import annotations

import numpy as np
import pytest

from kilo_env.training.protocol import (
    aggregate_iqm,
    aggregate_mean,
    poi_ci,
    probability_of_improvement,
    stratified_bootstrap_ci,
)

# 4 samples (seed x episode) on 2 fields; lower is better
X = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
Y = np.array([[2.0, 25.0], [5.0, 5.0]])


def test_statistics_of_a_tiny_table_by_hand():
    # mean of the field means: (2.5 + 25) / 2
    assert aggregate_mean(X) == pytest.approx(13.75)
    # IQM: the 8 pooled values sorted 1 2 3 4 10 20 30 40, 2 dropped at each end: 3 4 10 20
    assert aggregate_iqm(X) == pytest.approx(9.25)
    # field 0: x in 1..4 against y in {2, 5}: x < y for (1,2) (1,5) (2,5) (3,5) (4,5), one tie
    # (2,2): (5 + 0.5) / 8; field 1: 10 and 20 below 25, nothing below 5: 2 / 8
    assert probability_of_improvement(X, Y) == pytest.approx((5.5 / 8 + 2 / 8) / 2)
    assert probability_of_improvement(Y, X) == pytest.approx(1 - (5.5 / 8 + 2 / 8) / 2)
    assert probability_of_improvement(X, X) == pytest.approx(0.5)
    # IQM with 5 values per stratum: floor(10 / 4) = 2 cut at each end
    five = np.array([[1.0, 6.0], [2.0, 7.0], [3.0, 8.0], [4.0, 9.0], [5.0, 100.0]])
    assert aggregate_iqm(five) == pytest.approx(np.mean([3, 4, 5, 6, 7, 8]))


def test_point_estimates_agree_with_rliable_metrics():
    """rliable's definitions (higher is better there: scores negated for the PoI)."""
    metrics = pytest.importorskip("rliable.metrics")
    rng = np.random.default_rng(3)
    x, y = rng.gamma(2.0, size=(15, 8)), rng.gamma(2.2, size=(5, 8))
    y[0, 0] = x[0, 0]  # a tie
    assert aggregate_mean(x) == pytest.approx(metrics.aggregate_mean(x))
    assert aggregate_iqm(x) == pytest.approx(metrics.aggregate_iqm(x))
    assert probability_of_improvement(x, y) == pytest.approx(
        metrics.probability_of_improvement(-x, -y))


def test_stratified_bootstrap_interval_covers_the_known_mean_at_about_95_percent():
    """200 synthetic tables, fields with very different means (0, 5, 10, 20; unit normal
    noise; 20 samples per field, a little more than 3 seeds x 5 episodes); the true aggregate
    mean is 8.75. A percentile bootstrap with 20 samples per stratum covers slightly less
    than 95 % (measured 93.8 % over 2,000 tables: its variance is (n-1)/n of the true); over
    200 tables the share covered has a binomial sd of ~1.7 %, so [0.89, 0.98] is ~3 sd
    around it. A bootstrap that ignored the strata (pooling fields) covers ~100 % here (the
    field means' spread widens it) and fails the upper bound; one too narrow fails the
    lower."""
    rng = np.random.default_rng(2021)
    mu = np.array([0.0, 5.0, 10.0, 20.0])
    hits = 0
    for rep in range(200):
        table = mu + rng.normal(size=(20, 4))
        lo, hi = stratified_bootstrap_ci(table, "mean", seed=rep, reps=1000)
        hits += lo <= mu.mean() <= hi
    assert 0.89 <= hits / 200 <= 0.98, hits


def test_poi_interval_contains_its_point_and_separates_clear_cases():
    rng = np.random.default_rng(5)
    better, worse = rng.normal(0.0, 1.0, (15, 4)), rng.normal(3.0, 1.0, (5, 4))
    lo, hi = poi_ci(better, worse, seed=0, reps=2000)
    assert 0.9 < lo <= probability_of_improvement(better, worse) <= hi <= 1.0
    same = rng.normal(0.0, 1.0, (15, 4))
    lo, hi = poi_ci(same, rng.normal(0.0, 1.0, (15, 4)), seed=0, reps=2000)
    assert lo < 0.5 < hi


def test_bootstrap_is_reproducible_from_its_seed():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(10, 3))
    assert stratified_bootstrap_ci(a, "iqm", seed=4) == stratified_bootstrap_ci(a, "iqm", seed=4)
    assert stratified_bootstrap_ci(a, "iqm", seed=4) != stratified_bootstrap_ci(a, "iqm", seed=5)
    np.random.default_rng(1).random()  # a draw elsewhere changes nothing
    assert poi_ci(a, a[:4] + 0.1, seed=9, reps=500) == poi_ci(a, a[:4] + 0.1, seed=9, reps=500)


@pytest.mark.parametrize("call, match", [
    (lambda: aggregate_mean(np.array([1.0, 2.0])), "array"),
    (lambda: aggregate_iqm(np.array([[1.0, np.nan]])), "NaN"),
    (lambda: probability_of_improvement(X, Y[:, :1]), "fields"),
    (lambda: stratified_bootstrap_ci(X, "mean", reps=10), "reps"),
    (lambda: stratified_bootstrap_ci(X, "median"), "statistic"),
    (lambda: poi_ci(X, Y, size=1.5), "interval"),
])
def test_bad_input_is_refused_naming_it(call, match):
    with pytest.raises(ValueError, match=match):
        call()
