"""The deployable policy of an RLlib checkpoint as data: no pickle, no Ray to load it.

An RLlib checkpoint (``Algorithm.save_to_path``) is a tree of pickles. So every checkpoint
``kilo-env train --backend rllib`` writes (``DIR/rllib/`` and ``DIR/checkpoints/rllib_<steps>/``)
also holds, inside the folder, the part of it a policy needs:

    policy.json   format ``kilo_env.rllib_policy``, version, spaces, the actor as a list of
                  layers, the SharedObsFilter statistics, the observation transform (clock,
                  levels, layout), the sha256 of the npz
    policy.npz    the actor's tensors (float32), by the names the layers give

The actor is what the shared RLModule's ``forward_inference`` computes: RLlib's default PPO
module runs ``pi(actor_encoder(obs))``, both MLPs (``nn.Sequential`` of Linear, activation
and LayerNorm layers); their layers are written in order and rebuilt as a plain torch
``nn.Sequential``, whose output (the MultiDiscrete logits, ``action_dist_inputs``) is checked,
when written, to equal the module's exactly on a probe batch. The file pair and the spaces use
the helpers of :mod:`kilo_env.training.policy_data` (hash checked, ``allow_pickle=False``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.observation import ObservationLayout
from kilo_env.training.policy_data import (
    bad_file,
    check_floats,
    read_spaces,
    read_verified,
    spaces_meta,
    write_verified,
)

__all__ = ["DATA_JSON", "DATA_NPZ", "FORMAT", "VERSION", "ObsFilterStats", "ObsTransform",
           "RLlibPolicyData", "load_rllib_policy_data", "write_rllib_policy_data"]

FORMAT = "kilo_env.rllib_policy"
VERSION = 1
DATA_JSON = "policy.json"
DATA_NPZ = "policy.npz"
ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu", "SiLU": "silu", "Sigmoid": "sigmoid"}
"""torch activation layers (without parameters) the format holds, by their names in it."""


@dataclass(frozen=True)
class ObsTransform:
    """The run's observation transform (what ``SavedPolicy._training_view`` reads of a
    TrainConfig)."""

    clock: str
    clock_horizon_s: float
    levels: str
    n_signals: int
    max_neighbours: int

    def observation_layout(self) -> ObservationLayout:
        return ObservationLayout(self.n_signals, self.max_neighbours)


@dataclass(frozen=True)
class ObsFilterStats:
    """The SharedObsFilter's statistics, applied as RLlib's MeanStdFilter does:
    ``clip((x - mean) / (std + epsilon), -clip, clip)`` in float64, back to float32."""

    mean: np.ndarray  # float64
    std: np.ndarray  # float32, as RLlib's RunningStat gives it
    epsilon: float
    clip: float | None
    demean: bool
    destd: bool

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if self.demean:
            x = x - self.mean
        if self.destd:
            x = x / (self.std + self.epsilon)
        if self.clip:
            x = np.clip(x, -self.clip, self.clip)
        return x.astype(np.float32)


@dataclass(frozen=True)
class RLlibPolicyData:
    """A loaded data-only RLlib policy: the actor (a torch ``nn.Sequential`` giving the
    logits), the spaces, the filter statistics (None: raw observations), the transform, the
    files read."""

    actor: Any
    obs_dim: int
    nvec: np.ndarray
    obs_filter: ObsFilterStats | None
    transform: ObsTransform
    files: tuple[Path, Path]


# ------------------------------------------------------------------------------- writing
def _layers(module: Any) -> list[Any]:
    """The torch layers of ``module``'s inference path (actor encoder, then pi head), or
    ValueError for a module that is not RLlib's default PPO MLP module."""
    name = type(module).__name__
    encoder = getattr(module, "encoder", None)
    trunk = getattr(encoder, "actor_encoder", None) or getattr(encoder, "encoder", None)
    pi = getattr(module, "pi", None)
    try:
        trunk_mlp, pi_mlp = trunk.net.mlp, pi.net.mlp
    except AttributeError:
        raise ValueError(f"cannot write the RLlib module {name} as data: it is not RLlib's "
                         "default PPO module with MLP encoder and head") from None
    if module.is_stateful() or getattr(pi, "clip_log_std", False):
        raise ValueError(f"cannot write the RLlib module {name} as data: stateful, or a "
                         "Gaussian head")
    return [*trunk_mlp, *pi_mlp]


