"""A model whose every subsystem comes from a library may leave out ``conditions:`` (issue 28, item 5).

Each ``{from: LIB}`` subsystem brings its conditions, so such a model has nothing to define; a model
with a subsystem of its own still needs the key, and the error says which subsystem and why.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hlm.errors import ModelFileError, ModelSchemaError
from hlm.io import load_model, parse_model

LAB = Path(__file__).resolve().parents[1] / "models" / "transfer" / "lab.yaml"

ONLY_LIBRARY = f"""\
version: 1
name: only_library
library:
  lab: {LAB}
initial: [1, 1, 0]
target: corridor
threshold: 0.95
subsystems:
  c1: {{from: lab}}
  c3: {{from: lab}}
  c8: {{from: lab}}
  c10: {{from: lab}}
"""


def test_a_model_of_library_subsystems_only_needs_no_conditions(tmp_path: Path) -> None:
    spec = parse_model(ONLY_LIBRARY, str(tmp_path / "m.yaml"))
    # the conditions are the library subsystems' own, the target one of them
    assert set(spec.conditions) == {"start", "start_east_door", "right_door", "right_exit_door", "corridor"}
    assert spec.target == "corridor" and [s.name for s in spec.subsystems] == ["c1", "c3", "c8", "c10"]
    assert all(s.origin is not None for s in spec.subsystems)
    # the same model with conditions: {} (what was needed before) is the same model
    empty = parse_model(ONLY_LIBRARY.replace("subsystems:\n", "conditions: {}\nsubsystems:\n"),
                        str(tmp_path / "m.yaml"))
    assert empty.conditions == spec.conditions and empty.subsystems == spec.subsystems


def test_hlm_check_certifies_a_model_without_conditions(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.check import main

    model = tmp_path / "only_library.yaml"
    model.write_text(ONLY_LIBRARY, encoding="utf-8")
    assert load_model(model).threshold == 0.95
    assert main([str(model), "--confidence", "0.95"]) == 0
    out = capsys.readouterr().out
    assert "route: c1 -> c3 -> c8 -> c10" in out and "P(reach corridor) >= 0.95: certified" in out


def test_a_subsystem_of_its_own_still_needs_conditions_and_the_error_says_why(tmp_path: Path) -> None:
    text = ONLY_LIBRARY + "  d1: {entry: corridor, exit: nowhere, horizon: 5}\n"
    with pytest.raises(ModelSchemaError) as caught:
        parse_model(text, str(tmp_path / "m.yaml"))
    message = str(caught.value)
    assert "missing required key 'conditions' in a model: subsystem 'd1' (line 13) is not taken from a " \
        "library" in message
    assert "only a model whose every subsystem is {from: LIB} may leave conditions out" in message
    # with the key the model reads (nowhere defined by the model, corridor brought by c10)
    fixed = text.replace("subsystems:\n", "conditions:\n  nowhere: [[1, 1, 1]]\nsubsystems:\n")
    assert [s.name for s in parse_model(fixed, str(tmp_path / "m.yaml")).subsystems][-1] == "d1"


def test_a_model_without_libraries_or_conditions_is_told_what_is_missing() -> None:
    plain = ("version: 1\ninitial: [0]\ntarget: goal\n"
             "subsystems:\n  a: {entry: start, exit: goal, horizon: 3}\n")
    with pytest.raises(ModelSchemaError, match="missing required key 'conditions' in a model: subsystem 'a' "
                                               r"\(line 5\) is not taken from a library"):
        parse_model(plain)
    # every subsystem {from: ...} but no library: the located unknown-library error, not conditions
    with pytest.raises(ModelFileError, match=r"subsystems\.a\.from: unknown library 'lab'"):
        parse_model("version: 1\ninitial: [0]\ntarget: goal\nsubsystems:\n  a: {from: lab}\n")
