"""Hardening of the training part: resume edge cases, broken checkpoints, kills during writes,
bad saved models, config validation and missing extras. Every test runs real SB3 / torch
objects (tiny configs, a few hundred to a few thousand agent-steps) and real processes."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from kilo_env.baselines import make_policy
from kilo_env.training.checkpoint import read_checkpoint
from kilo_env.training.cli import main
from kilo_env.training.config import PPOSettings, Stage, TrainConfig
from kilo_env.training.train import NothingToDo, TrainingInterrupted, train
from tests.training.conftest import InterruptAt, tiny_config

REPO = Path(__file__).resolve().parents[2]


class StartSteps(BaseCallback):
    """Records the model's step count when each ``learn()`` starts."""

    def __init__(self):
        super().__init__()
        self.starts: list[int] = []

    def _on_training_start(self) -> None:
        self.starts.append(int(self.model.num_timesteps))

    def _on_step(self) -> bool:
        return True


def interrupted_run(path: Path, total: int = 1920, at: int = 700) -> int:
    """A run of ``total`` steps interrupted at ``at``: its checkpoint counts the whole rollouts
    trained on (320-step rollouts: 640 for ``at=700``), the periodic ones are 320, 640."""
    with pytest.raises(TrainingInterrupted) as stop:
        train(tiny_config(total_steps=total), path, progress=False, tensorboard=False,
              callbacks=[InterruptAt(at)])
    return stop.value.state.num_timesteps


def cli(*argv: str) -> int:
    return main(["train", *argv, "--no-progress"])


def no_temp_files(run: Path) -> bool:
    return not [p for p in run.rglob("*.tmp*")]


# --------------------------------------------------------------- 1. resume past total_steps
def test_resume_past_total_steps_is_an_error_and_claims_no_file(tmp_path, capsys):
    steps = interrupted_run(tmp_path)
    assert steps == 640 and not (tmp_path / "model.zip").exists()
    capsys.readouterr()
    assert cli("--resume", "--out", str(tmp_path), "--total-steps", "320") == 2
    out, err = capsys.readouterr()
    assert "wrote" not in out
    assert "640 agent-steps, already >= total_steps 320; nothing to do" in err
    assert not (tmp_path / "model.zip").exists()
    # the refused resume did not rewrite the run's config
    assert TrainConfig.load(tmp_path / "config.json").total_steps == 1920
    with pytest.raises(NothingToDo, match="nothing to do"):
        train(tiny_config(total_steps=640), tmp_path, resume=True, progress=False)
    # the run finishes; then a resume of the finished run has nothing to do either
    assert cli("--resume", "--out", str(tmp_path)) == 0
    out, _ = capsys.readouterr()
    steps = json.loads((tmp_path / "train.json").read_text())["num_timesteps"]
    assert steps >= 1920 and f"trained to {steps:,} agent-steps" in out
    assert f"wrote {tmp_path / 'model.zip'}" in out and (tmp_path / "model.zip").is_file()
    assert cli("--resume", "--out", str(tmp_path)) == 2
    assert "is finished" in capsys.readouterr().err


def test_resume_writes_the_final_model_a_kill_prevented(tmp_path, capsys):
    """A run killed after its last checkpoint but before its final model: ``--resume``
    writes the final model from that checkpoint (and says so)."""
    config = tiny_config(total_steps=640)
    train(config, tmp_path, progress=False, tensorboard=False)
    state = read_checkpoint(tmp_path)
    for name in ("model.zip", "vecnormalize.pkl", "train.json", "policy.json", "policy.npz"):
        (tmp_path / name).unlink()
    capsys.readouterr()
    assert cli("--resume", "--out", str(tmp_path)) == 0
    out, err = capsys.readouterr()
    assert "wrote the final model from it" in err and "wrote" in out
    assert PPO.load(tmp_path / "model.zip", device="cpu").num_timesteps == state.num_timesteps
    assert json.loads((tmp_path / "train.json").read_text())["num_timesteps"] == \
        state.num_timesteps
    make_policy(f"ppo:{tmp_path}")  # with its VecNormalize statistics
    # and its data-only policy, the checkpoint's: ppo:DIR loads no pickle
    assert (tmp_path / "policy.npz").read_bytes() == (
        tmp_path / "checkpoints" / f"policy_{state.num_timesteps:010d}.npz").read_bytes()


def test_a_fresh_run_refuses_a_directory_with_checkpoints(tmp_path):
    interrupted_run(tmp_path, at=320)
    with pytest.raises(ValueError, match="already holds checkpoints.*--resume"):
        train(tiny_config(total_steps=1920), tmp_path, progress=False)


