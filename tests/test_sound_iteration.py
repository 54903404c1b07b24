"""Issue 12 item 8: "sound" value iteration must not end below the true value.

Both value iterations (:func:`verification.mdp.max_reach_interval_iteration`
and :func:`verification.interval.max_reach_interval_mdp`) accepted an
optimistic upper bound U when F(U) <= U held in floating point. Near a
self-loop of probability 1 - g the real margin is g * (value - U), below
rounding, and the "certified" upper bound ended below the value. Every test
here compares the bounds with the exact value of the model as stored (each
float an exact rational), computed in closed form with Fractions or by Storm's
exact engine. Each failed before the fix (a bound on the wrong side of the
value or, for the slowest self-loops, a ConvergenceError after a million
sweeps), except :func:`test_end_components_still_certify`, a guard.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse as sp

from hlm.errors import ConvergenceError
from tests.conftest import requires_storm
from verification.interval import IntervalMDP, Resolution, max_reach_interval_mdp
from verification.mdp import SparseMDP, max_reach_interval_iteration

KS = range(3, 8)  # self-loops 1 - 10^-k


def _mdp(n: int, rows: list[tuple[int, dict[int, float]]]) -> SparseMDP:
    """An MDP from (state, {successor: probability}) rows, grouped by state in order."""
    r, c, v = [], [], []
    for i, (_, entries) in enumerate(rows):
        for t, p in sorted(entries.items()):
            r.append(i)
            c.append(t)
            v.append(p)
    states = [s for s, _ in rows]
    group = np.searchsorted(states, np.arange(n + 1)).astype(np.int64)
    return SparseMDP(matrix=sp.csr_matrix((v, (r, c)), shape=(len(rows), n)), row_group=group)


def _contains(lower: float, value: Fraction, upper: float) -> bool:
    """lower <= value <= upper, compared exactly."""
    return Fraction(lower) <= value <= Fraction(upper)


# --- the reproductions --------------------------------------------------------------------


def _self_loop(g: float) -> tuple[SparseMDP, np.ndarray]:
    """One state with a self-loop of probability 1 - g and the rest of its mass (g) to the target.

    The floats 1 - g and g sum to slightly more than 1 (for g = 3e-5 by 2.6e-17): the
    value, min(1, ...) of the Bellman operator's least fixed point, is exactly 1, as Storm's
    exact engine says (it finds the state in Prob1 by graph analysis).
    """
    return _mdp(2, [(0, {0: 1.0 - g, 1: g})]), np.array([False, True])


def test_self_loop_3e5_reproduction() -> None:
    """Issue 12 item 8: lower 0.99999999999764966, upper 0.9999999999981497 (gap 5e-13) before."""
    mdp, target = _self_loop(3e-5)
    r = max_reach_interval_iteration(mdp, target)
    assert r.lower[0] <= 1.0 <= r.upper[0]
    assert r.gap <= 1e-12


def test_self_loop_1e5_reproduction() -> None:
    """Issue 12 item 8: the upper bound was 5.6e-12 too low, 11 times the reported gap, before.

    (That needed 2.6 million sweeps, hence ``max_iter``; the fix needs one.)
    """
    mdp, target = _self_loop(1e-5)
    r = max_reach_interval_iteration(mdp, target, max_iter=3_000_000)
    assert r.lower[0] <= 1.0 <= r.upper[0]
    assert r.gap <= 1e-12


@requires_storm
@pytest.mark.parametrize("g", [3e-5, 1e-5])
def test_self_loop_reproductions_agree_with_storm_exact(g: float) -> None:
    """Issue 12 item 8: Storm's exact value (1) lies within the bounds."""
    from verification.storm import check_sparse_mdp

    mdp, target = _self_loop(g)
    exact, _, _ = check_sparse_mdp(mdp, target, 0, exact=True)
    r = max_reach_interval_iteration(mdp, target, max_iter=3_000_000)
    assert exact[0] == 1.0
    assert r.lower[0] <= exact[0] <= r.upper[0]


