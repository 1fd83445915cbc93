"""The shared value checks (kilo_env.checks): what each accepts, returns and rejects, and the
messages (name, rule and the value that was given)."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from kilo_env.checks import (
    int_at_least,
    is_int,
    is_number,
    number_above,
    number_at_least,
    number_in,
    positive_int,
    seed_or_none,
)


@pytest.mark.parametrize("value", [0, -3, 2.5, np.int32(4), np.float32(0.5), math.inf, math.nan])
def test_is_number_accepts_real_numbers(value):
    assert is_number(value)


@pytest.mark.parametrize("value", [True, False, np.bool_(True), "1", None, [1], 1j])
def test_is_number_rejects_the_rest(value):
    assert not is_number(value)


def test_is_int():
    assert is_int(0) and is_int(-7) and is_int(np.int64(3)) and is_int(np.uint8(1))
    for value in (True, np.bool_(False), 1.0, np.float64(2.0), "3", None):
        assert not is_int(value), value


def test_int_at_least():
    assert int_at_least("n", 3, 1) == 3
    assert int_at_least("n", 0, 0) == 0
    out = int_at_least("n", np.int64(5), 1)
    assert out == 5 and type(out) is int
    for bad in (0, -1, 1.0, True, "2", None):
        with pytest.raises(ValueError, match=r"^n must be an integer >= 1, got "):
            int_at_least("n", bad, 1)
    with pytest.raises(ValueError, match=r"turn_steps must be an integer >= 1, got 0$"):
        int_at_least("turn_steps", 0, 1)


def test_number_above():
    assert number_above("x", 0.5, 0) == 0.5
    assert number_above("x", np.float32(2.0), 0) == 2.0
    for bad in (0, 0.0, -1, math.inf, math.nan, True, "1", None):
        with pytest.raises(ValueError, match=r"^x must be a finite number > 0, got "):
            number_above("x", bad, 0)
    with pytest.raises(ValueError, match=r"> 1.5, got 1.5$"):
        number_above("x", 1.5, 1.5)


def test_number_at_least():
    assert number_at_least("band", 0, 0) == 0
    assert number_at_least("band", 3.25, 0) == 3.25
    for bad in (-1e-9, math.inf, -math.inf, math.nan, False, "0"):
        with pytest.raises(ValueError, match=r"^band must be a finite number >= 0, got "):
            number_at_least("band", bad, 0)


def test_number_in():
    for ok in (0, 0.0, 0.5, 1, np.float64(1.0)):
        assert number_in("p", ok, 0.0, 1.0) == ok
    for bad in (-0.1, 1.01, math.nan, math.inf, True, None):
        with pytest.raises(ValueError, match=r"^p must be a number in \[0, 1\], got "):
            number_in("p", bad, 0.0, 1.0)


def test_seed_or_none():
    assert seed_or_none(None) is None
    assert seed_or_none(7) == 7
    out = seed_or_none(np.uint32(9))
    assert out == 9 and type(out) is int
    for bad in (1.0, True, "3"):
        with pytest.raises(ValueError, match=r"^seed must be an integer or None, got "):
            seed_or_none(bad)
    with pytest.raises(ValueError, match=r"^episode_seed must be an integer or None"):
        seed_or_none(0.5, "episode_seed")


def test_positive_int_is_an_argparse_type():
    assert positive_int("1") == 1 and positive_int("40") == 40
    with pytest.raises(argparse.ArgumentTypeError, match="expected an integer, got 'x'"):
        positive_int("x")
    with pytest.raises(argparse.ArgumentTypeError, match="must be >= 1, got 0"):
        positive_int("0")
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=positive_int)
    assert parser.parse_args(["--n", "3"]).n == 3
    with pytest.raises(SystemExit):
        parser.parse_args(["--n", "-2"])


def test_the_controllers_use_the_shared_messages():
    from kilo_env.baselines import CBPTParams, IndividualController, PaperParams

    with pytest.raises(ValueError, match=r"stop_band must be a finite number >= 0, got -1"):
        CBPTParams(stop_band=-1)
    with pytest.raises(ValueError, match=r"p_turn_right must be a number in \[0, 1\]"):
        CBPTParams(p_turn_right=2.0)
    with pytest.raises(ValueError, match=r"t_sw must be an integer >= 0, got -1"):
        IndividualController(t_sw=-1)
    with pytest.raises(ValueError, match=r"dt_s must be a finite number > 0, got 0"):
        PaperParams(dt_s=0)
    with pytest.raises(ValueError, match=r"n_agents must be an integer >= 0"):
        IndividualController().reset(0, -1)
