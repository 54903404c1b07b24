"""Scale-out on Ray: subsystems trained, and measured, in parallel on one machine or a cluster.

Parallel ICRL (``ICRLConfig.workers`` = N > 1; :mod:`learning.icrl`) trains,
in each iteration, up to N subsystems with the largest gaps at once, each as
one Ray task running :func:`learning.jobs.run_job`; the driver then applies
the outcomes in the order of the gaps, re-estimates, refines and re-plans
once. A job carries its trainer's zip and returns the new trainer and
policy as bytes, through Ray's object store: nothing is read from a shared
disk and no pickle of a file is ever loaded. The run folder stays the
driver's. A task whose worker process dies is retried (``retries`` times,
Ray's ``max_retries``), never dropped; if every try fails, ``ray.get``
raises and the iteration is not committed, so ``--resume`` repeats it.

Results do not depend on scheduling or on the number of nodes: each job's
outcome is a function of the job alone (its seeds are derived from the run's
seed, the subsystem and the iteration; torch uses one thread), and the
driver combines outcomes in a fixed order. They do depend on N, which
changes which subsystems train together: N is a setting, saved with the run.

Parallel measurement: with a pool, the per-subsystem evaluations of
iteration 0 and the fresh rollout counts of rollout certificates run as one
task per subsystem on environments other than gridworlds. On a gridworld
an evaluation is a few milliseconds of table look-ups, below a task's
overhead, so it stays in the driver (``bench/icrl.py --workers`` measures
both). Composed rollouts stay in the driver: they are one batched simulation
whose random streams would change if split.

A run with workers starts its pool before its first iteration, and the pool
has each worker load torch and Stable-Baselines3 at once, while the driver
works on that iteration. A local cluster listens on the loopback interface
only, without the dashboard. Nothing here imports Ray until a pool is made:
a run with one worker never imports it.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from typing import Any

from hlm.errors import HLMError
from learning.evaluation import Evaluation, evaluate
from learning.jobs import TrainJob, TrainOutcome, run_job

__all__ = ["DistributedError", "RayPool"]


class DistributedError(HLMError):
    """Ray is missing, or a cluster cannot be reached."""


def _loaded() -> int:
    """A task that does nothing: running it imports this module, hence torch and SB3, in its worker."""
    return os.getpid()


class RayPool:
    """Ray tasks for training jobs and evaluations.

    Args:
        workers: CPUs of a local cluster (each task takes one).
        address: A running cluster's address (``ray://...`` or ``HOST:PORT``) to connect to instead;
            None starts a local one on the loopback interface.
        retries: How often a task whose worker died is tried again.

    Attributes:
        startup_seconds: Seconds ``ray.init`` took.
        owned: Whether this pool started Ray (and :meth:`close` stops it).

    Raises:
        DistributedError: Ray is not installed, or the cluster cannot be reached.
    """

    def __init__(self, workers: int, address: str | None = None, retries: int = 3) -> None:
        try:
            import ray
        except ImportError:
            raise DistributedError("--workers needs Ray: pip install 'hlm-toolkit[distributed]'") from None
        self._ray = ray
        self.workers = workers
        t0 = time.perf_counter()
        self.owned = not ray.is_initialized()
        if self.owned:
            try:
                if address is None:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                             logging_level=logging.WARNING, _node_ip_address="127.0.0.1")
                else:
                    ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise DistributedError(f"cannot start or reach a Ray cluster "
                                       f"({address or 'local'}): {exc}") from None
        self.startup_seconds = time.perf_counter() - t0
        self._train = ray.remote(num_cpus=1, max_retries=retries)(run_job)
        self._eval = ray.remote(num_cpus=1, max_retries=retries)(evaluate)
        # A worker imports torch and Stable-Baselines3 with its first task (seconds); one task per
        # CPU makes them do it now, while the driver prepares the first iteration. Not awaited.
        self._warming = [ray.remote(num_cpus=1)(_loaded).remote() for _ in range(workers)]

    def train(self, jobs: Sequence[TrainJob]) -> list[TrainOutcome]:
        """Run the jobs as tasks; their outcomes in the jobs' order."""
        refs = [self._train.remote(job) for job in jobs]
        return list(self._ray.get(refs))

    def evaluate(self, calls: Sequence[tuple[Any, ...]]) -> list[Evaluation]:
        """Run :func:`learning.evaluation.evaluate` once per argument tuple; results in order."""
        refs = [self._eval.remote(*args) for args in calls]
        return list(self._ray.get(refs))

    def close(self) -> None:
        """Stop Ray if this pool started it."""
        if self.owned and self._ray.is_initialized():
            self._ray.shutdown()
