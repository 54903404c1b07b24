"""Maximum reachability: hand-derived answers, the graph method against value iteration
and Storm, and invariants on random composable models."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hlm import build_hlm, load_hlm, parse_model
from hlm.build import HighLevelModel
from hlm.errors import ConvergenceError, ParameterError
from tests.conftest import MODELS, requires_storm
from tests.strategies import random_specs
from verification.mdp import SparseMDP, max_reach_interval_iteration
from verification.reachability import (
    _edges,
    max_reach_graph,
    max_reach_graph_python,
    max_reach_probability,
    max_reach_value_iteration,
    needed_value,
)

TOL = 1e-9


def _policy_value(hlm: HighLevelModel, policy: tuple[int | None, ...], p: np.ndarray, s: int) -> float:
    """Probability that the deterministic policy reaches the goal from s (product along its path)."""
    value, seen = 1.0, set()
    while s != hlm.goal:
        c = policy[s]
        if s in seen or c is None or hlm.states[s].kind != "inner":
            return 0.0
        seen.add(s)
        value *= p[c]
        s = hlm.succ[c]
    return value


def test_labyrinth_safe_route() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    r = max_reach_probability(hlm)
    assert r.value == pytest.approx(0.99**5, abs=1e-15)
    assert r.route == ("c1", "c3", "c8", "c10", "c11")


def test_needed_value_is_the_closed_form_on_the_labyrinth() -> None:
    """Safe route c1 c3 c8 c10 c11 at 0.99 each, lava route c0 c4 c5 c9 at 0.95 x 0.88 x 1 x 1 =
    0.836: the least p_c10 that meets T > 0.836 is T / 0.99^4; below 0.836 none is needed."""
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    p = hlm.estimates()
    for t in (0.95, 0.9, 0.99**5):
        need = needed_value(hlm, p, "c10", t)
        assert need is not None and need == pytest.approx(t / 0.99**4, abs=2e-9)
        params = [need if n == "c10" else v for n, v in zip(hlm.subsystems, p, strict=True)]
        assert max_reach_graph(hlm, params).meets(t)
    assert needed_value(hlm, p, "c10", 0.8) == 0.0  # the lava route meets 0.8 alone
    assert needed_value(hlm, p, "c10", 0.99) is None  # even at 1 the safe route gives 0.99^4 < 0.99
    with pytest.raises(ParameterError, match="unknown subsystem 'c99'"):
        needed_value(hlm, p, "c99", 0.95)


def test_labyrinth_lava_route() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth_lava.yaml"))
    r = max_reach_probability(hlm)
    assert r.value == pytest.approx(0.97 * 0.88, abs=1e-15)
    assert r.route == ("c0", "c4", "c5", "c9")


def test_cycle_textbook() -> None:
    hlm = load_hlm(str(MODELS / "two_rooms_cycle.yaml"))
    for method in ("graph", "graph-python", "value-iteration"):
        r = max_reach_probability(hlm, method=method)  # type: ignore[arg-type]
        by_label = dict(zip((s.label for s in hlm.states), r.values, strict=True))
        assert by_label["{a_to_b,a_goal}"] == pytest.approx(0.45, abs=TOL)
        assert by_label["{b_to_a,b_goal}"] == pytest.approx(0.5, abs=TOL)
        assert r.route == ("a_to_b", "b_goal")


def test_shared_entry_textbook() -> None:
    hlm = load_hlm(str(MODELS / "shared_entry.yaml"))
    r = max_reach_graph(hlm, hlm.estimates())
    by_label = dict(zip((s.label for s in hlm.states), r.values, strict=True))
    assert by_label["{sweep,shortcut}"] == pytest.approx(0.72, abs=1e-15)
    assert by_label["{sweep}"] == pytest.approx(0.6, abs=1e-15)
    assert r.value == pytest.approx(0.648, abs=1e-15)
    assert r.route == ("enter_west", "shortcut", "climb")


CYCLE_OF_CERTAINTY = """\
version: 1
initial: a
target: g
conditions: {a: [a], b: [b], g: [g]}
subsystems:
  ab: {entry: a, exit: b, horizon: 1, success_prob: 1.0}
  ba: {entry: b, exit: a, horizon: 1, success_prob: 1.0}
  bg: {entry: b, exit: g, horizon: 1, success_prob: 0.5}
  ag: {entry: a, exit: g, horizon: 1, success_prob: 0.0}
