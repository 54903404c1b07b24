"""A key-and-door gridworld of one's own, connected to hlm-toolkit from the command line.

``hlm-train models/keydoor.yaml --env examples/keydoor.py:adapter --out runs/keydoor`` trains it;
``adapter()`` is what ``--env FILE.py:NAME`` calls (README, "Your own environment").

The world: 6 columns (x = 0..5, left to right) by 5 rows (y = 0..4, top to bottom). A wall fills
column 3 except for a locked door at (3, 2), which opens only to an agent that carries the key.
The key lies at (0, 4): entering that cell picks it up. Lava at (1, 2) ends the episode. A state
is ``(x, y, key)`` with key 0 or 1. Four actions (0 up, 1 right, 2 down, 3 left); a move goes its
way with probability 1 - SLIP and slips to each of the two directions at right angles with
SLIP / 2; a move into the border, the wall or the locked door stays put.

    x:  0 1 2 3 4 5
    y0  S . . # . G      S start (0, 0), key 0
    y1  . . . # . .      K key (0, 4)
    y2  . L . D . .      D door (3, 2), L lava (1, 2)
    y3  . . . # . .      G goal (5, 0)
    y4  K . . # . .
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

WIDTH, HEIGHT = 6, 5
WALL_X, DOOR = 3, (3, 2)
KEY, LAVA, START, GOAL = (0, 4), (1, 2), (0, 0), (5, 0)
SLIP = 0.1
MOVES = ((0, -1), (1, 0), (0, 1), (-1, 0))  # up, right, down, left
STATES = [(x, y, k) for k in (0, 1) for y in range(HEIGHT) for x in range(WIDTH)
          if x != WALL_X or (x, y) == DOOR]
INDEX = {s: i for i, s in enumerate(STATES)}
"""Every state a step can reach (the door cell only with the key), numbered for the observation."""


def step_to(state: tuple[int, int, int], move: int) -> tuple[int, int, int]:
    """Where a move (no slip) from ``state`` ends."""
    x, y, key = state
    dx, dy = MOVES[move]
    nx, ny = x + dx, y + dy
    if not (0 <= nx < WIDTH and 0 <= ny < HEIGHT):
        return state
    if nx == WALL_X and ((nx, ny) != DOOR or not key):
        return state
    return nx, ny, 1 if (nx, ny) == KEY else key


def outcomes(state: tuple[int, int, int], action: int) -> dict[tuple[int, int, int], float]:
    """The distribution of the next state."""
    out: dict[tuple[int, int, int], float] = {}
    for move, p in ((action, 1 - SLIP), ((action + 1) % 4, SLIP / 2), ((action + 3) % 4, SLIP / 2)):
        nxt = step_to(state, move)
        out[nxt] = out.get(nxt, 0.0) + p
    return out


Cell = tuple[int, int, int]


def _as_state(state: Any) -> Cell:
    """A state given as any sequence of three integers, as the tuple the tables use."""
    x, y, key = (int(v) for v in state)
    return x, y, key


class KeyDoorEnv(gym.Env[np.int64, np.int64]):
    """The world as a Gymnasium environment: observation the state's index, reward 1 at the goal."""

    def __init__(self) -> None:
        self.observation_space = spaces.Discrete(len(STATES))
        self.action_space = spaces.Discrete(4)
        self.state: tuple[int, int, int] = (*START, 0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.int64, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = (*START, 0)
        return np.int64(INDEX[self.state]), {}

    def step(self, action: np.int64) -> tuple[np.int64, float, bool, bool, dict[str, Any]]:
        dist = outcomes(self.state, int(action))
        nexts = list(dist)
        self.state = nexts[int(self.np_random.choice(len(nexts), p=list(dist.values())))]
        at = self.state[:2]
        return np.int64(INDEX[self.state]), float(at == GOAL), at in (GOAL, LAVA), False, {}


def adapter() -> Any:
    """The :class:`learning.core.adapter.GymAdapter` of the world, with its explicit MDP."""
    from learning.core.adapter import GymAdapter
    from verification.whitebox import explicit_mdp

    def start(env: Any, state: Any, seed: int | None) -> int:
        env.reset(seed=seed)
        env.unwrapped.state = _as_state(state)
        return INDEX[env.unwrapped.state]

    def failure(states: Any) -> np.ndarray:
        return np.array([tuple(s)[:2] == LAVA for s in states], dtype=bool)

    def mdp() -> Any:
        lava = [s for s in STATES if s[:2] == LAVA]
        table: dict[Any, Any] = {s: {a: outcomes(s, a) for a in range(4)} for s in STATES
                                 if s[:2] != LAVA}
        return explicit_mdp(table, failure=lava)

    return GymAdapter(name="keydoor", make=KeyDoorEnv, start=start,
                      read_state=lambda env: env.unwrapped.state,
                      observe_states=lambda states: np.array([INDEX[_as_state(s)] for s in states],
                                                             dtype=np.int64),
                      failure=failure, mdp=mdp)
