"""The 16-rooms benchmark of DiRL (Jothimurugan et al., NeurIPS 2021): a point moved through rooms.

The environment of DiRL's 16-rooms experiments (``docs/rooms.md`` states its facts and where
they were read), written anew for this project:

- *Map.* A 4 x 4 grid of rooms. A room is 8 x 8 and a wall 2 thick, so room (r, c) (row r,
  column c) is the closed box [10 r, 10 r + 8] x [10 c, 10 c + 8] and the wall strip beyond it,
  10 r + 8 < y < 10 r + 10 (or the same in x), separates it from its neighbour. A door is a gap
  in that strip spanning relative coordinates 3 to 5 (closed): the door below room (r, c) is
  10 r + 8 < y < 10 r + 10, 10 c + 3 <= x <= 10 c + 5, the door to its right is the same with y
  and x exchanged. The free space is the union of the rooms and the open doors.
- *Coordinates.* The state's first coordinate ``y`` is the room's row direction, the second
  ``x`` its column direction (DiRL's rooms are indexed as matrices are, (row, column)). Positions
  lie in [0, 40] x [0, 40].
- *Doors.* ``rooms`` (DiRL's env 3) opens every door between neighbouring rooms; ``rooms:blocked``
  (env 4) closes the four of :data:`BLOCKED_DOORS`.
- *Dynamics.* An action a in [-1, 1]^2 (clipped to it) moves by (v cos t, v sin t) in (y, x),
  with speed v = a0 (half the wall's thickness, 1, times a0) and angle t = a1 pi / 2. The step
  succeeds when the straight segment from the old position to the new one lies in the free
  space; otherwise the position stays and the state is marked *crashed*, a failure (DiRL's own
  environment ends its episode there). No noise: the dynamics are deterministic.
- *Start.* Uniform over the centre region of room (0, 0); a room's centre region is the 2 x 2
  box around its centre, [10 r + 3, 10 r + 5] x [10 c + 3, 10 c + 5].
- *Horizon.* 180 steps (:data:`HORIZON`).

Since a step is at most 1 long and a wall 2 thick, a segment that leaves a room's box can only
enter the door beside it; it is clear when its end lies in the free space and, where it passes
between a room and a door, it crosses their shared face inside the door's span
(:func:`segment_clear`; :func:`segment_clear_sampled` checks the same by points along the segment).

The state is (y, x, crashed), crashed 0.0 or 1.0. :class:`RoomsEnv` is the Gymnasium environment
(``hlm/Rooms-v0``); :class:`RoomsWorld` is the :class:`~learning.core.adapter.EnvAdapter` of
``hlm-train --env rooms`` and ``--env rooms:blocked``, with a batched simulator and a progress
reward (the way's length to the exit region's centre around walls, as the continuous labyrinth's).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hlm.errors import ParameterError, RegionError
from hlm.model import Condition, State
from learning.core.adapter import StateBatch, condition_contains, sample_where

GRID = 4
"""Rooms per row and per column."""
ROOM = 8.0
"""A room's side."""
WALL = 2.0
"""A wall's thickness."""
CELL = ROOM + WALL
"""A room and the wall beyond it (DiRL's partition size)."""
DOOR = (3.0, 5.0)
"""A door's span, in coordinates relative to its room's corner (closed)."""
SIZE = GRID * CELL
"""The side of the whole grid: positions lie in [0, SIZE]^2."""
MAX_SPEED = WALL / 2.0
"""The speed of a0 = 1 (DiRL: half the wall's thickness)."""
HORIZON = 180
"""Steps of DiRL's 16-rooms episodes."""
START_ROOM = (0, 0)
"""Episodes start in this room's centre region."""
GOAL_ROOM = (3, 3)
"""The standalone environment's goal (DiRL's final room of envs 3 and 4)."""
Room = tuple[int, int]
Door = tuple[Room, Room]
BLOCKED_DOORS: tuple[Door, ...] = (((0, 1), (1, 1)), ((0, 2), (1, 2)), ((1, 3), (2, 3)), ((2, 2), (3, 2)))
"""The doors that DiRL's env 4 (``rooms:blocked``) closes; the door (2, 3)-(3, 3) stays open."""
EXIT_BONUS = 10.0
"""The subsystem reward on reaching the exit (about a two-room way's length)."""
CRASH_PENALTY = -10.0
"""The subsystem reward of a failure: a crash into a wall, or entering the avoid set."""


