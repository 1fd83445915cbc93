"""The integer network and its agreement with the float actor (kilo_env.firmware.qnet)."""

from __future__ import annotations

import math

import numpy as np

from kilo_env.firmware.contract import Contract
from kilo_env.firmware.qnet import (
    HIDDEN_Q,
    PRE_Q,
    QuantNet,
    exp_q,
    exp_table,
    sample_float,
    sample_q,
    tanh_q,
    tanh_table,
)
from kilo_env.observation import ObservationLayout


def test_tanh_table():
    t = tanh_table()
    assert t[0] == 0 and t[-1] == HIDDEN_Q and (np.diff(t) >= 0).all()
    y = np.arange(-8 * PRE_Q, 8 * PRE_Q, 37)
    got = tanh_q(y, t) / HIDDEN_Q
    assert np.abs(got - np.tanh(y / PRE_Q)).max() < 2e-3
    np.testing.assert_array_equal(tanh_q(-y, t), -tanh_q(y, t))


def test_integer_network_tracks_the_float_one():
    rng = np.random.default_rng(0)
    lay = ObservationLayout(4, 8)
    contract = Contract(lay, 100, 1.0, 300.0)
    d = lay.size
    layers = [[rng.normal(0, 1 / math.sqrt(d), (16, d)), rng.normal(0, 0.1, 16), True],
              [rng.normal(0, 0.25, (14, 16)), rng.normal(0, 0.1, 14), False]]
    mean, std = rng.uniform(0, 0.5, d), rng.uniform(0.05, 0.5, d)
    net = QuantNet._build(contract, mean, std, 10.0, "episode", None, layers, (4, 6, 4))
    lo, hi = contract.bounds()
    q = rng.integers(lo, hi + 1, size=(500, d))
    x = np.clip((contract.from_robot(q) - mean) / std, -10, 10)
    np.testing.assert_allclose(net.inputs(q) / 1024, x, atol=2e-3)
    h = np.tanh(x @ layers[0][0].T + layers[0][1])
    logits = h @ layers[1][0].T + layers[1][1]
    assert np.abs(net.logits(q) / 65536 - logits).max() < 0.05
    acts = net.act(q)
    want = np.stack([logits[:, :4].argmax(1), logits[:, 4:10].argmax(1),
                     logits[:, 10:].argmax(1)], axis=1)
    assert (acts == want).all(axis=1).mean() > 0.9


def test_exp_table_and_the_integer_sampler_follow_the_softmax():
    table = exp_table()
    assert table[0] == 32768 and table[-1] == 0 and (np.diff(table) <= 0).all()
    d = np.arange(0, 12 * 65536, 101)
    assert np.abs(exp_q(d, table) / 32768 - np.exp(-d / 65536)).max() < 1e-3
    rng = np.random.default_rng(1)
    logits = rng.normal(0, 2, (4000, 4))
    probs = np.exp(logits - logits.max(1, keepdims=True))
    probs /= probs.sum(1, keepdims=True)
    u = rng.integers(0, 65536, 4000)
    q = sample_q(np.rint(logits * 65536).astype(np.int64), u, table)
    f = sample_float(probs, u)
    assert (q == f).mean() > 0.995  # the same uniform: the same value but at a boundary
    # the draws follow the probabilities: the frequency of each value over many uniforms
    one = np.tile(np.rint(logits[:1] * 65536).astype(np.int64), (65536, 1))
    counts = np.bincount(sample_q(one, np.arange(65536), table), minlength=4) / 65536
    np.testing.assert_allclose(counts, probs[0], atol=1e-3)
    u_max = np.full(1, 65535)
    assert sample_q(np.array([[0, -10**7, -10**7, 0]]), u_max, table)[0] == 3  # never past


def test_relative_levels_are_the_float_views_difference():
    """The integer network's step 0 gives, in estimate units, what the policy's relative view
    gives in floats (levels against the own estimate, absent neighbours 0)."""
    from kilo_env.training.common import transform_observations

    rng = np.random.default_rng(2)
    lay = ObservationLayout(4, 8)
    contract = Contract(lay, 100, 1.0, 300.0)
    d = lay.size
    layers = [[rng.normal(0, 0.1, (14, d)), rng.normal(0, 0.1, 14), False]]
    net = QuantNet._build(contract, np.zeros(d), np.ones(d), 10.0, "episode", None, layers,
                          (4, 6, 4), levels="relative")
    lo, hi = contract.bounds()
    q = rng.integers(lo, hi + 1, size=(300, d))
    view = transform_observations(contract.from_robot(q), "episode", 1.0, 1.0, "relative",
                                  lay)
    moved = net.rel_ref >= 0
    np.testing.assert_allclose(net.levels_view(q)[:, moved] / (32 * 1023), view[:, moved],
                               atol=1e-6)
    blocks = [lay.own_size + k * lay.neighbour_size for k in range(8)]
    nb_est = [b + lay.neighbour_offsets["estimate"] for b in blocks]
    present = q[:, [b + lay.neighbour_offsets["present"] for b in blocks]]
    assert 0 < (present == 0).mean() < 1
    assert (view[:, nb_est][present == 0] == 0).all()
    assert (net.levels_view(q)[:, nb_est][present == 0] == 0).all()
    assert (view[:, lay.own_offsets["estimate"]] == 0).all()
