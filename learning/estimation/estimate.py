"""A subsystem policy's success: rollout counts per entry state, and exact values where the MDP is known.

Theorem 1 of Neary et al. (ICAPS 2022) needs each subsystem's success
probability from *every* entry state, so estimates are kept per entry state:
:func:`rollout_counts` runs ``n_rollouts`` episodes from each entry state,
limited to the subsystem's horizon, and returns one
:class:`hlm.model.RolloutCounts` per state, ready for
:func:`verification.certify.certify` (or a model file's ``rollouts`` list).
:func:`exact_values` computes the same probabilities exactly on an explicit
MDP (:func:`verification.whitebox.exact_subsystem_value`).

Policies are functions of the environment *state* (:class:`StatePolicy`), not
of the observation, so the exact values and the rollouts evaluate the same
object. Each policy comes in two versions that must not be mixed up: the
*deterministic* one (:meth:`StatePolicy.actions`, a mode of the action
distribution; what Stable-Baselines3's ``predict(deterministic=True)``
returns) and the *stochastic* one (actions sampled from
:meth:`StatePolicy.action_probs`). The ``deterministic`` flag selects the same
version in both functions, so sampled rollouts of the stochastic policy
estimate its exact value computed with the action probabilities.

Rollouts on a gridworld (``layout=``, e.g. ``learning.envs.labyrinth.LAYOUT``)
run on its transition table with the dynamics of its environments, all
rollouts of an entry state advancing together; the policy is evaluated once
at every state before the first step. Any other environment runs through
:class:`learning.estimation.subtask.SubtaskEnv` (``env_factory=``), ``batch`` copies in
lockstep; environments with conditions of any kind (regions) through
:mod:`learning.estimation.rollouts`. Nothing defaults to a particular environment.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hlm.errors import ParameterError
from hlm.model import RolloutCounts, State
from learning.core.tasks import SubsystemTask
from learning.envs.gridworld import N_ACTIONS, SLIP_PROB, GridLayout, executed_action_probs
from verification.whitebox import ExplicitMDP, WhiteBoxValue, exact_subsystem_value

EnvFactory = Callable[[], Any]
"""A function that returns a new (unwrapped or wrapped) Gymnasium environment."""


@runtime_checkable
class StatePolicy(Protocol):
    """A policy over environment states with finitely many actions 0 .. n_actions - 1.

    ``actions`` is the deterministic policy and must choose, in every state,
    an action of maximal probability under ``action_probs`` (the stochastic
    policy).
    """

    @property
    def n_actions(self) -> int:
        """Number of actions."""

    def action_probs(self, states: Sequence[State]) -> np.ndarray:
        """(len(states), n_actions) float64 action probabilities; each row sums to 1."""

    def actions(self, states: Sequence[State]) -> np.ndarray:
        """(len(states),) int64 actions of the deterministic policy."""


@dataclass(frozen=True)
class TabularPolicy:
    """A policy given by its action distribution at each of finitely many states.

    Attributes:
        states: The states, in row order.
        probs: (len(states), n_actions) action probabilities (rows sum to 1).
        modes: (len(states),) the deterministic policy's actions; by default
            the first action of maximal probability.
    """

    states: tuple[State, ...]
    probs: np.ndarray
    modes: np.ndarray | None = None
    index: Mapping[State, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        probs = np.array(self.probs, dtype=np.float64)
        problems = []
        if probs.ndim != 2 or probs.shape[0] != len(self.states) or probs.shape[1] < 1:
            raise ParameterError(f"probs must have shape ({len(self.states)}, n_actions), "
                                 f"found {probs.shape}")
        if not np.all(np.isfinite(probs)) or np.any(probs < 0):
            problems.append("probabilities must be finite and >= 0")
        elif np.any(np.abs(probs.sum(axis=1) - 1.0) > 1e-6):
            problems.append("each row of probs must sum to 1 (within 1e-6)")
        else:
            probs /= probs.sum(axis=1, keepdims=True)
        modes = probs.argmax(axis=1) if self.modes is None else np.array(self.modes, dtype=np.int64)
        if modes.shape != (len(self.states),):
            problems.append(f"modes must have shape ({len(self.states)},), found {modes.shape}")
        elif not problems and np.any(probs[np.arange(len(modes)), modes] < probs.max(axis=1) - 1e-12):
            problems.append("modes must choose actions of maximal probability")
        index = {x: i for i, x in enumerate(self.states)}
        if len(index) != len(self.states):
            problems.append("states must not repeat")
        if problems:
            raise ParameterError("invalid tabular policy: " + "; ".join(problems))
        probs.setflags(write=False)
        modes.setflags(write=False)
        object.__setattr__(self, "probs", probs)
        object.__setattr__(self, "modes", modes)
        object.__setattr__(self, "index", index)

    @classmethod
    def from_actions(cls, actions: Mapping[State, int], n_actions: int) -> TabularPolicy:
        """The deterministic policy ``{state: action}``.

        E.g. :func:`learning.envs.labyrinth.shortest_path_policy`.
        """
        states = tuple(actions)
        chosen = np.array([int(actions[x]) for x in states], dtype=np.int64)
        if np.any((chosen < 0) | (chosen >= n_actions)):
            raise ParameterError(f"actions must be in 0 .. {n_actions - 1}")
        probs = np.zeros((len(states), n_actions))
        probs[np.arange(len(states)), chosen] = 1.0
        return cls(states, probs, chosen)

    @classmethod
    def uniform(cls, states: Iterable[State], n_actions: int) -> TabularPolicy:
        """The uniformly random policy (deterministic version: action 0)."""
        states = tuple(states)
        return cls(states, np.full((len(states), n_actions), 1.0 / n_actions))

    @classmethod
    def of(cls, policy: StatePolicy, states: Iterable[State]) -> TabularPolicy:
        """``policy`` tabulated at ``states`` (one batched call of each method): a frozen copy."""
        states = tuple(states)
        return cls(states, policy.action_probs(states), policy.actions(states))

    @property
    def n_actions(self) -> int:
        """Number of actions."""
        return int(self.probs.shape[1])

    def _rows(self, states: Sequence[State]) -> np.ndarray:
        try:
            return np.array([self.index[x] for x in states], dtype=np.int64)
        except KeyError as exc:
            raise ParameterError(f"the tabular policy has no entry for state {exc.args[0]!r}") from None

    def action_probs(self, states: Sequence[State]) -> np.ndarray:
        """The rows of ``states``."""
        out: np.ndarray = self.probs[self._rows(states)]
        return out

    def action(self, state: State) -> int:
        """The deterministic action at one state."""
        return int(self.actions([state])[0])

    def sample_actions(self, states: Sequence[State], rng: np.random.Generator) -> np.ndarray:
        """Actions drawn from the rows of ``states`` with ``rng`` (:func:`sample_discrete`)."""
        return sample_discrete(self.action_probs(states), rng)

    def actions(self, states: Sequence[State]) -> np.ndarray:
        """The deterministic actions at ``states``."""
        assert self.modes is not None  # set in __post_init__
        out: np.ndarray = self.modes[self._rows(states)]
        return out


def sample_discrete(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row of ``probs``: the inverse CDF of one uniform draw of ``rng`` each.

    The minimum guards rows whose cumulative sum ends a rounding error below 1.
    """
    cum = np.cumsum(probs, axis=1)
    u = np.asarray(rng.random(cum.shape[0]))[:, None]
    out: np.ndarray = np.minimum((u >= cum).sum(axis=1), cum.shape[1] - 1).astype(np.int64)
    return out


