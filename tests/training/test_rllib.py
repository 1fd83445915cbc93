"""``kilo-env train --backend rllib``: RLlib's PPO through ParallelPettingZooEnv on a tiny
config (2 then 4 robots, 8-step episodes), checkpoints, metrics, resume, and the trained
policy through the evaluation harness (``rllib:PATH``), its data-only form (``policy.json`` /
``.npz`` in every checkpoint: acts as the pickled module, reads no pickle, needs no Ray; a payload
planted in the checkpoint's pickles never runs on the default path). Single process:
num_env_runners=0."""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.rllib")

import kilo_env  # noqa: E402
from kilo_env.baselines import make_policy  # noqa: E402
from kilo_env.baselines.experiments.harness import evaluate  # noqa: E402
from kilo_env.training.cli import (  # noqa: E402
    add_rllib_arguments,
    add_train_arguments,  # noqa: E402
    run_rllib_train,
)
from kilo_env.training.config import PPOSettings, Stage, TrainConfig  # noqa: E402
from kilo_env.training.rllib_policy import RLlibPolicy  # noqa: E402
from kilo_env.training.rllib_policy_data import (  # noqa: E402
    DATA_JSON,
    DATA_NPZ,
    FORMAT,
    load_rllib_policy_data,
)
from kilo_env.trust import TRUST_ENV  # noqa: E402

ENV = {"n_robots": 4, "max_cycles": 10}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    add_rllib_arguments(parser)
    return parser


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    tmp = tmp_path_factory.mktemp("rllib")
    config = TrainConfig(
        env={"field": "radial", "reward": "local"},
        curriculum=[Stage(n_robots=2, max_cycles=8, fraction=1.0),
                    Stage(n_robots=4, max_cycles=8, fraction=1.0)],
        n_slots=8, total_steps=256, seed=0, checkpoint_every=128,
        ppo=PPOSettings(n_steps=16, batch_size=64, n_epochs=1, net_arch=[16, 16]))
    config.save(tmp / "tiny.json")
    run = tmp / "run"
    args = _parser().parse_args(["--config", str(tmp / "tiny.json"), "--out", str(run),
                                 "--backend", "rllib", "--no-progress"])
    assert run_rllib_train(args) == 0
    yield run
    if started:
        ray.shutdown()


def test_run_directory_checkpoints_and_metrics(run_dir):
    summary = json.loads((run_dir / "train.json").read_text())
    assert summary["backend"] == "rllib" and summary["num_timesteps"] >= 256
    assert summary["stage_bounds"] == [128, 256]
    assert TrainConfig.load(run_dir / "config.json").n_slots == 8
    assert (run_dir / "rllib" / "rllib_checkpoint.json").is_file()
    latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    assert latest["backend"] == "rllib" and latest["stage"] == 1
    assert (run_dir / "checkpoints" / latest["model"] / "rllib_checkpoint.json").is_file()
    with open(run_dir / "tb" / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 2
    assert {"episode/accuracy_error_norm", "episode/kept_giant_fraction",
            "reward_terms/accuracy", "curriculum/stage", "train/value_loss",
            "time/total_timesteps"} <= set(rows[0])
    assert [r["curriculum/stage"] for r in rows][-1] == "1"  # the 4-robot stage ran
    assert float(rows[-1]["episode/giant_component"]) <= 4
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))


