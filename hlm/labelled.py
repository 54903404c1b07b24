"""The labelled HLM of a model whose task is a formula (``task:``, :mod:`hlm.task`).

A run of the composed system is the sequence of HLM states it visits: it starts in the class of
the initial state, and each subsystem moves it to the class of its exit set (success) or to the
failure state. The states the system can be in when a subsystem may start are the initial state
and the exit sets, so those are what is classified: two of them are in one class when the same
subsystems may start there and they lie in the same conditions of the formula. A class where no
subsystem starts is *absorbing* (kind ``end``): the run stays there for ever, as it does in the
failure state (kind ``fail``), which lies in no condition (where a subsystem failed is not
known). An HLM state *satisfies* atom ``a`` when its states lie in condition ``a``.

For this to be well defined every exit set must lie inside or outside every entry set and every
condition the formula names; an exit set that partly overlaps one is a located composability
error naming both. Listed conditions are compared state by state; in a model with region
conditions the sets are related exactly (:meth:`hlm.model.Condition.relation`).

The task's probability is the probability that the run's sequence of HLM states satisfies the
formula: what Storm and PRISM compute for ``Pmax=? [ FORMULA ]`` on the exported MDP
(:func:`verification.prism.labelled_to_prism`) with the atoms as labels; the product with the
formula's automaton (:mod:`verification.product`) computes it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

import numpy as np

from hlm.build import ParamValues, exact_subsystem_params, subsystem_params
from hlm.errors import (
    ModelFileError,
    ModelValidationError,
    NotComposableError,
    ParameterError,
    UndecidableRelationError,
)
from hlm.io import format_state
from hlm.model import Condition, Model, State
from hlm.task import Task

ClassKind = Literal["inner", "end", "fail"]


@dataclass(frozen=True)
class LabelledState:
    """One state of the labelled HLM.

    Attributes:
        index: Position in :attr:`LabelledHLM.states`.
        kind: ``inner`` (some subsystem may start), ``end`` (absorbing: none may) or ``fail``.
        available: Indices of the subsystems that may start here, in file order.
        labels: The formula's atoms (condition names) this state satisfies.
        sets: What makes up the class: ``initial`` and the exit conditions, in file order.
    """

    index: int
    kind: ClassKind
    available: tuple[int, ...]
    labels: frozenset[str]
    sets: tuple[str, ...]
    names: tuple[str, ...] = field(repr=False, compare=False)

    @property
    def label(self) -> str:
        """A short name: the available subsystems (``{c0,c1}``), ``end`` or ``fail``, then the atoms."""
        head = ("{" + ",".join(self.names[c] for c in self.available) + "}") if self.kind == "inner" \
            else self.kind
        return head + (" [" + ", ".join(sorted(self.labels)) + "]" if self.labels else "")


@dataclass(frozen=True)
class LabelledHLM:
    """The HLM of a ``task:`` model: classes labelled with the formula's atoms.

    Attributes:
        model: The model.
        task: Its task.
        subsystems: Subsystem names in file order; parameter vectors use this order.
        states: The classes: inner ones (the initial one first where it is inner), absorbing
            ones, then the failure state.
        initial: Index of the initial state's class.
        fail: Index of the failure state.
        succ: succ(c) for every subsystem index c.
    """

    model: Model
    task: Task
    subsystems: tuple[str, ...]
    states: tuple[LabelledState, ...]
    initial: int
    fail: int
    succ: tuple[int, ...]
    index: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        known = self.model.subsystem_index  # the model's own index, when the names are its own
        index = known if len(known) == len(self.subsystems) and tuple(known) == self.subsystems else \
            {n: i for i, n in enumerate(self.subsystems)}
        object.__setattr__(self, "index", index)

    @property
    def n_states(self) -> int:
        """Number of states, absorbing and failure included."""
        return len(self.states)

    def params(self, values: ParamValues) -> np.ndarray:
        """Success probabilities in subsystem order (:meth:`hlm.build.HighLevelModel.params`)."""
        return subsystem_params(self.subsystems, self.index, values)

    def exact_params(self, values: ParamValues) -> tuple[Fraction, ...]:
        """The success probabilities as exact rationals, numbers as written
        (:meth:`hlm.build.HighLevelModel.exact_params`)."""
        return exact_subsystem_params(self.subsystems, self.index, values)

    def written_estimates(self) -> dict[str, float]:
        """The model file's estimates as written (:meth:`hlm.build.HighLevelModel.written_estimates`)."""
        values = {s.name: s.estimate for s in self.model.subsystems}
        missing = [n for n, v in values.items() if v is None]
        if missing:
            raise ParameterError(f"{self.model.source}: no success_prob or rollouts for "
                                 f"{', '.join(missing)}; give one for every subsystem")
        return {n: v for n, v in values.items() if v is not None}


