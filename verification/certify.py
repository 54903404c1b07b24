"""Certified task bounds from rollout counts: confidence bounds, union bounds, Theorem 1.

Theorem 1 of Neary et al. (ICAPS 2022) guarantees the task only if every
subsystem c the meta-policy runs succeeds with probability at least p_c from
*every* entry state it may be started in: p_c is the infimum over entry
states. A point estimate from rollouts is neither a bound nor an infimum. This
module turns counts into a statement "P(task) >= x with confidence >= 1 - alpha":

1. **One-sided bounds** from k successes in n Bernoulli trials at level
   1 - delta (:func:`lower_bound`, :func:`upper_bound`):

   * Hoeffding (1963): P(p_hat - p >= t) <= exp(-2 n t^2), so
     L = p_hat - sqrt(ln(1/delta) / (2n)) (the paper's suggestion);
   * Clopper and Pearson (1934), exact binomial:
     L = Beta^-1(delta; k, n - k + 1) (0 if k = 0), the smallest p with
     P_p(K >= k) >= delta; U = Beta^-1(1 - delta; k + 1, n - k) (1 if k = n).
     With k = n, L = delta^(1/n). Clopper-Pearson is never looser than
     Hoeffding (it is the largest valid lower bound monotone in k).

2. **A subsystem's bound** (:func:`subsystem_bound`). Per entry state x the
   counts give L_x at level 1 - delta_c, and the subsystem's lower bound is
   min_x L_x over the states it may be started in. *No split of delta_c over
   the states is needed for the lower bound*: let x* be the (fixed, unknown)
   state with the smallest true value; min_x L_x > p(x*) implies
   L_x* > p(x*), an event of probability <= delta_c. The upper bound on the
   infimum, min_x U_x, needs the split (Bonferroni, delta_c / m over m states):
   it fails if U_x < p(x*) <= p(x) for *some* x. A subsystem may be started
   only in the initial state or in some subsystem's exit state (that is where
   the task arrives), so the states that count are its entry states among
   those; one of them without counts makes the lower bound 0. Pooled counts
   over several entry states bound the success rate *averaged over the
   sampling distribution* of entry states, not the infimum; the record says
   so, and the certificate holds only if the task enters with that
   distribution.

3. **The certificate** (:func:`certify_hlm`, :func:`certify`). The meta-policy
   is chosen *after* seeing the counts (optimal for the lower bounds), so the
   union bound must cover every subsystem the chosen policy could use, not
   only the ones it happens to use. We split alpha over the *relevant*
   subsystems: those available in an HLM state reachable from the initial one
   whose successor is the goal or reaches it (a graph property, fixed before
   the data). Every route of positive value consists of relevant subsystems,
   so on the event "L_c <= p_c for every relevant c" (probability
   >= 1 - alpha by Bonferroni, or exactly prod(1 - delta_c) by Sidak when the
   subsystems' rollouts are independent) the optimal policy for the lower
   bounds reaches the goal with probability >= V(L) by Theorem 1 (the value
   is monotone in every p_c). Subsystems without rollouts get L = 0 (no error
   possible, no share); white-box values (:mod:`verification.whitebox`) are
   exact and take no share. A meta-policy fixed *before* the data may be
   given instead; then alpha is split over its route only.

4. **Sequential certification** (:class:`SequentialTest`): decide
   "p >= spec" with few rollouts by an anytime-valid test, either a mixture
   test martingale checked after every rollout (Robbins 1970; Ville's
   inequality) or Clopper-Pearson bounds at geometrically spaced checkpoints
   with alpha split over them.

All results are frozen dataclasses; nothing here mutates the HLM.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import special, stats

from hlm.build import HighLevelModel
from hlm.errors import ParameterError
from hlm.io import format_state
from hlm.model import ModelSpec, RolloutCounts, State
from verification.reachability import ReachabilityResult, max_reach_graph

Bound = Literal["clopper-pearson", "hoeffding"]
Split = Literal["bonferroni", "sidak"]
Cover = Literal["relevant", "all"]
Scope = Literal["per-state", "pooled", "none", "exact"]
SequentialMethod = Literal["mixture", "checkpoints"]
Decision = Literal["certified", "refuted", "undecided"]

BOUNDS: tuple[Bound, ...] = ("clopper-pearson", "hoeffding")


# ---------------------------------------------------------------------------
# One-sided bounds and sample sizes
# ---------------------------------------------------------------------------


def _check_counts(successes: int, trials: int) -> None:
    if int(trials) != trials or trials < 0:
        raise ParameterError(f"trials must be an integer >= 0, found {trials}")
    if int(successes) != successes or not 0 <= successes <= trials:
        raise ParameterError(f"successes must be an integer in [0, trials={trials}], found {successes}")


def _delta(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ParameterError(f"confidence must lie strictly between 0 and 1, found {confidence}")
    return 1.0 - confidence


def _check_bound(bound: str) -> None:
    if bound not in BOUNDS:
        raise ParameterError(f"unknown bound '{bound}'; expected one of {', '.join(BOUNDS)}")


def _hoeffding_radius(trials: int, delta: float) -> float:
    return math.sqrt(math.log(1.0 / delta) / (2.0 * trials))


def lower_bound(successes: int, trials: int, confidence: float,
                bound: Bound = "clopper-pearson") -> float:
    """One-sided lower confidence bound L: P(L > p) <= 1 - confidence for every p.

    Args:
        successes: k, successful rollouts.
        trials: n, rollouts run (0 gives 0.0).
        confidence: 1 - delta, in (0, 1).
        bound: ``clopper-pearson`` (exact binomial) or ``hoeffding``.

    Raises:
        ParameterError: Counts or confidence out of range, or an unknown bound.
    """
    _check_counts(successes, trials)
    delta = _delta(confidence)
    _check_bound(bound)
    if trials == 0 or successes == 0:
        return 0.0
    if bound == "hoeffding":
        return max(0.0, successes / trials - _hoeffding_radius(trials, delta))
    return float(special.betaincinv(successes, trials - successes + 1, delta))


def upper_bound(successes: int, trials: int, confidence: float,
                bound: Bound = "clopper-pearson") -> float:
    """One-sided upper confidence bound U: P(U < p) <= 1 - confidence for every p.

    Arguments and errors as :func:`lower_bound`; 0 trials give 1.0.
    """
    _check_counts(successes, trials)
    delta = _delta(confidence)
    _check_bound(bound)
    if trials == 0 or successes == trials:
        return 1.0
    if bound == "hoeffding":
        return min(1.0, successes / trials + _hoeffding_radius(trials, delta))
    return float(special.betaincinv(successes + 1, trials - successes, 1.0 - delta))


def _cp_width(k: float, n: int, delta: float) -> float:
    """k/n - L_CP(k, n) with the Beta quantile's continuous extension in k (k >= 0 real)."""
    if k <= 0:
        return 0.0
    return k / n - float(special.betaincinv(k, n - k + 1, delta))


