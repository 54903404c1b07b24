"""Decomposition of the task specification into subtask specifications (the paper's Sec. 5).

Given the HLM and the task "reach the goal with probability >= T" (T = 1 - delta),
find success probabilities p_c, the smallest that still admit a meta-policy
meeting the task. Equations (1)-(5) of the paper:

    min  sum_c p_c
    s.t. sum_c x(s,c) - sum_{(s',c'): succ(c') = s} p_c' x(s',c') = [s = s_init]
                                           for every non-terminal HLM state s   (flow)
         sum_{(s,c): succ(c) = goal} p_c x(s,c) >= T                             (task)
         x(s,c) >= 0,  0 <= p_c <= 1

where x(s,c) is the expected number of times subsystem c is run from HLM
state s. The refinement variant (6)-(8) minimises sum_c (p_c - est_c) with
p_c >= est_c for subsystems with an estimate and p_c <= cap_c for subsystems
whose training budget is spent. Both are one problem here: bounds
``lower <= p <= upper`` (lower = estimates or 0, upper = caps or 1) and the
objective sum_c (p_c - lower_c), which differs from sum_c p_c by a constant.

The products p_c x(s,c) make it a nonconvex bilinear program. This module
states it: :class:`SynthesisProblem` (the data), :class:`SynthesisResult`
(what every solver returns), :func:`synthesis_model` (the program as a
Pyomo model), and what every solver needs from the problem
(:func:`path_specification`, the closed-form optimum on a fixed path;
:func:`verify_spec`, :func:`infeasible_result`, :func:`trivial_result`).
The solvers are :mod:`verification.exact_synthesis` (structural and exact,
the default) and :mod:`verification.mccormick` (McCormick relaxations with
HiGHS inside a spatial branch-and-bound); :func:`verification.synthesis.synthesize`
dispatches between them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from hlm.build import HighLevelModel
from hlm.errors import MissingDependencyError, ParameterError, did_you_mean
from hlm.model import Model
from hlm.numbers import as_float, exact_of
from verification.decide import NEAR
from verification.reachability import ReachabilityResult, max_reach_graph

Status = Literal["optimal", "infeasible", "limit"]


@dataclass(frozen=True)
class SynthesisProblem:
    """A decomposition problem: the HLM, the task threshold and bounds on every p_c.

    Attributes:
        hlm: The HLM.
        threshold: Required probability T of reaching the goal.
        lower: Lower bound per subsystem (its estimate, else 0).
        upper: Upper bound per subsystem (its cap, else 1).
        capped: Which subsystems have a cap (budget exhausted).
        estimated: Which subsystems have an estimate.
    """

    hlm: HighLevelModel = field(repr=False)
    threshold: float
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    capped: np.ndarray = field(repr=False)
    estimated: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.0:
            raise ParameterError(f"threshold must lie in [0, 1], found {self.threshold}")
        bad = np.flatnonzero(self.lower > self.upper)
        if bad.size:
            c = int(bad[0])
            raise ParameterError(
                f"subsystem '{self.hlm.subsystems[c]}': its estimate {self.lower[c]} exceeds its cap "
                f"{self.upper[c]}")
        for a in (self.lower, self.upper, self.capped, self.estimated):
            a.setflags(write=False)

    @classmethod
    def from_model(cls, hlm: HighLevelModel, threshold: float, *,
                   estimates: Mapping[str, float] | None = None,
                   caps: Mapping[str, float] | None = None) -> SynthesisProblem:
        """The refinement problem of a model file: its estimates as lower bounds, its caps as upper.

        Args:
            hlm: The HLM (its spec supplies success_prob / rollouts and max_success_prob).
            threshold: The task's required probability.
            estimates: Estimates by subsystem name that replace or add to the file's.
            caps: Caps by subsystem name that replace or add to the file's.

        Raises:
            ParameterError: An unknown subsystem name or a value outside [0, 1].
        """
        lower, upper, capped, estimated = model_bounds(hlm.model, hlm.subsystems, estimates, caps)
        return cls(hlm=hlm, threshold=as_float(threshold), lower=lower, upper=upper, capped=capped,
                   estimated=estimated)

    @classmethod
    def unrefined(cls, hlm: HighLevelModel, threshold: float) -> SynthesisProblem:
        """Equations (1)-(5): no estimates, no caps (0 <= p_c <= 1)."""
        n = len(hlm.subsystems)
        return cls(hlm=hlm, threshold=as_float(threshold), lower=np.zeros(n), upper=np.ones(n),
                   capped=np.zeros(n, dtype=bool), estimated=np.zeros(n, dtype=bool))

    def objective(self, spec: np.ndarray) -> float:
        """sum_c (p_c - lower_c)."""
        return float(np.sum(spec - self.lower))


@dataclass(frozen=True)
class SynthesisResult:
    """Subtask specifications and how sure we are that they are optimal.

    Attributes:
        problem: The problem solved.
        status: ``optimal`` (gap within tolerance), ``infeasible`` (no
            specification within the caps meets the threshold) or ``limit``
            (stopped by a time or node limit: not proven optimal).
        spec: Required p_c per subsystem (None when infeasible).
        objective: sum_c (spec_c - lower_c) (inf when infeasible).
        bound: Certified lower bound on the optimal objective.
        policy: A meta-policy (subsystem index per HLM state) that meets the
            threshold under ``spec``; under the caps when infeasible.
        predicted: Maximum probability of reaching the goal under ``spec``,
            recomputed by :mod:`verification.reachability`; when infeasible,
            the best achievable under the caps.
        binding_caps: When infeasible, the capped subsystems on the best
            route under the caps.
        solver: Which solver produced it.
        seconds: Wall time.
        iterations: Shortest-path calls (exact) or nodes (branch-and-bound).
    """

    problem: SynthesisProblem = field(repr=False)
    status: Status
    spec: np.ndarray | None = field(repr=False)
    objective: float
    bound: float
    policy: tuple[int | None, ...] = field(repr=False)
    predicted: float
    binding_caps: tuple[str, ...] = ()
    solver: str = ""
    seconds: float = 0.0
    iterations: int = 0

    @property
    def feasible(self) -> bool:
        """Whether a specification meeting the threshold was found."""
        return self.spec is not None

    @property
    def gap(self) -> float:
        """objective - bound (0 when proven optimal to the last digit)."""
        return self.objective - self.bound if self.feasible else 0.0

    @property
    def relative_gap(self) -> float:
        """gap / max(1, |objective|), as MIP solvers report it."""
        return self.gap / max(1.0, abs(self.objective)) if self.feasible else 0.0

    @property
    def route(self) -> tuple[str, ...]:
        """Subsystems the meta-policy runs from the initial state."""
        hlm = self.problem.hlm
        return tuple(hlm.subsystems[c] for c in hlm.route(self.policy))

    def spec_of(self, name: str) -> float:
        """The required success probability of one subsystem."""
        if self.spec is None:
            raise ParameterError("the problem is infeasible: there is no specification")
        return float(self.spec[self.problem.hlm.index[name]])

    def largest_gap(self) -> tuple[str, float] | None:
        """The paper's selection rule: the subsystem with the largest p_c - est_c, and that gap.

        None when infeasible or when every gap is 0 (the estimates already suffice).
        """
        return next(iter(self.largest_gaps(1)), None)

    def largest_gaps(self, n: int) -> list[tuple[str, float]]:
        """Up to ``n`` subsystems with the largest positive gaps p_c - est_c, largest first (ties: HLM
        order, as :meth:`largest_gap` picks; parallel ICRL trains these together)."""
        return largest_gaps(self.spec, self.problem.lower, self.problem.hlm.subsystems, n)

    def training_picks(self, n: int) -> list[tuple[str, float]]:
        """Parallel ICRL's round: :meth:`largest_gaps`, then, if that leaves workers idle, route
        subsystems that already meet their specification but can still improve
        (:meth:`room_on_route`; :func:`training_picks`)."""
        return training_picks(self.spec, self.problem.lower, self.problem.upper, self.problem.hlm.subsystems,
                              self.route, n)

    def room_on_route(self, n: int, skip: Collection[str] = ()) -> list[tuple[str, float]]:
        """Up to ``n`` subsystems of the route, not in ``skip``, whose lower bound lies below their
        upper bound by more than 1e-9 (:func:`room_on_route`)."""
        return room_on_route(self.spec, self.problem.lower, self.problem.upper, self.problem.hlm.subsystems,
                             self.route, n, skip)

    def describe(self) -> str:
        """One line: status, objective and gap."""
        if self.status == "infeasible":
            caps = ", ".join(self.binding_caps) or "none"
            return (f"infeasible: the best achievable probability under the caps is "
                    f"{self.predicted:.10g} < {self.problem.threshold:g} (binding caps: {caps})")
        if self.status == "limit":
            return (f"not proven optimal, gap {self.gap:.3g} (relative {self.relative_gap:.3g}); "
                    f"objective {self.objective:.10g}, bound {self.bound:.10g}")
        return f"optimal: objective {self.objective:.10g}, gap {self.gap:.2g}"


def largest_gaps(spec: np.ndarray | None, lower: np.ndarray, names: Sequence[str], n: int
                 ) -> list[tuple[str, float]]:
    """Up to ``n`` subsystems with the largest positive gaps spec_c - lower_c, largest first (ties in
    subsystem order); none without a specification."""
    if spec is None:
        return []
    gaps = spec - lower
    order = sorted(range(len(gaps)), key=lambda c: (-float(gaps[c]), c))
    return [(names[c], float(gaps[c])) for c in order[:n] if gaps[c] > 0]


def room_on_route(spec: np.ndarray | None, lower: np.ndarray, upper: np.ndarray, names: Sequence[str],
                  route: Sequence[str], n: int, skip: Collection[str] = ()) -> list[tuple[str, float]]:
    """Up to ``n`` subsystems of ``route`` (each once), not in ``skip``, whose lower bound lies below
    their upper bound by more than 1e-9: most room (upper - lower) first, ties in subsystem order;
    each with its gap spec_c - lower_c (0 where the specification asks no more than the bound)."""
    if spec is None:
        return []
    index = {name: c for c, name in enumerate(names)}
    room = [(float(upper[c] - lower[c]), c) for c in dict.fromkeys(index[name] for name in route)
            if names[c] not in skip and upper[c] - lower[c] > 1e-9]
    room.sort(key=lambda rc: (-rc[0], rc[1]))
    return [(names[c], float(spec[c] - lower[c])) for _, c in room[:n]]


def training_picks(spec: np.ndarray | None, lower: np.ndarray, upper: np.ndarray, names: Sequence[str],
                   route: Sequence[str], n: int) -> list[tuple[str, float]]:
    """Parallel ICRL's round: :func:`largest_gaps`, then, if that leaves workers idle, subsystems of
    ``route`` that already meet their specification but can still improve (:func:`room_on_route`).

    The fill is for a round that has some positive gap but fewer than ``n``. Raising one of the
    fill lowers what the next specification asks of the others. Without a positive gap there is
    no round: the lower bounds already meet the threshold.
    """
    picks = largest_gaps(spec, lower, names, n)
    if not picks or len(picks) >= n:
        return picks
    return picks + room_on_route(spec, lower, upper, names, route, n - len(picks),
                                 skip={name for name, _ in picks})


def verify_spec(problem: SynthesisProblem, spec: np.ndarray) -> ReachabilityResult:
    """Re-verify a specification with the reachability module; raises if it misses the task."""
    if np.any(spec < problem.lower) or np.any(spec > problem.upper):
        raise ParameterError("specification outside the bounds")
    r = max_reach_graph(problem.hlm, spec)
    if not _meets(r, problem.threshold):
        raise ParameterError(
            f"specification reaches the goal with probability {r.value!r} < {problem.threshold!r}")
    return r


def _meets(r: ReachabilityResult, threshold: float) -> bool:
    """``r.meets(threshold)``, first tried on the route of ``r``'s policy as a witness.

    The maximum is at least the exact product along any route to the goal, so a route whose
    exact product reaches T decides the verdict in O(route length); only otherwise does
    :meth:`ReachabilityResult.meets` decide it (at the threshold's edge, by a rational
    Dijkstra over every subsystem: seconds at 10^5). The verdict is the same either way.
    """
    hlm = r.hlm
    route = hlm.route(r.policy)
    if route and hlm.succ[route[-1]] == hlm.goal:
        given = r.params if r.given is None or isinstance(r.given, np.ndarray) else None
        if given is not None and _product_at_least(given[list(route)], threshold):
            return True
    return r.meets(threshold)


def infeasible_result(problem: SynthesisProblem, solver: str, seconds: float, iterations: int
                      ) -> SynthesisResult | None:
    """The infeasible result if even the caps cannot meet the threshold, else None."""
    best = max_reach_graph(problem.hlm, problem.upper)
    if _meets(best, problem.threshold):
        return None
    hlm = problem.hlm
    binding = tuple(hlm.subsystems[c] for c in hlm.route(best.policy) if problem.capped[c])
    return SynthesisResult(problem=problem, status="infeasible", spec=None, objective=float("inf"),
                           bound=float("inf"), policy=best.policy, predicted=best.value,
                           binding_caps=binding, solver=solver, seconds=seconds,
                           iterations=iterations)


def trivial_result(problem: SynthesisProblem, solver: str, seconds: float) -> SynthesisResult | None:
    """spec = lower, optimal with objective 0, when the estimates already meet the threshold."""
    at_lower = max_reach_graph(problem.hlm, problem.lower)
    if not _meets(at_lower, problem.threshold):
        return None
    return SynthesisResult(problem=problem, status="optimal", spec=problem.lower, objective=0.0,
                           bound=0.0, policy=at_lower.policy, predicted=at_lower.value, solver=solver,
                           seconds=seconds, iterations=0)


def synthesis_model(problem: SynthesisProblem) -> Any:
    """Equations (1)-(5) / (6)-(8) as a Pyomo ConcreteModel.

    Components: ``P[c]`` (success probabilities, bounded by the problem),
    ``X[k]`` for every (state, subsystem) choice k of a non-terminal state
    (bounded by 1: for T > 0 some optimum follows a simple path, each choice
    run at most once; for T = 0 the bound can cut off every flow, for example
    when the initial state's only subsystem loops back with p >= 1/2, but
    then p = lower is optimal and the solvers return it without the program),
    ``flow[s]``, ``task`` and the objective ``spec_size`` = sum (P - lower).
    Choice k is ``(problem.hlm.choice_state[k], problem.hlm.choice_subsystem[k])``.
    """
    try:
        import pyomo.environ as pyo
    except ImportError:
        raise MissingDependencyError("pyomo", "synthesis") from None
    hlm = problem.hlm
    rows = program_rows(problem)
    cc = rows.choice_subsystem
    inner = [s.index for s in hlm.states if s.kind == "inner"]
    m = pyo.ConcreteModel(name=f"decomposition of {hlm.model.name}")
    m.C = pyo.RangeSet(0, rows.n_sub - 1)
    m.K = pyo.RangeSet(0, len(cc) - 1)
    m.S = pyo.Set(initialize=inner)
    m.P = pyo.Var(m.C, bounds=lambda _, c: (float(problem.lower[c]), float(problem.upper[c])))
    m.X = pyo.Var(m.K, bounds=(0.0, 1.0))
    flows = dict(zip(inner, rows.flow, strict=True))

    def flow(model: Any, s: int) -> Any:
        out, into, rhs = flows[s]
        return (sum(model.X[k] for k in out) - sum(model.P[cc[k]] * model.X[k] for k in into)
                == rhs)

    m.flow = pyo.Constraint(m.S, rule=flow)
    m.task = pyo.Constraint(expr=sum(m.P[cc[k]] * m.X[k] for k in rows.task) >= problem.threshold)
    m.spec_size = pyo.Objective(expr=sum(m.P[c] - float(problem.lower[c]) for c in m.C),
                                sense=pyo.minimize)
    return m


@dataclass(frozen=True)
class ProgramRows:
    """The rows of the decomposition program, solver-neutral (:func:`program_rows`).

    ``flow`` holds, per inner HLM state in state order, (choices out, choices
    in, right-hand side); ``task`` the choices into the goal. A choice k in a
    bilinear term multiplies P[choice_subsystem[k]] and X[k].
    """

    n_sub: int
    choice_subsystem: list[int]
    flow: list[tuple[list[int], list[int], float]]
    task: list[int]


def model_bounds(model: Model, order: tuple[str, ...], estimates: Mapping[str, float] | None = None,
                 caps: Mapping[str, float] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A model file's bounds on every p_c in ``order``: (lower, upper, capped, estimated), its
    estimates (0 where none) as lower bounds and its caps (1 where none) as upper ones, with
    ``estimates`` and ``caps`` by name replacing or adding to the file's.

    Raises:
        ParameterError: An unknown subsystem name or a value outside [0, 1].
    """
    values: dict[str, float | None] = {s.name: s.estimate for s in model.subsystems}
    cap_values: dict[str, float | None] = {s.name: s.max_success_prob for s in model.subsystems}
    for given, into in ((estimates, values), (caps, cap_values)):
        for name, v in (given or {}).items():
            if name not in values:
                raise ParameterError(f"unknown subsystem '{name}'{did_you_mean(name, order)}")
            if not 0.0 <= float(v) <= 1.0:
                raise ParameterError(f"'{name}': expected a probability in [0, 1], found {v}")
            into[name] = float(v)
    estimated = np.array([values[n] is not None for n in order])
    lower = np.array([values[n] or 0.0 for n in order], dtype=np.float64)
    capped = np.array([cap_values[n] is not None for n in order])
    upper = np.array([1.0 if cap_values[n] is None else cap_values[n] for n in order], dtype=np.float64)
    return lower, upper, capped, estimated


