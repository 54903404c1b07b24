"""The exact solver where the Lagrangian dual leaves a gap: grids of rooms, the label search.

Grids of rooms have many near-shortest routes, so the dual bound alone rarely
closes the gap and the label search of :mod:`verification.exact_synthesis`
has to. Small grids are checked against a brute-force enumeration of all
simple paths, a large one for its certificate, its speed and its limits.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from fractions import Fraction

import numpy as np
import pytest

import verification.exact_synthesis as es
from hlm import build_hlm
from hlm.build import HighLevelModel
from hlm.model import Condition, Model, Subsystem
from tests.conftest import requires_synthesis
from verification.exact_synthesis import _Graph, solve_exact
from verification.reachability import exact_max_value, max_reach_graph
from verification.synthesis import SynthesisProblem, SynthesisResult
from verification.synthesis_problem import path_specification


def grid_hlm(width: int, height: int) -> HighLevelModel:
    """Rooms (x, y), a subsystem per move to a neighbouring room, the goal from the far corner."""
    conditions = {f"r{x}_{y}": Condition(f"r{x}_{y}", ((x, y),))
                  for y in range(height) for x in range(width)}
    conditions["goal"] = Condition("goal", ("goal",))
    subsystems = []
    for y in range(height):
        for x in range(width):
            for name, (nx, ny) in (("E", (x + 1, y)), ("W", (x - 1, y)), ("N", (x, y + 1)),
                                   ("S", (x, y - 1))):
                if 0 <= nx < width and 0 <= ny < height:
                    subsystems.append(Subsystem(f"r{x}_{y}_{name}", (f"r{x}_{y}",), f"r{nx}_{ny}", 10))
    corner = f"r{width - 1}_{height - 1}"
    subsystems.append(Subsystem(f"{corner}_goal", (corner,), "goal", 10))
    return build_hlm(Model(name=f"grid-{width}x{height}", initial=(0, 0), target="goal",
                               conditions=conditions, subsystems=tuple(subsystems)))


def random_problem(hlm: HighLevelModel, rng: np.random.Generator, mode: int, frac: float
                   ) -> SynthesisProblem:
    """Random estimates and caps (four styles) and a threshold ``frac`` of the best under the caps."""
    k = len(hlm.subsystems)
    if mode == 0:  # the issue's: 30 % estimates U[0, 0.9], 20 % caps
        lower = np.where(rng.random(k) < 0.3, rng.random(k) * 0.9, 0.0)
        upper = np.where(rng.random(k) < 0.2, np.maximum(lower, rng.random(k)), 1.0)
    elif mode == 1:  # the benchmark's: half estimated, caps, half of them spent (cap = estimate)
        estimated = rng.random(k) < 0.5
        lower = np.where(estimated, rng.uniform(0.0, 0.9, k), 0.0)
        capped = rng.random(k) < 0.3
        upper = np.where(capped, rng.uniform(lower, 1.0), 1.0)
        spent = capped & estimated & (rng.random(k) < 0.5)
        upper[spent] = lower[spent]
    elif mode == 2:  # few distinct values: ties, moves fixed at 1 (cycles of cost 0)
        values = np.array([0.0, 0.5, 0.9, 1.0])
        lower = values[rng.integers(0, 4, k)]
        upper = np.maximum(lower, values[rng.integers(1, 4, k)])
    else:  # high estimates, tight caps
        lower = np.where(rng.random(k) < 0.7, rng.uniform(0.5, 0.99, k), 0.0)
        upper = np.where(rng.random(k) < 0.5, rng.uniform(lower, 1.0), 1.0)
    best = max_reach_graph(hlm, upper).value
    threshold = frac * best
    if frac == 1.0:  # the best under the caps, as a float not above its exact value (verdicts are exact)
        exact = exact_max_value(hlm, upper)
        threshold = float(exact)
        if Fraction(threshold) > exact:
            threshold = math.nextafter(threshold, 0.0)
    return SynthesisProblem(hlm=hlm, threshold=threshold, lower=lower, upper=upper,
                            capped=upper < 1.0, estimated=lower > 0.0)


def brute_force(problem: SynthesisProblem) -> float:
    """min over all simple paths of the path's convex optimum (depth-first; a reference)."""
    graph = _Graph(problem)
    lower, upper = problem.lower[graph.sub], problem.upper[graph.sub]
    out: dict[int, list[int]] = {}
    for e, s in enumerate(graph.src.tolist()):
        out.setdefault(s, []).append(e)
    best = math.inf

    def paths(state: int, path: list[int], visited: set[int]) -> Iterator[list[int]]:
        if state == graph.goal:
            yield path
            return
        for e in out.get(state, []):
            t = int(graph.dst[e])
            if t not in visited:
                yield from paths(t, [*path, e], visited | {t})

    for path in paths(graph.source, [], {graph.source}):
        sol = path_specification(lower[path], upper[path], problem.threshold)
        if sol is not None:
            best = min(best, float(np.sum(sol[1] - lower[path])))
    return best