def _cp_worst_width(n: int, delta: float) -> float:
    """max over k = 0..n of k/n - L_CP(k, n).

    The width is unimodal in k (the tests check it exhaustively for small n),
    so an integer ternary search finds the maximum in O(log n) quantiles.
    """
    lo, hi = 0, n
    while hi - lo > 2:
        m1 = lo + (hi - lo) // 3
        m2 = hi - (hi - lo) // 3
        if _cp_width(m1, n, delta) < _cp_width(m2, n, delta):
            lo = m1 + 1
        else:
            hi = m2 - 1 if m2 - 1 >= m1 else m2
    return max(_cp_width(k, n, delta) for k in range(lo, hi + 1))


def rollouts_needed(margin: float, confidence: float, bound: Bound = "clopper-pearson", *,
                    success_rate: float | None = None) -> int:
    """The fewest rollouts whose lower bound lies within ``margin`` of the observed rate.

    Hoeffding: n = ceil(ln(1/delta) / (2 margin^2)), whatever the rate (the
    paper's sample-size rule). Clopper-Pearson: the smallest n such that
    p_hat - L_CP <= margin for *every* possible count k (worst case, near
    p_hat = 1/2), or, with ``success_rate`` r, at k = r n (the Beta quantile
    extended to real k; with r = 1 this is ceil(ln delta / ln(1 - margin))).
    The Clopper-Pearson n never exceeds Hoeffding's.

    Args:
        margin: Allowed distance between the rate and its lower bound, in (0, 1).
        confidence: 1 - delta, in (0, 1).
        bound: ``clopper-pearson`` or ``hoeffding``.
        success_rate: Planning value of the rate (Clopper-Pearson only).

    Complexity: O(log^2 n) Beta quantiles for Clopper-Pearson (bisection on
    n; the worst-case width decreases in n, which we checked for n < 3,000,
    and the tests check that n - 1 does not suffice).
    """
    delta = _delta(confidence)
    _check_bound(bound)
    if not 0.0 < margin < 1.0:
        raise ParameterError(f"margin must lie strictly between 0 and 1, found {margin}")
    if success_rate is not None and not 0.0 <= success_rate <= 1.0:
        raise ParameterError(f"success_rate must lie in [0, 1], found {success_rate}")
    n_h = max(1, math.ceil(math.log(1.0 / delta) / (2.0 * margin**2)))
    while n_h > 1 and _hoeffding_radius(n_h - 1, delta) <= margin:
        n_h -= 1
    while _hoeffding_radius(n_h, delta) > margin:
        n_h += 1
    if bound == "hoeffding":
        return n_h

    def width(n: int) -> float:
        if success_rate is None:
            return _cp_worst_width(n, delta)
        return _cp_width(success_rate * n, n, delta)

    lo, hi = 1, n_h  # width(n_h) <= margin: Clopper-Pearson is tighter than Hoeffding
    while lo < hi:
        mid = (lo + hi) // 2
        if width(mid) <= margin:
            hi = mid
        else:
            lo = mid + 1
    return lo


def consecutive_successes_needed(successes: int, trials: int, spec: float, confidence_share: float,
                                 bound: Bound = "clopper-pearson", *, cap: float | None = None,
                                 max_rollouts: int | None = None, anytime: bool = False) -> int | None:
    """How many more consecutive successful rollouts lift the lower bound to ``spec``.

    The smallest m >= 0 with L(successes + m, trials + m) >= spec at level
    ``confidence_share``. Hoeffding has a closed form: with f failures and
    c = sqrt(ln(1/delta) / 2), the bound reaches s once
    sqrt(N) >= (c + sqrt(c^2 + 4 (1 - s) f)) / (2 (1 - s)); Clopper-Pearson
    is found by doubling and bisection (its bound grows with m).

    Caveat: m is a planning figure. Deciding to run more rollouts *because*
    the first ones fell short and then evaluating the fixed-n bound on all of
    them is a data-dependent sample size; for Clopper-Pearson at delta = 0.01
    after 30 or 300 rollouts at p = spec in {0.8, 0.9, 0.95, 0.99}, that
    two-stage procedure errs with probability 1.0% to 1.6%, not <= 1%. With
    ``anytime=True`` the count is instead the one after which the mixture
    e-value of :class:`SequentialTest` (on all rollouts, old and new)
    reaches 1 / delta; that certificate is valid whatever made you continue
    (Ville's inequality), at the price of more rollouts (for 291 of 300 at
    spec 0.95, delta 0.01: 159 instead of 71).

    Args:
        successes: Successes so far.
        trials: Rollouts so far.
        spec: The success probability to certify.
        confidence_share: This subsystem's confidence level (1 - its alpha
            share; :attr:`SubsystemBound.confidence`).
        bound: ``clopper-pearson`` or ``hoeffding``.
        cap: An upper cap on the success probability (training budget spent);
            a cap below ``spec`` makes certification impossible.
        max_rollouts: Give up (None) if more rollouts than this are needed.
        anytime: Count for the anytime-valid mixture test instead of the
            fixed-n ``bound`` (which is then ignored).

    Returns:
        m, or None if no number of successes (within ``max_rollouts``) suffices:
        spec >= 1, cap < spec, or m > max_rollouts.
    """
    _check_counts(successes, trials)
    delta = _delta(confidence_share)
    _check_bound(bound)
    if spec <= 0.0:
        return 0
    if spec >= 1.0 or (cap is not None and cap < spec):
        return None
    f = trials - successes
    if anytime:
        budget = trials + (max_rollouts if max_rollouts is not None else 10**12)
        test = SequentialTest(spec, delta, max_rollouts=budget)
        n_cert = int(test.certify_trials(np.array([f]))[0])
        return None if n_cert > budget else max(0, n_cert - trials)

    def clears(m: int) -> bool:
        return lower_bound(successes + m, trials + m, confidence_share, bound) >= spec

    if bound == "hoeffding":
        c = math.sqrt(math.log(1.0 / delta) / 2.0)
        root = (c + math.sqrt(c * c + 4.0 * (1.0 - spec) * f)) / (2.0 * (1.0 - spec))
        m = max(0, math.ceil(root * root) - trials)
        while m > 0 and clears(m - 1):  # floating-point guard on the closed form
            m -= 1
        while not clears(m):
            m += 1
    else:
        hi = 1
        while not clears(hi):
            hi *= 2
            if max_rollouts is not None and hi > 2 * max_rollouts + 2:
                return None
        lo = 0
        while lo < hi:
            mid = (lo + hi) // 2
            if clears(mid):
                hi = mid
            else:
                lo = mid + 1
        m = lo
    if max_rollouts is not None and m > max_rollouts:
        return None
    return m


