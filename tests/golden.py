"""Golden trajectories: seeded episodes recorded once, replayed by ``tests/test_golden.py``.

Run ``python tests/golden.py`` to (re)write ``tests/data/golden.npz``; do that only when a
change of trajectories is intended and explained.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).parent / "data" / "golden.npz"


def _paper_policy(env):
    try:
        from kilo_env.baselines import make_policy
    except ImportError:  # the layout before the one-name redesign
        from kilo_env.baselines import make_policy
    return make_policy("paper", env=env)


def trajectories(backend: str) -> dict[str, np.ndarray]:
    """Arrays of three seeded runs on ``backend``: random actions in a ParallelEnv, the
    paper's controller, and a 3-swarm VecEnv with local rewards and auto-resets."""
    import kilo_env
    from kilo_env import backend as kb
    from kilo_env.vec_env import KiloVecEnv

    out: dict[str, np.ndarray] = {}
    with kb.use_backend(backend):
        env = kilo_env.parallel_env(n_robots=30, field="ramp", max_cycles=60)
        obs, _ = env.reset(seed=7)
        rng = np.random.default_rng(3)
        nvec = env.action_space(env.agents[0]).nvec
        obs_rows, rewards, pos = [], [], []
        while env.agents:
            acts = {a: rng.integers(0, nvec) for a in env.agents}
            obs, rew, _, _, _ = env.step(acts)
            obs_rows.append(np.stack(list(obs.values())))
            rewards.append(np.array(list(rew.values())))
            pos.append(env.positions)
        out["random_obs"] = np.stack(obs_rows)
        out["random_rewards"] = np.stack(rewards)
        out["random_pos"] = np.stack(pos)

        env = kilo_env.parallel_env(n_robots=40, field="radial", max_cycles=250)
        obs, _ = env.reset(seed=11)
        policy = _paper_policy(env)
        policy.reset(11, len(env.possible_agents))
        pos, est = [], []
        while env.agents:
            stacked = np.stack([obs[a] for a in env.agents])
            acts = policy.act(stacked)
            obs, _, _, _, _ = env.step(dict(zip(env.agents, acts, strict=True)))
            pos.append(env.positions)
            est.append(env.estimates)
        out["paper_pos"] = np.stack(pos)
        out["paper_est"] = np.stack(est)
        m = env.metrics()
        out["paper_metrics"] = np.array([m[k] for k in sorted(m)], dtype=np.float64)

        venv = KiloVecEnv(n_swarms=3, n_robots=12, max_cycles=25, reward="local",
                          field="gaussian")
        venv.seed(5)
        obs = venv.reset()
        rng = np.random.default_rng(9)
        vobs, vrew, vdone = [obs], [], []
        for _ in range(60):
            a = rng.integers(0, venv.action_space.nvec, size=(venv.num_envs, 3))
            obs, rew, done, _ = venv.step(a)
            vobs.append(obs)
            vrew.append(rew)
            vdone.append(done)
        out["vec_obs"] = np.stack(vobs)
        out["vec_rewards"] = np.stack(vrew)
        out["vec_dones"] = np.stack(vdone)
        out["vec_pos"] = venv.sim.pos.copy()
    return out


def record() -> None:
    arrays = {}
    for backend in ("numpy", "numba"):
        for key, value in trajectories(backend).items():
            arrays[f"{backend}/{key}"] = value
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN, **arrays)
    print(f"wrote {GOLDEN} ({len(arrays)} arrays)")


if __name__ == "__main__":
    record()
