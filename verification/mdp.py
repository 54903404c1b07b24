"""Sparse MDPs and sound maximum-reachability value iteration.

An MDP is stored as Storm stores it: a CSR matrix with one row per choice,
rows grouped by state (``row_group[s]:row_group[s+1]`` are the choices of s).
Entries are probabilities (nonnegative); each stored float is read as the
exact rational it denotes.

**What is computed.** :func:`max_reach_interval_iteration` bounds, for every
state, v_s = max_sigma P_s^sigma(F target): v is the least fixed point of the
monotone Bellman operator F on [0, 1]^S,

    F(x)_s = 1 on target states,  F(x)_s = min(1, max_r sum_t P(r, t) x_t) elsewhere.

The ``min(1, .)`` changes nothing for (sub)stochastic rows; it gives a meaning
to rows whose decimal probabilities were rounded so that their exact sum
exceeds 1 (the floats 1 - 1e-5 and 1e-5 sum to 1 + 4.6e-17).

**Algorithm, and why its bounds hold.** Issue 12 item 8: accepting an upper
bound U because F(U) <= U held *as evaluated in floating point* let it end
below v (a self-loop of probability 1 - g has margin g (v - U), below rounding).
Here no floating-point result is trusted without a rigorous bound on its error.

1. *Qualitative step.* States that reach the target under no scheduler have
   value 0 (exact backward graph search); the others (``maybe``) are
   iterated with targets fixed at 1 and value-0 states at 0, which leaves
   the least fixed point on the maybe states unchanged.
2. *Slow self-loops are eliminated.* A row r of state s with self-loop
   probability p, ``SELF_LOOP_MIN`` <= p < 1, and other entries a_t becomes
   the row a_t / (1 - p) without the loop (s repeats r until it leaves).
   The new operator F' has the same least fixed point: (a) v = F(v) gives
   v_s >= p v_s + r(v) for every row, so r(v) / (1 - p) <= v_s where v_s < 1;
   thus F'(v) <= v and lfp(F') <= v; (b) for w = lfp(F'), r(w) / (1 - p) <= w_s
   where w_s < 1, so p w_s + r(w) <= w_s: F(w) <= w and v <= w. Both steps are
   Knaster-Tarski: the least fixed point of a monotone operator is its least
   post-fixed point (x with F(x) <= x). Such a loop would slow the iteration
   by 1 / (1 - p) and amplify its rounding by as much (the models of the
   issue take one sweep now). The new entries are real numbers; they are
   rounded up for upper bounds and down for lower ones (1 - p the other way).
3. *Lower bounds, rounded down.* With F-down(x) <= F'(x) for all x in
   [0, 1]^S (outward rounding, below), L_0 = 0 <= v and
   L_(k+1) = max(L_k, F-down(L_k)): if L_k <= v then F-down(L_k) <= F'(L_k)
   <= F'(v) = v, by monotonicity of F' alone, so every L_k <= v. Nothing is
   assumed about the floating-point iterates (not even monotonicity).
4. *Upper bounds, established.* U starts at 1. Beside L the iteration keeps
   the plain floating-point iterate P from 0 (no bound, a guide). When P
   settles, the optimistic guess G = P + eps (Hartmanns & Kaminski 2020) is
   tested: every row's value is bounded from above with the entries rounded
   up (F-up >= F'); if F-up(G) <= G, then F'(G) <= G and v <= G by
   Knaster-Tarski, and U becomes min(U, G). A row that this cannot decide
   (an end component has F(G) = G exactly; a slowly left cycle has a margin
   below rounding) and that the entries rounded down do not refute is
   decided in exact rational arithmetic: floats are integer multiples of
   2^-1074, so sum_t a_t x_t <= G_s is an integer comparison after scaling by
   2^2148 (on the row as given; for an eliminated row r(G) + p G_s <= G_s
   iff r(G) / (1 - p) <= G_s). A failing guess is raised towards a
   post-fixed point a number of times first (:func:`_guess`); after a failed
   round the next waits 1, 2, 4, ... sweeps.
5. *Termination.* Stop when max(U - L) <= tol. A sweep that changes neither
   L nor P repeats forever (the iteration is deterministic): if no guess then
   gets the bounds within tol, :class:`~hlm.errors.ConvergenceError` is
   raised at once, as after ``max_iter`` sweeps, instead of returning bounds
   that do not hold.

**Outward rounding.** Let d = sum_j a_j x_j with a_j, x_j >= 0 and q its
floating-point value as scipy computes it (any order of summation, fused
multiply-adds or not); u = 2^-53. Count the row's nonzero terms n (entries
> 0 whose column is not a value-0 state, where x_j = 0) and let c = 0 if
q = d (n <= 1 and that product exact: x_j a target's 1, or a_j = 1), else
c = max(n - 1, 0) + [some column varies]: every term suffers at most c
roundings, so |q - d| <= gamma_c d + (c + 1) 2^-1074 with gamma_c =
c u / (1 - c u) (Higham, *Accuracy and Stability of Numerical Algorithms*,
2002, section 3.1; the last term is the underflow of the products, additions
being exact in the subnormal range). The sweeps evaluate copies of the
matrix whose inexact rows are rounded outward, so that the float value
itself is a bound (``TINY`` = 2^-1000 takes care of underflow):

* c = 1 (a single rounding): entries replaced by the next float up,
  a' >= a / (1 - u), give fl(d') >= d' / (1 + u) >= d / (1 - u^2) >= d; the
  next float down, a'' <= a / (1 + u), gives fl(d'') <= d'' (1 + 2u) / (1 + u)
  <= d (1 + 2u) / (1 + u)^2 <= d (rounding to nearest errs by at most
  u / (1 + u) relatively in the normal range).
* c >= 2: entries times 1 + 2 c u, then rounded up, give q' >= (1 - gamma_c)
  (1 + 2 c u) d - (c + 1) 2^-1074 >= d + c u d / 2 - (c + 1) 2^-1074 >= d once
  d >= 2^-1019; times 1 - 2 c u, rounded down, give q'' <= (1 + gamma_c)
  (1 - 2 c u) d + (c + 1) 2^-1074 <= d - c u d + (c + 1) 2^-1074 <= d once
  d >= 2^-1020.
* Upper values are raised to ``TINY`` and lower ones below it cut to 0,
  which covers the small d (and subnormal products) in both cases.

A state's value max_r d_r is bounded by the maximum of its rows' bounds;
clipping to [0, 1] keeps the bounds of ``min(1, .)``. Each sweep costs
O(rows + nonzeros), as before; an exact pass costs microseconds per entry
and runs only on the rows the floats cannot decide.

**Precision.** Near a cycle left with probability g per step the lower
bounds trail v by about their rounding per step divided by g, and a guess
needs a margin g eps above rounding: double precision certifies such a
cycle only to about c u / g. Self-loops are eliminated (step 2); longer
slow cycles are not, and a ``tol`` below their precision raises
:class:`~hlm.errors.ConvergenceError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

from hlm.errors import ConvergenceError

SELF_LOOP_MIN = 0.9
"""Self-loops at least this likely are eliminated (step 2 of the module docstring).

