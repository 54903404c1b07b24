"""Frozen types that describe a collection of subsystems (the model file's content).

A *state* of the environment is a scalar or a tuple of scalars; YAML lists
become tuples, so ``[1, 1, 0]`` is the state ``(1, 1, 0)``. A *condition* is a
named, non-empty set of states. A *subsystem* has entry conditions (their
union is its entry set), one exit condition, a horizon and optional success
figures: a point probability, rollout counts (pooled or per entry state) and a
cap (its training budget is spent).

These records hold no derived structure beyond name indexes; the high-level
model built from them lives in :mod:`hlm.build`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

Scalar = int | float | str | bool
State = Scalar | tuple[Scalar, ...]


@dataclass(frozen=True)
class Condition:
    """A named set of environment states.

    Attributes:
        name: The condition's name in the model file.
        states: The states, in file order, without repeats.
    """

    name: str
    states: tuple[State, ...]
    state_set: frozenset[State] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "state_set", frozenset(self.states))


@dataclass(frozen=True)
class RolloutCounts:
    """Outcomes of rollouts of a subsystem's policy.

    Attributes:
        successes: Rollouts that reached the exit set within the horizon.
        trials: Rollouts run.
        state: The entry state the rollouts started from, or None when the
            counts are pooled over the entry set.
    """

    successes: int
    trials: int
    state: State | None = None

    @property
    def success_rate(self) -> float:
        """successes / trials (0.0 when no trials were run)."""
        return self.successes / self.trials if self.trials else 0.0


@dataclass(frozen=True)
class Subsystem:
    """One RL subsystem: where it may start, where it should end, and how well it does.

    Attributes:
        name: Unique name.
        entry: Names of the entry conditions; the entry set is their union.
        exit: Name of the exit condition.
        horizon: Steps the subsystem may take (positive).
        success_prob: Point estimate of the success probability, if given.
        rollouts: Rollout counts, pooled (one record with state None) or per
            entry state.
        max_success_prob: Upper cap on the success probability (training
            budget exhausted), if given.
    """

    name: str
    entry: tuple[str, ...]
    exit: str
    horizon: int
    success_prob: float | None = None
    rollouts: tuple[RolloutCounts, ...] = ()
    max_success_prob: float | None = None

    @property
    def estimate(self) -> float | None:
        """The success probability to use: success_prob, else the pooled rollout rate."""
        if self.success_prob is not None:
            return self.success_prob
        trials = sum(r.trials for r in self.rollouts)
        if trials:
            return sum(r.successes for r in self.rollouts) / trials
        return None


@dataclass(frozen=True)
class Model:
    """The content of a model file.

    Attributes:
        name: The model's name.
        initial: The environment's initial state.
        target: Name of the condition that is the task's target set.
        conditions: Conditions by name, in file order.
        subsystems: Subsystems in file order.
        threshold: The task's required probability, if the file gives one.
        source: Where the model came from (a path or ``<string>``).
        lines: Line of each dotted path in the file, for messages.
    """

    name: str
    initial: State
    target: str
    conditions: Mapping[str, Condition]
    subsystems: tuple[Subsystem, ...]
    threshold: float | None = None
    source: str = "<string>"
    lines: Mapping[str, int] = field(default_factory=dict, compare=False, repr=False)
    subsystem_index: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "conditions", MappingProxyType(dict(self.conditions)))
        object.__setattr__(self, "lines", MappingProxyType(dict(self.lines)))
        object.__setattr__(
            self, "subsystem_index",
            MappingProxyType({s.name: i for i, s in enumerate(self.subsystems)}),
        )

    def subsystem(self, name: str) -> Subsystem:
        """The subsystem called ``name`` (KeyError if there is none)."""
        return self.subsystems[self.subsystem_index[name]]

    def entry_set(self, subsystem: Subsystem) -> frozenset[State]:
        """The union of the subsystem's entry conditions."""
        out: set[State] = set()
        for name in subsystem.entry:
            out |= self.conditions[name].state_set
        return frozenset(out)

    def line_of(self, path: str) -> int | None:
        """Line of ``path`` in the source file, or of its nearest recorded parent."""
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path.rpartition(".")[0]
        return None
