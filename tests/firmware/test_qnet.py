"""The integer network and its agreement with the float actor (kilo_env.firmware.qnet)."""

from __future__ import annotations

import math

import numpy as np

from kilo_env.firmware.contract import Contract
from kilo_env.firmware.qnet import HIDDEN_Q, PRE_Q, QuantNet, tanh_q, tanh_table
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
