"""Train a subsystem's policy: a trainer protocol and its Stable-Baselines3 PPO implementation.

:class:`SB3PPOTrainer` trains one subsystem (Neary et al., ICAPS 2022,
Sec. 6) with PPO on :class:`learning.subtask.SubtaskEnv`, ``n_envs`` copies in a
``DummyVecEnv``: over the environments of an ``env_factory`` (with the policy's
``observe``), or over an :class:`~learning.adapter.EnvAdapter`
(:meth:`SB3PPOTrainer.for_adapter`; continuous actions get SB3's Gaussian
policy). Nothing defaults to a particular environment.
:class:`learning.config.PPOConfig` holds the paper's hyperparameters as its
defaults. Training is resumable in chunks (``train(50_000)`` twice is one
run of 100,000 steps), single-threaded (``torch.set_num_threads(1)``: on a
2-core machine two threads made PPO several times slower) and reproducible:
the same configuration and seed give the same parameters after the same
chunks.

The trained policy is a :class:`learning.estimate.StatePolicy`
(:class:`SB3Policy`): a function of the environment state, so
:func:`learning.estimate.rollout_counts` and
:func:`learning.estimate.exact_values` evaluate it directly. Trainers save to
and load from Stable-Baselines3 zips; the configuration and the subsystem
travel inside the zip.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor, VecNormalize

from hlm.errors import ParameterError
from hlm.model import State
from learning.adapter import EnvAdapter
from learning.config import PPOConfig as PPOConfig  # also importable from here, beside its trainer
from learning.estimate import EnvFactory, StatePolicy, sample_discrete
from learning.subtask import SubtaskEnv
from learning.tasks import SubsystemTask

Observer = Callable[[Any], np.ndarray]
"""Maps a batch of environment states to the batch of the policy's observations."""

_META_KEY = "hlm_trainer"
"""Attribute of the PPO model that carries the configuration and the subsystem into the zip."""


class SB3Policy:
    """A Stable-Baselines3 actor-critic policy as a function of the state.

    With a discrete action space it is a :class:`~learning.estimate.StatePolicy` (action
    probabilities, modes); with a box action space (a Gaussian policy) its deterministic
    version is the mean and its stochastic one the Gaussian, both clipped to the box as
    Stable-Baselines3's ``predict`` does.

    Args:
        net: The policy network.
        observe: The observation of each state, as the network was trained on.
    """

    def __init__(self, net: ActorCriticPolicy, observe: Observer) -> None:
        n = getattr(net.action_space, "n", None)
        self.net = net
        self.observe = observe
        self.discrete = n is not None
        self._n_actions = int(n) if n is not None else 0

    @property
    def n_actions(self) -> int:
        """Number of actions (discrete action spaces; 0 for a box)."""
        return self._n_actions

    def sample_actions(self, states: Sequence[State], rng: np.random.Generator) -> np.ndarray:
        """Actions drawn from the stochastic policy with ``rng`` (:func:`~learning.estimate.sample_discrete`,
        or mean + std x normal)."""
        if self.discrete:
            return sample_discrete(self.action_probs(states), rng)
        dist = self._distribution(states).distribution
        mean = dist.mean.cpu().numpy().astype(np.float64)
        std = dist.stddev.cpu().numpy().astype(np.float64)
        out: np.ndarray = self._clip(mean + std * rng.standard_normal(mean.shape))
        return out

    def _clip(self, actions: np.ndarray) -> np.ndarray:
        space = self.net.action_space
        out: np.ndarray = np.clip(actions, space.low, space.high)  # type: ignore[attr-defined]
        return out

    def _distribution(self, states: Sequence[State]) -> Any:
        self.net.set_training_mode(False)
        obs, _ = self.net.obs_to_tensor(self.observe(states))
        with torch.no_grad():
            return self.net.get_distribution(obs)

    def action_probs(self, states: Sequence[State]) -> np.ndarray:
        """Softmax of the network's logits, in float64 (rows sum to 1 within 1e-15); discrete only."""
        if not self.discrete:
            raise ParameterError("action probabilities exist only for a discrete action space")
        if not len(states):
            return np.zeros((0, self.n_actions))
        logits = self._distribution(states).distribution.logits.cpu().numpy().astype(np.float64)
        z = np.exp(logits - logits.max(axis=1, keepdims=True))
        out: np.ndarray = z / z.sum(axis=1, keepdims=True)
        return out

    def action(self, state: State) -> int:
        """The deterministic action at one state."""
        return int(self.actions([state])[0])

    def actions(self, states: Sequence[State]) -> np.ndarray:
        """The deterministic actions (the mode: what ``predict(deterministic=True)`` returns)."""
        if not self.discrete:
            if not len(states):
                return np.zeros((0, *(self.net.action_space.shape or ())))
            mean = self._distribution(states).mode().cpu().numpy().astype(np.float64)
            return self._clip(mean)
        if not len(states):
            return np.zeros(0, dtype=np.int64)
        out: np.ndarray = self._distribution(states).mode().cpu().numpy().astype(np.int64)
        return out


