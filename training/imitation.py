"""Warm start by imitation: the shared PPO network first learns to act like a scripted
teacher (the paper's controller by default), then PPO improves on it.

Why: from scratch, PPO on random fields learns a typical light level instead of estimating
this field's mean (it takes the cheap route of walking to a memorised level). The paper's
controller already pools samples, agrees with its neighbours and then gathers on the contour
of its own estimate; cloning it puts the network in that basin, where PPO's gradient is about
doing estimation better rather than about discovering it.

Steps (all on the training env of a stage, so the statistics are the ones PPO sees):

1. roll out the teacher in the raw :class:`~kilo_env.vec_env.KiloVecEnv` for ``rounds``
   episodes, recording the policy's view of each observation (clock transform), the
   teacher's actions and the rewards as the training wrapper scales them;
2. set VecNormalize's observation and return statistics from those rollouts;
3. fit the actor by maximum likelihood of the teacher's actions and the critic to the
   teacher's discounted normalised returns (minibatch Adam, ``epochs`` passes);
4. ``dagger_rounds`` times (DAgger, Ross et al. 2011): the student plays ``rounds`` more
   episodes in the same env (acting as it will be deployed, ``sampling``) while the teacher,
   fed the same observations, labels every robot-step; the labels join the data and the
   actor is fit again on all of it (``dagger_epochs`` passes). Cloning alone only sees the
   teacher's states, and a student drifts off them; this teaches it what the teacher would
   do where the student actually goes. The critic keeps its fit to the teacher's returns.

Shapes: ``obs (T, S, D)`` float32, ``actions (T, S, 3)`` int64, ``rewards (T, S)`` for ``T``
control steps of ``S`` env slots.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DAGGER_STREAM", "ImitationResult", "Rollouts", "clone", "collect", "student_actor",
           "warm_start"]

DAGGER_STREAM = 0xDA66E
"""Seed stream of the DAgger rounds' episodes and the student's sampling."""


@dataclass
class Rollouts:
    """Teacher rollouts in the policy's view (see the module docstring for shapes)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray


@dataclass
class ImitationResult:
    """What a warm start did: samples, final action accuracy and losses per epoch."""

    samples: int
    accuracy: list[float]
    policy_loss: list[float]
    value_loss: list[float]

    def to_dict(self) -> dict[str, Any]:
        return {"samples": self.samples, "accuracy": self.accuracy,
                "policy_loss": self.policy_loss, "value_loss": self.value_loss}


def _teacher(name: str, base: Any, kwargs: dict[str, Any] | None = None) -> Any:
    from kilo_env.baselines import make_policy

    env_like = _EnvView(base)
    return make_policy(name, env=env_like, **(kwargs or {}))


class _EnvView:
    """What ``make_policy`` reads of an env (layout, config, horizon), for a VecEnv."""

    def __init__(self, base: Any):
        self.layout = base.layout
        self.config = base.config
        self.horizon_s = base.horizon_s


def _check_stop(should_stop: Callable[[], bool] | None) -> None:
    if should_stop is not None and should_stop():
        raise KeyboardInterrupt


