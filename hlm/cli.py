"""``hlm-check``: does a composition of the subsystems meet the task specification?

Usage: ``hlm-check MODEL.yaml [--threshold P] [--json] [--export-prism FILE]
[--instantiate [NAME=P,...]] [--storm]``

Exit status: 0 the specification holds (or no threshold was asked for),
1 it does not hold, 2 bad input, usage, or Storm disagreeing with us.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any, NoReturn, TextIO

from hlm.build import HighLevelModel, build_hlm
from hlm.errors import HLMError, ModelValidationError, ParameterError
from hlm.io import load_model

AGREEMENT_TOL = 1e-9
EXIT_HOLDS, EXIT_FAILS, EXIT_ERROR = 0, 1, 2


class UsageError(HLMError):
    """Raised when the command line is malformed."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see hlm-check --help)")


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], found '{text}'") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], found {text}")
    return value


def _overrides(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, sep, value = item.rpartition("=")
        if not sep or not name:
            raise argparse.ArgumentTypeError(f"expected NAME=P, found '{item}'")
        out[name] = _probability(value)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hlm-check``."""
    p = _Parser(
        prog="hlm-check",
        description="Check whether a collection of RL subsystems can be composed to reach the "
                    "target with the required probability: builds the high-level model (HLM), "
                    "computes the maximum probability of reaching the target and an optimal "
                    "meta-policy, and compares it with the threshold.",
        epilog="exit status: 0 holds, 1 does not hold, 2 bad input or usage")
    p.add_argument("model", metavar="MODEL.yaml", help="model file (version 1, see README)")
    p.add_argument("--threshold", type=_probability, metavar="P",
                   help="required probability of reaching the target (overrides the file's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--export-prism", metavar="FILE",
                   help="write the HLM as a PRISM MDP to FILE and its properties beside it (.props)")
    p.add_argument("--instantiate", type=_overrides, nargs="?", const={}, default=None,
                   metavar="NAME=P,...",
                   help="give the exported parameters values: the file's estimates, with these "
                        "overrides (which also apply to the check); without it, the export is "
                        "parametric")
    p.add_argument("--storm", action="store_true",
                   help="recompute the result with Storm and fail (exit 2) if it differs by more "
                        f"than {AGREEMENT_TOL:g}")
    return p


def _params(hlm: HighLevelModel, overrides: dict[str, float] | None) -> dict[str, float]:
    """The file's estimates with overrides; ParameterError names what is missing."""
    known = {s.name: s.estimate for s in hlm.spec.subsystems}
    values = {**known, **(overrides or {})}
    hlm.params({k: (0.0 if v is None else v) for k, v in values.items()})  # validates names
    missing = [k for k, v in values.items() if v is None]
    if missing:
        raise ParameterError(
            f"{hlm.spec.source}: no success_prob or rollouts for {', '.join(missing)}; give them in "
            "the file or with --instantiate NAME=P")
    return {k: float(v) for k, v in values.items() if v is not None}


def _report(args: argparse.Namespace, hlm: HighLevelModel, out: TextIO) -> int:
    from verification.reachability import max_reach_graph

    spec = hlm.spec
    threshold = args.threshold if args.threshold is not None else spec.threshold
    export_paths = None
    if args.export_prism:
        from verification.prism import to_prism

        params = None if args.instantiate is None else _params(hlm, args.instantiate)
        try:
            export_paths = to_prism(hlm, params, threshold=threshold).write(args.export_prism)
        except OSError as exc:
            raise UsageError(f"cannot write {args.export_prism}: {exc.strerror or exc}") from None
    values = _params(hlm, args.instantiate)
    result = max_reach_graph(hlm, values)
    route_idx = hlm.route(result.policy)
    position = {c: i + 1 for i, c in enumerate(route_idx)}
    holds = None if threshold is None else result.value >= threshold

    storm: dict[str, Any] | None = None
    if args.storm:
        from verification.storm import check_hlm

        s = check_hlm(hlm, values, threshold=threshold)
        diff = max(abs(v - float(result.values[k])) for k, v in s.values.items())
        storm = {"max_probability": s.value, "max_difference": diff, "agrees": diff <= AGREEMENT_TOL,
                 "arithmetic": "exact" if s.exact else "sound floating point",
                 "policy": {hlm.states[k].label: c for k, c in s.policy.items() if c is not None},
                 "holds": s.holds, "states_built": s.n_states}

    p = hlm.params(values)
    rows = []
    for c, sub in enumerate(spec.subsystems):
        rows.append({"name": sub.name, "entry": list(sub.entry), "exit": sub.exit,
                     "horizon": sub.horizon, "p": float(p[c]), "used": c in position,
                     "route_step": position.get(c)})
    inner = sum(1 for s in hlm.states if s.kind == "inner")
    doc: dict[str, Any] = {
        "model": spec.name, "file": spec.source,
        "hlm": {"states": hlm.n_states, "inner_states": inner, "subsystems": len(hlm.subsystems),
                "initial": hlm.states[hlm.initial].label},
        "subsystems": rows,
        "target": spec.target,
        "max_probability": result.value,
        "method": "exact graph method",
        "route": list(result.route),
        "policy": result.policy_names,
        "threshold": threshold,
        "holds": holds,
        "storm": storm,
        "export": None if export_paths is None else {"model": str(export_paths[0]),
                                                    "properties": str(export_paths[1])},
    }
    if args.json:
        out.write(json.dumps(doc, indent=2) + "\n")
    else:
        _print_text(doc, out)
    if storm is not None and not storm["agrees"]:
        print(f"hlm-check: error: Storm disagrees: ours {result.value!r}, Storm {storm['max_probability']!r} "
              f"(largest difference over all states {storm['max_difference']:.3g} > {AGREEMENT_TOL:g})",
              file=sys.stderr)
        return EXIT_ERROR
    return EXIT_FAILS if holds is False else EXIT_HOLDS


def _print_text(doc: dict[str, Any], out: TextIO) -> None:
    h = doc["hlm"]
    w = out.write
    w(f"model {doc['model']} ({doc['file']}): {h['subsystems']} subsystems, HLM of {h['states']} states "
      f"({h['inner_states']} inner, goal, fail)\n\n")
    cond = [f"{'+'.join(r['entry'])} -> {r['exit']}" for r in doc["subsystems"]]
    nw = max(9, *(len(r["name"]) for r in doc["subsystems"]))
    cw = max(12, *(len(c) for c in cond))
    w(f"{'subsystem':<{nw}}  {'entry -> exit':<{cw}}  {'p used':>8}  meta-policy\n")
    for r, c in zip(doc["subsystems"], cond, strict=True):
        used = f"used (step {r['route_step']})" if r["used"] else ""
        w(f"{r['name']:<{nw}}  {c:<{cw}}  {r['p']:>8.4f}  {used}\n".rstrip() + "\n")
    w(f"\nmaximum probability of reaching '{doc['target']}': {doc['max_probability']:.10g} "
      f"({doc['method']})\n")
    route = " -> ".join(doc["route"]) if doc["max_probability"] > 0 else \
        "none (no composition reaches the target)"
    w(f"route: {route}\n")
    s = doc["storm"]
    if s is not None:
        verdict = "agrees" if s["agrees"] else "DISAGREES"
        w(f"storm ({s['arithmetic']}): {s['max_probability']:.10g}, largest difference over "
          f"{s['states_built']} states {s['max_difference']:.2g}: {verdict}\n")
    if doc["export"] is not None:
        w(f"wrote {doc['export']['model']} and {doc['export']['properties']}\n")
    if doc["threshold"] is None:
        w("no threshold given (use --threshold P): nothing to decide\n")
    else:
        verdict = "holds" if doc["holds"] else "does not hold"
        w(f"specification P(reach {doc['target']}) >= {doc['threshold']:g}: {verdict}\n")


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
