"""Construction of the high-level model (HLM) from a collection of subsystems.

Following Neary et al. (ICAPS 2022, Sec. 4), two environment states are
equivalent when the same subsystems may start from them (their entry sets
contain both or neither) and both or neither lie in the target. The HLM's
states are these classes: one *goal* class (the target), one *failure* class
(every considered state in no entry set and not in the target, plus the
outcome of every failed subsystem), and one class per remaining key. Its
actions are the subsystems: from any class inside c's entry set, c moves to
succ(c), the class of c's exit states, with probability p_c, and to the
failure class otherwise. Goal and failure are absorbing.

succ(c) is well defined only if the collection is *composable*: every exit
set is a subset of, or disjoint from, every entry set (and from the target).
The paper further assumes that the target equals some subsystem's exit set
and that some subsystem starts at the initial state. :func:`build_hlm`
checks all of these, collects every violation, and reports them together.

:func:`build_hlm` maps every environment state to an integer id once (the
conditions' membership step, :func:`_condition_members`) and does the rest
with arrays: the (state, subsystem) pairs of the entry sets, sorted, give
every state's key; equal keys give the classes; a condition is composable
when all its states share the first one's key and target membership. Python
objects are made only for what the model holds and, on the failure path, for
the messages: those come from the plain check, :func:`_exit_problems`, run on
the offending subsystems only. The HLM's states (:class:`HLMState`) are made
when first read (:class:`_ClassStates`), their labels when first asked for.
:func:`_build_hlm_reference` is the plain construction (dictionaries and sets,
one state at a time) that the tests hold it to, model for model and error
for error.

Complexity: O(sum of condition sizes + number of (state, subsystem) pairs),
plus a sort of the pairs.

Models with region conditions (:mod:`hlm.regions`) hold uncountably many
states; :func:`_build_region_hlm` builds their HLM from the sets the task
can be in when a subsystem starts: the initial state and each exit
condition's set, each related exactly to every entry condition and to the
target (:meth:`hlm.model.Condition.relation`). Both :func:`build_hlm` and
:func:`_build_hlm_reference` hand such models to it.
"""

from __future__ import annotations

import gc
import operator
from collections.abc import Callable, Container, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import InitVar, dataclass, field
from fractions import Fraction
from itertools import chain, pairwise
from operator import attrgetter, itemgetter
from types import MappingProxyType
from typing import Literal, TypeVar, cast, overload

import numpy as np

from hlm.errors import (
    AssumptionError,
    ModelFileError,
    ModelValidationError,
    NotComposableError,
    ParameterError,
    UndecidableRelationError,
    did_you_mean,
)
from hlm.io import format_state
from hlm.model import Condition, Model, State, Subsystem, as_point
from hlm.numbers import Exact, exact_of
from hlm.regions import Relation

StateKind = Literal["inner", "goal", "fail"]
ParamValues = Mapping[str, float] | Sequence[float] | np.ndarray


@dataclass(frozen=True)
class HLMState:
    """One state of the HLM: an equivalence class of environment states.

    Attributes:
        index: Position in :attr:`HighLevelModel.states`.
        kind: ``inner`` (some subsystem may start here), ``goal`` or ``fail``.
        available: Indices of the subsystems that may start here, in file order.
        env_states: The environment states of the class that the model names. In a
            model with region conditions: the initial state, if it is in this class,
            then the listed states of the exit conditions in it (a region's states
            cannot be listed; see ``conditions``).
        names: The HLM's subsystem names (:attr:`HighLevelModel.subsystems`, one shared
            tuple), which :attr:`label` is made of.
        conditions: In a model with region conditions, the exit conditions whose sets
            make up the class (the sets the task is in when a subsystem starts), in
            file order of the subsystems; ``()`` in models without regions.
    """

    index: int
    kind: StateKind
    available: tuple[int, ...]
    env_states: tuple[State, ...]
    names: tuple[str, ...] = field(repr=False, compare=False)
    conditions: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        """A short human name: ``{c0,c1}`` (the available subsystems), ``goal`` or ``fail``.

        Made on first use, then kept: a large HLM's labels take as long to write as its
        classes take to find, and most checks never print them.
        """
        kept: str | None = self.__dict__.get("_label")
        if kept is None:
            names = self.names
            kept = self.kind if self.kind != "inner" else _key_label([names[c] for c in self.available])
            self.__dict__["_label"] = kept  # a cache, not a field: frozen, equality and repr ignore it
        return kept


_T = TypeVar("_T")


class LazyStates(Sequence[_T]):
    """States made when first read, then kept: the base of :class:`_ClassStates` and of
    :class:`hlm.labelled._LabelledStates`. A subclass fills ``_made`` (None where not made yet)
    and makes state j in :meth:`_make`. Equal to any sequence of equal states (a tuple
    included), in order."""

    __slots__ = ("_made",)
    _made: list[_T | None]

    def _make(self, j: int) -> _T:
        raise NotImplementedError  # pragma: no cover - every subclass makes its own

    def __len__(self) -> int:
        return len(self._made)

    @overload
    def __getitem__(self, i: int) -> _T: ...

    @overload
    def __getitem__(self, i: slice) -> tuple[_T, ...]: ...

    def __getitem__(self, i: int | slice) -> _T | tuple[_T, ...]:
        if isinstance(i, slice):
            return tuple(self[j] for j in range(*i.indices(len(self._made))))
        state = self._made[i]  # IndexError as a tuple's
        if state is None:
            return self._make(operator.index(i) % len(self._made))
        return state

    def __iter__(self) -> Iterator[_T]:
        for j, state in enumerate(self._made):
            yield state if state is not None else self._make(j)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Sequence) or isinstance(other, str):
            return NotImplemented
        return len(self) == len(other) and all(a == b for a, b in zip(self, other, strict=True))

    __hash__ = None  # type: ignore[assignment]  # equal to tuples, which hash differently

    def __repr__(self) -> str:
        return repr(tuple(self))


