"""Consistent rounding in every table (issue 28, item 4): equal figures print equal, and each column
rounds the way :mod:`verification.rounding` documents (lower bounds down; upper bounds, caps and
requirements up; estimates and point values to nearest).

The issue's case: a specification set to its estimate, both 0.96296, printed ``0.963 (est 0.962)``.
"""

from __future__ import annotations

import json
from decimal import Decimal
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.test_plots import record
from verification.rounding import (
    EQUAL_TOLERANCE,
    beside_fixed,
    bounds_fixed,
    fixed,
    lower_fixed,
    nearest_fixed,
    upper_fixed,
)

ISSUE_VALUE = 0.96296  # fetch_key's specification and estimate in the issue


def test_each_way_rounds_as_documented() -> None:
    assert lower_fixed(0.96296, 3) == fixed(0.96296, "down", 3) == "0.962"
    assert upper_fixed(0.96296, 3) == fixed(0.96296, "up", 3) == "0.963"
    assert nearest_fixed(0.96296, 3) == fixed(0.96296, "nearest", 3) == "0.963"
    assert nearest_fixed(0.96241, 3) == "0.962" and upper_fixed(0.96241, 3) == "0.963"
    for x in (0.1, 0.123456789, 0.96296, 0.5, 0.0625, 0.9999999):  # nearest is Python's format
        for places in (2, 3, 4, 6):
            assert nearest_fixed(x, places) == f"{x:.{places}f}"


def test_a_specification_equal_to_its_estimate_prints_the_estimates_digits() -> None:
    assert beside_fixed(ISSUE_VALUE, "up", ISSUE_VALUE, "down", 3) == "0.962"
    # set to the estimate by a solver, a hair above it: the same digits
    assert beside_fixed(ISSUE_VALUE + EQUAL_TOLERANCE / 2, "up", ISSUE_VALUE, "down", 3) == "0.962"
    # above it, a requirement rounds up: the issue's "needs >= 0.9669" beside "0.962"
    assert beside_fixed(0.9669, "up", ISSUE_VALUE, "down", 3) == "0.967"
    assert beside_fixed(ISSUE_VALUE + 1e-6, "up", ISSUE_VALUE, "down", 3) == "0.963"  # unmet: above
    # met by the estimate (below it): never printed above the estimate
    assert beside_fixed(0.9625, "up", ISSUE_VALUE, "down", 3) == "0.962"
    assert beside_fixed(0.5, "up", ISSUE_VALUE, "down", 3) == "0.500"
    # beside an estimate rounded to nearest (hlm-check's table)
    assert beside_fixed(0.96241, "up", 0.96241, "nearest", 4) == "0.9624"
    assert beside_fixed(0.962411, "up", 0.96241, "nearest", 4) == "0.9625"


@given(st.floats(0, 1), st.floats(0, 1), st.sampled_from(["down", "up", "nearest"]),
       st.sampled_from(["down", "up", "nearest"]), st.integers(1, 6))
def test_a_figure_beside_its_reference_keeps_its_side(x: float, ref: float, way: Any, ref_way: Any,
                                                      places: int) -> None:
    """Equal prints equal; below prints no higher, above no lower; and the figure is its own rounding
    unless that would cross the reference's digits."""
    text = Decimal(beside_fixed(x, way, ref, ref_way, places))
    shown = Decimal(fixed(ref, ref_way, places))
    own = Decimal(fixed(x, way, places))
    if abs(x - ref) <= EQUAL_TOLERANCE:
        assert text == shown
    elif x < ref:
        assert text <= shown and text in (own, shown)
    else:
        assert text >= shown and text in (own, shown)
    assert abs(text - Decimal(x)) <= 2 * Decimal(10) ** -places


def test_bounds_of_a_known_value_print_it_to_nearest_and_other_bounds_outwards() -> None:
    assert bounds_fixed(0.96241, 0.96241) == ("0.9624", "0.9624")
    assert bounds_fixed(0.96241, 0.96241 + EQUAL_TOLERANCE / 2) == ("0.9624", "0.9624")
    assert bounds_fixed(0.96241, 0.97) == ("0.9624", "0.9700")
    assert bounds_fixed(0.949999, 0.950001) == ("0.9499", "0.9501")


def spec_run(spec: dict[str, float], lower: dict[str, float]) -> list[dict[str, Any]]:
    """Two records of a run of subsystems a, b: the second's specification ``spec`` synthesized
    from the first's lower bounds ``lower``."""
    records = [record(0, 0.5, 0.5), record(1, 0.9, 0.9)]
    records[0]["lower"] = dict(lower)
    records[1]["synthesis"]["spec"] = dict(spec)
    return records