def _entry_exit(subsystem: SubsystemTask, horizon: int | None
                ) -> tuple[tuple[State, ...], tuple[State, ...], tuple[State, ...], int]:
    """The subsystem's entry, exit and avoid states and horizon, validated (every problem together)."""
    entry = tuple(dict.fromkeys(_as_state(x) for x in subsystem.entry_states))
    exits = tuple(dict.fromkeys(_as_state(x) for x in subsystem.exit_states))
    avoid = tuple(dict.fromkeys(_as_state(x) for x in subsystem.avoid_states))
    h = subsystem.horizon if horizon is None else horizon
    problems = []
    if not entry:
        problems.append("no entry states")
    if not exits:
        problems.append("no exit states")
    if isinstance(h, bool) or not isinstance(h, int | np.integer) or h < 1:
        problems.append(f"horizon must be a positive integer, found {h!r}")
    overlap = set(entry) & set(exits)
    if overlap:
        shown = ", ".join(map(repr, sorted(overlap, key=repr)))
        problems.append(f"entry states that are exit states: {shown}")
    for what, states in (("entry", entry), ("exit", exits)):
        inside = set(states) & set(avoid)
        if inside:
            shown = ", ".join(map(repr, sorted(inside, key=repr)))
            problems.append(f"{what} states that are avoid states: {shown}")
    if subsystem.avoid_region and subsystem.avoid_condition is not None:
        problems.append(f"the avoid condition '{subsystem.avoid_condition.name}' is a region; these take "
                        "listed avoid states (regions: learning.estimation.rollouts)")
    if problems:
        raise ParameterError("invalid subsystem:\n  " + "\n  ".join(problems))
    return entry, exits, avoid, int(h)


def _as_state(state: Any) -> State:
    if isinstance(state, list | np.ndarray):
        return tuple(np.asarray(state).tolist())
    out: State = state
    return out


