"""HLM construction: equivalence classes, succ(c), availability."""

from __future__ import annotations

import gc
import re
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hlm.build
from hlm import load_hlm, load_model, parse_model
from hlm.build import HighLevelModel, HLMState, _build_hlm_reference, build_hlm
from hlm.errors import HLMError, ModelValidationError
from hlm.model import Condition, Model, State, Subsystem
from tests.conftest import MODELS
from tests.strategies import random_specs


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


# The vectorised construction against the plain one (hlm.build._build_hlm_reference):
# the same model, state for state and array for array, or the same errors.

# States that compare equal across types (1, 1.0, True) test that both keep the
# first one named; tuples and text are the model file's other kinds of state.
STATE_POOL: list[State] = [0, 1, 2, 3, 1.0, True, 2.5, "a", "b", "é", (0, 1), (1, 0), (0, 1, 2)]


@st.composite
def general_specs(draw: st.DrawFn) -> Model:
    """Random collections, composable or not: multi-state conditions that overlap, several
    entry conditions per subsystem (shared entry states), cycles, exits into the target or
    partly into it, an initial state in the target or in no condition."""
    pool = draw(st.lists(st.sampled_from(STATE_POOL), min_size=1, max_size=8))
    n_cond = draw(st.integers(1, 6))
    conditions: dict[str, Condition] = {}
    for k in range(n_cond):
        states = draw(st.lists(st.sampled_from(pool), min_size=1, max_size=4))
        conditions[f"C{k}"] = Condition(f"C{k}", tuple(states))
    names = list(conditions)
    subsystems = []
    for k in range(draw(st.integers(1, 8))):
        entry = draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True))
        subsystems.append(Subsystem(f"s{k}", tuple(entry), draw(st.sampled_from(names)), horizon=3,
                                    success_prob=0.5))
    return Model(name="general", initial=draw(st.sampled_from([*pool, "elsewhere"])),
                     target=draw(st.sampled_from(names)), conditions=conditions,
                     subsystems=tuple(subsystems), source="gen.yaml")


@st.composite
def block_specs(draw: st.DrawFn) -> Model:
    """Random collections that are mostly composable but not simple: the states fall into
    blocks, a condition is a union of blocks (states in any order), an exit is one block
    or the target, so classes span several blocks and entry sets overlap in any way;
    now and then an exit is any condition, which may break composability."""
    values = draw(st.lists(st.one_of(st.integers(0, 30), st.tuples(st.integers(0, 3), st.integers(0, 3)),
                                     st.sampled_from(["a", "b", "c"])),
                           min_size=2, max_size=12, unique=True))
    cuts = sorted(draw(st.sets(st.integers(1, max(1, len(values) - 1)), max_size=5)))
    blocks = [values[i:j] for i, j in zip([0, *cuts], [*cuts, len(values)], strict=True) if values[i:j]]
    conditions: dict[str, Condition] = {}
    for b, states in enumerate(blocks):
        conditions[f"B{b}"] = Condition(f"B{b}", tuple(draw(st.permutations(states))))
    for k in range(draw(st.integers(0, 4))):
        union = draw(st.lists(st.sampled_from(blocks), min_size=1, max_size=3, unique_by=id))
        states = [x for block in union for x in block]
        conditions[f"U{k}"] = Condition(f"U{k}", tuple(draw(st.permutations(states))))
    names = list(conditions)
    # Mostly a target of its own; sometimes one of the blocks or unions (it may then be
    # an entry condition too, or overlap one).
    goal_states = ("t0", "t1")[:draw(st.integers(1, 2))]
    conditions["T"] = Condition("T", goal_states)
    target = draw(st.sampled_from(["T", "T", "T", *names]))
    exits = [n for n in names if n.startswith("B")] + [target]
    subsystems = []
    for k in range(draw(st.integers(2, 8))):
        entry = draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True))
        exit_ = draw(st.sampled_from([*exits, *names, "T"] if draw(st.booleans()) else exits))
        subsystems.append(Subsystem(f"s{k}", tuple(entry), exit_, horizon=3))
    last = subsystems[-1]
    subsystems[-1] = Subsystem(last.name, last.entry, target, horizon=3)
    start = conditions[subsystems[0].entry[0]].states
    initial = draw(st.sampled_from([*start, "elsewhere"]))
    return Model(name="blocks", initial=initial, target=target, conditions=conditions,
                     subsystems=tuple(subsystems), source="blocks.yaml")