def check(problem: SynthesisProblem, r: SynthesisResult) -> None:
    """Optimal, certified to 1e-9, within the bounds and re-verified without tolerance."""
    assert r.status == "optimal"
    assert r.bound <= r.objective + 1e-12 and r.objective - r.bound <= 1e-9
    assert r.spec is not None
    assert np.all(r.spec >= problem.lower) and np.all(r.spec <= problem.upper)
    assert max_reach_graph(problem.hlm, r.spec).value >= problem.threshold
    # The specification's support is one simple path from the initial state.
    assert len(set(r.route)) == len(r.route)


@pytest.fixture
def searches(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, float]]:
    """(incumbent before, incumbent after) of every label search that runs."""
    seen: list[tuple[float, float]] = []
    original = es._label_search

    def spy(graph: _Graph, inc: es._Incumbent, *args: object, **kwargs: object
            ) -> tuple[float, bool, int]:
        before = inc.cost
        out = original(graph, inc, *args, **kwargs)  # type: ignore[arg-type]
        seen.append((before, inc.cost))
        return out

    monkeypatch.setattr(es, "_label_search", spy)
    return seen


@pytest.mark.parametrize("mode", [0, 1, 2, 3])
def test_small_grids_match_brute_force(mode: int, searches: list[tuple[float, float]]) -> None:
    rng = np.random.default_rng(mode)
    for width, height in [(2, 2), (3, 2), (3, 3), (4, 3), (4, 4)] * 6:
        hlm = grid_hlm(width, height)
        frac = float(rng.choice([0.3, 0.5, 0.8, 0.95, 1.0]))
        problem = random_problem(hlm, rng, mode, frac)
        if max_reach_graph(hlm, problem.upper).value <= 0.0:
            continue
        r = solve_exact(problem)
        assert r.objective == pytest.approx(brute_force(problem), abs=1e-9)
        check(problem, r)
    assert searches, "no instance needed the label search"


def test_label_search_improves_incumbents(searches: list[tuple[float, float]]) -> None:
    # Where the dual leaves a gap, the paths met on the way are often not optimal.
    rng = np.random.default_rng(7)
    for _ in range(40):
        problem = random_problem(grid_hlm(4, 4), rng, 0, float(rng.uniform(0.5, 1.0)))
        r = solve_exact(problem)
        assert r.objective == pytest.approx(brute_force(problem), abs=1e-9)
        check(problem, r)
    assert any(after < before - 1e-9 for before, after in searches)


def test_shortcut_cuts_cycles() -> None:
    graph = _Graph(SynthesisProblem.unrefined(grid_hlm(3, 3), 0.5))
    edge = {(int(s), int(t)): e for e, (s, t) in enumerate(zip(graph.src, graph.dst, strict=True))}

    def walk(*states: int) -> list[int]:
        return [edge[a, b] for a, b in itertools.pairwise(states)]

    # Rooms (0,0) - (1,0) - (1,1) - (0,1) form a square; find its states from the initial one.
    a = graph.source
    b, d = sorted(t for s, t in edge if s == a)
    c = next(t for s, t in edge if s == b and t != a and (d, t) in edge)
    assert graph.shortcut(walk(a, b, a, b, c)) == walk(a, b, c)
    assert graph.shortcut(walk(a, b, c, d, a, d)) == walk(a, d)
    assert graph.shortcut(walk(a, b, c, b, c, d)) == walk(a, b, c, d)
    assert graph.shortcut(walk(a, b, c)) == walk(a, b, c)
    assert graph.shortcut([]) == []


