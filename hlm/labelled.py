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

:func:`build_labelled_hlm` works on integer ids, as :func:`hlm.build.build_hlm` does: every
state the conditions name is numbered once (:func:`hlm.build._condition_members`), the sorted
(state, subsystem) pairs of the entry sets and a bit mask of the formula's atoms give every
state's key, and the classes, the composability check and succ(c) are array operations; its
states (:class:`LabelledState`) are made when first read. Where some exit set is not composable
(or the model is unusual: unknown names, empty or region conditions) the plain construction,
:func:`_build_labelled_reference`, builds it or reports every problem; the tests hold the two to
the same labelled HLM. Complexity: O(sum of condition sizes + (state, subsystem) pairs), plus a
sort of the pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import InitVar, dataclass, field
from fractions import Fraction
from itertools import chain
from operator import attrgetter
from typing import Literal

import numpy as np

from hlm.build import (
    LazyStates,
    ParamValues,
    _blocks,
    _condition_members,
    _first_appearance,
    _gc_paused,
    _key_ids,
    _look_up,
    exact_subsystem_params,
    subsystem_params,
)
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


class _LabelledStates(LazyStates[LabelledState]):
    """The states of :func:`build_labelled_hlm`, each made when it is first read, then kept
    (as :class:`hlm.build._ClassStates`: checking a large model reads few of them, or none).
    Equal to any sequence of equal states (a tuple included), in order."""

    __slots__ = ("_atoms", "_choice_bounds", "_choices", "_labels", "_masks", "_n_inner", "_names",
                 "_set_bounds", "_set_names", "_sets")

    def __init__(self, names: tuple[str, ...], n_inner: int, choices: np.ndarray, choice_bounds: np.ndarray,
                 masks: np.ndarray, atoms: tuple[str, ...], sets: np.ndarray, set_bounds: np.ndarray,
                 set_names: Sequence[str]) -> None:
        """Class j (inner for ``j < n_inner``, else absorbing): subsystems
        ``choices[choice_bounds[j]:choice_bounds[j + 1]]`` (inner ones), atoms the bits of
        ``masks[j]`` over ``atoms``, sets ``set_names[i]`` for i in
        ``sets[set_bounds[j]:set_bounds[j + 1]]``; the failure state last."""
        n_classes = masks.size
        self._made: list[LabelledState | None] = [None] * n_classes
        self._made.append(LabelledState(n_classes, "fail", (), frozenset(), (), names))
        self._names, self._n_inner, self._atoms = names, n_inner, atoms
        self._choices, self._choice_bounds = choices, choice_bounds
        self._masks, self._sets, self._set_bounds, self._set_names = masks, sets, set_bounds, set_names
        self._labels: dict[int, frozenset[str]] = {}

    def _make(self, j: int) -> LabelledState:
        m = int(self._masks[j])
        labels = self._labels.get(m)
        if labels is None:
            labels = self._labels[m] = frozenset(a for bit, a in enumerate(self._atoms) if m >> bit & 1)
        inner = j < self._n_inner
        cb, sb = self._choice_bounds, self._set_bounds
        available = tuple(self._choices[cb[j]:cb[j + 1]].tolist()) if inner else ()
        sets = tuple(self._set_names[i] for i in self._sets[sb[j]:sb[j + 1]].tolist())
        state = LabelledState(j, "inner" if inner else "end", available, labels, sets, self._names)
        self._made[j] = state
        return state


_Derived = tuple[np.ndarray, np.ndarray, np.ndarray, tuple[frozenset[str], ...], np.ndarray,
                 Mapping[str, int]]
"""What :func:`build_labelled_hlm` hands :class:`LabelledHLM` ready-made (its ``_derived``)."""


