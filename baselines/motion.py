"""Motion behaviours shared by the controllers: the random walk and consensus-based
phototaxis (CBPT), both vectorised over robots with per-robot state in numpy arrays.

Every function takes its random numbers as arguments (uniforms in [0, 1), one per robot), so
the caller draws a fixed-size block per step and robot ``i``'s behaviour never depends on
another robot's row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kilo_env.actions import Motion
from kilo_env.checks import number_above, number_at_least, number_in
from kilo_env.timing import steps_of

__all__ = ["CBPT", "CBPTParams", "random_walk"]


def random_walk(u: np.ndarray) -> np.ndarray:
    """One random-walk step per robot from uniforms ``u``: FORWARD with probability 1/2,
    LEFT 1/4, RIGHT 1/4 [FW]. Returns int64 motions."""
    return np.where(u < 0.5, Motion.FORWARD,
                    np.where(u < 0.75, Motion.LEFT, Motion.RIGHT)).astype(np.int64)


@dataclass(frozen=True)
class CBPTParams:
    """Consensus-based phototaxis [paper; FW]. Light quantities in sensor units, durations in
    seconds, converted to control steps of ``dt_s`` by :func:`kilo_env.timing.steps_of`."""

    stop_band: float = 50.0
    """Stop and stay while ``|s - ref| <`` this [FW: 50]."""
    change_threshold: float = 20.0
    """The light "really changed" when ``|s - s_last| >`` this [FW: 20]."""
    turn_s: float = 2.0
    """Length of every turn [s] [FW: ~2 s]."""
    forward_after_turn_s: float = 0.2
    """Forward motion that follows the turn made because the error rose ("turn right, then go
    forward") [s] [FW: one forward burst of 200 ms]; at least one step."""
    lost_s: float = 8.0
    """Unchanged-light forward motion before a random turn [s] [FW: 40 unchanged steps, each
    a forward burst of 200 ms]."""
    p_turn_right: float = 180.0 / 256.0
    """Probability that the random turn goes right (else left) [FW: byte draw < 180]."""
    dt_s: float = 1.0
    """The env's control step [s]: one CBPT decision per step."""

    def __post_init__(self) -> None:
        number_at_least("stop_band", self.stop_band, 0)
        number_at_least("change_threshold", self.change_threshold, 0)
        number_above("turn_s", self.turn_s, 0)
        number_at_least("forward_after_turn_s", self.forward_after_turn_s, 0)
        number_above("lost_s", self.lost_s, 0)
        number_in("p_turn_right", self.p_turn_right, 0.0, 1.0)
        number_above("dt_s", self.dt_s, 0)

    @property
    def turn_steps(self) -> int:
        """Control steps of every turn."""
        return steps_of(self.turn_s, self.dt_s)

    @property
    def forward_after_turn_steps(self) -> int:
        """Forward control steps after the turn made because the error rose."""
        return steps_of(self.forward_after_turn_s, self.dt_s,
                        minimum=1 if self.forward_after_turn_s > 0 else 0)

    @property
    def lost_steps(self) -> int:
        """Unchanged-light forward control steps before a random turn."""
        return steps_of(self.lost_s, self.dt_s)


class CBPT:
    """Per-robot CBPT state machine for ``n`` robots (only the robots passed as ``active``
    advance).

    Each active step, for a robot with light ``s`` and reference ``ref`` (its estimate):

    1. if a turn is under way it continues (then the forward steps that follow it);
    2. else if ``e = |s - ref| < stop_band``: STOP;
    3. else if ``|s - s_last| > change_threshold``: remember ``s``; FORWARD if ``e`` fell
       below the last remembered error, else RIGHT for ``turn_s`` then FORWARD for
       ``forward_after_turn_s``; remember ``e``; the unchanged count restarts;
    4. else FORWARD and count; after ``lost_s`` of such steps, a random turn (RIGHT with
       ``p_turn_right`` else LEFT) for ``turn_s``, and the count restarts.

    (Durations in seconds, as control steps of ``params.dt_s``: one decision per step.)

    A robot's first active step after :meth:`start` remembers its current ``s`` and ``e``.
    """

    def __init__(self, params: CBPTParams, n: int):
        self.params = params
        self.n = n
        self._turn_steps = params.turn_steps
        self._forward_steps = params.forward_after_turn_steps
        self._lost_steps = params.lost_steps
        self.fresh = np.ones(n, dtype=bool)
        self.s_last = np.zeros(n)
        self.e_last = np.zeros(n)
        self.unchanged = np.zeros(n, dtype=np.int64)
        self.turn_left = np.zeros(n, dtype=np.int64)
        self.turn_motion = np.full(n, int(Motion.RIGHT), dtype=np.int64)
        self.forward_left = np.zeros(n, dtype=np.int64)

    def start(self, robots: np.ndarray) -> None:
        """(Re)start CBPT for the robots in the bool mask ``robots`` (state cleared)."""
        self.fresh[robots] = True
        self.unchanged[robots] = 0
        self.turn_left[robots] = 0
        self.forward_left[robots] = 0

    def step(self, active: np.ndarray, s: np.ndarray, ref: np.ndarray,
             u_turn: np.ndarray) -> np.ndarray:
        """Motions ``(n,)`` int64 for the bool mask ``active`` (STOP elsewhere); ``s`` light and
        ``ref`` reference [sensor units], ``u_turn`` uniforms for the random-turn side."""
        p = self.params
        e = np.abs(s - ref)
        init = active & self.fresh
        self.s_last[init] = s[init]
        self.e_last[init] = e[init]
        self.fresh[init] = False

        motion = np.full(self.n, int(Motion.STOP), dtype=np.int64)
        turning = active & (self.turn_left > 0)
        motion[turning] = self.turn_motion[turning]
        self.turn_left[turning] -= 1
        forward_tail = active & ~turning & (self.forward_left > 0)
        motion[forward_tail] = Motion.FORWARD
        self.forward_left[forward_tail] -= 1

        free = active & ~turning & ~forward_tail
        in_band = free & (e < p.stop_band)
        # motion already STOP for in_band robots
        decide = free & ~in_band
        changed = decide & (np.abs(s - self.s_last) > p.change_threshold)
        better = changed & (e < self.e_last)
        worse = changed & ~better
        motion[better] = Motion.FORWARD
        motion[worse] = Motion.RIGHT
        self._begin_turn(worse, Motion.RIGHT, self._forward_steps)
        self.s_last[changed] = s[changed]
        self.e_last[changed] = e[changed]
        self.unchanged[changed] = 0

        same = decide & ~changed
        lost = same & (self.unchanged >= self._lost_steps)
        walk_on = same & ~lost
        motion[walk_on] = Motion.FORWARD
        self.unchanged[walk_on] += 1
        side = np.where(u_turn < p.p_turn_right, Motion.RIGHT, Motion.LEFT).astype(np.int64)
        motion[lost] = side[lost]
        self._begin_turn(lost, side, 0)
        self.unchanged[lost] = 0
        return motion

    def _begin_turn(self, robots: np.ndarray, motion, forward_steps: int) -> None:
        """The current step is the first of the turn's steps."""
        self.turn_left[robots] = self._turn_steps - 1
        self.turn_motion[robots] = np.broadcast_to(motion, (self.n,))[robots]
        self.forward_left[robots] = forward_steps
