"""Benchmark: checking a temporal-logic task on the product against the plain reachability check.

For each family of ``bench/models.py`` and each size it builds the model, checks its target
plainly (:func:`hlm.build.build_hlm` + :func:`verification.reachability.max_reach_graph`), then
states a sequence task ``F (w1 & F (w2 & ... F goal))`` over ``--waypoints`` conditions (an
automaton of waypoints + 2 states), the waypoints taken in order along the plain check's route,
and times the task's check from the loaded task model to the value, as the plain check is timed
from the loaded model: the labelled HLM, the product and the check on it (Dijkstra on the
product); reading the formula (Spot's translation, which ``load_model`` does for a model file) is
timed apart and shown as a second ratio with it included. Each is run ``--repeat`` times, plain
and task check alternating; it prints the fastest of each (the slowest in brackets), the ratios
and both values (the task's is at most the plain one; equal when the optimal route passes the
waypoints in order, as here).

Usage::

    python bench/ltl.py [--sizes 1000,10000,100000] [--families grid,dag,cyclic]
        [--waypoints 8] [--seed 0] [--repeat 3]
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

from hlm.build import build_hlm
from hlm.labelled import build_labelled_hlm
from hlm.task import parse_task
from models import cyclic_for_size, dag_for_size, grid_for_size
from verification.product import build_product, check_task
from verification.reachability import max_reach_graph

FAMILIES = {"grid": grid_for_size, "dag": dag_for_size, "cyclic": cyclic_for_size}


def run(family: str, size: int, waypoints: int, seed: int, repeat: int = 3) -> dict[str, float | int | str]:
    model = FAMILIES[family](size, np.random.default_rng(seed))
    hlm = build_hlm(model)
    params = hlm.estimates()
    plain = max_reach_graph(hlm, params)
    exits = [model.subsystems[c].exit for c in hlm.route(plain.policy)]
    inner = [e for e in dict.fromkeys(exits) if e != model.target]
    step = max(1, len(inner) // max(waypoints, 1))
    chosen = inner[::step][:waypoints]
    formula = model.target
    for w in reversed(chosen):
        formula = f"({w} & F {formula})"
    formula = f"F {formula}"
    times: dict[str, list[float]] = {}
    for _ in range(repeat):
        t0 = time.perf_counter()
        plain = max_reach_graph(build_hlm(model), params)
        t_plain = time.perf_counter() - t0
        t0 = time.perf_counter()
        task = parse_task(formula, model.conditions)
        t_formula = time.perf_counter() - t0
        task_model = replace(model, task=task, target="")  # the loaded task model, as load_model gives it
        t1 = time.perf_counter()
        labelled = build_labelled_hlm(task_model)
        t2 = time.perf_counter()
        product = build_product(labelled)
        t3 = time.perf_counter()
        result = check_task(product, params)
        t4 = time.perf_counter()
        for key, value in (("plain", t_plain), ("task", t4 - t1), ("labelled", t2 - t1),
                           ("product", t3 - t2), ("check", t4 - t3), ("formula", t_formula)):
            times.setdefault(key, []).append(value)
    best = {k: min(v) for k, v in times.items()}
    return {"family": family, "subsystems": len(model.subsystems), "hlm_states": hlm.n_states,
            "automaton_states": task.automaton.n_states, "product_states": product.n_states,
            "plain_s": best["plain"], "plain_max_s": max(times["plain"]), "task_s": best["task"],
            "task_max_s": max(times["task"]), "labelled_s": best["labelled"], "product_s": best["product"],
            "check_s": best["check"], "formula_s": best["formula"], "ratio": best["task"] / best["plain"],
            "ratio_with_formula": (best["task"] + best["formula"]) / best["plain"],
            "plain_value": plain.value, "task_value": result.value, "waypoints": len(chosen)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1000,10000,100000")
    p.add_argument("--families", default="grid,dag,cyclic")
    p.add_argument("--waypoints", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=3, help="runs of each check; the fastest is reported")
    args = p.parse_args(argv)
    head = (f"{'family':<7} {'subsystems':>10} {'aut':>4} {'product':>9} {'plain s':>15} {'task s':>15} "
            f"{'(labels':>8} {'product':>8} {'check)':>7} {'ratio':>6} {'formula s':>9} {'+ratio':>6}  "
            "values (plain, task)")
    print(head)
    for family in args.families.split(","):
        for size in (int(s) for s in args.sizes.split(",")):
            r = run(family, size, args.waypoints, args.seed, args.repeat)
            plain = f"{r['plain_s']:.3f} ({r['plain_max_s']:.3f})"
            task = f"{r['task_s']:.3f} ({r['task_max_s']:.3f})"
            print(f"{r['family']:<7} {r['subsystems']:>10,} {r['automaton_states']:>4} "
                  f"{r['product_states']:>9,} {plain:>15} {task:>15} "
                  f"{r['labelled_s']:>8.3f} {r['product_s']:>8.3f} {r['check_s']:>7.3f} "
                  f"{r['ratio']:>6.2f} {r['formula_s']:>9.3f} {r['ratio_with_formula']:>6.2f}  "
                  f"{r['plain_value']:.10f} {r['task_value']:.10f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
