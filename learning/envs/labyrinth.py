"""The discrete cross-labyrinth of Neary et al. (ICAPS 2022) as Gymnasium environments.

One MDP, two implementations with the same Gymnasium API:

- :class:`LabyrinthEnv` (``hlm/Labyrinth-v0``) subclasses MiniGrid's
  ``MiniGridEnv``: MiniGrid lays out the walls, lava and goal, moves the
  agent with its own ``step`` and renders RGB frames;
- :class:`FastLabyrinthEnv` (``hlm/LabyrinthFast-v0``) looks the successor up
  in a :class:`TransitionTable` precomputed with numpy over the 1,600 states
  and 3 executed actions.

The facts (``docs/labyrinth.md``, "Discrete labyrinth"): 20 x 20 cells, state (x, y, dir) with
dir 0 = east, 1 = south, 2 = west, 3 = north; actions 0 turn left, 1 turn
right, 2 forward (into the cell in front unless it is a wall). With
probability ``slip_prob`` (0.1) the chosen action is replaced by one drawn
uniformly from the three, so the executed action is the chosen one with
probability 1 - slip_prob + slip_prob / 3. Moving into lava ends the episode
as a failure; the goal is the cell (1, 18) in any direction.

Both environments draw the executed action with :func:`slip_action` from one
uniform number of their ``np_random`` per step, so with the same seed and the
same chosen actions they produce the same trajectories. Both start an episode
at any state through ``reset(options={"state": (x, y, dir)})`` or
:meth:`set_state`, and export the MDP for the certification module's exact
values (:func:`labyrinth_mdp`, usable with
:func:`verification.whitebox.exact_subsystem_value`).

States are indexed ``(y * WIDTH + x) * N_DIRECTIONS + dir``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from types import MappingProxyType
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from minigrid.core.constants import TILE_PIXELS
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Goal, Lava
from minigrid.minigrid_env import MiniGridEnv

from hlm.errors import ParameterError
from learning.core.config import OBSERVATIONS as OBSERVATIONS
from learning.core.config import Observation
from learning.core.tasks import SubsystemTask
from learning.envs.gridworld import DIR_TO_VEC as DIR_TO_VEC  # the labyrinth's, re-exported
from learning.envs.gridworld import FORWARD as FORWARD
from learning.envs.gridworld import N_ACTIONS as N_ACTIONS
from learning.envs.gridworld import N_DIRECTIONS as N_DIRECTIONS
from learning.envs.gridworld import SLIP_PROB as SLIP_PROB
from learning.envs.gridworld import TURN_LEFT as TURN_LEFT
from learning.envs.gridworld import TURN_RIGHT as TURN_RIGHT
from learning.envs.gridworld import GridLayout, _check_slip
from learning.envs.gridworld import TransitionTable as TransitionTable
from learning.envs.gridworld import executed_action_probs as executed_action_probs
from learning.envs.gridworld import slip_action as slip_action
from verification.whitebox import ExplicitMDP

WIDTH = 20
HEIGHT = 20
N_STATES = WIDTH * HEIGHT * N_DIRECTIONS

WALL_RECTS: tuple[tuple[int, int, int, int], ...] = (
    (0, 0, 20, 20), (0, 0, 6, 6), (5, 0, 15, 6), (8, 5, 6, 11), (13, 5, 7, 11),
    (0, 5, 9, 6), (0, 10, 9, 6),
)
"""Wall rectangles (x0, y0, w, h): walls on their border cells."""
DOORS: tuple[tuple[int, int], ...] = ((3, 5), (5, 2), (10, 5), (14, 5), (5, 10), (3, 15), (16, 15))
"""Walkable gaps in the walls."""
LAVA_CELLS: tuple[tuple[int, int], ...] = (
    (2, 7), (3, 7), (4, 7), (6, 8), (7, 8), (3, 12), (4, 12), (6, 14), (7, 14),
)
GOAL_CELL = (1, 18)
INITIAL_STATE = (1, 1, 0)
DEFAULT_MAX_STEPS = 200
"""Episode limit of the whole task (the paper's composite rollouts)."""
SUBSYSTEM_HORIZON = 100

LabyrinthState = tuple[int, int, int]
GOAL_STATES: tuple[LabyrinthState, ...] = tuple((*GOAL_CELL, d) for d in range(N_DIRECTIONS))


def state_index(state: LabyrinthState) -> int:
    """The index of ``(x, y, dir)`` (no validation)."""
    x, y, d = state
    return (y * WIDTH + x) * N_DIRECTIONS + d


def index_state(index: int) -> LabyrinthState:
    """The state ``(x, y, dir)`` of an index (no validation)."""
    cell, d = divmod(int(index), N_DIRECTIONS)
    y, x = divmod(cell, WIDTH)
    return (x, y, d)


def _as_xyd(state: object) -> LabyrinthState | None:
    """``state`` as an (x, y, dir) tuple of ints inside the grid, or None if it is not one."""
    if isinstance(state, list | np.ndarray):
        state = tuple(np.asarray(state).tolist())
    if not (isinstance(state, tuple) and len(state) == 3
            and all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in state)):
        return None
    x, y, d = (int(v) for v in state)
    if 0 <= x < WIDTH and 0 <= y < HEIGHT and 0 <= d < N_DIRECTIONS:
        return (x, y, d)
    return None


