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

Complexity: O(sum of condition sizes + number of (state, subsystem) pairs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hlm.errors import (
    AssumptionError,
    ModelFileError,
    ModelValidationError,
    NotComposableError,
    ParameterError,
    did_you_mean,
)
from hlm.io import format_state
from hlm.model import ModelSpec, State

StateKind = Literal["inner", "goal", "fail"]
ParamValues = Mapping[str, float] | Sequence[float] | np.ndarray


@dataclass(frozen=True)
class HLMState:
    """One state of the HLM: an equivalence class of environment states.

    Attributes:
        index: Position in :attr:`HighLevelModel.states`.
        kind: ``inner`` (some subsystem may start here), ``goal`` or ``fail``.
        available: Indices of the subsystems that may start here, in file order.
        env_states: The environment states of the class that the model names.
        label: A short human name: ``{c0,c1}``, ``goal`` or ``fail``.
    """

    index: int
    kind: StateKind
    available: tuple[int, ...]
    env_states: tuple[State, ...]
    label: str


@dataclass(frozen=True)
class HighLevelModel:
    """The HLM: a parametric MDP whose actions are the subsystems.

    Attributes:
        spec: The model it was built from.
        subsystems: Subsystem names in file order; parameter vectors use this order.
        states: The HLM states: inner classes (the initial one first), goal, fail.
        initial: Index of the class of the initial state.
        goal: Index of the goal class.
        fail: Index of the failure class.
        succ: succ(c) for every subsystem index c.
    """

    spec: ModelSpec
    subsystems: tuple[str, ...]
    states: tuple[HLMState, ...]
    initial: int
    goal: int
    fail: int
    succ: tuple[int, ...]
    choice_state: np.ndarray = field(init=False, repr=False, compare=False)
    choice_subsystem: np.ndarray = field(init=False, repr=False, compare=False)
    succ_array: np.ndarray = field(init=False, repr=False, compare=False)
    index: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pairs = [(s.index, c) for s in self.states for c in s.available]
        cs = np.array([p[0] for p in pairs], dtype=np.int64)
        cc = np.array([p[1] for p in pairs], dtype=np.int64)
        cs.setflags(write=False)
        cc.setflags(write=False)
        succ = np.array(self.succ, dtype=np.int64)
        succ.setflags(write=False)
        object.__setattr__(self, "succ_array", succ)
        object.__setattr__(self, "choice_state", cs)
        object.__setattr__(self, "choice_subsystem", cc)
        object.__setattr__(self, "index", {n: i for i, n in enumerate(self.subsystems)})

    @property
    def n_states(self) -> int:
        """Number of HLM states, goal and failure included."""
        return len(self.states)

    def params(self, values: ParamValues) -> np.ndarray:
        """Success probabilities as a vector in subsystem order.

        Args:
            values: A mapping from every subsystem name to its probability, or
                a sequence in subsystem order.

        Raises:
            ParameterError: A subsystem is missing or unknown, or a value is
                outside [0, 1].
        """
        if isinstance(values, Mapping):
            unknown = [k for k in values if k not in self.index]
            if unknown:
                raise ParameterError(
                    f"unknown subsystem '{unknown[0]}'{did_you_mean(unknown[0], self.subsystems)}")
            missing = [n for n in self.subsystems if n not in values]
            if missing:
                raise ParameterError(f"no success probability for {', '.join(missing)}")
            p = np.array([float(values[n]) for n in self.subsystems], dtype=np.float64)
        else:
            p = np.array(values, dtype=np.float64).reshape(-1)
            if p.shape[0] != len(self.subsystems):
                raise ParameterError(
                    f"expected {len(self.subsystems)} success probabilities, found {p.shape[0]}")
        bad = np.flatnonzero(~((p >= 0.0) & (p <= 1.0)))
        if bad.size:
            i = int(bad[0])
            raise ParameterError(
                f"success probability of '{self.subsystems[i]}' must lie in [0, 1], found {p[i]}")
        p.setflags(write=False)
        return p

    def estimates(self) -> np.ndarray:
        """The model file's success estimates (success_prob, else pooled rollouts).

        Raises:
            ParameterError: Some subsystem has neither; all of them are named.
        """
        values = {s.name: s.estimate for s in self.spec.subsystems}
        missing = [n for n, v in values.items() if v is None]
        if missing:
            raise ParameterError(
                f"{self.spec.source}: no success_prob or rollouts for {', '.join(missing)}; "
                "give one for every subsystem")
        return self.params({n: float(v) for n, v in values.items() if v is not None})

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


def _key_label(names: Sequence[str]) -> str:
    return "{" + ",".join(names) + "}"


def build_hlm(spec: ModelSpec) -> HighLevelModel:
    """Build the HLM of a model, checking composability and the paper's assumptions.

    Raises:
        ModelValidationError: Every violated check, each naming the subsystems
            and a state involved.
    """
    problems: list[ModelFileError] = []

    def problem(cls: type[ModelFileError], msg: str, path: str) -> None:
        problems.append(cls(msg, file=spec.source, path=path, line=spec.line_of(path)))

    # M(x): the subsystems whose entry set contains x, in file order.
    members: dict[State, list[int]] = {}
    for c, sub in enumerate(spec.subsystems):
        for x in spec.entry_set(sub):
            members.setdefault(x, []).append(c)
    target = spec.conditions[spec.target].state_set

    def key_of(x: State) -> tuple[int, ...]:
        return tuple(members.get(x, ()))

    # Composability: all exit states of c share M(x) and target membership.
    for sub in spec.subsystems:
        exit_states = spec.conditions[sub.exit].states
        first = exit_states[0]
        k0 = set(key_of(first))
        for x in exit_states[1:]:
            kx = set(key_of(x))
            if kx != k0:
                d = min(kx ^ k0)
                inside, outside = (x, first) if d in kx else (first, x)
                problem(NotComposableError,
                        f"'{sub.name}' and '{spec.subsystems[d].name}' are not composable: the exit "
                        f"set of '{sub.name}' ('{sub.exit}') partly overlaps the entry set of "
                        f"'{spec.subsystems[d].name}' (state {format_state(inside)} is in both, "
                        f"{format_state(outside)} only in the exit set)",
                        f"subsystems.{sub.name}.exit")
                break
        in_target = [x in target for x in exit_states]
        if any(in_target) and not all(in_target):
            x_in = exit_states[in_target.index(True)]
            x_out = exit_states[in_target.index(False)]
            problem(NotComposableError,
                    f"the exit set of '{sub.name}' ('{sub.exit}') partly overlaps the target "
                    f"'{spec.target}' (state {format_state(x_in)} is in both, "
                    f"{format_state(x_out)} only in the exit set); it must equal the target "
                    "or be disjoint from it",
                    f"subsystems.{sub.name}.exit")

    if not any(spec.conditions[s.exit].state_set == target for s in spec.subsystems):
        problem(AssumptionError,
                f"the target '{spec.target}' is no subsystem's exit set; some subsystem must "
                "end exactly in the target",
                "target")
    if not members.get(spec.initial):
        problem(AssumptionError,
                f"no subsystem is available at the initial state {format_state(spec.initial)}; "
                "some subsystem's entry set must contain it",
                "initial")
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

    states: list[HLMState] = []
    class_of_key: dict[tuple[int, ...], int] = {}
    for k, xs in order.items():
        class_of_key[k] = len(states)
        states.append(HLMState(len(states), "inner", k, tuple(xs),
                               _key_label([spec.subsystems[c].name for c in k])))
    goal = len(states)
    states.append(HLMState(goal, "goal", (), tuple(goal_states), "goal"))
    fail = len(states)
    states.append(HLMState(fail, "fail", (), tuple(fail_states), "fail"))

    succ: list[int] = []
    for sub in spec.subsystems:
        x = spec.conditions[sub.exit].states[0]
        succ.append(goal if x in target else class_of_key.get(key_of(x), fail))

    initial = goal if spec.initial in target else class_of_key[key_of(spec.initial)]
    return HighLevelModel(spec=spec, subsystems=tuple(s.name for s in spec.subsystems),
                          states=tuple(states), initial=initial, goal=goal, fail=fail,
                          succ=tuple(succ))
