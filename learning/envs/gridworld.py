"""Gridworlds of any layout with the labyrinth's dynamics, on a transition table.

This module builds a world from any map drawn as text (``#`` wall, ``.``
floor, ``L`` lava, ``G`` goal), with the labyrinth's state (x, y, dir),
actions (turn left, turn right, forward), slip (:func:`slip_action`) and
dynamics (:class:`TransitionTable`), its MDP and its observations. The
labyrinth of :mod:`learning.envs.labyrinth` is one such layout
(``learning.envs.labyrinth.LAYOUT``, drawn from its constants): its table,
MDP and observations are this module's, so everything written for one runs
on the other.

:data:`SMALL_LAYOUT` is the 10 x 10 scenario of ``models/small_labyrinth.yaml``
(the fast ICRL scenario): the short route west passes an L-shaped lava nook
whose best policy succeeds with probability 0.891 (:func:`optimal_values`),
the longer route east through two doors is safe.

States are indexed ``(y * width + x) * 4 + dir``, as in the labyrinth.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hlm.errors import ParameterError
from learning.core.config import OBSERVATIONS
from verification.whitebox import ExplicitMDP, explicit_mdp

GridState = tuple[int, int, int]
_CELLS = {"#": "wall", ".": "floor", "L": "lava", "G": "goal"}

N_DIRECTIONS = 4
VIEW_KINDS: tuple[str, ...] = ("wall", "lava", "floor")
"""The kinds of cell the ``view`` observation tells apart (goal cells are floor)."""
N_ACTIONS = 3
TURN_LEFT, TURN_RIGHT, FORWARD = 0, 1, 2
DIR_TO_VEC: tuple[tuple[int, int], ...] = ((1, 0), (0, 1), (-1, 0), (0, -1))
"""dir 0 east (+x), 1 south (+y), 2 west (-x), 3 north (-y)."""
SLIP_PROB = 0.1
"""The probability that the chosen action is replaced by one drawn uniformly (docs/labyrinth.md)."""


def slip_action(action: int, u: float, slip_prob: float) -> int:
    """The executed action for the chosen ``action`` and one uniform draw ``u`` in [0, 1).

    With ``u < slip_prob`` (probability slip_prob) the action is replaced by
    ``floor(3 u / slip_prob)``, uniform over the three actions; otherwise the
    chosen action runs. Hence P(executed = a) = 1 - slip_prob + slip_prob / 3
    and P(executed = b) = slip_prob / 3 for each other b.
    """
    if u < slip_prob:
        return min(int(u * N_ACTIONS / slip_prob), N_ACTIONS - 1)
    return action


def executed_action_probs(slip_prob: float = SLIP_PROB) -> np.ndarray:
    """The 3 x 3 matrix P(executed = column | chosen = row) of :func:`slip_action`."""
    _check_slip(slip_prob)
    return (1.0 - slip_prob) * np.eye(N_ACTIONS) + slip_prob / N_ACTIONS


def _check_slip(slip_prob: float) -> None:
    if not (np.isfinite(slip_prob) and 0.0 <= slip_prob <= 1.0):
        raise ParameterError(f"slip_prob must be in [0, 1], found {slip_prob}")


@dataclass(frozen=True)
class TransitionTable:
    """A gridworld's deterministic dynamics given the executed action (the labyrinth's kind).

    Attributes:
        next_state: (n_states, N_ACTIONS) successor index of each state under
            each executed action. From a wall state every action stays.
        walkable: (n_states,) True where the state's cell is not a wall.
        failure: (n_states,) True where the state's cell is lava.
        goal: (n_states,) True where the state's cell is the goal.
    """

    next_state: np.ndarray
    walkable: np.ndarray
    failure: np.ndarray
    goal: np.ndarray
    next_list: tuple[tuple[int, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for array in (self.next_state, self.walkable, self.failure, self.goal):
            array.setflags(write=False)
        object.__setattr__(self, "next_list", tuple(map(tuple, self.next_state.tolist())))

    def step(self, states: np.ndarray, executed: np.ndarray) -> np.ndarray:
        """Successor indices of a batch of state indices under executed actions."""
        out: np.ndarray = self.next_state[states, executed]
        return out




@dataclass(frozen=True)
class GridLayout:
    """A gridworld map: walls, lava and goal cells, and the initial state.

    Attributes:
        name: A short name.
        rows: The map, one string per row y (top first), one character per
            column x: ``#`` wall, ``.`` floor, ``L`` lava, ``G`` goal.
        initial_state: Where episodes start, (x, y, dir).

    Raises:
        ParameterError: Rows of different lengths, unknown characters, or an
            initial state that is not a floor or goal cell.
    """

    name: str
    rows: tuple[str, ...]
    initial_state: GridState
    width: int = field(init=False)
    height: int = field(init=False)

    def __post_init__(self) -> None:
        problems = []
        if not self.rows or not self.rows[0]:
            raise ParameterError(f"layout {self.name!r}: no rows")
        width = len(self.rows[0])
        for y, row in enumerate(self.rows):
            if len(row) != width:
                problems.append(f"row {y} has {len(row)} cells, expected {width}")
            bad = sorted(set(row) - set(_CELLS))
            if bad:
                problems.append(f"row {y}: unknown cell characters {''.join(bad)!r} (expected # . L G)")
        if problems:
            raise ParameterError(f"layout {self.name!r}:\n  " + "\n  ".join(problems))
        object.__setattr__(self, "width", width)
        object.__setattr__(self, "height", len(self.rows))
        x, y, d = self.initial_state
        if not (0 <= x < width and 0 <= y < self.height and 0 <= d < N_DIRECTIONS) \
                or self.rows[y][x] not in ".G":
            raise ParameterError(f"layout {self.name!r}: the initial state {self.initial_state!r} "
                                 "must be a floor or goal cell with dir in 0..3")

    @classmethod
    def from_text(cls, name: str, text: str, initial_state: GridState) -> GridLayout:
        """A layout from a multi-line map (blank lines and surrounding spaces are dropped)."""
        rows = tuple(line.strip() for line in text.strip().splitlines() if line.strip())
        return cls(name=name, rows=rows, initial_state=initial_state)

    @classmethod
    def from_file(cls, path: str | Path, initial_state: GridState) -> GridLayout:
        """A layout from a text file drawn like :meth:`from_text`; its name is the file's stem.

        Raises:
            ParameterError: The file cannot be read, or its map is invalid (the message names it).
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError(f"cannot read the map file {path}: {exc}") from None
        return cls.from_text(path.stem, text, initial_state)

    @classmethod
    def from_rects(cls, name: str, width: int, height: int,
                   wall_rects: Iterable[tuple[int, int, int, int]], doors: Iterable[tuple[int, int]],
                   lava: Iterable[tuple[int, int]], goal: Iterable[tuple[int, int]],
                   initial_state: GridState) -> GridLayout:
        """A layout from wall rectangles (walls on their borders), doors, lava and goal cells.

        This is how ``docs/labyrinth.md`` ("Discrete labyrinth") gives the labyrinth.
        """
        grid = [["."] * width for _ in range(height)]
        for x0, y0, w, h in wall_rects:
            for x in range(x0, x0 + w):
                grid[y0][x] = grid[y0 + h - 1][x] = "#"
            for y in range(y0, y0 + h):
                grid[y][x0] = grid[y][x0 + w - 1] = "#"
        for cells, char in ((doors, "."), (lava, "L"), (goal, "G")):
            for x, y in cells:
                grid[y][x] = char
        return cls(name=name, rows=tuple("".join(r) for r in grid), initial_state=initial_state)

    @property
    def n_states(self) -> int:
        """width x height x 4."""
        return self.width * self.height * N_DIRECTIONS

    def mask(self, char: str) -> np.ndarray:
        """Boolean (width, height) mask, indexed [x, y], of the cells drawn as ``char``."""
        return np.array([[row[x] == char for row in self.rows] for x in range(self.width)], dtype=bool)

    def state_index(self, state: GridState) -> int:
        """The index of (x, y, dir) (no validation)."""
        x, y, d = state
        return (y * self.width + x) * N_DIRECTIONS + d

    def index_state(self, index: int) -> GridState:
        """The state (x, y, dir) of an index (no validation)."""
        cell, d = divmod(int(index), N_DIRECTIONS)
        y, x = divmod(cell, self.width)
        return (x, y, d)

    @cached_property
    def table(self) -> TransitionTable:
        """The deterministic successor of every state under every executed action.

        The labyrinth's construction for any size: turns change dir, forward
        moves into the cell in front unless it is a wall; wall states stay.
        Complexity: O(n_states), vectorised.
        """
        walls = self.mask("#")
        idx = np.arange(self.n_states)
        d = idx % N_DIRECTIONS
        cell = idx // N_DIRECTIONS
        x, y = cell % self.width, cell // self.width
        vec = np.array(DIR_TO_VEC)
        fx = np.clip(x + vec[d, 0], 0, self.width - 1)
        fy = np.clip(y + vec[d, 1], 0, self.height - 1)
        forward = np.where(walls[fx, fy], idx, (fy * self.width + fx) * N_DIRECTIONS + d)
        base = idx - d
        next_state = np.stack([base + (d - 1) % N_DIRECTIONS, base + (d + 1) % N_DIRECTIONS, forward],
                              axis=1)
        walkable = ~walls[x, y]
        next_state[~walkable] = idx[~walkable, None]
        return TransitionTable(next_state=next_state.astype(np.int64), walkable=walkable,
                               failure=self.mask("L")[x, y], goal=self.mask("G")[x, y])

    @cached_property
    def live_states(self) -> tuple[GridState, ...]:
        """Every walkable state outside lava, in index order (where a policy must act)."""
        t = self.table
        return tuple(self.index_state(s) for s in np.flatnonzero(t.walkable & ~t.failure).tolist())

    def check_state(self, state: object, what: str = "state") -> GridState:
        """``state`` as a tuple of ints, if an episode can be in it (walkable, not lava).

        Raises:
            ParameterError: A malformed state, a wall or a lava state.
        """
        if isinstance(state, list | np.ndarray):
            state = tuple(np.asarray(state).tolist())
        xyd: GridState | None = None
        if (isinstance(state, tuple) and len(state) == 3
                and all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in state)):
            x, y, d = (int(v) for v in state)
            if 0 <= x < self.width and 0 <= y < self.height and 0 <= d < N_DIRECTIONS:
                xyd = (x, y, d)
        if xyd is None:
            raise ParameterError(f"{what}: expected (x, y, dir) with 0 <= x < {self.width}, "
                                 f"0 <= y < {self.height}, 0 <= dir < {N_DIRECTIONS}; found {state!r}")
        s = self.state_index(xyd)
        if not self.table.walkable[s]:
            raise ParameterError(f"{what}: {xyd!r} is in a wall")
        if self.table.failure[s]:
            raise ParameterError(f"{what}: {xyd!r} is in lava (a failure state)")
        return xyd

    def observation_table(self, observation: str) -> tuple[spaces.Space[Any], np.ndarray]:
        """The observation space of an encoding and the observation of every state index.

        The labyrinth's encodings (:func:`learning.envs.labyrinth.observation_table`):
        ``raw`` float32 [x, y, dir], ``onehot`` float32 one-hot x + y + dir,
        ``multidiscrete`` int64 [x, y, dir], ``view`` float32 one-hot x + y + dir followed by
        the kind (:data:`VIEW_KINDS`, one-hot) of the cell ahead, the cell to the left and the
        cell to the right: what MiniGrid's agents see nearest them. The grid's policy then
        knows, in every state, whether forward moves at all, which the one-hot position
        alone leaves it to learn state by state (``docs/labyrinth.md``, "Why PPO stalls").

        Raises:
            ParameterError: Unknown encoding.
        """
        w, h = self.width, self.height
        xyd = np.array([self.index_state(s) for s in range(self.n_states)], dtype=np.int64)
        space: spaces.Space[Any]
        table: np.ndarray
        if observation == "raw":
            space = spaces.Box(low=0.0, high=np.array([w - 1, h - 1, N_DIRECTIONS - 1], np.float32),
                               shape=(3,), dtype=np.float32)
            table = xyd.astype(np.float32)
        elif observation in ("onehot", "view"):
            view = observation == "view"
            size = w + h + N_DIRECTIONS + (3 * len(VIEW_KINDS) if view else 0)
            space = spaces.Box(low=0.0, high=1.0, shape=(size,), dtype=np.float32)
            table = np.zeros((self.n_states, size), dtype=np.float32)
            rows = np.arange(self.n_states)
            table[rows, xyd[:, 0]] = 1.0
            table[rows, w + xyd[:, 1]] = 1.0
            table[rows, w + h + xyd[:, 2]] = 1.0
            if view:
                kinds = self._cell_kinds()
                vec = np.array(DIR_TO_VEC)
                for k, turn in enumerate((0, -1, 1)):  # ahead, to the left, to the right
                    d = (xyd[:, 2] + turn) % N_DIRECTIONS
                    nx = np.clip(xyd[:, 0] + vec[d, 0], 0, w - 1)
                    ny = np.clip(xyd[:, 1] + vec[d, 1], 0, h - 1)
                    table[rows, w + h + N_DIRECTIONS + k * len(VIEW_KINDS) + kinds[nx, ny]] = 1.0
        elif observation == "multidiscrete":
            space = spaces.MultiDiscrete([w, h, N_DIRECTIONS], dtype=np.int64)
            table = xyd
        else:
            raise ParameterError(f"observation must be one of {', '.join(OBSERVATIONS)}, "
                                 f"found {observation!r}")
        table.setflags(write=False)
        return space, table

    def _cell_kinds(self) -> np.ndarray:
        """(width, height) index into :data:`VIEW_KINDS` of every cell (goal cells count as floor)."""
        kinds = np.full((self.width, self.height), VIEW_KINDS.index("floor"), dtype=np.int64)
        kinds[self.mask("#")] = VIEW_KINDS.index("wall")
        kinds[self.mask("L")] = VIEW_KINDS.index("lava")
        return kinds

    def observer(self, observation: str) -> Any:
        """A function from a batch of states to their observations (for the trainer's ``observe``)."""
        _, table = self.observation_table(observation)

        def observe(states: Sequence[Any]) -> np.ndarray:
            out: np.ndarray = table[[self.state_index(s) for s in states]]
            return out

        return observe

    def mdp(self, slip_prob: float = SLIP_PROB) -> ExplicitMDP:
        """The gridworld as an :class:`~verification.whitebox.ExplicitMDP` (as :func:`labyrinth_mdp`).

        States: the walkable ones in index order; lava states absorbing failures.
        Complexity: O(n_states x 9).
        """
        probs = executed_action_probs(slip_prob)
        t = self.table
        transitions: dict[GridState, dict[int, dict[GridState, float]]] = {}
        for s in np.flatnonzero(t.walkable).tolist():
            acts: dict[int, dict[GridState, float]] = {}
            if not t.failure[s]:
                for a in range(N_ACTIONS):
                    dist: dict[GridState, float] = {}
                    for e in range(N_ACTIONS):
                        nxt = self.index_state(t.next_list[s][e])
                        dist[nxt] = dist.get(nxt, 0.0) + float(probs[a, e])
                    acts[a] = dist
            transitions[self.index_state(s)] = acts
        failure = [self.index_state(s) for s in np.flatnonzero(t.failure).tolist()]
        return explicit_mdp(transitions, failure=failure)  # type: ignore[arg-type]


