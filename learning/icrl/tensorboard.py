"""ICRL's figures per iteration for TensorBoard (``hlm-train --tensorboard DIR``).

:class:`TensorBoardLog` is a :class:`learning.icrl.loop.Reporter` that writes,
after every committed iteration, at the run's total training steps: the
predicted and the measured task success (with its 99% interval), the
certified bound (and the end-to-end one), each subsystem's estimate and
lower bound, and its training steps, under ``DIR/icrl``. Each subsystem's
PPO training logs itself through Stable-Baselines3's logger, under
``DIR/NAME_1`` (:class:`learning.training.jobs.TrainJob`'s ``tensorboard``), in the
driver or in a Ray worker alike. Needs the ``tensorboard`` package.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from learning.runs.records import IterationRecord

__all__ = ["TensorBoardLog"]


class TensorBoardLog:
    """Writes iteration figures to ``folder/icrl``; passes every call on to ``inner`` (if any)."""

    def __init__(self, folder: str | Path, inner: Any = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(Path(folder) / "icrl"))
        self.inner = inner

    def training(self, iteration: int, name: str, done: int, target: int) -> None:
        """Passed on."""
        if self.inner is not None:
            self.inner.training(iteration, name, done, target)

    def iteration(self, record: IterationRecord) -> None:
        """Write the record's figures at its total steps, then pass it on."""
        step = record.total_steps
        w = self.writer
        w.add_scalar("task/predicted", record.predicted, step)
        w.add_scalar("task/measured", record.measured.rate, step)
        w.add_scalar("task/measured_ci99_low", record.measured.ci99[0], step)
        w.add_scalar("task/measured_ci99_high", record.measured.ci99[1], step)
        if record.certificate is not None:
            w.add_scalar("task/certified", record.certificate.value, step)
        if record.end_to_end is not None:
            w.add_scalar("task/end_to_end", record.end_to_end.value, step)
        for name, value in record.estimates.items():
            w.add_scalar(f"estimate/{name}", value, step)
        for name, value in record.lower.items():
            w.add_scalar(f"lower/{name}", value, step)
        for name, value in record.steps.items():
            w.add_scalar(f"steps/{name}", value, step)
        w.add_scalar("run/iteration", record.iteration, step)
        w.flush()
        if self.inner is not None:
            self.inner.iteration(record)

    def close(self) -> None:
        """Close the event file."""
        self.writer.close()
