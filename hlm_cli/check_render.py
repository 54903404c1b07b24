"""``hlm-check``'s output: the JSON view of a :class:`~hlm_cli.check_report.CheckReport` and its text.

The JSON view is built from the report's result objects; the text is rendered from the JSON view, so
the two always say the same. Lower bounds print rounded down, upper bounds, caps and requirements
up, estimates to nearest; a cap or requirement equal to the estimate beside it prints the
estimate's digits, and a subsystem whose lower and upper bounds coincide (an exact value) prints
that value to nearest in both columns (:mod:`verification.rounding`).
"""

from __future__ import annotations

from typing import Any, TextIO

from hlm.errors import HLMError
from hlm.io import format_state
from hlm.library import load_library, sha256_of
from hlm_cli.check_report import CheckReport
from verification.rounding import beside_fixed, bounds_fixed, lower_sig, nearest_fixed, upper_fixed


def _check_json(report: CheckReport) -> dict[str, Any] | None:
    result, hlm = report.reachability, report.hlm
    if result is None:
        return None
    position = {c: i + 1 for i, c in enumerate(hlm.route(result.policy))}
    rows = [{"name": sub.name, "entry": list(sub.entry), "exit": sub.exit, "avoid": sub.avoid,
             "horizon": sub.horizon, "p": float(result.params[c]), "used": c in position,
             "route_step": position.get(c)}
            for c, sub in enumerate(hlm.model.subsystems)]
    storm = None
    if report.storm is not None:
        s = report.storm.result
        storm = {"max_probability": s.value, "max_difference": report.storm.max_difference,
                 "agrees": report.storm.agrees,
                 "arithmetic": "exact" if s.exact else "sound floating point",
                 "policy": {hlm.states[k].label: c for k, c in s.policy.items() if c is not None},
                 "holds": s.holds, "states_built": s.n_states}
    return {"subsystems": rows, "max_probability": result.value, "method": "exact graph method",
            "route": list(result.route), "policy": result.policy_names, "holds": report.holds,
            "storm": storm}


def _synthesis_json(report: CheckReport) -> dict[str, Any] | None:
    result, problem, hlm = report.synthesis, report.problem, report.hlm
    if result is None or problem is None:
        return None
    position = {c: i + 1 for i, c in enumerate(hlm.route(result.policy))} if result.feasible else {}
    rows = [{"name": name,
             "estimate": float(problem.lower[c]) if problem.estimated[c] else None,
             "cap": float(problem.upper[c]) if problem.capped[c] else None,
             "required": None if result.spec is None else float(result.spec[c]),
             "used": c in position, "route_step": position.get(c)}
            for c, name in enumerate(hlm.subsystems)]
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


def _certificate_json(report: CheckReport) -> dict[str, Any] | None:
    cert = report.certificate
    if cert is None:
        return None
    rows = [{"name": b.name, "scope": b.scope, "successes": b.successes, "trials": b.trials,
             "alpha": b.alpha, "lower": b.lower, "upper": b.upper,
             "worst_state": None if b.worst_state is None else format_state(b.worst_state),
             "used": b.name in cert.route, "note": b.note, "entry_regions": list(b.entry_regions)}
            for b in cert.subsystems]
    needed = None
    if report.successes_needed is not None:
        needed = {name: {"spec": spec,
                         "states": [{"state": None if x is None else format_state(x), "more": m}
                                    for x, m in per_state]}
                  for name, (spec, per_state) in report.successes_needed.items()}
    return {
        "value": cert.value, "confidence": cert.confidence, "bound": cert.bound_method, "split": cert.split,
        "alpha_share": cert.alpha_share, "covered": list(cert.covered), "route": list(cert.route),
        "statement": cert.statement, "kind": cert.kind, "notes": list(cert.notes), "subsystems": rows,
        "pooled": list(cert.pooled), "value_with_pooled": cert.value_with_pooled,
        "certified": report.certified, "successes_needed": needed,
    }


def _libraries_json(report: CheckReport) -> list[dict[str, Any]]:
    """Per library the model takes subsystems from: its file, the file's SHA-256, the library's
    digest over its content (where the library records one) and the subsystems whose figures are
    the library's own (this command measures nothing; it takes them as written)."""
    by_library: dict[str, dict[str, Any]] = {}
    for sub in report.hlm.model.subsystems:
        origin = sub.origin
        if origin is None:
            continue
        entry = by_library.get(origin.library)
        if entry is None:
            digest, sealed = _digest(origin.file)
            entry = by_library[origin.library] = {
                "name": origin.library, "file": origin.file, "sha256": _sha256(origin.file),
                "digest": digest, "sealed": sealed, "subsystems": []}
        entry["subsystems"].append(sub.name)
    for entry in by_library.values():
        names = ", ".join(entry["subsystems"])
        seal = "" if entry["digest"] is None else f", digest {entry['digest']}"
        if entry["sealed"] is False:
            seal += ", unsealed: written without a digest, so edits of its figures go unnoticed"
        entry["statement"] = (
            f"figures of {names} from library {entry['name']} ({entry['file']}, sha256 "
            f"{entry['sha256'] or 'unreadable'}{seal}): the library's own, not measured by this command")
    return list(by_library.values())