def check_state(state: object, what: str = "state") -> LabyrinthState:
    """``state`` as a tuple of ints, if an episode can be in it (walkable, not lava).

    Lists and arrays are accepted (model files give lists); ``LAYOUT.check_state``.

    Raises:
        ParameterError: A malformed state, a wall or a lava state.
    """
    return LAYOUT.check_state(state, what)


LAYOUT = GridLayout.from_rects("labyrinth", WIDTH, HEIGHT, WALL_RECTS, DOORS, LAVA_CELLS, [GOAL_CELL],
                               INITIAL_STATE)
"""The labyrinth as a :class:`~learning.envs.gridworld.GridLayout`: its table, MDP and observations
are the generic gridworld's (one implementation for every map)."""


def transition_table() -> TransitionTable:
    """The labyrinth's :class:`~learning.envs.gridworld.TransitionTable` (``LAYOUT.table``, computed once)."""
    return LAYOUT.table


def labyrinth_mdp(slip_prob: float = SLIP_PROB) -> ExplicitMDP:
    """The labyrinth as an :class:`~verification.whitebox.ExplicitMDP` (``LAYOUT.mdp``).

    States are the 1,600 minus the wall states, as ``(x, y, dir)`` tuples in
    index order; actions are 0, 1, 2; P(s' | s, a) is the slip mixture of
    :func:`executed_action_probs` over the table's successors. Lava states
    are the absorbing failure states. The goal states keep their actions
    (the dynamics go on; make them exit states to stop there).
    """
    return LAYOUT.mdp(slip_prob)


def observation_table(observation: str) -> tuple[spaces.Space[Any], np.ndarray]:
    """The observation space of an encoding and the observation of every state index (``LAYOUT``'s).

    Encodings:
        ``raw``: float32 ``[x, y, dir]`` (the paper's observation);
        ``onehot``: float32 one-hot x (20) + one-hot y (20) + one-hot dir (4);
        ``multidiscrete``: int64 ``[x, y, dir]`` in ``MultiDiscrete([20, 20, 4])``
        (Stable-Baselines3 one-hot encodes each component itself);
        ``view``: ``onehot`` plus the kind of the cells ahead, left and right
        (:meth:`learning.envs.gridworld.GridLayout.observation_table`).

    Raises:
        ParameterError: Unknown encoding.
    """
    return LAYOUT.observation_table(observation)


def labyrinth_observer(observation: str) -> Callable[[Sequence[Any]], np.ndarray]:
    """The labyrinth's observation of each (x, y, dir) state in one encoding (``LAYOUT.observer``)."""
    observe: Callable[[Sequence[Any]], np.ndarray] = LAYOUT.observer(observation)
    return observe


