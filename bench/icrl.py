"""ICRL on the full labyrinth (or the small scenario, or the continuous labyrinth) over several seeds.

Usage::

    python bench/icrl.py --seeds 0 1 2 --out runs/bench [--env labyrinth|small|point-maze] [--paper]
        (without further flags: hlm-train's defaults)
        [--workers N]
        [--observation onehot] [--estimator exact] [--no-keep-best] [--plateau N]
        [--n-train 50000] [--n-max 500000] [--confidence 0.95] [--max-steps N]

Each seed is one run folder ``OUT/seed-S`` (an existing one is resumed, so a
killed benchmark continues). Prints, per seed: the status, the total training
steps when the threshold was met, the wall time, the final predicted and
measured (composed-system) success with its 99% interval, whether the route
switched, and the steps each subsystem received; then, across the seeds, the
success rate first, why each failed run stopped (its status and last message: the caps
that bind and what to try), and only then the median steps of the runs that met the
threshold and the ratio to the paper's median (about 1.4 M steps, Neary et al. ICAPS 2022; on the continuous
labyrinth about 0.8 M steps and 60 minutes with a GPU). With an end-to-end certificate it also
prints that certificate's final bound, and how many iterations' predictions lay inside the
measured 99% interval. Per seed it also prints where the wall time went (the training phase
and the driver's share) and, for a single-worker run, the wall time that profile predicts for
N workers. With
``--workers N`` (parallel ICRL on a local Ray cluster; run it where Ray may listen, e.g. in
``unshare -n``: Ray's services listen on every interface) it prints Ray's start-up time. A JSON
summary goes to ``OUT/summary.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch

from hlm_cli.train import add_config_arguments, config_from_args, format_record
from learning.adapters.worlds import ContinuousWorld, get_world
from learning.icrl.loop import ICRLRun
from learning.runs.records import IterationRecord

PAPER_MEDIAN_STEPS = {"labyrinth": 1_400_000, "small": 1_400_000, "point-maze": 800_000}
"""The paper's ICRL runs met 0.95 in 1.05 M to 1.6 M steps (median about 1.4 M) over 10 seeds on the
discrete labyrinth, in about 0.8 M steps on the continuous one (docs/labyrinth.md)."""
MODELS = {"labyrinth": "models/labyrinth.yaml", "small": "models/small_labyrinth.yaml",
          "point-maze": "models/continuous_labyrinth.yaml"}


class _Lines:
    """Prints one line per iteration (a :class:`learning.icrl.loop.Reporter`)."""

    def training(self, iteration: int, name: str, done: int, target: int) -> None:
        """Nothing during training."""

    def iteration(self, record: IterationRecord) -> None:
        """The iteration's line."""
        print("  " + format_record(record.to_json()), flush=True)


def summarise(records: Sequence[dict[str, Any]], status: str) -> dict[str, Any]:
    """The figures of one run from its records."""
    last = records[-1]
    first_route = next((r["synthesis"]["route"] for r in records if r.get("synthesis")), None)
    final_route = last["route"]
    caps = last["caps"]
    return {
        "status": status,
        "steps_to_threshold": last["total_steps"] if status == "met" else None,
        "total_steps": last["total_steps"],
        "wall_time": last["wall_time"],
        "predicted": last["predicted"],
        "measured": last["measured"],
        "certificate": last.get("certificate"),
        "first_route": first_route,
        "final_route": final_route,
        "switched": first_route is not None and list(first_route) != list(final_route),
        "steps": last["steps"],
        "caps": caps,
        "iterations": last["iteration"],
        "end_to_end": last.get("end_to_end"),
        "train_seconds": sum(r["timings"].get("train", 0.0) for r in records),
        "measure_seconds": sum(r["timings"].get("evaluate", 0.0) + r["timings"].get("composite", 0.0)
                               for r in records),
        "inside_99": sum(r["measured"]["ci99"][0] <= r["predicted"] <= r["measured"]["ci99"][1]
                         for r in records),
        "records": len(records),
        "message": last.get("message"),
        "parallel": parallel_profile(records),
    }