# ---------------------------------------------------------------------------
# A subsystem's bound
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StateBound:
    """Bounds from the rollouts started in one entry state (or pooled, state None).

    Attributes:
        state: The entry state, or None for pooled counts.
        successes: Successful rollouts.
        trials: Rollouts.
        lower: Lower bound at the subsystem's level 1 - alpha.
        upper: Upper bound at level 1 - alpha / m (m states counted).
        counted: Whether the state is one the task may start the subsystem
            in (counts from other entry states are reported, not used).
    """

    state: State | None
    successes: int
    trials: int
    lower: float
    upper: float
    counted: bool = True


@dataclass(frozen=True)
class SubsystemBound:
    """Confidence bounds on one subsystem's success probability (infimum over entry states).

    Attributes:
        name: The subsystem.
        index: Its index in the HLM's subsystem order.
        lower: Lower confidence bound at level 1 - alpha.
        upper: Upper confidence bound at level 1 - alpha (for per-state
            counts: on the infimum, alpha split over the states).
        successes: Successes, all states together.
        trials: Rollouts, all states together.
        scope: ``per-state`` (a bound on the infimum), ``pooled`` (on the
            average over the sampling distribution), ``none`` (no rollouts:
            lower 0, upper 1) or ``exact`` (a white-box value).
        alpha: The share of alpha this bound got (0 when none was needed).
        bound: ``clopper-pearson`` or ``hoeffding``.
        states: Per-state bounds (one record with state None when pooled).
        worst_state: The state attaining ``lower`` (None when pooled or none).
        missing: States the task may start the subsystem in that have no
            counts (each forces ``lower`` to 0).
        note: Plain words on what the bound means, "" when nothing to add.
    """

    name: str
    index: int
    lower: float
    upper: float
    successes: int
    trials: int
    scope: Scope
    alpha: float
    bound: Bound
    states: tuple[StateBound, ...] = ()
    worst_state: State | None = None
    missing: tuple[State, ...] = ()
    note: str = ""

    @property
    def confidence(self) -> float:
        """1 - alpha: the level of ``lower`` (pass it to :func:`consecutive_successes_needed`)."""
        return 1.0 - self.alpha

    @property
    def estimate(self) -> float | None:
        """The pooled success rate (None without rollouts)."""
        return self.successes / self.trials if self.trials else None


def _split_note(states: Sequence[State]) -> str:
    shown = ", ".join(format_state(x) for x in states[:3])
    return shown + (f" and {len(states) - 3} more" if len(states) > 3 else "")


