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
    seconds, converted to control steps of ``dt_s`` by :func:`kilo_env.timing.steps_of`
    (nearest whole step, so a time constant is the same at every ``dt_s`` down to the step's
    grain). Defaults: the authors' firmware [FW]; ``PaperParams(variant="text")`` gives the
    paper's text."""

    stop_band: float = 50.0
    """Stop and stay while ``|s - ref| <`` this [FW: 50]."""
    change_threshold: float = 20.0
    """The light "really changed" when ``|s - s_last| >`` this [FW: 20]."""
    turn_s: float = 2.0
    """Length of every turn [s] [FW: ~2 s]."""
    forward_after_turn_s: float = 0.45
    """Forward motion that follows the turn made because the error rose ("turn right, then go
    forward") [s] [FW: a 50 ms and a 400 ms wait with the motors forward]."""
    lost_s: float = 12.3
    """Unchanged-light forward motion before a random turn [s] [FW: 41 unchanged decisions of
    ~0.3 s each]."""
    p_turn_right: float = 180.0 / 256.0
    """Probability that the random turn goes right (else left) [FW: byte draw < 180]."""
    decision_period_s: float = 0.3
    """Time between two decisions while moving forward [s] [FW: a 100 ms and a 200 ms wait
    per pass of the phototaxis loop]; at least one control step."""
    stop_hold_s: float = 2.6
    """How long a robot inside the stop band stays stopped before it decides again [s]
    [FW: 2.6 s of waits]; at least one control step."""
    rise_tolerance: float = 1.0
    """A changed light turns the robot only if the error rose by more than this [sensor
    units] [FW: 1]; a smaller rise goes forward."""
    unchanged_resets: bool = False
    """Whether a light change restarts the unchanged count [FW: no, only the random turn
    does; the paper's text: yes]."""
    dt_s: float = 1.0
    """The env's control step [s]."""

    def __post_init__(self) -> None:
        number_at_least("stop_band", self.stop_band, 0)
        number_at_least("change_threshold", self.change_threshold, 0)
        number_above("turn_s", self.turn_s, 0)
        number_at_least("forward_after_turn_s", self.forward_after_turn_s, 0)
        number_above("lost_s", self.lost_s, 0)
        number_in("p_turn_right", self.p_turn_right, 0.0, 1.0)
        number_above("decision_period_s", self.decision_period_s, 0)
        number_above("stop_hold_s", self.stop_hold_s, 0)
        number_at_least("rise_tolerance", self.rise_tolerance, 0)
        if not isinstance(self.unchanged_resets, bool | np.bool_):
            raise ValueError(f"unchanged_resets must be a bool, got {self.unchanged_resets!r}")
        number_above("dt_s", self.dt_s, 0)

    @property
    def turn_steps(self) -> int:
        """Control steps of every turn."""
        return steps_of(self.turn_s, self.dt_s)

    @property
    def forward_after_turn_steps(self) -> int:
        """Forward control steps after the turn made because the error rose (nearest; may be
        0 when the step is longer than twice the time)."""
        return steps_of(self.forward_after_turn_s, self.dt_s, minimum=0)

    @property
    def decision_steps(self) -> int:
        """Control steps of forward motion between two decisions."""
        return steps_of(self.decision_period_s, self.dt_s)

    @property
    def stop_steps(self) -> int:
        """Control steps a robot in the stop band stays stopped before it decides again."""
        return steps_of(self.stop_hold_s, self.dt_s)


