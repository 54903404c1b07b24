"""Maximum probability of reaching the goal in the HLM, and an optimal meta-policy.

Two independent methods (they must agree; the tests hold them to 1e-9):

* :func:`max_reach_graph`, exact for the HLM's two-outcome structure. Every
  subsystem c either moves to succ(c) (probability p_c) or fails for good, so
  the probability that a deterministic meta-policy reaches the goal is the
  product of p_c along the path it follows, and 0 if that path cycles. Some
  optimal policy follows a simple path (a cycle only multiplies by factors
  <= 1), so the maximum is a shortest-path problem with weights -log p_c >= 0
  (p_c = 0: no edge; p_c = 1: weight 0). Dijkstra from the goal over reversed
  edges: O((S + C) log S) for S states and C (state, subsystem) pairs. The
  returned values are the exact floating-point products along the chosen
  paths, the policy is the shortest-path tree (so it never cycles, even
  through probability-1 subsystems).
* :func:`max_reach_value_iteration`, sound value iteration on the
  instantiated pMDP (:mod:`verification.mdp`), returning certified lower and
  upper bounds and their gap.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from hlm.build import HighLevelModel, ParamValues
from hlm.errors import ParameterError, did_you_mean
from hlm.numbers import exact_of
from verification.decide import Number, at_least, least_meeting
from verification.mdp import SparseMDP, max_reach_interval_iteration

Method = Literal["graph", "graph-python", "value-iteration"]
METHODS: tuple[Method, ...] = ("graph", "graph-python", "value-iteration")


@dataclass(frozen=True)
class ReachabilityResult:
    """Maximum reachability probabilities of the goal and an optimal meta-policy.

    Attributes:
        hlm: The model solved.
        params: Success probabilities used, in subsystem order.
        values: Maximum probability of reaching the goal, per HLM state.
        policy: Per HLM state, the index of the subsystem to run, or None where
            no choice matters (goal, failure, value 0).
        method: Which algorithm produced it.
        lower: Certified lower bounds (equal to ``values`` for graph methods).
        upper: Certified upper bounds (equal to ``values`` for graph methods).
        iterations: Value-iteration sweeps (0 for graph methods).
        given: The success probabilities as the caller gave them (numbers as written,
            for exact verdicts), or None: ``params``.
    """

    hlm: HighLevelModel = field(repr=False)
    params: np.ndarray = field(repr=False)
    values: np.ndarray = field(repr=False)
    policy: tuple[int | None, ...] = field(repr=False)
    method: str
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    iterations: int = 0
    given: ParamValues | None = field(default=None, repr=False, compare=False)

    @property
    def value(self) -> float:
        """Maximum probability of reaching the goal from the initial state."""
        return float(self.values[self.hlm.initial])

    @property
    def gap(self) -> float:
        """max(upper - lower) over all states (0.0 for graph methods)."""
        return float(np.max(self.upper - self.lower))

    @property
    def route(self) -> tuple[str, ...]:
        """Subsystems the meta-policy runs from the initial state, in order."""
        return tuple(self.hlm.subsystems[c] for c in self.hlm.route(self.policy))

    def meets(self, threshold: Number) -> bool:
        """Whether the maximum probability from the initial state is >= ``threshold``, decided exactly.

        Within :data:`verification.decide.NEAR` of the threshold the maximum is
        recomputed in rational arithmetic (:func:`exact_max_value`), so a float
        product that rounds up to T does not pass for one that reaches it. The
        success probabilities and T are taken as written where they were read
        (:meth:`hlm.build.HighLevelModel.exact_params`, :func:`hlm.numbers.exact_of`):
        0.9 x 0.9 meets 0.81. For value iteration the certified lower bound (a
        computed float, its binary value) must meet T.
        """
        if self.method == "value-iteration":
            return Fraction(float(self.lower[self.hlm.initial])) >= exact_of(threshold)
        given = self.params if self.given is None else self.given
        return at_least(self.value, threshold, lambda: exact_max_value(self.hlm, given))

    @property
    def policy_names(self) -> dict[str, str]:
        """The meta-policy as {HLM state label: subsystem name} (states with a choice only)."""
        return {self.hlm.states[s].label: self.hlm.subsystems[c]
                for s, c in enumerate(self.policy) if c is not None}


def _edges(hlm: HighLevelModel, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, successor, subsystem) of every choice with p_c > 0, best subsystem per pair.

    Sorted by (state, successor); per pair the largest p_c, the first in file order on ties.
    """
    cs, cc = hlm.choice_state, hlm.choice_subsystem
    succ = hlm.succ_array[cc]
    keep = (p[cc] > 0) & (succ != hlm.fail)
    cs, cc, succ = cs[keep], cc[keep], succ[keep]
    code = cs * hlm.n_states + succ
    order = np.argsort(code)  # one sort of the pairs; most pairs have one choice
    sorted_code = code[order]
    repeated = sorted_code[1:] == sorted_code[:-1]
    if not repeated.any():
        return cs[order], succ[order], cc[order]
    head = np.append(True, ~repeated)  # the first position of each pair's group
    group = np.cumsum(head) - 1
    size = np.bincount(group)
    pick = order[head]
    # Pairs with several choices: by pair, then -p_c, then position (within a state the
    # choices are in file order), so each group's first is the one to keep.
    multi = order[size[group] > 1]
    multi = multi[np.lexsort((multi, -p[cc[multi]], code[multi]))]
    first = np.append(True, code[multi[1:]] != code[multi[:-1]])
    pick[size > 1] = multi[first]
    return cs[pick], succ[pick], cc[pick]