def subsystem_bound(name: str, rollouts: Sequence[RolloutCounts], alpha: float,
                    bound: Bound = "clopper-pearson", *, entry_states: Iterable[State] = (),
                    start_states: Iterable[State] | None = None, index: int = 0) -> SubsystemBound:
    """Bounds on a subsystem's success probability from its rollout counts.

    Per-state counts: ``lower`` = min over the counted states of L_x at level
    1 - alpha (no split over states is needed; see the module docstring),
    ``upper`` = min of U_x at level 1 - alpha / m. Pooled counts (or
    no counts) are handled as described in :class:`SubsystemBound`; pooled
    counts of a subsystem with a single entry state are per-state counts.

    Args:
        name: The subsystem's name.
        rollouts: Its counts: pooled (state None) or per entry state.
        alpha: Error probability allotted to this subsystem, in (0, 1).
        bound: ``clopper-pearson`` or ``hoeffding``.
        entry_states: The subsystem's entry set.
        start_states: The entry states the task may start it in (default:
            the whole entry set); each needs per-state counts.
        index: The subsystem's index, recorded in the result.

    Raises:
        ParameterError: Pooled and per-state counts mixed, counts out of
            range, or alpha outside (0, 1).
    """
    confidence = 1.0 - alpha
    _delta(confidence)
    _check_bound(bound)
    entry = tuple(dict.fromkeys(entry_states))
    starts = entry if start_states is None else tuple(dict.fromkeys(start_states))
    pooled = [r for r in rollouts if r.state is None]
    if pooled and len(pooled) != len(rollouts):
        raise ParameterError(f"'{name}': rollout counts mix pooled and per-state records")
    k = sum(r.successes for r in rollouts)
    n = sum(r.trials for r in rollouts)
    if n == 0:
        return SubsystemBound(name, index, 0.0, 1.0, k, n, "none", 0.0, bound,
                              note="no rollouts: lower bound 0")
    if pooled and len(entry) != 1:
        lo = lower_bound(k, n, confidence, bound)
        up = upper_bound(k, n, confidence, bound)
        note = (f"pooled counts over {len(entry) or 'several'} entry states: the bound is on the "
                "success rate averaged over the distribution the rollouts' entry states were "
                "sampled from, not on the infimum over entry states that Theorem 1 needs; it "
                "certifies the task only if the task enters with that distribution")
        return SubsystemBound(name, index, lo, up, k, n, "pooled", alpha, bound,
                              states=(StateBound(None, k, n, lo, up),), note=note)
    if pooled:
        counts = {entry[0]: (k, n)}
    else:
        counts = {r.state: (r.successes, r.trials) for r in rollouts if r.state is not None}
    start_set = set(starts)
    counted = [x for x in counts if x in start_set] if start_set else list(counts)
    m = max(1, len(counted))
    records: list[StateBound] = []
    for x, (kx, nx) in counts.items():
        records.append(StateBound(x, kx, nx, lower_bound(kx, nx, confidence, bound),
                                  upper_bound(kx, nx, 1.0 - alpha / m, bound),
                                  counted=x in counted))
    used = [r for r in records if r.counted]
    missing = tuple(x for x in starts if x not in counts)
    notes: list[str] = []
    if used:
        worst = min(used, key=lambda r: r.lower)
        lo, worst_state = worst.lower, worst.state
        up = min(r.upper for r in used)
    else:
        lo, worst_state, up = 0.0, None, 1.0
    if missing:
        lo, worst_state = 0.0, None
        notes.append(f"no rollouts from entry state(s) {_split_note(missing)}: lower bound 0")
    ignored = [r.state for r in records if not r.counted and r.state is not None]
    if ignored:
        notes.append(f"counts from {_split_note(ignored)} not used: the task never starts "
                     f"'{name}' there")
    return SubsystemBound(name, index, lo, up, k, n, "per-state", alpha, bound,
                          states=tuple(records), worst_state=worst_state, missing=missing,
                          note="; ".join(notes))


def start_states(spec: ModelSpec) -> frozenset[State]:
    """States where the task may start a subsystem: the initial state and every exit state."""
    out: set[State] = {spec.initial}
    for sub in spec.subsystems:
        out |= spec.conditions[sub.exit].state_set
    return frozenset(out)


# ---------------------------------------------------------------------------
# The certificate
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Certificate:
    """The statement "P(task) >= value with confidence >= confidence" (Theorem 1 at the lower bounds).

    Attributes:
        value: Certified lower bound on the probability that ``policy``
            reaches the target from the initial state.
        confidence: 1 - alpha.
        alpha: The total error probability.
        bound: ``clopper-pearson`` or ``hoeffding``.
        split: How alpha was split: ``bonferroni`` (alpha / m each, valid
            under any dependence) or ``sidak`` (1 - (1 - alpha)^(1/m), valid
            when the subsystems' rollouts are independent).
        covered: Subsystems alpha was split over (each got ``alpha_share``).
        candidates: Subsystems the split would cover if all had rollouts (the
            relevant ones, the fixed policy's route, or all); ``covered`` is
            those among them with rollouts and without an exact value.
        alpha_share: The error probability of each covered subsystem's bound.
        subsystems: Every subsystem's bounds, in HLM order.
        policy: Meta-policy (subsystem index per HLM state, or None): optimal
            for the lower bounds, or the fixed policy given.
        route: Subsystems the policy runs from the initial state.
        fixed_policy: Whether the policy was fixed before the data.
        notes: What the certificate assumes, in plain words.
        reachability: The HLM solved at the lower bounds (None for a fixed policy).
        hlm: The HLM certified.
    """

    value: float
    confidence: float
    alpha: float
    bound: Bound
    split: Split
    covered: tuple[str, ...]
    alpha_share: float
    candidates: tuple[str, ...]
    subsystems: tuple[SubsystemBound, ...]
    policy: tuple[int | None, ...]
    route: tuple[str, ...]
    fixed_policy: bool = False
    notes: tuple[str, ...] = ()
    reachability: ReachabilityResult | None = field(default=None, repr=False, compare=False)
    hlm: HighLevelModel | None = field(default=None, repr=False, compare=False)

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds in subsystem order."""
        return np.array([b.lower for b in self.subsystems])

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds in subsystem order."""
        return np.array([b.upper for b in self.subsystems])

    def holds(self, threshold: float) -> bool:
        """Whether the certified bound meets ``threshold``."""
        return self.value >= threshold

    def bound_of(self, name: str) -> SubsystemBound:
        """The bounds of the subsystem called ``name`` (KeyError if none)."""
        for b in self.subsystems:
            if b.name == name:
                return b
        raise KeyError(name)

    @property
    def statement(self) -> str:
        """The certificate in words: ``P(task) >= 0.9123 with confidence >= 0.99``."""
        return f"P(task) >= {self.value:.6g} with confidence >= {self.confidence:.6g}"


def relevant_subsystems(hlm: HighLevelModel) -> tuple[int, ...]:
    """Subsystems that can lie on a route of positive value, from the HLM's graph alone.

    c is relevant if it is available in an HLM state reachable from the
    initial one and succ(c) is the goal or reaches it. Any route from the
    initial state to the goal uses only relevant subsystems, whatever the
    success probabilities. Complexity: O(S + C).
    """
    n = hlm.n_states
    fwd: list[list[int]] = [[] for _ in range(n)]
    rev: list[list[int]] = [[] for _ in range(n)]
    for s, c in zip(hlm.choice_state.tolist(), hlm.choice_subsystem.tolist(), strict=True):
        t = hlm.succ[c]
        if t != hlm.fail:
            fwd[s].append(t)
            rev[t].append(s)

    def closure(start: int, adj: list[list[int]]) -> set[int]:
        seen, stack = {start}, [start]
        while stack:
            for t in adj[stack.pop()]:
                if t not in seen:
                    seen.add(t)
                    stack.append(t)
        return seen

    reach = closure(hlm.initial, fwd)
    coreach = closure(hlm.goal, rev)
    out = {c for s, c in zip(hlm.choice_state.tolist(), hlm.choice_subsystem.tolist(), strict=True)
           if s in reach and hlm.succ[c] in coreach and hlm.succ[c] != hlm.fail}
    return tuple(sorted(out))