def labyrinth_grid() -> Grid:
    """A MiniGrid ``Grid`` with the labyrinth's walls, doors, lava and goal."""
    grid = Grid(WIDTH, HEIGHT)
    for rect in WALL_RECTS:
        grid.wall_rect(*rect)
    for x, y in DOORS:
        grid.set(x, y, None)
    for x, y in LAVA_CELLS:
        grid.set(x, y, Lava())  # type: ignore[no-untyped-call]
    grid.set(*GOAL_CELL, Goal())
    return grid


def shortest_path_lengths(exit_states: Iterable[LabyrinthState]) -> np.ndarray:
    """Fewest steps from every state index to ``exit_states`` without slips, avoiding lava.

    Entries are -1 where the exit set is unreachable (walls, lava, other
    components). Backward breadth-first search over the table: O(N_STATES).

    Raises:
        ParameterError: An exit state that is a wall, lava or malformed.
    """
    table = transition_table()
    exits = [state_index(check_state(s, "exit state")) for s in exit_states]
    predecessors: list[list[int]] = [[] for _ in range(N_STATES)]
    for s in np.flatnonzero(table.walkable & ~table.failure).tolist():
        for t in set(table.next_list[s]):
            if t != s:
                predecessors[t].append(s)
    dist = np.full(N_STATES, -1, dtype=np.int64)
    dist[exits] = 0
    queue = deque(exits)
    while queue:
        t = queue.popleft()
        for s in predecessors[t]:
            if dist[s] < 0:
                dist[s] = dist[t] + 1
                queue.append(s)
    return dist


def shortest_path_policy(exit_states: Iterable[LabyrinthState]) -> dict[LabyrinthState, int]:
    """A deterministic reference policy: follow a shortest lava-free path to ``exit_states``.

    The policy is optimal without slips (each step chooses an action whose
    successor is one step closer; ties go to the lowest action) and defined on
    every walkable state outside lava (action 0 where the exit set is
    unreachable), so :func:`verification.whitebox.exact_subsystem_value`
    accepts it on :func:`labyrinth_mdp`.
    """
    table = transition_table()
    dist = shortest_path_lengths(exit_states)
    policy: dict[LabyrinthState, int] = {}
    for s in np.flatnonzero(table.walkable & ~table.failure).tolist():
        action = TURN_LEFT
        if dist[s] > 0:
            action = next(a for a in range(N_ACTIONS) if dist[table.next_list[s][a]] == dist[s] - 1)
        policy[index_state(s)] = action
    return policy


def _subsystems() -> Mapping[str, SubsystemTask]:
    rows: tuple[tuple[str, LabyrinthState, tuple[LabyrinthState, ...]], ...] = (
        ("c0", (1, 1, 0), ((3, 5, 0),)),
        ("c1", (1, 1, 0), ((5, 2, 1),)),
        ("c2", (5, 2, 1), ((10, 5, 1),)),
        ("c3", (5, 2, 1), ((14, 5, 1),)),
        ("c4", (3, 5, 0), ((5, 10, 1),)),
        ("c5", (5, 10, 1), ((3, 15, 1),)),
        ("c6", (10, 5, 1), ((10, 13, 1),)),
        ("c7", (10, 13, 1), ((10, 5, 3),)),
        ("c8", (14, 5, 1), ((16, 15, 1),)),
        ("c9", (3, 15, 1), GOAL_STATES),
        ("c10", (16, 15, 1), ((10, 17, 2),)),
        ("c11", (10, 17, 2), GOAL_STATES),
    )
    return MappingProxyType({name: SubsystemTask(name, (entry,), exits, SUBSYSTEM_HORIZON)
                             for name, entry, exits in rows})


SUBSYSTEMS: Mapping[str, SubsystemTask] = _subsystems()
"""The twelve subsystems of the labyrinth task, by name (the exact states of models/labyrinth.yaml)."""


def _mission() -> str:
    return "reach the goal without touching lava"


