"""The observation contract between the simulation and the robot.

The env's observation is a float32 vector (:mod:`kilo_env.observation`); a Kilobot has
integers: 10-bit light readings, whole-mm distances from ``estimate_distance()``, neighbour
estimates as they travel in the payload (:mod:`kilo_env.payload`, x 32), its clock in
control steps. The firmware's observation holds, slot for slot, one ``int16`` per env float:

====================  ==========================  =========================================
slot                  robot integer ``q``         env float (``q`` decoded)
====================  ==========================  =========================================
light                 ADC units 0 .. 1023         ``q / 1023``
light_change          ``light - previous``        ``q / 1023``
estimate              ``round(32 z)``             ``(q / 32) / 1023``
clock                 control steps ``t``         ``min(t dt / horizon, 1)``
heard                 ``min(n, K)``               ``q / K``
last_* (one-hot)      0 / 1                       ``q``
nbK_present           0 / 1                       ``q``
nbK_distance          whole mm, ``<= 1.5 r``      ``q / r_comm_mm``
nbK_estimate          ``round(32 z_j)``           ``(q / 32) / 1023``
nbK_signal (one-hot)  0 / 1                       ``q``
====================  ==========================  =========================================

:meth:`Contract.from_robot` decodes exactly as the env computes its floats (the same
float64 operation, then float32), so an env that keeps the robot's integer semantics
(light, distances and estimates rounded as above) gives bit for bit the observation the
robot decodes. :meth:`Contract.to_robot` is the other way (rounding the env's floats).

The controller's random numbers are part of the contract too: every control step it takes
:data:`DRAWS` 16-bit integers ``U`` (the firmware makes each from two ``rand_soft()`` bytes)
and reads them as uniforms ``U / 65536``; :class:`QuantisedDraws` gives a Python controller
the same draws, so a replay can feed both the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from kilo_env.inbox import MAX_SENDERS
from kilo_env.observation import (
    BUILT_IN_NEIGHBOUR,
    BUILT_IN_OWN,
    DIST_MAX,
    NEIGHBOUR_SLOTS,
    OWN_SLOTS,
    ObservationLayout,
)
from kilo_env.payload import ESTIMATE_Q_MAX, ESTIMATE_SCALE, LIGHT_MAX

__all__ = [
    "DRAWS",
    "DRAW_SCALE",
    "FIRMWARE_NEIGHBOUR_SLOTS",
    "FIRMWARE_OWN_SLOTS",
    "NB_CAP",
    "TICKS_PER_STEP",
    "Contract",
    "QuantisedDraws",
    "paper_constants",
    "robot_paper_params",
]

FIRMWARE_OWN_SLOTS = BUILT_IN_OWN
"""The own slots the firmware fills: the registry's built-in ones (``kilo_env.observation``)."""
FIRMWARE_NEIGHBOUR_SLOTS = BUILT_IN_NEIGHBOUR
"""The neighbour-block slots the firmware fills."""
TICKS_PER_STEP = 32
"""``kilo_ticks`` per control step (~31-32 ticks per second: one step ~ 1 s, as the
authors' firmware decides every 32 ticks)."""
DRAWS = 3
"""16-bit uniforms per robot and control step (walk, turn side, distance slot)."""
DRAW_SCALE = 65536
NB_CAP = MAX_SENDERS
"""Senders the firmware's tables hold: the env's inbox limit (:data:`kilo_env.inbox.MAX_SENDERS`),
the one place it is written."""


