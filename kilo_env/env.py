"""The PettingZoo ParallelEnv: one swarm of Kilobots estimating the mean of a light field.

N Kilobots start in a dense patch near the centre of an unbounded plane. Each must help the
swarm agree on the mean of the light field over the 0.9 m x 0.9 m region of interest (ROI)
and gather on the contour line where the light equals that mean -- the task of Raoufi,
Romanczuk & Hamann (ICRA 2023). A robot senses only its light, the messages of neighbours it
hears within ``r_comm_m`` (their estimate, their signal, a noisy distance) and its own state.

==================== ========================================================================
Agents               ``kilobot_0 .. kilobot_{N-1}``, identical spaces (one policy can be shared)
Action               ``MultiDiscrete([4, 6, n_signals])``: motion (STOP, FORWARD, LEFT, RIGHT),
                     estimate update (HOLD, SAMPLE_RESTART, SAMPLE_MEAN, EQ1, NEIGHBOURS,
                     FIRMWARE_MIX; see ``kilo_env.actions.Update``), signal symbol
Observation          ``Box(float32, ({obs_size},))``, normalised; slots below
Reward               ``-sum_k w_k term_k`` of dimensionless error terms (``kilo_env.reward``):
                     ``reward="shared"`` gives every robot the swarm's value, ``"local"`` each
                     robot its own share (the shares sum to the swarm's value)
Start state          hexagonal patch (40 mm spacing) near the origin, random rotation, jitter
                     and headings; estimates = first light reading; the field: ``field=``
                     (fixed), or with ``field="random"`` a new draw of the training
                     distribution at every reset (``reset(options={"field": F})`` fixes one)
Episode end          no termination; truncation after ``max_cycles`` control steps
State                ``Box((6 N,))``: per robot x / 0.45 m, y / 0.45 m, cos, sin of heading,
                     estimate / 1023, light / 1023 (for centralised critics)
==================== ========================================================================

Observation slots (``S = n_signals`` = 4, ``K = max_neighbours`` = 8 by default; declared in
``kilo_env.observation``):

{observation_table}

Reward terms (declared in ``kilo_env.reward``; ``reward_weights`` picks and weighs them):

{reward_table}

Infos: one dict per agent, with the same flat scalar keys at ``reset`` and ``step``:
``"z_gt"`` the episode's ground truth (never part of an observation), ``"reward_swarm"`` the
swarm's total reward of the step and ``"term_<name>"`` every reward term's swarm value
(unweighted; :data:`INFO_KEYS`); at ``reset`` the reward keys are 0. ``env.field`` is the
episode's field.
``env.metrics()`` returns the
paper's metrics of the true state; ``env.positions``, ``env.headings`` and ``env.estimates``
are read-only copies of it, for analysis only.

Names, as in PettingZoo's own environments: :func:`parallel_env` (this ParallelEnv),
:func:`env` (its AEC form, with PettingZoo's order-enforcing wrapper and an action check),
:class:`raw_env` (the ParallelEnv class). ``parallel_env(flat_actions=True)`` (and ``env``)
give every agent one ``Discrete(96)`` action instead (:class:`kilo_env.wrappers.FlatActions`).
In the AEC form the robots still act simultaneously: the swarm steps when the last robot of a
cycle has acted, and ``last()`` at a robot's turn is its observation and its reward since its
previous turn. Tianshou's ``PettingZooEnv`` reads the ``rewards`` dict after each turn and the
next robot's observation instead; Tianshou gets :class:`kilo_env.tianshou_env.KiloTianshouEnv`.
``import kilo_env`` registers ``kilo_env/kilobots-v0`` and variants with PettingZoo's registry
(PettingZoo >= 1.28; ``pettingzoo.make("parallel", "kilo_env/kilobots_ramp-v0")``, ``"aec"``
likewise; see :data:`REGISTERED`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import BaseWrapper, OrderEnforcingWrapper
from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from kilo_env.env_config import EnvConfig, resolve_env_config
from kilo_env.observation import size_formula, slot_table
from kilo_env.reward import REWARD_TERMS, term_table
from kilo_env.task import Task
from kilo_env.wrappers import FlatActions, check_flat_action

if __doc__:  # None under python -OO; the tables derive from the registries
    __doc__ = (__doc__.replace("{obs_size}", size_formula())
               .replace("{observation_table}", slot_table())
               .replace("{reward_table}", term_table()))

__all__ = ["AGENT_PREFIX", "INFO_KEYS", "REGISTERED", "env", "parallel_env", "raw_env",
           "register_envs"]

AGENT_PREFIX = "kilobot_"
TERM_KEYS = tuple(f"term_{t}" for t in REWARD_TERMS)
INFO_KEYS = ("z_gt", "reward_swarm", *TERM_KEYS)
"""The keys of every agent's info dict, at reset and at every step (all floats)."""


