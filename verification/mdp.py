"""Sparse MDPs and sound maximum-reachability value iteration.

An MDP is stored as Storm stores it: a CSR matrix with one row per choice,
rows grouped by state (``row_group[s]:row_group[s+1]`` are the choices of s).
:func:`max_reach_interval_iteration` computes max_sigma P_s^sigma(F target)
for every state with a certified error bound:

1. qualitative precomputation: states that reach the target under no
   scheduler get 0 (backward graph search);
2. lower bounds by value iteration from 0 (Jacobi, vectorised), upper bounds
   by value iteration from 1 (interval iteration, Haddad & Monmege 2018);
3. whenever the lower bounds stall, an optimistic guess U = L + eps is
   verified: if F(U) <= U then U is a post-fixed point of the Bellman
   operator F and bounds the least fixed point (the reachability value) from
   above (Knaster-Tarski; optimistic value iteration, Hartmanns & Kaminski 2020).
   This certifies end components (cycles of probability-1 choices), where
   plain upper iteration would stay at 1.

It stops when max(U - L) <= tol and raises :class:`~hlm.errors.ConvergenceError`
after ``max_iter`` sweeps otherwise. Each sweep costs O(rows + nonzeros).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

from hlm.errors import ConvergenceError


@dataclass(frozen=True)
class SparseMDP:
    """An explicit MDP.

    Attributes:
        matrix: CSR matrix, one row per choice, one column per state.
        row_group: Length n_states + 1; the choices of state s are the rows
            ``row_group[s]`` to ``row_group[s+1] - 1`` (a state may have none).
    """

    matrix: sp.csr_matrix
    row_group: np.ndarray

    @property
    def n_states(self) -> int:
        """Number of states."""
        return int(self.row_group.shape[0] - 1)

    @property
    def row_state(self) -> np.ndarray:
        """The state each row belongs to."""
        counts = np.diff(self.row_group)
        return np.repeat(np.arange(self.n_states), counts)


@dataclass(frozen=True)
class IntervalResult:
    """Certified bounds on maximum reachability probabilities.

    Attributes:
        lower: Lower bound per state.
        upper: Upper bound per state.
        choice: Per state, the row (global index) an optimal scheduler takes;
            ``-1`` where the state needs no choice (target, value 0, no rows).
        iterations: Sweeps performed.
    """

    lower: np.ndarray
    upper: np.ndarray
    choice: np.ndarray
    iterations: int

    @property
    def gap(self) -> float:
        """max(upper - lower): the certified error of (lower + upper) / 2 is half of it."""
        return float(np.max(self.upper - self.lower)) if self.lower.size else 0.0


def _state_graph(mdp: SparseMDP) -> sp.csr_matrix:
    """Boolean state-to-state adjacency (an edge where some choice has positive probability)."""
    coo = mdp.matrix.tocoo()
    keep = coo.data > 0
    rows = mdp.row_state[coo.row[keep]]
    n = mdp.n_states
    return sp.csr_matrix((np.ones(int(keep.sum()), dtype=np.int8), (rows, coo.col[keep])),
                         shape=(n, n))


def can_reach(mdp: SparseMDP, target: np.ndarray) -> np.ndarray:
    """States from which some scheduler reaches ``target`` with positive probability."""
    n = mdp.n_states
    graph = _state_graph(mdp)
    # Reverse edges plus a virtual source n pointing at every target state.
    rev = graph.T.tocoo()
    t_idx = np.flatnonzero(target)
    rows = np.concatenate([rev.row, np.full(t_idx.size, n)])
    cols = np.concatenate([rev.col, t_idx])
    g = sp.csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n + 1, n + 1))
    order = breadth_first_order(g, n, directed=True, return_predecessors=False)
    out = np.zeros(n, dtype=bool)
    out[order[order < n]] = True
    return out


def _bellman(rows: sp.csr_matrix, x: np.ndarray, starts: np.ndarray, maybe: np.ndarray) -> np.ndarray:
    """One Jacobi sweep of max-reachability on the ``maybe`` states (others fixed).

    ``rows`` holds the maybe states' rows, grouped by state from ``starts``.
    """
    q = rows @ x
    out = x.copy()
    out[maybe] = np.maximum.reduceat(q, starts)
    return out


def max_reach_interval_iteration(mdp: SparseMDP, target: np.ndarray, *, tol: float = 1e-12,
                                 max_iter: int = 1_000_000) -> IntervalResult:
    """Maximum probability of eventually reaching ``target`` from every state, with bounds.

    Args:
        mdp: The MDP; rows must be (sub)stochastic.
        target: Boolean mask of target states.
        tol: Stop when max(upper - lower) <= tol.
        max_iter: Sweeps allowed before giving up.

    Returns:
        Lower and upper bounds and an optimal deterministic scheduler.

    Raises:
        ConvergenceError: The bounds are still more than ``tol`` apart after
            ``max_iter`` sweeps.
    """
    target = np.asarray(target, dtype=bool)
    reach = can_reach(mdp, target)
    maybe = reach & ~target
    counts = np.diff(mdp.row_group)
    maybe_idx = np.flatnonzero(maybe)
    # Every maybe state reaches the target, so it has at least one row.
    rows_of = _rows_of(mdp, maybe_idx)
    rows = mdp.matrix[rows_of]  # sliced once: slicing per sweep dominated large models
    starts = np.concatenate([[0], np.cumsum(counts[maybe_idx])[:-1]]).astype(np.int64)

    lower = np.where(target, 1.0, 0.0)
    upper = np.where(target | maybe, 1.0, 0.0)
    it = 0
    while True:
        if maybe_idx.size == 0 or float(np.max(upper[maybe] - lower[maybe])) <= tol:
            break
        if it >= max_iter:
            raise ConvergenceError(
                f"interval iteration did not reach tol={tol:g} in {max_iter} sweeps "
                f"(gap {float(np.max(upper - lower)):.3g})")
        it += 1
        new_lower = _bellman(rows, lower, starts, maybe)
        upper = np.minimum(upper, _bellman(rows, upper, starts, maybe))
        change = float(np.max(new_lower - lower))
        lower = new_lower
        if change <= tol / 4:
            # Optimistic guess: verify a post-fixed point just above the lower bound.
            for eps in (tol / 4, tol / 2):
                guess = np.where(maybe, np.minimum(1.0, lower + eps), lower)
                guess = np.minimum(guess, upper)
                if np.all(_bellman(rows, guess, starts, maybe) <= guess):
                    upper = guess
                    break
    upper = np.maximum(upper, lower)
    choice = _attractor_choice(mdp, lower, target, maybe, rows_of, starts, tol)
    return IntervalResult(lower=lower, upper=upper, choice=choice, iterations=it)


def _rows_of(mdp: SparseMDP, states: np.ndarray) -> np.ndarray:
    """Global row indices of the given states, concatenated in order."""
    counts = np.diff(mdp.row_group)[states]
    offsets = np.repeat(mdp.row_group[states] - np.concatenate([[0], np.cumsum(counts)[:-1]]),
                        counts)
    rows: np.ndarray = (np.arange(int(counts.sum())) + offsets).astype(np.int64)
    return rows


def _attractor_choice(mdp: SparseMDP, values: np.ndarray, target: np.ndarray, maybe: np.ndarray,
                      rows_of: np.ndarray, starts: np.ndarray, tol: float) -> np.ndarray:
    """An optimal scheduler that also makes progress towards the target.

    Among the choices whose one-step value is within ``tol`` of the state's
    value, pick one that moves (with positive probability) closer to the
    target in the graph of such choices. Greedy choice alone can cycle among
    probability-1 choices and never reach the target.
    """
    n = mdp.n_states
    choice = np.full(n, -1, dtype=np.int64)
    if rows_of.size == 0:
        return choice
    q = mdp.matrix[rows_of] @ values
    row_state = np.repeat(np.flatnonzero(maybe), np.diff(np.append(starts, rows_of.size)))
    good = q >= values[row_state] - max(4 * tol, 1e-15)
    sub = mdp.matrix[rows_of[good]].tocoo()
    pos = sub.data > 0
    src = row_state[good][sub.row[pos]]
    dst = sub.col[pos]
    row_id = rows_of[good][sub.row[pos]]
    # Reverse graph (dst -> src) plus a virtual source n pointing at the targets.
    t_idx = np.flatnonzero(target)
    g_rows = np.concatenate([dst, np.full(t_idx.size, n)])
    g_cols = np.concatenate([src, t_idx])
    g = sp.csr_matrix((np.ones(g_rows.size, dtype=np.int8), (g_rows, g_cols)), shape=(n + 1, n + 1))
    _, pred = breadth_first_order(g, n, directed=True, return_predecessors=True)
    # For each maybe state s reached by the search, take a good row of s leading to pred[s].
    ok = maybe & (pred[:n] >= 0)
    want = pred[src]
    match = ok[src] & (dst == want)
    order = np.flatnonzero(match)
    # First matching row per state, in row order.
    first = np.unique(src[order], return_index=True)
    choice[first[0]] = row_id[order[first[1]]]
    return choice
