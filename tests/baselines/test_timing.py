"""Durations in seconds: the controllers' time constants and the paper controller's Fig. 5
end values do not depend on the control step ``dt_s``."""

from __future__ import annotations

import numpy as np
import pytest

import kilo_env
from kilo_env.actions import Motion, Update
from kilo_env.baselines import make_policy
from kilo_env.timing import per_step, steps_of


def test_steps_of_and_per_step():
    assert steps_of(2.0, 1.0) == 2 and steps_of(2.0, 0.1) == 20 and steps_of(0.3, 0.1) == 3
    assert steps_of(0.2, 1.0) == 1  # a positive duration lasts at least one step
    assert steps_of(0.0, 1.0, minimum=0) == 0 and steps_of(1.25, 0.5) == 3  # halves round up
    assert per_step(2.0, 0.1) == pytest.approx(0.2)
    for bad in (float("nan"), -1.0, float("inf")):
        with pytest.raises(ValueError, match="duration"):
            steps_of(bad, 1.0)
    with pytest.raises(ValueError, match="dt_s"):
        steps_of(1.0, 0.0)
    with pytest.raises(ValueError, match="rate"):
        per_step(-2.0, 1.0)


@pytest.mark.parametrize("dt_s", [1.0, 0.25])
def test_walk_and_sample_periods_are_seconds(dt_s):
    """A random-walk choice once per second (the motion is kept in between), one own sample
    per second, whatever the step."""
    env = kilo_env.parallel_env(n_robots=12, max_cycles=400, dt_s=dt_s)
    policy = make_policy("diffusion", env=env)
    obs, _ = env.reset(seed=0)
    policy.reset(0, 12)
    k = round(1.0 / dt_s)
    acts = []
    for _ in range(8 * k):
        a = policy.act(np.stack([obs[x] for x in env.agents]))
        acts.append(a)
        obs, *_ = env.step(dict(zip(env.agents, a, strict=True)))
    acts = np.array(acts)  # (T, N, 3)
    motion, update = acts[..., 0], acts[..., 1]
    for block in motion.reshape(8, k, 12):
        assert (block == block[0]).all()  # one choice per second
    assert np.isin(motion, [Motion.FORWARD, Motion.LEFT, Motion.RIGHT]).all()
    sampled = update != Update.HOLD
    assert sampled.sum(axis=0).tolist() == [8] * 12  # one sample per second
    assert sampled[::k].all()


def test_the_paper_controller_gives_the_same_results_at_every_dt():
    """Issue 17's check (benchmarks/dt_invariance.py): at dt_s = 1, 0.5 and 0.25, 10 seeds
    each, the dispersion radius and mean degree at 180 s, E_P at 400 s and the end values of
    the full scenario agree within 3 standard errors of their difference."""
    from kilo_env.benchmarks import dt_invariance

    values = dt_invariance.measure([1.0, 0.5, 0.25], seeds=10, workers=2)
    rows = dt_invariance.compare(values, sigmas=3.0)
    assert len(rows) == 2 * len(dt_invariance.QUANTITIES)
    bad = [r for r in rows if not r["ok"]]
    assert not bad, bad
