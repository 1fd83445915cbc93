"""A trained PPO actor as an integer network: the firmware's arithmetic and its numpy reference.

The float policy (:class:`kilo_env.training.policy.PPOPolicy` with ``sampling="none"``) is
``argmax`` per action component of ``L(tanh(... tanh(W1 x + b1) ...))`` on the normalised
observation ``x = clip((obs' - mean) / std, -clip, clip)`` (``obs'``: the policy's view of
training, its clock and levels transforms). The integer network computes the same from the
robot's integer observation (:mod:`kilo_env.firmware.contract`):

0. **Levels** (``levels="relative"`` only): the light column becomes ``32 q_light - q_z`` and
   every neighbour's estimate ``q_zj - q_z`` (0 where its ``present`` column is 0), in units
   of the estimate (``1 / (32 x 1023)``); the own estimate column is the constant 0.
1. **Input** (observation normalisation folded in): for every column ``j`` a per-input
   integer affine map and clamp, ``x_j = clamp((clamp(q_j - c_j, dlo_j, dhi_j) a_j + b_j)
   >> sh_j, -Z, Z)``: the normalised value x 1024 (``Z`` = clip x 1024), no float at run
   time.
2. **Layers**: int8 weights with one scale per row (``w = scale_row * W8``), int32 sums of
   ``W8 x``, then ``y = ((sum * m_row + 2^(rq-1)) >> rq) + b_row`` (int64 product) is the
   pre-activation x 4096, and ``h = tanh(y)`` x 16384 from a table of ``tanh(i / 32)`` with
   linear interpolation.
3. **Output**: the last layer's ``y`` (logits x 65536); the most likely value of every
   component is the first maximum of its slice. A *sampled* component (the motion under
   ``deploy_sampling="motion"``) draws from its softmax with the step's 16-bit uniform ``U_k``
   (:data:`~kilo_env.firmware.contract.DRAWS`): weights ``w_i = E(max - y_i)`` from a table
   of ``32768 exp(-i / 16)`` with linear interpolation, and the value is the first ``i``
   whose running sum of ``w`` exceeds ``floor(U_k sum(w) / 65536)``.

:meth:`QuantNet.act` is the reference the C (``mlp.c``) must match bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kilo_env.firmware.contract import Contract
from kilo_env.payload import ESTIMATE_SCALE, LIGHT_MAX

__all__ = ["HIDDEN_Q", "INPUT_Q", "QuantLayer", "QuantNet", "TANH_STEP", "actor_widths",
           "exp_q", "exp_table", "sample_float", "sample_q", "tanh_table"]

INPUT_Q = 1024
"""Input activations: normalised value x 1024 (int16)."""
HIDDEN_Q = 16384
"""Hidden activations: tanh x 16384 (int16)."""
PRE_Q = 4096
"""Hidden pre-activations: x 4096 (int32)."""
LOGIT_Q = 65536
"""Logits: x 65536 (int32)."""
TANH_STEP = 128
"""Table step in pre-activation units (1/32)."""
TANH_SHIFT = 7
EXP_ONE = 32768
"""Softmax weights: exp x 32768 (uint16)."""
EXP_SHIFT = 12
"""The exp table's step is ``2^12 / 65536 = 1/16`` in logit units."""
_LIMIT = 2 ** 30


def tanh_table() -> np.ndarray:
    """``round(16384 tanh(i / 32))`` for ``i = 0 ..`` up to the first entry equal to 16384."""
    out = []
    i = 0
    while True:
        v = int(np.rint(HIDDEN_Q * math.tanh(i * TANH_STEP / PRE_Q)))
        out.append(v)
        if v >= HIDDEN_Q:
            return np.array(out, dtype=np.int64)
        i += 1


def exp_table() -> np.ndarray:
    """``round(32768 exp(-i / 16))`` for ``i = 0 ..`` down to the first entry equal to 0."""
    out = []
    i = 0
    while True:
        v = int(np.rint(EXP_ONE * math.exp(-i * (1 << EXP_SHIFT) / LOGIT_Q)))
        out.append(v)
        if v == 0:
            return np.array(out, dtype=np.int64)
        i += 1


