"""How many steps a hand-written controller needs for each continuous-labyrinth subsystem.

The horizons of ``models/continuous_labyrinth.yaml`` are set from this measurement
(``docs/labyrinth.md``, "Continuous version", "Horizon"). For each subsystem of the model, a PD
controller (force ``KP * (waypoint - position) - KD * velocity``, clipped to the unit disk by the
environment, ``KP = 8``, ``KD = 3``) steers the ball from ``--starts`` entry states drawn
uniformly from the entry region (positions and velocities) through the waypoints below to the
exit's centre, moving on to the next waypoint within 0.7 m of the current one. A run succeeds
when the ball is in the exit region (within 0.5 m of its centre, at most 0.5 m/s) after the
last waypoint; it fails in lava or after ``--max-steps`` steps. Printed per subsystem: the
successes, and the median and largest number of steps of the successful runs.

The waypoints go around the corners that a straight line to the exit would cut (c3: the end of
the top room's wall; c4, c5: along the 1 m slots between the lava strips). The controller is
neither time-optimal nor robust; it shows what a 300- or 600-step horizon asks of a policy,
nothing more.

Usage::

    python bench/hand_controller.py [--model models/continuous_labyrinth.yaml] [--starts 50]
        [--max-steps 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from hlm.io import load_model
from hlm.model import Condition
from learning.core.adapter import sample_condition
from learning.envs.point_maze import ContinuousMazeEnv

ROOT = Path(__file__).resolve().parents[1]
KP, KD, SWITCH = 8.0, 3.0, 0.7
WAYPOINTS: dict[str, list[tuple[float, float]]] = {
    "c3": [(13.5, 2.5)],
    "c4": [(3.5, 6.5), (5.5, 6.5)],
    "c5": [(5.5, 13.5), (3.5, 13.5)],
}


def steer(env: ContinuousMazeEnv, start: np.ndarray, points: list[np.ndarray], exit_condition: Condition,
          max_steps: int) -> int | None:
    """Steps to the exit from ``start`` through ``points`` (the last is the exit's centre); None if never."""
    env.reset(options={"state": tuple(float(v) for v in start)})
    state = np.array(env.get_state())
    k = 0
    for t in range(max_steps):
        if k < len(points) - 1 and np.linalg.norm(state[:2] - points[k]) < SWITCH:
            k += 1
        env.step(KP * (points[k] - state[:2]) - KD * state[2:])
        state = np.array(env.get_state())
        if env.is_failure(state):
            return None
        if k == len(points) - 1 and exit_condition.contains_state(tuple(state.tolist())):
            return t + 1
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=str(ROOT / "models" / "continuous_labyrinth.yaml"))
    parser.add_argument("--starts", type=int, default=50)
    parser.add_argument("--max-steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    model = load_model(args.model)
    env = ContinuousMazeEnv(layout="labyrinth", max_steps=args.max_steps + 1)
    rng = np.random.default_rng(args.seed)
    print(f"PD controller (KP {KP:g}, KD {KD:g}), {args.starts} entry states per subsystem drawn "
          f"uniformly from its entry region, at most {args.max_steps} steps")
    print("subsystem  horizon  reached  median steps  most steps")
    for sub in model.subsystems:
        exit_condition = model.conditions[sub.exit]
        region = exit_condition.region
        assert region is not None, f"{sub.name}: the exit is not a region"
        centre = np.array(region.center((0, 1)))
        points = [np.array(p) for p in WAYPOINTS.get(sub.name, [])] + [centre]
        starts = np.asarray(sample_condition(model.conditions[sub.entry[0]], args.starts, rng))
        steps = [steer(env, s, points, exit_condition, args.max_steps) for s in starts]
        done = [n for n in steps if n is not None]
        median = f"{statistics.median(done):.0f}" if done else "-"
        most = f"{max(done)}" if done else "-"
        print(f"{sub.name:<9}  {sub.horizon:>7}  {len(done):>3}/{args.starts:<3}  {median:>12}  {most:>10}")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