def optimal_values(table: TransitionTable, exit_indices: Iterable[int], horizon: int,
                   slip_prob: float = SLIP_PROB, avoid_indices: Iterable[int] = ()) -> np.ndarray:
    """The best probability any policy has of reaching the exit within ``horizon`` steps, per state.

    Finite-horizon Bellman recursion (Puterman 1994, Sec. 4.5):
    V_0 = 1[exit], V_t(s) = max_a sum_e P(e | a) V_{t-1}(next(s, e)) outside
    the exit, lava and the avoid states (1 at the exit, 0 in lava and at an
    avoid state: entering one before the exit fails, as lava does, for this
    subsystem only). Deterministic Markov
    policies attain it, so it bounds every learned policy's value from above:
    a subsystem whose entry states all have V_T < spec cannot meet spec.
    Works on any :class:`TransitionTable` (the labyrinth's included).

    Complexity: O(horizon x n_states x 9).

    Raises:
        ParameterError: A bad horizon, or an index both an exit and an avoid state.
    """
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 0:
        raise ParameterError(f"horizon must be an integer >= 0, found {horizon!r}")
    probs = executed_action_probs(slip_prob)
    n = table.next_state.shape[0]
    exit_mask = np.zeros(n, dtype=bool)
    exit_mask[list(exit_indices)] = True
    avoid_mask = np.zeros(n, dtype=bool)
    avoid_mask[list(avoid_indices)] = True
    if np.any(exit_mask & avoid_mask):
        shown = ", ".join(map(str, np.flatnonzero(exit_mask & avoid_mask)[:5].tolist()))
        raise ParameterError(f"the avoid set and the exit set share state index(es) {shown}; they must be "
                             "disjoint")
    v = exit_mask.astype(np.float64)
    stop = exit_mask | avoid_mask | table.failure | ~table.walkable
    for _ in range(int(horizon)):
        q = v[table.next_state] @ probs.T  # (n, chosen action): sum over executed actions
        v = np.where(stop, exit_mask.astype(np.float64), q.max(axis=1))
    return v


