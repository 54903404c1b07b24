"""Worlds: what ICRL needs from an environment, and the built-in ones.

A :class:`World` is an environment with a known transition table (the
labyrinth's kind of dynamics: states (x, y, dir), three actions, slip),
which gives ICRL exact values, fast vectorised rollouts and the composed
system's measurement. Built in: the 20 x 20 labyrinth
(:func:`labyrinth_world`), gridworlds of any layout (:func:`layout_world`,
e.g. the 10 x 10 fast scenario) and gridworlds drawn in a map file
(:func:`map_world`); :func:`get_world` resolves ``hlm-train --env``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from hlm.errors import ParameterError, RegionError, did_you_mean
from hlm.model import Condition, Model, State
from learning.core.adapter import EnvAdapter, StateBatch, condition_contains, sample_condition, sample_where
from learning.core.tasks import SubsystemTask
from learning.envs.gridworld import SLIP_PROB, SMALL_LAYOUT, GridLayout, TransitionTable
from verification.whitebox import ExplicitMDP


@dataclass(frozen=True)
class World:
    """A gridworld (the labyrinth's kind of dynamics) as an :class:`~learning.core.adapter.EnvAdapter`.

    Its transition table gives ICRL exact values, fast vectorised rollouts and the composed
    system's measurement; conditions are listed (x, y, dir) states.

    Attributes:
        name: The ``--env`` name.
        layout: The map (walls, lava, goal) and its table, MDP and observations.
        slip_prob: Probability that the chosen action is replaced by a uniform one.
        env_maker: A new Gymnasium environment with the given observation encoding.
        rollout_env: False: rollouts run on the table
            (:func:`learning.estimation.estimate.rollout_counts`' fast path); True: through
            :class:`learning.estimation.subtask.SubtaskEnv` on ``make_env("raw")``.
        train_horizon: The default training episode length (None: each
            subsystem's horizon).
        map_text: For a gridworld drawn in a map file (``--env FILE``), the
            map; a run keeps a copy so that it resumes without the original.
        observation: The encoding of :meth:`make_env` and :meth:`observe` (the adapter's).
    """

    name: str
    layout: GridLayout = field(repr=False)
    slip_prob: float
    env_maker: Callable[[str], Any] = field(repr=False)
    rollout_env: bool = False
    train_horizon: int | None = 1600
    map_text: str | None = field(default=None, repr=False)
    observation: str = "raw"

    @property
    def table(self) -> TransitionTable:
        """Successor of every state index under every executed action."""
        return self.layout.table

    def state_index(self, state: Any) -> int:
        """The index of a state."""
        return self.layout.state_index(state)

    def index_state(self, index: int) -> Any:
        """The state of an index."""
        return self.layout.index_state(index)

    @property
    def live_states(self) -> tuple[State, ...]:
        """Walkable states outside lava, where a policy acts."""
        return self.layout.live_states

    def mdp(self) -> ExplicitMDP:
        """The explicit MDP, for exact values (computed once)."""
        return _layout_mdp(self.layout, self.slip_prob)

    def observer(self, observation: str) -> Callable[[Sequence[State]], np.ndarray]:
        """The observation function of an encoding, for the trainer."""
        observe: Callable[[Sequence[State]], np.ndarray] = self.layout.observer(observation)
        return observe

    # -- the EnvAdapter protocol -----------------------------------------------------------

    def make_env(self, observation: str | None = None) -> Any:
        """A new Gymnasium environment (in ``observation``, default the adapter's encoding)."""
        return self.env_maker(self.observation if observation is None else observation)

    def reset_to(self, env: Any, state: State, seed: int | None = None) -> Any:
        """Start an episode at ``state`` (``reset(options={"state": ...})``)."""
        obs, _ = env.reset(seed=seed, options={"state": state})
        return obs

    def state_of(self, env: Any) -> State:
        """The current (x, y, dir)."""
        state: State = env.unwrapped.get_state()
        return state

    def contains(self, condition: Condition, states: StateBatch) -> np.ndarray:
        """Membership in a condition's listed states."""
        return condition_contains(condition, states)

    def is_failure(self, states: StateBatch) -> np.ndarray:
        """Lava states."""
        failure = self.layout.table.failure
        return np.array([bool(failure[self.layout.state_index(x)]) for x in states], dtype=bool)

    def sample_states(self, condition: Condition, n: int, rng: np.random.Generator) -> StateBatch:
        """Uniform draws from the condition's listed states."""
        return sample_condition(condition, n, rng)

    def observe(self, states: StateBatch) -> np.ndarray:
        """The adapter's encoding of each state."""
        return self.observer(self.observation)(states)  # type: ignore[arg-type]

    def explicit_mdp(self) -> ExplicitMDP:
        """The gridworld's MDP."""
        return self.mdp()


@cache
def _layout_mdp(layout: GridLayout, slip_prob: float) -> ExplicitMDP:
    return layout.mdp(slip_prob)


@cache
def labyrinth_world() -> World:
    """The 20 x 20 cross-labyrinth (``learning.envs.labyrinth``, table implementation)."""
    from learning.envs.labyrinth import LAYOUT, FastLabyrinthEnv

    return World(name="labyrinth", layout=LAYOUT, slip_prob=SLIP_PROB,
                 env_maker=lambda obs: FastLabyrinthEnv(observation=obs),  # type: ignore[arg-type]
                 rollout_env=False, train_horizon=1600)


def layout_world(layout: GridLayout, name: str | None = None, train_horizon: int | None = None) -> World:
    """A gridworld of ``layout`` (:mod:`learning.envs.gridworld`)."""
    from learning.envs.gridworld import GridWorldEnv

    return World(name=name or layout.name, layout=layout, slip_prob=SLIP_PROB,
                 env_maker=lambda obs: GridWorldEnv(layout, observation=obs, max_steps=10_000),
                 rollout_env=True, train_horizon=train_horizon)


def map_world(path: str | Path, initial_state: object) -> World:
    """A gridworld drawn in a text file (``#`` wall, ``.`` floor, ``L`` lava, ``G`` goal; one row per
    line, top first), with the labyrinth's dynamics; episodes start at ``initial_state`` (x, y, dir).

    Raises:
        ParameterError: The file cannot be read, its map is invalid, or the initial state is not
            an (x, y, dir) floor state of it.
    """
    if not (isinstance(initial_state, tuple) and len(initial_state) == 3
            and all(isinstance(v, int) for v in initial_state)):
        raise ParameterError(f"a map file's world needs an initial state (x, y, dir), found "
                             f"{initial_state!r}")
    layout = GridLayout.from_file(path, initial_state)
    world = layout_world(layout, name=f"map:{layout.name}", train_horizon=None)
    return replace(world, map_text="\n".join(layout.rows) + "\n")


POINT_MAZE = "point-maze"
"""The ``--env`` name of the continuous labyrinth (``point-maze`` or ``point-maze:MAP.txt``)."""
SPEED_BOUND = 5.0
"""Bound of the velocity coordinates that a region leaves free, for drawing entry states
(PointMaze clips each velocity component to [-5, 5] m/s)."""
CONTINUOUS_REWARDS = ("paper", "path", "progress", "sparse")
"""Subsystem rewards on the continuous labyrinth (default ``progress``, measured better than the
paper's: README, "The continuous labyrinth"): ``paper`` (minus the straight-line distance to the
exit per step, +100 on reaching it, -10,000 in lava; ``docs/labyrinth.md``), ``path`` (the same with
the length of the shortest way to the exit around walls and lava instead,
:class:`~learning.envs.maze_distance.PathDistance`), ``progress`` (the metres a step gains along that
way, +100 at the exit, -10,000 in lava: potential-based shaping of the exit and lava rewards with
minus the way's length as the potential, so an episode's progress adds up to the way's length at
its start less that at its end) or ``sparse`` (1 at the exit)."""


@dataclass(frozen=True)
class ContinuousWorld:
    """The continuous labyrinth (or any map) on PointMaze, as an :class:`~learning.core.adapter.EnvAdapter`.

    States are (x, y, vx, vy) in the map frame (metres, origin at the map's top-left corner, y
    down; :mod:`learning.envs.point_maze` converts to and from MuJoCo's frame); conditions are
    regions (or listed points). Lava cells are failures. Entry states are drawn uniformly from a
    region intersected with the floor (rejection sampling; the velocity coordinates a region leaves
    free uniformly in [-5, 5]). The policy observes the state scaled to about [-1, 1]: the
    position relative to the map's centre over half its size, the velocity as it is.

    Attributes:
        name: ``point-maze`` or ``point-maze:FILE``.
        rows: The map (1 m cells).
        reward: A scheme of :data:`CONTINUOUS_REWARDS`.
        map_text: For a map file, the map (a run keeps a copy).
        train_horizon: The default training episode length (None: each subsystem's horizon).
    """

    name: str
    rows: tuple[str, ...] = field(repr=False)
    reward: str = "progress"
    map_text: str | None = field(default=None, repr=False)
    train_horizon: int | None = None

    def __post_init__(self) -> None:
        if self.reward not in CONTINUOUS_REWARDS:
            raise ParameterError(f"reward must be one of {', '.join(CONTINUOUS_REWARDS)}, "
                                 f"found {self.reward!r}")

    @property
    def deterministic_dynamics(self) -> bool:
        """True: MuJoCo adds no noise (a deterministic policy's rollouts from one state coincide)."""
        return True

    @property
    def settings(self) -> dict[str, Any]:
        """What a run folder keeps besides the name, to make the same world on resume."""
        return {"reward": self.reward}

    @property
    def _geometry(self) -> Any:
        return _maze_geometry(self.rows)

    def make_env(self) -> Any:
        """A new :class:`~learning.envs.point_maze.ContinuousMazeEnv` (no time limit of its own) that
        observes :meth:`observe`'s scaled state."""
        import gymnasium as gym

        from learning.envs.point_maze import ContinuousMazeEnv

        env = ContinuousMazeEnv(rows=self.rows, max_steps=10**9, reward="none")
        space = gym.spaces.Box(low=-np.inf, high=np.inf, shape=(4,), dtype=np.float32)
        return gym.wrappers.TransformObservation(env, lambda obs: self.observe(np.asarray([obs]))[0], space)

    def reset_to(self, env: Any, state: State, seed: int | None = None) -> Any:
        """Start at ``state`` exactly; the scaled observation."""
        obs, _ = env.reset(seed=seed, options={"state": tuple(state)})  # type: ignore[arg-type]
        return obs

    def state_of(self, env: Any) -> State:
        """The ball's (x, y, vx, vy)."""
        return tuple(float(v) for v in env.unwrapped.get_state())

    def contains(self, condition: Condition, states: StateBatch) -> np.ndarray:
        """Membership in the condition's region (or its listed points)."""
        return condition_contains(condition, np.asarray(states, dtype=np.float64).reshape(-1, 4))

    def is_failure(self, states: StateBatch) -> np.ndarray:
        """Whether the ball's centre is in a lava cell."""
        return np.asarray(self._geometry.in_lava(np.asarray(states, dtype=np.float64).reshape(-1, 4)),
                          dtype=bool)

    def sample_states(self, condition: Condition, n: int, rng: np.random.Generator) -> StateBatch:
        """``n`` states uniform in the condition's region on the floor (outside walls and lava)."""
        geometry = self._geometry
        low = np.array([0.0, 0.0, -SPEED_BOUND, -SPEED_BOUND])
        high = np.array([float(geometry.width), float(geometry.height), SPEED_BOUND, SPEED_BOUND])
        return sample_where(condition, n, rng, low, high,
                            lambda draw: geometry.on_floor(draw) & ~geometry.in_lava(draw),
                            f"no floor outside lava in '{self.name}' to start from")

    def observe(self, states: StateBatch) -> np.ndarray:
        """((x - W/2) / (W/2), (y - H/2) / (H/2), vx, vy) as float32 rows."""
        s = np.asarray(states, dtype=np.float64).reshape(-1, 4)
        geometry = self._geometry
        half = np.array([geometry.width / 2.0, geometry.height / 2.0])
        out = s.copy()
        out[:, :2] = (s[:, :2] - half) / half
        return out.astype(np.float32)

    def explicit_mdp(self) -> None:
        """Unknown (a physics simulator)."""
        return None

    def simulator(self, n: int, seed: int) -> _MazeSimulator:
        """``n`` balls on one MuJoCo model (:class:`~learning.envs.point_maze.PointMazeBatch`)."""
        from learning.envs.point_maze import PointMazeBatch

        return _MazeSimulator(PointMazeBatch(self.rows, n))

    def _reward_problems(self, subsystems: Sequence[SubsystemTask]) -> list[str]:
        """Exits the subsystem reward cannot measure a distance to: no centre over (x, y) (every
        reward but ``sparse``), or, for ``path`` and ``progress``, a centre off the floor or in lava."""
        problems = []
        for sub in subsystems:
            exit_condition = sub.exit_condition
            if exit_condition is None:
                continue
            try:
                cx, cy = _position_centre(exit_condition)
                if self.reward != "paper":
                    _path_distance(self.rows, cx, cy)
            except ParameterError as exc:
                problems.append(f"exit condition '{exit_condition.name}' of '{sub.name}', for the "
                                f"'{self.reward}' reward: {exc}")
        return problems

    def subtask_reward(self, previous: State, state: State, exit_condition: Condition, success: bool,
                       failure: bool) -> float:
        """The paper's reward for a step from ``previous`` to ``state``: minus the distance to the
        exit's centre, +100 there, -10,000 in lava (``path`` and ``progress``:
        :data:`CONTINUOUS_REWARDS`)."""
        if self.reward == "sparse":
            return 1.0 if success else 0.0
        if success:
            return 100.0
        if failure:
            return -10_000.0
        x, y = float(state[0]), float(state[1])  # type: ignore[index]
        cx, cy = _position_centre(exit_condition)
        if self.reward == "paper":
            return -math.hypot(x - cx, y - cy)
        way = _path_distance(self.rows, cx, cy)
        after = float(way.at(x, y))
        if self.reward == "path":
            return -after
        before = float(way.at(float(previous[0]), float(previous[1])))  # type: ignore[index]
        # a position with no free grid corner (never the ball's centre off lava) gains nothing
        return before - after if math.isfinite(before) and math.isfinite(after) else 0.0

    def check_model(self, subsystems: Sequence[SubsystemTask]) -> None:
        """Every condition must be over (x, y, vx, vy) (a region, or listed 4-vectors).

        Raises:
            ParameterError: Conditions that are not, together.
        """
        problems = []
        for sub in subsystems:
            for c in sub.conditions:
                region = getattr(c, "region", None)
                if region is None and any(not (isinstance(x, tuple) and len(x) == 4) for x in c.states):
                    problems.append(f"condition '{c.name}' of '{sub.name}' is neither a region nor a list "
                                    "of (x, y, vx, vy) states")
                elif region is not None and region.dim != 4:
                    problems.append(f"condition '{c.name}' of '{sub.name}' is a region over {region.dim} "
                                    "coordinates; the continuous labyrinth has 4 (x, y, vx, vy)")
        if not problems and self.reward != "sparse":
            problems = self._reward_problems(subsystems)
        if problems:
            raise ParameterError("the model does not fit the environment:\n  " + "\n  ".join(problems))


class _MazeSimulator:
    """:class:`~learning.envs.point_maze.PointMazeBatch` as a
    :class:`~learning.core.adapter.BatchSimulator`."""

    def __init__(self, batch: Any) -> None:
        self.batch = batch

    def reset(self, states: StateBatch) -> None:
        s = np.asarray(states, dtype=np.float64).reshape(-1, 4)
        self.batch.set_states(s, active=np.arange(s.shape[0]))

    def step(self, actions: np.ndarray, rows: np.ndarray) -> StateBatch:
        out: np.ndarray = self.batch.step(np.asarray(actions, dtype=np.float64).reshape(-1, 2),
                                          active=rows)[rows]
        return out


@cache
def _maze_geometry(rows: tuple[str, ...]) -> Any:
    from learning.envs.point_maze import MazeGeometry

    return MazeGeometry(rows)


@cache
def _path_distance(rows: tuple[str, ...], cx: float, cy: float) -> Any:
    from learning.envs.maze_distance import PathDistance

    return PathDistance(rows, (cx, cy))


@cache
def _position_centre(condition: Condition) -> tuple[float, float]:
    """The centre of a condition's region over (x, y) (its first listed point's position if listed).

    Cached: the subsystem rewards ask for their exit's centre at every step.
    """
    region = getattr(condition, "region", None)
    if region is None:
        first = condition.states[0]
        return float(first[0]), float(first[1])  # type: ignore[index]
    try:
        cx, cy = region.center((0, 1))
    except RegionError as exc:
        raise ParameterError(f"condition '{condition.name}' has no centre over the position [x, y], "
                             f"which the subsystem rewards measure distances to ({exc})") from None
    return float(cx), float(cy)


def continuous_world(spec: str = POINT_MAZE, reward: str = "progress") -> ContinuousWorld:
    """The continuous labyrinth (``point-maze``) or a map file's maze (``point-maze:FILE``).

    Raises:
        ParameterError: The map file cannot be read or is invalid.
    """
    from learning.envs.point_maze import labyrinth_rows, read_map

    _, _, path = spec.partition(":")
    if not path:
        return ContinuousWorld(POINT_MAZE, labyrinth_rows(), reward)
    rows = read_map(path)
    return ContinuousWorld(f"{POINT_MAZE}:{Path(path).name}", rows, reward,
                           map_text="\n".join(rows) + "\n")


def _rooms(blocked: bool) -> Callable[[], EnvAdapter]:
    def make() -> EnvAdapter:
        from learning.envs.rooms import rooms_world

        return rooms_world(blocked)

    return make


WORLDS: Mapping[str, Callable[[], World | EnvAdapter]] = {
    "labyrinth": labyrinth_world,
    "small": cache(lambda: layout_world(SMALL_LAYOUT, "small")),
    "rooms": _rooms(False),
    "rooms:blocked": _rooms(True),
}
"""The ``--env`` choices: the gridworlds, and DiRL's 16 rooms with every door open (``rooms``) or
with its env-4 doors closed (``rooms:blocked``; :mod:`learning.envs.rooms`)."""


def get_world(name: str, initial_state: State | None = None, model: Model | None = None
              ) -> World | ContinuousWorld | EnvAdapter:
    """The environment of ``hlm-train --env name``.

    In this order: a built-in world (:data:`WORLDS`); ``point-maze`` or ``point-maze:MAP``
    (:func:`continuous_world`); ``gym:ID``, ``FILE.py:NAME`` (a spec whose part before the last
    ``:`` ends in ``.py``) and, unless ``name`` is an existing file, ``module.path:NAME``: one's own
    environment (:mod:`learning.adapters.user_env`, which imports the code); an existing file: the gridworld
    drawn in it (:func:`map_world`, starting at ``initial_state``: the model file's initial state).

    Args:
        name: The spec.
        initial_state: The model's initial state (a map's start).
        model: The model the run trains (``gym:ID`` decides its failures by the model's exits).

    Raises:
        ParameterError: An unknown name that is no file either (with a suggestion), a bad map, or
            one's own environment that cannot be made (naming the spec).
    """
    if name in WORLDS:
        return WORLDS[name]()
    if name == POINT_MAZE or name.startswith(POINT_MAZE + ":"):
        return continuous_world(name)
    from learning.adapters.user_env import FORMS, code_spec, load_adapter

    spec = code_spec(name)
    if spec is not None:
        return load_adapter(spec, model)
    if Path(name).is_file():
        return map_world(name, initial_state)
    choices = (*WORLDS, POINT_MAZE)
    raise ParameterError(f"unknown environment '{name}' (expected one of {', '.join(choices)}, a map "
                         f"file, or {POINT_MAZE}:MAP; or one's own: {FORMS}){did_you_mean(name, choices)}")


def without_success_figures(spec: Model) -> Model:
    """The model with every success figure removed (success_prob, rollouts, exact_values,
    max_success_prob): ICRL measures its own."""
    subs = tuple(replace(s, success_prob=None, rollouts=(), max_success_prob=None, exact_values=())
                 for s in spec.subsystems)
    return replace(spec, subsystems=subs)


def check_world(world: EnvAdapter, subsystems: Sequence[SubsystemTask]) -> None:
    """On a gridworld, every entry, exit and avoid state of the model must be a live state of it.

    Other adapters check the model themselves where they can (``check_model``, if they have one).

    Raises:
        ParameterError: Every unknown, wall or lava state, together, and avoid conditions that are
            regions (a gridworld's tables take listed states).
    """
    if not isinstance(world, World):
        check = getattr(world, "check_model", None)
        if check is not None:
            check(subsystems)
        return
    live = set(world.live_states)
    problems = [f"subsystem '{s.name}': {what} state {x!r} is not a walkable, lava-free state of "
                f"'{world.name}'"
                for s in subsystems
                for what, xs in (("entry", s.entry_states), ("exit", s.exit_states),
                                 ("avoid", s.avoid_states))
                for x in xs if x not in live]
    problems += [f"subsystem '{s.name}': its avoid condition '{s.avoid_condition.name}' is a region; on "
                 f"'{world.name}' list its states" for s in subsystems
                 if s.avoid_region and s.avoid_condition is not None]
    if problems:
        shown = problems[:8] + ([f"... and {len(problems) - 8} more"] if len(problems) > 8 else [])
        raise ParameterError("the model does not fit the environment:\n  " + "\n  ".join(shown))