# --- a family with values strictly between 0 and 1 ----------------------------------------


def _chain(k: int, length: int, forward: float, share: float) -> tuple[SparseMDP, np.ndarray]:
    """States 0..length-1, target ``length``, sink ``length + 1``.

    State i loops with probability p = 1 - 10^-k; the rest (1 - p, exact in floats by
    Sterbenz's lemma) goes to state i + 1 (a fraction ``forward``, except from the last),
    then a fraction ``share`` of what is left to the target and the remainder to the sink,
    lowered by ulps until the row sums to at most 1 exactly.
    """
    p = 1.0 - 10.0**-k
    rows: list[tuple[int, dict[int, float]]] = []
    for i in range(length):
        rest = 1.0 - p
        nxt = rest * forward if i + 1 < length else 0.0
        tgt = (rest - nxt) * share
        snk = rest - nxt - tgt
        while Fraction(p) + Fraction(nxt) + Fraction(tgt) + Fraction(snk) > 1:
            snk = float(np.nextafter(snk, 0.0))
        entries = {i: p, length: tgt, length + 1: snk}
        if nxt:
            entries[i + 1] = nxt
        rows.append((i, entries))
    target = np.zeros(length + 2, dtype=bool)
    target[length] = True
    return _mdp(length + 2, rows), target


def _chain_values(mdp: SparseMDP, length: int) -> list[Fraction]:
    """Exact values in closed form: v_i = (t_i + c_i v_{i+1}) / (1 - p_i), last state first."""
    dense = mdp.matrix.toarray()
    v = [Fraction(0)] * (length + 2)
    v[length] = Fraction(1)
    for i in reversed(range(length)):
        row = [Fraction(float(a)) for a in dense[i]]
        assert sum(row) <= 1
        rest = sum(row[j] * v[j] for j in range(length + 2) if j != i)
        v[i] = min(Fraction(1), rest / (1 - row[i]))
    return v


# k = 3 at the default tol happened to come out right before the fix; 1e-14 showed it.
K_TOLS = [(3, 1e-14)] + [(k, tol) for k in KS if k > 3 for tol in (1e-12, 1e-14)]


@pytest.mark.parametrize(("k", "tol"), K_TOLS)
@pytest.mark.parametrize("length", [1, 4])
@pytest.mark.parametrize(("forward", "share"), [(0.5, 0.75), (0.25, 0.3)])
def test_chains_of_slow_self_loops(k: int, tol: float, length: int, forward: float,
                                   share: float) -> None:
    """Issue 12 item 8: lower <= exact value <= upper on chains of self-loops 1 - 10^-k.

    Before the fix k = 3 gave an upper bound 2.8e-14 below the value at tol 1e-14, k = 4
    one 1.1e-12 below at the default tol, and k >= 5 no answer in a million sweeps.
    """
    mdp, target = _chain(k, length, forward, share)
    exact = _chain_values(mdp, length)
    r = max_reach_interval_iteration(mdp, target, tol=tol)
    assert r.gap <= tol
    for i in range(length):
        assert 0 < exact[i] < 1
        assert _contains(r.lower[i], exact[i], r.upper[i]), (i, float(exact[i]), r.lower[i], r.upper[i])


# One tolerance per k, where the old iteration went wrong.
K_TOL = [(3, 1e-14)] + [(k, 1e-12) for k in KS if k > 3]


@requires_storm
@pytest.mark.parametrize(("k", "tol"), K_TOL)
def test_chains_agree_with_storm_exact(k: int, tol: float) -> None:
    """Issue 12 item 8: the closed form is Storm's exact value, and the bounds contain it."""
    from verification.storm import check_sparse_mdp

    mdp, target = _chain(k, 4, 0.5, 0.75)
    exact = _chain_values(mdp, 4)
    storm, _, _ = check_sparse_mdp(mdp, target, 0, exact=True)
    r = max_reach_interval_iteration(mdp, target, tol=tol)
    for i in range(4):
        assert storm[i] == float(exact[i])
        assert r.lower[i] <= storm[i] <= r.upper[i]


