"""kilo_env: Kilobot swarms estimating a light field, as a PettingZoo environment.

>>> import kilo_env
>>> env = kilo_env.parallel_env(n_robots=40, field="radial")
>>> observations, infos = env.reset(seed=0)
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec

from kilo_env.actions import Motion, Update
from kilo_env.config import EnvConfig, SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.env import raw_env
from kilo_env.fields import Field, make_field

__version__ = "0.1.0"
__all__ = [
    "EnvConfig",
    "Field",
    "Motion",
    "SwarmConfig",
    "SwarmSim",
    "Update",
    "env",
    "make_field",
    "parallel_env",
    "raw_env",
]


def parallel_env(**kwargs: Any) -> raw_env:
    """The ParallelEnv; keywords as :class:`kilo_env.env.raw_env`."""
    return raw_env(**kwargs)


def env(**kwargs: Any):
    """The AEC form of the environment, via PettingZoo's ``parallel_to_aec``."""
    return parallel_to_aec(raw_env(**kwargs))
