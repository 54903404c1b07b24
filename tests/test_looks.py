"""learning.icrl.looks: look k gets alpha / (k (k + 1)); the run looks (draws the look's counts) only when
the guiding bounds meet the threshold; the counter counts the recorded looks; exact certificates
never look. On the fast scenario's HLM with counts chosen by hand (all successes or none)."""

from __future__ import annotations

import re

import pytest

from hlm.build import build_hlm
from hlm.io import load_model
from hlm.model import RolloutCounts
from learning.core.planning import ReachPlanner
from learning.core.tasks import subsystem_tasks
from learning.icrl.looks import Looks, exact_certificate, rollout_certificate
from verification.certify import look_confidence

from .conftest import MODELS

SPEC = load_model(str(MODELS / "small_labyrinth.yaml"))
HLM = build_hlm(SPEC)
PLANNER = ReachPlanner(HLM)


def counts(successes: int, trials: int = 300) -> dict[str, tuple[RolloutCounts, ...]]:
    """The same counts from every entry state of every subsystem."""
    return {t.name: tuple(RolloutCounts(successes=successes, trials=trials, state=x) for x in t.entry_states)
            for t in subsystem_tasks(SPEC)}


def never() -> dict[str, tuple[RolloutCounts, ...]]:
    raise AssertionError("the look's counts were drawn although the guide did not meet the threshold")


def test_look_k_gets_its_share_of_the_error() -> None:
    assert Looks().next == 1 and Looks().level(0.9) == pytest.approx(1 - 0.1 / 2)
    assert Looks(2).level(0.9) == look_confidence(0.9, 3) == pytest.approx(1 - 0.1 / 12)


def test_a_guide_below_the_threshold_does_not_look() -> None:
    record = rollout_certificate(PLANNER, Looks(), 0.9, "clopper-pearson", 0.5, lambda: counts(0), never)
    assert (record.look, record.holds, record.kind, record.value) == (None, False, "rollouts", 0.0)
    assert record.statement == "not certified: bounds at the next look's level 0.95 give P(task) >= 0 < 0.5"
    assert Looks(3).after(record) == Looks(3)


def test_a_guide_that_meets_the_threshold_looks_at_the_next_level() -> None:
    looks = Looks(1)
    level = look_confidence(0.9, 2)
    held = rollout_certificate(PLANNER, looks, 0.9, "clopper-pearson", 0.5, lambda: counts(300),
                               lambda: counts(300))
    assert held.holds and held.look is not None and held.look.index == 2
    assert held.look.confidence == level and held.look.guide_value >= 0.5
    assert held.confidence == 0.9 and held.route and held.value >= 0.5
    assert re.fullmatch(r"P\(task\) >= 0\.\d+ with confidence >= 0\.9 \(look 2 of the run, at 0\.98\d*\)",
                        held.statement)
    failed = rollout_certificate(PLANNER, looks, 0.9, "clopper-pearson", 0.5, lambda: counts(300),
                                 lambda: counts(0))
    assert not failed.holds and failed.look is not None and failed.look.index == 2
    assert failed.statement == f"not certified: look 2 at {level:.6g} gave P(task) >= 0 < 0.5"
    assert failed.lower == {n: 0.0 for n in HLM.subsystems}  # the look's bounds, not the guide's
    assert looks.after(held) == looks.after(failed) == Looks(2)


def test_exact_certificates_never_look() -> None:
    record = exact_certificate(PLANNER, {n: 1.0 for n in HLM.subsystems}, 0.95, "clopper-pearson", 0.95)
    assert record.holds and record.kind == "exact" and record.look is None and record.value == 1.0
    assert "exact: Theorem 1 at exact per-entry-state values" in record.statement
    assert Looks().after(record) == Looks() and Looks().after(None) == Looks()
