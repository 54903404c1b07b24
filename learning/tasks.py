"""A subsystem as a training task: where it starts, where it should end, how long it may take.

:class:`SubsystemTask` is what training (:mod:`learning.train`), the
subsystem's training environment (:mod:`learning.subtask`) and its
evaluation (:mod:`learning.estimate`) need of a subsystem: its entry states,
exit states and horizon as explicit environment states. The model file's
:class:`hlm.model.Subsystem` names conditions instead; :func:`subsystem_tasks`
resolves them. This module imports nothing of the learning stack, so every
learning module may import it.
"""

from __future__ import annotations

from dataclasses import dataclass

from hlm.model import Model, State


@dataclass(frozen=True)
class SubsystemTask:
    """A subsystem's entry and exit states and horizon (any environment's states).

    Attributes:
        name: The subsystem's name.
        entry_states: Where it starts.
        exit_states: Where it should end.
        horizon: Steps it may take.
    """

    name: str
    entry_states: tuple[State, ...]
    exit_states: tuple[State, ...]
    horizon: int


def subsystem_tasks(spec: Model) -> tuple[SubsystemTask, ...]:
    """Each subsystem's task: entry states (union of its entry conditions), exit states and horizon."""
    out = []
    for sub in spec.subsystems:
        entry = tuple(dict.fromkeys(x for c in sub.entry for x in spec.conditions[c].states))
        out.append(SubsystemTask(sub.name, entry, spec.conditions[sub.exit].states, sub.horizon))
    return tuple(out)
