"""Exact success probabilities of a fixed low-level policy in a known MDP (no rollouts).

Where a subsystem's environment is a known finite MDP, its policy's success
probability is computable exactly for every entry state: fix the policy pi,
form the induced Markov chain P_pi(s, s') = sum_a pi(a|s) P(s, a, s'), make
the exit states, the failure states and the subsystem's avoid states (its
model file's ``avoid:`` set, a failure of this subsystem only) absorbing, and then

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

:func:`optimal_reach_within` is the same recursion with a maximum over the
actions in place of the policy's average (Puterman 1994, Sec. 4.5): the best
any policy does within the horizon, attained by a deterministic Markov
policy, so an upper bound on every learned policy's value;
:func:`optimal_subsystem_value` takes its minimum over the entry states.

:func:`mdp_sha256` is a fingerprint of an MDP's transitions: two MDPs with the
same states, actions, successors, probabilities (bit for bit) and failure
states have the same one, whatever order they were built in.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, cast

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


def _masks(model: ExplicitMDP, exit_states: Iterable[State], avoid_states: Iterable[State]
           ) -> tuple[np.ndarray, np.ndarray]:
    """Boolean masks of the exit states and of the avoid states.

    Raises:
        ParameterError: Unknown states, or a state in both sets (it would be a success and a
            failure at once).
    """
    n = model.n_states
    exit_mask = np.zeros(n, dtype=bool)
    exit_mask[model.indices(exit_states, "exit set")] = True
    avoid_mask = np.zeros(n, dtype=bool)
    avoid_mask[model.indices(avoid_states, "avoid set")] = True
    both = np.flatnonzero(exit_mask & avoid_mask)
    if both.size:
        shown = ", ".join(repr(model.states[i]) for i in both[:5].tolist())
        raise ParameterError(f"the avoid set and the exit set share state(s) {shown}; they must be disjoint")
    return exit_mask, avoid_mask


def policy_chain(model: ExplicitMDP, policy: Policy, exit_states: Iterable[State] = (),
                 avoid_states: Iterable[State] = ()) -> tuple[sp.csr_matrix, np.ndarray]:
    """The Markov chain P_pi induced by ``policy``, with exit, failure and avoid states absorbing.

    States without actions are absorbing too. The policy must give every
    other state an action (a deterministic action or a distribution).

    Returns:
        (P_pi as a CSR matrix, boolean mask of the exit states).

    Raises:
        ParameterError: Unknown states or actions, missing or malformed
            policy entries (all of them, together); a state both an exit and an avoid state.
    """
    n = model.n_states
    exit_mask, avoid_mask = _masks(model, exit_states, avoid_states)
    absorbing = exit_mask | avoid_mask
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


def reach_within(model: ExplicitMDP, policy: Policy, exit_states: Iterable[State], horizon: int,
                 avoid_states: Iterable[State] = ()) -> np.ndarray:
    """P_s(not avoid U<=horizon exit) under ``policy`` for every state s (backward recursion).

    Without avoid states this is P_s(F<=horizon exit); an avoid state absorbs with value 0.

    Complexity: O(horizon x nnz(P_pi)).
    """
    if int(horizon) != horizon or horizon < 0:
        raise ParameterError(f"horizon must be an integer >= 0, found {horizon}")
    chain, exit_mask = policy_chain(model, policy, exit_states, avoid_states)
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
                          exit_states: Iterable[State], horizon: int,
                          avoid_states: Iterable[State] = ()) -> WhiteBoxValue:
    """The subsystem's value for Theorem 1: the minimum over its entry states (an episode that
    enters an avoid state fails there).

    Raises:
        ParameterError: No entry states, unknown states, an entry state in the avoid set, an
            exit state in the avoid set, or a bad policy.
    """
    avoid = tuple(avoid_states)
    entry = _entry(model, entry_states, avoid)
    return _least_over(model, entry, reach_within(model, policy, exit_states, horizon, avoid), horizon)


def _entry(model: ExplicitMDP, entry_states: Iterable[State], avoid_states: tuple[State, ...] = ()
           ) -> tuple[State, ...]:
    """The entry states without repeats, all states of ``model``, none an avoid state.

    Raises:
        ParameterError: None, unknown states, or entry states in the avoid set (an episode
            would fail before its first step).
    """
    entry = tuple(dict.fromkeys(entry_states))
    if not entry:
        raise ParameterError("the subsystem needs at least one entry state")
    model.indices(entry, "entry set")
    avoid = set(avoid_states)
    inside = [x for x in entry if x in avoid]
    if inside:
        raise ParameterError(f"entry state(s) {', '.join(map(repr, inside[:5]))} lie in the avoid set; "
                             "an episode would fail before its first step")
    return entry


def _least_over(model: ExplicitMDP, entry: tuple[State, ...], values: np.ndarray, horizon: int
                ) -> WhiteBoxValue:
    """Per-state values summarised for Theorem 1: each entry state's value and their minimum."""
    idx = model.indices(entry, "entry set")
    per = tuple((x, float(values[i])) for x, i in zip(entry, idx.tolist(), strict=True))
    worst = min(per, key=lambda t: t[1])
    values.setflags(write=False)
    return WhiteBoxValue(value=worst[1], worst_state=worst[0], entry_values=per,
                         horizon=int(horizon), values=values)


