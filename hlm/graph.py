"""The HLM as a networkx graph: states as nodes, subsystems as edges (:func:`to_networkx`).

The graph is a :class:`networkx.MultiDiGraph` with one node per HLM state (its index), goal and
failure included, and one edge per (state, available subsystem) pair: from every state where the
subsystem may start to succ(c), keyed by the subsystem's name. A subsystem whose entry set covers
several HLM states has one edge from each of them; two subsystems between the same pair of states
are two parallel edges with different keys. Every edge stands for the subsystem's *success*; its
failure (probability 1 - p_c, to the failure state) is implicit and has no edge. The failure
state is a node all the same, so that the graph holds every HLM state: it is isolated unless some
subsystem's exit set lies in no entry set (succ(c) is the failure state even on success, as
``dead_end`` in ``models/keydoor.yaml``).

Attributes (None where unknown):

- the graph: ``name`` (the model's), ``initial``, ``goal`` (None for a ``task:`` model), ``fail``,
  ``subsystems`` (names in file order), ``task`` (the formula of a ``task:`` model, else None),
  ``route`` (the highlighted route's subsystem names);
- a node: ``kind`` (``inner``, ``goal``, ``fail``, or ``end`` for an absorbing state of a
  ``task:`` model), ``label`` (a short text: the conditions that make up the state, at most
  three; the target's name for the goal; ``fail``),
  ``conditions`` (those names), ``available`` (the subsystems that may start there), ``atoms``
  (the formula's atoms it satisfies, sorted; ``()`` in a ``target:`` model), ``initial`` (bool);
- an edge: ``name``, ``estimate``, ``lower``, ``upper``, ``cap`` (from :class:`Figures`),
  ``spec`` (the synthesized p_c), ``on_route`` (bool) and ``route_step`` (the first step, from 1,
  at which the route runs it from this state).

networkx is imported when :func:`to_networkx` is called, not with this module (``import hlm``
needs only numpy and PyYAML). Drawing the graph is :mod:`hlm.draw`'s. Complexity: O(states +
(state, subsystem) pairs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np

from hlm.build import HighLevelModel
from hlm.errors import MissingDependencyError, ParameterError, RouteError, did_you_mean
from hlm.labelled import LabelledHLM, LabelledState
from hlm.model import Model

AnyHLM = HighLevelModel | LabelledHLM
"""What :func:`to_networkx` takes: the HLM of a ``target:`` model or of a ``task:`` model."""


def _frozen(values: Mapping[str, float]) -> Mapping[str, float]:
    return MappingProxyType({str(k): float(v) for k, v in values.items()})


@dataclass(frozen=True)
class Figures:
    """The numbers drawn on the edges, per subsystem name; a name left out has None there.

    Attributes:
        estimates: Success estimates p_c.
        lower: Lower bounds on p_c (a confidence bound, or a synthesis' lower bound).
        upper: Upper bounds on p_c.
        caps: Caps (``max_success_prob``: the training budget is spent).
    """

    estimates: Mapping[str, float] = field(default_factory=dict)
    lower: Mapping[str, float] = field(default_factory=dict)
    upper: Mapping[str, float] = field(default_factory=dict)
    caps: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("estimates", "lower", "upper", "caps"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    @classmethod
    def of_model(cls, model: Model, estimates: Mapping[str, float | None] | None = None) -> Figures:
        """The model file's estimates (``estimates``' where given, None values left out) and caps."""
        values: dict[str, float | None] = {s.name: s.estimate for s in model.subsystems}
        values.update(estimates or {})
        return cls(estimates={k: v for k, v in values.items() if v is not None},
                   caps={s.name: s.max_success_prob for s in model.subsystems
                         if s.max_success_prob is not None})

    @classmethod
    def of_bounds(cls, names: Sequence[str], lower: np.ndarray, upper: np.ndarray, capped: np.ndarray,
                  estimated: np.ndarray) -> Figures:
        """A synthesis problem's bounds in subsystem order (``SynthesisProblem.lower``, ``upper``,
        ``capped``, ``estimated``): the estimates are the lower bounds where ``estimated``, the caps
        the upper bounds where ``capped``."""
        return cls(estimates={n: float(lower[c]) for c, n in enumerate(names) if estimated[c]},
                   lower={n: float(lower[c]) for c, n in enumerate(names)},
                   upper={n: float(upper[c]) for c, n in enumerate(names)},
                   caps={n: float(upper[c]) for c, n in enumerate(names) if capped[c]})

    def check(self, hlm: AnyHLM) -> None:
        """Raise :class:`ParameterError` naming every unknown subsystem and value outside [0, 1]."""
        problems = []
        for what in ("estimates", "lower", "upper", "caps"):
            for name, value in getattr(self, what).items():
                if name not in hlm.index:
                    problems.append(f"{what}: unknown subsystem '{name}'{did_you_mean(name, hlm.subsystems)}")
                elif not 0.0 <= value <= 1.0:  # (NaN fails this too)
                    problems.append(f"{what}: '{name}': expected a probability in [0, 1], found {value}")
        if problems:
            raise ParameterError("; ".join(problems))


class SynthesisLike(Protocol):
    """What :func:`to_networkx` reads of a synthesis (:class:`verification.synthesis.SynthesisResult`)."""

    @property
    def spec(self) -> np.ndarray | None:
        """Required p_c per subsystem, in the HLM's subsystem order; None when infeasible."""

    @property
    def route(self) -> tuple[str, ...]:
        """The subsystems its meta-policy runs from the initial state."""


