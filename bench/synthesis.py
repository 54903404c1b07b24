"""Benchmark: the decomposition problem, our two solvers against Gurobi and SCIP.

Instances:

* the paper's labyrinth (``models/labyrinth.yaml``): the unrefined problem
  (equations (1)-(5), :meth:`SynthesisProblem.unrefined`) and the two
  situations of Table 1 (estimates c5 = c9 = 1, c11 = 0.57, the others 0;
  then also c0 = 0.95 and c4 = 0.88 with c4 capped at 0.88), T = 0.95;
* grids of rooms, random DAGs and random cyclic HLMs (``bench/models.py``)
  of ``--sizes`` subsystems with random bounds (:func:`random_problem`):
  estimates ``lower ~ U[0, 0.9]`` for a random half, caps for a random 30 %
  (``upper ~ U[lower, 1]``, half of them at the estimate: budget spent), and
  a threshold that is a random fraction in [0.5, 0.95] of the best
  probability achievable under the caps; at ``--infeasible-sizes`` also
  instances whose threshold exceeds it (every subsystem into the goal capped
  at most 0.9).

Solvers: our exact solver (:func:`verification.exact_synthesis.solve_exact`,
fastest of up to ``--repeat`` runs), our McCormick branch-and-bound
(:func:`verification.mccormick.solve_branch_and_bound`) unseeded (its own
strength) and seeded with the exact solution (certification only), up to
``--bnb-max`` subsystems with a ``--bnb-time-limit``; Gurobi (``NonConvex=2``)
and SCIP (:mod:`verification.external_solvers`, relative gap 1e-6) where
importable, with a ``--time-limit``, SCIP up to ``--scip-max`` subsystems.
Gurobi's free pip license refuses models of more than 200 variables with
quadratic constraints (about 100 subsystems): reported as ``error: size limit``.

Columns: status, wall time (model building included), objective
sum(p - lower), gap (objective - bound; relative in brackets), verified
(our reachability recomputes the returned p, clipped into the bounds: ``yes``
or the shortfall below the threshold) and the time over Gurobi's on the same
instance. Objectives that differ from the exact solver's by more than 1e-6
(relative) among solvers that report ``optimal`` are flagged with ``!!!``, as
are exact runs over the targets (10 ms on the paper instances, 0.5 s at
5,000, 2 s at 50,000 and 2 s at 500,000 subsystems).

Once per run it also measures the cost of one node LP of the
branch-and-bound: the McCormick relaxation at the root of the paper's
second situation, solved by highspy directly (as verification.mccormick
does) and through Pyomo's appsi HiGHS interface, rebuilt per solve and
persistent with mutable envelope coefficients.

Usage::

    python bench/synthesis.py [--sizes 12,80,100,1000,5000,10500,50000]
        [--families grid,dag,cyclic] [--time-limit 20] [--exact-time-limit 150] [--bnb-time-limit 20]
        [--bnb-max 120] [--scip-max 5500] [--seed 0] [--json results.json] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import json
import math
import pstats
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, cast

import numpy as np

from hlm import build_hlm, load_hlm
from hlm.build import HighLevelModel
from models import FAMILIES, grid_of_rooms
from verification import external_solvers
from verification.exact_synthesis import solve_exact
from verification.mccormick import _LP, Propagator, read_bilinear, solve_branch_and_bound
from verification.reachability import max_reach_graph
from verification.synthesis import SynthesisProblem, SynthesisResult, synthesis_model

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SIZES = "12,80,100,1000,5000,10500,50000"
AGREEMENT = 1e-6
THRESHOLD = 0.95
TARGETS = {"paper": 0.010, 5000: 0.5, 50000: 2.0, 500000: 2.0}
"""Our exact solver's targets: seconds on the paper instances and at these subsystem counts."""


@dataclass
class Instance:
    """One decomposition problem of the benchmark."""

    name: str
    family: str
    size: int
    problem: SynthesisProblem = field(repr=False)
    expect_feasible: bool = True


