"""The leg drive: how each robot moves under its motion primitive in one control step.

Owns: the numpy reference :func:`drive` (differential leg drive with per-robot calibration
and leg noise redrawn every step or every substep, ``substeps`` exact arcs, contacts resolved
after every substep),
:class:`MotionParams` and the numba kernels :func:`swarm_velocities` / :func:`substep` (one
swarm; the step driver resolves contacts between substeps as :func:`drive` does).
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


def params(cfg) -> MotionParams:
    """The leg drive parameters of a :class:`~kilo_env.config.SwarmConfig`."""
    return MotionParams(float(cfg.forward_speed_mps), float(cfg.turn_rate_radps * cfg.wheelbase_m),
                        float(cfg.wheelbase_m), float(cfg.dt_s / cfg.substeps), int(cfg.substeps))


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
    """Leg-noise draws per robot and control step: 1, or one per substep
    (``motion_noise_redraw="substep"``)."""
    return int(cfg.substeps) if cfg.motion_noise_redraw == "substep" else 1


def drive(cfg, pos: np.ndarray, heading: np.ndarray, motion: np.ndarray, leg_gain: np.ndarray,
          unoise: np.ndarray) -> np.ndarray:
    """Move every robot one control step (``pos`` in place); returns the new heading.
    ``unoise``: the per-leg noise ``U(-a, a)`` ``(B, N, R, 2)``, ``R = noise_draws(cfg)``:
    one draw for the whole step, or one per substep (numpy reference)."""
    h = cfg.dt_s / cfg.substeps
    v, omega, turning, safe_omega = _legs(cfg, motion, leg_gain, unoise[..., 0, :])
    for sub in range(cfg.substeps):
        if sub > 0 and unoise.shape[-2] > 1:
            v, omega, turning, safe_omega = _legs(cfg, motion, leg_gain, unoise[..., sub, :])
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
def swarm_velocities(s, prm, actions, leg_gain, unoise, r, v_lin, omega, arc, turning):
    """Speed, turn rate and arc radius of every robot of swarm ``s`` with the leg noise
    ``unoise[s, :, r]``."""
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
        l0 = l0 * (leg_gain[s, k, 0] * (1.0 + unoise[s, k, r, 0]))
        l1 = l1 * (leg_gain[s, k, 1] * (1.0 + unoise[s, k, r, 1]))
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
