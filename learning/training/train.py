"""Train a subsystem's policy: a trainer protocol and its Stable-Baselines3 PPO implementation.

:class:`SB3PPOTrainer` trains one subsystem (Neary et al., ICAPS 2022,
Sec. 6) with PPO on :class:`learning.estimation.subtask.SubtaskEnv`, ``n_envs`` copies in a
``DummyVecEnv``: over the environments of an ``env_factory`` (with the policy's
``observe``), or over an :class:`~learning.core.adapter.EnvAdapter`
(:meth:`SB3PPOTrainer.for_adapter`; continuous actions get SB3's Gaussian
policy). Nothing defaults to a particular environment.
:class:`learning.core.config.PPOConfig` holds the paper's hyperparameters as its
defaults. Training is resumable in chunks (``train(50_000)`` twice is one
run of 100,000 steps), single-threaded (``torch.set_num_threads(1)``: on a
2-core machine two threads made PPO several times slower) and reproducible:
the same configuration and seed give the same parameters after the same
chunks.

The trained policy is a :class:`learning.estimation.estimate.StatePolicy`
(:class:`SB3Policy`): a function of the environment state, so
:func:`learning.estimation.estimate.rollout_counts` and
:func:`learning.estimation.estimate.exact_values` evaluate it directly.

Trainer files. A trainer (or a frozen policy) is saved as a zip of this
project's own format (:data:`FILE_FORMAT`, version :data:`FILE_VERSION`),
never as a Stable-Baselines3 zip, whose loader unpickles what the file says
(a library or run folder from someone else would run their code). It holds
``meta.json``: the format and version, the :class:`PPOConfig`, the
subsystem, the steps done, the update and episode counters, the
observation and action spaces, the normalisation statistics and the
optimizer's settings, all plain JSON; and one ``.npy`` array per tensor:
``policy.NAME.npy`` per parameter of the network, ``optimizer.I.KEY.npy``
per entry of Adam's state of parameter I. Loading builds the network from
the recorded settings and the environment given, then loads the arrays,
read with ``allow_pickle=False``, into it (``load_state_dict``). Everything
read is checked: the zip's member count and total size
(:func:`learning.runs.run_folder.read_zip`), the JSON's keys, types and ranges,
the spaces against the environment's, each array's name, shape and dtype
against the network built, and values finite. Anything else, a
Stable-Baselines3 zip included, is a :class:`TrainerFileError` naming the
file and what is wrong.
"""

from __future__ import annotations

import copy
import io
import json
import math
import os
import zipfile
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor, VecNormalize

from hlm.errors import ParameterError
from hlm.model import State
from learning.core.adapter import EnvAdapter
from learning.core.config import PPOConfig as PPOConfig  # also importable from here, beside its trainer
from learning.core.tasks import SubsystemTask
from learning.estimation.estimate import EnvFactory, StatePolicy, sample_discrete
from learning.estimation.subtask import SubtaskEnv
from learning.runs.run_folder import read_npy, read_zip

Observer = Callable[[Any], np.ndarray]
"""Maps a batch of environment states to the batch of the policy's observations."""

FILE_FORMAT = "hlm-toolkit PPO trainer"
"""The ``format`` of a trainer file's ``meta.json`` (see the module docstring)."""
FILE_VERSION = 1
"""The trainer file version this module writes and reads."""
META_FILE = "meta.json"
MAX_META_BYTES = 16 * 2**20
"""The most bytes a trainer file's ``meta.json`` may have."""
MAX_STATES = 100_000
"""The most entry or exit states a trainer file's subsystem may list."""
MAX_SPACE_SIZE = 2**20
"""The most numbers an observation or action space of a trainer file may describe."""
_OPTIMIZER_KEYS = ("step", "exp_avg", "exp_avg_sq", "max_exp_avg_sq")
"""The entries of Adam's state of a parameter that a trainer file may hold."""


class TrainerFileError(ParameterError):
    """Raised when a trainer or policy zip is not one :meth:`SB3PPOTrainer.save` wrote, or is malformed.

    The message names the file and says what is wrong; nothing in such a file is run or unpickled.
    """