class _LabyrinthMixin:
    """What both implementations share: configuration, states, rewards, the MDP."""

    slip_prob: float
    initial_state: LabyrinthState
    terminate_at_goal: bool
    observation: str
    _obs_table: np.ndarray
    _table: TransitionTable

    def _configure(self, observation: str, slip_prob: float, initial_state: LabyrinthState,
                   terminate_at_goal: bool) -> spaces.Space[Any]:
        _check_slip(slip_prob)
        space, self._obs_table = observation_table(observation)
        self._table = transition_table()
        self.observation = observation
        self.slip_prob = float(slip_prob)
        self.terminate_at_goal = bool(terminate_at_goal)
        self.initial_state = self.check_state(initial_state, "initial_state")
        return space

    def is_valid_state(self, state: object) -> bool:
        """Whether ``state`` is an (x, y, dir) tuple of ints in the grid, off the walls (lava included)."""
        xyd = _as_xyd(state) if isinstance(state, tuple) else None
        return xyd is not None and bool(self._table.walkable[state_index(xyd)])

    def is_failure(self, state: LabyrinthState) -> bool:
        """Whether ``state`` is in lava."""
        return bool(self._table.failure[state_index(state)])

    def check_state(self, state: object, what: str = "state") -> LabyrinthState:
        """See the module function :func:`check_state`."""
        return check_state(state, what)

    def explicit_mdp(self) -> ExplicitMDP:
        """The environment's MDP (:func:`labyrinth_mdp` with its slip probability)."""
        return labyrinth_mdp(self.slip_prob)

    def _start_state(self, options: dict[str, Any] | None) -> LabyrinthState:
        if options and options.get("state") is not None:
            return self.check_state(options["state"], "options['state']")
        return self.initial_state

    @staticmethod
    def _check_action(action: Any) -> int:
        a = int(action)
        if a != action or not 0 <= a < N_ACTIONS:
            raise ParameterError(f"action must be 0, 1 or 2, found {action!r}")
        return a

    def _outcome(self, before: int, s: int, executed: int) -> tuple[float, bool, dict[str, Any]]:
        """Reward, termination and info of a step from state index ``before`` to ``s``."""
        failure = bool(self._table.failure[s])
        goal = bool(self._table.goal[s])
        entered = goal and not self._table.goal[before]
        info = {"executed_action": executed, "failure": failure, "is_success": goal}
        return (1.0 if entered else 0.0), failure or (goal and self.terminate_at_goal), info


