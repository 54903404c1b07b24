"""Evaluation for ICRL: a subsystem policy's estimate, and the composed system's measurement.

On a gridworld (:class:`learning.adapters.worlds.World`) both run on its transition table; on any other
:class:`~learning.core.adapter.EnvAdapter` through :mod:`learning.estimation.rollouts` (batched; entry states
drawn from region conditions give pooled counts).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from hlm.errors import ParameterError
from hlm.model import Model, RolloutCounts, State
from learning.adapters.worlds import World
from learning.core.adapter import EnvAdapter
from learning.core.config import Estimator
from learning.core.planning import MetaWalk
from learning.core.tasks import SubsystemTask, subsystem_tasks
from learning.envs.gridworld import N_ACTIONS
from learning.estimation.estimate import StatePolicy, TabularPolicy, exact_values, rollout_counts
from learning.estimation.rollouts import ComposedRollouts, Policy, estimate_counts, run_composed


@dataclass(frozen=True)
class Evaluation:
    """A subsystem policy's success estimate.

    Attributes:
        value: The minimum over entry states (Theorem 1's p_c).
        entry_values: Per entry state, its value (exact or the success rate).
        counts: The rollout counts per entry state (empty for exact values).
    """

    value: float
    entry_values: tuple[tuple[State, float], ...]
    counts: tuple[RolloutCounts, ...] = ()

    def to_plain(self) -> dict[str, Any]:
        """The evaluation as plain JSON-able data (what a Ray worker returns; :meth:`from_plain`)."""
        return {"value": float(self.value),
                "entry_values": [[_plain_state(x), float(v)] for x, v in self.entry_values],
                "counts": [[int(c.successes), int(c.trials),
                            None if c.state is None else _plain_state(c.state)] for c in self.counts]}

    @classmethod
    def from_plain(cls, data: Any, label: str = "an evaluation") -> Evaluation:
        """An evaluation from :meth:`to_plain`'s data, every type and range checked.

        Raises:
            ParameterError: Data :meth:`to_plain` did not make, naming ``label``.
        """
        def bad(what: str) -> ParameterError:
            return ParameterError(f"{label}: malformed evaluation ({what})")

        if not (isinstance(data, dict) and set(data) == {"value", "entry_values", "counts"}):
            raise bad("expected {value, entry_values, counts}")
        value = data["value"]
        if not (_is_number(value) and 0.0 <= value <= 1.0):
            raise bad(f"value {value!r} is not in [0, 1]")
        entries = data["entry_values"]
        if not (isinstance(entries, list) and all(
                isinstance(e, list) and len(e) == 2 and _is_state(e[0]) and _is_number(e[1])
                and 0.0 <= e[1] <= 1.0 for e in entries)):
            raise bad("entry_values must be [state, value in [0, 1]] pairs")
        counts = data["counts"]
        if not (isinstance(counts, list) and all(
                isinstance(c, list) and len(c) == 3 and _is_count(c[0]) and _is_count(c[1]) and c[0] <= c[1]
                and (c[2] is None or _is_state(c[2])) for c in counts)):
            raise bad("counts must be [successes, trials, state or null] with 0 <= successes <= trials")
        return cls(float(value), tuple((_state_of(x), float(v)) for x, v in entries),
                   tuple(RolloutCounts(int(k), int(n), None if x is None else _state_of(x))
                         for k, n, x in counts))


def _plain_state(state: Any) -> Any:
    """A state as plain data: tuples become lists, numpy numbers Python ones."""
    if isinstance(state, tuple | list | np.ndarray):
        return [_plain_state(v) for v in (state.tolist() if isinstance(state, np.ndarray) else state)]
    return state.item() if isinstance(state, np.generic) else state


def _state_of(data: Any) -> State:
    """The state :func:`_plain_state` made (lists become tuples)."""
    if isinstance(data, list):
        return cast(State, tuple(_state_of(v) for v in data))
    return cast(State, data)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**53


def _is_state(value: Any, depth: int = 0) -> bool:
    if isinstance(value, list):
        return depth < 3 and len(value) <= 64 and all(_is_state(v, depth + 1) for v in value)
    return isinstance(value, bool) or _is_number(value) or (isinstance(value, str) and len(value) <= 200)


def evaluate_plain(world: EnvAdapter, policy: Policy, subsystem: SubsystemTask, estimator: Estimator,
                   n_rollouts: int, seed: int, deterministic: bool = True) -> dict[str, Any]:
    """:func:`evaluate`, its result as plain data (:meth:`Evaluation.to_plain`): what a Ray task returns."""
    return evaluate(world, policy, subsystem, estimator, n_rollouts, seed, deterministic).to_plain()


def evaluate(world: EnvAdapter, policy: Policy, subsystem: SubsystemTask, estimator: Estimator,
             n_rollouts: int, seed: int, deterministic: bool = True) -> Evaluation:
    """Estimate a subsystem policy: exact values on the world's MDP, or rollouts from its entry states.

    With rollouts the value is the minimum success rate over the listed entry states, or, for
    region entry conditions, the rate over entry states drawn uniformly from them (one pooled
    count; ``entry_values`` is then empty).

    Raises:
        ParameterError: An unknown estimator, or exact values on a world without a known MDP.
    """
    if estimator == "exact":
        mdp = world.explicit_mdp()
        if mdp is None:
            raise ParameterError(f"exact values need the environment's MDP, and '{world.name}' has "
                                 "none; use the rollouts estimator")
        v = exact_values(cast(StatePolicy, policy), subsystem, mdp, deterministic=deterministic)
        return Evaluation(v.value, v.entry_values)
    if estimator != "rollouts":
        raise ParameterError(f"estimator must be 'exact' or 'rollouts', found {estimator!r}")
    if isinstance(world, World):
        grid = world
        where: dict[str, Any] = ({"env_factory": lambda: grid.make_env("raw")} if grid.rollout_env
                                 else {"layout": grid.layout, "slip_prob": grid.slip_prob})
        counts = rollout_counts(cast(StatePolicy, policy), subsystem, n_rollouts, seed,
                                deterministic=deterministic, **where)
    else:
        counts = estimate_counts(world, policy, subsystem, n_rollouts, seed, deterministic=deterministic)
    if len(counts) == 1 and counts[0].state is None:
        return Evaluation(counts[0].success_rate, (), counts)
    rates: tuple[tuple[State, float], ...] = tuple((c.state, c.success_rate) for c in counts)  # type: ignore[misc]
    return Evaluation(min(r for _, r in rates), rates, counts)


CompositeCounts = ComposedRollouts
"""Outcomes of meta-policy rollouts of the composed system
(:class:`learning.estimation.rollouts.ComposedRollouts`)."""


def composite_rollouts(world: EnvAdapter, model: Model, walk: MetaWalk, policies: Mapping[str, Policy],
                       n_rollouts: int, seed: int, *, deterministic: bool = True,
                       max_steps: int | None = None) -> CompositeCounts:
    """Run the composed system: the meta-policy picks a subsystem, whose policy runs to its exit, and so on.

    From the model's initial state, the subsystem of the walk's current node
    (:class:`learning.core.planning.MetaWalk`: an HLM state, or a product state of a
    task) runs until it reaches its exit set (then the walk moves to the
    node's successor: a goal node ends the rollout as a success), lava or its
    horizon (failures), or enters the subsystem's avoid set (a failure). A rollout also fails
    where the walk has no subsystem,
    after more subsystem runs than the walk has nodes (a cycle), or after
    ``max_steps`` environment steps in all (None: no limit beyond the
    horizons). All rollouts advance together on the world's table; each step
    draws one uniform number per active rollout for the slip (and one more
    before it for a sampled action when ``deterministic`` is False), so with
    one rollout the draws are those of the environment's ``np_random`` seeded
    with ``seed`` (the tests hold the two to the same trajectories).

    On an adapter other than a gridworld the same rules run through
    :func:`learning.estimation.rollouts.run_composed` (batched, with its own random streams).

    Complexity: O(total steps) vectorised, plus one table look-up per
    subsystem policy.
    """
    subs = subsystem_tasks(model)
    if not isinstance(world, World):
        return run_composed(world, walk, subs, model.initial, policies, n_rollouts, seed,
                            deterministic=deterministic, max_steps=max_steps)
    tables = cast(Mapping[str, TabularPolicy], policies)
    index = world.state_index
    n_states = world.table.next_state.shape[0]
    n_sub = len(subs)
    act = np.zeros((n_sub, n_states), dtype=np.int64)
    cum = np.zeros((n_sub, n_states, N_ACTIONS))
    cum[:, :, :] = 1.0
    exit_mask = np.zeros((n_sub, n_states), dtype=bool)
    avoid_mask = np.zeros((n_sub, n_states), dtype=bool)
    live_idx = np.array([index(x) for x in world.live_states], dtype=np.int64)
    for k, sub in enumerate(subs):
        exit_mask[k, [index(x) for x in sub.exit_states]] = True
        avoid_mask[k, [index(x) for x in sub.avoid_states]] = True
        policy = tables.get(sub.name)
        if policy is not None:
            act[k, live_idx] = policy.actions(world.live_states)
            cum[k, live_idx] = np.cumsum(policy.action_probs(world.live_states), axis=1)
    horizon = np.array([s.horizon for s in subs], dtype=np.int64)
    has_policy = np.array([s.name in policies for s in subs], dtype=bool)
    # a node whose subsystem has no policy cannot run it
    meta = np.where((walk.subsystem >= 0) & has_policy[np.maximum(walk.subsystem, 0)], walk.subsystem, -1)
    rng = np.random.default_rng(seed)
    slip = world.slip_prob
    n = int(n_rollouts)
    pos = np.full(n, index(model.initial), dtype=np.int64)
    node = np.full(n, walk.initial, dtype=np.int64)
    cur = np.full(n, -1 if walk.goal[walk.initial] else meta[walk.initial], dtype=np.int64)
    t = np.zeros(n, dtype=np.int64)
    runs = np.ones(n, dtype=np.int64)
    success = np.full(n, bool(walk.goal[walk.initial]))
    active = np.flatnonzero(cur >= 0)
    steps_taken = 0
    total_steps = 0
    while active.size:
        s, c = pos[active], cur[active]
        if deterministic:
            a = act[c, s]
        else:
            a = np.minimum((rng.random(active.size)[:, None] >= cum[c, s]).sum(axis=1), N_ACTIONS - 1)
        u = rng.random(active.size)
        if slip > 0:
            a = np.where(u < slip, np.minimum((u * N_ACTIONS / slip).astype(np.int64), N_ACTIONS - 1), a)
        nxt = world.table.next_state[s, a]
        pos[active] = nxt
        t[active] += 1
        total_steps += active.size
        steps_taken += 1
        done = np.zeros(active.size, dtype=bool)
        exited = exit_mask[c, nxt]
        if exited.any():
            rows = np.flatnonzero(exited)
            idx = active[rows]
            node[idx] = walk.succ[node[idx]]
            goal = walk.goal[node[idx]]
            success[idx[goal]] = True
            done[rows[goal]] = True
            go_on = rows[~goal]
            if go_on.size:
                idx = active[go_on]
                runs[idx] += 1
                nxt_sub = meta[node[idx]]
                ok = (nxt_sub >= 0) & (runs[idx] <= walk.n_nodes)
                cur[idx] = np.where(ok, nxt_sub, -1)
                t[idx] = 0
                done[go_on[~ok]] = True
        dead = (world.table.failure[nxt] | avoid_mask[c, nxt]) & ~exited
        timeout = ~exited & (t[active] >= horizon[c])
        done |= dead | timeout
        if max_steps is not None and steps_taken >= max_steps:
            done[:] = True
        active = active[~done]
    return CompositeCounts(successes=int(success.sum()), trials=n, steps=int(total_steps), route=walk.route)