def _result(hlm: HighLevelModel, p: np.ndarray, values: np.ndarray, policy: list[int | None],
            method: str, given: ParamValues) -> ReachabilityResult:
    values.setflags(write=False)
    return ReachabilityResult(hlm=hlm, params=p, values=values, policy=tuple(policy),
                              method=method, lower=values, upper=values, given=given)


def max_reach_graph(hlm: HighLevelModel, params: ParamValues) -> ReachabilityResult:
    """Exact maximum reachability by Dijkstra on -log p_c (scipy's compiled Dijkstra).

    Args:
        hlm: The HLM.
        params: Success probability of every subsystem.

    Complexity: O((S + C) log S).
    """
    p = hlm.params(params)
    n = hlm.n_states
    src, dst, sub = _edges(hlm, p)
    with np.errstate(divide="ignore"):
        weight = -np.log(p[sub])
    # Reversed graph: an edge dst -> src; explicit zeros (p = 1) are edges for csgraph.
    rev = sp.csr_matrix((weight, (dst, src)), shape=(n, n))
    _, pred = dijkstra(rev, directed=True, indices=hlm.goal, return_predecessors=True)
    reached = np.flatnonzero(pred >= 0)
    # The subsystem of each tree edge s -> pred[s]: edges are sorted by (src, dst).
    edge = np.searchsorted(src * n + dst, reached * n + pred[reached])
    tree_sub = np.full(n, -1, dtype=np.int64)
    tree_sub[reached] = sub[edge]
    # Exact products along the tree, parents before children, one tree level at a time:
    # values[s] = p[c] * values[pred[s]], the same multiplications value iteration does.
    tree = sp.csr_matrix((np.ones(reached.size), (pred[reached], reached)), shape=(n, n))
    values = np.zeros(n)
    values[hlm.goal] = 1.0
    frontier = np.array([hlm.goal])
    while frontier.size:
        children = tree[frontier].indices
        values[children] = p[tree_sub[children]] * values[pred[children]]
        frontier = children
    policy: list[int | None] = [None] * n
    for s_, c_ in zip(reached.tolist(), tree_sub[reached].tolist(), strict=True):
        policy[s_] = c_
    return _result(hlm, p, values, policy, "graph", params)


