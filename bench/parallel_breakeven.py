"""When a measurement pays for a Ray task: one subsystem's evaluation in the driver and as Ray tasks.

Usage (Ray's services listen on every interface, so run it in a loopback-only namespace)::

    unshare -n sh -c 'ip link set lo up && python bench/parallel_breakeven.py'

Times (median of 3, or of 2 for the continuous ones): c8's exact values and 300 rollouts on the
discrete labyrinth (the bundled library's policy, models/transfer/lab.yaml), the same exact
evaluation as one Ray task, and 300 rollouts of c8 on the continuous labyrinth (the bundled
continuous library's policy) alone, as one Ray task and as two tasks at once.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from hlm.io import load_model
from hlm.library import load_library
from learning.adapters.worlds import World, get_world
from learning.core.tasks import subsystem_tasks
from learning.distributed.ray_pool import RayPool
from learning.estimation.estimate import TabularPolicy
from learning.estimation.evaluation import evaluate
from learning.runs.run_folder import load_policy_table
from learning.training.train import SB3PPOTrainer

ROOT = Path(__file__).resolve().parent.parent


def median_time(f: Callable[[], Any], k: int = 3) -> float:
    """The median wall time of ``k`` calls."""
    times = []
    for _ in range(k):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    """Print the figures."""
    torch.set_num_threads(1)
    grid = get_world("labyrinth")
    assert isinstance(grid, World)
    task = {s.name: s for s in subsystem_tasks(load_model(ROOT / "models/labyrinth.yaml"))}["c8"]
    ref = load_library(ROOT / "models/transfer/lab.yaml").subsystems["c8"].policy
    assert ref is not None
    probs, modes = load_policy_table(ref.path, n_states=len(grid.live_states))
    table = TabularPolicy(grid.live_states, probs, modes)
    exact = median_time(lambda: evaluate(grid, table, task, "exact", 300, 1, True))
    rollouts = median_time(lambda: evaluate(grid, table, task, "rollouts", 300, 1, True))
    maze = get_world("point-maze")
    ctask = {s.name: s for s in subsystem_tasks(load_model(ROOT / "models/continuous_labyrinth.yaml"))}["c8"]
    cref = load_library(ROOT / "models/transfer/continuous/maze.yaml").subsystems["c8"].policy
    assert cref is not None
    cpol = SB3PPOTrainer.load_policy(cref.path, maze.observe)
    alone = median_time(lambda: evaluate(maze, cpol, ctask, "rollouts", 300, 1, False), 2)
    pool = RayPool(2)
    try:
        grid_call = (grid, table, task, "exact", 300, 1, True)
        maze_call = (maze, cpol, ctask, "rollouts", 300, 1, False)
        pool.evaluate([grid_call, grid_call])  # start both workers
        task_grid = median_time(lambda: pool.evaluate([grid_call]))
        task_maze = median_time(lambda: pool.evaluate([maze_call]), 2)
        two = median_time(lambda: pool.evaluate([maze_call, maze_call]), 2)
    finally:
        pool.close()
    print(f"gridworld: exact values {exact * 1000:.1f} ms, 300 rollouts {rollouts * 1000:.1f} ms; the exact "
          f"evaluation as one Ray task {task_grid * 1000:.1f} ms")
    print(f"point-maze: 300 rollouts {alone:.2f} s; as one Ray task {task_maze:.2f} s; two tasks at once "
          f"{two:.2f} s (one after the other: {2 * alone:.2f} s)")


if __name__ == "__main__":
    main()