def _sha256(file: str) -> str | None:
    try:
        return sha256_of(file)
    except (OSError, HLMError):
        return None


def _digest(file: str) -> tuple[str | None, bool | None]:
    """The library's digest over its content and whether the file recorded it (None, None where
    this version of :mod:`hlm.library` keeps no digest)."""
    try:
        library = load_library(file)
    except (OSError, HLMError):
        return None, None
    digest = getattr(library, "digest", None)
    sealed = getattr(library, "sealed", None)
    return (digest if isinstance(digest, str) else None), (sealed if isinstance(sealed, bool) else None)


def report_json(report: CheckReport) -> dict[str, Any]:
    """The report as one JSON-ready object (``hlm-check --json``)."""
    hlm, spec = report.hlm, report.hlm.model
    inner = sum(1 for s in hlm.states if s.kind == "inner")
    return {
        "model": spec.name, "file": spec.source,
        "hlm": {"states": hlm.n_states, "inner_states": inner, "subsystems": len(hlm.subsystems),
                "initial": hlm.states[hlm.initial].label},
        "target": spec.target,
        "threshold": report.threshold,
        "libraries": _libraries_json(report),
        "check": _check_json(report),
        "not_checked": list(report.missing),
        "synthesis": _synthesis_json(report),
        "export": None if report.export is None else {"model": str(report.export[0]),
                                                     "properties": str(report.export[1])},
        "certificate": _certificate_json(report),
    }


SYNTHESIS_NOTE = ("estimate: to nearest; cap, required: rounded up, and printed as the estimate "
                  "where equal to it")
"""How the synthesis table's columns round (:mod:`verification.rounding`)."""
CERTIFICATE_NOTE = "rounding: lower down, upper up; an exact value (lower = upper) to nearest in both"
"""How the certificate table's columns round."""


def _fmt(x: float | None, width: int = 8) -> str:
    """A point value (an estimate) to nearest, or ``-``."""
    return f"{'-':>{width}}" if x is None else f"{nearest_fixed(x):>{width}}"


def _up_beside(x: float | None, estimate: float | None, width: int = 8) -> str:
    """A cap or requirement, rounded up, beside the estimate (to nearest) it is compared with:
    equal to it, it prints the estimate's digits (:func:`verification.rounding.beside_fixed`)."""
    if x is None:
        return f"{'-':>{width}}"
    text = upper_fixed(x) if estimate is None else beside_fixed(x, "up", estimate, "nearest")
    return f"{text:>{width}}"


def print_subsystems(rows: list[dict[str, Any]], w: Any) -> None:
    """The check's table: each subsystem's entry and exit (and avoid set), the p used (to nearest) and its
    route step."""
    cond = [f"{'+'.join(r['entry'])} -> {r['exit']}" + (f" avoiding {r['avoid']}" if r.get("avoid") else "")
            for r in rows]
    nw = max(9, *(len(r["name"]) for r in rows))
    cw = max(12, *(len(c) for c in cond))
    w(f"{'subsystem':<{nw}}  {'entry -> exit':<{cw}}  {'p used':>8}  meta-policy\n")
    for r, c in zip(rows, cond, strict=True):
        used = f"used (step {r['route_step']})" if r["used"] else ""
        w(f"{r['name']:<{nw}}  {c:<{cw}}  {nearest_fixed(r['p']):>8}  {used}".rstrip() + "\n")


