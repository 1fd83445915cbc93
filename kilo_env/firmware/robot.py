"""A Python twin of the firmware's control step (``main.c``, ``ke_obs.c``,
``ke_estimate.c``) for one robot: what it makes of its light readings and the messages it
heard, its inbox (the senders its estimate averages, :mod:`kilo_env.inbox`), its fixed-point
estimate, and its observation. The tests run the host build of the whole program on a
scripted world (``shim/kilolib_host.c``) and compare it with this.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from kilo_env.firmware.contract import Contract
from kilo_env.payload import LIGHT_MAX

__all__ = ["Message", "RobotTwin", "estimate_update", "script_text"]

W_ONE = 4096


@dataclass(frozen=True)
class Message:
    """One message as the robot receives it."""

    uid: int
    dist_mm: int
    estimate_q: int
    signal: int


def _c_div(a: int, b: int) -> int:
    """C's integer division (truncates toward zero)."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


def estimate_update(z: int, count: int, rule: int, light: int, heard_q: list[int],
                    w_alpha: int, w_memory: int, w_neighbour: int) -> tuple[int, int]:
    """``ke_estimate_update``: the estimate x 256 and sample count after ``rule``, averaging
    over ``heard_q`` (the inbox's estimates x 32)."""
    s = light << 8
    total = sum(q << 3 for q in heard_q)
    n = len(heard_q)

    def mix(wz: int, zz: int, wm: int, m: int, ws: int, ss: int) -> int:
        return (wz * zz + wm * m + ws * ss + W_ONE // 2) >> 12

    if rule == 1:
        z, count = s, 1
    elif rule == 2:
        count = min(count + 1, 0xFFFF)
        z = z + _c_div(s - z, count)
    elif rule == 3:
        z = mix(w_alpha, z, W_ONE - w_alpha, _c_div(s + total, 1 + n), 0, 0)
    elif rule == 4:
        if n:
            z = mix(w_memory, z, W_ONE - w_memory, _c_div(total, n), 0, 0)
    elif rule == 5:
        if n:
            z = mix(w_memory, z, w_neighbour, _c_div(total, n), W_ONE - w_memory - w_neighbour,
                    s)
        else:
            z = mix(w_memory, z, 0, 0, W_ONE - w_memory, s)
    return min(max(z, 0), LIGHT_MAX << 8), count


@dataclass
class RobotTwin:
    """The firmware's state between control steps: :meth:`observe` (a control step's light
    and the messages heard in it, in arrival order) then :meth:`act` (its action)."""

    contract: Contract
    weights: tuple[int, int, int]
    """``(W_ALPHA, W_MEMORY, W_NEIGHBOUR)`` of ``ke_config.h``."""
    light: int = 0
    z: int = 0
    count: int = 1
    steps: int = 0
    last: tuple[int, int, int] = (0, 0, 0)
    heard: list[Message] = field(default_factory=list)
    inbox: dict[int, int] = field(default_factory=dict)
    """``ke_inbox_t``: sender uid -> its latest estimate x 32, in listing order."""

    def start(self, light: int) -> None:
        """``setup()``: the first reading initialises the estimate."""
        self.light = light
        self.z, self.count = light << 8, 1

    @property
    def estimate_q(self) -> int:
        return (self.z + 4) >> 3

    def observe(self, light: int, messages: list[Message]) -> np.ndarray:
        """The observation of a control step (``ke_build_obs``), ``(D,)`` int64."""
        c = self.contract
        table: dict[int, Message] = {}
        for m in messages:  # the latest message per sender; senders beyond the cap dropped
            if m.uid in table or len(table) < c.nb_cap:
                table[m.uid] = m
            # the inbox takes every message (ke_inbox_add): it keeps its senders over HOLDs
            if m.uid in self.inbox or len(self.inbox) < c.nb_cap:
                self.inbox[m.uid] = m.estimate_q
        heard = sorted(table.values(), key=lambda m: m.dist_mm)  # stable: arrival order
        self.heard = heard
        light_prev, self.light = self.light, light
        lay = c.layout
        own, nbo = lay.own_offsets, lay.neighbour_offsets
        obs = np.zeros(lay.size, dtype=np.int64)
        obs[own["light"]] = light
        obs[own["light_change"]] = light - light_prev
        obs[own["estimate"]] = self.estimate_q
        obs[own["clock"]] = min(self.steps, c.clock_max)
        obs[own["heard"]] = min(len(heard), lay.max_neighbours)
        obs[own["last_motion"] + self.last[0]] = 1
        obs[own["last_update"] + self.last[1]] = 1
        obs[own["last_signal"] + self.last[2]] = 1
        for k, m in enumerate(heard[:lay.max_neighbours]):
            base = lay.own_size + k * lay.neighbour_size
            obs[base + nbo["present"]] = 1
            obs[base + nbo["distance"]] = min(m.dist_mm, c.dist_max_mm)
            obs[base + nbo["estimate"]] = m.estimate_q
            if m.signal < lay.n_signals:
                obs[base + nbo["signal"] + m.signal] = 1
        return obs

    def act(self, action: tuple[int, int, int]) -> None:
        """After the controller: the estimate update over the inbox (emptied by every rule
        but HOLD), the last action, the clock."""
        rule = int(action[1])
        self.z, self.count = estimate_update(self.z, self.count, rule, self.light,
                                             list(self.inbox.values()), *self.weights)
        if rule != 0:
            self.inbox = {}
        self.last = tuple(int(a) for a in action)
        self.steps = min(self.steps + 1, 0xFFFF)


def script_text(uid: int, init_light: int, steps: list[tuple[int, list[Message]]],
                hard: Sequence[int] = ()) -> str:
    """The scripted world of ``shim/kilolib_host.c``; ``hard``: the bytes its ``rand_hard()``
    returns first (then 42), e.g. the seed of the firmware's generator."""
    hard = [int(b) for b in hard]
    if len(hard) > 64 or any(not 0 <= b <= 255 for b in hard):
        raise ValueError(f"hard must be at most 64 bytes in 0..255, got {hard}")
    lines = [f"uid {uid}"]
    if hard:
        lines.append(f"hard {len(hard)} " + " ".join(map(str, hard)))
    lines.append(f"init {init_light}")
    for light, msgs in steps:
        lines.append(f"step {light} {len(msgs)}")
        lines += [f"msg {m.uid} {m.dist_mm} {m.estimate_q} {m.signal}" for m in msgs]
    return "\n".join(lines) + "\n"
