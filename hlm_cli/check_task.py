"""``hlm-check`` on a model whose task is a formula (``task:``): the product with its automaton.

The labelled HLM (:mod:`hlm.labelled`) and its product with the formula's automaton
(:mod:`verification.product`) give the task's maximum probability and an optimal meta-policy,
which has memory (the automaton state): printed as a table of (HLM state, automaton state) ->
subsystem over the product states the policy can visit, and as the route it takes while every
subsystem succeeds. ``--export-prism`` writes the labelled HLM with the formula's atoms as labels
and ``Pmax=? [ FORMULA ]``; ``--storm`` checks that export with Storm's LTL engine and fails
(exit 2) where the values differ by more than :data:`hlm_cli.check_report.AGREEMENT_TOL`.

``--synthesize`` decomposes the task on the product with shared parameters
(:mod:`verification.task_synthesis`: ``--solver exact``, the default, is the label search of
:mod:`verification.task_exact_synthesis`; ``--solver minlp`` the McCormick branch-and-bound);
``--confidence`` certifies it from the file's counts and exact values on the product
(:mod:`verification.task_certify`).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, TextIO

import numpy as np

from hlm.errors import ParameterError
from hlm.labelled import LabelledHLM, build_labelled_hlm
from hlm.model import Model
from hlm_cli.check_draw import draw_task
from hlm_cli.check_render import print_subsystems
from hlm_cli.check_report import AGREEMENT_TOL, EXIT_ERROR, EXIT_FAILS, EXIT_HOLDS
from hlm_cli.common import UsageError, file_values
from verification.certify import Certificate
from verification.prism import labelled_to_prism
from verification.product import Product, TaskResult, build_product, check_task
from verification.rounding import beside_fixed, lower_fixed, nearest_fixed, upper_fixed
from verification.storm import StormTaskResult, check_labelled
from verification.synthesis_problem import model_bounds
from verification.task_certify import certify_task
from verification.task_synthesis import TaskSynthesisResult, synthesize_task


def _report_doc(model: Model, hlm: LabelledHLM, result: TaskResult | None, missing: list[str],
                threshold: float | None, storm: StormTaskResult | None,
                export: tuple[str, str] | None) -> dict[str, Any]:
    task = hlm.task
    prod = result.product if result is not None else None
    doc: dict[str, Any] = {
        "model": model.name, "file": model.source,
        "task": {"text": task.text, "formula": task.formula, "atoms": list(task.atoms),
                 "class": "guarantee" if task.mp_class == "G" else "guarantee and safety",
                 "automaton_states": task.automaton.n_states},
        "hlm": {"states": hlm.n_states, "inner_states": sum(s.kind == "inner" for s in hlm.states),
                "absorbing_states": sum(s.kind == "end" for s in hlm.states),
                "subsystems": len(hlm.subsystems)},
        "product_states": prod.n_states if prod is not None else None,
        "threshold": threshold, "not_checked": missing, "check": None, "storm": None,
        "export": None if export is None else {"model": export[0], "properties": export[1]},
    }
    if result is not None and prod is not None:
        route = [hlm.subsystems[c] for c in result.route()]
        step: dict[str, int] = {}
        for k, name in enumerate(route, 1):
            step.setdefault(name, k)
        doc["check"] = {
            "max_probability": result.value, "lower": float(result.lower[0]), "upper": float(result.upper[0]),
            "method": ("graph method on the product (Dijkstra: no failure satisfies the task)"
                       if result.method == "graph" else "sound interval iteration on the product"),
            "subsystems": [{"name": s.name, "entry": list(s.entry), "exit": s.exit, "avoid": s.avoid,
                            "p": float(result.params[c]), "used": s.name in step,
                            "route_step": step.get(s.name)} for c, s in enumerate(model.subsystems)],
            "policy": [{"hlm_state": hlm.states[s].label, "hlm_index": s, "automaton_state": q,
                        "subsystem": hlm.subsystems[c]} for s, q, c in result.policy_table()],
            "route": route,
            "holds": None if threshold is None else result.holds(threshold),
        }
    if storm is not None and result is not None:
        diff = abs(storm.value - result.value)
        doc["storm"] = {"max_probability": storm.value, "difference": diff, "agrees": diff <= AGREEMENT_TOL,
                        "holds": storm.holds, "states_built": storm.n_states,
                        "arithmetic": "exact" if storm.exact else "sound floating point"}
    return doc


def _print(doc: dict[str, Any], out: TextIO) -> None:
    w = out.write
    t, h = doc["task"], doc["hlm"]
    w(f"model {doc['model']} ({doc['file']}): {h['subsystems']} subsystems, task {t['formula']} "
      f"(co-safe: {t['class']}; automaton of {t['automaton_states']} states)\n")
    product = f"; product of {doc['product_states']} states" if doc["product_states"] is not None else ""
    w(f"labelled HLM of {h['states']} states ({h['inner_states']} inner, {h['absorbing_states']} absorbing, "
      f"fail){product}\n\n")
    check = doc["check"]
    if check is None:
        w(f"not checked: no success estimate for {', '.join(doc['not_checked'])}\n")
    else:
        print_subsystems(check["subsystems"], w)
        bounds = "" if check["lower"] == check["upper"] else \
            f"; sound bounds [{check['lower']:.12g}, {check['upper']:.12g}]"
        w(f"\nmaximum probability of the task: {check['max_probability']:.10g} ({check['method']}{bounds})\n")
        if check["policy"]:
            w("meta-policy with memory, on the product states it can visit:\n")
            hw = max(9, *(len(p["hlm_state"]) for p in check["policy"]))
            w(f"  {'HLM state':<{hw}}  automaton  subsystem\n")
            for p in check["policy"]:
                w(f"  {p['hlm_state']:<{hw}}  {'q' + str(p['automaton_state']):>9}  {p['subsystem']}\n")
        route = " -> ".join(check["route"]) if check["route"] else "none"
        if check["max_probability"] == 0:
            route = "none (no composition satisfies the task)"
        w(f"route (while every subsystem succeeds): {route}\n")
        s = doc["storm"]
        if s is not None:
            verdict = "agrees" if s["agrees"] else "DISAGREES"
            w(f"storm ({s['arithmetic']}, LTL on the exported model, {s['states_built']} states): "
              f"{s['max_probability']:.10g}, difference {s['difference']:.2g}: {verdict}\n")
    if doc["export"] is not None:
        w(f"wrote {doc['export']['model']} and {doc['export']['properties']}\n")
    if doc.get("synthesis") is not None:
        _print_synthesis(doc["synthesis"], w)
    if doc.get("certificate") is not None:
        _print_certificate(doc["certificate"], w)
    if doc["threshold"] is None:
        w("no threshold given (use --threshold P): nothing to decide\n")
    elif check is not None and doc.get("synthesis") is None and doc.get("certificate") is None:
        verdict = "holds" if check["holds"] else "does not hold"
        w(f"specification P(task) >= {float(doc['threshold'])!r} with these estimates: {verdict}\n")


def task_report(args: argparse.Namespace, model: Model, out: TextIO) -> int:
    """``hlm-check`` on a ``task:`` model; returns the exit status."""
    hlm = build_labelled_hlm(model)
    threshold = args.threshold if args.threshold is not None else model.threshold
    if args.synthesize and threshold is None:
        raise UsageError("--synthesize needs a threshold: give --threshold P or threshold: in the file")
    values = file_values(hlm, args.instantiate)
    missing = [k for k, v in values.items() if v is None]
    export = None
    if args.export_prism:
        if args.instantiate is not None and missing:
            raise UsageError(f"--instantiate: no success estimate for {', '.join(missing)}; give NAME=P")
        params = None if args.instantiate is None else {k: v for k, v in values.items() if v is not None}
        try:
            paths = labelled_to_prism(hlm, params, threshold=threshold).write(args.export_prism)
        except OSError as exc:
            raise UsageError(f"cannot write {args.export_prism}: {exc.strerror or exc}") from None
        export = (str(paths[0]), str(paths[1]))
    built: list[Product] = []

    def product() -> Product:  # built once, when a step needs it
        if not built:
            built.append(build_product(hlm))
        return built[0]

    synthesis = None
    if args.synthesize and threshold is not None:
        if getattr(args, "seed_minlp", False):
            raise UsageError("--seed-minlp seeds the minlp from the structural exact solver of target: "
                             "models; a task: model's solvers are independent (--solver exact or minlp)")
        lower, upper, capped, estimated = model_bounds(model, hlm.subsystems, estimates=args.instantiate)
        synthesis = synthesize_task(product(), threshold, lower, upper, capped,
                                    time_limit=args.time_limit, solver=getattr(args, "solver", "exact"))
    cert = None
    if args.confidence is not None:
        cert = certify_task(product(), args.confidence, args.bound, accept_pooled=args.accept_pooled)
    result = storm = None
    if not missing:
        complete = {k: v for k, v in values.items() if v is not None}
        result = check_task(product(), complete)
        if args.storm:
            storm = check_labelled(hlm, complete, threshold=threshold)
    elif args.storm or (export is None and synthesis is None and cert is None):
        raise ParameterError(f"{model.source}: no success_prob, exact_values or rollouts for "
                             f"{', '.join(missing)}; give them in the file or with --instantiate NAME=P")
    doc = _report_doc(model, hlm, result, missing, threshold, storm, export)
    doc["synthesis"] = None if synthesis is None else _synthesis_doc(hlm, synthesis, estimated)
    doc["certificate"] = None if cert is None else _certificate_doc(cert, threshold)
    if args.json:
        out.write(json.dumps(doc, indent=2) + "\n")
    else:
        _print(doc, out)
    draw_task(args, hlm, result, synthesis, out)
    if doc["storm"] is not None and not doc["storm"]["agrees"]:
        print(f"hlm-check: error: Storm disagrees: ours {doc['check']['max_probability']!r}, Storm "
              f"{doc['storm']['max_probability']!r} (difference {doc['storm']['difference']:.3g} > "
              f"{AGREEMENT_TOL:g})", file=sys.stderr)
        return EXIT_ERROR
    if cert is not None and threshold is not None and not cert.holds(threshold):
        return EXIT_FAILS
    if synthesis is not None:
        return EXIT_FAILS if synthesis.status == "infeasible" else EXIT_HOLDS
    check = doc["check"]
    if check is not None and check["holds"] is False:
        return EXIT_FAILS
    return EXIT_HOLDS


def _synthesis_doc(hlm: LabelledHLM, r: TaskSynthesisResult, estimated: np.ndarray) -> dict[str, Any]:
    route = [hlm.subsystems[c] for c in r.check.route()]
    spec = r.spec
    return {
        "status": r.status, "solver": ("exact" if r.solver == "exact" else "minlp")
        + " on the product (shared parameters)",
        "objective": r.objective, "bound": r.bound, "gap": r.gap, "seconds": r.seconds, "nodes": r.nodes,
        "threshold": r.threshold, "route": route, "predicted": r.check.value,
        "binding_caps": list(r.binding_caps),
        "subsystems": [{"name": n, "estimate": float(r.lower[c]) if estimated[c] else None,
                        "cap": float(r.upper[c]) if r.capped[c] else None,
                        "required": None if spec is None else float(spec[c]),
                        "used": n in route} for c, n in enumerate(hlm.subsystems)],
    }


def _print_synthesis(syn: dict[str, Any], w: Any) -> None:
    head = (f"\nsubtask specifications for P(task) >= {float(syn['threshold'])!r} ({syn['solver']}, "
            f"{syn['seconds']:.3g} s, {syn['nodes']} "
            f"{'labels' if syn['solver'].startswith('exact') else 'nodes'}): ")
    if syn["status"] == "infeasible":
        caps = ", ".join(syn["binding_caps"]) or "none"
        w(head + f"infeasible: under the caps the best is {syn['predicted']:.10g}; binding caps: {caps}\n")
        return
    proven = "optimal" if syn["status"] == "optimal" else "not proven optimal (time or node limit)"
    w(head + f"{proven}: objective {syn['objective']:.8g}, gap {syn['gap']:.2g}\n\n")
    rows = syn["subsystems"]
    nw = max(9, *(len(r["name"]) for r in rows))
    w(f"{'subsystem':<{nw}}  {'estimate':>8}  {'cap':>8}  {'required':>8}\n")
    for r in rows:
        est = _fmt(r["estimate"])
        cap = "-" if r["cap"] is None else _up(r["cap"], r["estimate"])
        req = "-" if r["required"] is None else _up(r["required"], r["estimate"])
        w(f"{r['name']:<{nw}}  {est:>8}  {cap:>8}  {req:>8}" + ("  used" if r["used"] else "") + "\n")
    w("\nestimate: to nearest; cap, required: rounded up, and printed as the estimate where equal to it\n")
    w(f"route: {' -> '.join(syn['route'])}\n")
    w(f"predicted probability of the task with the specifications met: {syn['predicted']:.10g}\n")


def _certificate_doc(cert: Certificate, threshold: float | None) -> dict[str, Any]:
    return {
        "value": cert.value, "kind": cert.kind, "statement": cert.statement, "confidence": cert.confidence,
        "bound": cert.bound_method, "split": cert.split, "covered": list(cert.covered),
        "alpha_share": cert.alpha_share, "route": list(cert.route), "notes": list(cert.notes),
        "value_with_pooled": cert.value_with_pooled,
        "threshold": threshold, "holds": None if threshold is None else cert.holds(threshold),
        "subsystems": [{"name": b.name, "successes": b.successes, "trials": b.trials, "lower": b.lower,
                        "scope": b.scope, "note": b.note} for b in cert.subsystems],
    }


def _print_certificate(cert: dict[str, Any], w: Any) -> None:
    share = f", {cert['alpha_share']:.3g} of error each" if cert["covered"] else ""
    w(f"\ncertificate on the product ({cert['bound']}, {cert['split']} over {len(cert['covered'])} "
      f"subsystems{share}):\n")
    rows = cert["subsystems"]
    nw = max(9, *(len(r["name"]) for r in rows))
    w(f"{'subsystem':<{nw}}  {'counts':>11}  {'lower':>8}  scope\n")
    for r in rows:
        counts = f"{r['successes']}/{r['trials']}" if r["trials"] else "-"
        note = f" ({r['note']})" if r["note"] else ""
        w(f"{r['name']:<{nw}}  {counts:>11}  {lower_fixed(r['lower']):>8}  {r['scope']}{note}\n")
    w("\nlower: rounded down\n")
    for note in cert["notes"]:
        w(f"note: {note}\n")
    route = " -> ".join(cert["route"]) or "none"
    w(f"certificate: {cert['statement']}; route {route}\n")
    if cert["value_with_pooled"] is not None:
        w("with pooled counts accepted (--accept-pooled, a weaker statement): "
          f"{cert['value_with_pooled']:.6g}\n")
    if cert["threshold"] is not None:
        verdict = "meets" if cert["holds"] else "does not meet"
        w(f"certificate {verdict} T = {float(cert['threshold'])!r}\n")


def _up(x: float, estimate: float | None) -> str:
    return upper_fixed(x) if estimate is None else beside_fixed(x, "up", estimate, "nearest")


def _fmt(x: float | None) -> str:
    return "-" if x is None else nearest_fixed(x)
