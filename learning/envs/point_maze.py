"""The continuous labyrinth: a ball rolled by planar forces, on gymnasium-robotics' PointMaze (MuJoCo).

The paper's continuous version of the labyrinth (``docs/labyrinth.md``, "Continuous version"):
a ball pushed by planar forces of magnitude at most 1, state (x, y, vx, vy). The walls and doors
are a PointMaze maze with 1 m cells; lava cells are plain floor for MuJoCo and end an episode as
a failure once the ball's centre is in the closed square of a lava cell. Any map drawn in the
gridworld format of :mod:`learning.envs.gridworld` (``#`` wall, ``.`` floor, ``L`` lava, ``G``
goal, one character per 1 m cell) works; its border must be walls, so that the ball stays on it.

Frames. Everything this module takes or returns (states, velocities, actions) is in the *map
frame*: metres, origin at the map's top-left corner, x to the right along a row (the column
index) and y downwards (the row index). The cell of column i and row j is the square
[i, i + 1] x [j, j + 1] with centre (i + 0.5, j + 0.5). PointMaze's MuJoCo frame (the *MuJoCo
frame*) has its origin at the map's centre and y pointing up, so for a map of W columns and H
rows, x_mujoco = x - W / 2 and y_mujoco = H / 2 - y; velocities and forces keep x and negate y.
:class:`MazeFrame` converts; nothing outside this module sees the MuJoCo frame. The shift by
W / 2 is a floating-point addition, so a state read back after :meth:`ContinuousMazeEnv.set_state`
equals the one set up to its rounding (about 2e-15 m; exactly for coordinates with a short
binary expansion such as cell centres).

Actions. The action set is the unit disk: an action a is replaced by a / max(1, |a|) before it
reaches MuJoCo (:func:`clip_to_disk`), so an action (3, 4) acts as (0.6, 0.8) and every action
of norm at most 1 passes unchanged. PointMaze's own clipping to [-1, 1]^2 then never changes it.
The action is MuJoCo's control; PointMaze's motors have gear 100, so the force is 100 |a| N on
a ball of 4.19 kg.

PointMaze facts this module relies on (gymnasium-robotics 1.4, checked by the tests):
``PointMazeEnv.point_env`` is a MuJoCo environment with ``frame_skip`` 1 and a MuJoCo step of
0.01 s (Euler), so one environment step is 0.01 s; its ``step`` clips the action to [-1, 1]^2,
clips each velocity component to [-5, 5] m/s (:data:`VELOCITY_LIMIT`), sets the control and runs
``mujoco.mj_step``; the ball is a sphere of radius 0.1 m (:data:`BALL_RADIUS`) on two slide
joints (qpos = position, qvel = velocity) with damping 1; walls are boxes of the maze's ``1``
cells. The maze's goal, its reward, its ``continuing_task`` and its random reset cells live in
``PointMazeEnv.step`` and ``PointMazeEnv.reset``, which this module never calls: it steps
``point_env`` directly and sets qpos and qvel itself, so PointMaze's goal logic cannot end or
change an episode.

:class:`PointMazeBatch` steps many balls on the same MuJoCo model without an environment per
ball, for measuring many rollouts fast; it reproduces :class:`ContinuousMazeEnv`'s physics
exactly (the tests compare them). :class:`MazeGeometry` answers the same questions about cells
(floor, lava, goal) without MuJoCo.

gymnasium-robotics and MuJoCo are imported when an environment or a batch is made; importing
this module needs neither (:class:`~hlm.errors.MissingDependencyError` otherwise).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hlm.errors import MissingDependencyError, ParameterError
from learning.envs.gridworld import SMALL_LAYOUT, GridLayout
from learning.envs.labyrinth import DOORS, GOAL_CELL, HEIGHT, INITIAL_STATE, LAVA_CELLS, WALL_RECTS, WIDTH

MazeState = tuple[float, float, float, float]
"""(x, y, vx, vy) in the map frame: metres and metres per second."""

VELOCITY_LIMIT = 5.0
"""PointMaze clips each velocity component to [-5, 5] m/s before every step (``PointEnv._clip_velocity``)."""

BALL_RADIUS = 0.1
"""The radius of PointMaze's ball in metres (``particle_geom`` in ``point.xml``)."""