def program_rows(problem: SynthesisProblem) -> ProgramRows:
    """The flow and task rows of equations (1)-(5) for every solver that builds its own model."""
    hlm = problem.hlm
    cs = hlm.choice_state.tolist()
    cc = hlm.choice_subsystem.tolist()
    into: dict[int, list[int]] = {}
    out_of: dict[int, list[int]] = {}
    for k, (s, c) in enumerate(zip(cs, cc, strict=True)):
        out_of.setdefault(s, []).append(k)
        into.setdefault(hlm.succ[c], []).append(k)
    flow = [(out_of.get(s.index, []), into.get(s.index, []), 1.0 if s.index == hlm.initial else 0.0)
            for s in hlm.states if s.kind == "inner"]
    return ProgramRows(n_sub=len(hlm.subsystems), choice_subsystem=cc, flow=flow,
                       task=into.get(hlm.goal, []))


def path_specification(lower: np.ndarray, upper: np.ndarray, threshold: float
                       ) -> tuple[float, np.ndarray] | None:
    """The cheapest p on a fixed path: clip(lam, lower, upper) with prod p >= threshold.

    Args:
        lower: Lower bounds of the path's subsystems.
        upper: Upper bounds of the path's subsystems.
        threshold: Required product.

    Returns:
        (lam, p) with the smallest such lam, or None if even ``upper`` falls short.
        The exact (rational) product of p is >= threshold
        (:func:`verification.decide.product_at_least`, :func:`_product_at_least`), and so is its product
        multiplied in path order from the last subsystem, as the
        reachability module computes it.
    """
    if threshold <= 0.0:
        return 0.0, lower.copy()
    if not _product_at_least(upper, threshold):
        return None
    if _product_at_least(lower, threshold):
        return 0.0, lower.copy()
    log_t = math.log(threshold)
    # Water-filling: increase lam through the breakpoints lower_i (become free) and
    # upper_i (become fixed); between breakpoints sum log clip = fixed + n_free * log lam.
    points = np.unique(np.concatenate([lower, upper])).tolist()
    lam = float(points[-1])

    def reaches(j: int) -> bool:
        """Whether sum log clip(points[j]) >= log T: nondecreasing in j."""
        return bool(np.sum(np.log(np.clip(points[j], lower, upper))) >= log_t)

    # The first breakpoint hi = points[j], j >= 1, where the sum reaches log T, by bisection
    # (O(L log L); points[j] > 0 for j >= 1, the points being distinct and >= 0).
    if len(points) > 1 and reaches(len(points) - 1):
        below, j = 0, len(points) - 1  # reaches(j); not reaches(i) for 1 <= i <= below
        while j - below > 1:
            mid = (below + j) // 2
            if reaches(mid):
                j = mid
            else:
                below = mid
        lo, hi = points[j - 1], points[j]
        free = (lower <= lo) & (upper >= hi)
        fixed = np.sum(np.log(np.clip(hi, lower, upper)[~free]))
        n_free = int(free.sum())
        lam = float(math.exp((log_t - fixed) / n_free)) if n_free else float(hi)
        lam = min(max(lam, float(lo)), float(hi))
    p = np.clip(lam, lower, upper)
    # Raise lam by ulps until the exact product suffices, and the floating-point product the
    # reachability module reports does too (so the printed prediction is never below T).
    for _ in range(1000):
        if _product_at_least(p, threshold) and _product(p) >= threshold:
            return lam, p
        lam = float(np.nextafter(lam, 2.0))
        p = np.clip(lam, lower, upper)
    return None  # pragma: no cover - only if upper's product is threshold to within ulps