def _state_fields(s: HLMState) -> tuple[object, ...]:
    # repr tells 1, 1.0 and True apart, which == does not
    return (s.index, s.kind, s.available, s.env_states, repr(s.env_states), s.label)


def _assert_same_hlm(fast: HighLevelModel, ref: HighLevelModel) -> None:
    assert fast == ref
    assert [_state_fields(s) for s in fast.states] == [_state_fields(s) for s in ref.states]
    assert (fast.subsystems, fast.initial, fast.goal, fast.fail, fast.succ) == \
        (ref.subsystems, ref.initial, ref.goal, ref.fail, ref.succ)
    for name in ("choice_state", "choice_subsystem", "succ_array"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert a.dtype == b.dtype and np.array_equal(a, b) and not a.flags.writeable, name
    assert dict(fast.index) == dict(ref.index)


def _outcome(build: Callable[[Model], HighLevelModel], spec: Model
             ) -> HighLevelModel | list[tuple[object, ...]] | tuple[str, tuple[object, ...]]:
    try:
        return build(spec)
    except ModelValidationError as exc:
        return [(type(p), str(p), p.path, p.line) for p in exc.problems]
    except (KeyError, IndexError) as exc:
        return (type(exc).__name__, exc.args)


def _assert_same_outcome(spec: Model) -> None:
    fast, ref = _outcome(build_hlm, spec), _outcome(_build_hlm_reference, spec)
    if isinstance(fast, HighLevelModel) and isinstance(ref, HighLevelModel):
        _assert_same_hlm(fast, ref)
    else:
        assert fast == ref


@settings(max_examples=400, deadline=None)
@given(general_specs())
def test_vectorised_equals_reference_on_general_models(spec: Model) -> None:
    _assert_same_outcome(spec)


@settings(max_examples=400, deadline=None)
@given(block_specs())
def test_vectorised_equals_reference_on_block_models(spec: Model) -> None:
    _assert_same_outcome(spec)


@settings(max_examples=200, deadline=None)
@given(random_specs())
def test_vectorised_equals_reference_on_composable_models(spec: Model) -> None:
    _assert_same_outcome(spec)
    build_hlm(spec)  # these always build


def _random_large_spec(seed: int, n_states: int, n_subsystems: int) -> Model:
    """A bench-like model with cycles and shared entries; some entry conditions hold several
    states (which other conditions name too), exits are single states or the target, so it
    stays composable; states in the same entry sets merge into classes of several states."""
    rng = np.random.default_rng(seed)
    conditions = {f"x{i}": Condition(f"x{i}", ((i, i % 3),)) for i in range(n_states)}
    for j in range(n_states // 10):  # a block of its own, and a state some x names too
        shared = int(rng.integers(0, n_states))
        conditions[f"y{j}"] = Condition(f"y{j}", (*(("b", j, t) for t in range(4)), (shared, shared % 3)))
    conditions["goal"] = Condition("goal", ("g0", "g1"))
    names = list(conditions)[:-1]
    subsystems = []
    for k in range(n_subsystems):
        entry = dict.fromkeys(names[i] for i in rng.integers(0, len(names), rng.integers(1, 4)).tolist())
        exit_ = "goal" if rng.random() < 0.02 else f"x{int(rng.integers(0, n_states))}"
        subsystems.append(Subsystem(f"c{k}", tuple(entry), exit_, horizon=5, success_prob=0.9))
    subsystems[0] = Subsystem("c0", ("x0",), "goal", 5, 0.9)
    return Model(name="large", initial=(0, 0), target="goal", conditions=conditions,
                     subsystems=tuple(subsystems))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_equals_reference_on_large_models(seed: int) -> None:
    spec = _random_large_spec(seed, 700, 3000)
    _assert_same_hlm(build_hlm(spec), _build_hlm_reference(spec))


def test_non_composable_errors_are_the_reference_ones() -> None:
    """Every violated check, in the reference's order, with the same messages."""
    conditions = {name: Condition(name, states) for name, states in {
        "a": ("a",), "b": ("b", "b2"), "bb": ("b",), "g": ("g",), "gx": ("g", "z"), "m": (1, 2)}.items()}
    subsystems = (
        Subsystem("s1", ("a",), "b", 3),    # b partly overlaps s2's entry set
        Subsystem("s2", ("bb", "m"), "gx", 3),  # gx partly overlaps the target
        Subsystem("s3", ("m",), "m", 3),    # fine: m is inside both entry sets
        Subsystem("s4", ("a",), "b", 3),    # the same exit problem again
    )
    spec = Model(name="bad", initial="nowhere", target="g", conditions=conditions,
                     subsystems=subsystems, source="bad.yaml")
    fast = _outcome(build_hlm, spec)
    assert fast == _outcome(_build_hlm_reference, spec)
    assert isinstance(fast, list)
    assert [(p[0].__name__, p[2]) for p in fast] == [
        ("NotComposableError", "subsystems.s1.exit"), ("NotComposableError", "subsystems.s2.exit"),
        ("NotComposableError", "subsystems.s4.exit"), ("AssumptionError", "target"),
        ("AssumptionError", "initial")]
    assert "'s1' and 's2' are not composable" in str(fast[0][1])
    assert "(state b is in both, b2 only in the exit set)" in str(fast[0][1])


@pytest.mark.parametrize("where", ["entry", "target", "exit"])
def test_unknown_condition_raises_like_the_reference(where: str) -> None:
    conditions = {"a": Condition("a", ("a",)), "g": Condition("g", ("g",))}
    sub = Subsystem("s", ("a", "nope1") if where == "entry" else ("a",),
                    "nope2" if where != "target" else "g", 3)
    spec = Model(name="u", initial="a", target="nope3" if where == "target" else "g",
                     conditions=conditions, subsystems=(sub,))
    assert _outcome(build_hlm, spec) == _outcome(_build_hlm_reference, spec)
    with pytest.raises(KeyError):
        build_hlm(spec)


def test_odd_inputs_the_loader_never_makes() -> None:
    """Repeated subsystem names, repeated states in a condition, an empty condition."""
    conditions = {"a": Condition("a", ("a", "a", 1, 1.0)), "g": Condition("g", ("g",)),
                  "e": Condition("e", ())}
    twice = (Subsystem("s", ("a",), "g", 3), Subsystem("s", ("a",), "g", 3))
    spec = Model(name="odd", initial=1.0, target="g", conditions=conditions, subsystems=twice)
    _assert_same_outcome(spec)
    assert build_hlm(spec).index == {"s": 1}
    for entry, exit_ in [(("a", "e"), "g"), (("a",), "e")]:
        spec = Model(name="odd", initial="a", target="g", conditions=conditions,
                         subsystems=(Subsystem("s", entry, exit_, 3), *twice))
        _assert_same_outcome(spec)
    # an empty exit set before an unknown exit: the reference meets the empty one first
    spec = Model(name="odd", initial="a", target="g", conditions=conditions,
                     subsystems=(Subsystem("s", ("a",), "e", 3), Subsystem("t", ("a",), "nope", 3)))
    _assert_same_outcome(spec)
    with pytest.raises(IndexError):
        build_hlm(spec)


def test_no_inner_class() -> None:
    """Every state some subsystem starts from is in the target."""
    text = """\
version: 1
initial: g
target: g
conditions: {g: [g, h]}
subsystems:
  s: {entry: g, exit: g, horizon: 1}
"""
    spec = parse_model(text)
    _assert_same_outcome(spec)
    hlm = build_hlm(spec)
    assert [s.kind for s in hlm.states] == ["goal", "fail"] and hlm.choice_state.size == 0


def test_models_directory_equals_reference() -> None:
    for path in sorted(MODELS.glob("*.yaml")):
        try:
            spec = load_model(path)
        except HLMError:
            continue
        _assert_same_outcome(spec)


def test_build_leaves_the_collector_as_it_was() -> None:
    spec = parse_model((MODELS / "labyrinth.yaml").read_text())
    assert gc.isenabled()
    build_hlm(spec)
    assert gc.isenabled()
    gc.disable()
    try:
        build_hlm(spec)
        assert not gc.isenabled()
    finally:
        gc.enable()


@pytest.mark.parametrize("initial", [1.0, True, 1])
@pytest.mark.parametrize("b_state", [2.0, 3])  # 2.0 names a state twice, 3 does not
def test_the_first_named_of_equal_states_is_kept(initial: State, b_state: State) -> None:
    """The initial state comes first, then the conditions in the order of the candidates."""
    conditions = {"a": Condition("a", (1,)), "b": Condition("b", (b_state,)), "c": Condition("c", (2,)),
                  "g": Condition("g", ("g",))}
    subsystems = (Subsystem("s", ("a",), "c", 3), Subsystem("t", ("b", "c"), "g", 3))
    spec = Model(name="eq", initial=initial, target="g", conditions=conditions, subsystems=subsystems)
    _assert_same_outcome(spec)
    hlm = build_hlm(spec)
    assert repr(hlm.states[hlm.initial].env_states) == repr((initial,))
    # candidates: the initial state, s's entry a and exit c, then t's entries b and c
    assert repr(hlm.states[hlm.succ[0]].env_states) == repr((2, b_state) if b_state == 3 else (2,))


def test_keys_that_share_a_hash_are_told_apart(monkeypatch: pytest.MonkeyPatch) -> None:
    """With every subsystem weighing 0, all keys of a length collide: the exact fallback."""
    monkeypatch.setattr(hlm.build, "_key_weights", lambda n: np.zeros(n, dtype=np.uint64))
    for seed in range(3):
        spec = _random_large_spec(seed, 300, 1200)
        _assert_same_hlm(build_hlm(spec), _build_hlm_reference(spec))
    _assert_same_outcome(parse_model((MODELS / "labyrinth.yaml").read_text()))


def test_labels_name_the_available_subsystems() -> None:
    conditions = {n: Condition(n, (x,)) for n, x in (("s", 0), ("t", 1), ("g", 2))}
    subs = (Subsystem("a,b", ("s",), "t", 1, 0.5), Subsystem("{x}", ("s", "t"), "g", 1, 0.5),
            Subsystem("é", ("t",), "g", 1, 0.5))
    hlm = build_hlm(Model(name="m", initial=0, target="g", conditions=conditions, subsystems=subs))
    assert "_label" not in vars(hlm.states[0])  # made on first use, then kept
    assert [s.label for s in hlm.states] == ["{a,b,{x}}", "{{x},é}", "goal", "fail"]
    assert hlm.states[0].label is hlm.states[0].label


def test_states_are_made_when_first_read() -> None:
    spec = _random_large_spec(4, 300, 1200)
    fast, ref = build_hlm(spec), _build_hlm_reference(spec)
    states = fast.states
    assert not isinstance(states, tuple) and len(states) == len(ref.states)
    assert states[-1] == ref.states[-1] and states[-2].kind == "goal"  # goal and failure end it
    assert states[3] is states[3] and states[3].index == 3
    assert states[1:4] == ref.states[1:4] and states[::-50] == ref.states[::-50]
    with pytest.raises(IndexError):
        states[len(states)]
    assert list(states) == list(ref.states) and states == ref.states and ref.states == states
    assert states != ref.states[:-1] and states != "not a sequence"
    assert repr(states) == repr(ref.states)


# Models with region conditions (issue 8): classes of the initial state and the exit sets,
# composability and the paper's assumptions decided exactly.

REGION_MODEL = """\
version: 1
name: regions
state: [x, y]
initial: [0, 0]
target: goal
conditions:
  home:
    region:
      - {{ball: [x, y], center: [0, 0], radius: 1}}
  pad:
    region:
      - {pad}
  wide:
    region:
      - {{box: [x, y], low: [2, -2], high: [6, 2]}}
  goal:
    region:
      - {{ball: [x, y], center: [10, 0], radius: 1}}
  goal_too:
    region:
      - {{box: [x], low: [9], high: [11]}}
      - {{box: [y], low: [-1], high: [1]}}
subsystems:
  out: {{entry: home, exit: pad, horizon: 5, success_prob: 0.9}}
  hop: {{entry: wide, exit: {hop_exit}, horizon: 5, success_prob: 0.8}}
  skip: {{entry: home, exit: {skip_exit}, horizon: 5, success_prob: 0.5}}
"""


def _region_model(pad: str = "{ball: [x, y], center: [4, 0], radius: 1}", hop_exit: str = "goal",
                  skip_exit: str = "goal") -> Model:
    return parse_model(REGION_MODEL.format(pad=pad, hop_exit=hop_exit, skip_exit=skip_exit), "r.yaml")


def _problems(spec: Model) -> list[tuple[str, str, int | None, str]]:
    with pytest.raises(ModelValidationError) as info:
        build_hlm(spec)
    return [(type(p).__name__, p.path, p.line, p.problem) for p in info.value.problems]


def test_region_hlm_classes_and_succ() -> None:
    hlm = build_hlm(_region_model())
    assert [s.label for s in hlm.states] == ["{out,skip}", "{hop}", "goal", "fail"]
    assert hlm.states[0].env_states == ((0, 0),) and hlm.states[0].conditions == ()
    assert hlm.states[1].conditions == ("pad",) and hlm.states[1].env_states == ()
    assert hlm.states[2].conditions == ("goal",)
    assert hlm.succ == (1, 2, 2) and hlm.initial == 0
    assert hlm.choice_state.tolist() == [0, 0, 1] and hlm.choice_subsystem.tolist() == [0, 2, 1]
    # the reference construction hands region models to the same function
    _assert_same_hlm(build_hlm(hlm.model), _build_hlm_reference(hlm.model))
    assert max_reach_graph_value(hlm) == pytest.approx(0.9 * 0.8)


def max_reach_graph_value(hlm: HighLevelModel) -> float:
    from verification.reachability import max_reach_graph

    return max_reach_graph(hlm, hlm.estimates()).value


def test_target_equal_to_an_exit_set_under_another_name() -> None:
    # goal_too is the box [9, 11] x [-1, 1]: not the ball 'goal', so not the target's set
    spec = _region_model(hop_exit="goal_too", skip_exit="goal_too")
    problems = _problems(spec)
    assert problems[-1][:3] == ("AssumptionError", "target", 5)
    assert "the target 'goal' is no subsystem's exit set" in problems[-1][3]
    # the box is no subset of the ball (its corners stick out) and overlaps it: not composable either
    assert problems[0][0] == "NotComposableError" and problems[0][1] == "subsystems.hop.exit"
    assert "partly overlaps the target 'goal'" in problems[0][3]
    # a second condition equal to the target (the same ball, constraints written apart) is fine
    text = REGION_MODEL.format(pad="{ball: [x, y], center: [4, 0], radius: 1}", hop_exit="goal_ball",
                               skip_exit="goal").replace(
        "  goal_too:\n", "  goal_ball:\n    region:\n      - {ball: [y, x], center: [0, 10], radius: 1}\n"
        "  goal_too:\n")
    hlm = build_hlm(parse_model(text))
    assert hlm.succ[hlm.index["hop"]] == hlm.goal
    assert hlm.states[hlm.goal].conditions == ("goal_ball", "goal")


def test_exit_region_partly_overlapping_an_entry_region() -> None:
    # the pad ball around (2.5, 0) crosses the face x = 2 of 'wide' (and misses 'home')
    problems = _problems(_region_model(pad="{ball: [x, y], center: [2.5, 0], radius: 1}"))
    assert len(problems) == 1
    kind, path, line, text = problems[0]
    assert (kind, path, line) == ("NotComposableError", "subsystems.out.exit", 24)
    assert re.fullmatch(re.escape("'out' and 'hop' are not composable: the exit set of 'out' ('pad') partly "
                                  "overlaps the entry set of 'hop' (state [") + r"[-0-9., e]+" +
                        re.escape("] is in both, [") + r"[-0-9., e]+" + re.escape("] only in the exit set)"),
                        text), text
    both, only = (tuple(float(v) for v in p.split(", ")) for p in re.findall(r"\[([^\]]+)\]", text))
    spec = _region_model(pad="{ball: [x, y], center: [2.5, 0], radius: 1}")
    pad, wide = spec.conditions["pad"], spec.conditions["wide"]
    assert pad.contains_state(both) and wide.contains_state(both)
    assert pad.contains_state(only) and not wide.contains_state(only)


def test_exit_region_containing_an_entry_region() -> None:
    # a pad larger than 'wide' is a superset of it (not equal): not composable
    problems = _problems(_region_model(pad="{box: [x, y], low: [1.5, -3], high: [7, 3]}"))
    assert [p[:2] for p in problems] == [("NotComposableError", "subsystems.out.exit")]
    assert "partly overlaps the entry set of 'hop'" in problems[0][3]


def test_exit_region_partly_in_the_target_and_the_initial_state_nowhere() -> None:
    text = REGION_MODEL.format(pad="{ball: [x, y], center: [4, 0], radius: 1}", hop_exit="goal",
                               skip_exit="big").replace(
        "  goal_too:\n", "  big:\n    region:\n      - {ball: [x, y], center: [10, 0], radius: 2}\n"
        "  goal_too:\n").replace("initial: [0, 0]", "initial: [0, 1.5]")
    problems = _problems(parse_model(text, "r.yaml"))
    assert [p[:2] for p in problems] == [("NotComposableError", "subsystems.skip.exit"),
                                         ("AssumptionError", "initial")]
    assert problems[0][3].startswith("the exit set of 'skip' ('big') partly overlaps the target 'goal' "
                                     "(state [")
    assert problems[0][3].endswith("only in the exit set); it must lie in the target or be disjoint from it")
    assert problems[1][3].startswith("no subsystem is available at the initial state [0, 1.5]")


def test_listed_exit_states_against_a_region_entry() -> None:
    # listed states are checked one by one, as in the discrete construction, membership exact
    text = REGION_MODEL.format(pad="{ball: [x, y], center: [4, 0], radius: 1}", hop_exit="goal",
                               skip_exit="goal").replace(
        "  out: {entry: home, exit: pad,", "  out: {entry: home, exit: spots,").replace(
        "  goal_too:\n", "  spots: [[3, 0], [1.5, 0]]\n  goal_too:\n")
    problems = _problems(parse_model(text, "r.yaml"))
    assert problems == [("NotComposableError", "subsystems.out.exit", 25,
                         "'out' and 'hop' are not composable: the exit set of 'out' ('spots') partly "
                         "overlaps the entry set of 'hop' (state [3, 0] is in both, [1.5, 0] only in the "
                         "exit set)")]
    fine = parse_model(text.replace("[[3, 0], [1.5, 0]]", "[[3, 0], [6, 2]]"))  # (6, 2): a corner of 'wide'
    hlm = build_hlm(fine)
    assert hlm.states[hlm.succ[0]].label == "{hop}" and hlm.states[hlm.succ[0]].env_states == ((3, 0), (6, 2))


def test_exit_region_covered_only_by_a_union_cannot_be_decided() -> None:
    # 'hop' enters 'wide' ([2, 6] x [-2, 2]) or 'left' ([1.2, 2.5] x [-2, 2]); the pad
    # [1.5, 3] x [-1, 1] lies in their union but in neither
    text = REGION_MODEL.format(pad="{box: [x, y], low: [1.5, -1], high: [3, 1]}", hop_exit="goal",
                               skip_exit="goal").replace(
        "entry: wide,", "entry: [wide, left],").replace(
        "  goal_too:\n", "  left:\n    region:\n      - {box: [x, y], low: [1.2, -2], high: [2.5, 2]}\n"
        "  goal_too:\n")
    problems = _problems(parse_model(text, "r.yaml"))
    assert [p[:2] for p in problems] == [("NotComposableError", "subsystems.out.exit")]
    assert problems[0][3] == (
        "whether 'out' and 'hop' are composable cannot be decided: the exit set of 'out' ('pad') partly "
        "overlaps the entry conditions 'wide', 'left' of 'hop' and no point of it outside all of them "
        "was found (it may lie in their union); make it lie in one of them or miss them all")
    # with a gap between them, a point of the pad in neither is found: not composable
    gap = parse_model(text.replace("low: [1.2, -2], high: [2.5, 2]", "low: [1.2, -2], high: [1.6, 2]"))
    assert "'out' and 'hop' are not composable" in _problems(gap)[0][3]


def test_undecidable_relation_in_a_model_is_a_located_problem() -> None:
    # a and b meet only where x = 0, y = 1, z = 0.5, each with two balls over the other's
    # coordinates (tests/test_regions.py, test_undecidable_relation_names_both_conditions)
    text = """\
version: 1
state: [x, y, z, w]
initial: [0, 0, 0, 0]
target: goal
conditions:
  a:
    region:
      - {ball: [x, y], center: [0, 0], radius: 1}
      - {ball: [z, w], center: [0, 0], radius: 1}
  b:
    region:
      - {ball: [y, z], center: [2, 0.5], radius: 1}
      - {ball: [w, x], center: [0, 0.5], radius: 1}
  goal: [[5, 5, 5, 5]]
subsystems:
  s: {entry: a, exit: goal, horizon: 5}
  t: {entry: b, exit: a, horizon: 5}
"""
    problems = _problems(parse_model(text, "u.yaml"))
    assert [p[:3] for p in problems] == [("NotComposableError", "subsystems.t.exit", 17)]
    assert problems[0][3].startswith(
        "whether 't' and 't' are composable cannot be decided: cannot decide exactly how 'a' and 'b' "
        "relate (subset, disjoint or partly overlapping): over the coordinates [x, y, z, w]")
