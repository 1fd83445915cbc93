"""The estimate update rules: what each robot's estimate becomes under the rule it chose.

Owns: the numpy reference :func:`update_estimates`, :class:`EstimateParams` and the numba
kernel :func:`update_swarm` (one swarm, the same formulas in the same order).

Rules (:class:`~kilo_env.actions.Update`): keep; restart from the sample; running mean of own
samples; the alpha-mix of sample and heard estimates; neighbour memory; the firmware mix.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kilo_env.actions import Update
from kilo_env.backend import njit


class EstimateParams(NamedTuple):
    """The scalars of the update rules, with their complements precomputed once."""

    alpha: float
    c_alpha: float  # 1 - alpha
    mem: float  # neighbour memory
    c_mem: float  # 1 - memory
    w_nb: float  # firmware neighbour weight
    c_mw: float  # 1 - memory - weight


def params(cfg) -> EstimateParams:
    """The update rule parameters of a :class:`~kilo_env.config.SwarmConfig`."""
    m, w = cfg.neighbour_memory, cfg.firmware_neighbour_weight
    return EstimateParams(float(cfg.alpha), float(1.0 - cfg.alpha), float(m), float(1.0 - m),
                          float(w), float(1.0 - m - w))


def update_estimates(cfg, rule: np.ndarray, z: np.ndarray, s: np.ndarray,
                     heard_count: np.ndarray, heard_sum: np.ndarray,
                     sample_count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """New ``(estimate, sample_count)`` of every robot under ``rule`` ``(B, N)``, from its
    estimate ``z``, its sample ``s`` and the estimates it heard (numpy reference)."""
    n = heard_count
    heard = n > 0
    nb_mean = np.where(heard, heard_sum / np.maximum(n, 1), z)
    restart = rule == Update.SAMPLE_RESTART
    add = rule == Update.SAMPLE_MEAN
    count = np.where(restart, 1, np.where(add, sample_count + 1, sample_count))
    m, w = cfg.neighbour_memory, cfg.firmware_neighbour_weight
    candidates = (
        z,
        s,
        z + (s - z) / np.maximum(count, 1),
        cfg.alpha * z + (1.0 - cfg.alpha) * (s + heard_sum) / (1.0 + n),
        np.where(heard, m * z + (1.0 - m) * nb_mean, z),
        np.where(heard, m * z + w * nb_mean + (1.0 - m - w) * s, m * z + (1.0 - m) * s),
    )
    return np.choose(rule, candidates), count


@njit(cache=True, inline="always")
def update_swarm(s, prm, actions, estimate, light, heard_count, heard_sum, sample_count,
                 new_est, new_cnt):
    """:func:`update_estimates` for swarm ``s`` into ``new_est``, ``new_cnt`` (numba)."""
    for k in range(estimate.shape[1]):
        rule = actions[s, k, 1]
        z = estimate[s, k]
        sv = light[s, k]
        nh = heard_count[s, k]
        hs = heard_sum[s, k]
        cnt = sample_count[s, k]
        if rule == 1:
            cnt = 1
        elif rule == 2:
            cnt = cnt + 1
        if rule == 0:
            v = z
        elif rule == 1:
            v = sv
        elif rule == 2:
            v = z + (sv - z) / max(cnt, 1)
        elif rule == 3:
            v = prm.alpha * z + prm.c_alpha * (sv + hs) / (1.0 + nh)
        elif rule == 4:
            if nh > 0:
                v = prm.mem * z + prm.c_mem * (hs / max(nh, 1))
            else:
                v = z
        else:
            if nh > 0:
                v = prm.mem * z + prm.w_nb * (hs / max(nh, 1)) + prm.c_mw * sv
            else:
                v = prm.mem * z + prm.c_mem * sv
        new_est[s, k] = v
        new_cnt[s, k] = cnt
