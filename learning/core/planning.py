"""What an ICRL run plans on: the HLM of a ``target:`` model, or the product of a ``task:`` model.

ICRL (:mod:`learning.icrl.loop`) needs five things of the high level, each at the current estimates,
lower bounds or caps: the best meta-policy and its value, a given meta-policy's value, the
decomposition (subtask specifications), a certificate from counts or exact values, and the
meta-policy as the composed system follows it (:class:`MetaWalk`, for the composed rollouts). A
:class:`Planner` gives them:

* :class:`ReachPlanner` for ``target: NAME``: the HLM (:func:`hlm.build.build_hlm`), its exact
  graph method (:func:`verification.reachability.max_reach_graph`), the exact decomposition
  (:func:`verification.synthesis.synthesize`) and Theorem 1 (:func:`verification.certify.certify`);
* :class:`TaskPlanner` for ``task: FORMULA``: the product of the labelled HLM with the formula's
  automaton (:mod:`verification.product`), with one parameter p_c per subsystem shared by every
  product state that runs c; the check, the decomposition with shared parameters
  (:func:`verification.task_synthesis.synthesize_task`) and the certificate
  (:func:`verification.task_certify.certify_task`) run on it. The meta-policy has memory: it
  picks a subsystem per product state (HLM state, automaton state), and the composed system
  advances the automaton on the label of every HLM state it reaches.

Training does not change: subsystem c's low-level task (entry set, exit set, horizon) is the
same in every product state, so one policy and one estimate serve all of them. A task that a
failure can satisfy is refused (:class:`TaskPlanner`): there a subsystem's success is not always
better than its failure, and neither the decomposition nor the certificate holds.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hlm.build import HighLevelModel, ParamValues, build_hlm
from hlm.labelled import LabelledHLM, build_labelled_hlm
from hlm.model import Model, RolloutCounts
from verification.bounds import BoundMethod
from verification.certify import Certificate, certify
from verification.decide import least_meeting
from verification.product import Product, TaskResult, build_product, check_task
from verification.reachability import ReachabilityResult, max_reach_graph, needed_value, policy_value
from verification.synthesis import SynthesisProblem, SynthesisResult, synthesize
from verification.synthesis_problem import Status, model_bounds, room_on_route, training_picks
from verification.task_synthesis import TaskSynthesisResult, synthesize_task

Policy = tuple[int | None, ...]
"""A deterministic meta-policy: a subsystem index (or None) per HLM state, or per product state
for a task."""


class PlannerError(ValueError):
    """Raised when a model's task cannot be trained for (a failure can satisfy it)."""


@dataclass(frozen=True)
class MetaWalk:
    """A deterministic meta-policy as the composed system follows it, node by node.

    A node is an HLM state (``target:`` models) or a product state (``task:`` models). The
    composed system starts in ``initial``; in a node with a subsystem it runs that subsystem, and
    when it reaches the subsystem's exit it moves to ``succ`` of the node; a rollout succeeds when
    it reaches a ``goal`` node (or starts in one) and fails wherever a subsystem fails or no
    subsystem is given.

    Attributes:
        initial: The node the composed system starts in.
        subsystem: Per node, the subsystem it runs, -1 where none.
        succ: Per node, the node that subsystem's success leads to, -1 where none.
        goal: Per node, whether the task is done there.
        route: The subsystem names run from ``initial`` while every one succeeds.
    """

    initial: int
    subsystem: np.ndarray = field(repr=False)
    succ: np.ndarray = field(repr=False)
    goal: np.ndarray = field(repr=False)
    route: tuple[str, ...]

    @property
    def n_nodes(self) -> int:
        """Number of nodes."""
        return int(self.subsystem.size)


@dataclass(frozen=True)
class Plan:
    """The best meta-policy at some success probabilities, and its value.

    Attributes:
        value: Its probability of the task.
        route: The subsystems it runs from the initial state while every one succeeds (a task's
            may repeat one).
        policy: The meta-policy (:data:`Policy`).
        result: The check it came from (for exact verdicts at the threshold).
    """

    value: float
    route: tuple[str, ...]
    policy: Policy
    result: ReachabilityResult | TaskResult = field(repr=False)

    def meets(self, threshold: float) -> bool:
        """Whether the value is at least ``threshold``, decided exactly at the edge."""
        if isinstance(self.result, TaskResult):
            return self.result.holds(threshold)
        return self.result.meets(threshold)


class Decomposition(Protocol):
    """What ICRL reads of a decomposition (:class:`verification.synthesis.SynthesisResult`,
    :class:`TaskDecomposition`)."""

    @property
    def status(self) -> Status:
        """``optimal``, ``limit`` or ``infeasible``."""

    @property
    def spec(self) -> np.ndarray | None:
        """Required p_c per subsystem (None when infeasible)."""

    @property
    def route(self) -> tuple[str, ...]:
        """The subsystems the specification's meta-policy runs."""

    @property
    def predicted(self) -> float:
        """The task's maximum probability under the specification (under the caps when infeasible)."""

    @property
    def policy(self) -> Policy:
        """A meta-policy that meets the threshold under the specification."""

    def training_picks(self, n: int) -> list[tuple[str, float]]:
        """Up to ``n`` subsystems to train, with their gaps."""

    def room_on_route(self, n: int, skip: Collection[str] = ()) -> list[tuple[str, float]]:
        """Up to ``n`` route subsystems that can still improve, with their gaps."""