DEFAULT_MAX_STEPS = 2000
"""Steps (0.01 s each) before an episode is truncated: 20 s, enough to roll the safe route to the goal."""

REWARDS = ("sparse", "none")
"""Reward schemes: ``sparse`` 1.0 on entering a goal cell, else 0; ``none`` always 0 (a wrapper rewards)."""

_CELL_CHARS = frozenset("#.LG")


def labyrinth_rows() -> tuple[str, ...]:
    """The discrete labyrinth's 20 x 20 map as rows (``docs/labyrinth.md``, "Map").

    Built with :meth:`GridLayout.from_rects` from the labyrinth's ``WALL_RECTS``, ``DOORS``,
    ``LAVA_CELLS`` and ``GOAL_CELL``.

    Returns:
        20 strings of 20 characters, the top row first.
    """
    layout = GridLayout.from_rects("labyrinth", WIDTH, HEIGHT, WALL_RECTS, DOORS, LAVA_CELLS,
                                   [GOAL_CELL], INITIAL_STATE)
    return layout.rows


def _small_labyrinth_rows() -> tuple[str, ...]:
    return SMALL_LAYOUT.rows


LAYOUTS: dict[str, tuple[Callable[[], tuple[str, ...]], tuple[int, int]]] = {
    "labyrinth": (labyrinth_rows, INITIAL_STATE[:2]),
    "small_labyrinth": (_small_labyrinth_rows, SMALL_LAYOUT.initial_state[:2]),
}
"""Named maps: their rows and their start cell (column, row); episodes start at its centre, at rest."""


