"""Gurobi and SCIP on the decomposition problem: agreement with our exact solver,
the formulation against the Pyomo model, threshold shortfall, errors."""

from __future__ import annotations

import math
import re
import sys
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hlm import build_hlm, load_hlm
from hlm.build import HighLevelModel
from hlm.errors import MissingDependencyError
from hlm.model import Condition, Model, Subsystem
from tests.conftest import MODELS
from tests.strategies import random_specs
from verification.exact_synthesis import solve_exact
from verification.external_solvers import (
    ExternalResult,
    ExternalSolver,
    bound_violation,
    is_available,
    solve_external,
    threshold_shortfall,
)
from verification.reachability import max_reach_graph
from verification.synthesis import SynthesisProblem, SynthesisResult, synthesis_model
from verification.synthesis_problem import program_rows

requires_gurobi = pytest.mark.skipif(not is_available("gurobi"),
                                     reason="needs gurobipy: pip install gurobipy")
requires_scip = pytest.mark.skipif(not is_available("scip"),
                                   reason="needs pyscipopt: pip install pyscipopt")
SOLVERS = [pytest.param("gurobi", marks=requires_gurobi), pytest.param("scip", marks=requires_scip)]
REL_TOL = 1e-5
TIME_LIMIT = 5.0


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(1.0, abs(b))


@st.composite
def problems(draw: st.DrawFn, max_locations: int = 7, max_subsystems: int = 14) -> SynthesisProblem:
    """Random HLMs (tests/strategies.py) with random estimates, caps and thresholds."""
    spec: Model = draw(random_specs(max_locations=max_locations, max_subsystems=max_subsystems))
    hlm = build_hlm(spec)
    n = len(hlm.subsystems)
    unit = st.floats(0.0, 1.0, allow_nan=False, allow_subnormal=False)
    lower = np.array([draw(st.floats(0.0, 0.9)) if draw(st.booleans()) else 0.0 for _ in range(n)])
    upper = np.array([max(lo, draw(unit)) if draw(st.booleans()) else 1.0 for lo in lower])
    best = max_reach_graph(hlm, upper).value
    threshold = draw(st.floats(0.05, 1.0)) * best
    # The solvers' feasibility tolerance is 1e-6: thresholds below it are met by p = lower in
    # their arithmetic (and T = 0 meets the X <= 1 issue of the xfail test below), and an
    # infeasible threshold needs a margin above the best probability.
    if best <= 0.99 and (threshold < 1e-3 or draw(st.integers(0, 7)) == 0):
        threshold = min(1.0, best + 0.05)  # infeasible
    assume(threshold >= 1e-3)
    return SynthesisProblem(hlm=hlm, threshold=threshold, lower=lower, upper=upper,
                            capped=upper < 1.0, estimated=lower > 0)


def _paper_problems() -> dict[str, SynthesisProblem]:
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    zero = dict.fromkeys(hlm.subsystems, 0.0)
    first = {**zero, "c5": 1.0, "c9": 1.0, "c11": 0.57}
    second = {**first, "c0": 0.95, "c4": 0.88}
    return {
        "unrefined": SynthesisProblem.unrefined(hlm, 0.95),
        "table1-1": SynthesisProblem.from_model(hlm, 0.95, estimates=first),
        "table1-2": SynthesisProblem.from_model(hlm, 0.95, estimates=second, caps={"c4": 0.88}),
    }


@pytest.mark.parametrize("solver", SOLVERS)
@given(problem=problems())
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_agrees_with_exact(solver: ExternalSolver, problem: SynthesisProblem) -> None:
    exact = solve_exact(problem)
    theirs = solve_external(problem, solver, time_limit=TIME_LIMIT)
    assert theirs.status != "error", theirs.message
    if exact.status == "infeasible":
        assert theirs.status in ("infeasible", "limit"), theirs.describe()
        return
    assert theirs.status != "infeasible", theirs.describe()
    # Their bound is valid (to their tolerances) whether or not they finished...
    assert theirs.bound <= exact.objective + REL_TOL * max(1.0, exact.objective)
    if theirs.status == "optimal":
        # ...and where they finish, they are not worse than the optimum...
        assert theirs.objective <= exact.objective + REL_TOL * max(1.0, exact.objective), \
            (theirs.describe(), exact.describe())
        # ...and not better than the optimum at the threshold their P values really meet:
        # a solution below the optimum must miss the threshold (their feasibility tolerance
        # along a product of k values moves the objective by up to dSum/dT times it).
        _assert_not_below_optimum(problem, theirs, exact)


