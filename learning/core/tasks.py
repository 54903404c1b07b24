"""A subsystem as a training task: where it starts, where it should end, how long it may take.

:class:`SubsystemTask` is what training (:mod:`learning.training.train`), the
subsystem's training environment (:mod:`learning.estimation.subtask`) and its
evaluation (:mod:`learning.estimation.estimate`) need of a subsystem: its entry states,
exit states, avoid states and horizon as explicit environment states. The model file's
:class:`hlm.model.Subsystem` names conditions instead; :func:`subsystem_tasks`
resolves them. This module imports nothing of the learning stack, so every
learning module may import it.
"""

from __future__ import annotations

from dataclasses import dataclass

from hlm.model import Condition, Model, State


@dataclass(frozen=True)
class SubsystemTask:
    """A subsystem's entry and exit states and horizon (any environment's states).

    Attributes:
        name: The subsystem's name.
        entry_states: Where it starts (the listed states of its entry conditions; empty for regions).
        exit_states: Where it should end (the listed states of its exit condition; empty for a region).
        horizon: Steps it may take.
        entry_conditions: The model file's entry conditions (listed states or regions), if known.
        exit_condition: The model file's exit condition, if known.
        avoid_states: Where the subsystem fails (the listed states of its avoid condition; empty
            for a region or without one): an episode that enters one before the exit ends there,
            unsuccessful, as in a failure state.
        avoid_condition: The model file's avoid condition (listed states or a region), or None.
            A region avoid set is known by this only (test membership with
            :meth:`learning.core.adapter.EnvAdapter.contains`).
    """

    name: str
    entry_states: tuple[State, ...]
    exit_states: tuple[State, ...]
    horizon: int
    entry_conditions: tuple[Condition, ...] = ()
    exit_condition: Condition | None = None
    avoid_states: tuple[State, ...] = ()
    avoid_condition: Condition | None = None

    @property
    def conditions(self) -> tuple[Condition, ...]:
        """Its known conditions: entry, exit and avoid."""
        return (*self.entry_conditions, *(c for c in (self.exit_condition, self.avoid_condition)
                                          if c is not None))

    @property
    def has_regions(self) -> bool:
        """Whether an entry or exit condition is a region (its states cannot be listed).

        A region avoid condition does not count: the entry states are still listed (estimates per
        entry state), and :attr:`avoid_region` says it.
        """
        conditions = (*self.entry_conditions, *((self.exit_condition,) if self.exit_condition else ()))
        return any(getattr(c, "region", None) is not None for c in conditions)

    @property
    def avoid_region(self) -> bool:
        """Whether the avoid condition is a region (``avoid_states`` is then empty)."""
        return getattr(self.avoid_condition, "region", None) is not None


def subsystem_tasks(spec: Model) -> tuple[SubsystemTask, ...]:
    """Each subsystem's task: entry states (union of its entry conditions), exit states, avoid
    states and horizon."""
    out = []
    for sub in spec.subsystems:
        entry = tuple(dict.fromkeys(x for c in sub.entry for x in spec.conditions[c].states))
        avoid = None if sub.avoid is None else spec.conditions[sub.avoid]
        out.append(SubsystemTask(sub.name, entry, spec.conditions[sub.exit].states, sub.horizon,
                                 tuple(spec.conditions[c] for c in sub.entry), spec.conditions[sub.exit],
                                 avoid_states=() if avoid is None else avoid.states, avoid_condition=avoid))
    return tuple(out)
