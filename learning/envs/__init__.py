"""Gymnasium environments of the benchmarks, registered on import.

``import learning.envs`` registers ``hlm/Labyrinth-v0`` (MiniGrid-backed),
``hlm/LabyrinthFast-v0`` (table-backed), ``hlm/ContinuousLabyrinth-v0``
(the continuous labyrinth on gymnasium-robotics' PointMaze, imported only when
made) and ``hlm/Rooms-v0`` (DiRL's 16 rooms, :mod:`learning.envs.rooms`);
``gymnasium.make`` also finds them as ``"learning.envs:hlm/LabyrinthFast-v0"``
without a prior import.
Keyword arguments of ``gymnasium.make`` go to the environment's constructor
(see :mod:`learning.envs.labyrinth`).

The subpackage holds the environments themselves: gridworlds of any map
(:mod:`learning.envs.gridworld`), the labyrinth on them
(:mod:`learning.envs.labyrinth`), the continuous labyrinth
(:mod:`learning.envs.point_maze`) and the shortest way through a maze map
(:mod:`learning.envs.maze_distance`). May import: :mod:`learning.core`, nothing
else of ``learning``.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

LABYRINTH_ID = "hlm/Labyrinth-v0"
LABYRINTH_FAST_ID = "hlm/LabyrinthFast-v0"
CONTINUOUS_LABYRINTH_ID = "hlm/ContinuousLabyrinth-v0"
ROOMS_ID = "hlm/Rooms-v0"


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent)."""
    entry_points = {
        LABYRINTH_ID: "learning.envs.labyrinth:LabyrinthEnv",
        LABYRINTH_FAST_ID: "learning.envs.labyrinth:FastLabyrinthEnv",
        CONTINUOUS_LABYRINTH_ID: "learning.envs.point_maze:ContinuousMazeEnv",
        ROOMS_ID: "learning.envs.rooms:RoomsEnv",
    }
    for env_id, entry_point in entry_points.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)


register_envs()

__all__ = ["CONTINUOUS_LABYRINTH_ID", "LABYRINTH_FAST_ID", "LABYRINTH_ID", "ROOMS_ID", "register_envs"]
