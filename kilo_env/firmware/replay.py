"""Recorded env trajectories replayed through the firmware's C and its Python twins.

- :func:`record` plays seeded episodes of a policy on the env and keeps every robot's float
  observation (and the policy's action).
- :func:`replay_paper`: the recorded observations as robot integers
  (:meth:`Contract.robot_trajectory`), fed to ``PaperController`` (decoded, with the
  thresholds of :func:`robot_paper_params` and the firmware's 16-bit draws) and to the host
  build of ``paper.c`` with the same draws; the actions of both, step for step.
- :func:`replay_ppo`: the same observations through the float policy (on the env's floats),
  the integer reference :class:`~kilo_env.firmware.qnet.QuantNet` and the host build of
  ``mlp.c``, all three with the same seeded 16-bit uniforms for the components the export
  samples (the float policy draws from its own probabilities with them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from kilo_env.firmware.build import run_host_replay
from kilo_env.firmware.contract import DRAW_SCALE, DRAWS, QuantisedDraws

__all__ = ["Agreement", "Recording", "record", "replay_paper", "replay_ppo"]


@dataclass(frozen=True)
class Recording:
    """Seeded episodes: ``obs`` ``(E, T, N, D)`` float32, ``actions`` ``(E, T, N, 3)``."""

    seeds: tuple[int, ...]
    obs: np.ndarray
    actions: np.ndarray


def record(env: Any, policy: Any, seeds: tuple[int, ...], steps: int) -> Recording:
    """``steps`` steps of ``policy`` on ``env`` for every seed (every robot every step)."""
    obs_all, act_all = [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        agents = list(env.agents)
        policy.reset(seed, len(agents))
        o_ep, a_ep = [], []
        for _ in range(steps):
            if not env.agents:
                break
            o = np.stack([obs[a] for a in agents])
            act = np.asarray(policy.act(o), dtype=np.int64)
            o_ep.append(o)
            a_ep.append(act)
            obs, _, _, _, _ = env.step({a: act[i] for i, a in enumerate(agents)})
        obs_all.append(np.stack(o_ep))
        act_all.append(np.stack(a_ep))
    t = min(len(o) for o in obs_all)
    return Recording(tuple(seeds), np.stack([o[:t] for o in obs_all]),
                     np.stack([a[:t] for a in act_all]))


@dataclass(frozen=True)
class Agreement:
    """Actions of the replays ``(E, T, N, 3)``: ``c`` (host build), ``ref`` (its Python
    reference), and for learned policies ``float`` (the float policy)."""

    c: np.ndarray
    ref: np.ndarray
    float: np.ndarray | None = None

    @property
    def robot_steps(self) -> int:
        return int(np.prod(self.c.shape[:3]))

    @property
    def c_vs_ref(self) -> int:
        """Robot-steps on which the C took the reference's action (all three parts)."""
        return int((self.c == self.ref).all(axis=-1).sum())

    @property
    def ref_vs_float(self) -> float:
        """Fraction of robot-steps on which the integer reference took the float policy's
        action (all three parts)."""
        if self.float is None:
            return float("nan")
        return float((self.ref == self.float).all(axis=-1).mean())

    def per_part(self) -> list[float]:
        """Integer vs float agreement of motion, update rule and signal."""
        if self.float is None:
            return []
        return [float((self.ref[..., k] == self.float[..., k]).mean()) for k in range(3)]


def replay_paper(project: Any, rec: Recording) -> tuple[Agreement, np.ndarray, np.ndarray]:
    """Replay ``rec`` through ``PaperController`` and the host build of ``project`` (a paper
    export); ``(agreement, q, u)`` with the integer observations and draws used."""
    from kilo_env.baselines.paper import PaperController

    contract = project.contract
    q_all, u_all, ref_all = [], [], []
    for e, seed in enumerate(rec.seeds):
        q = contract.robot_trajectory(rec.obs[e])
        n = q.shape[1]
        ctl = PaperController(project.replay_params, contract.layout)
        ctl.reset(seed, n)
        draws = QuantisedDraws(ctl.rng)
        ctl.rng = draws
        acts = []
        for t in range(q.shape[0]):
            acts.append(ctl.act(contract.from_robot(q[t])))
        q_all.append(q)
        u_all.append(np.stack(draws.log))
        ref_all.append(np.stack(acts))
    c_all = [run_host_replay(project.out, q, u) for q, u in zip(q_all, u_all, strict=True)]
    return (Agreement(np.stack(c_all), np.stack(ref_all)), np.stack(q_all),
            np.stack(u_all))


def replay_ppo(project: Any, rec: Recording, seed: int = 0) -> tuple[Agreement, np.ndarray]:
    """Replay ``rec`` (recorded with any policy) through the float policy, the integer
    reference and the host build of ``project`` (a ppo export), with uniforms from
    ``seed``; ``(agreement, q)``."""
    from kilo_env.firmware.qnet import sample_float

    contract = project.contract
    policy = project.ppo_policy
    qnet = project.qnet
    rng = np.random.default_rng(seed)
    q_all, ref_all, c_all, fl_all = [], [], [], []
    for e in range(len(rec.seeds)):
        q = contract.robot_trajectory(rec.obs[e])
        t, n, d = q.shape
        u = rng.integers(0, DRAW_SCALE, size=(t, n, DRAWS), dtype=np.int64)
        fl = np.empty((t, n, 3), dtype=np.int64)
        for k in range(t):
            probs = policy.probabilities(rec.obs[e][k])
            for j, p in enumerate(probs):
                fl[k, :, j] = (sample_float(p, u[k, :, j]) if qnet.sampled[j]
                               else np.argmax(p, axis=1))
        fl_all.append(fl)
        ref_all.append(qnet.act(q.reshape(-1, d), u.reshape(-1, DRAWS)).reshape(t, n, 3))
        c_all.append(run_host_replay(project.out, q, u))
        q_all.append(q)
    return (Agreement(np.stack(c_all), np.stack(ref_all), np.stack(fl_all)),
            np.stack(q_all))
