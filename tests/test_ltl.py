"""Temporal-logic tasks (issue 23): formulas, their automata, the labelled HLM, the product, Storm.

The product's value is compared with Storm's LTL engine (its own product, from its bundled Spot)
on 500 random pairs of a model and a co-safe formula; the automaton of good prefixes with Spot's
own acceptance on random words; ``task: F goal`` with the plain reachability check.
"""

from __future__ import annotations

import json
import random
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from hlm.build import build_hlm
from hlm.errors import ModelFileError, ModelValidationError, ParameterError, UnknownNameError
from hlm.io import load_model, parse_model
from hlm.labelled import build_labelled_hlm
from hlm.task import TaskError, parse_task
from hlm_cli.check import main as check_main
from verification.product import build_product, check_task, exact_optimum
from verification.reachability import max_reach_graph

spot = pytest.importorskip("spot")

ROOT = Path(__file__).resolve().parent.parent
ATOMS = ("a", "b", "c")


def _co_safe_formulas(n: int, seed: int) -> list[str]:
    out = []
    for raw in spot.randltl(list(ATOMS), -1, seed=seed, tree_size=12):
        f = spot.simplify(raw)
        if str(spot.mp_class(f)) in ("B", "G") and not f.is_boolean():  # temporal, not constant
            out.append(str(f))
            if len(out) == n:
                return out
    raise AssertionError("unreachable")


def _random_model(rng: random.Random, formula: str) -> str:
    """A listed model: positions 0..k-1, one condition per position, atoms a, b, c over them."""
    k = rng.randint(2, 7)
    lines = ["version: 1", "name: random_task", "initial: 0", f"task: '{formula}'", "conditions:"]
    lines += [f"  s{i}: [{i}]" for i in range(k)]
    for a in ATOMS:  # mostly away from the initial state, so that the first letter rarely decides
        members = [i for i in range(k) if rng.random() < (0.4 if i else 0.15)] or [rng.randrange(1, k)]
        lines.append(f"  {a}: {members}")
    lines.append("subsystems:")
    for j in range(rng.randint(1, 2 * k)):
        src = 0 if j == 0 else rng.randrange(k)
        dst = rng.randrange(k)
        p = rng.choice(["0", "1", "0.5", "0.9", "0.99"] + [f"0.{rng.randint(1, 999):03d}"] * 5)
        lines.append(f"  c{j}: {{entry: s{src}, exit: s{dst}, horizon: 5, success_prob: {p}}}")
    return "\n".join(lines) + "\n"


@pytest.mark.storm
def test_the_product_agrees_with_storm_on_500_random_models_and_formulas() -> None:
    pytest.importorskip("stormpy")
    from verification.storm import check_labelled
    rng = random.Random(23)
    formulas = _co_safe_formulas(100, seed=23)
    pairs = 0
    nonzero = 0
    methods = {"graph": 0, "interval": 0}
    for f in formulas:
        for _ in range(5):
            model = parse_model(_random_model(rng, f))
            hlm = build_labelled_hlm(model)
            values = hlm.written_estimates()
            ours = check_task(build_product(hlm), values)
            storm = check_labelled(hlm, values)
            assert abs(ours.value - storm.value) <= 1e-9, (f, ours.value, storm.value)
            assert ours.upper[0] - ours.lower[0] <= 1e-12
            pairs += 1
            nonzero += 0 < storm.value < 1
            methods[ours.method] += 1
    assert pairs == 500
    assert nonzero >= 100  # the pairs are not all trivial
    assert min(methods.values()) >= 50, methods  # both methods: failures that satisfy the task, and not


def test_the_automaton_accepts_exactly_the_words_spot_accepts() -> None:
    rng = random.Random(5)
    letters = [frozenset(s) for s in ([], ["a"], ["b"], ["c"], ["a", "b"], ["a", "c"], ["b", "c"],
                                      ["a", "b", "c"])]
    for f in _co_safe_formulas(60, seed=5):
        task = parse_task(f, ATOMS)
        aut = spot.translate(spot.formula(f))
        for _ in range(10):
            word = [rng.choice(letters) for _ in range(rng.randint(1, 6))]

            def letter(s: frozenset[str]) -> str:
                return " & ".join(a if a in s else f"!{a}" for a in ATOMS)

            text = "; ".join(letter(w) for w in word[:-1])
            text = (text + "; " if text else "") + f"cycle{{{letter(word[-1])}}}"
            expected = aut.intersects(spot.parse_word(text, aut.get_dict()).as_automaton())
            assert task.automaton.accepts(word) == expected, (f, text)