class _ClassStates(LazyStates[HLMState]):
    """The HLM states of :func:`build_hlm`, each made when it is first read, then kept.

    The classes are found with arrays; an :class:`HLMState` per class is a Python
    object with tuples of its own, and at 5 x 10^5 subsystems making them all (and
    the garbage collector's first look at them) took longer than finding the
    classes. Checking a model reads a few of them, or none. Equal to any sequence
    of equal states (a tuple included), in order.
    """

    __slots__ = ("_choice_bounds", "_choices", "_complete", "_held", "_member_bounds",
                 "_members", "_names", "_objects", "_shared")

    def __init__(self, names: tuple[str, ...], choices: np.ndarray, choice_bounds: np.ndarray,
                 members: np.ndarray, member_bounds: np.ndarray, shared: np.ndarray,
                 held: Sequence[tuple[State, ...]], objects: Sequence[State],
                 ends: tuple[HLMState, HLMState]) -> None:
        """Inner class j: subsystems ``choices[choice_bounds[j]:choice_bounds[j + 1]]``; its
        states ``held[shared[j]]`` where ``shared[j] >= 0``, else the ``objects`` at ids
        ``members[member_bounds[j]:member_bounds[j + 1]]``. ``ends``: goal and failure."""
        n_inner = choice_bounds.size - 1
        self._made: list[HLMState | None] = [None] * n_inner
        self._made += ends
        self._complete = False  # whether every state is made
        self._names = names
        self._choices, self._choice_bounds = choices, choice_bounds
        self._members, self._member_bounds = members, member_bounds
        self._shared, self._held = shared, held
        self._objects = objects  # the environment states by id

    def _new(self, j: int, available: list[int], shared: int, ids: list[int]) -> HLMState:
        """Inner class j from its subsystems, ``shared[j]`` and its states' ids (unread if shared)."""
        if shared >= 0:
            env_states = self._held[shared]
        else:
            objects = self._objects
            env_states = tuple([objects[i] for i in ids])
        state = HLMState(j, "inner", tuple(available), env_states, self._names)
        self._made[j] = state
        return state

    def _make(self, j: int) -> HLMState:
        cb, mb = self._choice_bounds, self._member_bounds
        return self._new(j, self._choices[cb[j]:cb[j + 1]].tolist(), int(self._shared[j]),
                         self._members[mb[j]:mb[j + 1]].tolist())

    def __iter__(self) -> Iterator[HLMState]:
        if not self._complete:
            self._make_all()
        return cast(Iterator[HLMState], iter(self._made))

    def _make_all(self) -> None:
        """Make every state not made yet, at once (one by one took 1.3-2.3x as long at 5 x 10^5)."""
        with _gc_paused():
            choices, cb = self._choices.tolist(), self._choice_bounds.tolist()
            members, mb = self._members.tolist(), self._member_bounds.tolist()
            for j, k in enumerate(self._shared.tolist()):
                if self._made[j] is None:
                    self._new(j, choices[cb[j]:cb[j + 1]], k, members[mb[j]:mb[j + 1]])
        self._complete = True



@dataclass(frozen=True)
class HighLevelModel:
    """The HLM: a parametric MDP whose actions are the subsystems.

    Attributes:
        model: The model it was built from.
        subsystems: Subsystem names in file order; parameter vectors use this order.
        states: The HLM states: inner classes (the initial one first), goal, fail. A
            tuple, or (from :func:`build_hlm`) a sequence that makes each when first read.
        initial: Index of the class of the initial state.
        goal: Index of the goal class.
        fail: Index of the failure class.
        succ: succ(c) for every subsystem index c.
        choice_state, choice_subsystem: The (HLM state, subsystem) pairs, state
            by state, each state's subsystems in file order (read-only arrays).
        succ_array: succ as a read-only array.
        index: Position of every subsystem name (read-only).
    """

    model: Model
    subsystems: tuple[str, ...]
    states: Sequence[HLMState]
    initial: int
    goal: int
    fail: int
    succ: tuple[int, ...]
    choice_state: np.ndarray = field(init=False, repr=False, compare=False)
    choice_subsystem: np.ndarray = field(init=False, repr=False, compare=False)
    succ_array: np.ndarray = field(init=False, repr=False, compare=False)
    index: Mapping[str, int] = field(init=False, repr=False, compare=False)
    _derived: InitVar[_Derived | None] = None

    def __post_init__(self, _derived: _Derived | None) -> None:
        """Derive the arrays and the name index from the states.

        :func:`build_hlm` passes them in ``_derived`` (private), as it has them already.
        """
        if _derived is None:
            n_available = np.fromiter((len(s.available) for s in self.states), dtype=np.int64,
                                      count=len(self.states))
            cs = np.repeat(np.fromiter((s.index for s in self.states), dtype=np.int64,
                                       count=len(self.states)), n_available)
            cc = np.fromiter(chain.from_iterable(s.available for s in self.states), dtype=np.int64,
                             count=int(n_available.sum()))
            succ = np.array(self.succ, dtype=np.int64)
            index = _name_index(self.model, self.subsystems)
        else:
            cs, cc, succ, index = _derived
        for a in (cs, cc, succ):
            a.setflags(write=False)
        object.__setattr__(self, "succ_array", succ)
        object.__setattr__(self, "choice_state", cs)
        object.__setattr__(self, "choice_subsystem", cc)
        object.__setattr__(self, "index", index)

    @property
    def n_states(self) -> int:
        """Number of HLM states, goal and failure included."""
        return len(self.states)

    def params(self, values: ParamValues) -> np.ndarray:
        """Success probabilities as a vector in subsystem order (:func:`subsystem_params`).

        Raises:
            ParameterError: A subsystem is missing or unknown, or a value is
                outside [0, 1].
        """
        return subsystem_params(self.subsystems, self.index, values)

    def estimates(self) -> np.ndarray:
        """The model file's success estimates (success_prob, else pooled rollouts).

        Raises:
            ParameterError: Some subsystem has neither; all of them are named.
        """
        values = {s.name: s.estimate for s in self.model.subsystems}
        missing = [n for n, v in values.items() if v is None]
        if missing:
            raise ParameterError(
                f"{self.model.source}: no success_prob or rollouts for {', '.join(missing)}; "
                "give one for every subsystem")
        return self.params({n: float(v) for n, v in values.items() if v is not None})

    def exact_params(self, values: ParamValues) -> tuple[Fraction, ...]:
        """The success probabilities as exact rationals, in subsystem order, numbers as written
        (:func:`exact_subsystem_params`).

        Raises:
            ParameterError: As :meth:`params`.
        """
        return exact_subsystem_params(self.subsystems, self.index, values)

    def written_estimates(self) -> dict[str, float]:
        """The model file's success estimates by subsystem, as read (:class:`hlm.numbers.Exact`
        where the file wrote a decimal or counts): pass these, not :meth:`estimates`' array, where
        a verdict must take the file's numbers as written.

        Raises:
            ParameterError: Some subsystem has no estimate; all of them are named.
        """
        self.estimates()  # raises, naming the subsystems without one
        return {s.name: s.estimate for s in self.model.subsystems if s.estimate is not None}

    def route(self, policy: Sequence[int | None], start: int | None = None) -> tuple[int, ...]:
        """Subsystems a deterministic meta-policy runs from ``start`` until it stops.

        The route ends at the goal, at the failure class, at a state where the
        policy has no choice, or just before a class repeats.
        """
        out: list[int] = []
        seen: set[int] = set()
        s = self.initial if start is None else start
        while s not in seen and self.states[s].kind == "inner":
            seen.add(s)
            c = policy[s]
            if c is None:
                break
            out.append(c)
            s = self.succ[c]
        return tuple(out)


