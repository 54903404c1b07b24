"""Untrusted input (issue 22, items 4-9 and the library digest): each test names its item.

Every test first reproduces what the issue reports (a hang, a traceback, a file outside the
library, a wrong verdict) and then shows the located error or the right answer.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import time
from fractions import Fraction
from pathlib import Path

import pytest
import yaml

from hlm import build_hlm
from hlm.errors import ModelReadError, ModelSchemaError, ModelSyntaxError
from hlm.fields import MAX_DEPTH, MAX_FILE_BYTES, MAX_NODES, NAME_RULE
from hlm.io import dump_model, load_model, parse_model
from hlm.library import (
    dump_library,
    library_digest,
    load_library,
    parse_library,
    sha256_of,
)
from hlm.numbers import Exact, exact_of, parse_decimal
from hlm_cli.check import main as check
from tests.conftest import MODELS, requires_storm
from verification.decide import product_at_least
from verification.prism import to_prism
from verification.reachability import max_reach_graph, max_reach_probability
from verification.storm import check_prism
from verification.synthesis import SynthesisProblem

TRANSFER = MODELS / "transfer"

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
  s2: {entry: b, exit: goal, horizon: 10, success_prob: 0.9}
"""


# -- item 4: unbounded input --------------------------------------------------------------------


def laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    return "version: 1\n" + "\n".join(lines) + "\n"


def test_item4_alias_bomb_refused_at_once() -> None:
    text = laughs()
    assert len(text) < 600
    start = time.perf_counter()
    with pytest.raises(ModelSyntaxError, match=re.escape(
            "bomb.yaml:2: expected plain YAML without anchors and aliases (&name, *name), found the "
            "anchor &a0; write the value out")):
        parse_model(text, "bomb.yaml")
    assert time.perf_counter() - start < 1.0


def test_item4_recursive_alias_refused() -> None:
    text = BASE.replace("initial: a", "initial: &a [*a]")
    with pytest.raises(ModelSyntaxError, match=re.escape("m.yaml:2: expected plain YAML without anchors "
                                                         "and aliases (&name, *name), found the anchor &a")):
        parse_model(text, "m.yaml")


def test_item4_alias_without_anchor_in_a_value_refused() -> None:
    text = BASE + "x: *nothing\n"
    with pytest.raises(ModelSyntaxError, match=re.escape("found the alias *nothing")):
        parse_model(text, "m.yaml")


@pytest.mark.parametrize(("depth", "message"), [
    (MAX_DEPTH + 1, f"m.yaml:2: expected lists and mappings nested at most {MAX_DEPTH} deep, found deeper "
                    "nesting"),
    # libyaml's parser stops at its own limit first (PyYAML without libyaml reaches ours)
    (100_000, "m.yaml:2: " + ("YAML syntax error: while increasing flow level exceeded maximum nesting depth"
                              if yaml.__with_libyaml__ else
                              f"expected lists and mappings nested at most {MAX_DEPTH} deep"))])
def test_item4_deep_nesting_refused_without_recursion_error(depth: int, message: str) -> None:
    text = "version: 1\ninitial: " + "[" * depth + "]" * depth + "\n"
    start = time.perf_counter()
    with pytest.raises(ModelSyntaxError, match=re.escape(message)):
        parse_model(text, "m.yaml")
    assert time.perf_counter() - start < 10.0
    # As deep as allowed still loads (and then fails on its content, not on its depth).
    ok = "version: 1\ninitial: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "\n"
    with pytest.raises(ModelSchemaError, match="missing required key"):
        parse_model(ok, "m.yaml")


def test_item4_large_text_refused_before_parsing(tmp_path: Path) -> None:
    big = tmp_path / "big.yaml"
    with open(big, "w") as f:
        f.write(BASE)
        f.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(ModelReadError, match=re.escape(
            f"{big}: cannot read the model file: expected at most {MAX_FILE_BYTES // 2 ** 20} MiB, "
            "found a larger file")):
        load_model(big)
    with pytest.raises(ModelSyntaxError, match=re.escape(f"of at most {MAX_FILE_BYTES // 2 ** 20} MiB")):
        parse_model(BASE + " " * MAX_FILE_BYTES)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_item4_device_as_model_refused_without_hanging(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ModelReadError, match=re.escape(
            "/dev/zero: cannot read the model file: expected a regular file, found a device")):
        load_model("/dev/zero")
    assert check(["/dev/zero"]) == 2
    assert "found a device" in capsys.readouterr().err


