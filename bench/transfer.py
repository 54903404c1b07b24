"""Task transfer on the discrete labyrinth: new tasks from a trained run's library, against ICRL from scratch.

Usage::

    python bench/transfer.py --seeds 0 1 2 --out runs/transfer [--tasks corridor corner right_room]
        [--n-train 25000 --plateau 2 --restart 4 --confidence 0.95 ...]
    python bench/transfer.py --env point-maze --seeds 0 --out runs/transfer-cont [--only reuse] ...

Each task is a model file ``models/transfer/TASK.yaml`` that takes subsystems
from the bundled library ``models/transfer/lab.yaml`` (exported from a
trained run of ``models/labyrinth.yaml``), or on the continuous labyrinth
``models/transfer/continuous/TASK.yaml`` with ``maze.yaml``. Per task it prints:

- verification from the library, without training: the seconds to load the
  model (libraries and file hashes included), build the HLM, check it and
  certify it (median of 5, in this process), with the prediction and the
  certificate; for a task with new subsystems, what they must reach
  (``hlm-check --synthesize``);
- per seed, an ICRL run that reuses the library (``OUT/TASK/reuse-S``) and
  one from scratch on the same task with every subsystem new
  (``OUT/TASK/scratch-S``, the model written out by value without figures):
  status, training steps, wall time; an existing run folder is resumed;
- the reuse run's final measured composed success with its 99% interval,
  and whether the reuse run's prediction lies inside it;
- the median steps with reuse over the median from scratch (of the runs that met).

A JSON summary goes to ``OUT/summary.json``.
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

from hlm.build import build_hlm
from hlm.io import dump_model, load_model
from hlm.model import Model
from hlm_cli.train import add_config_arguments, config_from_args
from learning.adapters.worlds import ContinuousWorld, get_world
from learning.icrl.loop import ICRLRun
from verification.certify import certify_hlm
from verification.reachability import max_reach_graph
from verification.synthesis import synthesize

TASKS = {"labyrinth": ("corridor", "corner", "right_room"), "point-maze": ("corridor",)}
"""The transfer tasks per environment."""
MODELS = {"labyrinth": Path(__file__).resolve().parent.parent / "models" / "transfer",
          "point-maze": Path(__file__).resolve().parent.parent / "models" / "transfer" / "continuous"}


def verify(path: Path, threshold: float, confidence: float) -> dict[str, Any]:
    """Verification from the library alone: timings (median of 5) and results."""
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        model = load_model(path)
        hlm = build_hlm(model)
        known = {s.name: s.estimate for s in model.subsystems}
        new = [n for n, v in known.items() if v is None]
        reach = None if new else max_reach_graph(hlm, {n: float(v or 0.0) for n, v in known.items()})
        cert = certify_hlm(hlm, confidence)
        times.append(time.perf_counter() - t0)
    spec = None
    if new:
        result = synthesize(hlm, threshold)
        if result.spec is not None:
            spec = {n: float(result.spec[hlm.index[n]]) for n in new}
    return {"seconds": statistics.median(times), "new": new,
            "predicted": None if reach is None else reach.value, "certified": cert.value,
            "certificate": cert.statement, "required": spec}


def scratch_model(model: Model, out: Path) -> Path:
    """The task with every subsystem new: written out by value, without success figures."""
    subs = tuple(replace(s, success_prob=None, rollouts=(), exact_values=(), max_success_prob=None,
                         origin=None) for s in model.subsystems)
    path = out / "scratch_model.yaml"
    path.write_text(dump_model(replace(model, subsystems=subs, libraries={}, environment=None),
                               header=f"{model.source} with every subsystem new (bench/transfer.py)"))
    return path


def run(folder: Path, model: Path, world: Any, config: Any) -> dict[str, Any]:
    """One ICRL run (resumed if its folder holds one): its final figures."""
    if (folder / "state.json").exists():
        r = ICRLRun.resume(folder, world=world)
    else:
        r = ICRLRun.start(folder, str(model), world, config)
    status = r.run()
    last = r.history[-1].to_json()
    m = last["measured"]
    return {"status": status, "steps": last["total_steps"], "wall": last["wall_time"],
            "predicted": last["predicted"], "rate": m["rate"], "ci99": m["ci99"],
            "counts": f"{m['successes']}/{m['trials']}",
            "inside": m["ci99"][0] <= last["predicted"] <= m["ci99"][1],
            "certificate": (last.get("certificate") or {}).get("statement"),
            "trained": sorted(n for n, v in last["steps"].items() if v),
            "reused": sorted(last.get("reused") or r.history[0].to_json().get("reused") or {})}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; exit 0 if every run met its threshold."""
    torch.set_num_threads(1)
    p = argparse.ArgumentParser(prog="bench/transfer.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--out", default="runs/transfer")
    p.add_argument("--env", default="labyrinth", choices=tuple(TASKS))
    p.add_argument("--tasks", nargs="+", default=None, help="default: every task of --env")
    p.add_argument("--only", choices=("reuse", "scratch"), default=None,
                   help="run only the reuse runs or only the runs from scratch")
    add_config_arguments(p)
    args = p.parse_args(argv)
    tasks = args.tasks or TASKS[args.env]
    unknown = [t for t in tasks if t not in TASKS[args.env]]
    if unknown:
        p.error(f"--tasks: no task {', '.join(unknown)} on {args.env} ({', '.join(TASKS[args.env])})")
    world = get_world(args.env)
    if isinstance(world, ContinuousWorld):
        world = replace(world, reward=args.reward)
    out = Path(args.out)
    summary: dict[str, Any] = {"tasks": {}}
    ok = True
    for task in tasks:
        path = MODELS[args.env] / f"{task}.yaml"
        model = load_model(path)
        config = config_from_args(args, world, model.threshold)
        v = verify(path, config.threshold, config.confidence or 0.95)
        shown = (f"predicted {v['predicted']:.4f}" if v["predicted"] is not None else
                 f"new {', '.join(v['new'])} must reach " + ", ".join(
                     f"{n} {x:.4f}" for n, x in (v["required"] or {}).items()))
        print(f"{task}: verified from the library in {v['seconds'] * 1000:.0f} ms: {shown}; "
              f"certified {v['certificate']}", flush=True)
        (out / task).mkdir(parents=True, exist_ok=True)
        scratch = scratch_model(model, out / task)
        rows: dict[str, list[dict[str, Any]]] = {"reuse": [], "scratch": []}
        for seed in args.seeds:
            cfg = config.__class__.from_dict({**config.to_dict(), "seed": seed})
            for kind, file in (("reuse", path), ("scratch", scratch)):
                if args.only not in (None, kind):
                    continue
                row = run(out / task / f"{kind}-{seed}", file, world, cfg)
                row["seed"] = seed
                rows[kind].append(row)
                ok = ok and row["status"] == "met"
                print(f"  {kind} seed {seed}: {row['status']}, {row['steps']:,} steps, {row['wall']:.0f} s, "
                      f"predicted {row['predicted']:.4f}, measured {row['rate']:.4f} "
                      f"[{row['ci99'][0]:.3f}, {row['ci99'][1]:.3f}] ({row['counts']}), inside "
                      f"{row['inside']}; trained {' '.join(row['trained']) or 'nothing'}", flush=True)
        reuse = statistics.median(r["steps"] for r in rows["reuse"]) if rows["reuse"] else None
        scratch_steps = (statistics.median(r["steps"] for r in rows["scratch"] if r["status"] == "met")
                         if any(r["status"] == "met" for r in rows["scratch"]) else None)
        ratio = reuse / scratch_steps if reuse is not None and scratch_steps else None
        print(f"  median steps: reuse {reuse}, scratch (met runs) {scratch_steps}, ratio "
              f"{'-' if ratio is None else f'{ratio:.3f}'}", flush=True)
        summary["tasks"][task] = {"verify": v, **rows, "median_reuse": reuse,
                                  "median_scratch": scratch_steps, "ratio": ratio}
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