class GridWorldEnv(gym.Env[np.ndarray, np.int64]):
    """A gridworld on its transition table, with :class:`~learning.envs.labyrinth.FastLabyrinthEnv`'s API.

    Reward 1.0 on a step into a goal cell, else 0. An episode terminates in
    lava (``info["failure"]``) or at a goal cell (``info["is_success"]``;
    unless ``terminate_at_goal`` is False) and is truncated after
    ``max_steps`` steps. One uniform draw of ``np_random`` per step decides
    the slip (:func:`~learning.envs.labyrinth.slip_action`), as in the
    labyrinth, so the same seed gives the same trajectories as a table
    simulation drawing from ``numpy.random.default_rng(seed)``.

    Args:
        layout: The map.
        observation: ``raw``, ``onehot`` or ``multidiscrete``.
        slip_prob: Probability that the chosen action is replaced by a uniform one.
        max_steps: Steps before truncation.
        terminate_at_goal: Whether reaching a goal cell ends the episode.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, layout: GridLayout, observation: str = "raw", slip_prob: float = SLIP_PROB,
                 max_steps: int = 200, terminate_at_goal: bool = True) -> None:
        executed_action_probs(slip_prob)  # validates
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ParameterError(f"max_steps must be a positive integer, found {max_steps!r}")
        self.layout = layout
        self.observation = observation
        self.observation_space, self._obs_table = layout.observation_table(observation)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.slip_prob = float(slip_prob)
        self.max_steps = max_steps
        self.terminate_at_goal = bool(terminate_at_goal)
        self._table = layout.table
        self._s = layout.state_index(layout.initial_state)
        self.step_count = 0

    def get_state(self) -> GridState:
        """The current (x, y, dir)."""
        return self.layout.index_state(self._s)

    def set_state(self, state: GridState) -> np.ndarray:
        """Move the agent to ``state`` (walkable, not lava) and return its observation."""
        self._s = self.layout.state_index(self.layout.check_state(state))
        out: np.ndarray = self._obs_table[self._s].copy()
        return out

    def is_valid_state(self, state: object) -> bool:
        """Whether ``state`` is an (x, y, dir) tuple of ints in the grid, off the walls (lava included)."""
        if not (isinstance(state, tuple) and len(state) == 3
                and all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in state)):
            return False
        x, y, d = (int(v) for v in state)
        if not (0 <= x < self.layout.width and 0 <= y < self.layout.height and 0 <= d < N_DIRECTIONS):
            return False
        return bool(self._table.walkable[self.layout.state_index((x, y, d))])

    def is_failure(self, state: GridState) -> bool:
        """Whether ``state`` is in lava."""
        return bool(self._table.failure[self.layout.state_index(state)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``options["state"]`` or the initial state; ``seed`` seeds the slips."""
        super().reset(seed=seed)
        start = self.layout.initial_state
        if options and options.get("state") is not None:
            start = self.layout.check_state(options["state"], "options['state']")
        self._s = self.layout.state_index(start)
        self.step_count = 0
        return self._obs_table[self._s].copy(), {}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Execute ``action`` (after a possible slip) and report the outcome."""
        a = int(action)
        if a != action or not 0 <= a < N_ACTIONS:
            raise ParameterError(f"action must be 0, 1 or 2, found {action!r}")
        executed = slip_action(a, float(self.np_random.random()), self.slip_prob)
        before = self._s
        self._s = s = self._table.next_list[before][executed]
        self.step_count += 1
        failure = bool(self._table.failure[s])
        goal = bool(self._table.goal[s])
        reward = 1.0 if goal and not self._table.goal[before] else 0.0
        info = {"executed_action": executed, "failure": failure, "is_success": goal}
        terminated = failure or (goal and self.terminate_at_goal)
        return self._obs_table[s].copy(), reward, terminated, self.step_count >= self.max_steps, info


SMALL_LAYOUT = GridLayout.from_text("small_labyrinth", """
    ##########
    #....#...#
    #........#
    #....#...#
    #....#...#
    ##.#####.#
    #L..L#...#
    #LL......#
    #LLLL#G..#
    ##########
""", initial_state=(1, 1, 0))
"""The fast scenario's 10 x 10 map (``models/small_labyrinth.yaml``): start (1, 1, 0), goal (6, 8).

The start room (top left) has a south door (2, 5) into a lava staircase whose
three corners each face lava, then a door (5, 7) into the goal room; and an
east door (5, 2) into a safe room whose south door (8, 5) opens onto the goal
room. Within 20 steps from (2, 5, 1) no policy reaches the goal with
probability above 0.8913 (the safe way round needs 28 or more). The last
leg of the safe route turns twice, so untrained policies rarely make it and
ICRL first tries the shorter route through the lava.
"""