def subsystem_params(subsystems: tuple[str, ...], index: Mapping[str, int], values: ParamValues
                     ) -> np.ndarray:
    """Success probabilities as a read-only vector in the order of ``subsystems``.

    Args:
        subsystems: The subsystem names, in parameter order.
        index: Each name's position.
        values: A mapping from every subsystem name to its probability, or
            a sequence in subsystem order.

    Raises:
        ParameterError: A subsystem is missing or unknown, or a value is
            outside [0, 1].
    """
    if isinstance(values, Mapping):
        unknown = [k for k in values if k not in index]
        if unknown:
            raise ParameterError(
                f"unknown subsystem '{unknown[0]}'{did_you_mean(unknown[0], subsystems)}")
        missing = [n for n in subsystems if n not in values]
        if missing:
            raise ParameterError(f"no success probability for {', '.join(missing)}")
        p = np.array([float(values[n]) for n in subsystems], dtype=np.float64)
    else:
        p = np.array(values, dtype=np.float64).reshape(-1)
        if p.shape[0] != len(subsystems):
            raise ParameterError(
                f"expected {len(subsystems)} success probabilities, found {p.shape[0]}")
    bad = np.flatnonzero(~((p >= 0.0) & (p <= 1.0)))
    if bad.size:
        i = int(bad[0])
        raise ParameterError(
            f"success probability of '{subsystems[i]}' must lie in [0, 1], found {p[i]}")
    p.setflags(write=False)
    return p


def exact_subsystem_params(subsystems: tuple[str, ...], index: Mapping[str, int], values: ParamValues
                           ) -> tuple[Fraction, ...]:
    """The success probabilities as exact rationals, in the order of ``subsystems``, numbers as written.

    A value given as an :class:`hlm.numbers.Exact` (the model file's figures; a number parsed
    from the command line), a Fraction or text is taken as it denotes (``0.9`` is 9/10). Any
    other float (an array, a computed bound or specification) is its binary value.

    Raises:
        ParameterError: As :func:`subsystem_params`.
    """
    p = subsystem_params(subsystems, index, values)
    if isinstance(values, Mapping):
        given: list[object] = [values[n] for n in subsystems]
    elif isinstance(values, np.ndarray):
        given = [None] * len(subsystems)
    else:
        given = list(values)
    return tuple(exact_of(raw) if isinstance(raw, Exact | Fraction | str) else Fraction(float(p[c]))
                 for c, raw in enumerate(given))


# choice_state, choice_subsystem, succ_array, index (see HighLevelModel).
_Derived = tuple[np.ndarray, np.ndarray, np.ndarray, Mapping[str, int]]


def _name_index(spec: Model, subsystems: tuple[str, ...]) -> Mapping[str, int]:
    """Position of every subsystem name, read-only: the model's own index when it is the same."""
    known = spec.subsystem_index
    if len(known) == len(subsystems) and tuple(known) == subsystems:
        return known
    return MappingProxyType(dict(zip(subsystems, range(len(subsystems)), strict=True)))


def _key_label(names: Sequence[str]) -> str:
    return "{" + ",".join(names) + "}"


@dataclass(frozen=True)
class _Members:
    """Which environment states each condition holds, with states as integer ids.

    Attributes:
        states: The state of every id: the initial state is id 0, the others
            follow in order of first appearance (conditions in the order given,
            each in its own order).
        start, size: Condition k holds the ids ``slots[start[k]:start[k] + size[k]]``.
        slots: The conditions' ids, condition after condition.
        held: The conditions' own tuples of states.
    """

    states: list[State]
    start: np.ndarray
    size: np.ndarray
    slots: np.ndarray
    held: list[tuple[State, ...]]

    def ids(self) -> dict[State, int]:
        """The id of every state (dict equality: ``1``, ``1.0`` and ``True`` are one state)."""
        return dict(zip(self.states, range(len(self.states)), strict=True))


