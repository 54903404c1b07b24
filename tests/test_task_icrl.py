"""ICRL on ``task:`` models: the planner on the product, the composed system with memory, the runs.

The planner (:mod:`learning.core.planning`) of ``task: F goal`` must be the plain one (same value,
route, specification, composed rollouts draw for draw); a task whose meta-policy needs memory
(the same HLM state handled differently before and after a condition was visited) must be
followed by the composed rollouts as the product says; and ``hlm-train`` must run a task model
end to end and refuse a task a failure can satisfy before it writes anything.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("spot", reason="needs Spot: pip install 'hlm-toolkit[ltl]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

import torch

from hlm.build import build_hlm
from hlm.io import parse_model
from hlm_cli.train import main as train_main
from learning.adapters.worlds import get_world
from learning.core.config import ICRLConfig, PPOConfig
from learning.core.planning import ReachPlanner, TaskPlanner
from learning.core.tasks import subsystem_tasks
from learning.estimation.estimate import exact_values
from learning.estimation.evaluation import composite_rollouts
from learning.icrl.loop import ICRLRun
from learning.runs.run_folder import RunError

from .conftest import MODELS
from .test_icrl import greedy_policy

torch.set_num_threads(1)

SMALL = (MODELS / "small_labyrinth.yaml").read_text()
BACK = """  back:
    entry: south_door
    exit: start
    horizon: 50
"""
FAST = ICRLConfig(n_train=5_000, n_max=30_000, seed=0, plateau_patience=None, restart_patience=None,
                  plateau_restart=False, confidence=None,
                  ppo=PPOConfig(observation="onehot", train_horizon=None))


def small_task(task: str, *, back: bool = False) -> str:
    """The small labyrinth's model with ``task:`` in place of its target (and a subsystem back
    from the south door to the start, with ``back``)."""
    assert "target: goal" in SMALL
    return SMALL.replace("target: goal", f"task: '{task}'") + (BACK if back else "")


def test_the_planner_of_f_goal_is_the_plain_one() -> None:
    figures = {"a1": 0.97, "a2": 0.874, "b1": 0.99, "b2": 0.95, "b3": 0.93}
    plain = ReachPlanner(build_hlm(parse_model(SMALL, "small.yaml")))
    task = TaskPlanner(parse_model(small_task("F goal"), "task.yaml"))
    for params in (figures, {**figures, "a2": 0.2}, {n: 0.0 for n in figures}):
        a, b = plain.best(params), task.best(params)
        assert a.value == pytest.approx(b.value, abs=1e-15) and a.route == b.route
        assert task.value(b.policy, params) == pytest.approx(a.value, abs=1e-15)
        for t in (0.5, 0.8, 0.85):
            assert a.meets(t) == b.meets(t)
    lower = {n: 0.5 for n in figures}
    caps = {"b2": 0.9}
    s, d = plain.synthesize(0.8, lower, caps), task.synthesize(0.8, lower, caps)
    assert s.status == d.status == "optimal" and s.route == d.route
    assert s.spec is not None and d.spec is not None
    assert float(np.sum(s.spec)) == pytest.approx(float(np.sum(d.spec)), abs=1e-6)
    assert [n for n, _ in s.training_picks(2)] == [n for n, _ in d.training_picks(2)]
    assert plain.needed(figures, "a2", 0.9) == pytest.approx(task.needed(figures, "a2", 0.9), abs=1e-8)


def test_composed_rollouts_of_f_goal_are_the_plain_ones_draw_for_draw() -> None:
    world = get_world("small")
    spec = parse_model(small_task("F goal"), "task.yaml")
    subs = subsystem_tasks(spec)
    policies = {s.name: greedy_policy(world, s.exit_states, s.horizon) for s in subs}
    plain = ReachPlanner(build_hlm(parse_model(SMALL, "small.yaml")))
    task = TaskPlanner(spec)
    params = {"a1": 0.9, "a2": 0.9, "b1": 0.0, "b2": 0.0, "b3": 0.0}
    a = composite_rollouts(world, spec, plain.walk(plain.best(params).policy), policies, 2000, seed=5)
    b = composite_rollouts(world, spec, task.walk(task.best(params).policy), policies, 2000, seed=5)
    assert a == b and a.route == ("a1", "a2") and 0 < a.successes < 2000


def test_a_meta_policy_with_memory_is_followed_by_the_composed_system() -> None:
    """Visit the south door, come back, then take the east route: the start room is handled by a1
    first and by b1 after the visit, which no memoryless meta-policy can do; the composed system's
    success rate is the product of the five legs' exact values."""
    world = get_world("small")
    spec = parse_model(small_task("F (south_door & F (east_door & F goal))", back=True), "task.yaml")
    subs = {s.name: s for s in subsystem_tasks(spec)}
    policies = {n: greedy_policy(world, s.exit_states, s.horizon) for n, s in subs.items()}
    values = {n: exact_values(policies[n], s, world.mdp()).value for n, s in subs.items()}
    planner = TaskPlanner(spec)
    plan = planner.best(values)
    assert plan.route == ("a1", "back", "b1", "b2", "b3")
    start_states = {x for x in range(planner.product.n_states)
                    if planner.product.hlm_state[x] == planner.hlm.initial and plan.policy[x] is not None}
    assert {plan.policy[x] for x in start_states} == {planner.index["a1"], planner.index["b1"]}
    predicted = float(np.prod([values[n] for n in plan.route]))
    assert plan.value == pytest.approx(predicted, rel=1e-12)
    assert planner.value(plan.policy, values) == pytest.approx(predicted, rel=1e-12)
    counts = composite_rollouts(world, spec, planner.walk(plan.policy), policies, 20_000, seed=3)
    assert counts.route == plan.route
    lo, hi = counts.interval(0.999)
    assert lo <= predicted <= hi and 0 < counts.successes < counts.trials
    # the plain check of the same HLM never visits the south door first
    assert ReachPlanner(build_hlm(parse_model(SMALL + BACK, "small.yaml"))).best(values).route[0] != "back"


