"""The structural exact solver of the decomposition problem.

Why it is exact. Let (p, x) be feasible for equations (1)-(5) with bounds
lower <= p <= upper. Then the maximum probability of reaching the goal under
p is at least T, and (see :mod:`verification.reachability`) some simple path
pi from the initial HLM state to the goal attains it: prod_{c in pi} p_c >= T.
Lowering every p_c off pi to lower_c keeps pi's probability, keeps the
bounds and does not increase the objective. So the optimum is

    min over simple paths pi of  F(pi) = min { sum_{c in pi} (p_c - lower_c) :
                                              sum_{c in pi} log p_c >= log T,
                                              lower <= p <= upper },

(a subsystem occurs at most once on a simple path, since its successor is a
single HLM state), with p_c = lower_c off the path. For a fixed path this is
a convex problem; its KKT conditions give p_c = clip(lam, lower_c, upper_c)
for one common level lam, the smallest lam whose product reaches T
(:func:`path_specification` finds it by water-filling in O(L log L)).

Choosing the path is a resource-constrained shortest path problem. Dualising
the resource constraint with a multiplier mu >= 0 gives, for every path,

    F(pi) >= sum_{c in pi} w_c(mu) - mu * B,   w_c(mu) = min_{lower_c <= q <= upper_c} q - lower_c - mu log q,
    B = -log T,

where the minimiser is q = clip(mu, lower_c, upper_c) and w_c(mu) >= 0. So a
shortest path on the weights w(mu) gives a lower bound g(mu) on the optimum
(weak duality), and every path found gives an upper bound F(pi). We
maximise the concave g by a bracketing search on mu, jumping to the level lam
of the current path where possible: when the shortest path at mu = lam(pi)
is pi itself, g(mu) = F(pi) and pi is optimal.

Closing a duality gap. For a walk W from the initial state (states may
repeat; a subsystem counts as often as W runs it) and a level lam let

    cost_W(lam) = sum_{c in W} (clip(lam, lower_c, upper_c) - lower_c),
    res_W(lam)  = -sum_{c in W} log clip(lam, lower_c, upper_c),
    F(W) = min { cost_W(lam) : res_W(lam) <= B },

cost nondecreasing and res nonincreasing in lam, every term >= 0; the least
feasible lam is W's level. For a simple path F is the F above.

(a) Walks suffice. Cutting a cycle out of a walk removes terms, which lowers
    both functions at every lam and so F. Hence the minimum over walks to
    the goal is the minimum over simple paths, and a walk found is returned
    as the simple path left when its cycles are cut out (:meth:`_Graph.shortcut`).
(b) Levels. Past the trivial case (the estimates meet T) every level is
    >= T: below T each term with lower_c <= lam has clip <= lam < T, so the
    product is < T unless every lower_c > lam, and then the cost is 0 and
    the estimates meet T. If lam in [a, b], every q = clip(lam) lies in
    [clip(a), clip(b)], so the weights w_c(mu) minimised over that interval
    only still bound F (less mu B) for every walk with its level there, and
    no walk has a level <= b if even -log clip(b) is too long a path to the
    goal. Bisection over the bounds lower_c, upper_c (of the edges left by
    (e)) rules out the longest intervals [a, 1] and [T, b] whose bound
    reaches the incumbent; the window left holds the grid lam_0 < ... < lam_K:
    its ends and every lower_c, upper_c inside of the edges left by (e).
(c) Dominance. Between consecutive grid points each clip is a constant or
    lam itself, so the difference of two cost functions is linear there
    and that of two resource functions is a + b log lam: both monotone, so
    they are <= 0 on [lam_i, lam_K] iff they are at the grid points. A label
    is a walk to a state v with its cost and resource on the grid; its range
    starts at the grid point below the least lam with res(lam) + (least
    resource from v to the goal at lam_K) <= B, since no completion is
    feasible at a lower level. If labels A and B end at v and A's cost and
    resource are at most B's on B's range, then for every completion S, at
    the level of B + S (in B's range) A + S costs no more and uses no more
    resource: F(A + S) <= F(B + S), and B is dropped. The level of A + S lies
    in A's range, so this chains when A is dropped later.
(d) Bounds. A label's walk and any completion cost at least its window
    weight (the weights of (b) at mu*, the best multiplier) plus the
    least window weight from v to the goal, less mu* B, and at least its
    cost at the start of its range plus the least cost from v to the goal
    at lam_0 (reverse Dijkstra runs). A label whose bound reaches the
    incumbent less tol / 2 is dropped.
(e) Edges. An edge s -> t is left out when the least bound of (d) through
    it (forward distance to s, the edge, reverse distance from t) reaches
    the incumbent less tol / 2, or no walk through it is feasible at lam_K.
    A walk W with F(W) below the incumbent U has every prefix below U in
    each of the three sums (Lagrangian, cost, resource), so the tests run
    in turn, each on the edges the ones before leave, every Dijkstra stops
    at its limit, and everything after the first pruning (the window of
    (b), the second pruning, the search) runs on the edges it leaves:
    distances on fewer edges only grow, and the walks left out either have
    a bound in ``bound`` or F >= U.

The search pops labels in increasing bound, extends each along the edges
left, and offers every walk that reaches the goal as a new incumbent. When
the least bound left reaches the incumbent less tol / 2, every walk is
accounted for (extended, dominated or bounded), and ``bound`` is the least
bound of anything left out or dropped, so the gap is at most tol / 2. Stopped
by ``time_limit`` or ``max_labels``, the bound also takes the labels not
extended, and the status is ``limit``. Dominance allows a slack of 1e-12 per
step (the sums it compares are rounded), the certificate holds to that
precision; the returned specification is exact (recomputed on its path).

Each shortest path is one call of scipy's Dijkstra: O((S + C) log S), less
where it may stop at a limit (a dual step at the length of a path known,
the incumbent's or the caps' best; a pruning at the incumbent) or runs on
the pruned edges; each label costs O(K) to make and O(K) per label it is
compared with. Infeasibility (no path reaches T at the caps) and
triviality (the estimates do) are decided by one such Dijkstra on -log p
where the distance is clear of log T by far more than its rounding, and by
the reachability module's exact verdicts (:func:`infeasible_result`,
:func:`trivial_result`) otherwise. At 5 x 10^5 subsystems
(``bench/synthesis.py``) the grid of rooms takes 0.7-1.2 s (nine dual
steps, each a Dijkstra over every state, the goal being the farthest
corner; a label search of ~2,700 labels; the final re-verification), the
random DAG and cyclic HLM 0.25-0.7 s, on 2 cores shared with other work.
"""

