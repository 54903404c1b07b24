"""Decomposition of a temporal-logic task on the product, with shared parameters.

The problem is the plain one (:mod:`verification.synthesis_problem`) stated on the product of
the labelled HLM with the formula's automaton (:mod:`verification.product`): find the smallest
specifications ``lower <= p <= upper`` (objective ``sum_c (p_c - lower_c)``) under which some
meta-policy satisfies the task with probability at least T. Subsystem c has *one* parameter
however many product states it is run from, so a route that runs c twice needs ``p_c^2``.

It is solved where no failure satisfies the task (the failure state's empty letter, read for ever
from where a failure leads, reaches no accepting automaton state; a task like ``F !door`` is
refused with a located error). Then a deterministic policy's probability is the product of p_c
along its path of successes in the product, some optimal policy follows a simple path (a cycle
never reaches the target), and the program is the flow program of the plain problem on the
product's rows: a variable ``X[k]`` per product choice, bounded by 1, a flow row per product
state whose value is not known, the task row summing the choices that enter a state of value 1;
the product terms ``P[c(k)] X[k]`` share ``P[c]`` across every choice of c. The McCormick
branch-and-bound (:func:`verification.mccormick.branch_and_bound`) solves it to a relative gap
of 1e-6; each node's p gives an incumbent through the path it prefers, priced exactly on that
path by :func:`weighted_specification` (for a fixed path with c run ``n_c`` times the optimum is
``p_c = clip(mu * n_c, lower_c, upper_c)`` for the smallest ``mu`` that reaches T: the KKT
conditions of ``min sum p_c`` subject to ``sum n_c log p_c >= log T``). Every specification
returned is re-checked on the product (:func:`verification.product.check_task`), and its exact
product meets T.

Two solvers: ``exact`` (the default, :mod:`verification.task_exact_synthesis`: a Lagrangian bound
and a label search over simple product paths that counts repeated subsystems, to an absolute gap
of 1e-9) and ``minlp`` (the McCormick branch-and-bound above, to a relative gap of ``rel_gap``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hlm.errors import ParameterError
from verification.decide import product_at_least
from verification.mccormick import branch_and_bound, form_from_rows
from verification.product import Product, TaskResult, check_task
from verification.synthesis_problem import ProgramRows, Status
from verification.task_exact_synthesis import search

TaskSolver = Literal["exact", "minlp"]


@dataclass(frozen=True)
class TaskSynthesisResult:
    """Specifications for a task's subsystems on the product.

    Attributes:
        status: ``optimal``, ``infeasible`` (not even the caps meet T) or ``limit``.
        spec: Required p_c per subsystem (None when infeasible).
        objective: sum_c (spec_c - lower_c) (inf when infeasible).
        bound: Certified lower bound on the optimal objective.
        check: The product checked at ``spec`` (at the caps when infeasible).
        binding_caps: When infeasible, the capped subsystems on the best route under the caps.
        lower, upper, capped: The bounds the problem had.
        threshold: T.
        seconds: Wall time.
        nodes: Branch-and-bound nodes solved, or labels the exact search popped.
        solver: ``exact`` or ``minlp``.
    """

    status: Status
    spec: np.ndarray | None
    objective: float
    bound: float
    check: TaskResult
    binding_caps: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    capped: np.ndarray
    threshold: float
    seconds: float
    nodes: int
    solver: TaskSolver = "minlp"

    @property
    def gap(self) -> float:
        """objective - bound (0 when proven optimal within the tolerance)."""
        return max(0.0, self.objective - self.bound) if self.spec is not None else 0.0


def _expanded(p: np.ndarray, counts: np.ndarray) -> list[float]:
    return [float(x) for x, n in zip(p.tolist(), counts.tolist(), strict=True) for _ in range(int(n))]


def weighted_specification(lower: np.ndarray, upper: np.ndarray, counts: np.ndarray, threshold: float
                           ) -> np.ndarray | None:
    """The cheapest p on a fixed path that runs subsystem i ``counts[i]`` times.

    ``min sum (p_i - lower_i)`` subject to ``prod p_i^counts[i] >= threshold`` and
    ``lower <= p <= upper``: ``p_i = clip(mu * counts[i], lower_i, upper_i)`` for the smallest
    ``mu`` that reaches the threshold, whose exact product meets it (raised by ulps where
    rounding would leave it short). None if even ``upper`` falls short.
    """
    if threshold <= 0.0:
        return lower.copy()
    if not product_at_least(_expanded(upper, counts), threshold):
        return None
    if product_at_least(_expanded(lower, counts), threshold):
        return lower.copy()
    log_t = math.log(threshold)
    n = counts.astype(float)

    def reach(mu: float) -> float:
        return float(np.sum(n * np.log(np.clip(mu * n, lower, upper))))

    lo, hi = 0.0, float(np.max(upper / n))
    for _ in range(200):
        mid = (lo + hi) / 2
        if mid <= lo or mid >= hi:
            break
        if reach(mid) >= log_t:
            hi = mid
        else:
            lo = mid
    mu = hi
    for _ in range(2000):
        p: np.ndarray = np.asarray(np.clip(mu * n, lower, upper), dtype=np.float64)
        if product_at_least(_expanded(p, counts), threshold):
            return p
        mu = math.nextafter(mu, math.inf) if mu > 0 else 5e-324
        mu *= 1 + 2.0**-50
    raise ParameterError("the specification on a fixed path could not be made to meet the threshold "
                         "exactly")  # pragma: no cover - the upper bounds meet it


def program(product: Product) -> tuple[ProgramRows, np.ndarray]:
    """The flow program's rows on the product (module docstring) and each choice's product row."""
    prod = product
    known = product.known
    open_state = known < 0
    row_state = np.repeat(np.arange(prod.n_states), np.diff(prod.row_group))
    rows = np.flatnonzero((prod.row_subsystem >= 0) & open_state[row_state])
    succ = prod.row_succ[rows]
    into: dict[int, list[int]] = {}
    out_of: dict[int, list[int]] = {}
    for k, (x, y) in enumerate(zip(row_state[rows].tolist(), succ.tolist(), strict=True)):
        out_of.setdefault(x, []).append(k)
        into.setdefault(y, []).append(k)
    flow = [(out_of.get(x, []), into.get(x, []), 1.0 if x == prod.initial else 0.0)
            for x in np.flatnonzero(open_state).tolist()]
    task = [k for k, y in enumerate(succ.tolist()) if known[y] == 1]
    return ProgramRows(n_sub=len(prod.hlm.subsystems), choice_subsystem=prod.row_subsystem[rows].tolist(),
                       flow=flow, task=task), rows


def _route_counts(result: TaskResult) -> np.ndarray | None:
    """How often the policy runs each subsystem along its path of successes, if that path ends in a
    state of value 1; else None."""
    prod = result.product
    counts = np.zeros(len(prod.hlm.subsystems), dtype=np.int64)
    x, seen = prod.initial, set()
    while x not in seen:
        seen.add(x)
        if prod.accepting[x]:
            return counts
        r = int(result.choice[x])
        if r < 0:
            return None
        c = int(prod.row_subsystem[r])
        if c < 0:  # an absorbing state of value 1 (its own row)
            return counts if result.lower[x] >= 1.0 else None
        counts[c] += 1
        x = int(prod.row_succ[r])
    return None


def synthesize_task(product: Product, threshold: float, lower: np.ndarray, upper: np.ndarray,
                    capped: np.ndarray, *, time_limit: float | None = 60.0, node_limit: int = 100_000,
                    rel_gap: float = 1e-6, solver: TaskSolver = "exact", tol: float = 1e-9,
                    max_labels: int = 2_000_000) -> TaskSynthesisResult:
    """The smallest specifications of a task's subsystems on the product (module docstring).

    Args:
        product: The product (no failure may satisfy its task).
        threshold: T.
        lower, upper: Bounds on every p_c (the estimates and the caps).
        capped: Which upper bounds are caps (named when infeasible).
        time_limit: Seconds either solver may search.
        node_limit: Branch-and-bound nodes (``minlp``).
        rel_gap: Relative gap (``minlp``).
        solver: ``exact`` (default) or ``minlp``.
        tol: Absolute gap (``exact``).
        max_labels: Labels the exact search may pop.

    Raises:
        ParameterError: A failure can satisfy the task, or the bounds are inconsistent.
    """
    t0 = time.perf_counter()
    names = product.hlm.subsystems
    bad = np.flatnonzero(lower > upper)
    if bad.size:
        c = int(bad[0])
        raise ParameterError(f"subsystem '{names[c]}': its estimate {lower[c]} exceeds its cap {upper[c]}")
    if product.failure_satisfies:
        raise ParameterError("a failure can satisfy this task (the failure state lies in no condition, "
                             "and the formula holds on it from some automaton state), so a subsystem's "
                             "success is not always better than its failure: --synthesize needs a task "
                             "that no failure satisfies")

    def done(status: Status, spec: np.ndarray | None, check: TaskResult, bound: float, nodes: int,
             binding: tuple[str, ...] = ()) -> TaskSynthesisResult:
        if spec is not None:
            spec.setflags(write=False)
        objective = float(np.sum(spec - lower)) if spec is not None else float("inf")
        return TaskSynthesisResult(status=status, spec=spec, objective=objective, bound=bound, check=check,
                                   binding_caps=binding, lower=lower, upper=upper, capped=capped,
                                   threshold=threshold, seconds=time.perf_counter() - t0, nodes=nodes,
                                   solver=solver)

    at_caps = check_task(product, upper)
    if not at_caps.holds(threshold):
        counts = _route_counts(at_caps)
        binding = tuple(names[c] for c in np.flatnonzero((counts if counts is not None else 0) > 0)
                        if capped[c]) if counts is not None else ()
        return done("infeasible", None, at_caps, float("inf"), 0, binding)
    at_lower = check_task(product, lower)
    if at_lower.holds(threshold):
        return done("optimal", lower.copy(), at_lower, 0.0, 0)
    if solver == "exact":
        return _solve_exact(product, threshold, lower, upper, at_caps, done, time_limit=time_limit,
                            tol=tol, max_labels=max_labels, t0=t0)
    rows, _ = program(product)
    form, p_cols = form_from_rows(rows, lower.astype(float), upper.astype(float), float(threshold))

    def incumbent_from(p: np.ndarray) -> tuple[float, np.ndarray] | None:
        counts = _route_counts(check_task(product, np.clip(p, lower, upper)))
        # the threshold as given (a number as written stays exact): priced as the check decides it
        spec = None if counts is None else _priced(lower, upper, counts, threshold)
        return None if spec is None else (float(np.sum(spec - lower)), spec)

    out = branch_and_bound(form, p_cols, incumbent_from, upper.astype(float), rel_gap=rel_gap,
                           time_limit=time_limit, node_limit=node_limit, t0=t0)
    spec = np.array(out.spec)
    check = check_task(product, spec)
    if not check.holds(threshold):  # pragma: no cover - every incumbent is priced to meet T
        raise ParameterError(f"the specification found reaches the task with {check.value!r} < {threshold!r}")
    return done("optimal" if out.status == "optimal" else "limit", spec, check, out.bound, out.nodes)


def _priced(lower: np.ndarray, upper: np.ndarray, counts: np.ndarray, threshold: float
            ) -> np.ndarray | None:
    """The cheapest specification on a path with these counts (every other subsystem at its
    estimate), or None if even the caps fall short there."""
    used = np.flatnonzero(counts)
    sol = weighted_specification(lower[used], upper[used], counts[used], threshold)
    if sol is None:
        return None
    spec = lower.copy()
    spec[used] = sol
    return spec


def _solve_exact(product: Product, threshold: float, lower: np.ndarray, upper: np.ndarray,
                 at_caps: TaskResult, done: Callable[..., TaskSynthesisResult], *,
                 time_limit: float | None, tol: float, max_labels: int, t0: float) -> TaskSynthesisResult:
    """:func:`synthesize_task` by the exact search (:mod:`verification.task_exact_synthesis`), its
    first incumbent the route optimal at the caps."""
    def price(counts: np.ndarray) -> float | None:
        spec = _priced(lower, upper, counts, threshold)
        return None if spec is None else float(np.sum(spec - lower))

    incumbent = None
    counts = _route_counts(at_caps)
    if counts is not None:
        obj = price(counts)
        if obj is not None:
            incumbent = (obj, counts, ())
    out = search(product, threshold, lower, upper, price, incumbent=incumbent, tol=tol,
                 time_limit=time_limit, max_labels=max_labels, t0=t0)
    if out.counts is None:  # pragma: no cover - the caps meet T, so some path is feasible
        raise ParameterError("the exact search found no path that meets the threshold under the caps")
    spec = _priced(lower, upper, out.counts, threshold)
    used = np.flatnonzero(out.counts)
    # The path's exact product meets T (weighted_specification), and the path is a policy's path of
    # successes from the initial state to a state of value 1: the task's maximum meets T exactly.
    if spec is None or not product_at_least(_expanded(spec[used], out.counts[used]), threshold):
        raise ParameterError("the best path found cannot be made to meet the threshold")  # pragma: no cover
    check = check_task(product, spec)
    return done("optimal" if out.status == "optimal" else "limit", spec, check, out.bound, out.labels)