class CBPT:
    """Per-robot CBPT state machine for ``n`` robots (only the robots passed as ``active``
    advance).

    A decision, for a robot with light ``s`` and reference ``ref`` (its estimate), makes a
    plan of at most two motions, each for a number of control steps; the robot follows it and
    decides again when it ends:

    1. ``e = |s - ref| < stop_band``: STOP for ``stop_hold_s``;
    2. else if ``|s - s_last| > change_threshold``: remember ``s``; RIGHT for ``turn_s`` then
       FORWARD for ``forward_after_turn_s`` if ``e`` rose by more than ``rise_tolerance``
       over the last remembered error, else FORWARD for ``decision_period_s``; remember
       ``e`` (and with ``unchanged_resets`` restart the unchanged time);
    3. else FORWARD for ``decision_period_s``, adding it to the unchanged time; once that
       reaches ``lost_s``, a random turn (RIGHT with ``p_turn_right`` else LEFT) for
       ``turn_s`` follows, and the unchanged time restarts.

    Every duration is in seconds (:class:`CBPTParams`), so the behaviour is the same at every
    ``dt_s`` down to the step's grain. A robot's first active step after :meth:`start`
    remembers its current ``s`` and ``e``.
    """

    def __init__(self, params: CBPTParams, n: int):
        self.params = params
        self.n = n
        self._turn_steps = params.turn_steps
        self._forward_steps = params.forward_after_turn_steps
        self._decision_steps = params.decision_steps
        self._stop_steps = params.stop_steps
        self.fresh = np.ones(n, dtype=bool)
        self.s_last = np.zeros(n)
        self.e_last = np.zeros(n)
        self.unchanged_s = np.zeros(n)
        # the plan: motion a for a_left steps, then motion b for b_left steps
        self.a_motion = np.zeros(n, dtype=np.int64)
        self.a_left = np.zeros(n, dtype=np.int64)
        self.b_motion = np.zeros(n, dtype=np.int64)
        self.b_left = np.zeros(n, dtype=np.int64)

    def start(self, robots: np.ndarray) -> None:
        """(Re)start CBPT for the robots in the bool mask ``robots`` (state cleared)."""
        self.fresh[robots] = True
        self.unchanged_s[robots] = 0.0
        self.a_left[robots] = 0
        self.b_left[robots] = 0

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

        decide = active & (self.a_left <= 0) & (self.b_left <= 0)
        in_band = decide & (e < p.stop_band)
        self._plan(in_band, Motion.STOP, self._stop_steps)
        moving = decide & ~in_band
        changed = moving & (np.abs(s - self.s_last) > p.change_threshold)
        worse = changed & (e > self.e_last + p.rise_tolerance)
        self._plan(worse, Motion.RIGHT, self._turn_steps, Motion.FORWARD, self._forward_steps)
        self.s_last[changed] = s[changed]
        self.e_last[changed] = e[changed]
        if p.unchanged_resets:
            self.unchanged_s[changed] = 0.0
        ahead = moving & ~worse
        same = moving & ~changed
        self.unchanged_s[same] += self._decision_steps * p.dt_s
        lost = same & (self.unchanged_s >= p.lost_s - 1e-9)
        side = np.where(u_turn < p.p_turn_right, Motion.RIGHT, Motion.LEFT).astype(np.int64)
        self._plan(ahead, Motion.FORWARD, self._decision_steps, side, self._turn_steps * lost)
        self.unchanged_s[lost] = 0.0

        motion = np.full(self.n, int(Motion.STOP), dtype=np.int64)
        first = active & (self.a_left > 0)
        motion[first] = self.a_motion[first]
        self.a_left[first] -= 1
        second = active & ~first & (self.b_left > 0)
        motion[second] = self.b_motion[second]
        self.b_left[second] -= 1
        return motion

    def _plan(self, robots: np.ndarray, a, a_steps, b=Motion.STOP, b_steps=0) -> None:
        """Plan motion ``a`` for ``a_steps`` then ``b`` for ``b_steps`` (scalars or arrays)."""
        n = self.n
        self.a_motion[robots] = np.broadcast_to(np.asarray(a, np.int64), (n,))[robots]
        self.a_left[robots] = np.broadcast_to(np.asarray(a_steps, np.int64), (n,))[robots]
        self.b_motion[robots] = np.broadcast_to(np.asarray(b, np.int64), (n,))[robots]
        self.b_left[robots] = np.broadcast_to(np.asarray(b_steps, np.int64), (n,))[robots]
