"""Certified task bounds from rollout counts: confidence bounds, union bounds, Theorem 1.

Theorem 1 of Neary et al. (ICAPS 2022) guarantees the task only if every
subsystem c the meta-policy runs succeeds with probability at least p_c from
*every* entry state it may be started in: p_c is the infimum over entry
states. A point estimate from rollouts is neither a bound nor an infimum. This
module turns counts into a statement "P(task) >= x with confidence >= 1 - alpha":

1. **One-sided bounds** from k successes in n Bernoulli trials
   (:mod:`verification.bounds`: Clopper-Pearson, Hoeffding, and the
   anytime-valid mixture bound for counts gathered with a data-dependent
   stopping rule).

2. **A subsystem's bound** (:mod:`verification.subsystem_bounds`): the
   minimum over the entry states the task may start it in, with no split of
   its error over the states; pooled counts over several entry states give
   lower bound 0 unless the weaker statement about their average is
   accepted (``accept_pooled``). Counts of a subsystem with a region entry
   condition are pooled the same way: they bound the success rate averaged
   over the sampled entry distribution, never the infimum over the region.

3. **The certificate** (:func:`certify_hlm`, :func:`certify`). The meta-policy
   is chosen *after* seeing the counts (optimal for the lower bounds), so the
   union bound must cover every subsystem the chosen policy could use, not
   only the ones it happens to use. We split alpha over the *relevant*
   subsystems: those available in an HLM state reachable from the initial one
   whose successor is the goal or reaches it (a graph property, fixed before
   the data). Every route of positive value consists of relevant subsystems,
   so on the event "L_c <= p_c for every relevant c" (probability
   >= 1 - alpha by Bonferroni, or exactly prod(1 - delta_c) by Sidak when the
   subsystems' rollouts are independent) the optimal policy for the lower
   bounds reaches the goal with probability >= V(L) by Theorem 1 (the value
   is monotone in every p_c). Subsystems without rollouts get L = 0 (no error
   possible, no share); white-box values (:mod:`verification.whitebox`) are
   exact and take no share. A meta-policy fixed *before* the data may be
   given instead; then alpha is split over its route only.

4. **Kinds of certificate** (:attr:`Certificate.kind`): ``exact`` when no
   statistics entered (exact per-entry-state values, or no counts at all):
   Theorem 1 at those values, no confidence level; ``rollouts`` when counts
   did; ``pooled`` when the opt-in bound on an average entered it (the
   statement names whose entry distribution it assumes).

Verdicts (:meth:`Certificate.holds`) are decided in exact rational
arithmetic at the threshold's edge (:mod:`verification.decide`), and the
statement prints the bound rounded down (:mod:`verification.rounding`).

All results are frozen dataclasses; nothing here mutates the HLM.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from hlm.build import HighLevelModel
from hlm.errors import ParameterError
from hlm.model import Model, RolloutCounts, State
from verification.bounds import BoundMethod, check_bound, confidence_delta, consecutive_successes_needed
from verification.decide import product_at_least
from verification.product import TaskResult
from verification.reachability import ReachabilityResult, max_reach_graph, policy_value
from verification.rounding import lower_sig
from verification.subsystem_bounds import SubsystemBound, shown_states, start_states, subsystem_bound

Split = Literal["bonferroni", "sidak"]
Cover = Literal["relevant", "all"]


@dataclass(frozen=True)
class Certificate:
    """The statement "P(task) >= value with confidence >= confidence" (Theorem 1 at the lower bounds).

    Attributes:
        value: Certified lower bound on the probability that ``policy``
            reaches the target from the initial state.
        confidence: 1 - alpha.
        alpha: The total error probability.
        bound_method: ``clopper-pearson``, ``hoeffding`` or ``anytime``.
        split: How alpha was split: ``bonferroni`` (alpha / m each, valid
            under any dependence) or ``sidak`` (1 - (1 - alpha)^(1/m), valid
            when the subsystems' rollouts are independent).
        covered: Subsystems alpha was split over (each got ``alpha_share``).
        candidates: Subsystems the split would cover if all had rollouts (the
            relevant ones, the fixed policy's route, or all); ``covered`` is
            those among them with rollouts and without an exact value.
        alpha_share: The error probability of each covered subsystem's bound.
        subsystems: Every subsystem's bounds, in HLM order.
        policy: Meta-policy (subsystem index per HLM state, or None): optimal
            for the lower bounds, or the fixed policy given.
        route: Subsystems the policy runs from the initial state.
        fixed_policy: Whether the policy was fixed before the data.
        notes: What the certificate assumes, in plain words.
        accept_pooled: Whether pooled counts' bounds on an average were used.
        pooled: Candidate subsystems with pooled counts over several entry
            states (lower bound 0 unless ``accept_pooled``).
        value_with_pooled: With pooled counts rejected, the value the
            weaker statement (``accept_pooled``) would give; else None.
        reachability: The HLM solved at the lower bounds (None for a fixed policy).
        hlm: The HLM certified.
        task_check: For a temporal-logic task (:mod:`verification.task_certify`), the product
            checked at the lower bounds; ``policy`` is then empty and ``route`` the product
            policy's route (a subsystem may repeat).
    """

    value: float
    confidence: float
    alpha: float
    bound_method: BoundMethod
    split: Split
    covered: tuple[str, ...]
    alpha_share: float
    candidates: tuple[str, ...]
    subsystems: tuple[SubsystemBound, ...]
    policy: tuple[int | None, ...]
    route: tuple[str, ...]
    fixed_policy: bool = False
    notes: tuple[str, ...] = ()
    accept_pooled: bool = False
    pooled: tuple[str, ...] = ()
    value_with_pooled: float | None = None
    reachability: ReachabilityResult | None = field(default=None, repr=False, compare=False)
    hlm: HighLevelModel | None = field(default=None, repr=False, compare=False)
    task_check: TaskResult | None = field(default=None, repr=False, compare=False)

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds in subsystem order."""
        return np.array([b.lower for b in self.subsystems])

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds in subsystem order."""
        return np.array([b.upper for b in self.subsystems])

    def holds(self, threshold: float) -> bool:
        """Whether the certified bound meets ``threshold``, decided exactly at the edge.

        The value is a float product of lower bounds; within
        :data:`verification.decide.NEAR` of the threshold the product is
        recomputed in rational arithmetic, so a product that rounds up to T
        does not certify T.
        """
        if self.reachability is not None:
            return self.reachability.meets(threshold)
        if self.task_check is not None:
            return self.task_check.holds(threshold)
        if self.value <= 0.0 or self.hlm is None:
            return threshold <= 0.0
        return product_at_least([self.bound_of(n).lower for n in self.route], threshold)

    @property
    def kind(self) -> Literal["exact", "rollouts", "pooled"]:
        """``exact`` (no statistics entered), ``rollouts`` or ``pooled`` (the weaker opt-in)."""
        if not self.covered:
            return "exact"
        if self.accept_pooled and any(n in self.route for n in self.pooled):
            return "pooled"
        return "rollouts"

    def bound_of(self, name: str) -> SubsystemBound:
        """The bounds of the subsystem called ``name`` (KeyError if none)."""
        for b in self.subsystems:
            if b.name == name:
                return b
        raise KeyError(name)

    @property
    def statement(self) -> str:
        """The certificate in words, the bound rounded down: ``P(task) >= 0.9123 with confidence >= 0.99``.

        Exact certificates say so and name no confidence (none was spent);
        certificates resting on pooled counts name the distribution they assume.
        """
        value = f"P(task) >= {lower_sig(self.value)}"
        if self.kind == "exact":
            if not any(b.scope == "exact" for b in self.subsystems):
                return f"{value} (no rollout counts on any route to the target)"
            unbounded = [b.name for b in self.subsystems if b.scope == "none" and b.name in self.candidates]
            if unbounded:
                return (f"{value} (Theorem 1 at exact per-entry-state values, no statistics; no figures "
                        f"for {', '.join(unbounded)}: lower bound 0)")
            return f"{value} (exact: Theorem 1 at exact per-entry-state values, no statistics)"
        text = f"{value} with confidence >= {self.confidence:.6g}"
        if self.kind == "pooled":
            used = [n for n in self.pooled if n in self.route]
            text += (f", if the task enters {', '.join(used)} with the entry-state distribution(s) their "
                     "rollouts were drawn from (pooled counts)")
            regional = [n for n in used if self.bound_of(n).entry_regions]
            if regional:
                text += (f"; for {', '.join(regional)} (region entry sets) the bounds are on success rates "
                         "averaged over the sampled entry distribution, not on their minimum")
        return text


def relevant_subsystems(hlm: HighLevelModel) -> tuple[int, ...]:
    """Subsystems that can lie on a route of positive value, from the HLM's graph alone.

    c is relevant if it is available in an HLM state reachable from the
    initial one and succ(c) is the goal or reaches it. Any route from the
    initial state to the goal uses only relevant subsystems, whatever the
    success probabilities. Complexity: O(S + C).
    """
    n = hlm.n_states
    fwd: list[list[int]] = [[] for _ in range(n)]
    rev: list[list[int]] = [[] for _ in range(n)]
    for s, c in zip(hlm.choice_state.tolist(), hlm.choice_subsystem.tolist(), strict=True):
        t = hlm.succ[c]
        if t != hlm.fail:
            fwd[s].append(t)
            rev[t].append(s)

    def closure(start: int, adj: list[list[int]]) -> set[int]:
        seen, stack = {start}, [start]
        while stack:
            for t in adj[stack.pop()]:
                if t not in seen:
                    seen.add(t)
                    stack.append(t)
        return seen

    reach = closure(hlm.initial, fwd)
    coreach = closure(hlm.goal, rev)
    out = {c for s, c in zip(hlm.choice_state.tolist(), hlm.choice_subsystem.tolist(), strict=True)
           if s in reach and hlm.succ[c] in coreach and hlm.succ[c] != hlm.fail}
    return tuple(sorted(out))


def split_alpha(alpha: float, m: int, split: Split) -> float:
    if m == 0:
        return 0.0
    if split == "bonferroni":
        return alpha / m
    if split == "sidak":
        return float(-math.expm1(math.log1p(-alpha) / m))
    raise ParameterError(f"unknown split '{split}'; expected bonferroni or sidak")


def certify(hlm: HighLevelModel, rollouts: Mapping[str, Sequence[RolloutCounts]], confidence: float,
            bound: BoundMethod = "clopper-pearson", *, split: Split = "bonferroni",
            cover: Cover = "relevant", policy: Sequence[int | None] | None = None,
            exact: Mapping[str, float] | None = None, accept_pooled: bool = False) -> Certificate:
    """Certified lower bound on P(task) from rollout counts (Theorem 1 at the lower bounds).

    Args:
        hlm: The HLM.
        rollouts: Counts per subsystem name; a subsystem left out (or with
            none) gets lower bound 0.
        confidence: 1 - alpha, the certificate's confidence.
        bound: ``clopper-pearson`` (default), ``hoeffding`` or ``anytime``.
        split: ``bonferroni`` (default) or ``sidak`` (needs independent
            rollouts across subsystems).
        cover: ``relevant`` (default): split alpha over the subsystems that
            can lie on a route to the goal (see :func:`relevant_subsystems`);
            ``all``: over every subsystem with rollouts.
        policy: A meta-policy fixed *before* the counts were seen (a
            subsystem index per HLM state); alpha is then split over its
            route only and the value is that policy's. Default: the optimal
            policy for the lower bounds, chosen after seeing them.
        exact: Exact success probabilities (infimum over entry states) of
            white-box subsystems; they need no share of alpha.
        accept_pooled: Let pooled counts over several entry states bound
            their subsystem by the average's lower bound (the certificate
            then holds only for entry with the rollouts' distribution, and
            says so); default: lower bound 0, and ``value_with_pooled``
            says what accepting would give.

    Returns:
        The certificate: with probability >= ``confidence`` over the
        rollouts, the policy reaches the target with probability >= value.

    Raises:
        ParameterError: Unknown subsystem names, counts out of range, or
            confidence outside (0, 1).
    """
    alpha = confidence_delta(confidence)
    check_bound(bound)
    known = set(hlm.subsystems)
    for name in [*rollouts, *(exact or {})]:
        if name not in known:
            raise ParameterError(f"unknown subsystem '{name}'")
    exact = dict(exact or {})
    hlm.params({n: exact.get(n, 0.0) for n in hlm.subsystems})  # validates exact values
    has_counts = {n for n, rs in rollouts.items() if sum(r.trials for r in rs) > 0}
    if policy is not None:
        if len(policy) != hlm.n_states:
            raise ParameterError(f"the policy needs one entry per HLM state ({hlm.n_states}), "
                                 f"found {len(policy)}")
        candidates = tuple(dict.fromkeys(hlm.route(policy)))
    elif cover == "relevant":
        candidates = relevant_subsystems(hlm)
    elif cover == "all":
        candidates = tuple(range(len(hlm.subsystems)))
    else:
        raise ParameterError(f"unknown cover '{cover}'; expected relevant or all")
    covered = tuple(hlm.subsystems[c] for c in candidates
                    if hlm.subsystems[c] in has_counts and hlm.subsystems[c] not in exact)
    share = split_alpha(alpha, len(covered), split)
    why = ("not on the fixed policy's route, so not in the union bound: lower bound 0" if policy is not None
           else "cannot lie on a route to the goal, so not in the union bound: lower bound 0")
    bounds = subsystem_bounds(hlm.model, rollouts, covered, share, bound, exact, accept_pooled, why)
    lower = np.array([b.lower for b in bounds])
    value, pol, result = _solve(hlm, lower, policy)
    route = tuple(hlm.subsystems[c] for c in hlm.route(pol))
    pooled = tuple(b.name for b in bounds if b.scope == "pooled")
    relaxed = pooled_relaxation(bounds, lower, accept_pooled)
    value_with_pooled = None if relaxed is None else _solve(hlm, relaxed, policy)[0]
    notes = []
    if split == "sidak" and covered:
        notes.append("Sidak split: assumes the subsystems' rollouts are independent")
    return Certificate(value=value, confidence=confidence, alpha=alpha, bound_method=bound, split=split,
                       covered=covered, alpha_share=share,
                       candidates=tuple(hlm.subsystems[c] for c in candidates
                                        if hlm.subsystems[c] not in exact),
                       subsystems=tuple(bounds),
                       policy=tuple(pol), route=route, fixed_policy=policy is not None,
                       notes=tuple(notes), accept_pooled=accept_pooled, pooled=pooled,
                       value_with_pooled=value_with_pooled, reachability=result, hlm=hlm)


def subsystem_bounds(spec: Model, rollouts: Mapping[str, Sequence[RolloutCounts]], covered: Sequence[str],
                     share: float, bound: BoundMethod, exact: Mapping[str, float], accept_pooled: bool,
                     why_uncovered: str) -> list[SubsystemBound]:
    """Every subsystem's bounds, in file order: exact values as they are, each covered subsystem's
    one-sided bound at error ``share`` (its minimum over the start states in its entry set), and
    lower bound 0 for the rest (``why_uncovered`` says why, for those with counts)."""
    starts = start_states(spec)
    bounds: list[SubsystemBound] = []
    for i, sub in enumerate(spec.subsystems):
        if sub.name in exact:
            v = float(exact[sub.name])
            bounds.append(SubsystemBound(sub.name, i, v, v, 0, 0, "exact", 0.0, bound,
                                         note="exact white-box value"))
            continue
        rs = tuple(rollouts.get(sub.name, ()))
        regions = tuple(c for c in sub.entry if spec.conditions[c].region is not None)
        if sub.name not in covered:
            n = sum(r.trials for r in rs)
            why = "no rollouts: lower bound 0" if n == 0 else why_uncovered
            bounds.append(SubsystemBound(sub.name, i, 0.0, 1.0, sum(r.successes for r in rs), n,
                                         "none", 0.0, bound, note=why, entry_regions=regions))
            continue
        ordered = list(dict.fromkeys(x for c in sub.entry for x in spec.conditions[c].states))
        bounds.append(subsystem_bound(sub.name, rs, share, bound, entry_states=ordered,
                                      start_states=[x for x in ordered if x in starts], index=i,
                                      accept_pooled=accept_pooled, entry_regions=regions))
    return bounds


def pooled_relaxation(bounds: Sequence[SubsystemBound], lower: np.ndarray, accept_pooled: bool
                      ) -> np.ndarray | None:
    """The lower bounds with each rejected pooled count's bound on its average put back (what
    ``accept_pooled`` would give), or None where no pooled counts were rejected."""
    if accept_pooled or not any(b.scope == "pooled" for b in bounds):
        return None
    relaxed = lower.copy()
    for b in bounds:
        if b.scope == "pooled" and b.average_lower is not None:
            relaxed[b.index] = b.average_lower
    return relaxed


def _solve(hlm: HighLevelModel, lower: np.ndarray, policy: Sequence[int | None] | None
           ) -> tuple[float, tuple[int | None, ...], ReachabilityResult | None]:
    """The value at the lower bounds: of the optimal meta-policy, or of the fixed one."""
    if policy is None:
        result = max_reach_graph(hlm, lower)
        return result.value, result.policy, result
    return policy_value(hlm, policy, lower), tuple(policy), None


def certify_hlm(hlm: HighLevelModel, confidence: float, bound: BoundMethod = "clopper-pearson", *,
                split: Split = "bonferroni", cover: Cover = "relevant",
                policy: Sequence[int | None] | None = None, accept_pooled: bool = False) -> Certificate:
    """:func:`certify` with the model file's rollout counts (``hlm.model.subsystems[i].rollouts``).

    Point estimates (``success_prob``) are not used: a subsystem without
    rollouts gets lower bound 0, and its record says so.
    """
    counts = {s.name: s.rollouts for s in hlm.model.subsystems}
    exact, notes = exact_infima(hlm.model)
    cert = certify(hlm, counts, confidence, bound, split=split, cover=cover, policy=policy,
                   accept_pooled=accept_pooled, exact=exact)
    return replace(cert, notes=cert.notes + notes) if notes else cert


def exact_infima(spec: Model) -> tuple[dict[str, float], tuple[str, ...]]:
    """Each subsystem's exact value from its per-entry-state exact values (``exact_values``).

    Theorem 1 needs the infimum over the entry states the task may start the subsystem in
    (:func:`~verification.subsystem_bounds.start_states`): the least exact value among them,
    if every one of them has a value. Values known only at other states (a library's
    subsystem reused in a task that enters it elsewhere) give no bound, and a note says so;
    so do values at points of a region entry condition, which cannot cover the region.

    Returns:
        The exact values by subsystem name, and the notes on those left out.
    """
    starts = start_states(spec)
    exact: dict[str, float] = {}
    notes: list[str] = []
    for sub in spec.subsystems:
        if not sub.exact_values:
            continue
        if spec.entry_has_region(sub):
            notes.append(f"{sub.name}: exact values at points of a region entry condition do not cover "
                         "it: not used")
            continue
        values = dict(sub.exact_values)
        entry = dict.fromkeys(x for c in sub.entry for x in spec.conditions[c].states)
        need = [x for x in entry if x in starts]
        missing = [x for x in need if x not in values]
        if missing:
            notes.append(f"{sub.name}: no exact value at entry state {shown_states(missing)}, where the "
                         "task may start it: its exact values are not used")
            continue
        exact[sub.name] = min(values[x] for x in need) if need else min(values.values())
    return exact, tuple(notes)


def look_confidence(confidence: float, look: int) -> float:
    """Confidence of the ``look``-th of any number of certificates that share one error budget.

    A procedure that certifies again and again (after every training
    iteration) and stops at the first certificate that holds makes a false
    claim if *any* of its certificates is false. Giving look k the error
    alpha / (k (k + 1)) spends at most alpha over all looks, however many
    there are (the sum telescopes to alpha (1 - 1/(K + 1)) after K), so the
    certificate it stops on holds with confidence >= ``confidence``,
    whatever the stopping rule, provided each look's counts are fresh
    rollouts of policies fixed before they were drawn.

    Args:
        confidence: 1 - alpha, for the whole sequence of looks.
        look: 1 for the first look, 2 for the second, ...

    Raises:
        ParameterError: confidence outside (0, 1), or look < 1.
    """
    alpha = confidence_delta(confidence)
    if isinstance(look, bool) or not isinstance(look, int) or look < 1:
        raise ParameterError(f"look must be an integer >= 1, found {look!r}")
    return 1.0 - alpha / (look * (look + 1))


def successes_needed(cert: Certificate, name: str, spec: float, *, cap: float | None = None,
                     max_rollouts: int | None = None, anytime: bool = False
                     ) -> tuple[tuple[State | None, int | None], ...]:
    """Consecutive successes each entry state of ``name`` needs for its lower bound to reach ``spec``.

    Per-state bounds need every start state to clear the spec, so the answer
    is per state (the worst one decides); a state without counts starts from
    0 of 0. Pooled counts give one figure (state None) when the certificate
    accepts them, else each start state starts from 0 of 0; a subsystem with a
    region entry condition gets (None, None) unless the certificate accepts
    pooled counts (no counts bound its infimum). The confidence is
    the share every subsystem gets once all of ``cert.candidates`` have
    rollouts (alpha / len(candidates) for Bonferroni), so that the figures
    for different subsystems hold together. See
    :func:`consecutive_successes_needed` for the caveat on data-dependent
    continuation and the ``anytime`` option.

    Returns:
        (state, m or None) pairs; for an exact (white-box) value, (None, 0)
        if it meets the spec and (None, None) otherwise.

    Raises:
        KeyError: No subsystem is called ``name``.
    """
    b = cert.bound_of(name)
    if b.scope == "exact":
        return ((None, 0 if b.lower >= spec else None),)
    level = 1.0 - split_alpha(cert.alpha, max(1, len(cert.candidates)), cert.split)

    def need(k: int, n: int) -> int | None:
        return consecutive_successes_needed(k, n, spec, level, cert.bound_method, cap=cap,
                                            max_rollouts=max_rollouts, anytime=anytime)

    if b.scope == "pooled" and cert.accept_pooled:
        return ((None, need(b.successes, b.trials)),)
    if b.entry_regions:
        return ((None, need(0, 0) if cert.accept_pooled else None),)
    counted = [(r.state, need(r.successes, r.trials)) for r in b.states if r.counted and r.state is not None]
    missing: list[State | None] = list(b.missing)
    if b.scope in ("none", "pooled") and cert.hlm is not None:  # pooled: per-state counts from scratch
        spec_ = cert.hlm.model
        sub = spec_.subsystem(name)
        starts = start_states(spec_)
        entry = [x for c in sub.entry for x in spec_.conditions[c].states]
        missing = list(dict.fromkeys(x for x in entry if x in starts)) or [None]
    return tuple(counted) + tuple((x, need(0, 0)) for x in missing)