def _check_count(n: int, what: str) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ParameterError(f"{what} must be an integer >= 0, found {n!r}")
    return int(n)


def rollout_counts(policy: StatePolicy, subsystem: SubsystemTask, n_rollouts: int, seed: int, *,
                   deterministic: bool = True, horizon: int | None = None, layout: GridLayout | None = None,
                   env_factory: EnvFactory | None = None, slip_prob: float | None = None,
                   batch: int = 64) -> tuple[RolloutCounts, ...]:
    """Run ``n_rollouts`` episodes of ``policy`` from each entry state; count those reaching the exit.

    An episode succeeds when it enters an exit state within the horizon and
    fails in a failure state (lava), in an avoid state (the subsystem's
    ``avoid_states``: it ends there), at the horizon, or never.

    Args:
        policy: The subsystem's policy.
        subsystem: Entry states, exit states and horizon.
        n_rollouts: Episodes per entry state.
        seed: Seeds everything; the i-th entry state's episodes draw from the
            i-th child of ``numpy.random.SeedSequence(seed)``, so its counts do
            not depend on the other entry states.
        deterministic: Run :meth:`StatePolicy.actions` (True) or sample
            actions from :meth:`StatePolicy.action_probs` (False).
        horizon: Steps per episode; default the subsystem's horizon.
        layout: A gridworld (e.g. ``learning.envs.labyrinth.LAYOUT``): the
            rollouts run on its transition table (the policy is then
            evaluated at every walkable state outside lava).
        env_factory: Instead of ``layout``: a function returning a new
            environment whose unwrapped environment is a
            :class:`learning.estimation.subtask.StatefulEnv`.
        slip_prob: The gridworld's slip probability (default
            :data:`learning.envs.gridworld.SLIP_PROB`); only with ``layout``.
        batch: Environments stepped in lockstep (only with ``env_factory``).

    Returns:
        One :class:`~hlm.model.RolloutCounts` per entry state, in the
        subsystem's order, with ``state`` set.

    Raises:
        ParameterError: A malformed subsystem, states the environment does
            not have, or negative counts.

    Complexity: O(horizon x n_rollouts) per entry state, vectorised on the
    table (2-3 ms for 300 rollouts of up to 100 steps, a PPO policy's
    evaluation at every state included); through ``env_factory`` about
    0.3 s (table environment) or 0.65 s (MiniGrid) for 300 rollouts.
    """
    entry, exits, avoid, h = _entry_exit(subsystem, horizon)
    n = _check_count(n_rollouts, "n_rollouts")
    seed = _check_count(seed, "seed")
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(entry))]
    if (layout is None) == (env_factory is None):
        raise ParameterError("rollout_counts needs an environment: a gridworld layout= or an env_factory=")
    if layout is not None:
        successes = _table_rollouts(layout, policy, entry, exits, avoid, h, n, rngs, deterministic, slip_prob)
    else:
        if slip_prob is not None:
            raise ParameterError("slip_prob applies only to a gridworld's table (layout=, not env_factory=)")
        factory = env_factory
        assert factory is not None  # exactly one of layout and env_factory
        successes = [_env_rollouts(policy, factory, x, exits, avoid, h, n, rng, deterministic, batch)
                     for x, rng in zip(entry, rngs, strict=True)]
    return tuple(RolloutCounts(successes=k, trials=n, state=x) for x, k in zip(entry, successes, strict=True))


def _table_rollouts(layout: GridLayout, policy: StatePolicy, entry: tuple[State, ...],
                    exits: tuple[State, ...], avoid: tuple[State, ...], horizon: int, n: int,
                    rngs: list[np.random.Generator], deterministic: bool, slip_prob: float | None
                    ) -> list[int]:
    slip = SLIP_PROB if slip_prob is None else float(slip_prob)
    executed_action_probs(slip)  # validates slip
    table = layout.table
    N_STATES = layout.n_states
    state_index = layout.state_index
    entry_idx = [state_index(layout.check_state(x, "entry state")) for x in entry]
    exit_mask = np.zeros(N_STATES, dtype=bool)
    exit_mask[[state_index(layout.check_state(x, "exit state")) for x in exits]] = True
    avoid_mask = np.zeros(N_STATES, dtype=bool)
    avoid_mask[[state_index(layout.check_state(x, "avoid state")) for x in avoid]] = True
    if policy.n_actions != N_ACTIONS:
        raise ParameterError(f"the gridworld has {N_ACTIONS} actions; the policy has {policy.n_actions}")
    live = np.flatnonzero(table.walkable & ~table.failure)
    states = [layout.index_state(s) for s in live.tolist()]
    if deterministic:
        act = np.zeros(N_STATES, dtype=np.int64)
        act[live] = policy.actions(states)
    else:
        cum = np.zeros((N_STATES, N_ACTIONS))
        cum[live] = np.cumsum(policy.action_probs(states), axis=1)
    stop = exit_mask | avoid_mask | table.failure
    out = []
    for s0, rng in zip(entry_idx, rngs, strict=True):
        pos = np.full(n, s0, dtype=np.int64)
        active = np.arange(n)
        for _ in range(horizon):
            if active.size == 0:
                break
            s = pos[active]
            if deterministic:
                a = act[s]
            else:  # inverse CDF; the min guards rows whose cumulative sum ends a rounding error below 1
                a = np.minimum((rng.random(s.size)[:, None] >= cum[s]).sum(axis=1), N_ACTIONS - 1)
            u = rng.random(s.size)
            slipped = u < slip
            a = np.where(slipped, np.minimum((u * (N_ACTIONS / slip if slip > 0 else 0)).astype(np.int64),
                                             N_ACTIONS - 1), a)
            nxt = table.next_state[s, a]
            pos[active] = nxt
            active = active[~stop[nxt]]
        out.append(int(exit_mask[pos].sum()))
    return out