def read_map(path: str | Path) -> tuple[str, ...]:
    """The rows of a map file drawn in the gridworld format (``#`` wall, ``.`` floor, ``L``, ``G``).

    Blank lines and the spaces around each row are dropped, as in :meth:`GridLayout.from_text`.

    Args:
        path: The text file.

    Returns:
        The rows, the top row first.

    Raises:
        ParameterError: The file cannot be read, or its map is invalid (:func:`check_rows`).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(f"cannot read the map file {path}: {exc}") from None
    rows = tuple(line.strip() for line in text.splitlines() if line.strip())
    return check_rows(rows, f"the map file {path}")


def check_rows(rows: Sequence[str], what: str = "rows") -> tuple[str, ...]:
    """``rows`` as a tuple, if they draw a map a ball can roll on.

    Args:
        rows: One string per row, one character per 1 m cell.
        what: How messages name the map.

    Returns:
        The rows as a tuple of strings.

    Raises:
        ParameterError: No rows, rows of different lengths, characters other than ``# . L G``, a
            border cell that is not a wall, or no floor cell (every problem, together).
    """
    if isinstance(rows, str) or not all(isinstance(r, str) for r in rows):
        raise ParameterError(f"{what}: expected a sequence of strings, found {rows!r}")
    rows = tuple(rows)
    if not rows or not rows[0]:
        raise ParameterError(f"{what}: no rows")
    width = len(rows[0])
    problems = []
    for y, row in enumerate(rows):
        if len(row) != width:
            problems.append(f"row {y} has {len(row)} cells, expected {width}")
        bad = sorted(set(row) - _CELL_CHARS)
        if bad:
            problems.append(f"row {y}: unknown cell characters {''.join(bad)!r} (expected # . L G)")
    if not problems:
        border = [(x, y) for y, row in enumerate(rows) for x, c in enumerate(row)
                  if c != "#" and (x in (0, width - 1) or y in (0, len(rows) - 1))]
        if border:
            problems.append(f"the border must be walls (the ball would roll off the map); "
                            f"open border cells (x, y): {', '.join(map(str, border[:8]))}")
        if not any("." in row for row in rows):
            problems.append("no floor cell ('.')")
    if problems:
        raise ParameterError(f"{what}:\n  " + "\n  ".join(problems))
    return rows


def _cell_mask(rows: tuple[str, ...], chars: str) -> np.ndarray:
    """Boolean (width, height) mask, indexed [x, y], of the cells drawn as one of ``chars``."""
    return np.array([[row[x] in chars for row in rows] for x in range(len(rows[0]))], dtype=bool)


def _in_cells(mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Which points lie in the closed square of some cell marked in ``mask`` ([x, y] indexed).

    A point on an edge or corner lies in every cell around it. Non-finite points lie in none.
    """
    w, h = mask.shape
    x, y = xy[..., 0], xy[..., 1]
    out = np.zeros(x.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        columns = (np.ceil(x) - 1, np.floor(x))  # cell i holds x iff x - 1 <= i <= x
        lines = (np.ceil(y) - 1, np.floor(y))
        for ix in columns:
            for iy in lines:
                ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
                i = np.where(ok, ix, 0).astype(np.intp)
                j = np.where(ok, iy, 0).astype(np.intp)
                out |= ok & mask[i, j]
    return out


def _cell_set(mask: np.ndarray) -> frozenset[tuple[int, int]]:
    """The (x, y) cells marked in an [x, y] mask."""
    return frozenset((int(x), int(y)) for x, y in np.argwhere(mask).tolist())


def _point_in(cells: frozenset[tuple[int, int]], x: float, y: float) -> bool:
    """Whether (x, y) lies in the closed square of one of ``cells`` (:func:`_in_cells` for one point)."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    columns = {math.floor(x), math.ceil(x) - 1}
    lines = {math.floor(y), math.ceil(y) - 1}
    return any((i, j) in cells for i in columns for j in lines)


def clip_to_disk(actions: Any) -> np.ndarray:
    """Actions clipped to the unit disk: a / max(1, |a|), row by row.

    Args:
        actions: One action (2,) or a batch (n, 2), any real numbers.

    Returns:
        float64 array of the same shape; actions of norm at most 1 unchanged.

    Raises:
        ParameterError: A shape other than (2,) or (n, 2), or a non-finite component.
    """
    a = np.asarray(actions, dtype=np.float64)
    if a.shape[-1:] != (2,) or a.ndim > 2:
        raise ParameterError(f"an action is a planar force (fx, fy); found shape {a.shape}")
    if not np.isfinite(a).all():
        raise ParameterError(f"actions must be finite, found {actions!r}")
    norm = np.hypot(a[..., 0], a[..., 1])
    out: np.ndarray = a / np.maximum(norm, 1.0)[..., None]
    return out


@dataclass(frozen=True)
class MazeFrame:
    """Conversion between the map frame and PointMaze's MuJoCo frame of a map (module docstring).

    Every method works on one point (2,) or a batch (..., 2).

    Attributes:
        width: Columns of the map (metres).
        height: Rows of the map (metres).
    """

    width: int
    height: int

    def position_to_mujoco(self, xy: Any) -> np.ndarray:
        """Map-frame positions in the MuJoCo frame: (x - W / 2, H / 2 - y)."""
        p = np.asarray(xy, dtype=np.float64)
        return np.stack([p[..., 0] - self.width / 2, self.height / 2 - p[..., 1]], axis=-1)

    def position_from_mujoco(self, xy: Any) -> np.ndarray:
        """MuJoCo-frame positions in the map frame: (x + W / 2, H / 2 - y)."""
        p = np.asarray(xy, dtype=np.float64)
        return np.stack([p[..., 0] + self.width / 2, self.height / 2 - p[..., 1]], axis=-1)

    @staticmethod
    def vector_to_mujoco(v: Any) -> np.ndarray:
        """Map-frame velocities or forces in the MuJoCo frame: (vx, -vy) (its own inverse)."""
        out = np.array(v, dtype=np.float64)
        out[..., 1] = -out[..., 1]
        return out

    vector_from_mujoco = vector_to_mujoco

    def state_to_mujoco(self, state: Any) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame states (x, y, vx, vy) as MuJoCo's (qpos, qvel)."""
        s = np.asarray(state, dtype=np.float64)
        return self.position_to_mujoco(s[..., :2]), self.vector_to_mujoco(s[..., 2:])

    def state_from_mujoco(self, qpos: Any, qvel: Any) -> np.ndarray:
        """MuJoCo's (qpos, qvel) as map-frame states (x, y, vx, vy)."""
        return np.concatenate([self.position_from_mujoco(qpos), self.vector_from_mujoco(qvel)], axis=-1)


def make_point_maze(rows: Sequence[str]) -> Any:
    """gymnasium-robotics' ``PointMazeEnv`` for a map: ``#`` cells are its walls (``1``), all else floor.

    Its goal logic is set to the mildest setting (``continuing_task=True``, ``reset_target=False``)
    although this module never runs it. The temporary model file PointMaze writes is removed once
    MuJoCo has compiled it.

    Args:
        rows: The map (:func:`check_rows`).

    Returns:
        The ``PointMazeEnv``; its ``point_env`` holds the MuJoCo model and data.

    Raises:
        MissingDependencyError: gymnasium-robotics (or MuJoCo) is not installed.
        ParameterError: An invalid map.
    """
    rows = check_rows(rows)
    try:
        # gymnasium-robotics prints a notice about its Adroit hand environments on import; this
        # project uses none of them, so the notice is kept off the user's terminal
        with contextlib.redirect_stderr(io.StringIO()):
            from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv
    except ImportError:
        raise MissingDependencyError("gymnasium_robotics", "continuous") from None
    maze_map = [[1 if c == "#" else 0 for c in row] for row in rows]
    env = PointMazeEnv(maze_map=maze_map, reward_type="sparse", continuing_task=True, reset_target=False)
    with contextlib.suppress(OSError):
        os.remove(env.tmp_xml_file_path)
    return env


def _resolve_map(rows: Sequence[str] | None, layout: str | None
                 ) -> tuple[tuple[str, ...], str, tuple[int, int] | None]:
    """The rows, the name and the start cell (None: the first floor cell) of ``rows`` or ``layout``."""
    if rows is not None and layout is not None:
        raise ParameterError(f"give rows or a layout name, not both (layout={layout!r})")
    if rows is not None:
        return check_rows(rows), "custom", None
    name = "labyrinth" if layout is None else layout
    if name not in LAYOUTS:
        raise ParameterError(f"unknown layout {name!r}; known: {', '.join(LAYOUTS)}")
    make, start = LAYOUTS[name]
    return make(), name, start


class _MazeGeometry:
    """Cells, frame and state checks shared by :class:`ContinuousMazeEnv` and :class:`PointMazeBatch`."""

    rows: tuple[str, ...]
    width: int
    height: int
    frame: MazeFrame
    _open: np.ndarray
    _lava: np.ndarray
    _goal: np.ndarray

    def _set_rows(self, rows: tuple[str, ...]) -> None:
        self.rows = rows
        self.width, self.height = len(rows[0]), len(rows)
        self.frame = MazeFrame(self.width, self.height)
        self._open = _cell_mask(rows, ".LG")
        self._lava = _cell_mask(rows, "L")
        self._goal = _cell_mask(rows, "G")
        self._open_cells = _cell_set(self._open)
        self._lava_cells = _cell_set(self._lava)
        self._goal_cells = _cell_set(self._goal)

    def in_lava(self, states: Any) -> np.ndarray:
        """Which states' centres lie in the closed square of a lava cell.

        Args:
            states: (n, 4) states or (n, 2) positions in the map frame (or a single one).

        Returns:
            (n,) bool (a 0-d array for a single state).
        """
        return _in_cells(self._lava, np.asarray(states, dtype=np.float64)[..., :2])

    def in_goal(self, states: Any) -> np.ndarray:
        """Which states' centres lie in the closed square of a goal (``G``) cell (as :meth:`in_lava`)."""
        return _in_cells(self._goal, np.asarray(states, dtype=np.float64)[..., :2])

    def on_floor(self, states: Any) -> np.ndarray:
        """Which states' centres lie in the closed square of a non-wall cell (as :meth:`in_lava`)."""
        return _in_cells(self._open, np.asarray(states, dtype=np.float64)[..., :2])


class MazeGeometry(_MazeGeometry):
    """A map's cells and frame without MuJoCo: which states are on the floor, in lava, in a goal.

    The same checks as :class:`ContinuousMazeEnv` and :class:`PointMazeBatch` make (closed cell
    squares), for code that decides conditions without simulating.

    Args:
        rows: The map (:func:`check_rows`).

    Attributes:
        rows: The map.
        width: Columns (metres).
        height: Rows (metres).
        frame: Its :class:`MazeFrame`.

    Raises:
        ParameterError: An invalid map.
    """

    def __init__(self, rows: Sequence[str]) -> None:
        self._set_rows(check_rows(rows))


def _as_state(state: object) -> np.ndarray | None:
    """``state`` as a float64 (4,) array of finite reals, or None."""
    if isinstance(state, tuple | list):
        if len(state) != 4 or any(isinstance(v, bool) or not isinstance(v, int | float | np.number)
                                  for v in state):
            return None
    elif not (isinstance(state, np.ndarray) and state.shape == (4,) and state.dtype.kind in "iuf"):
        return None
    s = np.asarray(state, dtype=np.float64)
    return s if np.isfinite(s).all() else None


class ContinuousMazeEnv(_MazeGeometry, gym.Env[np.ndarray, np.ndarray]):
    """A ball rolled through a maze by planar forces (``hlm/ContinuousLabyrinth-v0``), on PointMaze.

    The standalone task: reward 1.0 on the step that enters a goal cell (``reward="sparse"``);
    an episode terminates in lava (``info["failure"]``, which takes precedence on a shared edge)
    or in a goal cell (``info["is_success"]``) and is truncated after ``max_steps`` steps. A step
    is 0.01 s of MuJoCo time. Frames and actions as in the module docstring; ``info["force"]`` is
    the action after :func:`clip_to_disk`.

    Args:
        rows: The map (gridworld format, 1 m cells); or None for ``layout``.
        layout: A name in :data:`LAYOUTS` (default ``labyrinth``), if ``rows`` is None.
        initial_state: (x, y, vx, vy) where episodes start unless reset's options name a state;
            default: the layout's start cell's centre (a map's first floor cell's), at rest.
        max_steps: Steps before truncation.
        reward: A scheme of :data:`REWARDS`.

    Attributes:
        point_maze: gymnasium-robotics' ``PointMazeEnv`` that built the model (never stepped).
        point_env: Its ``point_env``, which every step runs.
        ball_radius: The ball's radius from the model (0.1 m).
        dt: Seconds per step (0.01).

    Raises:
        ParameterError: An invalid map, layout, initial state, ``max_steps`` or ``reward``.
        MissingDependencyError: gymnasium-robotics is not installed.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, rows: Sequence[str] | None = None, layout: str | None = None,
                 initial_state: Sequence[float] | None = None, max_steps: int = DEFAULT_MAX_STEPS,
                 reward: str = "sparse") -> None:
        map_rows, self.layout_name, start = _resolve_map(rows, layout)
        if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
            raise ParameterError(f"max_steps must be a positive integer, found {max_steps!r}")
        if reward not in REWARDS:
            raise ParameterError(f"reward must be one of {', '.join(REWARDS)}, found {reward!r}")
        self._set_rows(map_rows)
        if initial_state is None:
            if start is None:
                start = next((x, y) for y, row in enumerate(map_rows) for x, c in enumerate(row) if c == ".")
            initial_state = (start[0] + 0.5, start[1] + 0.5, 0.0, 0.0)
        self.initial_state = self.check_state(initial_state, "initial_state")
        self.max_steps = int(max_steps)
        self.reward = reward
        self.point_maze = make_point_maze(map_rows)
        self.point_env = self.point_maze.point_env
        self._model = self.point_env.model
        self._data = self.point_env.data
        self.ball_radius = float(self._model.geom_size[self._model.geom("particle_geom").id][0])
        self.dt = float(self.point_env.dt)
        inf = np.inf
        self.observation_space: spaces.Box = spaces.Box(
            low=np.array([0.0, 0.0, -inf, -inf]), high=np.array([self.width, self.height, inf, inf],
                                                                  dtype=np.float64), dtype=np.float64)
        self.action_space: spaces.Box = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self.step_count = 0
        self._in_goal_now = False
        self._put(self.initial_state)

    def get_state(self) -> MazeState:
        """The current (x, y, vx, vy) in the map frame."""
        qx, qy = self._data.qpos.tolist()
        vx, vy = self._data.qvel.tolist()
        return (qx + self.width / 2, self.height / 2 - qy, vx, -vy)

    def is_valid_state(self, state: object) -> bool:
        """Whether ``state`` is (x, y, vx, vy) of finite reals with the centre off the walls.

        The centre must lie in the closed square of a floor, lava or goal cell; lava states are
        valid (and failures), as in the gridworlds. The ball may overlap a wall by up to its
        radius; MuJoCo's contact then pushes it out.
        """
        s = _as_state(state)
        return s is not None and _point_in(self._open_cells, float(s[0]), float(s[1]))

    def is_failure(self, state: Sequence[float] | np.ndarray) -> bool:
        """Whether the centre of ``state`` lies in the closed square of a lava cell."""
        return _point_in(self._lava_cells, float(state[0]), float(state[1]))

    def is_goal(self, state: Sequence[float] | np.ndarray) -> bool:
        """Whether the centre of ``state`` lies in the closed square of a goal cell."""
        return _point_in(self._goal_cells, float(state[0]), float(state[1]))

    def check_state(self, state: object, what: str = "state") -> MazeState:
        """``state`` as a tuple of floats, if an episode can be in it (valid, not lava).

        Raises:
            ParameterError: A malformed state, a centre in a wall or outside the map, or lava.
        """
        if not self.is_valid_state(state):
            raise ParameterError(f"{what}: expected (x, y, vx, vy), finite, with (x, y) in a cell of the "
                                 f"{self.width} x {self.height} map that is not a wall; found {state!r}")
        s = np.asarray(state, dtype=np.float64)
        if self.is_failure(s):
            raise ParameterError(f"{what}: {state!r} is in lava")
        return (float(s[0]), float(s[1]), float(s[2]), float(s[3]))

    def _put(self, state: MazeState) -> None:
        """Reset MuJoCo's data (time 0, no warm start, no control) and set qpos and qvel to ``state``."""
        import mujoco

        qpos, qvel = self.frame.state_to_mujoco(state)
        mujoco.mj_resetData(self._model, self._data)
        self.point_env.set_state(qpos, qvel)  # sets qpos, qvel and runs mj_forward
        self._in_goal_now = self.is_goal(state)

    def set_state(self, state: Sequence[float]) -> np.ndarray:
        """Put the ball in ``state`` (valid, not lava) and return its observation.

        MuJoCo's whole data is reset first, so what follows depends only on the state and the
        actions. The step count is kept.

        Raises:
            ParameterError: An invalid or lava state.
        """
        self._put(self.check_state(state))
        return self._obs()

    def _obs(self) -> np.ndarray:
        return np.array(self.get_state())

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``options["state"]`` or the initial state, exactly (no noise).

        Args:
            seed: Seeds ``np_random`` (the dynamics use no randomness).
            options: ``{"state": (x, y, vx, vy)}`` to start there.

        Returns:
            The observation and an empty info.

        Raises:
            ParameterError: An invalid or lava start state.
        """
        super().reset(seed=seed)
        start = self.initial_state
        if options and options.get("state") is not None:
            start = self.check_state(options["state"], "options['state']")
        self._put(start)
        self.step_count = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Push the ball with ``action`` (clipped to the unit disk) for 0.01 s and report the outcome.

        Raises:
            ParameterError: An action that is not two finite numbers.
        """
        force = clip_to_disk(action)
        if force.shape != (2,):
            raise ParameterError(f"step takes one action (fx, fy), found shape {force.shape}")
        was_in_goal = self._in_goal_now
        self.point_env.step(self.frame.vector_to_mujoco(force))
        self.step_count += 1
        obs = self._obs()
        failure = self.is_failure(obs)
        goal = not failure and self.is_goal(obs)
        self._in_goal_now = goal
        reward = 1.0 if self.reward == "sparse" and goal and not was_in_goal else 0.0
        info = {"failure": failure, "is_success": goal, "force": force}
        return obs, reward, failure or goal, self.step_count >= self.max_steps, info

    def close(self) -> None:
        """Close PointMaze's environment."""
        self.point_maze.close()


class PointMazeBatch(_MazeGeometry):
    """``n`` balls in the same maze, stepped together on one MuJoCo model (fast rollouts).

    Holds ``n`` ``mujoco.MjData`` of the ``MjModel`` that PointMaze builds for ``rows`` and
    steps each with ``mujoco.mj_step``, doing to the physics exactly what
    :meth:`ContinuousMazeEnv.step` does: the action is clipped to the unit disk and turned into
    the MuJoCo frame, each velocity component is clipped to [-5, 5], the control is set and the
    model is stepped ``frame_skip`` (1) times. (PointMaze's step also runs ``mj_forward`` after
    clipping the velocity and ``mj_rnePostConstraint`` after the step; neither changes what the
    next ``mj_step`` computes from qpos, qvel, the control and the warm start, so they are left
    out.) Lava and goal cells end nothing here: the caller decides with :meth:`in_lava` and
    :meth:`in_goal` which rows to keep stepping. Until :meth:`set_states`, every ball rests at
    the centre of the map's first floor cell (reading order).

    Args:
        rows: The map (gridworld format, 1 m cells), e.g. :func:`labyrinth_rows`.
        n: Number of balls.

    Attributes:
        n: Number of balls.
        model: The MuJoCo model.
        frame_skip: MuJoCo steps per step (PointMaze's, 1).
        dt: Seconds per step.

    Raises:
        ParameterError: An invalid map or ``n``.
        MissingDependencyError: gymnasium-robotics is not installed.
    """

    def __init__(self, rows: Sequence[str], n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ParameterError(f"n must be a positive integer, found {n!r}")
        self._set_rows(check_rows(rows))
        self._point_maze = make_point_maze(self.rows)
        import mujoco

        point_env = self._point_maze.point_env
        self.n = int(n)
        self.model = point_env.model
        self.frame_skip = int(point_env.frame_skip)
        self.dt = float(point_env.dt)
        self._data = [mujoco.MjData(self.model) for _ in range(self.n)]
        self._states = np.zeros((self.n, 4))
        x, y = next((x, y) for y, row in enumerate(self.rows) for x, c in enumerate(row) if c == ".")
        self.set_states(np.tile([x + 0.5, y + 0.5, 0.0, 0.0], (self.n, 1)))

    def _rows_of(self, active: Any) -> np.ndarray:
        """``active`` (None, indices or an (n,) bool mask) as an index array."""
        if active is None:
            return np.arange(self.n)
        idx = np.asarray(active)
        if idx.size == 0:
            return np.zeros(0, dtype=np.intp)
        if idx.dtype == bool:
            if idx.shape != (self.n,):
                raise ParameterError(f"an active mask must have shape ({self.n},), found {idx.shape}")
            return np.flatnonzero(idx)
        if idx.ndim != 1 or idx.dtype.kind not in "iu" or (idx.size and not bool(
                idx.min() >= 0 and idx.max() < self.n)):
            raise ParameterError(f"active must be indices in 0..{self.n - 1} or a bool mask, "
                                 f"found {active!r}")
        if np.unique(idx).size != idx.size:
            raise ParameterError(f"active names a ball twice: {active!r}")
        return idx.astype(np.intp)

    def set_states(self, states: Any, active: Any = None) -> None:
        """Put balls in ``states``, each ball's MuJoCo data reset first (as ``ContinuousMazeEnv.set_state``).

        Args:
            states: (n, 4) map-frame states, or one per active row (k, 4) if ``active`` is given.
            active: None (all balls), indices or an (n,) bool mask of the balls to set.

        Raises:
            ParameterError: A wrong shape, or a state that is not finite, has its centre in a wall
                or outside the map, or is in lava (every row named).
        """
        import mujoco

        idx = self._rows_of(active)
        s = np.asarray(states, dtype=np.float64)
        if s.shape != (idx.size, 4):
            raise ParameterError(f"expected states of shape ({idx.size}, 4), found {s.shape}")
        bad = ~(np.isfinite(s).all(axis=1) & self.on_floor(s)) | self.in_lava(s)
        if bad.any():
            rows = np.flatnonzero(bad)[:8].tolist()
            raise ParameterError(f"states must be finite, with the centre in a cell that is not a wall and "
                                 f"not lava; bad rows {rows}: {s[rows].tolist()}")
        qpos, qvel = self.frame.state_to_mujoco(s)
        for k, r in enumerate(idx.tolist()):
            d = self._data[r]
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = qpos[k]
            d.qvel[:] = qvel[k]
            mujoco.mj_forward(self.model, d)
        self._states[idx] = s

    def step(self, actions: Any, active: Any = None) -> np.ndarray:
        """Step balls for 0.01 s each with their actions (clipped to the unit disk).

        Args:
            actions: (n, 2) map-frame actions, or one per active row (k, 2) in ``active``'s order.
            active: None (all balls), indices or an (n,) bool mask of the balls to step; the others
                stay as they are (no time passes for them).

        Returns:
            (n, 4) the states of all balls after the step (a copy).

        Raises:
            ParameterError: A wrong shape or a non-finite action.
        """
        import mujoco

        idx = self._rows_of(active)
        forces = clip_to_disk(actions)
        if forces.shape != (idx.size, 2):
            raise ParameterError(f"expected actions of shape ({idx.size}, 2), found {forces.shape}")
        ctrl = self.frame.vector_to_mujoco(forces)
        model, data, nstep, limit = self.model, self._data, self.frame_skip, VELOCITY_LIMIT
        # The cached states hold each ball's qvel up to an exact sign flip, so the rows whose
        # velocity needs PointMaze's clip are known beforehand (clipping the others is a no-op).
        too_fast = np.any(np.abs(self._states[idx, 2:]) > limit, axis=1).tolist()
        qpos = np.empty((idx.size, 2))
        qvel = np.empty((idx.size, 2))
        for k, r in enumerate(idx.tolist()):
            d = data[r]
            if too_fast[k]:
                np.clip(d.qvel, -limit, limit, out=d.qvel)
            d.ctrl[:] = ctrl[k]
            mujoco.mj_step(model, d, nstep)
            qpos[k] = d.qpos
            qvel[k] = d.qvel
        self._states[idx] = self.frame.state_from_mujoco(qpos, qvel)
        return self._states.copy()

    def states(self) -> np.ndarray:
        """(n, 4) the balls' current map-frame states (a copy)."""
        return self._states.copy()