class Planner(Protocol):
    """The high level an ICRL run plans on (module docstring)."""

    subsystems: tuple[str, ...]
    index: Mapping[str, int]

    def best(self, params: ParamValues) -> Plan:
        """The best meta-policy at success probabilities ``params``."""

    def value(self, policy: Sequence[int | None], params: ParamValues) -> float:
        """The task's probability under ``policy`` at ``params``."""

    def walk(self, policy: Sequence[int | None]) -> MetaWalk:
        """``policy`` as the composed system follows it."""

    def synthesize(self, threshold: float, lower: Mapping[str, float], caps: Mapping[str, float]
                   ) -> Decomposition:
        """Subtask specifications for ``threshold``: estimates ``lower``, caps ``caps``."""

    def certify(self, rollouts: Mapping[str, Sequence[RolloutCounts]], confidence: float,
                bound: BoundMethod, *, exact: Mapping[str, float] | None = None,
                accept_pooled: bool = False) -> Certificate:
        """The certificate at these counts and exact values."""

    def certified_policy(self, cert: Certificate) -> Policy:
        """The meta-policy a certificate of :meth:`certify` holds for."""

    def needed(self, params: ParamValues, name: str, threshold: float) -> float | None:
        """The least p_name with which the best meta-policy meets ``threshold`` (others at
        ``params``); None if even 1 does not."""


class ReachPlanner:
    """The plain task ``F target`` on the HLM (module docstring).

    Attributes:
        hlm: The HLM.
        subsystems: Subsystem names, in parameter order.
        index: Subsystem index by name.
    """

    def __init__(self, hlm: HighLevelModel) -> None:
        self.hlm = hlm
        self.subsystems = hlm.subsystems
        self.index = hlm.index

    def best(self, params: ParamValues) -> Plan:
        r = max_reach_graph(self.hlm, params)
        return Plan(r.value, r.route, r.policy, r)

    def value(self, policy: Sequence[int | None], params: ParamValues) -> float:
        return policy_value(self.hlm, policy, params)

    def walk(self, policy: Sequence[int | None]) -> MetaWalk:
        hlm = self.hlm
        sub = np.array([-1 if c is None else c for c in policy], dtype=np.int64)
        sub[[hlm.goal, hlm.fail]] = -1
        succ = np.where(sub >= 0, hlm.succ_array[np.maximum(sub, 0)], -1)
        goal = np.zeros(hlm.n_states, dtype=bool)
        goal[hlm.goal] = True
        route = tuple(hlm.subsystems[c] for c in hlm.route(policy))
        return MetaWalk(hlm.initial, sub, succ, goal, route)

    def synthesize(self, threshold: float, lower: Mapping[str, float], caps: Mapping[str, float]
                   ) -> SynthesisResult:
        problem = SynthesisProblem.from_model(self.hlm, threshold, estimates=lower, caps=caps)
        return synthesize(self.hlm, threshold, problem=problem)

    def certify(self, rollouts: Mapping[str, Sequence[RolloutCounts]], confidence: float,
                bound: BoundMethod, *, exact: Mapping[str, float] | None = None,
                accept_pooled: bool = False) -> Certificate:
        return certify(self.hlm, rollouts, confidence, bound, exact=exact, accept_pooled=accept_pooled)

    def certified_policy(self, cert: Certificate) -> Policy:
        return cert.policy

    def needed(self, params: ParamValues, name: str, threshold: float) -> float | None:
        return needed_value(self.hlm, params, name, threshold)


@dataclass(frozen=True)
class TaskDecomposition:
    """A task's decomposition on the product, as ICRL reads it (:class:`Decomposition`).

    Attributes:
        result: The synthesis on the product.
        names: Subsystem names, in parameter order.
    """

    result: TaskSynthesisResult
    names: tuple[str, ...]

    @property
    def status(self) -> Status:
        return self.result.status

    @property
    def spec(self) -> np.ndarray | None:
        return self.result.spec

    @property
    def route(self) -> tuple[str, ...]:
        return tuple(self.names[c] for c in self.result.check.route())

    @property
    def predicted(self) -> float:
        return self.result.check.value

    @property
    def policy(self) -> Policy:
        return product_policy(self.result.check)

    def training_picks(self, n: int) -> list[tuple[str, float]]:
        r = self.result
        return training_picks(r.spec, r.lower, r.upper, self.names, self.route, n)

    def room_on_route(self, n: int, skip: Collection[str] = ()) -> list[tuple[str, float]]:
        r = self.result
        return room_on_route(r.spec, r.lower, r.upper, self.names, self.route, n, skip)