class SB3Policy:
    """A Stable-Baselines3 actor-critic policy as a function of the state.

    With a discrete action space it is a :class:`~learning.estimation.estimate.StatePolicy` (action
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
        """Actions drawn from the stochastic policy with ``rng``
        (:func:`~learning.estimation.estimate.sample_discrete`, or mean + std x normal)."""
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
    """Stable-Baselines3 PPO on one subsystem's :class:`~learning.estimation.subtask.SubtaskEnv`.

    Args:
        subsystem: Entry states, exit states and horizon (e.g.
            ``learning.envs.labyrinth.SUBSYSTEMS["c0"]``); training episodes
            last ``config.train_horizon`` steps (None: the horizon).
        config: PPO settings; default the paper's.
        env_factory: Returns a new base environment per vectorised copy (its
            unwrapped environment a :class:`~learning.estimation.subtask.StatefulEnv`).
        observe: The observation of each state, for :attr:`policy`; it must be
            the environment's (checked at an entry state).
        adapter: Instead of ``env_factory`` and ``observe``: an
            :class:`~learning.core.adapter.EnvAdapter`, whose conditions the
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

        Episodes are :meth:`learning.estimation.subtask.SubtaskEnv.for_adapter`'s.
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
                horizon=int(subsystem.horizon),
                avoid_states=tuple(_tupled(x) for x in getattr(subsystem, "avoid_states", ())))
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
            avoid = self.subsystem.avoid_states

            def make_subtask(seed: int | None) -> SubtaskEnv:
                return SubtaskEnv(self.env_factory(), entry, exits, horizon, seed=seed, avoid_states=avoid)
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
                if stats.get(key) is not None and isinstance(rms, RunningMeanStd):
                    _set_stats(rms, stats[key])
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

    def _meta(self) -> dict[str, Any]:
        """The trainer file's ``meta.json`` data, less the optimizer's settings (see the module docstring)."""
        task = self.subsystem
        model = self.model
        meta: dict[str, Any] = {
            "format": FILE_FORMAT, "version": FILE_VERSION,
            "config": {**asdict(self.config), "net_arch": list(self.config.net_arch)},
            "subsystem": _subsystem_meta(task),
            "steps_done": int(model.num_timesteps), "n_updates": int(model._n_updates),
            "episodes": None if model.ep_info_buffer is None else [
                {"r": float(e["r"]), "l": int(e["l"]), "t": float(e["t"])} for e in model.ep_info_buffer],
            "successes": None if model.ep_success_buffer is None else [
                bool(x) for x in model.ep_success_buffer],
            "observation_space": _space_json(model.observation_space),
            "action_space": _space_json(model.action_space),
            "reward_stats": None, "obs_stats": None}
        vec = self.vec_env
        if isinstance(vec, VecNormalize):
            meta["reward_stats"] = _stats(vec.ret_rms)
            if vec.norm_obs and isinstance(vec.obs_rms, RunningMeanStd):
                meta["obs_stats"] = {**_stats(vec.obs_rms), "clip": float(vec.clip_obs),
                                     "epsilon": float(vec.epsilon)}
        return meta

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
        """Write the trainer as a zip of this project's format (the module docstring).

        Args:
            path: The file (``.zip`` is appended if it has no suffix).
            snapshot: Save this snapshot's network and optimizer state instead of the current ones.

        Raises:
            ParameterError: A snapshot of another kind of trainer.
        """
        net = self.model.policy
        if snapshot is not None:
            if not isinstance(snapshot.policy, SB3Policy):
                raise ParameterError(f"SB3PPOTrainer cannot save a {type(snapshot.policy).__name__} snapshot")
            net = snapshot.policy.net
        path = Path(path)
        if not path.suffix:
            path = path.with_suffix(".zip")
        path.write_bytes(_file_bytes(self._meta(), net))

    @classmethod
    def load(cls, path: str | Path | bytes, *, env_factory: EnvFactory | None = None,
             observe: Observer | None = None, adapter: EnvAdapter | None = None,
             task: SubsystemTask | None = None, label: str | None = None) -> SB3PPOTrainer:
        """A trainer from a zip written by :meth:`save` (the file, or its bytes); training continues
        from there.

        ``steps_done``, the parameters, the optimizer state and the normalisation's statistics are
        restored; the random streams are not, so continued training is not identical to an
        uninterrupted run. The environment (``env_factory`` and ``observe``, or ``adapter`` with the
        ``task``, whose conditions the zip does not hold) must be passed again; its spaces must be
        the recorded ones. Nothing in the file is unpickled or run. ``label`` names the file in
        error messages (default: the path; bytes: ``<bytes>``).

        Raises:
            TrainerFileError: A file :meth:`save` did not write (a Stable-Baselines3 zip, say), or a
                malformed one; the message names the file and says why.
        """
        torch.set_num_threads(1)
        label = label if label is not None else "<bytes>" if isinstance(path, bytes) else str(path)
        meta, tensors = _read_file(path, label)
        config = meta["config"]
        subsystem = task if task is not None else meta["subsystem"]
        trainer = cls.__new__(cls)
        trainer._setup(subsystem, config, env_factory, observe, adapter)
        vec = trainer.vec_env
        for key, space in (("observation_space", vec.observation_space), ("action_space", vec.action_space)):
            if _space_json(space) != meta[key]:
                raise TrainerFileError(f"{label}: the file's {key.replace('_', ' ')} {meta[key]} is not the "
                                       f"environment's {_space_json(space)}")
        model = _build_model(config, meta, label, tensors, vec.num_envs)
        model.set_env(vec)
        trainer._attach(model, meta)
        return trainer

    @staticmethod
    def load_policy(path: str | Path, observe: Observer) -> SB3Policy:
        """The policy saved in a trainer zip (:meth:`save`), as a frozen :class:`SB3Policy`.

        ``observe`` is the environment's observation; the observation normalisation saved with the
        policy (if any) is applied on top of it, frozen. Nothing in the file is unpickled or run.

        Raises:
            TrainerFileError: As :meth:`load`.
        """
        torch.set_num_threads(1)
        label = str(path)
        meta, tensors = _read_file(path, label)
        model = _build_model(meta["config"], meta, label, tensors, meta["config"].n_envs)
        stats = meta["obs_stats"]
        if stats is not None:
            observe = _normalizer(observe, stats, float(stats["clip"]), float(stats["epsilon"]))
        return SB3Policy(model.policy, observe)


