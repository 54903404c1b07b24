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

import importlib
import math
import os
import stat
import unicodedata
from collections.abc import Mapping, Sequence
from typing import Any, cast

import yaml

from hlm.errors import ModelFileError, ModelReadError, ModelSchemaError, ModelSyntaxError, did_you_mean
from hlm.model import Condition, RolloutCounts, Scalar, State
from hlm.numbers import Exact, from_text
from hlm.regions import Ball, Box, Constraint, Region

MAX_FILE_BYTES = 4 * 1024 * 1024
"""Largest model or library file read (4 MiB, far above any bundled one's 25 kB, and above a
:data:`MAX_NODES` document's size); a larger file (or text) is refused before parsing."""
MAX_DEPTH = 64
"""Deepest nesting of lists and mappings a document may have; deeper documents are refused."""
MAX_NODES = 200_000
"""Most YAML nodes (scalars, lists, mappings) a document may have: about 50,000 listed states of
three coordinates, parsed in about 4 s here; a larger document is refused as it is read."""
MAX_INTEGER = 2 ** 53
"""Counts (rollouts, steps, horizons) must lie below this: every integer up to it is a float exactly."""
MAX_NAME_LENGTH = 100
"""Longest name (subsystem, condition, library, model, coordinate)."""
NAME_RULE = (f"a name is 1 to {MAX_NAME_LENGTH} characters: letters, digits, spaces and _ - . : +, "
             "starting with a letter, a digit or _, not ending with a space")
"""The rule :func:`identifier` enforces, as its messages state it."""
_NAME_PUNCTUATION = frozenset("_-.:+ ")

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
        try:
            return loader.construct_object(node)
        except ValueError as exc:  # an integer of more digits than Python converts (4300)
            raise ModelSchemaError(f"cannot read the value '{str(node.value)[:40]}...': {exc}",
                                   file=self.file, path=path, line=node.start_mark.line + 1) from None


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
        return f"the text {shown_text(value)}"
    if isinstance(value, Exact):
        return f"the float {value!r}"
    if isinstance(value, int) and abs(value) >= 10 ** 30:
        return f"the int {shown_number(value)}"
    return f"the {type(value).__name__} {value!r}"


def shown_number(value: float) -> str:
    """A number for a message: as written, an integer of many digits cut short."""
    if isinstance(value, int) and abs(value) >= 10 ** 30:
        return f"{str(value)[:12]}... ({len(str(abs(value)))} digits)"
    return str(value)


def shown_text(value: str, width: int = 80) -> str:
    """Text for a message: quoted, control characters escaped, cut to ``width`` characters."""
    if value.isprintable() and len(value) <= width and "'" not in value:
        return f"'{value}'"
    out = repr(value[:width])
    return out + ("..." if len(value) > width else "")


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
    """Non-empty text (a reference, a file, a setting); names that are defined use :func:`identifier`."""
    if not isinstance(value, str) or not value:
        raise doc.error(f"expected a non-empty name, found {describe(value)}", path)
    return value


def name_problem(value: str) -> str | None:
    """Why ``value`` breaks :data:`NAME_RULE`, or None if it is a valid name.

    Names become parts of file names (run folders, policy files) and of PRISM
    comments, so none may hold a path separator, be ``.`` or ``..``, or hold a
    control character.
    """
    if not value:
        return "it is empty"
    if len(value) > MAX_NAME_LENGTH:
        return f"it has {len(value)} characters"
    for ch in value:
        if not (ch.isalnum() or ch in _NAME_PUNCTUATION):
            code = f"U+{ord(ch):04X}"
            label = unicodedata.name(ch, "").lower() or "a control character"
            return f"it holds {label} ({code})" if ch.isprintable() else \
                f"it holds a control character ({code})"
    if not (value[0].isalnum() or value[0] == "_"):
        return f"it starts with '{value[0]}'"
    if value.endswith(" "):
        return "it ends with a space"
    return None


def as_name(text: str) -> str:
    """``text`` made a valid name (characters outside :data:`NAME_RULE` become ``_``); for defaults."""
    out = "".join(ch if ch.isalnum() or ch in _NAME_PUNCTUATION else "_" for ch in text)
    out = out[:MAX_NAME_LENGTH].rstrip(" ")
    if not out:
        return "model"
    return out if out[0].isalnum() or out[0] == "_" else "_" + out[1:]


def identifier(doc: Doc, value: Any, path: str, what: str = "name") -> str:
    """A name the file defines (a subsystem, condition, library, coordinate or the model's name).

    Raises:
        ModelSchemaError: It is no text or breaks :data:`NAME_RULE` (the message states the rule).
    """
    if not isinstance(value, str):
        raise doc.error(f"expected a {what} (text), found {describe(value)}", path)
    problem = name_problem(value)
    if problem is not None:
        raise doc.error(f"expected a {what} ({NAME_RULE}), found {shown_text(value)}: {problem}", path)
    return value


def check_names(doc: Doc, value: dict[str, Any], path: str, what: str) -> None:
    """Every key of the mapping at ``path`` is a valid name (:func:`identifier`)."""
    for key in value:
        identifier(doc, key, f"{path}.{key}" if path else key, what)