@dataclass
class Run:
    """One solver on one instance."""

    instance: str
    family: str
    subsystems: int
    states: int
    solver: str
    status: str
    seconds: float = math.nan
    first_seconds: float = math.nan
    objective: float = math.nan
    bound: float = math.nan
    shortfall: float = math.nan
    clipped: float = 0.0
    clipped_objective: float = math.nan
    nodes: int = 0
    message: str = ""
    ratio: float = math.nan
    flags: list[str] = field(default_factory=list)

    @property
    def gap(self) -> float:
        return self.objective - self.bound

    @property
    def relative_gap(self) -> float:
        return self.gap / max(1.0, abs(self.objective))


def loud(msg: str) -> None:
    """Print a warning that stands out, on stdout and stderr."""
    line = f"!!! {msg}"
    print(line, flush=True)
    print(line, file=sys.stderr, flush=True)


# --- instances -------------------------------------------------------------------------------------


def paper_instances() -> list[Instance]:
    """The labyrinth: unrefined, and the two situations of the paper's Table 1."""
    hlm = load_hlm(str(ROOT / "models" / "labyrinth.yaml"))
    zero = dict.fromkeys(hlm.subsystems, 0.0)
    first = {**zero, "c5": 1.0, "c9": 1.0, "c11": 0.57}
    second = {**first, "c0": 0.95, "c4": 0.88}
    return [
        Instance("paper unrefined", "paper", 12, SynthesisProblem.unrefined(hlm, THRESHOLD)),
        Instance("paper table1-1", "paper", 12, SynthesisProblem.from_model(hlm, THRESHOLD, estimates=first)),
        Instance("paper table1-2", "paper", 12,
                 SynthesisProblem.from_model(hlm, THRESHOLD, estimates=second, caps={"c4": 0.88})),
    ]


def random_problem(hlm: HighLevelModel, rng: np.random.Generator, *, feasible: bool = True,
                   lower_frac: float = 0.5, lower_max: float = 0.9, cap_frac: float = 0.3,
                   threshold_frac: tuple[float, float] = (0.5, 0.95)) -> SynthesisProblem:
    """Random estimates and caps on an HLM, and a threshold that is (in)feasible under the caps.

    Args:
        hlm: The HLM.
        rng: Source of all randomness.
        feasible: Whether the threshold lies below the best probability under the caps
            (else above; every subsystem into the goal is then capped at most 0.9).
        lower_frac: Fraction of subsystems with an estimate ``U[0, lower_max]``.
        lower_max: Largest estimate.
        cap_frac: Fraction with a cap ``U[lower, 1]``; half of those (with an
            estimate) are capped at their estimate.
        threshold_frac: The threshold is ``U[threshold_frac] * best`` when feasible.
    """
    n = len(hlm.subsystems)
    estimated = rng.random(n) < lower_frac
    lower = np.where(estimated, rng.uniform(0.0, lower_max, n), 0.0)
    capped = rng.random(n) < cap_frac
    upper = np.where(capped, rng.uniform(lower, 1.0), 1.0)
    spent = capped & estimated & (rng.random(n) < 0.5)
    upper[spent] = lower[spent]
    if not feasible:
        into_goal = np.asarray(hlm.succ) == hlm.goal
        upper[into_goal] = np.minimum(upper[into_goal],
                                      np.maximum(lower[into_goal], rng.uniform(0.5, 0.9, n)[into_goal]))
        capped |= into_goal
    best = max_reach_graph(hlm, upper).value
    threshold = float(rng.uniform(*threshold_frac)) * best if feasible else best + 0.5 * (1.0 - best)
    return SynthesisProblem(hlm=hlm, threshold=threshold, lower=lower, upper=upper, capped=capped,
                            estimated=estimated)