def check_file(data: bytes, label: str) -> None:
    """Check the bytes of a trainer file as far as no environment is needed (the zip, the JSON,
    the arrays' names, dtypes and values); the driver of a parallel run checks what workers return.

    Raises:
        TrainerFileError: As :meth:`SB3PPOTrainer.load`.
    """
    _read_file(data, label)


# -- the trainer file ------------------------------------------------------------------------------

def _file_bytes(meta: Mapping[str, Any], net: ActorCriticPolicy) -> bytes:
    """The zip of a trainer file: ``meta`` with the optimizer's settings, and the network's tensors."""
    optimizer = net.optimizer.state_dict()
    (group,) = optimizer["param_groups"]
    settings = {k: list(v) if isinstance(v, tuple) else v for k, v in group.items() if k != "params"}
    arrays: dict[str, np.ndarray] = {
        f"policy.{name}": t.detach().cpu().numpy() for name, t in net.state_dict().items()}
    for index, state in sorted(optimizer["state"].items()):
        for key, t in state.items():
            arrays[f"optimizer.{int(index)}.{key}"] = torch.as_tensor(t).detach().cpu().numpy()
    full = {**meta, "optimizer": settings}
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        def put(name: str, data: bytes) -> None:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, data)

        put(META_FILE, json.dumps(full, allow_nan=False, sort_keys=True, indent=1).encode())
        for name, array in arrays.items():
            npy = io.BytesIO()
            np.lib.format.write_array(npy, np.array(array, order="C"), allow_pickle=False)
            put(f"{name}.npy", npy.getvalue())
    return buffer.getvalue()