def collect(env: Any, teacher: str = "paper", rounds: int = 1, seed: int = 0,
            should_stop: Callable[[], bool] | None = None,
            student: Callable[[np.ndarray], np.ndarray] | None = None,
            teacher_kwargs: dict[str, Any] | None = None) -> Rollouts:
    """Play ``rounds`` whole episodes of every swarm of ``env`` (a training env from
    :func:`kilo_env.training.envs.make_stage_env`) with the scripted ``teacher`` labelling
    every robot-step from its raw observation. ``student`` (DAgger): a function of the
    policy's view ``(S, D)`` that returns the actions ``(S, 3)`` that drive the env instead
    of the teacher's (the recorded actions stay the teacher's). ``teacher_kwargs``: the
    teacher's keywords (``{"variant": "text"}``). ``should_stop``: polled every
    step; KeyboardInterrupt once it returns True (a Ctrl-C of the training run)."""
    from kilo_env.training.envs import PolicyView

    view = env.venv.venv if not isinstance(env.venv, PolicyView) else env.venv
    if not isinstance(view, PolicyView):
        raise ValueError("collect() needs a training env from make_stage_env")
    base = view.base
    policy = _teacher(teacher, base, teacher_kwargs)
    steps = base.max_cycles
    s = base.num_envs
    obs_all = np.empty((rounds * steps, s, base.layout.size), dtype=np.float32)
    act_all = np.empty((rounds * steps, s, 3), dtype=np.int64)
    rew_all = np.empty((rounds * steps, s), dtype=np.float32)
    done_all = np.empty((rounds * steps, s), dtype=bool)
    base.seed(seed)
    raw = base.reset()
    t = 0
    for r in range(rounds):
        policy.reset(int(np.random.SeedSequence([seed, r]).generate_state(1)[0]), s)
        for _ in range(steps):
            _check_stop(should_stop)
            actions = policy.act(raw)
            obs_all[t] = view._view(raw)
            act_all[t] = actions
            if student is not None:
                actions = student(obs_all[t])
            raw, rewards, dones, _ = base.step(actions)
            rew_all[t] = view.scale_rewards(rewards)
            done_all[t] = dones
            t += 1
        if not done_all[t - 1].all():
            raise RuntimeError("the swarms of a training env must end their episodes together")
    return Rollouts(obs_all, act_all, rew_all, done_all)


