"""What ICRL needs from an environment: the :class:`EnvAdapter` protocol.

ICRL (:mod:`learning.icrl.loop`) never looks inside an environment. It needs only:

- a Gymnasium environment to train a subsystem's policy on (:meth:`EnvAdapter.make_env`);
- to start an episode of it in a given state (:meth:`EnvAdapter.reset_to`) and read the state
  back after a step (:meth:`EnvAdapter.state_of`);
- which states lie in a condition of the model file (:meth:`EnvAdapter.contains`), and which
  are failures (:meth:`EnvAdapter.is_failure`: the episode ends there, as in lava);
- entry states drawn from a condition (:meth:`EnvAdapter.sample_states`: uniform over the listed
  states, or uniform over a region);
- the policy's observation of a state (:meth:`EnvAdapter.observe`), so that a policy is a
  function of the state and the estimates, the rollouts and the training all evaluate the same
  object;
- only where it is known, the explicit MDP (:meth:`EnvAdapter.explicit_mdp`), for exact values.

Two optional capabilities make an adapter faster or its training better:
:class:`BatchDynamics` (a batched simulator, so that measuring many rollouts costs little next to
training) and :class:`ShapedReward` (a subsystem reward other than 1 at the exit).

:class:`GymAdapter` builds an adapter from a few functions of a Gymnasium environment the project
does not ship (README, "Your own environment"); the built-in gridworlds
(:class:`learning.adapters.worlds.World`) and the continuous labyrinth
(:class:`learning.adapters.worlds.ContinuousWorld`) implement the protocol themselves. Membership and
sampling of a model's conditions, listed or regions, are :func:`condition_contains` and
:func:`sample_condition`; every adapter may use them.

The environment's own reward, termination and time limit do not apply: a subsystem's episode
ends at its exit condition, at a failure state or at its horizon, and rollouts keep stepping an
environment past its own time limit (Gymnasium's ``TimeLimit`` only reports truncation; an
environment that refuses to step after it needs its limit removed).

A *state batch* is a sequence of states: a list of hashable states (gridworlds, any discrete
environment) or a 2-D float array with one state per row (continuous states).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hlm.errors import ParameterError
from hlm.model import Condition, State
from verification.whitebox import ExplicitMDP

StateBatch = Sequence[Any] | np.ndarray
"""States, one per row: a list of hashable states or a (n, dim) float array."""


@runtime_checkable
class EnvAdapter(Protocol):
    """All ICRL needs from an environment (see the module docstring)."""

    @property
    def name(self) -> str:
        """A short name (``hlm-train --env``), saved with a run."""

    def make_env(self) -> Any:
        """A new Gymnasium environment whose observations are :meth:`observe`'s."""

    def reset_to(self, env: Any, state: State, seed: int | None = None) -> Any:
        """Start an episode of ``env`` (from :meth:`make_env`) at ``state``; its first observation.

        ``seed`` (if not None) seeds the environment's randomness, as ``reset(seed=...)`` does.
        """

    def state_of(self, env: Any) -> State:
        """The current state of ``env`` (from :meth:`make_env`)."""

    def contains(self, condition: Condition, states: StateBatch) -> np.ndarray:
        """(len(states),) bool: which states lie in the model file's ``condition``."""

    def is_failure(self, states: StateBatch) -> np.ndarray:
        """(len(states),) bool: which states are failures (absorbing; an episode ends there)."""

    def sample_states(self, condition: Condition, n: int, rng: np.random.Generator) -> StateBatch:
        """``n`` states drawn from ``condition``: uniform over its listed states or over its region."""

    def observe(self, states: StateBatch) -> np.ndarray:
        """The policy's observation of each state, one row per state."""

    def explicit_mdp(self) -> ExplicitMDP | None:
        """The environment's MDP, where it is known (exact values); None otherwise."""


class BatchSimulator(Protocol):
    """``n`` copies of an environment stepped together (:meth:`BatchDynamics.simulator`)."""

    def reset(self, states: StateBatch) -> None:
        """Put the n copies in ``states`` (one per copy)."""

    def step(self, actions: np.ndarray, rows: np.ndarray) -> StateBatch:
        """Step the copies ``rows`` with ``actions`` (one per row); their new states."""


@runtime_checkable
class BatchDynamics(Protocol):
    """An adapter that can step many copies at once (for fast rollouts)."""

    def simulator(self, n: int, seed: int) -> BatchSimulator:
        """``n`` copies stepped together; ``seed`` seeds their randomness."""


