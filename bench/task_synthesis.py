"""Benchmark: the decomposition of a temporal-logic task on the product, with shared parameters.

For each family of ``bench/models.py`` and each size it builds the model and states the waypoint
sequence task of ``bench/ltl.py`` (``F (w1 & F (w2 & ... F goal))`` over ``--waypoints``
conditions along the plain check's route). The bounds are random: the lower bound of every
subsystem its estimate, the upper bound 1 for a third of them and a cap between the estimate
and 1 for the others; the threshold lies ``--position`` of the way from the task's value at the
lower bounds to its value at the upper ones (``--fractions`` and ``--seeds``: a sweep over
several positions and seeds, with a summary of the slowest cases). It times
:func:`verification.task_synthesis.synthesize_task` with the exact solver (the fastest of
``--repeat`` runs, the slowest in brackets) and, with ``--minlp``, the McCormick
branch-and-bound, and prints the objectives, the gaps and the labels (nodes).

Usage::

    python bench/task_synthesis.py [--sizes 100,1000] [--families grid,dag,cyclic]
        [--waypoints 4] [--position 0.5] [--seed 0] [--repeat 3] [--minlp]
        [--fractions 0.3,0.5,0.8] [--seeds 0,1,2,3] [--slow 0.3]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from ltl import FAMILIES

from hlm.build import build_hlm
from hlm.labelled import build_labelled_hlm
from hlm.task import parse_task
from verification.product import build_product, check_task
from verification.reachability import max_reach_graph
from verification.task_synthesis import TaskSynthesisResult, synthesize_task


def waypoint_formula(model: object, waypoints: int) -> str:
    """``F (w1 & F (w2 & ... F goal))`` over waypoints taken in order along the plain check's route."""
    hlm = build_hlm(model)  # type: ignore[arg-type]
    plain = max_reach_graph(hlm, hlm.estimates())
    subs = hlm.model.subsystems
    exits = [subs[c].exit for c in hlm.route(plain.policy)]
    inner = [e for e in dict.fromkeys(exits) if e != hlm.model.target]
    step = max(1, len(inner) // max(waypoints, 1))
    formula = hlm.model.target
    for w in reversed(inner[::step][:waypoints]):
        formula = f"({w} & F {formula})"
    return f"F {formula}"


def run(family: str, size: int, waypoints: int, position: float, seed: int, repeat: int,
        minlp: bool) -> dict[str, float | int | str]:
    rng = np.random.default_rng(seed)
    model = FAMILIES[family](size, rng)
    formula = waypoint_formula(model, waypoints)
    labelled = build_labelled_hlm(replace(model, task=parse_task(formula, model.conditions), target=""))
    product = build_product(labelled)
    lower = labelled.params(labelled.written_estimates())
    caps = lower + (1.0 - lower) * rng.uniform(0.2, 1.0, lower.size)
    capped = rng.random(lower.size) >= 1 / 3
    upper = np.where(capped, caps, 1.0)
    v_lo = check_task(product, lower).value
    v_hi = check_task(product, upper).value
    threshold = v_lo + position * (v_hi - v_lo)
    times = []
    runs: list[TaskSynthesisResult] = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        runs.append(synthesize_task(product, threshold, lower, upper, capped, time_limit=60.0))
        times.append(time.perf_counter() - t0)
    exact = runs[-1]
    out: dict[str, float | int | str] = {
        "family": family, "subsystems": len(model.subsystems),
        "automaton_states": labelled.task.automaton.n_states, "product_states": product.n_states,
        "threshold": threshold, "status": exact.status, "objective": exact.objective, "gap": exact.gap,
        "labels": exact.nodes, "route": len(exact.check.route()), "exact_s": min(times),
        "exact_max_s": max(times)}
    if minlp:
        t0 = time.perf_counter()
        other = synthesize_task(product, threshold, lower, upper, capped, solver="minlp", time_limit=60.0)
        out.update(minlp_s=time.perf_counter() - t0, minlp_status=other.status,
                   minlp_objective=other.objective, minlp_nodes=other.nodes)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="100,1000")
    p.add_argument("--families", default="grid,dag,cyclic")
    p.add_argument("--waypoints", type=int, default=4)
    p.add_argument("--position", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--minlp", action="store_true",
                   help="also time --solver minlp (slow past tens of subsystems)")
    p.add_argument("--fractions", default=None,
                   help="comma-separated threshold positions (a sweep; replaces --position)")
    p.add_argument("--seeds", default=None, help="comma-separated seeds (a sweep; replaces --seed)")
    p.add_argument("--slow", type=float, default=0.3,
                   help="the summary lists every case slower than this many seconds")
    args = p.parse_args(argv)
    positions = [float(s) for s in args.fractions.split(",")] if args.fractions else [args.position]
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else [args.seed]
    print(f"{'family':<7} {'subsystems':>10} {'seed':>4} {'pos':>4} {'aut':>4} {'product':>8} {'T':>8} "
          f"{'exact s':>15} {'labels':>7} {'route':>5}  status, objective, gap"
          + ("; minlp s, status, objective" if args.minlp else ""))
    results = []
    for family in args.families.split(","):
        for size in (int(s) for s in args.sizes.split(",")):
            for seed in seeds:
                for position in positions:
                    r = run(family, size, args.waypoints, position, seed, args.repeat, args.minlp)
                    results.append((seed, position, r))
                    secs = f"{r['exact_s']:.3f} ({r['exact_max_s']:.3f})"
                    line = (f"{r['family']:<7} {r['subsystems']:>10,} {seed:>4} {position:>4.2f} "
                            f"{r['automaton_states']:>4} {r['product_states']:>8,} {r['threshold']:>8.5f} "
                            f"{secs:>15} {r['labels']:>7} {r['route']:>5}  {r['status']}, "
                            f"{r['objective']:.9f}, {r['gap']:.1e}")
                    if args.minlp:
                        line += f"; {r['minlp_s']:.2f}, {r['minlp_status']}, {r['minlp_objective']:.9f}"
                    print(line, flush=True)
    if len(results) > 1:
        secs_all = [float(r["exact_s"]) for _, _, r in results]
        optimal = sum(r["status"] == "optimal" for _, _, r in results)
        print(f"{len(results)} cases, {optimal} optimal; fastest-of-{args.repeat} seconds: "
              f"max {max(secs_all):.3f}, over 0.5 s: {sum(t > 0.5 for t in secs_all)}, "
              f"over 1 s: {sum(t > 1.0 for t in secs_all)}")
        for seed, position, r in results:
            if float(r["exact_s"]) > args.slow:
                print(f"  over {args.slow} s: {r['family']} seed {seed} position {position:.2f}: "
                      f"{float(r['exact_s']):.3f} s, {r['labels']} labels, {r['status']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