class raw_env(ParallelEnv, EzPickle):  # noqa: N801 - PettingZoo's naming convention
    """Kilobot collective estimation as a PettingZoo ParallelEnv (see the module docstring).

    Keywords: any field of :class:`kilo_env.env_config.EnvConfig` or
    :class:`kilo_env.config.SwarmConfig` (``n_robots``, ``field``, ``max_cycles``, ``dt_s``,
    ``r_comm_m``, ``reward``, ``reward_weights``, ``render_mode``, ...), or ``config=`` an
    EnvConfig. Every value is validated; a bad one raises ``ValueError``.

    A thin face of one :class:`kilo_env.task.Task` of one swarm: it converts the agent dicts
    to and from the task's arrays.
    """

    metadata = {
        "name": "kilo_env_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, config: EnvConfig | None = None, **kwargs: Any):
        EzPickle.__init__(self, config, **kwargs)
        config = resolve_env_config(config, kwargs)
        self.config = config
        self.render_mode = config.render_mode
        self.task = Task(config, n_swarms=1)
        self.sim = self.task.sim
        self.layout = self.task.layout
        self.horizon_s = self.task.horizon_s
        self.possible_agents = [f"{AGENT_PREFIX}{i}" for i in range(config.swarm.n_robots)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._all_agents = frozenset(self.possible_agents)
        self.agents: list[str] = []
        self.observation_spaces = dict.fromkeys(self.possible_agents, self.task.observation_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, self.task.action_space)
        self.state_space = self.task.state_space()
        self._window = None
        self._has_reset = False

    # ------------------------------------------------------------------ copies
    def __getstate__(self) -> dict[str, Any]:
        """The whole env, mid-episode: the simulation's state, its generators' states and
        step count, the agents (``copy.deepcopy`` and ``pickle`` use this, not EzPickle's
        constructor arguments, which gave an env that was never reset). A window is not
        copied (the copy opens its own when it renders)."""
        state = self.__dict__.copy()
        state["_window"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.MultiDiscrete:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a new episode; ``seed`` makes it reproducible (robots and, with a random
        field, the field). ``options={"field": F}`` fixes this episode's field (anything
        ``field=`` accepts but a distribution); without it the episode gets the config's
        field, or a new draw when that is a distribution (``field="random"``).
        ``infos[agent]["z_gt"]`` is the episode's ground truth (never observed)."""
        fields = None
        if options is not None:
            if not isinstance(options, dict):
                raise ValueError(f"options must be a dict or None, got {options!r}")
            fields = options.get("field")  # other keys are ignored, as PettingZoo expects
        obs = self.task.reset(seed=seed, fields=fields)[0]
        self.agents = list(self.possible_agents)
        self._has_reset = True
        info = dict.fromkeys(INFO_KEYS, 0.0)
        info["z_gt"] = float(self.task.ground_truth()[0])
        infos = {a: info.copy() for a in self.agents}
        if self.render_mode == "human":
            self.render()
        return dict(zip(self.agents, obs, strict=True)), infos

    def step(self, actions: dict[str, Any]):
        """Advance one control step. ``actions`` maps every live agent to 3 integers."""
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over (all agents truncated); call reset()")
        batch = self._actions_to_array(actions)  # checked by sim.check_actions
        res = self.task.step(batch, validated=True)
        swarm_reward = float(res.swarm_reward[0])
        if self.config.reward == "shared":
            rewards = dict.fromkeys(self.agents, swarm_reward)
        else:
            rewards = dict(zip(self.agents, res.rewards[0].tolist(), strict=True))
        info = {"z_gt": float(res.z_gt[0]), "reward_swarm": swarm_reward}  # INFO_KEYS order
        info.update(zip(TERM_KEYS, res.terms[0].tolist(), strict=True))
        infos = {a: info.copy() for a in self.agents}
        obs = dict(zip(self.agents, res.observations[0], strict=True))
        done = bool(res.truncated[0])
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, done)
        if done:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _actions_to_array(self, actions: dict[str, Any]) -> np.ndarray:
        if (type(actions) is dict and len(actions) == len(self.agents)
                and len(self.agents) == len(self._all_agents)
                and actions.keys() == self._all_agents):
            # the common case: every agent alive and given an action; one array, checked once
            try:
                batch = np.asarray([actions[a] for a in self.agents])
            except (ValueError, TypeError):
                batch = None
            if batch is not None and batch.shape == (len(self.agents), 3):
                try:
                    return self.task.check_actions(batch[None])
                except ValueError as err:
                    raise ValueError(f"invalid action: {err}") from None
        return self._actions_to_array_checked(actions)

    def _actions_to_array_checked(self, actions: dict[str, Any]) -> np.ndarray:
        if not isinstance(actions, dict):
            raise ValueError(
                f"actions must be a dict agent -> action, got {type(actions).__name__}"
            )
        unknown = [a for a in actions if a not in self._index or a not in self.agents]
        if unknown:
            raise ValueError(f"actions for unknown or inactive agents: {unknown[:5]}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for {len(missing)} agent(s), e.g. {missing[:5]}")
        rows = []
        for agent in self.agents:
            a = np.asarray(actions[agent])
            if a.shape != (3,):
                raise ValueError(f"action of {agent} must have shape (3,), got {a.shape}")
            rows.append(a)
        try:
            return self.task.check_actions(np.stack(rows)[None])
        except ValueError as err:
            raise ValueError(f"invalid action: {err}") from None

    def state(self) -> np.ndarray:
        """Global state ``(6 N,)`` float32 for centralised critics (see module docstring)."""
        return self.task.state(0)

    # ------------------------------------------------------------------ analysis
    def metrics(self) -> dict[str, float]:
        """The paper's metrics of the current true state (see ``kilo_env.measure``)."""
        if not self._has_reset:
            raise RuntimeError("call reset() before metrics()")
        return self.task.metrics(0)

    @property
    def field(self):
        """The light field of the current episode (a :class:`kilo_env.fields.Field`)."""
        return self.task.sim.fields[0]

    @property
    def positions(self) -> np.ndarray:
        """True positions ``(N, 2)`` [m] (a copy; never part of an observation)."""
        return self.sim.pos[0].copy()

    @property
    def headings(self) -> np.ndarray:
        """True headings ``(N,)`` [rad] (a copy)."""
        return self.sim.heading[0].copy()

    @property
    def estimates(self) -> np.ndarray:
        """On-board estimates ``(N,)`` [sensor units] (a copy)."""
        return self.sim.estimate[0].copy()

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an image of field, robots (coloured by estimate), links and ROI;
        ``"human"``: the same in a window (a warning, not a crash, on a headless machine)."""
        if self.render_mode is None:
            import warnings

            warnings.warn("render() called without a render_mode; pass render_mode=...",
                          stacklevel=2)
            return None
        frame = self.task.frame(0)
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            from kilo_env.rendering import HumanWindow

            self._window = HumanWindow(title=self.metadata["name"])
        self._window.show(frame)
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


# ---------------------------------------------------------------------- PettingZoo names


class ActionCheckWrapper(BaseWrapper):
    """An AEC wrapper that rejects a bad action at once, with a ``ValueError`` naming the
    agent (PettingZoo's ``AssertOutOfBoundsWrapper``, but with the env's error type and
    rules); the ParallelEnv would only see it at the end of the cycle. The rules are the
    ParallelEnv's: a ``MultiDiscrete`` action is 3 integer values in range (integer-valued
    floats too, as ``SwarmSim.check_actions`` takes them); a ``Discrete`` one
    (``flat_actions=True``) an integer in range, never a float such as ``3.0``
    (:func:`kilo_env.wrappers.check_flat_action`). A finished (truncated) agent takes
    ``None``, PettingZoo's dead step; any other action for it is a ValueError."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            if action is not None:
                why = "truncated" if self.truncations[agent] else "terminated"
                raise ValueError(f"{agent} is {why} (its episode is over): step it with None, "
                                 f"which removes it, or call reset(); got the action {action!r}")
            super().step(action)
            return
        space = self.action_space(agent)
        if isinstance(space, spaces.Discrete):
            check_flat_action(agent, action, int(space.n))
        else:
            nvec = space.nvec
            a = np.asarray(action)
            ok = (a.shape == nvec.shape and a.dtype.kind in "iuf" and bool(np.isfinite(a).all())
                  and bool((a == np.round(a)).all()) and bool((a >= 0).all())
                  and bool((a < nvec).all()))
            if not ok:
                raise ValueError(f"invalid action: the action of {agent} must be "
                                 f"{len(nvec)} integers in 0..{(nvec - 1).tolist()}, got "
                                 f"{action!r}")
        super().step(action)


