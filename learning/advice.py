"""What to try when an ICRL run ends infeasible: computed from the caps that bind, not generic.

A run is infeasible when no meta-policy meets the threshold T with every capped
subsystem at its cap and every other subsystem at 1. The caps that bind are
those on the best route under the caps. For each of them
:func:`verification.reachability.needed_value` computes the least value that
subsystem would need, the other caps as they are, for some meta-policy to
meet T; the best achievable probability under the caps is the largest
threshold the run could still meet. Where the environment's MDP is known, a needed
value above the best any policy of that subsystem attains
(:func:`learning.envs.gridworld.optimal_values`) is reported as out of reach.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from hlm.build import HighLevelModel
from verification.reachability import max_reach_graph, needed_value
from verification.rounding import lower_sig, upper_sig

REASONS = {"n_max": "its budget is spent", "plateau": "its estimate stopped improving",
           "optimal": "no policy does better", "file": "the model file's max_success_prob"}
"""Why a subsystem was capped, in words, per cap reason."""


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


def _shown_need(hlm: HighLevelModel, upper: Mapping[str, float], name: str, threshold: float,
                need: float) -> str:
    """``need`` rounded up to 4 significant digits: the shortest such value that still meets the
    threshold (bisection leaves ``need`` a hair above the least value, e.g. 0.95 + 1e-9)."""
    for text in (upper_sig(max(need - 1e-8, 0.0), 4), upper_sig(need, 4)):
        if max_reach_graph(hlm, {**upper, name: min(float(text), 1.0)}).meets(threshold):
            return text
    return upper_sig(need, 6)


def infeasible_advice(hlm: HighLevelModel, threshold: float, caps: Mapping[str, Cap]) -> str:
    """One sentence: the best achievable probability under ``caps``, the caps that bind, and
    what to try (which subsystem needs how much, and the most the caps allow).

    Subsystems without a cap count at 1 (they could still train).
    """
    upper = {n: caps[n].value if n in caps else 1.0 for n in hlm.subsystems}
    best = max_reach_graph(hlm, upper)
    route = best.route
    binding = [n for n in route if n in caps and caps[n].value < 1.0]
    where = f" (route {' -> '.join(route)})" if route else " (no route reaches the target)"
    parts = [f"under the caps the best achievable probability is {upper_sig(best.value, 4)} < "
             f"{threshold:g}{where}"]
    if binding:
        parts.append("binding caps: " + ", ".join(
            f"{n} at {upper_sig(caps[n].value, 4)} ({REASONS.get(caps[n].reason, caps[n].reason)}"
            + (f", {caps[n].steps:,} steps" if caps[n].reason == "n_max" else "") + ")" for n in binding))
    tries = []
    order = sorted(caps, key=lambda n: route.index(n) if n in route else len(route))
    for name in order:
        cap = caps[name]
        need = needed_value(hlm, upper, name, threshold)
        if need is None or need <= cap.value:
            continue
        need_text = _shown_need(hlm, upper, name, threshold, need)
        if cap.optimum is not None and need > cap.optimum:
            tries.append(f"{name} would need >= {need_text}, but no policy of it reaches more than "
                         f"{upper_sig(cap.optimum, 4)}")
        elif cap.reason == "n_max":
            tries.append(f"a larger --n-max: {name} needs >= {need_text} (now {upper_sig(cap.value, 4)})")
        else:
            tries.append(f"{name} needs >= {need_text} (now {upper_sig(cap.value, 4)}, "
                         f"{REASONS.get(cap.reason, cap.reason)})")
    if not tries:
        tries.append("no single capped subsystem can lift the task to the threshold, however well it "
                     "trains; several must, or another route")
    tries.append(f"or a threshold of at most {lower_sig(best.value, 4)} (the most these caps allow)"
                 if best.value > 0 else "the target cannot be reached at all under these caps")
    parts.append("to try (other caps as they are): " + "; ".join(tries))
    return "; ".join(parts)