def _two_cycle(g: float) -> tuple[SparseMDP, np.ndarray, list[Fraction]]:
    """States 0 and 1 pass to each other with probability 1 - g; each sends g/2 to the target
    (2) and g/2 to a sink (3). A slow cycle that is no self-loop: value 1/2 by symmetry."""
    rest = 1.0 - (1.0 - g)
    half = rest / 2
    mdp = _mdp(4, [(0, {1: 1.0 - g, 2: half, 3: half}), (1, {0: 1.0 - g, 2: half, 3: half})])
    a, h = Fraction(1.0 - g), Fraction(half)
    v = h / (1 - a)  # v = a v + h
    return mdp, np.array([False, False, True, False]), [v, v]


@pytest.mark.parametrize("tol", [1e-12, 1e-14])
def test_slow_two_cycle_is_sound_or_refused(tol: float) -> None:
    """Issue 12 item 8: a slow cycle of two states (no self-loop to eliminate): the bounds
    contain the value, or a ConvergenceError says the tolerance is out of reach; never a
    wrong bound. (Before the fix tol 1e-14 gave an upper bound below the value.)"""
    mdp, target, exact = _two_cycle(1e-3)
    try:
        r = max_reach_interval_iteration(mdp, target, tol=tol)
    except ConvergenceError as exc:
        assert "did not reach tol" in str(exc)
        return
    assert r.gap <= tol
    for i in range(2):
        assert _contains(r.lower[i], exact[i], r.upper[i])


def test_end_components_still_certify() -> None:
    """A guard for the fix of issue 12 item 8 (it passed before): an end component (a <-> b
    with probability 1, F(U) = U exactly there) left only through 0.5 exits. Its upper bound
    needs a margin-free certificate, which floating-point bounds alone cannot give."""
    mdp = _mdp(4, [(0, {1: 1.0}), (0, {2: 0.5, 3: 0.5}), (1, {0: 1.0}), (1, {0: 0.5, 3: 0.5})])
    r = max_reach_interval_iteration(mdp, np.array([False, False, True, False]))
    assert r.lower[0] <= 0.5 <= r.upper[0] and r.lower[1] <= 0.5 <= r.upper[1]
    assert r.gap <= 1e-12


# --- interval MDPs ------------------------------------------------------------------------


def _imdp(n: int, rows: list[tuple[int, dict[int, tuple[float, float]]]]) -> IntervalMDP:
    """An interval MDP from (state, {successor: (lower, upper)}) rows, grouped by state in order."""
    r, c, lo, up = [], [], [], []
    for i, (_, entries) in enumerate(rows):
        for t, (a, b) in sorted(entries.items()):
            r.append(i)
            c.append(t)
            lo.append(a)
            up.append(b)
    shape = (len(rows), n)
    states = [s for s, _ in rows]
    group = np.searchsorted(states, np.arange(n + 1)).astype(np.int64)
    return IntervalMDP(lower=sp.csr_matrix((lo, (r, c)), shape=shape),
                       upper=sp.csr_matrix((up, (r, c)), shape=shape), row_group=group)


@pytest.mark.parametrize("resolution", ["robust", "cooperative"])
@pytest.mark.parametrize("g", [3e-5, 1e-5])
def test_interval_self_loop_reproductions(g: float, resolution: Resolution) -> None:
    """Issue 12 item 8 for interval MDPs: the reproductions as point intervals (value 1)."""
    imdp = _imdp(2, [(0, {0: (1.0 - g, 1.0 - g), 1: (g, g)})])
    r = max_reach_interval_mdp(imdp, np.array([False, True]), resolution, max_iter=3_000_000)
    assert r.lower[0] <= 1.0 <= r.upper[0]
    assert r.gap <= 1e-12


