"""Building and running an exported project without a robot: host builds, the ATmega328P
build against the shim (sizes, stack use), and simavr.

Every function takes the project directory that :func:`kilo_env.firmware.export.export_policy`
wrote. The AVR tools come from Debian's packages :data:`AVR_PACKAGES`; a missing tool raises
:class:`ToolchainMissing` naming them.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kilo_env.atomic import atomic_write

__all__ = [
    "AVR_PACKAGES",
    "FLASH_FREE",
    "KILOLIB_BLANK_TEXT",
    "KILOLIB_RAM_ESTIMATE",
    "MLP_CODE_BYTES",
    "MLP_CODE_PER_LAYER",
    "MLP_RAM_BYTES",
    "RAM_BUDGET",
    "NetworkFootprint",
    "Sizes",
    "ToolchainMissing",
    "avr_size",
    "check_network_fits",
    "make",
    "max_hidden_width",
    "network_footprint",
    "require_tools",
    "run_firmware_host",
    "run_host_replay",
    "run_simavr",
    "sizes",
    "stack_usage",
    "worst_stack",
    "write_replay_data",
    "write_replay_file",
]

AVR_PACKAGES = ("gcc-avr", "avr-libc", "binutils-avr", "simavr")
"""The Debian packages of the AVR toolchain and simulator."""
FLASH_FREE = 28_672
"""Flash below the Kilobot bootloader (0x7000) [B]."""
RAM_BUDGET = 1_536
"""data + bss allowed (of the 2 KB SRAM; the rest is stack) [B]."""
KILOLIB_BLANK_TEXT = 5_808
"""Flash of an empty kilolib program (``-Os``; issue 13's feasibility study) [B]: kilolib's
part of a program, which the shim build leaves out."""
KILOLIB_RAM_ESTIMATE = 64
"""kilolib's own data + bss [B], estimated from the globals its source declares (message
buffers, clock, calibration, callbacks, receive state): not measured."""


MLP_CODE_BYTES = 5_137
"""Own flash of an exported PPO firmware besides the network's tables and the per-layer
code [B]: ``main.c``, ``ke_obs.c``, ``ke_estimate.c``, ``mlp.c`` (the shim build minus the
empty program, ``avr-gcc -Os``). Measured: 75-16-16-14 and 75-64-64-14 networks are 5,137 B +
28 B per dense layer + their tables, to the byte (tests/firmware/test_budget.py checks the
estimate against avr-size)."""
MLP_CODE_PER_LAYER = 28
"""Flash of one dense layer's call (``KE_MLP_LAYERS``) [B]."""
MLP_SAMPLE_CODE_BYTES = 352
"""Flash of the softmax sampler of a sampled action component (``deploy_sampling="motion"``)
[B], besides its exp table; measured as :data:`MLP_CODE_BYTES`."""
MLP_SAMPLE_CODE_EXTRA = 25
"""Flash of every further sampled component (``deploy_sampling="all"``) [B]."""
MLP_RELATIVE_CODE_BYTES = 124
"""Flash of the relative-levels input step (``levels="relative"``) [B], besides its 5 B per
input of tables; measured (141 B alone, 107 B beside the sampler)."""
MLP_RAM_BYTES = 427
"""Own data + bss of an exported PPO firmware besides the two activation buffers and the
logits [B] (measured as :data:`MLP_CODE_BYTES`)."""


@dataclass(frozen=True)
class NetworkFootprint:
    """Estimated size of an integer actor (:class:`~kilo_env.firmware.qnet.QuantNet`) on the
    ATmega328P: flash of the firmware's own part and data + bss of the robot program."""

    widths: tuple[int, ...]
    table_bytes: int
    """Flash of the tables of ``ke_weights.h``: int8 weights, int32 row multipliers and
    biases, the 19 B per input of the input map (24 B with relative levels), the tanh table
    (and the exp table of a sampling network)."""
    weight_bytes: int
    """Of which the int8 weights."""
    flash_bytes: int
    """The firmware's own flash: the tables plus the code (:data:`MLP_CODE_BYTES`)."""
    ram_bytes: int
    """data + bss of the robot program, kilolib's estimate included."""

    @property
    def flash_budget(self) -> int:
        """The flash the firmware may use: 28,672 B below the bootloader minus kilolib's."""
        return FLASH_FREE - KILOLIB_BLANK_TEXT

    @property
    def fits(self) -> bool:
        return self.flash_bytes <= self.flash_budget and self.ram_bytes <= RAM_BUDGET


