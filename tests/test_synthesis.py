"""Decomposition: the paper's Table 1, the exact solver against brute force and the
McCormick branch-and-bound, the Pyomo model, infeasibility, the CLI."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hlm import build_hlm, load_hlm
from hlm.errors import ParameterError
from hlm.model import Model
from hlm_cli.check import main
from tests.conftest import MODELS, requires_synthesis
from tests.strategies import random_specs
from verification.exact_synthesis import _Graph, solve_exact
from verification.reachability import max_reach_graph
from verification.synthesis import SynthesisProblem, synthesis_model, synthesize
from verification.synthesis_problem import path_specification

SQRT_95 = math.sqrt(0.95)
FIFTH_ROOT_95 = 0.95 ** (1 / 5)


def test_table1_at_6e5_steps() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth_6e5_steps.yaml"))
    r = synthesize(hlm, 0.95)
    assert r.status == "optimal" and r.gap <= 1e-9
    assert r.route == ("c0", "c4", "c5", "c9")
    assert r.spec_of("c0") == pytest.approx(SQRT_95, abs=1e-12)
    assert r.spec_of("c4") == pytest.approx(SQRT_95, abs=1e-12)
    assert (r.spec_of("c5"), r.spec_of("c9"), r.spec_of("c11")) == (1.0, 1.0, 0.57)
    assert all(r.spec_of(n) == 0.0 for n in ("c1", "c2", "c3", "c6", "c7", "c8", "c10"))
    assert r.predicted >= 0.95
    assert r.largest_gap() == ("c0", pytest.approx(SQRT_95, abs=1e-12))


def test_table1_at_1e6_steps_route_switch() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth_1e6_steps.yaml"))
    r = synthesize(hlm, 0.95)
    assert r.status == "optimal" and r.gap <= 1e-9
    assert r.route == ("c1", "c3", "c8", "c10", "c11")
    for name in r.route:
        assert r.spec_of(name) == pytest.approx(FIFTH_ROOT_95, abs=1e-12)
    assert (r.spec_of("c0"), r.spec_of("c4"), r.spec_of("c5"), r.spec_of("c9")) == (0.95, 0.88, 1.0, 1.0)
    assert r.predicted >= 0.95
    assert r.largest_gap() == ("c1", pytest.approx(FIFTH_ROOT_95, abs=1e-12))


def test_unrefined_problem() -> None:
    # Equations (1)-(5) alone: the shortest route wins, all its p at T^(1/L).
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    r = synthesize(hlm, 0.95, problem=SynthesisProblem.unrefined(hlm, 0.95))
    assert r.route == ("c0", "c4", "c5", "c9")
    assert r.objective == pytest.approx(4 * 0.95**0.25, abs=1e-12)


def test_path_specification_closed_forms() -> None:
    lam, p = path_specification(np.zeros(2), np.ones(2), 0.81)  # type: ignore[misc]
    assert p == pytest.approx([0.9, 0.9], abs=1e-15) and lam == pytest.approx(0.9, abs=1e-15)
    # A cap binds: the other subsystem makes up for it.
    _, p = path_specification(np.zeros(2), np.array([1.0, 0.5]), 0.45)  # type: ignore[misc]
    assert p == pytest.approx([0.9, 0.5], abs=1e-15)
    # An estimate above the level stays where it is.
    _, p = path_specification(np.array([0.99, 0.0]), np.ones(2), 0.5)  # type: ignore[misc]
    assert p == pytest.approx([0.99, 0.5 / 0.99], abs=1e-15)
    assert path_specification(np.zeros(2), np.array([0.9, 0.9]), 0.82) is None
    # The product always meets the threshold in floating point.
    for t in np.linspace(0.01, 0.999, 97):
        _, p = path_specification(np.zeros(7), np.ones(7), float(t))  # type: ignore[misc]
        v = 1.0
        for q in p[::-1]:
            v = q * v
        assert v >= t


def _brute_force(problem: SynthesisProblem) -> float:
    """min over all simple paths of the path's convex optimum (DFS; a reference)."""
    if problem.threshold <= 0.0:
        return 0.0  # met by any specification
    graph = _Graph(problem)
    lower, upper = problem.lower[graph.sub], problem.upper[graph.sub]
    out: dict[int, list[int]] = {}
    for e, s in enumerate(graph.src.tolist()):
        out.setdefault(s, []).append(e)
    best = math.inf

    def dfs(state: int, path: list[int], visited: set[int]) -> None:
        nonlocal best
        if state == graph.goal:
            sol = path_specification(lower[path], upper[path], problem.threshold)
            if sol is not None:
                best = min(best, float(np.sum(sol[1] - lower[path])))
            return
        for e in out.get(state, []):
            t = int(graph.dst[e])
            if t not in visited:
                dfs(t, [*path, e], visited | {t})

    dfs(graph.source, [], {graph.source})
    return best


