"""Generators of large high-level models for the benchmarks.

Every generator returns a :class:`hlm.model.Model` built directly (no
YAML), draws all randomness from the ``numpy.random.Generator`` it is given
(seed it explicitly, e.g. ``np.random.default_rng(0)``), and makes every
condition a single environment state, so the collection is composable by
construction: an exit set of one state is inside or outside every entry set.
The target is the condition ``goal`` (the state ``"goal"``), which some
subsystems end in; the initial state always has a subsystem.

Success probabilities are ``1 - u`` with ``u`` uniform on ``[0, fail_max)``,
except for a fraction ``p_zero`` set to exactly 0 and ``p_one`` set to
exactly 1 (probability-1 subsystems in both directions form end components,
the hard case for value iteration).

Families:

* :func:`grid_of_rooms`: rooms on a ``width x height`` grid, a subsystem per
  ordered pair of neighbouring rooms (cycles everywhere), the goal reached
  from the far corner. About ``4 * width * height`` subsystems.
* :func:`random_dag`: states ``0..n-1``, subsystems from lower to higher
  index (mostly short hops, some long jumps), a few into the goal.
* :func:`random_cyclic`: the same without the order (self-loops included).

Both random families give a fraction ``shared_frac`` of the subsystems two
or three entry conditions (shared entry sets; states whose sets of available
subsystems coincide merge into one HLM state).

:func:`grid_for_size`, :func:`dag_for_size` and :func:`cyclic_for_size`
pick the dimensions for a requested number of subsystems.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hlm.model import Condition, Model, Subsystem

GOAL = "goal"
GOAL_STATE = "goal"


def success_probs(rng: np.random.Generator, n: int, *, fail_max: float, p_zero: float,
                  p_one: float) -> np.ndarray:
    """``n`` success probabilities: ``1 - U[0, fail_max)``, a fraction exactly 0 and exactly 1."""
    p = 1.0 - rng.uniform(0.0, fail_max, n)
    kind = rng.random(n)
    p[kind < p_zero] = 0.0
    p[(kind >= p_zero) & (kind < p_zero + p_one)] = 1.0
    return p


def _horizons(rng: np.random.Generator, n: int) -> list[int]:
    return rng.integers(10, 200, n).tolist()


def grid_of_rooms(width: int, height: int, rng: np.random.Generator, *,
                  fail_max: float | None = None, p_zero: float = 0.02,
                  p_one: float = 0.05) -> Model:
    """Rooms ``(x, y)`` on a grid; a subsystem moves to each neighbouring room.

    Subsystem ``r{x}_{y}_{D}`` (D in E, W, N, S) goes from room (x, y) to the
    neighbour in direction D; ``r{w-1}_{h-1}_goal`` goes from the far corner
    to the goal. Initial state: room (0, 0). ``2(w-1)h + 2w(h-1) + 1``
    subsystems, ``w * h + 2`` HLM states.

    Args:
        width, height: Grid dimensions (at least 1 each).
        rng: Source of the success probabilities and horizons.
        fail_max: Largest failure probability of a move; default
            ``min(0.5, 2 / (width + height))``, so that the best route
            (at least ``width + height - 2`` moves) keeps a sizeable value.
        p_zero, p_one: Fractions of moves with probability exactly 0 and 1.
    """
    if width < 1 or height < 1:
        raise ValueError("grid dimensions must be positive")
    if fail_max is None:
        fail_max = min(0.5, 2.0 / (width + height))
    conditions: dict[str, Condition] = {}
    for y in range(height):
        for x in range(width):
            conditions[f"r{x}_{y}"] = Condition(f"r{x}_{y}", ((x, y),))
    conditions[GOAL] = Condition(GOAL, (GOAL_STATE,))
    moves: list[tuple[str, str, str]] = []
    for y in range(height):
        for x in range(width):
            here = f"r{x}_{y}"
            if x + 1 < width:
                moves.append((f"{here}_E", here, f"r{x + 1}_{y}"))
            if x > 0:
                moves.append((f"{here}_W", here, f"r{x - 1}_{y}"))
            if y + 1 < height:
                moves.append((f"{here}_N", here, f"r{x}_{y + 1}"))
            if y > 0:
                moves.append((f"{here}_S", here, f"r{x}_{y - 1}"))
    p = success_probs(rng, len(moves), fail_max=fail_max, p_zero=p_zero, p_one=p_one).tolist()
    hz = _horizons(rng, len(moves) + 1)
    subsystems = [Subsystem(name, (entry,), exit_, hz[k], p[k])
                  for k, (name, entry, exit_) in enumerate(moves)]
    corner = f"r{width - 1}_{height - 1}"
    p_goal = float(1.0 - rng.uniform(0.0, fail_max))
    subsystems.append(Subsystem(f"{corner}_goal", (corner,), GOAL, hz[-1], p_goal))
    return Model(name=f"grid-{width}x{height}", initial=(0, 0), target=GOAL,
                     conditions=conditions, subsystems=tuple(subsystems),
                     source=f"<bench.models.grid_of_rooms({width}, {height})>")


def _random_graph(n_states: int, n_subsystems: int, rng: np.random.Generator, *, acyclic: bool,
                  fail_max: float, p_zero: float, p_one: float, shared_frac: float,
                  goal_frac: float, local_frac: float, hop: float) -> Model:
    if n_states < 2:
        raise ValueError("need at least 2 states")
    n_goal = max(1, round(goal_frac * n_subsystems))
    m = n_subsystems - n_goal
    if m < 1:
        raise ValueError("need at least 2 subsystems")
    n = n_states
    # Ordinary subsystems: source, destination (a short hop or a long jump).
    if acyclic:
        src = rng.integers(0, n - 1, m)
        src[0] = 0  # the initial state has a subsystem
        offset = rng.geometric(1.0 / hop, m)
        jump = src + 1 + (rng.random(m) * (n - 1 - src)).astype(np.int64)
        dst = np.where(rng.random(m) < local_frac, np.minimum(src + offset, n - 1), jump)
    else:
        src = rng.integers(0, n, m)
        src[0] = 0
        offset = (rng.geometric(1.0 / hop, m) - 1) * rng.choice((-1, 1), m)
        jump = rng.integers(0, n, m)
        dst = np.where(rng.random(m) < local_frac, (src + offset) % n, jump)
    # Shared entry sets: one or two more entry states (below dst when acyclic).
    n_extra = np.where(rng.random(m) < shared_frac, rng.integers(1, 3, m), 0)
    extra_hi = dst if acyclic else np.full(m, n)
    extra = (rng.random((m, 2)) * extra_hi[:, None]).astype(np.int64)
    # Goal subsystems: from the last state and from random states in the upper half.
    goal_src = rng.integers(n // 2, n, n_goal)
    goal_src[0] = n - 1
    p = success_probs(rng, m + n_goal, fail_max=fail_max, p_zero=p_zero, p_one=p_one)
    p[m] = 1.0 - rng.uniform(0.0, fail_max)  # the goal is reachable from the last state
    p_list = p.tolist()
    hz = _horizons(rng, m + n_goal)

    names = [f"s{i}" for i in range(n)]
    conditions = {name: Condition(name, (i,)) for i, name in enumerate(names)}
    conditions[GOAL] = Condition(GOAL, (GOAL_STATE,))
    subsystems: list[Subsystem] = []
    for k, (s, d, e, (x0, x1)) in enumerate(zip(src.tolist(), dst.tolist(), n_extra.tolist(),
                                                 extra.tolist(), strict=True)):
        entry = [s]
        for x in (x0, x1)[:e]:
            if x not in entry:
                entry.append(x)
        subsystems.append(Subsystem(f"c{k}", tuple(names[i] for i in entry), names[d], hz[k],
                                    p_list[k]))
    for j, s in enumerate(goal_src.tolist()):
        k = m + j
        subsystems.append(Subsystem(f"c{k}", (names[s],), GOAL, hz[k], p_list[k]))
    kind = "dag" if acyclic else "cyclic"
    return Model(name=f"{kind}-{n_states}-{n_subsystems}", initial=0, target=GOAL,
                     conditions=conditions, subsystems=tuple(subsystems),
                     source=f"<bench.models.random_{kind}({n_states}, {n_subsystems})>")


def random_dag(n_states: int, n_subsystems: int, rng: np.random.Generator, *,
               fail_max: float = 0.3, p_zero: float = 0.02, p_one: float = 0.05,
               shared_frac: float = 0.05, goal_frac: float = 0.01, local_frac: float = 0.8,
               hop: float = 4.0) -> Model:
    """A random acyclic HLM over the states ``0..n_states-1`` (initial state 0).

    Subsystem ``c{k}`` starts at state i (plus, for a fraction ``shared_frac``,
    one or two more states below its destination) and ends at some j > i:
    with probability ``local_frac`` a short hop (geometric, mean ``hop``),
    else a uniform jump. ``round(goal_frac * n_subsystems)`` (at least one)
    subsystems end in the goal, from state n-1 and from random states in the
    upper half. Every subsystem's destination is above all its entry states,
    so the HLM is acyclic apart from goal and failure.
    """
    return _random_graph(n_states, n_subsystems, rng, acyclic=True, fail_max=fail_max,
                         p_zero=p_zero, p_one=p_one, shared_frac=shared_frac, goal_frac=goal_frac,
                         local_frac=local_frac, hop=hop)


def random_cyclic(n_states: int, n_subsystems: int, rng: np.random.Generator, *,
                  fail_max: float = 0.3, p_zero: float = 0.02, p_one: float = 0.05,
                  shared_frac: float = 0.05, goal_frac: float = 0.01, local_frac: float = 0.8,
                  hop: float = 4.0) -> Model:
    """A random HLM with cycles over the states ``0..n_states-1`` (initial state 0).

    As :func:`random_dag`, but hops go either way (modulo ``n_states``, a hop
    of 0 is a self-loop), jumps go anywhere, and extra entry states are any
    states.
    """
    return _random_graph(n_states, n_subsystems, rng, acyclic=False, fail_max=fail_max,
                         p_zero=p_zero, p_one=p_one, shared_frac=shared_frac, goal_frac=goal_frac,
                         local_frac=local_frac, hop=hop)


def grid_for_size(n_subsystems: int, rng: np.random.Generator, **kwargs: Any) -> Model:
    """A near-square :func:`grid_of_rooms` with about ``n_subsystems`` subsystems."""
    # 4wh - 2w - 2h + 1 subsystems; square grid: w = (1 + sqrt(n)) / 2.
    width = max(2, round((1 + math.sqrt(max(n_subsystems - 1, 0))) / 2))
    height = max(2, round((n_subsystems - 1 + 2 * width) / (4 * width - 2)))
    return grid_of_rooms(width, height, rng, **kwargs)


def dag_for_size(n_subsystems: int, rng: np.random.Generator, **kwargs: Any) -> Model:
    """:func:`random_dag` with ``n_subsystems`` subsystems over ``n_subsystems // 4`` states."""
    return random_dag(max(2, n_subsystems // 4), n_subsystems, rng, **kwargs)


def cyclic_for_size(n_subsystems: int, rng: np.random.Generator, **kwargs: Any) -> Model:
    """:func:`random_cyclic` with ``n_subsystems`` subsystems over ``n_subsystems // 4`` states."""
    return random_cyclic(max(2, n_subsystems // 4), n_subsystems, rng, **kwargs)


FAMILIES = {"grid": grid_for_size, "dag": dag_for_size, "cyclic": cyclic_for_size}