# ---------------------------------------------------------- 2. latest.json names a missing model
def test_latest_naming_a_missing_model_falls_back_to_the_newest_intact(tmp_path, capsys):
    interrupted_run(tmp_path)
    ckpt = tmp_path / "checkpoints"
    (ckpt / "model_0000000640.zip").unlink()
    capsys.readouterr()
    starts = StartSteps()
    train(tiny_config(total_steps=1920), tmp_path, resume=True, progress=False,
          tensorboard=False, callbacks=[starts])
    err = capsys.readouterr().err
    assert str(ckpt / "latest.json") in err and str(ckpt / "model_0000000640.zip") in err
    assert f"newest intact checkpoint {ckpt / 'model_0000000320.zip'}" in err
    assert starts.starts[0] == 320  # it continued from the 320-step checkpoint
    assert PPO.load(tmp_path / "model.zip", device="cpu").num_timesteps >= 1920


def test_latest_naming_a_missing_model_with_no_fallback_is_a_clear_error(tmp_path, capsys):
    interrupted_run(tmp_path)
    ckpt = tmp_path / "checkpoints"
    for model in ckpt.glob("model_*.zip"):
        model.unlink()
    capsys.readouterr()
    assert cli("--resume", "--out", str(tmp_path)) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert str(ckpt / "latest.json") in err and str(ckpt / "model_0000000640.zip") in err
    assert "no other intact checkpoint" in err
    # a latest.json that is not JSON, with the checkpoints gone: the same
    (ckpt / "latest.json").write_text("{not json")
    assert cli("--resume", "--out", str(tmp_path)) == 2
    assert "latest.json is unreadable" in capsys.readouterr().err


def test_a_corrupt_checkpoint_model_is_not_resumed_from(tmp_path, capsys):
    interrupted_run(tmp_path)
    ckpt = tmp_path / "checkpoints"
    (ckpt / "model_0000000640.zip").write_bytes(b"PK\x03\x04 truncated")
    capsys.readouterr()
    starts = StartSteps()
    train(tiny_config(total_steps=1920), tmp_path, resume=True, progress=False,
          tensorboard=False, callbacks=[starts])
    assert "missing or damaged" in capsys.readouterr().err
    assert starts.starts[0] == 320


def test_a_run_from_before_the_record_resumes_but_a_new_run_refuses_its_files(tmp_path,
                                                                             capsys):
    """Issue 19: ``--resume`` continues a run whose files carry no record (written before it
    existed): the run is its own. A new run into a folder holding a config.json kilo-env did
    not write refuses it and leaves it as it was."""
    from kilo_env.atomic import RECORD_NAME, written_by_kilo_env

    interrupted_run(tmp_path)
    (tmp_path / RECORD_NAME).unlink()
    assert not written_by_kilo_env(tmp_path / "config.json")
    train(tiny_config(total_steps=1920), tmp_path, resume=True, progress=False,
          tensorboard=False)
    assert written_by_kilo_env(tmp_path / "model.zip")
    other = tmp_path / "other"
    other.mkdir()
    (other / "config.json").write_text('{"mine": true}')
    capsys.readouterr()
    assert cli("--out", str(other), "--total-steps", "640") == 1
    err = capsys.readouterr().err
    assert str(other / "config.json") in err and "--force" in err
    assert (other / "config.json").read_text() == '{"mine": true}'


# ------------------------------------------------ 3. + 6. kills: stale temp files, kill -9 + resume
def _spawn_train(config: TrainConfig, run: Path, tmp: Path, prelude: str = ""):
    """``kilo-env train`` of ``config`` in a subprocess (``prelude``: code run first)."""
    cfg_file = tmp / "tiny.json"
    config.save(cfg_file)
    code = prelude + textwrap.dedent(f"""
        import sys
        from kilo_env.cli import main
        sys.exit(main(["train", "--config", {str(cfg_file)!r}, "--out", {str(run)!r},
                       "--no-progress"]))
    """)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-c", code], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_checkpoint(proc, run: Path, steps: int, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while True:
        state = read_checkpoint(run)
        if state is not None and state.num_timesteps >= steps:
            return state
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"no checkpoint of {steps} steps in {timeout} s"
        time.sleep(0.1)


