"""BenchMARL tasks for kilo_env: :class:`KiloTask`, run by BenchMARL's own ``Experiment``.

Every task builds a batched :class:`kilo_env.torchrl_env.KiloTorchRLEnv` (BenchMARL's
``num_envs`` is its ``n_swarms``), never the ``PettingZooWrapper``: one ``Task.step`` for all
swarms. The robots are one agent group, ``"kilobot"``; actions are the flat
``Categorical(4 * 6 * S)`` index (``flat_actions=True``, ``kilo_env.wrappers.FlatActions``),
since BenchMARL's discrete algorithms (MAPPO, IPPO, QMIX, ...) take one ``Categorical`` per
agent and none takes the ``MultiCategorical`` default. So every task here is the discrete-action
variant (``kilo_env/kilobots_discrete-v0``) of its field; continuous actions are not supported.

Tasks and their default configs (:data:`DEFAULT_CONFIGS`; the PettingZoo id of the same env):

- ``KILOBOTS``: ``{}``, the default field (``kilo_env/kilobots_discrete-v0``)
- ``KILOBOTS_RANDOM``: ``{"field": "random"}``, a new field of the training distribution for
  every swarm at every reset
- ``KILOBOTS_RADIAL``, ``KILOBOTS_RAMP``, ``KILOBOTS_GAUSSIAN``: ``{"field": NAME}``
  (``kilobots_NAME-v0`` with flat actions)

``KiloTask.X.get_task(config=...)`` updates the default config with ``config``: any keywords
of the ParallelEnv (``n_robots``, ``max_cycles``, ``field``, ``reward``, ...), checked when the
task is made and again when BenchMARL makes its envs (a bad one raises ``ValueError`` naming it);
``n_swarms``, ``flat_actions``, ``return_state``, ``render_mode`` and ``config`` are set by the
task. The global ``"state"`` ``[6 N]`` is the state spec (for MAPPO's centralised critic); the
infos (``z_gt``, ``reward_swarm``, ``term_<name>``) are the info spec.

>>> from benchmarl.algorithms import MappoConfig  # doctest: +SKIP
>>> from benchmarl.experiment import Experiment, ExperimentConfig  # doctest: +SKIP
>>> from benchmarl.models import MlpConfig  # doctest: +SKIP
>>> task = KiloTask.KILOBOTS.get_task(config={"n_robots": 10, "max_cycles": 200})
>>> Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),  # doctest: +SKIP
...            model_config=MlpConfig.get_from_yaml(), seed=0,
...            config=ExperimentConfig.get_from_yaml()).run()

BenchMARL pins ``torchrl<0.12`` (1.5.2) and needs ``torchvision``: install it with this repo's
``constraints-cpu.txt`` to keep a CPU torch (README, "Install").
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

try:
    from benchmarl.environments.common import Task, TaskClass
    from torchrl.data import Composite
    from torchrl.envs import EnvBase
except ImportError as err:  # an optional extra
    raise ImportError(
        "kilo_env.benchmarl_tasks needs BenchMARL, an optional extra: pip install "
        "'kilo_env[benchmarl]' -c constraints-cpu.txt (CPU torch: --index-url "
        "https://download.pytorch.org/whl/cpu)"
    ) from err

from kilo_env.env_config import EnvConfig, resolve_env_config
from kilo_env.torchrl_env import GROUP, KiloTorchRLEnv

__all__ = ["DEFAULT_CONFIGS", "KiloTask", "KiloTaskClass"]

DEFAULT_CONFIGS: dict[str, dict[str, Any]] = {
    "KILOBOTS": {},
    "KILOBOTS_RANDOM": {"field": "random"},
    "KILOBOTS_RADIAL": {"field": "radial"},
    "KILOBOTS_RAMP": {"field": "ramp"},
    "KILOBOTS_GAUSSIAN": {"field": "gaussian"},
}
"""Each task's default config (``KiloTask.X.get_task()`` / ``get_from_yaml()``)."""