def grid_at_least(n_subsystems: int, rng: np.random.Generator) -> Any:
    """The most nearly square grid of rooms with at least ``n_subsystems`` subsystems."""
    width = max(2, round((1 + math.sqrt(max(n_subsystems - 1, 0))) / 2))
    height = max(2, width - 1)
    while 2 * (width - 1) * height + 2 * width * (height - 1) + 1 < n_subsystems:
        height += 1
    return grid_of_rooms(width, height, rng)


def random_instance(family: str, size: int, seed: int, feasible: bool) -> Instance:
    """A random HLM of the family with random bounds; seeded by (seed, family, size, feasible)."""
    rng = np.random.default_rng([seed, list(FAMILIES).index(family), size, int(feasible)])
    spec = grid_at_least(size, rng) if family == "grid" else FAMILIES[family](size, rng)
    hlm = build_hlm(spec)
    problem = random_problem(hlm, rng, feasible=feasible)
    name = f"{family} {size}" + ("" if feasible else " infeasible")
    return Instance(name, family, size, problem, expect_feasible=feasible)


# --- solvers ---------------------------------------------------------------------------------------


def _verify(run: Run, problem: SynthesisProblem, spec: np.ndarray) -> None:
    run.shortfall = external_solvers.threshold_shortfall(problem, spec)
    run.clipped = external_solvers.bound_violation(problem, spec)
    run.clipped_objective = problem.objective(np.clip(spec, problem.lower, problem.upper))


def _from_ours(inst: Instance, solver: str, r: SynthesisResult) -> Run:
    hlm = inst.problem.hlm
    run = Run(inst.name, inst.family, len(hlm.subsystems), hlm.n_states, solver, r.status,
              seconds=r.seconds, first_seconds=r.seconds, nodes=r.iterations)
    if r.spec is not None:
        run.objective, run.bound = r.objective, r.bound
        _verify(run, inst.problem, r.spec)
    else:
        run.message = r.describe()
    return run


def _from_external(inst: Instance, r: external_solvers.ExternalResult) -> Run:
    hlm = inst.problem.hlm
    run = Run(inst.name, inst.family, len(hlm.subsystems), hlm.n_states, r.solver, r.status,
              seconds=r.seconds, first_seconds=r.seconds, nodes=r.nodes, message=r.message)
    if r.spec is not None:
        run.objective, run.bound = r.objective, r.bound
        _verify(run, inst.problem, r.spec)
    elif math.isfinite(r.bound):
        run.bound = r.bound
    return run


def run_exact(inst: Instance, repeat: int, budget: float, time_limit: float | None
              ) -> tuple[Run, SynthesisResult]:
    """Our exact solver: the fastest of up to ``repeat`` runs while they take under ``budget`` s."""
    first = solve_exact(inst.problem, time_limit=time_limit)
    times = [first.seconds]
    while len(times) < repeat and sum(times) < budget:
        times.append(solve_exact(inst.problem, time_limit=time_limit).seconds)
    run = _from_ours(inst, "exact", first)
    run.seconds, run.first_seconds = min(times), first.seconds
    return run, first


def target_of(inst: Instance) -> float | None:
    """The exact solver's time target for this instance, if the issue sets one."""
    if inst.family == "paper":
        return TARGETS["paper"]
    for size, seconds in TARGETS.items():
        if isinstance(size, int) and abs(len(inst.problem.hlm.subsystems) - size) <= 0.1 * size:
            return seconds
    return None


def profile_exact(inst: Instance, time_limit: float | None, top: int = 18) -> str:
    """cProfile of one exact solve, the ``top`` functions by cumulative time."""
    prof = cProfile.Profile()
    prof.enable()
    solve_exact(inst.problem, time_limit=time_limit)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(top)
    return out.getvalue()