def network_footprint(widths: Sequence[int], tanh_entries: int | None = None,
                      sampled: int = 0, relative: bool = False) -> NetworkFootprint:
    """The :class:`NetworkFootprint` of an actor with layer widths ``widths`` (inputs,
    hidden..., outputs), laid out as ``kilo_env.firmware.qnet`` writes it; ``sampled``: how
    many action components it samples, ``relative``: relative levels."""
    from kilo_env.firmware.qnet import exp_table, tanh_table

    widths = tuple(int(w) for w in widths)
    if len(widths) < 2 or min(widths) < 1:
        raise ValueError(f"widths must be (inputs, ..., outputs) >= 1, got {widths}")
    if tanh_entries is None:
        tanh_entries = len(tanh_table())
    layers = list(zip(widths[:-1], widths[1:], strict=True))
    weights = sum(n_in * n_out for n_in, n_out in layers)
    tables = weights + sum(8 * n_out for _, n_out in layers) + 19 * widths[0] \
        + 2 * int(tanh_entries)
    code = MLP_CODE_BYTES + MLP_CODE_PER_LAYER * len(layers)
    if sampled:
        tables += 2 * len(exp_table())
        code += MLP_SAMPLE_CODE_BYTES + MLP_SAMPLE_CODE_EXTRA * (int(sampled) - 1)
    if relative:
        tables += 5 * widths[0]
        code += MLP_RELATIVE_CODE_BYTES
    flash = tables + code
    ram = MLP_RAM_BYTES + 4 * max(widths) + 4 * widths[-1] + KILOLIB_RAM_ESTIMATE
    return NetworkFootprint(widths, tables, weights, flash, ram)


def max_hidden_width(n_in: int, n_out: int, hidden_layers: int, sampled: int = 0,
                     relative: bool = False) -> int:
    """The most units per hidden layer (all equal) that fit flash and RAM; 0 if none."""
    best = 0
    for h in range(1, 4096):
        if not network_footprint((n_in, *[h] * hidden_layers, n_out), sampled=sampled,
                                 relative=relative).fits:
            break
        best = h
    return best


def check_network_fits(widths: Sequence[int], sampled: int = 0,
                       relative: bool = False) -> NetworkFootprint:
    """The footprint of ``widths`` (and :func:`network_footprint`'s options) if it fits the
    Kilobot, else ValueError in one line that says what it needs and what fits."""
    fp = network_footprint(widths, sampled=sampled, relative=relative)
    if fp.fits:
        return fp
    n_hidden = len(fp.widths) - 2
    shape = "x".join(map(str, fp.widths[1:-1])) or "linear"
    width = max_hidden_width(fp.widths[0], fp.widths[-1], max(n_hidden, 1), sampled, relative)
    needs = []
    if fp.flash_bytes > fp.flash_budget:
        needs.append(f"~{fp.flash_bytes:,} B of flash ({fp.weight_bytes:,} B of int8 weights) "
                     f"where {fp.flash_budget:,} B are free ({FLASH_FREE:,} B below the "
                     f"bootloader minus kilolib's {KILOLIB_BLANK_TEXT:,} B)")
    if fp.ram_bytes > RAM_BUDGET:
        needs.append(f"~{fp.ram_bytes:,} B of data + bss where {RAM_BUDGET:,} B are allowed "
                     "(2 KB SRAM less the stack)")
    example = [h for h in (64, 48, 32, 16) if h <= width][:1]
    hint = (f"at most {width} units per hidden layer with {max(n_hidden, 1)} hidden "
            f"layer{'s' if max(n_hidden, 1) > 1 else ''}"
            + (f", e.g. net_arch {[example[0]] * max(n_hidden, 1)}" if example else ""))
    raise ValueError(f"the {shape} network ({fp.widths[0]} inputs, {fp.widths[-1]} outputs) "
                     f"does not fit the Kilobot's ATmega328P: it needs {' and '.join(needs)}; "
                     f"{hint} (train with a smaller ppo.net_arch)")