def product_policy(result: TaskResult) -> Policy:
    """The policy of a product check: a subsystem (or None) per product state."""
    return tuple(result.subsystem_at(x) for x in range(result.product.n_states))


class TaskPlanner:
    """A ``task:`` formula on the product of the labelled HLM and its automaton (module docstring).

    Attributes:
        hlm: The labelled HLM.
        product: Its product with the formula's automaton.
        subsystems: Subsystem names, in parameter order.
        index: Subsystem index by name.

    Raises:
        PlannerError: A failure can satisfy the task.
    """

    def __init__(self, spec: Model) -> None:
        self.hlm: LabelledHLM = build_labelled_hlm(spec)
        self.product: Product = build_product(self.hlm)
        if self.product.failure_satisfies:
            raise PlannerError(
                "a failure can satisfy this task (the failure state lies in no condition, and the formula "
                "holds on it from some automaton state), so a subsystem's success is not always better "
                "than its failure: ICRL needs a task that no failure satisfies")
        self.subsystems = self.hlm.subsystems
        self.index = self.hlm.index
        prod = self.product
        rows = np.arange(prod.row_subsystem.size)
        self._row_state = np.repeat(np.arange(prod.n_states), np.diff(prod.row_group))
        self._row_of = {(int(x), int(c)): int(r) for x, c, r in zip(
            self._row_state.tolist(), prod.row_subsystem.tolist(), rows.tolist(), strict=True) if c >= 0}

    def best(self, params: ParamValues) -> Plan:
        r = check_task(self.product, params)
        return Plan(r.value, tuple(self.subsystems[c] for c in r.route()), product_policy(r), r)

    def _path(self, policy: Sequence[int | None]) -> tuple[list[int], bool]:
        """The subsystems ``policy`` runs while every one succeeds, and whether it ends where the
        task is satisfied."""
        known = self.product.known
        x, seen, path = self.product.initial, set(), list[int]()
        while x not in seen:
            if known[x] == 1:
                return path, True
            seen.add(x)
            c = policy[x] if x < len(policy) else None
            row = None if c is None else self._row_of.get((x, c))
            if row is None:
                return path, False
            path.append(int(c))  # type: ignore[arg-type]  # c is not None where a row is
            x = int(self.product.row_succ[row])
        return path, False

    def value(self, policy: Sequence[int | None], params: ParamValues) -> float:
        """The product of p_c along the policy's path of successes (a subsystem run twice counts
        twice), 0 if the path does not end where the task is satisfied: the policy's probability of
        the task when no failure satisfies it. Complexity: O(path length)."""
        p = self.hlm.params(params)
        path, done = self._path(policy)
        return float(np.prod(p[path])) if done else 0.0

    def walk(self, policy: Sequence[int | None]) -> MetaWalk:
        prod = self.product
        n = prod.n_states
        sub = np.full(n, -1, dtype=np.int64)
        succ = np.full(n, -1, dtype=np.int64)
        goal = prod.known == 1
        for x in range(n):
            c = policy[x] if x < len(policy) else None
            row = None if c is None or goal[x] else self._row_of.get((x, c))
            if row is not None:
                sub[x], succ[x] = int(c), int(prod.row_succ[row])  # type: ignore[arg-type]
        path, _ = self._path(policy)
        return MetaWalk(prod.initial, sub, succ, np.asarray(goal), tuple(self.subsystems[c] for c in path))

    def synthesize(self, threshold: float, lower: Mapping[str, float], caps: Mapping[str, float]
                   ) -> TaskDecomposition:
        low, up, capped, _ = model_bounds(self.hlm.model, self.subsystems, lower, caps)
        return TaskDecomposition(synthesize_task(self.product, threshold, low, up, capped), self.subsystems)

    def certify(self, rollouts: Mapping[str, Sequence[RolloutCounts]], confidence: float,
                bound: BoundMethod, *, exact: Mapping[str, float] | None = None,
                accept_pooled: bool = False) -> Certificate:
        from verification.task_certify import certify_task

        return certify_task(self.product, confidence, bound, accept_pooled=accept_pooled, rollouts=rollouts,
                            exact=exact or {})

    def certified_policy(self, cert: Certificate) -> Policy:
        assert cert.task_check is not None  # certify_task sets it
        return product_policy(cert.task_check)

    def needed(self, params: ParamValues, name: str, threshold: float, tol: float = 1e-9) -> float | None:
        """As :func:`verification.reachability.needed_value`, on the product: the task's maximum
        probability is nondecreasing in every p_c (no failure satisfies it), so bisection finds the
        least value to within ``tol``."""
        c = self.index[name]
        p = self.hlm.params(params).copy()

        def meets(v: float) -> bool:
            p[c] = v
            return check_task(self.product, p).holds(threshold)

        return least_meeting(meets, tol)


def planner_for(spec: Model) -> Planner:
    """The planner of a model: :class:`TaskPlanner` for ``task:``, else :class:`ReachPlanner`.

    Raises:
        PlannerError: As :class:`TaskPlanner`.
    """
    if spec.task is not None:
        return TaskPlanner(spec)
    return ReachPlanner(build_hlm(spec))