def test_zero_cost_cycles_terminate() -> None:
    # Moves fixed at probability 1 (estimate = cap = 1) cost nothing and use no resource,
    # so walks around them have the same functions as the walks without the detour.
    rng = np.random.default_rng(3)
    hlm = grid_hlm(4, 4)
    k = len(hlm.subsystems)
    for _ in range(10):
        fixed = rng.random(k) < 0.4
        lower = np.where(fixed, 1.0, np.where(rng.random(k) < 0.3, rng.uniform(0, 0.9, k), 0.0))
        upper = np.where(fixed, 1.0, np.where(rng.random(k) < 0.3, rng.uniform(lower, 1.0), 1.0))
        best = max_reach_graph(hlm, upper).value
        problem = SynthesisProblem(hlm=hlm, threshold=0.8 * best, lower=lower, upper=upper,
                                   capped=upper < 1.0, estimated=lower > 0.0)
        r = solve_exact(problem)
        assert r.objective == pytest.approx(brute_force(problem), abs=1e-9)
        check(problem, r)


@pytest.fixture(scope="module")
def large_grid() -> HighLevelModel:
    return grid_hlm(36, 36)  # 5,041 subsystems, routes of 71 moves


@pytest.mark.parametrize(("seed", "frac"), [(2, 0.8), (3, 0.5), (4, 0.95)])
def test_large_grid_is_certified(large_grid: HighLevelModel, seed: int, frac: float,
                                 searches: list[tuple[float, float]]) -> None:
    problem = random_problem(large_grid, np.random.default_rng(seed), 0, frac)
    start = time.perf_counter()
    r = solve_exact(problem)
    elapsed = time.perf_counter() - start
    check(problem, r)
    assert elapsed < 10.0  # the target is 0.5 s; a generous margin for loaded machines
    assert searches  # the dual alone leaves a gap on these grids


def test_limits_are_honest(large_grid: HighLevelModel) -> None:
    problem = random_problem(large_grid, np.random.default_rng(2), 0, 0.8)
    full = solve_exact(problem)
    check(problem, full)
    for limited in (solve_exact(problem, max_labels=3), solve_exact(problem, time_limit=0.0)):
        assert limited.status in ("limit", "optimal")
        assert limited.bound <= full.objective + 1e-12  # still a lower bound on the optimum
        assert limited.objective >= full.objective - 1e-9
        assert limited.spec is not None
        assert max_reach_graph(problem.hlm, limited.spec).value >= problem.threshold
        if limited.status == "optimal":
            assert limited.objective - limited.bound <= 1e-9
    assert solve_exact(problem, max_labels=3).status == "limit"


# --- the fast paths against plain references ----------------------------------------------------------