def _problem(spec: Model, sub: str, msg: str) -> ModelFileError:
    path = f"subsystems.{sub}.exit"
    return NotComposableError(msg, file=spec.source, path=path, line=spec.line_of(path))


def _listed_keys(spec: Model, task: Task, exits: Sequence[str]
                 ) -> tuple[dict[str, tuple[frozenset[int], frozenset[str]]], list[ModelFileError]]:
    """Per exit condition the (subsystems, atoms) of its states, which must all agree."""
    subs = spec.subsystems
    entry_subs: dict[str, list[int]] = {}
    for c, s in enumerate(subs):
        for e in s.entry:
            entry_subs.setdefault(e, []).append(c)
    relevant: set[State] = {spec.initial}
    for e in exits:
        relevant.update(spec.conditions[e].states)
    inside: dict[State, list[str]] = {}
    for e in entry_subs:
        for x in spec.conditions[e].states:
            if x in relevant:
                inside.setdefault(x, []).append(e)
    mask: dict[State, int] = {}
    for bit, a in enumerate(task.atoms):
        for x in spec.conditions[a].states:
            if x in relevant:
                mask[x] = mask.get(x, 0) | (1 << bit)
    made: dict[tuple[tuple[str, ...], int], tuple[frozenset[int], frozenset[str]]] = {}
    atom_sets: dict[int, frozenset[str]] = {}
    no_entry: tuple[str, ...] = ()

    def key(x: State) -> tuple[frozenset[int], frozenset[str]]:
        raw = (tuple(inside.get(x, no_entry)), mask.get(x, 0))
        out = made.get(raw)
        if out is None:
            m = raw[1]
            atoms = atom_sets.get(m)
            if atoms is None:
                atoms = atom_sets[m] = frozenset(a for bit, a in enumerate(task.atoms) if m >> bit & 1)
            where = raw[0]
            subs_in = frozenset(entry_subs[where[0]]) if len(where) == 1 else \
                frozenset(c for e in where for c in entry_subs[e])
            out = made[raw] = (subs_in, atoms)
        return out

    keys: dict[str, tuple[frozenset[int], frozenset[str]]] = {"": key(spec.initial)}
    problems: list[ModelFileError] = []
    owner = {s.exit: s.name for s in reversed(subs)}
    for e in exits:
        states = spec.conditions[e].states
        k0 = key(states[0])
        keys[e] = k0
        for x in states[1:]:
            kx = key(x)
            if kx == k0:
                continue
            sub = owner[e]
            if kx[0] != k0[0]:
                d = min(kx[0] ^ k0[0])
                inner, outer = (x, states[0]) if d in kx[0] else (states[0], x)
                problems.append(_problem(spec, sub, (
                    f"'{sub}' and '{subs[d].name}' are not composable: the exit set of '{sub}' ('{e}') "
                    f"partly overlaps the entry set of '{subs[d].name}' (state {format_state(inner)} is "
                    f"in both, {format_state(outer)} only in the exit set)")))
            else:
                a = min(kx[1] ^ k0[1])
                inner, outer = (x, states[0]) if a in kx[1] else (states[0], x)
                problems.append(_problem(spec, sub, (
                    f"the exit set of '{sub}' ('{e}') partly overlaps the condition '{a}' that the task "
                    f"names (state {format_state(inner)} is in both, {format_state(outer)} only in the "
                    "exit set); it must lie inside or outside every condition of the formula")))
            break
    return keys, problems


