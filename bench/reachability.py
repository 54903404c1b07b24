"""Benchmark: maximum reachability on large HLMs, our methods against Storm.

For each family (grid of rooms, random DAG, random cyclic graph; see
``bench/models.py``) and each size (number of subsystems) it times

* the HLM build (:func:`hlm.build.build_hlm`; generation listed apart),
* our graph method (:func:`verification.reachability.max_reach_graph`, scipy
  Dijkstra), its pure-Python reference (skipped above ``--python-max``) and
  our sound value iteration (:func:`max_reach_value_iteration`),
* Storm's PRISM route: :func:`verification.prism.to_prism` with the values
  filled in, written to a file, then :func:`verification.storm.check_prism`
  (parse + build, then check); reported as the total and split into export,
  parse+build, check and the rest (mapping Storm's answer back). Skipped
  above ``--storm-prism-max`` subsystems: its parse and build grow about
  quadratically (every state evaluates every command's guard),
* Storm's explicit route: our sparse MDP (:func:`hlm_mdp`) handed to
  :func:`verification.storm.check_sparse_mdp`, whose matrix builder is a
  Python loop (reported as "build", apart from Storm's "check"),

and compares the values of all methods on every HLM state that Storm's PRISM
route built (all states where that route was skipped: the explicit route
builds all). Differences above 1e-9 are reported loudly (``--strict`` makes
them fail the run). Ratios are our graph time over Storm's PRISM total and
over Storm's explicit check (solver only, its Python build excluded); the
last column is our whole route (HLM build plus graph check) over Storm's
explicit one (its matrix build plus check; our MDP export, listed apart, is
left out), the comparison issue 11 asks about.

Timing: ``time.perf_counter``; a method is run up to ``--repeat`` times, but
only as long as its runs so far took less than ``--repeat-budget`` seconds
in all, and the fastest run is reported (slow methods run once).

Storm's floating-point solver runs at an absolute precision of 1e-12
(``verification.storm.SOUND_PRECISION``), so its values should agree with
ours to about that.

Usage::

    python bench/reachability.py [--sizes 100,1000,10000,100000,1000000]
        [--families grid,dag,cyclic] [--storm-prism-max 10000] [--seed 0] [--repeat 3]
"""

from __future__ import annotations

import argparse
import gc
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from hlm.build import HighLevelModel, build_hlm
from hlm.errors import ConvergenceError, HLMError
from models import FAMILIES
from verification import storm
from verification.prism import to_prism
from verification.reachability import (
    hlm_mdp,
    max_reach_graph,
    max_reach_graph_python,
    max_reach_value_iteration,
)

TOLERANCE = 1e-9
DEFAULT_SIZES = "100,1000,10000,100000,1000000"
T = TypeVar("T")


@dataclass
class Row:
    """Measurements for one (family, size)."""

    family: str
    size: int
    n_subsystems: int = 0
    n_states: int = 0
    gen: float = float("nan")
    build: float = float("nan")
    graph: float = float("nan")
    python: float | str = "skipped"
    vi: float | str = "skipped"
    vi_sweeps: int = 0
    vi_gap: float = float("nan")
    prism: float | str = "skipped"
    prism_split: tuple[float, float, float, float] | None = None
    prism_states: int = 0
    explicit_mdp: float | str = "skipped"
    explicit_build: float = float("nan")
    explicit_check: float = float("nan")
    max_diff: float = float("nan")
    worst_pair: str = ""
    compared: int = 0
    value: float = float("nan")
    notes: list[str] = field(default_factory=list)


def timed(fn: Callable[[], T], repeat: int, budget: float) -> tuple[float, T]:
    """(fastest time, result of the fastest run); reruns while the total stays under ``budget``."""
    t0 = time.perf_counter()
    result = fn()
    best = spent = time.perf_counter() - t0
    for _ in range(repeat - 1):
        if spent >= budget:
            break
        t0 = time.perf_counter()
        again = fn()
        dt = time.perf_counter() - t0
        spent += dt
        if dt < best:
            best, result = dt, again
    return best, result


def loud(msg: str) -> None:
    """Print a warning that stands out, on stdout and stderr."""
    line = f"!!! {msg}"
    print(line, flush=True)
    print(line, file=sys.stderr, flush=True)


def storm_prism(hlm: HighLevelModel, p: np.ndarray, tmp: Path
                ) -> tuple[tuple[float, float, float, float], storm.StormResult]:
    """Storm's PRISM route: (export, parse+build, check, rest) seconds and the result."""
    t0 = time.perf_counter()
    model_path, _ = to_prism(hlm, p).write(tmp / "hlm.prism")
    t1 = time.perf_counter()
    res = storm.check_prism(model_path)
    t2 = time.perf_counter()
    rest = (t2 - t1) - res.build_seconds - res.check_seconds
    return (t1 - t0, res.build_seconds, res.check_seconds, rest), res


