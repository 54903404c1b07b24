"""One-sided confidence bounds on a success probability from rollout counts, and sample sizes.

From k successes in n Bernoulli trials, at level 1 - delta
(:func:`lower_bound`, :func:`upper_bound`):

* ``hoeffding`` (Hoeffding 1963): P(p_hat - p >= t) <= exp(-2 n t^2), so
  L = p_hat - sqrt(ln(1/delta) / (2n)) (the paper's suggestion);
* ``clopper-pearson`` (Clopper and Pearson 1934), exact binomial:
  L = Beta^-1(delta; k, n - k + 1) (0 if k = 0), the smallest p with
  P_p(K >= k) >= delta; U = Beta^-1(1 - delta; k + 1, n - k) (1 if k = n).
  With k = n, L = delta^(1/n). Clopper-Pearson is never looser than
  Hoeffding (it is the largest valid lower bound monotone in k).
* ``anytime`` (a confidence sequence from the mixture e-values of
  :mod:`verification.sequential`): L = the largest s such that every s' < s
  has E+_s'(k, f) >= 1/delta, where E+_s is the mixture likelihood ratio
  against "p <= s" (uniform prior on (s, 1)). Under p <= s, E+_s is a
  nonnegative supermartingale starting at 1, so by Ville's inequality
  P(E+_p ever >= 1/delta) <= delta: P(L > p) <= delta *at every stopping
  time*, however the decision to run more rollouts or to stop was made. The
  fixed-n bounds above hold only for a number of rollouts fixed in advance.
  E+_s depends on the rollouts only through (k, f), so the counts suffice.
  E+_s decreases in s (checked numerically on a grid; the tests check it),
  so L is found by bisection and is exact to 2^-50, rounded down.

Sample sizes: :func:`rollouts_needed` (fixed n) and
:func:`consecutive_successes_needed` (how many more successes lift a bound
to a specification).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from scipy import special

from hlm.errors import ParameterError

BoundMethod = Literal["clopper-pearson", "hoeffding", "anytime"]

BOUND_METHODS: tuple[BoundMethod, ...] = ("clopper-pearson", "hoeffding", "anytime")


def check_counts(successes: int, trials: int) -> None:
    """Raise ParameterError unless 0 <= successes <= trials are integers."""
    if int(trials) != trials or trials < 0:
        raise ParameterError(f"trials must be an integer >= 0, found {trials}")
    if int(successes) != successes or not 0 <= successes <= trials:
        raise ParameterError(f"successes must be an integer in [0, trials={trials}], found {successes}")


def confidence_delta(confidence: float) -> float:
    """1 - confidence, or ParameterError unless confidence lies in (0, 1)."""
    if not 0.0 < confidence < 1.0:
        raise ParameterError(f"confidence must lie strictly between 0 and 1, found {confidence}")
    return 1.0 - confidence


def check_bound(bound: str) -> None:
    """Raise ParameterError naming the valid bounds unless ``bound`` is one."""
    if bound not in BOUND_METHODS:
        raise ParameterError(f"unknown bound '{bound}'; expected one of {', '.join(BOUND_METHODS)}")


def _hoeffding_radius(trials: int, delta: float) -> float:
    return math.sqrt(math.log(1.0 / delta) / (2.0 * trials))


def log_mixture_evidence(spec: float, successes: np.ndarray | int | float,
                         failures: np.ndarray | int | float) -> tuple[np.ndarray, np.ndarray]:
    """(log E+, log E-): the mixture e-values against "p <= spec" and "p >= spec" (vectorised).

    With k successes and f failures and s = spec,

        E+ = (1 / (1 - s)) int_s^1 (q/s)^k ((1-q)/(1-s))^f dq
        E- = (1 / s)       int_0^s (q/s)^k ((1-q)/(1-s))^f dq,

    likelihood ratios against the boundary mixed over a uniform prior on each
    alternative. Under p <= s each factor of E+ has mean
    p q/s + (1-p)(1-q)/(1-s) <= 1 for q > s, so E+ is a nonnegative
    supermartingale with E+_0 = 1 (symmetrically E- under p >= s).
    """
    from scipy import stats  # here, not at the top: importing it costs hlm-check about 0.5 s

    k = np.asarray(successes, dtype=np.float64)
    f = np.asarray(failures, dtype=np.float64)
    s = spec
    base = special.betaln(k + 1, f + 1) - k * math.log(s) - f * math.log1p(-s)
    plus = base + stats.beta.logsf(s, k + 1, f + 1) - math.log1p(-s)
    minus = base + stats.beta.logcdf(s, k + 1, f + 1) - math.log(s)
    return np.asarray(plus), np.asarray(minus)


_BISECTIONS = 50


def _anytime(successes: int, trials: int, delta: float, side: int) -> float:
    """The anytime-valid bound on one side: the boundary between the s whose test rejects and the rest.

    ``side`` 0: the lower bound (every s below it has E+_s >= 1/delta, "p <= s" rejected; rounded
    down); 1: the upper bound (every s above it has E-_s >= 1/delta; rounded up). Bisection, as
    E+_s decreases and E-_s increases in s.
    """
    thr = math.log(1.0 / delta)
    f = trials - successes
    lo, hi = 0.0, 1.0
    for _ in range(_BISECTIONS):
        mid = (lo + hi) / 2.0
        if bool(log_mixture_evidence(mid, successes, f)[side] >= thr) == (side == 0):
            lo = mid
        else:
            hi = mid
    return lo if side == 0 else hi


def lower_bound(successes: int, trials: int, confidence: float,
                bound: BoundMethod = "clopper-pearson") -> float:
    """One-sided lower confidence bound L: P(L > p) <= 1 - confidence for every p.

    Args:
        successes: k, successful rollouts.
        trials: n, rollouts run (0 gives 0.0).
        confidence: 1 - delta, in (0, 1).
        bound: ``clopper-pearson`` (exact binomial), ``hoeffding``, or
            ``anytime`` (valid at any data-dependent stopping time).

    Raises:
        ParameterError: Counts or confidence out of range, or an unknown bound.
    """
    check_counts(successes, trials)
    delta = confidence_delta(confidence)
    check_bound(bound)
    if trials == 0 or successes == 0:
        return 0.0
    if bound == "hoeffding":
        return max(0.0, successes / trials - _hoeffding_radius(trials, delta))
    if bound == "anytime":
        return _anytime(successes, trials, delta, 0)
    return float(special.betaincinv(successes, trials - successes + 1, delta))


def upper_bound(successes: int, trials: int, confidence: float,
                bound: BoundMethod = "clopper-pearson") -> float:
    """One-sided upper confidence bound U: P(U < p) <= 1 - confidence for every p.

    Arguments and errors as :func:`lower_bound`; 0 trials give 1.0.
    """
    check_counts(successes, trials)
    delta = confidence_delta(confidence)
    check_bound(bound)
    if trials == 0 or successes == trials:
        return 1.0
    if bound == "hoeffding":
        return min(1.0, successes / trials + _hoeffding_radius(trials, delta))
    if bound == "anytime":
        return _anytime(successes, trials, delta, 1)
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


def rollouts_needed(margin: float, confidence: float, bound: BoundMethod = "clopper-pearson", *,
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
    delta = confidence_delta(confidence)
    check_bound(bound)
    if bound == "anytime":
        raise ParameterError("rollouts_needed plans a fixed number of rollouts; the anytime bound "
                             "needs none fixed (use consecutive_successes_needed)")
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
                                 bound: BoundMethod = "clopper-pearson", *, cap: float | None = None,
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
    ``anytime=True`` (or ``bound="anytime"``) the count is instead the one
    after which the mixture e-value E+ against "p <= spec" (on all rollouts,
    old and new) reaches 1 / delta, that is, the ``anytime`` lower bound of
    all the counts reaches ``spec``: that certificate is valid whatever made
    you continue (Ville's inequality), at the price of more rollouts (for
    291 of 300 at spec 0.95, delta 0.01: 159 instead of 71).

    Args:
        successes: Successes so far.
        trials: Rollouts so far.
        spec: The success probability to certify.
        confidence_share: This subsystem's confidence level (1 - its alpha
            share; :attr:`SubsystemBound.confidence`).
        bound: ``clopper-pearson``, ``hoeffding`` or ``anytime``.
        cap: An upper cap on the success probability (training budget spent);
            a cap below ``spec`` makes certification impossible.
        max_rollouts: Give up (None) if more rollouts than this are needed.
        anytime: Count for the ``anytime`` bound whatever ``bound`` says.

    Returns:
        m, or None if no number of successes (within ``max_rollouts``) suffices:
        spec >= 1, cap < spec, or m > max_rollouts.
    """
    check_counts(successes, trials)
    delta = confidence_delta(confidence_share)
    check_bound(bound)
    if spec <= 0.0:
        return 0
    if spec >= 1.0 or (cap is not None and cap < spec):
        return None
    f = trials - successes
    if anytime:
        bound = "anytime"
    thr = math.log(1.0 / delta)

    def clears(m: int) -> bool:
        if bound == "anytime":  # the test "p <= spec" rejected: the anytime bound clears spec
            return bool(log_mixture_evidence(spec, successes + m, f)[0] >= thr)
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