class ToolchainMissing(RuntimeError):
    """A tool of the AVR toolchain (or simavr, or a host C compiler) is not installed."""


def require_tools(*names: str) -> None:
    """ToolchainMissing unless every program in ``names`` is on the PATH."""
    missing = [n for n in names if shutil.which(n) is None]
    if missing:
        raise ToolchainMissing(
            f"missing {', '.join(missing)}: install the AVR toolchain and simulator with "
            f"`apt-get install -y {' '.join(AVR_PACKAGES)}` (and a host C compiler: gcc)")


def make(project: str | Path, *targets: str, timeout: float = 600) -> str:
    """Run ``make`` in ``project``; its output, or RuntimeError with it."""
    require_tools("make")
    proc = subprocess.run(["make", "-C", str(project), *targets], capture_output=True,
                          text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"make {' '.join(targets)} failed in {project}:\n{proc.stdout}"
                           f"\n{proc.stderr}")
    return proc.stdout + proc.stderr


# ---------------------------------------------------------------------- sizes
@dataclass(frozen=True)
class Sizes:
    """avr-size of the shim build and what it means for the robot program."""

    text: int
    data: int
    bss: int
    blank_text: int
    blank_data: int
    blank_bss: int

    @property
    def own_text(self) -> int:
        """The firmware's flash without kilolib (shim build minus an empty shim program)."""
        return self.text - self.blank_text

    @property
    def own_ram(self) -> int:
        return self.data + self.bss - self.blank_data - self.blank_bss

    @property
    def text_budget(self) -> int:
        """What the firmware may use: the free flash minus kilolib's part."""
        return FLASH_FREE - KILOLIB_BLANK_TEXT

    @property
    def robot_text(self) -> int:
        """Estimated flash of the robot program (own part + kilolib's)."""
        return self.own_text + KILOLIB_BLANK_TEXT

    @property
    def robot_ram(self) -> int:
        """Estimated data + bss of the robot program."""
        return self.own_ram + KILOLIB_RAM_ESTIMATE


def avr_size(elf: str | Path) -> tuple[int, int, int]:
    """``(text, data, bss)`` of an ELF (``avr-size``, Berkeley format)."""
    require_tools("avr-size")
    out = subprocess.run(["avr-size", str(elf)], capture_output=True, text=True,
                         check=True).stdout
    row = out.strip().splitlines()[-1].split()
    return int(row[0]), int(row[1]), int(row[2])


def sizes(project: str | Path) -> Sizes:
    """Build the shim firmware and the empty program for the ATmega328P; their sizes."""
    require_tools("avr-gcc", "avr-size")
    make(project, "avr-shim")
    p = Path(project) / "build"
    return Sizes(*avr_size(p / "firmware_shim.elf"), *avr_size(p / "blank_shim.elf"))


def stack_usage(project: str | Path) -> dict[str, int]:
    """``function -> frame bytes`` from the ``-fstack-usage`` files of the shim build."""
    out: dict[str, int] = {}
    for su in sorted((Path(project) / "build" / "avr").rglob("*.su")):
        if su.name == "blank.su":  # the empty program's setup/loop/main
            continue
        for line in su.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) >= 2:
                out[parts[0].rsplit(":", 1)[-1]] = int(parts[1])
    return out


INDIRECT_CALLS = {"kilo_start": ("setup", "loop")}
"""Calls through function pointers that the disassembly does not show."""


