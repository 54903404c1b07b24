"""Certified bounds on a temporal-logic task from rollout counts, on the product.

As :mod:`verification.certify` for a reachability task, with the product of the labelled HLM
and the formula's automaton (:mod:`verification.product`) in place of the HLM:

1. each subsystem's one-sided bound, the minimum over the states the task may start it in
   (:func:`verification.certify.subsystem_bounds`); exact per-entry-state values need no share;
2. the union bound over the *relevant* subsystems: those of a product choice whose success
   leads to a product state from which a state of value 1 can be reached (a graph property of
   the product, fixed before the data). A subsystem has one bound however many product states
   run it, and takes one share of alpha;
3. the product checked at the lower bounds; the meta-policy (with memory) is chosen after
   seeing the counts, optimal for the lower bounds.

Why it holds: where no failure satisfies the task (the case this module accepts), a
deterministic product policy's probability is the product of p_c along its path of successes
(a subsystem run twice counts twice), which is monotone in every p_c. On the event "L_c <= p_c
for every relevant c" (probability >= 1 - alpha), the policy optimal for L therefore satisfies
the task with probability >= V(L), and no other subsystem lies on a path of positive value.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

from hlm.errors import ParameterError
from hlm.model import RolloutCounts
from verification.bounds import BoundMethod, check_bound, confidence_delta
from verification.certify import (
    Certificate,
    Split,
    exact_infima,
    pooled_relaxation,
    split_alpha,
    subsystem_bounds,
)
from verification.product import Product, check_task


def relevant_task_subsystems(product: Product) -> tuple[int, ...]:
    """Subsystems of a product choice whose success leads where a state of value 1 can be reached."""
    n = product.n_states
    rows = np.flatnonzero(product.row_subsystem >= 0)
    src = np.repeat(np.arange(n), np.diff(product.row_group))[rows]
    dst = product.row_succ[rows]
    # Reverse success edges; a breadth-first search from every state of value 1 (a super source n).
    good = np.flatnonzero(product.known == 1)
    heads = np.concatenate([dst, np.full(good.size, n)])
    tails = np.concatenate([src, good])
    graph = sp.csr_matrix((np.ones(heads.size, dtype=np.int8), (heads, tails)), shape=(n + 1, n + 1))
    reach = np.zeros(n + 1, dtype=bool)
    reach[breadth_first_order(graph, n, directed=True, return_predecessors=False)] = True
    useful = rows[reach[dst]]
    return tuple(sorted(set(product.row_subsystem[useful].tolist())))


def certify_task(product: Product, confidence: float, bound: BoundMethod = "clopper-pearson", *,
                 split: Split = "bonferroni", accept_pooled: bool = False,
                 rollouts: Mapping[str, Sequence[RolloutCounts]] | None = None,
                 exact: Mapping[str, float] | None = None) -> Certificate:
    """Certified lower bound on the task's probability from rollout counts (module docstring).

    Args:
        product: The product of the labelled HLM and the task's automaton.
        confidence: 1 - alpha.
        bound: The one-sided bound per entry state.
        split: How alpha is split over the relevant subsystems.
        accept_pooled: As :func:`verification.certify.certify`.
        rollouts: Counts per subsystem name (default: the model file's); a subsystem left out gets
            lower bound 0 (an ICRL run passes the counts it measured).
        exact: Exact values (minimum over entry states) by name that need no share of alpha
            (default: the model file's ``exact_values``; an ICRL run passes those it measured).

    Raises:
        ParameterError: A failure can satisfy the task (the value is then not monotone in the
            subsystems' success probabilities), or the confidence is outside (0, 1).
    """
    alpha = confidence_delta(confidence)
    check_bound(bound)
    hlm = product.hlm
    spec = hlm.model
    if product.failure_satisfies:
        raise ParameterError("a failure can satisfy this task, so its probability is not monotone in the "
                             "subsystems' success probabilities: --confidence needs a task that no failure "
                             "satisfies")
    if exact is None:
        exact, notes = exact_infima(spec)
    else:
        unknown = [n for n in exact if n not in hlm.index]
        if unknown:
            raise ParameterError(f"unknown subsystem '{unknown[0]}'")
        exact, notes = dict(exact), ()
        hlm.params({n: exact.get(n, 0.0) for n in hlm.subsystems})  # validates the values
    if rollouts is None:
        rollouts = {s.name: s.rollouts for s in spec.subsystems}
    elif unknown := [n for n in rollouts if n not in hlm.index]:
        raise ParameterError(f"unknown subsystem '{unknown[0]}'")
    has_counts = {n for n, rs in rollouts.items() if sum(r.trials for r in rs) > 0}
    candidates = relevant_task_subsystems(product)
    covered = tuple(hlm.subsystems[c] for c in candidates
                    if hlm.subsystems[c] in has_counts and hlm.subsystems[c] not in exact)
    share = split_alpha(alpha, len(covered), split)
    bounds = subsystem_bounds(spec, rollouts, covered, share, bound, exact, accept_pooled,
                              "cannot lie on a path that satisfies the task, so not in the union bound: "
                              "lower bound 0")
    lower = np.array([b.lower for b in bounds])
    check = check_task(product, lower)
    pooled = tuple(b.name for b in bounds if b.scope == "pooled")
    relaxed = pooled_relaxation(bounds, lower, accept_pooled)
    value_with_pooled = None if relaxed is None else check_task(product, relaxed).value
    if split == "sidak" and covered:
        notes = (*notes, "Sidak split: assumes the subsystems' rollouts are independent")
    route = tuple(hlm.subsystems[c] for c in check.route()) if check.value > 0 else ()
    return Certificate(value=check.value, confidence=confidence, alpha=alpha, bound_method=bound, split=split,
                       covered=covered, alpha_share=share,
                       candidates=tuple(n for n in (hlm.subsystems[c] for c in candidates) if n not in exact),
                       subsystems=tuple(bounds), policy=(), route=route, notes=tuple(notes),
                       accept_pooled=accept_pooled, pooled=pooled, value_with_pooled=value_with_pooled,
                       task_check=check)
