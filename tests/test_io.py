"""Model-file loading: the format, and every bad-input case with its message."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hlm import build_hlm, load_model, parse_model
from hlm.errors import (
    AssumptionError,
    ModelFileError,
    ModelReadError,
    ModelSchemaError,
    ModelSyntaxError,
    ModelValidationError,
    NotComposableError,
    UnknownNameError,
)
from hlm_cli.check import main

BASE = """\
version: 1
initial: a
target: goal
conditions:
  a: [a]
  b: [b]
  goal: [goal]
subsystems:
  s1: {entry: a, exit: b, horizon: 10, success_prob: 0.9}
  s2: {entry: b, exit: goal, horizon: 10, success_prob: 0.8}
"""


def test_base_model_loads() -> None:
    spec = parse_model(BASE, "m.yaml")
    assert spec.name == "m"
    assert spec.initial == "a"
    assert [s.name for s in spec.subsystems] == ["s1", "s2"]
    assert spec.subsystem("s2").horizon == 10
    assert spec.line_of("subsystems.s2") == 10


def test_states_become_tuples_and_rollouts_parse() -> None:
    text = """\
version: 1
initial: [1, 1, 0]
target: goal
threshold: 0.9
conditions:
  start: [[1, 1, 0], [1, 1, 1]]
  goal: [[1, 18, 0]]
subsystems:
  c0:
    entry: [start]
    exit: goal
    horizon: 100
    rollouts: [{state: [1, 1, 0], successes: 291, trials: 300},
               {state: [1, 1, 1], successes: 9, trials: 10}]
    max_success_prob: 0.95
