"""Task decomposition: :func:`synthesize` hands a decomposition problem to a global solver.

The problem (the paper's equations (1)-(8)) and the result type are in
:mod:`verification.synthesis_problem`; the solvers are
:mod:`verification.exact_synthesis` (``exact``, structural, the default) and
:mod:`verification.mccormick` (``minlp``, McCormick spatial branch-and-bound
with HiGHS). An unknown solver name is an error that lists the valid ones.
"""

from __future__ import annotations

from typing import Any, Literal

from hlm.build import HighLevelModel
from hlm.errors import ParameterError, did_you_mean
from verification.exact_synthesis import solve_exact
from verification.mccormick import solve_branch_and_bound
from verification.synthesis_problem import SynthesisProblem, SynthesisResult, synthesis_model

__all__ = ["SOLVERS", "Solver", "SynthesisProblem", "SynthesisResult", "synthesis_model", "synthesize"]

Solver = Literal["exact", "minlp"]
SOLVERS: tuple[Solver, ...] = ("exact", "minlp")


def synthesize(hlm: HighLevelModel, threshold: float, *, solver: Solver = "exact",
               problem: SynthesisProblem | None = None, **options: Any) -> SynthesisResult:
    """Decompose the task: the smallest specifications that admit a satisfying meta-policy.

    Args:
        hlm: The HLM; its file's estimates and caps refine the problem.
        threshold: The task's required probability.
        solver: ``exact`` (structural, default) or ``minlp`` (McCormick
            branch-and-bound with HiGHS).
        problem: Solve this problem instead of the model file's.
        **options: Passed to the solver (tolerances, limits).
    """
    if solver not in SOLVERS:
        raise ParameterError(f"unknown solver '{solver}'{did_you_mean(str(solver), SOLVERS)}; "
                             f"expected one of {', '.join(SOLVERS)}")
    prob = problem if problem is not None else SynthesisProblem.from_model(hlm, threshold)
    if solver == "exact":
        return solve_exact(prob, **options)
    return solve_branch_and_bound(prob, **options)