def test_the_specification_table_prints_an_equal_specification_and_estimate_alike() -> None:
    from learning.plots.figures import TABLE_NOTE, _table_rows, specifications_markdown

    records = spec_run({"a": ISSUE_VALUE, "b": 0.9669}, {"a": ISSUE_VALUE, "b": ISSUE_VALUE})
    _, rows, _ = _table_rows(records, records[1:])
    assert rows[0] == ["a", "0.962 (est 0.962)"]  # was "0.963 (est 0.962)"
    assert rows[1] == ["b", "0.967 (est 0.962)"]  # a requirement above its estimate rounds up
    met = spec_run({"a": 0.9625, "b": 0.90001}, {"a": ISSUE_VALUE, "b": 0.9})
    _, rows, _ = _table_rows(met, met[1:])
    assert rows == [["a", "0.962 (est 0.962)"], ["b", "0.901 (est 0.900)"]]
    md = specifications_markdown(records)
    assert "| a | **0.962 (est 0.962)** |" in md and TABLE_NOTE in md
    assert "est rounded down, p_c rounded up, p_c equal to its est printed as est" in TABLE_NOTE


def _model(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(text, encoding="utf-8")
    return path


SERIES = """\
version: 1
initial: [0]
target: goal
conditions: {s: [[0]], m: [[1]], goal: [[2]]}
subsystems:
  a: {entry: s, exit: m, horizon: 5, success_prob: 0.96241, max_success_prob: 0.96241}
  b: {entry: m, exit: goal, horizon: 5, success_prob: 0.5}
"""


def test_hlm_checks_synthesis_table_prints_equal_figures_alike_and_rounds_requirements_up(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.check import main
    from hlm_cli.check_render import SYNTHESIS_NOTE

    model = _model(tmp_path, SERIES)
    main([str(model), "--threshold", "0.81", "--synthesize", "--json"])
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)["synthesis"]["subsystems"]}
    assert rows["a"]["required"] == pytest.approx(0.96241, abs=1e-9)
    need_b = rows["b"]["required"]
    assert need_b == pytest.approx(0.81 / 0.96241, abs=1e-9)
    assert f"{need_b:.4f}" != upper_fixed(need_b)  # rounding up and to nearest differ here
    main([str(model), "--threshold", "0.81", "--synthesize"])
    out = capsys.readouterr().out
    # estimate to nearest (0.9624, not 0.9625); the cap and requirement equal to it print as it
    assert f"{'a':<9}  {'0.9624':>8}  {'0.9624':>8}  {'0.9624':>8}  used (step 1)" in out
    assert f"{'b':<9}  {'0.5000':>8}  {'-':>8}  {upper_fixed(need_b):>8}  used (step 2)" in out
    assert SYNTHESIS_NOTE in out and "cap, required: rounded up" in SYNTHESIS_NOTE


def test_hlm_checks_certificate_table_prints_an_exact_value_once_rounded(
        capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.check import main
    from hlm_cli.check_render import CERTIFICATE_NOTE

    corridor = Path(__file__).resolve().parents[1] / "models" / "transfer" / "corridor.yaml"
    main([str(corridor), "--confidence", "0.95", "--json"])
    rows = json.loads(capsys.readouterr().out)["certificate"]["subsystems"]
    exact = [r for r in rows if r["scope"] == "exact"]
    assert exact and all(r["lower"] == r["upper"] for r in exact)
    # rounded down and up, an exact value would print two figures
    assert any(lower_fixed(r["lower"]) != upper_fixed(r["upper"]) for r in exact)
    main([str(corridor), "--confidence", "0.95"])
    out = capsys.readouterr().out
    for r in exact:
        value = nearest_fixed(r["lower"])
        assert f"{r['name']:<9}  {'exact':<9}  {'-':>11}  {value:>8}  {value:>8}  used" in out
    assert CERTIFICATE_NOTE in out


def test_a_lifted_cap_equal_to_the_estimate_prints_as_it() -> None:
    from learning.icrl.report import format_record

    r = record(3, 0.96241, 0.5)
    r["lifted"] = {"a": 0.96241, "b": 0.50001}
    line = format_record(r)
    assert "a=0.962 b=0.500" in line  # estimates to nearest
    assert "plateau caps lifted: a (was 0.962), b (was 0.501)" in line  # caps up, equal as the estimate