def needed_value(hlm: HighLevelModel, params: ParamValues, name: str, threshold: float,
                 tol: float = 1e-9) -> float | None:
    """The least success probability of subsystem ``name`` with which some meta-policy reaches the
    goal with probability >= ``threshold``, every other subsystem at ``params``; None if even 1 does not.

    The maximum reachability probability is nondecreasing in each p_c (every meta-policy's
    probability is), so bisection on p_name finds the least value to within ``tol``; the value
    returned is the upper end of the final bracket, so it does meet the threshold (decided by
    :meth:`ReachabilityResult.meets`).

    Complexity: O(log(1 / tol)) runs of :func:`max_reach_graph`.
    """
    c = hlm.index.get(name)
    if c is None:
        raise ParameterError(f"unknown subsystem '{name}'{did_you_mean(name, hlm.subsystems)}")
    p = hlm.params(params).copy()

    def meets(x: float) -> bool:
        p[c] = x
        return max_reach_graph(hlm, p).meets(threshold)

    return least_meeting(meets, tol)


def max_reach_graph_python(hlm: HighLevelModel, params: ParamValues) -> ReachabilityResult:
    """The same exact method in plain Python: max-product Dijkstra with a binary heap.

    A reference implementation for the tests. Multiplying by p_c <= 1 never
    increases a value, so the state with the largest tentative value is final
    when it leaves the heap. Complexity: O((S + C) log S).
    """
    p = hlm.params(params)
    n = hlm.n_states
    src, dst, sub = _edges(hlm, p)
    incoming: list[list[tuple[int, int]]] = [[] for _ in range(n)]
    for s, t, c in zip(src.tolist(), dst.tolist(), sub.tolist(), strict=True):
        incoming[t].append((s, c))
    values = np.zeros(n)
    values[hlm.goal] = 1.0
    policy: list[int | None] = [None] * n
    done = np.zeros(n, dtype=bool)
    heap = [(-1.0, hlm.goal)]
    while heap:
        _, t = heapq.heappop(heap)
        if done[t]:
            continue
        done[t] = True
        for s, c in incoming[t]:
            cand = p[c] * values[t]
            if not done[s] and cand > values[s]:
                values[s] = cand
                policy[s] = c
                heapq.heappush(heap, (-cand, s))
    return _result(hlm, p, values, policy, "graph-python", params)


def policy_value(hlm: HighLevelModel, policy: Sequence[int | None], params: ParamValues) -> float:
    """Probability that a deterministic meta-policy reaches the goal: the product of p_c along its route.

    0 if the route stops (or would cycle) before the goal. Complexity: O(route length).
    """
    p = hlm.params(params)
    s = hlm.initial
    value = 1.0
    for c in hlm.route(policy):
        value *= float(p[c])
        s = hlm.succ[c]
    return value if s == hlm.goal else 0.0


def exact_max_value(hlm: HighLevelModel, params: ParamValues, start: int | None = None) -> Fraction:
    """The exact maximum probability of reaching the goal from ``start`` (default: the initial state).

    Max-product Dijkstra as :func:`max_reach_graph_python`, in rational
    arithmetic (each p_c as written, :meth:`hlm.build.HighLevelModel.exact_params`;
    a computed float is its binary value): the value is the
    largest exact product of p_c along a path to the goal. Used to decide
    verdicts at the threshold's edge (:meth:`ReachabilityResult.meets`).
    Complexity: O((S + C) log S) comparisons of rationals whose size grows
    with the path length.
    """
    p = hlm.params(params)
    target = hlm.initial if start is None else start
    src, dst, sub = _edges(hlm, p)
    q_exact = hlm.exact_params(params)
    incoming: list[list[tuple[int, Fraction]]] = [[] for _ in range(hlm.n_states)]
    for s, t, c in zip(src.tolist(), dst.tolist(), sub.tolist(), strict=True):
        incoming[t].append((s, q_exact[c]))
    best: dict[int, Fraction] = {hlm.goal: Fraction(1)}
    done: set[int] = set()
    heap: list[tuple[Fraction, int]] = [(Fraction(-1), hlm.goal)]
    while heap:
        neg, t = heapq.heappop(heap)
        if t in done:
            continue
        if t == target:
            return -neg
        done.add(t)
        for s, q in incoming[t]:
            cand = q * best[t]
            if s not in done and cand > best.get(s, Fraction(0)):
                best[s] = cand
                heapq.heappush(heap, (-cand, s))
    return Fraction(0)