def _read_file(source: str | os.PathLike[str] | bytes, label: str
               ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A trainer file's checked metadata (``config`` a :class:`PPOConfig`, ``subsystem`` a
    :class:`SubsystemTask`) and its arrays by name (without ``.npy``)."""
    members = read_zip(source, label, error=TrainerFileError)
    if META_FILE not in members:
        if "data" in members or "policy.pth" in members:
            raise TrainerFileError(
                f"{label}: not a zip written by SB3PPOTrainer.save: a Stable-Baselines3 zip, whose "
                "pickled entries this version never loads (they could run any code); convert it "
                "where it was made, or train again")
        raise TrainerFileError(f"{label}: not a zip written by SB3PPOTrainer.save (no {META_FILE})")
    if len(members[META_FILE]) > MAX_META_BYTES:
        raise TrainerFileError(f"{label}: {META_FILE} is larger than {MAX_META_BYTES} bytes")
    try:
        raw = json.loads(members.pop(META_FILE).decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise TrainerFileError(f"{label}: {META_FILE} is not JSON ({exc})") from None
    meta = _check_meta(raw, label)
    arrays: dict[str, np.ndarray] = {}
    for name, data in members.items():
        if not name.endswith(".npy") or not (name.startswith("policy.") or name.startswith("optimizer.")):
            raise TrainerFileError(f"{label}: unexpected member {name!r} (a trainer file holds {META_FILE}, "
                                   "policy.*.npy and optimizer.*.npy)")
        array = read_npy(data, f"{label}: {name}", error=TrainerFileError)
        if array.dtype not in (np.float32, np.float64):
            raise TrainerFileError(f"{label}: {name} is an array of {array.dtype}, not of floats")
        if not np.all(np.isfinite(array)):
            raise TrainerFileError(f"{label}: {name} holds values that are not finite")
        arrays[name[:-4]] = array
    return meta, arrays


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number this format writes")


def _fail(label: str, key: str, problem: str) -> TrainerFileError:
    return TrainerFileError(f"{label}: {META_FILE}: {key}: {problem}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _check_meta(raw: Any, label: str) -> dict[str, Any]:
    """``meta.json``'s data, every key, type and range checked (see :func:`_read_file`)."""
    if not isinstance(raw, dict):
        raise TrainerFileError(f"{label}: {META_FILE} is not a JSON object")
    if raw.get("format") != FILE_FORMAT:
        raise TrainerFileError(f"{label}: not a zip written by SB3PPOTrainer.save (format "
                               f"{raw.get('format')!r}, expected {FILE_FORMAT!r})")
    if raw.get("version") != FILE_VERSION:
        raise TrainerFileError(f"{label}: trainer file version {raw.get('version')!r}; this version reads "
                               f"version {FILE_VERSION}")
    keys = {"format", "version", "config", "subsystem", "steps_done", "n_updates", "episodes", "successes",
            "observation_space", "action_space", "reward_stats", "obs_stats", "optimizer"}
    if set(raw) != keys:
        extra, missing = sorted(set(raw) - keys), sorted(keys - set(raw))
        raise TrainerFileError(f"{label}: {META_FILE}: unexpected keys {extra}, missing keys {missing}")
    meta = dict(raw)
    meta["config"] = _check_config(raw["config"], label)
    meta["subsystem"] = _check_subsystem(raw["subsystem"], label)
    for key in ("steps_done", "n_updates"):
        if not _is_int(raw[key]) or not 0 <= raw[key] < 2**62:
            raise _fail(label, key, f"expected an integer >= 0, found {raw[key]!r}")
    episodes = raw["episodes"]
    if episodes is not None:
        if not isinstance(episodes, list) or len(episodes) > 100:
            raise _fail(label, "episodes", "expected a list of at most 100 episodes, or null")
        for e in episodes:
            if not (isinstance(e, dict) and set(e) == {"r", "l", "t"} and _is_number(e["r"])
                    and _is_int(e["l"]) and e["l"] >= 0 and _is_number(e["t"])):
                raise _fail(label, "episodes", f"expected {{r: number, l: integer, t: number}}, found {e!r}")
    successes = raw["successes"]
    if successes is not None and not (isinstance(successes, list) and len(successes) <= 100
                                      and all(isinstance(x, bool) for x in successes)):
        raise _fail(label, "successes", "expected a list of at most 100 booleans, or null")
    for key in ("observation_space", "action_space"):
        _space_of(raw[key], label, key)  # checks it
    if raw["reward_stats"] is not None:
        _check_stats(raw["reward_stats"], label, "reward_stats", ())
    if raw["obs_stats"] is not None:
        shape = tuple(raw["observation_space"].get("shape", ()))
        _check_stats(raw["obs_stats"], label, "obs_stats", shape, extra=("clip", "epsilon"))
    optimizer = raw["optimizer"]
    if not (isinstance(optimizer, dict) and all(isinstance(k, str) for k in optimizer)):
        raise _fail(label, "optimizer", "expected an object of Adam's settings")
    return meta


_CONFIG_TYPES: dict[str, Callable[[Any], bool]] = {
    "observation": lambda v: isinstance(v, str), "device": lambda v: isinstance(v, str) and len(v) < 64,
    "train_horizon": lambda v: v is None or _is_int(v),
    "normalize_reward": lambda v: isinstance(v, bool), "normalize_observation": lambda v: isinstance(v, bool),
    "net_arch": lambda v: isinstance(v, list) and 0 < len(v) <= 16 and all(
        _is_int(k) and 0 < k <= 4096 for k in v)}
