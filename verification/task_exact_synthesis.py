"""The exact solver of a task's decomposition on the product, with shared parameters.

The problem (:mod:`verification.task_synthesis`): where no failure satisfies the task, a
deterministic product policy's probability is the product of p_c along its path of successes to a
state of value 1, a path that runs subsystem c ``n_c`` times needs ``p_c^n_c``, and some optimal
policy follows a simple path of the product. So the optimum is

    min over simple product paths pi of  F(n(pi)),
    F(n) = min { sum_{c: n_c > 0} (p_c - lower_c) : sum_c n_c log p_c >= log T, lower <= p <= upper },

F nondecreasing in every count; for a fixed path ``p_c = clip(mu n_c, lower_c, upper_c)``
(:func:`verification.task_synthesis.weighted_specification`).

Lower bounds. Dualising the threshold with a multiplier mu >= 0 (B = -log T), for every path

    F(n) >= L(n, mu) = -mu B + sum_c g_c(n_c, mu),
    g_c(k, mu) = min_{lower_c <= q <= upper_c} (q - lower_c) - mu k log q,

g_c(0) = 0, g_c nondecreasing and concave in k (a minimum of functions affine in k), the minimiser
``q = clip(mu k, lower_c, upper_c)``. A product edge cannot be charged g_c(1) per occurrence when c
repeats (k g_c(1) >= g_c(k): that overestimates). A subsystem can occur twice on a walk only if some
HLM state where it starts is reachable from its successor (they share a strongly connected
component of the HLM's success graph); every other subsystem occurs at most once, and its edges are
charged g_c(1), exactly. For a *repeatable* one, two valid charges:

1. the increment of the occurrence it can at most be: a level per product state (the longest
   path to its strong component in the condensation, :func:`_levels`; a state reachable from x
   has a level at least x's), and per edge e of c, ``before_e`` the other edges of c whose
   successor's level is at most e's source's (every c-edge ahead of e on a path leads to a state
   from which e's source is reached). The occurrence at e is at most the ``before_e + 1``-th, so
   by concavity it adds at least ``g_c(before_e + 1) - g_c(before_e)`` whatever the prefix (at
   least the last increment ``g_c(K_c) - g_c(K_c - 1)``, K_c the product states where c may run).
   A label keeps its prefix's exact value ``sum_c g_c(n_c)`` and adds these charges for the rest;
2. copy weights: give each of c's edges e a share ``alpha_e >= 0``, the shares of c summing to
   1. As ``p_c - lower_c >= sum_{e used} alpha_e (p_c - lower_c)``, every path's Lagrangian is
   at least the sum over its edges of ``w_e = min_q alpha_e (q - lower_c) - mu log q``: additive.
   The best shares maximise the least path weight, a concave function of alpha: exponentiated
   supergradient ascent raises the shares of the least path's repeatable edges
   (:func:`_shares`); where that path repeats nothing its weight is its exact Lagrangian.
   A label at x whose prefix ran c k_c times charges its prefix, instead of its edges' w_e, the
   *share it keeps*: ``beta_c = 1 - (the shares of c's edges not on the prefix whose source's
   level is at least x's)``, the term ``t_c = min_q beta_c (q - lower_c) - mu k_c log q``. Proof
   that prefix terms plus copy weights on the completion bound the Lagrangian of every simple
   path through the label: a completion's edges of c start at states reachable from x (levels at
   least x's) and are not on the prefix (a simple path), so their shares sum to at most
   ``1 - beta_c``; as ``q - lower_c >= 0``, ``g_c(k_c + s_c) = min_q (q - lower_c) - mu (k_c +
   s_c) log q >= min_q [beta_c (q - lower_c) - mu k_c log q + sum_{completion's e of c}
   (alpha_e (q - lower_c) - mu log q)] >= t_c + sum w_e``; a subsystem that cannot repeat is
   charged exactly (share 1, at most once on any path). ``beta_c`` is at least the prefix's own
   shares, so ``t_c`` is at least their copy weights: never weaker than the plain copy prefix, and
   ``t_c = g_c(k_c)`` once no edge of c is ahead. The terms change only with c's count or with the
   level (recomputed there); on the bench's grid this took the hardest case from 70,862 labels
   to 710.

The multiplier is the one maximising the root bound of charges g_c(1) per edge (concave in mu;
golden-section search on log mu), and the bounds are taken at it and at 0.9 and 1.1 times it (any
multiplier gives valid bounds). Every least path met on the way is priced exactly: incumbents.

The search. A label is a simple path from the initial product state with its counts and, per
multiplier, its prefix values under both charges (the second: copy weights of the subsystems
that cannot repeat, the kept-share terms of those that can); its bound adds, from where it ends, the least
charge to a state of value 1 (reverse Dijkstra runs), less mu B, and takes the largest. Every
extension's later terms are at least the charges, so the bound of a label holds for every simple
path through it. Labels are popped in increasing bound and extended along the product's choices
(never to a state already on the path, nor where the cap is 0 or the value is 0); a label that
reaches a state of value 1 is priced exactly (:func:`weighted_specification`) and offered as the
incumbent. When the least bound left reaches the incumbent less ``tol``, the incumbent is optimal
within ``tol`` (absolute), and the least bound of anything left or left out is returned; stopped
by ``time_limit`` or ``max_labels``, the status is ``limit``.

Complexity: O((S + R) log S) per Dijkstra run on S product states and R rows, some 200 runs; the
search is exponential in the worst case (a resource-constrained shortest path; it pops labels until
the duality gap of the bounds is closed), and each label costs O(path length) to extend (the
simplicity test walks its parents), O(its repeatable edges) where it changes level; the levels
cost O(S + R) once.
"""