@dataclass(frozen=True)
class LabelledHLM:
    """The HLM of a ``task:`` model: classes labelled with the formula's atoms.

    Attributes:
        model: The model.
        task: Its task.
        subsystems: Subsystem names in file order; parameter vectors use this order.
        states: The classes: inner ones (the initial one first where it is inner), absorbing
            ones, then the failure state. A tuple, or (from :func:`build_labelled_hlm`) a
            sequence that makes each when first read.
        initial: Index of the initial state's class.
        fail: Index of the failure state.
        succ: succ(c) for every subsystem index c.
        choice_state, choice_subsystem: The (state, available subsystem) pairs, state by state,
            each state's subsystems in file order (read-only arrays).
        succ_array: succ as a read-only array.
        letters: The distinct sets of atoms of the states, in order of first appearance.
        state_letter: Per state, the position of its atoms in ``letters`` (read-only).
        index: Position of every subsystem name.
    """

    model: Model
    task: Task
    subsystems: tuple[str, ...]
    states: Sequence[LabelledState]
    initial: int
    fail: int
    succ: tuple[int, ...]
    choice_state: np.ndarray = field(init=False, repr=False, compare=False)
    choice_subsystem: np.ndarray = field(init=False, repr=False, compare=False)
    succ_array: np.ndarray = field(init=False, repr=False, compare=False)
    letters: tuple[frozenset[str], ...] = field(init=False, repr=False, compare=False)
    state_letter: np.ndarray = field(init=False, repr=False, compare=False)
    index: Mapping[str, int] = field(init=False, repr=False, compare=False)
    _derived: InitVar[_Derived | None] = None

    def __post_init__(self, _derived: _Derived | None) -> None:
        """Derive the arrays and the name index from the states (:func:`build_labelled_hlm`
        passes them in ``_derived``, as it has them already)."""
        if _derived is None:
            states = self.states
            n_available = np.fromiter((len(s.available) for s in states), dtype=np.int64, count=len(states))
            cs = np.repeat(np.arange(len(states), dtype=np.int64), n_available)
            cc = np.fromiter(chain.from_iterable(s.available for s in states), dtype=np.int64,
                             count=int(n_available.sum()))
            succ = np.array(self.succ, dtype=np.int64)
            letters = tuple(dict.fromkeys(s.labels for s in states))
            letter = {lab: i for i, lab in enumerate(letters)}
            state_letter = np.array([letter[s.labels] for s in states], dtype=np.int64)
            known = self.model.subsystem_index  # the model's own index, when the names are its own
            index = known if len(known) == len(self.subsystems) and tuple(known) == self.subsystems else \
                {n: i for i, n in enumerate(self.subsystems)}
        else:
            cs, cc, succ, letters, state_letter, index = _derived
        for a in (cs, cc, succ, state_letter):
            a.setflags(write=False)
        for name, value in (("choice_state", cs), ("choice_subsystem", cc), ("succ_array", succ),
                            ("letters", letters), ("state_letter", state_letter), ("index", index)):
            object.__setattr__(self, name, value)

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
    if spec.coordinates is None or not spec.has_regions:  # (regions need coordinates)
        with _gc_paused():
            built = _build_listed(spec, task)
        if built is not None:
            return built
    return _build_labelled_reference(spec, task)


