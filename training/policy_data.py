"""The deployable policy as data: weights in ``.npz``, everything else in JSON, no pickle.

A trained run's ``model.zip`` (SB3) and ``vecnormalize.pkl`` are pickles: loading them runs
whatever code a file's author put in them. So every time a model is saved
(:func:`kilo_env.training.checkpoint.save_model`) its policy is also written as data, beside
it:

    policy.json   format, version, spaces, network, normalisation statistics, sha256 of the npz
    policy.npz    every tensor of the SB3 policy's state dict (float32), by name

(``policy_<steps>.json`` / ``.npz`` beside a checkpoint ``model_<steps>.zip``). ``ppo:DIR``
loads these by default (:class:`~kilo_env.training.policy.PPOPolicy`): the npz with
``allow_pickle=False``, its hash checked against the JSON, the spaces rebuilt from numbers,
the network rebuilt as a fresh SB3 ``ActorCriticPolicy`` whose state dict must match the
file name for name and shape. Only a run without these files needs the pickles, and only
with an explicit opt-in (``trust_pickle`` / ``--trust-pickle``).

The file pair (:func:`write_verified` / :func:`read_verified`) and the spaces
(:func:`spaces_meta` / :func:`read_spaces`) are shared with the RLlib form,
:mod:`kilo_env.training.rllib_policy_data`.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kilo_env.atomic import atomic_write

__all__ = ["FORMAT", "VERSION", "NormStats", "PolicyData", "bad_file", "check_floats",
           "data_paths", "load_policy_data", "read_spaces", "read_verified", "spaces_meta",
           "write_policy_data", "write_verified"]

FORMAT = "kilo_env.ppo_policy"
VERSION = 1
ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu"}


def data_paths(model_path: Path) -> tuple[Path, Path]:
    """``(json, npz)`` of the policy data of ``model_path`` (``model.zip`` ->
    ``policy.json``, ``model_<steps>.zip`` -> ``policy_<steps>.json``)."""
    match = re.fullmatch(r"model(_\d+)?\.zip", model_path.name)
    stem = f"policy{match.group(1) or ''}" if match else f"{model_path.stem}.policy"
    return model_path.parent / f"{stem}.json", model_path.parent / f"{stem}.npz"


@dataclass(frozen=True)
class _Rms:
    mean: np.ndarray
    var: np.ndarray


@dataclass(frozen=True)
class NormStats:
    """The VecNormalize observation statistics a policy needs (what
    :meth:`PPOPolicy.preprocess` reads: ``obs_rms.mean / var``, ``epsilon``, ``clip_obs``,
    ``norm_obs``)."""

    obs_rms: _Rms
    epsilon: float
    clip_obs: float
    norm_obs: bool


@dataclass(frozen=True)
class PolicyData:
    """A loaded data-only policy: the SB3 policy module and its spaces (what
    :class:`PPOPolicy` uses of an SB3 model), the statistics, the files read."""

    policy: Any
    observation_space: Any
    action_space: Any
    normalize: NormStats | None
    files: tuple[Path, Path]


def write_policy_data(model: Any, normalize: Any, model_path: Path) -> tuple[Path, Path]:
    """Write ``model``'s policy (an SB3 PPO) and ``normalize``'s observation statistics (a
    VecNormalize or None) as data beside ``model_path``; the npz first, the JSON (which holds
    its hash) last, each atomically."""
    json_path, npz_path = data_paths(Path(model_path))
    policy = model.policy
    tensors = {k: v.detach().cpu().numpy().astype(np.float32)
               for k, v in policy.state_dict().items()}
    acts = sorted({ACTIVATIONS[type(m).__name__] for m in policy.mlp_extractor.modules()
                   if type(m).__name__ in ACTIVATIONS})
    meta: dict[str, Any] = {
        "format": FORMAT, "version": VERSION,
        **spaces_meta(model.observation_space, model.action_space),
        "net_arch": policy.net_arch if isinstance(policy.net_arch, list)
        else dict(policy.net_arch),
        "activation": acts[0] if len(acts) == 1 else "tanh",
        "normalize": None,
    }
    if normalize is not None and normalize.norm_obs:  # else the policy sees raw observations
        meta["normalize"] = {"norm_obs": bool(normalize.norm_obs),
                             "epsilon": float(normalize.epsilon),
                             "clip_obs": float(normalize.clip_obs),
                             "mean": np.asarray(normalize.obs_rms.mean, np.float64).tolist(),
                             "var": np.asarray(normalize.obs_rms.var, np.float64).tolist()}
    return write_verified(tensors, meta, json_path, npz_path)


def write_verified(tensors: dict[str, np.ndarray], meta: dict[str, Any], json_path: Path,
                   npz_path: Path) -> tuple[Path, Path]:
    """``tensors`` as ``npz_path`` and ``meta`` (plus the npz's name and sha256) as
    ``json_path``: the npz first, the JSON (which holds its hash) last, each atomically."""
    buf = io.BytesIO()
    np.savez(buf, **tensors)
    raw = buf.getvalue()
    with atomic_write(npz_path, "wb") as fh:
        fh.write(raw)
    meta = {**meta, "npz": npz_path.name, "npz_sha256": hashlib.sha256(raw).hexdigest()}
    with atomic_write(json_path) as fh:
        json.dump(meta, fh)
        fh.write("\n")
    return json_path, npz_path


def spaces_meta(obs: Any, act: Any) -> dict[str, Any]:
    """The observation / action contract (a Box of shape ``(D,)``, a MultiDiscrete) as the
    JSON entries ``observation_space`` and ``action_space``."""
    return {"observation_space": {"shape": [int(n) for n in obs.shape],
                                  "low": np.asarray(obs.low, np.float64).tolist(),
                                  "high": np.asarray(obs.high, np.float64).tolist()},
            "action_space": {"nvec": [int(n) for n in act.nvec]}}


def bad_file(path: Path, why: str) -> ValueError:
    """The error for a file that is not a kilo_env policy file."""
    return ValueError(f"{path} is not a kilo_env policy file: {why}")


def check_floats(path: Path, name: str, values: Any, n: int) -> np.ndarray:
    """``values`` (a JSON entry of ``path``) as ``n`` float64 numbers, or ValueError."""
    if not isinstance(values, list) or len(values) != n or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        raise bad_file(path, f"{name} must be a list of {n} numbers")
    return np.array(values, dtype=np.float64)


def read_verified(json_path: Path, fmt: str, version: int
                  ) -> tuple[dict[str, Any], dict[str, np.ndarray], Path]:
    """``(meta, arrays, npz path)`` of a file pair written by :func:`write_verified`: the
    JSON's format and version checked, its npz (beside it) matching its sha256, read with
    ``allow_pickle=False``, every array float32 and finite; else ValueError naming the file."""
    json_path = Path(json_path)
    try:
        meta = json.loads(json_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise bad_file(json_path, f"unreadable JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise bad_file(json_path, f"no \"format\": \"{fmt}\"")
    if meta.get("version") != version:
        raise bad_file(json_path, f"format version {meta.get('version')!r}; this kilo_env "
                       f"reads version {version}")
    npz_name = meta.get("npz")
    if not isinstance(npz_name, str) or Path(npz_name).name != npz_name:
        raise bad_file(json_path, "\"npz\" must name a file beside it")
    npz_path = json_path.parent / npz_name
    try:
        raw = npz_path.read_bytes()
    except OSError as err:
        raise ValueError(f"{npz_path} (the weights {json_path} names) cannot be read: "
                         f"{err.strerror or err}") from None
    if hashlib.sha256(raw).hexdigest() != meta.get("npz_sha256"):
        raise ValueError(f"{npz_path} does not match the sha256 in {json_path}: the weights "
                         "were changed or damaged")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as err:
        raise ValueError(f"{npz_path} is not a plain npz of arrays ({err})") from None
    for k, a in arrays.items():
        if a.dtype != np.float32:
            raise ValueError(f"{npz_path}: tensor {k} is {a.dtype} {a.shape}, expected float32")
        if not np.isfinite(a).all():
            raise ValueError(f"{npz_path}: tensor {k} holds NaN or inf")
    return meta, arrays, npz_path


def read_spaces(json_path: Path, meta: dict[str, Any]
                ) -> tuple[int, np.ndarray, np.ndarray, list[int]]:
    """``(D, low, high, nvec)`` of the contract :func:`spaces_meta` wrote, or ValueError."""
    try:
        obs_meta, act_meta = meta["observation_space"], meta["action_space"]
        shape = obs_meta["shape"]
        if not (isinstance(shape, list) and len(shape) == 1 and isinstance(shape[0], int)
                and shape[0] >= 1):
            raise bad_file(json_path, "observation_space.shape must be [D] with D >= 1")
        d = shape[0]
        low = check_floats(json_path, "observation_space.low", obs_meta["low"], d)
        high = check_floats(json_path, "observation_space.high", obs_meta["high"], d)
        nvec = act_meta["nvec"]
    except (KeyError, TypeError) as err:
        raise bad_file(json_path, f"missing or bad key {err}") from None
    if not (isinstance(nvec, list) and nvec and all(isinstance(n, int) and n >= 1
                                                     for n in nvec)):
        raise bad_file(json_path, "action_space.nvec must be a list of integers >= 1")
    return d, low, high, nvec


def load_policy_data(json_path: Path) -> PolicyData:
    """Read a policy written by :func:`write_policy_data` (no pickle anywhere); ValueError
    naming the file for anything that is not exactly such a policy."""
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.policies import ActorCriticPolicy

    meta, arrays, npz_path = read_verified(json_path, FORMAT, VERSION)
    json_path = Path(json_path)
    d, low, high, nvec = read_spaces(json_path, meta)
    try:
        net_arch = meta["net_arch"]
        if not (isinstance(net_arch, list) and all(isinstance(n, int) and 1 <= n <= 4096
                                                    for n in net_arch)):
            raise bad_file(json_path, "net_arch must be a list of layer sizes in [1, 4096]")
        activation = meta["activation"]
        if activation not in ACTIVATIONS.values():
            raise bad_file(json_path,
                           f"activation must be one of {sorted(ACTIVATIONS.values())}")
        norm_meta = meta["normalize"]
    except KeyError as err:
        raise bad_file(json_path, f"missing key {err}") from None
    obs_space = spaces.Box(low=low.astype(np.float32), high=high.astype(np.float32),
                           dtype=np.float32)
    act_space = spaces.MultiDiscrete(nvec)
    act_fn = torch.nn.Tanh if activation == "tanh" else torch.nn.ReLU
    policy = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, net_arch=list(net_arch),
                               activation_fn=act_fn)
    expected = policy.state_dict()
    if set(arrays) != set(expected):
        raise ValueError(f"{npz_path} holds the tensors {sorted(arrays)[:6]}..., a "
                         f"{net_arch} policy has {sorted(expected)[:6]}...")
    state = {}
    for k, ref in expected.items():
        a = arrays[k]
        if tuple(a.shape) != tuple(ref.shape):
            raise ValueError(f"{npz_path}: tensor {k} is float32 {a.shape}, expected "
                             f"float32 {tuple(ref.shape)}")
        state[k] = torch.from_numpy(a.copy())
    policy.load_state_dict(state, strict=True)
    policy.set_training_mode(False)
    normalize = None
    if norm_meta is not None:
        if not isinstance(norm_meta, dict):
            raise bad_file(json_path, "normalize must be an object or null")
        try:
            mean = check_floats(json_path, "normalize.mean", norm_meta["mean"], d)
            var = check_floats(json_path, "normalize.var", norm_meta["var"], d)
            eps, clip = float(norm_meta["epsilon"]), float(norm_meta["clip_obs"])
            flag = norm_meta["norm_obs"]
        except (KeyError, TypeError, ValueError) as err:
            raise bad_file(json_path, f"bad normalize entry ({err})") from None
        if not (isinstance(flag, bool) and (var >= 0).all() and math.isfinite(eps)
                and eps > 0 and clip > 0):
            raise bad_file(json_path, "normalize: norm_obs a bool, var >= 0, epsilon and "
                           "clip_obs > 0")
        normalize = NormStats(_Rms(mean, var), eps, clip, flag)
    return PolicyData(policy, obs_space, act_space, normalize, (json_path, npz_path))


def copy_policy_data(source_model: Path, target_model: Path) -> tuple[Path, Path]:
    """The policy data of ``source_model`` (e.g. a checkpoint's ``policy_<steps>.*``) as that
    of ``target_model`` (``policy.json`` / ``.npz``): the weights' bytes copied, the JSON
    rewritten to name its new npz (the hash is the same), the npz first, each atomically.
    ValueError if the source's files are not a valid policy."""
    src_json, src_npz = data_paths(Path(source_model))
    load_policy_data(src_json)  # checks the source (hash, tensors) before anything is written
    dst_json, dst_npz = data_paths(Path(target_model))
    meta = json.loads(src_json.read_text(encoding="utf-8"))
    meta["npz"] = dst_npz.name
    with atomic_write(dst_npz, "wb") as fh:
        fh.write(src_npz.read_bytes())
    with atomic_write(dst_json) as fh:
        json.dump(meta, fh)
        fh.write("\n")
    return dst_json, dst_npz