def test_item4_huge_integer_text_is_a_located_error() -> None:
    text = BASE.replace("horizon: 10, success_prob: 0.9}\n  s2", "horizon: " + "9" * 5000 +
                        ", success_prob: 0.9}\n  s2")
    with pytest.raises(ModelSchemaError, match=re.escape("m.yaml:9: subsystems.s1.horizon: cannot read "
                                                         "the value '99999")):
        parse_model(text, "m.yaml")


def test_item4_unsafe_tags_refused() -> None:
    text = BASE + "x: !!python/name:os.system ''\n"
    with pytest.raises(ModelSyntaxError, match=re.escape("m.yaml:11: YAML syntax error")):
        parse_model(text, "m.yaml")


# -- item 6: names become paths -----------------------------------------------------------------


@pytest.mark.parametrize(("name", "why"), [
    ("../../../x", "it holds solidus (U+002F)"),
    ("a\\b", "it holds reverse solidus (U+005C)"),
    ("..", "it starts with '.'"),
    (".", "it starts with '.'"),
    ("a\nb", "it holds a control character (U+000A)"),
    ("a\x00b", "it holds a control character (U+0000)"),
    ("", "it is empty"),
    ("-rf", "it starts with '-'"),
    ("x" * 101, "it has 101 characters"),
])
def test_item6_subsystem_names_that_are_no_names_refused(name: str, why: str) -> None:
    text = BASE.replace("  s1:", f"  {json.dumps(name)}:")
    with pytest.raises(ModelSchemaError, match=re.escape(f"expected a subsystem name ({NAME_RULE}), found ")
                       + ".*" + re.escape(f": {why}")):
        parse_model(text, "m.yaml")


def test_item6_every_kind_of_name_is_checked_with_its_line() -> None:
    cases = {
        "condition name": (BASE.replace("  b: [b]", '  "../b": [b]').replace("exit: b", 'exit: "../b"')
                           .replace("entry: b", 'entry: "../b"'), "m.yaml:6: conditions.../b"),
        "model name": (BASE + 'name: "x/y"\n', "m.yaml:11: name"),
        "coordinate name": ("version: 1\nstate: [x, \"y/z\"]\ninitial: [0, 0]\ntarget: g\n"
                            "conditions: {g: [[0, 0]]}\nsubsystems: {s: {entry: g, exit: g, horizon: 1}}\n",
                            "m.yaml:2: state[1]"),
        "library name": (BASE + 'library: {"../lab": lab.yaml}\n', "m.yaml:11: library.../lab"),
    }
    for what, (text, where) in cases.items():
        with pytest.raises(ModelSchemaError, match=re.escape(f"{where}: expected a {what} ({NAME_RULE})")):
            parse_model(text, "m.yaml")


def test_item6_the_names_the_project_uses_stay_valid() -> None:
    examples = (MODELS.parent / "examples").glob("*.yaml")
    for path in [*MODELS.glob("*.yaml"), *TRANSFER.glob("*.yaml"), *examples]:
        if path.name in ("lab.yaml",) or path.parent.name == "continuous":
            continue
        load_model(path)
    load_library(TRANSFER / "lab.yaml")
    ok = BASE.replace("  s1:", '  "go-to b.2: x+":').replace("  s2:", "  größe:")
    assert [s.name for s in parse_model(ok).subsystems] == ["go-to b.2: x+", "größe"]


def test_item6_default_model_name_from_an_odd_file_name(tmp_path: Path) -> None:
    path = tmp_path / "my model (2).yaml"
    path.write_text(BASE)
    assert load_model(path).name == "my model _2_"


# -- item 7: numbers ----------------------------------------------------------------------------


REGIONS = """\
version: 1
state: [x]
initial: [0]
target: goal
conditions:
  start: [[0]]
  a: [[9007199254740993]]
  b: {region: [{box: x, low: 9007199254740992, high: 9007199254740992}]}
  goal: [[5]]
subsystems:
  c1: {entry: start, exit: a, horizon: 10, success_prob: 1}
  c2: {entry: b, exit: goal, horizon: 10, success_prob: 1}
"""
EXACT_REGIONS = REGIONS.replace("9007199254740993", "9007199254740994")


