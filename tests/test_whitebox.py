"""Exact white-box values: closed forms, agreement with Storm to 1e-12, and agreement with
10^5 simulated rollouts within 4 standard errors."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy import stats

from hlm.errors import ParameterError
from tests.conftest import requires_storm
from verification.whitebox import (
    ExplicitMDP,
    check_reach_within_storm,
    exact_subsystem_value,
    explicit_mdp,
    reach_within,
    simulate_rollouts,
)

MOVES = {"N": (0, -1), "S": (0, 1), "E": (1, 0), "W": (-1, 0)}
SIDEWAYS = {"N": ("E", "W"), "S": ("E", "W"), "E": ("N", "S"), "W": ("N", "S")}


def slippery_grid(width: int, height: int, lava: set[tuple[int, int]], slip: float) -> ExplicitMDP:
    """A gridworld: the intended move with probability 1 - slip, each sideways move slip / 2;
    moves into the wall stay put; lava cells absorb (failure)."""

    def step(x: int, y: int, a: str) -> tuple[int, int]:
        dx, dy = MOVES[a]
        nx, ny = x + dx, y + dy
        return (nx, ny) if 0 <= nx < width and 0 <= ny < height else (x, y)

    transitions: dict[tuple[int, int], dict[str, dict[tuple[int, int], float]]] = {}
    for x in range(width):
        for y in range(height):
            if (x, y) in lava:
                continue
            acts: dict[str, dict[tuple[int, int], float]] = {}
            for a in MOVES:
                dist: dict[tuple[int, int], float] = {}
                for b, p in ((a, 1 - slip), (SIDEWAYS[a][0], slip / 2), (SIDEWAYS[a][1], slip / 2)):
                    t = step(x, y, b)
                    dist[t] = dist.get(t, 0.0) + p
                acts[a] = dist
            transitions[(x, y)] = acts
    return explicit_mdp(transitions, failure=sorted(lava))  # type: ignore[arg-type]


LAVA = {(2, 1), (2, 2), (4, 3), (1, 4)}
EXIT = [(5, 5)]


def greedy(width: int, height: int) -> dict[tuple[int, int], str]:
    """East along the top row, then south: skirts the lava only sometimes."""
    return {(x, y): ("E" if x < width - 1 and y in (0, 5) else "S") for x in range(width)
            for y in range(height)}


def mixed(width: int, height: int) -> dict[tuple[int, int], dict[str, float]]:
    """A stochastic policy: mostly south or east, now and then a random move."""
    return {(x, y): {"S": 0.45, "E": 0.45, "N": 0.05, "W": 0.05} for x in range(width)
            for y in range(height)}


def test_chain_closed_form() -> None:
    """Move right with probability q, else stay: P(reach d within T from i) = P(Bin(T, q) >= d - i)."""
    d, q, horizon = 6, 0.3, 25
    mdp = explicit_mdp({i: {"go": {i + 1: q, i: 1 - q}} for i in range(d)})
    values = reach_within(mdp, {i: "go" for i in range(d)}, [d], horizon)
    expected = [stats.binom.sf(d - i - 1, horizon, q) for i in range(d)] + [1.0]
    np.testing.assert_allclose(values, expected, rtol=0, atol=1e-14)


def test_gamblers_ruin_long_horizon() -> None:
    """Up with p, down with 1 - p, ruin at 0 (failure), win at N. As T grows, v_T(i) increases
    to (1 - r^i) / (1 - r^N) with r = (1 - p) / p."""
    p, n_top = 0.55, 10
    mdp = explicit_mdp({i: {"bet": {i + 1: p, i - 1: 1 - p}} for i in range(1, n_top)}, failure=[0])
    policy = {i: "bet" for i in range(1, n_top)}
    r = (1 - p) / p
    ruin = np.array([(1 - r**i) / (1 - r**n_top) for i in range(1, n_top)])
    short = reach_within(mdp, policy, [n_top], 50)
    long = reach_within(mdp, policy, [n_top], 5000)
    idx = mdp.indices(range(1, n_top), "states")
    assert np.all(short[idx] <= ruin + 1e-15) and np.all(short[idx] < long[idx])
    np.testing.assert_allclose(long[idx], ruin, rtol=0, atol=1e-12)
    assert long[mdp.index[0]] == 0.0


def test_subsystem_value_is_the_minimum_over_entry_states() -> None:
    mdp = slippery_grid(6, 6, LAVA, slip=0.2)
    value = exact_subsystem_value(mdp, greedy(6, 6), [(0, 0), (0, 3), (3, 0)], EXIT, horizon=30)
    per = dict(value.entry_values)
    assert value.value == min(per.values()) == per[value.worst_state]
    assert 0.0 < value.value < 1.0 and len(per) == 3


@requires_storm
@pytest.mark.parametrize("policy", [greedy, mixed])
@pytest.mark.parametrize("horizon", [1, 12, 40])
def test_agrees_with_storm(policy: object, horizon: int) -> None:
    mdp = slippery_grid(6, 6, LAVA, slip=0.2)
    pol = policy(6, 6)  # type: ignore[operator]
    ours = reach_within(mdp, pol, EXIT, horizon)
    storm = check_reach_within_storm(mdp, pol, EXIT, horizon)
    assert np.max(np.abs(ours - storm)) <= 1e-12


@pytest.mark.parametrize("policy", [greedy, mixed])
def test_agrees_with_simulated_rollouts(policy: object) -> None:
    mdp = slippery_grid(6, 6, LAVA, slip=0.2)
    pol = policy(6, 6)  # type: ignore[operator]
    rng = np.random.default_rng(2024)
    n = 100_000
    values = reach_within(mdp, pol, EXIT, 30)
    for start in [(0, 0), (3, 3)]:
        counts = simulate_rollouts(mdp, pol, start, EXIT, 30, n, rng)
        p = float(values[mdp.index[start]])
        se = math.sqrt(p * (1 - p) / n)
        assert counts.trials == n and counts.state == start
        assert abs(counts.success_rate - p) <= 4 * se


def test_mdp_errors_are_collected() -> None:
    message = ("invalid MDP:\n  state 'a', action 'x': probabilities sum to 0.9, expected 1\n"
               "  failure state 'lava' has actions; failure states absorb")
    with pytest.raises(ParameterError, match=re.escape(message)):
        explicit_mdp({"a": {"x": {"b": 0.9}}, "lava": {"y": {"lava": 1.0}}}, failure=["lava"])
    with pytest.raises(ParameterError, match=re.escape("probabilities must be finite and >= 0")):
        explicit_mdp({"a": {"x": {"b": 1.5, "c": -0.5}}})


def test_policy_errors_are_collected() -> None:
    mdp = explicit_mdp({"a": {"x": {"b": 1.0}, "y": {"a": 1.0}}, "b": {"x": {"c": 1.0}}, "c": {}})
    message = ("invalid policy:\n  the policy names unknown state 'z'\n  state 'a': unknown action 'q' "
               "(actions: ['x', 'y'])\n  no action for state 'b'")
    with pytest.raises(ParameterError, match=re.escape(message)):
        reach_within(mdp, {"z": "x", "a": "q"}, ["c"], 3)
    with pytest.raises(ParameterError, match=re.escape("state 'a': action probabilities sum to 0.5")):
        reach_within(mdp, {"a": {"x": 0.25, "y": 0.25}, "b": "x"}, ["c"], 3)
    with pytest.raises(ParameterError, match=re.escape("exit set: unknown state(s) 'd'")):
        reach_within(mdp, {"a": "x", "b": "x"}, ["d"], 3)
    # The exit state itself needs no action; c is absorbing (no actions).
    assert reach_within(mdp, {"a": "x"}, ["b"], 1)[mdp.index["a"]] == 1.0