def exp_q(d: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``32768 exp(-d / 65536)`` of logit gaps ``d >= 0`` (x 65536), the firmware's way."""
    d = np.asarray(d, dtype=np.int64)
    idx = d >> EXP_SHIFT
    n = len(table)
    inside = idx < n - 1
    i = np.where(inside, idx, 0)
    t0 = table[i]
    t1 = table[i + 1]
    step = 1 << EXP_SHIFT
    t = t0 - (((t0 - t1) * (d & (step - 1)) + step // 2) >> EXP_SHIFT)
    return np.where(inside, t, 0)


def sample_q(logits: np.ndarray, u: np.ndarray, table: np.ndarray) -> np.ndarray:
    """The sampled value ``(n,)`` of integer logits ``(n, m)`` with 16-bit uniforms ``u``
    ``(n,)``: the first ``i`` whose running sum of ``exp_q(max - y)`` exceeds
    ``floor(u sum / 65536)``."""
    lg = np.asarray(logits, dtype=np.int64)
    w = exp_q(lg.max(axis=1, keepdims=True) - lg, table)
    csum = np.cumsum(w, axis=1)
    thr = (np.asarray(u, dtype=np.int64) * csum[:, -1]) >> 16
    return np.argmax(csum > thr[:, None], axis=1)


def sample_float(probs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The float policy's sample ``(n,)`` from probabilities ``(n, m)`` with the same 16-bit
    uniforms: the first ``i`` whose cumulative probability exceeds ``u / 65536``."""
    csum = np.cumsum(np.asarray(probs, dtype=np.float64), axis=1)
    csum[:, -1] = np.inf  # rounding never leaves the last value unreachable
    return np.argmax(csum > (np.asarray(u, dtype=np.float64) / 65536.0)[:, None], axis=1)


def tanh_q(y: np.ndarray, table: np.ndarray) -> np.ndarray:
    """tanh of pre-activations ``y`` (x 4096) as x 16384, the firmware's way."""
    y = np.asarray(y, dtype=np.int64)
    a = np.abs(y)
    idx = a >> TANH_SHIFT
    n = len(table)
    inside = idx < n - 1
    i = np.where(inside, idx, 0)
    t0 = table[i]
    t1 = table[i + 1]
    t = t0 + (((t1 - t0) * (a & (TANH_STEP - 1)) + TANH_STEP // 2) >> TANH_SHIFT)
    t = np.where(inside, t, HIDDEN_Q)
    return np.where(y < 0, -t, t)


def actor_widths(policy: Any) -> list[int]:
    """Layer widths (inputs, hidden..., outputs) of a loaded PPOPolicy's actor, read from its
    torch modules without quantising (what :meth:`QuantNet.from_policy` would build)."""
    import torch

    net = policy.model.policy
    linears = [m for m in net.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears.append(net.action_net)
    return [int(linears[0].in_features)] + [int(m.out_features) for m in linears]


def _relative_columns(contract: Contract) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 0's tables (multiplier, subtracted column, gate column) of ``contract``."""
    lay = contract.layout
    d = lay.size
    mul = np.ones(d, dtype=np.int64)
    ref = np.full(d, -1, dtype=np.int64)
    gate = np.full(d, -1, dtype=np.int64)
    own, nbo = lay.own_offsets, lay.neighbour_offsets
    z = own["estimate"]
    mul[own["light"]], ref[own["light"]] = ESTIMATE_SCALE, z
    for k in range(lay.max_neighbours):
        base = lay.own_size + k * lay.neighbour_size
        ref[base + nbo["estimate"]] = z
        gate[base + nbo["estimate"]] = base + nbo["present"]
    return mul, ref, gate


@dataclass(frozen=True)
class QuantLayer:
    """One dense layer: int8 weights ``(out, in)``, row multipliers and biases (int32), the
    shift, and whether tanh follows."""

    w: np.ndarray
    m: np.ndarray
    b: np.ndarray
    rq: int
    act: bool

    def forward(self, x: np.ndarray, table: np.ndarray) -> np.ndarray:
        acc = x.astype(np.int64) @ self.w.T.astype(np.int64)
        y = ((acc * self.m + (1 << self.rq >> 1)) >> self.rq) + self.b
        return tanh_q(y, table) if self.act else y


def _quantise_layer(weight: np.ndarray, bias: np.ndarray, in_q: int, out_q: int, act: bool,
                    max_sum: float) -> QuantLayer:
    """int8 rows of ``weight`` (float), multipliers and biases for inputs scaled by ``in_q``
    (outputs by ``out_q``) whose int32 sums are at most ``max_sum``."""
    weight = np.asarray(weight, dtype=np.float64)
    bias = np.asarray(bias, dtype=np.float64)
    peak = np.abs(weight).max(axis=1)
    scale = np.where(peak > 0, peak / 127.0, 1.0)
    w8 = np.clip(np.rint(weight / scale[:, None]), -127, 127).astype(np.int8)
    m_real = scale * out_q / in_q  # output units per unit of the int sum
    rq = 40
    while rq > 0 and np.abs(m_real).max() * 2 ** rq >= _LIMIT:
        rq -= 1
    m = np.rint(m_real * 2 ** rq).astype(np.int64)
    b = np.rint(bias * out_q).astype(np.int64)
    if np.abs(b).max() >= _LIMIT:
        raise ValueError("a bias is too large for the integer network")
    if max_sum * np.abs(m).max() + 2 ** rq >= 2 ** 62:
        raise ValueError("layer too large for the int64 requantisation")
    return QuantLayer(w8, m, b, rq, act)


@dataclass(frozen=True)
class QuantNet:
    """The integer actor (see the module docstring); build it with :meth:`from_policy`."""

    contract: Contract
    in_lo: np.ndarray
    in_hi: np.ndarray
    in_c: np.ndarray
    in_dlo: np.ndarray
    in_dhi: np.ndarray
    in_a: np.ndarray
    in_b: np.ndarray
    in_sh: np.ndarray
    zclip: int
    layers: tuple[QuantLayer, ...]
    splits: tuple[int, ...]
    table: np.ndarray
    sampled: tuple[bool, ...] = (False, False, False)
    """Per action component: drawn from its softmax (else its most likely value)."""
    rel_mul: np.ndarray | None = None
    """``levels="relative"``: per column the multiplier of ``q_j``, the column subtracted
    (-1: none) and the gate column (-1: none); None: absolute levels."""
    rel_ref: np.ndarray | None = None
    rel_gate: np.ndarray | None = None
    exp: np.ndarray = field(default_factory=lambda: exp_table())

    # ------------------------------------------------------------------ build
    @classmethod
    def from_policy(cls, policy: Any, contract: Contract) -> QuantNet:
        """From a loaded :class:`~kilo_env.training.policy.PPOPolicy` (its SB3 model,
        VecNormalize statistics and clock mode)."""
        import torch

        model = policy.model
        net = model.policy
        layers = []
        for mod in net.mlp_extractor.policy_net:
            if isinstance(mod, torch.nn.Linear):
                layers.append([mod.weight.detach().cpu().numpy().astype(np.float64),
                               mod.bias.detach().cpu().numpy().astype(np.float64), False])
            elif isinstance(mod, torch.nn.Tanh):
                if not layers or layers[-1][2]:
                    raise ValueError("expected Linear, Tanh, Linear, Tanh, ...")
                layers[-1][2] = True
            else:
                raise ValueError(f"the firmware supports Linear + Tanh actors, found "
                                 f"{type(mod).__name__}")
        if not all(act for _, _, act in layers):
            raise ValueError("every hidden layer of the actor must be followed by Tanh")
        head = net.action_net
        layers.append([head.weight.detach().cpu().numpy().astype(np.float64),
                       head.bias.detach().cpu().numpy().astype(np.float64), False])
        nvec = tuple(int(n) for n in model.action_space.nvec)
        d = contract.layout.size
        if layers[0][0].shape[1] != d:
            raise ValueError(f"the model takes {layers[0][0].shape[1]} inputs, the contract "
                             f"has {d}")
        mean = np.zeros(d)
        var = np.ones(d)
        eps = 0.0
        clip = math.inf
        norm = policy.normalize
        if norm is not None and norm.norm_obs:
            mean = np.asarray(norm.obs_rms.mean, dtype=np.float64)
            var = np.asarray(norm.obs_rms.var, dtype=np.float64)
            eps = float(norm.epsilon)
            clip = float(norm.clip_obs)
        cfg = policy.train_config
        clock_mode = cfg.clock if cfg is not None else "episode"
        clock_h = cfg.clock_horizon_s if cfg is not None else None
        levels = cfg.levels if cfg is not None else "absolute"
        from kilo_env.training.policy import sampled_parts

        sampled = sampled_parts(cfg.deploy_sampling if cfg is not None else "none", len(nvec))
        return cls._build(contract, mean, np.sqrt(var + eps), clip, clock_mode, clock_h,
                          layers, nvec, levels=levels, sampled=sampled)

    @classmethod
    def _build(cls, contract: Contract, mean: np.ndarray, std: np.ndarray, clip: float,
               clock_mode: str, clock_horizon_s: float | None, layers: list,
               nvec: tuple[int, ...], levels: str = "absolute",
               sampled: tuple[bool, ...] | None = None) -> QuantNet:
        d = contract.layout.size
        lo, hi = contract.bounds()
        lo = lo.astype(np.int64)
        hi = hi.astype(np.int64)
        unit = contract.units()
        o_clock = contract.layout.own_offsets["clock"]
        const = np.zeros(d, dtype=bool)  # columns that are a constant input
        rel = None
        if levels == "relative":
            rel = _relative_columns(contract)
            moved = rel[1] >= 0
            e = ESTIMATE_SCALE * LIGHT_MAX
            lo[moved], hi[moved], unit[moved] = -e, e, 1.0 / e
            const[contract.layout.own_offsets["estimate"]] = True
        elif levels != "absolute":
            raise ValueError(f"unknown levels mode {levels!r}")
        sampled = tuple(bool(x) for x in (sampled or (False,) * len(nvec)))
        if len(sampled) != len(nvec):
            raise ValueError(f"sampled has {len(sampled)} entries for {len(nvec)} components")
        if clock_mode == "mask":
            const[o_clock] = True
        elif clock_mode == "absolute":
            unit[o_clock] = contract.dt_s / clock_horizon_s
            hi[o_clock] = min(32767, int(math.floor(clock_horizon_s / contract.dt_s + 1e-9)))
        elif clock_mode == "episode":
            if contract.horizon_s is None:
                raise ValueError("clock mode 'episode' needs the episode length (horizon_s)")
        else:
            raise ValueError(f"unknown clock mode {clock_mode!r}")
        zclip = 32767 if not math.isfinite(clip) else int(round(clip * INPUT_Q))
        zlim = min(zclip, 32767) / INPUT_Q
        c = np.zeros(d, dtype=np.int64)
        dlo = np.zeros(d, dtype=np.int64)
        dhi = np.zeros(d, dtype=np.int64)
        a = np.zeros(d, dtype=np.int64)
        b = np.zeros(d, dtype=np.int64)
        sh = np.zeros(d, dtype=np.int64)
        for j in range(d):
            k = unit[j] / std[j]  # normalised value per integer step
            c0 = -mean[j] / std[j]
            if const[j] or k == 0.0:
                r = float(np.clip(c0, -zlim, zlim))
                c[j], dlo[j], dhi[j] = lo[j], 0, 0
                kk = 0.0
            else:
                c[j] = int(np.clip(np.rint(mean[j] / unit[j]), lo[j], hi[j]))
                r = k * c[j] + c0
                reach = int(math.ceil((zlim + abs(r)) / k)) + 1
                dlo[j] = max(lo[j] - c[j], -reach)
                dhi[j] = min(hi[j] - c[j], reach)
                kk = k
            dmax = max(abs(dlo[j]), abs(dhi[j]))
            s = 30
            while s > 0 and (dmax * abs(kk) * INPUT_Q * 2 ** s + abs(r) * INPUT_Q * 2 ** s
                             + 2 ** s >= _LIMIT):
                s -= 1
            sh[j] = s
            a[j] = int(np.rint(kk * INPUT_Q * 2 ** s))
            b[j] = int(np.rint(r * INPUT_Q * 2 ** s)) + (1 << s >> 1)
            if dmax * abs(a[j]) + abs(b[j]) >= 2 ** 31:
                raise ValueError(f"input {j}: the integer map overflows")
            if max(abs(lo[j]), abs(hi[j]), abs(c[j]), dmax) > 32767:
                raise ValueError(f"input {j}: its integer range does not fit int16")
        qlayers = []
        in_q = INPUT_Q
        max_in = float(min(zclip, 32767))
        for w, bias, act in layers:
            max_sum = max_in * 127 * w.shape[1]
            if max_sum >= 2 ** 31:
                raise ValueError("a layer's int32 sum could overflow")
            qlayers.append(_quantise_layer(w, bias, in_q, PRE_Q if act else LOGIT_Q, act,
                                           max_sum))
            in_q = HIDDEN_Q
            max_in = float(HIDDEN_Q)
        if qlayers[-1].w.shape[0] != sum(nvec):
            raise ValueError(f"the action head has {qlayers[-1].w.shape[0]} outputs, the "
                             f"action space {nvec}")
        return cls(contract, lo, hi, c, dlo, dhi, a, b, sh, zclip, tuple(qlayers), nvec,
                   tanh_table(), sampled, *(rel if rel is not None else (None, None, None)))

    # ------------------------------------------------------------------ the reference
    @property
    def relative(self) -> bool:
        return self.rel_mul is not None

    def levels_view(self, q: np.ndarray) -> np.ndarray:
        """Step 0 of the module docstring: ``q`` ``(n, D)`` with relative levels (a copy)."""
        q = np.asarray(q, dtype=np.int64)
        if not self.relative:
            return q.copy()
        ref = np.where(self.rel_ref >= 0, self.rel_ref, 0)
        out = q * self.rel_mul - np.where(self.rel_ref >= 0, q[:, ref], 0)
        gate = np.where(self.rel_gate >= 0, self.rel_gate, 0)
        return np.where((self.rel_gate >= 0) & (q[:, gate] == 0), 0, out)

    def inputs(self, q: np.ndarray) -> np.ndarray:
        """The quantised normalised inputs (x 1024) of robot observations ``q`` ``(n, D)``."""
        q = self.levels_view(np.atleast_2d(q))
        x = np.clip(q, self.in_lo, self.in_hi)
        dd = np.clip(x - self.in_c, self.in_dlo, self.in_dhi)
        z = (dd * self.in_a + self.in_b) >> self.in_sh
        return np.clip(z, -self.zclip, self.zclip)

    def logits(self, q: np.ndarray) -> np.ndarray:
        """Integer logits (x 65536) ``(n, sum(nvec))`` of robot observations ``q``."""
        x = self.inputs(q)
        for layer in self.layers:
            x = layer.forward(x, self.table)
        return x

    def act(self, q: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(n, 3)`` int64: the first maximum of every component's logits, or for a
        sampled component its draw with the uniforms ``u`` ``(n, DRAWS)`` (component ``k``
        uses ``u[:, k]``; needed when a component is sampled)."""
        lg = self.logits(np.atleast_2d(q))
        if any(self.sampled) and u is None:
            raise ValueError("this network samples a component: pass its uniforms u")
        out, o = [], 0
        for k, n in enumerate(self.splits):
            part = lg[:, o:o + n]
            out.append(sample_q(part, np.atleast_2d(u)[:, k], self.exp) if self.sampled[k]
                       else np.argmax(part, axis=1))
            o += n
        return np.stack(out, axis=1).astype(np.int64)

    # ------------------------------------------------------------------ sizes
    @property
    def n_params(self) -> int:
        return sum(layer.w.size + layer.b.size for layer in self.layers)

    def widths(self) -> list[int]:
        return [self.layers[0].w.shape[1]] + [layer.w.shape[0] for layer in self.layers]

    def weights_header(self) -> str:
        """``ke_weights.h``: every table of the network in flash (``KE_ROM``)."""
        def arr(ctype: str, name: str, values: np.ndarray, per_line: int = 16) -> str:
            suffix = "L" if ctype == "int32_t" else ""
            vals = [f"{int(v)}{suffix}" for v in np.asarray(values).ravel()]
            lines = [", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)]
            body = ",\n    ".join(lines)
            return f"static const {ctype} {name}[{len(vals)}] KE_ROM = {{\n    {body}\n}};\n"

        widths = self.widths()
        out = ["/* Generated by `kilo-env export`: the integer PPO actor (kilo_env/firmware/",
               " * qnet.py). Do not edit. */",
               "#ifndef KE_WEIGHTS_H", "#define KE_WEIGHTS_H", "",
               f"#define KE_MLP_N_IN {widths[0]}",
               f"#define KE_MLP_N_OUT {widths[-1]}",
               f"#define KE_MLP_MAX_WIDTH {max(widths)}",
               f"#define KE_MLP_ZCLIP {self.zclip}",
               f"#define KE_TANH_N {len(self.table)}",
               f"#define KE_TANH_ONE {HIDDEN_Q}",
               f"#define KE_TANH_SHIFT {TANH_SHIFT}"]
        for k, n in enumerate(self.splits):
            out.append(f"#define KE_MLP_SPLIT{k} {n}")
            out.append(f"#define KE_MLP_SAMPLED{k} {int(self.sampled[k])}")
        out.append(f"#define KE_MLP_N_SPLITS {len(self.splits)}")
        out.append(f"#define KE_MLP_ANY_SAMPLED {int(any(self.sampled))}")
        out.append(f"#define KE_MLP_RELATIVE {int(self.relative)}")
        if any(self.sampled):
            out.append(f"#define KE_EXP_N {len(self.exp)}")
            out.append(f"#define KE_EXP_SHIFT {EXP_SHIFT}")
        out.append("")
        out.append(arr("int16_t", "ke_in_lo", self.in_lo))
        out.append(arr("int16_t", "ke_in_hi", self.in_hi))
        out.append(arr("int16_t", "ke_in_c", self.in_c))
        out.append(arr("int16_t", "ke_in_dlo", self.in_dlo))
        out.append(arr("int16_t", "ke_in_dhi", self.in_dhi))
        out.append(arr("int32_t", "ke_in_a", self.in_a, 8))
        out.append(arr("int32_t", "ke_in_b", self.in_b, 8))
        out.append(arr("uint8_t", "ke_in_sh", self.in_sh))
        out.append(arr("int16_t", "ke_tanh", self.table))
        if any(self.sampled):
            out.append(arr("uint16_t", "ke_exp", self.exp))
        if self.relative:
            out.append(arr("int8_t", "ke_in_mul", self.rel_mul))
            out.append(arr("int16_t", "ke_in_ref", self.rel_ref))
            out.append(arr("int16_t", "ke_in_gate", self.rel_gate))
        calls = []
        for k, layer in enumerate(self.layers):
            out.append(arr("int8_t", f"ke_w{k}", layer.w, 25))
            out.append(arr("int32_t", f"ke_m{k}", layer.m, 8))
            out.append(arr("int32_t", f"ke_b{k}", layer.b, 8))
            n_out, n_in = layer.w.shape
            calls.append(f"    L({k}, {n_in}, {n_out}, {layer.rq}, {int(layer.act)})")
        out.append("/* L(index, inputs, outputs, shift, tanh) for every layer, in order */")
        out.append("#define KE_MLP_LAYERS(L) \\\n" + " \\\n".join(calls))
        out.append("")
        out.append("#endif")
        return "\n".join(out) + "\n"
