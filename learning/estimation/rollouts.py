"""Batched rollouts on any :class:`~learning.core.adapter.EnvAdapter`: a subsystem's and the composed one's.

Every rollout of a batch advances in lockstep: each step evaluates the policy once for all the
active rollouts (one network forward pass) and steps them through the adapter's batched
simulator (:func:`learning.core.adapter.simulator`; one copy per rollout). A subsystem's rollout
succeeds when its state enters the exit condition within the horizon, and fails at a failure
state (lava), on entering its avoid condition (the model file's ``avoid:``; the rollout stops
there), at the horizon, or never.

Estimates (:func:`estimate_counts`) are per entry state where the entry conditions list their
states (``n`` rollouts from each, as Theorem 1 needs), and from entry states drawn uniformly
from the entry conditions where they are regions: those counts are one *pooled* record, a
bound on the success probability averaged over that entry distribution, not over its worst
state (``docs/labyrinth.md``; :mod:`verification.subsystem_bounds`).

The gridworlds' transition tables keep their own, faster implementation
(:func:`learning.estimation.estimate.rollout_counts`,
:func:`learning.estimation.evaluation.composite_rollouts`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hlm.errors import ParameterError
from hlm.model import RolloutCounts, State
from learning.core.adapter import EnvAdapter, StateBatch, as_rows, put, simulator, take
from learning.core.planning import MetaWalk
from learning.core.tasks import SubsystemTask
from verification.bounds import lower_bound, upper_bound


class Policy(Protocol):
    """A policy over states of any kind: its deterministic version and samples of its stochastic one."""

    def actions(self, states: Any) -> np.ndarray:
        """The deterministic policy's action at each state of a batch (one row per state)."""

    def sample_actions(self, states: Any, rng: np.random.Generator) -> np.ndarray:
        """Actions drawn from the stochastic policy at each state of a batch, with ``rng``."""


def _act(policy: Policy, states: StateBatch, deterministic: bool, rng: np.random.Generator) -> np.ndarray:
    return policy.actions(states) if deterministic else policy.sample_actions(states, rng)


def _check_positive(n: int, what: str) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ParameterError(f"{what} must be a positive integer, found {n!r}")
    return int(n)


def run_subsystem(adapter: EnvAdapter, policy: Policy, task: SubsystemTask, starts: StateBatch, seed: int,
                  *, deterministic: bool = True, batch: int = 256, horizon: int | None = None) -> np.ndarray:
    """Roll ``policy`` out from each start state; whether each rollout reached the exit in time.

    Args:
        adapter: The environment.
        policy: The subsystem's policy.
        task: Its exit condition, avoid condition (if any) and horizon (``task.exit_condition``
            must be set).
        starts: One start state per rollout.
        seed: Seeds the simulator and the sampled actions.
        deterministic: Run the deterministic policy (True) or sample actions.
        batch: Rollouts stepped together.
        horizon: Steps per rollout (default the task's horizon).

    Returns:
        (len(starts),) bool: False for a rollout that entered the avoid condition before the exit.
    """
    exit_condition = task.exit_condition
    avoid_condition = task.avoid_condition
    if exit_condition is None:
        raise ParameterError(f"subsystem '{task.name}' has no exit condition (use subsystem_tasks)")
    h = _check_positive(task.horizon if horizon is None else horizon, "horizon")
    width = min(_check_positive(batch, "batch"), max(len(starts), 1))
    seeds = np.random.SeedSequence(seed).spawn(2)
    sim = simulator(adapter, width, int(seeds[0].generate_state(1)[0]))
    rng = np.random.default_rng(seeds[1])
    out = np.zeros(len(starts), dtype=bool)
    for w0 in range(0, len(starts), width):
        wave = take(starts, np.arange(w0, min(w0 + width, len(starts))))
        sim.reset(wave)
        states = _copy(wave)
        active = np.arange(len(wave))
        for _ in range(h):
            if active.size == 0:
                break
            new = sim.step(_act(policy, take(states, active), deterministic, rng), active)
            states = put(states, active, new)
            won = adapter.contains(exit_condition, new)
            out[w0 + active[won]] = True
            lost = adapter.is_failure(new) & ~won
            if avoid_condition is not None:
                lost |= adapter.contains(avoid_condition, new) & ~won
            active = active[~(won | lost)]
    return out