def route_edges(hlm: AnyHLM, route: Sequence[str]) -> dict[tuple[int, str], int]:
    """The (state, subsystem) edges a route runs, each with the first step (from 1) that runs it.

    The route starts in the initial state and, as every subsystem succeeds, goes on from succ(c).

    Raises:
        RouteError: A name is not a subsystem, or the subsystem cannot start where the route is.
    """
    out: dict[tuple[int, str], int] = {}
    s = hlm.initial
    for step, name in enumerate(route, 1):
        c = hlm.index.get(name)
        if c is None:
            raise RouteError(f"route step {step}: unknown subsystem '{name}'"
                             f"{did_you_mean(name, hlm.subsystems)}")
        state = hlm.states[s]
        if c not in state.available:
            here = ", ".join(hlm.subsystems[a] for a in state.available) or "none"
            raise RouteError(f"route step {step}: '{name}' cannot start in HLM state {s} ({state.label}), "
                             f"where the route is after {' -> '.join(route[:step - 1]) or 'no step'}; "
                             f"subsystems that can: {here}")
        out.setdefault((s, name), step)
        s = hlm.succ[c]
    return out


def state_conditions(hlm: AnyHLM) -> list[tuple[str, ...]]:
    """Per HLM state, the conditions that make it up: for the initial state the entry conditions
    (of the subsystems that may start there) holding the initial state, then the exit conditions
    of the subsystems that lead there, in file order (those of the failure state: exit sets in no
    entry set)."""
    model = hlm.model
    names: list[dict[str, None]] = [{} for _ in range(hlm.n_states)]
    init = hlm.states[hlm.initial]
    for c in init.available:
        for e in model.subsystems[c].entry:
            if model.conditions[e].contains_state(model.initial):
                names[hlm.initial][e] = None
    for c, s in enumerate(hlm.succ):
        names[s][model.subsystems[c].exit] = None
    return [tuple(n) for n in names]


def _short(names: Sequence[str], fallback: str, most: int = 3) -> str:
    if not names:
        return fallback
    if len(names) <= most:
        return "\n".join(names)
    return "\n".join(names[:most - 1]) + f"\n(+{len(names) - most + 1} more)"


def _networkx() -> Any:
    try:
        import networkx
    except ImportError:  # a base dependency, but an old install may lack it
        raise MissingDependencyError("networkx", "draw") from None
    return networkx


def to_networkx(hlm: AnyHLM, figures: Figures | None = None, synthesis: SynthesisLike | None = None,
                route: Sequence[str] | None = None) -> Any:
    """The HLM as a :class:`networkx.MultiDiGraph` (the module docstring lists its attributes).

    Args:
        hlm: A :class:`~hlm.build.HighLevelModel` or a :class:`~hlm.labelled.LabelledHLM`.
        figures: The numbers on the edges; None: the model file's estimates and caps
            (:meth:`Figures.of_model`).
        synthesis: A synthesis result: its ``spec`` goes on the edges and, unless ``route`` is
            given, its ``route`` is highlighted.
        route: The subsystems a meta-policy runs from the initial state (the optimal meta-policy's
            route, say); its edges get ``on_route``.

    Raises:
        ParameterError: ``figures`` names an unknown subsystem or a value outside [0, 1], or the
            synthesis' specification has the wrong length.
        RouteError: The route does not follow the HLM (:func:`route_edges`).
        MissingDependencyError: networkx is not installed.
    """
    nx = _networkx()
    figures = Figures.of_model(hlm.model) if figures is None else figures
    figures.check(hlm)
    spec = None if synthesis is None else synthesis.spec
    if spec is not None and len(spec) != len(hlm.subsystems):
        raise ParameterError(f"the synthesis' specification has {len(spec)} values for "
                             f"{len(hlm.subsystems)} subsystems")
    if route is None and synthesis is not None:
        route = synthesis.route
    steps = route_edges(hlm, route or ())
    conditions = state_conditions(hlm)
    goal, task = (hlm.goal, None) if isinstance(hlm, HighLevelModel) else (None, hlm.task.text)
    g = nx.MultiDiGraph(name=hlm.model.name, initial=hlm.initial, goal=goal, fail=hlm.fail,
                        subsystems=hlm.subsystems, task=task, route=tuple(route or ()))
    for state in hlm.states:
        s = state.index
        atoms = tuple(sorted(state.labels)) if isinstance(state, LabelledState) else ()
        if state.kind == "fail":
            label = "fail"
        elif state.kind == "goal":
            label = hlm.model.target
        else:
            label = _short(conditions[s], state.kind if state.kind != "inner" else state.label)
        g.add_node(s, kind=state.kind, label=label,
                   conditions=conditions[s], available=tuple(hlm.subsystems[c] for c in state.available),
                   atoms=atoms, initial=s == hlm.initial)
    for s, c in zip(hlm.choice_state.tolist(), hlm.choice_subsystem.tolist(), strict=True):
        name = hlm.subsystems[c]
        step = steps.get((s, name))
        g.add_edge(s, hlm.succ[c], key=name, name=name, estimate=figures.estimates.get(name),
                   lower=figures.lower.get(name), upper=figures.upper.get(name), cap=figures.caps.get(name),
                   spec=None if spec is None else float(spec[c]), on_route=step is not None,
                   route_step=step)
    return g