def integer(doc: Doc, value: Any, path: str, minimum: int, what: str, maximum: int = MAX_INTEGER - 1
            ) -> int:
    """An integer in [minimum, maximum] (by default below :data:`MAX_INTEGER`, 2^53)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise doc.error(f"expected {what} (an integer), found {describe(value)}", path)
    if value < minimum:
        raise doc.error(f"expected {what} >= {minimum}, found {value}", path)
    if value > maximum:
        limit = "2^53 - 1" if maximum == MAX_INTEGER - 1 else str(maximum)
        raise doc.error(f"expected {what} <= {limit}, found {shown_number(value)}", path)
    return value


def probability(doc: Doc, value: Any, path: str) -> float:
    """A number in [0, 1]; a decimal keeps its exact rational (:class:`hlm.numbers.Exact`)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise doc.error(f"expected a probability (a number in [0, 1]), found {describe(value)}", path)
    if not (0.0 <= value <= 1.0) or math.isnan(value):
        raise doc.error(f"expected a probability in [0, 1], found {shown_number(value)}", path)
    return value if isinstance(value, Exact) else float(value)


def plain_state(doc: Doc, value: Any, path: str) -> State:
    def scalar(v: Any, p: str) -> Scalar:
        if v is None or isinstance(v, dict | list):
            raise doc.error(
                "expected a state (a scalar or a list of scalars such as [1, 1, 0]), "
                f"found {describe(v) if not isinstance(v, list) else 'a nested list'}", p)
        if isinstance(v, int) and not isinstance(v, bool):
            number(doc, v, p, "a state's integer")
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
    names = tuple(identifier(doc, v, f"state[{i}]", "coordinate name") for i, v in enumerate(value))
    for i, name in enumerate(names):
        if name in names[:i]:
            raise doc.error(f"coordinate '{name}' is named twice", f"state[{i}]")
    return names


def counted(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def state_list(coords: Sequence[str]) -> str:
    return "state: [" + ", ".join(coords) + "]"


def number(doc: Doc, value: Any, path: str, what: str) -> float:
    """A finite number that a float holds exactly (an integer beyond 2^53 may not be one).

    States are compared with regions, and regions are kept in floats: an integer a float
    rounds (2^53 + 1 to 2^53) would fall into sets it is not in, so it is refused.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise doc.error(f"expected a number ({what}), found {describe(value)}", path)
    if isinstance(value, int):
        try:
            exact = float(value) == value
        except OverflowError:
            exact = False
        if not exact:
            raise doc.error(f"expected a number ({what}) that a float holds exactly (every integer of "
                            f"magnitude at most 2^53 = {MAX_INTEGER} is one), found {describe(value)}",
                            path)
        return value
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



if yaml.__with_libyaml__:
    _CParser: Any = importlib.import_module("yaml._yaml").CParser

    class _Events(_CParser):  # type: ignore[misc]
        """YAML events from libyaml's parser (about ten times faster than PyYAML's)."""

        def __init__(self, text: str) -> None:
            _CParser.__init__(self, text)
else:  # pragma: no cover - a PyYAML built without libyaml
    class _Events(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser):  # type: ignore[no-redef]
        """YAML events from PyYAML's own parser."""

        def __init__(self, text: str) -> None:
            yaml.reader.Reader.__init__(self, text)
            yaml.scanner.Scanner.__init__(self)
            yaml.parser.Parser.__init__(self)