@dataclass(frozen=True)
class PolicySnapshot:
    """A frozen copy of a trainer's policy.

    Attributes:
        steps: The trainer's ``steps_done`` when the copy was taken.
        policy: The copied policy (unaffected by further training).
    """

    steps: int
    policy: StatePolicy


class Trainer(Protocol):
    """What the ICRL loop needs from a subsystem's trainer."""

    @property
    def steps_done(self) -> int:
        """Environment steps trained so far, over every call of :meth:`train`."""

    @property
    def policy(self) -> StatePolicy:
        """The current policy (a live view: it changes with training)."""

    def train(self, steps: int) -> None:
        """Continue training for at least ``steps`` environment steps."""

    def snapshot(self) -> PolicySnapshot:
        """A frozen copy of the current policy."""

    def restore(self, snapshot: PolicySnapshot) -> None:
        """Make a snapshot's policy current again (``steps_done`` is not rewound)."""

    def save(self, path: str | Path) -> None:
        """Write the trainer to ``path``."""


class BestSnapshot:
    """Keep the best-evaluated snapshot of a trainer (ICRL may use it instead of the last policy).

    Attributes:
        value: The best value offered so far (None before the first offer).
        snapshot: The snapshot taken with it.
    """

    def __init__(self) -> None:
        self.value: float | None = None
        self.snapshot: PolicySnapshot | None = None

    def offer(self, trainer: Trainer, value: float) -> bool:
        """Snapshot ``trainer`` if ``value`` (its current policy's evaluation) beats the best; say whether."""
        if self.value is not None and value <= self.value:
            return False
        self.value = float(value)
        self.snapshot = trainer.snapshot()
        return True