KILL_DURING_SECOND_SAVE = textwrap.dedent("""
    import os, signal
    from stable_baselines3.common.base_class import BaseAlgorithm
    _save, _calls = BaseAlgorithm.save, []
    def save(self, path, *args, **kwargs):
        _save(self, path, *args, **kwargs)   # the whole model is in the temporary file ...
        _calls.append(path)
        if len(_calls) == 2:                  # ... when kill -9 hits, before the rename
            os.kill(os.getpid(), signal.SIGKILL)
    BaseAlgorithm.save = save
""")


def test_kill_during_a_checkpoint_write_leaves_temp_files_that_resume_removes(tmp_path,
                                                                              capsys):
    run = tmp_path / "run"
    proc = _spawn_train(tiny_config(total_steps=100_000), run, tmp_path,
                        prelude=KILL_DURING_SECOND_SAVE)
    proc.communicate(timeout=180)
    assert proc.returncode == -signal.SIGKILL
    ckpt = run / "checkpoints"
    stale = sorted(p.name for p in ckpt.iterdir() if p.name.startswith("."))
    assert len(stale) == 1 and stale[0].startswith(".model_0000000640.")
    assert stale[0].endswith(".tmp.zip")
    assert read_checkpoint(run).num_timesteps == 320
    # files of other names are never touched
    for name in (".notes.tmp.zip", "model_notes.txt", ".model.zip.bak"):
        (ckpt / name).write_text("mine")
    capsys.readouterr()
    assert cli("--resume", "--out", str(run), "--total-steps", "960") == 0
    err = capsys.readouterr().err
    assert f"removed {ckpt / stale[0]}" in err
    assert not (ckpt / stale[0]).exists()
    assert all((ckpt / n).read_text() == "mine" for n in (".notes.tmp.zip", "model_notes.txt",
                                                          ".model.zip.bak"))
    for name in (".notes.tmp.zip", "model_notes.txt", ".model.zip.bak"):
        (ckpt / name).unlink()
    assert no_temp_files(run)
    assert PPO.load(run / "model.zip", device="cpu").num_timesteps >= 960


def test_stale_temp_files_of_every_run_file_are_removed(tmp_path):
    """A kill can land during any of a run's atomic writes: the data-only policy's json/npz
    and the selection's json leave temp names too (seen: a kill -9 during a checkpoint's
    ``policy_<steps>.json``)."""
    from kilo_env.training.checkpoint import remove_stale_temp_files

    ckpt = tmp_path / "checkpoints"
    ckpt.mkdir()
    stale = [ckpt / ".policy_0000000960.17zna4xx.tmp.json",
             ckpt / ".policy_0000000960.k2.tmp.npz", tmp_path / ".policy.a1.tmp.npz",
             tmp_path / ".selection.b2.tmp.json"]
    kept = [ckpt / ".notes.tmp.json", tmp_path / "policy.json", ckpt / ".policy.tmp.json"]
    for p in stale + kept:
        p.write_text("x")
    assert remove_stale_temp_files(tmp_path) == sorted(stale)
    assert all(p.exists() for p in kept)


def test_kill_9_mid_run_then_resume_continues_from_the_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    proc = _spawn_train(tiny_config(total_steps=10_000_000), run, tmp_path)
    try:
        _wait_for_checkpoint(proc, run, 640)
        # a second run in the same directory is refused while the first holds it
        assert cli("--resume", "--out", str(run), "--total-steps", "20000") == 2
        assert "another training run is using" in capsys.readouterr().err
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    state = read_checkpoint(run)
    assert state.num_timesteps >= 640
    assert not (run / "model.zip").exists()
    target = state.num_timesteps + 640
    assert cli("--resume", "--out", str(run), "--total-steps", str(target)) == 0
    summary = json.loads((run / "train.json").read_text())
    assert summary["num_timesteps"] >= target
    assert summary["wall_time_s"] >= state.wall_time_s  # the clock carried over
    assert PPO.load(run / "model.zip", device="cpu").num_timesteps == summary["num_timesteps"]
    # the step count continued: the resumed session logged from the checkpoint on, and the
    # killed session's log was kept beside it
    assert (run / "tb" / f"progress_{state.num_timesteps:010d}.csv").is_file()
    with open(run / "tb" / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    first = int(float(rows[0]["time/total_timesteps"]))
    assert state.num_timesteps < first <= state.num_timesteps + 20 * 16
    assert TrainConfig.load(run / "config.json").total_steps == target
    assert no_temp_files(run)
    make_policy(f"ppo:{run}")


def test_ctrl_c_checkpoints_exits_130_and_resume_finishes(tmp_path):
    run = tmp_path / "run"
    proc = _spawn_train(tiny_config(total_steps=10_000_000), run, tmp_path)
    try:
        _wait_for_checkpoint(proc, run, 320)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "checkpoint written; continue with --resume" in err and "Traceback" not in err
    state = read_checkpoint(run)
    assert cli("--resume", "--out", str(run), "--total-steps",
               str(state.num_timesteps + 320)) == 0
    assert (run / "model.zip").is_file() and no_temp_files(run)


# --------------------------------------------------------------- 4. bad saved models (ppo:DIR)
@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("small")
    train(tiny_config(total_steps=640), path, progress=False, tensorboard=False)
    return path


def _copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("tb", ".lock"))
    return dst


