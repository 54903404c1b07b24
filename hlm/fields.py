"""The fields of this project's YAML files: a document with the line of every path, and parsers.

Model files (:mod:`hlm.io`) and subsystem libraries (:mod:`hlm.library`)
share these: a :class:`Doc` turns a YAML document into plain values and
remembers the line of every dotted path, and each parser checks one field
(keys, names, numbers, probabilities, states, rollout counts, region
constraints) and raises a located :class:`~hlm.errors.ModelSchemaError` on
bad input. :func:`state_data`, :func:`condition_data` and
:func:`rollouts_data` write the same fields back as YAML data.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import yaml

from hlm.errors import ModelFileError, ModelReadError, ModelSchemaError, ModelSyntaxError, did_you_mean
from hlm.model import Condition, RolloutCounts, Scalar, State
from hlm.regions import Ball, Box, Constraint, Region

POOLED_KEYS = {"successes": True, "trials": True}
PER_STATE_KEYS = {"state": True, "successes": True, "trials": True}
REGION_KEYS = {"region": True}
BALL_KEYS = {"ball": True, "center": True, "radius": True}
BOX_KEYS = {"box": True, "low": True, "high": True}


class Doc:
    """A YAML document turned into plain values, with the line of every path."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.lines: dict[str, int] = {}

    def error(self, problem: str, path: str, cls: type[ModelFileError] = ModelSchemaError
              ) -> ModelFileError:
        return located_error(self.lines, self.file, problem, path, cls)

    def convert(self, node: yaml.Node, path: str, loader: yaml.SafeLoader) -> Any:
        self.lines[path] = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            out: dict[Any, Any] = {}
            for key_node, value_node in node.value:
                key = loader.construct_object(key_node)
                if not isinstance(key, str):
                    raise ModelSchemaError(
                        f"expected a text key, found {describe(key)}", file=self.file,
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


def located_error(lines: Mapping[str, int], file: str, problem: str, path: str,
                  cls: type[ModelFileError] = ModelSchemaError) -> ModelFileError:
    """An error at ``path`` of ``file``, with the line of the path or of its nearest recorded parent."""
    line = None
    p = path
    while p and line is None:
        line = lines.get(p)
        p = p.rpartition(".")[0]
    return cls(problem, file=file, path=path, line=line)


def describe(value: Any) -> str:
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


def check_keys(doc: Doc, value: Any, path: str, keys: dict[str, bool], what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise doc.error(f"expected {what} (a mapping), found {describe(value)}", path)
    for key in value:
        if key not in keys:
            where = f"{path}.{key}" if path else key
            raise doc.error(
                f"unknown key '{key}'{did_you_mean(key, keys)} (allowed: {', '.join(keys)})", where)
    for key, required in keys.items():
        if required and key not in value:
            raise doc.error(f"missing required key '{key}' in {what}", path)
    return value


def name_field(doc: Doc, value: Any, path: str) -> str:
    if not isinstance(value, str) or not value:
        raise doc.error(f"expected a non-empty name, found {describe(value)}", path)
    return value


def integer(doc: Doc, value: Any, path: str, minimum: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise doc.error(f"expected {what} (an integer), found {describe(value)}", path)
    if value < minimum:
        raise doc.error(f"expected {what} >= {minimum}, found {value}", path)
    return value


def probability(doc: Doc, value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise doc.error(f"expected a probability (a number in [0, 1]), found {describe(value)}", path)
    if not (0.0 <= value <= 1.0) or math.isnan(value):
        raise doc.error(f"expected a probability in [0, 1], found {value}", path)
    return float(value)


def plain_state(doc: Doc, value: Any, path: str) -> State:
    def scalar(v: Any, p: str) -> Scalar:
        if v is None or isinstance(v, dict | list):
            raise doc.error(
                "expected a state (a scalar or a list of scalars such as [1, 1, 0]), "
                f"found {describe(v) if not isinstance(v, list) else 'a nested list'}", p)
        return cast(Scalar, v)

    if isinstance(value, list):
        if not value:
            raise doc.error("expected a state, found an empty list", path)
        return tuple(scalar(v, f"{path}[{i}]") for i, v in enumerate(value))
    return scalar(value, path)


def coordinates(doc: Doc, value: Any) -> tuple[str, ...]:
    """The ``state:`` list: a non-empty list of distinct coordinate names."""
    if not isinstance(value, list) or not value:
        raise doc.error("expected a non-empty list of coordinate names (state: [x, y, ...]), found "
                        f"{describe(value)}", "state")
    names = tuple(name_field(doc, v, f"state[{i}]") for i, v in enumerate(value))
    for i, name in enumerate(names):
        if name in names[:i]:
            raise doc.error(f"coordinate '{name}' is named twice", f"state[{i}]")
    return names


def counted(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def state_list(coords: Sequence[str]) -> str:
    return "state: [" + ", ".join(coords) + "]"


def number(doc: Doc, value: Any, path: str, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise doc.error(f"expected a number ({what}), found {describe(value)}", path)
    if not math.isfinite(value):
        raise doc.error(f"expected a finite number ({what}), found {value}", path)
    return value


def point(doc: Doc, value: Any, path: str, coords: Sequence[str]) -> State:
    """A state of a model with ``state:``: a list of one number per coordinate."""
    want = (f"expected a state of {counted(len(coords), 'number')} (one per coordinate of "
            f"{state_list(coords)})")
    if not isinstance(value, list):
        raise doc.error(f"{want}, found {describe(value)}", path)
    if len(value) != len(coords):
        raise doc.error(f"{want}, found {len(value)}", path)
    return tuple(cast(Scalar, number(doc, v, f"{path}[{i}]", f"coordinate '{coords[i]}'"))
                 for i, v in enumerate(value))


def any_state(doc: Doc, value: Any, path: str, coords: Sequence[str] | None) -> State:
    return plain_state(doc, value, path) if coords is None else point(doc, value, path, coords)


def numbers(doc: Doc, value: Any, path: str, key: str, names: Sequence[str]) -> tuple[float, ...]:
    """A constraint's centre, low or high: one number per coordinate it names."""
    shown = "[" + ", ".join(names) + "]"
    if len(names) == 1 and not isinstance(value, list):
        value = [value]
        items = [(path, value[0])]
    elif isinstance(value, list):
        items = [(f"{path}[{i}]", v) for i, v in enumerate(value)]
    else:
        raise doc.error(f"expected {key}: a list of {counted(len(names), 'number')} (one per coordinate of "
                        f"{shown}), found {describe(value)}", path)
    if len(items) != len(names):
        raise doc.error(f"expected {counted(len(names), 'number')} for {key} (one per coordinate of "
                        f"{shown}), found {len(items)}", path)
    return tuple(number(doc, v, p, f"{key} of coordinate '{n}'")
                 for (p, v), n in zip(items, names, strict=True))


def constraint(doc: Doc, value: Any, path: str, coords: Sequence[str], taken: dict[str, str]
                ) -> Constraint:
    """One ball or box of a region; ``taken`` maps the coordinates earlier constraints named to them."""
    if not isinstance(value, dict):
        raise doc.error("expected a constraint (a mapping such as {ball: [x, y], center: [0, 0], "
                        "radius: 1} or {box: [x], low: [0], high: [1]}), found " + describe(value), path)
    if "ball" in value and "box" in value:
        raise doc.error("a constraint is a ball or a box, found both 'ball' and 'box'", path)
    if "ball" not in value and "box" not in value:
        raise doc.error("a constraint needs 'ball' (with center and radius) or 'box' (with low and "
                        "high), found neither", path)
    kind = "ball" if "ball" in value else "box"
    check_keys(doc, value, path, BALL_KEYS if kind == "ball" else BOX_KEYS, f"a {kind} constraint")
    raw = value[kind]
    where = f"{path}.{kind}"
    if isinstance(raw, str):
        items = [(where, raw)]
    elif isinstance(raw, list) and raw:
        items = [(f"{where}[{i}]", v) for i, v in enumerate(raw)]
    else:
        raise doc.error(f"expected a coordinate name or a non-empty list of names ({state_list(coords)}), "
                        f"found {describe(raw)}", where)
    names: list[str] = []
    for p, v in items:
        name = name_field(doc, v, p)
        if name not in coords:
            raise doc.error(f"unknown coordinate '{name}'{did_you_mean(name, coords)} "
                            f"({state_list(coords)})", p)
        if name in names:
            raise doc.error(f"coordinate '{name}' is named twice in this constraint", p)
        if name in taken:
            raise doc.error(f"coordinate '{name}' is already constrained by {taken[name]}; a coordinate "
                            "may appear in at most one constraint of a region", p)
        names.append(name)
    index = tuple(coords.index(n) for n in names)
    if kind == "ball":
        center = numbers(doc, value["center"], f"{path}.center", "center", names)
        radius = number(doc, value["radius"], f"{path}.radius", "a radius > 0")
        if radius <= 0:
            raise doc.error(f"expected a radius > 0, found {radius}", f"{path}.radius")
        con: Constraint = Ball(index, center, radius)
    else:
        low = numbers(doc, value["low"], f"{path}.low", "low", names)
        high = numbers(doc, value["high"], f"{path}.high", "high", names)
        for k, (lo, hi) in enumerate(zip(low, high, strict=True)):
            if lo > hi:
                at = f"{path}.low" if len(names) == 1 and not isinstance(value["low"], list) else \
                    f"{path}.low[{k}]"
                raise doc.error(f"low {lo} exceeds high {hi} for coordinate '{names[k]}'", at)
        con = Box(index, low, high)
    for name in names:
        taken[name] = path.rpartition(".")[2]
    return con


def region(doc: Doc, name: str, value: Any, path: str, coords: tuple[str, ...] | None) -> Region:
    """A region condition ``{region: [constraint, ...]}``."""
    check_keys(doc, value, path, REGION_KEYS, f"condition '{name}' as a region")
    where = f"{path}.region"
    if coords is None:
        raise doc.error(f"condition '{name}' is a region, but the model names no coordinates; add "
                        "state: [x, y, ...] listing them", where)
    raw = value["region"]
    if not isinstance(raw, list) or not raw:
        raise doc.error("expected a region (a non-empty list of ball and box constraints), found "
                        f"{describe(raw)}", where)
    taken: dict[str, str] = {}
    constraints = tuple(constraint(doc, v, f"{where}[{i}]", coords, taken) for i, v in enumerate(raw))
    return Region(constraints, len(coords), coordinates=coords, name=name)


def names(doc: Doc, value: Any, path: str) -> tuple[str, ...]:
    if isinstance(value, str):
        return (name_field(doc, value, path),)
    if not isinstance(value, list) or not value:
        raise doc.error(
            f"expected a condition name or a non-empty list of names, found {describe(value)}", path)
    names = tuple(name_field(doc, v, f"{path}[{i}]") for i, v in enumerate(value))
    for i, name in enumerate(names):
        if name in names[:i]:
            raise doc.error(f"condition '{name}' is listed twice", f"{path}[{i}]")
    return names


def counts(doc: Doc, value: dict[str, Any], path: str) -> tuple[int, int]:
    successes = integer(doc, value["successes"], f"{path}.successes", 0, "a success count")
    trials = integer(doc, value["trials"], f"{path}.trials", 0, "a trial count")
    if successes > trials:
        raise doc.error(f"successes ({successes}) exceed trials ({trials})", f"{path}.successes")
    return successes, trials


def rollouts(doc: Doc, value: Any, path: str, coords: tuple[str, ...] | None
              ) -> tuple[RolloutCounts, ...]:
    if isinstance(value, dict):
        check_keys(doc, value, path, POOLED_KEYS, "pooled rollout counts")
        return (RolloutCounts(*counts(doc, value, path)),)
    if not isinstance(value, list) or not value:
        raise doc.error(
            "expected rollout counts: {successes: S, trials: N} or a non-empty list of "
            f"{{state: [...], successes: S, trials: N}}, found {describe(value)}", path)
    out: list[RolloutCounts] = []
    for i, item in enumerate(value):
        p = f"{path}[{i}]"
        check_keys(doc, item, p, PER_STATE_KEYS, "per-state rollout counts")
        state = any_state(doc, item["state"], f"{p}.state", coords)
        if any(r.state == state for r in out):
            raise doc.error(f"state {format_state(state)} has counts twice", f"{p}.state")
        out.append(RolloutCounts(*counts(doc, item, p), state=state))
    return tuple(out)


def format_state(state: State) -> str:
    """A state as written in a model file: ``[1, 1, 0]`` or ``7``."""
    if isinstance(state, tuple):
        return "[" + ", ".join(str(v) for v in state) + "]"
    return str(state)



def read_document(text: str, file: str, what: str, as_mapping: str) -> tuple[Doc, dict[str, Any]]:
    """Parse one YAML document that must be a mapping; the document (with its lines) and its data.

    Args:
        text: The YAML text.
        file: Name used in messages.
        what: What the file holds, for messages (``a model (version: 1, ...)``).
        as_mapping: The same as a mapping (``a model (a mapping with version: 1, ...)``).

    Raises:
        ModelSyntaxError: The text is not YAML.
        ModelSchemaError: The file is empty or not a mapping.
    """
    doc = Doc(file)
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            raise ModelSchemaError(f"the file is empty; expected {what}", file=file)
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
        raise doc.error(f"expected {as_mapping}, found {describe(raw)}", "")
    return doc, raw


def read_file_text(path: str, what: str) -> str:
    """The UTF-8 text of a file.

    Raises:
        ModelReadError: It cannot be read or is not UTF-8 text.
    """
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise ModelReadError(f"cannot read the {what}: {reason}", file=path) from None


def condition(doc: Doc, name: str, value: Any, path: str, coords: tuple[str, ...] | None) -> Condition:
    """A condition: a non-empty list of states, or ``{region: [...]}`` in a model with coordinates."""
    if isinstance(value, dict):
        return Condition(name, (), region=region(doc, name, value, path, coords))
    if not isinstance(value, list):
        what = "a list of states" if coords is None else "a list of states or {region: [...]}"
        raise doc.error(f"expected {what}, found {describe(value)}", path)
    if not value:
        raise doc.error(f"condition '{name}' is empty; a condition needs at least one state", path)
    states = [any_state(doc, v, f"{path}[{i}]", coords) for i, v in enumerate(value)]
    return Condition(name, tuple(dict.fromkeys(states)))


EXACT_VALUE_KEYS = {"state": True, "value": True}


def exact_values(doc: Doc, value: Any, path: str, coords: tuple[str, ...] | None
                 ) -> tuple[tuple[State, float], ...]:
    """Exact values per entry state: a non-empty list of ``{state: [...], value: v}``."""
    if not isinstance(value, list) or not value:
        raise doc.error("expected exact values: a non-empty list of {state: [...], value: v}, found "
                        f"{describe(value)}", path)
    out: list[tuple[State, float]] = []
    for i, item in enumerate(value):
        p = f"{path}[{i}]"
        check_keys(doc, item, p, EXACT_VALUE_KEYS, "an exact value")
        state = any_state(doc, item["state"], f"{p}.state", coords)
        if any(x == state for x, _ in out):
            raise doc.error(f"state {format_state(state)} has an exact value twice", f"{p}.state")
        out.append((state, probability(doc, item["value"], f"{p}.value")))
    return tuple(out)


def state_data(state: State) -> Any:
    """A state as YAML data (a tuple as a list)."""
    return list(state) if isinstance(state, tuple) else state


def condition_data(cond: Condition) -> Any:
    """A condition as YAML data, as :func:`condition` reads it (a list of states, or a region)."""
    if cond.region is None:
        return [state_data(x) for x in cond.states]
    region_ = cond.region
    names_ = region_.coordinates
    assert names_ is not None  # regions read from files name their coordinates
    out: list[dict[str, Any]] = []
    for con in region_.constraints:
        coords_ = [names_[i] for i in con.coords]
        if isinstance(con, Ball):
            out.append({"ball": coords_, "center": list(con.center), "radius": con.radius})
        else:
            out.append({"box": coords_, "low": list(con.low), "high": list(con.high)})
    return {"region": out}


def rollouts_data(counts: Sequence[RolloutCounts]) -> Any:
    """Rollout counts as YAML data, as :func:`rollouts` reads them (pooled: one mapping)."""
    if len(counts) == 1 and counts[0].state is None:
        return {"successes": counts[0].successes, "trials": counts[0].trials}
    return [{"state": state_data(r.state), "successes": r.successes, "trials": r.trials}
            for r in counts if r.state is not None]


def exact_values_data(values: Sequence[tuple[State, float]]) -> list[dict[str, Any]]:
    """Exact values as YAML data, as :func:`exact_values` reads them."""
    return [{"state": state_data(x), "value": v} for x, v in values]


class _Dumper(yaml.SafeDumper):
    """Writes lists of scalars, and small mappings of scalars, on one line."""


def _flat(value: Any) -> bool:
    return not isinstance(value, dict | list)


def _represent_list(dumper: yaml.SafeDumper, data: list[Any]) -> yaml.Node:
    flow = all(_flat(v) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


def _represent_dict(dumper: yaml.SafeDumper, data: dict[str, Any]) -> yaml.Node:
    flow = len(data) <= 4 and all(_flat(v) or (isinstance(v, list) and all(_flat(x) for x in v))
                                  for v in data.values())
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=flow)


_Dumper.add_representer(list, _represent_list)
_Dumper.add_representer(dict, _represent_dict)


def dump_yaml(data: Any, header: str = "") -> str:
    """YAML text of plain data, leaves on one line; ``header`` lines become comments at the top."""
    comment = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    return comment + yaml.dump(data, Dumper=_Dumper, sort_keys=False, width=110)