@pytest.mark.parametrize("name", ["labyrinth.yaml", "labyrinth_lava.yaml", "shared_entry.yaml",
                                  "two_rooms_cycle.yaml"])
def test_task_f_target_is_the_plain_reachability_check(name: str, tmp_path: Path) -> None:
    text = (ROOT / "models" / name).read_text()
    plain = build_hlm(parse_model(text, str(ROOT / "models" / name)))
    target = plain.model.target
    as_task = text.replace(f"target: {target}\n", f"task: 'F \"{target}\"'\n")
    assert as_task != text
    hlm = build_labelled_hlm(parse_model(as_task, str(ROOT / "models" / name)))
    values = plain.written_estimates()
    ours = check_task(build_product(hlm), values)
    assert abs(ours.value - max_reach_graph(plain, values).value) <= 1e-12
    assert exact_optimum(ours) == Fraction(max_reach_graph(plain, values).value) or \
        abs(float(exact_optimum(ours)) - ours.value) <= 1e-12


def test_task_f_target_on_the_continuous_labyrinth_regions() -> None:
    text = (ROOT / "models" / "continuous_labyrinth.yaml").read_text()
    plain = build_hlm(parse_model(text, "c.yaml"))
    as_task = text.replace(f"target: {plain.model.target}\n", f"task: 'F {plain.model.target}'\n")
    hlm = build_labelled_hlm(parse_model(as_task, "c.yaml"))
    assert hlm.n_states == plain.n_states  # the same classes: regions related exactly in both
    values = {n: 0.5 + 0.04 * i for i, n in enumerate(plain.subsystems)}
    assert abs(check_task(build_product(hlm), values).value - max_reach_graph(plain, values).value) <= 1e-12


SEQUENCE = """version: 1
name: two_steps
initial: 0
task: 'F (door & F goal)'
threshold: 0.81
conditions:
  start: [0]
  door: [1]
  side: [2]
  goal: [3]
subsystems:
  to_door: {entry: start, exit: door, horizon: 5, success_prob: 0.9}
  to_goal: {entry: door, exit: goal, horizon: 5, success_prob: 0.9}
  short_cut: {entry: start, exit: goal, horizon: 5, success_prob: 0.99}
"""


