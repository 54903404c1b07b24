"""Train a subsystem's policy: a trainer protocol and its Stable-Baselines3 PPO implementation.

:class:`SB3PPOTrainer` trains one subsystem (Neary et al., ICAPS 2022,
Sec. 6) with PPO on :class:`learning.subtask.SubtaskEnv` over the labyrinth's
table environment (or any ``env_factory``), ``n_envs`` copies in a
``DummyVecEnv``. :class:`learning.config.PPOConfig` holds the paper's hyperparameters as its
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
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from hlm.errors import ParameterError
from hlm.model import State
from learning.config import PPOConfig as PPOConfig  # also importable from here, beside its trainer
from learning.envs.labyrinth import FastLabyrinthEnv, observation_table, state_index
from learning.estimate import EnvFactory, StatePolicy
from learning.subtask import SubtaskEnv
from learning.tasks import SubsystemTask

Observer = Callable[[Sequence[State]], np.ndarray]
"""Maps a batch of environment states to the batch of the policy's observations."""

_META_KEY = "hlm_trainer"
"""Attribute of the PPO model that carries the configuration and the subsystem into the zip."""


def labyrinth_observer(observation: str) -> Observer:
    """The labyrinth's observation of each (x, y, dir) state in one encoding (no state validation)."""
    _, table = observation_table(observation)

    def observe(states: Sequence[State]) -> np.ndarray:
        out: np.ndarray = table[[state_index(s) for s in states]]  # type: ignore[arg-type]
        return out

    return observe


class SB3Policy:
    """A Stable-Baselines3 actor-critic policy as a :class:`~learning.estimate.StatePolicy`.

    Args:
        net: The policy network (a discrete action space).
        observe: The observation of each state, as the network was trained on.
    """

    def __init__(self, net: ActorCriticPolicy, observe: Observer) -> None:
        n = getattr(net.action_space, "n", None)
        if n is None:
            raise ParameterError(f"SB3Policy needs a discrete action space, found {net.action_space}")
        self.net = net
        self.observe = observe
        self._n_actions = int(n)

    @property
    def n_actions(self) -> int:
        """Number of actions."""
        return self._n_actions

    def _distribution(self, states: Sequence[State]) -> Any:
        self.net.set_training_mode(False)
        obs, _ = self.net.obs_to_tensor(self.observe(states))
        with torch.no_grad():
            return self.net.get_distribution(obs)

    def action_probs(self, states: Sequence[State]) -> np.ndarray:
        """Softmax of the network's logits, in float64 (rows sum to 1 within 1e-15)."""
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
        env_factory: Returns a new base environment per vectorised copy;
            default ``FastLabyrinthEnv(observation=config.observation)``.
        observe: The observation of each state, for :attr:`policy`; default
            the labyrinth's encoding ``config.observation``, which must then
            be the environment's (checked at an entry state).

    Raises:
        ParameterError: An invalid subsystem or an observer that disagrees
            with the environment.
    """

    def __init__(self, subsystem: SubsystemTask, config: PPOConfig | None = None, *,
                 env_factory: EnvFactory | None = None, observe: Observer | None = None) -> None:
        self._setup(subsystem, config, env_factory, observe)
        config = self.config
        self._attach(PPO(
            "MlpPolicy", self.vec_env, learning_rate=config.learning_rate,
            n_steps=config.steps_per_update // config.n_envs, batch_size=config.batch_size,
            n_epochs=config.n_epochs, gamma=config.gamma, gae_lambda=config.gae_lambda,
            clip_range=config.clip_range, ent_coef=config.ent_coef, vf_coef=config.vf_coef,
            max_grad_norm=config.max_grad_norm, policy_kwargs={"net_arch": list(config.net_arch)},
            device=config.device, seed=config.seed, verbose=0))

    def _setup(self, subsystem: SubsystemTask, config: PPOConfig | None, env_factory: EnvFactory | None,
               observe: Observer | None) -> None:
        """Validate the subsystem and the observer; build the vectorised training environment."""
        torch.set_num_threads(1)
        self.config = config = PPOConfig() if config is None else config
        self.subsystem = SubsystemTask(
            name=str(getattr(subsystem, "name", "")),
            entry_states=tuple(_tupled(x) for x in subsystem.entry_states),
            exit_states=tuple(_tupled(x) for x in subsystem.exit_states),
            horizon=int(subsystem.horizon))
        obs_encoding = config.observation

        def default_factory() -> FastLabyrinthEnv:
            return FastLabyrinthEnv(observation=obs_encoding)  # type: ignore[arg-type]

        self.env_factory: EnvFactory = default_factory if env_factory is None else env_factory
        self.observe = labyrinth_observer(config.observation) if observe is None else observe
        horizon = self.subsystem.horizon if config.train_horizon is None else config.train_horizon
        entry, exits = self.subsystem.entry_states, self.subsystem.exit_states
        probe = SubtaskEnv(self.env_factory(), entry, exits, horizon)  # validates the subsystem
        obs, info = probe.reset(seed=0)
        expected = self.observe([info["entry_state"]])[0]
        if np.shape(obs) != np.shape(expected) or not np.allclose(obs, expected):
            raise ParameterError(f"the observer disagrees with the environment at {info['entry_state']!r}: "
                                 f"observer {expected!r}, environment {obs!r}; pass observe=")

        def make(i: int) -> Callable[[], SubtaskEnv]:
            return lambda: SubtaskEnv(self.env_factory(), entry, exits, horizon, seed=config.seed + i)

        self.vec_env = VecMonitor(DummyVecEnv([make(i) for i in range(config.n_envs)]))

    def _attach(self, model: PPO) -> None:
        self.model = model
        setattr(model, _META_KEY, {"config": asdict(self.config), "subsystem": asdict(self.subsystem)})
        self._policy = SB3Policy(model.policy, self.observe)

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
        self.model.learn(total_timesteps=int(steps), reset_num_timesteps=False, progress_bar=False)

    def snapshot(self) -> PolicySnapshot:
        """A deep copy of the current policy network (and its optimizer state)."""
        net = _copy_net(self.model.policy)
        return PolicySnapshot(steps=self.steps_done, policy=SB3Policy(net, self.observe))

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
             observe: Observer | None = None) -> SB3PPOTrainer:
        """A trainer from a zip written by :meth:`save`; training continues from there.

        ``steps_done``, the parameters and the optimizer state are restored;
        the random streams are not, so continued training is not identical
        to an uninterrupted run. A custom ``env_factory`` or ``observe``
        must be passed again.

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
        subsystem = SubsystemTask(name=sub["name"],
                                  entry_states=tuple(_tupled(x) for x in sub["entry_states"]),
                                  exit_states=tuple(_tupled(x) for x in sub["exit_states"]),
                                  horizon=int(sub["horizon"]))
        trainer = cls.__new__(cls)
        trainer._setup(subsystem, config, env_factory, observe)
        model.set_env(trainer.vec_env)
        trainer._attach(model)
        return trainer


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