class SB3PPOTrainer:
    """Stable-Baselines3 PPO on one subsystem's :class:`~learning.subtask.SubtaskEnv`.

    Args:
        subsystem: Entry states, exit states and horizon (e.g.
            ``learning.envs.labyrinth.SUBSYSTEMS["c0"]``); training episodes
            last ``config.train_horizon`` steps (None: the horizon).
        config: PPO settings; default the paper's.
        env_factory: Returns a new base environment per vectorised copy (its
            unwrapped environment a :class:`~learning.subtask.StatefulEnv`).
        observe: The observation of each state, for :attr:`policy`; it must be
            the environment's (checked at an entry state).
        adapter: Instead of ``env_factory`` and ``observe``: an
            :class:`~learning.adapter.EnvAdapter`, whose conditions the
            subsystem's task names (:meth:`for_adapter`).

    Raises:
        ParameterError: An invalid subsystem, neither an environment nor an
            adapter, or an observer that disagrees with the environment.
    """

    def __init__(self, subsystem: SubsystemTask, config: PPOConfig | None = None, *,
                 env_factory: EnvFactory | None = None, observe: Observer | None = None,
                 adapter: EnvAdapter | None = None) -> None:
        self._setup(subsystem, config, env_factory, observe, adapter)
        config = self.config
        self._attach(PPO(
            "MlpPolicy", self.vec_env, learning_rate=config.learning_rate,
            n_steps=config.steps_per_update // config.n_envs, batch_size=config.batch_size,
            n_epochs=config.n_epochs, gamma=config.gamma, gae_lambda=config.gae_lambda,
            clip_range=config.clip_range, ent_coef=config.ent_coef, vf_coef=config.vf_coef,
            max_grad_norm=config.max_grad_norm, policy_kwargs={"net_arch": list(config.net_arch)},
            device=config.device, seed=config.seed, verbose=0))

    @classmethod
    def for_adapter(cls, adapter: EnvAdapter, task: SubsystemTask, config: PPOConfig | None = None
                    ) -> SB3PPOTrainer:
        """A trainer of ``task`` on an adapter's environment.

        Episodes are :meth:`learning.subtask.SubtaskEnv.for_adapter`'s.
        """
        return cls(task, config, adapter=adapter)

    def _setup(self, subsystem: SubsystemTask, config: PPOConfig | None, env_factory: EnvFactory | None,
               observe: Observer | None, adapter: EnvAdapter | None = None) -> None:
        """Validate the subsystem and the observer; build the vectorised training environment."""
        torch.set_num_threads(1)
        self.config = config = PPOConfig() if config is None else config
        self.adapter = adapter
        self.tb_log_name = "PPO"  # Stable-Baselines3's TensorBoard run name, where one is logged
        if adapter is not None:
            self.subsystem = subsystem
        else:
            self.subsystem = SubsystemTask(
                name=str(getattr(subsystem, "name", "")),
                entry_states=tuple(_tupled(x) for x in subsystem.entry_states),
                exit_states=tuple(_tupled(x) for x in subsystem.exit_states),
                horizon=int(subsystem.horizon))
        horizon = self.subsystem.horizon if config.train_horizon is None else config.train_horizon
        make_subtask: Callable[[int | None], SubtaskEnv]
        self.observe: Observer
        if adapter is not None:
            if env_factory is not None or observe is not None:
                raise ParameterError("pass an adapter, or env_factory and observe, not both")
            self.env_factory = adapter.make_env
            self.observe = adapter.observe

            def make_subtask(seed: int | None) -> SubtaskEnv:
                return SubtaskEnv.for_adapter(adapter, self.subsystem, horizon, seed=seed)
        else:
            if env_factory is None or observe is None:
                raise ParameterError("SB3PPOTrainer needs an environment: env_factory and observe, or "
                                     "an adapter")
            self.env_factory = env_factory
            self.observe = observe
            entry, exits = self.subsystem.entry_states, self.subsystem.exit_states

            def make_subtask(seed: int | None) -> SubtaskEnv:
                return SubtaskEnv(self.env_factory(), entry, exits, horizon, seed=seed)
        probe = make_subtask(None)  # validates the subsystem
        obs, info = probe.reset(seed=0)
        expected = self.observe([info["entry_state"]])[0]
        if np.shape(obs) != np.shape(expected) or not np.allclose(obs, expected):
            raise ParameterError(f"the observer disagrees with the environment at {info['entry_state']!r}: "
                                 f"observer {expected!r}, environment {obs!r}; pass observe=")

        def make(i: int) -> Callable[[], SubtaskEnv]:
            return lambda: make_subtask(config.seed + i)

        vec: VecEnv = VecMonitor(DummyVecEnv([make(i) for i in range(config.n_envs)]))
        if config.normalize_reward or config.normalize_observation:
            vec = VecNormalize(vec, norm_obs=config.normalize_observation,
                               norm_reward=config.normalize_reward, gamma=config.gamma)
        self.vec_env = vec

    def _attach(self, model: PPO, stats: Mapping[str, Any] | None = None) -> None:
        self.model = model
        if stats is not None and isinstance(self.vec_env, VecNormalize):
            for key, rms in (("reward_stats", self.vec_env.ret_rms), ("obs_stats", self.vec_env.obs_rms)):
                if key in stats and isinstance(rms, RunningMeanStd):
                    _set_stats(rms, stats[key])
        self._write_meta()
        self._policy = SB3Policy(model.policy, self._observer(frozen=False))

    def _observer(self, frozen: bool) -> Observer:
        """The policy's observation of states: the environment's, normalised as in training.

        ``frozen``: with the normalisation's statistics of now (a snapshot's); else a live view.
        """
        vec = self.vec_env
        if not (isinstance(vec, VecNormalize) and vec.norm_obs):
            return self.observe
        rms = vec.obs_rms
        assert isinstance(rms, RunningMeanStd)  # a box observation
        clip, eps = float(vec.clip_obs), float(vec.epsilon)
        if not frozen:
            return lambda states: _normalizer(self.observe, _stats(rms), clip, eps)(states)
        return _normalizer(self.observe, _stats(rms), clip, eps)

    def _write_meta(self) -> None:
        """The configuration, the subsystem and the reward normalisation's statistics, for the zip."""
        task = self.subsystem
        meta: dict[str, Any] = {
            "config": asdict(self.config),
            "subsystem": {"name": task.name, "entry_states": list(task.entry_states),
                          "exit_states": list(task.exit_states), "horizon": task.horizon}}
        vec = self.vec_env
        if isinstance(vec, VecNormalize):
            meta["reward_stats"] = _stats(vec.ret_rms)
            if vec.norm_obs and isinstance(vec.obs_rms, RunningMeanStd):
                meta["obs_stats"] = {**_stats(vec.obs_rms), "clip": float(vec.clip_obs),
                                     "epsilon": float(vec.epsilon)}
        setattr(self.model, _META_KEY, meta)

    @property
    def steps_done(self) -> int:
        """Environment steps trained so far (a multiple of ``config.steps_per_update``)."""
        return int(self.model.num_timesteps)

    @property
    def policy(self) -> SB3Policy:
        """The current policy (a live view of the network being trained)."""
        return self._policy

    @property
    def recent_success_rate(self) -> float | None:
        """Success rate of the last 100 training episodes (training horizon, sampled actions), if any."""
        buffer = self.model.ep_success_buffer
        return float(np.mean(buffer)) if buffer else None

    def train(self, steps: int) -> None:
        """Continue training for ``ceil(steps / steps_per_update)`` updates (at least ``steps`` steps).

        Episodes in progress continue from the previous call.

        Raises:
            ParameterError: ``steps`` is not a positive integer.
        """
        if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
            raise ParameterError(f"steps must be a positive integer, found {steps!r}")
        torch.set_num_threads(1)
        self.model.learn(total_timesteps=int(steps), reset_num_timesteps=False, progress_bar=False,
                         tb_log_name=self.tb_log_name)

    def snapshot(self) -> PolicySnapshot:
        """A deep copy of the current policy network (and its optimizer state)."""
        net = _copy_net(self.model.policy)
        return PolicySnapshot(steps=self.steps_done, policy=SB3Policy(net, self._observer(frozen=True)))

    def restore(self, snapshot: PolicySnapshot) -> None:
        """Load a snapshot's network and optimizer state; ``steps_done`` keeps counting.

        Raises:
            ParameterError: A snapshot of another kind of trainer.
        """
        if not isinstance(snapshot.policy, SB3Policy):
            raise ParameterError(f"SB3PPOTrainer cannot restore a {type(snapshot.policy).__name__} snapshot")
        net = snapshot.policy.net
        self.model.policy.load_state_dict(net.state_dict())
        self.model.policy.optimizer.load_state_dict(net.optimizer.state_dict())

    def save(self, path: str | Path, snapshot: PolicySnapshot | None = None) -> None:
        """Write a Stable-Baselines3 zip with the configuration and the subsystem inside.

        Args:
            path: The file (``.zip`` is appended by Stable-Baselines3 if missing).
            snapshot: Save this snapshot's policy instead of the current one.
        """
        self._write_meta()
        if snapshot is None:
            self.model.save(path)
            return
        current = self.snapshot()
        self.restore(snapshot)
        try:
            self.model.save(path)
        finally:
            self.restore(current)

    @classmethod
    def load(cls, path: str | Path, *, env_factory: EnvFactory | None = None,
             observe: Observer | None = None, adapter: EnvAdapter | None = None,
             task: SubsystemTask | None = None) -> SB3PPOTrainer:
        """A trainer from a zip written by :meth:`save`; training continues from there.

        ``steps_done``, the parameters, the optimizer state and the reward
        normalisation's statistics are restored; the random streams are not,
        so continued training is not identical to an uninterrupted run. The
        environment (``env_factory`` and ``observe``, or ``adapter`` with the
        ``task``, whose conditions the zip does not hold) must be passed again.

        Raises:
            ParameterError: A zip that :meth:`save` did not write.
        """
        torch.set_num_threads(1)
        model = PPO.load(path, device="cpu")
        meta = getattr(model, _META_KEY, None)
        if not isinstance(meta, dict) or "config" not in meta or "subsystem" not in meta:
            raise ParameterError(f"{path}: not a zip written by SB3PPOTrainer.save (no {_META_KEY} record)")
        names = {f.name for f in fields(PPOConfig)}
        config_data = {k: v for k, v in meta["config"].items() if k in names}
        config_data["net_arch"] = tuple(config_data.get("net_arch", (64, 64)))
        config = PPOConfig(**config_data)
        sub = meta["subsystem"]
        subsystem = task if task is not None else SubsystemTask(
            name=sub["name"], entry_states=tuple(_tupled(x) for x in sub["entry_states"]),
            exit_states=tuple(_tupled(x) for x in sub["exit_states"]), horizon=int(sub["horizon"]))
        trainer = cls.__new__(cls)
        trainer._setup(subsystem, config, env_factory, observe, adapter)
        model.set_env(trainer.vec_env)
        trainer._attach(model, meta)
        return trainer

    @staticmethod
    def load_policy(path: str | Path, observe: Observer) -> SB3Policy:
        """The policy saved in a trainer zip (:meth:`save`), as a frozen :class:`SB3Policy`.

        ``observe`` is the environment's observation; the observation normalisation saved with the
        policy (if any) is applied on top of it, frozen.
        """
        torch.set_num_threads(1)
        model = PPO.load(path, device="cpu")
        stats = (getattr(model, _META_KEY, None) or {}).get("obs_stats")
        if stats is not None:
            observe = _normalizer(observe, stats, float(stats["clip"]), float(stats["epsilon"]))
        return SB3Policy(model.policy, observe)


