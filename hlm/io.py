"""Loading model files (YAML, ``version: 1``; see DESIGN.md for the format).

Field-level problems (syntax, unknown or missing keys, wrong types, values out
of range) raise at once with the file, the dotted path and the line. Problems
that need the whole model (names that do not resolve, per-state rollouts
outside the entry set) are collected and raised together as a
:class:`~hlm.errors.ModelValidationError`. Structural checks of the
collection (composability, the paper's assumptions) happen in
:func:`hlm.build.build_hlm`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, cast

import yaml

from hlm.errors import (
    ModelFileError,
    ModelReadError,
    ModelSchemaError,
    ModelSyntaxError,
    ModelValidationError,
    UnknownNameError,
    did_you_mean,
)
from hlm.model import Condition, Model, RolloutCounts, Scalar, State, Subsystem

FORMAT_VERSION = 1

_TOP_KEYS = {"version": True, "name": False, "initial": True, "target": True,
             "threshold": False, "conditions": True, "subsystems": True}
_SUBSYSTEM_KEYS = {"entry": True, "exit": True, "horizon": True, "success_prob": False,
                   "rollouts": False, "max_success_prob": False}
_POOLED_KEYS = {"successes": True, "trials": True}
_PER_STATE_KEYS = {"state": True, "successes": True, "trials": True}


class _Doc:
    """A YAML document turned into plain values, with the line of every path."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.lines: dict[str, int] = {}

    def error(self, problem: str, path: str, cls: type[ModelFileError] = ModelSchemaError
              ) -> ModelFileError:
        line = None
        p = path
        while p and line is None:
            line = self.lines.get(p)
            p = p.rpartition(".")[0]
        return cls(problem, file=self.file, path=path, line=line)

    def convert(self, node: yaml.Node, path: str, loader: yaml.SafeLoader) -> Any:
        self.lines[path] = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            out: dict[Any, Any] = {}
            for key_node, value_node in node.value:
                key = loader.construct_object(key_node)
                if not isinstance(key, str):
                    raise ModelSchemaError(
                        f"expected a text key, found {_describe(key)}", file=self.file,
                        path=path, line=key_node.start_mark.line + 1)
                child = f"{path}.{key}" if path else key
                if key in out:
                    raise ModelSchemaError(
                        f"duplicate name '{key}' (first given on line {self.lines[child]})",
                        file=self.file, path=child, line=key_node.start_mark.line + 1)
                self.lines[child] = key_node.start_mark.line + 1
                out[key] = self.convert(value_node, child, loader)
            return out
        if isinstance(node, yaml.SequenceNode):
            return [self.convert(item, f"{path}[{i}]", loader) for i, item in enumerate(node.value)]
        return loader.construct_object(node)


def _describe(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, str):
        return f"the text '{value}'"
    return f"the {type(value).__name__} {value!r}"