def _env_rollouts(policy: StatePolicy, env_factory: EnvFactory, start: State, exits: tuple[State, ...],
                  avoid: tuple[State, ...], horizon: int, n: int, rng: np.random.Generator,
                  deterministic: bool, batch: int) -> int:
    from learning.estimation.subtask import SubtaskEnv

    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ParameterError(f"batch must be a positive integer, found {batch!r}")
    width = min(batch, n)
    envs = [SubtaskEnv(env_factory(), [start], exits, horizon, avoid_states=avoid) for _ in range(width)]
    seeds = rng.integers(2**31, size=width).tolist()
    first = [True] * width
    successes = 0
    remaining = n
    while remaining:
        wave = envs[:min(width, remaining)]
        remaining -= len(wave)
        states = []
        for i, env in enumerate(wave):
            env.reset(seed=int(seeds[i]) if first[i] else None)
            first[i] = False
            states.append(env.unwrapped.get_state())  # type: ignore[attr-defined]
        active = list(range(len(wave)))
        while active:
            here = [states[i] for i in active]
            if deterministic:
                actions = policy.actions(here)
            else:
                cum = np.cumsum(policy.action_probs(here), axis=1)
                draws = (rng.random(len(here))[:, None] >= cum).sum(axis=1)
                actions = np.minimum(draws, policy.n_actions - 1)
            still = []
            for i, a in zip(active, actions.tolist(), strict=True):
                _, _, terminated, truncated, info = wave[i].step(int(a))
                states[i] = info["state"]
                if info["is_success"]:
                    successes += 1
                if not (terminated or truncated):
                    still.append(i)
            active = still
    return successes


def exact_values(policy: StatePolicy, subsystem: SubsystemTask, mdp: ExplicitMDP, *,
                 deterministic: bool = True, horizon: int | None = None) -> WhiteBoxValue:
    """The exact probability of reaching the exit within the horizon, from every entry state
    (avoid states absorb as failures: an episode that enters one never reaches the exit).

    The policy is evaluated once, batched, at every state of ``mdp`` that has
    actions; the MDP's actions must be 0 .. n_actions - 1.

    Args:
        policy: The subsystem's policy.
        subsystem: Entry states, exit states and horizon.
        mdp: The environment's MDP (e.g. :func:`learning.envs.labyrinth.labyrinth_mdp`).
        deterministic: Evaluate :meth:`StatePolicy.actions` (True) or the
            stochastic policy :meth:`StatePolicy.action_probs` (False).
        horizon: Steps; default the subsystem's horizon.

    Returns:
        :class:`~verification.whitebox.WhiteBoxValue`: ``entry_values`` per
        entry state and ``value``, their minimum (Theorem 1's p_c).

    Complexity: O(horizon x nnz(P_pi)); a few milliseconds on the labyrinth.
    """
    entry, exits, avoid, h = _entry_exit(subsystem, horizon)
    model = mdp
    states = [x for x, acts in zip(model.states, model.actions, strict=True) if acts]
    table: dict[State, Any]
    if deterministic:
        table = dict(zip(states, policy.actions(states).tolist(), strict=True))
    else:
        probs = np.asarray(policy.action_probs(states), dtype=np.float64)
        probs = probs / probs.sum(axis=1, keepdims=True)
        table = {x: {a: p for a, p in enumerate(row) if p > 0}
                 for x, row in zip(states, probs.tolist(), strict=True)}
    return exact_subsystem_value(model, table, entry, exits, h, avoid)
