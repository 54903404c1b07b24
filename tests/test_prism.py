"""PRISM export: structure, identifiers, and Storm reading the files back."""

from __future__ import annotations

from pathlib import Path

import pytest

from hlm import build_hlm, load_hlm, parse_model
from tests.conftest import MODELS, requires_storm
from verification.prism import PRISM_KEYWORDS, prism_identifiers, read_identifiers, to_prism
from verification.reachability import max_reach_graph

ODD_NAMES = """\
version: 1
initial: a
target: g
conditions: {a: [a], b: [b], g: [g]}
subsystems:
  "go-to b": {entry: a, exit: b, horizon: 3, success_prob: 0.9}
  go_to_b: {entry: a, exit: b, horizon: 3, success_prob: 0.5}
  module: {entry: b, exit: g, horizon: 3, success_prob: 0.7}
  "2nd": {entry: a, exit: g, horizon: 3, success_prob: 0.6}
  p_go_to_b: {entry: b, exit: g, horizon: 3, success_prob: 0.1}
  "größe": {entry: b, exit: a, horizon: 3, success_prob: 1.0}
"""


def test_identifiers_are_injective_and_legal() -> None:
    names = ("go-to b", "go_to_b", "module", "2nd", "p_go_to_b", "größe", "hlm_s", "x")
    ids = prism_identifiers(names)
    assert len(set(ids.values())) == len(names)
    assert ids["go_to_b"] == "go_to_b" and ids["x"] == "x"
    for ident in ids.values():
        assert ident.isascii() and (ident[0].isalpha() or ident[0] == "_")
        assert ident not in PRISM_KEYWORDS and ident != "hlm_s"
    consts = {"p_" + i for i in ids.values()}
    assert not consts & set(ids.values())


def test_export_structure() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    export = to_prism(hlm, threshold=0.95)
    text = export.model
    assert export.parametric
    assert text.count("const double p_") == 12
    assert "const double p_c4;" in text
    # One labelled command per (state, available subsystem), one self-loop each for goal and fail.
    assert sum(line.strip().startswith("[c") for line in text.splitlines()) == 12
    assert "  [c1] hlm_s=0 -> p_c1 : (hlm_s'=2) + (1 - p_c1) : (hlm_s'=11);" in text
    assert 'label "goal" = hlm_s=10;' in text and 'label "fail" = hlm_s=11;' in text
    assert export.properties.splitlines()[1:] == ['Pmax=? [ F "goal" ];', 'Pmax>=0.95 [ F "goal" ];']
    inst = to_prism(hlm, hlm.estimates())
    assert "const double p_c4 = 0.88;" in inst.model and not inst.parametric


def test_mapping_comments_read_back() -> None:
    hlm = build_hlm(parse_model(ODD_NAMES))
    export = to_prism(hlm)
    back = read_identifiers(export.model)
    ids = dict(export.identifiers)
    assert {v: k for k, v in ids.items() if k != v} == back
    assert back[ids["größe"]] == "größe"


@requires_storm
@pytest.mark.parametrize("parametric", [True, False])
def test_storm_reads_export_and_agrees(tmp_path: Path, parametric: bool) -> None:
    from verification.storm import check_prism

    hlm = build_hlm(parse_model(ODD_NAMES))
    p = hlm.estimates()
    export = to_prism(hlm, None if parametric else p, threshold=0.6)
    model_path, props_path = export.write(tmp_path / "odd.prism")
    assert props_path == tmp_path / "odd.props"
    constants = {export.constant(n): float(p[c]) for c, n in enumerate(hlm.subsystems)}
    result = check_prism(model_path, constants if parametric else None)
    ours = max_reach_graph(hlm, p)
    # a: max("go-to b" 0.9 * V(b), "2nd" 0.6); V(b) = module 0.7 -> 0.63.
    assert ours.value == pytest.approx(0.63, abs=1e-15)
    assert result.value == pytest.approx(ours.value, abs=1e-9)
    assert result.holds is True
    # Choice labels map back to the original, non-identifier names.
    assert result.policy[hlm.initial] == "go-to b"
    assert result.policy[hlm.succ[hlm.index["go-to b"]]] == "module"


@requires_storm
def test_storm_needs_values_for_parameters(tmp_path: Path) -> None:
    from hlm.errors import BackendError
    from verification.storm import check_prism

    hlm = load_hlm(str(MODELS / "two_rooms_cycle.yaml"))
    path, _ = to_prism(hlm).write(tmp_path / "m.prism")
    with pytest.raises(BackendError, match="no values for the parameters p_a_goal, p_a_to_b"):
        check_prism(path, {"p_b_goal": 0.5})