def run_instance(inst: Instance, args: argparse.Namespace, available: list[str]) -> list[Run]:
    n_sub = len(inst.problem.hlm.subsystems)
    exact_run, exact = run_exact(inst, args.repeat, args.repeat_budget, args.exact_time_limit)
    runs = [exact_run]
    if exact.status == "infeasible" and inst.expect_feasible:
        loud(f"{inst.name}: the exact solver says infeasible, generated as feasible")
    target = target_of(inst)
    if target is not None and max(exact_run.seconds, exact_run.first_seconds) > target:
        exact_run.flags.append(f"over target {target:g} s")
        loud(f"{inst.name}: exact solver took {exact_run.seconds:.3g} s (first run "
             f"{exact_run.first_seconds:.3g} s), target {target:g} s")
        if args.profile:
            print(profile_exact(inst, args.exact_time_limit), flush=True)
    if n_sub <= args.bnb_max:
        for seeded in (False, True):
            r = solve_branch_and_bound(inst.problem, time_limit=args.bnb_time_limit, seed_incumbent=seeded)
            runs.append(_from_ours(inst, "bnb seeded" if seeded else "bnb", r))
    else:
        runs += [Run(inst.name, inst.family, n_sub, inst.problem.hlm.n_states, s, "skipped",
                     message=f"> {args.bnb_max} subsystems") for s in ("bnb", "bnb seeded")]
    for solver in available:
        if solver == "scip" and n_sub > args.scip_max:
            runs.append(Run(inst.name, inst.family, n_sub, inst.problem.hlm.n_states, solver, "skipped",
                            message=f"> {args.scip_max} subsystems"))
            continue
        ext = external_solvers.solve_external(inst.problem, cast(external_solvers.ExternalSolver, solver),
                                              time_limit=args.time_limit)
        runs.append(_from_external(inst, ext))
    compare(inst, exact_run, runs)
    return runs


def compare(inst: Instance, exact: Run, runs: list[Run]) -> None:
    """Flag disagreements with the exact solver, fill in the ratios to Gurobi."""
    gurobi = next((r for r in runs if r.solver == "gurobi" and r.status == "optimal"), None)
    for r in runs:
        if gurobi is not None and r.status not in ("skipped", "error"):
            r.ratio = r.seconds / gurobi.seconds
        if r is exact or r.status in ("skipped", "error"):
            continue
        if (exact.status == "infeasible") != (r.status == "infeasible") and r.status != "limit":
            r.flags.append(f"status {r.status} vs exact {exact.status}")
        if exact.status != "optimal":
            continue
        scale = max(1.0, abs(exact.objective))
        if r.status == "optimal" and abs(r.objective - exact.objective) > AGREEMENT * scale:
            why = []
            if r.shortfall > 0:
                why.append(f"its p misses T by {r.shortfall:.2g}")
            if r.clipped > 1e-12:
                why.append(f"its p leaves the bounds by {r.clipped:.2g}")
            r.flags.append(f"objective differs by {(r.objective - exact.objective) / scale:+.2g} (rel)"
                           + (f" ({', '.join(why)})" if why else ""))
        if math.isfinite(r.bound) and r.bound > exact.objective + AGREEMENT * scale:
            r.flags.append(f"bound {r.bound:.10g} above exact objective {exact.objective:.10g}")
        if r.shortfall == 0.0 and r.clipped_objective < exact.bound - 1e-9 * scale:
            r.flags.append(f"verified objective {r.clipped_objective:.10g} (clipped into the bounds) "
                           f"below exact bound {exact.bound:.10g}")
    for r in runs:
        for flag in r.flags:
            if not flag.startswith("over target"):
                loud(f"{inst.name} {r.solver}: {flag}")


# --- node LP: highspy directly vs Pyomo ------------------------------------------------------------