def _condition_members(conditions: Sequence[Condition], initial: State) -> _Members:
    """Map every state the conditions name to an integer id, once.

    This is the one step that decides which states a condition holds; the
    rest of the construction works on the ids it returns.
    """
    held = list(map(attrgetter("states"), conditions))
    flat = list(chain.from_iterable(held))
    size = np.fromiter(map(len, held), dtype=np.int64, count=len(held))
    start = np.zeros(len(held), dtype=np.int64)
    np.cumsum(size[:-1], out=start[1:])
    named = dict.fromkeys(flat)
    if len(named) == len(flat):  # no state named twice: the ids follow the positions
        slots = np.arange(1, len(flat) + 1, dtype=np.int64)
        if initial not in named:
            return _Members([initial, *flat], start, size, slots, held)
        at = flat.index(initial)
        slots[at] = 0
        slots[at + 1:] -= 1
        return _Members([initial, *flat[:at], *flat[at + 1:]], start, size, slots, held)
    ids: dict[State, int] = {initial: 0}
    setdefault = ids.setdefault  # keeps the first of equal states
    slots = np.array([setdefault(x, len(ids)) for x in flat], dtype=np.int64)
    return _Members(list(ids), start, size, slots, held)


def _key_ids(pair_state: np.ndarray, pair_sub: np.ndarray, bounds: np.ndarray, n_sub: int
             ) -> tuple[np.ndarray, int]:
    """Number the states' keys: equal ids for equal keys, exactly; and the number of keys.

    State x's key is ``pair_sub[bounds[x]:bounds[x + 1]]`` (ascending). The keys are
    hashed (a sum of random 64-bit weights, one per subsystem) and grouped by hash;
    every state's key is then compared with its group's, and if two keys share a hash
    they are numbered through a dictionary of tuples instead.
    """
    n_states = bounds.size - 1
    count = np.diff(bounds)
    weight = _key_weights(n_sub)
    acc = np.zeros(pair_sub.size + 1, dtype=np.uint64)
    np.cumsum(weight[pair_sub], out=acc[1:])
    h = (acc[bounds[1:]] - acc[bounds[:-1]]) ^ (count.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15))
    _, kid = np.unique(h, return_inverse=True)
    kid = kid.reshape(-1).astype(np.int64, copy=False)
    n_keys = int(kid.max()) + 1 if kid.size else 0
    rep = np.empty(n_keys, dtype=np.int64)
    rep[kid] = np.arange(n_states)  # some state of each group
    other = rep[kid]
    if np.array_equal(count, count[other]):
        offset = np.arange(pair_sub.size) - bounds[pair_state]
        if np.array_equal(pair_sub, pair_sub[bounds[other[pair_state]] + offset]):
            return kid, n_keys
    sub_list = pair_sub.tolist()  # a hash collision: number the tuples
    keys = [tuple(sub_list[i:j]) for i, j in pairwise(bounds.tolist())]
    ids = dict.fromkeys(keys, 0)
    ids.update(zip(ids, range(len(ids)), strict=True))
    return np.fromiter(map(ids.__getitem__, keys), dtype=np.int64, count=n_states), len(ids)


