"""Checkpoint selection: a real tiny run keeps every checkpoint, scores each on the ``train``
suite and makes the best one the final model."""

from __future__ import annotations

import json

import pytest

from kilo_env.baselines.experiments.suites import PolicySpec, run_suites, suite
from kilo_env.training.checkpoint import MODEL_FILE, NORMALIZE_FILE, SUMMARY_FILE
from kilo_env.training.policy import normalize_path_of
from kilo_env.training.select import SELECT_FILE, SELECT_SEED, candidates, select_checkpoint
from kilo_env.training.train import train
from tests.training.conftest import tiny_config


@pytest.fixture(scope="module")
def selected_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    config = tiny_config(total_steps=1600, checkpoint_every=320, select_episodes=1,
                         select_max_cycles=12)
    train(config, run, progress=False)
    return run


def test_every_checkpoint_is_kept_and_the_best_one_is_final(selected_run):
    found = candidates(selected_run)
    assert len(found) >= 4  # pruning keeps 3 without selection
    report = json.loads((selected_run / SELECT_FILE).read_text())
    assert json.loads((selected_run / SUMMARY_FILE).read_text())["selection"] == report
    scores = {int(k): v for k, v in report["scores"].items()}
    assert sorted(scores) == [steps for steps, _ in found]
    assert report["selected_steps"] == min(scores, key=lambda k: (scores[k], -k))
    best = dict(found)[report["selected_steps"]]
    assert (selected_run / MODEL_FILE).read_bytes() == best.read_bytes()
    assert (selected_run / NORMALIZE_FILE).read_bytes() == normalize_path_of(best).read_bytes()
    # what ppo:DIR reads (the data-only policy) is the chosen checkpoint's too
    from kilo_env.training.policy_data import data_paths

    assert (selected_run / "policy.npz").read_bytes() == data_paths(best)[1].read_bytes()
    import kilo_env
    from kilo_env.training.policy import PPOPolicy

    env = kilo_env.parallel_env(n_robots=10, max_cycles=8)
    obs, _ = env.reset(seed=1)
    import numpy as np

    x = np.stack([obs[a] for a in env.agents])
    a, b = PPOPolicy.for_env(selected_run, env), PPOPolicy.for_env(best, env)
    a.reset(0, len(x))
    b.reset(0, len(x))
    assert not a.loaded_pickles and np.array_equal(a.act(x), b.act(x))


def test_scores_are_the_suites_own(selected_run):
    """A selection score is the train suite's score of that checkpoint on the selection's
    seed, recomputed independently."""
    report = json.loads((selected_run / SELECT_FILE).read_text())
    steps, path = candidates(selected_run)[0]
    s = suite("train").with_overrides(episodes=1, max_cycles=12)
    result = run_suites([PolicySpec("c", f"ppo:{path}")], [s], seed=SELECT_SEED,
                        progress=False)["train"]["c"]
    assert result.score() == pytest.approx(report["scores"][str(steps)])


def test_no_checkpoint_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no checkpoint to select from"):
        select_checkpoint(tmp_path, 1)


@pytest.mark.parametrize("bad, match", [({"select_episodes": -1}, "select_episodes"),
                                        ({"select_max_cycles": 0}, "select_max_cycles")])
def test_bad_selection_settings(bad, match):
    with pytest.raises(ValueError, match=match):
        tiny_config(**bad)


def test_a_run_killed_before_its_selection_selects_at_resume(tmp_path):
    """The final files are gone (a kill after the last checkpoint): ``resume`` writes them
    from the checkpoints and runs the selection it missed."""
    config = tiny_config(total_steps=960, checkpoint_every=320, select_episodes=1,
                         select_max_cycles=12)
    train(config, tmp_path, progress=False)
    first = json.loads((tmp_path / SELECT_FILE).read_text())
    for name in (MODEL_FILE, NORMALIZE_FILE, SUMMARY_FILE, SELECT_FILE):
        (tmp_path / name).unlink()
    train(config, tmp_path, resume=True, progress=False)
    again = json.loads((tmp_path / SELECT_FILE).read_text())
    assert again == first  # the same candidates, the same seeded episodes, the same choice
    best = dict(candidates(tmp_path))[again["selected_steps"]]
    assert (tmp_path / MODEL_FILE).read_bytes() == best.read_bytes()