def optimal_reach_within(model: ExplicitMDP, exit_states: Iterable[State], horizon: int,
                         avoid_states: Iterable[State] = ()) -> np.ndarray:
    """max over policies of P_s(not avoid U<=horizon exit), for every state s (finite-horizon
    Bellman recursion; P_s(F<=horizon exit) without avoid states).

    V_0 = 1[exit], and V_t(s) = max_a sum_s' P(s, a, s') V_{t-1}(s') at every state with actions
    that is neither an exit, a failure nor an avoid state; exit states keep 1, failure states,
    avoid states and states without actions 0. Deterministic Markov (time-dependent) policies
    attain V_T (Puterman 1994, Sec. 4.5), so V_T bounds the value of every policy, learned or not,
    from above.

    Complexity: O(horizon x nnz(P)).

    Raises:
        ParameterError: A bad horizon, unknown exit or avoid states, or a state in both sets.
    """
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 0:
        raise ParameterError(f"horizon must be an integer >= 0, found {horizon}")
    exit_mask, fail = _masks(model, exit_states, avoid_states)
    groups = model.mdp.row_group
    has_rows = np.diff(groups) > 0
    fail[list(model.failure)] = True
    moving = has_rows & ~exit_mask & ~fail
    starts = groups[:-1][has_rows]
    rows_of = np.flatnonzero(has_rows)
    update = moving[rows_of]  # among the states with rows, those that move
    v = exit_mask.astype(np.float64)
    if not starts.size:
        return v
    for _ in range(int(horizon)):
        q = model.mdp.matrix @ v
        best = np.maximum.reduceat(q, starts)
        v = v.copy()
        v[rows_of[update]] = best[update]
    out: np.ndarray = v
    return out


def optimal_subsystem_value(model: ExplicitMDP, entry_states: Iterable[State],
                            exit_states: Iterable[State], horizon: int,
                            avoid_states: Iterable[State] = ()) -> WhiteBoxValue:
    """The best value any policy of a subsystem attains: the minimum over its entry states of
    :func:`optimal_reach_within` (Theorem 1's value of the best policy; one policy attains the
    maximum at every entry state at once, so the minimum of the maxima is attained).

    Raises:
        ParameterError: No entry states, unknown states, entry or exit states in the avoid set,
            or a bad horizon.
    """
    avoid = tuple(avoid_states)
    entry = _entry(model, entry_states, avoid)
    return _least_over(model, entry, optimal_reach_within(model, exit_states, horizon, avoid), horizon)