"""Type checks of :class:`PPOConfig`'s fields that are not plain numbers (:func:`_check_config`)."""


def _check_config(data: Any, label: str) -> PPOConfig:
    names = {f.name: f for f in fields(PPOConfig)}
    if not isinstance(data, dict) or set(data) != set(names):
        found = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise _fail(label, "config", f"expected PPOConfig's fields {sorted(names)}, found {found}")
    for name, value in data.items():
        default = names[name].default
        check = _CONFIG_TYPES.get(name)
        if check is not None:
            ok = check(value)
        elif isinstance(default, int):
            ok = _is_int(value)
        else:
            ok = _is_number(value)
        if not ok:
            raise _fail(label, f"config.{name}", f"a value of the wrong type or size: {value!r}")
    if data["device"] not in ("cpu", "cuda", "auto", "mps") and not str(data["device"]).startswith("cuda:"):
        raise _fail(label, "config.device", f"unknown torch device {data['device']!r}")
    try:
        return PPOConfig(**{**data, "net_arch": tuple(data["net_arch"])})
    except ParameterError as exc:
        raise _fail(label, "config", str(exc)) from None


def _check_state(value: Any, depth: int = 0) -> bool:
    if isinstance(value, list):
        return depth < 3 and len(value) <= 64 and all(_check_state(v, depth + 1) for v in value)
    return isinstance(value, bool) or _is_number(value) or (isinstance(value, str) and len(value) <= 200)


def _subsystem_meta(task: SubsystemTask) -> dict[str, Any]:
    """The trainer file's record of its subsystem; ``avoid_states`` only where it has some (files of
    subsystems without an avoid set keep the keys they always had)."""
    out: dict[str, Any] = {"name": task.name, "entry_states": [_plain(x) for x in task.entry_states],
                           "exit_states": [_plain(x) for x in task.exit_states], "horizon": task.horizon}
    if task.avoid_states:
        out["avoid_states"] = [_plain(x) for x in task.avoid_states]
    return out


def _check_subsystem(data: Any, label: str) -> SubsystemTask:
    keys = {"name", "entry_states", "exit_states", "horizon"}
    if not (isinstance(data, dict) and keys <= set(data) <= keys | {"avoid_states"}):
        raise _fail(label, "subsystem", "expected {name, entry_states, exit_states, horizon[, avoid_states]}")
    if not isinstance(data["name"], str) or len(data["name"]) > 200:
        raise _fail(label, "subsystem.name", f"expected a name, found {data['name']!r}")
    if not _is_int(data["horizon"]) or not 0 < data["horizon"] < 2**31:
        raise _fail(label, "subsystem.horizon", f"expected a positive integer, found {data['horizon']!r}")
    for key in ("entry_states", "exit_states", "avoid_states"):
        states = data.get(key, [])
        if not (isinstance(states, list) and len(states) <= MAX_STATES
                and all(_check_state(x) for x in states)):
            raise _fail(label, f"subsystem.{key}", f"expected a list of at most {MAX_STATES} states "
                        "(numbers, names, or lists of them)")
    return SubsystemTask(name=data["name"], entry_states=tuple(_tupled(x) for x in data["entry_states"]),
                         exit_states=tuple(_tupled(x) for x in data["exit_states"]), horizon=data["horizon"],
                         avoid_states=tuple(_tupled(x) for x in data.get("avoid_states", [])))


def _check_stats(data: Any, label: str, key: str, shape: tuple[int, ...], extra: Sequence[str] = ()) -> None:
    if not (isinstance(data, dict) and set(data) == {"mean", "var", "count", *extra}):
        raise _fail(label, key, f"expected {{mean, var, count{''.join(', ' + e for e in extra)}}}")
    for name in ("mean", "var"):
        try:
            array = np.asarray(data[name], dtype=np.float64)
        except (TypeError, ValueError):
            raise _fail(label, f"{key}.{name}", "expected numbers") from None
        if array.shape != shape or not np.all(np.isfinite(array)) or (name == "var" and np.any(array < 0)):
            raise _fail(label, f"{key}.{name}", f"expected finite numbers of shape {shape}"
                        f"{' (>= 0)' if name == 'var' else ''}")
    for name in ("count", *extra):
        if not (_is_number(data[name]) and data[name] >= 0):
            raise _fail(label, f"{key}.{name}", f"expected a number >= 0, found {data[name]!r}")