def bench_problem(family: str, size: int, seed: int, frac: float) -> SynthesisProblem:
    """A random HLM of a ``bench/models.py`` family (parallel edges, cycles, probability-1 moves)
    with the benchmark's bounds (:func:`random_problem` mode 1)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from models import FAMILIES

    rng = np.random.default_rng([seed, size])
    hlm = build_hlm(FAMILIES[family](size, rng))
    return random_problem(hlm, rng, 1, frac)


@pytest.mark.parametrize("family", ["grid", "dag", "cyclic"])
def test_bench_families_match_brute_force(family: str) -> None:
    solved = 0
    for seed in range(25):
        frac = [0.3, 0.6, 0.9, 1.0][seed % 4]
        problem = bench_problem(family, [13, 24, 32][seed % 3], seed, frac)
        if max_reach_graph(problem.hlm, problem.upper).value <= 0.0:
            continue
        r = solve_exact(problem)
        assert r.objective == pytest.approx(brute_force(problem), abs=1e-9)
        check(problem, r)
        solved += 1
    assert solved >= 20


@requires_synthesis
@pytest.mark.parametrize("family", ["grid", "dag", "cyclic"])
def test_bench_families_agree_with_branch_and_bound(family: str) -> None:
    from verification.mccormick import solve_branch_and_bound

    finished = 0
    for seed in range(4):
        problem = bench_problem(family, 9, seed, 0.8)
        exact = solve_exact(problem)
        check(problem, exact)
        bb = solve_branch_and_bound(problem, time_limit=3.0, seed_incumbent=False)
        scale = max(1.0, exact.objective)
        # Its bound holds whether or not it finished, its solution is no better than the optimum...
        assert bb.bound <= exact.objective + 1e-6 * scale
        assert bb.objective >= exact.objective - 1e-6 * scale
        if bb.status == "optimal":  # ...and where it finishes, both solvers agree.
            assert bb.objective == pytest.approx(exact.objective, abs=1e-6 * scale)
            finished += 1
    assert finished >= 2


def scan_specification(lower: np.ndarray, upper: np.ndarray, threshold: float
                       ) -> tuple[float, np.ndarray] | None:
    """path_specification as it was: a linear scan of the breakpoints, rational products."""
    from verification.decide import product_at_least

    def backwards(p: np.ndarray) -> float:
        v = 1.0
        for q in p[::-1].tolist():
            v = q * v
        return v

    if not product_at_least(upper.tolist(), threshold):
        return None
    if product_at_least(lower.tolist(), threshold):
        return 0.0, lower.copy()
    log_t = math.log(threshold)
    points = np.unique(np.concatenate([lower, upper])).tolist()
    lam = float(points[-1])
    for lo, hi in itertools.pairwise(points):
        if np.sum(np.log(np.clip(hi, lower, upper))) < log_t:
            continue
        free = (lower <= lo) & (upper >= hi)
        fixed = np.sum(np.log(np.clip(hi, lower, upper)[~free]))
        n_free = int(free.sum())
        lam = float(math.exp((log_t - fixed) / n_free)) if n_free else float(hi)
        lam = min(max(lam, float(lo)), float(hi))
        break
    p = np.clip(lam, lower, upper)
    for _ in range(1000):
        if product_at_least(p.tolist(), threshold) and backwards(p) >= threshold:
            return lam, p
        lam = float(np.nextafter(lam, 2.0))
        p = np.clip(lam, lower, upper)
    return None


def test_path_specification_is_the_linear_scans() -> None:
    # Bisection over the breakpoints and integer products give the scan's level and p exactly.
    rng = np.random.default_rng(5)
    checked = 0
    for trial in range(300):
        n = int(rng.choice([1, 2, 3, 7, 40, 150]))
        if trial % 2:
            values = np.array([0.0, 0.5, 0.9, 1.0])  # ties
            lower = values[rng.integers(0, 4, n)]
            upper = np.maximum(lower, values[rng.integers(1, 4, n)])
        else:
            lower = np.where(rng.random(n) < 0.5, rng.uniform(0.9, 0.999, n), 0.0)
            upper = np.where(rng.random(n) < 0.3, rng.uniform(lower, 1.0), 1.0)
        best = float(np.prod(upper))
        threshold = float(rng.choice([rng.uniform(0.0, best), best, min(1.0, 1.01 * best)]))
        if threshold <= 0.0:
            continue
        got, want = path_specification(lower, upper, threshold), scan_specification(lower, upper, threshold)
        assert (got is None) == (want is None)
        if got is not None and want is not None:
            assert got[0] == want[0]
            np.testing.assert_array_equal(got[1], want[1])
            checked += got[0] > 0.0
    assert checked > 60


def test_product_verdicts_are_decides() -> None:
    from hlm.numbers import Exact
    from verification.decide import exact_product, product_at_least
    from verification.synthesis_problem import _product_at_least

    rng = np.random.default_rng(8)
    for n in (0, 1, 2, 5, 64, 701):
        for _ in range(4):
            p = rng.uniform(0.99, 1.0, n)
            if n == 5:
                p[:3] = [1.0, 5e-324, 2.2250738585072014e-308]  # one, subnormal, smallest normal
            exact = exact_product(p.tolist())
            t = float(exact)
            for threshold in (t, math.nextafter(t, 0.0), math.nextafter(t, 1.0), 0.0, 1.0,
                              Exact(t, exact), Exact(t, exact + Fraction(1, 10**400))):
                assert _product_at_least(p, threshold) == product_at_least(p, threshold)


def test_restricted_graphs_and_limits_keep_distances() -> None:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    problem = bench_problem("cyclic", 400, 1, 0.8)
    graph = _Graph(problem)
    rng = np.random.default_rng(2)
    m = graph.src.size

    def reference(weight: np.ndarray, keep: np.ndarray, reverse: bool) -> np.ndarray:
        src, dst, w = graph.src[keep], graph.dst[keep], weight[keep]
        best: dict[tuple[int, int], float] = {}
        for s, t, x in zip(src.tolist(), dst.tolist(), w.tolist(), strict=True):
            best[s, t] = min(x, best.get((s, t), math.inf))
        rows, cols = zip(*best, strict=True) if best else ((), ())
        if reverse:
            rows, cols = cols, rows
        matrix = sp.csr_matrix((list(best.values()), (rows, cols)), shape=(graph.n, graph.n))
        return np.asarray(dijkstra(matrix, indices=graph.goal if reverse else graph.source))

    for frac in (1.0, 0.5, 0.01):
        keep = rng.random(m) < frac
        weight = rng.random(m) * (rng.random(m) < 0.9)  # some zero weights
        for sub, picked in ((graph.restricted(keep), weight), (graph.subgraph(np.flatnonzero(keep)),
                                                                weight[keep])):
            for reverse in (False, True):
                want = reference(weight, keep, reverse)
                run = sub.to_goal if reverse else sub.from_source
                np.testing.assert_array_equal(run(picked), want)
                limit = float(np.median(want[np.isfinite(want)]))
                np.testing.assert_array_equal(run(picked, limit), np.where(want <= limit, want, np.inf))


def test_clear_and_close_calls_decide_as_the_reachability_module() -> None:
    # Thresholds at the best probability under the caps, one ulp either side and at the
    # estimates' best: the solver's one-Dijkstra shortcut must give the reachability module's verdicts.
    from verification.synthesis_problem import infeasible_result, trivial_result

    for seed in range(6):
        base = bench_problem(["grid", "dag", "cyclic"][seed % 3], 200, seed, 0.8)
        exact_best = float(exact_max_value(base.hlm, base.upper))
        at_lower = max_reach_graph(base.hlm, base.lower).value
        for threshold in (exact_best, math.nextafter(exact_best, 1.0), math.nextafter(exact_best, 0.0),
                          at_lower, math.nextafter(at_lower, 1.0), 0.0):
            problem = SynthesisProblem(hlm=base.hlm, threshold=threshold, lower=base.lower,
                                       upper=base.upper, capped=base.capped, estimated=base.estimated)
            r = solve_exact(problem)
            if infeasible_result(problem, "exact", 0.0, 1) is not None:
                assert r.status == "infeasible"
            elif trivial_result(problem, "exact", 0.0) is not None:
                assert r.status == "optimal" and r.objective == 0.0
            else:
                check(problem, r)


def test_lagrangian_at_the_caps_is_the_weights() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        lower = np.where(rng.random(500) < 0.5, rng.uniform(0.0, 0.9, 500), 0.0)
        upper = np.where(rng.random(500) < 0.3, rng.uniform(lower, 1.0), 1.0) * rng.choice([1.0, 0.9])
        lower = np.minimum(lower, upper)
        lagrangian = es._Lagrangian(lower, upper)
        for mu in (0.0, 0.3, float(upper.max()), 1.0, 25.0, 1e6):
            for got, want in zip(lagrangian(mu), es._weights(mu, lower, upper), strict=True):
                np.testing.assert_array_equal(got, want)