def test_trained_policy_runs_through_the_harness(run_dir):
    env = kilo_env.parallel_env(**ENV)
    policy = make_policy(f"rllib:{run_dir}", env=env)
    policy.reset(0, 4)
    actions = policy.act(np.zeros((4, env.layout.size), dtype=np.float32))
    assert actions.shape == (4, 3) and actions.dtype == np.int64
    assert (actions >= 0).all() and (actions < policy.nvec).all()
    by_name = evaluate(f"rllib:{run_dir}", "rllib", ENV, episodes=2, seed=0, progress=False)
    by_factory = evaluate(lambda e: make_policy(f"rllib:{run_dir}", env=e), "rllib", ENV,
                          episodes=2, seed=0, progress=False)
    assert by_name.finals == by_factory.finals  # deterministic actions, seeded episodes
    assert by_name.timeseries == by_factory.timeseries
    latest = json.loads((run_dir / "checkpoints" / "latest.json").read_text())
    ckpt = make_policy(f"rllib:{run_dir / 'checkpoints' / latest['model']}", env=env)
    assert ckpt.obs_dim == env.layout.size
    sampled = make_policy(f"rllib:{run_dir}", env=env, deterministic=False)
    obs = np.random.default_rng(0).random((4, env.layout.size), dtype=np.float32)
    draws = []
    for _ in range(2):
        sampled.reset(3, 4)
        draws.append(sampled.act(obs))
    np.testing.assert_array_equal(*draws)  # seeded sampling


def test_mismatched_env_and_missing_checkpoint(run_dir, tmp_path):
    with pytest.raises(ValueError, match="observation values"):
        make_policy(f"rllib:{run_dir}", env=kilo_env.parallel_env(n_robots=4, n_signals=3))
    with pytest.raises(ValueError, match="no RLlib checkpoint"):
        make_policy(f"rllib:{tmp_path}")