def print_text(doc: dict[str, Any], out: TextIO) -> None:
    """The report's JSON view as text (``hlm-check`` without ``--json``)."""
    h = doc["hlm"]
    w = out.write
    w(f"model {doc['model']} ({doc['file']}): {h['subsystems']} subsystems, HLM of {h['states']} states "
      f"({h['inner_states']} inner, goal, fail)\n")
    for lib in doc["libraries"]:
        w(lib["statement"] + "\n")
    w("\n")
    check, synthesis, target = doc["check"], doc["synthesis"], doc["target"]
    if check is not None:
        print_subsystems(check["subsystems"], w)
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
    exact = [r["name"] for r in rows if r["scope"] == "exact"]
    if cert["covered"]:
        also = f"; exact values for {', '.join(exact)}" if exact else ""
        w(f"\ncertificate from rollout counts ({cert['bound']} bounds, confidence {cert['confidence']:g}; "
          f"alpha split ({cert['split']}) over {len(cert['covered'])} subsystems with counts that a route "
          f"could use, {cert['alpha_share']:.3g} each{also}):\n\n")
    elif exact:
        w(f"\ncertificate from exact per-entry-state values (of {', '.join(exact)}; no rollout counts "
          "enter it, so no confidence level applies):\n\n")
    else:
        w("\ncertificate (no rollout counts and no exact values: every lower bound is 0):\n\n")
    w(f"{'subsystem':<{nw}}  {'scope':<9}  {'counts':>11}  {'lower':>8}  {'upper':>8}  meta-policy\n")
    for r in rows:
        counts = f"{r['successes']}/{r['trials']}" if r["trials"] else "-"
        used = "used" if r["used"] else ""
        lower, upper = bounds_fixed(r["lower"], r["upper"])
        w(f"{r['name']:<{nw}}  {r['scope']:<9}  {counts:>11}  {lower:>8}  {upper:>8}  {used}".rstrip() + "\n")
    rejected = cert["value_with_pooled"] is not None
    notes = [f"{r['name']}: {r['note']}" for r in rows
             if r["note"] and not (rejected and r["scope"] == "pooled") and r["scope"] != "exact"] + \
        cert["notes"]
    for note in notes:
        w(f"  note: {note}\n")
    w(f"  {CERTIFICATE_NOTE}\n")
    route = " -> ".join(cert["route"]) if cert["value"] > 0 else "none"
    target = f"P(reach {doc['target']})"
    w(f"\ncertified: {cert['statement'].replace('P(task)', target)} "
      f"(meta-policy optimal for the lower bounds, route: {route})\n")
    if rejected:
        regional = {r["name"] for r in rows if r["entry_regions"]}
        accepting = (f"--accept-pooled would state {target} >= {lower_sig(cert['value_with_pooled'])} for "
                     "entry with that distribution only")
        listed = [n for n in cert["pooled"] if n not in regional]
        if listed:
            w(f"pooled counts ({', '.join(listed)}) certify nothing: they bound a success rate averaged "
              "over the distribution the rollouts' entry states were drawn from, not the minimum over "
              f"entry states that Theorem 1 needs (lower bound 0); per-state counts certify the minimum, "
              f"and {accepting}\n")
        region_names = [n for n in cert["pooled"] if n in regional]
        if region_names:
            w(f"counts from region entry sets ({', '.join(region_names)}) certify nothing: they bound "
              "the success rate averaged over the sampled entry distribution, not the minimum over the "
              "region's states that Theorem 1 needs (lower bound 0), and no counts cover a region's "
              f"uncountably many states; {accepting}\n")
    if cert["certified"] is not None:
        verdict = "certified" if cert["certified"] else "not certified"
        w(f"specification P(reach {doc['target']}) >= {doc['threshold']:g}: {verdict}\n")
    if cert["successes_needed"]:
        w("\nmore consecutive successful rollouts to certify each used subsystem's specification, "
          "then certify all the counts with --bound anytime (valid however you decided to go on):\n")
        regional = {r["name"] for r in rows if r["entry_regions"]}
        for name, need in cert["successes_needed"].items():
            never = ("impossible without --accept-pooled (a region entry set)" if name in regional
                     else "impossible")
            parts = [("" if st["state"] is None else f"from {st['state']}: ")
                     + (never if st["more"] is None else str(st["more"])) for st in need["states"]]
            w(f"  {name} (p >= {upper_fixed(need['spec'])}): {'; '.join(parts)}\n")


def _print_synthesis(doc: dict[str, Any], syn: dict[str, Any], w: Any) -> None:
    rows = syn["subsystems"]
    nw = max(9, *(len(r["name"]) for r in rows))
    w(f"\nsubtask specifications for P(reach {doc['target']}) >= {doc['threshold']:g} "
      f"({syn['solver']} solver, {syn['seconds'] * 1000:.1f} ms): {syn['message']}\n\n")
    w(f"{'subsystem':<{nw}}  {'estimate':>8}  {'cap':>8}  {'required':>8}  meta-policy\n")
    for r in rows:
        used = f"used (step {r['route_step']})" if r["used"] else ""
        w(f"{r['name']:<{nw}}  {_fmt(r['estimate'])}  {_up_beside(r['cap'], r['estimate'])}  "
          f"{_up_beside(r['required'], r['estimate'])}  {used}".rstrip() + "\n")
    w(f"\n{SYNTHESIS_NOTE}\n")
    if syn["status"] == "infeasible":
        caps = ", ".join(syn["binding_caps"]) or "none"
        w(f"\nno specification meets {doc['threshold']:g}: the best achievable probability under the "
          f"caps is {syn['best_achievable']:.10g} (binding caps: {caps})\n")
    else:
        w(f"\nroute: {' -> '.join(syn['route'])}\n")
        w(f"predicted probability of reaching '{doc['target']}' with the specifications met: "
          f"{syn['predicted_probability']:.10g}\n")