def worst_stack(project: str | Path, root: str = "main") -> tuple[int, list[str]]:
    """The deepest call chain from ``root`` of the shim firmware: ``(bytes, chain)``, the
    frames of ``-fstack-usage`` plus 2 bytes of return address per call (library routines
    without a ``.su`` entry count only their return address; :data:`INDIRECT_CALLS` are
    added; interrupts, and the receive callback kilolib calls from one, are not included)."""
    require_tools("avr-objdump")
    elf = Path(project) / "build" / "firmware_shim.elf"
    dis = subprocess.run(["avr-objdump", "-d", str(elf)], capture_output=True, text=True,
                         check=True).stdout
    calls: dict[str, set[str]] = {}
    current = None
    for line in dis.splitlines():
        m = re.match(r"^[0-9a-f]+ <([^>]+)>:", line)
        if m:
            current = m.group(1)
            calls.setdefault(current, set())
            continue
        m = re.search(r"\b(r?call)\b.*<([^>+]+)>", line)
        if m and current is not None:
            calls[current].add(m.group(2))
    for fn, callees in INDIRECT_CALLS.items():
        calls.setdefault(fn, set()).update(callees)
    frames = stack_usage(project)

    def frame(fn: str) -> int:  # "dense.constprop.0" in the ELF is "dense.constprop" in .su
        for name in (fn, re.sub(r"\.\d+$", "", fn), fn.split(".")[0]):
            if name in frames:
                return frames[name]
        return 0

    memo: dict[str, tuple[int, list[str]]] = {}

    def depth(fn: str, seen: frozenset[str]) -> tuple[int, list[str]]:
        if fn in memo:
            return memo[fn]
        best = (0, [])
        for callee in calls.get(fn, ()):
            if callee in seen:
                continue
            d, chain = depth(callee, seen | {callee})
            if d + 2 > best[0]:
                best = (d + 2, chain)
        res = (frame(fn) + best[0], [fn, *best[1]])
        memo[fn] = res
        return res

    return depth(root, frozenset({root}))


# ---------------------------------------------------------------------- host replays
def write_replay_file(path: str | Path, q: np.ndarray, u: np.ndarray) -> None:
    """The replay input of ``ke_replay.c``: observations ``q`` ``(T, N, D)`` int16 and
    draws ``u`` ``(T, N, 3)`` (16-bit)."""
    q = np.asarray(q)
    u = np.asarray(u)
    t, n, d = q.shape
    if u.shape != (t, n, 3):
        raise ValueError(f"draws must be (T, N, 3) = {(t, n, 3)}, got {u.shape}")
    rows = np.concatenate([q.astype("<i2").view("<u2"), u.astype("<u2")], axis=2)
    header = b"KER1" + np.array([n, t & 0xFFFF, t >> 16, d], dtype="<u2").tobytes()
    with atomic_write(path, "wb", guard=False) as fh:  # scratch input of a replay
        fh.write(header + rows.astype("<u2").tobytes())


def run_host_replay(project: str | Path, q: np.ndarray, u: np.ndarray | None = None,
                    timeout: float = 600) -> np.ndarray:
    """Actions ``(T, N, 3)`` of the host build on observations ``q`` and draws ``u``
    (default zeros)."""
    require_tools("make", "cc")
    make(project, "build/replay_host")
    q = np.asarray(q)
    if u is None:
        u = np.zeros((*q.shape[:2], 3), dtype=np.int64)
    path = Path(project) / "build" / "replay_input.bin"
    write_replay_file(path, q, u)
    with open(path, "rb") as fh:
        proc = subprocess.run([str(Path(project) / "build" / "replay_host")], stdin=fh,
                              capture_output=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"replay_host failed: {proc.stderr.decode()}")
    out = np.frombuffer(proc.stdout, dtype=np.uint8)
    return out.reshape(q.shape[0], q.shape[1], 3).astype(np.int64)