def parallel_env(*, flat_actions: bool = False, **kwargs: Any) -> raw_env | FlatActions:
    """The ParallelEnv; keywords as :class:`raw_env`. ``flat_actions=True``: every agent acts
    with one ``Discrete(96)`` index (:class:`kilo_env.wrappers.FlatActions`)."""
    if not isinstance(flat_actions, bool):
        raise ValueError(f"flat_actions must be True or False, got {flat_actions!r}")
    base = raw_env(**kwargs)
    return FlatActions(base) if flat_actions else base


def env(*, flat_actions: bool = False, **kwargs: Any) -> AECEnv:
    """The AEC form (PettingZoo's ``parallel_to_aec``, an immediate action check and the
    order-enforcing wrapper, as PettingZoo's own environments); keywords as
    :func:`parallel_env`. Read each robot's reward with ``last()`` at its turn (the module
    docstring); for Tianshou use :class:`kilo_env.tianshou_env.KiloTianshouEnv`."""
    aec = parallel_to_aec_wrapper(parallel_env(flat_actions=flat_actions, **kwargs))
    return OrderEnforcingWrapper(ActionCheckWrapper(aec))


REGISTERED: dict[str, dict[str, Any]] = {
    "kilo_env/kilobots-v0": {},
    "kilo_env/kilobots_radial-v0": {"field": "radial"},
    "kilo_env/kilobots_ramp-v0": {"field": "ramp"},
    "kilo_env/kilobots_gaussian-v0": {"field": "gaussian"},
    "kilo_env/kilobots_discrete-v0": {"flat_actions": True},
}
"""The environment ids :func:`register_envs` adds to PettingZoo's registries (``"parallel"``
and ``"aec"``), with their default keywords."""


def register_envs() -> None:
    """Register :data:`REGISTERED` with PettingZoo (``pettingzoo.make("parallel", id)`` /
    ``pettingzoo.make("aec", id)``); ids already registered are left alone. PettingZoo
    before 1.28 has no registry: nothing to do there."""
    import pettingzoo

    if not hasattr(pettingzoo, "register"):
        return
    for env_id, kwargs in REGISTERED.items():
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", env_id, entry_point=f"{__name__}:parallel_env",
                                kwargs=dict(kwargs))
        if env_id not in pettingzoo.aec_registry:
            pettingzoo.register("aec", env_id, entry_point=f"{__name__}:env", kwargs=dict(kwargs))
