"""What an ICRL run keeps per subsystem between iterations: :class:`SubsystemProgress`.

The loop (:mod:`learning.icrl.loop`) updates it after every training and
evaluation; the run folder (:mod:`learning.runs.run_folder`) saves it in the
checkpoint as :meth:`SubsystemProgress.to_json` and reads it back with
:meth:`SubsystemProgress.from_json`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from hlm.model import State
from learning.runs.records import plain, tupled


@dataclass
class SubsystemProgress:
    """What the run keeps per subsystem (mutable; saved in ``state.json``).

    Attributes:
        name: The subsystem.
        steps: Training steps spent on it.
        estimate: Its current estimate (of the policy in use): what the run
            measured, or the model file's guess with ``start_from_file`` until
            the run has measured something better.
        measured: The value the run itself measured for the policy in use (exact
            or a rollout rate); certificates use only such values.
        entry_values: Per entry state, the estimate's value there.
        counts: Rollout counts behind the estimate (rollout estimator).
        best: The best value evaluated so far.
        history: The value evaluated after each training (for plateau capping).
        cap: Its cap, once capped (its budget is spent or it stopped improving).
        cap_reason: ``n_max``, ``plateau``, ``optimal`` or ``file``.
        optimum: The best value any policy attains (white-box), if computed.
        restarts: How often its trainer was restarted from a fresh network.
        since_start: Trainings since its trainer was (re)started.
        trainer_file: Its trainer's zip, relative to the run folder.
        policy_file: The table of the policy in use (``.npz``), relative to the run folder.
        reused_steps: Steps a reused subsystem's policy took before this run (they count
            towards its budget, not towards this run's steps).
        lifted: Whether a plateau cap of it was lifted (the task turned out to need more from
            it); it is not capped for a plateau again, only at N_max.
    """

    name: str
    steps: int = 0
    estimate: float = 0.0
    measured: float | None = None
    entry_values: list[tuple[State, float]] = field(default_factory=list)
    counts: list[tuple[int, int]] = field(default_factory=list)
    best: float | None = None
    history: list[float] = field(default_factory=list)
    cap: float | None = None
    cap_reason: str | None = None
    optimum: float | None = None
    restarts: int = 0
    since_start: int = 0
    trainer_file: str = ""
    policy_file: str = ""
    reused_steps: int = 0
    lifted: bool = False

    @property
    def policy_steps(self) -> int:
        """Training steps behind the subsystem's policy: this run's and those before it."""
        return self.steps + self.reused_steps

    def to_json(self) -> dict[str, Any]:
        """Every field as JSON data (states and counts as lists)."""
        return {k: plain(v) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SubsystemProgress:
        """The progress of :meth:`to_json`'s data.

        Raises:
            KeyError: No ``entry_values`` or ``counts``.
            TypeError: An unknown field, or no ``name``.
        """
        return cls(**{**data, "entry_values": [(tupled(x), v) for x, v in data["entry_values"]],
                      "counts": [(k, t) for k, t in data["counts"]]})
