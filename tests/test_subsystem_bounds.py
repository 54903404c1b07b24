"""verification.subsystem_bounds: per-state bounds, the infimum over start states, pooled and mixed counts."""

from __future__ import annotations

import pytest

from hlm.errors import ParameterError
from hlm.model import RolloutCounts
from verification.bounds import (
    lower_bound,
    upper_bound,
)
from verification.subsystem_bounds import subsystem_bound


def test_per_state_bounds_split_only_the_upper_bound() -> None:
    rs = (RolloutCounts(95, 100, "a"), RolloutCounts(80, 100, "b"), RolloutCounts(99, 100, "c"))
    b = subsystem_bound("s", rs, 0.03, entry_states="abc")
    assert b.lower == pytest.approx(lower_bound(80, 100, 0.97))
    assert b.upper == pytest.approx(min(upper_bound(k, 100, 0.99) for k in (95, 80, 99)))
    assert b.successes == 274 and b.trials == 300 and b.confidence == pytest.approx(0.97)


def test_missing_entry_state_forces_lower_bound_zero() -> None:
    rs = (RolloutCounts(100, 100, "a"),)
    b = subsystem_bound("s", rs, 0.01, entry_states="ab")
    assert b.lower == 0.0 and b.missing == ("b",)
    assert "no rollouts from entry state(s) b: lower bound 0" in b.note
    # A state the task never starts the subsystem in needs no counts.
    ok = subsystem_bound("s", rs, 0.01, entry_states="ab", start_states="a")
    assert ok.lower == pytest.approx(0.01 ** (1 / 100))


def test_pooled_counts_of_a_single_entry_state_are_per_state() -> None:
    b = subsystem_bound("s", (RolloutCounts(97, 100),), 0.01, entry_states=["a"])
    assert b.scope == "per-state" and b.worst_state == "a" and b.note == ""


def test_mixed_counts_are_rejected() -> None:
    with pytest.raises(ParameterError, match="'s': rollout counts mix pooled and per-state records"):
        subsystem_bound("s", (RolloutCounts(1, 2), RolloutCounts(1, 2, "a")), 0.01)