def _discounted(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    out = np.zeros_like(rewards, dtype=np.float64)
    acc = np.zeros(rewards.shape[1])
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc * (~dones[t])
        out[t] = acc
    return out


def clone(model: Any, env: Any, data: Rollouts, epochs: int = 4, batch_size: int = 8192,
          learning_rate: float = 1e-3, seed: int = 0, progress: bool = False,
          should_stop: Callable[[], bool] | None = None,
          fit_statistics: bool = True, fit_critic: bool = True) -> ImitationResult:
    """Fit ``model``'s actor to ``data``'s actions and its critic to the returns; set
    ``env``'s (VecNormalize) statistics from ``data`` first. ``fit_statistics`` /
    ``fit_critic`` False (a DAgger re-fit): keep the statistics and the critic as they are
    (only the actor's loss is minimised). ``should_stop``: polled every minibatch (see
    :func:`collect`)."""
    import torch

    obs = data.obs.reshape(-1, data.obs.shape[-1])
    actions = data.actions.reshape(-1, 3)
    if env.norm_obs:
        if fit_statistics:
            env.obs_rms.update(obs)
        obs = env.normalize_obs(obs)
    returns = _discounted(data.rewards, data.dones, model.gamma)
    if env.norm_reward:
        if fit_statistics:
            env.ret_rms.update(returns.reshape(-1))
        returns = returns / np.sqrt(env.ret_rms.var + env.epsilon)
    returns = returns.reshape(-1).astype(np.float32)
    policy = model.policy
    policy.set_training_mode(True)
    optim = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    rng = np.random.default_rng(seed)
    n = len(obs)
    obs_t = torch.as_tensor(obs, dtype=torch.float32)
    act_t = torch.as_tensor(actions)
    ret_t = torch.as_tensor(returns)
    accuracy, pol_losses, val_losses = [], [], []
    bar = _bar(epochs * ((n + batch_size - 1) // batch_size), progress)
    for _ in range(epochs):
        order = rng.permutation(n)
        tot_p = tot_v = 0.0
        for lo in range(0, n, batch_size):
            _check_stop(should_stop)
            idx = torch.as_tensor(order[lo:lo + batch_size])
            values, log_prob, _ = policy.evaluate_actions(obs_t[idx], act_t[idx])
            p_loss = -log_prob.mean()
            v_loss = torch.nn.functional.mse_loss(values.flatten(), ret_t[idx])
            loss = p_loss + model.vf_coef * v_loss if fit_critic else p_loss
            optim.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
            optim.step()
            tot_p += float(p_loss.detach()) * len(idx)
            tot_v += float(v_loss.detach()) * len(idx)
            if bar is not None:
                bar.update(1)
        pol_losses.append(tot_p / n)
        val_losses.append(tot_v / n)
        accuracy.append(_accuracy(policy, obs_t, act_t, rng))
    if bar is not None:
        bar.close()
    policy.set_training_mode(False)
    return ImitationResult(int(n), accuracy, pol_losses, val_losses)


def _accuracy(policy: Any, obs_t: Any, act_t: Any, rng: np.random.Generator,
              sample: int = 50_000) -> float:
    """Share of (a sample of) the robot-steps where the most likely action equals the
    teacher's in every component."""
    import torch

    idx = torch.as_tensor(rng.choice(len(obs_t), size=min(sample, len(obs_t)), replace=False))
    with torch.no_grad():
        pred = policy._predict(obs_t[idx], deterministic=True)
    return float((pred.reshape(-1, 3) == act_t[idx]).all(dim=1).float().mean())


def _bar(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="imitation", unit="batch", leave=False)


def student_actor(model: Any, env: Any, sampling: str = "motion",
                  seed: int = 0) -> Callable[[np.ndarray], np.ndarray]:
    """``model``'s actions from the policy's view ``(S, D)`` (normalised with ``env``'s
    statistics) as a deployed policy acts (``sampling``: ``"none"``, ``"motion"`` or
    ``"all"``, see :class:`kilo_env.training.policy.PPOPolicy`), sampled from a torch
    generator seeded with ``seed``."""
    import torch

    from kilo_env.training.policy import policy_actions

    generator = torch.Generator()
    generator.manual_seed(int(seed))

    def act(view: np.ndarray) -> np.ndarray:
        obs = env.normalize_obs(view) if env.norm_obs else view
        return policy_actions(model.policy, torch.as_tensor(obs, dtype=torch.float32),
                              sampling, generator)

    return act


def _concat(a: Rollouts, b: Rollouts) -> Rollouts:
    return Rollouts(*(np.concatenate([x, y]) for x, y in
                      ((a.obs, b.obs), (a.actions, b.actions), (a.rewards, b.rewards),
                       (a.dones, b.dones))))


def warm_start(model: Any, env: Any, teacher: str = "paper", rounds: int = 2, epochs: int = 6,
               learning_rate: float = 1e-3, seed: int = 0, progress: bool = False,
               should_stop: Callable[[], bool] | None = None, dagger_rounds: int = 0,
               dagger_epochs: int = 3, sampling: str = "motion",
               teacher_kwargs: dict[str, Any] | None = None) -> ImitationResult:
    """:func:`collect` then :func:`clone`, then ``dagger_rounds`` rounds of DAgger (the
    module docstring, step 4): the whole warm start of a fresh run. The result's lists hold
    one entry per epoch of every fit, in order."""
    data = collect(env, teacher, rounds, seed, should_stop=should_stop,
                   teacher_kwargs=teacher_kwargs)
    result = clone(model, env, data, epochs=epochs, batch_size=model.batch_size,
                   learning_rate=learning_rate, seed=seed, progress=progress,
                   should_stop=should_stop)
    for k in range(1, dagger_rounds + 1):
        stream = int(np.random.SeedSequence([seed, DAGGER_STREAM, k]).generate_state(1)[0])
        actor = student_actor(model, env, sampling, stream)
        more = collect(env, teacher, rounds, stream, should_stop=should_stop, student=actor,
                       teacher_kwargs=teacher_kwargs)
        data = _concat(data, more)
        again = clone(model, env, data, epochs=dagger_epochs, batch_size=model.batch_size,
                      learning_rate=learning_rate, seed=stream, progress=progress,
                      should_stop=should_stop, fit_statistics=False, fit_critic=False)
        result = ImitationResult(again.samples, result.accuracy + again.accuracy,
                                 result.policy_loss + again.policy_loss,
                                 result.value_loss + again.value_loss)
    return result