def _assert_not_below_optimum(problem: SynthesisProblem, theirs: ExternalResult,
                              exact: SynthesisResult) -> None:
    assert theirs.spec is not None
    clipped = np.clip(theirs.spec, problem.lower, problem.upper)
    shortfall = threshold_shortfall(problem, clipped)
    assert shortfall <= 1e-4, theirs.describe()
    met = replace(problem, threshold=problem.threshold - shortfall)
    optimum = exact if shortfall == 0.0 else solve_exact(met)
    assert optimum.status == "optimal"
    assert problem.objective(clipped) >= optimum.objective - 1e-9 * max(1.0, optimum.objective), \
        (theirs.describe(), f"threshold met {met.threshold!r}", optimum.describe())


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("name", ["unrefined", "table1-1", "table1-2"])
def test_paper_instances_shortfall(solver: ExternalSolver, name: str,
                                   record_property: pytest.RecordProperty) -> None:
    """Ours meets the threshold exactly; theirs is recorded, not asserted (tolerances)."""
    problem = _paper_problems()[name]
    exact = solve_exact(problem)
    assert exact.spec is not None
    assert threshold_shortfall(problem, exact.spec) == 0.0
    assert bound_violation(problem, exact.spec) == 0.0
    closed_form = {"unrefined": 4 * 0.95**0.25, "table1-1": 2 * math.sqrt(0.95),
                   "table1-2": 5 * 0.95**0.2 - 0.57}[name]
    assert exact.objective == pytest.approx(closed_form, abs=1e-12)
    theirs = solve_external(problem, solver, time_limit=30.0)
    assert theirs.status == "optimal", theirs.describe()
    assert theirs.spec is not None
    assert _rel(theirs.objective, exact.objective) <= REL_TOL
    shortfall = threshold_shortfall(problem, theirs.spec)
    record_property(f"{solver}_{name}_shortfall", shortfall)
    record_property(f"{solver}_{name}_bound_violation", bound_violation(problem, theirs.spec))
    print(f"{solver} {name}: shortfall {shortfall:.3g}, "
          f"bound violation {bound_violation(problem, theirs.spec):.3g}")
    assert shortfall <= 1e-4  # a tolerance effect, not a wrong answer


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_paper_instance(solver: ExternalSolver) -> None:
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    # Every route to the goal ends in c9 or c11, both capped at 0.9.
    problem = SynthesisProblem.from_model(hlm, 0.95, estimates={"c9": 0.5, "c11": 0.5},
                                          caps={"c9": 0.9, "c11": 0.9})
    assert solve_exact(problem).status == "infeasible"
    theirs = solve_external(problem, solver, time_limit=TIME_LIMIT)
    assert theirs.status == "infeasible", theirs.describe()
    assert theirs.spec is None and theirs.bound == math.inf


def _trapped_loop() -> SynthesisProblem:
    """L0's only subsystem loops back to L0 with p >= 0.5; the goal is unreachable; T = 0."""
    conditions = {name: Condition(name, (name,)) for name in ("L0", "L1", "G")}
    subs = (Subsystem("c0", ("L0",), "L0", 10, 0.5), Subsystem("c1", ("L1",), "G", 10, 0.5))
    hlm = build_hlm(Model(name="loop", initial="L0", target="G", conditions=conditions,
                              subsystems=subs))
    return SynthesisProblem(hlm=hlm, threshold=0.0, lower=np.array([0.5, 0.0]), upper=np.ones(2),
                            capped=np.zeros(2, dtype=bool), estimated=np.array([True, False]))


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.xfail(strict=True, reason="synthesis_model bounds X by 1, but flow x0 (1 - p0) = 1 with "
                                       "p0 >= 0.5 needs x0 >= 2: the program is infeasible although "
                                       "T = 0 is met by p = lower")
def test_trivial_threshold_with_forced_loop(solver: ExternalSolver) -> None:
    problem = _trapped_loop()
    exact = solve_exact(problem)
    assert exact.status == "optimal" and exact.objective == 0.0
    theirs = solve_external(problem, solver, time_limit=TIME_LIMIT)
    assert theirs.status == "optimal", theirs.describe()