class FastLabyrinthEnv(_LabyrinthMixin, gym.Env[np.ndarray, np.int64]):
    """The labyrinth by table lookup (``hlm/LabyrinthFast-v0``).

    Reward 1.0 on a step into the goal cell, else 0 (also when turning on
    it). An episode terminates in lava (``info["failure"]``) or at the goal
    (``info["is_success"]``; unless ``terminate_at_goal`` is False) and is
    truncated after ``max_steps`` steps.

    Args:
        observation: ``raw``, ``onehot`` or ``multidiscrete`` (:func:`observation_table`).
        slip_prob: Probability that the chosen action is replaced by a uniform one.
        initial_state: Where episodes start unless reset's options name a state.
        max_steps: Steps before truncation.
        terminate_at_goal: Whether reaching the goal ends the episode.
        render_mode: None or ``rgb_array`` (MiniGrid's tiles).
        tile_size: Pixels per cell when rendering.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(self, observation: Observation = "raw", slip_prob: float = SLIP_PROB,
                 initial_state: LabyrinthState = INITIAL_STATE, max_steps: int = DEFAULT_MAX_STEPS,
                 terminate_at_goal: bool = True, render_mode: str | None = None,
                 tile_size: int = TILE_PIXELS) -> None:
        self.observation_space = self._configure(observation, slip_prob, initial_state, terminate_at_goal)
        self.action_space = spaces.Discrete(N_ACTIONS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError(f"render_mode must be None or 'rgb_array', found {render_mode!r}")
        if int(max_steps) != max_steps or max_steps < 1:
            raise ParameterError(f"max_steps must be a positive integer, found {max_steps!r}")
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        self.tile_size = tile_size
        self._grid: Grid | None = None
        self._s = state_index(self.initial_state)
        self.step_count = 0

    def get_state(self) -> LabyrinthState:
        """The current (x, y, dir)."""
        return index_state(self._s)

    def set_state(self, state: LabyrinthState) -> np.ndarray:
        """Move the agent to ``state`` (walkable, not lava) and return its observation."""
        self._s = state_index(self.check_state(state))
        return self._obs(self._s)

    def _obs(self, s: int) -> np.ndarray:
        out: np.ndarray = self._obs_table[s].copy()
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``options["state"]`` or the initial state; ``seed`` seeds the slips."""
        super().reset(seed=seed)
        self._s = state_index(self._start_state(options))
        self.step_count = 0
        return self._obs(self._s), {}

    def step(self, action: np.int64 | int) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Execute ``action`` (after a possible slip) and report the outcome."""
        executed = slip_action(self._check_action(action), float(self.np_random.random()), self.slip_prob)
        before = self._s
        self._s = s = self._table.next_list[before][executed]
        self.step_count += 1
        reward, terminated, info = self._outcome(before, s, executed)
        return self._obs(s), reward, terminated, self.step_count >= self.max_steps, info

    def render(self) -> np.ndarray | None:
        """An RGB frame (H, W, 3) of the whole labyrinth, as MiniGrid draws it."""
        if self.render_mode != "rgb_array":
            return None
        if self._grid is None:
            self._grid = labyrinth_grid()
        x, y, d = self.get_state()
        frame: np.ndarray = self._grid.render(self.tile_size, (x, y), d)
        return frame


class LabyrinthEnv(_LabyrinthMixin, MiniGridEnv):
    """The labyrinth on MiniGrid (``hlm/Labyrinth-v0``): MiniGrid's layout, movement and rendering.

    Same arguments, observations, rewards and episode ends as
    :class:`FastLabyrinthEnv`; ``render_mode`` may also be ``human`` and
    ``highlight`` shades the agent's (unused) partial view as MiniGrid does.
    """

    def __init__(self, observation: Observation = "raw", slip_prob: float = SLIP_PROB,
                 initial_state: LabyrinthState = INITIAL_STATE, max_steps: int = DEFAULT_MAX_STEPS,
                 terminate_at_goal: bool = True, render_mode: str | None = None,
                 tile_size: int = TILE_PIXELS, highlight: bool = False) -> None:
        space = self._configure(observation, slip_prob, initial_state, terminate_at_goal)
        if int(max_steps) != max_steps or max_steps < 1:
            raise ParameterError(f"max_steps must be a positive integer, found {max_steps!r}")
        super().__init__(mission_space=MissionSpace(mission_func=_mission), width=WIDTH, height=HEIGHT,
                         max_steps=int(max_steps), see_through_walls=True, render_mode=render_mode,
                         tile_size=tile_size, highlight=highlight)
        self.observation_space = space
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._layout = labyrinth_grid()
        self._start = self.initial_state

    def _gen_grid(self, width: int, height: int) -> None:
        self.grid = self._layout
        self.agent_pos = self._start[:2]
        self.agent_dir = self._start[2]

    def gen_obs(self) -> np.ndarray:
        """The observation of the agent's state (replaces MiniGrid's partial view)."""
        out: np.ndarray = self._obs_table[self._index()].copy()
        return out

    def _index(self) -> int:
        x, y = self.agent_pos
        return (int(y) * WIDTH + int(x)) * N_DIRECTIONS + int(self.agent_dir)

    def get_state(self) -> LabyrinthState:
        """The current (x, y, dir)."""
        x, y = self.agent_pos
        return (int(x), int(y), int(self.agent_dir))

    def set_state(self, state: LabyrinthState) -> np.ndarray:
        """Move the agent to ``state`` (walkable, not lava) and return its observation."""
        x, y, d = self.check_state(state)
        self.agent_pos = (x, y)
        self.agent_dir = d
        return self.gen_obs()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None  # type: ignore[override]
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``options["state"]`` or the initial state; ``seed`` seeds the slips."""
        self._start = self._start_state(options)
        obs, info = super().reset(seed=seed)
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:  # type: ignore[override]
        """Execute ``action`` (after a possible slip) with MiniGrid's movement and report the outcome."""
        executed = slip_action(self._check_action(action), float(self.np_random.random()), self.slip_prob)
        before = self._index()
        obs, _, _, truncated, _ = super().step(executed)
        reward, terminated, info = self._outcome(before, self._index(), executed)
        return obs, reward, terminated, truncated, info