def parallel_profile(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Where a run's wall time went, per iteration: the training phase (each job's training and
    evaluation; with workers, the jobs of an iteration at once) and the driver's share (synthesis,
    composed rollouts, certificates, files); and how many subsystems had positive gaps (could have
    trained at once)."""
    driver = train = 0.0
    jobs = rounds = filled = 0
    widths = []
    previous_wall = 0.0
    for r in records:
        wall = r["wall_time"] - previous_wall
        previous_wall = r["wall_time"]
        t = r["timings"]
        phase = t.get("parallel", t.get("train", 0.0) + t.get("evaluate", 0.0))
        train += phase
        driver += wall - phase
        if r.get("trained") is not None:
            jobs += len(r.get("trained_together") or [r["trained"]])
            rounds += 1
            filled += len(r.get("filled") or ())
        syn = r.get("synthesis")
        if syn and syn.get("spec") and r["iteration"] > 0:
            lower = records[r["iteration"] - 1]["lower"]
            widths.append(sum(1 for n, v in syn["spec"].items() if v > lower.get(n, 0.0) + 1e-12))
    return {"driver_seconds": driver, "training_seconds": train, "jobs": jobs, "rounds": rounds,
            "filled": filled,
            "mean_positive_gaps": statistics.mean(widths) if widths else 0.0,
            "max_positive_gaps": max(widths) if widths else 0}


def scaling_estimate(profile: dict[str, Any], workers: Sequence[int]) -> dict[int, float]:
    """Wall seconds with N workers, estimated from a run's profile (see the README for the derivation):
    the driver's share stays; the training phase divides by the parallel width the run's gaps allow,
    min(N, mean number of positive gaps), as if each job took the run's mean job time."""
    width = max(1.0, profile["mean_positive_gaps"])
    return {n: profile["driver_seconds"] + profile["training_seconds"] / min(float(n), width)
            for n in workers}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; exit 0 if every seed met the threshold."""
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(prog="bench/icrl.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--out", default="runs/bench")
    p.add_argument("--model", default=None, help="model file (default: the environment's)")
    p.add_argument("--env", default="labyrinth",
                   help=f"{', '.join(MODELS)}, or point-maze:MAP with --model (default labyrinth)")
    p.add_argument("--verbose", action="store_true", help="print every iteration's line")
    add_config_arguments(p)
    args = p.parse_args(argv)
    kind = args.env.partition(":")[0]
    if kind not in MODELS or (":" in args.env and args.model is None):
        p.error(f"--env: expected one of {', '.join(MODELS)}, or point-maze:MAP with --model")
    model = args.model or MODELS[args.env]
    world = get_world(args.env)
    if isinstance(world, ContinuousWorld):
        world = replace(world, reward=args.reward)
    config = config_from_args(args, world)
    out = Path(args.out)
    rows = []
    for seed in args.seeds:
        folder = out / f"seed-{seed}"
        cfg = config.__class__.from_dict({**config.to_dict(), "seed": seed})
        t0 = time.perf_counter()
        if (folder / "state.json").exists():
            run = ICRLRun.resume(folder, world=world)
        else:
            run = ICRLRun.start(folder, model, world, cfg)
        status = run.run(_Lines() if args.verbose else None)
        row = summarise(run.records, status)
        row["seed"] = seed
        row["session_seconds"] = time.perf_counter() - t0
        rows.append(row)
        m = row["measured"]
        print(f"seed {seed}: {status}, steps {row['total_steps']:,}, wall {row['wall_time']:.0f} s, "
              f"predicted {row['predicted']:.4f}, measured {m['rate']:.4f} "
              f"[{m['ci99'][0]:.3f}, {m['ci99'][1]:.3f}] ({m['successes']}/{m['trials']}), "
              f"switched {row['switched']} ({' '.join(row['first_route'] or [])} -> "
              f"{' '.join(row['final_route'])})", flush=True)
        total = row["train_seconds"] + row["measure_seconds"]
        print(f"    PPO {row['total_steps'] / max(row['train_seconds'], 1e-9):,.0f} steps/s while training; "
              f"measuring (estimates and composed rollouts) {row['measure_seconds']:.0f} s, "
              f"{100 * row['measure_seconds'] / max(total, 1e-9):.1f}% of training plus measuring",
              flush=True)
        par = row["parallel"]
        print(f"    wall: training phase {par['training_seconds']:.0f} s ({par['jobs']} jobs in "
              f"{par['rounds']} rounds, {par['filled']} of them filling an idle worker), driver "
              f"{par['driver_seconds']:.0f} s; positive gaps per iteration: mean "
              f"{par['mean_positive_gaps']:.2f}, max {par['max_positive_gaps']}"
              + (f"; Ray started in {run.pool.startup_seconds:.1f} s" if run.pool is not None else ""),
              flush=True)
        if cfg.workers == 1:
            est = scaling_estimate(par, (2, 8, 16, 64))
            print("    estimated wall with N workers (from this run's profile): "
                  + ", ".join(f"N={n}: {v:.0f} s" for n, v in est.items()), flush=True)
        if run.pool is not None:
            run.pool.close()
            run.pool = None
        e2e = row["end_to_end"]
        print(f"    prediction inside the measured 99% interval at {row['inside_99']} of {row['records']} "
              "iterations" + (f"; end-to-end: {e2e['statement']}" if e2e else ""), flush=True)
        print("    steps: " + ", ".join(f"{k} {v:,}" for k, v in row["steps"].items() if v)
              + "; caps: " + (", ".join(f"{k} {v['cap']:.3f} ({v['reason']})" for k, v in row["caps"].items())
                              or "none"), flush=True)
    summary: dict[str, Any] = {"config": config.to_dict(), "env": args.env, "runs": rows}
    summary.update(report(rows, config.threshold, config.confidence is not None, kind))
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return 0 if summary["met"] == len(rows) else 1


def report(rows: Sequence[dict[str, Any]], threshold: float, certified: bool, kind: str) -> dict[str, Any]:
    """Print the success rate across seeds first, then why each failed run stopped, then the steps
    and wall times of the successful ones; the same figures as data."""
    met = [r for r in rows if r["steps_to_threshold"] is not None]
    failed = [r for r in rows if r["steps_to_threshold"] is None]
    what = f"a certified {threshold:g}" if certified else f"a predicted {threshold:g}"
    print(f"\nsuccess: {len(met)}/{len(rows)} seeds met {what}"
          + (f" (seeds {', '.join(str(r['seed']) for r in met)})" if met else ""))
    for r in failed:
        print(f"  seed {r['seed']} failed: {r['status']} after {r['total_steps']:,} steps "
              f"({r['wall_time']:.0f} s), predicted {r['predicted']:.4f}: "
              f"{r.get('message') or 'no message'}")
    figures: dict[str, Any] = {"met": len(met), "seeds": len(rows),
                               "failed": {r["seed"]: r["status"] for r in failed}}
    if met:
        steps = [r["steps_to_threshold"] for r in met]
        walls = [r["wall_time"] for r in met]
        median = statistics.median(steps)
        paper = PAPER_MEDIAN_STEPS[kind]
        print(f"met runs: median {median:,.0f} steps (range {min(steps):,}-{max(steps):,}; the paper "
              f"about {paper:,}: ratio {median / paper:.2f}); wall median {statistics.median(walls):.0f} s, "
              f"longest {max(walls):.0f} s")
        figures.update(median_steps_to_threshold=median, max_wall=max(walls))
    return figures


if __name__ == "__main__":
    sys.exit(main())
