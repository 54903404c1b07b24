"""A subsystem's confidence bounds: per entry state, the minimum over the states the task uses.

Theorem 1 of Neary et al. (ICAPS 2022) needs, for every subsystem c the
meta-policy runs, a lower bound on its success probability from *every*
entry state it may be started in: the infimum over entry states. Per entry
state x the counts give L_x at level 1 - delta_c (:mod:`verification.bounds`),
and the subsystem's lower bound is min_x L_x over the states it may be
started in. *No split of delta_c over the states is needed for the lower
bound*: let x* be the (fixed, unknown) state with the smallest true value;
min_x L_x > p(x*) implies L_x* > p(x*), an event of probability <= delta_c.
The upper bound on the infimum, min_x U_x, needs the split (Bonferroni,
delta_c / m over m states): it fails if U_x < p(x*) <= p(x) for *some* x.

A subsystem may be started only in the initial state or in some
subsystem's exit state (that is where the task arrives), so the states that
count are its entry states among those (:func:`start_states`); one of them
without counts makes the lower bound 0.

Pooled counts over several entry states bound the success rate *averaged
over the distribution the rollouts' entry states were drawn from*, not the
infimum. By default they give lower bound 0 (scope ``pooled``, with a note
saying why); with ``accept_pooled`` they give the bound on that average,
and every certificate built on it says whose distribution it assumes.

A region entry condition (:mod:`hlm.regions`) holds uncountably many
states: counts at finitely many of its points, or from points drawn from
it, cannot bound the infimum over it. All the counts of a subsystem with a
region entry condition, pooled or at single points, are therefore pooled
into one bound on the success rate *averaged over the sampled entry
distribution* and flagged exactly as pooled counts are (scope ``pooled``,
lower bound 0 unless ``accept_pooled``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

from hlm.errors import ParameterError
from hlm.io import format_state
from hlm.model import Model, RolloutCounts, State
from verification.bounds import BoundMethod, check_bound, confidence_delta, lower_bound, upper_bound

Scope = Literal["per-state", "pooled", "none", "exact"]


@dataclass(frozen=True)
class StateBound:
    """Bounds from the rollouts started in one entry state (or pooled, state None).

    Attributes:
        state: The entry state, or None for pooled counts.
        successes: Successful rollouts.
        trials: Rollouts.
        lower: Lower bound at the subsystem's level 1 - alpha.
        upper: Upper bound at level 1 - alpha / m (m states counted).
        counted: Whether the state is one the task may start the subsystem
            in (counts from other entry states are reported, not used).
    """

    state: State | None
    successes: int
    trials: int
    lower: float
    upper: float
    counted: bool = True


@dataclass(frozen=True)
class SubsystemBound:
    """Confidence bounds on one subsystem's success probability (infimum over entry states).

    Attributes:
        name: The subsystem.
        index: Its index in the HLM's subsystem order.
        lower: Lower confidence bound at level 1 - alpha.
        upper: Upper confidence bound at level 1 - alpha (for per-state
            counts: on the infimum, alpha split over the states).
        successes: Successes, all states together.
        trials: Rollouts, all states together.
        scope: ``per-state`` (a bound on the infimum), ``pooled`` (counts
            over several entry states: lower 0, or with ``accept_pooled`` a
            bound on the average over the sampling distribution), ``none`` (no rollouts:
            lower 0, upper 1) or ``exact`` (a white-box value).
        alpha: The share of alpha this bound got (0 when none was needed).
        bound_method: ``clopper-pearson``, ``hoeffding`` or ``anytime``.
        states: Per-state bounds (one record with state None when pooled).
        worst_state: The state attaining ``lower`` (None when pooled or none).
        missing: States the task may start the subsystem in that have no
            counts (each forces ``lower`` to 0).
        note: Plain words on what the bound means, "" when nothing to add.
        average_lower: Pooled counts only: the lower bound on the success
            rate averaged over the rollouts' entry distribution (``lower``
            is 0 unless that weaker statement was accepted).
        entry_regions: The subsystem's region entry conditions (their counts
            are pooled: a bound averaged over the sampled entry
            distribution); ``()`` when every entry condition lists its states.
    """

    name: str
    index: int
    lower: float
    upper: float
    successes: int
    trials: int
    scope: Scope
    alpha: float
    bound_method: BoundMethod
    states: tuple[StateBound, ...] = ()
    worst_state: State | None = None
    missing: tuple[State, ...] = ()
    note: str = ""
    average_lower: float | None = None
    entry_regions: tuple[str, ...] = ()

    @property
    def confidence(self) -> float:
        """1 - alpha: the level of ``lower`` (pass it to :func:`consecutive_successes_needed`)."""
        return 1.0 - self.alpha

    @property
    def estimate(self) -> float | None:
        """The pooled success rate (None without rollouts)."""
        return self.successes / self.trials if self.trials else None


def shown_states(states: Sequence[State]) -> str:
    """The first three states as a model file writes them, and how many more."""
    shown = ", ".join(format_state(x) for x in states[:3])
    return shown + (f" and {len(states) - 3} more" if len(states) > 3 else "")


def subsystem_bound(name: str, rollouts: Sequence[RolloutCounts], alpha: float,
                    bound: BoundMethod = "clopper-pearson", *, entry_states: Iterable[State] = (),
                    start_states: Iterable[State] | None = None, index: int = 0,
                    accept_pooled: bool = False, entry_regions: Sequence[str] = ()) -> SubsystemBound:
    """Bounds on a subsystem's success probability from its rollout counts.

    Per-state counts: ``lower`` = min over the counted states of L_x at level
    1 - alpha (no split over states is needed; see the module docstring),
    ``upper`` = min of U_x at level 1 - alpha / m. Pooled counts (or
    no counts) are handled as described in :class:`SubsystemBound`; pooled
    counts of a subsystem with a single entry state are per-state counts.
    Pooled counts over several entry states give lower bound 0 (the bound on
    the average is kept in ``average_lower``) unless ``accept_pooled``. With
    ``entry_regions`` every count (pooled or at single points) is pooled the
    same way: the bound is on the success rate averaged over the sampled
    entry distribution, never on the infimum over the regions' states.

    Args:
        name: The subsystem's name.
        rollouts: Its counts: pooled (state None) or per entry state.
        alpha: Error probability allotted to this subsystem, in (0, 1).
        bound: ``clopper-pearson``, ``hoeffding`` or ``anytime``.
        entry_states: The subsystem's entry set.
        start_states: The entry states the task may start it in (default:
            the whole entry set); each needs per-state counts.
        index: The subsystem's index, recorded in the result.
        accept_pooled: Use pooled counts' bound on the average success rate
            as the lower bound (a weaker statement; see the module docstring).
        entry_regions: Names of the subsystem's region entry conditions, if any.

    Raises:
        ParameterError: Pooled and per-state counts mixed (allowed with
            ``entry_regions``, where all are pooled), two records for one
            state, counts out of range, or alpha outside (0, 1).
    """
    confidence = 1.0 - alpha
    confidence_delta(confidence)
    check_bound(bound)
    entry = tuple(dict.fromkeys(entry_states))
    starts = entry if start_states is None else tuple(dict.fromkeys(start_states))
    pooled = [r for r in rollouts if r.state is None]
    regions = tuple(entry_regions)
    if pooled and len(pooled) != len(rollouts) and not regions:
        raise ParameterError(f"'{name}': rollout counts mix pooled and per-state records")
    seen: set[State] = set()
    for r in rollouts:
        if r.state is not None and r.state in seen:
            raise ParameterError(
                f"'{name}': two rollout records for entry state {format_state(r.state)}; give each "
                "state once (add the counts only if both batches were planned before either ran)")
        if r.state is not None:
            seen.add(r.state)
    if len(pooled) > 1:
        raise ParameterError(f"'{name}': {len(pooled)} pooled rollout records; give one")
    k = sum(r.successes for r in rollouts)
    n = sum(r.trials for r in rollouts)
    if n == 0:
        return SubsystemBound(name, index, 0.0, 1.0, k, n, "none", 0.0, bound,
                              note="no rollouts: lower bound 0", entry_regions=regions)
    if regions:
        return _region_bound(name, index, k, n, alpha, bound, regions, accept_pooled)
    if pooled and len(entry) != 1:
        average = lower_bound(k, n, confidence, bound)
        up = upper_bound(k, n, confidence, bound)  # the infimum is at most the average
        where = f"{len(entry) or 'several'} entry states"
        if accept_pooled:
            note = (f"pooled counts over {where}: lower bound on the success rate averaged over the "
                    "distribution its rollouts' entry states were drawn from, not on the minimum "
                    "over entry states")
        else:
            note = (f"pooled counts over {where} bound the success rate averaged over the "
                    "distribution its rollouts' entry states were drawn from, not the minimum over "
                    "entry states that Theorem 1 needs: lower bound 0")
        lo = average if accept_pooled else 0.0
        return SubsystemBound(name, index, lo, up, k, n, "pooled", alpha, bound,
                              states=(StateBound(None, k, n, average, up),), note=note,
                              average_lower=average)
    if pooled:
        counts = {entry[0]: (k, n)}
    else:
        counts = {r.state: (r.successes, r.trials) for r in rollouts if r.state is not None}
    start_set = set(starts)
    counted = [x for x in counts if x in start_set] if start_set else list(counts)
    m = max(1, len(counted))
    records: list[StateBound] = []
    for x, (kx, nx) in counts.items():
        records.append(StateBound(x, kx, nx, lower_bound(kx, nx, confidence, bound),
                                  upper_bound(kx, nx, 1.0 - alpha / m, bound),
                                  counted=x in counted))
    used = [r for r in records if r.counted]
    missing = tuple(x for x in starts if x not in counts)
    notes: list[str] = []
    if used:
        worst = min(used, key=lambda r: r.lower)
        lo, worst_state = worst.lower, worst.state
        up = min(r.upper for r in used)
    else:
        lo, worst_state, up = 0.0, None, 1.0
    if missing:
        lo, worst_state = 0.0, None
        notes.append(f"no rollouts from entry state(s) {shown_states(missing)}: lower bound 0")
    ignored = [r.state for r in records if not r.counted and r.state is not None]
    if ignored:
        notes.append(f"counts from {shown_states(ignored)} not used: the task never starts "
                     f"'{name}' there")
    return SubsystemBound(name, index, lo, up, k, n, "per-state", alpha, bound,
                          states=tuple(records), worst_state=worst_state, missing=missing,
                          note="; ".join(notes))


def _region_bound(name: str, index: int, k: int, n: int, alpha: float, bound: BoundMethod,
                  regions: tuple[str, ...], accept_pooled: bool) -> SubsystemBound:
    """The pooled bound of a subsystem with region entry conditions (see the module docstring).

    ``upper`` bounds the average, hence also the infimum (which is at most the average).
    """
    confidence = 1.0 - alpha
    average = lower_bound(k, n, confidence, bound)
    up = upper_bound(k, n, confidence, bound)
    shown = ", ".join(f"'{r}'" for r in regions)
    what = f"region entry condition{'s' if len(regions) > 1 else ''} {shown}"
    if accept_pooled:
        note = (f"counts from the {what}: lower bound on the success rate averaged over the sampled "
                "entry distribution, not on the minimum over the region's states")
    else:
        note = (f"counts from the {what} bound the success rate averaged over the sampled entry "
                "distribution; no counts cover a region's uncountably many states, so they give no "
                "bound on the minimum over entry states that Theorem 1 needs: lower bound 0")
    return SubsystemBound(name, index, average if accept_pooled else 0.0, up, k, n, "pooled", alpha, bound,
                          states=(StateBound(None, k, n, average, up),), note=note,
                          average_lower=average, entry_regions=regions)


def start_states(spec: Model) -> frozenset[State]:
    """States where the task may start a subsystem: the initial state and every listed exit state.

    A region exit condition adds its point if it is a single point; otherwise it holds
    no listed states (and, in a composable model, misses every listed entry set).
    """
    out: set[State] = {spec.initial}
    for sub in spec.subsystems:
        cond = spec.conditions[sub.exit]
        out |= cond.state_set
        only = cond.region.single_point() if cond.region is not None else None
        if only is not None:
            out.add(only)
    return frozenset(out)