@given(problem=problems(), data=st.data())
@settings(max_examples=30, deadline=None)
def test_rows_are_the_pyomo_model(problem: SynthesisProblem, data: st.DataObject) -> None:
    """The rows the external solvers get evaluate like synthesis_model's constraints."""
    import pyomo.environ as pyo

    model = synthesis_model(problem)
    rows = program_rows(problem)
    unit = st.floats(0.0, 1.0, allow_nan=False)
    p = np.array([data.draw(unit) for _ in range(rows.n_sub)])
    x = np.array([data.draw(unit) for _ in rows.choice_subsystem])
    for c in model.C:
        model.P[c].set_value(float(p[c]), skip_validation=True)
    for k in model.K:
        model.X[k].set_value(float(x[k]), skip_validation=True)
    cc = np.array(rows.choice_subsystem, dtype=np.int64)
    px = p[cc] * x
    ours = [float(np.sum(x[out]) - np.sum(px[into])) - rhs for out, into, rhs in rows.flow]
    pyomo_rows = [pyo.value(con.body) - pyo.value(con.upper) for con in model.flow.values()]
    assert ours == pytest.approx(pyomo_rows, abs=1e-12)
    assert float(np.sum(px[rows.task])) == pytest.approx(pyo.value(model.task.body), abs=1e-12)
    assert len(rows.flow) == len(model.flow)


def test_threshold_shortfall_reports() -> None:
    problem = _paper_problems()["unrefined"]
    hlm = problem.hlm
    spec = np.zeros(len(hlm.subsystems))
    route = [hlm.index[n] for n in ("c0", "c4", "c5", "c9")]
    spec[route] = 0.95**0.25
    assert threshold_shortfall(problem, spec) <= 1e-15
    spec[route[0]] = 0.9  # the route now gives 0.9 * 0.95**0.75
    assert threshold_shortfall(problem, spec) == pytest.approx(0.95 - 0.9 * 0.95**0.75, abs=1e-15)
    # Values a little outside [0, 1] (solver tolerances) are clipped, not rejected.
    spec[1] = -1e-9
    spec[route[1]] = 1.0 + 1e-9
    assert bound_violation(problem, spec) == pytest.approx(1e-9)
    assert threshold_shortfall(problem, spec) == pytest.approx(0.95 - 0.9 * 0.95**0.5, abs=1e-15)


def _chain(n: int) -> HighLevelModel:
    """L0 -> L1 -> ... -> G: n subsystems, one route."""
    locs = [f"L{i}" for i in range(n)]
    conditions = {name: Condition(name, (name,)) for name in [*locs, "G"]}
    subs = tuple(Subsystem(f"c{i}", (locs[i],), locs[i + 1] if i + 1 < n else "G", 10, 0.5)
                 for i in range(n))
    return build_hlm(Model(name="chain", initial="L0", target="G", conditions=conditions,
                               subsystems=subs))


@requires_gurobi
def test_gurobi_size_limit_is_an_error_status() -> None:
    problem = SynthesisProblem.unrefined(_chain(150), 0.5)
    theirs = solve_external(problem, "gurobi", time_limit=TIME_LIMIT)
    if theirs.status == "error":  # the free pip license: 200 variables with quadratic constraints
        assert theirs.message.startswith("size limit: ")
        assert theirs.spec is None and "error: size limit" in theirs.describe()
    else:  # pragma: no cover - a full license
        assert theirs.status == "optimal"
        assert _rel(theirs.objective, 150 * 0.5 ** (1 / 150)) <= REL_TOL


@pytest.mark.parametrize(("solver", "module"), [("gurobi", "gurobipy"), ("scip", "pyscipopt")])
def test_missing_dependency(solver: ExternalSolver, module: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # makes `import module` raise ImportError
    problem = _paper_problems()["unrefined"]
    with pytest.raises(MissingDependencyError,
                       match=re.escape(f"needs the '{module}' package") + ".*"
                       + re.escape("pip install 'hlm-toolkit[compare]'")):
        solve_external(problem, solver)


def test_unknown_solver() -> None:
    with pytest.raises(ValueError, match=re.escape("unknown solver 'cplex'")):
        solve_external(_paper_problems()["unrefined"], "cplex")  # type: ignore[arg-type]
