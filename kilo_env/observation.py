"""What a Kilobot senses, as one flat, normalised float32 vector per robot.

The slots are declared once, in :data:`OWN_SLOTS` (the robot's own state) and
:data:`NEIGHBOUR_SLOTS` (one block per listed neighbour); the layout, the slot names, the
``Box`` bounds, the compiled kernel's offsets and this table all derive from them
(``n_signals = S``, ``max_neighbours = K``):

{table}

No slot holds a position, a heading or the field: a robot does not know them.

To add a slot, add a :class:`Slot` (name, size, bounds, doc, value function) to one of the two
tuples; both backends fill it with its function. The slots marked ``built_in`` (all of today's)
are the ones the compiled kernel, the exported firmware (``firmware/c/ke_obs.c``) and its
Python twin (``firmware/robot.py``) implement: :data:`BUILT_IN_OWN` and
:data:`BUILT_IN_NEIGHBOUR` derive from the flags, the firmware's contract and C header take
their offsets from them, and ``tests/firmware/test_contract.py`` checks that the C and the
twin write exactly these slots. A new slot is ``built_in=False`` until those implement it
(the firmware export refuses a layout with a slot it does not build).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from gymnasium import spaces

from kilo_env import backend as _backend
from kilo_env.actions import N_MOTIONS, N_UPDATES
from kilo_env.backend import njit, prange
from kilo_env.checks import int_at_least
from kilo_env.core import SwarmSim
from kilo_env.fields import LIGHT_MAX

DIST_MAX = 1.5
"""Upper bound of the normalised distance slot (noise can push a reading past r_comm)."""


@dataclass(frozen=True)
class ObsInputs:
    """What the slot values are computed from."""

    sim: SwarmSim
    horizon_s: float
    """Episode length in robot time [s] (the clock's scale)."""
    max_neighbours: int

    @property
    def r_comm_mm(self) -> float:
        return self.sim.config.r_comm_m * 1000.0


@dataclass(frozen=True)
class Slot:
    """One observation slot: ``value(inputs)`` gives ``(B, N)`` values (own slot) or
    ``(B, N, K)`` values (neighbour slot; zeroed where no neighbour is listed); a ``one_hot``
    slot's value is the hot index."""

    name: str
    size: int | str
    """Number of floats: an int, or ``"S"`` for ``n_signals``."""
    low: float
    high: float
    doc: str
    value: Callable[[ObsInputs], np.ndarray]
    one_hot: bool = False
    built_in: bool = True
    """Implemented by the compiled kernel and the firmware (see the module docstring)."""


OWN_SLOTS: tuple[Slot, ...] = (
    Slot("light", 1, 0.0, 1.0, "light reading / 1023", lambda x: x.sim.light / LIGHT_MAX),
    Slot("light_change", 1, -1.0, 1.0, "(reading - previous reading) / 1023, in [-1, 1]",
         lambda x: (x.sim.light - x.sim.light_prev) / LIGHT_MAX),
    Slot("estimate", 1, 0.0, 1.0, "own estimate / 1023", lambda x: x.sim.estimate / LIGHT_MAX),
    Slot("clock", 1, 0.0, 1.0, "robot time / episode length, in [0, 1]",
         lambda x: np.minimum(x.sim.time_s / x.horizon_s, 1.0)[:, None]),
    Slot("heard", 1, 0.0, 1.0, "neighbours heard last step / K, clipped to 1",
         lambda x: np.minimum(x.sim.heard_count / x.max_neighbours, 1.0)),
    Slot("last_motion", N_MOTIONS, 0.0, 1.0, "one-hot of the last motion primitive",
         lambda x: x.sim.last_action[..., 0], one_hot=True),
    Slot("last_update", N_UPDATES, 0.0, 1.0, "one-hot of the last estimate-update rule",
         lambda x: x.sim.last_action[..., 1], one_hot=True),
    Slot("last_signal", "S", 0.0, 1.0, "one-hot of the last signal sent",
         lambda x: x.sim.last_action[..., 2], one_hot=True),
)
"""The robot's own slots, in order."""

NEIGHBOUR_SLOTS: tuple[Slot, ...] = (
    Slot("present", 1, 0.0, 1.0, "1 if a heard neighbour fills the block, else 0",
         lambda x: x.sim.nb_mask),
    Slot("distance", 1, 0.0, DIST_MAX, "its distance estimate / r_comm (at most DIST_MAX)",
         lambda x: np.minimum(x.sim.nb_dist_mm / x.r_comm_mm, DIST_MAX)),
    Slot("estimate", 1, 0.0, 1.0, "its estimate / 1023", lambda x: x.sim.nb_estimate / LIGHT_MAX),
    Slot("signal", "S", 0.0, 1.0, "one-hot of its signal", lambda x: x.sim.nb_signal,
         one_hot=True),
)
"""The slots of one neighbour block; K blocks follow the own slots, nearest neighbour first,
unfilled blocks all zero."""

BUILT_IN_OWN = tuple(s.name for s in OWN_SLOTS if s.built_in)
"""The own slots the compiled kernel and the firmware fill, in the registry's order."""
BUILT_IN_NEIGHBOUR = tuple(s.name for s in NEIGHBOUR_SLOTS if s.built_in)
"""The neighbour-block slots the compiled kernel and the firmware fill."""
_KERNEL_ARGS = (("light", "light_change", "estimate", "clock", "heard", "last_motion",
                 "last_update", "last_signal"), ("present", "distance", "estimate", "signal"))
"""The order in which :func:`_observe_swarms` reads its offsets (its signature, not a slot
list: checked against the registry's built-in slots right here)."""
if (set(_KERNEL_ARGS[0]), set(_KERNEL_ARGS[1])) != (set(BUILT_IN_OWN), set(BUILT_IN_NEIGHBOUR)):
    raise ValueError(f"the observation kernel fills {_KERNEL_ARGS}; the registry's built-in "
                     f"slots are {BUILT_IN_OWN} + {BUILT_IN_NEIGHBOUR}")

for _slots in (OWN_SLOTS, NEIGHBOUR_SLOTS):
    if len({s.name for s in _slots}) != len(_slots):
        raise ValueError(f"duplicate observation slot names in {[s.name for s in _slots]}")


def _size_formula(slots: tuple[Slot, ...]) -> str:
    """The size of ``slots`` in terms of ``S``, e.g. ``"3 + S"``."""
    fixed = sum(s.size for s in slots if isinstance(s.size, int))
    n_sym = sum(1 for s in slots if not isinstance(s.size, int))
    parts = [str(fixed)] * bool(fixed) + [("S" if n_sym == 1 else f"{n_sym} S")] * bool(n_sym)
    return " + ".join(parts) or "0"


def size_formula() -> str:
    """The observation size in terms of ``S`` and ``K``, e.g. ``"15 + S + K (3 + S)"``."""
    return f"{_size_formula(OWN_SLOTS)} + K ({_size_formula(NEIGHBOUR_SLOTS)})"


def slot_table() -> str:
    """The reST table of the slots (name, size, value), as in the module docstring."""
    def size(s: Slot) -> str:
        return str(s.size)

    nb_size = _size_formula(NEIGHBOUR_SLOTS)
    rule = "=" * 25 + " " + "=" * 6 + " " + "=" * 57
    rows = [rule, f"{'slot':<25} {'size':<6} value", rule]
    rows += [f"{s.name:<25} {size(s):<6} {s.doc}" for s in OWN_SLOTS]
    rows.append(f"{'neighbour k (x K)':<25} {nb_size:<6} one block per listed neighbour, "
                "nearest first, zero-padded:")
    rows += [f"{'  nb{k}_' + s.name:<25} {size(s):<6} {s.doc}" for s in NEIGHBOUR_SLOTS]
    rows.append(rule)
    return "\n".join(rows)


if __doc__:  # None under python -OO
    __doc__ = __doc__.format(table=slot_table())  # the table derives from the registry


@dataclass(frozen=True)
class ObservationLayout:
    """Slot offsets of the observation vector for ``n_signals`` and ``max_neighbours``."""

    n_signals: int
    max_neighbours: int

    def __post_init__(self) -> None:
        int_at_least("n_signals", self.n_signals, 1)
        int_at_least("max_neighbours", self.max_neighbours, 1)

    def slot_size(self, slot: Slot) -> int:
        return self.n_signals if slot.size == "S" else int(slot.size)

    @cached_property
    def own_offsets(self) -> dict[str, int]:
        """Offset of every own slot in the vector."""
        return _offsets(self, OWN_SLOTS)

    @cached_property
    def neighbour_offsets(self) -> dict[str, int]:
        """Offset of every neighbour slot within a neighbour block."""
        return _offsets(self, NEIGHBOUR_SLOTS)

    @cached_property
    def own_size(self) -> int:
        return sum(self.slot_size(s) for s in OWN_SLOTS)

    @cached_property
    def neighbour_size(self) -> int:
        return sum(self.slot_size(s) for s in NEIGHBOUR_SLOTS)

    @cached_property
    def size(self) -> int:
        return self.own_size + self.max_neighbours * self.neighbour_size

    @cached_property
    def kernel_offsets(self) -> np.ndarray:
        """The offsets the numba kernel writes at (its slots, then the two block sizes)."""
        own, nbo = self.own_offsets, self.neighbour_offsets
        return np.array([own[s] for s in _KERNEL_ARGS[0]] + [nbo[s] for s in _KERNEL_ARGS[1]]
                        + [self.own_size, self.neighbour_size], dtype=np.int64)

    def names(self) -> list[str]:
        """A name for every slot, e.g. ``"nb2_distance"``."""
        def expand(prefix: str, slot: Slot) -> list[str]:
            if slot.size == 1:
                return [f"{prefix}{slot.name}"]
            return [f"{prefix}{slot.name}_{k}" for k in range(self.slot_size(slot))]

        out = [name for s in OWN_SLOTS for name in expand("", s)]
        for k in range(self.max_neighbours):
            out += [name for s in NEIGHBOUR_SLOTS for name in expand(f"nb{k}_", s)]
        return out

    def space(self) -> spaces.Box:
        low, high = [], []
        blocks = [OWN_SLOTS] + [NEIGHBOUR_SLOTS] * self.max_neighbours
        for slots in blocks:
            for s in slots:
                low += [s.low] * self.slot_size(s)
                high += [s.high] * self.slot_size(s)
        return spaces.Box(low=np.array(low, dtype=np.float32),
                          high=np.array(high, dtype=np.float32), dtype=np.float32)


def _offsets(layout: ObservationLayout, slots: tuple[Slot, ...]) -> dict[str, int]:
    out, o = {}, 0
    for s in slots:
        out[s.name] = o
        o += layout.slot_size(s)
    return out


def build_observations(sim: SwarmSim, layout: ObservationLayout, horizon_s: float) -> np.ndarray:
    """Observations of every robot of every swarm, ``(B, N, layout.size)`` float32
    (computed by ``sim.backend``; both backends give the same values)."""
    b, n = sim.n_swarms, sim.n_robots
    k = layout.max_neighbours
    if k != sim.max_neighbours:
        raise ValueError(f"layout.max_neighbours ({k}) must equal sim.max_neighbours "
                         f"({sim.max_neighbours})")
    inputs = ObsInputs(sim, horizon_s, k)
    if sim.backend == "numba":
        out = np.empty((b, n, layout.size), dtype=np.float32)
        offs = layout.kernel_offsets
        clock = np.minimum(sim.time_s / horizon_s, 1.0)
        args = (out, sim.light, sim.light_prev, sim.estimate, clock, sim.heard_count,
                sim.last_action, sim.nb_mask, sim.nb_dist_mm, sim.nb_estimate, sim.nb_signal,
                N_MOTIONS, N_UPDATES, layout.n_signals, inputs.r_comm_mm, DIST_MAX, LIGHT_MAX,
                offs)
        threads = min(_backend.get_threads(), b)
        if threads < 2:
            observation_kernel(*args)
        else:
            observation_kernel_parallel(*args, threads)
        _fill(out, layout, inputs, skip_own=BUILT_IN_OWN, skip_neighbour=BUILT_IN_NEIGHBOUR)
        return out
    out = np.zeros((b, n, layout.size), dtype=np.float32)
    _fill(out, layout, inputs)
    return out


def _fill(out: np.ndarray, layout: ObservationLayout, inputs: ObsInputs,
          skip_own: tuple[str, ...] = (), skip_neighbour: tuple[str, ...] = ()) -> None:
    """Write the value of every slot (but the skipped ones) into ``out`` ``(B, N, D)``."""
    for s in OWN_SLOTS:
        if s.name in skip_own:
            continue
        o = layout.own_offsets[s.name]
        dst = out[..., o:o + layout.slot_size(s)]
        if s.one_hot:
            dst[...] = 0.0
            _one_hot_into(dst, s.value(inputs))
        else:
            dst[..., 0] = s.value(inputs)
    todo = [s for s in NEIGHBOUR_SLOTS if s.name not in skip_neighbour]
    if not todo:
        return
    b, n = out.shape[:2]
    nb = out[..., layout.own_size:].reshape(b, n, layout.max_neighbours, layout.neighbour_size)
    mask = inputs.sim.nb_mask
    for s in todo:
        o = layout.neighbour_offsets[s.name]
        dst = nb[..., o:o + layout.slot_size(s)]
        if s.one_hot:
            dst[...] = 0.0
            _one_hot_into(dst, s.value(inputs), mask)
        else:
            dst[..., 0] = np.where(mask, s.value(inputs), 0.0)


def _one_hot_into(dst: np.ndarray, index: np.ndarray, where: np.ndarray | None = None) -> None:
    """Set ``dst[..., index] = 1`` (only where ``where``), ``dst`` zero on entry."""
    hot = np.arange(dst.shape[-1]) == index[..., None]
    if where is not None:
        hot &= where[..., None]
    dst[hot] = 1.0


# ---------------------------------------------------------------------- compiled (numba)


@njit(cache=True)
def _observe_swarms(lo, hi, out, light, light_prev, estimate, clock, heard_count, last_action,
                    nb_mask, nb_dist, nb_est, nb_sig, n_motions, n_updates, n_signals,
                    r_comm_mm, dist_max, light_max, offs):
    """:func:`observation_kernel` for swarms ``lo .. hi - 1``: each row is zeroed in one
    contiguous sweep (a memset), then its non-zero entries are written."""
    n = out.shape[1]
    d = out.shape[2]
    k_max = nb_mask.shape[2]
    o_light, o_change, o_est, o_clock, o_heard = offs[0], offs[1], offs[2], offs[3], offs[4]
    o_motion, o_update, o_signal = offs[5], offs[6], offs[7]
    q_present, q_dist, q_est, q_sig = offs[8], offs[9], offs[10], offs[11]
    own = offs[12]
    nbs = offs[13]
    for s in range(lo, hi):
        c = clock[s]
        for i in range(n):
            for t in range(d):
                out[s, i, t] = 0.0
            lt = light[s, i]
            out[s, i, o_light] = lt / light_max
            out[s, i, o_change] = (lt - light_prev[s, i]) / light_max
            out[s, i, o_est] = estimate[s, i] / light_max
            out[s, i, o_clock] = c
            out[s, i, o_heard] = min(heard_count[s, i] / k_max, 1.0)
            out[s, i, o_motion + last_action[s, i, 0]] = 1.0
            out[s, i, o_update + last_action[s, i, 1]] = 1.0
            out[s, i, o_signal + last_action[s, i, 2]] = 1.0
            for q in range(k_max):
                if nb_mask[s, i, q]:
                    base = own + q * nbs
                    out[s, i, base + q_present] = 1.0
                    out[s, i, base + q_dist] = min(nb_dist[s, i, q] / r_comm_mm, dist_max)
                    out[s, i, base + q_est] = nb_est[s, i, q] / light_max
                    out[s, i, base + q_sig + nb_sig[s, i, q]] = 1.0


@njit(cache=True)
def observation_kernel(out, light, light_prev, estimate, clock, heard_count, last_action,
                       nb_mask, nb_dist, nb_est, nb_sig, n_motions, n_updates, n_signals,
                       r_comm_mm, dist_max, light_max, offs):
    """The built-in slots of ``observation.build_observations`` into ``out`` ``(B, N, D)``
    float32, at the offsets ``offs`` (see ``build_observations``)."""
    _observe_swarms(0, out.shape[0], out, light, light_prev, estimate, clock, heard_count,
                    last_action, nb_mask, nb_dist, nb_est, nb_sig, n_motions, n_updates,
                    n_signals, r_comm_mm, dist_max, light_max, offs)


@njit(cache=True, parallel=True)
def observation_kernel_parallel(out, light, light_prev, estimate, clock, heard_count,
                                last_action, nb_mask, nb_dist, nb_est, nb_sig, n_motions,
                                n_updates, n_signals, r_comm_mm, dist_max, light_max, offs,
                                chunks):
    """:func:`observation_kernel` with the swarms split into ``chunks`` run in parallel."""
    bounds = _backend.chunk_bounds(out.shape[0], chunks)
    for c in prange(chunks):
        _observe_swarms(bounds[c], bounds[c + 1], out, light, light_prev, estimate, clock,
                        heard_count, last_action, nb_mask, nb_dist, nb_est, nb_sig, n_motions,
                        n_updates, n_signals, r_comm_mm, dist_max, light_max, offs)
