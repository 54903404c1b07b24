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

:func:`max_reach_interval_mdp` iterates that operator soundly: lower bounds
from 0 (the value is the operator's least fixed point), upper bounds from 1,
and optimistic guesses U = L + eps verified by F(U) <= U (Knaster-Tarski: a
post-fixed point bounds the least fixed point). It stops when the bounds are
``tol`` apart and raises :class:`~hlm.errors.ConvergenceError` otherwise.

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

from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp

from hlm.build import HighLevelModel, ParamValues
from hlm.errors import BackendError, ConvergenceError, ParameterError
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


def _nature_values(imdp: IntervalMDP, x: np.ndarray, resolution: Resolution) -> np.ndarray:
    """Per row: the expectation of x under nature's best response within the intervals."""
    lo, up = imdp.lower, imdp.upper
    n_rows = lo.shape[0]
    if lo.nnz == 0:
        return np.zeros(n_rows)
    v = x[lo.indices]
    key = v if resolution == "robust" else -v
    order = np.lexsort((key, imdp.entry_row))
    r, vs = imdp.entry_row[order], v[order]
    extra = (up.data - lo.data)[order]
    slack = imdp.slack
    cum = np.cumsum(extra)
    start = lo.indptr[:-1]
    before = cum - extra - np.concatenate([[0.0], cum])[start][r]
    give = np.clip(slack[r] - before, 0.0, extra)
    out: np.ndarray = np.bincount(r, weights=(lo.data[order] + give) * vs, minlength=n_rows)
    return out


def _bellman(imdp: IntervalMDP, x: np.ndarray, target: np.ndarray, resolution: Resolution
             ) -> np.ndarray:
    q = _nature_values(imdp, x, resolution)
    out = np.zeros_like(x)
    has = np.diff(imdp.row_group) > 0
    if q.size:
        starts = imdp.row_group[:-1][has]
        out[has] = np.maximum.reduceat(q, starts)
    out[target] = 1.0
    return out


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
    it = 0
    while maybe.any() and float(np.max(upper[maybe] - lower[maybe])) > tol:
        if it >= max_iter:
            raise ConvergenceError(
                f"interval value iteration did not reach tol={tol:g} in {max_iter} sweeps "
                f"(gap {float(np.max(upper - lower)):.3g})")
        it += 1
        new_lower = np.where(maybe, _bellman(imdp, lower, target, resolution), lower)
        upper = np.minimum(upper, np.where(maybe, _bellman(imdp, upper, target, resolution), upper))
        change = float(np.max(new_lower - lower))
        lower = new_lower
        if change <= tol / 4:
            for eps in (tol / 4, tol / 2):
                guess = np.minimum(np.where(maybe, np.minimum(1.0, lower + eps), lower), upper)
                if np.all(np.where(maybe, _bellman(imdp, guess, target, resolution), guess) <= guess):
                    upper = guess
                    break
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
    lo, up = hlm.params(lower), hlm.params(upper)
    bad = np.flatnonzero(lo > up)
    if bad.size:
        i = int(bad[0])
        raise ParameterError(f"lower bound of '{hlm.subsystems[i]}' ({lo[i]}) exceeds its upper "
                             f"bound ({up[i]})")
    cs, cc = hlm.choice_state, hlm.choice_subsystem
    succ = np.asarray(hlm.succ, dtype=np.int64)[cc]
    rows = np.arange(cs.size)
    to_fail = succ == hlm.fail
    r = np.concatenate([rows, rows[~to_fail]])
    c = np.concatenate([succ, np.full(int((~to_fail).sum()), hlm.fail)])
    l_val = np.concatenate([np.where(to_fail, 1.0, lo[cc]), 1.0 - up[cc][~to_fail]])
    u_val = np.concatenate([np.where(to_fail, 1.0, up[cc]), 1.0 - lo[cc][~to_fail]])
    keep = u_val > 0
    shape = (cs.size, hlm.n_states)
    # One pattern for both matrices (lower bounds may be 0 where upper ones are not).
    umat = sp.csr_matrix((u_val[keep], (r[keep], c[keep])), shape=shape)
    umat.sort_indices()
    order = np.lexsort((c[keep], r[keep]))
    lmat = sp.csr_matrix((l_val[keep][order], umat.indices.copy(), umat.indptr.copy()), shape=shape)
    row_group = np.searchsorted(cs, np.arange(hlm.n_states + 1)).astype(np.int64)
    return IntervalMDP(lower=lmat, upper=umat, row_group=row_group), cc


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
