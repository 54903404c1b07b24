"""The decomposition problem solved by general-purpose global solvers: Gurobi and SCIP.

These are for comparison with :mod:`verification.exact_synthesis` and
:mod:`verification.mccormick`, not for production use. Both solvers get the
program of :func:`verification.synthesis.synthesis_model` (equations (1)-(5)
of the paper, or (6)-(8) with bounds), built the same way, row by row:

    min  sum_c (P_c - lower_c)
    s.t. sum_{k out of s} X_k - sum_{k into s} P_{c(k)} X_k = [s = s_init]   for every inner HLM state s
         sum_{k into goal} P_{c(k)} X_k >= T
         0 <= X_k <= 1,  lower_c <= P_c <= upper_c

with one X per (state, subsystem) choice k of ``hlm.choice_state`` /
``hlm.choice_subsystem`` ("k into s": succ(c(k)) = s). Gurobi solves it as a
nonconvex quadratically constrained program (``NonConvex=2``), SCIP as a
nonlinear program; both stop at a relative gap of 1e-6 or a time limit.

Two caveats the results carry:

* Their values satisfy the constraints only to the solvers' feasibility
  tolerances (1e-6 by default for both), which add up along a path: the
  returned p may miss the threshold by a few 1e-6 when recomputed exactly.
  :func:`threshold_shortfall` measures by how much (it reports, it does not
  raise, unlike :func:`verification.synthesis.verify_spec`).
* The free pip license of gurobipy solves models of at most 200 variables
  once a quadratic constraint is present (here: subsystems + choices, so
  about 100 subsystems). Beyond that Gurobi raises error 10010, returned as
  status ``error`` with the message ``size limit: ...``.

Both back ends are imported lazily; a missing one raises
:class:`hlm.errors.MissingDependencyError`.
"""

from __future__ import annotations

import importlib
import importlib.util
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from hlm.errors import MissingDependencyError
from verification.synthesis import SynthesisProblem
from verification.synthesis_problem import ProgramRows, program_rows

ExternalStatus = Literal["optimal", "infeasible", "limit", "error"]
ExternalSolver = Literal["gurobi", "scip"]
SOLVERS: tuple[ExternalSolver, ...] = ("gurobi", "scip")
_MODULES = {"gurobi": "gurobipy", "scip": "pyscipopt"}
GUROBI_SIZE_LIMIT_ERRNO = 10010
"""gurobipy's error number for "Model too large for size-limited license"."""


@dataclass(frozen=True)
class ExternalResult:
    """What an external solver returned for a decomposition problem.

    Attributes:
        solver: ``gurobi`` or ``scip``.
        status: ``optimal`` (relative gap within the requested one),
            ``infeasible`` (the solver proved that no specification meets the
            threshold), ``limit`` (stopped by the time limit: not proven
            optimal; ``spec`` is its incumbent, if any) or ``error`` (the
            solver refused or failed; see ``message``).
        objective: sum_c (spec_c - lower_c) as the solver reports it (inf without a solution).
        bound: The solver's lower bound on the optimum (inf when infeasible, nan on error).
        spec: The solver's P values in subsystem order (read-only), or None.
        seconds: Wall time of building and solving the model.
        solver_seconds: The solver's own run time (``Runtime`` / ``getSolvingTime``).
        nodes: Branch-and-bound nodes the solver explored.
        message: The solver's status name, or its error message.
    """

    solver: ExternalSolver
    status: ExternalStatus
    objective: float
    bound: float
    spec: np.ndarray | None = field(repr=False)
    seconds: float
    solver_seconds: float = 0.0
    nodes: int = 0
    message: str = ""

    @property
    def gap(self) -> float:
        """objective - bound (nan without both)."""
        if self.spec is None or not np.isfinite(self.bound):
            return float("nan")
        return self.objective - self.bound

    @property
    def relative_gap(self) -> float:
        """gap / max(1, |objective|), as :class:`verification.synthesis.SynthesisResult` reports it."""
        return self.gap / max(1.0, abs(self.objective))

    def describe(self) -> str:
        """One line: status, objective and gap, or the error."""
        if self.status == "error":
            return f"{self.solver}: error: {self.message}"
        if self.status == "infeasible":
            return f"{self.solver}: infeasible ({self.message})"
        head = "optimal" if self.status == "optimal" else f"not proven optimal ({self.message})"
        if self.spec is None:
            return f"{self.solver}: {head}, no solution found, bound {self.bound:.10g}"
        return f"{self.solver}: {head}: objective {self.objective:.10g}, gap {self.gap:.3g}"


def is_available(solver: ExternalSolver) -> bool:
    """Whether the solver's Python package can be imported (without importing it)."""
    return importlib.util.find_spec(_MODULES[solver]) is not None