def _share(alpha: float, m: int, split: Split) -> float:
    if m == 0:
        return 0.0
    if split == "bonferroni":
        return alpha / m
    if split == "sidak":
        return float(-math.expm1(math.log1p(-alpha) / m))
    raise ParameterError(f"unknown split '{split}'; expected bonferroni or sidak")


def _policy_value(hlm: HighLevelModel, policy: Sequence[int | None], p: np.ndarray) -> float:
    """Probability that a deterministic meta-policy reaches the goal (product along its route)."""
    route = hlm.route(policy)
    s = hlm.initial
    value = 1.0
    for c in route:
        value *= float(p[c])
        s = hlm.succ[c]
    return value if s == hlm.goal else 0.0


def certify(hlm: HighLevelModel, rollouts: Mapping[str, Sequence[RolloutCounts]], confidence: float,
            bound: Bound = "clopper-pearson", *, split: Split = "bonferroni",
            cover: Cover = "relevant", policy: Sequence[int | None] | None = None,
            exact: Mapping[str, float] | None = None) -> Certificate:
    """Certified lower bound on P(task) from rollout counts (Theorem 1 at the lower bounds).

    Args:
        hlm: The HLM.
        rollouts: Counts per subsystem name; a subsystem left out (or with
            none) gets lower bound 0.
        confidence: 1 - alpha, the certificate's confidence.
        bound: ``clopper-pearson`` (default) or ``hoeffding``.
        split: ``bonferroni`` (default) or ``sidak`` (needs independent
            rollouts across subsystems).
        cover: ``relevant`` (default): split alpha over the subsystems that
            can lie on a route to the goal (see :func:`relevant_subsystems`);
            ``all``: over every subsystem with rollouts.
        policy: A meta-policy fixed *before* the counts were seen (a
            subsystem index per HLM state); alpha is then split over its
            route only and the value is that policy's. Default: the optimal
            policy for the lower bounds, chosen after seeing them.
        exact: Exact success probabilities (infimum over entry states) of
            white-box subsystems; they need no share of alpha.

    Returns:
        The certificate: with probability >= ``confidence`` over the
        rollouts, the policy reaches the target with probability >= value.

    Raises:
        ParameterError: Unknown subsystem names, counts out of range, or
            confidence outside (0, 1).
    """
    alpha = _delta(confidence)
    _check_bound(bound)
    known = set(hlm.subsystems)
    for name in [*rollouts, *(exact or {})]:
        if name not in known:
            raise ParameterError(f"unknown subsystem '{name}'")
    exact = dict(exact or {})
    hlm.params({n: exact.get(n, 0.0) for n in hlm.subsystems})  # validates exact values
    has_counts = {n for n, rs in rollouts.items() if sum(r.trials for r in rs) > 0}
    if policy is not None:
        if len(policy) != hlm.n_states:
            raise ParameterError(f"the policy needs one entry per HLM state ({hlm.n_states}), "
                                 f"found {len(policy)}")
        candidates = tuple(dict.fromkeys(hlm.route(policy)))
    elif cover == "relevant":
        candidates = relevant_subsystems(hlm)
    elif cover == "all":
        candidates = tuple(range(len(hlm.subsystems)))
    else:
        raise ParameterError(f"unknown cover '{cover}'; expected relevant or all")
    covered = tuple(hlm.subsystems[c] for c in candidates
                    if hlm.subsystems[c] in has_counts and hlm.subsystems[c] not in exact)
    share = _share(alpha, len(covered), split)
    spec = hlm.spec
    starts = start_states(spec)
    bounds: list[SubsystemBound] = []
    for i, sub in enumerate(spec.subsystems):
        if sub.name in exact:
            v = float(exact[sub.name])
            bounds.append(SubsystemBound(sub.name, i, v, v, 0, 0, "exact", 0.0, bound,
                                         note="exact white-box value"))
            continue
        rs = tuple(rollouts.get(sub.name, ()))
        if sub.name not in covered:
            n = sum(r.trials for r in rs)
            if n == 0:
                why = "no rollouts: lower bound 0"
            elif policy is not None:
                why = "not on the fixed policy's route, so not in the union bound: lower bound 0"
            else:
                why = "cannot lie on a route to the goal, so not in the union bound: lower bound 0"
            bounds.append(SubsystemBound(sub.name, i, 0.0, 1.0, sum(r.successes for r in rs), n,
                                         "none", 0.0, bound, note=why))
            continue
        ordered = list(dict.fromkeys(x for c in sub.entry for x in spec.conditions[c].states))
        bounds.append(subsystem_bound(sub.name, rs, share, bound, entry_states=ordered,
                                      start_states=[x for x in ordered if x in starts], index=i))
    lower = np.array([b.lower for b in bounds])
    result = max_reach_graph(hlm, lower) if policy is None else None
    if result is not None:
        value, pol = result.value, result.policy
    else:
        value, pol = _policy_value(hlm, policy or (), lower), tuple(policy or ())
    route = tuple(hlm.subsystems[c] for c in hlm.route(pol))
    notes = [f"{b.name}: {b.note}" for b in bounds if b.name in route and b.note]
    if any(b.scope == "pooled" for b in bounds if b.name in route):
        notes.append("pooled counts on the route: the value bounds P(task) only if the task "
                     "enters those subsystems with the distribution their rollouts were sampled from")
    if split == "sidak" and covered:
        notes.append("Sidak split: assumes the subsystems' rollouts are independent")
    return Certificate(value=value, confidence=confidence, alpha=alpha, bound=bound, split=split,
                       covered=covered, alpha_share=share,
                       candidates=tuple(hlm.subsystems[c] for c in candidates
                                        if hlm.subsystems[c] not in exact),
                       subsystems=tuple(bounds),
                       policy=tuple(pol), route=route, fixed_policy=policy is not None,
                       notes=tuple(notes), reachability=result, hlm=hlm)