def pyomo_relaxation(form: Any, lower: np.ndarray, upper: np.ndarray) -> Any:
    """The McCormick relaxation of a bilinear form over a box, as a Pyomo model.

    Envelope coefficients are mutable Params (``uL``, ``uU``, ``vL``, ``vU``
    per product), so a persistent solver can move the box without a rebuild.
    """
    import pyomo.environ as pyo

    n, m = form.n_vars, form.pairs.shape[0]
    u, v = form.pairs[:, 0].tolist(), form.pairs[:, 1].tolist()
    model = pyo.ConcreteModel()
    model.V = pyo.Var(range(n), bounds=lambda _, j: (float(lower[j]), float(upper[j])))
    model.W = pyo.Var(range(m))
    model.K = pyo.RangeSet(0, m - 1)
    model.uL = pyo.Param(model.K, mutable=True, initialize=lambda _, k: float(lower[u[k]]))
    model.uU = pyo.Param(model.K, mutable=True, initialize=lambda _, k: float(upper[u[k]]))
    model.vL = pyo.Param(model.K, mutable=True, initialize=lambda _, k: float(lower[v[k]]))
    model.vU = pyo.Param(model.K, mutable=True, initialize=lambda _, k: float(upper[v[k]]))
    model.rows = pyo.ConstraintList()
    csr = form.matrix.tocsr()
    for r in range(csr.shape[0]):
        cols = csr.indices[csr.indptr[r]:csr.indptr[r + 1]].tolist()
        vals = csr.data[csr.indptr[r]:csr.indptr[r + 1]].tolist()
        body = sum(a * (model.V[j] if j < n else model.W[j - n]) for j, a in zip(cols, vals, strict=True))
        lo = None if not np.isfinite(form.row_lower[r]) else float(form.row_lower[r])
        hi = None if not np.isfinite(form.row_upper[r]) else float(form.row_upper[r])
        model.rows.add((lo, body, hi))
    V, W = model.V, model.W
    model.env = pyo.ConstraintList()
    for k in range(m):
        x, y, w = V[u[k]], V[v[k]], W[k]
        uL, uU, vL, vU = model.uL[k], model.uU[k], model.vL[k], model.vU[k]
        model.env.add(w >= uL * y + vL * x - uL * vL)
        model.env.add(w >= uU * y + vU * x - uU * vU)
        model.env.add(w <= uU * y + vL * x - uU * vL)
        model.env.add(w <= uL * y + vU * x - uL * vU)
    cost = form.cost.tolist()
    model.obj = pyo.Objective(expr=sum(cost[j] * (V[j] if j < n else W[j - n]) for j in range(len(cost))
                                       if cost[j] != 0.0) + form.offset)
    return model


