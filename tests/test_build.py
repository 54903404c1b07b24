"""HLM construction: equivalence classes, succ(c), availability."""

from __future__ import annotations

from hlm import load_hlm, parse_model
from hlm.build import build_hlm
from tests.conftest import MODELS


def test_labyrinth_structure() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    assert len(hlm.subsystems) == 12
    # Ten door/start classes, the goal and the failure class.
    assert hlm.n_states == 12
    assert sum(s.kind == "inner" for s in hlm.states) == 10
    init = hlm.states[hlm.initial]
    assert init.env_states == ((1, 1, 0),)
    assert [hlm.subsystems[c] for c in init.available] == ["c0", "c1"]
    goal = hlm.states[hlm.goal]
    assert set(goal.env_states) == {(1, 18, d) for d in range(4)}
    # c9 and c11 end in the goal; c7 ends facing north at the middle door, where
    # no subsystem starts: that is the failure class.
    idx = hlm.index
    assert hlm.succ[idx["c9"]] == hlm.succ[idx["c11"]] == hlm.goal
    assert hlm.succ[idx["c7"]] == hlm.fail
    assert hlm.states[hlm.fail].env_states == ((10, 5, 3),)
    assert hlm.states[hlm.succ[idx["c1"]]].label == "{c2,c3}"


def test_entry_spanning_two_classes() -> None:
    hlm = load_hlm(str(MODELS / "shared_entry.yaml"))
    by_label = {s.label: s for s in hlm.states}
    assert set(by_label) == {"{enter_west,enter_east}", "{sweep,shortcut}", "{sweep}", "{climb}",
                             "goal", "fail"}
    assert by_label["{sweep,shortcut}"].env_states == ((1, 0), (1, 1))
    sweep = hlm.index["sweep"]
    assert [s.label for s in hlm.states if sweep in s.available] == ["{sweep,shortcut}", "{sweep}"]


def test_states_in_same_entry_sets_merge() -> None:
    text = """\
version: 1
initial: x1
target: g
conditions:
  left: [x1, x2]
  right: [x2]
  mid: [m]
  g: [g]
subsystems:
  a: {entry: left, exit: mid, horizon: 5}
  b: {entry: [right, mid], exit: g, horizon: 5}
"""
    hlm = build_hlm(parse_model(text))
    labels = [s.label for s in hlm.states]
    # x1 is in a's entry only; x2 in a's and b's; m in b's only.
    assert labels == ["{a}", "{a,b}", "{b}", "goal", "fail"]
    assert hlm.succ == (2, 3)


def test_initial_in_target() -> None:
    text = """\
version: 1
initial: g
target: g
conditions: {g: [g], a: [a]}
subsystems:
  s: {entry: [a, g], exit: g, horizon: 1, success_prob: 0.5}
"""
    hlm = build_hlm(parse_model(text))
    assert hlm.initial == hlm.goal
