"""``hlm-check``: does a composition of the subsystems meet the task specification?

Usage: ``hlm-check MODEL.yaml [--threshold P] [--json] [--export-prism FILE]
[--instantiate [NAME=P,...]] [--synthesize [--solver exact|minlp [--seed-minlp]]]
[--confidence C [--bound clopper-pearson|hoeffding|anytime] [--accept-pooled]] [--draw FILE]
[--storm]``

The command computes result objects (:class:`CheckReport`), takes the exit
status from them and renders them at the end (:mod:`hlm_cli.check_render`).

Exit status: 0 the specification holds (or no threshold was asked for; with
--synthesize: a decomposition exists; with --confidence: the certified bound
meets the threshold), 1 it does not, 2 bad input, usage, an unreadable file,
out of memory, Storm disagreeing with us, or an internal error (any other
exception: one line naming it; ``--debug`` adds the traceback), 130
interrupted (:func:`hlm_cli.common.guarded`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any, TextIO

from hlm.build import HighLevelModel, build_hlm
from hlm.errors import ParameterError
from hlm.io import load_model
from hlm.model import State
from hlm_cli.check_draw import add_draw_argument, draw_report
from hlm_cli.check_render import print_text, report_json
from hlm_cli.check_report import AGREEMENT_TOL, CheckReport, StormComparison
from hlm_cli.check_task import task_report
from hlm_cli.common import (
    EXIT_STATUSES,
    Parser,
    UsageError,
    add_debug_argument,
    confidence_arg,
    file_values,
    guarded,
    probability_arg,
    seconds_arg,
)
from verification.certify import Certificate, certify_hlm, successes_needed
from verification.prism import to_prism
from verification.reachability import ReachabilityResult, max_reach_graph
from verification.storm import check_hlm
from verification.synthesis import SynthesisProblem, SynthesisResult, synthesize

SYNTHESIS_TIME_LIMIT_S = 60.0
"""--synthesize's default search time; the bound a hostile model file can make a solver run."""


