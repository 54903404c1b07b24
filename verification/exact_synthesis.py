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
is pi itself, g(mu) = F(pi) and pi is optimal. Any remaining duality gap is
closed exactly by enumerating simple paths in increasing order of their
Lagrangian weight (Yen's k-shortest simple paths): once the next path's
bound sum w(mu) - mu B reaches the best F found, no unseen path can be
better. The returned ``bound`` is that certificate.

Each shortest path is one call of scipy's Dijkstra: O((S + C) log S).
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Iterator

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from verification.synthesis import (
    SynthesisProblem,
    SynthesisResult,
    infeasible_result,
    trivial_result,
    verify_spec,
)


def path_specification(lower: np.ndarray, upper: np.ndarray, threshold: float
                       ) -> tuple[float, np.ndarray] | None:
    """The cheapest p on a fixed path: clip(lam, lower, upper) with prod p >= threshold.

    Args:
        lower: Lower bounds of the path's subsystems.
        upper: Upper bounds of the path's subsystems.
        threshold: Required product.

    Returns:
        (lam, p) with the smallest such lam, or None if even ``upper`` falls short.
        The product of p, multiplied in path order from the last subsystem as
        the reachability module does, is >= threshold in floating point.
    """
    if threshold <= 0.0:
        return 0.0, lower.copy()
    if _product(upper) < threshold:
        return None
    if _product(lower) >= threshold:
        return 0.0, lower.copy()
    log_t = math.log(threshold)
    # Water-filling: increase lam through the breakpoints lower_i (become free) and
    # upper_i (become fixed); between breakpoints sum log clip = fixed + n_free * log lam.
    points = np.unique(np.concatenate([lower, upper]))
    lam = float(points[-1])
    for lo, hi in itertools.pairwise(points.tolist()):
        if hi <= 0.0:
            continue
        p_hi = np.clip(hi, lower, upper)
        if np.sum(np.log(p_hi)) < log_t:
            continue
        free = (lower <= lo) & (upper >= hi)
        fixed = np.sum(np.log(np.clip(hi, lower, upper)[~free]))
        n_free = int(free.sum())
        lam = float(math.exp((log_t - fixed) / n_free)) if n_free else float(hi)
        lam = min(max(lam, float(lo)), float(hi))
        break
    p = np.clip(lam, lower, upper)
    # Floating point: raise lam by ulps until the product, as reachability computes it, suffices.
    for _ in range(1000):
        if _product(p) >= threshold:
            return lam, p
        lam = float(np.nextafter(lam, 2.0))
        p = np.clip(lam, lower, upper)
    return None  # pragma: no cover - only if upper's product is threshold to within ulps


def _product(p: np.ndarray) -> float:
    """prod p multiplied from the last element backwards, as the graph method does."""
    v = 1.0
    for q in p[::-1].tolist():
        v = q * v
    return v


class _Graph:
    """The HLM's choices with p_c > 0 possible, as edges s -> succ(c)."""

    def __init__(self, problem: SynthesisProblem) -> None:
        hlm = problem.hlm
        succ = np.asarray(hlm.succ, dtype=np.int64)
        cs, cc = hlm.choice_state, hlm.choice_subsystem
        keep = (succ[cc] != hlm.fail) & (problem.upper[cc] > 0)
        self.src = cs[keep]
        self.sub = cc[keep]
        self.dst = succ[self.sub]
        self.n = hlm.n_states
        self.source = hlm.initial
        self.goal = hlm.goal

    def shortest(self, weight: np.ndarray, mask: np.ndarray | None = None,
                 source: int | None = None) -> tuple[float, list[int]] | None:
        """Shortest path (edge indices) from ``source`` to the goal over the masked edges."""
        src = self.source if source is None else source
        idx = np.arange(self.src.size) if mask is None else np.flatnonzero(mask)
        if idx.size == 0:
            return None
        s, t, w = self.src[idx], self.dst[idx], weight[idx]
        # Parallel edges: keep the lightest (first on ties).
        order = np.lexsort((idx, w, t, s))
        s, t, w, idx = s[order], t[order], w[order], idx[order]
        first = np.ones(s.size, dtype=bool)
        first[1:] = (s[1:] != s[:-1]) | (t[1:] != t[:-1])
        s, t, w, idx = s[first], t[first], w[first], idx[first]
        graph = sp.csr_matrix((w, (s, t)), shape=(self.n, self.n))
        dist, pred = dijkstra(graph, directed=True, indices=src, return_predecessors=True)
        if not np.isfinite(dist[self.goal]):
            return None
        key = s * self.n + t
        path: list[int] = []
        v = self.goal
        while v != src:
            u = int(pred[v])
            path.append(int(idx[np.searchsorted(key, u * self.n + v)]))
            v = u
        path.reverse()
        return float(dist[self.goal]), path

    def simple_paths(self, weight: np.ndarray) -> Iterator[tuple[float, list[int]]]:
        """Simple paths from the initial state to the goal in increasing weight (Yen, 1971)."""
        first = self.shortest(weight)
        if first is None:
            return
        found: list[list[int]] = [first[1]]
        yield first
        seen = {tuple(first[1])}
        candidates: list[tuple[float, list[int]]] = []
        while True:
            prev = found[-1]
            for i in range(len(prev)):
                root = prev[:i]
                spur = int(self.src[prev[i]]) if i < len(prev) else self.goal
                mask = np.ones(self.src.size, dtype=bool)
                for path in found:
                    if path[:i] == root and len(path) > i:
                        mask[path[i]] = False
                root_nodes = [int(self.src[e]) for e in root]
                if root_nodes:
                    banned = np.isin(self.src, root_nodes) | np.isin(self.dst, root_nodes)
                    mask &= ~banned
                spur_path = self.shortest(weight, mask, source=spur)
                if spur_path is None:
                    continue
                total = root + spur_path[1]
                if tuple(total) not in seen:
                    seen.add(tuple(total))
                    heapq.heappush(candidates, (float(np.sum(weight[total])), total))
            if not candidates:
                return
            w, path = heapq.heappop(candidates)
            found.append(path)
            yield w, path


def _weights(mu: float, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lagrangian edge weights w_c(mu) >= 0 and resources r_c(mu) = -log clip(mu, lower, upper)."""
    q = np.clip(mu, lower, upper)
    with np.errstate(divide="ignore"):
        r = -np.log(q)
    w = q - lower + mu * r if mu > 0 else q - lower
    return np.maximum(w, 0.0), r


def solve_exact(problem: SynthesisProblem, *, tol: float = 1e-9, max_paths: int = 100_000,
                max_dual_steps: int = 200, time_limit: float | None = None) -> SynthesisResult:
    """Globally optimal subtask specifications by Lagrangian bounds and path enumeration.

    Args:
        problem: The decomposition problem.
        tol: Absolute optimality tolerance on sum (p - lower).
        max_paths: Paths the enumeration may list before giving up (status ``limit``).
        max_dual_steps: Steps of the search for the best multiplier.
        time_limit: Seconds before giving up (status ``limit``), or None.

    Returns:
        The result; ``bound`` is a certified lower bound on the optimum.
    """
    t0 = time.perf_counter()
    infeasible = infeasible_result(problem, "exact", 0.0, 1)
    if infeasible is not None:
        return _timed(infeasible, t0)
    trivial = trivial_result(problem, "exact", 0.0)
    if trivial is not None:
        return _timed(trivial, t0)
    graph = _Graph(problem)
    lower = problem.lower[graph.sub]
    upper = problem.upper[graph.sub]
    threshold = problem.threshold
    budget = -math.log(threshold)
    calls = 0
    best: tuple[float, list[int], np.ndarray] | None = None

    def consider(path: list[int]) -> float | None:
        nonlocal best
        sol = path_specification(lower[path], upper[path], threshold)
        if sol is None:
            return None
        cost = float(np.sum(sol[1] - lower[path]))
        if best is None or cost < best[0]:
            best = (cost, path, sol[1])
        return sol[0]

    def evaluate(mu: float) -> tuple[float, float, list[int]]:
        nonlocal calls
        calls += 1
        w, r = _weights(mu, lower, upper)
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
        lam = consider(path)
        if g > bound:
            bound, best_mu = g, mu
        if best is not None and best[0] - bound <= tol:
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
    assert best is not None
    status = "optimal"
    if best[0] - bound > tol:
        # Close the duality gap exactly: enumerate paths by Lagrangian weight at the best mu.
        w, _ = _weights(best_mu, lower, upper)
        status = "limit"
        for k, (weight, path) in enumerate(graph.simple_paths(w)):
            calls += 1
            lagrangian = weight - best_mu * budget
            if lagrangian >= best[0] - tol:
                bound = max(bound, min(lagrangian, best[0]))
                status = "optimal"
                break
            consider(path)
            if k >= max_paths or (time_limit is not None and time.perf_counter() - t0 > time_limit):
                break
        else:
            bound, status = best[0], "optimal"  # every simple path was enumerated
    cost, path, values = best
    spec = problem.lower.copy()
    spec[graph.sub[path]] = values
    spec.setflags(write=False)
    check = verify_spec(problem, spec)
    return SynthesisResult(problem=problem, status=status, spec=spec,  # type: ignore[arg-type]
                           objective=problem.objective(spec), bound=min(bound, cost),
                           policy=check.policy, predicted=check.value, solver="exact",
                           seconds=time.perf_counter() - t0, iterations=calls)


def _timed(result: SynthesisResult, t0: float) -> SynthesisResult:
    from dataclasses import replace

    return replace(result, seconds=time.perf_counter() - t0)
