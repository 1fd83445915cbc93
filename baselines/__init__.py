"""Scripted baselines for kilo_env: the paper's controller, its control experiments and a
random policy, all behind one :class:`Policy` protocol (stacked observations in, int64
actions ``(n_agents, 3)`` out).

>>> import kilo_env
>>> from baselines import make_policy, run_episode
>>> env = kilo_env.parallel_env(n_robots=40, max_cycles=1000)
>>> policy = make_policy("paper", env=env)
>>> final_metrics = run_episode(env, policy, seed=0)  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

from baselines.control import DiffusionController, IndividualController, RandomPolicy
from baselines.motion import CBPT, CBPTParams, random_walk
from baselines.paper import PAPER_PARAM_NAMES, PaperController, PaperParams, Phase, Signal
from baselines.policy import Policy, act_dict, run_episode, stack_observations

__all__ = [
    "CBPT",
    "POLICY_NAMES",
    "CBPTParams",
    "DiffusionController",
    "IndividualController",
    "PaperController",
    "PaperParams",
    "Phase",
    "Policy",
    "RandomPolicy",
    "Signal",
    "act_dict",
    "make_policy",
    "random_walk",
    "run_episode",
    "stack_observations",
]

POLICY_NAMES = ("paper", "individual", "diffusion", "random")


def make_policy(name: str, env: Any = None, **kwargs: Any) -> Policy:
    """A policy by name: ``paper``, ``individual``, ``diffusion``, ``random``,
    ``ppo:PATH`` (a trained model, :class:`training.policy.PPOPolicy`) or ``rllib:PATH`` (a
    model trained with RLlib, :class:`training.rllib_policy.RLlibPolicy`).

    ``env`` (optional): a kilo_env env to take the observation layout from (and, for
    ``paper``, ``r_comm_mm`` and ``dt_s``). Keywords go to the policy: for ``paper`` any
    :class:`PaperParams` field (or ``params=``) and ``layout=``; for ``individual`` ``t_sw``,
    ``cbpt`` and ``layout``; for the others ``layout``.
    """
    if isinstance(name, str) and name.startswith("ppo:"):
        # A trained shared PPO model (needs the `training` extra): ``ppo:RUN_DIR_OR_ZIP``.
        from training.policy import PPOPolicy

        return PPOPolicy.for_env(name.removeprefix("ppo:"), env, **kwargs)
    if isinstance(name, str) and name.startswith("rllib:"):
        # A shared policy trained with RLlib (needs the `scale` extra): ``rllib:RUN_OR_CKPT``.
        from training.rllib_policy import RLlibPolicy

        return RLlibPolicy.for_env(name.removeprefix("rllib:"), env, **kwargs)
    if name not in POLICY_NAMES:
        raise ValueError(f"unknown policy {name!r}; choose one of {POLICY_NAMES} "
                         "or ppo:PATH or rllib:PATH")
    if env is not None:
        if "layout" in kwargs:
            raise ValueError("pass either env= or layout=, not both")
        kwargs["layout"] = env.layout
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
    return RandomPolicy(**kwargs)
