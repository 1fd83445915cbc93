"""Scripted baselines for kilo_env: the paper's controller, its control experiments and a
random policy, all behind one :class:`Policy` protocol (stacked observations in, int64
actions ``(n_agents, 3)`` out).

>>> import kilo_env
>>> from kilo_env.baselines import make_policy, run_episode
>>> env = kilo_env.parallel_env(n_robots=40, max_cycles=1000)
>>> policy = make_policy("paper", env=env)
>>> final_metrics = run_episode(env, policy, seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

from kilo_env.baselines.control import (
    ConstantLevelController,
    DiffusionController,
    IndividualController,
    RandomPolicy,
)
from kilo_env.baselines.motion import CBPT, CBPTParams, random_walk
from kilo_env.baselines.paper import PAPER_PARAM_NAMES, PaperController, PaperParams, Phase, Signal
from kilo_env.baselines.policy import (
    Policy,
    act_dict,
    episode_seed,
    policy_kind,
    policy_kinds,
    register_policy_kind,
    run_episode,
    stack_observations,
)

__all__ = [
    "CBPT",
    "POLICY_NAMES",
    "CBPTParams",
    "ConstantLevelController",
    "DiffusionController",
    "IndividualController",
    "PaperController",
    "PaperParams",
    "Phase",
    "Policy",
    "RandomPolicy",
    "Signal",
    "act_dict",
    "episode_seed",
    "make_policy",
    "policy_kind",
    "policy_kinds",
    "random_walk",
    "register_policy_kind",
    "run_episode",
    "stack_observations",
]

POLICY_NAMES = ("paper", "individual", "diffusion", "random")


def make_policy(name: str, env: Any = None, **kwargs: Any) -> Policy:
    """A policy by name: ``paper``, ``individual``, ``diffusion``, ``random``,
    or ``KIND:ARG`` for a registered policy kind (:func:`register_policy_kind`; the training
    extra registers ``ppo:PATH`` and ``rllib:PATH`` for trained models).

    ``env`` (optional): a kilo_env env to take the observation layout from (and, for
    ``paper``, ``r_comm_mm`` and ``dt_s``). Keywords go to the policy: for ``paper`` any
    :class:`PaperParams` field (or ``params=``) and ``layout=``; for ``individual`` ``t_sw``,
    ``cbpt`` and ``layout``; for ``level`` (:class:`ConstantLevelController`, the memorising
    strategy, not in :data:`POLICY_NAMES`) ``level``, ``tolerance`` and ``layout``; for the
    others ``layout``.
    """
    if isinstance(name, str) and ":" in name:
        kind, _, arg = name.partition(":")
        return policy_kind(kind)(arg, env, **kwargs)
    if name not in POLICY_NAMES and name != "level":
        kinds = " or ".join(f"{k}:PATH" for k in policy_kinds())
        raise ValueError(f"unknown policy {name!r}; choose one of {POLICY_NAMES}, 'level'"
                         + (f" or {kinds}" if kinds else ""))
    if env is not None:
        if "layout" in kwargs:
            raise ValueError("pass either env= or layout=, not both")
        kwargs["layout"] = env.layout
        if name in ("individual", "diffusion", "level"):
            kwargs.setdefault("dt_s", env.config.swarm.dt_s)  # their durations are in seconds
    if name == "paper":
        layout = kwargs.pop("layout", None)
        params = kwargs.pop("params", None)
        unknown = sorted(set(kwargs) - set(PAPER_PARAM_NAMES))
        if unknown:
            raise ValueError(f"unknown keyword(s) for 'paper': {unknown}; "
                             f"allowed: {sorted(PAPER_PARAM_NAMES)} and params, layout")
        if params is not None and kwargs:
            raise ValueError("pass either params= or PaperParams keywords, not both")
        if params is None:
            params = (PaperParams.for_env(env, **kwargs) if env is not None
                      else PaperParams(**kwargs))
        return PaperController(params, layout)
    if name == "individual":
        return IndividualController(**kwargs)
    if name == "diffusion":
        return DiffusionController(**kwargs)
    if name == "level":
        return ConstantLevelController(**kwargs)
    return RandomPolicy(**kwargs)