@runtime_checkable
class ShapedReward(Protocol):
    """An adapter with its own subsystem reward (default: 1 on reaching the exit, else 0)."""

    def subtask_reward(self, previous: State, state: State, exit_condition: Condition, success: bool,
                       failure: bool) -> float:
        """The reward of a step of a subsystem's training from ``previous`` to ``state``."""


def condition_contains(condition: Condition, states: StateBatch) -> np.ndarray:
    """Which states lie in ``condition``: its region's closed set, or its listed states.

    A listed state matches by equality; array rows are compared as tuples of Python scalars.
    """
    region = getattr(condition, "region", None)
    if region is not None:
        points = np.asarray(states, dtype=np.float64)
        if points.ndim == 1:
            points = points.reshape(1, -1) if len(states) else points.reshape(0, region.dim)
        out: np.ndarray = np.asarray(region.contains(points), dtype=bool)
        return out
    listed = condition.state_set
    if isinstance(states, np.ndarray) and states.ndim == 2:
        return np.fromiter((tuple(row) in listed for row in states.tolist()), dtype=bool,
                           count=states.shape[0])
    return np.fromiter((_hashable(x) in listed for x in states), dtype=bool, count=len(states))


def sample_condition(condition: Condition, n: int, rng: np.random.Generator,
                     low: np.ndarray | None = None, high: np.ndarray | None = None) -> StateBatch:
    """``n`` states drawn from ``condition``: uniformly over its listed states, or over its region.

    Args:
        condition: A condition of the model file.
        n: How many.
        rng: The generator (the draws are reproducible from its state).
        low: Lower bounds of the coordinates a region leaves unconstrained (drawn uniformly
            between ``low`` and ``high``); a region over every coordinate needs none.
        high: Upper bounds of those coordinates.

    Returns:
        A list of states (listed condition) or an (n, dim) float array (region).
    """
    region = getattr(condition, "region", None)
    if region is not None:
        points: np.ndarray = region.sample(n, rng, low=low, high=high)
        return points
    picks = rng.integers(len(condition.states), size=n)
    return [condition.states[i] for i in picks.tolist()]


def sample_where(condition: Condition, n: int, rng: np.random.Generator, low: np.ndarray, high: np.ndarray,
                 keep: Callable[[np.ndarray], np.ndarray], refused: str) -> np.ndarray:
    """``n`` states of ``condition`` (drawn by :func:`sample_condition` within ``low`` and ``high``)
    that ``keep`` accepts and are finite: rejection sampling in rounds of twice the shortfall,
    at most 1,000 rounds.

    Raises:
        ParameterError: Fewer than ``n`` were accepted; ``refused`` ends the message (e.g. "no
            floor outside lava in 'maze' to start from").
    """
    dim = low.size
    out = np.zeros((0, dim))
    for _ in range(1000):
        if out.shape[0] >= n:
            break
        draw = np.asarray(sample_condition(condition, max(n - out.shape[0], 1) * 2, rng, low, high),
                          dtype=np.float64).reshape(-1, dim)
        ok = np.isfinite(draw).all(axis=1) & keep(draw)
        out = np.concatenate([out, draw[ok]])
    if out.shape[0] < n:
        raise ParameterError(f"condition '{condition.name}' has (almost) {refused}")
    return out[:n]


def _hashable(state: Any) -> Any:
    if isinstance(state, list | np.ndarray):
        return tuple(np.asarray(state).tolist())
    if isinstance(state, np.generic):
        return state.item()
    return state


