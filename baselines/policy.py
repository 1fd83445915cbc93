"""The policy protocol shared by scripted controllers and (later) trained models.

A :class:`Policy` acts for a whole swarm at once but must decide for every robot from that
robot's own observation row only (the controllers here are decentralised: row ``i`` of the
actions depends on row ``i`` of the observations and on the policy's per-robot memory).

Robot order is the order of ``env.possible_agents``. Use :func:`act_dict` to drive a
PettingZoo ``ParallelEnv`` with its dict API and :func:`run_episode` for a whole episode.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from kilo_env.actions import N_MOTIONS, N_UPDATES
from kilo_env.checks import seed_or_none
from kilo_env.observation import ObservationLayout

__all__ = [
    "Policy",
    "act_dict",
    "action_nvec",
    "policy_kind",
    "policy_kinds",
    "register_policy_kind",
    "check_observations",
    "episode_seed",
    "policy_rng",
    "run_episode",
    "stack_observations",
]


@runtime_checkable
class Policy(Protocol):
    """A swarm policy: ``reset`` once per episode, then ``act`` once per control step."""

    def reset(self, seed: int | None, n_agents: int) -> None:
        """Start a new episode for ``n_agents`` robots; ``seed`` seeds the policy's own
        randomness (None: fresh entropy)."""
        ...

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Actions ``(n_agents, 3)`` int64 (motion, update, signal) for the stacked float32
        observations ``(n_agents, obs_dim)``."""
        ...


def policy_rng(seed: int | None, stream: int) -> np.random.Generator:
    """The policy's generator for ``seed``: its own stream (``[seed, stream]``), so that a
    policy and an env reset with the same seed do not draw the same numbers."""
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng([seed_or_none(seed), int(stream)])


PolicyFactory = Callable[..., "Policy"]
"""Makes a policy of a registered kind: ``factory(arg, env, **kwargs)``."""

ENTRY_POINT_GROUP = "kilo_env.policies"
"""Packages provide policy kinds under this entry-point group (name = kind, object = factory),
so that any process (a sweep worker too) finds them without the controllers importing them."""

_KINDS: dict[str, PolicyFactory] = {}


def register_policy_kind(kind: str, factory: PolicyFactory) -> None:
    """Make ``make_policy(f"{kind}:ARG", env, **kw)`` call ``factory(ARG, env, **kw)``."""
    if not isinstance(kind, str) or not kind.isidentifier():
        raise ValueError(f"a policy kind must be an identifier, got {kind!r}")
    if not callable(factory):
        raise ValueError(f"the factory of policy kind {kind!r} must be callable")
    _KINDS[kind] = factory


def _entry_points() -> dict[str, Any]:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def policy_kinds() -> tuple[str, ...]:
    """The registered policy kinds (``ppo``, ``rllib``, ... when installed)."""
    return tuple(sorted(set(_KINDS) | set(_entry_points())))


def policy_kind(kind: str) -> PolicyFactory:
    """The factory of policy kind ``kind``, or ValueError naming the known kinds."""
    if kind not in _KINDS:
        found = _entry_points().get(kind)
        if found is None:
            raise ValueError(f"unknown policy kind {kind!r}; registered: {list(policy_kinds())}")
        try:
            _KINDS[kind] = found.load()
        except ImportError as err:
            raise ValueError(f"policy kind {kind!r} needs an extra that is not installed: "
                             f"{err}") from None
    return _KINDS[kind]


def episode_seed(seed: int, episode: int) -> int:
    """The seed of episode ``episode`` of a run seeded ``seed``."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1, np.uint32)[0])


def action_nvec(layout: ObservationLayout) -> np.ndarray:
    """The MultiDiscrete ``nvec`` of the env's action for ``layout``: ``[4, 6, n_signals]``."""
    return np.array([N_MOTIONS, N_UPDATES, layout.n_signals], dtype=np.int64)


def check_observations(observations: Any, n_agents: int, obs_dim: int) -> np.ndarray:
    """``observations`` as a float ``(n_agents, obs_dim)`` array, or ValueError."""
    obs = np.asarray(observations)
    if obs.shape != (n_agents, obs_dim):
        raise ValueError(
            f"observations must have shape ({n_agents}, {obs_dim}), got {obs.shape}"
            " (did you call reset(seed, n_agents) with the right number of robots?)"
        )
    if not np.issubdtype(obs.dtype, np.number):
        raise ValueError(f"observations must be numeric, got dtype {obs.dtype}")
    return obs


def stack_observations(obs_dict: dict[str, np.ndarray], agents: Sequence[str]) -> np.ndarray:
    """The rows ``obs_dict[a]`` for ``a`` in ``agents``, stacked to ``(len(agents), obs_dim)``
    float32."""
    missing = [a for a in agents if a not in obs_dict]
    if missing:
        raise ValueError(f"no observation for {len(missing)} agent(s), e.g. {missing[:5]}")
    if not agents:
        return np.zeros((0, 0), dtype=np.float32)
    return np.stack([np.asarray(obs_dict[a], dtype=np.float32) for a in agents])


def act_dict(policy: Policy, obs_dict: dict[str, np.ndarray],
             agents: Sequence[str]) -> dict[str, np.ndarray]:
    """Run ``policy`` on the dict observations of a ParallelEnv.

    ``agents`` fixes the row order and must be the order the policy was reset for (normally
    ``env.agents``, which equals ``env.possible_agents`` while the episode runs).
    Returns ``{agent: int64 array (3,)}``.
    """
    obs = stack_observations(obs_dict, agents)
    actions = np.asarray(policy.act(obs))
    if actions.shape != (len(agents), 3):
        raise ValueError(f"policy returned actions of shape {actions.shape}, "
                         f"expected ({len(agents)}, 3)")
    actions = actions.astype(np.int64, copy=False)
    return {a: actions[i] for i, a in enumerate(agents)}


def run_episode(env: Any, policy: Policy, seed: int | None = None,
                on_step: Callable[[Any, int], None] | None = None) -> dict[str, float]:
    """Play one episode of ``env`` (a kilo_env ParallelEnv) with ``policy``.

    The policy is reset with ``seed`` and ``len(env.possible_agents)``; ``on_step(env, t)``
    is called after reset (``t = 0``) and after every step ``t = 1, 2, ...``.
    Returns ``env.metrics()`` of the final state.
    """
    obs, _ = env.reset(seed=seed)
    policy.reset(seed, len(env.possible_agents))
    t = 0
    if on_step is not None:
        on_step(env, t)
    while env.agents:
        obs, _, _, _, _ = env.step(act_dict(policy, obs, env.agents))
        t += 1
        if on_step is not None:
            on_step(env, t)
    return env.metrics()