def all_doors() -> tuple[Door, ...]:
    """Every door between neighbouring rooms, each as (upper or left room, the other)."""
    out: list[Door] = []
    for r in range(GRID):
        for c in range(GRID):
            if r + 1 < GRID:
                out.append(((r, c), (r + 1, c)))
            if c + 1 < GRID:
                out.append(((r, c), (r, c + 1)))
    return tuple(out)


def centre_box(room: Room) -> tuple[tuple[float, float], tuple[float, float]]:
    """The centre region of ``room``: ((y_low, x_low), (y_high, x_high)), a 2 x 2 box."""
    r, c = room
    centre = (CELL * r + ROOM / 2.0, CELL * c + ROOM / 2.0)
    half = WALL / 2.0
    return (centre[0] - half, centre[1] - half), (centre[0] + half, centre[1] + half)


@dataclass(frozen=True)
class RoomsMap:
    """Which doors are open; the free space's tests, batched over (n, 2) positions (y, x).

    Attributes:
        doors: The open doors, each (room, room below it) or (room, room right of it).
    """

    doors: frozenset[Door]

    def __post_init__(self) -> None:
        known = set(all_doors())
        bad = sorted(d for d in self.doors if d not in known)
        if bad:
            raise ParameterError(f"not doors between neighbouring rooms (upper or left room first): {bad}")

    @classmethod
    def open(cls, blocked: Iterable[Door] = ()) -> RoomsMap:
        """Every door open except ``blocked``."""
        closed = set(blocked)
        return cls(frozenset(d for d in all_doors() if d not in closed))

    @property
    def _down(self) -> np.ndarray:
        return _door_table(self.doors, 0)

    @property
    def _right(self) -> np.ndarray:
        return _door_table(self.doors, 1)

    def pieces(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(free, in a room's box, in a door below, in a door to the right) per position."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        y, x = p[:, 0], p[:, 1]
        inside = (y >= 0) & (y <= SIZE) & (x >= 0) & (x <= SIZE)
        r = np.clip(np.floor(y / CELL), 0, GRID - 1).astype(np.intp)
        c = np.clip(np.floor(x / CELL), 0, GRID - 1).astype(np.intp)
        inside &= (np.floor(y / CELL) < GRID) & (np.floor(x / CELL) < GRID)
        ry, rx = y - CELL * r, x - CELL * c
        room = inside & (ry <= ROOM) & (rx <= ROOM)
        down = inside & (ry > ROOM) & (rx >= DOOR[0]) & (rx <= DOOR[1]) & self._down[r, c]
        right = inside & (rx > ROOM) & (ry >= DOOR[0]) & (ry <= DOOR[1]) & self._right[r, c]
        return room | down | right, room, down, right

    def free(self, points: np.ndarray) -> np.ndarray:
        """Whether each position lies in the free space (a room's box or an open door)."""
        return self.pieces(points)[0]


@cache
def _door_table(doors: frozenset[Door], axis: int) -> np.ndarray:
    table = np.zeros((GRID, GRID), dtype=bool)
    for a, b in doors:
        if b[axis] == a[axis] + 1:
            table[a] = True
    return table


def segment_clear(rooms: RoomsMap, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Whether each segment start -> end (rows of (n, 2) arrays) lies in the free space.

    The starts must be free and every segment at most 1 long (shorter than a wall is thick), so
    a segment joins one room's box and one door at most. It is clear when its end is free and,
    if one end is in a room's box and the other in a door, the segment crosses their shared face
    (the room's side, or the next room's side) inside the door's span.
    """
    a = np.asarray(start, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(end, dtype=np.float64).reshape(-1, 2)
    ok, b_room, b_down, b_right = rooms.pieces(b)
    _, a_room, a_down, a_right = rooms.pieces(a)
    mixed = ok & (a_room != b_room)
    if not mixed.any():
        return ok
    # q: the end in a room's box; d: the end in a door
    q = np.where(a_room[:, None], a, b)
    d = np.where(a_room[:, None], b, a)
    d_down = np.where(a_room, b_down, a_down)
    d_right = np.where(a_room, b_right, a_right)
    for axis, in_door in ((0, d_down), (1, d_right)):
        rows = np.flatnonzero(mixed & in_door)
        if rows.size == 0:
            continue
        other = 1 - axis
        qa, da = q[rows, axis], d[rows, axis]
        door_room = np.floor(da / CELL)
        same_room = np.floor(qa / CELL) == door_room
        face = np.where(same_room, CELL * door_room + ROOM, CELL * (door_room + 1))
        cross = q[rows, other] + (d[rows, other] - q[rows, other]) * (face - qa) / (da - qa)
        rel = cross - CELL * np.floor(d[rows, other] / CELL)
        ok[rows] = (rel >= DOOR[0]) & (rel <= DOOR[1])
    return ok


def segment_clear_sampled(rooms: RoomsMap, start: Sequence[float], end: Sequence[float],
                          points: int = 4001) -> bool:
    """A plain reference for one segment: whether ``points`` evenly spaced points on it are free."""
    t = np.linspace(0.0, 1.0, points)[:, None]
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    return bool(rooms.free(a + t * (b - a)).all())


def displacement(actions: np.ndarray) -> np.ndarray:
    """(n, 2) moves (dy, dx) of actions (clipped to [-1, 1]^2): speed a0, angle a1 pi / 2."""
    a = np.clip(np.asarray(actions, dtype=np.float64).reshape(-1, 2), -1.0, 1.0)
    v, t = a[:, 0] * MAX_SPEED, a[:, 1] * (math.pi / 2.0)
    return np.stack([v * np.cos(t), v * np.sin(t)], axis=1)


def step_states(rooms: RoomsMap, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The (n, 3) states (y, x, crashed) after one step each: moved if clear, else crashed in place.

    A crashed state stays as it is.
    """
    s = np.array(states, dtype=np.float64).reshape(-1, 3)
    live = s[:, 2] == 0.0
    new = s[:, :2] + displacement(actions)
    clear = live & segment_clear(rooms, s[:, :2], new)
    s[clear, :2] = new[clear]
    s[live & ~clear, 2] = 1.0
    return s


class RoomsEnv(gym.Env[np.ndarray, np.ndarray]):
    """DiRL's 16 rooms as a Gymnasium environment (``hlm/Rooms-v0``): the position (y, x) observed.

    An episode starts uniformly in the start room's centre region (or at ``options["state"]``),
    terminates with ``info["failure"]`` on a crash (the position stays) and with reward 1.0 and
    ``info["is_success"]`` on entering the goal room's centre region, and is truncated after
    ``max_steps`` steps. :meth:`get_state` is (y, x, crashed).

    Args:
        blocked: Close DiRL's env-4 doors (:data:`BLOCKED_DOORS`).
        max_steps: Steps before truncation (DiRL's horizon, 180).
        goal_room: The room whose centre region ends the standalone task (None: no goal).

    Raises:
        ParameterError: A bad ``max_steps`` or goal room.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, blocked: bool = False, max_steps: int = HORIZON,
                 goal_room: Room | None = GOAL_ROOM) -> None:
        if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
            raise ParameterError(f"max_steps must be a positive integer, found {max_steps!r}")
        if goal_room is not None and not (isinstance(goal_room, tuple) and len(goal_room) == 2
                and all(isinstance(v, int) and 0 <= v < GRID for v in goal_room)):
            raise ParameterError(f"goal_room must be (row, column) in 0..{GRID - 1}, found {goal_room!r}")
        self.rooms = RoomsMap.open(BLOCKED_DOORS if blocked else ())
        self.max_steps = int(max_steps)
        self.goal = None if goal_room is None else centre_box(goal_room)
        self.observation_space: spaces.Box = spaces.Box(low=0.0, high=SIZE, shape=(2,), dtype=np.float64)
        self.action_space: spaces.Box = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self._state = np.array([*np.mean(centre_box(START_ROOM), axis=0), 0.0])
        self.step_count = 0

    def get_state(self) -> tuple[float, float, float]:
        """The current (y, x, crashed)."""
        y, x, crashed = self._state.tolist()
        return (y, x, crashed)

    def check_state(self, state: object, what: str = "state") -> np.ndarray:
        """``state`` ((y, x) or (y, x, crashed)) as a live (n=3) state in the free space.

        Raises:
            ParameterError: A malformed, non-finite, crashed or walled-in state.
        """
        s = np.asarray(state, dtype=np.float64) if isinstance(state, Sequence | np.ndarray) else None
        if s is None or s.shape not in ((2,), (3,)) or not np.isfinite(s).all() \
                or (s.shape == (3,) and s[2] != 0.0) or not bool(self.rooms.free(s[:2])[0]):
            raise ParameterError(f"{what}: expected (y, x) or (y, x, 0.0) in a room or an open door of "
                                 f"[0, {SIZE:g}]^2, found {state!r}")
        return np.array([s[0], s[1], 0.0])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start uniformly in the start room's centre region, or at ``options["state"]``."""
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            self._state = self.check_state(options["state"], "options['state']")
        else:
            low, high = centre_box(START_ROOM)
            self._state = np.array([*self.np_random.uniform(low, high), 0.0])
        self.step_count = 0
        return self._state[:2].copy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Move by the action's displacement if the way is clear; else crash in place."""
        self._state = step_states(self.rooms, self._state, np.asarray(action, dtype=np.float64))[0]
        self.step_count += 1
        failure = bool(self._state[2] == 1.0)
        success = False
        if self.goal is not None and not failure:
            (ly, lx), (hy, hx) = self.goal
            success = bool(ly <= self._state[0] <= hy and lx <= self._state[1] <= hx)
        info = {"failure": failure, "is_success": success}
        truncated = not (failure or success) and self.step_count >= self.max_steps
        return self._state[:2].copy(), 1.0 if success else 0.0, failure or success, truncated, info


def map_rows(rooms: RoomsMap) -> tuple[str, ...]:
    """The map at 1-unit cells in the gridworld format (``#`` wall, ``.`` floor): row j is
    y in [j, j + 1], column i is x in [i, i + 1] (the rooms' walls and doors fall on whole units)."""
    n = int(SIZE)
    centres = (np.arange(n) + 0.5)
    yy, xx = np.meshgrid(centres, centres, indexing="ij")
    free = rooms.free(np.stack([yy.ravel(), xx.ravel()], axis=1)).reshape(n, n)
    return tuple("".join("." if f else "#" for f in row) for row in free)


@cache
def _way(doors: frozenset[Door], y: float, x: float) -> Any:
    from learning.envs.maze_distance import PathDistance

    return PathDistance(map_rows(RoomsMap(doors)), (x, y), resolution=0.5)


@cache
def _centre(condition: Condition) -> tuple[float, float]:
    region = getattr(condition, "region", None)
    if region is None:
        first = condition.states[0]
        return float(first[0]), float(first[1])  # type: ignore[index]
    try:
        cy, cx = region.center((0, 1))
    except RegionError as exc:
        raise ParameterError(f"condition '{condition.name}' has no centre over the position [y, x], "
                             f"which the progress reward measures the way to ({exc})") from None
    return float(cy), float(cx)


@dataclass(frozen=True)
class RoomsWorld:
    """DiRL's 16 rooms as an :class:`~learning.core.adapter.EnvAdapter` (``--env rooms``, ``rooms:blocked``).

    States are (y, x, crashed); crashed states are the failures. Conditions are regions (or listed
    states) over the three coordinates; a region that leaves ``crashed`` free also holds crashed
    states, so the bundled models bound it to [0, 0]. The policy observes ((y - 20) / 20,
    (x - 20) / 20). The subsystem reward is the way's length to the exit region's centre around
    the walls that a step gains (1-unit map, 0.5 grid), :data:`EXIT_BONUS` at the exit and
    :data:`CRASH_PENALTY` at a failure.

    Attributes:
        name: ``rooms`` or ``rooms:blocked``.
        blocked: Whether DiRL's env-4 doors are closed.
        train_horizon: The default training episode length (None: each subsystem's horizon).
    """

    name: str = "rooms"
    blocked: bool = False
    train_horizon: int | None = None

    @property
    def rooms(self) -> RoomsMap:
        """The open doors."""
        return _rooms_map(self.blocked)

    @property
    def deterministic_dynamics(self) -> bool:
        """True: no noise (a deterministic policy's rollouts from one state coincide)."""
        return True

    def identity(self) -> dict[str, Any]:
        """What a library records of this environment besides its name."""
        return {"rooms": f"{GRID}x{GRID}, room {ROOM:g}, wall {WALL:g}, doors {DOOR[0]:g}-{DOOR[1]:g}",
                "doors": [f"{a[0]}{a[1]}-{b[0]}{b[1]}" for a, b in sorted(self.rooms.doors)],
                "crash": "failure"}

    def make_env(self) -> Any:
        """A :class:`RoomsEnv` (no time limit of its own) observing :meth:`observe`'s scaled position."""
        env = RoomsEnv(blocked=self.blocked, max_steps=10**9, goal_room=None)
        space = spaces.Box(low=-np.inf, high=np.inf, shape=(2,), dtype=np.float32)
        return gym.wrappers.TransformObservation(env, _scaled, space)

    def reset_to(self, env: Any, state: State, seed: int | None = None) -> Any:
        """Start at ``state`` exactly; the scaled observation."""
        obs, _ = env.reset(seed=seed, options={"state": tuple(state)})  # type: ignore[arg-type]
        return obs

    def state_of(self, env: Any) -> State:
        """The (y, x, crashed)."""
        return tuple(float(v) for v in env.unwrapped.get_state())

    def contains(self, condition: Condition, states: StateBatch) -> np.ndarray:
        """Membership in the condition's region (or its listed states)."""
        return condition_contains(condition, np.asarray(states, dtype=np.float64).reshape(-1, 3))

    def is_failure(self, states: StateBatch) -> np.ndarray:
        """The crashed states."""
        out: np.ndarray = np.asarray(states, dtype=np.float64).reshape(-1, 3)[:, 2] != 0.0
        return out

    def sample_states(self, condition: Condition, n: int, rng: np.random.Generator) -> StateBatch:
        """``n`` live states uniform in the condition's region, in the free space."""
        low, high = np.zeros(3), np.array([SIZE, SIZE, 0.0])
        return sample_where(condition, n, rng, low, high,
                            lambda draw: (draw[:, 2] == 0.0) & self.rooms.free(draw[:, :2]),
                            f"no live free states in '{self.name}' to start from")

    def observe(self, states: StateBatch) -> np.ndarray:
        """((y - 20) / 20, (x - 20) / 20) as float32 rows."""
        return _scaled(np.asarray(states, dtype=np.float64).reshape(-1, 3)[:, :2])

    def explicit_mdp(self) -> None:
        """Unknown (continuous states)."""
        return None

    def simulator(self, n: int, seed: int) -> RoomsBatch:
        """``n`` copies stepped together (:func:`step_states`)."""
        return RoomsBatch(self.rooms, n)

    def subtask_reward(self, previous: State, state: State, exit_condition: Condition, success: bool,
                       failure: bool) -> float:
        """The way's length to the exit's centre gained by the step; the bonus or the penalty."""
        if success:
            return EXIT_BONUS
        if failure:
            return CRASH_PENALTY
        cy, cx = _centre(exit_condition)
        way = _way(self.rooms.doors, cy, cx)
        before = float(way.at(float(previous[1]), float(previous[0])))  # type: ignore[index]
        after = float(way.at(float(state[1]), float(state[0])))  # type: ignore[index]
        return before - after if math.isfinite(before) and math.isfinite(after) else 0.0

    def check_model(self, subsystems: Sequence[Any]) -> None:
        """Every condition must be over (y, x, crashed), and every exit's centre in the free space.

        Raises:
            ParameterError: The conditions that are not, together.
        """
        problems = []
        for sub in subsystems:
            for c in sub.conditions:
                region = getattr(c, "region", None)
                if region is None and any(not (isinstance(x, tuple) and len(x) == 3) for x in c.states):
                    problems.append(f"condition '{c.name}' of '{sub.name}' is neither a region nor a list "
                                    "of (y, x, crashed) states")
                elif region is not None and region.dim != 3:
                    problems.append(f"condition '{c.name}' of '{sub.name}' is a region over {region.dim} "
                                    f"coordinates; {self.name} has 3 (y, x, crashed)")
        if not problems:
            for sub in subsystems:
                if sub.exit_condition is None:
                    continue
                try:
                    cy, cx = _centre(sub.exit_condition)
                    _way(self.rooms.doors, cy, cx)
                except ParameterError as exc:
                    problems.append(f"exit condition '{sub.exit_condition.name}' of '{sub.name}': {exc}")
        if problems:
            raise ParameterError("the model does not fit the environment:\n  " + "\n  ".join(problems))


def _scaled(positions: np.ndarray) -> np.ndarray:
    """Positions (y, x) scaled to [-1, 1]: (p - 20) / 20, as float32."""
    half = SIZE / 2.0
    out: np.ndarray = ((np.asarray(positions, dtype=np.float64) - half) / half).astype(np.float32)
    return out


@cache
def _rooms_map(blocked: bool) -> RoomsMap:
    return RoomsMap.open(BLOCKED_DOORS if blocked else ())


class RoomsBatch:
    """``n`` copies of the rooms stepped together (a :class:`~learning.core.adapter.BatchSimulator`)."""

    def __init__(self, rooms: RoomsMap, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ParameterError(f"the number of copies must be a positive integer, found {n!r}")
        self.rooms = rooms
        self.states = np.zeros((n, 3))

    def reset(self, states: StateBatch) -> None:
        """Put the copies in ``states``."""
        s = np.asarray(states, dtype=np.float64).reshape(-1, 3)
        self.states[: s.shape[0]] = s

    def step(self, actions: np.ndarray, rows: np.ndarray) -> StateBatch:
        """Step the copies ``rows``; their new states."""
        new = step_states(self.rooms, self.states[rows], actions)
        self.states[rows] = new
        return new.copy()


def rooms_world(blocked: bool = False) -> RoomsWorld:
    """The adapter of ``--env rooms`` (every door open) or ``--env rooms:blocked`` (env 4)."""
    return RoomsWorld(name="rooms:blocked" if blocked else "rooms", blocked=blocked)
