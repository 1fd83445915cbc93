"""The leg drive: how each robot moves under its motion primitive in one control step.

Owns: the numpy reference :func:`drive` (differential leg drive with per-robot calibration
and piecewise-constant leg noise, ``substeps`` exact arcs, contacts resolved after every
substep), the leg-noise schedule (:func:`noise_draws`, :func:`redraw_slots`),
:class:`MotionParams` and the numba kernels :func:`swarm_velocities` / :func:`substep` (one
swarm; the step driver resolves contacts between substeps as :func:`drive` does).

The leg noise: each robot's two leg factors ``U(-a, a)`` (``SwarmConfig.motion_noise``) hold
for ``T = SwarmConfig.motion_noise_ticks`` physics ticks (``motion_noise_tau_s`` rounded to
whole ticks) and are redrawn at the ticks ``t`` with ``t % T == 0``, ``t`` counted from the
swarm's reset (tick ``steps * substeps + sub`` of substep ``sub``; a reset starts a new
interval). The current factors persist across control steps (``SwarmSim.leg_noise``). Every
step draws ``R = noise_draws(cfg)`` candidates per robot, the most redraws any step can hold;
a swarm uses the first of them that its redraws in the step need, in tick order, and the rest
go unused (a fixed draw count per step, whatever the phase of each swarm).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from kilo_env.actions import Motion
from kilo_env.backend import njit
from kilo_env.contacts import resolve_contacts


class MotionParams(NamedTuple):
    """The scalars of the leg drive."""

    forward: float  # leg speed of FORWARD [m/s]
    v_turn: float  # leg speed of the moving leg when turning [m/s]
    wheelbase: float
    h: float  # substep [s]
    substeps: int
    noise_ticks: int  # ticks between leg-noise redraws (SwarmConfig.motion_noise_ticks)


def params(cfg) -> MotionParams:
    """The leg drive parameters of a :class:`~kilo_env.config.SwarmConfig`."""
    return MotionParams(float(cfg.forward_speed_mps), float(cfg.turn_rate_radps * cfg.wheelbase_m),
                        float(cfg.wheelbase_m), float(cfg.physics_tick_s), int(cfg.substeps),
                        int(cfg.motion_noise_ticks))


def _legs(cfg, motion: np.ndarray, leg_gain: np.ndarray, noise: np.ndarray):
    """``(v, omega, turning, safe_omega)`` of every robot for leg noise ``noise`` (B, N, 2)."""
    v_turn = cfg.turn_rate_radps * cfg.wheelbase_m
    legs = np.zeros(motion.shape + (2,))  # (left, right) leg speeds [m/s]
    legs[motion == Motion.FORWARD] = cfg.forward_speed_mps
    legs[motion == Motion.LEFT] = (0.0, v_turn)
    legs[motion == Motion.RIGHT] = (v_turn, 0.0)
    legs *= leg_gain * (1.0 + noise)
    v = legs.mean(axis=-1)
    omega = (legs[..., 1] - legs[..., 0]) / cfg.wheelbase_m
    turning = np.abs(omega) > 1e-12
    return v, omega, turning, np.where(turning, omega, 1.0)


def noise_draws(cfg) -> int:
    """Leg-noise candidates drawn per robot and control step: the most interval starts that
    ``substeps`` consecutive ticks can hold, ``ceil(substeps / motion_noise_ticks)`` (1 by
    default; ``substeps`` when the noise is redrawn every tick)."""
    return -(-int(cfg.substeps) // int(cfg.motion_noise_ticks))


def redraw_slots(cfg, steps: np.ndarray) -> np.ndarray:
    """``(B, substeps)``: at each substep of the step that swarms at ``steps`` control steps
    since their reset now take, the index (into this step's ``noise_draws(cfg)`` candidates)
    of the leg noise redrawn there, or -1 where the current noise holds."""
    ticks = np.asarray(steps, dtype=np.int64)[:, None] * cfg.substeps + np.arange(cfg.substeps)
    starts = ticks % cfg.motion_noise_ticks == 0
    return np.where(starts, np.cumsum(starts, axis=1) - 1, -1)


def drive(cfg, pos: np.ndarray, heading: np.ndarray, motion: np.ndarray, leg_gain: np.ndarray,
          leg_noise: np.ndarray, unoise: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Move every robot one control step (``pos`` in place); returns the new heading.
    ``leg_noise``: the current per-leg noise ``(B, N, 2)``, redrawn in place from the
    candidates ``unoise`` ``(B, N, R, 2)``, ``R = noise_draws(cfg)``, where
    :func:`redraw_slots` of ``steps`` (control steps since each swarm's reset) says (numpy
    reference)."""
    h = cfg.physics_tick_s
    slots = redraw_slots(cfg, steps)
    v = omega = turning = safe_omega = None
    for sub in range(cfg.substeps):
        col = slots[:, sub]
        new = np.flatnonzero(col >= 0)
        if new.size:
            leg_noise[new] = unoise[new, :, col[new]]
        if new.size or sub == 0:
            v, omega, turning, safe_omega = _legs(cfg, motion, leg_gain, leg_noise)
        th0 = heading
        th1 = th0 + omega * h
        arc = v / safe_omega
        dx = np.where(turning, arc * (np.sin(th1) - np.sin(th0)), v * h * np.cos(th0))
        dy = np.where(turning, arc * (np.cos(th0) - np.cos(th1)), v * h * np.sin(th0))
        pos[..., 0] += dx
        pos[..., 1] += dy
        heading = np.mod(th1 + np.pi, 2 * np.pi) - np.pi
        resolve_contacts(pos, cfg.radius_m, backend="numpy")
    return heading


@njit(cache=True, inline="always")
def swarm_velocities(s, prm, actions, leg_gain, leg_noise, v_lin, omega, arc, turning):
    """Speed, turn rate and arc radius of every robot of swarm ``s`` with the leg noise
    ``leg_noise[s]``."""
    for k in range(leg_gain.shape[1]):
        m = actions[s, k, 0]
        if m == 1:
            l0 = prm.forward
            l1 = prm.forward
        elif m == 2:
            l0 = 0.0
            l1 = prm.v_turn
        elif m == 3:
            l0 = prm.v_turn
            l1 = 0.0
        else:
            l0 = 0.0
            l1 = 0.0
        l0 = l0 * (leg_gain[s, k, 0] * (1.0 + leg_noise[s, k, 0]))
        l1 = l1 * (leg_gain[s, k, 1] * (1.0 + leg_noise[s, k, 1]))
        v_lin[k] = (l0 + l1) / 2.0
        om = (l1 - l0) / prm.wheelbase
        omega[k] = om
        t = abs(om) > 1e-12
        turning[k] = t
        arc[k] = v_lin[k] / (om if t else 1.0)


@njit(cache=True, inline="always")
def substep(step, prm, p, th, v_lin, omega, arc, turning, th_prev, sin_prev, cos_prev):
    """Substep ``step`` of one swarm: ``p`` ``(N, 2)`` and ``th`` ``(N,)`` in place."""
    two_pi = 2 * np.pi
    h = prm.h
    for k in range(p.shape[0]):
        th0 = th[k]
        th1 = th0 + omega[k] * h
        if turning[k]:
            if step == 0 or th0 != th_prev[k]:
                s0 = np.sin(th0)
                c0 = np.cos(th0)
            else:  # th0 is last substep's th1: reuse its sine and cosine
                s0 = sin_prev[k]
                c0 = cos_prev[k]
            s1 = np.sin(th1)
            c1 = np.cos(th1)
            p[k, 0] += arc[k] * (s1 - s0)
            p[k, 1] += arc[k] * (c0 - c1)
            th_prev[k] = th1
            sin_prev[k] = s1
            cos_prev[k] = c1
        elif v_lin[k] != 0.0:
            if step == 0 or th0 != th_prev[k]:
                c0 = np.cos(th0)
                s0 = np.sin(th0)
                th_prev[k] = th0
                sin_prev[k] = s0
                cos_prev[k] = c0
            else:  # going straight, the heading rarely changes (by rounding only)
                c0 = cos_prev[k]
                s0 = sin_prev[k]
            vh = v_lin[k] * h
            p[k, 0] += vh * c0
            p[k, 1] += vh * s0
        # else: a stopped robot moves by exactly 0 (x + 0.0 == x)
        t = th1 + np.pi
        if not (t >= 0.0 and t < two_pi):  # np.mod(t, 2 pi) is t itself there
            t = np.mod(t, two_pi)
        th[k] = t - np.pi