def test_ppo_policy_without_its_vecnormalize_is_an_error(small_run, tmp_path):
    run = _copy_run(small_run, tmp_path / "run")
    (run / "vecnormalize.pkl").unlink()
    with pytest.raises(ValueError) as err:
        make_policy(f"ppo:{run}")
    assert str(run / "vecnormalize.pkl") in str(err.value)
    assert str(run / "config.json") in str(err.value) and "norm_obs" in str(err.value)
    ckpt_model = next((run / "checkpoints").glob("model_*.zip"))
    ckpt_norm = run / "checkpoints" / ckpt_model.name.replace("model_", "vecnormalize_")
    ckpt_norm = ckpt_norm.with_suffix(".pkl")
    ckpt_norm.unlink()
    with pytest.raises(ValueError, match=re.escape(str(ckpt_norm))):
        make_policy(f"ppo:{ckpt_model}")


def test_ppo_policy_trained_without_normalisation_needs_no_statistics(tmp_path):
    train(tiny_config(total_steps=320, norm_obs=False), tmp_path, progress=False,
          tensorboard=False)
    (tmp_path / "vecnormalize.pkl").unlink()
    policy = make_policy(f"ppo:{tmp_path}")
    assert policy.normalize is None


def test_foreign_or_damaged_files_are_clear_errors(small_run, tmp_path):
    run = _copy_run(small_run, tmp_path / "run")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as zf:
        zf.writestr("readme.txt", "not a model")
    (tmp_path / "garbage.zip").write_text("not even a zip")
    for bad in (tmp_path / "other.zip", tmp_path / "garbage.zip"):
        with pytest.raises(ValueError, match=re.escape(f"{bad} is not a stable-baselines3")):
            make_policy(f"ppo:{bad}")
    (run / "policy.json").write_text("{oops")  # the data-only form is what ppo:DIR reads
    with pytest.raises(ValueError, match=re.escape(f"{run / 'policy.json'} is not a kilo_env")):
        make_policy(f"ppo:{run}")
    for name in ("policy.json", "policy.npz"):  # a run from before it: the pickles (trusted)
        (run / name).unlink()
    (run / "vecnormalize.pkl").write_bytes(b"\x80\x04 broken pickle")
    with pytest.raises(ValueError,
                       match=re.escape(f"{run / 'vecnormalize.pkl'} is not a VecNormalize")):
        make_policy(f"ppo:{run}")
    (run / "config.json").write_text("{oops")
    with pytest.raises(ValueError, match=re.escape(f"{run / 'config.json'} is not a valid JSON")):
        make_policy(f"ppo:{run}")


# ------------------------------------------------------------------- 5. TrainConfig validation
def _ppo(**changes):
    return {"n_steps": 16, "batch_size": 80, **changes}


