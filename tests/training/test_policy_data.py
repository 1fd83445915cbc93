"""The data-only policy format: ``ppo:DIR`` reads no pickle by default; a payload planted in
either pickle of a run (``vecnormalize.pkl``, the ``:serialized:`` entries of ``model.zip``)
never runs on the default path, and loading a run without the data files needs the opt-in."""

from __future__ import annotations

import base64
import hashlib
import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest

import kilo_env
from kilo_env.training.policy import PPOPolicy
from kilo_env.training.policy_data import data_paths, load_policy_data
from kilo_env.training.train import train
from kilo_env.trust import TRUST_ENV
from tests.training.conftest import tiny_config


class _Payload:
    """Unpickling this creates ``marker``: proof that code from the file ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = tmp_path_factory.mktemp("run")
    train(tiny_config(total_steps=640), path, progress=False)
    return path


@pytest.fixture()
def untrusted(monkeypatch):
    monkeypatch.delenv(TRUST_ENV, raising=False)


def _obs(seed=0):
    env = kilo_env.parallel_env(n_robots=10, max_cycles=8)
    obs, _ = env.reset(seed=seed)
    return env, np.stack([obs[a] for a in env.agents])


def _plant(run_dir, marker):
    """A payload in vecnormalize.pkl and in model.zip's data."""
    (run_dir / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    model = run_dir / "model.zip"
    with zipfile.ZipFile(model) as z:
        parts = {n: z.read(n) for n in z.namelist()}
    data = json.loads(parts["data"])
    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    data["observation_space"][":serialized:"] = blob
    parts["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(model, "w") as z:
        for n, raw in parts.items():
            z.writestr(n, raw)


def test_the_data_policy_acts_as_the_pickled_model(run, tmp_path, untrusted):
    env, obs = _obs()
    old = tmp_path / "old_run"  # a run as written before the data form existed
    shutil.copytree(run, old)
    for path in data_paths(old / "model.zip"):
        path.unlink()
    assert not PPOPolicy.for_env(run, env).loaded_pickles
    assert PPOPolicy.for_env(old, env, trust_pickle=True).loaded_pickles
    for sampling in ("none", "motion", "all"):
        a = PPOPolicy.for_env(run, env, sampling=sampling)
        b = PPOPolicy.for_env(old, env, sampling=sampling, trust_pickle=True)
        a.reset(3, len(obs))
        b.reset(3, len(obs))
        assert np.array_equal(a.act(obs), b.act(obs))


def test_a_planted_payload_never_runs_on_the_default_path(run, tmp_path, untrusted):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    marker = tmp_path / "payload_ran"
    _plant(copy, marker)
    env, obs = _obs()
    policy = PPOPolicy.for_env(copy, env)  # the data files: no pickle read
    policy.reset(0, len(obs))
    assert policy.act(obs).shape == (len(obs), 3)
    assert not marker.exists()
    # without the data files the default path refuses, still running nothing
    for path in data_paths(copy / "model.zip"):
        path.unlink()
    with pytest.raises(ValueError, match="--trust-pickle"):
        PPOPolicy.for_env(copy, env)
    assert not marker.exists()
    # the opt-in is what loads pickles, and with them the payload: what the flag risks
    with pytest.raises(ValueError):
        PPOPolicy.for_env(copy, env, trust_pickle=True)
    assert marker.exists()


def test_resume_loads_pickles_only_with_the_opt_in(tmp_path, untrusted, monkeypatch):
    from kilo_env.training.train import TrainingInterrupted
    from tests.training.conftest import InterruptAt

    config = tiny_config(total_steps=960)
    with pytest.raises(TrainingInterrupted):
        train(config, tmp_path, progress=False, callbacks=[InterruptAt(400)])
    with pytest.raises(ValueError, match="--trust-pickle"):
        train(config, tmp_path, resume=True, progress=False)
    monkeypatch.setenv(TRUST_ENV, "1")  # what --trust-pickle sets
    train(config, tmp_path, resume=True, progress=False)
    assert json.loads((tmp_path / "train.json").read_text())["num_timesteps"] == 960


@pytest.mark.parametrize("damage, match", [
    ("weights", "sha256"),
    ("format", "format"),
    ("version", "version"),
    ("npz_name", "beside it"),
    ("shape", "float32"),
])
def test_a_damaged_or_foreign_policy_file_is_refused_naming_it(run, tmp_path, damage, match):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    js, npz = data_paths(copy / "model.zip")
    meta = json.loads(js.read_text())
    if damage == "weights":
        raw = bytearray(npz.read_bytes())
        raw[-30] ^= 0xFF
        npz.write_bytes(bytes(raw))
    elif damage == "format":
        meta["format"] = "something.else"
    elif damage == "version":
        meta["version"] = 99
    elif damage == "npz_name":
        meta["npz"] = "../elsewhere.npz"
    elif damage == "shape":
        with np.load(npz) as z:
            arrays = {k: z[k] for k in z.files}
        key = sorted(arrays)[0]
        arrays[key] = np.zeros((3,), np.float32)
        np.savez(npz, **arrays)
        meta["npz_sha256"] = hashlib.sha256(npz.read_bytes()).hexdigest()
    js.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=match):
        load_policy_data(js)


def test_every_checkpoint_has_its_data_form(run):
    ckpts = sorted((run / "checkpoints").glob("model_*.zip"))
    assert ckpts
    for model in ckpts:
        js, npz = data_paths(model)
        assert js.is_file() and npz.is_file()
        assert json.loads(js.read_text())["npz"] == npz.name


def test_an_old_run_is_converted_only_with_the_opt_in(run, tmp_path, untrusted, capsys):
    from kilo_env.training.convert import main

    old = tmp_path / "old"
    shutil.copytree(run, old)
    for path in [*old.glob("policy*"), *(old / "checkpoints").glob("policy_*")]:
        path.unlink()
    with pytest.raises(SystemExit) as info:
        main([str(old)])
    assert info.value.code == 2 and "--trust-pickle" in capsys.readouterr().err
    assert main([str(old), "--trust-pickle"]) == 0
    for a, b in ((run / "policy.npz", old / "policy.npz"),):
        with np.load(a) as x, np.load(b) as y:
            assert all(np.array_equal(x[k], y[k]) for k in x.files)
    assert len(list((old / "checkpoints").glob("policy_*.json"))) == len(
        list((old / "checkpoints").glob("model_*.zip")))
