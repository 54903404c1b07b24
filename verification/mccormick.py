"""A spatial branch-and-bound for bilinear programs: McCormick relaxations solved by HiGHS.

:func:`solve_bilinear` is general: it reads any Pyomo model whose constraints
and objective are at most bilinear in bounded variables (through Pyomo's
standard representation), replaces every product u*v by a variable w with
the McCormick envelope over the current box

    w >= uL v + vL u - uL vL,   w >= uU v + vU u - uU vU,
    w <= uU v + vL u - uU vL,   w <= uL v + vU u - uL vU,

and solves each node's LP with highspy directly (the node LPs are built as
arrays, not Pyomo models; see bench/synthesis.py for the measured cost of the
two routes). Nodes are explored best-first; each node first tightens its
box by interval propagation over the constraints (feasibility-based bound
tightening: for the HLM's flow constraints this gives x(s,c) <= 1[s init] +
sum of pU * xU over the choices entering s), then branches on the variable
of the product with the largest violation |w - u v| at the LP solution,
splitting at that value. Because the branched variables' boxes shrink to
points, the envelopes become exact and the lower bound converges.

:func:`solve_branch_and_bound` applies it to the decomposition problem
(:func:`bilinear_form`: the rows of :func:`verification.synthesis.synthesis_model`
built as arrays), branching on the p boxes,
seeds the incumbent with the structural exact solver (or not), and turns
every node's LP solution into a feasible specification through the path its
p prefers. It stops at a relative gap <= 1e-6 and otherwise reports the
result as not proven optimal, with its gap.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from hlm.errors import MissingDependencyError
from verification.exact_synthesis import solve_exact
from verification.reachability import max_reach_graph
from verification.synthesis_problem import (
    ProgramRows,
    SynthesisProblem,
    SynthesisResult,
    infeasible_result,
    path_specification,
    program_rows,
    trivial_result,
    verify_spec,
)


@dataclass(frozen=True)
class BilinearForm:
    """A bilinear program read from a Pyomo model, with products as extra columns.

    Rows are ``row_lower <= A [v; w] <= row_upper``; product column j is
    ``w_j = v[pairs[j, 0]] * v[pairs[j, 1]]``; the objective is ``cost @ [v; w]``
    (plus ``offset``) to be minimised.
    """

    variables: tuple[Any, ...] = field(repr=False)
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    pairs: np.ndarray = field(repr=False)
    matrix: sp.csr_matrix = field(repr=False)
    row_lower: np.ndarray = field(repr=False)
    row_upper: np.ndarray = field(repr=False)
    cost: np.ndarray = field(repr=False)
    offset: float = 0.0
    column: dict[int, int] = field(default_factory=dict, repr=False)

    def column_of(self, var: Any) -> int:
        """The column of a Pyomo variable."""
        return self.column[id(var)]

    @property
    def n_vars(self) -> int:
        """Original variables."""
        return len(self.variables)


def read_bilinear(model: Any) -> BilinearForm:
    """The bilinear structure of a Pyomo model (one active minimisation objective).

    Raises:
        ValueError: A constraint or the objective is not at most bilinear, a
            variable is unbounded, or the objective is not linear.
    """
    import pyomo.environ as pyo
    from pyomo.repn import generate_standard_repn

    columns: dict[int, int] = {}
    variables: list[Any] = []

    def col(v: Any) -> int:
        key = id(v)
        if key not in columns:
            if v.lb is None or v.ub is None:
                raise ValueError(f"variable {v.name} needs finite bounds for McCormick envelopes")
            columns[key] = len(variables)
            variables.append(v)
        return columns[key]

    pair_col: dict[tuple[int, int], int] = {}
    rows: list[tuple[dict[int, float], dict[tuple[int, int], float], float, float]] = []
    for con in model.component_data_objects(pyo.Constraint, active=True):
        repn = generate_standard_repn(con.body, quadratic=True)
        if repn.nonlinear_expr is not None:
            raise ValueError(f"constraint {con.name} is not bilinear")
        lin: dict[int, float] = {}
        for v, a in zip(repn.linear_vars, repn.linear_coefs, strict=True):
            lin[col(v)] = lin.get(col(v), 0.0) + float(a)
        quad: dict[tuple[int, int], float] = {}
        for (u, v), a in zip(repn.quadratic_vars, repn.quadratic_coefs, strict=True):
            i, j = sorted((col(u), col(v)))
            if i == j:
                raise ValueError(f"constraint {con.name} has a square term; only products of two variables")
            quad[(i, j)] = quad.get((i, j), 0.0) + float(a)
            pair_col.setdefault((i, j), len(pair_col))
        const = float(repn.constant)
        lo = -np.inf if con.lower is None else float(pyo.value(con.lower)) - const
        hi = np.inf if con.upper is None else float(pyo.value(con.upper)) - const
        rows.append((lin, quad, lo, hi))
    objectives = list(model.component_data_objects(pyo.Objective, active=True))
    if len(objectives) != 1 or objectives[0].sense != pyo.minimize:
        raise ValueError("expected one active minimisation objective")
    orepn = generate_standard_repn(objectives[0].expr, quadratic=False)
    if not orepn.is_linear():
        raise ValueError("the objective must be linear")
    obj_terms = [(col(v), float(a)) for v, a in zip(orepn.linear_vars, orepn.linear_coefs, strict=True)]

    n = len(variables)
    n_cols = n + len(pair_col)
    r_idx, c_idx, vals = [], [], []
    for r, (lin, quad, _, _) in enumerate(rows):
        for j, a in lin.items():
            r_idx.append(r)
            c_idx.append(j)
            vals.append(a)
        for key, a in quad.items():
            r_idx.append(r)
            c_idx.append(n + pair_col[key])
            vals.append(a)
    matrix = sp.csr_matrix((vals, (r_idx, c_idx)), shape=(len(rows), n_cols))
    cost = np.zeros(n_cols)
    for j, a in obj_terms:
        cost[j] += a
    pairs = np.array(sorted(pair_col, key=pair_col.__getitem__), dtype=np.int64).reshape(-1, 2)
    return BilinearForm(
        variables=tuple(variables),
        lower=np.array([float(v.lb) for v in variables]), upper=np.array([float(v.ub) for v in variables]),
        pairs=pairs, matrix=matrix,
        row_lower=np.array([r[2] for r in rows]), row_upper=np.array([r[3] for r in rows]),
        cost=cost, offset=float(orepn.constant), column=columns)


def bilinear_form(problem: SynthesisProblem) -> tuple[BilinearForm, np.ndarray]:
    """The decomposition program's bilinear form, built from its rows without Pyomo.

    The same program as ``read_bilinear(synthesis_model(problem))`` (a test
    compares the two): columns ``P[0..C-1]`` then ``X[0..K-1]``, one product
    column per choice that enters an inner state or the goal, in the order the
    rows first use them. Building it directly spares the import of Pyomo
    (about 3 s here, most of a small problem's time).

    Returns:
        The form and the columns of ``P``.
    """
    return form_from_rows(program_rows(problem), np.asarray(problem.lower, dtype=float),
                          np.asarray(problem.upper, dtype=float), float(problem.threshold))


def form_from_rows(rows: ProgramRows, lower: np.ndarray, upper: np.ndarray, threshold: float
                   ) -> tuple[BilinearForm, np.ndarray]:
    """The bilinear form of a decomposition program's rows (:class:`ProgramRows`): flow rows,
    then the task row ``sum P X >= threshold``; ``lower <= P <= upper``, ``0 <= X <= 1``; the
    objective ``sum (P - lower)``. Returns the form and the columns of ``P``."""
    n_sub, cc = rows.n_sub, rows.choice_subsystem
    n = n_sub + len(cc)
    pair_col: dict[int, int] = {}  # choice -> product column (offset by n)
    r_idx: list[int] = []
    c_idx: list[int] = []
    vals: list[float] = []
    row_lower: list[float] = []
    row_upper: list[float] = []

    def product(r: int, k: int, a: float) -> None:
        j = pair_col.setdefault(k, len(pair_col))
        r_idx.append(r)
        c_idx.append(n + j)
        vals.append(a)

    for r, (out, into, rhs) in enumerate(rows.flow):
        for k in out:
            r_idx.append(r)
            c_idx.append(n_sub + k)
            vals.append(1.0)
        for k in into:
            product(r, k, -1.0)
        row_lower.append(rhs)
        row_upper.append(rhs)
    for k in rows.task:
        product(len(rows.flow), k, 1.0)
    row_lower.append(float(threshold))
    row_upper.append(np.inf)
    n_cols = n + len(pair_col)
    pairs = np.array([(cc[k], n_sub + k) for k in sorted(pair_col, key=pair_col.__getitem__)],
                     dtype=np.int64).reshape(-1, 2)
    cost = np.zeros(n_cols)
    cost[:n_sub] = 1.0
    form = BilinearForm(
        variables=tuple([f"P[{c}]" for c in range(n_sub)] + [f"X[{k}]" for k in range(len(cc))]),
        lower=np.concatenate([lower, np.zeros(len(cc))]),
        upper=np.concatenate([upper, np.ones(len(cc))]),
        pairs=pairs,
        matrix=sp.csr_matrix((vals, (r_idx, c_idx)), shape=(len(row_lower), n_cols)),
        row_lower=np.array(row_lower), row_upper=np.array(row_upper), cost=cost,
        offset=-float(np.sum(lower)))
    return form, np.arange(n_sub)


def _product_bounds(lo_u: np.ndarray, hi_u: np.ndarray, lo_v: np.ndarray, hi_v: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    c = np.stack([lo_u * lo_v, lo_u * hi_v, hi_u * lo_v, hi_u * hi_v])
    return c.min(axis=0), c.max(axis=0)


class Propagator:
    """Feasibility-based bound tightening by interval propagation over a bilinear form.

    Each row a @ [v; w] in [L, U] bounds each of its terms by what the other
    terms leave. A term on an original variable tightens that variable; a
    product term w = u v of non-negative variables tightens u from w's bounds
    and v's box: u <= w_hi / v_lo and u >= w_lo / v_hi. With a ``cutoff`` (the
    incumbent's objective) the objective row cost @ [v; w] <= cutoff
    propagates too (optimality-based tightening: no better solution lies
    outside the bounds it gives). All variables are bounded, so every term's
    range is finite and only row bounds can be infinite.
    """

    def __init__(self, form: BilinearForm) -> None:
        matrix = sp.vstack([form.matrix, sp.csr_matrix(form.cost[None, :])]).tocoo()
        self.rows, self.cols, self.coefs = matrix.row, matrix.col, matrix.data
        self.pos = self.coefs > 0
        self.m = matrix.shape[0]
        self.n = form.n_vars
        self.n_cols = matrix.shape[1]
        self.row_lo = np.append(form.row_lower, -np.inf)
        self.row_hi = np.append(form.row_upper, np.inf)
        self.offset = form.offset
        self.pu, self.pv = form.pairs[:, 0], form.pairs[:, 1]

    def __call__(self, lower: np.ndarray, upper: np.ndarray, *, cutoff: float | None = None,
                 rounds: int = 30, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray] | None:
        """The tightened box, or None if it is empty."""
        lo, hi = lower.astype(np.float64), upper.astype(np.float64)
        rows, cols, coefs, pos = self.rows, self.cols, self.coefs, self.pos
        row_hi = self.row_hi.copy()
        row_hi[-1] = np.inf if cutoff is None else cutoff - self.offset
        pu, pv, n = self.pu, self.pv, self.n
        nonneg = (lo[pu] >= 0) & (lo[pv] >= 0)
        for _ in range(rounds):
            wl, wu = _product_bounds(lo[pu], hi[pu], lo[pv], hi[pv])
            col_lo = np.concatenate([lo, wl])[cols]
            col_hi = np.concatenate([hi, wu])[cols]
            t_lo = np.where(pos, coefs * col_lo, coefs * col_hi)
            t_hi = np.where(pos, coefs * col_hi, coefs * col_lo)
            sum_lo = np.bincount(rows, t_lo, minlength=self.m)[rows]
            sum_hi = np.bincount(rows, t_hi, minlength=self.m)[rows]
            term_hi = row_hi[rows] - (sum_lo - t_lo)
            term_lo = self.row_lo[rows] - (sum_hi - t_hi)
            new_lo = np.full(self.n_cols, -np.inf)
            new_hi = np.full(self.n_cols, np.inf)
            np.maximum.at(new_lo, cols, np.where(pos, term_lo, term_hi) / coefs)
            np.minimum.at(new_hi, cols, np.where(pos, term_hi, term_lo) / coefs)
            nlo, nhi = np.maximum(lo, new_lo[:n]), np.minimum(hi, new_hi[:n])
            w_lo = np.maximum(new_lo[n:], wl)
            w_hi = np.minimum(new_hi[n:], wu)
            for a_, b_ in ((pu, pv), (pv, pu)):
                up = np.full(a_.size, np.inf)
                ok = nonneg & (lo[b_] > 0)
                np.divide(w_hi, lo[b_], out=up, where=ok)
                down = np.full(a_.size, -np.inf)
                ok = nonneg & (hi[b_] > 0) & (w_lo > 0)
                np.divide(w_lo, hi[b_], out=down, where=ok)
                np.minimum.at(nhi, a_, up)
                np.maximum.at(nlo, a_, down)
            if np.any(nlo > nhi + tol):
                return None
            nhi = np.maximum(nhi, nlo)
            moved = max(float(np.max(nlo - lo, initial=0.0)), float(np.max(hi - nhi, initial=0.0)))
            lo, hi = nlo, nhi
            if moved <= tol:
                break
        return lo, hi


class _LP:
    """The McCormick relaxation over a box, solved by highspy."""

    def __init__(self, form: BilinearForm) -> None:
        try:
            import highspy
        except ImportError:
            raise MissingDependencyError("highspy", "synthesis") from None
        self.highspy = highspy
        self.form = form
        self.solves = 0
        self.seconds = 0.0

    def solve(self, lower: np.ndarray, upper: np.ndarray) -> tuple[float, np.ndarray] | None:
        """(objective, column values) of the relaxation, or None if it is infeasible."""
        hs = self.highspy
        f = self.form
        n, m = f.n_vars, f.pairs.shape[0]
        u, v = f.pairs[:, 0], f.pairs[:, 1]
        ul, uh, vl, vh = lower[u], upper[u], lower[v], upper[v]
        k = np.arange(m)
        w = n + k
        # Four envelope rows per product: rows r0..r3 of the form  a_u u + a_v v - w (<= or >=) rhs.
        r = np.concatenate([k, m + k, 2 * m + k, 3 * m + k])
        env_rows = np.concatenate([r, r, r])
        env_cols = np.concatenate([np.tile(u, 4), np.tile(v, 4), np.tile(w, 4)])
        env_vals = np.concatenate([vl, vh, vl, vh, ul, uh, uh, ul, -np.ones(4 * m)])
        env_rhs = np.concatenate([ul * vl, uh * vh, uh * vl, ul * vh])
        env = sp.csr_matrix((env_vals, (env_rows, env_cols)), shape=(4 * m, n + m))
        # w >= (first two): a u + b v - w <= rhs;  w <= (last two): a u + b v - w >= rhs.
        env_lo = np.concatenate([np.full(2 * m, -np.inf), env_rhs[2 * m:]])
        env_hi = np.concatenate([env_rhs[:2 * m], np.full(2 * m, np.inf)])
        a = sp.vstack([f.matrix, env]).tocsc()
        wl, wu = _product_bounds(ul, uh, vl, vh)
        lp = hs.HighsLp()
        lp.num_col_ = n + m
        lp.num_row_ = a.shape[0]
        lp.col_cost_ = f.cost
        lp.col_lower_ = np.concatenate([lower, wl])
        lp.col_upper_ = np.concatenate([upper, wu])
        inf = hs.kHighsInf
        lp.row_lower_ = np.nan_to_num(np.concatenate([f.row_lower, env_lo]), neginf=-inf, posinf=inf)
        lp.row_upper_ = np.nan_to_num(np.concatenate([f.row_upper, env_hi]), neginf=-inf, posinf=inf)
        lp.a_matrix_.format_ = hs.MatrixFormat.kColwise
        lp.a_matrix_.start_ = a.indptr
        lp.a_matrix_.index_ = a.indices
        lp.a_matrix_.value_ = a.data
        h = hs.Highs()
        h.setOptionValue("output_flag", False)
        h.passModel(lp)
        t0 = time.perf_counter()
        h.run()
        self.seconds += time.perf_counter() - t0
        self.solves += 1
        if h.getModelStatus() != hs.HighsModelStatus.kOptimal:
            return None
        values = np.array(h.getSolution().col_value)
        return float(h.getInfo().objective_function_value) + f.offset, values


def solve_branch_and_bound(problem: SynthesisProblem, *, rel_gap: float = 1e-6,
                           time_limit: float | None = 60.0, node_limit: int = 100_000,
                           seed_incumbent: bool = False, branch_x: bool = True) -> SynthesisResult:
    """Global optimum of the decomposition problem by McCormick spatial branch-and-bound.

    Args:
        problem: The decomposition problem.
        rel_gap: Stop when (incumbent - bound) / max(1, |incumbent|) <= rel_gap.
        time_limit: Seconds before stopping with status ``limit`` (None: no limit).
        node_limit: Nodes before stopping with status ``limit``.
        seed_incumbent: Start from the structural exact solver's solution (off by default, so
            that the answer is independent of that solver; the result's ``solver`` then
            reads ``minlp (seeded by exact)``).
    """

    t0 = time.perf_counter()
    infeasible = infeasible_result(problem, "minlp", 0.0, 0)
    if infeasible is not None:
        return infeasible
    trivial = trivial_result(problem, "minlp", time.perf_counter() - t0)
    if trivial is not None:
        return trivial
    hlm = problem.hlm
    form, p_cols = bilinear_form(problem)
    seed = None
    if seed_incumbent:
        exact = solve_exact(problem)
        if exact.spec is not None:
            seed = (exact.objective, np.array(exact.spec))

    def incumbent_from(p: np.ndarray) -> tuple[float, np.ndarray] | None:
        p = np.clip(p, problem.lower, problem.upper)
        route = hlm.route(max_reach_graph(hlm, p).policy)
        if not route or hlm.succ[route[-1]] != hlm.goal:
            return None
        idx = np.array(route)
        sol = path_specification(problem.lower[idx], problem.upper[idx], problem.threshold)
        if sol is None:
            return None
        spec = problem.lower.copy()
        spec[idx] = sol[1]
        return problem.objective(spec), spec

    out = branch_and_bound(form, p_cols, incumbent_from, problem.upper, seed=seed, rel_gap=rel_gap,
                           time_limit=time_limit, node_limit=node_limit, branch_x=branch_x, t0=t0)
    spec = np.array(out.spec)
    spec.setflags(write=False)
    check = verify_spec(problem, spec)
    return SynthesisResult(problem=problem, status=out.status, spec=spec,  # type: ignore[arg-type]
                           objective=problem.objective(spec), bound=out.bound,
                           policy=check.policy, predicted=check.value,
                           solver="minlp (seeded by exact)" if seed_incumbent else "minlp",
                           seconds=time.perf_counter() - t0, iterations=out.nodes)


@dataclass(frozen=True)
class Search:
    """What :func:`branch_and_bound` found: ``status`` (``optimal`` or ``limit``), the best
    specification and its objective, the certified lower bound and the nodes solved."""

    status: str
    objective: float
    spec: np.ndarray
    bound: float
    nodes: int


def branch_and_bound(form: BilinearForm, p_cols: np.ndarray,
                     incumbent_from: Callable[[np.ndarray], tuple[float, np.ndarray] | None],
                     caps: np.ndarray, *, seed: tuple[float, np.ndarray] | None = None,
                     rel_gap: float = 1e-6, time_limit: float | None = 60.0, node_limit: int = 100_000,
                     branch_x: bool = True, t0: float | None = None) -> Search:
    """McCormick spatial branch-and-bound over a decomposition program's bilinear form.

    Args:
        form: The program; its columns ``p_cols`` are the success probabilities.
        p_cols: The columns of the success probabilities.
        incumbent_from: Turns a point of the p box into a feasible specification and its
            objective (the path it prefers, priced exactly), or None.
        caps: The p box's upper ends: the specification tried first (the best route under the
            caps is feasible whenever the problem is).
        seed: A specification to start from, with its objective.
        rel_gap, time_limit, node_limit, branch_x: As :func:`solve_branch_and_bound`.
        t0: When the solve started (``time.perf_counter``), for the time limit.

    Raises:
        ValueError: No feasible specification was found (the caller checks feasibility first).
    """
    t0 = time.perf_counter() if t0 is None else t0
    lp = _LP(form)
    tighten = Propagator(form)
    best_obj, best_spec = (np.inf, None) if seed is None else seed

    def offer(p: np.ndarray) -> None:
        nonlocal best_obj, best_spec
        found = incumbent_from(p)
        if found is not None and found[0] < best_obj:
            best_obj, best_spec = found

    def gap_ok(bound: float) -> bool:
        return best_obj - bound <= rel_gap * max(1.0, abs(best_obj))

    nodes = 0
    pruned = np.inf  # smallest lower bound among nodes fathomed within the gap
    heap: list[tuple[float, int, np.ndarray, np.ndarray, np.ndarray]] = []
    offer(caps)  # the best route under the caps is always feasible
    root = tighten(form.lower, form.upper, cutoff=best_obj)
    status = "optimal"
    if root is not None:
        res = lp.solve(*root)
        nodes += 1
        if res is not None:
            heapq.heappush(heap, (res[0], nodes, root[0], root[1], res[1]))
            offer(res[1][p_cols])
    while heap:
        lb, _, lo, hi, x = heap[0]
        if gap_ok(lb):
            break
        if nodes >= node_limit or (time_limit is not None and time.perf_counter() - t0 > time_limit):
            status = "limit"
            break
        heapq.heappop(heap)
        # Branch on the product whose envelope is loosest at the LP point.
        u, v = form.pairs[:, 0], form.pairs[:, 1]
        violation = np.abs(x[form.n_vars:] - x[u] * x[v])
        j = int(np.argmax(violation))
        if branch_x:
            var = u[j] if (hi[u[j]] - lo[u[j]]) * abs(x[v[j]]) >= (hi[v[j]] - lo[v[j]]) * abs(x[u[j]]) \
                else v[j]
        else:
            var = v[j] if np.isin(v[j], p_cols) else u[j]
        if violation[j] <= 1e-9 or hi[var] - lo[var] <= 1e-12:
            # The envelope is exact at this point: branch on the widest p box instead,
            # unless every p box is a point (then the LP is exact on this box).
            widths = hi[p_cols] - lo[p_cols]
            if widths.max() <= 1e-12:
                offer(x[p_cols])
                continue
            var = int(p_cols[int(np.argmax(widths))])
        width = hi[var] - lo[var]
        split = float(np.clip(x[var], lo[var] + 0.05 * width, hi[var] - 0.05 * width))
        for side in (0, 1):
            clo, chi = lo.copy(), hi.copy()
            if side == 0:
                chi[var] = split
            else:
                clo[var] = split
            box = tighten(clo, chi, cutoff=best_obj if np.isfinite(best_obj) else None)
            if box is None:
                continue
            child = lp.solve(*box)
            nodes += 1
            if child is None:
                continue
            if child[0] >= best_obj - rel_gap * max(1.0, abs(best_obj)):
                pruned = min(pruned, child[0])  # fathomed by bound: still part of the certificate
                continue
            offer(child[1][p_cols])
            heapq.heappush(heap, (child[0], nodes, box[0], box[1], child[1]))
    bound = min(heap[0][0] if heap else np.inf, pruned, best_obj)
    if best_spec is None:
        raise ValueError("no feasible specification found (is the problem feasible under its caps?)")
    return Search(status=status, objective=float(best_obj), spec=best_spec, bound=float(bound), nodes=nodes)