def _copy(states: StateBatch) -> StateBatch:
    return states.copy() if isinstance(states, np.ndarray) else list(states)


def estimate_counts(adapter: EnvAdapter, policy: Policy, task: SubsystemTask, n_rollouts: int, seed: int,
                    *, deterministic: bool = True, batch: int = 256) -> tuple[RolloutCounts, ...]:
    """Rollout counts of a subsystem's policy: per listed entry state, or pooled over its regions.

    Listed entry states get ``n_rollouts`` rollouts each (the i-th state's from the i-th child
    of ``SeedSequence(seed)``). Region entry conditions get ``n_rollouts`` rollouts in all,
    from states drawn uniformly (a condition chosen uniformly, then a state uniformly in it),
    counted as one pooled record (``state`` None).
    """
    n = _check_positive(n_rollouts, "n_rollouts")
    conditions = task.entry_conditions
    if not conditions:
        raise ParameterError(f"subsystem '{task.name}' has no entry conditions (use subsystem_tasks)")
    if all(getattr(c, "region", None) is None for c in conditions):
        entry = task.entry_states
        children = np.random.SeedSequence(seed).spawn(len(entry))
        out = []
        for x, child in zip(entry, children, strict=True):
            ok = run_subsystem(adapter, policy, task, [x] * n, int(child.generate_state(1)[0]),
                               deterministic=deterministic, batch=batch)
            out.append(RolloutCounts(int(ok.sum()), n, state=x))
        return tuple(out)
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    which = rng.integers(len(conditions), size=n)
    parts = [adapter.sample_states(c, int((which == k).sum()), rng) for k, c in enumerate(conditions)]
    starts: StateBatch = (np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, _dim(parts))
                                          for p in parts])
                          if any(isinstance(p, np.ndarray) for p in parts)
                          else [x for p in parts for x in p])
    ok = run_subsystem(adapter, policy, task, starts, seed, deterministic=deterministic, batch=batch)
    return (RolloutCounts(int(ok.sum()), n),)


def _dim(parts: Sequence[StateBatch]) -> int:
    return next(int(np.asarray(p).shape[1]) for p in parts if isinstance(p, np.ndarray) and np.ndim(p) == 2)


@dataclass(frozen=True)
class ComposedRollouts:
    """Outcomes of meta-policy rollouts of the composed system on an adapter.

    Attributes:
        successes: Rollouts that reached the target.
        trials: Rollouts run.
        steps: Environment steps taken, over all rollouts.
        route: The subsystems the meta-policy runs from the initial state.
        paths: The states visited by the first few rollouts (for pictures), each a list.
        outcomes: Per kept path, ``goal``, ``failure``, ``horizon``, ``no subsystem`` or ``steps``.
    """

    successes: int
    trials: int
    steps: int
    route: tuple[str, ...]
    paths: tuple[tuple[Any, ...], ...] = field(default=(), repr=False)
    outcomes: tuple[str, ...] = ()

    @property
    def rate(self) -> float:
        """successes / trials (0.0 without trials)."""
        return self.successes / self.trials if self.trials else 0.0

    def interval(self, confidence: float = 0.99) -> tuple[float, float]:
        """Two-sided Clopper-Pearson interval at ``confidence`` (each side (1 - confidence) / 2)."""
        side = 1.0 - (1.0 - confidence) / 2.0
        k, n = self.successes, self.trials
        return (lower_bound(k, n, side), upper_bound(k, n, side))