def _interval_chain(k: int, length: int, width: float
                    ) -> tuple[IntervalMDP, np.ndarray, list[tuple[int, dict[int, tuple[float, float]]]]]:
    """The MDP chain of :func:`_chain` (forward 1/2, share 3/4) with every probability q of a
    row turned into [q (1 - width), q (1 + width)] (the self-loop's upper end at most 1 - 1e-15).
    width 0 keeps point intervals (MDP rows)."""
    mdp, target = _chain(k, length, 0.5, 0.75)
    dense = mdp.matrix.toarray()
    rows = []
    for i in range(length):
        entries = {}
        for j in np.flatnonzero(dense[i]).tolist():
            q = float(dense[i, j])
            entries[j] = (q * (1 - width), min(q * (1 + width), 1 - 1e-15 if j == i else 1.0))
        rows.append((i, entries))
    return _imdp(length + 2, rows), target, rows


def _interval_chain_values(rows: list[tuple[int, dict[int, tuple[float, float]]]], length: int,
                           resolution: str) -> list[Fraction]:
    """Exact values, last state first: with the successors' values fixed, a state's value is
    the min (robust) or max (cooperative) over the vertices of its polytope of
    (sum_{t != s} P_t v_t) / (1 - P_s) (the fixed point y = opt_P (P_s y + c_P) is
    y = opt_P c_P / (1 - P_s) when every P_s < 1; a linear-fractional optimum is at a vertex)."""
    v = [Fraction(0)] * (length + 2)
    v[length] = Fraction(1)
    pick = min if resolution == "robust" else max
    for s in reversed(range(length)):
        entries = [(t, Fraction(a), Fraction(b)) for t, (a, b) in sorted(rows[s][1].items())]
        candidates = []
        for free in range(len(entries)):
            others = [e for i, e in enumerate(entries) if i != free]
            for ends in itertools.product((1, 2), repeat=len(others)):
                p = {t: e[side] for (t, *_), e, side in zip(others, others, ends, strict=True)}
                t_free, a_free, b_free = entries[free]
                p[t_free] = 1 - sum(p.values())
                if a_free <= p[t_free] <= b_free:
                    c = sum(p[t] * v[t] for t in p if t != s)
                    candidates.append(c / (1 - p.get(s, Fraction(0))))
        v[s] = pick(candidates)
    return v


@pytest.mark.parametrize("resolution", ["robust", "cooperative"])
@pytest.mark.parametrize(("k", "tol"), K_TOL)
def test_interval_point_chains(k: int, tol: float, resolution: Resolution) -> None:
    """Issue 12 item 8 for interval MDPs: the chains as point intervals, lower <= exact <= upper."""
    imdp, target, rows = _interval_chain(k, 4, 0.0)
    exact = _interval_chain_values(rows, 4, resolution)
    r = max_reach_interval_mdp(imdp, target, resolution, tol=tol)
    assert r.gap <= tol
    for i in range(4):
        assert 0 < exact[i] < 1 and _contains(r.lower[i], exact[i], r.upper[i])


@pytest.mark.parametrize("resolution", ["robust", "cooperative"])
@pytest.mark.parametrize("length", [1, 2])
def test_interval_chains_with_width(length: int, resolution: Resolution) -> None:
    """Issue 12 item 8 for interval MDPs: genuine intervals around a self-loop 1 - 10^-3 (no
    elimination: nature chooses the loop's probability). At tol 1e-14 the old iteration ended
    with bounds that excluded the exact value (upper ones below it, or lower ones above);
    now tol 1e-14 is refused with a ConvergenceError (or met with bounds that hold), and
    tol 1e-11 is met."""
    imdp, target, rows = _interval_chain(3, length, 1e-3)
    exact = _interval_chain_values(rows, length, resolution)
    for tol in (1e-14, 1e-11):
        try:
            r = max_reach_interval_mdp(imdp, target, resolution, tol=tol)
        except ConvergenceError as exc:
            assert tol < 1e-11 and "did not reach tol" in str(exc)
            continue
        assert r.gap <= tol
        for i in range(length):
            assert _contains(r.lower[i], exact[i], r.upper[i]), (tol, i)