def run_one(family: str, size: int, args: argparse.Namespace, tmp: Path) -> Row:
    row = Row(family, size)
    rng = np.random.default_rng([args.seed, list(FAMILIES).index(family), size])
    t0 = time.perf_counter()
    spec = FAMILIES[family](size, rng)
    t1 = time.perf_counter()
    row.gen = t1 - t0
    rep, budget = args.repeat, args.repeat_budget
    row.build, hlm = timed(lambda: build_hlm(spec), rep, budget)  # best of runs, as Storm's build
    row.n_subsystems, row.n_states = len(hlm.subsystems), hlm.n_states
    p = hlm.estimates()

    values: dict[str, np.ndarray] = {}
    row.graph, res = timed(lambda: max_reach_graph(hlm, p), rep, budget)
    values["graph"] = np.asarray(res.values)
    row.value = res.value

    if row.n_subsystems <= args.python_max:
        row.python, res = timed(lambda: max_reach_graph_python(hlm, p), rep, budget)
        values["python"] = np.asarray(res.values)

    try:
        row.vi, vres = timed(lambda: max_reach_value_iteration(hlm, p, max_iter=args.vi_max_iter),
                             rep, budget)
        values["VI"] = np.asarray(vres.values)
        row.vi_sweeps, row.vi_gap = vres.iterations, vres.gap
    except ConvergenceError as exc:
        row.vi = "ConvergenceError"
        loud(f"{family} {size}: value iteration failed: ConvergenceError: {exc}")
        row.notes.append(f"VI: {exc}")

    built: np.ndarray | None = None
    if row.n_subsystems <= args.storm_prism_max:
        try:
            t, (split, sres) = timed(lambda: storm_prism(hlm, p, tmp), rep, budget)
            row.prism, row.prism_split, row.prism_states = t, split, sres.n_states
            built = np.fromiter(sres.values, dtype=np.int64)
            v = np.full(hlm.n_states, np.nan)
            v[built] = np.fromiter(sres.values.values(), dtype=np.float64)
            values["PRISM"] = v
        except HLMError as exc:
            row.prism = "failed"
            loud(f"{family} {size}: Storm PRISM route failed: {exc}")
            row.notes.append(f"PRISM: {exc}")

    if not args.no_explicit:
        try:
            target = np.zeros(hlm.n_states, dtype=bool)
            target[hlm.goal] = True
            row.explicit_mdp, (mdp, _) = timed(lambda: hlm_mdp(hlm, p), rep, budget)
            # Storm's build is a Python loop; rerun only while cheap, keep the fastest check.
            best = (float("inf"), float("inf"))
            spent = 0.0
            for i in range(rep):
                if i and spent >= budget:
                    break
                ev, b, c = storm.check_sparse_mdp(mdp, target, hlm.initial)
                spent += b + c
                best = (min(best[0], b), min(best[1], c))
            row.explicit_build, row.explicit_check = best
            values["explicit"] = ev
        except HLMError as exc:
            row.explicit_mdp = "failed"
            loud(f"{family} {size}: Storm explicit route failed: {exc}")
            row.notes.append(f"explicit: {exc}")

    # Largest difference between any two methods on the states Storm's PRISM route built.
    idx = built if built is not None else np.arange(hlm.n_states)
    row.compared = int(idx.size)
    names = list(values)
    worst, pair = 0.0, ""
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d = float(np.nanmax(np.abs(values[a][idx] - values[b][idx])))
            if d >= worst:
                worst, pair = d, f"{a}/{b}"
    row.max_diff, row.worst_pair = worst, pair
    if worst > TOLERANCE:
        loud(f"{family} {size}: values differ by {worst:.3g} > {TOLERANCE:g} ({pair})")
    return row


def fmt_t(x: float | str) -> str:
    if isinstance(x, str):
        return x
    if x != x:  # nan
        return "-"
    return f"{x:.3g}" if x < 100 else f"{x:.0f}"


def fmt_s(x: float | str) -> str:
    return fmt_t(x) + ("" if isinstance(x, str) else " s")


def fmt_ratio(ours: float, theirs: float | str) -> str:
    if isinstance(theirs, str) or theirs != theirs or theirs <= 0:
        return theirs if isinstance(theirs, str) else "-"
    r = ours / theirs
    return f"{r:.2g} ({1 / r:.2g}x faster)" if r < 1 else f"{r:.2g}"


HEADER = ["family", "size", "subsystems", "HLM states", "gen [s]", "build [s]", "graph [s]",
          "python [s]", "VI [s] (sweeps)", "PRISM total [s]", "PRISM export/parse+build/check/rest [s]",
          "explicit mdp/build/check [s]", "max abs diff (pair, states)", "graph/PRISM",
          "graph/explicit-check", "(build+graph)/(explicit build+check)"]