def run_composed(adapter: EnvAdapter, walk: MetaWalk, tasks: Sequence[SubsystemTask], initial: State,
                 policies: Mapping[str, Policy], n_rollouts: int, seed: int, *, deterministic: bool = True,
                 max_steps: int | None = None, batch: int = 256, keep_paths: int = 0) -> ComposedRollouts:
    """The composed system from ``initial``: the walk's subsystem runs to its exit, and so on.

    The walk (:class:`learning.core.planning.MetaWalk`) is the meta-policy node by node (HLM states, or a
    task's product states). A rollout succeeds at a goal node; it fails in a failure state, in the
    running subsystem's avoid set, at a subsystem's horizon, where the walk (or a policy) has no
    subsystem, after more subsystem runs than the walk has nodes (a cycle), or after ``max_steps``
    steps in all (None: no limit beyond the horizons).
    """
    n = _check_positive(n_rollouts, "n_rollouts")
    width = min(_check_positive(batch, "batch"), n)
    seeds = np.random.SeedSequence(seed).spawn(2)
    sim = simulator(adapter, width, int(seeds[0].generate_state(1)[0]))
    rng = np.random.default_rng(seeds[1])
    has_policy = np.array([t.name in policies for t in tasks], dtype=bool)
    meta = np.where((walk.subsystem >= 0) & has_policy[np.maximum(walk.subsystem, 0)], walk.subsystem, -1)
    horizon = np.array([t.horizon for t in tasks], dtype=np.int64)
    route = walk.route
    start_won = bool(walk.goal[walk.initial])
    successes = total = 0
    paths: list[list[Any]] = []
    outcomes: list[str] = []
    for w0 in range(0, n, width):
        m = min(width, n - w0)
        starts: StateBatch = (np.array([initial] * m, dtype=np.float64)
                              if isinstance(initial, tuple) and all(isinstance(v, float) for v in initial)
                              else [initial] * m)
        sim.reset(starts)
        states = _copy(starts)
        first = -1 if start_won else int(meta[walk.initial])
        cur = np.full(m, first, dtype=np.int64)
        node = np.full(m, walk.initial, dtype=np.int64)
        t = np.zeros(m, dtype=np.int64)
        runs = np.ones(m, dtype=np.int64)
        taken = 0
        won = np.full(m, start_won)
        why = np.array(["goal" if start_won else "no subsystem"] * m, dtype=object)
        kept = [[s] for s in as_rows(take(states, np.arange(min(keep_paths - len(paths), m))))] \
            if keep_paths > len(paths) else []
        active = np.flatnonzero(cur >= 0)
        while active.size:
            for c in np.unique(cur[active]).tolist():
                rows = active[cur[active] == c]
                name = tasks[c].name
                new = sim.step(_act(policies[name], take(states, rows), deterministic, rng), rows)
                states = put(states, rows, new)
            total += active.size
            taken += 1
            t[active] += 1
            done = np.zeros(active.size, dtype=bool)
            running = cur[active].copy()  # the subsystem each rollout ran this step
            for c in np.unique(running).tolist():
                sel = np.flatnonzero(running == c)
                rows = active[sel]
                now = take(states, rows)
                exit_condition = tasks[c].exit_condition
                assert exit_condition is not None  # subsystem_tasks sets it
                exited = adapter.contains(exit_condition, now)
                failed = adapter.is_failure(now) & ~exited
                avoid = tasks[c].avoid_condition
                if avoid is not None:
                    failed |= adapter.contains(avoid, now) & ~exited
                if exited.any():
                    ex = rows[exited]
                    node[ex] = walk.succ[node[ex]]
                    goal = walk.goal[node[ex]]
                    won[ex[goal]] = True
                    why[ex[goal]] = "goal"
                    done[sel[exited][goal]] = True
                    on = ex[~goal]
                    c2 = meta[node[on]]
                    runs[on] += 1
                    cur[on] = c2
                    t[on] = 0
                    gone = (runs[on] > walk.n_nodes) | (c2 < 0)
                    why[on[gone]] = np.where(c2[gone] < 0, "no subsystem", "cycle")
                    done[sel[exited][~goal][gone]] = True
                why[rows[failed]] = "failure"
                late = ~exited & (t[rows] >= horizon[c])
                why[rows[late & ~failed]] = "horizon"
                done[sel] |= failed | late
            if max_steps is not None and taken >= max_steps:
                why[active[~done]] = "steps"
                done[:] = True
            if kept:
                snap = as_rows(take(states, np.arange(len(kept))))
                moving = set(active.tolist())
                for i in range(len(kept)):
                    if i in moving:
                        kept[i].append(snap[i])
            active = active[~done]
        successes += int(won.sum())
        paths += kept
        outcomes += [str(why[i]) for i in range(len(kept))]
    return ComposedRollouts(successes, n, total, route, tuple(tuple(p) for p in paths), tuple(outcomes))
