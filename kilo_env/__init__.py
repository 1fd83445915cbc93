"""kilo_env: Kilobot swarms estimating a light field, as a PettingZoo environment.

>>> import kilo_env
>>> env = kilo_env.parallel_env(n_robots=40, field="radial")
>>> observations, infos = env.reset(seed=0)

Names as in PettingZoo's own environments: ``parallel_env`` (the ParallelEnv), ``env`` (its
AEC form), ``raw_env`` (the ParallelEnv class). Importing the package registers
``kilo_env/kilobots-v0`` and variants with PettingZoo's registry (``kilo_env.env.REGISTERED``):

>>> import pettingzoo
>>> env = pettingzoo.make("parallel", "kilo_env/kilobots_ramp-v0", n_robots=10)

:class:`kilo_env.task.Task` is the batched task behind both the ParallelEnv and the SB3
VecEnv :class:`kilo_env.vec_env.KiloVecEnv` (an optional extra: ``kilo_env[training]``).
Tianshou's face is :class:`kilo_env.tianshou_env.KiloTianshouEnv` (``kilo_env[tianshou]``).
"""

from __future__ import annotations

from kilo_env.actions import Motion, Update
from kilo_env.config import SwarmConfig
from kilo_env.core import SwarmSim
from kilo_env.env import env, parallel_env, raw_env, register_envs
from kilo_env.env_config import EnvConfig
from kilo_env.fields import Field, make_field
from kilo_env.task import Task

__version__ = "0.1.0"
__all__ = [
    "EnvConfig",
    "Field",
    "Motion",
    "SwarmConfig",
    "SwarmSim",
    "Task",
    "Update",
    "env",
    "make_field",
    "parallel_env",
    "raw_env",
]

register_envs()
