"""A native batched TorchRL environment: ``B`` Kilobot swarms of ``N`` robots in one TensorDict.

:class:`KiloTorchRLEnv` is a :class:`torchrl.envs.EnvBase` over one
:class:`kilo_env.task.Task` of ``n_swarms`` swarms, as :class:`kilo_env.vec_env.KiloVecEnv` is
for SB3. Its batch size is ``[B]``; the robots form one agent group, ``"kilobot"``, whose
entries are ``[B, N, ...]`` (the layout of TorchRL's ``PettingZooWrapper`` and VMAS). Every
swarm advances in one ``Task.step`` call: no per-robot Python loop, no per-agent dicts.

============ ==================================================================================
Observation  ``("kilobot", "observation")`` float32 ``[B, N, D]``: the ParallelEnv's
             observation of every robot (``kilo_env.observation``), bit for bit
Action       ``("kilobot", "action")`` int64 ``[B, N, 3]``, a ``MultiCategorical([4, 6, S])``
             spec (motion, update, signal), as ``PettingZooWrapper(categorical_actions=True)``
             gives the ParallelEnv's ``MultiDiscrete``; ``flat_actions=True``: int64 ``[B, N]``,
             ``Categorical(4 * 6 * S)``, the index of ``kilo_env.wrappers.FlatActions``
Reward       ``("kilobot", "reward")`` float32 ``[B, N, 1]``: the ParallelEnv's and KiloVecEnv's
             (``reward="shared"`` the swarm's value for every robot, ``"local"`` each its share)
Start state  the ParallelEnv's (hexagonal patch near the origin, random rotation, jitter and
             headings); ``reset()`` starts every swarm, ``reset(td)`` with ``"_reset"`` ``[B, 1]``
             (or ``("kilobot", "_reset")`` ``[B, N, 1]``, whole swarms only) the masked swarms
             only (``SwarmSim.reset(swarms=...)``; the others keep their state). TorchRL takes
             the other swarms' entries from the tensordict passed in (absent ones become 0):
             pass the current one, as rollouts and collectors do
Episode end  no termination; truncation after ``max_cycles`` control steps: ``truncated`` =
             ``done`` = True and ``terminated`` = False, at the root ``[B, 1]`` and per robot
             ``("kilobot", ...)`` ``[B, N, 1]``. No auto-reset: TorchRL's rollouts and
             collectors reset the done swarms through ``"_reset"`` (``step_and_maybe_reset``)
State        ``"state"`` float32 ``[B, 6 N]`` (``return_state=True``, the default): the
             ParallelEnv's ``state()`` of every swarm (``Task.states``)
Infos        ``("kilobot", "info", key)`` float32 ``[B, N, 1]`` for every key of
             ``kilo_env.env.INFO_KEYS`` (``z_gt``, ``reward_swarm``, ``term_<name>``). They are
             per-swarm values, repeated for every robot of the swarm; the reward keys are 0 at
             reset. (``PettingZooWrapper`` gives the same values as ``[N]`` per step.)
============ ==================================================================================

Not carried: KiloVecEnv's end-of-episode ``episode_metrics`` (in a loop of ``step`` and
``reset``, ``env.task.episode_info(b)`` between the two gives them) and rendering
(``env.task.frame(b)`` is an image of swarm ``b``).

Seeding: ``env.set_seed(seed)`` seeds the numpy generators of the simulation at the next
reset (full or partial), then is forgotten, as KiloVecEnv's ``seed``; the same seed and
actions give the same trajectory bit for bit. Nothing draws from torch's generator.

Bad input raises ``ValueError`` naming it (``n_swarms``, any config keyword, an action of the
wrong shape, dtype or range, a malformed ``"_reset"``); ``step`` before ``reset``, a partial
``"_step"`` (every swarm steps together) and use after ``close()`` raise ``RuntimeError``. The
simulation runs on the CPU in numpy, so the env's device is ``cpu``. torchrl is an optional
extra: without it, importing this module raises an ``ImportError`` naming
``pip install 'kilo_env[torchrl]'``.

>>> env = KiloTorchRLEnv(n_swarms=4, n_robots=10, max_cycles=200)
>>> env.set_seed(0)  # doctest: +SKIP
>>> rollout = env.rollout(5)  # doctest: +SKIP
>>> rollout["next", "kilobot", "reward"].shape  # doctest: +SKIP
torch.Size([4, 5, 10, 1])
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, MultiCategorical, Unbounded
    from torchrl.envs import EnvBase
except ImportError as err:  # an optional extra
    raise ImportError(
        "kilo_env.torchrl_env.KiloTorchRLEnv needs torchrl, an optional extra: "
        "pip install 'kilo_env[torchrl]' (a CPU torch first: pip install torch --index-url "
        "https://download.pytorch.org/whl/cpu)"
    ) from err

from kilo_env.checks import is_int
from kilo_env.env import AGENT_PREFIX, INFO_KEYS
from kilo_env.env_config import EnvConfig, resolve_env_config
from kilo_env.task import Task
from kilo_env.wrappers import action_table

__all__ = ["GROUP", "KiloTorchRLEnv"]

GROUP = AGENT_PREFIX.rstrip("_")
"""The agent group's key, ``"kilobot"`` (``PettingZooWrapper``'s group for the ParallelEnv)."""


class KiloTorchRLEnv(EnvBase):
    """``n_swarms`` Kilobot swarms as one batched TorchRL env (see the module docstring).

    Keywords: ``n_swarms`` (default 1), ``flat_actions`` (one ``Categorical`` index per robot
    instead of 3 components), ``return_state`` (the ``"state"`` entry) and the ParallelEnv's
    keywords (any field of :class:`~kilo_env.env_config.EnvConfig` or
    :class:`~kilo_env.config.SwarmConfig`), or ``config=`` an EnvConfig.
    """

    def __init__(self, n_swarms: int = 1, config: EnvConfig | None = None, *,
                 flat_actions: bool = False, return_state: bool = True, **kwargs: Any):
        if isinstance(n_swarms, bool) or not is_int(n_swarms) or n_swarms < 1:
            raise ValueError(f"n_swarms must be an integer >= 1, got {n_swarms!r}")
        for name, value in (("flat_actions", flat_actions), ("return_state", return_state)):
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be True or False, got {value!r}")
        config = resolve_env_config(config, kwargs)
        if config.render_mode not in (None, "rgb_array"):
            raise ValueError("KiloTorchRLEnv renders only 'rgb_array' (env.task.frame(b)), got "
                             f"{config.render_mode!r}")
        b = int(n_swarms)
        super().__init__(device="cpu", batch_size=torch.Size([b]))
        self.config = config
        self.task = Task(config, n_swarms=b)
        self.n_swarms = b
        self.n_robots = self.task.n_robots
        self.max_cycles = self.task.max_cycles
        self.flat_actions = flat_actions
        self.return_state = return_state
        self.nvec = np.array(self.task.action_space.nvec, dtype=np.int64)
        self._table = action_table(self.nvec) if flat_actions else None
        self._info = np.zeros((b, len(INFO_KEYS)))
        """The infos of every swarm now, ``(B, len(INFO_KEYS))`` (``INFO_KEYS`` order)."""
        self._seed: int | None = None
        self._has_reset = False
        self._make_specs()
        self.is_closed = False

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        b, n, d = self.n_swarms, self.n_robots, self.task.layout.size
        agents = (b, n)
        space = self.task.observation_space

        def bounded(low: np.ndarray, high: np.ndarray, shape: tuple[int, ...]) -> Bounded:
            return Bounded(low=torch.from_numpy(np.broadcast_to(low, shape).copy()),
                           high=torch.from_numpy(np.broadcast_to(high, shape).copy()),
                           shape=shape, dtype=torch.float32, device=self.device)

        info = Composite({k: Unbounded(shape=(*agents, 1), dtype=torch.float32)
                          for k in INFO_KEYS}, shape=agents)
        group_obs = Composite(observation=bounded(space.low, space.high, (*agents, d)),
                              info=info, shape=agents)
        obs = Composite({GROUP: group_obs}, shape=(b,))
        if self.return_state:
            st = self.task.state_space()
            obs["state"] = bounded(st.low, st.high, (b, st.shape[0]))
        self.full_observation_spec = obs
        if self.flat_actions:
            action = Categorical(n=len(self._table), shape=agents, dtype=torch.int64)
        else:
            action = MultiCategorical(nvec=torch.from_numpy(self.nvec), shape=(*agents, 3),
                                      dtype=torch.int64)
        self.full_action_spec = Composite({GROUP: Composite(action=action, shape=agents)},
                                          shape=(b,))
        reward = Unbounded(shape=(*agents, 1), dtype=torch.float32)
        self.full_reward_spec = Composite({GROUP: Composite(reward=reward, shape=agents)},
                                          shape=(b,))

        def flags(shape: tuple[int, ...]) -> dict[str, Categorical]:
            return {k: Categorical(n=2, shape=shape, dtype=torch.bool)
                    for k in ("done", "terminated", "truncated")}

        self.full_done_spec = Composite(
            {**flags((b, 1)), GROUP: Composite(flags((*agents, 1)), shape=agents)}, shape=(b,))

    # ------------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        """Seed the next reset (the swarms share one generator, seeded with ``seed``)."""
        if seed is not None and (isinstance(seed, bool) or not is_int(seed) or seed < 0):
            raise ValueError(f"seed must be an integer >= 0 or None, got {seed!r}")
        self._seed = None if seed is None else int(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        self._check_open("reset()")
        mask = self._reset_mask(tensordict)
        if mask is not None and not self._has_reset:
            raise RuntimeError("the first reset starts every swarm: call reset() without "
                               "'_reset' first")
        if mask is None or mask.any():
            swarms = None if mask is None or mask.all() else mask
            seed, self._seed = self._seed, None
            obs = self.task.reset(seed=seed, swarms=swarms)
            which = slice(None) if swarms is None else swarms
            self._info[which] = 0.0
            self._info[which, 0] = self.task.ground_truth()[which]
        else:
            obs = self.task.observations()
        self._has_reset = True
        return self._output(obs, self.task.sim.steps >= self.max_cycles)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._check_open("step()")
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        partial = tensordict.get("_step", None)
        if partial is not None and not bool(partial.all()):
            raise RuntimeError("KiloTorchRLEnv steps every swarm together: a partial '_step' "
                               "mask is not supported")
        action = tensordict.get((GROUP, "action"), None)
        if action is None:
            raise ValueError(f"the input tensordict has no {(GROUP, 'action')!r} entry")
        res = self.task.step(self._actions(action), validated=True)
        info = self._info
        info[:, 0] = res.z_gt  # INFO_KEYS order: z_gt, reward_swarm, term_<name>...
        info[:, 1] = res.swarm_reward
        info[:, 2:] = res.terms
        return self._output(res.observations, res.truncated, res.rewards)

    def _actions(self, action: Any) -> np.ndarray:
        """The ``(B, N, 3)`` int64 actions of ``action`` (a tensor), or ValueError."""
        a = action.detach().cpu().numpy() if isinstance(action, torch.Tensor) else action
        a = np.asarray(a)
        key = (GROUP, "action")
        b, n = self.n_swarms, self.n_robots
        if self._table is not None:
            m = len(self._table)
            if a.shape != (b, n):
                raise ValueError(f"{key!r} must have shape {(b, n)} (one Categorical({m}) "
                                 f"index per robot), got {tuple(a.shape)}")
            if a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"{key!r} must be integers, got dtype {a.dtype}")
            if a.size and (a.min() < 0 or a.max() >= m):
                raise ValueError(f"{key!r} must be in 0..{m - 1}, got values "
                                 f"{int(a.min())}..{int(a.max())}")
            return self._table[a]
        if a.shape != (b, n, 3):
            raise ValueError(f"{key!r} must have shape {(b, n, 3)} (motion, update, signal "
                             f"per robot), got {tuple(a.shape)}")
        try:
            return self.task.check_actions(a)
        except ValueError as err:
            raise ValueError(f"{key!r}: {err}") from None

    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The swarms ``tensordict``'s ``"_reset"`` entries select, ``(B,)`` bool; None when
        there is none (reset every swarm)."""
        if tensordict is None:
            return None
        root = tensordict.get("_reset", None)
        group = tensordict.get((GROUP, "_reset"), None)
        if root is None and group is None:
            return None
        b, n = self.n_swarms, self.n_robots
        mask = np.zeros(b, dtype=bool)
        for key, value, shapes in (("_reset", root, ((b,), (b, 1))),
                                   ((GROUP, "_reset"), group, ((b, n), (b, n, 1)))):
            if value is None:
                continue
            if value.dtype != torch.bool or tuple(value.shape) not in shapes:
                raise ValueError(f"{key!r} must be a bool tensor of shape {shapes[-1]}, got "
                                 f"{value.dtype} {tuple(value.shape)}")
            flags = value.detach().cpu().numpy().reshape(b, -1)
            some, every = flags.any(axis=1), flags.all(axis=1)
            if (some != every).any():
                raise ValueError(f"{key!r} resets whole swarms: it must be all True or all "
                                 f"False within a swarm, got a mixed swarm "
                                 f"{int(np.flatnonzero(some != every)[0])}")
            mask |= some
        return mask

    def _output(self, obs: np.ndarray, truncated: np.ndarray,
                rewards: np.ndarray | None = None) -> TensorDictBase:
        """The TensorDict of every swarm now (observations ``(B, N, D)``, truncation ``(B,)``,
        rewards ``(B, N)`` after a step)."""
        b, n = self.n_swarms, self.n_robots
        agents = (b, n)
        trunc = torch.from_numpy(np.asarray(truncated, dtype=bool))
        per_key = np.broadcast_to(self._info.T.astype(np.float32)[:, :, None, None],
                                  (len(INFO_KEYS), b, n, 1))
        info = TensorDict(dict(zip(INFO_KEYS, torch.from_numpy(per_key.copy()).unbind(0),
                                   strict=True)), batch_size=agents)
        per_robot = trunc.view(b, 1, 1).expand(b, n, 1)
        group: dict[str, Any] = {
            "observation": torch.from_numpy(obs),
            "info": info,
            "done": per_robot.clone(),
            "truncated": per_robot.clone(),
            "terminated": torch.zeros((b, n, 1), dtype=torch.bool),
        }
        if rewards is not None:
            group["reward"] = torch.from_numpy(rewards.astype(np.float32)).unsqueeze(-1)
        out: dict[str, Any] = {
            GROUP: TensorDict(group, batch_size=agents),
            "done": trunc.view(b, 1).clone(),
            "truncated": trunc.view(b, 1).clone(),
            "terminated": torch.zeros((b, 1), dtype=torch.bool),
        }
        if self.return_state:
            out["state"] = torch.from_numpy(self.task.states())
        return TensorDict(out, batch_size=(b,))

    # ------------------------------------------------------------------ the rest
    def close(self, *, raise_if_closed: bool = True) -> None:
        """Release the renderer; afterwards reset and step raise (make a new env)."""
        self.task.close()
        super().close(raise_if_closed=raise_if_closed)

    def _check_open(self, what: str) -> None:
        if self.is_closed:
            raise RuntimeError(f"{what} after close(): this KiloTorchRLEnv is closed; make a "
                               "new one")

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(n_swarms={self.n_swarms}, n_robots={self.n_robots}, "
                f"max_cycles={self.max_cycles}, flat_actions={self.flat_actions})")
