"""One subsystem's training in an ICRL iteration, as a self-contained job.

A :class:`TrainJob` holds everything the training needs: the environment
adapter, the settings, the subsystem's task, its trainer as the bytes of
its trainer file (:mod:`learning.training.train`'s format; None: a fresh network),
the steps to train and the seeds. :func:`run_job` builds the trainer (the
bytes read by the checked loader, :meth:`learning.training.train.SB3PPOTrainer.load`),
trains, freezes and evaluates the new policy and returns a
:class:`TrainOutcome`: the trainer's and the policy's files as bytes, and
the evaluation. It touches no run folder, so the same function runs in the
ICRL process (Algorithm 1) or in a Ray worker on another machine
(:mod:`learning.distributed.ray_pool`). A worker returns plain data only
(:func:`run_job_plain`: bytes, numbers, strings, lists), which the driver
checks and decodes with the same loaders (:meth:`TrainOutcome.from_plain`)
before it writes the files into the run folder. Given equal jobs it returns equal outcomes, wherever it
runs: its randomness comes from the job's seeds, and torch uses one thread.
"""

from __future__ import annotations

import io
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hlm.errors import ParameterError
from learning.adapters.worlds import World
from learning.core.adapter import EnvAdapter
from learning.core.config import ICRLConfig
from learning.core.tasks import SubsystemTask
from learning.estimation.estimate import TabularPolicy
from learning.estimation.evaluation import Evaluation, evaluate
from learning.estimation.rollouts import Policy
from learning.runs.run_folder import load_policy_table
from learning.training.train import PolicySnapshot, SB3PPOTrainer, check_file

FAULT_ONCE = "HLM_TEST_FAULT_ONCE"
"""Tests only: a file path; the first job that finds no file there creates it and kills its process."""


def make_trainer(world: EnvAdapter, config: ICRLConfig, task: SubsystemTask, seed: int,
                 zip_path: str | Path | bytes | None, label: str | None = None) -> SB3PPOTrainer:
    """A subsystem's trainer: loaded from its file (a path or the bytes; the checked loader,
    :meth:`learning.training.train.SB3PPOTrainer.load`, ``label`` naming it in errors), or a fresh network
    seeded with ``seed``.

    Raises:
        TrainerFileError: A file that is not a trainer file of this project (see the loader).
    """
    if not isinstance(world, World):
        if zip_path is not None:
            return SB3PPOTrainer.load(zip_path, adapter=world, task=task, label=label)
        return SB3PPOTrainer.for_adapter(world, task, replace(config.ppo, seed=seed))
    grid = world
    obs = config.ppo.observation
    factory = lambda: grid.make_env(obs)  # noqa: E731
    if zip_path is not None:
        return SB3PPOTrainer.load(zip_path, env_factory=factory, observe=grid.observer(obs), label=label)
    return SB3PPOTrainer(task, replace(config.ppo, seed=seed), env_factory=factory,
                         observe=grid.observer(obs))


def freeze(world: EnvAdapter, trainer: SB3PPOTrainer) -> tuple[Policy, PolicySnapshot | None]:
    """The trainer's current policy, frozen: a table on a gridworld, else a network snapshot."""
    if isinstance(world, World):
        return TabularPolicy.of(trainer.policy, world.live_states), None
    snapshot = trainer.snapshot()
    return snapshot.policy, snapshot  # type: ignore[return-value]


def _zip_bytes(trainer: SB3PPOTrainer, snapshot: PolicySnapshot | None = None) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trainer.zip"
        trainer.save(path, snapshot=snapshot)
        return path.read_bytes()


def policy_bytes(policy: Policy, trainer: SB3PPOTrainer, snapshot: PolicySnapshot | None
                 ) -> tuple[str, bytes]:
    """A frozen policy as a file's extension and bytes: a network's zip, or a table's ``.npz``."""
    if snapshot is not None:
        return ".zip", _zip_bytes(trainer, snapshot)
    assert isinstance(policy, TabularPolicy)  # frozen as a table on a gridworld
    buffer = io.BytesIO()
    np.savez(buffer, probs=policy.probs, modes=np.asarray(policy.modes))
    return ".npz", buffer.getvalue()


@dataclass(frozen=True)
class TrainJob:
    """One subsystem's training and evaluation in one iteration.

    Attributes:
        name: The subsystem.
        index: Its index in the HLM.
        iteration: The iteration.
        world: The environment.
        config: The run's settings.
        task: Its training task.
        trainer_zip: Its trainer's zip, or None for a fresh network (seeded with ``init_seed``).
        init_seed: The seed of a fresh network.
        steps: Steps to train (rounded up to whole PPO updates by the trainer).
        train_seed: The seed training starts from.
        eval_seed: The seed of the evaluation.
        tensorboard: A folder for Stable-Baselines3's TensorBoard log, or None.
        trainer_file: Where the driver read ``trainer_zip`` (for error messages), if known.
    """

    name: str
    index: int
    iteration: int
    world: EnvAdapter
    config: ICRLConfig
    task: SubsystemTask
    trainer_zip: bytes | None
    init_seed: int
    steps: int
    train_seed: int
    eval_seed: int
    tensorboard: str | None = None
    trainer_file: str | None = None