def _check_keys(doc: _Doc, value: Any, path: str, keys: dict[str, bool], what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise doc.error(f"expected {what} (a mapping), found {_describe(value)}", path)
    for key in value:
        if key not in keys:
            where = f"{path}.{key}" if path else key
            raise doc.error(
                f"unknown key '{key}'{did_you_mean(key, keys)} (allowed: {', '.join(keys)})", where)
    for key, required in keys.items():
        if required and key not in value:
            raise doc.error(f"missing required key '{key}' in {what}", path)
    return value


def _text(doc: _Doc, value: Any, path: str) -> str:
    if not isinstance(value, str) or not value:
        raise doc.error(f"expected a non-empty name, found {_describe(value)}", path)
    return value


def _int(doc: _Doc, value: Any, path: str, minimum: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise doc.error(f"expected {what} (an integer), found {_describe(value)}", path)
    if value < minimum:
        raise doc.error(f"expected {what} >= {minimum}, found {value}", path)
    return value


def _prob(doc: _Doc, value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise doc.error(f"expected a probability (a number in [0, 1]), found {_describe(value)}", path)
    if not (0.0 <= value <= 1.0) or math.isnan(value):
        raise doc.error(f"expected a probability in [0, 1], found {value}", path)
    return float(value)


def _state(doc: _Doc, value: Any, path: str) -> State:
    def scalar(v: Any, p: str) -> Scalar:
        if v is None or isinstance(v, dict | list):
            raise doc.error(
                "expected a state (a scalar or a list of scalars such as [1, 1, 0]), "
                f"found {_describe(v) if not isinstance(v, list) else 'a nested list'}", p)
        return cast(Scalar, v)

    if isinstance(value, list):
        if not value:
            raise doc.error("expected a state, found an empty list", path)
        return tuple(scalar(v, f"{path}[{i}]") for i, v in enumerate(value))
    return scalar(value, path)


def _names(doc: _Doc, value: Any, path: str) -> tuple[str, ...]:
    if isinstance(value, str):
        return (_text(doc, value, path),)
    if not isinstance(value, list) or not value:
        raise doc.error(
            f"expected a condition name or a non-empty list of names, found {_describe(value)}", path)
    names = tuple(_text(doc, v, f"{path}[{i}]") for i, v in enumerate(value))
    for i, name in enumerate(names):
        if name in names[:i]:
            raise doc.error(f"condition '{name}' is listed twice", f"{path}[{i}]")
    return names


def _counts(doc: _Doc, value: dict[str, Any], path: str) -> tuple[int, int]:
    successes = _int(doc, value["successes"], f"{path}.successes", 0, "a success count")
    trials = _int(doc, value["trials"], f"{path}.trials", 0, "a trial count")
    if successes > trials:
        raise doc.error(f"successes ({successes}) exceed trials ({trials})", f"{path}.successes")
    return successes, trials


def _rollouts(doc: _Doc, value: Any, path: str) -> tuple[RolloutCounts, ...]:
    if isinstance(value, dict):
        _check_keys(doc, value, path, _POOLED_KEYS, "pooled rollout counts")
        return (RolloutCounts(*_counts(doc, value, path)),)
    if not isinstance(value, list) or not value:
        raise doc.error(
            "expected rollout counts: {successes: S, trials: N} or a non-empty list of "
            f"{{state: [...], successes: S, trials: N}}, found {_describe(value)}", path)
    out: list[RolloutCounts] = []
    for i, item in enumerate(value):
        p = f"{path}[{i}]"
        _check_keys(doc, item, p, _PER_STATE_KEYS, "per-state rollout counts")
        state = _state(doc, item["state"], f"{p}.state")
        if any(r.state == state for r in out):
            raise doc.error(f"state {format_state(state)} has counts twice", f"{p}.state")
        out.append(RolloutCounts(*_counts(doc, item, p), state=state))
    return tuple(out)


def format_state(state: State) -> str:
    """A state as written in a model file: ``[1, 1, 0]`` or ``7``."""
    if isinstance(state, tuple):
        return "[" + ", ".join(str(v) for v in state) + "]"
    return str(state)


def _subsystem(doc: _Doc, name: str, value: Any, path: str) -> Subsystem:
    _check_keys(doc, value, path, _SUBSYSTEM_KEYS, f"subsystem '{name}'")
    optional: dict[str, Any] = {}
    for key in ("success_prob", "max_success_prob"):
        if key in value:
            optional[key] = _prob(doc, value[key], f"{path}.{key}")
    if "rollouts" in value:
        optional["rollouts"] = _rollouts(doc, value["rollouts"], f"{path}.rollouts")
    return Subsystem(
        name=name,
        entry=_names(doc, value["entry"], f"{path}.entry"),
        exit=_text(doc, value["exit"], f"{path}.exit"),
        horizon=_int(doc, value["horizon"], f"{path}.horizon", 1, "a positive horizon"),
        **optional,
    )


def _resolve(doc: _Doc, spec: Model) -> None:
    """Collect the problems that need the whole model, and raise them together."""
    problems: list[ModelFileError] = []
    known = spec.conditions

    def ref(name: str, path: str) -> bool:
        if name in known:
            return True
        problems.append(doc.error(
            f"unknown condition '{name}'{did_you_mean(name, known)}", path, UnknownNameError))
        return False

    ref(spec.target, "target")
    for s in spec.subsystems:
        base = f"subsystems.{s.name}"
        entry_ok = all([ref(n, f"{base}.entry" if len(s.entry) == 1 else f"{base}.entry[{i}]")
                        for i, n in enumerate(s.entry)])
        ref(s.exit, f"{base}.exit")
        if entry_ok:
            entry = spec.entry_set(s)
            for i, r in enumerate(s.rollouts):
                if r.state is not None and r.state not in entry:
                    problems.append(doc.error(
                        f"state {format_state(r.state)} is not in the entry set of '{s.name}'",
                        f"{base}.rollouts[{i}].state"))
    if problems:
        raise ModelValidationError(problems)


def parse_model(text: str, file: str = "<string>") -> Model:
    """Parse a version-1 model document.

    Args:
        text: The YAML text.
        file: Name used in messages.

    Returns:
        The validated model.

    Raises:
        ModelSyntaxError: The text is not YAML.
        ModelSchemaError: A field is missing, unknown, mistyped or out of range.
        ModelValidationError: Names do not resolve (every problem listed).
    """
    doc = _Doc(file)
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            raise ModelSchemaError("the file is empty; expected a model (version: 1, ...)", file=file)
        raw = doc.convert(node, "", loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = " ".join(str(x) for x in (exc.context, exc.problem) if x)
        raise ModelSyntaxError(f"YAML syntax error: {problem}", file=file,
                               line=mark.line + 1 if mark else None) from None
    except yaml.YAMLError as exc:
        raise ModelSyntaxError(f"YAML error: {exc}", file=file) from None
    finally:
        loader.dispose()

    if not isinstance(raw, dict):
        raise doc.error(f"expected a model (a mapping with version: 1, ...), found {_describe(raw)}", "")
    if "version" not in raw:
        raise doc.error(f"missing required key 'version' (expected version: {FORMAT_VERSION})", "")
    if isinstance(raw["version"], bool) or raw["version"] != FORMAT_VERSION:
        raise doc.error(
            f"unsupported format version: expected {FORMAT_VERSION}, found {_describe(raw['version'])}",
            "version")
    _check_keys(doc, raw, "", _TOP_KEYS, "a model")

    conditions_raw = raw["conditions"]
    if not isinstance(conditions_raw, dict) or not conditions_raw:
        raise doc.error(f"expected a non-empty mapping of conditions, found {_describe(conditions_raw)}",
                        "conditions")
    conditions: dict[str, Condition] = {}
    for name, states_raw in conditions_raw.items():
        path = f"conditions.{name}"
        if not isinstance(states_raw, list):
            raise doc.error(f"expected a list of states, found {_describe(states_raw)}", path)
        if not states_raw:
            raise doc.error(f"condition '{name}' is empty; a condition needs at least one state", path)
        states = [_state(doc, v, f"{path}[{i}]") for i, v in enumerate(states_raw)]
        conditions[name] = Condition(name, tuple(dict.fromkeys(states)))

    subsystems_raw = raw["subsystems"]
    if not isinstance(subsystems_raw, dict) or not subsystems_raw:
        raise doc.error(f"expected a non-empty mapping of subsystems, found {_describe(subsystems_raw)}",
                        "subsystems")
    subsystems = tuple(_subsystem(doc, name, v, f"subsystems.{name}")
                       for name, v in subsystems_raw.items())

    name = raw.get("name", Path(file).stem if file != "<string>" else "model")
    spec = Model(
        name=_text(doc, name, "name"),
        initial=_state(doc, raw["initial"], "initial"),
        target=_text(doc, raw["target"], "target"),
        conditions=conditions,
        subsystems=subsystems,
        threshold=_prob(doc, raw["threshold"], "threshold") if "threshold" in raw else None,
        source=file,
        lines=doc.lines,
    )
    _resolve(doc, spec)
    return spec


def load_model(path: str | os.PathLike[str]) -> Model:
    """Read and validate a model file; see :func:`parse_model`.

    Raises:
        ModelReadError: The file cannot be read or is not UTF-8 text.
    """
    file = os.fspath(path)
    try:
        text = Path(file).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ModelReadError(f"cannot read the model file: {reason}", file=file) from None
    return parse_model(text, file)
