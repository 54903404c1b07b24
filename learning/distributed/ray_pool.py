"""Scale-out on Ray: subsystems trained, and measured, in parallel on one machine or a cluster.

Parallel ICRL (``ICRLConfig.workers`` = N > 1; :mod:`learning.icrl.loop`) trains,
in each iteration, up to N subsystems with the largest gaps at once, each as
one Ray task running :func:`learning.training.jobs.run_job`; the driver then applies
the outcomes in the order of the gaps, re-estimates, refines and re-plans
once. A job carries its trainer's file and returns the new trainer and
policy as bytes, through Ray's object store: nothing is read from a shared
disk. What a worker returns is plain data (bytes of :mod:`learning.training.train`'s
format, numbers, strings, lists: :func:`learning.training.jobs.run_job_plain`,
:func:`learning.estimation.evaluation.evaluate_plain`), checked and decoded by the
driver with the project's own loaders; no file is ever unpickled. Ray's
transport itself pickles what it carries, which this project cannot change:
the cluster's nodes must be trusted (as Ray's security notes say). The run
folder stays the driver's. A task whose worker process dies is retried (``retries`` times,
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

Ray fails fast. Before ``ray.init`` the pool checks that Ray can work at all:
for a local cluster, that the loopback interface carries a connection (it
does not in a network namespace whose ``lo`` is down, where Ray would retry
its services for minutes); for ``address`` ``HOST:PORT`` or
``ray://HOST:PORT``, that something accepts a connection there. Then
``ray.init`` itself gets :data:`CONNECT_TIMEOUT_S` seconds (the environment
variable ``HLM_RAY_TIMEOUT`` or the ``timeout`` argument replace it). A
failed check or a connection error is one :class:`DistributedError` line (an
``HLMError``: the command lines exit with status 2). A ``ray.init`` still
waiting after the time-out cannot be interrupted (it waits in C++; Ray
itself would end the process a minute later), so the process then writes
one ``PROG: error: ...`` line and exits with status 2. While Ray starts, what its C++ core writes to
the standard error (its retries and time-outs) goes to a log file, which a
failure's message names, not to the terminal.
"""

from __future__ import annotations

import logging
import os
import re
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from hlm.errors import HLMError
from learning.estimation.evaluation import Evaluation, evaluate_plain
from learning.training.jobs import TrainJob, TrainOutcome, run_job_plain

__all__ = ["DistributedError", "RayPool"]


CONNECT_TIMEOUT_S = 60.0
"""Seconds a pool gives Ray to start a local cluster or to reach ``address`` (``HLM_RAY_TIMEOUT``
in the environment replaces it)."""
TIMEOUT_VARIABLE = "HLM_RAY_TIMEOUT"
"""The environment variable that replaces :data:`CONNECT_TIMEOUT_S`."""


class DistributedError(HLMError):
    """Ray is missing, or a cluster cannot be started or reached in time."""


def connect_timeout() -> float:
    """:data:`CONNECT_TIMEOUT_S`, or ``HLM_RAY_TIMEOUT``'s seconds where it is set.

    Raises:
        DistributedError: ``HLM_RAY_TIMEOUT`` is not a positive number.
    """
    text = os.environ.get(TIMEOUT_VARIABLE)
    if text is None:
        return CONNECT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 < value < 1e6:
        raise DistributedError(f"{TIMEOUT_VARIABLE}={text!r}: expected a positive number of seconds")
    return value


def _host_port(address: str) -> tuple[str, int] | None:
    """The host and port of ``HOST:PORT`` or ``ray://HOST:PORT`` (None for other forms, e.g. ``auto``)."""
    match = re.fullmatch(r"(?:ray://)?\[?([^\[\]/]+?)\]?:(\d{1,5})", address.strip())
    if match is None or not 0 < int(match.group(2)) < 65536:
        return None
    return match.group(1), int(match.group(2))


def check_reachable(address: str | None, timeout: float) -> None:
    """Fail at once where Ray cannot work (see the module docstring), instead of Ray's minutes of retries.

    Args:
        address: A cluster's address, or None for a local cluster (the loopback interface is checked).
        timeout: The most seconds a check waits for a connection (at most 10 are used).

    Raises:
        DistributedError: The loopback interface carries no connection, or nothing accepts one at
            the address.
    """
    wait = max(0.1, min(timeout, 10.0))
    if address is None:
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as server:
                server.bind(("127.0.0.1", 0))
                server.listen(1)
                with socket.create_connection(server.getsockname()[:2], timeout=wait):
                    pass
        except OSError as exc:
            raise DistributedError(f"cannot start a local Ray cluster: the loopback interface (127.0.0.1) "
                                   f"carries no connection ({exc}); bring it up (ip link set lo up)"
                                   ) from None
        return
    target = _host_port(address)
    if target is None:
        return
    try:
        with socket.create_connection(target, timeout=wait):
            pass
    except OSError as exc:
        raise DistributedError(f"cannot reach the Ray cluster at {address}: nothing accepts a connection "
                               f"at {target[0]}:{target[1]} within {wait:g} s ({exc})") from None