@st.composite
def problems(draw: st.DrawFn, max_locations: int = 6, max_subsystems: int = 10) -> SynthesisProblem:
    spec: Model = draw(random_specs(max_locations=max_locations, max_subsystems=max_subsystems))
    hlm = build_hlm(spec)
    n = len(hlm.subsystems)
    unit = st.floats(0.0, 1.0, allow_nan=False, allow_subnormal=False)
    lower = np.array([draw(unit) if draw(st.booleans()) else 0.0 for _ in range(n)])
    upper = np.array([max(lo, draw(unit)) if draw(st.booleans()) else 1.0 for lo in lower])
    capped = upper < 1.0
    best = max_reach_graph(hlm, upper).value
    threshold = draw(st.floats(0.0, 1.0)) * best if best > 0 else 0.0
    if draw(st.integers(0, 9)) == 0:
        threshold = min(1.0, best + 0.05)  # sometimes infeasible
    return SynthesisProblem(hlm=hlm, threshold=threshold, lower=lower, upper=upper, capped=capped,
                            estimated=lower > 0)


@given(problems())
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_exact_equals_brute_force(problem: SynthesisProblem) -> None:
    r = solve_exact(problem)
    ref = _brute_force(problem)
    if not math.isfinite(ref):
        assert r.status == "infeasible"
        assert r.predicted < problem.threshold
        return
    assert r.status == "optimal"
    assert r.objective == pytest.approx(ref, abs=1e-9)
    assert r.bound <= r.objective + 1e-12 and r.objective - r.bound <= 1e-9
    assert r.spec is not None
    assert np.all(r.spec >= problem.lower) and np.all(r.spec <= problem.upper)
    # Re-verified by the reachability module, with no tolerance.
    assert max_reach_graph(problem.hlm, r.spec).value >= problem.threshold
    assert r.predicted >= problem.threshold


@requires_synthesis
@given(problems(max_locations=4, max_subsystems=6))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_branch_and_bound_agrees_with_exact(problem: SynthesisProblem) -> None:
    from verification.mccormick import solve_branch_and_bound

    exact = solve_exact(problem)
    bb = solve_branch_and_bound(problem, time_limit=10.0, seed_incumbent=False)
    if exact.status == "infeasible":
        assert bb.status == "infeasible"
        return
    # The branch-and-bound's bound is valid whether or not it finished...
    assert bb.bound <= exact.objective + 1e-6 * max(1.0, exact.objective)
    if bb.status == "optimal":
        # ...and where it finishes, both solvers agree.
        assert bb.objective == pytest.approx(exact.objective, abs=1e-6 * max(1.0, exact.objective))
        assert bb.spec is not None and max_reach_graph(problem.hlm, bb.spec).value >= problem.threshold


@requires_synthesis
def test_branch_and_bound_on_table1() -> None:
    from verification.mccormick import solve_branch_and_bound

    hlm = load_hlm(str(MODELS / "labyrinth_6e5_steps.yaml"))
    problem = SynthesisProblem.from_model(hlm, 0.95)
    bb = solve_branch_and_bound(problem, seed_incumbent=False)
    assert bb.status == "optimal" and bb.relative_gap <= 1e-6
    assert bb.route == ("c0", "c4", "c5", "c9")
    assert bb.objective == pytest.approx(2 * SQRT_95, abs=1e-9)


