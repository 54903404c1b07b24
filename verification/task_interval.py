"""The interval HLM of a temporal-logic task: the product with [l_c, u_c] per subsystem.

As :func:`verification.interval.interval_hlm` for a reachability task, on the product of the
labelled HLM and the formula's automaton (:mod:`verification.product`): a row of product state
x that runs subsystem c reaches its success successor with probability in [l_c, u_c] and its
failure successor with the rest; an absorbing state's row stays where it is. The target is the
set of product states of value 1 (accepting, or absorbing in a letter the automaton accepts for
ever). Robust resolution lets nature pick a probability in the interval at every product state
independently, which is at least as hard as one p_c shared by every product state that runs c
(the semantics of the product): the robust value is a sound lower bound on the task's maximum
probability for every p in the box, and the cooperative value a sound upper bound. Where no
failure satisfies the task the probability is monotone in every p_c, so nature's best response
is l_c (robust) or u_c (cooperative) everywhere, the rectangular and the shared problems agree,
and :func:`interval_task_reach` holds the two to each other (the check at the lower or the upper
bounds), as :func:`verification.interval.interval_hlm_reach` does for the HLM.

Complexity: as :func:`verification.interval.max_reach_interval_mdp` on the product.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hlm.build import ParamValues
from hlm.errors import BackendError, ParameterError
from verification.interval import (
    IntervalMDP,
    Resolution,
    interval_mdp_of,
    max_reach_interval_mdp,
    ordered_bounds,
)
from verification.product import Product, TaskResult, check_task


def interval_product(product: Product, lower: ParamValues, upper: ParamValues) -> IntervalMDP:
    """The product as an interval MDP (module docstring), rows as the product's.

    Raises:
        ParameterError: A bound is outside [0, 1], or some l_c > u_c.
    """
    hlm = product.hlm
    lo, up = ordered_bounds(hlm.subsystems, hlm.params(lower), hlm.params(upper))
    sub = product.row_subsystem
    rows = np.arange(sub.size)
    runs = sub >= 0
    c = np.maximum(sub, 0)
    r = np.concatenate([rows, rows[runs]])
    col = np.concatenate([product.row_succ, product.row_fail[runs]])
    l_val = np.concatenate([np.where(runs, lo[c], 1.0), 1.0 - up[c][runs]])
    u_val = np.concatenate([np.where(runs, up[c], 1.0), 1.0 - lo[c][runs]])
    return interval_mdp_of(r, col, l_val, u_val, (sub.size, product.n_states),
                           product.row_group.astype(np.int64))

@dataclass(frozen=True)
class IntervalTaskResult:
    """The interval product solved by value iteration and by the product check.

    Attributes:
        resolution: ``robust`` or ``cooperative``.
        values: Certified-bound midpoints of the interval MDP, per product state.
        gap: Width of the certified bounds.
        check: The product checked at the lower (robust) or upper (cooperative) bounds: the
            value and an optimal meta-policy with memory.
        iterations: Value-iteration sweeps.
    """

    resolution: Resolution
    values: np.ndarray = field(repr=False)
    gap: float
    check: TaskResult = field(repr=False)
    iterations: int

    @property
    def value(self) -> float:
        """The value at the initial product state (from the product check)."""
        return self.check.value


def interval_task_reach(product: Product, lower: ParamValues, upper: ParamValues,
                        resolution: Resolution = "robust", *, tol: float = 1e-12,
                        max_iter: int = 1_000_000) -> IntervalTaskResult:
    """Robust (or cooperative) maximum probability of the task on the interval product.

    Raises:
        ParameterError: A failure can satisfy the task (the rectangular problem then bounds the
            shared one without equalling it: use :func:`interval_product` and
            :func:`verification.interval.max_reach_interval_mdp` for the bound alone).
        BackendError: Value iteration and the product check disagree by more than 1e-9 (a
            bug, never expected).
    """
    if product.failure_satisfies:
        raise ParameterError("a failure can satisfy this task, so its probability is not monotone in the "
                             "subsystems' success probabilities and the interval product only bounds it")
    imdp = interval_product(product, lower, upper)
    target = product.known == 1
    res = max_reach_interval_mdp(imdp, target, resolution, tol=tol, max_iter=max_iter)
    check = check_task(product, product.hlm.params(lower if resolution == "robust" else upper))
    diff = abs(float(res.values[product.initial]) - check.value)
    if diff > max(1e-9, res.gap):
        raise BackendError(f"interval value iteration and the product check disagree by {diff:.3g}")
    return IntervalTaskResult(resolution=resolution, values=res.values, gap=res.gap, check=check,
                              iterations=res.iterations)