@dataclass(frozen=True)
class Contract:
    """The integer observation of a robot for one env layout.

    Args:
        layout: the env's observation layout.
        r_comm_mm: the communication range [mm] (the distance slot's denominator), whole mm.
        dt_s: the control step [s].
        horizon_s: the episode length [s] (the clock slot's denominator); None: the clock
            slot cannot be decoded (a controller that does not read it).
        ticks_per_step: ``kilo_ticks`` per control step on the robot.
        nb_cap: senders the firmware remembers per step and per update window (its inbox).
    """

    layout: ObservationLayout
    r_comm_mm: int = 100
    dt_s: float = 1.0
    horizon_s: float | None = None
    ticks_per_step: int = TICKS_PER_STEP
    nb_cap: int = NB_CAP

    def __post_init__(self) -> None:
        own = tuple(s.name for s in OWN_SLOTS)
        nb = tuple(s.name for s in NEIGHBOUR_SLOTS)
        if own != FIRMWARE_OWN_SLOTS or nb != FIRMWARE_NEIGHBOUR_SLOTS:
            raise ValueError(f"the firmware builds the slots {FIRMWARE_OWN_SLOTS} + "
                             f"{FIRMWARE_NEIGHBOUR_SLOTS}; the env has {own} + {nb}: "
                             "implement the others in kilo_env/firmware (c/ke_obs.c and "
                             "robot.py), then mark them built_in")
        if float(self.r_comm_mm) != int(self.r_comm_mm) or int(self.r_comm_mm) < 1:
            raise ValueError(f"r_comm_mm must be a whole number of mm >= 1, got "
                             f"{self.r_comm_mm!r}")
        object.__setattr__(self, "r_comm_mm", int(self.r_comm_mm))
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {self.dt_s!r}")
        if self.horizon_s is not None and not self.horizon_s > 0:
            raise ValueError(f"horizon_s must be > 0, got {self.horizon_s!r}")
        if self.layout.max_neighbours > self.nb_cap:
            raise ValueError(f"nb_cap ({self.nb_cap}) must be >= max_neighbours "
                             f"({self.layout.max_neighbours})")

    @classmethod
    def for_env(cls, env: Any, **kwargs: Any) -> Contract:
        """The contract of a kilo_env ParallelEnv (layout, r_comm, dt, episode length)."""
        swarm = env.config.swarm
        if swarm.max_senders != NB_CAP:
            raise ValueError(f"the firmware's table holds {NB_CAP} senders: export needs "
                             f"max_senders={NB_CAP}, got {swarm.max_senders}")
        r_mm = swarm.r_comm_m * 1000.0
        if abs(r_mm - round(r_mm)) > 1e-9:
            raise ValueError(f"the firmware needs r_comm in whole mm, got {r_mm} mm")
        return cls(env.layout, int(round(r_mm)), float(swarm.dt_s), float(env.horizon_s),
                   **kwargs)

    # ------------------------------------------------------------------ geometry
    @property
    def dist_max_mm(self) -> int:
        """The largest distance the observation holds (``DIST_MAX`` r_comm)."""
        return int(math.floor(DIST_MAX * self.r_comm_mm + 1e-9))

    @property
    def clock_max(self) -> int:
        """The clock slot's largest value [steps] (where the env's clock reaches 1)."""
        if self.horizon_s is None:
            return 32767
        return int(min(32767, math.ceil(self.horizon_s / self.dt_s - 1e-9)))

    def offsets(self) -> dict[str, int]:
        """``KE_O_*`` / ``KE_NB_*`` offsets of the C header."""
        own, nb = self.layout.own_offsets, self.layout.neighbour_offsets
        out = {f"O_{name.upper()}": own[name] for name in FIRMWARE_OWN_SLOTS}
        out.update({f"NB_{name.upper()}": nb[name] for name in FIRMWARE_NEIGHBOUR_SLOTS})
        out.update(OWN_SIZE=self.layout.own_size, NB_SIZE=self.layout.neighbour_size)
        return out

    def _columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per column: kind (0 light-like /1023, 1 estimate /(32 1023), 2 divide by den,
        3 clock), denominator, low and high integer bounds."""
        lay = self.layout
        d = lay.size
        kind = np.full(d, 2, dtype=np.int64)
        den = np.ones(d)
        lo = np.zeros(d, dtype=np.int64)
        hi = np.ones(d, dtype=np.int64)
        own, nbo = lay.own_offsets, lay.neighbour_offsets
        kind[own["light"]], den[own["light"]], hi[own["light"]] = 0, LIGHT_MAX, LIGHT_MAX
        o = own["light_change"]
        kind[o], den[o], lo[o], hi[o] = 0, LIGHT_MAX, -LIGHT_MAX, LIGHT_MAX
        o = own["estimate"]
        kind[o], hi[o] = 1, ESTIMATE_Q_MAX
        o = own["clock"]
        kind[o], hi[o] = 3, self.clock_max
        o = own["heard"]
        den[o], hi[o] = lay.max_neighbours, lay.max_neighbours
        for k in range(lay.max_neighbours):
            base = lay.own_size + k * lay.neighbour_size
            o = base + nbo["distance"]
            den[o], hi[o] = self.r_comm_mm, self.dist_max_mm
            o = base + nbo["estimate"]
            kind[o], hi[o] = 1, ESTIMATE_Q_MAX
        return kind, den, lo, hi

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The integer range ``(low, high)`` of every column."""
        _, _, lo, hi = self._columns()
        return lo, hi

    def units(self) -> np.ndarray:
        """The env float of one integer step of every column (the clock: ``dt / horizon``;
        0 if the horizon is unknown)."""
        kind, den, _, _ = self._columns()
        u = 1.0 / den
        u[kind == 1] = 1.0 / (ESTIMATE_SCALE * LIGHT_MAX)
        u[kind == 3] = self.dt_s / self.horizon_s if self.horizon_s else 0.0
        return u

    # ------------------------------------------------------------------ conversions
    def from_robot(self, q: np.ndarray) -> np.ndarray:
        """The env's float32 observation of robot integers ``q`` ``(..., D)``, computed as
        the env computes its floats."""
        q = np.asarray(q)
        if q.shape[-1] != self.layout.size:
            raise ValueError(f"expected {self.layout.size} columns, got {q.shape[-1]}")
        kind, den, _, _ = self._columns()
        x = q.astype(np.float64)
        out = x / den
        est = kind == 1
        out[..., est] = (x[..., est] / ESTIMATE_SCALE) / LIGHT_MAX
        clock = kind == 3
        if self.horizon_s is None:
            out[..., clock] = 0.0
        else:
            out[..., clock] = np.minimum(x[..., clock] * self.dt_s / self.horizon_s, 1.0)
        return out.astype(np.float32)

    def to_robot(self, obs: np.ndarray) -> np.ndarray:
        """Robot integers ``(..., D)`` int16 of env observations (each float rounded to the
        nearest integer step, clipped to the column's range)."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape[-1] != self.layout.size:
            raise ValueError(f"expected {self.layout.size} columns, got {obs.shape[-1]}")
        kind, den, lo, hi = self._columns()
        scale = den.copy()
        scale[kind == 1] = ESTIMATE_SCALE * LIGHT_MAX
        scale[kind == 3] = self.horizon_s / self.dt_s if self.horizon_s else 0.0
        return np.clip(np.rint(obs * scale), lo, hi).astype(np.int16)

    def robot_trajectory(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`to_robot` of a trajectory ``(T, N, D)`` with the robot's light change:
        the difference of consecutive rounded readings (the first step's as recorded)."""
        q = self.to_robot(obs)
        own = self.layout.own_offsets
        light = q[..., own["light"]].astype(np.int64)
        change = q[..., own["light_change"]].astype(np.int64)
        change[1:] = light[1:] - light[:-1]
        q[..., own["light_change"]] = np.clip(change, -LIGHT_MAX, LIGHT_MAX)
        return q

    def config_header(self) -> dict[str, int]:
        """The contract's ``#define KE_*`` values (without the prefix)."""
        return {
            "OBS_DIM": self.layout.size,
            "K": self.layout.max_neighbours,
            "N_SIGNALS": self.layout.n_signals,
            "NB_CAP": self.nb_cap,
            "R_COMM_MM": self.r_comm_mm,
            "DIST_MAX_MM": self.dist_max_mm,
            "CLOCK_MAX": self.clock_max,
            "TICKS_PER_STEP": self.ticks_per_step,
            **self.offsets(),
        }