def _import(solver: ExternalSolver) -> Any:
    try:
        return importlib.import_module(_MODULES[solver])
    except ImportError:
        raise MissingDependencyError(_MODULES[solver], "compare") from None


def solve_gurobi(problem: SynthesisProblem, *, time_limit: float | None = 60.0,
                 rel_gap: float = 1e-6, seed: int = 0, threads: int | None = None) -> ExternalResult:
    """The decomposition problem by Gurobi's nonconvex MIQCP solver (``NonConvex=2``).

    Args:
        problem: The decomposition problem.
        time_limit: Seconds (Gurobi's ``TimeLimit``), or None for no limit.
        rel_gap: Gurobi's ``MIPGap`` (relative).
        seed: Gurobi's ``Seed``.
        threads: Gurobi's ``Threads`` (None: Gurobi's default).

    Returns:
        The result; a license size limit or another Gurobi error gives status ``error``.

    Raises:
        MissingDependencyError: gurobipy is not installed.
    """
    gp = _import("gurobi")
    t0 = time.perf_counter()
    rows = program_rows(problem)
    env = gp.Env(empty=True)
    env.setParam("OutputFlag", 0)
    try:
        env.start()
        model = gp.Model("decomposition", env=env)
        try:
            return _gurobi_solve(gp, model, problem, rows, t0, time_limit=time_limit,
                                 rel_gap=rel_gap, seed=seed, threads=threads)
        finally:
            model.dispose()
    except gp.GurobiError as exc:
        message = str(exc.message)
        if exc.errno == GUROBI_SIZE_LIMIT_ERRNO:
            message = f"size limit: {message}"
        return ExternalResult(solver="gurobi", status="error", objective=float("nan"),
                              bound=float("nan"), spec=None, seconds=time.perf_counter() - t0,
                              message=message)
    finally:
        env.dispose()


def _gurobi_solve(gp: Any, model: Any, problem: SynthesisProblem, rows: ProgramRows, t0: float, *,
                  time_limit: float | None, rel_gap: float, seed: int, threads: int | None
                  ) -> ExternalResult:
    grb = gp.GRB
    lower, upper = problem.lower.tolist(), problem.upper.tolist()
    p = [model.addVar(lb=lower[c], ub=upper[c], name=f"P[{c}]") for c in range(rows.n_sub)]
    x = [model.addVar(lb=0.0, ub=1.0, name=f"X[{k}]") for k in range(len(rows.choice_subsystem))]
    cc = rows.choice_subsystem

    def products(choices: list[int], coef: float) -> Any:
        q = gp.QuadExpr()
        q.addTerms([coef] * len(choices), [p[cc[k]] for k in choices], [x[k] for k in choices])
        return q

    for i, (out, into, rhs) in enumerate(rows.flow):
        lin = gp.LinExpr([1.0] * len(out), [x[k] for k in out])
        if into:
            model.addQConstr(lin + products(into, -1.0) == rhs, name=f"flow[{i}]")
        else:
            model.addLConstr(lin, grb.EQUAL, rhs, name=f"flow[{i}]")
    model.addQConstr(products(rows.task, 1.0) >= problem.threshold, name="task")
    model.setObjective(gp.LinExpr([1.0] * rows.n_sub, p) - float(np.sum(problem.lower)), grb.MINIMIZE)
    model.Params.NonConvex = 2
    model.Params.MIPGap = rel_gap
    model.Params.Seed = seed
    if time_limit is not None:
        model.Params.TimeLimit = time_limit
    if threads is not None:
        model.Params.Threads = threads
    model.optimize()
    code = int(model.Status)
    names = {getattr(grb, n): n for n in ("OPTIMAL", "INFEASIBLE", "INF_OR_UNBD", "UNBOUNDED",
                                          "TIME_LIMIT", "NODE_LIMIT", "ITERATION_LIMIT",
                                          "SOLUTION_LIMIT", "INTERRUPTED", "NUMERIC", "SUBOPTIMAL",
                                          "WORK_LIMIT", "MEM_LIMIT")
             if hasattr(grb, n)}
    name = names.get(code, f"status {code}")
    status: ExternalStatus
    if code == grb.OPTIMAL:
        status = "optimal"
    elif code in (grb.INFEASIBLE, grb.INF_OR_UNBD):
        status = "infeasible"
    elif code in (grb.NUMERIC, grb.UNBOUNDED):
        status = "error"
    else:
        status = "limit"
    spec = None
    objective = float("inf")
    if int(model.SolCount) > 0:
        spec = np.array([v.X for v in p], dtype=np.float64)
        spec.setflags(write=False)
        objective = float(model.ObjVal)
    bound = float("inf") if status == "infeasible" else float(model.ObjBound)
    return ExternalResult(solver="gurobi", status=status, objective=objective, bound=bound,
                          spec=spec, seconds=time.perf_counter() - t0,
                          solver_seconds=float(model.Runtime), nodes=int(model.NodeCount),
                          message=name)