def cells(r: Row) -> list[str]:
    vi = fmt_t(r.vi) + (f" ({r.vi_sweeps})" if not isinstance(r.vi, str) else "")
    split = "/".join(fmt_t(x) for x in r.prism_split) if r.prism_split else fmt_t(r.prism)
    if isinstance(r.explicit_mdp, str):
        explicit = r.explicit_mdp
    else:
        explicit = "/".join(fmt_t(x) for x in (r.explicit_mdp, r.explicit_build, r.explicit_check))
    diff = f"{r.max_diff:.2g} ({r.worst_pair}, {r.compared})"
    if r.max_diff > TOLERANCE:
        diff = "**" + diff + "**"
    return [r.family, str(r.size), str(r.n_subsystems), str(r.n_states), fmt_t(r.gen),
            fmt_t(r.build), fmt_t(r.graph), fmt_t(r.python), vi, fmt_t(r.prism), split, explicit,
            diff, fmt_ratio(r.graph, r.prism),
            fmt_ratio(r.graph, r.explicit_check if not isinstance(r.explicit_mdp, str)
                      else r.explicit_mdp),
            fmt_ratio(r.build + r.graph, r.explicit_build + r.explicit_check
                      if not isinstance(r.explicit_mdp, str) else r.explicit_mdp)]


def markdown(rows: list[Row]) -> str:
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(cells(r)) + " |" for r in rows]
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default=DEFAULT_SIZES,
                    help=f"comma-separated numbers of subsystems (default {DEFAULT_SIZES})")
    ap.add_argument("--families", default=",".join(FAMILIES),
                    help=f"comma-separated subset of {','.join(FAMILIES)}")
    ap.add_argument("--storm-prism-max", type=int, default=10_000,
                    help="skip Storm's PRISM route above this many subsystems (default 10000; "
                         "it grows about quadratically: ~10 s at 10^4, estimated 10-15 min at 10^5)")
    ap.add_argument("--python-max", type=int, default=100_000,
                    help="skip the pure-Python reference above this many subsystems (default 100000)")
    ap.add_argument("--no-explicit", action="store_true", help="skip Storm's explicit route")
    ap.add_argument("--vi-max-iter", type=int, default=1_000_000,
                    help="value-iteration sweeps before ConvergenceError (default 1000000)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per method, fastest reported (default 3)")
    ap.add_argument("--repeat-budget", type=float, default=1.0,
                    help="stop repeating a method once its runs took this many seconds (default 1)")
    ap.add_argument("--strict", action="store_true",
                    help="exit with status 1 if some values differ by more than 1e-9")
    args = ap.parse_args(argv)
    args.size_list = [int(float(s)) for s in args.sizes.split(",") if s]
    args.family_list = [f for f in args.families.split(",") if f]
    unknown = [f for f in args.family_list if f not in FAMILIES]
    if unknown:
        ap.error(f"unknown families {unknown}; choose from {list(FAMILIES)}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    print(f"# bench/reachability.py  sizes={args.size_list} families={args.family_list} "
          f"seed={args.seed} repeat={args.repeat} storm-prism-max={args.storm_prism_max} "
          f"python-max={args.python_max}",
          flush=True)
    storm.import_stormpy()  # not part of any timing
    rows: list[Row] = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="hlm-bench-") as tmp:
        for family in args.family_list:
            for size in args.size_list:
                t0 = time.perf_counter()
                row = run_one(family, size, args, Path(tmp))
                rows.append(row)
                print(f"{family:7s} {size:>8d}: {row.n_subsystems} subsystems, {row.n_states} states, "
                      f"value {row.value:.6f}, graph {fmt_t(row.graph)} s, VI {fmt_s(row.vi)} "
                      f"({row.vi_sweeps} sweeps, gap {row.vi_gap:.1g}), PRISM {fmt_s(row.prism)}, "
                      f"explicit check {fmt_t(row.explicit_check)} s, max diff {row.max_diff:.2g}; "
                      f"row took {time.perf_counter() - t0:.1f} s", flush=True)
                gc.collect()
    print()
    print(markdown(rows))
    bad = [r for r in rows if r.max_diff > TOLERANCE]
    failed = [r for r in rows if r.vi == "ConvergenceError" or "failed" in (r.prism, r.explicit_mdp)]
    print()
    print(f"total {time.perf_counter() - start:.0f} s")
    for r in failed:
        loud(f"{r.family} {r.size}: " + "; ".join(r.notes))
    if bad:
        loud(f"{len(bad)} row(s) with differences above {TOLERANCE:g}: "
             + ", ".join(f"{r.family} {r.size} ({r.max_diff:.2g}, {r.worst_pair})" for r in bad))
    return 1 if (bad or failed) and args.strict else 0


if __name__ == "__main__":
    sys.exit(main())
