"""The exact task solver's pruning (:mod:`verification.task_exact_synthesis`): its levels, its bound
on a subsystem's earlier occurrences, and its optimum against enumeration of every simple product
path on random cases built to repeat subsystems across automaton states."""

from __future__ import annotations

import random
import sys

import numpy as np
import pytest

from hlm.io import parse_model
from hlm.labelled import build_labelled_hlm
from tests.test_ltl import ROOT, _brute_force_objective
from verification.product import build_product

pytest.importorskip("spot")

WAYPOINTS = ("F (a & F (b & F c))", "F (a & F b)", "F (b & F (a & F (b & F c)))", "F (c & F (a & F c))")


def _corridor_model(rng: random.Random, formula: str) -> str:
    """Positions 0..k-1 joined by subsystems both ways (so every subsystem can run again in a later
    automaton state), atoms a, b, c on one position each, and a few one-way shortcuts."""
    k = rng.randint(3, 6)
    lines = ["version: 1", "name: corridor", "initial: 0", f"task: '{formula}'", "conditions:"]
    lines += [f"  s{i}: [{i}]" for i in range(k)]
    for a in ("a", "b", "c"):
        lines.append(f"  {a}: [{rng.randrange(1, k)}]")
    lines.append("subsystems:")
    pairs = [(i, i + 1) for i in range(k - 1)]
    pairs += [(rng.randrange(k), rng.randrange(k)) for _ in range(rng.randint(0, 3))]
    j = 0
    for u, v in pairs:
        if u == v:
            continue
        for src, dst in ((u, v), (v, u)) if rng.random() < 0.8 else ((u, v),):
            p = rng.choice(["0.5", "0.9", "0.99"] + [f"0.{rng.randint(100, 999):03d}"] * 5)
            lines.append(f"  c{j}: {{entry: s{src}, exit: s{dst}, horizon: 5, success_prob: {p}}}")
            j += 1
    return "\n".join(lines) + "\n"


def _reachable(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """reach[x, y]: y is reachable from x (every state reaches itself)."""
    reach = np.eye(n, dtype=bool)
    reach[src, dst] = True
    for m in range(n):  # Warshall
        reach |= reach[:, m:m + 1] & reach[m:m + 1, :]
    return reach


def test_levels_grow_along_every_edge_and_strictly_between_components() -> None:
    """A state reachable from x has a level at least x's, larger where x is not reachable back."""
    from verification.task_exact_synthesis import _levels
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        m = int(rng.integers(0, 3 * n))
        src, dst = rng.integers(0, n, m), rng.integers(0, n, m)
        level = _levels(n, src, dst)
        reach = _reachable(n, src, dst)
        for x in range(n):
            for y in np.flatnonzero(reach[x]).tolist():
                assert level[y] >= level[x]
                if not reach[y, x]:
                    assert level[y] > level[x]


def test_the_earlier_copies_of_a_subsystem_bound_those_on_every_simple_path() -> None:
    """``before[e]`` is at least the occurrences of e's subsystem ahead of e on every simple product
    path from the initial state (the charge of bound 1 rests on it)."""
    from verification.task_exact_synthesis import _Edges
    rng = random.Random(3)
    checked = again = 0
    for f in WAYPOINTS * 10:
        prod = build_product(build_labelled_hlm(parse_model(_corridor_model(rng, f))))
        edges = _Edges(prod, np.ones(len(prod.hlm.subsystems)))
        starts, dst, sub = edges.starts.tolist(), edges.dst.tolist(), edges.sub.tolist()
        # Depth-first over simple paths: (state, states on the path, occurrences per subsystem).
        Path = tuple[int, frozenset[int], dict[int, int]]
        stack: list[Path] = [(prod.initial, frozenset({prod.initial}), {})]
        while stack:
            x, seen, counts = stack.pop()
            for e in range(starts[x], starts[x + 1]):
                y, c = dst[e], sub[e]
                if y in seen:
                    continue
                if edges.repeat[c]:
                    assert counts.get(c, 0) <= edges.before[e]
                    checked += 1
                    again += counts.get(c, 0) > 0
                if not edges.is_good[y]:
                    stack.append((y, seen | {y}, {**counts, c: counts.get(c, 0) + 1}))
    assert checked > 500 and again > 50, (checked, again)


def test_the_exact_task_solver_is_the_optimum_where_subsystems_repeat() -> None:
    """Against enumeration of every simple product path: corridor models whose every subsystem can
    run again after the automaton moves on (the shares a prefix keeps rest on the levels), with
    high thresholds (searches past the root's duality gap), until 40 needed a search and the
    optimum of 5 runs a subsystem twice."""
    from verification.task_synthesis import _route_counts, synthesize_task
    rng = random.Random(101)
    formulas = list(WAYPOINTS) * 60
    searched = repeated = cases = 0
    for f in formulas:
        if searched >= 40 and repeated >= 5:
            break
        text = _corridor_model(rng, f)
        prod = build_product(build_labelled_hlm(parse_model(text)))
        if prod.failure_satisfies:
            continue
        n = len(prod.hlm.subsystems)
        lower = np.array([rng.choice([0.0, 0.3, 0.6, 0.8]) for _ in range(n)])
        upper = np.maximum(np.array([rng.choice([1.0, 1.0, 0.99, 0.95]) for _ in range(n)]), lower)
        threshold = rng.choice([0.3, 0.5, 0.7, 0.8])
        res = synthesize_task(prod, threshold, lower, upper, upper < 1.0)
        expected = _brute_force_objective(prod, threshold, lower, upper)
        cases += 1
        if res.status == "infeasible":
            assert expected == np.inf
            continue
        assert res.status == "optimal" and res.spec is not None and res.check.holds(threshold)
        assert abs(res.objective - expected) <= 1e-9, (f, text, res.objective, expected)
        assert res.bound <= expected + 1e-12
        searched += res.nodes > 1
        counts = _route_counts(res.check)
        repeated += counts is not None and int(counts.max()) > 1
    assert searched >= 40 and repeated >= 5, (cases, searched, repeated)


def test_the_hardest_bench_case_of_the_sweep_needs_few_labels() -> None:
    """The grid of 10^3 subsystems at 80 % of the way up, seed 3 (``bench/task_synthesis.py``), took
    70,862 labels with the copy weights alone; with the shares a prefix keeps, under 2,000."""
    sys.path.insert(0, str(ROOT / "bench"))
    from task_synthesis import run
    r = run("grid", 1000, 4, 0.8, 3, 1, False)
    assert r["status"] == "optimal" and float(r["gap"]) <= 1e-9
    assert abs(float(r["objective"]) - 0.447617146) < 1e-8
    assert int(r["labels"]) < 2_000
