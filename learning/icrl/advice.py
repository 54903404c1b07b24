"""What to try when an ICRL run ends infeasible: computed from the caps that bind, not generic.

A run is infeasible when no meta-policy meets the threshold T with every capped
subsystem at its cap and every other subsystem at 1. The caps that bind are
those on the best route under the caps. For each of them
:func:`verification.reachability.needed_value` computes the least value that
subsystem would need, the other caps as they are, for some meta-policy to
meet T; the best achievable probability under the caps is the largest
threshold the run could still meet. Where the environment's MDP is known, every
subsystem counts at most at the best value any policy of it attains (its
*optimum*: :func:`verification.whitebox.optimal_subsystem_value`, on a
gridworld :func:`learning.envs.gridworld.optimal_values`), capped or not: a
needed value above it is reported as out of reach, never asked for, and the
subsystems whose shortfall (optimum minus cap) could lift the task come first.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from learning.core.planning import Planner
from verification.rounding import lower_sig, upper_sig

REASONS = {"n_max": "its budget is spent", "plateau": "its estimate stopped improving",
           "optimal": "no policy does better", "file": "the model file's max_success_prob"}
"""Why a subsystem was capped, in words, per cap reason."""
OPTIMUM_TOL = 1e-4
"""A subsystem whose exact value is within this of its optimum is at its optimum: ICRL caps it
there (reason ``optimal``) and trains it no further (:mod:`learning.icrl.loop`)."""


@dataclass(frozen=True)
class Cap:
    """A capped subsystem: its cap, why, and the steps it has trained.

    Attributes:
        value: The cap.
        reason: ``n_max``, ``plateau``, ``optimal`` or ``file``.
        steps: Training steps spent on its policy (a reused library's included).
        optimum: The best value any policy attains, where the MDP is known (else None).
    """

    value: float
    reason: str
    steps: int
    optimum: float | None = None


def _shown_need(planner: Planner, upper: Mapping[str, float], name: str, threshold: float,
                need: float) -> str:
    """``need`` rounded up to 4 significant digits: the shortest such value that still meets the
    threshold (bisection leaves ``need`` a hair above the least value, e.g. 0.95 + 1e-9)."""
    for text in (upper_sig(max(need - 1e-8, 0.0), 4), upper_sig(need, 4)):
        if planner.best({**upper, name: min(float(text), 1.0)}).meets(threshold):
            return text
    return upper_sig(need, 6)


def infeasible_advice(planner: Planner, threshold: float, caps: Mapping[str, Cap],
                      optima: Mapping[str, float] | None = None) -> str:
    """One sentence: the best achievable probability under ``caps``, the caps that bind, and
    what to try (which subsystem needs how much, and the most the caps allow).

    Args:
        planner: The task's high level: its HLM, or a formula's product (:mod:`learning.core.planning`).
        threshold: Its threshold T.
        caps: The capped subsystems.
        optima: The optimum of each subsystem where the MDP is known (a cap's own ``optimum``
            counts too). Subsystems without a cap count at their optimum, else at 1 (they could
            still train).

    What to try lists first the capped subsystems that alone could lift the task to T, the
    others as they are (those whose shortfall binds), with the least value each would need;
    then those that could not, however well they train, because the value they would need
    exceeds their optimum (never asking for more than it); if none could alone but all at their
    optima could, it says so and names the largest shortfalls.
    """
    best_of = {n: float(v) for n, v in (optima or {}).items()}
    best_of.update({n: float(c.optimum) for n, c in caps.items() if c.optimum is not None})
    reach = {n: min(1.0, best_of.get(n, 1.0)) for n in planner.subsystems}
    upper = {n: caps[n].value if n in caps else reach[n] for n in planner.subsystems}
    best = planner.best(upper)
    route = best.route
    binding = [n for n in route if n in caps and caps[n].value < 1.0]
    where = f" (route {' -> '.join(route)})" if route else " (no route reaches the target)"
    parts = [f"under the caps the best achievable probability is {upper_sig(best.value, 4)} < "
             f"{threshold:g}{where}"]
    if binding:
        parts.append("binding caps: " + ", ".join(
            f"{n} at {upper_sig(caps[n].value, 4)} ({REASONS.get(caps[n].reason, caps[n].reason)}"
            + (f", {caps[n].steps:,} steps" if caps[n].reason == "n_max" else "") + ")" for n in binding))
    most = planner.best(reach)
    tries: list[str] = []
    beyond: list[str] = []
    at_optimum: list[str] = []
    order = sorted(caps, key=lambda n: route.index(n) if n in route else len(route))
    for name in order:
        cap = caps[name]
        need = planner.needed(upper, name, threshold)
        if need is not None and need <= cap.value:
            continue
        optimum = best_of.get(name)
        if need is None or (optimum is not None and need > optimum):
            if optimum is not None and cap.value >= optimum - OPTIMUM_TOL:
                at_optimum.append(f"{name} (optimum {upper_sig(optimum, 4)})")
            elif optimum is not None:
                beyond.append(f"{name} alone cannot lift it: no policy of it reaches more than "
                              f"{upper_sig(optimum, 4)} (now {upper_sig(cap.value, 4)})")
            continue
        need_text = _shown_need(planner, upper, name, threshold, need)
        if cap.reason == "optimal" and optimum is not None and optimum > cap.value:
            tries.append(f"{name} needs >= {need_text} (now {upper_sig(cap.value, 4)}, within "
                         f"{OPTIMUM_TOL:g} of its optimum {upper_sig(optimum, 4)}, so not trained further)")
        elif cap.reason == "n_max":
            tries.append(f"a larger n_max (--n-max): {name} needs >= {need_text} (now "
                         f"{upper_sig(cap.value, 4)})")
        else:
            tries.append(f"{name} needs >= {need_text} (now {upper_sig(cap.value, 4)}, "
                         f"{REASONS.get(cap.reason, cap.reason)})")
    if not tries:
        if most.meets(threshold) and best_of:
            short = sorted(((reach[n] - caps[n].value, n) for n in caps if reach[n] > caps[n].value),
                           reverse=True)
            tries.append("no single capped subsystem can lift the task to the threshold alone; at their "
                         f"optima they could (at most {lower_sig(most.value, 4)}, route "
                         f"{' -> '.join(most.route)}): train several further, the largest shortfalls first: "
                         + ", ".join(f"{n} (now {upper_sig(caps[n].value, 4)}, at most "
                                     f"{upper_sig(reach[n], 4)})" for _, n in short))
        elif best_of and not most.meets(threshold):
            unknown = "" if all(n in best_of for n in planner.subsystems) else " (1 where it is unknown)"
            tries.append(f"no policies meet the threshold: with every subsystem at its optimum{unknown} "
                         f"the best is {upper_sig(most.value, 4)}" + (f" (route {' -> '.join(most.route)})"
                                                                      if most.route else ""))
        else:
            tries.append("no single capped subsystem can lift the task to the threshold, however well it "
                         "trains; several must, or another route")
    tries.extend(beyond)
    if at_optimum:
        tries.append(f"{', '.join(at_optimum)} {'is' if len(at_optimum) == 1 else 'are'} at "
                     f"{'its optimum' if len(at_optimum) == 1 else 'their optima'} already")
    tries.append(f"or a threshold of at most {lower_sig(best.value, 4)} (the most these caps allow)"
                 if best.value > 0 else "the target cannot be reached at all under these caps")
    parts.append("to try (other caps as they are): " + "; ".join(tries))
    return "; ".join(parts)
