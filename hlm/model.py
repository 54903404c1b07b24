"""Frozen types that describe a collection of subsystems (the model file's content).

A *state* of the environment is a scalar or a tuple of scalars; YAML lists
become tuples, so ``[1, 1, 0]`` is the state ``(1, 1, 0)``. A *condition* is a
named, non-empty set of states: listed one by one, or, in a model that names
its state's coordinates (``state: [x, y, vx, vy]``), a *region*
(:class:`hlm.regions.Region`: a product of closed balls and boxes over those
coordinates). A *subsystem* has entry conditions (their union is its entry
set), one exit condition, a horizon, an optional avoid condition (its episode fails on
entering that set before the exit) and optional success figures: a point
probability, rollout counts (pooled or per entry state), exact values per
entry state (the policy's success probability there, computed on a known
MDP) and a cap (its training budget is spent). A subsystem taken from a
subsystem library (:mod:`hlm.library`) keeps where it came from
(:class:`Origin`).

These records hold no derived structure beyond name indexes; the high-level
model built from them lives in :mod:`hlm.build`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import cast

import numpy as np

from hlm.errors import UndecidableRelationError
from hlm.numbers import exact_ratio
from hlm.regions import Region, Relation
from hlm.task import Task

Scalar = int | float | str | bool
State = Scalar | tuple[Scalar, ...]


@dataclass(frozen=True)
class Condition:
    """A named set of environment states: listed, or a region.

    Attributes:
        name: The condition's name in the model file.
        states: The listed states, in file order, without repeats (``()`` for a region).
        region: The region, for a region condition; None for listed states.
    """

    name: str
    states: tuple[State, ...]
    region: Region | None = None
    state_set: frozenset[State] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "state_set", frozenset(self.states))

    def contains(self, points: np.ndarray | Sequence[float] | Sequence[Sequence[float]] | State
                 ) -> np.ndarray:
        """Which points lie in the condition.

        A region decides in floating point (:meth:`Region.contains`, closed sets); listed
        states decide by equality (``1 == 1.0``), row by row.

        Args:
            points: An (n, d) array or sequence of points, or one point (a sequence of
                numbers, or any single state of a listed condition).

        Returns:
            A boolean array of shape (n,) ((1,) for one point).
        """
        if self.region is not None:
            return self.region.contains(cast(np.ndarray, points))
        rows: list[State]
        if isinstance(points, np.ndarray):
            values = points.tolist()
            rows = ([tuple(r) for r in values] if points.ndim == 2
                    else [tuple(values)] if points.ndim == 1 else [values])
        elif isinstance(points, list | tuple) and points and isinstance(points[0], list | tuple | np.ndarray):
            rows = [tuple(np.asarray(p).tolist()) for p in points]
        else:
            rows = [tuple(points) if isinstance(points, list | tuple) else cast(State, points)]
        return np.fromiter((x in self.state_set for x in rows), dtype=bool, count=len(rows))

    def contains_state(self, state: State) -> bool:
        """Whether one state lies in the condition, decided exactly (rational arithmetic for a region).

        A state that is not a tuple of numbers of the region's dimension lies in no region.
        """
        if self.region is None:
            return state in self.state_set
        point = as_point(state, self.region.dim)
        return point is not None and self.region.contains_exact(point)

    def relation(self, other: Condition) -> Relation:
        """How this condition's set relates to ``other``'s, decided exactly.

        Two regions: :meth:`Region.relation`; a region and listed states: by exact
        membership of each listed state (:meth:`Region.relation_to_points`; a state that is
        no point of the region's space lies outside it); two lists: set comparison.

        Raises:
            hlm.errors.UndecidableRelationError: Two regions whose relation the exact
                tests cannot decide.
        """
        if self.region is not None and other.region is not None:
            return self.region.relation(other.region)
        if self.region is not None:
            return _region_vs_states(self.region, other.states)
        if other.region is not None:
            return _FLIP[_region_vs_states(other.region, self.states)]
        a, b = self.state_set, other.state_set
        if a == b:
            return "equal"
        if a < b:
            return "subset"
        if a > b:
            return "superset"
        return "overlap" if a & b else "disjoint"

    def same_set(self, other: Condition) -> bool:
        """Whether the two conditions hold the same states (exactly; False where undecidable)."""
        try:
            return self.relation(other) == "equal"
        except UndecidableRelationError:
            return False


_FLIP: dict[Relation, Relation] = {"equal": "equal", "subset": "superset", "superset": "subset",
                                   "disjoint": "disjoint", "overlap": "overlap"}


def as_point(state: State, dim: int) -> tuple[float, ...] | None:
    """The state as a point of R^dim (a tuple of dim numbers, booleans excluded), else None."""
    if isinstance(state, tuple) and len(state) == dim and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in state):
        return tuple(float(v) for v in state)
    return None


def _region_vs_states(region: Region, states: Sequence[State]) -> Relation:
    """How a region relates to a non-empty list of states (states that are no points lie outside)."""
    points = [p for p in (as_point(x, region.dim) for x in states) if p is not None]
    if not points:
        return "disjoint"
    rel = region.relation_to_points(points)
    if len(points) == len(states):
        return rel
    # Some states lie outside the region's space: the list is larger than its points.
    larger: dict[Relation, Relation] = {"equal": "subset", "superset": "overlap"}
    return larger.get(rel, rel)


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
class Origin:
    """Where a subsystem taken from a library comes from (the model file's ``{from: LIB}``).

    Attributes:
        library: The model file's name for the library.
        file: The library file.
        name: The subsystem's name in the library.
        steps: Training steps the library's policy took.
        estimator: How its figures were obtained: ``exact`` (values on the known MDP) or
            ``rollouts``.
        actions: ``greedy`` (each state's most likely action) or ``sampled`` (the policy's
            distribution).
        policy: The policy file (a path), or None.
        trainer: The trainer file (a path), or None.
        training: Settings the trainer was made with (its observation encoding, ...).
        estimate_rollouts: The counts behind the library's estimate. They chose the policy,
            so they give an estimate, never a bound (certificates do not use them).
        cap_reason: Why the library capped the subsystem (``n_max``, ``plateau``, ...), or None.
        library_sha256: The library's content digest (:func:`hlm.library.library_digest`), or None.
        library_sealed: Whether the library file recorded that digest (False: written before
            digests, so edits of its figures would go unnoticed).
    """

    library: str
    file: str
    name: str
    steps: int
    estimator: str
    actions: str
    policy: str | None = None
    trainer: str | None = None
    training: Mapping[str, object] = field(default_factory=dict)
    estimate_rollouts: tuple[RolloutCounts, ...] = ()
    cap_reason: str | None = None
    library_sha256: str | None = None
    library_sealed: bool = False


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
        exact_values: Per entry state, the exact success probability there (computed on a
            known MDP); ``()`` if none.
        origin: The library the subsystem was taken from, or None.
        avoid: Name of the avoid condition, or None: an episode that enters that set before
            the exit fails there (the set absorbs, as a failure state does). The loader keeps it
            disjoint from the exit set and from the entry set.
    """

    name: str
    entry: tuple[str, ...]
    exit: str
    horizon: int
    success_prob: float | None = None
    rollouts: tuple[RolloutCounts, ...] = ()
    max_success_prob: float | None = None
    exact_values: tuple[tuple[State, float], ...] = ()
    origin: Origin | None = None
    avoid: str | None = None

    @property
    def estimate(self) -> float | None:
        """The success probability to use: success_prob, else the least exact value, else the
        pooled rollout rate (an :class:`hlm.numbers.Exact` of successes/trials)."""
        if self.success_prob is not None:
            return self.success_prob
        if self.exact_values:
            return min(v for _, v in self.exact_values)
        trials = sum(r.trials for r in self.rollouts)
        if trials:
            return exact_ratio(sum(r.successes for r in self.rollouts), trials)
        return None


@dataclass(frozen=True)
class Model:
    """The content of a model file.

    Attributes:
        name: The model's name.
        initial: The environment's initial state.
        target: Name of the condition that is the task's target set; ``""`` in a model whose task
            is a formula (``task``).
        conditions: Conditions by name, in file order.
        subsystems: Subsystems in file order.
        threshold: The task's required probability, if the file gives one.
        source: Where the model came from (a path or ``<string>``).
        lines: Line of each dotted path in the file, for messages.
        coordinates: The names of the state's coordinates (the file's ``state:``), or
            None; a model with region conditions has them, and its states are tuples
            of that many numbers.
        libraries: The subsystem libraries the file names (``library:``), name to file.
        environment: The environment the libraries' subsystems were trained on (their
            ``environment`` record, equal across libraries), or None without libraries.
        task: The task as a co-safe LTL formula over condition names (the file's ``task:``,
            :mod:`hlm.task`), or None in a model with ``target:``.
    """

    name: str
    initial: State
    target: str
    conditions: Mapping[str, Condition]
    subsystems: tuple[Subsystem, ...]
    threshold: float | None = None
    source: str = "<string>"
    lines: Mapping[str, int] = field(default_factory=dict, compare=False, repr=False)
    coordinates: tuple[str, ...] | None = None
    libraries: Mapping[str, str] = field(default_factory=dict)
    environment: Mapping[str, object] | None = None
    task: Task | None = None
    subsystem_index: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "conditions", MappingProxyType(dict(self.conditions)))
        object.__setattr__(self, "lines", MappingProxyType(dict(self.lines)))
        object.__setattr__(self, "libraries", MappingProxyType(dict(self.libraries)))
        object.__setattr__(
            self, "subsystem_index",
            MappingProxyType({s.name: i for i, s in enumerate(self.subsystems)}),
        )

    def subsystem(self, name: str) -> Subsystem:
        """The subsystem called ``name`` (KeyError if there is none)."""
        return self.subsystems[self.subsystem_index[name]]

    @property
    def has_regions(self) -> bool:
        """Whether some condition is a region."""
        return any(c.region is not None for c in self.conditions.values())

    def entry_set(self, subsystem: Subsystem) -> frozenset[State]:
        """The listed states of the subsystem's entry conditions (their union).

        This is the whole entry set when every entry condition lists its states. A region
        entry condition holds uncountably many states and contributes none here: use
        :meth:`in_entry_set` (or :meth:`entry_has_region`) for those.
        """
        out: set[State] = set()
        for name in subsystem.entry:
            out |= self.conditions[name].state_set
        return frozenset(out)

    def entry_has_region(self, subsystem: Subsystem) -> bool:
        """Whether some entry condition of the subsystem is a region."""
        return any(self.conditions[name].region is not None for name in subsystem.entry)

    def in_entry_set(self, subsystem: Subsystem, state: State) -> bool:
        """Whether ``state`` lies in the subsystem's entry set (any entry condition), decided exactly."""
        return any(self.conditions[name].contains_state(state) for name in subsystem.entry)

    def line_of(self, path: str) -> int | None:
        """Line of ``path`` in the source file, or of its nearest recorded parent."""
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path.rpartition(".")[0]
        return None
