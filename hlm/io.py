"""Loading model files (YAML, ``version: 1``; see DESIGN.md for the format).

A model may name its state's coordinates (``state: [x, y, vx, vy]``); its
states are then lists of that many numbers, and a condition may be a region
instead of a list of states: ``{region: [constraint, ...]}``, each
constraint ``{ball: [x, y], center: [cx, cy], radius: r}`` or
``{box: [vx], low: [l], high: [h]}`` (one coordinate may be named without a
list, and its number given without one), no coordinate in two constraints of
a region (:mod:`hlm.regions`). A model whose every subsystem is taken from a
library (``{from: LIB}``) may leave out ``conditions:``: each brings its own.

Field-level problems (syntax, unknown or missing keys, wrong types, values out
of range) raise at once with the file, the dotted path and the line. Problems
that need the whole model (names that do not resolve, per-state rollouts
outside the entry set) are collected and raised together as a
:class:`~hlm.errors.ModelValidationError`. Structural checks of the
collection (composability, the paper's assumptions) happen in
:func:`hlm.build.build_hlm`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from hlm.errors import (
    ModelFileError,
    ModelValidationError,
    UndecidableRelationError,
    UnknownNameError,
    did_you_mean,
)
from hlm.fields import (
    Doc,
    any_state,
    as_name,
    check_keys,
    check_names,
    condition,
    condition_data,
    coordinates,
    describe,
    dump_yaml,
    exact_values,
    exact_values_data,
    format_state,
    identifier,
    integer,
    name_field,
    names,
    probability,
    read_document,
    read_file_text,
    rollouts,
    rollouts_data,
    state_data,
)
from hlm.library import (
    Library,
    describe_environment,
    load_library,
    same_environment,
    sha256_field,
    subsystem_of,
)
from hlm.model import Condition, Model, Origin, Subsystem
from hlm.task import Task, parse_task

__all__ = ["FORMAT_VERSION", "dump_model", "format_state", "load_model", "model_data", "parse_model"]

FORMAT_VERSION = 1

_TOP_KEYS = {"version": True, "name": False, "state": False, "initial": True, "target": False,
             "task": False, "threshold": False, "conditions": False, "subsystems": True, "library": False}
"""The top-level keys, each with whether it is required; ``conditions`` is, unless every subsystem
is taken from a library (:func:`_conditions_raw`), and exactly one of ``target`` and ``task`` is."""
_SUBSYSTEM_KEYS = {"entry": True, "exit": True, "horizon": True, "avoid": False, "success_prob": False,
                   "rollouts": False, "max_success_prob": False, "exact_values": False}
_FROM_KEYS = {"from": True, "name": False}
_LIBRARY_KEYS = {"file": True, "sha256": True}


def _subsystem(doc: Doc, name: str, value: Any, path: str, coords: tuple[str, ...] | None) -> Subsystem:
    check_keys(doc, value, path, _SUBSYSTEM_KEYS, f"subsystem '{name}'")
    optional: dict[str, Any] = {}
    for key in ("success_prob", "max_success_prob"):
        if key in value:
            optional[key] = probability(doc, value[key], f"{path}.{key}")
    if "rollouts" in value:
        optional["rollouts"] = rollouts(doc, value["rollouts"], f"{path}.rollouts", coords)
    if "exact_values" in value:
        optional["exact_values"] = exact_values(doc, value["exact_values"], f"{path}.exact_values", coords)
    if "avoid" in value:
        optional["avoid"] = _avoid_name(doc, value["avoid"], f"{path}.avoid")
    return Subsystem(
        name=name,
        entry=names(doc, value["entry"], f"{path}.entry"),
        exit=name_field(doc, value["exit"], f"{path}.exit"),
        horizon=integer(doc, value["horizon"], f"{path}.horizon", 1, "a positive horizon"),
        **optional,
    )


def _avoid_name(doc: Doc, value: Any, path: str) -> str:
    """The ``avoid:`` field: one condition name (the set the subsystem must not enter before its exit)."""
    if not isinstance(value, str) or not value:
        more = ("; define one condition that holds every state to avoid" if isinstance(value, list) else "")
        raise doc.error(f"expected the name of the condition to avoid (text), found {describe(value)}{more}",
                        path)
    return value


def _libraries(doc: Doc, value: Any, file: str, coords: tuple[str, ...] | None) -> dict[str, Library]:
    """The ``library:`` mapping: a name per library file (paths relative to the model file).

    A library is ``NAME: FILE``, or ``NAME: {file: FILE, sha256: DIGEST}`` to pin its content
    digest (:func:`hlm.library.library_digest`): another content is refused.
    """
    if not isinstance(value, dict) or not value:
        raise doc.error("expected a mapping of library names to library files (lab: runs/lab/"
                        f"subsystems.yaml), found {describe(value)}", "library")
    folder = Path(file).parent if file != "<string>" else Path(".")
    check_names(doc, value, "library", "library name")
    out: dict[str, Library] = {}
    for name, path in value.items():
        where = f"library.{name}"
        pin = None
        if isinstance(path, dict):
            check_keys(doc, path, where, _LIBRARY_KEYS, f"library '{name}' (file and its digest)")
            rel = name_field(doc, path["file"], f"{where}.file")
            pin = sha256_field(doc, path["sha256"], f"{where}.sha256")
        else:
            rel = name_field(doc, path, where)
        lib = load_library(folder / rel)
        if pin is not None and lib.digest != pin:
            raise doc.error(f"library '{name}' ({lib.file}) has content SHA-256 {lib.digest}, this model "
                            f"pins {pin}: the library changed since the model was written", f"{where}.sha256")
        if lib.coordinates != coords and any(
                c.region is not None for s in lib.subsystems.values() for c in s.conditions):
            raise doc.error(f"library '{name}' has region conditions over state: "
                            f"{list(lib.coordinates or ())}, this model over state: {list(coords or ())}",
                            where)
        for other, seen in out.items():
            if not same_environment(seen.environment, lib.environment):
                raise doc.error(f"library '{name}' was trained on another environment than library "
                                f"'{other}' ({describe_environment(lib.environment)} vs "
                                f"{describe_environment(seen.environment)}); a model's libraries share one",
                                where)
        out[name] = lib
    return out


def _adopt(conditions: dict[str, Condition], cond: Condition, library: str) -> str:
    """The model's name for a library condition: an equal condition's (by value), else a new one."""
    for name, known in conditions.items():
        if known.same_set(cond):
            return name
    name = cond.name if cond.name not in conditions else f"{library}.{cond.name}"
    k = 2
    while name in conditions:
        name, k = f"{library}.{cond.name}.{k}", k + 1
    conditions[name] = replace(cond, name=name)
    return name


def _from_library(doc: Doc, name: str, value: dict[str, Any], path: str, libraries: Mapping[str, Library],
                  conditions: dict[str, Condition]) -> Subsystem:
    """A subsystem ``{from: LIB[, name: NAME]}``: the library's conditions, horizon and figures.

    Its estimate is the library's (:attr:`hlm.library.Figures.estimate`), and so is its cap: a
    stored policy is what it is, so a synthesis asks more only of the model's new subsystems
    (``hlm-train --reuse`` may still train it further; a run sets its own caps).
    """
    check_keys(doc, value, path, _FROM_KEYS, f"subsystem '{name}' from a library")
    lib_name = name_field(doc, value["from"], f"{path}.from")
    if lib_name not in libraries:
        known = ", ".join(libraries) or "none; add library: {NAME: FILE}"
        raise doc.error(f"unknown library '{lib_name}'{did_you_mean(lib_name, libraries)} (libraries: "
                        f"{known})", f"{path}.from", UnknownNameError)
    library = libraries[lib_name]
    source = name_field(doc, value.get("name", name), f"{path}.name" if "name" in value else f"{path}.from")
    sub = subsystem_of(library, source, doc, f"{path}.name" if "name" in value else path)
    library.check_files([source])
    fig = sub.figures
    origin = Origin(library=lib_name, file=library.file, name=source, steps=sub.steps,
                    estimator=fig.estimator, actions=fig.actions,
                    policy=None if sub.policy is None else sub.policy.path,
                    trainer=None if sub.trainer is None else sub.trainer.path,
                    training=dict(sub.training), estimate_rollouts=fig.estimate_rollouts,
                    cap_reason=fig.cap_reason, library_sha256=library.digest, library_sealed=library.sealed)
    return Subsystem(
        name=name, entry=tuple(_adopt(conditions, c, lib_name) for c in sub.entry),
        exit=_adopt(conditions, sub.exit, lib_name), horizon=sub.horizon, success_prob=fig.estimate,
        rollouts=fig.rollouts, max_success_prob=fig.estimate if fig.estimate is not None else fig.cap,
        exact_values=fig.exact_values, origin=origin,
        avoid=None if sub.avoid is None else _adopt(conditions, sub.avoid, lib_name))


def _from_library_entry(value: Any) -> bool:
    """Whether a ``subsystems:`` entry is taken from a library (``{from: LIB, ...}``)."""
    return isinstance(value, dict) and "from" in value


def _conditions_raw(doc: Doc, raw: dict[str, Any]) -> Any:
    """The ``conditions:`` mapping; where it is left out, ``{}`` if every subsystem is taken from a
    library (each brings its conditions, and the target must be one of them).

    Raises:
        ModelSchemaError: ``conditions:`` is left out although a subsystem is not from a library.
    """
    if "conditions" in raw:
        return raw["conditions"]
    subsystems = raw["subsystems"]
    if not isinstance(subsystems, dict):
        return {}  # the subsystems' own error follows
    own = [n for n, v in subsystems.items() if not _from_library_entry(v)]
    if not own:
        return {}
    line = doc.lines.get(f"subsystems.{own[0]}")
    at = f" (line {line})" if line is not None else ""
    raise doc.error(f"missing required key 'conditions' in a model: subsystem '{own[0]}'{at} is not taken "
                    "from a library, and the conditions its entry and exit name are defined there (only "
                    "a model whose every subsystem is {from: LIB} may leave conditions out)", "")


def _task(doc: Doc, raw: dict[str, Any], conditions: Mapping[str, Condition]) -> Task | None:
    """The ``task:`` formula (:func:`hlm.task.parse_task`), or None where the model gives ``target:``.

    Raises:
        ModelSchemaError: Both or neither of ``target`` and ``task`` are given, or ``task`` is no
            text.
        TaskError: The formula is unreadable, not co-safe, or names an unknown condition.
    """
    if "target" not in raw and "task" not in raw:
        raise doc.error("missing required key 'target' (or 'task'): a model gives either target: NAME (reach "
                        "that condition) or task: FORMULA (a co-safe LTL formula over condition names)", "")
    if "target" in raw and "task" in raw:
        raise doc.error("a model gives either target: NAME (reach that condition) or task: FORMULA "
                        "(a co-safe LTL formula over condition names), not both", "task")
    if "task" not in raw:
        return None
    text = raw["task"]
    if not isinstance(text, str):
        raise doc.error(f"expected an LTL formula over condition names (text), found {describe(text)}",
                        "task")
    try:
        return parse_task(text, conditions, file=doc.file, path="task", line=doc.lines.get("task"),
                          did_you_mean=lambda name: did_you_mean(name, conditions))
    except ImportError as exc:
        raise doc.error(str(exc), "task") from None


def _shared_state(a: Condition, b: Condition) -> str:
    """`` (state S is in both)`` for a listed state in both conditions, else ``""`` (two regions)."""
    for one, other in ((a, b), (b, a)):
        for x in one.states:
            if other.contains_state(x):
                return f" (state {format_state(x)} is in both)"
    return ""


def _avoid_problems(doc: Doc, spec: Model, sub: Subsystem, path: str) -> list[ModelFileError]:
    """Why a subsystem's avoid set contradicts its task: it meets the exit set (an episode would
    succeed and fail in one state) or the entry set (an episode would fail before its first step)."""
    assert sub.avoid is not None
    avoid = spec.conditions[sub.avoid]
    problems: list[ModelFileError] = []
    for what, name, why in (
            ("exit set", sub.exit, "an episode would succeed and fail in the same state"),
            *(("entry set", n, "an episode started there would fail before its first step")
              for n in sub.entry)):
        other = spec.conditions[name]
        try:
            rel = avoid.relation(other)
        except UndecidableRelationError as exc:
            problems.append(doc.error(f"whether the avoid set of '{sub.name}' ('{sub.avoid}') meets its "
                                      f"{what} ('{name}') cannot be decided: {exc}", path))
            continue
        if rel != "disjoint":
            problems.append(doc.error(
                f"the avoid set of '{sub.name}' ('{sub.avoid}') meets its {what} ('{name}')"
                f"{_shared_state(avoid, other)}: {why}; the avoid set must be disjoint from the {what}",
                path))
    return problems


def _resolve(doc: Doc, spec: Model) -> None:
    """Collect the problems that need the whole model, and raise them together."""
    problems: list[ModelFileError] = []
    known = spec.conditions

    def ref(name: str, path: str) -> bool:
        if name in known:
            return True
        problems.append(doc.error(
            f"unknown condition '{name}'{did_you_mean(name, known)}", path, UnknownNameError))
        return False

    if spec.task is None:
        ref(spec.target, "target")
    for s in spec.subsystems:
        base = f"subsystems.{s.name}"
        entry_ok = all([ref(n, f"{base}.entry" if len(s.entry) == 1 else f"{base}.entry[{i}]")
                        for i, n in enumerate(s.entry)])
        exit_ok = ref(s.exit, f"{base}.exit")
        if s.avoid is not None and ref(s.avoid, f"{base}.avoid") and entry_ok and exit_ok:
            problems.extend(_avoid_problems(doc, spec, s, f"{base}.avoid"))
        if entry_ok and s.origin is None:
            for key, states in (("rollouts", [r.state for r in s.rollouts]),
                                ("exact_values", [x for x, _ in s.exact_values])):
                for i, x in enumerate(states):
                    if x is not None and not spec.in_entry_set(s, x):
                        problems.append(doc.error(
                            f"state {format_state(x)} is not in the entry set of '{s.name}'",
                            f"{base}.{key}[{i}].state"))
    if problems:
        raise ModelValidationError(problems)


def parse_model(text: str, file: str = "<string>") -> Model:
    """Parse a version-1 model document.

    Args:
        text: The YAML text.
        file: Name used in messages; libraries (``library:``) resolve against its folder.

    Returns:
        The validated model.

    Raises:
        ModelSyntaxError: The text is not YAML.
        ModelSchemaError: A field is missing, unknown, mistyped or out of range (a
            region's constraints included); a library is unreadable, names another
            environment than the model's other libraries, lacks a subsystem asked for, or
            a file it names is missing or changed.
        ModelValidationError: Names do not resolve (every problem listed).
    """
    doc, raw = read_document(text, file, f"a model (version: {FORMAT_VERSION}, ...)",
                             f"a model (a mapping with version: {FORMAT_VERSION}, ...)")
    if "version" not in raw:
        raise doc.error(f"missing required key 'version' (expected version: {FORMAT_VERSION})", "")
    if isinstance(raw["version"], bool) or raw["version"] != FORMAT_VERSION:
        raise doc.error(
            f"unsupported format version: expected {FORMAT_VERSION}, found {describe(raw['version'])}",
            "version")
    check_keys(doc, raw, "", _TOP_KEYS, "a model")
    coords = coordinates(doc, raw["state"]) if "state" in raw else None
    libraries = _libraries(doc, raw["library"], file, coords) if "library" in raw else {}

    conditions_raw = _conditions_raw(doc, raw)
    if not isinstance(conditions_raw, dict) or (not conditions_raw and not libraries and "conditions" in raw):
        raise doc.error(f"expected a non-empty mapping of conditions, found {describe(conditions_raw)}",
                        "conditions")
    check_names(doc, conditions_raw, "conditions", "condition name")
    conditions = {name: condition(doc, name, v, f"conditions.{name}", coords)
                  for name, v in conditions_raw.items()}

    subsystems_raw = raw["subsystems"]
    if not isinstance(subsystems_raw, dict) or not subsystems_raw:
        raise doc.error(f"expected a non-empty mapping of subsystems, found {describe(subsystems_raw)}",
                        "subsystems")
    check_names(doc, subsystems_raw, "subsystems", "subsystem name")
    subsystems = tuple(
        _from_library(doc, name, v, f"subsystems.{name}", libraries, conditions)
        if _from_library_entry(v) else _subsystem(doc, name, v, f"subsystems.{name}", coords)
        for name, v in subsystems_raw.items())

    task = _task(doc, raw, conditions)
    name = raw.get("name", as_name(Path(file).stem) if file != "<string>" else "model")
    envs = [lib.environment for lib in libraries.values()]
    spec = Model(
        name=identifier(doc, name, "name", "model name"),
        initial=any_state(doc, raw["initial"], "initial", coords),
        target=name_field(doc, raw["target"], "target") if task is None else "",
        conditions=conditions,
        subsystems=subsystems,
        threshold=probability(doc, raw["threshold"], "threshold") if "threshold" in raw else None,
        source=file,
        lines=doc.lines,
        coordinates=coords,
        libraries={n: lib.file for n, lib in libraries.items()},
        environment=dict(envs[0]) if envs else None,
        task=task,
    )
    _resolve(doc, spec)
    return spec


def load_model(path: str | os.PathLike[str]) -> Model:
    """Read and validate a model file; see :func:`parse_model`.

    Raises:
        ModelReadError: The file (or a library it names) cannot be read or is not UTF-8 text.
    """
    file = os.fspath(path)
    return parse_model(read_file_text(file, "model file", pipes=True), file)


def model_data(model: Model) -> dict[str, Any]:
    """The model as YAML data that :func:`parse_model` reads back to an equal model.

    Subsystems taken from a library are written out by value (conditions, horizon,
    figures): the result names no library and needs none.
    """
    subsystems: dict[str, Any] = {}
    for s in model.subsystems:
        data: dict[str, Any] = {"entry": list(s.entry) if len(s.entry) > 1 else s.entry[0],
                                "exit": s.exit, "horizon": s.horizon}
        if s.avoid is not None:
            data["avoid"] = s.avoid
        if s.success_prob is not None:
            data["success_prob"] = s.success_prob
        if s.max_success_prob is not None:
            data["max_success_prob"] = s.max_success_prob
        if s.rollouts:
            data["rollouts"] = rollouts_data(s.rollouts)
        if s.exact_values:
            data["exact_values"] = exact_values_data(s.exact_values)
        subsystems[s.name] = data
    out: dict[str, Any] = {"version": FORMAT_VERSION, "name": model.name}
    if model.coordinates is not None:
        out["state"] = list(model.coordinates)
    out["initial"] = state_data(model.initial)
    if model.task is not None:
        out["task"] = model.task.text
    else:
        out["target"] = model.target
    if model.threshold is not None:
        out["threshold"] = model.threshold
    out["conditions"] = {n: condition_data(c) for n, c in model.conditions.items()}
    out["subsystems"] = subsystems
    return out


def dump_model(model: Model, header: str = "") -> str:
    """The model as a model file's text (:func:`model_data`); ``header`` lines become comments."""
    return dump_yaml(model_data(model), header)
