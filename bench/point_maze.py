"""Benchmark: MuJoCo steps per second of the continuous labyrinth (:mod:`learning.envs.point_maze`).

Times, on the 20 x 20 labyrinth:

* one :class:`~learning.envs.point_maze.ContinuousMazeEnv` stepped with uniformly random actions
  in [-1, 1]^2 (``env.step`` with its lava/goal checks; an episode that ends is reset);
* :class:`~learning.envs.point_maze.PointMazeBatch` at each ``--sizes`` n (default 1, 16, 64,
  256), all rows stepped with random actions; reported as ball-steps per second (n per step).

Balls start at the centres of random floor cells with random velocities, so contacts with walls
happen as they would in rollouts. Each measurement runs for ``--seconds`` (default 8; the whole
run stays under a minute), after a short warm-up, timed with ``time.perf_counter``.

Usage::

    python bench/point_maze.py [--seconds 8] [--sizes 1,16,64,256] [--seed 0]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from learning.envs.point_maze import ContinuousMazeEnv, PointMazeBatch, labyrinth_rows


def _timed(step: Callable[[], int], seconds: float) -> tuple[float, int]:
    """Call ``step`` (which returns how many ball-steps it made) for ``seconds``; (rate, ball-steps)."""
    for _ in range(20):  # warm-up
        step()
    done = 0
    start = time.perf_counter()
    while True:
        for _ in range(10):
            done += step()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed, done


def random_states(rows: tuple[str, ...], n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` states at centres of floor cells (not lava), velocities uniform in [-2, 2]^2."""
    cells = [(x + 0.5, y + 0.5) for y, row in enumerate(rows) for x, c in enumerate(row) if c == "."]
    picks = rng.integers(len(cells), size=n)
    return np.array([(*cells[i], *rng.uniform(-2, 2, 2)) for i in picks.tolist()])


def bench_env(seconds: float, rng: np.random.Generator) -> tuple[float, int]:
    """Steps per second of one ContinuousMazeEnv with random actions."""
    env = ContinuousMazeEnv()
    rows = env.rows
    env.reset(seed=0, options={"state": tuple(random_states(rows, 1, rng)[0])})
    actions = rng.uniform(-1, 1, (4096, 2)).astype(np.float32)
    k = 0

    def step() -> int:
        nonlocal k
        _, _, terminated, truncated, _ = env.step(actions[k % 4096])
        k += 1
        if terminated or truncated:
            env.reset(options={"state": tuple(random_states(rows, 1, rng)[0])})
        return 1

    return _timed(step, seconds)


def bench_batch(n: int, seconds: float, rng: np.random.Generator) -> tuple[float, int]:
    """Ball-steps per second of a PointMazeBatch of ``n`` balls, every ball stepped."""
    rows = labyrinth_rows()
    batch = PointMazeBatch(rows, n)
    batch.set_states(random_states(rows, n, rng))
    actions = rng.uniform(-1, 1, (64, n, 2))
    k = 0

    def step() -> int:
        nonlocal k
        batch.step(actions[k % 64])
        k += 1
        return n

    return _timed(step, seconds)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print one line per measurement."""
    p = argparse.ArgumentParser(prog="bench/point_maze.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=8.0, help="time budget of each measurement")
    p.add_argument("--sizes", default="1,16,64,256", help="batch sizes, comma-separated")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    rng = np.random.default_rng(args.seed)
    import mujoco

    print(f"MuJoCo {mujoco.__version__}, Python {platform.python_version()}, {platform.machine()}; "
          f"{args.seconds:g} s per measurement; one step = 0.01 s simulated")
    rate, done = bench_env(args.seconds, rng)
    print(f"{'ContinuousMazeEnv (1 env)':>28}: {rate:>10,.0f} steps/s ({done:,} steps)")
    for n in sizes:
        rate, done = bench_batch(n, args.seconds, rng)
        print(f"{f'PointMazeBatch n={n}':>28}: {rate:>10,.0f} ball-steps/s "
              f"({rate / n:,.0f} batch steps/s, {done:,} ball-steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
