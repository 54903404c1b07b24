"""A run's progress and its final summary, as ``hlm-train`` shows them (and the Python API).

:class:`LiveDisplay` is an :class:`~learning.icrl.loop.Reporter`: on stderr, a bar for the training in
progress and one line per iteration (:func:`format_record`). :func:`summary_lines` is the closing
summary ``hlm-train`` prints after a run: its status, figures, certificate, the thresholds checked
(:func:`verdict_line`) and, for an infeasible end, the reason and what to try, last.
:meth:`learning.icrl.loop.ICRLRun.summary` gives the same lines from Python. This module imports tqdm
(in :class:`LiveDisplay`) and nothing heavier.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from learning.core.config import ICRLConfig
from verification.rounding import beside_fixed, lower_fixed, upper_fixed

if TYPE_CHECKING:
    from learning.runs.records import IterationRecord

__all__ = ["LiveDisplay", "format_record", "horizon_note", "summary_lines", "verdict_line"]


class LiveDisplay:
    """The live progress of a run on stderr: a bar for the training in progress, a line per iteration."""

    def __init__(self, stream: Any = None) -> None:
        from tqdm import tqdm

        self._tqdm = tqdm
        self.stream = stream or sys.stderr
        self.bar: Any = None
        self.last: Mapping[str, Any] | None = None

    def training(self, iteration: int, name: str, done: int, target: int) -> None:
        """Advance (or open) the bar of this iteration's training."""
        if self.bar is None:
            post = ""
            if self.last is not None:
                post = (f"total {self.last['total_steps']:,}, predicted {self.last['predicted']:.3f}, "
                        f"measured {self.last['measured']['rate']:.3f}")
            self.bar = self._tqdm(total=target, desc=f"iteration {iteration:>3}: training {name}",
                                  unit="step", unit_scale=True, leave=False, file=self.stream,
                                  dynamic_ncols=True, postfix=post)
        self.bar.update(done - self.bar.n)

    def iteration(self, record: IterationRecord) -> None:
        """Close the bar and print the iteration's line."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.last = record.to_json()
        self._tqdm.write(format_record(self.last), file=self.stream)


def format_record(record: Mapping[str, Any]) -> str:
    """One line per iteration: trained subsystem, estimates, route, predicted and measured success.

    Estimates, the prediction and the measured rate are point values, rounded to nearest; a lifted
    cap rounds up, and prints as the subsystem's estimate where equal to it
    (:mod:`verification.rounding`).
    """
    m = record["measured"]
    trained = record["trained"]
    head = f"iteration {record['iteration']:>3}"
    if trained:
        head += f" {trained:<4} {record['steps'][trained]:>8,} steps"
        if record.get("restarted"):
            head += " (restarted)"
    else:
        head += " initial" if record["iteration"] == 0 else " (nothing trained)"
    caps = record.get("caps") or {}
    est = " ".join(f"{k}={v:.3f}{'*' if k in caps else ''}" for k, v in record["estimates"].items())
    line = (f"{head} | total {record['total_steps']:>9,} | predicted {record['predicted']:.4f} "
            f"measured {m['rate']:.4f} ({m['successes']}/{m['trials']}) | route {'-'.join(record['route'])}"
            f" | {est}")
    synthesis = record.get("synthesis")
    if synthesis and synthesis.get("spec"):
        line += f" | specified route {'-'.join(synthesis['route'])}"
    cert = record.get("certificate")
    if cert:
        line += f" | {cert['statement']}"
    if record.get("lifted"):
        lifted = ", ".join(f"{n} (was {beside_fixed(c, 'up', record['estimates'][n], 'nearest', 3)})"
                           for n, c in record["lifted"].items())
        line += f" | plateau caps lifted: {lifted}, since with them the task was infeasible"
    if record.get("message"):
        line += f" | {record['message']}"
    return line


def horizon_note(record: Mapping[str, Any]) -> str:
    """Which task each number of a record is about: the measured rollouts' step limit vs the horizons."""
    m = record["measured"]
    cap = m.get("max_steps")
    horizon = m.get("route_horizon")
    each = "each subsystem runs to its exit or its horizon"
    if horizon:
        each += f" (at most {horizon:,} steps on this route)"
    certified = bool(record.get("certificate"))
    if cap is None:
        alike = ("the prediction, the measurement and the certificate" if certified
                 else "the prediction and the measurement")
        return f"task: {each}, for {alike} alike"
    about = "the prediction and the certificate are" if certified else "the prediction is"
    return f"task: the measured rollouts stop after {cap:,} steps in all; {about} about the task where {each}"


def verdict_line(record: Mapping[str, Any]) -> str:
    """Every threshold the stopping rule checked at a record, and whether the run met them all.

    E.g. ``met: certificate P(task) >= 0.991 >= T = 0.99; end-to-end bound 0.93 >= the end-to-end
    threshold 0.2``; ``not met: ...`` where one falls short.
    """
    from learning.runs.records import CheckRecord

    checks = [CheckRecord(**c) for c in record.get("checks") or ()]
    met = bool(checks) and all(c.holds for c in checks)
    return f"{'met' if met else 'not met'}: " + "; ".join(c.describe() for c in checks)


def summary_lines(record: Mapping[str, Any], status: str, config: ICRLConfig, log: str | Path,
                  resume: str | None = None, limit: str = "max_iterations") -> list[str]:
    """The closing summary of a run that ended (or stopped) at ``record``, one string per line.

    The status with the iterations, steps, seconds, prediction and measurement; which task the
    numbers are about (:func:`horizon_note`); the variant; the certificates; the thresholds checked
    (:func:`verdict_line`); for a stopped run how to continue it; the log; and, last, for an
    infeasible end the reason and what to try (the record's ``message``).

    Args:
        record: The run's last record, as JSON data (:meth:`IterationRecord.to_json`).
        status: The run's status (``met``, ``infeasible``, ``budget`` or ``stopped``).
        config: The run's settings.
        log: The run's ``log.jsonl``.
        resume: How to continue a stopped run (default: the Python call).
        limit: What stopped a stopped run (``hlm-train``: ``--max-iterations``).
    """
    m = record["measured"]
    lo, hi = m["ci99"]
    lines = [f"{status}: after {record['iteration']} iterations and {record['total_steps']:,} training "
             f"steps ({record['wall_time']:.0f} s): predicted {record['predicted']:.4f}, measured "
             f"{m['rate']:.4f} (99% interval [{lower_fixed(lo)}, {upper_fixed(hi)}], "
             f"{m['successes']}/{m['trials']}), threshold {config.threshold:g}; "
             f"route {' -> '.join(record['route'])}",
             horizon_note(record)]
    workers = config.workers
    lines.append("variant: " + ("Algorithm 1 (one subsystem trained per iteration)" if workers == 1 else
                                f"parallel ICRL, up to {workers} subsystems trained per iteration"))
    if record.get("certificate"):
        cert = record["certificate"]
        lines.append(f"certificate: {cert['statement']}; route {' -> '.join(cert['route']) or 'none'}")
    if record.get("end_to_end"):
        lines.append(f"end-to-end certificate: {record['end_to_end']['statement']}")
    if record.get("checks"):
        lines.append(verdict_line(record))
    if status == "stopped":
        how = resume or f"ICRLRun.resume({str(Path(log).parent)!r}).run()"
        lines.append(f"stopped after {limit}; continue with: {how}")
    lines.append(f"log: {log}")
    if status == "infeasible":  # last, so that the reason and what to try end the output
        lines.append(f"infeasible: {record.get('message', '')}")
    return lines