def solve_scip(problem: SynthesisProblem, *, time_limit: float | None = 60.0,
               rel_gap: float = 1e-6, seed: int = 0) -> ExternalResult:
    """The decomposition problem by SCIP's spatial branch-and-bound (pyscipopt).

    Args:
        problem: The decomposition problem.
        time_limit: Seconds (SCIP's ``limits/time``), or None for no limit.
        rel_gap: SCIP's ``limits/gap`` (relative); reaching it counts as optimal.
        seed: SCIP's ``randomization/randomseedshift``.

    Returns:
        The result.

    Raises:
        MissingDependencyError: pyscipopt is not installed.
    """
    scip = _import("scip")
    t0 = time.perf_counter()
    rows = program_rows(problem)
    model = scip.Model("decomposition")
    model.hideOutput()
    lower, upper = problem.lower.tolist(), problem.upper.tolist()
    p = [model.addVar(lb=lower[c], ub=upper[c], name=f"P[{c}]") for c in range(rows.n_sub)]
    x = [model.addVar(lb=0.0, ub=1.0, name=f"X[{k}]") for k in range(len(rows.choice_subsystem))]
    cc = rows.choice_subsystem
    quicksum = scip.quicksum
    for i, (out, into, rhs) in enumerate(rows.flow):
        lhs = quicksum(x[k] for k in out) - quicksum(p[cc[k]] * x[k] for k in into)
        model.addCons(lhs == rhs, name=f"flow[{i}]")
    model.addCons(quicksum(p[cc[k]] * x[k] for k in rows.task) >= problem.threshold, name="task")
    model.setObjective(quicksum(p) - float(np.sum(problem.lower)), "minimize")
    model.setParam("limits/gap", rel_gap)
    model.setParam("randomization/randomseedshift", seed)
    if time_limit is not None:
        model.setParam("limits/time", time_limit)
    model.optimize()
    name = str(model.getStatus())
    status: ExternalStatus
    if name in ("optimal", "gaplimit"):
        status = "optimal"
    elif name in ("infeasible", "inforunbd"):
        status = "infeasible"
    elif name == "unbounded":
        status = "error"
    else:
        status = "limit"
    spec = None
    objective = float("inf")
    if model.getNSols() > 0:
        best = model.getBestSol()
        spec = np.array([model.getSolVal(best, v) for v in p], dtype=np.float64)
        spec.setflags(write=False)
        objective = float(model.getSolObjVal(best))
    bound = float("inf") if status == "infeasible" else float(model.getDualbound())
    result = ExternalResult(solver="scip", status=status, objective=objective, bound=bound,
                            spec=spec, seconds=time.perf_counter() - t0,
                            solver_seconds=float(model.getSolvingTime()), nodes=int(model.getNNodes()),
                            message=name)
    model.freeProb()
    return result


def solve_external(problem: SynthesisProblem, solver: ExternalSolver, **options: Any) -> ExternalResult:
    """Dispatch to :func:`solve_gurobi` or :func:`solve_scip` (options passed through)."""
    if solver == "gurobi":
        return solve_gurobi(problem, **options)
    if solver == "scip":
        return solve_scip(problem, **options)
    raise ValueError(f"unknown solver '{solver}': expected one of {SOLVERS}")


def bound_violation(problem: SynthesisProblem, spec: np.ndarray) -> float:
    """How far spec leaves the box [lower, upper]: max over c of the excess, 0 inside."""
    below = np.max(problem.lower - spec, initial=0.0)
    above = np.max(spec - problem.upper, initial=0.0)
    return float(max(below, above))


def threshold_shortfall(problem: SynthesisProblem, spec: np.ndarray) -> float:
    """By how much spec misses the task: max(0, T - max_reach_graph(hlm, spec).value).

    Unlike :func:`verification.synthesis.verify_spec` this reports instead of
    raising. Solvers return values outside [lower, upper] by up to their
    tolerance (and outside [0, 1], which the reachability module rejects), so
    spec is first clipped into [lower, upper]; :func:`bound_violation` tells
    by how much it was outside. Clipping can only lower a value above its
    upper bound, so the shortfall is that of a specification within the bounds.
    """
    from verification.reachability import max_reach_graph

    clipped = np.clip(np.asarray(spec, dtype=np.float64), problem.lower, problem.upper)
    value = max_reach_graph(problem.hlm, clipped).value
    return max(0.0, problem.threshold - value)
