"""The composed system fails a subsystem's run where it enters that subsystem's avoid set.

On the ring of :mod:`tests.test_avoid` (a one-subsystem task whose short route to the exit crosses
the avoid cell): the straight policy never succeeds, the long route succeeds with its exact value
q^9, on the gridworld's table (:func:`learning.estimation.evaluation.composite_rollouts`) and through the
adapter (:func:`learning.estimation.rollouts.run_composed`) alike.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from hlm.build import build_hlm
from hlm.io import parse_model
from learning.core.planning import ReachPlanner
from learning.core.tasks import subsystem_tasks
from learning.estimation.evaluation import composite_rollouts
from learning.estimation.rollouts import run_composed

from .test_avoid import LOOP, MODEL_TEXT, SLIP, Q, grid_world, policy

SPEC = parse_model(MODEL_TEXT)
PLANNER = ReachPlanner(build_hlm(SPEC))
WALK = PLANNER.walk(PLANNER.best({"go": 1.0}).policy)


def within(successes: int, n: int, p: float) -> bool:
    return abs(successes / n - p) < 4 * (p * (1 - p) / n) ** 0.5 + 1e-12


def test_the_composed_system_on_the_table_fails_in_the_avoid_set() -> None:
    world = grid_world(SLIP)
    assert WALK.route == ("go",)
    straight = composite_rollouts(world, SPEC, WALK, {"go": policy({})}, 500, seed=1)
    assert straight.successes == 0
    loop = composite_rollouts(world, SPEC, WALK, {"go": policy(LOOP)}, 2000, seed=1)
    assert within(loop.successes, 2000, Q ** 9)
    free = replace(SPEC, subsystems=tuple(replace(s, avoid=None) for s in SPEC.subsystems))
    free_straight = composite_rollouts(world, free, WALK, {"go": policy({})}, 2000, seed=1)
    assert within(free_straight.successes, 2000, Q ** 2)


def test_the_composed_system_through_the_adapter_fails_in_the_avoid_set() -> None:
    world = grid_world(0.0)
    tasks = subsystem_tasks(SPEC)
    straight = run_composed(world, WALK, tasks, SPEC.initial, {"go": policy({})}, 50, seed=0, keep_paths=1)
    assert straight.successes == 0 and straight.outcomes == ("failure",)
    assert run_composed(world, WALK, tasks, SPEC.initial, {"go": policy(LOOP)}, 50, seed=0).successes == 50
    free = [replace(t, avoid_states=(), avoid_condition=None) for t in tasks]
    assert run_composed(world, WALK, free, SPEC.initial, {"go": policy({})}, 50, seed=0).successes == 50


def test_rollouts_on_the_table_take_the_world_s_slip() -> None:
    """A world's rollouts on its table slip as the world does (they took the table's default 0.1)."""
    from learning.estimation.evaluation import evaluate

    (go,) = subsystem_tasks(SPEC)
    calm = evaluate(grid_world(0.0), policy(LOOP), go, "rollouts", 300, seed=0)
    assert calm.value == 1.0  # nine sure steps
    slippery = evaluate(grid_world(0.3), policy(LOOP), go, "rollouts", 2000, seed=0)
    assert within(round(slippery.value * 2000), 2000, (1 - 2 * 0.3 / 3) ** 9)


def test_hlm_check_lists_a_subsystem_s_avoid_set(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.check import main

    model = tmp_path / "ring.yaml"
    model.write_text(MODEL_TEXT.replace("    avoid: middle\n", "    avoid: middle\n    success_prob: 0.9\n"))
    assert main([str(model)]) == 0
    assert "go         start -> gate avoiding middle    0.9000  used (step 1)" in capsys.readouterr().out
    assert main([str(model), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["check"]["subsystems"]
    assert (row["exit"], row["avoid"]) == ("gate", "middle")