def certify_hlm(hlm: HighLevelModel, confidence: float, bound: Bound = "clopper-pearson", *,
                split: Split = "bonferroni", cover: Cover = "relevant",
                policy: Sequence[int | None] | None = None) -> Certificate:
    """:func:`certify` with the model file's rollout counts (``hlm.spec.subsystems[i].rollouts``).

    Point estimates (``success_prob``) are not used: a subsystem without
    rollouts gets lower bound 0, and its record says so.
    """
    counts = {s.name: s.rollouts for s in hlm.spec.subsystems}
    return certify(hlm, counts, confidence, bound, split=split, cover=cover, policy=policy)


def look_confidence(confidence: float, look: int) -> float:
    """Confidence of the ``look``-th of any number of certificates that share one error budget.

    A procedure that certifies again and again (after every training
    iteration) and stops at the first certificate that holds makes a false
    claim if *any* of its certificates is false. Giving look k the error
    alpha / (k (k + 1)) spends at most alpha over all looks, however many
    there are (the sum telescopes to alpha (1 - 1/(K + 1)) after K), so the
    certificate it stops on holds with confidence >= ``confidence``,
    whatever the stopping rule, provided each look's counts are fresh
    rollouts of policies fixed before they were drawn.

    Args:
        confidence: 1 - alpha, for the whole sequence of looks.
        look: 1 for the first look, 2 for the second, ...

    Raises:
        ParameterError: confidence outside (0, 1), or look < 1.
    """
    alpha = _delta(confidence)
    if isinstance(look, bool) or not isinstance(look, int) or look < 1:
        raise ParameterError(f"look must be an integer >= 1, found {look!r}")
    return 1.0 - alpha / (look * (look + 1))


def successes_needed(cert: Certificate, name: str, spec: float, *, cap: float | None = None,
                     max_rollouts: int | None = None, anytime: bool = False
                     ) -> tuple[tuple[State | None, int | None], ...]:
    """Consecutive successes each entry state of ``name`` needs for its lower bound to reach ``spec``.

    Per-state bounds need every start state to clear the spec, so the answer
    is per state (the worst one decides); a state without counts starts from
    0 of 0. Pooled counts give one figure (state None). The confidence is
    the share every subsystem gets once all of ``cert.candidates`` have
    rollouts (alpha / len(candidates) for Bonferroni), so that the figures
    for different subsystems hold together. See
    :func:`consecutive_successes_needed` for the caveat on data-dependent
    continuation and the ``anytime`` option.

    Returns:
        (state, m or None) pairs; for an exact (white-box) value, (None, 0)
        if it meets the spec and (None, None) otherwise.

    Raises:
        KeyError: No subsystem is called ``name``.
    """
    b = cert.bound_of(name)
    if b.scope == "exact":
        return ((None, 0 if b.lower >= spec else None),)
    level = 1.0 - _share(cert.alpha, max(1, len(cert.candidates)), cert.split)

    def need(k: int, n: int) -> int | None:
        return consecutive_successes_needed(k, n, spec, level, cert.bound, cap=cap,
                                            max_rollouts=max_rollouts, anytime=anytime)

    if b.scope == "pooled":
        return ((None, need(b.successes, b.trials)),)
    counted = [(r.state, need(r.successes, r.trials)) for r in b.states if r.counted]
    missing: list[State | None] = list(b.missing)
    if b.scope == "none" and cert.hlm is not None:
        spec_ = cert.hlm.spec
        sub = spec_.subsystem(name)
        starts = start_states(spec_)
        entry = [x for c in sub.entry for x in spec_.conditions[c].states]
        missing = list(dict.fromkeys(x for x in entry if x in starts)) or [None]
    return tuple(counted) + tuple((x, need(0, 0)) for x in missing)


# ---------------------------------------------------------------------------
# Sequential certification
# ---------------------------------------------------------------------------

_CODES: dict[int, Decision] = {1: "certified", -1: "refuted", 0: "undecided"}


@dataclass(frozen=True)
class SequentialResult:
    """The outcome of one sequential certification.

    Attributes:
        decision: ``certified`` (p >= spec), ``refuted`` (p < spec) or
            ``undecided`` (``max_rollouts`` spent).
        rollouts: Rollouts run.
        successes: Successful rollouts among them.
        spec: The specification tested.
        alpha: The test's error probability.
    """

    decision: Decision
    rollouts: int
    successes: int
    spec: float
    alpha: float


@dataclass(frozen=True)
class SequentialSimulation:
    """Many simulated runs of a sequential test at a known success probability.

    Attributes:
        p: The true success probability.
        rollouts: Rollouts each run used.
        decisions: Per run: 1 certified, -1 refuted, 0 undecided.
        spec: The specification tested.
    """

    p: float
    rollouts: np.ndarray = field(repr=False)
    decisions: np.ndarray = field(repr=False)
    spec: float

    @property
    def mean_rollouts(self) -> float:
        """Mean rollouts per run."""
        return float(np.mean(self.rollouts))

    def rate(self, decision: Decision) -> float:
        """Fraction of runs that ended with ``decision``."""
        code = {v: k for k, v in _CODES.items()}[decision]
        return float(np.mean(self.decisions == code))

    @property
    def error_rate(self) -> float:
        """Fraction of wrong decisions: certified although p < spec, or refuted although p >= spec."""
        return self.rate("certified") if self.p < self.spec else self.rate("refuted")