def _region_keys(spec: Model, task: Task, exits: Sequence[str]
                 ) -> tuple[dict[str, tuple[frozenset[int], frozenset[str]]], list[ModelFileError]]:
    """:func:`_listed_keys` for a model with region conditions: exact set relations."""
    subs = spec.subsystems
    conds = spec.conditions
    problems: list[ModelFileError] = []
    owner = {s.exit: s.name for s in reversed(subs)}

    def inside(e: str, other: Condition, what: str) -> bool | None:
        try:
            rel = conds[e].relation(other)
        except UndecidableRelationError as exc:
            problems.append(_problem(spec, owner[e], f"whether the exit set of '{owner[e]}' ('{e}') lies in "
                                     f"{what} cannot be decided exactly: {exc}"))
            return None
        if rel in ("equal", "subset"):
            return True
        if rel == "disjoint":
            return False
        problems.append(_problem(spec, owner[e], f"the exit set of '{owner[e]}' ('{e}') partly overlaps "
                                 f"{what}; it must lie inside or outside it"))
        return None

    x0 = spec.initial
    keys = {"": (frozenset(c for c, s in enumerate(subs) if spec.in_entry_set(s, x0)),
                 frozenset(a for a in task.atoms if conds[a].contains_state(x0)))}
    for e in exits:
        m = [c for c, s in enumerate(subs)
             if any(inside(e, conds[n], f"the entry set of '{s.name}' ('{n}')") for n in s.entry)]
        atoms = [a for a in task.atoms if inside(e, conds[a], f"the condition '{a}' that the task names")]
        keys[e] = (frozenset(m), frozenset(atoms))
    return keys, problems


def build_labelled_hlm(spec: Model) -> LabelledHLM:
    """The labelled HLM of a ``task:`` model (module docstring).

    Raises:
        ModelValidationError: Some exit set partly overlaps an entry set or a condition of the
            formula (every such problem, each naming both).
        ValueError: The model has no ``task:``.
    """
    task = spec.task
    if task is None:
        raise ValueError("build_labelled_hlm needs a model with task:; a target: model has build_hlm")
    subs = spec.subsystems
    exits = list(dict.fromkeys(s.exit for s in subs))
    keys, problems = (_region_keys if spec.has_regions else _listed_keys)(spec, task, exits)
    if problems:
        raise ModelValidationError(problems)
    # Classes: inner ones in order of first appearance (the initial state's first), then absorbing.
    order = ["", *exits]
    inner = [k for k in dict.fromkeys(keys[s] for s in order) if k[0]]
    end = [k for k in dict.fromkeys(keys[s] for s in order) if not k[0]]
    number = {k: i for i, k in enumerate(inner + end)}
    sets: dict[int, list[str]] = {}
    for s in order:
        sets.setdefault(number[keys[s]], []).append(s or "initial")
    names = tuple(s.name for s in subs)
    states = [LabelledState(i, "inner" if k[0] else "end", tuple(sorted(k[0])), k[1], tuple(sets[i]), names)
              for i, k in enumerate(inner + end)]
    fail = len(states)
    states.append(LabelledState(fail, "fail", (), frozenset(), (), names))
    class_of_exit = {e: number[keys[e]] for e in exits}
    return LabelledHLM(model=spec, task=task, subsystems=names, states=tuple(states),
                       initial=number[keys[""]], fail=fail,
                       succ=tuple(map(class_of_exit.__getitem__, (s.exit for s in subs))))