class _Loader(yaml.composer.Composer, _Events, yaml.constructor.SafeConstructor, yaml.resolver.Resolver):
    """The safe loader, refusing anchors, aliases, nesting deeper than :data:`MAX_DEPTH` and
    documents of more than :data:`MAX_NODES` nodes.

    Aliases let a few hundred bytes stand for billions of nodes (or for a node inside
    itself); no model or library needs them. PyYAML's composer (Python, over libyaml's
    events where PyYAML has libyaml) recurses per level, so the depth is bounded before it
    recurses further. Decimals become :class:`hlm.numbers.Exact`.
    """

    def __init__(self, text: str, file: str) -> None:
        _Events.__init__(self, text)
        yaml.constructor.SafeConstructor.__init__(self)
        yaml.resolver.Resolver.__init__(self)
        yaml.composer.Composer.__init__(self)
        self.file = file
        self.depth = 0
        self.nodes = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            kind = "alias" if isinstance(event, yaml.AliasEvent) else "anchor"
            sign = "*" if kind == "alias" else "&"
            raise ModelSyntaxError(
                f"expected plain YAML without anchors and aliases (&name, *name), found the {kind} "
                f"{sign}{str(getattr(event, 'anchor', ''))[:40]}; write the value out",
                file=self.file, line=event.start_mark.line + 1)
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise ModelSyntaxError(f"expected at most {MAX_NODES} YAML nodes (values, lists and mappings), "
                                   "found more", file=self.file, line=event.start_mark.line + 1)
        self.depth += 1
        try:
            if self.depth > MAX_DEPTH:
                raise ModelSyntaxError(f"expected lists and mappings nested at most {MAX_DEPTH} deep, "
                                       "found deeper nesting", file=self.file,
                                       line=event.start_mark.line + 1)
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def _construct_float(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> float:
    value = float(loader.construct_yaml_float(node))
    return from_text(str(node.value), value)


_Loader.add_constructor("tag:yaml.org,2002:float", _construct_float)


def _represent_exact(dumper: yaml.SafeDumper, data: Exact) -> yaml.Node:
    return dumper.represent_scalar("tag:yaml.org,2002:float", data.decimal())


# Every safe dumper (yaml.safe_dump too) writes a number read from a file as it was written.
yaml.SafeDumper.add_representer(Exact, _represent_exact)


def read_document(text: str, file: str, what: str, as_mapping: str) -> tuple[Doc, dict[str, Any]]:
    """Parse one YAML document that must be a mapping; the document (with its lines) and its data.

    The safe loader only, without anchors or aliases, nested at most :data:`MAX_DEPTH`
    deep, of at most :data:`MAX_FILE_BYTES` characters.

    Args:
        text: The YAML text.
        file: Name used in messages.
        what: What the file holds, for messages (``a model (version: 1, ...)``).
        as_mapping: The same as a mapping (``a model (a mapping with version: 1, ...)``).

    Raises:
        ModelSyntaxError: The text is not YAML, is too large or too deep, or uses anchors or aliases.
        ModelSchemaError: The file is empty or not a mapping.
    """
    if len(text) > MAX_FILE_BYTES:
        raise ModelSyntaxError(f"expected {what} of at most {MAX_FILE_BYTES // 2 ** 20} MiB, found "
                               f"{len(text)} characters", file=file)
    doc = Doc(file)
    loader = None
    try:
        loader = _Loader(text, file)
        node = loader.get_single_node()
        if node is None:
            raise ModelSchemaError(f"the file is empty; expected {what}", file=file)
        raw = doc.convert(node, "", loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        problem = " ".join(str(x) for x in (exc.context, exc.problem) if x)
        raise ModelSyntaxError(f"YAML syntax error: {problem}", file=file,
                               line=mark.line + 1 if mark else None) from None
    except yaml.reader.ReaderError as exc:  # a character YAML does not allow (NUL, most control codes)
        line = text.count("\n", 0, max(0, exc.position)) + 1
        code = ord(exc.character) if isinstance(exc.character, str) else int(exc.character)
        raise ModelSyntaxError(f"YAML syntax error: the character U+{code:04X} is not allowed in YAML "
                               "text", file=file, line=line) from None
    except yaml.YAMLError as exc:
        raise ModelSyntaxError(f"YAML error: {exc}", file=file) from None
    finally:
        if loader is not None:
            loader.dispose()
    if not isinstance(raw, dict):
        raise doc.error(f"expected {as_mapping}, found {describe(raw)}", "")
    return doc, raw


def read_file_bytes(path: str, what: str, limit: int = MAX_FILE_BYTES, pipes: bool = False) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes, read with that cap.

    Opening does not block (a FIFO without a writer would), and devices such as
    ``/dev/zero`` are refused before reading.

    Args:
        path: The file.
        what: What it holds, for messages.
        limit: The most bytes read.
        pipes: Also read a pipe (``hlm-check <(...)``), up to ``limit`` bytes.

    Raises:
        ModelReadError: It is missing, unreadable, no regular file (a directory, a device,
            a FIFO unless ``pipes``) or larger than ``limit``.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ModelReadError(f"cannot read the {what}: {exc.strerror or exc}", file=path) from None
    try:
        mode = os.fstat(fd).st_mode
        if pipes and stat.S_ISFIFO(mode):
            os.set_blocking(fd, True)
        elif not stat.S_ISREG(mode):
            kind = ("a directory" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode)
                    else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "no regular file")
            raise ModelReadError(f"cannot read the {what}: expected a regular file, found {kind}",
                                 file=path)
        chunks: list[bytes] = []
        size = 0
        while size <= limit:
            block = os.read(fd, min(1 << 20, limit + 1 - size))
            if not block:
                break
            chunks.append(block)
            size += len(block)
    except OSError as exc:
        raise ModelReadError(f"cannot read the {what}: {exc.strerror or exc}", file=path) from None
    finally:
        os.close(fd)
    if size > limit:
        raise ModelReadError(f"cannot read the {what}: expected at most {limit // 2 ** 20} MiB, "
                             f"found a larger file", file=path)
    return b"".join(chunks)


def read_file_text(path: str, what: str, pipes: bool = False) -> str:
    """The UTF-8 text of a regular file (or, with ``pipes``, a pipe) of at most :data:`MAX_FILE_BYTES` bytes.

    Raises:
        ModelReadError: It cannot be read, is no regular file, is too large or is not UTF-8 text.
    """
    data = read_file_bytes(path, what, pipes=pipes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelReadError(f"cannot read the {what}: {exc}", file=path) from None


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