class QuantisedDraws:
    """Stands in for a controller's generator (``controller.rng = QuantisedDraws(...)``):
    every ``random(shape)`` draws from ``rng``, keeps 16 bits ``U = floor(65536 u)`` and
    returns ``U / 65536`` (exact in float64) -- the firmware's uniforms. ``log`` holds the
    integers of every call, in order."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.log: list[np.ndarray] = []

    def random(self, size: Any = None) -> np.ndarray:
        u = np.floor(np.asarray(self.rng.random(size)) * DRAW_SCALE).astype(np.int64)
        self.log.append(u.copy())
        return u / DRAW_SCALE


# ---------------------------------------------------------------------- the paper's controller
U16_MAX = 0xFFFF
"""The largest step count or counter the C controller holds (``uint16_t``)."""
C_RANGES = {"uint16_t": (0, U16_MAX), "int16_t": (-0x8000, 0x7FFF),
            "int32_t": (-2**31, 2**31 - 1)}
"""The range of each C type a ``KE_PAPER_*`` constant lands in (``c/paper.c``)."""
INT32_MAX = C_RANGES["int32_t"][1]


def _whole_ms(name: str, seconds: float) -> int:
    """``seconds`` as whole ms (the C's timers), or ValueError naming the parameter."""
    ms = seconds * 1000.0
    if abs(ms - round(ms)) > 1e-6:
        raise ValueError(f"the firmware needs {name} in whole ms, got {ms} ms")
    return int(round(ms))


def _fits(name: str, value: Any, q: int, ctype: str, per_unit: float, unit: str,
          what: str, low: float = 0.0, high: float | None = None) -> int:
    """``q``, the robot integer of the parameter ``name`` (= ``value``), if the C type
    ``ctype`` holds it (and it is at most ``high`` when given); else a one-line ValueError
    naming the parameter, its value and its allowed range, ``[low, top / per_unit]``
    (``top``: the type's largest value, or ``high``) in the parameter's ``unit``."""
    lo, hi = C_RANGES[ctype]
    top = hi if high is None else min(hi, high)
    if lo <= q <= top:
        return int(q)
    unit_text = f" {unit}" if unit else ""
    article = "an" if ctype[0] in "aeiou" else "a"
    raise ValueError(f"{name}={value!r} does not fit the robot: it becomes {q:,} {what}, "
                     f"held in {article} {ctype} (at most {top:,}); allowed {name}: {low:g} to "
                     f"{top / per_unit:g}{unit_text}")


def _u16(name: str, value: Any, q: int, per_unit: float, unit: str = "s",
         what: str = "control steps") -> int:
    """:func:`_fits` for a ``uint16_t`` counter."""
    return _fits(name, value, q, "uint16_t", per_unit, unit, what)


def _lost_decisions(cbpt: Any) -> int:
    """The unchanged decisions after which CBPT turns at random: the first ``n`` at which
    Python's float sum ``unchanged_s`` (0 plus ``n`` times ``decision_steps dt_s``) reaches
    ``lost_s - 1e-9``. Computed with the very float additions the Python controller makes,
    so the C's integer count is exact; ValueError beyond a uint16."""
    step_s = cbpt.decision_steps * cbpt.dt_s
    total, n = 0.0, 0
    while True:
        total += step_s
        n += 1
        if total >= cbpt.lost_s - 1e-9:
            return n
        if n >= U16_MAX:
            needed = max(n + 1, math.ceil((cbpt.lost_s - 1e-9) / step_s))
            return _u16("lost_s", cbpt.lost_s, needed, 1.0 / step_s, what="decisions")


def paper_constants(params: Any) -> dict[str, int]:
    """The ``KE_PAPER_*`` values of the C controller for :class:`PaperParams` ``params``.

    Comparisons become integer ones: ``d < threshold`` on whole mm is ``d < ceil(threshold)``;
    ``|s - z| < stop_band`` on light x 32 is ``< ceil(32 stop_band)``; ``|s - s_last| >
    change_threshold`` on whole units is ``> floor(change_threshold)``; ``e > e_last +
    rise_tolerance`` on errors x 32 is ``e - e_last > floor(32 rise_tolerance)``; a uniform
    ``u < p`` is ``U < ceil(65536 p)``. Times the Python controller adds up as float seconds
    (the consensus credit, the sampling time) are whole ms on the robot; CBPT's durations are
    the step counts of :class:`CBPTParams` (``kilo_env.timing.steps_of``) and its unchanged
    time a count of decisions (:func:`_lost_decisions`).

    Every value is checked against the C type it lands in (``c/paper.c``): the distance
    threshold against the ``uint16_t`` distance it is compared with, the stop band and light
    change against the ``int16_t`` light terms, the rise tolerance against the ``int32_t``
    error difference, the times in ms against the ``int32_t`` / ``uint32_t`` clocks (with
    the step added to them), counters and step counts against ``uint16_t``. A value the robot
    cannot hold is a one-line ValueError naming its parameter, its value and the allowed
    range.
    """
    from kilo_env.timing import steps_of

    cbpt = params.cbpt()
    dt = params.dt_s
    dt_ms = _whole_ms("dt_s", dt)
    period_ms = _whole_ms("consensus_period_s", params.consensus_period_s)
    sample_ms = _whole_ms("sample_period_s", params.sample_period_s)
    pause_ms = _whole_ms("init_pause_s", params.init_pause_s)
    if sample_ms < 1:
        raise ValueError(f"the firmware needs sample_period_s >= 1 ms, got {sample_ms} ms")
    # the iteration credit (int32_t ms) holds at most the period plus one step
    _fits("dt_s", dt, dt_ms, "int32_t", 1000.0, "s", "ms")
    _fits("consensus_period_s", params.consensus_period_s, period_ms, "int32_t", 1000.0, "s",
          "ms", high=INT32_MAX - dt_ms)
    _fits("init_pause_s", params.init_pause_s, pause_ms, "int32_t", 1000.0, "s", "ms")
    init_samples = _u16("init_samples", params.init_samples, int(params.init_samples), 1.0,
                        "", "samples")
    # the sampling time (uint32_t ms, compared as a signed ms count) reaches
    # init_samples x sample_period plus one step
    _fits("sample_period_s", params.sample_period_s, sample_ms, "int32_t", 1000.0,
          f"s (with init_samples={init_samples}, dt_s={dt:g})", "ms",
          high=(INT32_MAX - dt_ms) // init_samples)
    # the first iteration comes init_pause_s after the sampling step (Python: credit_s)
    first_credit_ms = period_ms - pause_ms if pause_ms > 0 else dt_ms
    threshold = int(math.ceil(params.threshold_mm - 1e-9))
    stop_band = int(math.ceil(params.stop_band * ESTIMATE_SCALE - 1e-9))
    change = int(math.floor(params.change_threshold + 1e-9))
    rise = int(math.floor(params.rise_tolerance * ESTIMATE_SCALE + 1e-9))
    per_step = 1.0 / dt
    return {
        "DT_MS": dt_ms,
        "PERIOD_MS": period_ms,
        "SAMPLE_MS": sample_ms,
        "FIRST_CREDIT_MS": first_credit_ms,
        "THRESHOLD_MM": _fits("threshold_mm", params.threshold_mm, threshold, "uint16_t",
                              1.0, "mm", "whole mm"),
        "DISTANCE_LAST": int(params.distance_rule == "last"),
        "WALK_STEPS": _u16("walk_period_s", params.walk_period_s,
                           steps_of(params.walk_period_s, dt), per_step),
        "INIT_SAMPLES": init_samples,
        "CONSENSUS_ITERATIONS": _u16("consensus_iterations", params.consensus_iterations,
                                     int(params.consensus_iterations), 1.0, "", "iterations"),
        "WEIGHTS_FIRMWARE": int(params.weights == "firmware"),
        "FMIX_ITERATIONS": _u16("firmware_mix_iterations", params.firmware_mix_iterations,
                                int(params.firmware_mix_iterations), 1.0, "", "iterations"),
        "REENTRY_RESTARTS": int(bool(params.reentry_restarts)),
        "PHOTOTAXIS_PAUSES": int(bool(params.phototaxis_pauses)),
        "STOP_BAND_Q": _fits("stop_band", params.stop_band, stop_band, "int16_t",
                             ESTIMATE_SCALE, "sensor units", "light steps of 1/32"),
        "CHANGE_T": _fits("change_threshold", params.change_threshold, change, "int16_t", 1.0,
                          "sensor units", "sensor units"),
        "RISE_Q": _fits("rise_tolerance", params.rise_tolerance, rise, "int32_t",
                        ESTIMATE_SCALE, "sensor units", "light steps of 1/32"),
        "TURN_STEPS": _u16("turn_s", cbpt.turn_s, cbpt.turn_steps, per_step),
        "FORWARD_STEPS": _u16("forward_after_turn_s", cbpt.forward_after_turn_s,
                              cbpt.forward_after_turn_steps, per_step),
        "DECISION_STEPS": _u16("decision_period_s", cbpt.decision_period_s,
                               cbpt.decision_steps, per_step),
        "STOP_STEPS": _u16("stop_hold_s", cbpt.stop_hold_s, cbpt.stop_steps, per_step),
        "LOST_DECISIONS": _lost_decisions(cbpt),
        "UNCHANGED_RESETS": int(bool(params.unchanged_resets)),
        "P_RIGHT_U16": int(math.ceil(params.p_turn_right * DRAW_SCALE - 1e-9)),
        "DISPERSION_ONLY": int(bool(params.dispersion_only)),
        # firmware: a robot that would start consensus stops there and holds
        "DISPERSION_FREEZE": int(bool(params.dispersion_only) and params.variant == "firmware"),
    }


def robot_paper_params(params: Any) -> Any:
    """``params`` with every threshold (distance, stop band, light change, rise tolerance)
    moved half a quantum, so that on observations decoded from robot integers
    (:meth:`Contract.from_robot`) the float controller makes exactly the integer comparisons
    of :func:`paper_constants` (the float32 rounding of a decoded value can no longer fall on
    the wrong side of a threshold). On exact integer inputs the rules are the same as
    ``params``'."""
    c = paper_constants(params)
    return replace(params,
                   threshold_mm=c["THRESHOLD_MM"] - 0.5,
                   stop_band=max(c["STOP_BAND_Q"] - 0.5, 0.0) / ESTIMATE_SCALE,
                   change_threshold=c["CHANGE_T"] + 0.5,
                   rise_tolerance=(c["RISE_Q"] + 0.5) / ESTIMATE_SCALE)