MDP_FINGERPRINT_FORMAT = 1
"""The version of :func:`mdp_sha256`'s canonical text (it changes only with a new number)."""


def canonical_text(value: Any) -> str:
    """A state's or an action's canonical text, for :func:`mdp_sha256`.

    None, booleans, integers (NumPy's too) and strings as JSON; a float with an integral value
    as that integer (``1.0`` equals ``1`` as a Python key, so both name one state), any other
    float exactly as ``float.hex``; tuples, lists and 1-D arrays as ``[a,b,...]`` of their items'
    texts; anything else as its type's name and ``repr``.
    """
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, bool | str):
        return json.dumps(value, ensure_ascii=True)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isfinite(value) and value.is_integer():
            return str(int(value))
        return value.hex()
    if isinstance(value, tuple | list | np.ndarray):
        return "[" + ",".join(canonical_text(v) for v in value) + "]"
    return json.dumps(f"{type(value).__name__}:{value!r}", ensure_ascii=True)


def mdp_sha256(model: ExplicitMDP) -> str:
    """The SHA-256 (hex) of an MDP's transitions in a canonical, order-independent text.

    The text (format :data:`MDP_FINGERPRINT_FORMAT`) lists every state, sorted by its
    :func:`canonical_text`; after each, ``F`` for a failure state, then its actions sorted by
    their canonical text, each with its successors sorted the same way and their probabilities
    written exactly (``float.hex`` of the stored float64; zero probabilities are not stored).
    So the hash does not depend on the order in which the states, actions or successors were
    given, and any change of a probability, however small, changes it.

    Complexity: O(nnz(P) log nnz(P)).
    """
    matrix = model.mdp.matrix.tocsr()
    matrix.sort_indices()
    names = [canonical_text(x) for x in model.states]
    lines = [f"hlm-mdp {MDP_FINGERPRINT_FORMAT}"]
    groups = model.mdp.row_group
    for s in sorted(range(model.n_states), key=names.__getitem__):
        actions = []
        for j, a in enumerate(model.actions[s]):
            row = int(groups[s]) + j
            lo, hi = int(matrix.indptr[row]), int(matrix.indptr[row + 1])
            succ = sorted((names[int(t)], float(p).hex())
                          for t, p in zip(matrix.indices[lo:hi].tolist(), matrix.data[lo:hi].tolist(),
                                          strict=True))
            actions.append(f" {canonical_text(a)}:" + ",".join(f"{t}={p}" for t, p in succ))
        lines.append(names[s] + (" F" if s in model.failure else "") + "".join(sorted(actions)))
    return hashlib.sha256(("\n".join(lines) + "\n").encode("ascii")).hexdigest()


def check_reach_within_storm(model: ExplicitMDP, policy: Policy, exit_states: Iterable[State],
                             horizon: int, avoid_states: Iterable[State] = ()) -> np.ndarray:
    """Storm's ``P=? [F<=horizon "exit"]`` on the induced DTMC, for every state (avoid states
    absorb in the chain, so they never reach the exit: :func:`reach_within`'s values).

    Raises:
        BackendError: Storm fails.
        MissingDependencyError: stormpy is not installed.
    """
    stormpy = import_stormpy()
    chain, exit_mask = policy_chain(model, policy, exit_states, avoid_states)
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
                      horizon: int, n_rollouts: int, rng: np.random.Generator,
                      avoid_states: Iterable[State] = ()) -> RolloutCounts:
    """Run ``n_rollouts`` rollouts of ``policy`` from ``start`` for at most ``horizon`` steps.

    A rollout succeeds when it reaches an exit state within the horizon; one that enters an
    avoid state stays there (the chain absorbs it) and fails. All
    rollouts advance together (inverse-CDF sampling on the chain's rows).

    Returns:
        The counts, with ``state=start``.
    """
    if n_rollouts < 0:
        raise ParameterError(f"n_rollouts must be >= 0, found {n_rollouts}")
    chain, exit_mask = policy_chain(model, policy, exit_states, avoid_states)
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