@dataclass(frozen=True)
class GymAdapter:
    """An :class:`EnvAdapter` from a Gymnasium environment and a few functions of it.

    Conditions are decided by :func:`condition_contains` and drawn by :func:`sample_condition`
    (``low``/``high`` bound the coordinates a region leaves free).

    Attributes:
        name: A short name.
        make: Returns a new Gymnasium environment.
        start: ``start(env, state, seed)`` starts an episode at ``state`` and returns its observation.
        read_state: ``read_state(env)`` is the current state.
        observe_states: The policy's observation of each state of a batch.
        failure: Which states are failures (default: none).
        mdp: Builds the explicit MDP (exact values), or None; called once, on the first need.
        low, high: Bounds of unconstrained region coordinates, for sampling.
    """

    name: str
    make: Callable[[], Any] = field(repr=False)
    start: Callable[[Any, State, int | None], Any] = field(repr=False)
    read_state: Callable[[Any], State] = field(repr=False)
    observe_states: Callable[[StateBatch], np.ndarray] = field(repr=False)
    failure: Callable[[StateBatch], np.ndarray] | None = field(default=None, repr=False)
    mdp: Callable[[], ExplicitMDP] | None = field(default=None, repr=False)
    low: np.ndarray | None = field(default=None, repr=False)
    high: np.ndarray | None = field(default=None, repr=False)
    _built: list[ExplicitMDP] = field(default_factory=list, init=False, repr=False, compare=False)

    def make_env(self) -> Any:
        """A new environment."""
        return self.make()

    def reset_to(self, env: Any, state: State, seed: int | None = None) -> Any:
        """Start an episode at ``state``."""
        return self.start(env, state, seed)

    def state_of(self, env: Any) -> State:
        """The current state."""
        return _hashable(self.read_state(env))  # type: ignore[no-any-return]

    def contains(self, condition: Condition, states: StateBatch) -> np.ndarray:
        """Membership in a condition (:func:`condition_contains`)."""
        return condition_contains(condition, states)

    def is_failure(self, states: StateBatch) -> np.ndarray:
        """The failure function's verdicts (all False without one)."""
        if self.failure is None:
            return np.zeros(len(states), dtype=bool)
        return np.asarray(self.failure(states), dtype=bool)

    def sample_states(self, condition: Condition, n: int, rng: np.random.Generator) -> StateBatch:
        """Draws from a condition (:func:`sample_condition`)."""
        return sample_condition(condition, n, rng, self.low, self.high)

    def observe(self, states: StateBatch) -> np.ndarray:
        """The observation function's rows."""
        return np.asarray(self.observe_states(states))

    def explicit_mdp(self) -> ExplicitMDP | None:
        """The MDP, if given (built once)."""
        if self.mdp is None:
            return None
        if not self._built:
            self._built.append(self.mdp())
        return self._built[0]


class EnvCopies:
    """A :class:`BatchSimulator` of ``n`` environments from any adapter, stepped one after another.

    Used where the adapter has no batched simulator of its own (:class:`BatchDynamics`): the
    policy is still evaluated once per step for the whole batch.
    """

    def __init__(self, adapter: EnvAdapter, n: int, seed: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ParameterError(f"the number of copies must be a positive integer, found {n!r}")
        self.adapter = adapter
        self.envs = [adapter.make_env() for _ in range(n)]
        self._seeds: list[int | None] = [int(s) for s in
                                         np.random.SeedSequence(seed).generate_state(n).tolist()]

    def reset(self, states: StateBatch) -> None:
        """Start every copy at its state (the first start of each copy seeds it)."""
        for i, (env, x) in enumerate(zip(self.envs, as_rows(states), strict=False)):
            self.adapter.reset_to(env, x, self._seeds[i])
            self._seeds[i] = None

    def step(self, actions: np.ndarray, rows: np.ndarray) -> StateBatch:
        """Step the copies ``rows``; their new states."""
        out = []
        for a, i in zip(actions, rows.tolist(), strict=True):
            env = self.envs[i]
            env.step(a)
            out.append(self.adapter.state_of(env))
        return _batch(out)


def as_rows(states: StateBatch) -> list[Any]:
    """A state batch as a list of hashable states (array rows as tuples)."""
    if isinstance(states, np.ndarray) and states.ndim == 2:
        return [tuple(r) for r in states.tolist()]
    return [_hashable(x) for x in states]


def _batch(states: Sequence[Any]) -> StateBatch:
    """A list of states as a state batch: a float array if they are equal-length float tuples."""
    if states and isinstance(states[0], tuple) and all(isinstance(v, float) for v in states[0]):
        return np.array(states, dtype=np.float64)
    return list(states)


def simulator(adapter: EnvAdapter, n: int, seed: int) -> BatchSimulator:
    """The adapter's own batched simulator, or :class:`EnvCopies` of its environment."""
    if isinstance(adapter, BatchDynamics):
        return adapter.simulator(n, seed)
    return EnvCopies(adapter, n, seed)


def take(states: StateBatch, rows: np.ndarray | Sequence[int]) -> StateBatch:
    """The states at ``rows`` of a batch (a sub-array or a list)."""
    if isinstance(states, np.ndarray):
        return states[np.asarray(rows, dtype=np.int64)]
    return [states[i] for i in rows]


def put(states: StateBatch, rows: np.ndarray, values: StateBatch) -> StateBatch:
    """``states`` with ``rows`` replaced by ``values`` (in place for arrays and lists)."""
    if isinstance(states, np.ndarray):
        states[rows] = np.asarray(values)
        return states
    assert isinstance(states, list)
    for i, v in zip(rows.tolist(), list(values), strict=True):
        states[i] = v
    return states
