"""Interval MDPs: the HLM with [lower, upper] per subsystem, solved robustly.

An interval MDP (Givan, Leach and Dean 2000) gives every transition an
interval [l, u]; nature picks any distribution within the intervals, after
each choice. With ``robust`` resolution nature minimises the probability of
reaching the target (the controller maximises against it); with
``cooperative`` nature helps. For one choice with successor values v, the
best response of nature is greedy (Puggelli et al. 2013, Lemma 1): give every
successor its lower bound, then pour the remaining mass 1 - sum(l) into the
successors in order of increasing v (robust) or decreasing v (cooperative),
each up to its upper bound. One Bellman sweep costs O(nnz log nnz).

:func:`max_reach_interval_mdp` iterates that operator as
:mod:`verification.mdp` does (read its docstring first; issue 12 item 8):
lower bounds from 0 with every evaluation rounded down, so that each is
<= the value, the least fixed point of the operator (induction on the
sweeps); upper bounds only from optimistic guesses G = P + eps (P the plain
floating-point iterate) for which F(G) <= G is *established*, in floating
point with every evaluation rounded up or, where that cannot decide, in
exact rational arithmetic (Knaster-Tarski: a post-fixed point bounds the
least fixed point). It stops when the bounds are ``tol`` apart and raises
:class:`~hlm.errors.ConvergenceError` when they cannot get there. The
semantics are those of the stored floats as exact rationals; a row whose
bounds admit no distribution only through rounding (sum l slightly above 1
or sum u slightly below, which the constructor tolerates up to 1e-12) lets
nature pick P in [l, u] with sum P the nearest to 1 the bounds allow, and
values are clipped at 1.

**Enclosing nature's response.** For a row with entries [l_i, u_i] and
successor values x_i, let P^ be any *shaped* distribution: in nature's order
(x increasing for robust, decreasing for cooperative) the entries before a
split entry j are at u_i, those after it at l_i, and l_j <= P^_j <= u_j; let
delta = 1 - sum P^ and M = max_i x_i (reals). Then nature's optimum lies in
[P^ . x - max(-delta, 0) M, P^ . x + max(delta, 0) M]:

* the dual side (robust min from below, cooperative max from above): for
  every lambda and every admissible P, P . x = lambda sum P + sum P_i
  (x_i - lambda) >= (<=) lambda sigma + sum over x_i > lambda of l_i (u_i)
  (x_i - lambda) + sum over x_i < lambda of u_i (l_i) (x_i - lambda), sigma
  the admissible sum; at lambda = x_j this is exactly P^ . x + x_j (sigma -
  sum P^), and sigma - sum P^ lies between 0 and delta (sigma is 1 or the
  nearest admissible sum), so the bound is within x_j |delta| <= M |delta|
  of P^ . x on the right side;
* the primal side (robust min from above, cooperative max from below):
  P^ becomes admissible by moving |sigma - sum P^| <= |delta| of mass into
  entries below their upper bounds (if sum P^ < sigma; sum u >= sigma leaves
  room) or out of entries above their lower bounds (if sum P^ > sigma), which
  raises its value by at most max(delta, 0) M or lowers it by at most
  max(-delta, 0) M, and any admissible P bounds the optimum.

The exact pass (rows the floats cannot decide) uses the sharp forms:
P^ . x + x_j (sigma - sum P^) for cooperative; for robust, P^ . x +
(sigma - sum P^) times M if that is positive, else times the smallest x_i
among entries above their lower bounds (where the excess mass comes from);
an end component needs this, where F(G) = G exactly.

P^ comes from the greedy response of Puggelli et al., forced into that
shape (floating point may misplace the split; any split is sound, a wrong
one only loose); the mass left for each entry is summed within its row.
P^ . x and sum P^ are computed in floating point and widened by rigorous
bounds: the value as in :mod:`verification.mdp` from |q - d| <= gamma_c d +
(c + 1) 2^-1074, c roundings per term (nature's weights vary, so every
product with a varying successor counts as inexact), by factors at least
1 + (c + 1) u >= 1 / (1 - gamma_c) up and 1 - c u = 1 / (1 + gamma_c) down, each
followed by a step to the next float (which also covers the underflow term
above 2^-1000; values below are raised to 2^-1000 or cut to 0); the sum S of
m weights errs by at most (m - 1) u / (1 - 2 (m - 1) u) S, less than m u S^
rounded, 1 - S^ being exact for S^ in [1/2, 2] (Sterbenz; else (m + 1) u
(|1 - S^| + S^) is used). Rows whose intervals
are all points are MDP rows, and their slow self-loops are eliminated as
in :mod:`verification.mdp` (step 2); a self-loop whose probability nature
chooses is kept, so such loops converge slowly and certify only to about
c u / g (g the probability of leaving per step).

For the HLM, subsystem c moves to succ(c) with probability in [l_c, u_c]
and fails otherwise (:func:`interval_hlm`). The value is increasing in every
p_c, so robust maximum reachability equals the HLM's value at the lower
bounds and cooperative at the upper bounds; :func:`interval_hlm_reach`
returns both methods' answers together.

:func:`check_interval_mdp_storm` solves the same model with Storm's robust
value iteration (``SparseMatrixBuilder[stormpy.Interval]``,
``UncertaintyResolutionMode``). Storm requires every transition's lower
bound to be positive (graph preservation); a model that breaks this is
rejected with the offending transitions named.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp

from hlm.build import HighLevelModel, ParamValues
from hlm.errors import BackendError, ParameterError
from verification.mdp import (
    TINY,
    UNIT_ROUNDOFF,
    SegmentMax,
    eliminate_self_loops,
    iterate_bounds,
    next_down,
    next_up,
    roundings,
    ticks,
)
from verification.reachability import ReachabilityResult, max_reach_graph
from verification.storm import explicit_mdp, import_stormpy

Resolution = Literal["robust", "cooperative"]
STORM_PRECISION = Fraction(1, 10**12)


@dataclass(frozen=True)
class IntervalMDP:
    """An explicit interval MDP, stored like :class:`verification.mdp.SparseMDP`.

    Attributes:
        lower: CSR matrix of lower bounds, one row per choice.
        upper: CSR matrix of upper bounds with the same sparsity pattern.
        row_group: Length n_states + 1; the choices of state s are rows
            ``row_group[s]`` to ``row_group[s+1] - 1`` (a state may have none).
    """

    lower: sp.csr_matrix
    upper: sp.csr_matrix
    row_group: np.ndarray
    row_state: np.ndarray = field(init=False, repr=False, compare=False)
    entry_row: np.ndarray = field(init=False, repr=False, compare=False)
    slack: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo, up = self.lower, self.upper
        if (lo.shape != up.shape or not np.array_equal(lo.indptr, up.indptr)
                or not np.array_equal(lo.indices, up.indices)):
            raise ParameterError("lower and upper bounds must have the same sparsity pattern")
        if self.row_group.shape[0] < 1 or int(self.row_group[-1]) != lo.shape[0]:
            raise ParameterError(f"row_group must end at the number of rows ({lo.shape[0]})")
        problems: list[str] = []
        bad = np.flatnonzero(~((lo.data >= 0) & (lo.data <= up.data) & (up.data <= 1)))
        if bad.size:
            problems.append(f"{bad.size} entries violate 0 <= lower <= upper <= 1")
        rows = np.arange(lo.shape[0])
        lsum = np.asarray(lo.sum(axis=1)).ravel()
        usum = np.asarray(up.sum(axis=1)).ravel()
        empty = rows[(lsum > 1 + 1e-12) | (usum < 1 - 1e-12)]
        if empty.size:
            problems.append(f"rows {empty[:5].tolist()} admit no distribution "
                            "(sum of lower bounds > 1 or sum of upper bounds < 1)")
        if problems:
            raise ParameterError("invalid interval MDP: " + "; ".join(problems))
        counts = np.diff(self.row_group)
        object.__setattr__(self, "row_state", np.repeat(np.arange(self.n_states), counts))
        object.__setattr__(self, "entry_row", np.repeat(rows, np.diff(lo.indptr)))
        object.__setattr__(self, "slack", 1.0 - lsum)

    @property
    def n_states(self) -> int:
        """Number of states."""
        return int(self.row_group.shape[0] - 1)


@dataclass(frozen=True)
class IntervalReachResult:
    """Certified bounds on max-over-choices reachability under an interval resolution.

    Attributes:
        lower: Lower bound per state.
        upper: Upper bound per state.
        resolution: ``robust`` or ``cooperative``.
        iterations: Bellman sweeps.
    """

    lower: np.ndarray
    upper: np.ndarray
    resolution: Resolution
    iterations: int

    @property
    def values(self) -> np.ndarray:
        """Midpoints of the bounds (error at most gap / 2)."""
        mid: np.ndarray = (self.lower + self.upper) / 2
        return mid

    @property
    def gap(self) -> float:
        """max(upper - lower)."""
        return float(np.max(self.upper - self.lower)) if self.lower.size else 0.0


class _SoundNature:
    """The interval Bellman operator on the maybe states' rows, three ways (module docstring).

    Per row, nature's response is computed as a distribution P^ that is
    *shaped*: in nature's order (increasing values for ``robust``, decreasing
    for ``cooperative``) every entry before one split entry j is at its upper
    bound, every entry after it at its lower bound, and P^_j in [l_j, u_j].
    Its value c = P^ . x and defect delta = 1 - sum P^ (exact reals) enclose
    nature's optimum: it lies in [c - max(-delta, 0), c + max(delta, 0)].
    """

    def __init__(self, imdp: IntervalMDP, maybe: np.ndarray, target: np.ndarray,
                 resolution: Resolution) -> None:
        self.robust = resolution == "robust"
        maybe_idx = np.flatnonzero(maybe)
        counts = np.diff(imdp.row_group)[maybe_idx]
        first = imdp.row_group[maybe_idx]
        rows_of = (np.arange(int(counts.sum()))
                   + np.repeat(first - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts))
        self.lo, self.up = imdp.lower[rows_of], imdp.upper[rows_of]
        self.slack = imdp.slack[rows_of]
        n_rows = rows_of.size
        self.length = np.diff(self.lo.indptr)
        self.entry_row = np.repeat(np.arange(n_rows), self.length)
        # Rows whose intervals are all points are MDP rows: slow self-loops are eliminated
        # as in verification.mdp (step 2 there), with entries rounded per direction.
        point = np.bincount(self.entry_row, weights=self.lo.data != self.up.data,
                            minlength=n_rows) == 0
        row_state = np.where(point, maybe_idx[np.repeat(np.arange(maybe_idx.size), counts)], -1)
        eliminated = eliminate_self_loops(self.lo, row_state)
        lo, up = self.lo.data, self.up.data
        self.eliminated = np.zeros(n_rows, dtype=bool)
        self.bounds = {"up": (lo, up), "down": (lo, up), "near": (lo, up)}
        if eliminated is not None:
            changed = np.bincount(self.entry_row, weights=eliminated[2] != lo, minlength=n_rows)
            self.eliminated = changed > 0
            on = np.repeat(point, self.length)
            for name, data in zip(("up", "down", "near"), eliminated, strict=True):
                self.bounds[name] = (np.where(on, data, lo), np.where(on, data, up))
        self.row_start = self.lo.indptr[:-1]
        self.last = self.lo.indptr[1:] - 1
        self.position = np.arange(self.lo.nnz)
        # Entry k - 1 and entry k of every row longer than k, rows by decreasing length.
        self.prefix_steps: list[tuple[np.ndarray, np.ndarray]] | None = None
        if n_rows and int(self.length.max()) <= 64:
            by_length = np.argsort(-self.length, kind="stable")
            ranked = self.length[by_length]
            self.prefix_steps = []
            for k in range(1, int(self.length.max())):
                first_k = self.row_start[by_length[:int(np.count_nonzero(ranked > k))]]
                self.prefix_steps.append((first_k + k - 1, first_k + k))
        # Nature's weights vary, so no product counts as exact (pattern with entries 1/2).
        pattern = sp.csr_matrix((np.where(self.up.data > 0, 0.5, 0.0), self.up.indices,
                                 self.up.indptr), shape=self.up.shape)
        c = roundings(pattern, maybe, target).astype(np.float64)
        self.exact = c == 0
        # Exact floats: 1 + 2 ceil((c + 1) / 2) u >= 1 + (c + 1) u, 1 - c u, m u, (m + 1) u.
        self.f_up = 1.0 + 2.0 * np.ceil((c + 1.0) / 2.0) * UNIT_ROUNDOFF
        self.f_down = 1.0 - c * UNIT_ROUNDOFF
        self.f_sum = self.length * UNIT_ROUNDOFF
        self.f_defect = (self.length + 1.0) * UNIT_ROUNDOFF
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self.segment_max = SegmentMax(starts, n_rows)
        self.row_state = np.repeat(np.arange(maybe_idx.size), counts)

    def _sorted(self, x: np.ndarray, version: str
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every entry in nature's order, row by row (rows keep their places): values x,
        bounds l and u (``version`` picks the eliminated rows' entries: rounded ``up``,
        ``down`` or to ``near``-est), u - l, and the mass left for the entry after the
        lower bounds and the fuller entries before it."""
        v = x[self.lo.indices]
        order = np.lexsort((v if self.robust else -v, self.entry_row))
        lo_data, up_data = self.bounds[version]
        lo, up = lo_data[order], up_data[order]
        extra = up - lo
        r = self.entry_row
        if self.prefix_steps is None:  # long rows: one running sum (less accurate)
            cum = np.cumsum(extra)
            before = cum - extra - np.concatenate([[0.0], cum])[self.row_start][r]
        else:  # row by row, entry by entry: each sum rounds only within its row
            before = np.zeros(extra.size)
            acc = np.zeros(self.length.size)
            for prev, cur in self.prefix_steps:
                head = acc[:cur.size]
                head += extra[prev]
                before[cur] = head
        return v[order], lo, up, extra, self.slack[r] - before

    def shaped(self, x: np.ndarray, version: str
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nature's greedy response, shaped: values, weights P^ and lower bounds of every entry
        in nature's order, and the split entry of every row."""
        vs, lo, up, extra, room = self._sorted(x, version)
        pos = self.position
        not_full = np.where(room >= extra, pos.size, pos)
        split = np.minimum(np.minimum.reduceat(not_full, self.row_start), self.last)
        at = split[self.entry_row]
        w = np.where(pos < at, up,
                     np.where(pos > at, lo, np.clip(lo + np.maximum(room, 0.0), lo, up)))
        return vs, w, lo, split

    def _rows(self, x: np.ndarray, version: str
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
        """(c^, S^, M, entries): float P^ . x, sum P^ and max x per row, and :meth:`shaped`."""
        entries = self.shaped(x, version)
        vs, w = entries[0], entries[1]
        n_rows = self.length.size
        center = np.bincount(self.entry_row, weights=w * vs, minlength=n_rows)
        total = np.bincount(self.entry_row, weights=w, minlength=n_rows)
        top = vs[self.last] if self.robust else vs[self.row_start]  # the largest value of the row
        return center, total, top, entries

    def _defect_bounds(self, total: np.ndarray, top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Floats >= max(delta, 0) M and >= max(-delta, 0) M per row, delta = 1 - sum P^."""
        defect = 1.0 - total
        # 1 - S^ is exact for S^ in [1/2, 2] (Sterbenz); then only the sum S^ errs.
        sterbenz = (total >= 0.5) & (total <= 2.0)
        err = np.where(sterbenz, total * self.f_sum,
                       (np.abs(defect) + total) * self.f_defect) + TINY
        plus = np.maximum(next_up(next_up(defect + err) * top), 0.0)
        minus = np.maximum(next_up(next_up(err - defect) * top), 0.0)
        return plus, minus

    def _row_lower(self, center: np.ndarray, total: np.ndarray, top: np.ndarray) -> np.ndarray:
        """Floats at most nature's optimum per row (module docstring)."""
        c_down = np.where(center < TINY, 0.0,
                          np.where(self.exact, center, next_down(center * self.f_down)))
        out: np.ndarray = next_down(c_down - self._defect_bounds(total, top)[1])
        return out

    def _row_upper(self, center: np.ndarray, total: np.ndarray, top: np.ndarray) -> np.ndarray:
        """Floats at least nature's optimum per row (module docstring)."""
        c_up = np.where(self.exact, center, np.maximum(next_up(center * self.f_up), TINY))
        out: np.ndarray = next_up(c_up + self._defect_bounds(total, top)[0])
        return out

    def lower(self, x: np.ndarray) -> np.ndarray:
        """A lower bound of F(x) on the maybe states."""
        center, total, top, _ = self._rows(x, "down")
        out: np.ndarray = np.clip(self.segment_max(self._row_lower(center, total, top)), 0.0, 1.0)
        return out

    def plain(self, x: np.ndarray) -> np.ndarray:
        """F(x) as floating point gives it (the greedy response as is; no bound, a heuristic)."""
        vs, lo, _, extra, room = self._sorted(x, "near")
        center = np.bincount(self.entry_row, weights=(lo + np.clip(room, 0.0, extra)) * vs,
                             minlength=self.length.size)
        out: np.ndarray = np.clip(self.segment_max(center), 0.0, 1.0)
        return out

    def post_fixed(self, x: np.ndarray, u: np.ndarray, decide: bool = True
                   ) -> tuple[bool, np.ndarray, np.ndarray]:
        """Whether F(x) <= x is established, x being ``u`` on the maybe states; and F(x) as
        floating point gives it (where the exact pass found a row failing: the float above its
        exact bound) and rigorous upper bounds of F(x), to raise a rejected guess to."""
        center, total, top, (vs, w, lo_sorted, split) = self._rows(x, "up")
        row_up = self._row_upper(center, total, top)
        f_up = np.minimum(self.segment_max(row_up), 1.0)
        estimate = np.minimum(self.segment_max(center + np.maximum(1.0 - total, 0.0) * top), 1.0)
        ok = (u >= 1.0) | (f_up <= u)
        if ok.all():
            return True, estimate, f_up
        if not decide:
            return False, estimate, f_up
        u_row = u[self.row_state]
        open_row = ~ok[self.row_state]
        if np.any(open_row & (self._row_lower(center, total, top) > u_row)):
            return False, estimate, f_up
        # The exact pass; a failing row raises its state to the float just above its bound.
        indptr = self.lo.indptr
        one = 1 << 1074
        raise_to, failed = estimate.copy(), False
        for r in np.flatnonzero(open_row & (row_up > u_row)).tolist():
            lo, hi = int(indptr[r]), int(indptr[r + 1])
            if self.eliminated[r]:  # the row as given, self-loop included (mdp step 4)
                pairs = list(zip(self.lo.data[lo:hi].tolist(),
                                 x[self.lo.indices[lo:hi]].tolist(), strict=True))
            else:
                pairs = list(zip(w[lo:hi].tolist(), vs[lo:hi].tolist(), strict=True))
            value = sum(ticks(a) * ticks(y) for a, y in pairs if a and y)
            # sigma - sum P^, sigma the admissible sum nearest to 1 (module docstring).
            sigma = min(max(one, sum(ticks(a) for a in self.lo.data[lo:hi].tolist())),
                        sum(ticks(a) for a in self.up.data[lo:hi].tolist()))
            defect = sigma - sum(ticks(a) for a, _ in pairs)
            if self.eliminated[r] or defect == 0:
                at = 0
            elif not self.robust:  # the dual bound at lambda = x_j, exactly
                at = ticks(float(vs[split[r]]))
            elif defect > 0:  # mass added where there is room: value grows by at most defect M
                at = max(ticks(y) for _, y in pairs)
            else:  # mass taken from entries above their lower bounds: value falls by defect m
                at = min(ticks(float(y)) for a, y, low in zip(
                    w[lo:hi].tolist(), vs[lo:hi].tolist(), lo_sorted[lo:hi].tolist(), strict=True)
                    if a > low)
            bound = Fraction(value + defect * at, one * one)
            if bound > Fraction(float(u_row[r])):
                failed = True
                above = float(bound)
                if Fraction(above) < bound:
                    above = float(np.nextafter(above, np.inf))
                state = int(self.row_state[r])
                raise_to[state] = max(raise_to[state], min(above, 1.0))
        return not failed, raise_to, f_up


def _can_reach(imdp: IntervalMDP, target: np.ndarray) -> np.ndarray:
    """States from which the target is reachable through entries with upper bound > 0."""
    coo = imdp.upper.tocoo()
    keep = coo.data > 0
    src = imdp.row_state[coo.row[keep]]
    dst = coo.col[keep]
    n = imdp.n_states
    rev: list[list[int]] = [[] for _ in range(n)]
    for s, t in zip(src.tolist(), dst.tolist(), strict=True):
        rev[t].append(s)
    seen = target.copy()
    stack = np.flatnonzero(target).tolist()
    while stack:
        for s in rev[stack.pop()]:
            if not seen[s]:
                seen[s] = True
                stack.append(s)
    return seen


def max_reach_interval_mdp(imdp: IntervalMDP, target: np.ndarray, resolution: Resolution = "robust",
                           *, tol: float = 1e-12, max_iter: int = 1_000_000) -> IntervalReachResult:
    """max over choices of (min or max over nature) P(F target), with certified bounds.

    Args:
        imdp: The interval MDP.
        target: Boolean mask of target states.
        resolution: ``robust`` (nature minimises) or ``cooperative``.
        tol: Stop when max(upper - lower) <= tol.
        max_iter: Sweeps allowed.

    Raises:
        ConvergenceError: The bounds are still more than ``tol`` apart after
            ``max_iter`` sweeps.
    """
    if resolution not in ("robust", "cooperative"):
        raise ParameterError(f"unknown resolution '{resolution}'; expected robust or cooperative")
    target = np.asarray(target, dtype=bool)
    maybe = _can_reach(imdp, target) & ~target
    lower = np.where(target, 1.0, 0.0)
    upper = np.where(target | maybe, 1.0, 0.0)
    maybe_idx = np.flatnonzero(maybe)
    it = 0
    if maybe_idx.size:
        op = _SoundNature(imdp, maybe, target, resolution)
        it = iterate_bounds(op, maybe_idx, lower, upper, tol, max_iter, "interval value iteration")
    return IntervalReachResult(lower=lower, upper=np.maximum(upper, lower), resolution=resolution,
                               iterations=it)


def interval_hlm(hlm: HighLevelModel, lower: ParamValues, upper: ParamValues
                 ) -> tuple[IntervalMDP, np.ndarray]:
    """The HLM as an interval MDP: c reaches succ(c) with probability in [l_c, u_c].

    Rows as in :func:`verification.reachability.hlm_mdp`: one per (inner
    state, available subsystem); the failure successor gets
    [1 - u_c, 1 - l_c]; goal and failure have no rows. Also returns the
    subsystem of every row.

    Raises:
        ParameterError: A bound is outside [0, 1], or some l_c > u_c.
    """
    lo, up = ordered_bounds(hlm.subsystems, hlm.params(lower), hlm.params(upper))
    cs, cc = hlm.choice_state, hlm.choice_subsystem
    succ = np.asarray(hlm.succ, dtype=np.int64)[cc]
    rows = np.arange(cs.size)
    to_fail = succ == hlm.fail
    r = np.concatenate([rows, rows[~to_fail]])
    c = np.concatenate([succ, np.full(int((~to_fail).sum()), hlm.fail)])
    l_val = np.concatenate([np.where(to_fail, 1.0, lo[cc]), 1.0 - up[cc][~to_fail]])
    u_val = np.concatenate([np.where(to_fail, 1.0, up[cc]), 1.0 - lo[cc][~to_fail]])
    row_group = np.searchsorted(cs, np.arange(hlm.n_states + 1)).astype(np.int64)
    return interval_mdp_of(r, c, l_val, u_val, (cs.size, hlm.n_states), row_group), cc


def ordered_bounds(names: Sequence[str], lo: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lo`` and ``up`` (per subsystem, in ``names``' order), checked to satisfy lo <= up.

    Raises:
        ParameterError: Some l_c > u_c (the first is named).
    """
    bad = np.flatnonzero(lo > up)
    if bad.size:
        i = int(bad[0])
        raise ParameterError(f"lower bound of '{names[i]}' ({lo[i]}) exceeds its upper bound ({up[i]})")
    return lo, up


def interval_mdp_of(rows: np.ndarray, cols: np.ndarray, l_val: np.ndarray, u_val: np.ndarray,
                    shape: tuple[int, int], row_group: np.ndarray) -> IntervalMDP:
    """The interval MDP with bounds [l_val, u_val] at (rows, cols) (entries whose upper bound is 0
    dropped), one sparsity pattern for both matrices (lower bounds may be 0 where upper ones are
    not)."""
    keep = u_val > 0
    umat = sp.csr_matrix((u_val[keep], (rows[keep], cols[keep])), shape=shape)
    umat.sort_indices()
    order = np.lexsort((cols[keep], rows[keep]))
    lmat = sp.csr_matrix((l_val[keep][order], umat.indices.copy(), umat.indptr.copy()), shape=shape)
    return IntervalMDP(lower=lmat, upper=umat, row_group=row_group)


@dataclass(frozen=True)
class IntervalHLMResult:
    """The interval HLM solved by value iteration and by the exact graph method.

    Attributes:
        resolution: ``robust`` or ``cooperative``.
        values: Certified-bound midpoints of the interval MDP, per HLM state.
        gap: Width of the certified bounds.
        graph: The graph method at the lower (robust) or upper (cooperative)
            bounds: exact values and an optimal meta-policy.
        iterations: Value-iteration sweeps.
    """

    resolution: Resolution
    values: np.ndarray = field(repr=False)
    gap: float
    graph: ReachabilityResult = field(repr=False)
    iterations: int

    @property
    def value(self) -> float:
        """The value at the initial state (from the graph method)."""
        return self.graph.value

    @property
    def route(self) -> tuple[str, ...]:
        """Subsystems the optimal meta-policy runs from the initial state."""
        return self.graph.route


def interval_hlm_reach(hlm: HighLevelModel, lower: ParamValues, upper: ParamValues,
                       resolution: Resolution = "robust", *, tol: float = 1e-12,
                       max_iter: int = 1_000_000) -> IntervalHLMResult:
    """Robust (or cooperative) maximum reachability of the interval HLM.

    Raises:
        BackendError: Value iteration and the graph method disagree by more
            than 1e-9 (a bug, never expected).
    """
    imdp, _ = interval_hlm(hlm, lower, upper)
    target = np.zeros(hlm.n_states, dtype=bool)
    target[hlm.goal] = True
    res = max_reach_interval_mdp(imdp, target, resolution, tol=tol, max_iter=max_iter)
    graph = max_reach_graph(hlm, lower if resolution == "robust" else upper)
    diff = float(np.max(np.abs(res.values - graph.values)))
    if diff > max(1e-9, res.gap):
        raise BackendError(f"interval value iteration and the graph method disagree by {diff:.3g}")
    return IntervalHLMResult(resolution=resolution, values=res.values, gap=res.gap, graph=graph,
                             iterations=res.iterations)


def _storm_environment(stormpy: Any, precision: Fraction) -> Any:
    """Storm's robust value iteration at an absolute precision.

    Interval models support only value iteration, which is not sound (it stops
    on small changes); a "sound" environment would only add a warning saying so.
    """
    env = stormpy.environments.Environment()
    minmax = env.solver().min_max()
    minmax.method = stormpy.environments.MinMaxMethod.VALUE_ITERATION
    minmax.precision = stormpy.Rational(precision)
    minmax.relative_termination_criterion = False
    return env


def check_interval_mdp_storm(imdp: IntervalMDP, target: np.ndarray, resolution: Resolution = "robust",
                             *, precision: Fraction = STORM_PRECISION) -> np.ndarray:
    """Pmax(F target) of every state by Storm's robust value iteration.

    States without choices get a self-loop [1, 1]. Storm's interval value
    iteration stops on the change between sweeps (absolute ``precision``),
    which is not a certified error bound; on slowly converging cycles its
    error can be ten times the precision.

    Raises:
        BackendError: A transition has lower bound 0 but upper bound > 0
            (Storm needs graph preservation), or Storm fails.
        MissingDependencyError: stormpy is not installed.
    """
    stormpy = import_stormpy()
    zero = np.flatnonzero((imdp.lower.data <= 0) & (imdp.upper.data > 0))
    if zero.size:
        entry_row = np.repeat(np.arange(imdp.lower.shape[0]), np.diff(imdp.lower.indptr))
        shown = ", ".join(f"state {int(imdp.row_state[entry_row[j]])} (row {int(entry_row[j])}) -> "
                          f"{int(imdp.lower.indices[j])}" for j in zero[:3])
        raise BackendError(
            f"Storm's interval model checking needs every transition's lower bound > 0 (graph "
            f"preservation); {zero.size} transitions have lower bound 0, e.g. {shown}")
    interval = stormpy.Interval
    lo, up = imdp.lower, imdp.upper
    model = explicit_mdp(stormpy, interval, imdp.row_group, lo.indptr, lo.indices,
                         lambda k: interval(float(lo.data[k]), float(up.data[k])), interval(1.0, 1.0),
                         {"target": np.flatnonzero(target), "init": [0]})
    prop = stormpy.parse_properties('Pmax=? [ F "target" ]')[0]
    mode = (stormpy.UncertaintyResolutionMode.ROBUST if resolution == "robust"
            else stormpy.UncertaintyResolutionMode.COOPERATIVE)
    try:
        result = stormpy.model_checking(model, prop, uncertainty_resolution_mode=mode,
                                        environment=_storm_environment(stormpy, precision))
    except Exception as exc:  # stormpy raises its own C++-derived exceptions
        raise BackendError(f"Storm could not check the interval model: {exc}") from None
    return np.array(result.get_value_vector(), dtype=np.float64)


def check_interval_hlm_storm(hlm: HighLevelModel, lower: ParamValues, upper: ParamValues,
                             resolution: Resolution = "robust", *,
                             precision: Fraction = STORM_PRECISION) -> np.ndarray:
    """Storm's robust (or cooperative) maximum reachability of the interval HLM, per HLM state.

    Raises:
        BackendError: Some subsystem has lower bound 0 or upper bound 1
            (a zero-lower-bound transition, which Storm rejects), named here.
    """
    lo, up = hlm.params(lower), hlm.params(upper)
    succ = np.asarray(hlm.succ)
    bad = [hlm.subsystems[c] for c in np.unique(hlm.choice_subsystem).tolist()
           if succ[c] != hlm.fail and up[c] > 0 and (lo[c] <= 0 or up[c] >= 1)]
    if bad:
        raise BackendError(
            "Storm's interval model checking needs 0 < lower <= upper < 1 (every transition's lower "
            f"bound > 0); not so for {', '.join(bad)}")
    imdp, _ = interval_hlm(hlm, lo, up)
    target = np.zeros(hlm.n_states, dtype=bool)
    target[hlm.goal] = True
    return check_interval_mdp_storm(imdp, target, resolution, precision=precision)