def test_the_verdict_flips_exactly_at_the_value(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """0.9 x 0.9 meets 0.81 as written (the short cut to the goal skips the door: it does not count)."""
    model = tmp_path / "m.yaml"
    model.write_text(SEQUENCE)
    hlm = build_labelled_hlm(load_model(model))
    result = check_task(build_product(hlm), hlm.written_estimates())
    assert exact_optimum(result) == Fraction(81, 100)
    assert result.holds(hlm.model.threshold or 0)
    assert check_main([str(model)]) == 0
    assert check_main([str(model), "--threshold", "0.8100000000001"]) == 1
    out = capsys.readouterr().out
    assert "route (while every subsystem succeeds): to_door -> to_goal" in out
    assert check_main([str(model), "--threshold", "0.81", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["check"]["holds"] is True and doc["check"]["route"] == ["to_door", "to_goal"]
    assert [p["subsystem"] for p in doc["check"]["policy"]] == ["to_door", "to_goal"]


@pytest.mark.storm
def test_storm_exact_mode_agrees_and_the_export_names_the_atoms(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("stormpy")
    from verification.storm import check_labelled, check_task_prism
    model = tmp_path / "m.yaml"
    model.write_text(SEQUENCE)
    hlm = build_labelled_hlm(load_model(model))
    assert check_labelled(hlm, hlm.written_estimates(), exact=True, threshold=0.81).exact_value == \
        Fraction(81, 100)
    out = tmp_path / "m.prism"
    assert check_main([str(model), "--export-prism", str(out), "--storm"]) == 0
    text = capsys.readouterr().out
    assert "storm (sound floating point, LTL on the exported model" in text and "agrees" in text
    props = out.with_suffix(".props").read_text()
    assert 'Pmax=? [ (F ("door" & (F "goal"))) ];' in props
    assert 'label "door" = hlm_s=1;' in out.read_text()
    res = check_task_prism(out, {"p_to_door": 0.9, "p_to_goal": 0.9, "p_short_cut": 0.99}, exact=True)
    assert res.exact_value == Fraction(81, 100) and res.holds is True


def test_an_accepting_failure_counts(tmp_path: Path) -> None:
    """``F !door``: the failure state lies in no condition, so a failure satisfies it; the labelled
    HLM's semantics (README) say so, and Storm agrees (the 500 random pairs)."""
    text = SEQUENCE.replace("task: 'F (door & F goal)'", "task: 'F (!start & !door)'")
    hlm = build_labelled_hlm(parse_model(text))
    # to_goal from the door: goal (not door) or fail (no condition): always satisfied after the door.
    assert check_task(build_product(hlm), hlm.written_estimates()).value == pytest.approx(1.0, abs=1e-12)


def test_errors_are_located(tmp_path: Path) -> None:
    with pytest.raises(TaskError, match=r"not co-safe \(Spot classes it as safety\).*'!side U goal'"):
        parse_model(SEQUENCE.replace("'F (door & F goal)'", "'!side W goal'"))
    with pytest.raises(TaskError, match="recurrence"):
        parse_model(SEQUENCE.replace("'F (door & F goal)'", "'G F goal'"))
    with pytest.raises(UnknownNameError, match=r"unknown condition 'gaol' in the task.*did you mean 'goal'"):
        parse_model(SEQUENCE.replace("'F (door & F goal)'", "'F gaol'"))
    with pytest.raises(TaskError, match=r"<string>:4: task: not an LTL formula in Spot's syntax"):
        parse_model(SEQUENCE.replace("'F (door & F goal)'", "'F (door &'"))
    with pytest.raises(ModelFileError, match="not both"):
        parse_model(SEQUENCE.replace("threshold: 0.81", "target: goal"))
    with pytest.raises(TaskError, match="at most 1000"):
        parse_model(SEQUENCE.replace("'F (door & F goal)'", "'" + " | ".join(["F goal"] * 200) + "'"))
    # An exit set partly inside a condition the formula names.
    overlap = SEQUENCE.replace("  goal: [3]\n", "  goal: [3]\n  wide: [3, 4]\n  half: [4]\n").replace(
        "F (door & F goal)", "F (door & F half)").replace("exit: goal, horizon: 5, success_prob: 0.99",
                                                          "exit: wide, horizon: 5, success_prob: 0.99")
    with pytest.raises(ModelValidationError, match=r"subsystems.short_cut.exit: the exit set of 'short_cut' "
                       r"\('wide'\) partly overlaps the condition 'half' that the task names"):
        build_labelled_hlm(parse_model(overlap))
    # The steps not built for formulas yet say so.
    with pytest.raises(ModelValidationError, match=r"task: .*this step needs a model with target:"):
        build_hlm(parse_model(SEQUENCE))
    model = tmp_path / "m.yaml"
    model.write_text(SEQUENCE)
    assert check_main([str(model), "--confidence", "0.95"]) == 1  # no counts: lower bounds 0


def _brute_force_objective(product: object, threshold: float, lower: np.ndarray, upper: np.ndarray) -> float:
    """The decomposition's optimum by enumerating every simple path of the product to a state of
    value 1 (small products only)."""
    from verification.product import absorbing_values
    from verification.task_synthesis import weighted_specification
    prod = product
    known = absorbing_values(prod)  # type: ignore[arg-type]
    best = np.inf
    n_sub = len(prod.hlm.subsystems)  # type: ignore[attr-defined]

    def walk(x: int, seen: set[int], counts: np.ndarray) -> None:
        nonlocal best
        if known[x] == 1:
            used = np.flatnonzero(counts)
            spec = weighted_specification(lower[used], upper[used], counts[used], threshold) \
                if used.size else np.zeros(0)
            if spec is not None:
                best = min(best, float(np.sum(spec - lower[used])))
            return
        if known[x] == 0:
            return
        for r in range(int(prod.row_group[x]), int(prod.row_group[x + 1])):  # type: ignore[attr-defined]
            c = int(prod.row_subsystem[r])  # type: ignore[attr-defined]
            y = int(prod.row_succ[r])  # type: ignore[attr-defined]
            if c < 0 or y in seen:
                continue
            counts[c] += 1
            walk(y, seen | {y}, counts)
            counts[c] -= 1

    walk(0, {0}, np.zeros(n_sub, dtype=np.int64))
    return best


def test_task_synthesis_is_the_global_optimum_of_small_random_cases() -> None:
    """The MINLP (McCormick branch-and-bound) against enumeration of every simple product path,
    with shared parameters (a route through a subsystem twice needs p^2): random models and
    formulas that no failure satisfies, until 25 of them needed a search (the rest are trivial or
    infeasible, checked too)."""
    from verification.task_synthesis import synthesize_task
    rng = random.Random(7)
    solved = searched = 0
    for f in _co_safe_formulas(600, seed=7):
        if searched == 25:
            break
        model = parse_model(_random_model(rng, f))
        hlm = build_labelled_hlm(model)
        prod = build_product(hlm)
        n = len(hlm.subsystems)
        lower = np.array([rng.choice([0.0, 0.0, 0.0, 0.3, 0.6]) for _ in range(n)])
        upper = np.array([rng.choice([1.0, 1.0, 1.0, 0.99, 0.9]) for _ in range(n)])
        upper = np.maximum(upper, lower)
        threshold = rng.choice([0.3, 0.5, 0.7])
        try:
            res = synthesize_task(prod, threshold, lower, upper, upper < 1.0, time_limit=30, solver="minlp")
        except ParameterError:  # a failure satisfies this formula
            continue
        solved += 1
        expected = _brute_force_objective(prod, threshold, lower, upper)
        if res.status == "infeasible":
            assert expected == np.inf
            continue
        assert res.status == "optimal"
        assert res.check.holds(threshold)
        assert expected - 1e-9 <= res.objective <= expected + 1e-5 * max(1.0, expected)
        assert res.bound <= expected + 1e-9
        searched += res.nodes > 0
    assert searched == 25 and solved > searched


def test_a_route_through_a_subsystem_twice_needs_its_square() -> None:
    """Back and forth: go, come back, go again; the same subsystem 'go' runs twice, so it must
    reach sqrt(T / p_back) on its own."""
    text = """version: 1
name: twice
initial: 0
task: 'F (b & X F (a & X F b))'
conditions:
  a: [0]
  b: [1]
subsystems:
  go: {entry: a, exit: b, horizon: 5}
  back: {entry: b, exit: a, horizon: 5, success_prob: 1}
"""
    from verification.synthesis_problem import model_bounds
    from verification.task_synthesis import synthesize_task
    model = parse_model(text)
    hlm = build_labelled_hlm(model)
    lower, upper, capped, _ = model_bounds(model, hlm.subsystems)
    res = synthesize_task(build_product(hlm), 0.81, lower, upper, capped)
    assert res.status == "optimal" and res.spec is not None
    assert res.spec[hlm.index["go"]] == pytest.approx(0.9, abs=1e-9)
    assert [hlm.subsystems[c] for c in res.check.route()] == ["go", "back", "go"]


def test_synthesis_refuses_a_task_a_failure_satisfies(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "m.yaml"
    model.write_text(SEQUENCE.replace("task: 'F (door & F goal)'", "task: 'F (!start & !door)'"))
    assert check_main([str(model), "--synthesize"]) == 2
    assert "a failure can satisfy this task" in capsys.readouterr().err
    model.write_text(SEQUENCE)
    assert check_main([str(model), "--synthesize", "--threshold", "0.9", "--json"]) == 0
    syn = json.loads(capsys.readouterr().out)["synthesis"]
    assert syn["status"] == "optimal" and syn["route"] == ["to_door", "to_goal"]
    assert syn["predicted"] >= 0.9


def test_a_formula_whose_automaton_explodes_is_refused_within_its_budget() -> None:
    """``F a1 & ... & F a14``: 2^14 automaton states, a minute and 0.7 GB of Spot's time unbounded."""
    import time
    atoms = tuple(f"a{i}" for i in range(14))
    t0 = time.perf_counter()
    with pytest.raises(TaskError, match=r"Spot did not classify and translate the formula within 3 s of CPU"):
        parse_task(" & ".join(f"F {a}" for a in atoms), atoms)
    assert time.perf_counter() - t0 < 30  # the child's CPU limit, however loaded the machine


def test_the_task_certificate_of_f_goal_is_the_plain_one() -> None:
    """``task: F goal`` on the labyrinth with rollout counts: the same relevant subsystems, the same
    union bound and the same certified value as the plain certificate."""
    from verification.certify import certify_hlm
    from verification.task_certify import certify_task
    text = (ROOT / "models" / "labyrinth_rollouts.yaml").read_text()
    plain = certify_hlm(build_hlm(parse_model(text)), 0.99)
    hlm = build_labelled_hlm(parse_model(text.replace("target: goal\n", "task: 'F goal'\n")))
    cert = certify_task(build_product(hlm), 0.99)
    assert cert.covered == plain.covered and cert.alpha_share == plain.alpha_share
    assert cert.value == pytest.approx(plain.value, abs=1e-15) and cert.route == plain.route
    assert cert.holds(0.95) and not cert.holds(cert.value + 1e-12)
    assert cert.kind == "rollouts" and "with confidence >= 0.99" in cert.statement


def test_a_task_certificate_counts_a_subsystem_run_twice_twice(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """The route go -> back -> go: one bound for go (one share of alpha), squared in the value."""
    from verification.task_certify import certify_task
    text = """version: 1
name: twice
initial: 0
task: 'F (b & X F (a & X F b))'
threshold: 0.9
conditions:
  a: [0]
  b: [1]
subsystems:
  go: {entry: a, exit: b, horizon: 5, rollouts: {successes: 2990, trials: 3000}}
  back: {entry: b, exit: a, horizon: 5, exact_values: [{state: 1, value: 1.0}]}
"""
    hlm = build_labelled_hlm(parse_model(text))
    cert = certify_task(build_product(hlm), 0.95)
    go = cert.bound_of("go")
    assert cert.covered == ("go",) and cert.alpha_share == pytest.approx(0.05)
    assert cert.route == ("go", "back", "go")
    assert cert.value == pytest.approx(go.lower ** 2, rel=1e-15)
    model = tmp_path / "twice.yaml"
    model.write_text(text)
    assert check_main([str(model), "--confidence", "0.95"]) == 0
    out = capsys.readouterr().out
    assert "route go -> back -> go" in out and "certificate meets T = 0.9" in out
    model.write_text(text.replace("task: 'F (b & X F (a & X F b))'", "task: 'F !a'"))
    assert check_main([str(model), "--confidence", "0.95"]) == 2
    assert "a failure can satisfy this task" in capsys.readouterr().err


def test_a_formula_too_long_for_prism_is_a_located_error(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Nested <-> doubles its operands in PRISM's syntax (found by the fuzz: an internal error before)."""
    formula = "goal"
    for _ in range(24):
        formula = f"(door <-> {formula})"
    model = tmp_path / "m.yaml"
    model.write_text(SEQUENCE.replace("'F (door & F goal)'", f"'F {formula}'"))
    assert check_main([str(model), "--export-prism", str(tmp_path / "m.prism")]) == 2
    err = capsys.readouterr().err
    assert "m.yaml:4: task: the formula in PRISM's syntax has more than 1,000,000 characters" in err


def test_both_product_builders_make_the_same_product() -> None:
    """The array builder (every pair, then the reachable ones) and the one-pair-at-a-time builder
    (used past its size limits) give the same product, states numbered alike (breadth-first, a
    pair's failure before its successes)."""
    from verification.product import Product, _build_dense, _build_explored
    rng = random.Random(11)
    for f in _co_safe_formulas(40, seed=11):
        hlm = build_labelled_hlm(parse_model(_random_model(rng, f)))
        dense, explored = _build_dense(hlm), _build_explored(hlm)

        def rows(p: Product) -> set[tuple[object, ...]]:
            pair = list(zip(p.hlm_state.tolist(), p.aut_state.tolist(), strict=True))
            out = set()
            for x in range(p.n_states):
                for r in range(int(p.row_group[x]), int(p.row_group[x + 1])):
                    fail = int(p.row_fail[r])
                    out.add((pair[x], int(p.row_subsystem[r]), pair[int(p.row_succ[r])],
                             pair[fail] if fail >= 0 else None))
            return out

        assert dense.n_states == explored.n_states and rows(dense) == rows(explored)
        assert (dense.hlm_state[0], dense.aut_state[0]) == (explored.hlm_state[0], explored.aut_state[0])
        for name in ("hlm_state", "aut_state", "accepting", "row_group", "row_subsystem", "row_succ",
                     "row_fail"):
            assert np.array_equal(getattr(dense, name), getattr(explored, name)), name  # numbered alike
        values = hlm.written_estimates()
        assert check_task(dense, values).value == check_task(explored, values).value


def _twin_model(rng: random.Random, formula: str) -> str:
    """A listed model whose conditions hold several states: positions 0..k-1 and their twins
    k..2k-1, every entry set and atom holding both or neither of a pair (an exit into a pair or a
    twin alone is composable); some subsystems have two entry conditions, and a few exit into a
    set that mixes two pairs (composable only where their states agree)."""
    k = rng.randint(2, 6)
    lines = ["version: 1", "name: twins", "initial: 0", f"task: '{formula}'", "conditions:"]
    lines += [f"  s{i}: [{i}, {i + k}]" for i in range(k)]
    lines += [f"  t{i}: [{i + k}]" for i in range(k)]  # a twin alone: inside or outside every condition
    lines += [f"  u{i}: [{i}, {(i + 1) % k + k}]" for i in range(k)]  # two pairs: mostly not composable
    for a in ATOMS:
        members = [i for i in range(k) if rng.random() < 0.4] or [rng.randrange(k)]
        lines.append(f"  {a}: {sorted(members + [i + k for i in members])}")
    lines.append("subsystems:")
    for j in range(rng.randint(1, 3 * k)):
        entry = [f"s{0 if j == 0 else rng.randrange(k)}"]
        if rng.random() < 0.3:
            entry.append(f"s{rng.randrange(k)}")
        dst = rng.choice("sssssssstu") + str(rng.randrange(k))
        lines.append(f"  c{j}: {{entry: [{', '.join(dict.fromkeys(entry))}], exit: {dst}, horizon: 5, "
                     f"success_prob: {rng.choice(['0', '1', '0.5', '0.9', '0.99'])}}}")
    return "\n".join(lines) + "\n"


def test_the_array_labelled_hlm_is_the_plain_construction() -> None:
    """:func:`build_labelled_hlm` (arrays) against :func:`_build_labelled_reference` (Python sets):
    the same states, successors and arrays, and the same errors where an exit set is not
    composable, on random models with one-state and two-state conditions and on the bundled tasks."""
    from hlm.labelled import _build_labelled_reference
    rng = random.Random(17)
    models = [parse_model(_random_model(rng, f)) for f in _co_safe_formulas(60, seed=17)]
    failed = composable = 0
    for f in _co_safe_formulas(400, seed=18):  # (Spot's formulas depend on the atoms it has met)
        if failed >= 20 and composable >= 40:
            break
        model = parse_model(_twin_model(rng, f))
        assert model.task is not None
        try:
            reference = _build_labelled_reference(model, model.task)
        except ModelValidationError as exc:
            with pytest.raises(ModelValidationError) as fast:
                build_labelled_hlm(model)
            assert str(fast.value) == str(exc)
            failed += 1
            continue
        composable += 1
        models.append(model)
    models += [load_model(p) for p in sorted((ROOT / "models" / "labyrinth_tasks").glob("*.yaml"))]
    assert failed >= 20 and composable >= 40  # both kinds of twin models occur
    merged = 0
    for model in models:
        assert model.task is not None
        fast, reference = build_labelled_hlm(model), _build_labelled_reference(model, model.task)
        assert fast == reference and tuple(fast.states) == tuple(reference.states)
        assert [s.label for s in fast.states] == [s.label for s in reference.states]
        for name in ("choice_state", "choice_subsystem", "succ_array", "state_letter"):
            assert np.array_equal(getattr(fast, name), getattr(reference, name)), name
        assert fast.letters == reference.letters and dict(fast.index) == dict(reference.index)
        merged += any(len(s.sets) > 1 for s in fast.states)
    assert merged >= 10  # classes made of several sets occur


def test_the_graph_check_is_interval_iteration_on_the_product() -> None:
    """Dijkstra on the product against sound interval iteration, at every product state, on random
    models and formulas that no failure satisfies and random success probabilities (zeros, ones
    and parallel subsystems included); the policy attains the value it reports."""
    from verification.mdp import max_reach_interval_iteration
    from verification.product import _graph_check
    rng = random.Random(29)
    checked = parallel = 0
    for f in _co_safe_formulas(600, seed=29):
        if checked >= 300 and parallel >= 20:
            break
        model = parse_model(_random_model(rng, f))
        hlm = build_labelled_hlm(model)
        prod = build_product(hlm)
        if prod.failure_satisfies:
            continue
        succ = hlm.succ_array[hlm.choice_subsystem]
        pairs = list(zip(hlm.choice_state.tolist(), succ.tolist(), strict=True))
        parallel += len(set(pairs)) < len(pairs)
        for _ in range(3):
            p = np.array([rng.choice([0.0, 1.0, 0.5, 0.9, rng.random()]) for _ in hlm.subsystems])
            values, choice = _graph_check(prod, p, prod.known)
            ref = max_reach_interval_iteration(prod.mdp(p), prod.accepting, tol=1e-13)
            assert np.all(ref.lower - 1e-12 <= values) and np.all(values <= ref.upper + 1e-12)
            for x in np.flatnonzero((choice >= 0) & (prod.known < 0)).tolist():
                r = int(choice[x])
                assert values[x] == p[prod.row_subsystem[r]] * values[prod.row_succ[r]]
            checked += 1
    assert checked >= 300 and parallel >= 20


def test_of_parallel_subsystems_the_check_takes_the_likelier_and_the_first_on_ties() -> None:
    doors = "".join(f"  door_{x}: {{entry: start, exit: door, horizon: 5, success_prob: 0.95}}\n"
                    for x in "ab")
    text = SEQUENCE.replace("  short_cut:", doors + "  short_cut:")
    hlm = build_labelled_hlm(parse_model(text))
    result = check_task(build_product(hlm), hlm.written_estimates())
    assert [hlm.subsystems[c] for c in result.route()] == ["door_a", "to_goal"]
    assert result.value == 0.95 * 0.9
    faster = check_task(build_product(hlm), {**hlm.written_estimates(), "door_b": 0.96})
    assert [hlm.subsystems[c] for c in faster.route()] == ["door_b", "to_goal"]


def test_the_exact_task_solver_is_the_global_optimum_and_agrees_with_the_minlp() -> None:
    """The default solver (:mod:`verification.task_exact_synthesis`) against enumeration of every
    simple product path (gap at most 1e-9, absolute, and a bound below the optimum) and, on every
    fourth case, against the MINLP, on random models with one-state and two-state conditions
    (shared entry sets, cycles: routes that run a subsystem twice) and random bounds."""
    from verification.task_synthesis import _route_counts, synthesize_task
    rng = random.Random(43)
    nontrivial = repeated = crossed = infeasible = 0
    for i, f in enumerate(_co_safe_formulas(1500, seed=43)):
        if nontrivial >= 50 and repeated >= 3 and infeasible >= 5:
            break
        text = _random_model(rng, f) if i % 2 else _twin_model(rng, f)
        try:
            prod = build_product(build_labelled_hlm(parse_model(text)))
        except ModelValidationError:  # a twin model whose exit sets are not composable
            continue
        if prod.failure_satisfies:
            continue
        n = len(prod.hlm.subsystems)
        lower = np.array([rng.choice([0.0, 0.0, 0.3, 0.6, 0.8]) for _ in range(n)])
        upper = np.maximum(np.array([rng.choice([1.0, 1.0, 0.99, 0.95, 0.9]) for _ in range(n)]), lower)
        threshold = rng.choice([0.2, 0.35, 0.5, 0.7])
        res = synthesize_task(prod, threshold, lower, upper, upper < 1.0)
        expected = _brute_force_objective(prod, threshold, lower, upper)
        if res.status == "infeasible":
            assert expected == np.inf
            infeasible += 1
            continue
        assert res.status == "optimal" and res.solver == "exact" and res.spec is not None
        assert abs(res.objective - expected) <= 1e-9, (f, res.objective, expected)
        assert res.bound <= expected + 1e-12 and res.gap <= 1e-9
        assert res.check.holds(threshold)
        if res.objective == 0:
            continue
        nontrivial += 1
        counts = _route_counts(res.check)
        repeated += counts is not None and int(counts.max()) > 1
        if nontrivial % 4 == 0:
            other = synthesize_task(prod, threshold, lower, upper, upper < 1.0, solver="minlp",
                                    time_limit=30)
            assert other.status == "optimal" and other.solver == "minlp"
            assert abs(other.objective - res.objective) <= 1e-5 * max(1.0, res.objective) + 1e-9
            assert other.bound <= res.objective + 1e-9 and res.bound <= other.objective + 1e-9
            crossed += 1
    assert nontrivial >= 50 and repeated >= 3 and crossed >= 12 and infeasible >= 5, \
        (nontrivial, repeated, crossed, infeasible)


def test_the_exact_task_solver_proves_a_bench_product_of_a_thousand_subsystems() -> None:
    """A waypoint task on a random HLM with cycles of 10^3 subsystems (``bench/task_synthesis.py``):
    optimal, gap at most 1e-9, and its specification meets the threshold on the product."""
    import sys
    sys.path.insert(0, str(ROOT / "bench"))
    from task_synthesis import run
    r = run("cyclic", 1000, 4, 0.5, 0, 1, False)
    assert r["status"] == "optimal" and float(r["gap"]) <= 1e-9 and float(r["objective"]) > 0


def test_the_task_solver_is_chosen_on_the_command_line(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "m.yaml"
    model.write_text(SEQUENCE)
    for solver in ("exact", "minlp"):
        assert check_main([str(model), "--synthesize", "--threshold", "0.9", "--solver", solver,
                           "--json"]) == 0
        syn = json.loads(capsys.readouterr().out)["synthesis"]
        assert syn["solver"] == f"{solver} on the product (shared parameters)" and syn["status"] == "optimal"
        assert syn["route"] == ["to_door", "to_goal"] and syn["predicted"] >= 0.9
    assert check_main([str(model), "--synthesize", "--threshold", "0.9", "--solver", "minlp",
                       "--seed-minlp"]) == 2
    assert "--seed-minlp seeds the minlp from the structural exact solver" in capsys.readouterr().err


def test_the_exact_task_solver_stopped_early_says_so_with_a_valid_bound() -> None:
    """With one label allowed, a case that needs more ends at ``limit``: its specification still
    meets the threshold on the product, and its bound lies below the optimum (enumeration)."""
    from verification.task_synthesis import synthesize_task
    rng = random.Random(47)
    stopped = 0
    for f in _co_safe_formulas(1200, seed=47):
        if stopped >= 5:
            break
        prod = build_product(build_labelled_hlm(parse_model(_random_model(rng, f))))
        if prod.failure_satisfies:
            continue
        n = len(prod.hlm.subsystems)
        lower = np.array([rng.choice([0.0, 0.3, 0.6]) for _ in range(n)])
        upper = np.ones(n)
        full = synthesize_task(prod, 0.5, lower, upper, upper < 1.0)
        if full.status != "optimal" or full.nodes < 2:
            continue
        cut = synthesize_task(prod, 0.5, lower, upper, upper < 1.0, max_labels=1)
        assert cut.status == "limit" and cut.spec is not None and cut.check.holds(0.5)
        expected = _brute_force_objective(prod, 0.5, lower, upper)
        assert cut.bound <= expected + 1e-12 and cut.objective >= expected - 1e-9
        stopped += 1
    assert stopped >= 5