from __future__ import annotations

import copy
import heapq
import math
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from verification.synthesis_problem import (
    SynthesisProblem,
    SynthesisResult,
    infeasible_result,
    path_specification,
    trivial_result,
    verify_spec,
)


class _Graph:
    """The HLM's choices with p_c > 0 possible, as edges s -> succ(c).

    Parallel edges (several subsystems from s to the same state) are kept; for
    shortest paths each (s, t) pair weighs its lightest edge. Weights are
    always given per edge of the whole graph; :meth:`restricted` gives the
    same graph with only some of its edges (the same edge indices), whose
    shortest paths then use only those.
    """

    def __init__(self, problem: SynthesisProblem) -> None:
        hlm = problem.hlm
        succ = np.asarray(hlm.succ_array, dtype=np.int64)
        cs, cc = hlm.choice_state, hlm.choice_subsystem
        keep = (succ[cc] != hlm.fail) & (problem.upper[cc] > 0)
        self.src = cs[keep]
        self.sub = cc[keep]
        self.dst = succ[self.sub]
        self.n = hlm.n_states
        self.source = hlm.initial
        self.goal = hlm.goal
        self._calls = [0]  # Dijkstra runs, shared with the restricted graphs
        self._index(np.arange(self.src.size))

    @property
    def calls(self) -> int:
        """Dijkstra runs on this graph and on the graphs restricted from it."""
        return self._calls[0]

    def restricted(self, mask: np.ndarray) -> _Graph:
        """The graph with only the edges where ``mask`` holds (edge indices unchanged)."""
        out = copy.copy(self)
        out._index(np.flatnonzero(mask))
        return out

    def subgraph(self, edges: np.ndarray) -> _Graph:
        """The graph of the edges ``edges`` only, numbered 0, 1, ... in that order (same states)."""
        out = copy.copy(self)
        out.src, out.dst, out.sub = self.src[edges], self.dst[edges], self.sub[edges]
        out._index(np.arange(edges.size))
        return out

    def _index(self, edges: np.ndarray) -> None:
        """The pair and adjacency arrays of the edges ``edges`` (indices into src, dst, sub)."""
        n, src, dst = self.n, self.src, self.dst
        # Edges sorted by (src, dst), stably: the first edge of a pair has the smallest index.
        key = src[edges] * n + dst[edges]
        by_key = np.argsort(key, kind="stable")
        order, key = edges[by_key], key[by_key]
        first = np.ones(order.size, dtype=bool)
        first[1:] = key[1:] != key[:-1]
        self._simple = bool(first.all())  # no parallel edges: pairs are edges
        self._order = order
        self._starts = np.flatnonzero(first)
        self._ends = np.append(self._starts[1:], order.size)
        self._pair_key = key if self._simple else key[first]
        pair_src, pair_dst = self._pair_key // n, self._pair_key % n
        #: Edges leaving state s: out_edges[out_ptr[s]:out_ptr[s + 1]].
        self.out_edges = order
        self.out_ptr = (np.searchsorted(pair_src, np.arange(n + 1)) if self._simple
                        else np.searchsorted(src[order], np.arange(n + 1)))
        # A graph of few edges runs Dijkstra on its own states only (numbered in increasing order).
        self._states: np.ndarray | None = None
        m = n
        if 4 * order.size < n:
            self._states = np.unique(np.concatenate([pair_src, pair_dst, [self.source, self.goal]]))
            pair_src, pair_dst = (np.searchsorted(self._states, a) for a in (pair_src, pair_dst))
            m = self._states.size
        self._m = m
        # int32 indices, as scipy's csgraph takes them (no conversion per Dijkstra).
        self._fwd_indptr = np.searchsorted(pair_src, np.arange(m + 1)).astype(np.int32)
        self._fwd_indices = pair_dst.astype(np.int32)
        # Pairs by (dst, src) (they are sorted by src): a stable counting sort by dst, which is
        # what scipy's conversion to CSR does (3 times faster than a stable argsort here).
        by_dst = sp.csr_matrix((np.ones(pair_dst.size, dtype=np.int8), (pair_dst, np.arange(pair_dst.size))),
                               shape=(m, pair_dst.size))
        self._rev = by_dst.indices
        self._rev_indptr = by_dst.indptr.astype(np.int32)
        self._rev_indices = pair_src[self._rev].astype(np.int32)

    def _pair_weights(self, weight: np.ndarray) -> np.ndarray:
        per_edge: np.ndarray = weight[self._order]
        return per_edge if self._simple else np.minimum.reduceat(per_edge, self._starts)

    def _dijkstra(self, weight: np.ndarray, reverse: bool, limit: float,
                  predecessors: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """scipy's Dijkstra from the goal over reversed edges, or from the initial state.

        With a finite ``limit`` states farther than it are left at inf (scipy
        stops there); the distances within it are those without a limit.
        """
        start = self.goal if reverse else self.source
        if self._starts.size == 0:
            dist = np.full(self.n, np.inf)
            dist[start] = 0.0
            return dist, np.full(self.n, -9999, dtype=np.int32) if predecessors else None
        self._calls[0] += 1
        data = self._pair_weights(weight)
        if reverse:
            arrays = (data[self._rev], self._rev_indices, self._rev_indptr)
        else:
            arrays = (data, self._fwd_indices, self._fwd_indptr)
        graph = sp.csr_matrix(arrays, shape=(self._m, self._m))
        states = self._states
        if states is not None:
            start = int(np.searchsorted(states, start))
        out = dijkstra(graph, directed=True, indices=start, limit=limit, return_predecessors=predecessors)
        dist, pred = (np.asarray(out[0]), np.asarray(out[1])) if predecessors else (np.asarray(out), None)
        if states is None:
            return dist, pred
        full = np.full(self.n, np.inf)
        full[states] = dist
        if pred is None:
            return full, None
        full_pred = np.full(self.n, -9999, dtype=np.int64)
        full_pred[states] = np.where(pred >= 0, states[np.maximum(pred, 0)], -9999)
        return full, full_pred

    def to_goal(self, weight: np.ndarray, limit: float = math.inf) -> np.ndarray:
        """Shortest distance from every state to the goal (inf where unreachable or beyond ``limit``)."""
        return self._dijkstra(weight, True, limit)[0]

    def from_source(self, weight: np.ndarray, limit: float = math.inf) -> np.ndarray:
        """Shortest distance from the initial state to every state (inf where unreachable or beyond
        ``limit``)."""
        return self._dijkstra(weight, False, limit)[0]

    def shortest(self, weight: np.ndarray, limit: float = math.inf) -> tuple[float, list[int]] | None:
        """Shortest path (edge indices) from the initial state to the goal, if one is within ``limit``."""
        if self._starts.size == 0:
            return None
        dist, pred = self._dijkstra(weight, False, limit, predecessors=True)
        assert pred is not None
        if not np.isfinite(dist[self.goal]):
            return None
        states = [self.goal]
        while states[-1] != self.source:
            states.append(int(pred[states[-1]]))
        states.reverse()
        s = np.asarray(states, dtype=np.int64)
        pairs = np.searchsorted(self._pair_key, s[:-1] * self.n + s[1:])
        if self._simple:
            return float(dist[self.goal]), self._order[pairs].tolist()
        path: list[int] = []
        for p in pairs.tolist():
            lo, hi = int(self._starts[p]), int(self._ends[p])
            if hi - lo == 1:
                path.append(int(self._order[lo]))
            else:  # the lightest of the parallel edges, the first on ties
                edges = self._order[lo:hi]
                path.append(int(edges[np.argmin(weight[edges])]))
        return float(dist[self.goal]), path

    def shortcut(self, walk: list[int]) -> list[int]:
        """The simple path left of a walk (edge indices) when every cycle is cut out."""
        path: list[int] = []
        at: dict[int, int] = {int(self.src[walk[0]]): 0} if walk else {}
        for e in walk:
            t = int(self.dst[e])
            if t in at:
                del path[at[t]:]
                at = {s: i for s, i in at.items() if i <= at[t]}
            else:
                path.append(e)
                at[t] = len(path)
        return path


class _Incumbent:
    """The best path found so far and its specification."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray, threshold: float) -> None:
        self.lower, self.upper, self.threshold = lower, upper, threshold
        self.cost = math.inf
        self.path: list[int] = []
        self.values = np.empty(0)

    def consider(self, path: list[int]) -> float | None:
        """Offer a simple path; returns its level lam, or None if even its caps fall short."""
        sol = path_specification(self.lower[path], self.upper[path], self.threshold)
        if sol is None:
            return None
        cost = float(np.sum(sol[1] - self.lower[path]))
        if cost < self.cost:
            self.cost, self.path, self.values = cost, path, sol[1]
        return sol[0]


def _weights(mu: float, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lagrangian edge weights w_c(mu) >= 0 and resources r_c(mu) = -log clip(mu, lower, upper)."""
    q = np.clip(mu, lower, upper)
    with np.errstate(divide="ignore"):
        r = -np.log(q)
    w = q - lower + mu * r if mu > 0 else q - lower
    return np.maximum(w, 0.0), r


class _Lagrangian:
    """:func:`_weights` of the edges; for mu at or above every cap (q = upper, as on the grids,
    where the multiplier grows past 1) from the resources and costs at the caps, made once."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray) -> None:
        self.lower, self.upper = lower, upper
        self.top = float(upper.max()) if upper.size else 0.0
        self._at_caps: tuple[np.ndarray, np.ndarray] | None = None

    def __call__(self, mu: float) -> tuple[np.ndarray, np.ndarray]:
        if mu < self.top or mu <= 0:
            return _weights(mu, self.lower, self.upper)
        if self._at_caps is None:
            with np.errstate(divide="ignore"):
                self._at_caps = self.upper - self.lower, -np.log(self.upper)
        cost, r = self._at_caps
        return np.maximum(cost + mu * r, 0.0), r  # as _weights: clip(mu, lower, upper) = upper


def _window_weights(mu: float, lower: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray) -> np.ndarray:
    """min of q - lower - mu log q over q_lo <= q <= q_hi (q_lo > 0): w_c(mu) for lam in a window."""
    q = np.clip(mu, q_lo, q_hi)
    w: np.ndarray = np.maximum(q - lower - mu * np.log(q), 0.0)
    return w


_EPS = 1e-12
"""Slack of the dominance test (rounding of the sums it compares)."""
_MAX_FLOATS = 1 << 27
"""Memory for labels, in floats (1 GiB): the search stops with status ``limit`` beyond it."""


def _window(graph: _Graph, grid: np.ndarray, lower: np.ndarray, upper: np.ndarray,
            threshold: float, budget: float, mu: float, cut: float) -> tuple[int, int, float]:
    """The part grid[bottom:top + 1] of the grid (from ``threshold`` to 1) where levels can lie.

    Intervals of lam whose Lagrangian bound reaches ``cut`` hold no level of a
    walk better than ``cut``; bisection finds the largest such intervals
    [grid[top], 1] and [threshold, grid[bottom]]. Returns bottom, top and the
    smallest bound of an interval ruled out (inf if none was).
    """
    floor = math.inf
    least_cost: dict[float, float] = {}

    def ruled_out(a: float, b: float) -> bool:
        nonlocal floor
        q_lo, q_hi = np.clip(a, lower, upper), np.clip(b, lower, upper)
        if b < 1.0 and graph.to_goal(-np.log(q_hi))[graph.source] > budget + _EPS:
            return True  # no walk reaches the threshold at a level <= b
        if a not in least_cost:
            least_cost[a] = float(graph.to_goal(q_lo - lower)[graph.source])
        value = least_cost[a]
        if mu > 0 and value < cut:
            w = _window_weights(mu, lower, q_lo, q_hi)
            value = max(value, float(graph.to_goal(w)[graph.source]) - mu * budget)
        if value >= cut:
            floor = min(floor, value)
            return True
        return False

    top = grid.size - 1
    if ruled_out(float(grid[top]), 1.0):
        a = 0  # the smallest i with [grid[i], 1] ruled out lies in (a, top]
        while top - a > 1:
            m = (a + top) // 2
            if ruled_out(float(grid[m]), 1.0):
                top = m
            else:
                a = m
    bottom = 0
    if ruled_out(threshold, float(grid[0])):
        b = top  # the largest i with [threshold, grid[i]] ruled out lies in [bottom, b)
        while b - bottom > 1:
            m = (bottom + b) // 2
            if ruled_out(threshold, float(grid[m])):
                bottom = m
            else:
                b = m
    return bottom, top, floor


def _within(x: float) -> float:
    """A Dijkstra limit just above ``x``, so that the rounding of the sums cannot matter."""
    return x + 1e-9 * max(1.0, abs(x))


def _useful(graph: _Graph, lower: np.ndarray, upper: np.ndarray, lam_lo: float, lam_hi: float,
            budget: float, mu: float, cut: float, best: float, among: np.ndarray | None = None
            ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Edges on some walk of ``graph`` that may beat ``cut`` with its level in [lam_lo, lam_hi].

    ``best`` is the incumbent's cost (>= ``cut``). A walk W with its level in
    the window and F(W) < best has Lagrangian weight below best + mu * budget,
    cost (at lam_lo) below best and resource (at lam_hi) at most budget, and
    so has each of its edges (the least such sum of a walk through the edge,
    by a forward and a reverse Dijkstra): the three tests run in turn, each on
    the edges the ones before leave, and each Dijkstra stops at its limit
    (:func:`_prune`). Every other walk has F >= best, so leaving it out of the
    returned bound changes nothing once that bound is capped at the incumbent.

    Returns the mask (within ``among``, the edges of a restricted graph, if
    given), the smallest bound (or inf, where it is >= ``best`` anyway) of a
    walk through an edge of ``among`` left out, the edges' window weights w,
    and the bounds from every state to the goal: Lagrangian (by w, less
    mu * budget), resource and cost (inf where they exceed the limits).
    """
    q_lo, q_hi = np.clip(lam_lo, lower, upper), np.clip(lam_hi, lower, upper)
    w = _window_weights(mu, lower, q_lo, q_hi)
    r = -np.log(q_hi)
    c = q_lo - lower
    keep = np.ones(graph.src.size, dtype=bool) if among is None else among
    head_w, to_w, keep, near = _prune(graph, w, _within(best + mu * budget), keep)
    head_c, h_cost, keep, near = _prune(near, c, _within(best), keep)
    head_r, h_res, keep, _ = _prune(near, r, _within(budget + _EPS), keep)
    h_lagrange = to_w - mu * budget
    edges = np.flatnonzero(keep)
    heads = graph.dst[edges]
    reached = np.maximum(head_w[edges] + h_lagrange[heads], head_c[edges] + h_cost[heads])
    reached[head_r[edges] + h_res[heads] > budget + _EPS] = np.inf
    value = np.full(graph.src.size, np.inf)
    value[edges] = reached
    mask = value < cut
    out = reached[reached >= cut]
    floor = float(out.min()) if out.size else math.inf
    return mask, floor, w, h_lagrange, h_res, h_cost


def _prune(graph: _Graph, weight: np.ndarray, limit: float, among: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, _Graph]:
    """The edges of ``among`` on some walk from the initial state to the goal of weight <= ``limit``.

    Returns, per edge, the distance from the initial state to its head over
    it (inf beyond the limit); per state, the distance to the goal (on the
    edges reached from the initial state within the limit; inf beyond it);
    the edges kept; and the graph restricted to them (``graph`` itself where
    that would keep most of its edges).
    """
    src, dst = graph.src, graph.dst
    head = graph.from_source(weight, limit)[src] + weight
    reached = among & (head <= limit)
    # Reverse from the goal on the edges reached only; on (nearly) all of them reindexing costs more.
    n_reached = int(np.count_nonzero(reached))
    near = graph.restricted(reached) if 2 * n_reached < graph.out_edges.size else graph
    to_goal = near.to_goal(weight, limit)
    kept = reached & (head + to_goal[dst] <= limit)
    n_kept = int(np.count_nonzero(kept))
    if n_kept < n_reached or near is graph:
        near = graph.restricted(kept) if 2 * n_kept < graph.out_edges.size else graph
    return head, to_goal, kept, near


class _Bag:
    """The labels kept at one state, their (cost, resource) on the grid interleaved in a row."""

    __slots__ = ("before", "ids", "size", "vals")

    def __init__(self, width: int) -> None:
        self.ids: list[int] = []
        self.vals = np.empty((4, width))
        self.before = np.empty((4, width), dtype=bool)  # columns left of the label's range
        self.size = 0

    def dominates(self, row: np.ndarray, col: int) -> bool:
        """Whether a kept label is at most ``row`` + slack on every column from ``col`` on."""
        m = self.size
        return m > 0 and bool((self.vals[:m, col:] <= row[col:] + _EPS).all(axis=1).any())

    def remove_dominated(self, row: np.ndarray) -> list[int]:
        """Drop the kept labels that ``row`` is at most on all their range; returns their ids."""
        m = self.size
        if m == 0:
            return []
        gone = np.all((row <= self.vals[:m]) | self.before[:m], axis=1)
        if not gone.any():
            return []
        keep = ~gone
        flags: list[bool] = np.asarray(gone).tolist()
        removed = [i for i, g in zip(self.ids, flags, strict=True) if g]
        self.ids = [i for i, g in zip(self.ids, flags, strict=True) if not g]
        self.size = len(self.ids)
        self.vals[:self.size] = self.vals[:m][keep]
        self.before[:self.size] = self.before[:m][keep]
        return removed

    def add(self, label: int, row: np.ndarray, before: np.ndarray) -> None:
        if self.size == self.vals.shape[0]:
            self.vals = np.concatenate([self.vals, np.empty_like(self.vals)])
            self.before = np.concatenate([self.before, np.empty_like(self.before)])
        self.vals[self.size] = row
        self.before[self.size] = before
        self.ids.append(label)
        self.size += 1


def _label_search(graph: _Graph, inc: _Incumbent, lower: np.ndarray, upper: np.ndarray,
                  budget: float, mu: float, slack: float, deadline: float, max_labels: int
                  ) -> tuple[float, bool, int]:
    """Close the duality gap by a best-first label search over walks (see the module docstring).

    Returns (bound, complete, labels): a certified lower bound on the optimum,
    whether the search ran to its end, and how many labels it created.
    """
    threshold = inc.threshold
    cut = inc.cost - slack
    # The grid: the bounds of the edges that walks better than the cut may use, between the
    # ends of the window; then the same once more with the window's sharper weights.
    mask, floor = _useful(graph, lower, upper, threshold, 1.0, budget, mu, cut, inc.cost)[:2]
    # Walks through an edge left out are accounted for by ``floor``: from here on, the search
    # runs on the graph of the edges left (far fewer; its distances only grow, bounds stay
    # sound), renumbered: edge i here is edge kept[i] of the whole graph.
    kept = np.flatnonzero(mask)
    graph = graph.subgraph(kept)
    lower, upper = lower[kept], upper[kept]
    grid = np.unique(np.concatenate([lower, upper, [threshold, 1.0]]))
    grid = grid[(grid >= threshold) & (grid <= 1.0)]
    bottom, top, ruled = _window(graph, grid, lower, upper, threshold, budget, mu, cut)
    lam_lo, lam_hi = float(grid[bottom]), float(grid[top])
    mask, dropped, w, h_lagrange, h_res, h_cost = _useful(graph, lower, upper, lam_lo, lam_hi,
                                                          budget, mu, cut, inc.cost)
    floor = min(floor, ruled, dropped)
    lam = np.unique(np.concatenate([lower[mask], upper[mask], [lam_lo, lam_hi]]))
    lam = lam[(lam >= lam_lo) & (lam <= lam_hi)]
    k = lam.size
    if h_res[graph.source] > budget + _EPS or not mask.any():
        return min(floor, inc.cost), True, 0
    edges_by_state = graph.out_edges[mask[graph.out_edges]]
    out_ptr = np.searchsorted(graph.src[edges_by_state], np.arange(graph.n + 1))
    # What an edge adds to a label: (cost, resource) at every grid level, interleaved.
    q = np.clip(lam, lower[:, None], upper[:, None])
    step = np.empty((lower.size, k, 2))
    np.subtract(q, lower[:, None], out=step[:, :, 0])
    np.negative(np.log(q), out=step[:, :, 1])
    cols = np.arange(2 * k)
    # Label y: a walk from the initial state; rows[y] = (cost, resource) at lam[0], lam[1], ...
    rows = np.zeros((64, 2 * k))
    weight, parent, via, alive = [0.0], [-1], [-1], [True]
    bags: dict[int, _Bag] = {}
    source_bag = bags[graph.source] = _Bag(2 * k)
    source_bag.add(0, rows[0], cols < 0)
    heap = [(float(max(h_lagrange[graph.source], h_cost[graph.source])), 0)]
    complete, pops = True, 0
    out_edges, dst, goal = edges_by_state, graph.dst, graph.goal
    while heap:
        lb, x = heap[0]
        cut = inc.cost - slack
        if lb >= cut:
            floor = min(floor, lb)  # and every label left has a bound at least as large
            break
        heapq.heappop(heap)
        if not alive[x]:
            continue
        pops += 1
        if pops % 64 == 0 and time.perf_counter() > deadline:
            heapq.heappush(heap, (lb, x))
            complete = False
            break
        v = graph.source if via[x] < 0 else int(dst[via[x]])
        edges = out_edges[out_ptr[v]:out_ptr[v + 1]]
        if edges.size == 0:
            continue
        heads = dst[edges]
        new = rows[x].reshape(k, 2) + step[edges]
        ok = new[:, :, 1] + h_res[heads, None] <= budget + _EPS
        first = np.maximum(np.argmax(ok, axis=1) - 1, 0)  # lam[first] <= the least feasible level
        w_new = weight[x] + w[edges]
        bounds = np.maximum(w_new + h_lagrange[heads],
                            new[np.arange(edges.size), first, 0] + h_cost[heads])
        new = new.reshape(edges.size, 2 * k)
        for j, (e, t, feasible, b_j, s0, w_j) in enumerate(zip(
                edges.tolist(), heads.tolist(), ok[:, -1].tolist(), bounds.tolist(), first.tolist(),
                w_new.tolist(), strict=True)):
            if not feasible:
                continue
            if b_j >= cut:
                floor = min(floor, b_j)
                continue
            if t == goal:
                walk = [e]
                y = x
                while via[y] >= 0:
                    walk.append(via[y])
                    y = parent[y]
                walk.reverse()
                inc.consider(kept[graph.shortcut(walk)].tolist())
                cut = inc.cost - slack
                continue
            row = new[j]
            bag = bags.get(t)
            if bag is None:
                bag = bags[t] = _Bag(2 * k)
            elif bag.dominates(row, 2 * s0):
                continue
            else:
                for y in bag.remove_dominated(row):
                    alive[y] = False
            y = len(weight)
            if y >= max_labels or y * 2 * k >= _MAX_FLOATS:
                heapq.heappush(heap, (lb, x))  # its bound covers the children not made
                complete = False
                break
            if y == rows.shape[0]:
                rows = np.concatenate([rows, np.empty_like(rows)])
            rows[y] = row
            weight.append(w_j)
            parent.append(x)
            via.append(e)
            alive.append(True)
            bag.add(y, row, cols < 2 * s0)
            heapq.heappush(heap, (b_j, y))
        if not complete:
            break
    if not complete:
        floor = min([floor] + [b for b, y in heap if alive[y]])
    return min(floor, inc.cost), complete, len(weight)


def solve_exact(problem: SynthesisProblem, *, tol: float = 1e-9, max_labels: int = 1_000_000,
                max_dual_steps: int = 200, time_limit: float | None = None) -> SynthesisResult:
    """Globally optimal subtask specifications by Lagrangian bounds and a label search.

    Args:
        problem: The decomposition problem.
        tol: Absolute optimality tolerance on sum (p - lower).
        max_labels: Labels the search may create before giving up (status ``limit``).
        max_dual_steps: Steps of the search for the best multiplier.
        time_limit: Seconds before giving up (status ``limit``), or None.

    Returns:
        The result; ``bound`` is a certified lower bound on the optimum and
        ``iterations`` counts the Dijkstra runs plus the labels of the search.
    """
    t0 = time.perf_counter()
    graph = _Graph(problem)
    lower = problem.lower[graph.sub]
    upper = problem.upper[graph.sub]
    threshold = problem.threshold
    budget = -math.log(threshold) if threshold > 0.0 else math.inf
    # The reachability module decides infeasibility and triviality (exactly, at the threshold's
    # edge) at 0.1-0.3 s each on 10^5 states; one Dijkstra on -log p decides the clear cases.
    feasible, witness = _clearly_reaches(graph, upper, budget)
    if feasible is not True:
        infeasible = infeasible_result(problem, "exact", 0.0, 1)
        if infeasible is not None:
            return _timed(infeasible, t0)
    if _clearly_reaches(graph, lower, budget)[0] is not False:
        trivial = trivial_result(problem, "exact", 0.0)
        if trivial is not None:
            return _timed(trivial, t0)
    labels = 0
    inc = _Incumbent(lower, upper, threshold)

    lagrangian = _Lagrangian(lower, upper)

    def evaluate(mu: float) -> tuple[float, float, list[int]]:
        w, r = lagrangian(mu)
        # Any path to the goal (the incumbent's, the one most likely to reach T) is no shorter than
        # the shortest, and Dijkstra can stop there (on the random DAGs and cyclic HLMs it then
        # settles a few hundred states, not 10^5).
        known = [p for p in (inc.path, witness) if p]
        found = (graph.shortest(w, _within(min(float(np.sum(w[p])) for p in known))) if known
                 else None)
        if found is None:
            found = graph.shortest(w)
        assert found is not None  # feasible, so the goal is reachable over edges with upper > 0
        dist, path = found
        return dist - mu * budget, float(np.sum(r[path])) - budget, path

    # Search for the best multiplier. g is concave, and its value and slope at mu give the
    # tangent g(mu) + slope * (nu - mu) >= g(nu); the tangents at the bracket ends meet
    # above the maximum (Kelley's cutting planes), which bounds what the search can gain.
    bound, best_mu = 0.0, 0.0
    lo = hi = None  # (mu, g, slope) with slope > 0 at lo and slope <= 0 at hi
    tried: set[float] = set()
    mu = 1.0
    for _ in range(max_dual_steps):
        tried.add(mu)
        g, slope, path = evaluate(mu)
        lam = inc.consider(path)
        if g > bound:
            bound, best_mu = g, mu
        if inc.cost - bound <= tol:
            break
        if slope > 0:
            lo = (mu, g, slope)
        else:
            hi = (mu, g, slope)
        if lo is None:
            mu = mu / 2  # pragma: no cover - slope <= 0 at every mu below 1 means mu* < 1
            continue
        if hi is None:
            mu = 2 * mu
            continue
        if hi[0] - lo[0] <= 1e-13 * hi[0]:
            break
        cut = (hi[1] - lo[1] + lo[2] * lo[0] - hi[2] * hi[0]) / (lo[2] - hi[2])
        ceiling = lo[1] + lo[2] * (cut - lo[0])
        if ceiling - bound <= tol:
            break  # the dual is solved: no multiplier gives a better bound
        if lam is not None and lo[0] < lam < hi[0] and lam not in tried:
            mu = lam
        elif lo[0] < cut < hi[0] and cut not in tried:
            mu = cut
        else:
            mu = (lo[0] + hi[0]) / 2
    assert inc.path
    status = "optimal"
    if inc.cost - bound > tol:
        deadline = math.inf if time_limit is None else t0 + time_limit
        found, complete, labels = _label_search(graph, inc, lower, upper, budget, best_mu,
                                                tol / 2, deadline, max_labels)
        bound = max(bound, found)
        if not complete and inc.cost - bound > tol:
            status = "limit"
    cost, path, values = inc.cost, inc.path, inc.values
    spec = problem.lower.copy()
    spec[graph.sub[path]] = values
    spec.setflags(write=False)
    check = verify_spec(problem, spec)
    return SynthesisResult(problem=problem, status=status, spec=spec,  # type: ignore[arg-type]
                           objective=problem.objective(spec), bound=min(bound, cost),
                           policy=check.policy, predicted=check.value, solver="exact",
                           seconds=time.perf_counter() - t0, iterations=graph.calls + labels)


def _clearly_reaches(graph: _Graph, p: np.ndarray, budget: float) -> tuple[bool | None, list[int]]:
    """Whether some path's product of ``p`` (per edge) clearly exceeds exp(-budget) (True), clearly
    falls short of it (False), or None: too close to call in floating point (or budget is inf);
    and the path of the largest product (edge indices; empty if it falls short).

    The distance by -log p is within about n * 2^-53 (relative) of the exact minimum over the
    paths (of at most n edges), inside the margin of max(1e-9, 4 n 2^-52) (relative).
    """
    if not math.isfinite(budget):
        return None, []
    margin = max(1e-9, 4 * graph.n * 2.0**-52) * max(1.0, budget)
    with np.errstate(divide="ignore"):
        found = graph.shortest(-np.log(p), budget + 2 * margin)
    if found is None:
        return False, []
    dist, path = found
    if dist < budget - margin:
        return True, path
    return (False if dist > budget + margin else None), path


def _timed(result: SynthesisResult, t0: float) -> SynthesisResult:
    from dataclasses import replace

    return replace(result, seconds=time.perf_counter() - t0)