def _build_listed(spec: Model, task: Task) -> LabelledHLM | None:
    """:func:`build_labelled_hlm` with arrays for a model whose conditions list their states; None
    where the plain construction must build it or report its problems (module docstring)."""
    subs = spec.subsystems
    n = len(subs)
    entries = list(map(attrgetter("entry"), subs))
    n_entry = np.fromiter(map(len, entries), dtype=np.int64, count=n)
    all_conditions = list(spec.conditions.values())
    cid = dict(zip(spec.conditions, range(len(all_conditions)), strict=True))
    atoms = task.atoms
    try:
        ent_p = _look_up(cid, chain.from_iterable(entries), int(n_entry.sum()))
        exit_p = _look_up(cid, map(attrgetter("exit"), subs), n)
        atom_p = _look_up(cid, atoms, len(atoms))
    except KeyError:  # an unknown name (the loader reports those)
        return None
    # Only the conditions used, renumbered in order of first use.
    used = _first_appearance(np.concatenate([ent_p, exit_p, atom_p]), len(all_conditions))
    relabel = np.full(len(all_conditions), -1, dtype=np.int64)
    relabel[used] = np.arange(used.size)
    ent_c, exit_c, atom_c = relabel[ent_p], relabel[exit_p], relabel[atom_p]
    m = _condition_members([all_conditions[k] for k in used.tolist()], spec.initial)
    n_states = len(m.states)
    if not m.size.all() or n_states * max(n, 1) >= 2**62:  # an empty condition (the loader rejects them)
        return None

    # M(x), the subsystems whose entry set holds x, as sorted (state, subsystem) pairs; its id.
    pair_state = m.slots[_blocks(m.start, m.size, ent_c)]
    pair_sub = np.repeat(np.repeat(np.arange(n, dtype=np.int64), n_entry), m.size[ent_c])
    code = np.sort(pair_state * max(n, 1) + pair_sub)
    code = code[np.append(True, code[1:] != code[:-1])]
    pair_state, pair_sub = np.divmod(code, max(n, 1))
    count = np.bincount(pair_state, minlength=n_states)
    bounds = np.zeros(n_states + 1, dtype=np.int64)
    np.cumsum(count, out=bounds[1:])
    kid, _ = _key_ids(pair_state, pair_sub, bounds, n)
    # The atoms a state lies in, as bits; a state's key is (M(x), atoms).
    mask = np.zeros(n_states, dtype=np.int64)
    for bit, k in enumerate(atom_c.tolist()):
        start = int(m.start[k])
        mask[m.slots[start:start + int(m.size[k])]] |= 1 << bit
    key = kid << len(atoms) | mask

    # Composability: every state of an exit condition has its first state's key.
    exits = _first_appearance(exit_c, used.size)
    slot = _blocks(m.start, m.size, exits)
    first = m.slots[m.start[exits]]
    if np.any(key[m.slots[slot]] != np.repeat(key[first], m.size[exits])):
        return None  # the plain construction names every problem

    # Classes of the initial state and the exit sets: inner ones in order of first appearance
    # (the initial state's first), then absorbing ones (no subsystem).
    where = np.concatenate([[0], first])  # a state of each set: initial, then the exits
    keys, first_at, set_class = np.unique(key[where], return_index=True, return_inverse=True)
    set_class = set_class.reshape(-1)
    absorbing = count[where[first_at]] == 0
    order = np.lexsort((first_at, absorbing))
    number = np.empty(keys.size, dtype=np.int64)
    number[order] = np.arange(keys.size)
    set_class = number[set_class]
    rep = where[first_at[order]]  # a state of each class
    n_inner = int(np.count_nonzero(~absorbing))
    n_classes = keys.size
    inner_rep = rep[:n_inner]
    choices = pair_sub[_blocks(bounds, count, inner_rep)]
    choice_bounds = np.zeros(n_inner + 1, dtype=np.int64)
    np.cumsum(count[inner_rep], out=choice_bounds[1:])
    choice_state = np.repeat(np.arange(n_inner, dtype=np.int64), count[inner_rep])
    sets = np.argsort(set_class, kind="stable")
    set_bounds = np.zeros(n_classes + 1, dtype=np.int64)
    np.cumsum(np.bincount(set_class, minlength=n_classes), out=set_bounds[1:])
    condition_names = list(spec.conditions)
    set_names = ["initial", *(condition_names[k] for k in used[exits].tolist())]
    # The states' letters (failure: the empty one), in order of first appearance.
    masks = np.append(mask[rep], 0)
    distinct, letter_at, state_letter = np.unique(masks, return_index=True, return_inverse=True)
    by_appearance = np.argsort(letter_at)
    rank = np.empty(distinct.size, dtype=np.int64)
    rank[by_appearance] = np.arange(distinct.size)
    state_letter = rank[state_letter.reshape(-1)]
    letters = tuple(frozenset(a for bit, a in enumerate(atoms) if x >> bit & 1)
                    for x in distinct[by_appearance].tolist())

    names = tuple(spec.subsystem_index)  # the names in order, unless some repeat
    index: Mapping[str, int] = spec.subsystem_index
    if len(names) != n:  # repeated names (io never makes them)
        names = tuple(s.name for s in subs)
        index = {name: i for i, name in enumerate(names)}
    exit_class = np.empty(used.size, dtype=np.int64)
    exit_class[exits] = set_class[1:]
    succ = exit_class[exit_c]
    succ_tuple = tuple(np.arange(n_classes + 1).astype(object)[succ].tolist())  # one int per class
    states = _LabelledStates(names, n_inner, choices, choice_bounds, masks[:-1], atoms, sets, set_bounds,
                             set_names)
    return LabelledHLM(model=spec, task=task, subsystems=names, states=states, initial=int(set_class[0]),
                       fail=n_classes, succ=succ_tuple,
                       _derived=(choice_state, choices, succ, letters, state_letter, index))


def _build_labelled_reference(spec: Model, task: Task) -> LabelledHLM:
    """The plain construction of :func:`build_labelled_hlm`: keys of the initial state and of
    every exit set (:func:`_listed_keys`, :func:`_region_keys`), compared as Python sets."""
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