def _product_at_least(p: np.ndarray, threshold: float) -> bool:
    """:func:`verification.decide.product_at_least` for an array of floats in [0, 1].

    The same verdict: the same float product, decided by
    :func:`verification.decide.at_least`'s rule (exactly within ``NEAR`` of
    the threshold). The exact product is one product of integer significands
    and a power of two, compared with T in integers: a route of 700
    subsystems costs under 1 ms, not the 15-20 ms of a product of Fractions
    that reduces at every factor.
    """
    value = 1.0
    for q in p.tolist():
        value *= q
    t = exact_of(threshold)
    if abs(value - float(t)) > NEAR:
        return value >= float(t)
    significand, exponent = np.frexp(np.asarray(p, dtype=np.float64))  # p = s 2^e, s in [0.5, 1)
    digits = (significand * 2.0**53).astype(np.int64).tolist()  # exact: 53-bit significands
    while len(digits) > 1:  # pairwise: the operands grow evenly
        digits = [a * b for a, b in itertools.zip_longest(digits[::2], digits[1::2], fillvalue=1)]
    numerator = digits[0] if digits else 1
    shift = int(exponent.sum()) - 53 * p.size  # exact product = numerator * 2^shift
    if shift >= 0:
        return (numerator << shift) * t.denominator >= t.numerator
    return numerator * t.denominator >= t.numerator << -shift


def _product(p: np.ndarray) -> float:
    """prod p multiplied from the last element backwards, as the graph method does."""
    v = 1.0
    for q in p[::-1].tolist():
        v = q * v
    return v
