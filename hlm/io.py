"""Loading model files (YAML, ``version: 1``; see DESIGN.md for the format).

A model may name its state's coordinates (``state: [x, y, vx, vy]``); its
states are then lists of that many numbers, and a condition may be a region
instead of a list of states: ``{region: [constraint, ...]}``, each
constraint ``{ball: [x, y], center: [cx, cy], radius: r}`` or
``{box: [vx], low: [l], high: [h]}`` (one coordinate may be named without a
list, and its number given without one), no coordinate in two constraints of
a region (:mod:`hlm.regions`).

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
from collections.abc import Sequence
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
from hlm.regions import Ball, Box, Constraint, Region

FORMAT_VERSION = 1

_TOP_KEYS = {"version": True, "name": False, "state": False, "initial": True, "target": True,
             "threshold": False, "conditions": True, "subsystems": True}
_SUBSYSTEM_KEYS = {"entry": True, "exit": True, "horizon": True, "success_prob": False,
                   "rollouts": False, "max_success_prob": False}
_POOLED_KEYS = {"successes": True, "trials": True}
_PER_STATE_KEYS = {"state": True, "successes": True, "trials": True}
_REGION_KEYS = {"region": True}
_BALL_KEYS = {"ball": True, "center": True, "radius": True}
_BOX_KEYS = {"box": True, "low": True, "high": True}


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


def _coordinates(doc: _Doc, value: Any) -> tuple[str, ...]:
    """The ``state:`` list: a non-empty list of distinct coordinate names."""
    if not isinstance(value, list) or not value:
        raise doc.error("expected a non-empty list of coordinate names (state: [x, y, ...]), found "
                        f"{_describe(value)}", "state")
    names = tuple(_text(doc, v, f"state[{i}]") for i, v in enumerate(value))
    for i, name in enumerate(names):
        if name in names[:i]:
            raise doc.error(f"coordinate '{name}' is named twice", f"state[{i}]")
    return names


def _count(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _state_list(coords: Sequence[str]) -> str:
    return "state: [" + ", ".join(coords) + "]"


def _number(doc: _Doc, value: Any, path: str, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise doc.error(f"expected a number ({what}), found {_describe(value)}", path)
    if not math.isfinite(value):
        raise doc.error(f"expected a finite number ({what}), found {value}", path)
    return value


def _point(doc: _Doc, value: Any, path: str, coords: Sequence[str]) -> State:
    """A state of a model with ``state:``: a list of one number per coordinate."""
    want = (f"expected a state of {_count(len(coords), 'number')} (one per coordinate of "
            f"{_state_list(coords)})")
    if not isinstance(value, list):
        raise doc.error(f"{want}, found {_describe(value)}", path)
    if len(value) != len(coords):
        raise doc.error(f"{want}, found {len(value)}", path)
    return tuple(cast(Scalar, _number(doc, v, f"{path}[{i}]", f"coordinate '{coords[i]}'"))
                 for i, v in enumerate(value))


def _any_state(doc: _Doc, value: Any, path: str, coords: Sequence[str] | None) -> State:
    return _state(doc, value, path) if coords is None else _point(doc, value, path, coords)


def _numbers(doc: _Doc, value: Any, path: str, key: str, names: Sequence[str]) -> tuple[float, ...]:
    """A constraint's centre, low or high: one number per coordinate it names."""
    shown = "[" + ", ".join(names) + "]"
    if len(names) == 1 and not isinstance(value, list):
        value = [value]
        items = [(path, value[0])]
    elif isinstance(value, list):
        items = [(f"{path}[{i}]", v) for i, v in enumerate(value)]
    else:
        raise doc.error(f"expected {key}: a list of {_count(len(names), 'number')} (one per coordinate of "
                        f"{shown}), found {_describe(value)}", path)
    if len(items) != len(names):
        raise doc.error(f"expected {_count(len(names), 'number')} for {key} (one per coordinate of "
                        f"{shown}), found {len(items)}", path)
    return tuple(_number(doc, v, p, f"{key} of coordinate '{n}'")
                 for (p, v), n in zip(items, names, strict=True))


def _constraint(doc: _Doc, value: Any, path: str, coords: Sequence[str], taken: dict[str, str]
                ) -> Constraint:
    """One ball or box of a region; ``taken`` maps the coordinates earlier constraints named to them."""
    if not isinstance(value, dict):
        raise doc.error("expected a constraint (a mapping such as {ball: [x, y], center: [0, 0], "
                        "radius: 1} or {box: [x], low: [0], high: [1]}), found " + _describe(value), path)
    if "ball" in value and "box" in value:
        raise doc.error("a constraint is a ball or a box, found both 'ball' and 'box'", path)
    if "ball" not in value and "box" not in value:
        raise doc.error("a constraint needs 'ball' (with center and radius) or 'box' (with low and "
                        "high), found neither", path)
    kind = "ball" if "ball" in value else "box"
    _check_keys(doc, value, path, _BALL_KEYS if kind == "ball" else _BOX_KEYS, f"a {kind} constraint")
    raw = value[kind]
    where = f"{path}.{kind}"
    if isinstance(raw, str):
        items = [(where, raw)]
    elif isinstance(raw, list) and raw:
        items = [(f"{where}[{i}]", v) for i, v in enumerate(raw)]
    else:
        raise doc.error(f"expected a coordinate name or a non-empty list of names ({_state_list(coords)}), "
                        f"found {_describe(raw)}", where)
    names: list[str] = []
    for p, v in items:
        name = _text(doc, v, p)
        if name not in coords:
            raise doc.error(f"unknown coordinate '{name}'{did_you_mean(name, coords)} "
                            f"({_state_list(coords)})", p)
        if name in names:
            raise doc.error(f"coordinate '{name}' is named twice in this constraint", p)
        if name in taken:
            raise doc.error(f"coordinate '{name}' is already constrained by {taken[name]}; a coordinate "
                            "may appear in at most one constraint of a region", p)
        names.append(name)
    index = tuple(coords.index(n) for n in names)
    if kind == "ball":
        center = _numbers(doc, value["center"], f"{path}.center", "center", names)
        radius = _number(doc, value["radius"], f"{path}.radius", "a radius > 0")
        if radius <= 0:
            raise doc.error(f"expected a radius > 0, found {radius}", f"{path}.radius")
        con: Constraint = Ball(index, center, radius)
    else:
        low = _numbers(doc, value["low"], f"{path}.low", "low", names)
        high = _numbers(doc, value["high"], f"{path}.high", "high", names)
        for k, (lo, hi) in enumerate(zip(low, high, strict=True)):
            if lo > hi:
                at = f"{path}.low" if len(names) == 1 and not isinstance(value["low"], list) else \
                    f"{path}.low[{k}]"
                raise doc.error(f"low {lo} exceeds high {hi} for coordinate '{names[k]}'", at)
        con = Box(index, low, high)
    for name in names:
        taken[name] = path.rpartition(".")[2]
    return con