Below it the plain iteration converges within a few hundred sweeps and
amplifies rounding at most tenfold, so those rows are kept as given."""

VERIFY_SWEEPS = 64
"""Most upward sweeps a rejected optimistic guess gets (fewer once they stop helping)."""

DECISIONS = 16
"""Most checks with the exact pass per optimistic guess."""

MAX_GUESS_PAUSE = 64
"""Rejected guesses make the next ones wait 1, 2, 4, ... sweeps, up to this or 1/8 of the sweeps so far."""

UNIT_ROUNDOFF = 2.0**-53
TINY = 2.0**-1000
"""Below this underflow could matter: upper bounds are raised to it, lower ones cut to 0."""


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


def next_up(x: np.ndarray) -> np.ndarray:
    """The next float above each entry: an upper bound of any real that rounds to it."""
    out: np.ndarray = np.nextafter(x, np.inf)
    return out


def next_down(x: np.ndarray) -> np.ndarray:
    """The next float below each entry: a lower bound of any real that rounds to it."""
    out: np.ndarray = np.nextafter(x, -np.inf)
    return out


def roundings(matrix: sp.csr_matrix, varying: np.ndarray, one: np.ndarray) -> np.ndarray:
    """Per row of ``matrix @ x`` (x >= 0 varying on ``varying``, 1 on ``one``, 0 elsewhere):
    0 if its float value is exact, else c = max(n - 1, 0) + [some term's column varies].

    n counts the nonzero terms. A value is exact when it has at most one term
    and that term's product is exact (its x is a fixed 1, or its entry is 1).
    c bounds the roundings a term suffers, also after the row's entries are
    changed (self-loop elimination, outward rounding) without new terms.
    """
    # Per-row counts as sparse products: n = B (varying | one), varying terms = B varying,
    # inexact varying terms = B' varying, B the nonzero pattern, B' that without entries 1.
    a, shape = matrix.data, matrix.shape
    pattern = sp.csr_matrix(((a != 0).astype(np.float64), matrix.indices, matrix.indptr),
                            shape=shape)
    not_one = sp.csr_matrix((((a != 0) & (a != 1.0)).astype(np.float64), matrix.indices,
                             matrix.indptr), shape=shape)
    var = varying.astype(np.float64)
    n = pattern @ (var + one)
    varies = pattern @ var > 0
    inexact = not_one @ var > 0
    exact = (n == 0) | ((n == 1) & ~inexact)
    out: np.ndarray = np.where(exact, 0, np.maximum(n - 1, 0) + varies).astype(np.int64)
    return out


def outward(up: np.ndarray, down: np.ndarray, indptr: np.ndarray, c: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """CSR data ``up`` and ``down`` with the entries of their inexact rows rounded up and down.

    ``c`` is :func:`roundings` per row. Rows with c = 1 get the neighbouring
    float of each entry; rows with c >= 2 their entries times 1 + 2 c u
    (1 - 2 c u), then the neighbouring float; exact rows (c = 0) are kept
    (module docstring, "Outward rounding").
    """
    counts = np.diff(indptr)
    up, down = up.copy(), down.copy()
    multi = c >= 2
    if multi.any():
        # Exact floats for c < 2^51: 1 + c 2^-52 and 1 - c 2^-52.
        step = 2.0 * c.astype(np.float64) * UNIT_ROUNDOFF
        up *= np.repeat(np.where(multi, 1.0 + step, 1.0), counts)
        down *= np.repeat(np.where(multi, 1.0 - step, 1.0), counts)
    change = np.repeat(c > 0, counts)
    up = np.where(change, next_up(up), up)
    down = np.where(change, np.maximum(next_down(down), 0.0), down)
    return up, down


def ticks(v: float) -> int:
    """The float v as an exact integer multiple of 2^-1074 (every finite double is one)."""
    num, den = v.as_integer_ratio()
    return num << (1075 - den.bit_length())


def _exact_rows_at_most(rows: sp.csr_matrix, which: np.ndarray, x: np.ndarray,
                        bound: np.ndarray) -> bool:
    """Whether sum_t rows[r, t] x_t <= bound exactly (rationals) for every r in ``which``."""
    indptr, indices, data = rows.indptr, rows.indices, rows.data
    for r, b in zip(which.tolist(), bound.tolist(), strict=True):
        lo, hi = int(indptr[r]), int(indptr[r + 1])
        total = 0
        for a, xv in zip(data[lo:hi].tolist(), x[indices[lo:hi]].tolist(), strict=True):
            if a and xv:
                total += ticks(a) * ticks(xv)
        if total > ticks(b) << 1074:
            return False
    return True


def eliminate_self_loops(rows: sp.csr_matrix, row_state: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """CSR data of the rows with slow self-loops eliminated: rounded up, down, to nearest.

    A row with self-loop probability p in [SELF_LOOP_MIN, 1) gets a_t / (1 - p)
    off the diagonal and 0 on it; other rows are unchanged. None when no row
    qualifies.
    """
    indptr, indices, data = rows.indptr, rows.indices, rows.data
    loop = (indices == np.repeat(row_state, np.diff(indptr))) & (data >= SELF_LOOP_MIN) & (data < 1.0)
    if not loop.any():
        return None
    at = np.flatnonzero(loop)  # canonical CSR: one diagonal entry per row at most
    elim = np.searchsorted(indptr, at, side="right") - 1
    p = data[at]
    d = 1.0 - p
    # Fast2Sum (|1| >= p): d is exactly 1 - p iff the computed remainder (1 - d) - p is 0.
    exact = (1.0 - d) - p == 0.0
    den_low = np.where(exact, d, next_down(d))
    den_high = np.where(exact, d, next_up(d))
    n_entries = indptr[elim + 1] - indptr[elim]
    which = np.repeat(np.arange(elim.size), n_entries)
    entry = np.arange(int(n_entries.sum())) + np.repeat(indptr[elim] - np.concatenate(
        [[0], np.cumsum(n_entries)[:-1]]), n_entries)
    a = data[entry]
    up, down, near = data.copy(), data.copy(), data.copy()
    up[entry] = next_up(a / den_low[which])
    down[entry] = np.maximum(next_down(a / den_high[which]), 0.0)
    near[entry] = a / d[which]
    for out in (up, down, near):
        out[at] = 0.0
    return up, down, near


class SoundOperator(Protocol):
    """A Bellman operator F on the maybe states evaluated three ways (module docstring).

    Arguments x are whole state vectors in [0, 1]^S, fixed off the maybe
    states (1 on targets, 0 on value-0 states); results are on the maybe states.
    """

    def lower(self, x: np.ndarray) -> np.ndarray:
        """A vector <= F(x)."""

    def plain(self, x: np.ndarray) -> np.ndarray:
        """F(x) as floating point gives it, a heuristic."""

    def post_fixed(self, x: np.ndarray, u: np.ndarray, decide: bool = True
                   ) -> tuple[bool, np.ndarray, np.ndarray]:
        """Whether F(x) <= x is established (x is ``u`` on the maybe states); and two vectors
        to raise a rejected guess to: a close estimate of F(x) from above and a rigorous
        bound (the decision's findings included; no bound is needed of the estimate)."""


class SegmentMax:
    """Maximum over consecutive nonempty segments (a state's rows), as ``np.maximum.reduceat``.

    Column by column: the k-th row of every state with more than k rows, the
    states sorted by their number of rows; about twice as fast as reduceat,
    which dominated the sweeps. States with many rows fall back to reduceat.
    """

    def __init__(self, starts: np.ndarray, n_rows: int) -> None:
        self.starts = starts
        counts = np.diff(np.append(starts, n_rows))
        self.columns: list[np.ndarray] = []
        if counts.size == 0 or int(counts.max()) > 64:
            return
        self.order = np.argsort(-counts, kind="stable")
        self.inverse = np.empty_like(self.order)
        self.inverse[self.order] = np.arange(self.order.size)
        ranked = counts[self.order]
        self.columns = [starts[self.order[:int(np.count_nonzero(ranked > k))]] + k
                        for k in range(int(counts.max()))]

    def __call__(self, q: np.ndarray) -> np.ndarray:
        if not self.columns:
            out: np.ndarray = np.maximum.reduceat(q, self.starts) if self.starts.size else q[:0]
            return out
        best = q[self.columns[0]]
        for col in self.columns[1:]:
            head = best[:col.size]
            np.maximum(head, q[col], out=head)
        result: np.ndarray = best[self.inverse]
        return result


class _SoundBellman:
    """The outward-rounded Bellman operator on the maybe states (module docstring, steps 2-4)."""

    def __init__(self, rows: sp.csr_matrix, starts: np.ndarray, maybe_idx: np.ndarray,
                 maybe: np.ndarray, target: np.ndarray) -> None:
        self.rows = rows
        self.segment_max = SegmentMax(starts, rows.shape[0])
        self.row_state = np.repeat(np.arange(maybe_idx.size),
                                   np.diff(np.append(starts, rows.shape[0])))
        c = roundings(rows, maybe, target)
        eliminated = eliminate_self_loops(rows, maybe_idx[self.row_state])
        up, down, near = (rows.data,) * 3 if eliminated is None else eliminated
        shape, indices, indptr = rows.shape, rows.indices, rows.indptr
        self.near_rows = rows if eliminated is None else sp.csr_matrix(
            (near, indices, indptr), shape=shape)
        up, down = outward(up, down, indptr, c)
        self.up_rows = sp.csr_matrix((up, indices, indptr), shape=shape)
        self.down_rows = sp.csr_matrix((down, indices, indptr), shape=shape)

    def lower(self, x: np.ndarray) -> np.ndarray:
        """F-down(x) on the maybe states: <= F'(x) for every x in [0, 1]^S."""
        best = self.segment_max(self.down_rows @ x)
        best[best < TINY] = 0.0
        out: np.ndarray = np.minimum(best, 1.0, out=best)
        return out

    def plain(self, x: np.ndarray) -> np.ndarray:
        """F'(x) on the maybe states as floating point gives it (no bound, a heuristic)."""
        best = self.segment_max(self.near_rows @ x)
        out: np.ndarray = np.clip(best, 0.0, 1.0, out=best)
        return out

    def post_fixed(self, x: np.ndarray, u: np.ndarray, decide: bool = True
                   ) -> tuple[bool, np.ndarray, np.ndarray]:
        """Whether F'(x) <= x is established, x being ``u`` on the maybe states; and F-up(x)
        (twice: :class:`SoundOperator`).

        Rows whose outward-rounded value is at most u pass. With ``decide``,
        a row whose inward-rounded value exceeds u refutes the certificate and
        the remaining rows are decided exactly; without, they count as failed.
        """
        q = np.maximum(self.up_rows @ x, TINY)
        f_up = np.minimum(self.segment_max(q), 1.0)
        ok = (u >= 1.0) | (f_up <= u)
        if ok.all():
            return True, f_up, f_up
        if not decide:
            return False, f_up, f_up
        u_row = u[self.row_state]
        open_row = ~ok[self.row_state]
        q_down = self.down_rows @ x
        if np.any(open_row & (q_down >= TINY) & (q_down > u_row)):
            return False, f_up, f_up
        undecided = np.flatnonzero(open_row & (q > u_row))
        return _exact_rows_at_most(self.rows, undecided, x, u_row[undecided]), f_up, f_up


def max_reach_interval_iteration(mdp: SparseMDP, target: np.ndarray, *, tol: float = 1e-12,
                                 max_iter: int = 1_000_000) -> IntervalResult:
    """Maximum probability of eventually reaching ``target`` from every state, with bounds.

    The bounds hold in exact arithmetic, rounding included (module docstring).

    Args:
        mdp: The MDP; rows must be (sub)stochastic.
        target: Boolean mask of target states.
        tol: Stop when max(upper - lower) <= tol.
        max_iter: Sweeps allowed before giving up.

    Returns:
        Lower and upper bounds and an optimal deterministic scheduler.

    Raises:
        ConvergenceError: The bounds are still more than ``tol`` apart after
            ``max_iter`` sweeps, or they stopped moving above ``tol`` apart
            (``tol`` is below what double precision certifies for the model).
    """
    target = np.asarray(target, dtype=bool)
    reach = can_reach(mdp, target)
    maybe = reach & ~target
    counts = np.diff(mdp.row_group)
    maybe_idx = np.flatnonzero(maybe)
    # Every maybe state reaches the target, so it has at least one row.
    rows_of = _rows_of(mdp, maybe_idx)
    rows = mdp.matrix[rows_of]  # sliced once: slicing per sweep dominated large models
    rows.sum_duplicates()
    starts = np.concatenate([[0], np.cumsum(counts[maybe_idx])[:-1]]).astype(np.int64)

    lower = np.where(target, 1.0, 0.0)
    upper = np.where(target | maybe, 1.0, 0.0)
    it = 0
    if maybe_idx.size:
        op = _SoundBellman(rows, starts, maybe_idx, maybe, target)
        it = iterate_bounds(op, maybe_idx, lower, upper, tol, max_iter)
    upper = np.maximum(upper, lower)
    choice = _attractor_choice(mdp, lower, target, maybe, rows_of, starts, tol)
    return IntervalResult(lower=lower, upper=upper, choice=choice, iterations=it)


def iterate_bounds(op: SoundOperator, maybe_idx: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray, tol: float, max_iter: int,
                   what: str = "interval iteration") -> int:
    """Steps 3-5 of the module docstring; updates ``lower`` and ``upper`` in place, returns sweeps.

    ``lower`` and ``upper`` are whole state vectors, fixed off ``maybe_idx``;
    ``what`` names the method in error messages.
    """
    lo, up = lower[maybe_idx], upper[maybe_idx]
    plain = lower.copy()  # the floating-point iterate from 0, on the whole state space
    pl = lo.copy()
    it, next_guess, pause = 0, 0, 1
    while float(np.max(up - lo)) > tol:
        if it >= max_iter:
            raise ConvergenceError(
                f"{what} did not reach tol={tol:g} in {max_iter} sweeps "
                f"(gap {float(np.max(up - lo)):.3g})")
        it += 1
        new_lo = np.maximum(lo, op.lower(lower))
        new_pl = op.plain(plain)
        change = float(np.max(np.abs(new_pl - pl)))
        moved = change > 0 or bool(np.any(new_lo > lo))
        lo, pl = new_lo, new_pl
        lower[maybe_idx], plain[maybe_idx] = lo, pl
        if change > tol / 4 or (moved and it < next_guess):
            continue
        guess = _guess(op, maybe_idx, lower, lo, np.maximum(pl, lo), up, tol, moved)
        if guess is not None:
            up = guess
            upper[maybe_idx] = up
            next_guess, pause = 0, 1
        if not moved and float(np.max(up - lo)) > tol:
            raise ConvergenceError(
                f"{what} did not reach tol={tol:g}: after {it} sweeps the iteration "
                f"stands still at gap {float(np.max(up - lo)):.3g}; the rounding error of double "
                "precision, bounded rigorously, is too large for this tolerance here (slowly "
                "left cycles, long paths)")
        if guess is None:
            next_guess = it + pause
            pause = min(2 * pause, max(MAX_GUESS_PAUSE, it // 8))
    return it


def _guess(op: SoundOperator, maybe_idx: np.ndarray, lower: np.ndarray, lo: np.ndarray,
           base: np.ndarray, up: np.ndarray, tol: float, moved: bool) -> np.ndarray | None:
    """An established optimistic upper bound on the maybe states (step 4), or None.

    The guess is G = P + eps with P the floating-point iterate: its residual
    F'(P) - P is within rounding of 0 row by row, so only rows left with
    probability below about u / eps per step can fail (by about a rounding),
    whereas the rigorous lower bounds lag a rounding per step and would fail
    every nearly tight row. A failing G is raised to max(G, F(G)), with F(G)
    estimated closely from above, while that shrinks the set of failing states
    or their largest shortfall, the exact pass deciding when it does not; then
    to rigorous upper bounds of F(G), whose overshoot settles slowly left
    cycles (at most ``VERIFY_SWEEPS`` sweeps; an end component also needs G
    equal on its states). The result is min(U, G): both bound v.
    """
    # eps leaves room for the rigorous lower bounds' lag behind P when it can.
    fit = 0.9 * tol - float(np.max(base - lo))
    first = min(tol / 2, fit) if fit > 0 else tol / 2
    for eps in (first,) if moved or fit <= first else (first, fit):
        g = np.minimum(np.minimum(base + eps, 1.0), up)
        # Rows only exact arithmetic decides are looked at for the guess as made and
        # whenever raising stops helping, not after every raise.
        failing, excess, decide, decisions, overshoot = g.size + 1, np.inf, True, DECISIONS, False
        for _ in range(VERIFY_SWEEPS):
            x = lower.copy()
            x[maybe_idx] = g
            ok, close, rigorous = op.post_fixed(x, g, decide)
            if ok:
                out: np.ndarray = np.minimum(up, g)
                return out
            decisions -= decide
            raise_to = rigorous if overshoot else close
            over = (raise_to > g) & (g < 1.0)
            now = int(np.count_nonzero(over))
            worst = float(np.max(raise_to - g, initial=0.0, where=over))
            # Progress: fewer states to raise than the step before, or a smaller largest
            # shortfall. Without it the exact pass looks next; if that does not help either,
            # raising to the rigorous bounds (which overshoot) takes over.
            if now > 0 and (now < failing or worst <= 0.99 * excess):
                failing, excess, decide = now, worst, False
            elif not decide and decisions > 0:
                failing, excess, decide = g.size + 1, np.inf, True
            elif not overshoot:
                failing, excess, decide, overshoot = g.size + 1, np.inf, False, True
                raise_to = rigorous
            else:
                break
            g = np.maximum(g, raise_to)
    return None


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