def node_boxes(form: Any, p_cols: np.ndarray, n_boxes: int, rng: np.random.Generator
               ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes like a branch-and-bound's nodes: the root, then random splits of p boxes, tightened."""
    tighten = Propagator(form)
    root = tighten(form.lower, form.upper)
    assert root is not None
    boxes = [root]
    while len(boxes) < n_boxes:
        lo, hi = (a.copy() for a in boxes[int(rng.integers(len(boxes)))])
        j = int(rng.choice(p_cols))
        if hi[j] - lo[j] <= 1e-6:
            continue
        split = lo[j] + rng.uniform(0.2, 0.8) * (hi[j] - lo[j])
        if rng.random() < 0.5:
            hi[j] = split
        else:
            lo[j] = split
        box = tighten(lo, hi)
        if box is not None:
            boxes.append(box)
    return boxes


def lp_route_costs(n_solves: int, n_rebuilds: int, seed: int) -> dict[str, float]:
    """Mean seconds per node LP: highspy directly, Pyomo rebuilt per solve, Pyomo persistent.

    All three routes solve the same cycle of node boxes of the paper's second
    situation (:func:`node_boxes`), so that every solve sees a changed LP.
    """
    from pyomo.contrib.appsi.solvers import Highs

    problem = paper_instances()[2].problem
    model0 = synthesis_model(problem)
    form = read_bilinear(model0)
    p_cols = np.array([form.column_of(model0.P[c]) for c in range(len(problem.hlm.subsystems))])
    boxes = node_boxes(form, p_cols, 16, np.random.default_rng(seed))
    lp = _LP(form)
    reference = [lp.solve(lo, hi) for lo, hi in boxes]
    ref_obj = [math.inf if r is None else r[0] for r in reference]
    lp.seconds, lp.solves = 0.0, 0
    t0 = time.perf_counter()
    for i in range(n_solves):
        lp.solve(*boxes[i % len(boxes)])
    direct = (time.perf_counter() - t0) / n_solves
    direct_run = lp.seconds / lp.solves

    worst = 0.0
    # Zero envelope coefficients make HiGHS warn on every changeCoeff: silence it.
    quiet = {"output_flag": False, "log_to_console": False}
    t0 = time.perf_counter()
    for i in range(n_rebuilds):
        model = pyomo_relaxation(form, *boxes[i % len(boxes)])
        opt = Highs()  # what SolverFactory("appsi_highs") wraps
        opt.highs_options = dict(quiet)
        opt.config.load_solution = False
        opt.solve(model)
    rebuilt = (time.perf_counter() - t0) / n_rebuilds

    lo0, hi0 = boxes[0]
    model = pyomo_relaxation(form, lo0, hi0)
    opt = Highs()
    opt.highs_options = dict(quiet)
    opt.config.load_solution = False
    u, v = form.pairs[:, 0], form.pairs[:, 1]
    t0 = time.perf_counter()
    for i in range(n_solves):
        lo, hi = boxes[i % len(boxes)]
        # A node moves the box: new variable bounds and envelope coefficients.
        for j in range(form.n_vars):
            model.V[j].setlb(float(lo[j]))
            model.V[j].setub(float(hi[j]))
        for k in range(u.size):
            model.uL[k] = float(lo[u[k]])
            model.uU[k] = float(hi[u[k]])
            model.vL[k] = float(lo[v[k]])
            model.vU[k] = float(hi[v[k]])
        res = opt.solve(model)
        obj = res.best_feasible_objective
        if obj is not None and math.isfinite(ref_obj[i % len(boxes)]):
            worst = max(worst, abs(float(obj) - ref_obj[i % len(boxes)]))
    persistent = (time.perf_counter() - t0) / n_solves
    return {"direct": direct, "direct_run": direct_run, "pyomo_rebuilt": rebuilt,
            "pyomo_persistent": persistent, "boxes": float(len(boxes)), "max_objective_diff": worst,
            "rows": float(form.matrix.shape[0] + 4 * u.size), "cols": float(form.n_vars + u.size)}


# --- report ----------------------------------------------------------------------------------------


def fmt_t(x: float) -> str:
    if x != x:
        return "-"
    return f"{x:.3g}" if x < 100 else f"{x:.0f}"


def verified(r: Run) -> str:
    if r.status in ("skipped", "error") or r.objective != r.objective:
        return "-"
    text = "yes" if r.shortfall == 0.0 else f"no: short {r.shortfall:.2g}"
    if r.clipped > 0.0:
        text += f" (clipped {r.clipped:.1g})"
    return text


def cells(r: Run) -> list[str]:
    status = r.status
    if r.status == "error":
        status = "error: size limit" if r.message.startswith("size limit") else f"error: {r.message}"
    elif r.status == "skipped":
        status = f"skipped ({r.message})"
    elif r.status == "limit":
        status = f"limit, gap {r.relative_gap:.2g}" if r.objective == r.objective else "limit, no solution"
    t = fmt_t(r.seconds)
    if r.solver == "exact" and r.first_seconds > 1.5 * r.seconds:
        t += f" (first {fmt_t(r.first_seconds)})"
    objective = "-" if r.objective != r.objective or math.isinf(r.objective) else f"{r.objective:.10g}"
    if r.status in ("skipped", "error") or r.objective != r.objective:
        gap = "-" if r.bound != r.bound else f"bound {r.bound:.6g}"
    else:
        gap = f"{r.gap:.2g} ({r.relative_gap:.1g})"
    ratio = "-" if r.ratio != r.ratio else f"{r.ratio:.2g}"
    flags = "; ".join(r.flags)
    row = [r.instance, str(r.subsystems), str(r.states), r.solver, status, t, objective, gap,
           verified(r), ratio, f"**{flags}**" if flags else ""]
    return row


HEADER = ["instance", "subsystems", "HLM states", "solver", "status", "time [s]", "objective",
          "gap (rel)", "verified", "time / Gurobi", "flags"]


def markdown(runs: list[Run]) -> str:
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(cells(r)) + " |" for r in runs]
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default=DEFAULT_SIZES,
                    help=f"comma-separated numbers of subsystems (default {DEFAULT_SIZES})")
    ap.add_argument("--infeasible-sizes", default="12,5000",
                    help="sizes that also get an infeasible instance (default 12,5000)")
    ap.add_argument("--families", default=",".join(FAMILIES),
                    help=f"comma-separated subset of {','.join(FAMILIES)}")
    ap.add_argument("--no-paper", action="store_true", help="skip the labyrinth instances")
    ap.add_argument("--time-limit", type=float, default=20.0,
                    help="Gurobi's and SCIP's time limit in seconds (default 20)")
    ap.add_argument("--exact-time-limit", type=float, default=150.0,
                    help="our exact solver's time limit in seconds (default 150; its path enumeration "
                         "takes minutes on the largest grids)")
    ap.add_argument("--bnb-time-limit", type=float, default=20.0,
                    help="our branch-and-bound's time limit in seconds (default 20)")
    ap.add_argument("--bnb-max", type=int, default=120,
                    help="skip the branch-and-bound above this many subsystems (default 120)")
    ap.add_argument("--scip-max", type=int, default=5500,
                    help="skip SCIP above this many subsystems (default 5500)")
    ap.add_argument("--solvers", default=",".join(external_solvers.SOLVERS),
                    help="external solvers to try where importable (default gurobi,scip)")
    ap.add_argument("--repeat", type=int, default=3, help="exact-solver runs, fastest reported (default 3)")
    ap.add_argument("--repeat-budget", type=float, default=2.0,
                    help="stop repeating once the exact runs took this many seconds (default 2)")
    ap.add_argument("--lp-solves", type=int, default=300,
                    help="node LPs timed per route (default 300; Pyomo rebuilt: a third; 0 skips)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--json", type=Path, default=None, help="also write all runs to this JSON file")
    ap.add_argument("--profile", action="store_true",
                    help="cProfile the exact solver on instances where it misses its target")
    args = ap.parse_args(argv)
    args.size_list = [int(s) for s in args.sizes.split(",") if s]
    args.infeasible_list = [int(s) for s in args.infeasible_sizes.split(",") if s]
    args.family_list = [f for f in args.families.split(",") if f]
    unknown = [f for f in args.family_list if f not in FAMILIES]
    if unknown:
        ap.error(f"unknown families {unknown}; choose from {list(FAMILIES)}")
    return args


