"""verification.sequential: the sequential tests' thresholds, simulations and error rates."""

from __future__ import annotations

import re

import numpy as np
import pytest

from hlm.errors import ParameterError
from verification.bounds import (
    lower_bound,
    rollouts_needed,
    upper_bound,
)
from verification.sequential import SequentialTest


def test_mixture_thresholds_closed_form_without_failures() -> None:
    """With f = 0, E+ = (1 - s^(n+1)) / ((n + 1)(1 - s) s^n)."""
    test = SequentialTest(0.99, 0.01)
    n = int(test.certify_trials(np.array([0]))[0])

    def e_plus(m: int) -> float:
        return (1 - 0.99 ** (m + 1)) / ((m + 1) * 0.01 * 0.99**m)

    assert e_plus(n) >= 100 > e_plus(n - 1)
    assert float(np.exp(test.log_evidence(n, 0)[0])) == pytest.approx(e_plus(n), rel=1e-9)


@pytest.mark.parametrize("method", ["mixture", "checkpoints"])
def test_simulation_matches_step_by_step_runs(method: str) -> None:
    test = SequentialTest(0.95, 0.05, method=method, max_rollouts=4000)  # type: ignore[arg-type]
    for seed in range(8):
        p = (0.9, 0.95, 0.97, 1.0)[seed % 4]
        sim = test.simulate(p, 1, np.random.default_rng(seed))
        rng = np.random.default_rng(seed)
        if method == "mixture":
            fails = np.cumsum(rng.geometric(1 - p, 256 * 4)) if p < 1 else np.array([], dtype=np.int64)
            outcomes = np.ones(test.max_rollouts, dtype=bool)
            outcomes[fails[fails <= test.max_rollouts] - 1] = False
        else:
            steps = np.diff(np.concatenate([[0], test.checkpoints]))
            ks = rng.binomial(steps[None, :], p, size=(1, steps.size))[0]
            outcomes = np.concatenate([np.r_[np.ones(k, bool), np.zeros(m - k, bool)]
                                       for k, m in zip(ks, steps, strict=True)])
        run = test.run(outcomes)
        code = {"certified": 1, "refuted": -1, "undecided": 0}[run.decision]
        assert (run.rollouts, code) == (int(sim.rollouts[0]), int(sim.decisions[0]))


@pytest.mark.parametrize("method", ["mixture", "checkpoints"])
@pytest.mark.parametrize(("p", "wrong"), [(0.899, "certified"), (0.9, "refuted")])
def test_sequential_error_rate_at_most_alpha(method: str, p: float, wrong: str) -> None:
    """At the boundary the test's errors are the rarest events it may commit: <= alpha."""
    test = SequentialTest(0.9, 0.05, method=method, max_rollouts=20_000)  # type: ignore[arg-type]
    sim = test.simulate(p, 2000, np.random.default_rng(11))
    assert sim.rate(wrong) == sim.error_rate <= 0.05  # type: ignore[arg-type]


def test_sequential_needs_a_fraction_of_hoeffding() -> None:
    """The bench's claim at spec 0.99, alpha 0.01: at most 1/3 of Hoeffding's rollouts."""
    for method in ("mixture", "checkpoints"):
        test = SequentialTest(0.99, 0.01, method=method)  # type: ignore[arg-type]
        for p in (0.995, 0.999, 1.0):
            sim = test.simulate(p, 1000, np.random.default_rng(5))
            hoeffding = rollouts_needed(p - 0.99, 0.99, "hoeffding")
            assert sim.rate("certified") >= 0.99
            assert sim.mean_rollouts <= hoeffding / 3


def test_checkpoints_split_alpha() -> None:
    test = SequentialTest(0.9, 0.05, method="checkpoints", max_rollouts=1000, first_checkpoint=10, growth=2)
    assert test.checkpoints == (10, 20, 40, 80, 160, 320, 640, 1000)
    assert test.checkpoint_alpha == pytest.approx(0.05 / 8)
    cert, refute = test.checkpoint_thresholds()
    for n, kc, kr in zip(test.checkpoints, cert.tolist(), refute.tolist(), strict=True):
        level = 1 - 0.05 / 8
        if kc <= n:
            assert lower_bound(kc, n, level) >= 0.9 > lower_bound(kc - 1, n, level)
            assert test.decide(kc, n) == "certified" and test.decide(kc - 1, n) != "certified"
        else:  # even n successes out of n do not certify
            assert kc == n + 1 and lower_bound(n, n, level) < 0.9
        assert kr < 0 or upper_bound(kr, n, level) < 0.9 <= upper_bound(kr + 1, n, level)


def test_sequential_validation() -> None:
    with pytest.raises(ParameterError, match=re.escape("spec must lie strictly between 0 and 1, found 1.0")):
        SequentialTest(1.0, 0.01)
    with pytest.raises(ParameterError, match="the rollouts ran out after 3 before the test decided"):
        SequentialTest(0.9, 0.01).run([True, True, True])




