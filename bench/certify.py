"""Benchmark: rollouts needed to certify p >= spec, fixed-n bounds against sequential tests.

For every true success probability p it compares, at equal confidence
1 - alpha (defaults: spec 0.99, alpha 0.01, p in 0.995, 0.999, 1.0):

* **Hoeffding, fixed n** and **Clopper-Pearson, fixed n**, each with two
  sample-size rules:

  - *plug-in*: the n at which the bound would clear the spec if the observed
    rate came out exactly p (:func:`verification.bounds.rollouts_needed`
    with margin p - spec; for Hoeffding this is the paper's rule,
    n = ln(1/alpha) / (2 (p - spec)^2)). Against the true p such a design
    certifies only about half the time (p < 1);
  - *power*: the smallest n whose test certifies with probability >=
    ``--power`` at the true p, computed exactly from the binomial law;

* the **sequential tests** of :class:`verification.sequential.SequentialTest`:
  the mixture test martingale (checked after every rollout) and
  Clopper-Pearson at geometrically spaced checkpoints; they need no planning
  value of p and stop on their own (budget ``--max-rollouts``).

Each design is simulated ``--runs`` times (seeded): the table gives the
rollouts (fixed, or the mean, median and 99th percentile for the sequential
tests), the fraction of runs that certified, and the fraction of wrong
claims, and for the fixed-n designs the exact probability of certifying
(binomial law). Extra rows put p just below the spec (``--below``), where
every certification is wrong, with the fixed-n designs planned for the first
p; there "wrong" is the observed false-certification rate, which the
guarantee keeps <= alpha (in probability; 1,000 runs have a standard error of
about 0.003 at 0.01). The closing ratios compare the sequential tests' mean
rollouts with Hoeffding's smallest n (plug-in); ``--strict`` makes the run fail
unless they are <= 1/3.

Usage::

    python bench/certify.py [--spec 0.99] [--alpha 0.01] [--p 0.995,0.999,1.0]
        [--runs 1000] [--seed 0] [--power 0.99] [--max-rollouts 1000000] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np
from scipy import special, stats

from verification.bounds import BoundMethod, rollouts_needed
from verification.sequential import SequentialTest


@dataclass(frozen=True)
class Row:
    """One design at one true p."""

    p: float
    method: str
    rollouts_mean: float
    rollouts_median: float
    rollouts_p99: float
    certified: float
    wrong: float
    seconds: float
    certified_exact: float | None = None


def certify_successes(n: np.ndarray, spec: float, alpha: float, bound: BoundMethod) -> np.ndarray:
    """Per n, the fewest successes whose lower bound clears ``spec`` (n + 1 if none)."""
    n = np.asarray(n, dtype=np.int64)
    if bound == "hoeffding":
        k = np.ceil(n * (spec + np.sqrt(math.log(1 / alpha) / (2 * n))) - 1e-9).astype(np.int64)
        return np.minimum(k, n + 1)
    lo, hi = np.ones_like(n), n.copy()
    ok_top = special.betaincinv(n, 1, alpha) >= spec
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        ok = special.betaincinv(mid, n - mid + 1, alpha) >= spec
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid + 1)
    return np.where(ok_top, lo, n + 1)


def power_design(p: float, spec: float, alpha: float, bound: BoundMethod, power: float) -> int:
    """The smallest n whose fixed-n test certifies with probability >= power at p."""
    if p <= spec:
        raise ValueError("a power design needs p > spec")
    top = 1 << 10
    while True:
        n = np.arange(1, top + 1)
        k = certify_successes(n, spec, alpha, bound)
        prob = np.where(k <= n, stats.binom.sf(k - 1, n, p), 0.0)
        hit = np.flatnonzero(prob >= power)
        if hit.size:
            return int(n[hit[0]])
        top *= 2


def simulate_fixed(n: int, p: float, spec: float, alpha: float, bound: BoundMethod, runs: int,
                   rng: np.random.Generator) -> tuple[float, float, float]:
    """(certified fraction, false-certification fraction, exact P(certify)) of a fixed-n design."""
    k_min = int(certify_successes(np.array([n]), spec, alpha, bound)[0])
    k = rng.binomial(n, p, size=runs)
    cert = float(np.mean(k >= k_min))
    exact = float(stats.binom.sf(k_min - 1, n, p)) if k_min <= n else 0.0
    return cert, (cert if p < spec else 0.0), exact


def run(args: argparse.Namespace) -> list[Row]:
    rng = np.random.default_rng(args.seed)
    rows: list[Row] = []
    truths = [(p, p) for p in args.p_list] + [(args.below, args.p_list[0])]
    tests = {m: SequentialTest(args.spec, args.alpha, method=m, max_rollouts=args.max_rollouts)
             for m in ("mixture", "checkpoints")}
    for p, planned in truths:
        for bound in ("hoeffding", "clopper-pearson"):
            for rule in ("plug-in", "power"):
                t0 = time.perf_counter()
                if rule == "plug-in":
                    n = rollouts_needed(planned - args.spec, 1 - args.alpha, bound,
                                        success_rate=planned if bound == "clopper-pearson" else None)
                else:
                    n = power_design(planned, args.spec, args.alpha, bound, args.power)
                cert, wrong, exact = simulate_fixed(n, p, args.spec, args.alpha, bound, args.runs, rng)
                rows.append(Row(p, f"{bound}, fixed n ({rule})", n, n, n, cert, wrong,
                                time.perf_counter() - t0, exact))
        for name, test in tests.items():
            t0 = time.perf_counter()
            sim = test.simulate(p, args.runs, rng)
            r = sim.rollouts
            rows.append(Row(p, f"sequential ({name})", float(np.mean(r)), float(np.median(r)),
                            float(np.percentile(r, 99)), sim.rate("certified"), sim.error_rate,
                            time.perf_counter() - t0))
    return rows


def markdown(rows: list[Row], args: argparse.Namespace) -> str:
    head = ("| true p | method | rollouts (mean) | median | 99th pct | certified | wrong "
            "| P(certify), exact |\n|---:|:---|---:|---:|---:|---:|---:|---:|")
    lines = [head]
    for r in rows:
        planned = "" if r.p >= args.spec else f" (planned for {args.p_list[0]})"
        exact = "" if r.certified_exact is None else f"{r.certified_exact:.4f}"
        lines.append(f"| {r.p:g}{planned} | {r.method} | {r.rollouts_mean:,.0f} | {r.rollouts_median:,.0f} | "
                     f"{r.rollouts_p99:,.0f} | {r.certified:.3f} | {r.wrong:.3f} | {exact} |")
    return "\n".join(lines)


def ratios(rows: list[Row], args: argparse.Namespace) -> tuple[list[str], bool]:
    out, ok = [], True
    for p in args.p_list:
        base = next(r for r in rows if r.p == p and r.method == "hoeffding, fixed n (plug-in)")
        for r in rows:
            if r.p == p and r.method.startswith("sequential"):
                ratio = r.rollouts_mean / base.rollouts_mean
                ok &= ratio <= 1 / 3
                out.append(f"p = {p:g}: {r.method} / Hoeffding plug-in = {r.rollouts_mean:,.0f} / "
                           f"{base.rollouts_mean:,.0f} = {ratio:.3f}")
    return out, ok


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", type=float, default=0.99, help="specification to certify (default 0.99)")
    ap.add_argument("--alpha", type=float, default=0.01, help="error probability (default 0.01)")
    ap.add_argument("--p", default="0.995,0.999,1.0", help="true success probabilities (comma-separated)")
    ap.add_argument("--below", type=float, default=None,
                    help="a true p below the spec for the false-certification row (default spec - 1e-4)")
    ap.add_argument("--runs", type=int, default=1000, help="simulated runs per design (default 1000)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--power", type=float, default=0.99,
                    help="certification probability of the power designs (default 0.99)")
    ap.add_argument("--max-rollouts", type=int, default=1_000_000,
                    help="budget of the sequential tests (default 1,000,000)")
    ap.add_argument("--json", default=None, help="also write the rows as JSON to this file")
    ap.add_argument("--strict", action="store_true",
                    help="exit 1 unless the sequential tests need <= 1/3 of Hoeffding's rollouts and "
                         "every fixed-n design's exact false-certification probability is <= alpha")
    args = ap.parse_args(argv)
    args.p_list = [float(x) for x in args.p.split(",")]
    if args.below is None:
        args.below = args.spec - 1e-4
    if not all(p > args.spec for p in args.p_list) or args.below >= args.spec:
        ap.error("every --p must exceed --spec and --below must lie below it")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    start = time.perf_counter()
    print(f"# bench/certify.py  spec={args.spec} alpha={args.alpha} p={args.p_list} below={args.below} "
          f"runs={args.runs} seed={args.seed} power={args.power} max_rollouts={args.max_rollouts}")
    rows = run(args)
    print()
    print(markdown(rows, args))
    lines, ok = ratios(rows, args)
    # Exact for the fixed-n designs; the sequential tests' simulated rates are reported, not judged
    # (their guarantee is checked by tests/test_certify.py at a fixed seed).
    false_ok = all(r.certified_exact <= args.alpha for r in rows
                   if r.p < args.spec and r.certified_exact is not None)
    print()
    for line in lines:
        print(line)
    print(f"sequential <= 1/3 of Hoeffding everywhere: {ok}; "
          f"exact false-certification probability of every fixed-n design <= alpha: {false_ok}")
    print(f"total {time.perf_counter() - start:.1f} s")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"args": {k: v for k, v in vars(args).items()}, "rows": [asdict(r) for r in rows]},
                      fh, indent=2)
    return 1 if args.strict and not (ok and false_ok) else 0


if __name__ == "__main__":
    sys.exit(main())
