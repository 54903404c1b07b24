"""verification.bounds: one-sided bounds against closed forms and their defining equations,
sample sizes, consecutive successes needed."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from hlm.errors import ParameterError
from verification.bounds import (
    _cp_width,
    _cp_worst_width,
    consecutive_successes_needed,
    lower_bound,
    rollouts_needed,
    upper_bound,
)
from verification.sequential import SequentialTest

BOUNDS = ("clopper-pearson", "hoeffding", "anytime")


@st.composite
def counts(draw: st.DrawFn, max_trials: int = 5000) -> tuple[int, int]:
    n = draw(st.integers(0, max_trials))
    return draw(st.integers(0, n)), n


confidences = st.floats(0.5, 0.9999)


# -- bounds: closed forms -----------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 10, 300, 10_000])
@pytest.mark.parametrize("alpha", [0.05, 0.01, 1e-4])
def test_clopper_pearson_zero_failures_is_alpha_root(n: int, alpha: float) -> None:
    assert lower_bound(n, n, 1 - alpha) == pytest.approx(alpha ** (1 / n), rel=1e-12)
    assert upper_bound(0, n, 1 - alpha) == pytest.approx(1 - alpha ** (1 / n), rel=1e-12, abs=1e-15)


def test_hoeffding_closed_form_and_the_issue_figure() -> None:
    # 0.97 - sqrt(ln(100) / 600)
    assert lower_bound(291, 300, 0.99, "hoeffding") == pytest.approx(0.97 - math.sqrt(math.log(100) / 600),
                                                                     abs=1e-15)
    # The issue's labyrinth figure: 292/300 = 0.973 gives a Hoeffding lower bound of 0.903 at 95%.
    assert round(lower_bound(292, 300, 0.95, "hoeffding"), 3) == 0.903
    assert upper_bound(150, 300, 0.99, "hoeffding") == pytest.approx(0.5 + math.sqrt(math.log(100) / 600),
                                                                      abs=1e-15)
    assert upper_bound(291, 300, 0.99, "hoeffding") == 1.0  # clipped
    assert lower_bound(0, 0, 0.99) == 0.0 and upper_bound(0, 0, 0.99, "hoeffding") == 1.0


@settings(max_examples=200, deadline=None)
@given(counts(), confidences)
def test_clopper_pearson_solves_its_defining_equation(kn: tuple[int, int], confidence: float) -> None:
    """L is the p with P_p(K >= k) = delta; U the p with P_p(K <= k) = delta."""
    k, n = kn
    delta = 1 - confidence
    if k > 0:
        assert stats.binom.sf(k - 1, n, lower_bound(k, n, confidence)) == pytest.approx(delta, rel=1e-6)
    if k < n:
        assert stats.binom.cdf(k, n, upper_bound(k, n, confidence)) == pytest.approx(delta, rel=1e-6)


@settings(max_examples=300, deadline=None)
@given(counts(), confidences, st.sampled_from(BOUNDS))
def test_bounds_are_monotone(kn: tuple[int, int], confidence: float, bound: str) -> None:
    k, n = kn
    lo, up = lower_bound(k, n, confidence, bound), upper_bound(k, n, confidence, bound)  # type: ignore[arg-type]
    assert 0.0 <= lo <= k / max(n, 1) <= 1.0 or n == 0
    assert lo <= up
    # One more success raises both bounds; one more failure lowers both.
    assert lower_bound(k + 1, n + 1, confidence, bound) >= lo  # type: ignore[arg-type]
    assert upper_bound(k + 1, n + 1, confidence, bound) >= up - 1e-15  # type: ignore[arg-type]
    assert lower_bound(k, n + 1, confidence, bound) <= lo + 1e-15  # type: ignore[arg-type]
    assert upper_bound(k, n + 1, confidence, bound) <= up + 1e-15  # type: ignore[arg-type]
    if k < n:
        assert lower_bound(k + 1, n, confidence, bound) >= lo  # type: ignore[arg-type]
    # More confidence, wider bounds.
    tighter = 1 - (1 - confidence) / 2
    assert lower_bound(k, n, tighter, bound) <= lo + 1e-15  # type: ignore[arg-type]
    assert upper_bound(k, n, tighter, bound) >= up - 1e-15  # type: ignore[arg-type]


@settings(max_examples=200, deadline=None)
@given(counts(), confidences)
def test_clopper_pearson_never_looser_than_hoeffding(kn: tuple[int, int], confidence: float) -> None:
    k, n = kn
    assert lower_bound(k, n, confidence, "hoeffding") <= lower_bound(k, n, confidence) + 1e-12
    assert upper_bound(k, n, confidence) <= upper_bound(k, n, confidence, "hoeffding") + 1e-12


def test_bound_errors_name_the_problem() -> None:
    with pytest.raises(ParameterError,
                       match=re.escape("successes must be an integer in [0, trials=10], found 12")):
        lower_bound(12, 10, 0.99)
    with pytest.raises(ParameterError,
                       match=re.escape("confidence must lie strictly between 0 and 1, found 1.0")):
        upper_bound(1, 10, 1.0)
    with pytest.raises(ParameterError, match="unknown bound 'wilson'"):
        lower_bound(1, 10, 0.9, "wilson")  # type: ignore[arg-type]


# -- sample sizes ---------------------------------------------------------------


def test_rollouts_needed_hoeffding_formula() -> None:
    # ceil(ln(100) / (2 * 0.01^2)) = ceil(23025.85)
    assert rollouts_needed(0.01, 0.99, "hoeffding") == 23026
    assert rollouts_needed(0.05, 0.95, "hoeffding") == math.ceil(math.log(20) / (2 * 0.05**2))


def test_rollouts_needed_clopper_pearson_is_minimal() -> None:
    for margin, conf in [(0.1, 0.9), (0.05, 0.99), (0.2, 0.999)]:
        n = rollouts_needed(margin, conf)
        delta = 1 - conf
        widths = [max(_cp_width(k, m, delta) for k in range(m + 1)) for m in (n - 1, n)]
        assert widths[1] <= margin < widths[0]
        assert n <= rollouts_needed(margin, conf, "hoeffding")
    # All successes: delta^(1/n) >= 1 - margin, i.e. n = ceil(ln delta / ln(1 - margin)) = 459.
    assert rollouts_needed(0.01, 0.99, success_rate=1.0) == math.ceil(math.log(0.01) / math.log(0.99))


def test_worst_width_search_matches_exhaustive() -> None:
    for n in range(1, 160):
        exhaustive = max(_cp_width(k, n, 0.01) for k in range(n + 1))
        assert _cp_worst_width(n, 0.01) == exhaustive


def test_consecutive_successes_from_scratch_closed_form() -> None:
    for spec, conf in [(0.99, 0.99), (0.9, 0.95), (0.95, 1 - 0.01 / 9)]:
        m = consecutive_successes_needed(0, 0, spec, conf)
        assert m == math.ceil(math.log(1 - conf) / math.log(spec))


@settings(max_examples=150, deadline=None)
@given(counts(2000), st.floats(0.5, 0.995), confidences, st.sampled_from(BOUNDS))
def test_consecutive_successes_is_minimal(kn: tuple[int, int], spec: float, conf: float, bound: str) -> None:
    k, n = kn
    m = consecutive_successes_needed(k, n, spec, conf, bound)  # type: ignore[arg-type]
    assert m is not None
    assert lower_bound(k + m, n + m, conf, bound) >= spec  # type: ignore[arg-type]
    if m > 0:
        assert lower_bound(k + m - 1, n + m - 1, conf, bound) < spec  # type: ignore[arg-type]


def test_anytime_consecutive_successes_reach_the_mixture_threshold() -> None:
    m = consecutive_successes_needed(291, 300, 0.95, 0.99, anytime=True)
    assert m is not None and m > consecutive_successes_needed(291, 300, 0.95, 0.99)  # type: ignore[operator]
    test = SequentialTest(0.95, 0.01, max_rollouts=10**6)
    assert test.decide(291 + m, 300 + m) == "certified"
    assert test.decide(291 + m - 1, 300 + m - 1) == "continue"
    assert consecutive_successes_needed(291, 300, 0.95, 0.99, anytime=True, max_rollouts=m - 1) is None


def test_consecutive_successes_impossible() -> None:
    assert consecutive_successes_needed(10, 10, 1.0, 0.99) is None
    assert consecutive_successes_needed(10, 10, 0.9, 0.99, "hoeffding", cap=0.88) is None
    assert consecutive_successes_needed(0, 0, 0.99, 0.99, max_rollouts=100) is None
    assert consecutive_successes_needed(0, 0, 0.99, 0.99, max_rollouts=459) == 459
    assert consecutive_successes_needed(291, 300, 0.5, 0.99) == 0