@requires_synthesis
def test_branch_and_bound_reports_limits() -> None:
    from verification.mccormick import solve_branch_and_bound

    hlm = load_hlm(str(MODELS / "labyrinth_1e6_steps.yaml"))
    bb = solve_branch_and_bound(SynthesisProblem.from_model(hlm, 0.95), node_limit=20, seed_incumbent=False)
    assert bb.status == "limit"
    assert bb.gap > 0 and bb.describe().startswith("not proven optimal, gap ")


@requires_synthesis
def test_pyomo_model_holds_the_exact_solution() -> None:
    import pyomo.environ as pyo

    hlm = load_hlm(str(MODELS / "labyrinth_1e6_steps.yaml"))
    problem = SynthesisProblem.from_model(hlm, 0.95)
    r = solve_exact(problem)
    assert r.spec is not None
    m = synthesis_model(problem)
    assert len(m.flow) == sum(s.kind == "inner" for s in hlm.states)
    assert len(m.X) == hlm.choice_state.size
    # Occupancy of the route: each route state is entered with the product so far.
    for c in range(len(hlm.subsystems)):
        m.P[c].value = float(r.spec[c])
    for k in m.K:
        m.X[k].value = 0.0
    flow, s = 1.0, hlm.initial
    for c in hlm.route(r.policy):
        k = next(k for k in m.K if hlm.choice_state[k] == s and hlm.choice_subsystem[k] == c)
        m.X[k].value = flow
        flow *= float(r.spec[c])
        s = hlm.succ[c]
    for con in m.component_data_objects(pyo.Constraint):
        body = pyo.value(con.body)
        if con.lower is not None:
            assert body >= pyo.value(con.lower) - 1e-12, con.name
        if con.upper is not None:
            assert body <= pyo.value(con.upper) + 1e-12, con.name
    assert pyo.value(m.spec_size) == pytest.approx(r.objective, abs=1e-12)


def test_infeasible_names_best_probability_and_caps(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                    ) -> None:
    text = (MODELS / "labyrinth_1e6_steps.yaml").read_text().replace(
        "    success_prob: 0.57\n", "    success_prob: 0.57\n    max_success_prob: 0.9\n")
    path = tmp_path / "capped.yaml"
    path.write_text(text)
    hlm = load_hlm(str(path))
    r = synthesize(hlm, 0.95)
    assert r.status == "infeasible" and r.spec is None
    assert r.predicted == pytest.approx(0.9, abs=1e-15)  # the safe route under caps: c11 <= 0.9
    assert r.binding_caps == ("c11",)
    assert main([str(path), "--synthesize", "--threshold", "0.95"]) == 1
    out = capsys.readouterr().out
    assert "the best achievable probability under the caps is 0.9 (binding caps: c11)" in out


def test_cli_synthesize_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(MODELS / "labyrinth_1e6_steps.yaml"), "--synthesize", "--threshold", "0.95",
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    syn = doc["synthesis"]
    assert syn["status"] == "optimal" and syn["route"] == ["c1", "c3", "c8", "c10", "c11"]
    rows = {r["name"]: r for r in syn["subsystems"]}
    assert rows["c4"] == {"name": "c4", "estimate": 0.88, "cap": 0.88, "required": 0.88, "used": False,
                          "route_step": None}
    assert rows["c8"]["required"] == pytest.approx(FIFTH_ROOT_95, abs=1e-12)
    assert syn["predicted_probability"] >= 0.95
    # The check with the current estimates fails; the decomposition exists.
    assert doc["check"]["holds"] is False


def test_cli_synthesize_needs_threshold(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(MODELS / "labyrinth_6e5_steps.yaml"), "--synthesize"]) == 2
    assert "--synthesize needs a threshold" in capsys.readouterr().err


