"""Exact success probabilities of a fixed low-level policy in a known MDP (no rollouts).

Where a subsystem's environment is a known finite MDP, its policy's success
probability is computable exactly for every entry state: fix the policy pi,
form the induced Markov chain P_pi(s, s') = sum_a pi(a|s) P(s, a, s'), make
the exit states and the failure states absorbing, and then

    v_0 = 1[exit],   v_t = P_pi v_{t-1},   v_T(s) = P_s(F<=T exit)

(the standard backward recursion for step-bounded reachability; Baier and
Katoen 2008, Sec. 10.1.1). T sparse matrix-vector products: O(T nnz(P_pi)).
The subsystem's value in the sense of Theorem 1 (Neary et al., ICAPS 2022)
is the minimum of v_T over its entry states; it is exact, so a certificate
(:func:`verification.certify.certify`, argument ``exact``) spends no
confidence on it.

:func:`check_reach_within_storm` computes the same values with Storm
(``P=? [F<=T "exit"]`` on a DTMC built with ``SparseMatrixBuilder``), and
:func:`simulate_rollouts` runs the policy, for comparison with rollout
estimates.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import scipy.sparse as sp

from hlm.errors import BackendError, ParameterError
from hlm.model import RolloutCounts, State
from verification.mdp import SparseMDP
from verification.storm import import_stormpy

Action = Hashable
Transitions = Mapping[State, Mapping[Action, Mapping[State, float]]]
Policy = Mapping[State, Action] | Mapping[State, Mapping[Action, float]]
PROB_TOL = 1e-9


def _problems(kind: str, problems: list[str]) -> None:
    if problems:
        shown = problems[:10] + ([f"... and {len(problems) - 10} more"] if len(problems) > 10 else [])
        raise ParameterError(f"invalid {kind}:\n  " + "\n  ".join(shown))


@dataclass(frozen=True)
class ExplicitMDP:
    """A finite MDP with named states and actions and absorbing failure states.

    Attributes:
        states: The states, in index order.
        actions: Per state, its actions in row order (empty: absorbing).
        mdp: Transition probabilities, one row per (state, action).
        failure: Indices of the absorbing failure states.
        index: The index of every state.
    """

    states: tuple[State, ...]
    actions: tuple[tuple[Action, ...], ...]
    mdp: SparseMDP
    failure: frozenset[int]
    index: Mapping[State, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "index", {x: i for i, x in enumerate(self.states)})

    @property
    def n_states(self) -> int:
        """Number of states."""
        return len(self.states)

    def indices(self, states: Iterable[State], what: str) -> np.ndarray:
        """Indices of ``states``; ParameterError naming the unknown ones."""
        out, unknown = [], []
        for x in states:
            if x in self.index:
                out.append(self.index[x])
            else:
                unknown.append(x)
        if unknown:
            raise ParameterError(f"{what}: unknown state(s) {', '.join(map(repr, unknown[:5]))}")
        return np.array(out, dtype=np.int64)


def explicit_mdp(transitions: Transitions, failure: Iterable[State] = ()) -> ExplicitMDP:
    """Build an :class:`ExplicitMDP` from ``{state: {action: {next_state: probability}}}``.

    States are the keys, every successor and every failure state, in order
    of first appearance. A state without actions is absorbing; failure
    states must have none.

    Raises:
        ParameterError: Every problem found, together: negative or non-finite
            probabilities, distributions that do not sum to 1 (within 1e-9),
            failure states with actions.
    """
    fail = tuple(dict.fromkeys(failure))
    order: dict[State, None] = {}
    for x, acts in transitions.items():
        order.setdefault(x)
        for dist in acts.values():
            for y in dist:
                order.setdefault(y)
    for x in fail:
        order.setdefault(x)
    states = tuple(order)
    index = {x: i for i, x in enumerate(states)}
    problems: list[str] = []
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    actions: list[tuple[Action, ...]] = []
    row_group = [0]
    fail_set = set(fail)
    for x in states:
        acts = transitions.get(x, {})
        if x in fail_set and acts:
            problems.append(f"failure state {x!r} has actions; failure states absorb")
            acts = {}
        for a, dist in acts.items():
            probs = np.array([float(p) for p in dist.values()], dtype=np.float64)
            if probs.size == 0 or not np.all(np.isfinite(probs)) or np.any(probs < 0):
                problems.append(f"state {x!r}, action {a!r}: probabilities must be finite and >= 0, "
                                f"found {list(dist.values())}")
            elif abs(float(probs.sum()) - 1.0) > PROB_TOL:
                problems.append(f"state {x!r}, action {a!r}: probabilities sum to {probs.sum():.12g}, "
                                "expected 1")
        actions.append(tuple(acts))
        row_group.append(row_group[-1] + len(acts))
        for j, dist in enumerate(acts.values()):
            row = row_group[-2] + j
            for y, p in dist.items():
                if float(p) > 0:
                    rows.append(row)
                    cols.append(index[y])
                    vals.append(float(p))
    _problems("MDP", problems)
    n = len(states)
    matrix = sp.csr_matrix((vals, (rows, cols)), shape=(row_group[-1], n))
    return ExplicitMDP(states=states, actions=tuple(actions),
                       mdp=SparseMDP(matrix=matrix, row_group=np.array(row_group, dtype=np.int64)),
                       failure=frozenset(index[x] for x in fail))


def _row_weights(model: ExplicitMDP, policy: Policy, absorbing: np.ndarray) -> np.ndarray:
    """pi(a|s) for every row of the MDP; rows of absorbing states get weight 0."""
    weights = np.zeros(int(model.mdp.row_group[-1]))
    problems: list[str] = []
    for x in policy:
        if x not in model.index:
            problems.append(f"the policy names unknown state {x!r}")
    for s, x in enumerate(model.states):
        acts = model.actions[s]
        if absorbing[s] or not acts:
            continue
        if x not in policy:
            problems.append(f"no action for state {x!r}")
            continue
        choice = policy[x]
        dist = (cast(Mapping[Action, float], choice) if isinstance(choice, Mapping)
                else {choice: 1.0})
        base = int(model.mdp.row_group[s])
        total = 0.0
        for a, p in dist.items():
            if a not in acts:
                problems.append(f"state {x!r}: unknown action {a!r} (actions: {list(acts)})")
                continue
            if not (np.isfinite(p) and p >= 0):
                problems.append(f"state {x!r}: action probability must be >= 0, found {p}")
                continue
            weights[base + acts.index(a)] += float(p)
            total += float(p)
        if dist and abs(total - 1.0) > PROB_TOL and not any(a not in acts for a in dist):
            problems.append(f"state {x!r}: action probabilities sum to {total:.12g}, expected 1")
    _problems("policy", problems)
    return weights


def policy_chain(model: ExplicitMDP, policy: Policy, exit_states: Iterable[State] = ()
                 ) -> tuple[sp.csr_matrix, np.ndarray]:
    """The Markov chain P_pi induced by ``policy``, with exit and failure states absorbing.

    States without actions are absorbing too. The policy must give every
    other state an action (a deterministic action or a distribution).

    Returns:
        (P_pi as a CSR matrix, boolean mask of the exit states).

    Raises:
        ParameterError: Unknown states or actions, missing or malformed
            policy entries (all of them, together).
    """
    n = model.n_states
    exit_mask = np.zeros(n, dtype=bool)
    exit_mask[model.indices(exit_states, "exit set")] = True
    absorbing = exit_mask.copy()
    absorbing[list(model.failure)] = True
    absorbing |= np.diff(model.mdp.row_group) == 0
    w = _row_weights(model, policy, absorbing)
    scaled = sp.diags(w) @ model.mdp.matrix
    coo = scaled.tocoo()
    rows = model.mdp.row_state[coo.row]
    loops = np.flatnonzero(absorbing)
    chain = sp.csr_matrix(
        (np.concatenate([coo.data, np.ones(loops.size)]),
         (np.concatenate([rows, loops]), np.concatenate([coo.col, loops]))), shape=(n, n))
    chain.eliminate_zeros()
    return chain, exit_mask


def reach_within(model: ExplicitMDP, policy: Policy, exit_states: Iterable[State], horizon: int
                 ) -> np.ndarray:
    """P_s(F<=horizon exit) under ``policy`` for every state s (backward recursion).

    Complexity: O(horizon x nnz(P_pi)).
    """
    if int(horizon) != horizon or horizon < 0:
        raise ParameterError(f"horizon must be an integer >= 0, found {horizon}")
    chain, exit_mask = policy_chain(model, policy, exit_states)
    v = exit_mask.astype(np.float64)
    for _ in range(int(horizon)):
        v = chain @ v
    out: np.ndarray = v
    return out


@dataclass(frozen=True)
class WhiteBoxValue:
    """A subsystem's exact success probability under a fixed policy.

    Attributes:
        value: min over the entry states of P(reach the exit within the horizon).
        worst_state: The entry state attaining it.
        entry_values: (state, value) for every entry state.
        horizon: The horizon used.
        values: P(reach the exit within the horizon) from every state.
    """

    value: float
    worst_state: State
    entry_values: tuple[tuple[State, float], ...]
    horizon: int
    values: np.ndarray = field(repr=False, compare=False)


def exact_subsystem_value(model: ExplicitMDP, policy: Policy, entry_states: Iterable[State],
                          exit_states: Iterable[State], horizon: int) -> WhiteBoxValue:
    """The subsystem's value for Theorem 1: the minimum over its entry states.

    Raises:
        ParameterError: No entry states, unknown states, or a bad policy.
    """
    entry = tuple(dict.fromkeys(entry_states))
    if not entry:
        raise ParameterError("the subsystem needs at least one entry state")
    idx = model.indices(entry, "entry set")
    values = reach_within(model, policy, exit_states, horizon)
    per = tuple((x, float(values[i])) for x, i in zip(entry, idx.tolist(), strict=True))
    worst = min(per, key=lambda t: t[1])
    values.setflags(write=False)
    return WhiteBoxValue(value=worst[1], worst_state=worst[0], entry_values=per,
                         horizon=int(horizon), values=values)


def check_reach_within_storm(model: ExplicitMDP, policy: Policy, exit_states: Iterable[State],
                             horizon: int) -> np.ndarray:
    """Storm's ``P=? [F<=horizon "exit"]`` on the induced DTMC, for every state.

    Raises:
        BackendError: Storm fails.
        MissingDependencyError: stormpy is not installed.
    """
    stormpy = import_stormpy()
    chain, exit_mask = policy_chain(model, policy, exit_states)
    chain.sort_indices()
    n = model.n_states
    builder = stormpy.datastructures.SparseMatrixBuilder[float](n, n, chain.nnz, False, False, 0)
    for s in range(n):
        for k in range(int(chain.indptr[s]), int(chain.indptr[s + 1])):
            builder.add_next_value(s, int(chain.indices[k]), float(chain.data[k]))
    labeling = stormpy.models.StateLabeling(n)
    labeling.add_label("exit")
    labeling.set_states("exit", stormpy.datastructures.BitVector(n, np.flatnonzero(exit_mask).tolist()))
    components = stormpy.models.SparseModelComponents[float](
        transition_matrix=builder.build(n, n, n), state_labeling=labeling)
    dtmc = stormpy.models.SparseDtmc[float](components)
    prop = stormpy.parse_properties(f'P=? [ F<={int(horizon)} "exit" ]')[0]
    try:
        result = stormpy.model_checking(dtmc, prop)
    except Exception as exc:  # stormpy raises its own C++-derived exceptions
        raise BackendError(f"Storm could not check the policy's chain: {exc}") from None
    return np.array(result.get_value_vector(), dtype=np.float64)


def simulate_rollouts(model: ExplicitMDP, policy: Policy, start: State, exit_states: Iterable[State],
                      horizon: int, n_rollouts: int, rng: np.random.Generator) -> RolloutCounts:
    """Run ``n_rollouts`` rollouts of ``policy`` from ``start`` for at most ``horizon`` steps.

    A rollout succeeds when it reaches an exit state within the horizon. All
    rollouts advance together (inverse-CDF sampling on the chain's rows).

    Returns:
        The counts, with ``state=start``.
    """
    if n_rollouts < 0:
        raise ParameterError(f"n_rollouts must be >= 0, found {n_rollouts}")
    chain, exit_mask = policy_chain(model, policy, exit_states)
    chain.sort_indices()
    s0 = int(model.indices([start], "start state")[0])
    row_of = np.repeat(np.arange(model.n_states), np.diff(chain.indptr))
    cum = np.cumsum(chain.data)
    before = np.concatenate([[0.0], cum])[chain.indptr[:-1]]
    local = cum - before[row_of]  # cumulative probability within each row, in (0, 1]
    key = row_of + local
    pos = np.full(n_rollouts, s0, dtype=np.int64)
    for _ in range(int(horizon)):
        moving = ~exit_mask[pos]
        if not moving.any():
            break
        u = rng.random(int(moving.sum()))
        at = pos[moving]
        j = np.searchsorted(key, at + u, side="right")
        j = np.clip(j, chain.indptr[at], chain.indptr[at + 1] - 1)
        pos[moving] = chain.indices[j]
    return RolloutCounts(successes=int(exit_mask[pos].sum()), trials=n_rollouts, state=start)
