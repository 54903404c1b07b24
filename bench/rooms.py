"""DiRL's 16-rooms benchmark (docs/rooms.md): hlm-train on one spec over several seeds.

Usage::

    python bench/rooms.py --spec K --env rooms|rooms:blocked --seeds 1,2,3 [--out runs/rooms]
        [--max-steps N] [-- more hlm-train flags]

Each seed runs ``hlm-train models/rooms/specK.yaml`` (``models/rooms/blocked/specK.yaml`` on
``rooms:blocked``) in its own run folder ``OUT/specK-ENV/seed-S`` (an existing one is resumed, so
a killed benchmark continues) with the issue's goal: threshold 0.9, certified at confidence 0.95
(hlm-train's certificate over the run's looks), and the end-to-end certificate of the composed
system at 0.95 (``--end-to-end 0.95``; on these region models the run stops on it), composed
rollouts of at most 180 steps (DiRL's horizon; ``--composite-steps 180``). Rollout estimates and
sampled actions are hlm-train's defaults on ``rooms`` (deterministic dynamics).

Prints, per seed: met or not (hlm-train's exit status and the run's status), the training steps,
the wall time, the composed system's measured success rate (its last measurement, with the
counts), and the end-to-end certificate; then across the seeds: how many met, the median steps
and wall time of those that did. A JSON summary goes to ``OUT/specK-ENV/summary.json``.

DiRL's figures for the same specs (Jothimurugan et al., NeurIPS 2021, Figure 4) are sample steps
to reach a success rate measured by 100 rollouts, without a certificate; the two are not the same
quantity (docs/rooms.md, "Comparing with DiRL").
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
ENVS = ("rooms", "rooms:blocked")
THRESHOLD = 0.9
CONFIDENCE = 0.95
DIRL_HORIZON = 180


def model_path(spec: int, env: str) -> Path:
    """The model file of spec ``spec`` on ``env``."""
    folder = ROOT / "models" / "rooms" / ("blocked" if env == "rooms:blocked" else "")
    return folder / f"spec{spec}.yaml"


def train_command(spec: int, env: str, seed: int, out: Path, max_steps: int | None,
                  extra: Sequence[str]) -> list[str]:
    """The hlm-train command of one seed (a new run, or ``--resume`` of an existing one)."""
    cmd = [sys.executable, "-m", "hlm_cli.train"]
    if (out / "state.json").exists():
        return [*cmd, str(model_path(spec, env)), "--out", str(out), "--resume", "--quiet",
                *([] if max_steps is None else ["--max-steps", str(max_steps)])]
    return [*cmd, str(model_path(spec, env)), "--env", env, "--out", str(out), "--seed", str(seed),
            "--threshold", str(THRESHOLD), "--confidence", str(CONFIDENCE), "--end-to-end", str(CONFIDENCE),
            "--composite-steps", str(DIRL_HORIZON), "--quiet",
            *([] if max_steps is None else ["--max-steps", str(max_steps)]), *extra]


def run_figures(out: Path) -> dict[str, Any]:
    """The figures of a run folder: its status and its last record's steps, time and measurements."""
    state = json.loads((out / "state.json").read_text())
    lines = (out / "log.jsonl").read_text().splitlines()
    last = json.loads(lines[-1])
    measured = last["measured"]
    e2e = last.get("end_to_end") or {}
    return {"status": state["status"], "iterations": last["iteration"], "total_steps": last["total_steps"],
            "wall_time": last["wall_time"], "measured_rate": measured["rate"],
            "measured": f"{measured['successes']}/{measured['trials']}", "predicted": last["predicted"],
            "route": last["route"], "end_to_end": e2e.get("statement"),
            "end_to_end_bound": e2e.get("value"), "steps": last["steps"]}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the seeds; exit 0 if every one met the threshold."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in args_in:
        at = args_in.index("--")
        args_in, extra = args_in[:at], args_in[at + 1:]
    p = argparse.ArgumentParser(prog="bench/rooms.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--spec", type=int, choices=range(1, 6), required=True, help="DiRL's spec 1-5")
    p.add_argument("--env", choices=ENVS, default="rooms", help="env 3 (rooms) or env 4 (rooms:blocked)")
    p.add_argument("--seeds", default="1,2,3", help="comma-separated seeds (default 1,2,3)")
    p.add_argument("--out", default="runs/rooms", help="folder of the run folders (default runs/rooms)")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="each seed's training-step limit (hlm-train --max-steps)")
    args = p.parse_args(args_in)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        p.error(f"--seeds: expected comma-separated integers, found '{args.seeds}'")
    base = Path(args.out) / f"spec{args.spec}-{args.env.replace(':', '-')}"
    rows = []
    for seed in seeds:
        out = base / f"seed-{seed}"
        cmd = train_command(args.spec, args.env, seed, out, args.max_steps, extra)
        t0 = time.perf_counter()
        done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
        if not (out / "log.jsonl").exists():
            print(f"seed {seed}: hlm-train exit {done.returncode}, no run: {done.stderr.strip()[-500:]}")
            rows.append({"seed": seed, "exit": done.returncode, "met": False})
            continue
        row = {"seed": seed, "exit": done.returncode, "met": done.returncode == 0,
               "session_seconds": time.perf_counter() - t0, **run_figures(out)}
        rows.append(row)
        print(f"seed {seed}: {'met' if row['met'] else 'not met'} ({row['status']}), "
              f"{row['total_steps']:,} training steps, {row['wall_time']:.0f} s, measured "
              f"{row['measured_rate']:.4f} ({row['measured']}), predicted {row['predicted']:.4f}, "
              f"route {' -> '.join(row['route'])}", flush=True)
        print(f"    end-to-end: {row['end_to_end'] or 'none'}", flush=True)
    met = [r for r in rows if r["met"]]
    print(f"\nspec {args.spec} on {args.env}: {len(met)}/{len(rows)} seeds met a certified {THRESHOLD:g} "
          f"(end to end, confidence {CONFIDENCE:g})")
    if met:
        steps = [r["total_steps"] for r in met]
        walls = [r["wall_time"] for r in met]
        print(f"met runs: median {statistics.median(steps):,.0f} training steps (range {min(steps):,}-"
              f"{max(steps):,}), median wall {statistics.median(walls):.0f} s")
    base.mkdir(parents=True, exist_ok=True)
    (base / "summary.json").write_text(json.dumps({"spec": args.spec, "env": args.env, "runs": rows},
                                                  indent=1))
    return 0 if len(met) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