def _layer_meta(k: int, layer: Any, tensors: dict[str, np.ndarray]) -> dict[str, Any] | None:
    import torch

    kind = type(layer).__name__

    def put(name: str, t: Any) -> str | None:
        if t is None:
            return None
        tensors[f"actor.{k}.{name}"] = t.detach().cpu().numpy().astype(np.float32)
        return f"actor.{k}.{name}"

    if isinstance(layer, torch.nn.Linear):
        return {"op": "linear", "weight": put("weight", layer.weight),
                "bias": put("bias", layer.bias)}
    if isinstance(layer, torch.nn.LayerNorm) and len(layer.normalized_shape) == 1:
        return {"op": "layer_norm", "size": int(layer.normalized_shape[0]),
                "eps": float(layer.eps), "weight": put("weight", layer.weight),
                "bias": put("bias", layer.bias)}
    if kind in ACTIVATIONS and not list(layer.parameters()):
        return {"op": ACTIVATIONS[kind]}
    if isinstance(layer, torch.nn.Identity):
        return None
    raise ValueError(f"cannot write the RLlib policy as data: layer {kind} is not one the "
                     f"format holds (Linear, LayerNorm, {', '.join(ACTIVATIONS)})")


def write_rllib_policy_data(checkpoint: Path, config: Any, module_id: str
                            ) -> tuple[Path, Path]:
    """Write the policy (RLModule ``module_id``) of the RLlib checkpoint folder
    ``checkpoint`` (just saved by this run: its module and connector pickles are our own) as
    ``policy.json`` / ``policy.npz`` inside it, with ``config``'s (a TrainConfig) observation
    transform. ValueError if the
    module is not one the format holds or the rebuilt actor does not reproduce it."""
    import ray
    import torch
    from ray.rllib.connectors.env_to_module import EnvToModulePipeline
    from ray.rllib.core.rl_module.rl_module import RLModule
    from ray.rllib.utils.numpy import SMALL_NUMBER

    from kilo_env.training.rllib_env import SharedObsFilter

    checkpoint = Path(checkpoint)
    module = RLModule.from_checkpoint(checkpoint / "learner_group" / "learner" / "rl_module"
                                      / module_id)
    module.eval()
    tensors: dict[str, np.ndarray] = {}
    layers = [m for k, layer in enumerate(_layers(module))
              if (m := _layer_meta(k, layer, tensors)) is not None]
    obs_filter = None
    connector_dir = checkpoint / "env_runner" / "env_to_module_connector"
    if connector_dir.is_dir():
        pipeline = EnvToModulePipeline.from_checkpoint(connector_dir)
        flt = next((c for c in pipeline.connectors if isinstance(c, SharedObsFilter)), None)
        if flt is not None:
            if flt._filters is None:
                flt._init_new_filters()
            running = flt._filters[SharedObsFilter.KEY]
            rs = running.running_stats
            obs_filter = {"mean": np.asarray(rs.mean, np.float64).tolist(),
                          "std": np.asarray(rs.std, np.float32).astype(np.float64).tolist(),
                          "epsilon": float(SMALL_NUMBER),
                          "clip": float(running.clip) if running.clip else None,
                          "demean": bool(running.demean), "destd": bool(running.destd)}
    layout = config.observation_layout()
    meta = {"format": FORMAT, "version": VERSION,
            **spaces_meta(module.observation_space, module.action_space),
            "actor": layers, "obs_filter": obs_filter,
            "transform": {"clock": config.clock, "clock_horizon_s": float(config.clock_horizon_s),
                          "levels": config.levels, "n_signals": int(layout.n_signals),
                          "max_neighbours": int(layout.max_neighbours)},
            "written_by": {"ray": ray.__version__, "module": type(module).__qualname__}}
    actor = _build_actor(checkpoint, layers, tensors, int(module.observation_space.shape[0]))
    probe = np.random.default_rng(0).standard_normal(
        (64, int(module.observation_space.shape[0]))).astype(np.float32)
    with torch.no_grad():
        x = torch.from_numpy(probe)
        want = module.forward_inference({"obs": x})["action_dist_inputs"]
        if not torch.equal(actor(x), want):
            raise ValueError(f"the actor of {checkpoint} rebuilt from its layers does not give "
                             "the module's action_dist_inputs: not written as data")
    return write_verified(tensors, meta, checkpoint / DATA_JSON, checkpoint / DATA_NPZ)