from __future__ import annotations

import bisect
import heapq
import math
import operator
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from verification.product import Product

GOLDEN_STEPS = 40
"""Golden-section steps of the search for the best multiplier."""
SHARE_STEPS = 150
"""Most supergradient steps of the search for the repeatable edges' shares."""
STALL_STEPS = 30
"""Steps without a better root bound (by more than :data:`STALL_GAIN`) after which that search stops."""
STALL_GAIN = 1e-8
SPREAD = (0.9, 1.0, 1.1)
"""The multipliers of the labels' bounds, as multiples of the best root multiplier."""


@dataclass(frozen=True)
class ExactTaskSearch:
    """What the exact search found.

    Attributes:
        status: ``optimal`` (gap at most ``tol``) or ``limit``.
        counts: Per subsystem, how often the best path found runs it (None if none found).
        path_rows: That path's product rows, from the initial state.
        objective: Its exact objective (inf if none).
        bound: A lower bound on the optimum.
        labels: Labels popped.
    """

    status: str
    counts: np.ndarray | None
    path_rows: tuple[int, ...]
    objective: float
    bound: float
    labels: int


def _g(lower: np.ndarray, upper: np.ndarray, k: np.ndarray, mu: float) -> np.ndarray:
    """g_c(k_c, mu) per subsystem (module docstring); 0 where k_c = 0."""
    kk = k.astype(float)
    q = np.clip(mu * kk, lower, upper)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (q - lower) - mu * kk * np.log(q)
    out = np.where(k > 0, out, 0.0)
    return np.asarray(out, dtype=np.float64)


def _g1(lower: float, upper: float, k: int, mu: float) -> float:
    """g_c(k, mu) for one subsystem."""
    if k == 0:
        return 0.0
    q = min(max(mu * k, lower), upper)
    return (q - lower) - mu * k * math.log(q)


def _t1(lower: float, upper: float, k: int, share: float, mu: float) -> float:
    """min over lower <= q <= upper of share (q - lower) - mu k log q (0 where k = 0)."""
    if k == 0:
        return 0.0
    q = upper if share <= 0.0 else min(max(mu * k / share, lower), upper)
    return max(share * (q - lower) - mu * k * math.log(q), 0.0)  # (rounding)