def _region(doc: _Doc, name: str, value: Any, path: str, coords: tuple[str, ...] | None) -> Region:
    """A region condition ``{region: [constraint, ...]}``."""
    _check_keys(doc, value, path, _REGION_KEYS, f"condition '{name}' as a region")
    where = f"{path}.region"
    if coords is None:
        raise doc.error(f"condition '{name}' is a region, but the model names no coordinates; add "
                        "state: [x, y, ...] listing them", where)
    raw = value["region"]
    if not isinstance(raw, list) or not raw:
        raise doc.error("expected a region (a non-empty list of ball and box constraints), found "
                        f"{_describe(raw)}", where)
    taken: dict[str, str] = {}
    constraints = tuple(_constraint(doc, v, f"{where}[{i}]", coords, taken) for i, v in enumerate(raw))
    return Region(constraints, len(coords), coordinates=coords, name=name)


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


def _rollouts(doc: _Doc, value: Any, path: str, coords: tuple[str, ...] | None
              ) -> tuple[RolloutCounts, ...]:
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
        state = _any_state(doc, item["state"], f"{p}.state", coords)
        if any(r.state == state for r in out):
            raise doc.error(f"state {format_state(state)} has counts twice", f"{p}.state")
        out.append(RolloutCounts(*_counts(doc, item, p), state=state))
    return tuple(out)


def format_state(state: State) -> str:
    """A state as written in a model file: ``[1, 1, 0]`` or ``7``."""
    if isinstance(state, tuple):
        return "[" + ", ".join(str(v) for v in state) + "]"
    return str(state)


def _subsystem(doc: _Doc, name: str, value: Any, path: str, coords: tuple[str, ...] | None) -> Subsystem:
    _check_keys(doc, value, path, _SUBSYSTEM_KEYS, f"subsystem '{name}'")
    optional: dict[str, Any] = {}
    for key in ("success_prob", "max_success_prob"):
        if key in value:
            optional[key] = _prob(doc, value[key], f"{path}.{key}")
    if "rollouts" in value:
        optional["rollouts"] = _rollouts(doc, value["rollouts"], f"{path}.rollouts", coords)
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
            for i, r in enumerate(s.rollouts):
                if r.state is not None and not spec.in_entry_set(s, r.state):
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
        ModelSchemaError: A field is missing, unknown, mistyped or out of range (a
            region's constraints included).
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
    coords = _coordinates(doc, raw["state"]) if "state" in raw else None

    conditions_raw = raw["conditions"]
    if not isinstance(conditions_raw, dict) or not conditions_raw:
        raise doc.error(f"expected a non-empty mapping of conditions, found {_describe(conditions_raw)}",
                        "conditions")
    conditions: dict[str, Condition] = {}
    for name, states_raw in conditions_raw.items():
        path = f"conditions.{name}"
        if isinstance(states_raw, dict):
            conditions[name] = Condition(name, (), region=_region(doc, name, states_raw, path, coords))
            continue
        if not isinstance(states_raw, list):
            what = "a list of states" if coords is None else "a list of states or {region: [...]}"
            raise doc.error(f"expected {what}, found {_describe(states_raw)}", path)
        if not states_raw:
            raise doc.error(f"condition '{name}' is empty; a condition needs at least one state", path)
        states = [_any_state(doc, v, f"{path}[{i}]", coords) for i, v in enumerate(states_raw)]
        conditions[name] = Condition(name, tuple(dict.fromkeys(states)))

    subsystems_raw = raw["subsystems"]
    if not isinstance(subsystems_raw, dict) or not subsystems_raw:
        raise doc.error(f"expected a non-empty mapping of subsystems, found {_describe(subsystems_raw)}",
                        "subsystems")
    subsystems = tuple(_subsystem(doc, name, v, f"subsystems.{name}", coords)
                       for name, v in subsystems_raw.items())

    name = raw.get("name", Path(file).stem if file != "<string>" else "model")
    spec = Model(
        name=_text(doc, name, "name"),
        initial=_any_state(doc, raw["initial"], "initial", coords),
        target=_text(doc, raw["target"], "target"),
        conditions=conditions,
        subsystems=subsystems,
        threshold=_prob(doc, raw["threshold"], "threshold") if "threshold" in raw else None,
        source=file,
        lines=doc.lines,
        coordinates=coords,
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