@pytest.mark.parametrize("change, error, field", [
    ({"curriculum": [{"n_robots": 0, "max_cycles": 8}]}, ValueError, "curriculum[0].n_robots"),
    ({"curriculum": [{"n_robots": 5, "max_cycles": 0}]}, ValueError,
     "curriculum[0].max_cycles"),
    ({"curriculum": [{"n_robots": 5, "fraction": math.nan}]}, ValueError,
     "curriculum[0].fraction"),
    ({"curriculum": [{"n_robots": 5, "fraction": "half"}]}, TypeError,
     "curriculum[0].fraction"),
    ({"curriculum": [{"robots": 5}]}, ValueError, "curriculum[0]: unknown key"),
    ({"curriculum": "5,10"}, TypeError, "curriculum"),
    ({"ppo": _ppo(n_epochs=0)}, ValueError, "ppo.n_epochs"),
    ({"ppo": _ppo(learning_rate="fast")}, TypeError, "ppo.learning_rate"),
    ({"ppo": _ppo(learning_rate=math.inf)}, ValueError, "ppo.learning_rate"),
    ({"ppo": _ppo(learning_rate=0)}, ValueError, "ppo.learning_rate"),
    ({"ppo": _ppo(gamma=2)}, ValueError, "ppo.gamma"),
    ({"ppo": _ppo(gamma=0)}, ValueError, "ppo.gamma"),
    ({"ppo": _ppo(gae_lambda=1.5)}, ValueError, "ppo.gae_lambda"),
    ({"ppo": _ppo(clip_range=-0.2)}, ValueError, "ppo.clip_range"),
    ({"ppo": _ppo(ent_coef=math.nan)}, ValueError, "ppo.ent_coef"),
    ({"ppo": _ppo(vf_coef=-1)}, ValueError, "ppo.vf_coef"),
    ({"ppo": _ppo(max_grad_norm=0)}, ValueError, "ppo.max_grad_norm"),
    ({"ppo": _ppo(target_kl=math.nan)}, ValueError, "ppo.target_kl"),
    ({"ppo": _ppo(n_steps=0)}, ValueError, "ppo.n_steps"),
    ({"ppo": _ppo(n_steps=2.5)}, ValueError, "ppo.n_steps"),
    ({"ppo": _ppo(batch_size=1)}, ValueError, "ppo.batch_size"),
    ({"ppo": _ppo(batch_size=10_000)}, ValueError, "ppo.batch_size 10000 exceeds"),
    ({"ppo": _ppo(net_arch=[])}, ValueError, "ppo.net_arch"),
    ({"ppo": _ppo(net_arch=[16, 0])}, ValueError, "ppo.net_arch[1]"),
    ({"ppo": _ppo(net_arch=[16.5])}, ValueError, "ppo.net_arch[0]"),
    ({"ppo": _ppo(net_arch=64)}, TypeError, "ppo.net_arch"),
    ({"ppo": _ppo(lr=1e-3)}, ValueError, "ppo: unknown key"),
    ({"env": {"field": "radial", "reward_weights": {"lost": math.nan}}}, ValueError,
     "reward_weights['lost']"),
    ({"env": "radial"}, TypeError, "env"),
    ({"seed": -1}, ValueError, "seed"),
    ({"seed": 2**40}, ValueError, "seed"),
    ({"seed": "0"}, TypeError, "seed"),
    ({"total_steps": math.nan}, ValueError, "total_steps"),
    ({"checkpoint_every": 0}, ValueError, "checkpoint_every"),
    ({"torch_threads": 0}, ValueError, "torch_threads"),
    ({"n_slots": None}, TypeError, "n_slots"),
    ({"norm_obs": "false"}, TypeError, "norm_obs"),
    ({"clock_horizon_s": 0}, ValueError, "clock_horizon_s"),
    ({"shared_reward_weights": {"lost": math.nan}}, ValueError,
     "shared_reward_weights['lost']"),
    ({"shared_reward_weights": {"lost": -1}}, ValueError, "shared_reward_weights['lost']"),
    ({"warm_start": {"learning_rate": math.nan}}, ValueError, "warm_start.learning_rate"),
    ({"warm_start": {"rounds": 0}}, ValueError, "warm_start.rounds"),
    ({"ppo": {"net_arch": [100000, 100000, 100000]}}, ValueError,
     "ppo.net_arch[0] must be an integer in [1, 4096]"),
    ({"ppo": {"net_arch": [8] * 9}}, ValueError, "at most 8"),
    ({"warm_start": {"teacher": "nobody"}}, ValueError, "warm_start.teacher"),
    ({"warm_start": {"n_robots": 3}}, ValueError, "warm_start.n_robots=3 must divide"),
    ({"warm_start": [1]}, TypeError, "warm_start"),
    ({"deploy_sampling": "maybe"}, ValueError, "deploy_sampling"),
])
def test_every_field_is_validated_at_construction(change, error, field):
    with pytest.raises(error) as err:
        tiny_config(**change)
    assert field in str(err.value)
    assert type(err.value) in (ValueError, TypeError)  # not a subclass from deep inside


def test_valid_values_are_converted():
    import numpy as np

    cfg = tiny_config(total_steps=1.92e3, n_slots=np.int64(20), seed=np.uint32(3),
                      ppo=_ppo(learning_rate=1, net_arch=(16, np.int32(8)), gamma=1))
    assert cfg.total_steps == 1920 and type(cfg.total_steps) is int
    assert type(cfg.n_slots) is int and type(cfg.seed) is int
    assert cfg.ppo.learning_rate == 1.0 and type(cfg.ppo.learning_rate) is float
    assert cfg.ppo.net_arch == [16, 8] and all(type(n) is int for n in cfg.ppo.net_arch)
    assert json.loads(json.dumps(cfg.to_dict())) == cfg.to_dict()
    with pytest.raises(ValueError, match="Stage.n_robots"):
        Stage(n_robots=0)
    with pytest.raises(ValueError, match="ppo.n_epochs"):
        PPOSettings(n_epochs=0)


