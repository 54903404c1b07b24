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

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from hlm.errors import ParameterError, did_you_mean
from hlm.model import Model, State
from learning.envs.gridworld import SMALL_LAYOUT, GridLayout
from learning.envs.labyrinth import SLIP_PROB, TransitionTable
from learning.tasks import SubsystemTask
from verification.whitebox import ExplicitMDP


@dataclass(frozen=True)
class World:
    """An environment with a known transition table, as ICRL uses it.

    Attributes:
        name: The ``--env`` name.
        table: Successor of every state index under every executed action.
        state_index: The index of a state.
        index_state: The state of an index.
        live_states: Walkable states outside lava, where a policy acts.
        slip_prob: Probability that the chosen action is replaced by a uniform one.
        make_env: A new Gymnasium environment with the given observation encoding.
        observer: The observation function of an encoding, for the trainer.
        mdp: The explicit MDP, for exact values (computed once).
        rollout_env: None: rollouts run on the labyrinth's table
            (:func:`learning.estimate.rollout_counts`' fast path); otherwise
            through :class:`learning.subtask.SubtaskEnv` on ``make_env("raw")``.
        train_horizon: The default training episode length (None: each
            subsystem's horizon).
        map_text: For a gridworld drawn in a map file (``--env FILE``), the
            map; a run keeps a copy so that it resumes without the original.
    """

    name: str
    table: TransitionTable = field(repr=False)
    state_index: Callable[[Any], int] = field(repr=False)
    index_state: Callable[[int], Any] = field(repr=False)
    live_states: tuple[State, ...] = field(repr=False)
    slip_prob: float
    make_env: Callable[[str], Any] = field(repr=False)
    observer: Callable[[str], Callable[[Sequence[State]], np.ndarray]] = field(repr=False)
    mdp: Callable[[], ExplicitMDP] = field(repr=False)
    rollout_env: bool = False
    train_horizon: int | None = 1600
    map_text: str | None = field(default=None, repr=False)


@cache
def labyrinth_world() -> World:
    """The 20 x 20 cross-labyrinth (``learning.envs.labyrinth``, table implementation)."""
    from learning.envs.labyrinth import (
        FastLabyrinthEnv,
        index_state,
        labyrinth_mdp,
        state_index,
        transition_table,
    )
    from learning.train import labyrinth_observer

    table = transition_table()
    live = tuple(index_state(s) for s in np.flatnonzero(table.walkable & ~table.failure).tolist())
    return World(name="labyrinth", table=table, state_index=state_index, index_state=index_state,
                 live_states=live, slip_prob=SLIP_PROB,
                 make_env=lambda obs: FastLabyrinthEnv(observation=obs),  # type: ignore[arg-type]
                 observer=labyrinth_observer, mdp=cache(labyrinth_mdp), rollout_env=False,
                 train_horizon=1600)


def layout_world(layout: GridLayout, name: str | None = None, train_horizon: int | None = None) -> World:
    """A gridworld of ``layout`` (:mod:`learning.envs.gridworld`)."""
    from learning.envs.gridworld import GridWorldEnv

    return World(name=name or layout.name, table=layout.table, state_index=layout.state_index,
                 index_state=layout.index_state, live_states=layout.live_states, slip_prob=SLIP_PROB,
                 make_env=lambda obs: GridWorldEnv(layout, observation=obs, max_steps=10_000),
                 observer=layout.observer, mdp=cache(layout.mdp), rollout_env=True,
                 train_horizon=train_horizon)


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


WORLDS: Mapping[str, Callable[[], World]] = {
    "labyrinth": labyrinth_world,
    "small": cache(lambda: layout_world(SMALL_LAYOUT, "small")),
}
"""The ``--env`` choices."""


def get_world(name: str, initial_state: State | None = None) -> World:
    """The world called ``name``, or the gridworld drawn in the map file ``name``
    (:func:`map_world`, starting at ``initial_state``: the model file's initial state).

    Raises:
        ParameterError: An unknown name that is no file either (with a suggestion), or a bad map.
    """
    if name in WORLDS:
        return WORLDS[name]()
    if Path(name).is_file():
        return map_world(name, initial_state)
    raise ParameterError(f"unknown environment '{name}' (expected one of {', '.join(WORLDS)}, or a "
                         f"map file){did_you_mean(name, tuple(WORLDS))}")


def without_success_figures(spec: Model) -> Model:
    """The model with every success_prob, rollouts and max_success_prob removed (ICRL measures its own)."""
    subs = tuple(replace(s, success_prob=None, rollouts=(), max_success_prob=None) for s in spec.subsystems)
    return replace(spec, subsystems=subs)


def check_world(world: World, subsystems: Sequence[SubsystemTask]) -> None:
    """Every entry and exit state of the model must be a live state of the world.

    Raises:
        ParameterError: Every unknown, wall or lava state, together.
    """
    live = set(world.live_states)
    problems = [f"subsystem '{s.name}': {what} state {x!r} is not a walkable, lava-free state of "
                f"'{world.name}'"
                for s in subsystems for what, xs in (("entry", s.entry_states), ("exit", s.exit_states))
                for x in xs if x not in live]
    if problems:
        shown = problems[:8] + ([f"... and {len(problems) - 8} more"] if len(problems) > 8 else [])
        raise ParameterError("the model does not fit the environment:\n  " + "\n  ".join(shown))