@dataclass(frozen=True)
class SequentialTest:
    """An anytime-valid test of "p >= spec" that stops as soon as the data decide.

    ``mixture`` (default) is checked after every rollout. With k successes
    and f failures it computes two e-values (likelihood ratios against the
    boundary, mixed over a uniform prior on each alternative):

        E+ = (1 / (1 - s)) int_s^1 (q/s)^k ((1-q)/(1-s))^f dq
        E- = (1 / s)       int_0^s (q/s)^k ((1-q)/(1-s))^f dq,

    and certifies when E+ >= 1/alpha, refutes when E- >= 1/alpha. Under any
    p < s each factor of E+ has mean p q/s + (1-p)(1-q)/(1-s) <= 1, so E+ is a
    nonnegative supermartingale with E+_0 = 1 and, by Ville's inequality,
    P(E+ ever >= 1/alpha) <= alpha: a false certification has probability
    <= alpha whenever the test stops (Robbins 1970; Ramdas et al. 2023).
    Symmetrically for a false refutation under p >= s.

    ``checkpoints`` computes Clopper-Pearson bounds at n_j = ceil(first
    growth^j) up to ``max_rollouts`` (the last checkpoint), each at level
    1 - alpha/J for J checkpoints, and stops when the lower bound clears the
    spec or the upper bound falls below it; a union bound over the
    checkpoints gives the same guarantee.

    Attributes:
        spec: The specification s, in (0, 1).
        alpha: Error probability, in (0, 1).
        method: ``mixture`` or ``checkpoints``.
        max_rollouts: Budget; the test is undecided when it is spent.
        first_checkpoint: n_0 (checkpoints only).
        growth: Ratio between checkpoints, > 1 (checkpoints only).
        checkpoints: The checkpoints (empty for mixture).
        checkpoint_alpha: alpha / J (checkpoints only, else alpha).
    """

    spec: float
    alpha: float
    method: SequentialMethod = "mixture"
    max_rollouts: int = 1_000_000
    first_checkpoint: int = 10
    growth: float = 1.2
    checkpoints: tuple[int, ...] = field(init=False, repr=False)
    checkpoint_alpha: float = field(init=False)

    def __post_init__(self) -> None:
        if not 0.0 < self.spec < 1.0:
            raise ParameterError(f"spec must lie strictly between 0 and 1, found {self.spec}")
        _delta(1.0 - self.alpha)
        if self.method not in ("mixture", "checkpoints"):
            raise ParameterError(f"unknown method '{self.method}'; expected mixture or checkpoints")
        if self.max_rollouts < 1 or self.first_checkpoint < 1 or not self.growth > 1.0:
            raise ParameterError("max_rollouts and first_checkpoint must be >= 1 and growth > 1, found "
                                 f"{self.max_rollouts}, {self.first_checkpoint}, {self.growth}")
        points: list[int] = []
        if self.method == "checkpoints":
            j = 0
            while True:
                n = math.ceil(self.first_checkpoint * self.growth**j)
                if n >= self.max_rollouts:
                    break
                if not points or n > points[-1]:
                    points.append(n)
                j += 1
            points.append(self.max_rollouts)
        object.__setattr__(self, "checkpoints", tuple(points))
        object.__setattr__(self, "checkpoint_alpha",
                           self.alpha / len(points) if points else self.alpha)

    # -- the mixture e-values ------------------------------------------------

    def log_evidence(self, successes: np.ndarray | int, failures: np.ndarray | int
                     ) -> tuple[np.ndarray, np.ndarray]:
        """(log E+, log E-) for k successes and f failures (mixture method; vectorised)."""
        k = np.asarray(successes, dtype=np.float64)
        f = np.asarray(failures, dtype=np.float64)
        s = self.spec
        base = special.betaln(k + 1, f + 1) - k * math.log(s) - f * math.log1p(-s)
        plus = base + stats.beta.logsf(s, k + 1, f + 1) - math.log1p(-s)
        minus = base + stats.beta.logcdf(s, k + 1, f + 1) - math.log(s)
        return np.asarray(plus), np.asarray(minus)

    def _bisect(self, ok: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray
                ) -> np.ndarray:
        """Smallest x in [lo, hi] with ok(x), for ok monotone (False ... True); hi + 1 if none."""
        lo, hi = lo.astype(np.int64), hi.astype(np.int64)
        none = ~ok(hi)
        while np.any(lo < hi):
            mid = (lo + hi) // 2
            good = ok(mid)
            hi = np.where(good, mid, hi)
            lo = np.where(good, lo, mid + 1)
        return np.where(none, hi + 1, lo)

    def certify_trials(self, failures: np.ndarray) -> np.ndarray:
        """Mixture: the fewest trials at which f failures certify (> max_rollouts if none).

        E+ grows with every success, so with f failures the test certifies
        from k_min(f) successes on; this returns k_min(f) + f.
        """
        f = np.asarray(failures, dtype=np.int64)
        thr = math.log(1.0 / self.alpha)
        top = np.maximum(self.max_rollouts - f, 0)
        k = self._bisect(lambda k: self.log_evidence(k, f)[0] >= thr, np.zeros_like(f), top)
        return np.asarray(k + f)

    def refute_trials(self, failures: np.ndarray) -> np.ndarray:
        """Mixture: the most trials at which the f-th failure refutes (-1 if none).

        E- falls with every success, so the test can refute only at a failure,
        and the f-th failure refutes iff the successes before it are at most
        k_max(f); this returns k_max(f) + f.
        """
        f = np.asarray(failures, dtype=np.int64)
        thr = math.log(1.0 / self.alpha)
        top = np.maximum(self.max_rollouts - f, 0)
        first_bad = self._bisect(lambda k: self.log_evidence(k, f)[1] < thr, np.zeros_like(f), top)
        return np.where(f >= 1, first_bad - 1 + f, -1)

    # -- the checkpoint bounds -----------------------------------------------

    def checkpoint_thresholds(self) -> tuple[np.ndarray, np.ndarray]:
        """Checkpoints: per checkpoint n_j, the fewest successes that certify (n_j + 1 if
        none) and the most that refute (-1 if none)."""
        n = np.asarray(self.checkpoints, dtype=np.int64)
        d, s = self.checkpoint_alpha, self.spec

        def lower_ok(k: np.ndarray) -> np.ndarray:
            kk = np.maximum(k, 1)
            return np.asarray((k >= 1) & (special.betaincinv(kk, n - kk + 1, d) >= s))

        def upper_ok(k: np.ndarray) -> np.ndarray:  # U(k) >= s: not refuted
            kk = np.minimum(k, n - 1)
            return np.asarray((k >= n) | (special.betaincinv(kk + 1, n - kk, 1.0 - d) >= s))

        zero = np.zeros_like(n)
        cert = self._bisect(lower_ok, zero, n)
        refute = self._bisect(upper_ok, zero, n) - 1
        return cert, refute

    # -- deciding --------------------------------------------------------------

    def decide(self, successes: int, trials: int) -> Decision | Literal["continue"]:
        """The test's verdict after ``trials`` rollouts with ``successes`` successes."""
        _check_counts(successes, trials)
        if self.method == "mixture":
            if trials:
                plus, minus = self.log_evidence(successes, trials - successes)
                thr = math.log(1.0 / self.alpha)
                if float(plus) >= thr:
                    return "certified"
                if float(minus) >= thr:
                    return "refuted"
        elif trials in self.checkpoints:
            level = 1.0 - self.checkpoint_alpha
            if lower_bound(successes, trials, level) >= self.spec:
                return "certified"
            if upper_bound(successes, trials, level) < self.spec:
                return "refuted"
        return "undecided" if trials >= self.max_rollouts else "continue"

    def run(self, sample: Callable[[], bool] | Iterable[bool]) -> SequentialResult:
        """Run rollouts (``sample()`` True on success, or an iterable) until the test decides.

        Raises:
            ParameterError: The iterable ran out before the test decided.
        """
        draw = iter(sample) if not callable(sample) else None
        k = n = 0
        while True:
            if draw is None:
                ok = bool(sample())  # type: ignore[operator]
            else:
                try:
                    ok = bool(next(draw))
                except StopIteration:
                    raise ParameterError(
                        f"the rollouts ran out after {n} before the test decided") from None
            n += 1
            k += ok
            verdict = self.decide(k, n)
            if verdict != "continue":
                return SequentialResult(verdict, n, k, self.spec, self.alpha)

    # -- simulation ------------------------------------------------------------

    def simulate(self, p: float, runs: int, rng: np.random.Generator, *, block: int = 256
                 ) -> SequentialSimulation:
        """Exact simulation of ``runs`` independent runs at success probability ``p``.

        Checkpoints: binomial increments between checkpoints. Mixture: only
        the failure times matter (E+ rises with successes, E- only jumps at
        failures), so a run with failures at t_1 < t_2 < ... certifies at the
        first max(t_f, certify_trials(f)) before t_{f+1} and refutes at the
        first t_f <= refute_trials(f). Cost: O(runs x failures) instead of
        O(runs x rollouts).
        """
        if not 0.0 <= p <= 1.0:
            raise ParameterError(f"p must lie in [0, 1], found {p}")
        if self.method == "checkpoints":
            return self._simulate_checkpoints(p, runs, rng)
        cap = self.max_rollouts
        never = cap + 1
        stop = np.full(runs, cap, dtype=np.int64)
        code = np.zeros(runs, dtype=np.int64)
        t_prev = np.zeros(runs, dtype=np.int64)  # trial of the f0-th failure (0 for f0 = 0)
        live = np.arange(runs)
        f0 = 0
        while live.size:
            fs = np.arange(f0, f0 + block, dtype=np.int64)
            n_cert = self.certify_trials(fs)
            n_ref = self.refute_trials(fs)
            if p < 1.0:
                gaps = rng.geometric(1.0 - p, size=(live.size, block)).astype(np.int64)
                t_next = np.minimum(t_prev[live, None] + np.cumsum(gaps, axis=1), never)
            else:
                t_next = np.full((live.size, block), never, dtype=np.int64)
            t_cur = np.concatenate([t_prev[live, None], t_next[:, :-1]], axis=1)
            cert_at = np.maximum(t_cur, n_cert[None, :])
            cert = (cert_at < t_next) & (cert_at <= cap)
            refute = (t_cur <= n_ref[None, :]) & (t_cur <= cap) & ~(cert & (cert_at == t_cur))
            event = cert | refute
            any_event = event.any(axis=1)
            first = event.argmax(axis=1)
            rows = np.arange(live.size)
            is_ref = refute[rows, first] & any_event
            when = np.where(is_ref, t_cur[rows, first], cert_at[rows, first])
            done = any_event
            stop[live[done]] = when[done]
            code[live[done]] = np.where(is_ref[done], -1, 1)
            t_prev[live] = t_next[:, -1]
            out = ~done & (t_next[:, -1] > cap)
            live = live[~done & ~out]
            f0 += block
        return SequentialSimulation(p=p, rollouts=stop, decisions=code, spec=self.spec)

    def _simulate_checkpoints(self, p: float, runs: int, rng: np.random.Generator
                              ) -> SequentialSimulation:
        n = np.asarray(self.checkpoints, dtype=np.int64)
        cert_k, ref_k = self.checkpoint_thresholds()
        steps = np.diff(np.concatenate([[0], n]))
        k = np.cumsum(rng.binomial(steps[None, :], p, size=(runs, n.size)), axis=1)
        cert = k >= cert_k[None, :]
        refute = (k <= ref_k[None, :]) & ~cert
        event = cert | refute
        any_event = event.any(axis=1)
        first = event.argmax(axis=1)
        rows = np.arange(runs)
        stop = np.where(any_event, n[first], self.max_rollouts)
        code = np.where(any_event, np.where(cert[rows, first], 1, -1), 0)
        return SequentialSimulation(p=p, rollouts=stop.astype(np.int64), decisions=code, spec=self.spec)
