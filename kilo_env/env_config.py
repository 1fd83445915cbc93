"""Typed, validated, frozen configuration of the task around a swarm: episode length,
observation size, reward mode and weights, rendering (:class:`EnvConfig`), and the flat
keywords of ``kilo_env.parallel_env(**kwargs)`` / ``KiloVecEnv(**kwargs)``.

Task level: the simulation's own settings are :class:`kilo_env.config.SwarmConfig`, which
knows no rewards; the allowed reward terms come from :mod:`kilo_env.reward`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from kilo_env.checks import int_in as _int_in
from kilo_env.checks import number_between as _number_between
from kilo_env.config import Bound, SwarmConfig
from kilo_env.reward import REWARD_TERMS  # declared once, with the terms themselves

__all__ = ["ENV_BOUNDS", "RENDER_MODES", "REWARD_MODES", "REWARD_WEIGHT_MAX", "EnvConfig",
           "env_config_from_kwargs", "resolve_env_config"]

REWARD_MODES = ("shared", "local")
RENDER_MODES = ("human", "rgb_array")

ENV_BOUNDS: dict[str, Bound] = {
    "max_cycles": Bound(1, 10**12, False,
                        "1200 by default; benchmarks use 10**9 as 'never'; 10**12 steps keep "
                        "the int64 step counters and steps * dt_s exact"),
    "max_neighbours": Bound(1, 1024, False,
                            "8 by default; the observation grows by a few slots per neighbour"),
    "render_size_px": Bound(32, 8192, False, "a square frame of 32 .. 8192 pixels"),
    "render_extent_m": Bound(0.0, 100.0, True, "0.7 m; the ROI is 0.9 m wide"),
}
"""The numeric fields of :class:`EnvConfig` and their allowed values, with the reason (as
:data:`kilo_env.config.SWARM_BOUNDS`: integers stored as ``int``, the rest as ``float``)."""

REWARD_WEIGHT_MAX = 1e6
"""Largest reward weight: the terms are dimensionless costs of order 1 (at most ~1e6, an error
of the full 0..1023 range over the variance floor 1), so 1e6 leaves every reward far from
overflow."""


@dataclass(frozen=True)
class EnvConfig:
    """The PettingZoo environment around one swarm."""

    swarm: SwarmConfig = field(default_factory=SwarmConfig)
    max_cycles: int = 1200
    """Control steps per episode; the paper's controller needs ~800-1000 s of robot time."""
    max_neighbours: int = 8
    """K: heard neighbours listed in an observation, nearest first."""
    reward: str = "shared"
    """``"shared"``: every agent gets the swarm's reward; ``"local"``: each robot its own
    share, the shares summing to the swarm's reward."""
    reward_weights: Mapping[str, float] = field(
        default_factory=lambda: {"spatial_accuracy": 1.0, "accuracy": 1.0, "lost": 1.0}
    )
    """Weights of the reward terms (each a dimensionless cost, see ``kilo_env.reward``)."""
    render_mode: str | None = None
    render_size_px: int = 480
    render_extent_m: float = 0.7
    """Half-width of the rendered square [m]; robots beyond it are drawn at its edge."""

    def __post_init__(self) -> None:
        if not isinstance(self.swarm, SwarmConfig):
            raise ValueError(f"swarm must be a SwarmConfig, got {type(self.swarm).__name__}")
        for name, bound in ENV_BOUNDS.items():
            value = getattr(self, name)
            if name == "render_extent_m":
                value = _number_between(name, value, bound.low, bound.high,
                                        low_open=bound.low_open)
            else:
                value = _int_in(name, value, int(bound.low), int(bound.high))
            object.__setattr__(self, name, value)
        if not isinstance(self.reward, str) or self.reward not in REWARD_MODES:
            raise ValueError(f"reward must be one of {REWARD_MODES}, got {self.reward!r}")
        object.__setattr__(self, "reward", str(self.reward))
        if self.render_mode is not None and (not isinstance(self.render_mode, str)
                                             or self.render_mode not in RENDER_MODES):
            raise ValueError(
                f"render_mode must be None or one of {RENDER_MODES}, got {self.render_mode!r}"
            )
        if self.render_mode is not None:
            object.__setattr__(self, "render_mode", str(self.render_mode))
        if not isinstance(self.reward_weights, Mapping):
            raise ValueError(
                f"reward_weights must be a mapping of term -> weight, got {self.reward_weights!r}"
            )
        weights = {}
        for term, w in dict(self.reward_weights).items():
            if not isinstance(term, str) or term not in REWARD_TERMS:
                raise ValueError(
                    f"reward_weights has unknown term {term!r}; allowed terms: {REWARD_TERMS}"
                )
            weights[str(term)] = _number_between(f"reward_weights[{term!r}]", w, 0.0,
                                                 REWARD_WEIGHT_MAX)
        object.__setattr__(self, "reward_weights", weights)


def env_config_from_kwargs(**kwargs: Any) -> EnvConfig:
    """An :class:`EnvConfig` from flat keywords (any field of EnvConfig or SwarmConfig)."""
    env_names = {f.name for f in dataclasses.fields(EnvConfig)} - {"swarm"}
    swarm_names = {f.name for f in dataclasses.fields(SwarmConfig)}
    unknown = sorted(set(kwargs) - env_names - swarm_names - {"swarm"})
    if unknown:
        raise ValueError(
            f"unknown config keyword(s) {unknown}; allowed: {sorted(env_names | swarm_names)}"
        )
    swarm = kwargs.pop("swarm", None)
    if swarm is not None and not isinstance(swarm, SwarmConfig):
        raise ValueError(f"swarm must be a SwarmConfig or None, got {type(swarm).__name__}")
    swarm_kwargs = {k: kwargs.pop(k) for k in list(kwargs) if k in swarm_names}
    if swarm is None:
        swarm = SwarmConfig(**swarm_kwargs)
    elif swarm_kwargs:
        swarm = dataclasses.replace(swarm, **swarm_kwargs)
    return EnvConfig(swarm=swarm, **kwargs)


def resolve_env_config(config: EnvConfig | None, kwargs: dict[str, Any]) -> EnvConfig:
    """``config`` itself, or an EnvConfig from the flat keywords; not both."""
    if config is None:
        return env_config_from_kwargs(**kwargs)
    if kwargs:
        raise ValueError(f"pass either config= or keywords, not both (got {sorted(kwargs)})")
    if not isinstance(config, EnvConfig):
        raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
    return config