class _Edges:
    """The product's choices a path can use: rows from open states, caps above 0, successors
    not of value 0; and the per-subsystem occurrence bounds K_c."""

    def __init__(self, product: Product, upper: np.ndarray) -> None:
        prod = product
        n = prod.n_states
        known = prod.known
        row_state = np.repeat(np.arange(n, dtype=np.int64), np.diff(prod.row_group))
        sub = prod.row_subsystem
        positive = np.append(upper > 0, False)
        keep = positive[sub] & (known[row_state] < 0) & (known[prod.row_succ] != 0)
        self.rows = np.flatnonzero(keep)
        self.src = row_state[self.rows]
        self.dst = prod.row_succ[self.rows]
        self.sub = sub[self.rows]
        self.n = n
        self.good = np.flatnonzero(known == 1)
        self.is_good = known == 1
        starts = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(self.src, minlength=n), out=starts[1:])
        self.starts = starts  # the edges of state x: starts[x]:starts[x + 1] (rows grouped by state)
        # The reversed graph, made once: its entries are the edges in this order (weights float64,
        # explicit zeros kept: csgraph takes them as edges).
        index = sp.csr_matrix((np.arange(1, self.rows.size + 1, dtype=np.float64), self.dst, starts),
                              shape=(n, n)).T.tocsr()
        self._reverse_edge = index.data.astype(np.int64) - 1
        self._reverse = index
        n_sub = len(prod.hlm.subsystems)
        # Repeatable subsystems: an HLM state where c starts shares a strong component with succ(c).
        hlm = prod.hlm
        cs, cc = hlm.choice_state, hlm.choice_subsystem
        t = hlm.succ_array[cc]
        ok = (t != hlm.fail) & positive[cc]
        graph = sp.csr_matrix((np.ones(int(ok.sum())), (cs[ok], t[ok])), shape=(hlm.n_states, hlm.n_states))
        _, comp = connected_components(graph, directed=True, connection="strong")
        repeat = np.zeros(n_sub, dtype=bool)
        repeat[cc[ok & (comp[cs] == comp[t])]] = True
        # K_c: 1, or (repeatable) the product states where c may run.
        pairs = np.unique(self.src * n_sub + self.sub)
        per_sub = np.bincount(pairs % n_sub, minlength=n_sub)
        self.k_max = np.where(repeat, np.maximum(per_sub, 1), 1)
        self.repeat = repeat
        # Levels (only where some subsystem repeats: else no bound reads them) and, per edge of a
        # repeatable subsystem, the edges of its subsystem that can come before it.
        self.level = _levels(n, self.src, self.dst) if repeat.any() else np.zeros(n, dtype=np.int64)
        self.before = np.zeros(self.rows.size, dtype=np.int64)
        lev_src, lev_dst = self.level[self.src], self.level[self.dst]
        order = np.lexsort((lev_dst, self.sub))
        for c in np.flatnonzero(repeat).tolist():
            lo, hi = np.searchsorted(self.sub[order], [c, c + 1])
            mine = order[lo:hi]  # c's edges, by the level they lead to
            ahead = np.searchsorted(lev_dst[mine], lev_src[mine], side="right")
            self.before[mine] = ahead - (lev_dst[mine] <= lev_src[mine])  # less the edge itself

    def charges(self, lower: np.ndarray, upper: np.ndarray, mu: float) -> np.ndarray:
        """Per edge e of c, the increment of g_c at mu to occurrence ``before_e + 1`` (and at
        most K_c), the least its occurrence can cost (module docstring)."""
        k = np.minimum(self.before + 1, self.k_max[self.sub])
        lo, up = lower[self.sub], upper[self.sub]
        out: np.ndarray = np.maximum(_g(lo, up, k, mu) - _g(lo, up, k - 1, mu), 0.0)  # (rounding)
        return out

    def initial_shares(self) -> np.ndarray:
        """Per edge, its share alpha of its subsystem: 1, or (repeatable) 1 / its edges."""
        n_sub = self.k_max.size
        per_sub = np.bincount(self.sub, minlength=n_sub)
        out: np.ndarray = np.where(self.repeat[self.sub], 1.0 / np.maximum(per_sub[self.sub], 1), 1.0)
        return out

    def copy_weights(self, lower: np.ndarray, upper: np.ndarray, mu: float, alpha: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Per edge, min_q alpha (q - lower) - mu log q and its minimiser q (module docstring)."""
        lo, up = lower[self.sub], upper[self.sub]
        with np.errstate(divide="ignore"):
            q = np.where(alpha > 0, np.clip(mu / np.maximum(alpha, 1e-300), lo, up), up)
        w = alpha * (q - lo) - mu * np.log(q)
        return np.maximum(w, 0.0), q

    def to_goal(self, weight: np.ndarray) -> np.ndarray:
        """Least total weight (per edge) from every product state to a state of value 1 (inf: none)."""
        n = self.n
        if not self.good.size:
            return np.full(n, np.inf)
        self._reverse.data[:] = weight[self._reverse_edge]
        dist = dijkstra(self._reverse, directed=True, indices=self.good, min_only=True)
        out: np.ndarray = np.asarray(dist, dtype=np.float64)
        return out

    def path_to_goal(self, weight: np.ndarray, dist: np.ndarray, start: int) -> list[int]:
        """The edges of a least-weight path from ``start`` to a state of value 1 (``dist`` from
        :meth:`to_goal`)."""
        out: list[int] = []
        x = start
        seen = {x}
        while not self.is_good[x] and math.isfinite(dist[x]):
            lo, hi = int(self.starts[x]), int(self.starts[x + 1])
            if hi == lo:
                break
            e = lo + int(np.argmin(weight[lo:hi] + dist[self.dst[lo:hi]]))
            out.append(e)
            x = int(self.dst[e])
            if x in seen:
                break
            seen.add(x)
        return out


def _levels(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Per state, the length of the longest path to its strong component in the condensation of
    the graph ``src -> dst`` (Kahn's order): a state reachable from x has a level at least x's,
    larger where it lies in another component. O(S + E)."""
    graph = sp.csr_matrix((np.ones(src.size), (src, dst)), shape=(n, n))
    n_comp, comp = connected_components(graph, directed=True, connection="strong")
    a, b = comp[src], comp[dst]
    cross = a != b
    pairs = np.unique(a[cross].astype(np.int64) * n_comp + b[cross])
    tails = (pairs % n_comp).tolist()
    first = np.zeros(n_comp + 1, dtype=np.int64)
    np.cumsum(np.bincount(pairs // n_comp, minlength=n_comp), out=first[1:])  # pairs sorted by head
    waiting = np.bincount(pairs % n_comp, minlength=n_comp).tolist()
    first_l = first.tolist()
    level = [0] * n_comp
    ready = [k for k in range(n_comp) if waiting[k] == 0]
    while ready:
        k = ready.pop()
        for j in range(first_l[k], first_l[k + 1]):
            t = tails[j]
            level[t] = max(level[t], level[k] + 1)
            waiting[t] -= 1
            if not waiting[t]:
                ready.append(t)
    out: np.ndarray = np.asarray(level, dtype=np.int64)[comp]
    return out


def _golden(fn: Callable[[float], float], a: float, b: float, steps: int) -> tuple[float, float]:
    """The maximiser (and maximum) of a unimodal function on [a, b] by golden-section search."""
    r = (math.sqrt(5) - 1) / 2
    x1, x2 = b - r * (b - a), a + r * (b - a)
    f1, f2 = fn(x1), fn(x2)
    for _ in range(steps):
        if f1 >= f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - r * (b - a)
            f1 = fn(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + r * (b - a)
            f2 = fn(x2)
    return (x1, f1) if f1 >= f2 else (x2, f2)


def _best_multiplier(edges: _Edges, weights: Callable[[float], np.ndarray], budget: float, start: int,
                     hi_mu: float) -> float:
    """The multiplier maximising the root bound -mu B + dist(start) (concave in mu) for the
    weights ``weights(mu)``, searched over log mu."""
    def bound(log_mu: float) -> float:
        mu = math.exp(log_mu)
        d = float(edges.to_goal(weights(mu))[start])
        return -mu * budget + d if math.isfinite(d) else math.inf

    best, _ = _golden(bound, math.log(1e-9), math.log(hi_mu), GOLDEN_STEPS)
    return math.exp(best)


def _shares(edges: _Edges, lower: np.ndarray, upper: np.ndarray, mu: float, budget: float, start: int,
            target: Callable[[list[int]], float]) -> np.ndarray:
    """Shares alpha (per edge, summing to 1 over a repeatable subsystem's edges) that make the root
    bound of the copy weights large: exponentiated supergradient ascent on the concave function
    alpha -> least path weight, raising the shares of the repeatable edges on the least path (the
    step shrinks when the bound falls), until the root bound reaches ``target(path)`` (the
    incumbent less the tolerance, given each least path to price) or stalls."""
    alpha = edges.initial_shares()
    rep = edges.repeat[edges.sub]
    if not rep.any():
        return alpha
    n_sub = edges.k_max.size
    best, best_alpha = -math.inf, alpha
    step, last, since = 1.0, -math.inf, 0
    for _ in range(SHARE_STEPS):
        w, q = edges.copy_weights(lower, upper, mu, alpha)
        dist = edges.to_goal(w)
        value = float(dist[start])
        if not math.isfinite(value):
            return best_alpha
        since += 1
        if value > best + STALL_GAIN:
            since = 0
        if value > best:
            best, best_alpha = value, alpha
        least = edges.path_to_goal(w, dist, start)
        if value - mu * budget >= target(least) or since > STALL_STEPS:
            break
        if value < last:
            step *= 0.7
        last = value
        path = np.array([e for e in least if rep[e]], dtype=np.int64)
        if not path.size:
            break  # the least path has no repeatable edge: its weight does not depend on the shares
        grad = q[path] - lower[edges.sub[path]]
        scale = float(grad.max())
        if scale <= 0:
            break
        alpha = alpha.copy()
        alpha[path] *= np.exp(step * grad / scale)
        total = np.bincount(edges.sub[rep], weights=alpha[rep], minlength=n_sub)
        alpha[rep] /= total[edges.sub[rep]]
    return best_alpha


def search(product: Product, threshold: float, lower: np.ndarray, upper: np.ndarray,
           price: Callable[[np.ndarray], float | None], *,
           incumbent: tuple[float, np.ndarray, tuple[int, ...]] | None = None,
           tol: float = 1e-9, time_limit: float | None = 60.0, max_labels: int = 2_000_000,
           t0: float | None = None) -> ExactTaskSearch:
    """The label search of the module docstring.

    Args:
        product: The product (no failure satisfies its task).
        threshold: T, in (0, 1].
        lower, upper: The bounds on p.
        price: ``counts -> objective or None`` (exact, for a path's counts; None if infeasible).
        incumbent: A known (objective, counts, rows), if any.
        tol: Absolute optimality gap proven.
        time_limit, max_labels: Where the search stops (status ``limit``).
        t0: Start of the clock for ``time_limit``.
    """
    t0 = time.perf_counter() if t0 is None else t0
    edges = _Edges(product, upper)
    n_sub = len(product.hlm.subsystems)
    budget = -math.log(threshold)
    start = product.initial
    hi_mu = max(float(np.max(upper)), 1e-12) * 4.0
    best_obj, best_counts, best_rows = (math.inf, None, ()) if incumbent is None else incumbent
    # The multiplier: the best for charges of g_c(1) per occurrence (a bound only where no subsystem
    # repeats, but any multiplier gives valid bounds below). Bound 1: the exact prefix, the completion
    # charged the least increments; bound 2: the copy weights, with shares made for this multiplier.
    ones = np.ones(n_sub, dtype=np.int64)
    mu0 = _best_multiplier(edges, lambda mu: _g(lower, upper, ones, mu)[edges.sub], budget, start, hi_mu)
    priced: dict[bytes, float | None] = {}

    def target(path: list[int]) -> float:
        """Price a least path found (a new incumbent where it is better); the incumbent less tol."""
        nonlocal best_obj, best_counts, best_rows
        if path and edges.is_good[edges.dst[path[-1]]]:
            vec = np.bincount(edges.sub[path], minlength=n_sub).astype(np.int64)
            key = vec.tobytes()
            if key not in priced:
                priced[key] = price(vec)
            obj = priced[key]
            if obj is not None and obj < best_obj:
                best_obj, best_counts, best_rows = obj, vec, tuple(edges.rows[path].tolist())
        return best_obj - tol

    alpha = _shares(edges, lower, upper, mu0, budget, start, target)
    mus = [mu0 * s for s in SPREAD]
    mus2 = mus
    h1 = np.stack([edges.to_goal(edges.charges(lower, upper, mu)) for mu in mus])
    w2 = np.stack([edges.copy_weights(lower, upper, mu, alpha)[0] for mu in mus2])  # (multipliers, edges)
    h2 = np.stack([edges.to_goal(w) for w in w2])
    low_l, up_l = lower.tolist(), upper.tolist()
    e_dst, e_sub = edges.dst.tolist(), edges.sub.tolist()
    w2_cols = w2.T.tolist()  # per edge, its copy weight per multiplier
    starts = edges.starts.tolist()
    good = edges.is_good.tolist()
    n_mu = len(mus)
    zeros = [0.0] * n_mu
    mus_budget = [mu * budget for mu in mus]
    mus2_budget = [mu * budget for mu in mus2]
    h_cols = np.concatenate([h1 - np.array(mus_budget)[:, None],
                             h2 - np.array(mus2_budget)[:, None]]).T.tolist()

    # A label: (bound, id) in the heap; by id its state, parent id, row, prefix values per
    # multiplier (the exact prefix; the copy weights of its edges of subsystems that do not repeat;
    # the terms of its repeatable subsystems with their shares left, at its state's level), and as
    # bit sets the states on its path and the edges it took.
    state: list[int] = []
    parent: list[int] = []
    edge_of: list[int] = []
    prefix: list[list[float]] = []
    visited: list[int] = []
    taken: list[int] = []
    repeat_l = edges.repeat.tolist()
    copies: dict[int, int] = {}  # repeatable c: the bit set of its edges
    for e, c in enumerate(e_sub):
        if repeat_l[c]:
            copies[c] = copies.get(c, 0) | 1 << e
    rep_mask = sum(copies.values())
    level = edges.level.tolist()
    src_level = edges.level[edges.src].tolist()
    alpha_l = alpha.tolist()
    # Per repeatable c: the levels of its edges' sources, ascending, and the shares at those levels
    # and above (the shares a completion from a state of a level can still use).
    ahead_levels: dict[int, list[int]] = {}
    ahead_shares: dict[int, list[float]] = {}
    by_sub = np.lexsort((edges.level[edges.src], edges.sub))
    bounds = np.searchsorted(edges.sub[by_sub], np.arange(n_sub + 1))
    for c in copies:
        own = by_sub[bounds[c]:bounds[c + 1]]
        ahead_levels[c] = edges.level[edges.src[own]].tolist()
        ahead_shares[c] = np.append(np.cumsum(alpha[own][::-1])[::-1], 0.0).tolist()
    steps: dict[tuple[int, int], list[float]] = {}  # (c, k): g_c(k + 1) - g_c(k) per multiplier
    terms: dict[tuple[int, int, float], list[float]] = {}

    def step(c: int, k: int) -> list[float]:
        out = steps.get((c, k))
        if out is None:
            lo, up = low_l[c], up_l[c]
            out = steps[(c, k)] = [_g1(lo, up, k + 1, mu) - _g1(lo, up, k, mu) for mu in mus]
        return out

    def term(c: int, k: int, share: float) -> list[float]:
        """min_q share (q - lower_c) - mu k log q per multiplier (the prefix's k copies of c)."""
        key = (c, k, share)
        out = terms.get(key)
        if out is None:
            out = terms[key] = [_t1(low_l[c], up_l[c], k, share, mu) for mu in mus]
        return out

    def share_left(c: int, mine: int, lev: int) -> float:
        """The share of c a prefix whose edges of c are ``mine`` keeps at a state of level ``lev``:
        1 less the shares of c's edges a completion may still use (module docstring)."""
        ahead = ahead_shares[c][bisect.bisect_left(ahead_levels[c], lev)]
        while mine:
            low = mine & -mine
            e = low.bit_length() - 1
            if src_level[e] >= lev:
                ahead -= alpha_l[e]
            mine ^= low
        return min(1.0, max(0.0, 1.0 - ahead))

    def repeat_terms(used: int, lev: int) -> list[float]:
        """The terms of the repeatable subsystems of a prefix with edges ``used`` at level ``lev``."""
        out = [0.0] * n_mu
        rest = used & rep_mask
        while rest:
            low = rest & -rest
            c = e_sub[low.bit_length() - 1]
            mine = used & copies[c]
            rest &= ~mine
            out = list(map(add, out, term(c, mine.bit_count(), share_left(c, mine, lev))))
        return out

    def path_edges(i: int) -> list[int]:
        out: list[int] = []
        while parent[i] >= 0:
            out.append(edge_of[i])
            i = parent[i]
        return out[::-1]

    add = operator.add
    heap: list[tuple[float, int]] = []
    state.append(start)
    parent.append(-1)
    edge_of.append(-1)
    prefix.append([0.0] * (3 * n_mu))
    visited.append(1 << start)
    taken.append(0)
    b0 = max(h_cols[start])
    if math.isfinite(b0):
        heapq.heappush(heap, (b0, 0))
    popped = 0
    status = "optimal"
    pruned = math.inf  # the least bound of a label left out
    while heap:
        b, i = heap[0]
        if b >= best_obj - tol:
            break
        if popped >= max_labels or (time_limit is not None and popped % 256 == 0
                                     and time.perf_counter() - t0 > time_limit):
            status = "limit"
            break
        heapq.heappop(heap)
        popped += 1
        x = state[i]
        if good[x]:
            path = path_edges(i)
            vec = np.bincount(edges.sub[path], minlength=n_sub).astype(np.int64)
            obj = price(vec)
            if obj is not None and obj < best_obj:
                best_obj, best_counts, best_rows = obj, vec, tuple(edges.rows[path].tolist())
            continue
        pre, seen, used = prefix[i], visited[i], taken[i]
        exact, single, repeated = pre[:n_mu], pre[n_mu:2 * n_mu], pre[2 * n_mu:]
        lev_x = level[x]
        cut = best_obj - tol
        for e in range(starts[x], starts[x + 1]):
            y = e_dst[e]
            if seen >> y & 1:
                continue
            c = e_sub[e]
            lev_y = level[y]
            if repeat_l[c]:
                mine = used & copies[c]
                k = mine.bit_count()
                new_exact = list(map(add, exact, step(c, k)))
                new_single = single
                if lev_y == lev_x:  # only c's term changes (its edge e leaves what is ahead)
                    kept = share_left(c, mine, lev_x)
                    grown = term(c, k + 1, min(1.0, kept + alpha_l[e]))
                    old = term(c, k, kept) if k else zeros
                    new_rep = list(map(add, repeated, map(operator.sub, grown, old)))
                else:
                    new_rep = repeat_terms(used | 1 << e, lev_y)
            else:
                new_exact = list(map(add, exact, step(c, 0)))
                new_single = list(map(add, single, w2_cols[e]))
                new_rep = repeated if lev_y == lev_x else repeat_terms(used, lev_y)
            hy = h_cols[y]
            by = max(max(map(add, new_exact, hy[:n_mu])),
                     max(map(add, map(add, new_single, new_rep), hy[n_mu:])))
            if by >= cut:
                pruned = min(pruned, by)
                continue
            state.append(y)
            parent.append(i)
            edge_of.append(e)
            prefix.append(new_exact + new_single + new_rep)
            visited.append(seen | 1 << y)
            taken.append(used | 1 << e)
            heapq.heappush(heap, (by, len(state) - 1))
    # Every path is accounted for: priced, or through a label left (in the heap) or left out.
    bound = min(heap[0][0] if heap else math.inf, pruned, best_obj)
    return ExactTaskSearch(status=status, counts=best_counts, path_rows=best_rows, objective=best_obj,
                           bound=bound, labels=popped)