def hlm_mdp(hlm: HighLevelModel, params: ParamValues) -> tuple[SparseMDP, np.ndarray]:
    """The instantiated HLM as a sparse MDP; also returns the subsystem of every row.

    Rows: one per (inner state, available subsystem), in state order. Goal and
    failure have no rows (they are absorbing for reachability).
    """
    p = hlm.params(params)
    n = hlm.n_states
    cs, cc = hlm.choice_state, hlm.choice_subsystem
    succ = hlm.succ_array[cc]
    rows = np.arange(cs.size)
    # Entries (row, succ, p) and (row, fail, 1 - p); csr sums them when succ is the failure.
    r = np.concatenate([rows, rows])
    c = np.concatenate([succ, np.full(cs.size, hlm.fail)])
    v = np.concatenate([p[cc], 1.0 - p[cc]])
    nz = v > 0
    matrix = sp.csr_matrix((v[nz], (r[nz], c[nz])), shape=(cs.size, n))
    row_group = np.searchsorted(cs, np.arange(n + 1)).astype(np.int64)
    return SparseMDP(matrix=matrix, row_group=row_group), cc


def max_reach_value_iteration(hlm: HighLevelModel, params: ParamValues, *, tol: float = 1e-12,
                              max_iter: int = 1_000_000) -> ReachabilityResult:
    """Sound value iteration (interval + optimistic) on the instantiated HLM.

    ``values`` are the midpoints of the certified bounds; ``gap`` is their
    largest distance. Raises ConvergenceError after ``max_iter`` sweeps.
    """
    p = hlm.params(params)
    mdp, row_sub = hlm_mdp(hlm, p)
    target = np.zeros(hlm.n_states, dtype=bool)
    target[hlm.goal] = True
    res = max_reach_interval_iteration(mdp, target, tol=tol, max_iter=max_iter)
    policy: list[int | None] = [int(row_sub[r]) if r >= 0 else None for r in res.choice]
    values = (res.lower + res.upper) / 2
    for a in (values, res.lower, res.upper):
        a.setflags(write=False)
    return ReachabilityResult(hlm=hlm, params=p, values=values, policy=tuple(policy),
                              method="value-iteration", lower=res.lower, upper=res.upper,
                              iterations=res.iterations)


def max_reach_probability(hlm: HighLevelModel, params: ParamValues | None = None,
                          method: Method = "graph") -> ReachabilityResult:
    """Maximum probability of reaching the goal from every HLM state, and a meta-policy.

    Args:
        hlm: The HLM.
        params: Success probabilities; default: the model file's estimates as written
            (:meth:`hlm.build.HighLevelModel.written_estimates`).
        method: ``graph`` (exact, default), ``graph-python`` (reference) or
            ``value-iteration`` (sound bounds).
    """
    values = hlm.written_estimates() if params is None else params
    if method == "graph":
        return max_reach_graph(hlm, values)
    if method == "graph-python":
        return max_reach_graph_python(hlm, values)
    if method == "value-iteration":
        return max_reach_value_iteration(hlm, values)
    raise ParameterError(f"unknown method '{method}'{did_you_mean(str(method), METHODS)}; "
                         f"expected one of {', '.join(METHODS)}")