def _key_weights(n: int) -> np.ndarray:
    """Fixed pseudo-random 64-bit weights of subsystems 0..n-1 (splitmix64 of the index)."""
    z = np.arange(1, n + 1, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    out: np.ndarray = z ^ (z >> np.uint64(31))
    return out


def _look_up(ids: Mapping[str, int], names: Iterable[str], count: int) -> np.ndarray:
    """``ids[name]`` for each of the ``count`` names, in order (KeyError for the first unknown)."""
    if count < 2:  # itemgetter of one name gives no tuple
        return np.array([ids[name] for name in names], dtype=np.int64)
    return np.fromiter(itemgetter(*names)(ids), dtype=np.int64, count=count)


def _blocks(start: np.ndarray, size: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Positions ``start[k] .. start[k] + size[k] - 1`` for every k in ``which``, concatenated."""
    lengths = size[which]
    ends = np.cumsum(lengths)
    offsets = np.arange(ends[-1] if ends.size else 0)
    out: np.ndarray = np.repeat(start[which] - (ends - lengths), lengths) + offsets
    return out


def _first_appearance(values: np.ndarray, n: int) -> np.ndarray:
    """The integers in ``0..n-1`` that occur in ``values``, in order of first occurrence."""
    first = np.full(n, values.size, dtype=np.int64)
    np.minimum.at(first, values, np.arange(values.size, dtype=np.int64))
    order = np.argsort(first)  # the first occurrences are distinct, the absent ones dropped
    return order[:np.count_nonzero(first < values.size)]


def build_hlm(spec: Model) -> HighLevelModel:
    """Build the HLM of a model, checking composability and the paper's assumptions.

    States are mapped to integer ids once (:func:`_condition_members`); the
    classes, the composability check and succ(c) are array operations on
    those ids. :func:`_build_hlm_reference` is the plain construction it
    must equal.

    A model with region conditions is built by :func:`_build_region_hlm`.

    Raises:
        ModelValidationError: Every violated check, each naming the subsystems
            and a state involved.
    """
    if spec.task is not None:
        raise ModelValidationError([AssumptionError(
            "this model's task is a formula (task:), checked and decomposed on the product of its labelled "
            "HLM with the formula's automaton (hlm-check, also with --synthesize); this step needs a model "
            "with target:", file=spec.source, path="task", line=spec.line_of("task"))])
    if spec.coordinates is not None and spec.has_regions:
        return _build_region_hlm(spec)
    with _gc_paused():
        return _build(spec)


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector for the build.

    The build allocates about a tuple per environment state and per class and
    makes no cycles; with the collector running, each collection it triggers
    walks the whole heap (the model's millions of objects): about 0.5 s at
    5 x 10^5 subsystems.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def _build(spec: Model) -> HighLevelModel:
    """:func:`build_hlm` with the collector paused."""
    subs = spec.subsystems
    n = len(subs)
    entries = [s.entry for s in subs]
    exits = [s.exit for s in subs]
    n_entry = np.fromiter(map(len, entries), dtype=np.int64, count=n)
    n_entries = int(n_entry.sum())

    # Condition names to integers.
    all_conditions = list(spec.conditions.values())
    cid = dict(zip(spec.conditions, range(len(all_conditions)), strict=True))
    try:
        ent_p = _look_up(cid, chain.from_iterable(entries), n_entries)
        target_p = cid[spec.target]
        exit_p = _look_up(cid, exits, n)
    except KeyError:  # an unknown name (the loader reports those): the reference's KeyError
        return _build_hlm_reference(spec)

    # The candidates' conditions: per subsystem its entry conditions, then its exit
    # condition; then the target. Renumber the conditions that occur in order of
    # first occurrence, so that state ids come out in order of first appearance.
    is_exit = np.zeros(n_entries + n + 1, dtype=bool)
    is_exit[np.cumsum(n_entry + 1) - 1] = True
    is_exit[-1] = True
    seq = np.empty(is_exit.size, dtype=np.int64)
    seq[is_exit] = np.append(exit_p, target_p)
    seq[~is_exit] = ent_p
    order = _first_appearance(seq, len(all_conditions))
    relabel = np.empty(len(all_conditions), dtype=np.int64)
    relabel[order] = np.arange(order.size)
    conditions = [all_conditions[k] for k in order.tolist()]
    ent_c, exit_c, target_c = relabel[ent_p], relabel[exit_p], int(relabel[target_p])

    m = _condition_members(conditions, spec.initial)
    if not m.size.all():  # an empty condition (the loader rejects them) or a region: the reference
        return _build_hlm_reference(spec)
    n_states = len(m.states)

    # M(x), the subsystems whose entry set contains x, as (state, subsystem) pairs
    # sorted by state then subsystem, without repeats (a state in two entry conditions).
    pair_state = m.slots[_blocks(m.start, m.size, ent_c)]
    pair_sub = np.repeat(np.repeat(np.arange(n, dtype=np.int64), n_entry), m.size[ent_c])
    if n_states * max(n, 1) < 2**62:
        code = np.sort(pair_state * n + pair_sub)
        code = code[np.append(True, code[1:] != code[:-1])]
        pair_state, pair_sub = np.divmod(code, max(n, 1))
    else:  # pragma: no cover - more (state, subsystem) combinations than an int64 holds
        o = np.lexsort((pair_sub, pair_state))
        pair_state, pair_sub = pair_state[o], pair_sub[o]
        keep = np.append(True, (pair_state[1:] != pair_state[:-1]) | (pair_sub[1:] != pair_sub[:-1]))
        pair_state, pair_sub = pair_state[keep], pair_sub[keep]
    count = np.bincount(pair_state, minlength=n_states)
    bounds = np.zeros(n_states + 1, dtype=np.int64)
    np.cumsum(count, out=bounds[1:])
    kid, n_keys = _key_ids(pair_state, pair_sub, bounds, n)

    def key(x: int) -> tuple[int, ...]:
        return tuple(pair_sub[bounds[x]:bounds[x + 1]].tolist())

    in_target = np.zeros(n_states, dtype=bool)
    t0 = int(m.start[target_c])
    in_target[m.slots[t0:t0 + int(m.size[target_c])]] = True

    # Composability: every state of a condition shares the first one's M(x) and
    # target membership; the messages come from the plain check, for the bad exits only.
    slot_cond = np.repeat(np.arange(len(conditions), dtype=np.int64), m.size)
    first = m.slots[m.start[slot_cond]]
    differs = (kid[m.slots] != kid[first]) | (in_target[m.slots] != in_target[first])
    mixed = np.zeros(len(conditions), dtype=bool)
    mixed[slot_cond[differs]] = True
    problems: list[ModelFileError] = []
    bad = np.flatnonzero(mixed[exit_c]).tolist()
    if bad:
        target = spec.conditions[spec.target].state_set
        ids = m.ids()

        def key_of(x: State) -> tuple[int, ...]:
            return key(ids[x])

        for c in bad:
            problems.extend(_exit_problems(spec, subs[c], key_of, target))
    target_is_exit = bool(np.any(exit_c == target_c)) or any(
        conditions[k].state_set == conditions[target_c].state_set for k in np.unique(exit_c).tolist())
    problems.extend(_assumption_problems(spec, target_is_exit, bool(count[0])))
    if problems:
        raise ModelValidationError(problems)

    # Classes: the inner states (some subsystem, not the target) grouped by M(x),
    # classes and their states in order of first appearance.
    inner = np.flatnonzero(~in_target & (count > 0))
    key_order = _first_appearance(kid[inner], n_keys)  # the classes' keys
    n_classes = key_order.size
    rank = np.empty(n_keys, dtype=np.int64)
    rank[key_order] = np.arange(n_classes)
    cls = rank[kid[inner]]
    cls_bounds = np.zeros(n_classes + 1, dtype=np.int64)
    np.cumsum(np.bincount(cls, minlength=n_classes), out=cls_bounds[1:])
    # inner sorted by class, within a class by id (the codes are distinct: no stable sort needed)
    grouped = inner[np.sort(cls * max(inner.size, 1) + np.arange(inner.size)) % max(inner.size, 1)]
    objs = m.states
    reps = grouped[cls_bounds[:-1]]
    names = tuple(spec.subsystem_index)  # the names in order, unless some repeat
    index = spec.subsystem_index
    if len(names) != n:  # repeated names (io never makes them)
        names = tuple(s.name for s in subs)
        index = _name_index(spec, names)
    # A class of one state first named by a condition of one state (the usual case in large
    # models) shares that condition's tuple; the others get tuples of their own.
    first_slot = np.full(n_states, m.slots.size, dtype=np.int64)
    np.minimum.at(first_slot, m.slots, np.arange(m.slots.size, dtype=np.int64))
    own = slot_cond[np.minimum(first_slot[reps], m.slots.size - 1)]
    share = (np.diff(cls_bounds) == 1) & (reps > 0) & (m.size[own] == 1)
    choice_subsystem = pair_sub[_blocks(bounds, count, reps)]
    choice_state = np.repeat(np.arange(n_classes, dtype=np.int64), count[reps])
    choice_bounds = np.zeros(n_classes + 1, dtype=np.int64)
    np.cumsum(count[reps], out=choice_bounds[1:])
    goal, fail = n_classes, n_classes + 1
    ends = (HLMState(goal, "goal", (), tuple(objs[i] for i in np.flatnonzero(in_target).tolist()), names),
            HLMState(fail, "fail", (),
                     tuple(objs[i] for i in np.flatnonzero(~in_target & (count == 0)).tolist()), names))
    states = _ClassStates(names, choice_subsystem, choice_bounds, grouped, cls_bounds,
                          np.where(share, own, -1), m.held, objs, ends)

    class_of = np.full(n_states, fail, dtype=np.int64)
    class_of[in_target] = goal
    class_of[inner] = cls
    succ = class_of[m.slots[m.start[exit_c]]]
    # One int object per HLM state for succ (succ.tolist() makes one per subsystem).
    succ_tuple = tuple(np.arange(n_classes + 2).astype(object)[succ].tolist())
    hlm = HighLevelModel(model=spec, subsystems=names, states=states, initial=int(class_of[0]),
                         goal=goal, fail=fail, succ=succ_tuple,
                         _derived=(choice_state, choice_subsystem, succ, index))
    return hlm


def _exit_problems(spec: Model, sub: Subsystem, key_of: Callable[[State], tuple[int, ...]],
                   target: Container[State]) -> list[ModelFileError]:
    """The composability problems of one subsystem's exit set (none if it is fine)."""
    problems: list[ModelFileError] = []
    path = f"subsystems.{sub.name}.exit"

    def problem(msg: str) -> None:
        problems.append(NotComposableError(msg, file=spec.source, path=path, line=spec.line_of(path)))

    exit_states = spec.conditions[sub.exit].states
    first = exit_states[0]
    k0 = set(key_of(first))
    for x in exit_states[1:]:
        kx = set(key_of(x))
        if kx != k0:
            d = min(kx ^ k0)
            inside, outside = (x, first) if d in kx else (first, x)
            problem(f"'{sub.name}' and '{spec.subsystems[d].name}' are not composable: the exit "
                    f"set of '{sub.name}' ('{sub.exit}') partly overlaps the entry set of "
                    f"'{spec.subsystems[d].name}' (state {format_state(inside)} is in both, "
                    f"{format_state(outside)} only in the exit set)")
            break
    in_target = [x in target for x in exit_states]
    if any(in_target) and not all(in_target):
        x_in = exit_states[in_target.index(True)]
        x_out = exit_states[in_target.index(False)]
        problem(f"the exit set of '{sub.name}' ('{sub.exit}') partly overlaps the target "
                f"'{spec.target}' (state {format_state(x_in)} is in both, "
                f"{format_state(x_out)} only in the exit set); it must equal the target "
                "or be disjoint from it")
    return problems


def _assumption_problems(spec: Model, target_is_exit: bool, initial_available: bool
                         ) -> list[ModelFileError]:
    """The paper's assumptions: the target is some exit set, something starts at the initial state."""
    problems: list[ModelFileError] = []
    if not target_is_exit:
        problems.append(AssumptionError(
            f"the target '{spec.target}' is no subsystem's exit set; some subsystem must "
            "end exactly in the target", file=spec.source, path="target", line=spec.line_of("target")))
    if not initial_available:
        problems.append(AssumptionError(
            f"no subsystem is available at the initial state {format_state(spec.initial)}; "
            "some subsystem's entry set must contain it",
            file=spec.source, path="initial", line=spec.line_of("initial")))
    return problems


def _build_hlm_reference(spec: Model) -> HighLevelModel:
    """The plain construction that :func:`build_hlm` must equal (same model, same errors).

    Dictionaries and sets of states, one subsystem and one state at a time:
    O(sum of condition sizes + number of (state, subsystem) pairs) dictionary
    operations. Tests compare the two; the messages of both come from
    :func:`_exit_problems` and :func:`_assumption_problems`. A model with region
    conditions goes to :func:`_build_region_hlm`, as in :func:`build_hlm`.
    """
    if spec.has_regions:
        return _build_region_hlm(spec)
    # M(x): the subsystems whose entry set contains x, in file order.
    members: dict[State, list[int]] = {}
    for c, sub in enumerate(spec.subsystems):
        for x in spec.entry_set(sub):
            members.setdefault(x, []).append(c)
    target = spec.conditions[spec.target].state_set

    def key_of(x: State) -> tuple[int, ...]:
        return tuple(members.get(x, ()))

    problems: list[ModelFileError] = []
    for sub in spec.subsystems:
        problems.extend(_exit_problems(spec, sub, key_of, target))
    problems.extend(_assumption_problems(
        spec, any(spec.conditions[s.exit].state_set == target for s in spec.subsystems),
        bool(members.get(spec.initial))))
    if problems:
        raise ModelValidationError(problems)

    # Equivalence classes, initial class first, then in order of first appearance.
    order: dict[tuple[int, ...], list[State]] = {}
    goal_states: list[State] = []
    fail_states: list[State] = []

    def place(x: State) -> None:
        if x in target:
            goal_states.append(x)
        elif x in members:
            order.setdefault(key_of(x), []).append(x)
        else:
            fail_states.append(x)

    seen: set[State] = set()
    candidates: list[State] = [spec.initial]
    for sub in spec.subsystems:
        for name in (*sub.entry, sub.exit):
            candidates.extend(spec.conditions[name].states)
    candidates.extend(spec.conditions[spec.target].states)
    for x in candidates:
        if x not in seen:
            seen.add(x)
            place(x)

    names = tuple(s.name for s in spec.subsystems)
    states: list[HLMState] = []
    class_of_key: dict[tuple[int, ...], int] = {}
    for k, xs in order.items():
        class_of_key[k] = len(states)
        states.append(HLMState(len(states), "inner", k, tuple(xs), names))
    goal = len(states)
    states.append(HLMState(goal, "goal", (), tuple(goal_states), names))
    fail = len(states)
    states.append(HLMState(fail, "fail", (), tuple(fail_states), names))

    succ: list[int] = []
    for sub in spec.subsystems:
        x = spec.conditions[sub.exit].states[0]
        succ.append(goal if x in target else class_of_key.get(key_of(x), fail))

    initial = goal if spec.initial in target else class_of_key[key_of(spec.initial)]
    return HighLevelModel(model=spec, subsystems=names, states=tuple(states), initial=initial,
                          goal=goal, fail=fail, succ=tuple(succ))



# -- models with region conditions ------------------------------------------------------------

_INSIDE: frozenset[Relation] = frozenset({"equal", "subset"})


def _format_point(point: Sequence[float]) -> str:
    """A witness point for a message, six significant digits per coordinate."""
    return "[" + ", ".join(f"{float(v):.6g}" for v in point) + "]"


class _TargetMembership:
    """``x in target`` for one state, decided exactly (the target may be a region)."""

    def __init__(self, target: Condition) -> None:
        self.target = target

    def __contains__(self, x: object) -> bool:
        return self.target.contains_state(cast(State, x))


@dataclass
class _RegionCheck:
    """Relations of a region model's conditions, each decided once; and the problems found."""

    spec: Model
    relations: dict[tuple[str, str], Relation | UndecidableRelationError] = field(default_factory=dict)

    def relation(self, a: str, b: str) -> Relation | UndecidableRelationError:
        """How condition a relates to condition b, or the error saying it cannot be decided."""
        key = (a, b)
        if key not in self.relations:
            conds = self.spec.conditions
            try:
                self.relations[key] = conds[a].relation(conds[b])
            except UndecidableRelationError as exc:
                self.relations[key] = exc
        return self.relations[key]

    def entry_relation(self, exit_name: str, sub: Subsystem, path: str, owner: str
                       ) -> bool | ModelFileError:
        """Whether a region exit set lies in (True) or misses (False) ``sub``'s entry set.

        The entry set is the union of its conditions: the exit set lies in it if it lies
        in one of them, misses it if it misses each; otherwise the message names a point
        of the exit set in the entry set and one in no entry condition, or says why
        neither was found.
        """
        spec = self.spec
        rels = [(name, self.relation(exit_name, name)) for name in sub.entry]
        if any(r in _INSIDE for _, r in rels):
            return True
        undecided = [(n, r) for n, r in rels if isinstance(r, UndecidableRelationError)]

        def problem(msg: str) -> ModelFileError:
            return NotComposableError(msg, file=spec.source, path=path, line=spec.line_of(path))

        if undecided:
            exc = undecided[0][1]
            return problem(f"whether '{owner}' and '{sub.name}' are composable cannot be decided: {exc}")
        partial = [n for n, r in rels if r != "disjoint"]
        if not partial:
            return False
        exit_cond = spec.conditions[exit_name]
        inside = self._common_point(exit_cond, spec.conditions[partial[0]])
        outside = self._point_outside(exit_cond, [spec.conditions[n] for n in sub.entry])
        where = (f"'{sub.name}'" if len(sub.entry) == 1
                 else f"'{sub.name}' (its condition '{partial[0]}')")
        if outside is None:
            return problem(
                f"whether '{owner}' and '{sub.name}' are composable cannot be decided: the exit set of "
                f"'{owner}' ('{exit_name}') partly overlaps the entry conditions "
                f"{', '.join(repr(n) for n in partial)} of '{sub.name}' and no point of it outside "
                f"all of them was found (it may lie in their union); make it lie in one of them or "
                "miss them all")
        return problem(
            f"'{owner}' and '{sub.name}' are not composable: the exit set of '{owner}' ('{exit_name}') "
            f"partly overlaps the entry set of {where} (state {_format_point(inside)} is in both, "
            f"{_format_point(outside)} only in the exit set)")

    def _common_point(self, a: Condition, b: Condition) -> tuple[float, ...]:
        """A point of two intersecting conditions (a is a region)."""
        assert a.region is not None
        if b.region is not None:
            point = a.region.witness_intersection(b.region)
            assert point is not None
            return point
        for x in b.states:
            if a.contains_state(x):
                found = as_point(x, a.region.dim)
                assert found is not None
                return found
        raise AssertionError("the conditions were found to intersect")  # pragma: no cover

    @staticmethod
    def _point_outside(a: Condition, others: Sequence[Condition]) -> tuple[float, ...] | None:
        """A point of region condition a in none of ``others``, checked exactly, or None."""
        region = a.region
        assert region is not None
        candidates = [region.witness_difference(c.region) for c in others if c.region is not None]
        base = region.point()
        candidates.append(tuple(float(v) for v in base))
        low, high = base - 1.0, base + 1.0  # the free coordinates: near the region's point
        candidates.extend(tuple(float(v) for v in row)
                          for row in region.sample(32, np.random.default_rng(0), low, high))
        for point in candidates:
            if point is not None and region.contains_exact(point) and not any(
                    c.contains_state(point) for c in others):
                return point
        return None


def _build_region_hlm(spec: Model) -> HighLevelModel:
    """The HLM of a model with region conditions.

    The sets the task can be in when a subsystem starts are the initial state and
    each exit condition's set (*cells*). Each cell is related exactly to every entry
    condition and to the target: it lies in a subsystem's entry set if it lies in
    one of its entry conditions and misses it if it misses all of them; it is in the
    target if it is a subset of it (or equal). Anything else breaks composability
    (an exit set partly overlapping an entry set, or the target, or a relation
    that cannot be decided exactly). A listed-state exit condition is checked state
    by state, as in the discrete construction (:func:`_exit_problems`), membership
    in a region decided exactly. Cells with the same subsystems and target
    membership form one class (the initial one first, then in order of first
    appearance); cells in the target form the goal class; the rest (no subsystem
    starts there) the failure class. The paper's assumptions: the target equals some
    exit set (relation ``equal``), and some entry set contains the initial state.

    Each class's :attr:`HLMState.conditions` names the exit conditions in it and its
    :attr:`HLMState.env_states` holds the initial state (in its class) and the listed
    states of listed exit conditions in it.

    Raises:
        ModelValidationError: Every violated check.
    """
    subs = spec.subsystems
    conds = spec.conditions
    target = conds[spec.target]
    check = _RegionCheck(spec)
    problems: list[ModelFileError] = []
    n = len(subs)

    def key_of(x: State) -> tuple[int, ...]:
        return tuple(c for c in range(n) if spec.in_entry_set(subs[c], x))

    cells: dict[str, tuple[tuple[int, ...], bool] | None] = {}  # exit name -> (key, in target)
    for sub in subs:
        name = sub.exit
        path = f"subsystems.{sub.name}.exit"
        exit_cond = conds[name]
        if exit_cond.region is None:
            found = _exit_problems(spec, sub, key_of, _TargetMembership(target))
            problems.extend(found)
            if name not in cells:
                first = exit_cond.states[0]
                cells[name] = None if found else (key_of(first), target.contains_state(first))
            continue
        own: list[ModelFileError] = []
        key: list[int] = []
        for c, other in enumerate(subs):
            inside = check.entry_relation(name, other, path, sub.name)
            if isinstance(inside, ModelFileError):
                own.append(inside)
                break
            if inside:
                key.append(c)
        rel = check.relation(name, spec.target)
        if isinstance(rel, UndecidableRelationError):
            own.append(NotComposableError(
                f"whether the exit set of '{sub.name}' ('{name}') lies in the target '{spec.target}' "
                f"cannot be decided: {rel}", file=spec.source, path=path, line=spec.line_of(path)))
        elif rel not in _INSIDE and rel != "disjoint":
            inside_pt = check._common_point(exit_cond, target)
            outside_pt = check._point_outside(exit_cond, [target])
            shown = "" if outside_pt is None else f", {_format_point(outside_pt)} only in the exit set"
            own.append(NotComposableError(
                f"the exit set of '{sub.name}' ('{name}') partly overlaps the target '{spec.target}' "
                f"(state {_format_point(inside_pt)} is in both{shown}); it must lie in the target "
                "or be disjoint from it", file=spec.source, path=path, line=spec.line_of(path)))
        problems.extend(own)
        if name not in cells:
            cells[name] = None if own else (tuple(key), rel in _INSIDE)

    target_is_exit = False
    for name in dict.fromkeys(s.exit for s in subs):
        if name == spec.target or check.relation(name, spec.target) == "equal":
            target_is_exit = True
            break
    initial_key = key_of(spec.initial)
    problems.extend(_assumption_problems(spec, target_is_exit, bool(initial_key)))
    if problems:
        raise ModelValidationError(problems)

    # Classes: the initial cell, then the exit cells in order of first appearance.
    order: dict[tuple[int, ...], tuple[list[State], list[str]]] = {}
    goal_members: tuple[list[State], list[str]] = ([], [])
    fail_members: tuple[list[State], list[str]] = ([], [])
    initial_in_target = target.contains_state(spec.initial)

    def place(key: tuple[int, ...], in_target: bool) -> tuple[list[State], list[str]]:
        if in_target:
            return goal_members
        if key:
            return order.setdefault(key, ([], []))
        return fail_members

    place(initial_key, initial_in_target)[0].append(spec.initial)
    for name, cell in cells.items():
        assert cell is not None
        members = place(*cell)
        members[1].append(name)
        for x in conds[name].states:
            if x not in members[0]:
                members[0].append(x)

    sub_names = tuple(s.name for s in subs)
    states: list[HLMState] = []
    class_of_key: dict[tuple[int, ...], int] = {}
    for k, (xs, names) in order.items():
        class_of_key[k] = len(states)
        states.append(HLMState(len(states), "inner", k, tuple(xs), sub_names, tuple(names)))
    goal = len(states)
    states.append(HLMState(goal, "goal", (), tuple(goal_members[0]), sub_names, tuple(goal_members[1])))
    fail = len(states)
    states.append(HLMState(fail, "fail", (), tuple(fail_members[0]), sub_names, tuple(fail_members[1])))

    def class_of(cell: tuple[tuple[int, ...], bool]) -> int:
        key, in_target = cell
        return goal if in_target else class_of_key.get(key, fail)

    succ = []
    for sub in subs:
        cell = cells[sub.exit]
        assert cell is not None
        succ.append(class_of(cell))
    initial = class_of((initial_key, initial_in_target))
    return HighLevelModel(model=spec, subsystems=sub_names, states=tuple(states),
                          initial=initial, goal=goal, fail=fail, succ=tuple(succ))