def test_a_task_run_on_the_small_labyrinth(tmp_path: Path) -> None:
    """A few iterations of ICRL on a sequence task: the synthesis runs on the product (its route
    passes the east door), the composed system is measured on the formula, and the records and the
    certificate carry the product's route."""
    model = tmp_path / "seq.yaml"
    model.write_text(small_task("F (east_door & F goal)"))
    world = get_world("small")
    run = ICRLRun.start(tmp_path / "run", str(model), world, FAST)
    run.run(max_iterations=3)
    records = run.records
    assert len(records) == 4
    first = records[1]
    assert first["synthesis"]["status"] == "optimal" and first["synthesis"]["route"] == ["b1", "b2", "b3"]
    assert first["trained"] in ("b1", "b2", "b3")
    last = records[-1]
    assert last["plan"]["route"] == ["b1", "b2", "b3"]
    assert last["route"] == ["b1", "b2", "b3"]
    m = last["measured"]
    lo, hi = m["ci99"]  # the estimates are exact values: the prediction is the true rate
    assert lo <= last["predicted"] <= hi
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in log] == [0, 1, 2, 3]
    again = ICRLRun.resume(tmp_path / "run")
    assert again.records == records


def test_a_certified_task_run_states_the_task(tmp_path: Path) -> None:
    """With exact values and a confidence the certificate is Theorem 1 on the product, the
    meta-policy it certifies is a product policy, and the end-to-end bound names the formula."""
    model = tmp_path / "seq.yaml"
    model.write_text(small_task("F (east_door & F goal)"))
    cfg = ICRLConfig(**{**FAST.__dict__, "confidence": 0.95, "end_to_end_confidence": 0.95})
    run = ICRLRun.start(tmp_path / "run", str(model), get_world("small"), cfg)
    run.run(max_iterations=2)
    last = run.records[-1]
    cert = last["certificate"]
    assert cert["kind"] == "exact"
    assert len(cert["policy"]) == run.planner.product.n_states  # type: ignore[attr-defined]
    value = float(np.prod([last["estimates"][n] for n in ("b1", "b2", "b3")]))
    assert cert["value"] == pytest.approx(value, rel=1e-9) or cert["route"] != ["b1", "b2", "b3"]
    assert "task F(east_door & Fgoal)" in last["end_to_end"]["statement"]


def test_hlm_train_refuses_a_task_a_failure_satisfies_before_writing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "bad.yaml"
    model.write_text(small_task("F !start"))  # a failure lies in no condition: it satisfies !start
    out = tmp_path / "run"
    assert train_main([str(model), "--env", "small", "--out", str(out)]) == 2
    assert "a failure can satisfy this task" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(RunError, match="ICRL needs a task that no failure satisfies"):
        ICRLRun.start(out, str(model), get_world("small"), FAST)


def test_a_threshold_as_written_is_priced_as_the_check_decides_it() -> None:
    """0.95 as written is 19/20, above the binary float 0.95: a specification priced against the
    float can land between the two, and the product check at 19/20 then refuses it (an ICRL run
    on the sequence task stopped on that)."""
    from fractions import Fraction

    from hlm.numbers import Exact
    from verification.task_synthesis import synthesize_task

    planner = TaskPlanner(parse_model((MODELS / "labyrinth_tasks" / "sequence.yaml").read_text(), "seq.yaml"))
    n = len(planner.subsystems)
    rng = np.random.default_rng(4)
    threshold = Exact(0.95, Fraction(19, 20))
    for _ in range(40):
        lower = rng.uniform(0.9, 1.0, n)
        result = synthesize_task(planner.product, threshold, lower, np.ones(n), np.zeros(n, dtype=bool))
        assert result.status == "optimal" and result.check.holds(threshold)