_DTYPES = ("float32", "float64", "int64", "int32", "uint8")
"""The dtypes of spaces a trainer file may describe."""


def _bound_json(values: np.ndarray) -> list[Any]:
    """A box's bounds as JSON: numbers, and "inf" / "-inf" for the infinite ones."""
    return [float(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
            for v in np.asarray(values, dtype=np.float64).ravel()]


def _space_json(space: Any) -> dict[str, Any]:
    """An observation or action space as plain JSON (Box, Discrete, MultiDiscrete)."""
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
                "low": _bound_json(space.low), "high": _bound_json(space.high)}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": [int(k) for k in np.asarray(space.nvec).ravel()],
                "dtype": str(space.dtype)}
    raise ParameterError(f"a trainer file cannot record a {type(space).__name__} space")


def _space_of(data: Any, label: str, key: str) -> spaces.Space[Any]:
    """The space :func:`_space_json` described, checked."""
    kind = data.get("type") if isinstance(data, dict) else None
    try:
        if kind == "Box" and set(data) == {"type", "shape", "dtype", "low", "high"}:
            shape = data["shape"]
            if not (isinstance(shape, list) and 0 < len(shape) <= 3
                    and all(_is_int(k) and k > 0 for k in shape)
                    and math.prod(shape) <= MAX_SPACE_SIZE and data["dtype"] in _DTYPES):
                raise ValueError("a shape of at most 3 positive sizes and a numeric dtype")
            bounds = []
            for side in ("low", "high"):
                values = data[side]
                if not (isinstance(values, list) and len(values) == math.prod(shape)
                        and all(_is_number(v) or v in ("inf", "-inf") for v in values)):
                    raise ValueError(f"{side}: one number (or 'inf', '-inf') per entry")
                bounds.append(np.array([float(v) for v in values], dtype=np.float64).reshape(shape))
            if data["dtype"].startswith("float"):  # as Box holds them (else it warns of lost precision)
                bounds = [b.astype(data["dtype"]) for b in bounds]
            if np.any(bounds[0] > bounds[1]):
                raise ValueError("low above high")
            return spaces.Box(low=bounds[0], high=bounds[1], shape=tuple(shape),
                              dtype=np.dtype(data["dtype"]))
        if kind == "Discrete" and set(data) == {"type", "n", "start"}:
            if not (_is_int(data["n"]) and 0 < data["n"] <= MAX_SPACE_SIZE and _is_int(data["start"])
                    and abs(data["start"]) < 2**31):
                raise ValueError("n must be a positive integer and start an integer")
            return spaces.Discrete(data["n"], start=data["start"])
        if kind == "MultiDiscrete" and set(data) == {"type", "nvec", "dtype"}:
            nvec = data["nvec"]
            if not (isinstance(nvec, list) and 0 < len(nvec) <= 64
                    and all(_is_int(k) and 0 < k <= MAX_SPACE_SIZE for k in nvec)
                    and sum(nvec) <= MAX_SPACE_SIZE and data["dtype"] in _DTYPES):
                raise ValueError("nvec must be positive integers")
            return spaces.MultiDiscrete(nvec, dtype=np.dtype(data["dtype"]))
    except (ValueError, TypeError) as exc:
        raise _fail(label, key, f"a malformed {kind} space ({exc})") from None
    raise _fail(label, key, f"expected a Box, Discrete or MultiDiscrete space, found {data!r}")