def test_a_field_changed_after_construction_is_caught_before_training(tmp_path):
    config = tiny_config()
    config.ppo.n_epochs = 0
    with pytest.raises(ValueError, match="ppo.n_epochs"):
        train(config, tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "config.json").exists()


def test_bad_config_files_name_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[ppo]\nlearning_rate = 'fast'\n")
    assert cli("--config", str(bad), "--out", str(tmp_path / "run")) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "ppo.learning_rate" in err
    bad.write_text("this is = = not toml")
    assert cli("--config", str(bad), "--out", str(tmp_path / "run")) == 2
    assert f"{bad} is not a valid TOML" in capsys.readouterr().err


def test_a_diverging_run_is_one_clear_error_not_a_tensor_dump(tmp_path, capsys):
    config = tiny_config(total_steps=3200, ppo=_ppo(learning_rate=1e30, max_grad_norm=1e30))
    config.save(tmp_path / "wild.json")
    assert cli("--config", str(tmp_path / "wild.json"), "--out", str(tmp_path / "run")) == 2
    err = capsys.readouterr().err
    assert "training diverged at" in err and "ppo.learning_rate" in err
    assert "tensor(" not in err and len(err.strip().splitlines()) == 1
    state = read_checkpoint(tmp_path / "run")  # the kept checkpoint has finite weights
    params = PPO.load(tmp_path / "run" / "checkpoints" / state.model, device="cpu").policy
    assert all(bool(p.isfinite().all()) for p in params.parameters())


# --------------------------------------------------------------------------- 7. missing extras
def _run_blocked(blocked: tuple[str, ...], body: str, timeout: float = 120):
    """Run ``body`` in a fresh interpreter where importing ``blocked`` fails as if they were
    not installed."""
    code = ("import sys\n" + "".join(f"sys.modules[{m!r}] = None\n" for m in blocked)
            + textwrap.dedent(body))
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, text=True,
                          capture_output=True, timeout=timeout)


@pytest.mark.parametrize("module", ["torch", "stable_baselines3"])
def test_train_without_the_training_extra_says_what_to_install(module, tmp_path):
    proc = _run_blocked((module,), f"""
        from kilo_env.cli import main
        sys.exit(main(["train", "--out", {str(tmp_path / "run")!r}, "--total-steps", "320"]))
    """)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("kilo-env train needs the training extra: "
                               "pip install 'kilo_env[training]'")
    assert module in lines[0]


def test_ppo_policy_without_the_training_extra_says_what_to_install(small_run):
    proc = _run_blocked(("torch",), f"""
        from kilo_env.baselines import make_policy
        try:
            make_policy("ppo:{small_run}")
        except ImportError as err:
            print(err)
    """)
    assert proc.returncode == 0, proc.stderr
    assert "needs the training extra: pip install 'kilo_env[training]'" in proc.stdout


def test_rllib_backend_runs_without_stable_baselines3(tmp_path):
    pytest.importorskip("ray.rllib")
    config = TrainConfig(
        env={"field": "radial", "reward": "local"},
        curriculum=[Stage(n_robots=4, max_cycles=8, fraction=1.0)],
        n_slots=8, total_steps=128, seed=0, checkpoint_every=128,
        ppo=PPOSettings(n_steps=16, batch_size=64, n_epochs=1, net_arch=[8]))
    config.save(tmp_path / "tiny.json")
    run = tmp_path / "run"
    proc = _run_blocked(("stable_baselines3",), f"""
        import ray
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
        from kilo_env.cli import main
        rc = main(["train", "--backend", "rllib", "--config", {str(tmp_path / "tiny.json")!r},
                   "--out", {str(run)!r}, "--no-progress"])
        assert "stable_baselines3" not in sys.modules or sys.modules["stable_baselines3"] is None
        ray.shutdown()
        sys.exit(rc)
    """, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "need stable-baselines3" in proc.stderr
    assert (run / "rllib" / "policy.json").is_file()  # the data form needs no SB3 either
    assert json.loads((run / "train.json").read_text())["num_timesteps"] >= 128