"""


def test_probability_one_cycle_policy_reaches_goal() -> None:
    # a <-> b with certainty: a greedy policy that ties "ab"/"ba" would loop forever.
    hlm = build_hlm(parse_model(CYCLE_OF_CERTAINTY))
    p = hlm.estimates()
    for fn in (max_reach_graph, max_reach_graph_python, max_reach_value_iteration):
        r = fn(hlm, p)
        assert r.values[0] == pytest.approx(0.5, abs=TOL)
        assert r.values[1] == pytest.approx(0.5, abs=TOL)
        assert r.route == ("ab", "bg")
        assert _policy_value(hlm, r.policy, p, 0) == pytest.approx(0.5, abs=TOL)


def test_unreachable_goal_has_value_zero_and_no_route() -> None:
    hlm = build_hlm(parse_model(CYCLE_OF_CERTAINTY.replace("success_prob: 0.5", "success_prob: 0.0")))
    r = max_reach_graph(hlm, hlm.estimates())
    assert r.value == 0.0 and r.route == ()
    assert max_reach_value_iteration(hlm, hlm.estimates()).value == 0.0


def test_value_iteration_reports_a_certified_gap() -> None:
    hlm = load_hlm(str(MODELS / "two_rooms_cycle.yaml"))
    r = max_reach_value_iteration(hlm, hlm.estimates(), tol=1e-10)
    assert 0.0 <= r.gap <= 1e-10
    assert r.lower[0] <= 0.45 + 1e-15 <= r.upper[0] + 2e-15


def test_value_iteration_raises_when_out_of_sweeps() -> None:
    # A leaking self-loop: x = 0.5 x + 0.25 gives x = 0.5, approached geometrically.
    import scipy.sparse as sp

    mdp = SparseMDP(matrix=sp.csr_matrix(np.array([[0.5, 0.25, 0.25]])), row_group=np.array([0, 1, 1, 1]))
    target = np.array([False, True, False])
    r = max_reach_interval_iteration(mdp, target, tol=1e-12)
    assert r.lower[0] <= 0.5 <= r.upper[0] and r.gap <= 1e-12
    with pytest.raises(ConvergenceError, match="did not reach tol"):
        max_reach_interval_iteration(mdp, target, tol=1e-12, max_iter=3)


def test_parameters_validated() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    with pytest.raises(ParameterError, match=r"unknown subsystem 'c99'"):
        max_reach_graph(hlm, {**dict.fromkeys(hlm.subsystems, 0.5), "c99": 0.5})
    with pytest.raises(ParameterError, match=r"no success probability for c1"):
        max_reach_graph(hlm, {"c0": 0.5})
    with pytest.raises(ParameterError, match=r"must lie in \[0, 1\], found 1.5"):
        max_reach_graph(hlm, [1.5] + [0.5] * 11)


def _check_agreement(hlm: HighLevelModel, p: np.ndarray) -> None:
    g = max_reach_graph(hlm, p)
    ref = max_reach_graph_python(hlm, p)
    vi = max_reach_value_iteration(hlm, p)
    assert np.max(np.abs(g.values - ref.values)) <= TOL
    assert np.max(np.abs(g.values - vi.values)) <= TOL
    assert vi.gap <= TOL
    assert np.all(vi.lower <= g.values + TOL) and np.all(g.values <= vi.upper + TOL)
    for r in (g, ref, vi):
        assert np.all((r.values >= 0) & (r.values <= 1))
        for s in range(hlm.n_states):
            if r.values[s] > 0:
                assert _policy_value(hlm, r.policy, p, s) == pytest.approx(g.values[s], abs=TOL)


@given(random_specs())
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_graph_equals_value_iteration_random(spec) -> None:  # type: ignore[no-untyped-def]
    hlm = build_hlm(spec)
    _check_agreement(hlm, hlm.estimates())


@given(random_specs(max_locations=3, max_subsystems=14),
       st.lists(st.sampled_from([0.0, 0.5, 1.0]), min_size=14, max_size=14))
@settings(max_examples=300, deadline=None)
def test_edges_keep_the_best_choice_per_pair(spec, draws) -> None:  # type: ignore[no-untyped-def]
    """Few locations and three probabilities: many parallel choices and ties."""
    hlm = build_hlm(spec)
    p = np.array(draws[:len(hlm.subsystems)])
    best: dict[tuple[int, int], int] = {}
    for s, c in zip(hlm.choice_state.tolist(), hlm.choice_subsystem.tolist(), strict=True):
        t = hlm.succ[c]
        if p[c] > 0 and t != hlm.fail and ((s, t) not in best or p[c] > p[best[s, t]]):
            best[s, t] = c  # strictly better only: the first in file order wins a tie
    pairs = sorted(best)
    src, dst, sub = _edges(hlm, p)
    assert list(zip(src.tolist(), dst.tolist(), strict=True)) == pairs
    assert sub.tolist() == [best[k] for k in pairs]


@given(random_specs(), st.data())
@settings(max_examples=100, deadline=None)
def test_monotone_in_every_p(spec, data) -> None:  # type: ignore[no-untyped-def]
    hlm = build_hlm(spec)
    p = np.array(hlm.estimates())
    base = max_reach_graph(hlm, p).values
    c = data.draw(st.integers(0, len(p) - 1))
    q = p.copy()
    q[c] = data.draw(st.floats(float(p[c]), 1.0))
    assert np.all(max_reach_graph(hlm, q).values >= base - 1e-15)


@requires_storm
@given(random_specs())
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_graph_equals_storm_random(spec) -> None:  # type: ignore[no-untyped-def]
    from verification.storm import check_hlm

    hlm = build_hlm(spec)
    p = hlm.estimates()
    ours = max_reach_graph(hlm, p)
    storm = check_hlm(hlm, p)
    for s, v in storm.values.items():
        assert abs(v - ours.values[s]) <= TOL, (s, v, ours.values[s])
    # Storm's scheduler, read through choice labels, is optimal too.
    for s, name in storm.policy.items():
        if name is not None and ours.values[s] > 0:
            c = hlm.index[name]
            assert p[c] * ours.values[hlm.succ[c]] == pytest.approx(ours.values[s], abs=TOL)


@requires_storm
@pytest.mark.parametrize("name", ["labyrinth", "labyrinth_lava", "two_rooms_cycle", "shared_entry"])
@pytest.mark.parametrize("exact", [False, True])
def test_bundled_models_agree_with_storm(name: str, exact: bool) -> None:
    from verification.storm import check_hlm

    hlm = load_hlm(str(MODELS / f"{name}.yaml"))
    p = hlm.estimates()
    ours = max_reach_graph(hlm, p)
    _check_agreement(hlm, p)
    storm = check_hlm(hlm, p, exact=exact)
    assert math.isclose(storm.value, ours.value, abs_tol=TOL)
    assert all(abs(v - ours.values[s]) <= TOL for s, v in storm.values.items())
    route = hlm.route([None if storm.policy.get(s) is None else hlm.index[storm.policy[s]]  # type: ignore[index]
                       for s in range(hlm.n_states)])
    assert tuple(hlm.subsystems[c] for c in route) == ours.route


def test_unknown_methods_are_rejected_with_the_choices() -> None:
    hlm = load_hlm(str(MODELS / "labyrinth.yaml"))
    with pytest.raises(ParameterError, match=re.escape(
            "unknown method 'vi'; expected one of graph, graph-python, value-iteration")):
        max_reach_probability(hlm, method="vi")  # type: ignore[arg-type]
