"""``hlm-check``: does a composition of the subsystems meet the task specification?

Usage: ``hlm-check MODEL.yaml [--threshold P] [--json] [--export-prism FILE]
[--instantiate [NAME=P,...]] [--synthesize [--solver exact|minlp]]
[--confidence C [--bound clopper-pearson|hoeffding]] [--storm]``

Exit status: 0 the specification holds (or no threshold was asked for; with
--synthesize: a decomposition exists; with --confidence: the certified bound
meets the threshold), 1 it does not, 2 bad input, usage, or Storm
disagreeing with us.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any, TextIO

from hlm.build import HighLevelModel, build_hlm
from hlm.errors import HLMError, ModelValidationError, ParameterError, did_you_mean
from hlm.io import format_state, load_model
from hlm_cli.common import Parser, UsageError, confidence_arg, probability_arg
from verification.rounding import lower_fixed, lower_sig, upper_fixed

AGREEMENT_TOL = 1e-9
EXIT_HOLDS, EXIT_FAILS, EXIT_ERROR = 0, 1, 2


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
        epilog="exit status: 0 holds, 1 does not hold, 2 bad input or usage")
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
    p.add_argument("--storm", action="store_true",
                   help="recompute the result with Storm and fail (exit 2) if it differs by more "
                        f"than {AGREEMENT_TOL:g}")
    return p


def _values(hlm: HighLevelModel, overrides: dict[str, float] | None) -> dict[str, float | None]:
    """The file's estimates (None where it has none) with the command line's overrides."""
    values: dict[str, float | None] = {s.name: s.estimate for s in hlm.spec.subsystems}
    for name in overrides or {}:
        if name not in hlm.index:
            raise UsageError(f"--instantiate: unknown subsystem '{name}'{did_you_mean(name, hlm.subsystems)}")
    values.update(overrides or {})
    return values


def _complete(hlm: HighLevelModel, values: dict[str, float | None]) -> dict[str, float]:
    """All success probabilities, or ParameterError naming the missing ones."""
    missing = [k for k, v in values.items() if v is None]
    if missing:
        raise ParameterError(
            f"{hlm.spec.source}: no success_prob or rollouts for {', '.join(missing)}; give them in "
            "the file or with --instantiate NAME=P")
    return {k: float(v) for k, v in values.items() if v is not None}


def _check(args: argparse.Namespace, hlm: HighLevelModel, values: dict[str, float],
           threshold: float | None) -> dict[str, Any]:
    """The default job: maximum reachability, meta-policy, verdict (and Storm's opinion)."""
    from verification.reachability import max_reach_graph

    result = max_reach_graph(hlm, values)
    position = {c: i + 1 for i, c in enumerate(hlm.route(result.policy))}
    p = hlm.params(values)
    rows = [{"name": sub.name, "entry": list(sub.entry), "exit": sub.exit, "horizon": sub.horizon,
             "p": float(p[c]), "used": c in position, "route_step": position.get(c)}
            for c, sub in enumerate(hlm.spec.subsystems)]
    check: dict[str, Any] = {
        "subsystems": rows,
        "max_probability": result.value,
        "method": "exact graph method",
        "route": list(result.route),
        "policy": result.policy_names,
        "holds": None if threshold is None else result.meets(threshold),
        "storm": None,
    }
    if args.storm:
        from verification.storm import check_hlm

        s = check_hlm(hlm, values, threshold=threshold)
        diff = max(abs(v - float(result.values[k])) for k, v in s.values.items())
        check["storm"] = {
            "max_probability": s.value, "max_difference": diff, "agrees": diff <= AGREEMENT_TOL,
            "arithmetic": "exact" if s.exact else "sound floating point",
            "policy": {hlm.states[k].label: c for k, c in s.policy.items() if c is not None},
            "holds": s.holds, "states_built": s.n_states}
    return check


def _synthesis(args: argparse.Namespace, hlm: HighLevelModel, overrides: dict[str, float] | None,
               threshold: float) -> dict[str, Any]:
    """--synthesize: the smallest subtask specifications (refined by estimates and caps)."""
    from verification.synthesis import SynthesisProblem, synthesize

    problem = SynthesisProblem.from_model(hlm, threshold, estimates=overrides)
    if args.seed_minlp and args.solver != "minlp":
        raise UsageError("--seed-minlp applies to --solver minlp only")
    options = {"seed_incumbent": True} if args.seed_minlp else {}
    result = synthesize(hlm, threshold, solver=args.solver, problem=problem, **options)
    position = {c: i + 1 for i, c in enumerate(hlm.route(result.policy))} if result.feasible else {}
    rows = []
    for c, name in enumerate(hlm.subsystems):
        rows.append({
            "name": name,
            "estimate": float(problem.lower[c]) if problem.estimated[c] else None,
            "cap": float(problem.upper[c]) if problem.capped[c] else None,
            "required": None if result.spec is None else float(result.spec[c]),
            "used": c in position, "route_step": position.get(c)})
    return {
        "status": result.status, "solver": result.solver, "message": result.describe(),
        "objective": result.objective if result.feasible else None,
        "bound": result.bound if result.feasible else None,
        "gap": result.gap if result.feasible else None,
        "route": list(result.route) if result.feasible else [],
        "predicted_probability": result.predicted if result.feasible else None,
        "best_achievable": None if result.feasible else result.predicted,
        "binding_caps": list(result.binding_caps),
        "seconds": result.seconds,
        "subsystems": rows,
    }


def _certificate(args: argparse.Namespace, hlm: HighLevelModel, threshold: float | None,
                 synthesis: dict[str, Any] | None) -> dict[str, Any]:
    """--confidence: per-subsystem confidence bounds and the certified task bound (Theorem 1)."""
    from verification.certify import certify_hlm, successes_needed

    cert = certify_hlm(hlm, args.confidence, args.bound, accept_pooled=args.accept_pooled)
    rows = [{"name": b.name, "scope": b.scope, "successes": b.successes, "trials": b.trials,
             "alpha": b.alpha, "lower": b.lower, "upper": b.upper,
             "worst_state": None if b.worst_state is None else format_state(b.worst_state),
             "used": b.name in cert.route, "note": b.note} for b in cert.subsystems]
    doc: dict[str, Any] = {
        "value": cert.value, "confidence": cert.confidence, "bound": cert.bound, "split": cert.split,
        "alpha_share": cert.alpha_share, "covered": list(cert.covered), "route": list(cert.route),
        "statement": cert.statement, "kind": cert.kind, "notes": list(cert.notes), "subsystems": rows,
        "pooled": list(cert.pooled), "value_with_pooled": cert.value_with_pooled,
        "certified": None if threshold is None else cert.holds(threshold),
        "successes_needed": None,
    }
    if synthesis is not None and synthesis["status"] != "infeasible":
        needed: dict[str, Any] = {}
        for r in synthesis["subsystems"]:
            if not r["used"]:
                continue
            per_state = successes_needed(cert, r["name"], r["required"], cap=r["cap"], anytime=True)
            needed[r["name"]] = {
                "spec": r["required"],
                "states": [{"state": None if x is None else format_state(x), "more": m}
                           for x, m in per_state]}
        doc["successes_needed"] = needed
    return doc


def _report(args: argparse.Namespace, hlm: HighLevelModel, out: TextIO) -> int:
    spec = hlm.spec
    threshold = args.threshold if args.threshold is not None else spec.threshold
    if args.synthesize and threshold is None:
        raise UsageError("--synthesize needs a threshold: give --threshold P or threshold: in the file")
    values = _values(hlm, args.instantiate)
    export_paths = None
    if args.export_prism:
        from verification.prism import to_prism

        params = None if args.instantiate is None else _complete(hlm, values)
        try:
            export_paths = to_prism(hlm, params, threshold=threshold).write(args.export_prism)
        except OSError as exc:
            raise UsageError(f"cannot write {args.export_prism}: {exc.strerror or exc}") from None
    missing = [k for k, v in values.items() if v is None]
    if missing and not args.synthesize:
        _complete(hlm, values)  # raises, naming them
    inner = sum(1 for s in hlm.states if s.kind == "inner")
    doc: dict[str, Any] = {
        "model": spec.name, "file": spec.source,
        "hlm": {"states": hlm.n_states, "inner_states": inner, "subsystems": len(hlm.subsystems),
                "initial": hlm.states[hlm.initial].label},
        "target": spec.target,
        "threshold": threshold,
        "check": None if missing else _check(args, hlm, _complete(hlm, values), threshold),
        "not_checked": missing,
        "synthesis": (_synthesis(args, hlm, args.instantiate, threshold)
                      if args.synthesize and threshold is not None else None),
        "export": None if export_paths is None else {"model": str(export_paths[0]),
                                                    "properties": str(export_paths[1])},
        "certificate": None,
    }
    if args.confidence is not None:
        doc["certificate"] = _certificate(args, hlm, threshold, doc["synthesis"])
    if args.json:
        out.write(json.dumps(doc, indent=2) + "\n")
    else:
        _print_text(doc, out)
    check, synthesis = doc["check"], doc["synthesis"]
    storm = None if check is None else check["storm"]
    if storm is not None and not storm["agrees"]:
        print(f"hlm-check: error: Storm disagrees: ours {check['max_probability']!r}, "
              f"Storm {storm['max_probability']!r} (largest difference over all states "
              f"{storm['max_difference']:.3g} > {AGREEMENT_TOL:g})", file=sys.stderr)
        return EXIT_ERROR
    certificate = doc["certificate"]
    if certificate is not None and certificate["certified"] is False:
        return EXIT_FAILS
    if synthesis is not None:
        return EXIT_HOLDS if synthesis["status"] != "infeasible" else EXIT_FAILS
    if certificate is not None:
        return EXIT_HOLDS
    return EXIT_FAILS if check is not None and check["holds"] is False else EXIT_HOLDS


def _fmt(x: float | None, width: int = 8) -> str:
    return f"{'-':>{width}}" if x is None else f"{x:>{width}.4f}"


def _print_text(doc: dict[str, Any], out: TextIO) -> None:
    h = doc["hlm"]
    w = out.write
    w(f"model {doc['model']} ({doc['file']}): {h['subsystems']} subsystems, HLM of {h['states']} states "
      f"({h['inner_states']} inner, goal, fail)\n\n")
    check, synthesis, target = doc["check"], doc["synthesis"], doc["target"]
    if check is not None:
        rows = check["subsystems"]
        cond = [f"{'+'.join(r['entry'])} -> {r['exit']}" for r in rows]
        nw = max(9, *(len(r["name"]) for r in rows))
        cw = max(12, *(len(c) for c in cond))
        w(f"{'subsystem':<{nw}}  {'entry -> exit':<{cw}}  {'p used':>8}  meta-policy\n")
        for r, c in zip(rows, cond, strict=True):
            used = f"used (step {r['route_step']})" if r["used"] else ""
            w(f"{r['name']:<{nw}}  {c:<{cw}}  {r['p']:>8.4f}  {used}".rstrip() + "\n")
        w(f"\nmaximum probability of reaching '{target}': {check['max_probability']:.10g} "
          f"({check['method']})\n")
        route = " -> ".join(check["route"]) if check["max_probability"] > 0 else \
            "none (no composition reaches the target)"
        w(f"route: {route}\n")
        s = check["storm"]
        if s is not None:
            verdict = "agrees" if s["agrees"] else "DISAGREES"
            w(f"storm ({s['arithmetic']}): {s['max_probability']:.10g}, largest difference over "
              f"{s['states_built']} states {s['max_difference']:.2g}: {verdict}\n")
    else:
        w(f"not checked: no success estimate for {', '.join(doc['not_checked'])}\n")
    if doc["export"] is not None:
        w(f"wrote {doc['export']['model']} and {doc['export']['properties']}\n")
    if doc["threshold"] is None:
        w("no threshold given (use --threshold P): nothing to decide\n")
    elif check is not None:
        verdict = "holds" if check["holds"] else "does not hold"
        if not check["holds"] and check["max_probability"] >= doc["threshold"]:
            verdict += " (the float value rounds up to the threshold; in exact arithmetic it is below)"
        w(f"specification P(reach {target}) >= {doc['threshold']:g} with these estimates: {verdict}\n")
    if synthesis is not None:
        _print_synthesis(doc, synthesis, w)
    if doc["certificate"] is not None:
        _print_certificate(doc, doc["certificate"], w)


def _print_certificate(doc: dict[str, Any], cert: dict[str, Any], w: Any) -> None:
    rows = cert["subsystems"]
    nw = max(9, *(len(r["name"]) for r in rows))
    w(f"\ncertificate from rollout counts ({cert['bound']} bounds, confidence {cert['confidence']:g}; "
      f"alpha split ({cert['split']}) over {len(cert['covered'])} subsystems with counts that a route "
      f"could use, {cert['alpha_share']:.3g} each):\n\n")
    w(f"{'subsystem':<{nw}}  {'scope':<9}  {'counts':>11}  {'lower':>8}  {'upper':>8}  meta-policy\n")
    for r in rows:
        counts = f"{r['successes']}/{r['trials']}" if r["trials"] else "-"
        used = "used" if r["used"] else ""
        w(f"{r['name']:<{nw}}  {r['scope']:<9}  {counts:>11}  {lower_fixed(r['lower']):>8}  "
          f"{upper_fixed(r['upper']):>8}  {used}".rstrip() + "\n")
    rejected = cert["value_with_pooled"] is not None
    notes = [f"{r['name']}: {r['note']}" for r in rows
             if r["note"] and not (rejected and r["scope"] == "pooled")] + cert["notes"]
    for note in notes:
        w(f"  note: {note}\n")
    route = " -> ".join(cert["route"]) if cert["value"] > 0 else "none"
    target = f"P(reach {doc['target']})"
    w(f"\ncertified: {cert['statement'].replace('P(task)', target)} "
      f"(meta-policy optimal for the lower bounds, route: {route})\n")
    if rejected:
        names = ", ".join(cert["pooled"])
        w(f"pooled counts ({names}) certify nothing: they bound a success rate averaged over the "
          "distribution the rollouts' entry states were drawn from, not the minimum over entry states "
          "that Theorem 1 needs (lower bound 0); per-state counts certify the minimum, and "
          f"--accept-pooled would state {target} >= {lower_sig(cert['value_with_pooled'])} for entry "
          "with that distribution only\n")
    if cert["certified"] is not None:
        verdict = "certified" if cert["certified"] else "not certified"
        w(f"specification P(reach {doc['target']}) >= {doc['threshold']:g}: {verdict}\n")
    if cert["successes_needed"]:
        w("\nmore consecutive successful rollouts to certify each used subsystem's specification, "
          "then certify all the counts with --bound anytime (valid however you decided to go on):\n")
        for name, need in cert["successes_needed"].items():
            parts = [("" if st["state"] is None else f"from {st['state']}: ")
                     + ("impossible" if st["more"] is None else str(st["more"])) for st in need["states"]]
            w(f"  {name} (p >= {need['spec']:.4f}): {'; '.join(parts)}\n")


def _print_synthesis(doc: dict[str, Any], syn: dict[str, Any], w: Any) -> None:
    rows = syn["subsystems"]
    nw = max(9, *(len(r["name"]) for r in rows))
    w(f"\nsubtask specifications for P(reach {doc['target']}) >= {doc['threshold']:g} "
      f"({syn['solver']} solver, {syn['seconds'] * 1000:.1f} ms): {syn['message']}\n\n")
    w(f"{'subsystem':<{nw}}  {'estimate':>8}  {'cap':>8}  {'required':>8}  meta-policy\n")
    for r in rows:
        used = f"used (step {r['route_step']})" if r["used"] else ""
        w(f"{r['name']:<{nw}}  {_fmt(r['estimate'])}  {_fmt(r['cap'])}  {_fmt(r['required'])}  "
          f"{used}".rstrip() + "\n")
    if syn["status"] == "infeasible":
        caps = ", ".join(syn["binding_caps"]) or "none"
        w(f"\nno specification meets {doc['threshold']:g}: the best achievable probability under the "
          f"caps is {syn['best_achievable']:.10g} (binding caps: {caps})\n")
    else:
        w(f"\nroute: {' -> '.join(syn['route'])}\n")
        w(f"predicted probability of reaching '{doc['target']}' with the specifications met: "
          f"{syn['predicted_probability']:.10g}\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``hlm-check``; returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
        hlm = build_hlm(load_model(args.model))
        return _report(args, hlm, sys.stdout)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except ModelValidationError as exc:
        for problem in exc.problems:
            print(f"hlm-check: error: {problem}", file=sys.stderr)
        return EXIT_ERROR
    except HLMError as exc:
        print(f"hlm-check: error: {exc}", file=sys.stderr)
        return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