def _overrides(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, sep, value = item.rpartition("=")
        if not sep or not name:
            raise argparse.ArgumentTypeError(f"expected NAME=P, found '{item}'")
        out[name] = probability_arg(value)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hlm-check``."""
    p = Parser(
        prog="hlm-check",
        description="Check whether a collection of RL subsystems can be composed to reach the "
                    "target with the required probability: builds the high-level model (HLM), "
                    "computes the maximum probability of reaching the target and an optimal "
                    "meta-policy, and compares it with the threshold.",
        epilog=f"exit status: {EXIT_STATUSES}; with --storm also 2 if Storm disagrees")
    p.add_argument("model", metavar="MODEL.yaml", help="model file (version 1, see README)")
    p.add_argument("--threshold", type=probability_arg, metavar="P",
                   help="required probability of reaching the target (overrides the file's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--export-prism", metavar="FILE",
                   help="write the HLM as a PRISM MDP to FILE and its properties beside it (.props)")
    p.add_argument("--instantiate", type=_overrides, nargs="?", const={}, default=None,
                   metavar="NAME=P,...",
                   help="give the exported parameters values: the file's estimates, with these "
                        "overrides (which also apply to the check); without it, the export is "
                        "parametric")
    p.add_argument("--synthesize", action="store_true",
                   help="decompose the task: the smallest subtask specifications p_c (at least each "
                        "estimate, at most each cap) that admit a meta-policy meeting the threshold; "
                        "exit 1 if none exists")
    p.add_argument("--solver", choices=("exact", "minlp"), default="exact",
                   help="--synthesize's solver: exact (structural, default) or minlp (McCormick "
                        "branch-and-bound with HiGHS)")
    p.add_argument("--time-limit", type=seconds_arg, default=SYNTHESIS_TIME_LIMIT_S, metavar="S",
                   help="seconds --synthesize's solver may search (default "
                        f"{SYNTHESIS_TIME_LIMIT_S:g}); past them it prints the best specification "
                        "found, verified to meet the threshold, as 'not proven optimal' with its "
                        "gap to the solver's lower bound")
    p.add_argument("--seed-minlp", action="store_true",
                   help="start --solver minlp from the exact solver's solution (faster; the answer is "
                        "then not independent of the exact solver, and the output says so)")
    p.add_argument("--confidence", type=confidence_arg, metavar="C",
                   help="certify the task from the file's rollout counts: per-subsystem lower "
                        "confidence bounds (union bound over the subsystems a route could use) and "
                        "the HLM evaluated at them; exit 0 only if the certified bound meets the "
                        "threshold")
    p.add_argument("--bound", choices=("clopper-pearson", "hoeffding", "anytime"),
                   default="clopper-pearson",
                   help="--confidence's one-sided bound: clopper-pearson (default) or hoeffding for a "
                        "number of rollouts fixed in advance; anytime (mixture e-values) for counts "
                        "gathered however you decided when to stop")
    p.add_argument("--accept-pooled", action="store_true",
                   help="let pooled counts over several entry states bound their subsystem by the "
                        "success rate averaged over the rollouts' entry distribution (a weaker "
                        "statement, and the output says so); default: such counts give lower bound 0")
    add_draw_argument(p)
    p.add_argument("--storm", action="store_true",
                   help="recompute the result with Storm and fail (exit 2) if it differs by more "
                        f"than {AGREEMENT_TOL:g}")
    add_debug_argument(p)
    return p


def _complete(hlm: HighLevelModel, values: dict[str, float | None]) -> dict[str, float]:
    """All success probabilities, or ParameterError naming the missing ones."""
    missing = [k for k, v in values.items() if v is None]
    if missing:
        raise ParameterError(
            f"{hlm.model.source}: no success_prob, exact_values or rollouts for {', '.join(missing)}; "
            "give them in the file or with --instantiate NAME=P (or ask what they must reach with "
            "--synthesize)")
    return {k: v for k, v in values.items() if v is not None}  # as written: exact verdicts use the decimals


def _storm(hlm: HighLevelModel, values: dict[str, float], threshold: float | None,
           result: ReachabilityResult) -> StormComparison:
    s = check_hlm(hlm, values, threshold=threshold)
    diff = max(abs(v - float(result.values[k])) for k, v in s.values.items())
    return StormComparison(s, diff)


def _synthesis(args: argparse.Namespace, hlm: HighLevelModel, threshold: float
               ) -> tuple[SynthesisProblem, SynthesisResult]:
    """--synthesize: the smallest subtask specifications (refined by estimates and caps)."""
    problem = SynthesisProblem.from_model(hlm, threshold, estimates=args.instantiate)
    if args.seed_minlp and args.solver != "minlp":
        raise UsageError("--seed-minlp applies to --solver minlp only")
    options: dict[str, Any] = {"time_limit": args.time_limit}
    if args.seed_minlp:
        options["seed_incumbent"] = True
    return problem, synthesize(hlm, threshold, solver=args.solver, problem=problem, **options)


def _needed(cert: Certificate, problem: SynthesisProblem, result: SynthesisResult
            ) -> dict[str, tuple[float, tuple[tuple[State | None, int | None], ...]]]:
    """Consecutive successes each subsystem of the specification's route needs (anytime bound)."""
    assert result.spec is not None
    out = {}
    for c in dict.fromkeys(problem.hlm.route(result.policy)):
        name = problem.hlm.subsystems[c]
        cap = float(problem.upper[c]) if problem.capped[c] else None
        spec = float(result.spec[c])
        out[name] = (spec, successes_needed(cert, name, spec, cap=cap, anytime=True))
    return out


def compute_report(args: argparse.Namespace, hlm: HighLevelModel) -> CheckReport:
    """Run every job the flags ask for and collect the result objects."""
    threshold = args.threshold if args.threshold is not None else hlm.model.threshold
    if args.synthesize and threshold is None:
        raise UsageError("--synthesize needs a threshold: give --threshold P or threshold: in the file")
    values = file_values(hlm, args.instantiate)
    export = None
    if args.export_prism:
        params = None if args.instantiate is None else _complete(hlm, values)
        try:
            export = to_prism(hlm, params, threshold=threshold).write(args.export_prism)
        except OSError as exc:
            raise UsageError(f"cannot write {args.export_prism}: {exc.strerror or exc}") from None
    missing = tuple(k for k, v in values.items() if v is None)
    if missing and not args.synthesize and args.confidence is None:
        _complete(hlm, values)  # raises, naming them (a certificate or a synthesis does without them)
    reach = storm = None
    if not missing:
        complete = _complete(hlm, values)
        reach = max_reach_graph(hlm, complete)
        if args.storm:
            storm = _storm(hlm, complete, threshold, reach)
    problem = synthesis = None
    if args.synthesize and threshold is not None:
        problem, synthesis = _synthesis(args, hlm, threshold)
    cert = needed = None
    if args.confidence is not None:
        cert = certify_hlm(hlm, args.confidence, args.bound, accept_pooled=args.accept_pooled)
        if problem is not None and synthesis is not None and synthesis.status != "infeasible":
            needed = _needed(cert, problem, synthesis)
    return CheckReport(hlm=hlm, threshold=threshold, missing=missing, reachability=reach, storm=storm,
                       problem=problem, synthesis=synthesis, certificate=cert, successes_needed=needed,
                       export=export)


def _report(args: argparse.Namespace, hlm: HighLevelModel, out: TextIO) -> int:
    report = compute_report(args, hlm)
    doc = report_json(report)
    if args.json:
        out.write(json.dumps(doc, indent=2) + "\n")
    else:
        print_text(doc, out)
    draw_report(args, report, out)
    if report.storm is not None and not report.storm.agrees:
        assert report.reachability is not None
        print(f"hlm-check: error: Storm disagrees: ours {report.reachability.value!r}, "
              f"Storm {report.storm.result.value!r} (largest difference over all states "
              f"{report.storm.max_difference:.3g} > {AGREEMENT_TOL:g})", file=sys.stderr)
    return report.exit_status()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hlm-check``; returns the exit status (:func:`hlm_cli.common.guarded`)."""
    args_list = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        args = build_parser().parse_args(args_list)
        model = load_model(args.model)
        if model.task is not None:
            return task_report(args, model, sys.stdout)
        return _report(args, build_hlm(model), sys.stdout)

    return guarded("hlm-check", args_list, body, each_problem=True)


if __name__ == "__main__":
    sys.exit(main())