def test_item7_huge_integer_as_a_region_centre_is_a_located_error() -> None:
    text = EXACT_REGIONS.replace("low: 9007199254740992", "low: " + "1" * 401)
    with pytest.raises(ModelSchemaError, match=re.escape(
            "m.yaml:8: conditions.b.region[0].low: expected a number (low of coordinate 'x') that a float "
            "holds exactly")):
        parse_model(text, "m.yaml")


def test_item7_huge_rollout_counts_are_a_located_error() -> None:
    text = BASE.replace("success_prob: 0.9}\n  s2", "rollouts: {successes: " + "1" * 401 + ", trials: "
                        + "1" * 402 + "}}\n  s2")
    with pytest.raises(ModelSchemaError, match=re.escape(
            "m.yaml:9: subsystems.s1.rollouts.successes: expected a success count <= 2^53 - 1, found "
            "111111111111... (401 digits)")):
        parse_model(text, "m.yaml")


@pytest.mark.parametrize("bad", [".inf", "-.inf", ".nan"])
def test_item7_infinities_refused_where_they_make_no_sense(bad: str) -> None:
    text = EXACT_REGIONS.replace("high: 9007199254740992", f"high: {bad}")
    with pytest.raises(ModelSchemaError,
                       match=re.escape("conditions.b.region[0].high: expected a finite number")):
        parse_model(text, "m.yaml")
    with pytest.raises(ModelSchemaError, match=re.escape("subsystems.s1.success_prob: expected a probability "
                                                         "in [0, 1], found")):
        parse_model(BASE.replace("success_prob: 0.9}\n  s2", f"success_prob: {bad}}}\n  s2"), "m.yaml")