def _stats(rms: RunningMeanStd) -> dict[str, Any]:
    """A running mean and variance as JSON data."""
    return {"mean": np.asarray(rms.mean, dtype=np.float64).tolist(),
            "var": np.asarray(rms.var, dtype=np.float64).tolist(), "count": float(rms.count)}


def _set_stats(rms: RunningMeanStd, stats: Mapping[str, Any]) -> None:
    rms.mean = np.asarray(stats["mean"], dtype=np.float64)
    rms.var = np.asarray(stats["var"], dtype=np.float64)
    rms.count = float(stats["count"])


def _normalizer(observe: Observer, stats: Mapping[str, Any], clip: float, epsilon: float) -> Observer:
    """``observe`` followed by VecNormalize's observation normalisation at fixed statistics."""
    mean = np.asarray(stats["mean"], dtype=np.float64)
    scale = np.sqrt(np.asarray(stats["var"], dtype=np.float64) + epsilon)

    def normalized(states: Any) -> np.ndarray:
        obs = np.asarray(observe(states), dtype=np.float64)
        out: np.ndarray = np.clip((obs - mean) / scale, -clip, clip).astype(np.float32)
        return out

    return normalized


def _copy_net(net: ActorCriticPolicy) -> ActorCriticPolicy:
    """A new policy network with ``net``'s parameters and optimizer state (deepcopy fails after training)."""
    out = type(net)(**net._get_constructor_parameters())
    out.load_state_dict(net.state_dict())
    out.optimizer.load_state_dict(copy.deepcopy(net.optimizer.state_dict()))
    out.to(net.device)
    return out


def _tupled(state: Any) -> State:
    """Lists (from JSON) and arrays become tuples, recursively."""
    if isinstance(state, list | tuple | np.ndarray):
        items = state.tolist() if isinstance(state, np.ndarray) else state
        return cast(State, tuple(_tupled(v) for v in items))
    return cast(State, state)