"""
    spec = parse_model(text)
    assert spec.initial == (1, 1, 0)
    assert spec.conditions["start"].states == ((1, 1, 0), (1, 1, 1))
    c0 = spec.subsystem("c0")
    assert c0.rollouts[1].state == (1, 1, 1)
    assert c0.estimate == pytest.approx(300 / 310)
    assert c0.max_success_prob == 0.95
    assert spec.threshold == 0.9


def _replace(old: str, new: str) -> str:
    assert old in BASE
    return BASE.replace(old, new)


# (document, error class, exact message fragment, line)
CASES = {
    "yaml syntax": ("version: 1\ninitial: [a\n", ModelSyntaxError, "YAML syntax error", 3),
    "missing version": (_replace("version: 1\n", ""), ModelSchemaError,
                        "missing required key 'version' (expected version: 1)", None),
    "wrong version": (_replace("version: 1", "version: 2"), ModelSchemaError,
                      "version: unsupported format version: expected 1, found the int 2", 1),
    "unknown key": (_replace("success_prob: 0.9", "sucess_prob: 0.9"), ModelSchemaError,
                    "subsystems.s1.sucess_prob: unknown key 'sucess_prob'; did you mean 'success_prob'?",
                    9),
    "unknown top key": (BASE + "horizon: 3\n", ModelSchemaError, "horizon: unknown key 'horizon'", 11),
    "missing key": (_replace("horizon: 10, success_prob: 0.9", "success_prob: 0.9"), ModelSchemaError,
                    "subsystems.s1: missing required key 'horizon' in subsystem 's1'", 9),
    "missing target": (_replace("target: goal\n", ""), ModelSchemaError,
                       "missing required key 'target'", None),
    "wrong type": (_replace("horizon: 10, success_prob: 0.9", "horizon: ten, success_prob: 0.9"),
                   ModelSchemaError,
                   "subsystems.s1.horizon: expected a positive horizon (an integer), found the text 'ten'",
                   9),
    "boolean horizon": (_replace("horizon: 10, success_prob: 0.9", "horizon: true, success_prob: 0.9"),
                        ModelSchemaError, "found the boolean true", 9),
    "conditions not a mapping": (_replace("conditions:\n  a: [a]\n  b: [b]\n  goal: [goal]\n",
                                          "conditions: [a, b]\n"),
                                 ModelSchemaError, "conditions: expected a non-empty mapping of conditions",
                                 4),
    "probability above 1": (_replace("success_prob: 0.9", "success_prob: 1.2"), ModelSchemaError,
                            "subsystems.s1.success_prob: expected a probability in [0, 1], found 1.2", 9),
    "negative probability": (_replace("success_prob: 0.9", "success_prob: -0.1"), ModelSchemaError,
                             "expected a probability in [0, 1], found -0.1", 9),
    "cap above 1": (_replace("success_prob: 0.9", "max_success_prob: 1.5"), ModelSchemaError,
                    "subsystems.s1.max_success_prob: expected a probability in [0, 1], found 1.5", 9),
    "threshold above 1": (_replace("target: goal\n", "target: goal\nthreshold: 95\n"), ModelSchemaError,
                          "threshold: expected a probability in [0, 1], found 95", 4),
    "successes above trials": (_replace("success_prob: 0.9", "rollouts: {successes: 12, trials: 10}"),
                               ModelSchemaError,
                               "subsystems.s1.rollouts.successes: successes (12) exceed trials (10)", 9),
    "negative count": (_replace("success_prob: 0.9", "rollouts: {successes: -1, trials: 10}"),
                       ModelSchemaError,
                       "subsystems.s1.rollouts.successes: expected a success count >= 0, found -1", 9),
    "per-state counts outside entry": (
        _replace("success_prob: 0.9", "rollouts: [{state: b, successes: 1, trials: 2}]"),
        ModelValidationError, "subsystems.s1.rollouts[0].state: state b is not in the entry set of 's1'",
        9),
    "non-positive horizon": (_replace("horizon: 10, success_prob: 0.9", "horizon: 0, success_prob: 0.9"),
                             ModelSchemaError,
                             "subsystems.s1.horizon: expected a positive horizon >= 1, found 0", 9),
    "duplicate subsystem": (BASE + "  s1: {entry: b, exit: goal, horizon: 3}\n", ModelSchemaError,
                            "subsystems.s1: duplicate name 's1' (first given on line 9)", 11),
    "duplicate condition": (_replace("  b: [b]\n", "  b: [b]\n  a: [c]\n"), ModelSchemaError,
                            "conditions.a: duplicate name 'a' (first given on line 5)", 7),
    "unknown condition": (_replace("exit: b,", "exit: bb,"), UnknownNameError,
                          "subsystems.s1.exit: unknown condition 'bb'; did you mean 'b'?", 9),
    "unknown target": (_replace("target: goal", "target: gaol"), UnknownNameError,
                       "target: unknown condition 'gaol'; did you mean 'goal'?", 3),
    "target no exit": (_replace("exit: goal,", "exit: a,"), AssumptionError,
                       "target: the target 'goal' is no subsystem's exit set", 3),
    "nothing at initial": (_replace("initial: a", "initial: b2"), AssumptionError,
                           "initial: no subsystem is available at the initial state b2", 2),
    "not composable": (_replace("  b: [b]\n", "  b: [b, b2]\n  bb: [b]\n").replace("entry: b,", "entry: bb,"),
                       NotComposableError,
                       "subsystems.s1.exit: 's1' and 's2' are not composable: the exit set of 's1' ('b') "
                       "partly overlaps the entry set of 's2' (state b is in both, b2 only in the exit set)",
                       10),
    "exit overlaps target": (
        _replace("  goal: [goal]\n", "  goal: [goal]\n  gx: [goal, zz]\n")
        + "  s3: {entry: a, exit: gx, horizon: 5}\n",
        NotComposableError,
        "subsystems.s3.exit: the exit set of 's3' ('gx') partly overlaps the target 'goal' "
        "(state goal is in both, zz only in the exit set)", 12),
    "empty condition": (_replace("  b: [b]", "  b: []"), ModelSchemaError,
                        "conditions.b: condition 'b' is empty; a condition needs at least one state", 6),
    "empty file": ("", ModelSchemaError, "the file is empty", None),
    "not a mapping": ("- 1\n- 2\n", ModelSchemaError, "expected a model (a mapping with version: 1, ...)",
                      None),
}


def _load(text: str) -> None:
    build_hlm(parse_model(text, "bad.yaml"))


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_message(case: str) -> None:
    text, cls, fragment, line = CASES[case]
    with pytest.raises((ModelFileError, ModelValidationError)) as info:
        _load(text)
    exc = info.value
    problems = exc.problems if isinstance(exc, ModelValidationError) else (exc,)
    if cls is not ModelValidationError:
        assert isinstance(problems[0], cls)
    first = problems[0]
    assert re.search(re.escape(fragment), str(first)), str(first)
    assert first.file == "bad.yaml"
    assert first.line == line
    where = "bad.yaml" if line is None else f"bad.yaml:{line}"
    assert str(first).startswith(where + ": ")


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_cli_exit_2_one_message(case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    text, _, fragment, _ = CASES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.startswith(f"hlm-check: error: {path}")
    assert fragment in err


def test_problems_are_collected_together() -> None:
    text = _replace("exit: b,", "exit: bb,").replace("exit: goal,", "exit: gool,")
    with pytest.raises(ModelValidationError) as info:
        parse_model(text, "bad.yaml")
    assert [p.path for p in info.value.problems] == ["subsystems.s1.exit", "subsystems.s2.exit"]


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ModelReadError, match=re.escape("cannot read the model file: No such file")):
        load_model(tmp_path / "missing.yaml")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ModelReadError, match="cannot read the model file"):
        load_model(tmp_path / "bin.yaml")


def test_unreadable_file_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path / "missing.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot read the model file" in err


# Region conditions (issue 8): the coordinates' names, regions, and every bad input's message.

REGION_BASE = """\
version: 1
state: [x, y, vx, vy]
initial: [1.5, 1.5, 0.0, 0.0]
target: goal
conditions:
  start:
    region:
      - {ball: [x, y], center: [1.5, 1.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  door: [[5.5, 2.5, 0, 0]]
  goal:
    region:
      - {box: [x, y], low: [9.0, 16.0], high: [11.0, 18.0]}
subsystems:
  s1: {entry: start, exit: door, horizon: 10, success_prob: 0.9}
  s2: {entry: door, exit: goal, horizon: 10, success_prob: 0.8}
"""


def _region(old: str, new: str) -> str:
    assert old in REGION_BASE, old
    return REGION_BASE.replace(old, new, 1)


def test_region_model_loads() -> None:
    spec = parse_model(REGION_BASE, "r.yaml")
    assert spec.coordinates == ("x", "y", "vx", "vy")
    assert spec.initial == (1.5, 1.5, 0.0, 0.0)
    start = spec.conditions["start"]
    assert start.states == () and start.region is not None and start.region.name == "start"
    assert start.region.describe() == ("ball [x, y] center [1.5, 1.5] radius 0.5 and "
                                       "ball [vx, vy] center [0, 0] radius 0.5")
    assert spec.conditions["door"].states == ((5.5, 2.5, 0, 0),)
    assert spec.conditions["goal"].region is not None
    inside = spec.conditions["goal"].contains([[10.0, 17.0, 5.0, -5.0], [8.9, 17.0, 0, 0]])
    assert inside.tolist() == [True, False]
    assert spec.has_regions and spec.entry_has_region(spec.subsystem("s1"))
    assert spec.in_entry_set(spec.subsystem("s1"), (1.5, 1.9, 0.3, 0.3))
    assert not spec.in_entry_set(spec.subsystem("s1"), (1.5, 2.1, 0.0, 0.0))
    assert spec.entry_set(spec.subsystem("s1")) == frozenset()  # a region lists no states
    # one coordinate may go without a list
    one = parse_model(_region("{box: [x, y], low: [9.0, 16.0], high: [11.0, 18.0]}",
                              "{box: x, low: 9, high: 11}"))
    goal = one.conditions["goal"].region
    assert goal is not None and goal.describe() == "box [x] low [9] high [11]" and goal.free == (1, 2, 3)


def test_discrete_models_are_unchanged_by_state() -> None:
    spec = parse_model(BASE, "m.yaml")
    assert spec.coordinates is None and not spec.has_regions
    assert spec.conditions["a"].region is None and spec.conditions["a"].contains("a").tolist() == [True]


REGION_CASES = {
    "unknown coordinate": (
        _region("ball: [vx, vy]", "ball: [vxx, vy]"), ModelSchemaError,
        "conditions.start.region[1].ball[0]: unknown coordinate 'vxx'; did you mean 'vx'? "
        "(state: [x, y, vx, vy])", 9),
    "coordinate in two constraints": (
        _region("ball: [vx, vy]", "ball: [x, vy]"), ModelSchemaError,
        "conditions.start.region[1].ball[0]: coordinate 'x' is already constrained by region[0]; a "
        "coordinate may appear in at most one constraint of a region", 9),
    "coordinate twice in a constraint": (
        _region("ball: [vx, vy]", "ball: [vx, vx]"), ModelSchemaError,
        "conditions.start.region[1].ball[1]: coordinate 'vx' is named twice in this constraint", 9),
    "radius zero": (
        _region("radius: 0.5}", "radius: 0}"), ModelSchemaError,
        "conditions.start.region[0].radius: expected a radius > 0, found 0", 8),
    "negative radius": (
        _region("radius: 0.5}", "radius: -1}"), ModelSchemaError,
        "conditions.start.region[0].radius: expected a radius > 0, found -1", 8),
    "radius not a number": (
        _region("radius: 0.5}", "radius: big}"), ModelSchemaError,
        "conditions.start.region[0].radius: expected a number (a radius > 0), found the text 'big'", 8),
    "low above high": (
        _region("low: [9.0, 16.0]", "low: [12.0, 16.0]"), ModelSchemaError,
        "conditions.goal.region[0].low[0]: low 12.0 exceeds high 11.0 for coordinate 'x'", 13),
    "center of the wrong length": (
        _region("center: [1.5, 1.5]", "center: [1.5, 1.5, 0]"), ModelSchemaError,
        "conditions.start.region[0].center: expected 2 numbers for center (one per coordinate of [x, y]), "
        "found 3", 8),
    "low of the wrong length": (
        _region("low: [9.0, 16.0]", "low: [9.0]"), ModelSchemaError,
        "conditions.goal.region[0].low: expected 2 numbers for low (one per coordinate of [x, y]), found 1",
        13),
    "high of the wrong length": (
        _region("high: [11.0, 18.0]", "high: [11.0, 18.0, 1.0]"), ModelSchemaError,
        "conditions.goal.region[0].high: expected 2 numbers for high (one per coordinate of [x, y]), "
        "found 3", 13),
    "center not finite": (
        _region("center: [1.5, 1.5]", "center: [.nan, 1.5]"), ModelSchemaError,
        "conditions.start.region[0].center[0]: expected a finite number (center of coordinate 'x'), "
        "found nan", 8),
    "both ball and box": (
        _region("{ball: [vx, vy],", "{ball: [vx, vy], box: [vx, vy],"), ModelSchemaError,
        "conditions.start.region[1]: a constraint is a ball or a box, found both 'ball' and 'box'", 9),
    "neither ball nor box": (
        _region("{ball: [vx, vy], center: [0, 0]", "{center: [0, 0]"), ModelSchemaError,
        "conditions.start.region[1]: a constraint needs 'ball' (with center and radius) or 'box' (with "
        "low and high), found neither", 9),
    "box key in a ball": (
        _region("{ball: [vx, vy], center: [0, 0]", "{ball: [vx, vy], low: [0, 0]"), ModelSchemaError,
        "conditions.start.region[1].low: unknown key 'low' (allowed: ball, center, radius)", 9),
    "missing radius": (
        _region("{ball: [vx, vy], center: [0, 0], radius: 0.5}", "{ball: [vx, vy], center: [0, 0]}"),
        ModelSchemaError,
        "conditions.start.region[1]: missing required key 'radius' in a ball constraint", 9),
    "constraint not a mapping": (
        _region("      - {ball: [vx, vy], center: [0, 0], radius: 0.5}\n", "      - vx\n"), ModelSchemaError,
        "conditions.start.region[1]: expected a constraint (a mapping such as {ball: [x, y], center: "
        "[0, 0], radius: 1} or {box: [x], low: [0], high: [1]}), found the text 'vx'", 9),
    "no coordinates named": (
        _region("ball: [x, y]", "ball: []"), ModelSchemaError,
        "conditions.start.region[0].ball: expected a coordinate name or a non-empty list of names "
        "(state: [x, y, vx, vy]), found a list", 8),
    "empty region": (
        _region("    region:\n      - {ball: [x, y], center: [1.5, 1.5], radius: 0.5}\n"
                "      - {ball: [vx, vy], center: [0, 0], radius: 0.5}\n", "    region: []\n"),
        ModelSchemaError,
        "conditions.start.region: expected a region (a non-empty list of ball and box constraints), "
        "found a list", 7),
    "misspelt region": (  # the line of the key's value, as for every key
        _region("    region:\n      - {ball: [x, y]", "    regions:\n      - {ball: [x, y]"),
        ModelSchemaError,
        "conditions.start.regions: unknown key 'regions'; did you mean 'region'? (allowed: region)", 8),
    "region without state": (
        _region("state: [x, y, vx, vy]\n", ""), ModelSchemaError,
        "conditions.start.region: condition 'start' is a region, but the model names no coordinates; "
        "add state: [x, y, ...] listing them", 7),
    "empty state": (
        _region("state: [x, y, vx, vy]", "state: []"), ModelSchemaError,
        "state: expected a non-empty list of coordinate names (state: [x, y, ...]), found a list", 2),
    "coordinate named twice": (
        _region("state: [x, y, vx, vy]", "state: [x, y, vx, x]"), ModelSchemaError,
        "state[3]: coordinate 'x' is named twice", 2),
    "coordinate not a name": (
        _region("state: [x, y, vx, vy]", "state: [x, y, vx, 4]"), ModelSchemaError,
        "state[3]: expected a coordinate name (text), found the int 4", 2),
    "initial of the wrong length": (
        _region("initial: [1.5, 1.5, 0.0, 0.0]", "initial: [1.5, 1.5, 0.0]"), ModelSchemaError,
        "initial: expected a state of 4 numbers (one per coordinate of state: [x, y, vx, vy]), found 3", 3),
    "initial not a list": (
        _region("initial: [1.5, 1.5, 0.0, 0.0]", "initial: start"), ModelSchemaError,
        "initial: expected a state of 4 numbers (one per coordinate of state: [x, y, vx, vy]), found the "
        "text 'start'", 3),
    "initial with text": (
        _region("initial: [1.5, 1.5, 0.0, 0.0]", "initial: [1.5, a, 0.0, 0.0]"), ModelSchemaError,
        "initial[1]: expected a number (coordinate 'y'), found the text 'a'", 3),
    "listed state of the wrong length": (
        _region("door: [[5.5, 2.5, 0, 0]]", "door: [[5.5, 2.5]]"), ModelSchemaError,
        "conditions.door[0]: expected a state of 4 numbers (one per coordinate of state: [x, y, vx, vy]), "
        "found 2", 10),
    "listed state with a boolean": (
        _region("door: [[5.5, 2.5, 0, 0]]", "door: [[5.5, 2.5, 0, true]]"), ModelSchemaError,
        "conditions.door[0][3]: expected a number (coordinate 'vy'), found the boolean true", 10),
    "condition neither list nor region": (
        _region("door: [[5.5, 2.5, 0, 0]]", "door: 7"), ModelSchemaError,
        "conditions.door: expected a list of states or {region: [...]}, found the int 7", 10),
    "rollout state of the wrong length": (
        _region("success_prob: 0.9}", "rollouts: [{state: [1.5, 1.5], successes: 1, trials: 2}]}"),
        ModelSchemaError,
        "subsystems.s1.rollouts[0].state: expected a state of 4 numbers (one per coordinate of state: "
        "[x, y, vx, vy]), found 2", 15),
    "rollout state outside the region": (
        _region("success_prob: 0.9}", "rollouts: [{state: [3.0, 1.5, 0, 0], successes: 1, trials: 2}]}"),
        ModelValidationError,
        "subsystems.s1.rollouts[0].state: state [3.0, 1.5, 0, 0] is not in the entry set of 's1'", 15),
}


@pytest.mark.parametrize("case", sorted(REGION_CASES))
def test_bad_region_input_message(case: str) -> None:
    text, cls, fragment, line = REGION_CASES[case]
    with pytest.raises((ModelFileError, ModelValidationError)) as info:
        _load(text)
    exc = info.value
    problems = exc.problems if isinstance(exc, ModelValidationError) else (exc,)
    if cls is not ModelValidationError:
        assert isinstance(problems[0], cls)
    first = problems[0]
    assert re.search(re.escape(fragment), str(first)), str(first)
    assert first.file == "bad.yaml" and first.line == line
    assert str(first).startswith(f"bad.yaml:{line}: ")


@pytest.mark.parametrize("case", sorted(REGION_CASES))
def test_bad_region_input_cli_exit_2_one_message(case: str, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    text, _, fragment, line = REGION_CASES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.count("\n") == 1
    assert err.startswith(f"hlm-check: error: {path}:{line}: ")
    assert fragment in err