EXIT_STATUS = 2
"""The exit status of a process whose Ray did not start in time (the command lines' for an HLMError)."""


def _within(seconds: float, what: str, start: Callable[[], None]) -> None:
    """Run ``start`` (``ray.init``) with at most ``seconds``, its standard error in a log file meanwhile.

    ``ray.init`` must run in the main thread (in another one its connections fail), and while it
    waits for its services it stays in C++, where neither an exception nor a signal handler reaches
    it; Ray itself ends the process after a minute of failing to reach them. So a watchdog thread
    ends the process sooner: after ``seconds`` it writes one line, ``PROG: error: ...``, to the
    standard error and exits with :data:`EXIT_STATUS` (Ray's processes end with it).

    Raises:
        DistributedError: ``start`` raised a connection error.
    """
    fd, log = tempfile.mkstemp(prefix="hlm-ray-", suffix=".log")
    sys.stderr.flush()
    saved = os.dup(2)
    os.dup2(fd, 2)
    os.close(fd)
    done = threading.Event()

    def watchdog() -> None:
        if done.wait(seconds):
            return
        prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] not in ("", "-c") else "python"
        message = (f"{prog}: error: {what}: Ray did not start within {seconds:g} s (set {TIMEOUT_VARIABLE} "
                   f"to wait longer; Ray's messages are in {log})\n")
        os.write(saved, message.encode("utf-8", "backslashreplace"))
        os._exit(EXIT_STATUS)

    threading.Thread(target=watchdog, name="ray-init-watchdog", daemon=True).start()
    try:
        start()
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        text = str(exc).strip()
        first = text.splitlines()[0] if text else type(exc).__name__
        raise DistributedError(f"{what}: {first} (Ray's messages are in {log})") from None
    finally:
        done.set()
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
    os.unlink(log)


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
        timeout: Seconds Ray may take to start or connect (default :func:`connect_timeout`).

    Attributes:
        startup_seconds: Seconds ``ray.init`` took.
        owned: Whether this pool started Ray (and :meth:`close` stops it).

    Raises:
        DistributedError: Ray is not installed, or the cluster cannot be started or reached within
            ``timeout`` seconds.
    """

    def __init__(self, workers: int, address: str | None = None, retries: int = 3,
                 timeout: float | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise DistributedError("--workers needs Ray: pip install 'hlm-toolkit[distributed]'") from None
        self._ray = ray
        self.workers = workers
        from learning.adapters.user_env import loaded_modules

        for module in loaded_modules():  # --env FILE.py:NAME: workers cannot import the file's module
            ray.cloudpickle.register_pickle_by_value(module)  # type: ignore[no-untyped-call]
        t0 = time.perf_counter()
        self.owned = not ray.is_initialized()
        if self.owned:
            seconds = connect_timeout() if timeout is None else float(timeout)
            check_reachable(address, seconds)

            def start() -> None:
                if address is None:
                    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                             logging_level=logging.WARNING, _node_ip_address="127.0.0.1")
                else:
                    ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)

            _within(seconds, f"cannot start or reach a Ray cluster ({address or 'local'})", start)
        self.startup_seconds = time.perf_counter() - t0
        self._train = ray.remote(num_cpus=1, max_retries=retries)(run_job_plain)
        self._eval = ray.remote(num_cpus=1, max_retries=retries)(evaluate_plain)
        # A worker imports torch and Stable-Baselines3 with its first task (seconds); one task per
        # CPU makes them do it now, while the driver prepares the first iteration. Not awaited.
        self._warming = [ray.remote(num_cpus=1)(_loaded).remote() for _ in range(workers)]

    def train(self, jobs: Sequence[TrainJob]) -> list[TrainOutcome]:
        """Run the jobs as tasks; their outcomes in the jobs' order, checked
        (:meth:`learning.training.jobs.TrainOutcome.from_plain`)."""
        refs = [self._train.remote(job) for job in jobs]
        results = self._ray.get(refs)
        return [TrainOutcome.from_plain(data, job) for data, job in zip(results, jobs, strict=True)]

    def evaluate(self, calls: Sequence[tuple[Any, ...]]) -> list[Evaluation]:
        """Run :func:`learning.estimation.evaluation.evaluate` once per argument tuple; results in
        order, checked (:meth:`learning.estimation.evaluation.Evaluation.from_plain`)."""
        refs = [self._eval.remote(*args) for args in calls]
        results = self._ray.get(refs)
        return [Evaluation.from_plain(data, f"the evaluation of {getattr(args[2], 'name', '?')!r} by a Ray "
                                      "worker") for data, args in zip(results, calls, strict=True)]

    def close(self) -> None:
        """Stop Ray if this pool started it."""
        if self.owned and self._ray.is_initialized():
            self._ray.shutdown()