SET_BY_TASK = ("n_swarms", "flat_actions", "return_state", "render_mode", "config")
"""Keywords of KiloTorchRLEnv the task sets itself; a config naming one is refused."""


class KiloTaskClass(TaskClass):
    """A kilo_env task for BenchMARL: ``get_env_fun`` makes a :class:`KiloTorchRLEnv`."""

    def __init__(self, name: str, config: dict[str, Any] | None):
        super().__init__(name, dict(config or {}))
        self.env_config  # noqa: B018 - check the config now, not at the first env

    @property
    def env_config(self) -> EnvConfig:
        """The EnvConfig of :attr:`config` now (``task.config`` may be edited after making the
        task); ValueError naming a bad keyword."""
        taken = sorted(k for k in self.config if k in SET_BY_TASK)
        if taken:
            raise ValueError(f"kilo task config: {taken[0]!r} is set by the task (num_envs is "
                             "n_swarms, actions are always flat), remove it")
        return resolve_env_config(None, dict(self.config))

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        if continuous_actions:
            raise ValueError("kilo tasks have discrete actions only (continuous_actions=True)")
        if str(device) != "cpu":
            raise ValueError(f"kilo tasks simulate on the CPU: set sampling_device='cpu' (got "
                             f"{device!r}; train_device may be any)")
        self.env_config  # noqa: B018 - a bad edit of task.config fails here, not in a worker
        config = copy.deepcopy(self.config)

        def make() -> KiloTorchRLEnv:
            env = KiloTorchRLEnv(n_swarms=num_envs, flat_actions=True, **config)
            if seed is not None:
                env.set_seed(seed)
            return env

        return make

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False  # KiloTorchRLEnv.task.frame(b) draws one swarm; BenchMARL's video needs more

    def max_steps(self, env: EnvBase) -> int:
        return self.env_config.max_cycles

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"{GROUP}_{i}" for i in range(self.env_config.swarm.n_robots)]}

    def _observation_entries(self, env: EnvBase, keep: str) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        group = spec[GROUP]
        for key in list(group.keys()):
            if key != keep:
                del group[key]
        if "state" in spec.keys():
            del spec["state"]
        return spec

    def observation_spec(self, env: EnvBase) -> Composite:
        return self._observation_entries(env, "observation")

    def info_spec(self, env: EnvBase) -> Composite | None:
        return self._observation_entries(env, "info")

    def state_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched
        return Composite({"state": spec["state"].clone()}) if "state" in spec.keys() else None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "kilo"


class KiloTask(Task):
    """The kilo_env tasks (BenchMARL's ``Task`` enum; see the module docstring)."""

    KILOBOTS = None
    KILOBOTS_RANDOM = None
    KILOBOTS_RADIAL = None
    KILOBOTS_RAMP = None
    KILOBOTS_GAUSSIAN = None

    @staticmethod
    def associated_class() -> type[KiloTaskClass]:
        return KiloTaskClass

    def get_task(self, config: dict[str, Any] | None = None) -> KiloTaskClass:
        """The task with :data:`DEFAULT_CONFIGS` of this task updated by ``config`` (so
        ``KILOBOTS_RANDOM.get_task(config={"n_robots": 10})`` keeps ``field="random"``)."""
        return KiloTaskClass(self.name, {**copy.deepcopy(DEFAULT_CONFIGS[self.name]),
                                         **dict(config or {})})

    def get_from_yaml(self, path: str | None = None) -> KiloTaskClass:
        """The task with its default config (:data:`DEFAULT_CONFIGS`), updated by the yaml
        file ``path`` if given (a mapping of ParallelEnv keywords)."""
        if path is None:
            return self.get_task()
        import yaml  # BenchMARL's hydra brings PyYAML

        with open(path) as f:
            config = yaml.safe_load(f) or {}
        if not isinstance(config, dict):
            raise ValueError(f"{path}: a kilo task yaml must be a mapping of ParallelEnv "
                             f"keywords, got {type(config).__name__}")
        return self.get_task(config=config)