@dataclass(frozen=True)
class TrainOutcome:
    """What a job returns.

    Attributes:
        name: The subsystem.
        steps_done: Steps it trained.
        trainer_zip: The trainer afterwards.
        policy_ext: ``.npz`` (a table) or ``.zip`` (a network).
        policy_file: The new policy's file.
        evaluation: The new policy's evaluation.
        train_seconds: Seconds training took.
        evaluate_seconds: Seconds freezing and evaluating took.
    """

    name: str
    steps_done: int
    trainer_zip: bytes
    policy_ext: str
    policy_file: bytes
    evaluation: Evaluation
    train_seconds: float
    evaluate_seconds: float

    def to_plain(self) -> dict[str, Any]:
        """The outcome as plain data (bytes, numbers, strings, lists): what a Ray worker returns."""
        return {"name": self.name, "steps_done": int(self.steps_done), "trainer_zip": bytes(self.trainer_zip),
                "policy_ext": self.policy_ext, "policy_file": bytes(self.policy_file),
                "evaluation": self.evaluation.to_plain(), "train_seconds": float(self.train_seconds),
                "evaluate_seconds": float(self.evaluate_seconds)}

    @classmethod
    def from_plain(cls, data: Any, job: TrainJob) -> TrainOutcome:
        """The outcome of ``job`` from :meth:`to_plain`'s data, checked: its types, its name, and its
        files read by the checked loaders (:func:`learning.training.train.check_file`,
        :func:`learning.runs.run_folder.load_policy_table`) before the driver writes them anywhere.

        Raises:
            ParameterError: Data :meth:`to_plain` did not make for this job (the message names the
                job), or files the loaders refuse (their own errors, naming the file).
        """
        label = f"the outcome of job {job.name!r} (iteration {job.iteration})"
        keys = {"name", "steps_done", "trainer_zip", "policy_ext", "policy_file", "evaluation",
                "train_seconds", "evaluate_seconds"}
        if not (isinstance(data, dict) and set(data) == keys):
            raise ParameterError(f"{label}: expected the keys {sorted(keys)}")
        if data["name"] != job.name:
            raise ParameterError(f"{label}: names the subsystem {data['name']!r}")
        steps = data["steps_done"]
        if isinstance(steps, bool) or not isinstance(steps, int) or not 0 <= steps < 2**62:
            raise ParameterError(f"{label}: steps_done {steps!r} is not an integer >= 0")
        if not (isinstance(data["trainer_zip"], bytes) and isinstance(data["policy_file"], bytes)):
            raise ParameterError(f"{label}: its files are not bytes")
        if data["policy_ext"] not in (".zip", ".npz"):
            raise ParameterError(f"{label}: policy file extension {data['policy_ext']!r} (.zip or .npz)")
        for key in ("train_seconds", "evaluate_seconds"):
            if isinstance(data[key], bool) or not isinstance(data[key], int | float) or not data[key] >= 0:
                raise ParameterError(f"{label}: {key} {data[key]!r} is not a number >= 0")
        check_file(data["trainer_zip"], f"{label}: trainer file")
        if data["policy_ext"] == ".zip":
            check_file(data["policy_file"], f"{label}: policy file")
        else:
            load_policy_table(data["policy_file"], f"{label}: policy table")
        return cls(job.name, steps, data["trainer_zip"], data["policy_ext"], data["policy_file"],
                   Evaluation.from_plain(data["evaluation"], f"{label}: evaluation"),
                   float(data["train_seconds"]), float(data["evaluate_seconds"]))


def _fault_once() -> None:
    marker = os.environ.get(FAULT_ONCE)
    if marker and not os.path.exists(marker):
        Path(marker).write_text("killed once\n")
        os._exit(1)


def run_job(job: TrainJob, progress: Callable[[int, int], None] | None = None) -> TrainOutcome:
    """Train, freeze, evaluate; the job's outcome (see the module docstring).

    Args:
        job: The job.
        progress: Called with (steps done, steps to do) as training goes (the driver's display),
            after every chunk of about ``config.progress_steps`` steps (chunks with or without it).
    """
    _fault_once()
    t0 = time.perf_counter()
    label = job.trainer_file or (f"the trainer file of {job.name!r} sent with its job "
                                 f"(iteration {job.iteration})")
    trainer = make_trainer(job.world, job.config, job.task, job.init_seed, job.trainer_zip, label)
    if job.tensorboard is not None:
        trainer.model.tensorboard_log = job.tensorboard
        trainer.tb_log_name = job.name
    trainer.model.set_random_seed(job.train_seed)
    unit = trainer.config.steps_per_update
    updates = -(-job.steps // unit)
    chunk = max(1, job.config.progress_steps // unit)
    start = trainer.steps_done
    done = 0
    if progress is not None:
        progress(0, updates * unit)
    while done < updates:
        k = min(chunk, updates - done)
        trainer.train(k * unit)
        done += k
        if progress is not None:
            progress(done * unit, updates * unit)
    t1 = time.perf_counter()
    policy, snapshot = freeze(job.world, trainer)
    cfg = job.config
    ev = evaluate(job.world, policy, job.task, cfg.estimator, cfg.n_rollouts, job.eval_seed,
                  cfg.deterministic)
    ext, data = policy_bytes(policy, trainer, snapshot)
    return TrainOutcome(job.name, trainer.steps_done - start, _zip_bytes(trainer), ext, data, ev,
                        t1 - t0, time.perf_counter() - t1)


def run_job_plain(job: TrainJob) -> dict[str, Any]:
    """:func:`run_job`, its outcome as plain data (:meth:`TrainOutcome.to_plain`): what a Ray task returns."""
    return run_job(job).to_plain()