def _paper(k: int) -> Instance:
    return paper_instances()[k]


def instances(args: argparse.Namespace) -> list[Callable[[], Instance]]:
    """Instance factories in benchmark order (built lazily: the large ones take memory)."""
    out: list[Callable[[], Instance]] = []
    if not args.no_paper:
        out += [partial(_paper, k) for k in range(3)]
    for family in args.family_list:
        for size in args.size_list:
            out.append(partial(random_instance, family, size, args.seed, True))
            if size in args.infeasible_list:
                out.append(partial(random_instance, family, size, args.seed, False))
    return out


def code_state() -> str:
    """The commit and any uncommitted changes to the solvers benchmarked (others edit them)."""
    import hashlib
    import subprocess

    files = ["verification/exact_synthesis.py", "verification/mccormick.py", "verification/synthesis.py",
             "verification/external_solvers.py"]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", *files], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.split("\n")
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", []
    changed = [line[3:] for line in dirty if line.strip()]
    digests = ", ".join(f"{Path(p).name} sha256 {hashlib.sha256((ROOT / p).read_bytes()).hexdigest()[:12]}"
                        for p in changed)
    return f"commit {commit}" + (f", uncommitted: {digests}" if changed else ", solvers as committed")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    wanted = [s for s in args.solvers.split(",") if s]
    available = [s for s in wanted if external_solvers.is_available(cast(external_solvers.ExternalSolver, s))]
    for s in sorted(set(wanted) - set(available)):
        print(f"# {s}: not importable, skipped", flush=True)
    print(f"# bench/synthesis.py sizes={args.size_list} infeasible={args.infeasible_list} "
          f"families={args.family_list} seed={args.seed} time-limit={args.time_limit} "
          f"bnb-time-limit={args.bnb_time_limit} bnb-max={args.bnb_max} scip-max={args.scip_max} "
          f"solvers={available}", flush=True)
    print(f"# code: {code_state()}", flush=True)
    start = time.perf_counter()
    # Imports and first-call costs (gurobipy's environment, SCIP's plugins), not timed.
    warm = paper_instances()[0].problem
    solve_exact(warm)
    for solver in available:
        external_solvers.solve_external(warm, cast(external_solvers.ExternalSolver, solver), time_limit=5.0)
    runs: list[Run] = []
    for make in instances(args):
        t0 = time.perf_counter()
        inst = make()
        built = time.perf_counter() - t0
        inst_runs = run_instance(inst, args, available)
        runs += inst_runs
        summary = ", ".join(f"{r.solver} {r.status} {fmt_t(r.seconds)} s" for r in inst_runs
                            if r.status != "skipped")
        print(f"{inst.name}: {inst_runs[0].subsystems} subsystems, {inst_runs[0].states} states, "
              f"T={inst.problem.threshold:.6g}, objective {inst_runs[0].objective:.10g}; {summary}; "
              f"generated in {built:.2f} s, row took {time.perf_counter() - t0:.1f} s", flush=True)
        del inst
        gc.collect()

    lp: dict[str, float] | None = None
    if args.lp_solves > 0:
        lp = lp_route_costs(args.lp_solves, max(1, args.lp_solves // 3), args.seed)
    print()
    print(markdown(runs))
    if lp is not None:
        print()
        print(f"Node LP (McCormick relaxation of 'paper table1-2', {lp['rows']:.0f} rows x "
              f"{lp['cols']:.0f} columns, {lp['boxes']:.0f} node boxes in turn), mean per solve:")
        print(f"  highspy directly (verification.mccormick._LP.solve, arrays + passModel + run): "
              f"{lp['direct'] * 1e3:.3f} ms (of which Highs.run {lp['direct_run'] * 1e3:.3f} ms)")
        print(f"  Pyomo (appsi Highs), model rebuilt per solve: {lp['pyomo_rebuilt'] * 1e3:.3f} ms "
              f"= {lp['pyomo_rebuilt'] / lp['direct']:.1f}x")
        print(f"  Pyomo appsi Highs persistent (new bounds and envelope params per solve): "
              f"{lp['pyomo_persistent'] * 1e3:.3f} ms = {lp['pyomo_persistent'] / lp['direct']:.1f}x")
        print(f"  persistent Pyomo and highspy objectives agree to {lp['max_objective_diff']:.2g}")
    print()
    print(f"total {time.perf_counter() - start:.0f} s")
    flagged = [r for r in runs if r.flags]
    for r in flagged:
        loud(f"{r.instance} {r.solver}: " + "; ".join(r.flags))
    if args.json is not None:
        payload = {"code": code_state(), "args": {k: v for k, v in vars(args).items() if k != "json"},
                   "runs": [{**asdict(r), "gap": r.gap, "relative_gap": r.relative_gap} for r in runs],
                   "node_lp": lp}
        args.json.write_text(json.dumps(payload, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