class _Payload:
    """Unpickling this creates ``marker``: proof that code from the file ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture()
def untrusted(monkeypatch):
    monkeypatch.delenv(TRUST_ENV, raising=False)


def _checkpoints(run):
    return [run / "rllib", *sorted((run / "checkpoints").glob("rllib_*"))]


def _recorded_observations(steps=6):
    """Observations of a 4-robot episode under seeded random actions."""
    env = kilo_env.parallel_env(**ENV)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    rows = []
    for _ in range(steps):
        rows.append(np.stack([obs[a] for a in env.agents]))
        obs, *_ = env.step({a: rng.integers(env.action_space(a).nvec) for a in env.agents})
    return env, rows


def _old(run_dir, tmp_path):
    """A copy of the run as written before the data form existed."""
    old = tmp_path / "old_run"
    shutil.copytree(run_dir, old)
    for ckpt in _checkpoints(old):
        (ckpt / DATA_JSON).unlink()
        (ckpt / DATA_NPZ).unlink()
    return old


def test_every_checkpoint_holds_its_policy_as_data(run_dir):
    for ckpt in _checkpoints(run_dir):
        meta = json.loads((ckpt / DATA_JSON).read_text())
        assert meta["format"] == FORMAT and meta["npz"] == DATA_NPZ
        assert meta["transform"]["clock"] == TrainConfig.load(run_dir / "config.json").clock
        assert meta["obs_filter"] is not None  # norm_obs: the SharedObsFilter's statistics
        assert RLlibPolicy.loaded_files(ckpt) == [ckpt / DATA_JSON, ckpt / DATA_NPZ]


def test_the_data_policy_acts_as_the_pickled_module(run_dir, tmp_path, untrusted):
    import torch

    old = _old(run_dir, tmp_path)
    env, rows = _recorded_observations()
    for new_ckpt, old_ckpt in zip(_checkpoints(run_dir), _checkpoints(old), strict=True):
        for deterministic in (True, False):
            a = RLlibPolicy.for_env(new_ckpt, env, deterministic=deterministic)
            b = RLlibPolicy.for_env(old_ckpt, env, deterministic=deterministic,
                                    trust_pickle=True)
            assert not a.loaded_pickles and a.module is None and b.loaded_pickles
            a.reset(5, 4)
            b.reset(5, 4)
            for obs in rows:
                assert torch.equal(a.logits(obs), b.logits(obs))
                assert np.array_equal(a.act(obs), b.act(obs))
    by_data = evaluate(f"rllib:{run_dir}", "rllib", ENV, episodes=1, seed=0, progress=False)
    by_pickle = evaluate(lambda e: RLlibPolicy.for_env(old, e, trust_pickle=True), "rllib",
                         ENV, episodes=1, seed=0, progress=False)
    assert by_data.finals == by_pickle.finals


def test_the_data_policy_needs_no_ray(run_dir):
    code = ("import sys; sys.modules['ray'] = None\n"  # any import of ray fails
            "import numpy as np, kilo_env\n"
            "from kilo_env.baselines import make_policy\n"
            f"env = kilo_env.parallel_env(**{ENV!r})\n"
            f"p = make_policy('rllib:{run_dir}', env=env)\n"
            "p.reset(0, 4)\n"
            "print(p.act(np.zeros((4, env.layout.size), np.float32)).shape)\n")
    child_env = {k: v for k, v in os.environ.items() if k != TRUST_ENV}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, env=child_env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "(4, 3)"


def test_a_planted_payload_never_runs_on_the_default_path(run_dir, tmp_path, untrusted):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    marker = tmp_path / "payload_ran"
    pickles = sorted((copy / "rllib").rglob("*.pkl"))
    assert len(pickles) >= 5
    for path in pickles:
        path.write_bytes(pickle.dumps(_Payload(marker)))
    env, rows = _recorded_observations(1)
    policy = make_policy(f"rllib:{copy}", env=env)  # the data files: no pickle read
    policy.reset(0, 4)
    assert policy.act(rows[0]).shape == (4, 3)
    assert not marker.exists()
    # without the data files the default path refuses, still running nothing
    (copy / "rllib" / DATA_JSON).unlink()
    with pytest.raises(ValueError, match="--trust-pickle"):
        make_policy(f"rllib:{copy}", env=env)
    assert not marker.exists()
    # the opt-in is what unpickles, and with it the payload runs: what the flag risks
    with pytest.raises(Exception):  # noqa: B017 (the payload breaks RLlib's loading)
        make_policy(f"rllib:{copy}", env=env, trust_pickle=True)
    assert marker.exists()


@pytest.mark.parametrize("damage, match", [
    ("weights", "does not match the sha256"),
    ("format", "format"),
    ("layer", "unknown layer"),
    ("shape", "expected"),
])
def test_a_damaged_data_policy_is_refused_naming_the_file(run_dir, tmp_path, damage, match):
    copy = tmp_path / "rllib"
    shutil.copytree(run_dir / "rllib", copy)
    js, npz = copy / DATA_JSON, copy / DATA_NPZ
    meta = json.loads(js.read_text())
    if damage == "weights":
        raw = bytearray(npz.read_bytes())
        raw[-40] ^= 0xFF
        npz.write_bytes(bytes(raw))
    elif damage == "format":
        meta["format"] = "kilo_env.ppo_policy"
    elif damage == "layer":
        meta["actor"][1]["op"] = "softsign"
    elif damage == "shape":
        with np.load(npz) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["actor.2.bias"] = np.zeros(3, np.float32)
        np.savez(npz, **arrays)
        meta["npz_sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    js.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=match) as info:
        load_rllib_policy_data(js)
    assert str(npz if damage == "weights" else js) in str(info.value)
    with pytest.raises(ValueError, match=match):  # the policy, even with the opt-in
        RLlibPolicy(copy, trust_pickle=True)


def test_resume_unpickles_only_with_the_opt_in(run_dir, untrusted):
    from kilo_env.training.rllib_backend import train_rllib

    with pytest.raises(ValueError, match="--trust-pickle"):
        train_rllib(TrainConfig.load(run_dir / "config.json"), run_dir, resume=True,
                    progress=False)


def test_resume_continues_from_the_newest_checkpoint(run_dir):
    args = _parser().parse_args(["--out", str(run_dir), "--resume", "--backend", "rllib",
                                 "--total-steps", "384", "--no-progress"])
    assert run_rllib_train(args) == 0
    summary = json.loads((run_dir / "train.json").read_text())
    assert summary["num_timesteps"] >= 384
    checkpoints = sorted(p.name for p in (run_dir / "checkpoints").glob("rllib_*"))
    assert len(checkpoints) <= 3 and checkpoints[-1] == f"rllib_{summary['num_timesteps']:010d}"
    for name in checkpoints:  # the resumed run's checkpoints carry the data form too
        assert (run_dir / "checkpoints" / name / DATA_JSON).is_file()