def test_cli_synthesize_without_estimates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "untrained.yaml"
    path.write_text((MODELS / "two_rooms_cycle.yaml").read_text().replace(", success_prob: 0.4", ""))
    assert main([str(path), "--synthesize"]) == 0  # the file's threshold 0.45
    out = capsys.readouterr().out
    assert "not checked: no success estimate for a_goal" in out
    assert "route: " in out


def test_unknown_solver_names_are_rejected_with_the_choices() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth_1e6_steps.yaml"))
    expected = "unknown solver 'mccormick'; expected one of exact, minlp"
    with pytest.raises(ParameterError, match=re.escape(expected)):
        synthesize(hlm, 0.95, solver="mccormick")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=re.escape("unknown solver 'exakt'; did you mean 'exact'?")):
        synthesize(hlm, 0.95, solver="exakt")  # type: ignore[arg-type]


def test_minlp_is_independent_unless_seeded(capsys: pytest.CaptureFixture[str]) -> None:
    """--solver minlp no longer starts from the exact solver's answer unless --seed-minlp says so."""
    pytest.importorskip("highspy")
    model = str(MODELS / "labyrinth_6e5_steps.yaml")
    assert main([model, "--threshold", "0.95", "--synthesize", "--solver", "minlp"]) == 0
    assert "(minlp solver," in capsys.readouterr().out
    assert main([model, "--threshold", "0.95", "--synthesize", "--solver", "minlp", "--seed-minlp"]) == 0
    assert "(minlp (seeded by exact) solver," in capsys.readouterr().out
    assert main([model, "--threshold", "0.95", "--synthesize", "--seed-minlp"]) == 2


@requires_synthesis
@pytest.mark.parametrize("name", ["labyrinth_1e6_steps.yaml", "continuous_labyrinth.yaml"])
def test_bilinear_form_built_directly_is_the_pyomo_programs(name: str) -> None:
    """mccormick.bilinear_form (no Pyomo) states the program read_bilinear reads from synthesis_model."""
    from verification.mccormick import BilinearForm, bilinear_form, read_bilinear

    hlm = load_hlm(str(MODELS / name))
    problem = SynthesisProblem.from_model(hlm, 0.95)
    direct, p_cols = bilinear_form(problem)
    model = synthesis_model(problem)
    read = read_bilinear(model)
    # The direct form's column of each Pyomo variable, by name.
    names = {v: i for i, v in enumerate(direct.variables)}
    to_direct = np.array([names[v.name] for v in read.variables])
    assert sorted(to_direct.tolist()) == list(range(direct.n_vars))
    assert [names[model.P[c].name] for c in range(len(hlm.subsystems))] == p_cols.tolist()
    np.testing.assert_array_equal(direct.lower[to_direct], read.lower)
    np.testing.assert_array_equal(direct.upper[to_direct], read.upper)
    pairs_read = {tuple(sorted(to_direct[list(pq)].tolist())) for pq in read.pairs}
    pairs_direct = {tuple(sorted(pq.tolist())) for pq in direct.pairs}
    assert pairs_read == pairs_direct and len(pairs_direct) == len(direct.pairs)

    def rows(f: BilinearForm, cols: np.ndarray) -> set[tuple[object, ...]]:
        """Each row as (bounds, {variable or product: coefficient}) in the direct form's columns."""
        key: list[tuple[object, ...]]
        key = [("v", int(c)) for c in cols] + [
            ("w", *sorted(cols[list(pq)].tolist())) for pq in f.pairs]
        out: set[tuple[object, ...]] = set()
        for r in range(f.matrix.shape[0]):
            row = f.matrix.getrow(r)
            terms = frozenset((key[j], float(a)) for j, a in zip(row.indices, row.data, strict=True))
            out.add((float(f.row_lower[r]), float(f.row_upper[r]), terms))
        return out

    assert rows(read, to_direct) == rows(direct, np.arange(direct.n_vars))
    np.testing.assert_array_equal(direct.cost[:direct.n_vars][to_direct], read.cost[:read.n_vars])
    assert direct.offset == pytest.approx(read.offset, abs=1e-12)