# ------------------------------------------------------------------------------- reading
def _build_actor(path: Path, layers: Any, arrays: dict[str, np.ndarray], obs_dim: int) -> Any:
    """The torch ``nn.Sequential`` of ``layers`` with the weights of ``arrays``; ValueError
    naming ``path`` if a layer, name or shape does not fit."""
    import torch

    if not isinstance(layers, list) or not layers:
        raise bad_file(path, "\"actor\" must be a non-empty list of layers")
    acts = {v: getattr(torch.nn, k) for k, v in ACTIVATIONS.items()}
    used: set[str] = set()

    def tensor(spec: dict, key: str, shape: tuple[int, ...], optional: bool = False) -> Any:
        name = spec.get(key)
        if name is None and optional:
            return None
        if name not in arrays or name in used:
            raise bad_file(path, f"layer {spec.get('op')}: {key} {name!r} is not an unused "
                           "tensor of the npz")
        if shape and tuple(arrays[name].shape) != shape:
            raise bad_file(path, f"tensor {name} is {arrays[name].shape}, expected {shape}")
        used.add(name)
        return torch.nn.Parameter(torch.from_numpy(arrays[name].copy()), requires_grad=False)

    modules, width = [], obs_dim
    for spec in layers:
        op = spec.get("op") if isinstance(spec, dict) else None
        if op == "linear":
            w = arrays.get(spec.get("weight"))
            if w is None or w.ndim != 2 or w.shape[1] != width:
                raise bad_file(path, f"a linear layer's weight must be (out, {width})")
            layer = torch.nn.Linear(width, int(w.shape[0]), bias=spec.get("bias") is not None)
            layer.weight = tensor(spec, "weight", tuple(w.shape))
            if layer.bias is not None:
                layer.bias = tensor(spec, "bias", (int(w.shape[0]),))
            width = int(w.shape[0])
        elif op == "layer_norm":
            eps = spec.get("eps")
            if spec.get("size") != width or not (isinstance(eps, float) and eps > 0):
                raise bad_file(path, f"a layer_norm needs size {width} and eps > 0")
            affine = spec.get("weight") is not None
            layer = torch.nn.LayerNorm(width, eps=eps, elementwise_affine=affine,
                                       bias=spec.get("bias") is not None)
            if affine:
                layer.weight = tensor(spec, "weight", (width,))
            if layer.bias is not None:
                layer.bias = tensor(spec, "bias", (width,))
        elif op in acts:
            layer = acts[op]()
        else:
            raise bad_file(path, f"unknown layer {op!r} (the format has linear, layer_norm, "
                           f"{', '.join(acts)})")
        modules.append(layer)
    if used != set(arrays):
        raise bad_file(path, f"the npz holds tensors no layer uses: {sorted(set(arrays) - used)}")
    return torch.nn.Sequential(*modules).eval()


def load_rllib_policy_data(json_path: Path) -> RLlibPolicyData:
    """Read a policy written by :func:`write_rllib_policy_data` (no pickle, no Ray);
    ValueError naming the file for anything that is not exactly such a policy."""
    import torch

    from kilo_env.training.common import LEVEL_MODES
    from kilo_env.training.config import CLOCK_MODES

    meta, arrays, npz_path = read_verified(json_path, FORMAT, VERSION)
    json_path = Path(json_path)
    d, _, _, nvec = read_spaces(json_path, meta)
    for key in ("actor", "obs_filter", "transform"):
        if key not in meta:
            raise bad_file(json_path, f"missing key {key!r}")
    actor = _build_actor(json_path, meta["actor"], arrays, d)
    linear = [m for m in actor if isinstance(m, torch.nn.Linear)]
    out = linear[-1].out_features if linear else d
    if out != sum(nvec):
        raise bad_file(json_path, f"the actor gives {out} logits, action_space.nvec {nvec} "
                       f"needs {sum(nvec)}")
    t = meta["transform"]
    try:
        transform = ObsTransform(str(t["clock"]), float(t["clock_horizon_s"]), str(t["levels"]),
                                 int(t["n_signals"]), int(t["max_neighbours"]))
    except (KeyError, TypeError, ValueError) as err:
        raise bad_file(json_path, f"bad transform entry ({err})") from None
    if transform.clock not in CLOCK_MODES or transform.levels not in LEVEL_MODES or not (
            transform.clock_horizon_s > 0):
        raise bad_file(json_path, f"transform: clock one of {CLOCK_MODES}, levels one of "
                       f"{LEVEL_MODES}, clock_horizon_s > 0")
    obs_filter = None
    f = meta["obs_filter"]
    if f is not None:
        try:
            mean = check_floats(json_path, "obs_filter.mean", f["mean"], d)
            std = check_floats(json_path, "obs_filter.std", f["std"], d).astype(np.float32)
            eps, clip = float(f["epsilon"]), f["clip"]
            demean, destd = f["demean"], f["destd"]
        except (KeyError, TypeError, ValueError) as err:
            raise bad_file(json_path, f"bad obs_filter entry ({err})") from None
        if not (isinstance(demean, bool) and isinstance(destd, bool) and (std >= 0).all()
                and math.isfinite(eps) and eps > 0 and (clip is None or (
                    isinstance(clip, float) and clip > 0))):
            raise bad_file(json_path, "obs_filter: demean / destd bools, std >= 0, epsilon "
                           "> 0, clip > 0 or null")
        obs_filter = ObsFilterStats(mean, std, eps, clip, demean, destd)
    return RLlibPolicyData(actor, d, np.asarray(nvec, dtype=np.int64), obs_filter, transform,
                           (json_path, npz_path))