def run_firmware_host(project: str | Path, script: str, timeout: float = 120) -> list[dict]:
    """Run the whole firmware on the host's scripted world (``shim/kilolib_host.c``); one
    dict per control step: ``obs`` (D,), ``u`` (3,), ``action`` (3,), ``estimate_q`` (before
    the step's update) and ``inbox_n`` (the senders that update averages)."""
    require_tools("make", "cc")
    make(project, "build/firmware_host")
    proc = subprocess.run([str(Path(project) / "build" / "firmware_host")], input=script,
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"firmware_host failed: {proc.stderr}")
    steps = []
    for line in proc.stdout.splitlines():
        if not line.startswith("obs "):
            continue
        head, _, rest = line[4:].partition(" u ")
        u, _, rest = rest.partition(" act ")
        act, _, rest = rest.partition(" est ")
        est, _, inbox_n = rest.partition(" in ")
        steps.append({"obs": np.array(head.split(), dtype=np.int64),
                      "u": np.array(u.split(), dtype=np.int64),
                      "action": np.array(act.split(), dtype=np.int64),
                      "estimate_q": int(est), "inbox_n": int(inbox_n)})
    return steps


# ---------------------------------------------------------------------- simavr
def write_replay_data(project: str | Path, q: np.ndarray, u: np.ndarray) -> None:
    """``replay_data.h``: observations ``(T, N, D)`` and draws ``(T, N, 3)`` in flash, for
    ``ke_avr_replay.c``."""
    q = np.asarray(q, dtype=np.int64)
    u = np.asarray(u, dtype=np.int64)
    t, n, _ = q.shape

    def arr(ctype: str, name: str, v: np.ndarray) -> str:
        vals = [str(int(x)) for x in v.ravel()]
        body = ",\n    ".join(", ".join(vals[i:i + 20]) for i in range(0, len(vals), 20))
        return f"static const {ctype} {name}[{len(vals)}] PROGMEM = {{\n    {body}\n}};\n"

    text = ("/* Recorded inputs for ke_avr_replay.c (kilo_env.firmware.build). */\n"
            "#include <avr/pgmspace.h>\n"
            f"#define KE_REPLAY_STEPS {t}\n#define KE_REPLAY_ROBOTS {n}\n"
            + arr("int16_t", "ke_replay_obs", q) + arr("uint16_t", "ke_replay_u", u))
    with atomic_write(Path(project) / "replay_data.h", guard=False) as fh:  # a build input
        fh.write(text)


@dataclass(frozen=True)
class SimavrRun:
    """What the AVR build printed under simavr."""

    actions: np.ndarray
    """``(T, N, 3)``."""
    worst_ticks: int
    """The slowest ``ke_ctl_act`` in timer1 ticks of 64 cycles."""
    stack_bytes: int
    """Peak stack (painted-stack high-water mark) [B]."""

    @property
    def worst_ms(self) -> float:
        """The slowest ``ke_ctl_act`` at 8 MHz [ms]."""
        return self.worst_ticks * 64 / 8e6 * 1e3


def run_simavr(project: str | Path, q: np.ndarray, u: np.ndarray | None = None,
               timeout: float = 600) -> SimavrRun:
    """Build ``ke_avr_replay.c`` with the inputs ``q`` (and draws ``u``) and run it under
    simavr (ATmega328P, 8 MHz)."""
    require_tools("avr-gcc", "simavr")
    q = np.asarray(q)
    if u is None:
        u = np.zeros((*q.shape[:2], 3), dtype=np.int64)
    write_replay_data(project, q, u)
    elf = Path(project) / "build" / "replay_avr.elf"
    if elf.exists():
        elf.unlink()
    make(project, "simavr")
    proc = subprocess.run(["simavr", "-m", "atmega328p", "-f", "8000000", str(elf)],
                          capture_output=True, text=True, timeout=timeout)
    text = re.sub(r"\x1b\[[0-9;]*m", "", proc.stdout + proc.stderr)
    acts = [list(map(int, m.groups())) for m in re.finditer(r"A (\d+) (\d+) (\d+)", text)]
    summary = re.search(r"T (\d+) S (\d+)", text)
    if summary is None or len(acts) != q.shape[0] * q.shape[1]:
        raise RuntimeError(f"simavr run incomplete ({len(acts)} actions):\n{text[-2000:]}")
    return SimavrRun(np.array(acts, dtype=np.int64).reshape(q.shape[0], q.shape[1], 3),
                     int(summary.group(1)), int(summary.group(2)))