def test_item7_two_disjoint_sets_are_not_merged_by_float_rounding(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """{2^53 + 1} and the box [2^53, 2^53] are disjoint; in floats both are 2^53, and hlm-check
    reported the route c1, c2 with probability 1. The state is refused, with its line."""
    path = tmp_path / "m.yaml"
    path.write_text(REGIONS)
    assert check([str(path), "--threshold", "0.5"]) == 2
    err = capsys.readouterr().err
    assert (f"{path}:7: conditions.a[0][0]: expected a number (coordinate 'x') that a float holds exactly"
            in err), err
    # An integer a float holds exactly is fine, and decided exactly: {2^53 + 2} is not in the box.
    path.write_text(EXACT_REGIONS)
    assert check([str(path), "--threshold", "0.5", "--json"]) == 1
    reach = json.loads(capsys.readouterr().out)["check"]
    assert reach["max_probability"] == 0.0 and reach["holds"] is False


# -- item 5: library paths stay inside the library's folder -------------------------------------


def library_copy(tmp_path: Path) -> Path:
    shutil.copytree(TRANSFER, tmp_path / "transfer")
    return tmp_path / "transfer"


def edit_policy_file(folder: Path, new: str) -> None:
    """Point c1's policy at ``new`` and drop the digest line (a library written before digests)."""
    lib = folder / "lab.yaml"
    text = lib.read_text().replace("file: lab.files/c1.0022.npz", f"file: {json.dumps(new)}")
    lib.write_text("".join(line for line in text.splitlines(keepends=True) if not line.startswith("digest:")))


@pytest.mark.parametrize("bad", ["/etc/passwd", "../outside.npz", "lab.files/../../outside.npz",
                                 "lab.files\\c1.0022.npz", "C:/x.npz"])
def test_item5_library_files_outside_the_folder_refused(tmp_path: Path, bad: str) -> None:
    folder = library_copy(tmp_path)
    (tmp_path / "outside.npz").write_bytes(b"secret")
    edit_policy_file(folder, bad)
    with pytest.raises(ModelSchemaError, match=re.escape(
            "subsystems.c1.policy.file: expected a relative path to a file inside the library's folder")):
        load_library(folder / "lab.yaml")


def test_item5_symlink_out_of_the_folder_refused_and_no_digest_of_it_printed(tmp_path: Path) -> None:
    folder = library_copy(tmp_path)
    secret = tmp_path / "secret.txt"
    secret.write_bytes(b"not for the library")
    (folder / "lab.files" / "link.npz").symlink_to(secret)
    edit_policy_file(folder, "lab.files/link.npz")
    with pytest.raises(ModelSchemaError, match=re.escape("outside it")) as info:
        load_library(folder / "lab.yaml")
    assert sha256_of(secret)[:12] not in str(info.value)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_item5_device_and_fifo_files_refused_without_hanging(tmp_path: Path) -> None:
    folder = library_copy(tmp_path)
    (folder / "lab.files" / "zero.npz").symlink_to("/dev/zero")
    edit_policy_file(folder, "lab.files/zero.npz")
    with pytest.raises(ModelSchemaError, match=re.escape("outside it")):
        load_library(folder / "lab.yaml")
    folder2 = library_copy(tmp_path / "b")
    os.mkfifo(folder2 / "lab.files" / "fifo.npz")
    edit_policy_file(folder2, "lab.files/fifo.npz")
    with pytest.raises(ModelSchemaError, match=re.escape("which is no regular file")):
        load_library(folder2 / "lab.yaml")
    with pytest.raises(ModelReadError, match=re.escape("expected a regular file, found a FIFO")):
        sha256_of(folder2 / "lab.files" / "fifo.npz")
    with pytest.raises(ModelReadError, match=re.escape("expected a regular file, found a device")):
        sha256_of("/dev/zero")


def test_item5_changed_file_message_prints_no_digest_of_the_file(tmp_path: Path) -> None:
    folder = library_copy(tmp_path)
    policy = folder / "lab.files" / "c1.0022.npz"
    policy.write_bytes(policy.read_bytes() + b"x")
    lib = load_library(folder / "lab.yaml")
    with pytest.raises(ModelSchemaError, match=re.escape(
            "subsystems.c1.policy.sha256: policy file ")) as info:
        lib.check_files(["c1"])
    message = str(info.value)
    assert "does not have the SHA-256 the library recorded (1dee429a5e37...)" in message
    assert sha256_of(policy)[:12] not in message


# -- point 2: the library's digest covers its figures -------------------------------------------


def test_digest_an_edited_figure_is_detected(tmp_path: Path) -> None:
    folder = library_copy(tmp_path)
    lib = folder / "lab.yaml"
    assert load_library(lib).sealed
    lib.write_text(lib.read_text().replace("value: 0.9641003395503327", "value: 0.9941003395503327", 1))
    with pytest.raises(ModelSchemaError, match=re.escape(
            f"{lib}:3: digest: the library's content has SHA-256 ")):
        load_library(lib)
    assert check([str(folder / "corridor.yaml")]) == 2


def test_digest_ignores_comments_and_layout_but_not_number_types(tmp_path: Path) -> None:
    folder = library_copy(tmp_path)
    lib = folder / "lab.yaml"
    text = lib.read_text()
    lib.write_text("# a comment\n" + text.replace("horizon: 100", "horizon:   100  # same"))
    assert load_library(lib).sealed
    lib.write_text(text.replace("horizon: 100", "horizon: 100.0", 1))
    with pytest.raises(ModelSchemaError):
        load_library(lib)


def test_digest_dump_writes_it_and_parse_reads_it_back(tmp_path: Path) -> None:
    lib = load_library(TRANSFER / "lab.yaml")
    text = dump_library(lib, "header")
    assert f"\ndigest: {lib.digest}\n" in text
    again = parse_library(text, str(TRANSFER / "lab.yaml"))
    assert again.sealed and again.digest == lib.digest
    assert library_digest(again) == lib.digest


def test_digest_a_library_without_one_loads_unsealed(tmp_path: Path) -> None:
    folder = library_copy(tmp_path)
    lib = folder / "lab.yaml"
    lib.write_text("".join(line for line in lib.read_text().splitlines(keepends=True)
                           if not line.startswith("digest:")))
    loaded = load_library(lib)
    assert not loaded.sealed
    model = load_model(folder / "corridor.yaml")
    origins = [s.origin for s in model.subsystems if s.origin is not None]
    assert origins and all(o.library_sha256 == loaded.digest and not o.library_sealed for o in origins)


def test_digest_a_model_may_pin_its_library(tmp_path: Path) -> None:
    folder = library_copy(tmp_path)
    digest = load_library(folder / "lab.yaml").digest
    task = folder / "corridor.yaml"
    text = task.read_text()
    assert "  lab: lab.yaml" in text
    task.write_text(text.replace("  lab: lab.yaml", f"  lab: {{file: lab.yaml, sha256: {digest}}}"))
    model = load_model(task)
    assert all(s.origin.library_sealed for s in model.subsystems if s.origin is not None)
    task.write_text(text.replace("  lab: lab.yaml", f"  lab: {{file: lab.yaml, sha256: '{'0' * 64}'}}"))
    with pytest.raises(ModelSchemaError, match=re.escape(
            f"library.lab.sha256: library 'lab' ({folder / 'lab.yaml'}) has content SHA-256 {digest}, this "
            f"model pins {'0' * 64}: the library changed since the model was written")):
        load_model(task)


# -- item 8: decimals as written ----------------------------------------------------------------


DECIMALS = BASE + "threshold: 0.81\n"


def test_item8_decimals_keep_their_rational() -> None:
    spec = parse_model(DECIMALS)
    assert isinstance(spec.threshold, Exact) and spec.threshold.exact == Fraction(81, 100)
    assert exact_of(spec.subsystem("s1").success_prob or 0.0) == Fraction(9, 10)
    # The floats' own product is below the float 0.81: deciding on floats said "does not hold".
    assert Fraction(0.9) * Fraction(0.9) < Fraction(0.81)
    assert exact_of(parse_decimal("0.81")) == Fraction(81, 100) and exact_of(0.81) == Fraction(0.81)
    assert parse_model(dump_model(spec)) == spec  # written back as written


def test_item8_point_nine_squared_meets_point_eight_one_through_the_verification_entry_points() -> None:
    spec = parse_model(DECIMALS)
    hlm = build_hlm(spec)
    assert spec.threshold is not None
    values = hlm.written_estimates()  # the file's numbers as read, as hlm-check should pass them
    assert all(isinstance(v, Exact) for v in values.values())
    assert max_reach_graph(hlm, values).meets(spec.threshold)
    assert max_reach_probability(hlm).meets(spec.threshold)
    assert max_reach_graph(hlm, values).meets("0.81") and not max_reach_graph(hlm, values).meets("0.8101")
    # Plain floats (an array, computed numbers) keep their binary value: 0.9 x 0.9 < the float 0.81.
    assert not max_reach_graph(hlm, hlm.estimates()).meets(0.81)
    # (The binary floats' exact product, 0.81000000000000004, is above 81/100: no contradiction.)
    assert max_reach_graph(hlm, hlm.estimates()).meets(spec.threshold)
    assert max_reach_graph(hlm, {"s1": "0.9", "s2": Fraction(9, 10)}).meets(parse_decimal("0.81"))


def test_item8_hlm_check_says_point_nine_squared_meets_point_eight_one(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(DECIMALS)
    assert check([str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["check"]["holds"] is True
    assert check([str(path), "--threshold", "0.81"]) == 0


def test_item8_certificates_and_synthesis_use_the_threshold_as_written() -> None:
    spec = parse_model(DECIMALS)
    assert spec.threshold is not None
    assert product_at_least([spec.subsystem("s1").success_prob or 0.0] * 2, spec.threshold)
    assert not product_at_least([0.9, 0.9], 0.81)  # both binary: the product is below the float 0.81
    problem = SynthesisProblem.from_model(build_hlm(spec), spec.threshold)
    assert exact_of(problem.threshold) == Fraction(81, 100)


def test_item8_rollout_rates_are_exact() -> None:
    text = BASE.replace("success_prob: 0.9}\n  s2", "rollouts: {successes: 9, trials: 10}}\n  s2")
    spec = parse_model(text + "threshold: 0.81\n")
    assert exact_of(spec.subsystem("s1").estimate or 0.0) == Fraction(9, 10)
    hlm = build_hlm(spec)
    assert spec.threshold is not None and max_reach_graph(hlm, hlm.written_estimates()).meets(spec.threshold)


@requires_storm
def test_item8_storm_exact_mode_agrees(tmp_path: Path) -> None:
    spec = parse_model(DECIMALS)
    hlm = build_hlm(spec)
    export = to_prism(hlm, hlm.estimates(), threshold=spec.threshold)
    model_path, _ = export.write(tmp_path / "m.prism")
    storm = check_prism(model_path, exact=True)
    assert storm.holds is True and abs(storm.value - 0.81) < 1e-15  # Storm: 81/100 >= 81/100
    assert spec.threshold is not None and max_reach_graph(hlm, hlm.written_estimates()).meets(spec.threshold)


# -- item 9: PRISM export -----------------------------------------------------------------------


def test_item9_newline_in_the_model_name_is_refused_before_export() -> None:
    with pytest.raises(ModelSchemaError, match=re.escape("m.yaml:11: name: expected a model name")):
        parse_model(BASE + 'name: "x\\nmdp\\nmodule evil"\n', "m.yaml")


@requires_storm
def test_item9_every_text_in_the_export_is_escaped_and_storm_reads_it(tmp_path: Path) -> None:
    odd = '"a\\nendmodule\\u2028x"'
    text = BASE.replace("  a: [a]", f"  a: [{odd}]").replace("initial: a", f"initial: {odd}")
    spec = parse_model(text, "m.yaml")
    # Names that bypass the parser (a model built in code) are escaped too.
    spec = dataclasses.replace(spec, name="x\nmodule evil", source="dir\r\nfile.yaml")
    hlm = build_hlm(spec)
    export = to_prism(hlm, hlm.estimates(), threshold=0.5)
    comments = [line for line in export.model.splitlines() if line.startswith("//")]
    assert "x\\nmodule evil" in export.model and "\\u2028" in export.model
    assert all(line.isprintable() for line in export.model.splitlines())
    assert all(line.isprintable() for line in export.properties.splitlines())
    assert len(comments) == len([line for line in export.model.splitlines() if "//" in line])
    path, _ = export.write(tmp_path / "m.prism")
    storm = check_prism(path)
    assert abs(storm.value - 0.81) < 1e-12


def test_item4_node_budget_bounds_parsing_time() -> None:
    """Item 4: a document of more than MAX_NODES nodes is refused as it is read, in bounded time
    (found by bench/fuzz.py: 10,000 repeated list items took 10 s in PyYAML's pure-Python parser)."""
    n = MAX_NODES // 4 + 1
    states = ", ".join(f"[{i}, {i}, 0]" for i in range(n))
    text = BASE.replace("conditions:\n", "conditions:\n  big: [" + states + "]\n", 1)
    start = time.perf_counter()
    with pytest.raises(ModelSyntaxError, match=re.escape(f"expected at most {MAX_NODES} YAML nodes")):
        parse_model(text, "m.yaml")
    assert time.perf_counter() - start < 10.0


@pytest.mark.parametrize("char", ["\x00", "\x13", "\ufffe"])
def test_item4_characters_yaml_refuses_are_located_errors(char: str) -> None:
    """Item 4 (found by bench/fuzz.py): a NUL or control character is a located syntax error, not a
    ReaderError traceback."""
    with pytest.raises(ModelSyntaxError, match=re.escape(
            f"m.yaml:2: YAML syntax error: the character U+{ord(char):04X} is not allowed")):
        parse_model("version: 1\nname: a" + char + "b\n", "m.yaml")


def test_item4_synthesis_stops_at_its_stated_time_limit(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A valid model whose branch-and-bound needs seconds (the continuous labyrinth without c4:
    a route of five subsystems) stops at --time-limit with the best specification it verified."""
    text = (MODELS / "continuous_labyrinth.yaml").read_text()
    line = "  c4: {entry: start_south_door, exit: lava_lower_door, horizon: 600}\n"
    assert line in text
    model = tmp_path / "no_c4.yaml"
    model.write_text(text.replace(line, ""))
    t0 = time.perf_counter()
    code = check([str(model), "--synthesize", "--solver", "minlp", "--time-limit", "0.5", "--json"])
    seconds = time.perf_counter() - t0
    doc = json.loads(capsys.readouterr().out)
    assert code == 0
    assert doc["synthesis"]["status"] == "limit"
    assert doc["synthesis"]["gap"] > 0 and doc["synthesis"]["objective"] > doc["synthesis"]["bound"]
    assert seconds < 0.5 + 3.0  # the limit plus loading and one node's work
    assert check([str(model), "--synthesize", "--time-limit", "-1"]) == 2