def _build_model(config: PPOConfig, meta: Mapping[str, Any], label: str, tensors: Mapping[str, np.ndarray],
                 n_envs: int) -> PPO:
    """A PPO model built from the recorded settings and spaces, with the file's tensors loaded.

    Built as Stable-Baselines3's own loader builds one (no environment yet, seeded with the
    configuration's seed), so that what follows draws the same random numbers as before.
    """
    model = PPO(
        "MlpPolicy", None, learning_rate=config.learning_rate,  # type: ignore[arg-type]
        n_steps=config.steps_per_update // config.n_envs, batch_size=config.batch_size,
        n_epochs=config.n_epochs, gamma=config.gamma, gae_lambda=config.gae_lambda,
        clip_range=config.clip_range, ent_coef=config.ent_coef, vf_coef=config.vf_coef,
        max_grad_norm=config.max_grad_norm, policy_kwargs={"net_arch": list(config.net_arch)},
        device="cpu", seed=config.seed, verbose=0, _init_setup_model=False)
    model.observation_space = _space_of(meta["observation_space"], label, "observation_space")
    model.action_space = _space_of(meta["action_space"], label, "action_space")
    model.n_envs = n_envs
    model._setup_model()
    _load_tensors(model.policy, meta["optimizer"], tensors, label)
    model.num_timesteps = meta["steps_done"]
    model._n_updates = meta["n_updates"]
    window = model._stats_window_size
    if meta["episodes"] is not None:
        model.ep_info_buffer = deque((dict(e) for e in meta["episodes"]), maxlen=window)
    if meta["successes"] is not None:
        model.ep_success_buffer = deque(meta["successes"], maxlen=window)
    return model


def _load_tensors(net: ActorCriticPolicy, settings: Mapping[str, Any], tensors: Mapping[str, np.ndarray],
                  label: str) -> None:
    """Load the file's parameters and optimizer state into ``net``: names, shapes and dtypes must be
    the network's, and the optimizer's settings of the types Adam's are."""
    own = net.state_dict()
    given = {k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}
    if set(given) != set(own):
        raise TrainerFileError(f"{label}: the file's parameters {sorted(given)} are not the network's "
                               f"{sorted(own)} (another network architecture?)")
    for name, t in own.items():
        array = given[name]
        if tuple(array.shape) != tuple(t.shape) or str(array.dtype) != str(t.dtype).removeprefix("torch."):
            raise TrainerFileError(f"{label}: parameter {name} has shape {tuple(array.shape)} and dtype "
                                   f"{array.dtype}; the network's has {tuple(t.shape)}, {t.dtype}")
    net.load_state_dict({name: torch.from_numpy(given[name].copy()) for name in own})
    optimizer = net.optimizer.state_dict()
    (group,) = optimizer["param_groups"]
    if set(settings) != set(group) - {"params"}:
        raise _fail(label, "optimizer", f"expected Adam's settings {sorted(set(group) - {'params'})}, found "
                    f"{sorted(settings)}")
    for key, value in settings.items():
        fresh = group[key]
        if isinstance(fresh, tuple):
            ok = isinstance(value, list) and len(value) == len(fresh) and all(_is_number(v) for v in value)
            value = tuple(value) if ok else value
        elif isinstance(fresh, bool) or fresh is None:
            ok = value is None or isinstance(value, bool)
        else:
            ok = _is_number(value) and value >= 0
        if not ok:
            raise _fail(label, f"optimizer.{key}", f"a value of the wrong type: {value!r}")
        group[key] = value
    params = dict(zip(group["params"], own.values(), strict=True))  # Adam's index -> parameter
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, array in tensors.items():
        if not name.startswith("optimizer."):
            continue
        _, index, key = name.split(".", 2)
        if not index.isdigit() or int(index) not in params or key not in _OPTIMIZER_KEYS:
            raise TrainerFileError(f"{label}: unexpected optimizer entry {name!r}")
        like = params[int(index)]
        shape = () if key == "step" else tuple(like.shape)
        if tuple(array.shape) != shape or array.dtype != np.float32:
            raise TrainerFileError(f"{label}: optimizer entry {name} has shape {tuple(array.shape)} and "
                                   f"dtype {array.dtype}, expected {shape}, float32")
        state.setdefault(int(index), {})[key] = torch.from_numpy(array.copy())
    if any("step" not in s or ("exp_avg" in s) != ("exp_avg_sq" in s) for s in state.values()):
        raise TrainerFileError(f"{label}: incomplete optimizer state (each entry needs step, exp_avg and "
                               "exp_avg_sq)")
    optimizer["state"] = state
    try:
        net.optimizer.load_state_dict(optimizer)
    except (ValueError, KeyError, RuntimeError) as exc:
        raise TrainerFileError(f"{label}: optimizer state the optimizer refuses ({exc})") from None


def _plain(state: Any) -> Any:
    """A state as JSON data: tuples and arrays become lists, numpy numbers Python ones."""
    if isinstance(state, list | tuple | np.ndarray):
        items = state.tolist() if isinstance(state, np.ndarray) else state
        return [_plain(v) for v in items]
    return state.item() if isinstance(state, np.generic) else state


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
