"""learning.estimation.estimate: rollout counts per entry state and exact values, against closed forms (one
slip-or-not step; no slips; a horizon below the shortest path), against each other (within 4
standard errors, deterministic and sampled stochastic policies, on the table and through
SubtaskEnv on both labyrinth implementations), their use by verification.certify, validation
errors and speed."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("minigrid", reason="needs minigrid: pip install 'hlm-toolkit[learning]'")

from hypothesis import given, settings
from hypothesis import strategies as st

from hlm import load_hlm
from hlm.errors import ParameterError
from hlm.model import RolloutCounts
from learning.core.tasks import SubsystemTask
from learning.envs.labyrinth import (
    FORWARD,
    LAYOUT,
    N_ACTIONS,
    SLIP_PROB,
    SUBSYSTEMS,
    FastLabyrinthEnv,
    LabyrinthEnv,
    labyrinth_mdp,
    shortest_path_lengths,
    shortest_path_policy,
    state_index,
)
from learning.estimation.estimate import (
    StatePolicy,
    TabularPolicy,
    exact_values,
    rollout_counts,
)
from verification.certify import certify
from verification.reachability import max_reach_probability
from verification.subsystem_bounds import subsystem_bound

P_CHOSEN = 1 - SLIP_PROB + SLIP_PROB / N_ACTIONS
"""Probability that the chosen action is the executed one."""

LABYRINTH_MDP = labyrinth_mdp()
"""The labyrinth's MDP, built once for the module."""


def shortest(name: str) -> TabularPolicy:
    return TabularPolicy.from_actions(shortest_path_policy(SUBSYSTEMS[name].exit_states), N_ACTIONS)


def noisy_shortest(name: str, keep: float = 0.7) -> TabularPolicy:
    """The shortest-path action with probability ``keep``, each other action with the rest halved."""
    det = shortest(name)
    probs = np.where(det.probs == 1.0, keep, (1 - keep) / 2)
    return TabularPolicy(det.states, probs)


def within_4se(counts: RolloutCounts, p: float) -> bool:
    se = math.sqrt(max(p * (1 - p), 1e-4) / counts.trials)
    return abs(counts.success_rate - p) <= 4 * se


def test_tabular_policies_are_state_policies() -> None:
    policy = shortest("c0")
    assert isinstance(policy, StatePolicy)
    assert policy.n_actions == 3
    assert policy.actions([(1, 1, 0)]).tolist() == [shortest_path_policy([(3, 5, 0)])[(1, 1, 0)]]
    assert policy.action((1, 1, 0)) == shortest_path_policy([(3, 5, 0)])[(1, 1, 0)]
    noisy = noisy_shortest("c0")
    assert np.array_equal(noisy.actions(noisy.states), policy.actions(policy.states))
    assert np.allclose(noisy.action_probs([(1, 1, 0)]).sum(axis=1), 1.0)
    frozen = TabularPolicy.of(noisy, noisy.states[:10])
    assert np.array_equal(frozen.probs, noisy.probs[:10])


def test_one_step_success_is_the_probability_of_not_slipping_away() -> None:
    """From (1, 1, 0) forward reaches (2, 1, 0): P = 1 - slip + slip / 3 within one step."""
    one_step = SubsystemTask("one", ((1, 1, 0),), ((2, 1, 0),), horizon=1)
    policy = TabularPolicy.from_actions({(1, 1, 0): FORWARD, (2, 1, 0): FORWARD}, N_ACTIONS)
    mdp_states = [x for x, a in zip(labyrinth_mdp().states, labyrinth_mdp().actions, strict=True) if a]
    full = TabularPolicy.from_actions({x: FORWARD for x in mdp_states}, N_ACTIONS)
    assert exact_values(full, one_step, LABYRINTH_MDP).value == pytest.approx(P_CHOSEN, abs=1e-12)
    (counts,) = rollout_counts(full, one_step, 20_000, seed=3, layout=LAYOUT)
    assert counts.state == (1, 1, 0) and counts.trials == 20_000
    assert within_4se(counts, P_CHOSEN)
    # Through SubtaskEnv the policy is asked only about visited states.
    (counts,) = rollout_counts(policy, one_step, 2_000, seed=3, env_factory=FastLabyrinthEnv)
    assert within_4se(counts, P_CHOSEN)


@pytest.mark.parametrize("name", ["c0", "c4", "c9"])
def test_without_slips_success_iff_the_horizon_covers_the_shortest_path(name: str) -> None:
    sub = SUBSYSTEMS[name]
    (entry,) = sub.entry_states
    length = int(shortest_path_lengths(sub.exit_states)[state_index(entry)])
    policy = shortest(name)
    mdp = labyrinth_mdp(slip_prob=0.0)
    for horizon, expected in ((length, 1.0), (length - 1, 0.0)):
        assert exact_values(policy, sub, mdp, horizon=horizon).value == expected
        (counts,) = rollout_counts(policy, sub, 50, seed=0, horizon=horizon, slip_prob=0.0, layout=LAYOUT)
        assert counts.successes == 50 * expected
    # With slips a path one step longer than the horizon still fails for sure.
    assert exact_values(policy, sub, LABYRINTH_MDP, horizon=length - 1).value == 0.0
    assert rollout_counts(policy, sub, 200, seed=0, horizon=length - 1, layout=LAYOUT)[0].successes == 0


@pytest.mark.parametrize("name", ["c0", "c4", "c5", "c9", "c11"])
def test_rollouts_match_the_exact_value_deterministic(name: str) -> None:
    policy = shortest(name)
    value = exact_values(policy, SUBSYSTEMS[name], LABYRINTH_MDP).value
    (counts,) = rollout_counts(policy, SUBSYSTEMS[name], 4_000, seed=1, layout=LAYOUT)
    assert within_4se(counts, value), (counts, value)


@pytest.mark.parametrize("name", ["c0", "c4", "c5"])
def test_sampled_rollouts_match_the_stochastic_value_not_the_deterministic_one(name: str) -> None:
    sub = SUBSYSTEMS[name]
    policy = noisy_shortest(name)
    stochastic = exact_values(policy, sub, LABYRINTH_MDP, deterministic=False).value
    deterministic = exact_values(policy, sub, LABYRINTH_MDP).value
    assert deterministic == exact_values(shortest(name), sub, LABYRINTH_MDP).value
    assert stochastic < deterministic - 0.05
    (sampled,) = rollout_counts(policy, sub, 4_000, seed=2, deterministic=False, layout=LAYOUT)
    (modes,) = rollout_counts(policy, sub, 4_000, seed=2, layout=LAYOUT)
    assert within_4se(sampled, stochastic), (sampled, stochastic)
    assert within_4se(modes, deterministic), (modes, deterministic)
    assert not within_4se(sampled, deterministic)


def test_uniform_random_policy() -> None:
    """A short synthetic subsystem the uniform policy solves about half the time."""
    sub = SubsystemTask("near", ((1, 1, 0),), ((3, 1, 0),), horizon=12)
    mdp = labyrinth_mdp()
    policy = TabularPolicy.uniform([x for x, a in zip(mdp.states, mdp.actions, strict=True) if a], N_ACTIONS)
    value = exact_values(policy, sub, mdp, deterministic=False).value
    assert 0.2 < value < 0.8
    (counts,) = rollout_counts(policy, sub, 4_000, seed=5, deterministic=False, layout=LAYOUT)
    assert within_4se(counts, value), (counts, value)


@pytest.mark.parametrize("env_cls", [FastLabyrinthEnv, LabyrinthEnv])
@pytest.mark.parametrize("deterministic", [True, False])
def test_rollouts_through_subtask_env_match_the_exact_value(env_cls: type, deterministic: bool) -> None:
    sub = SUBSYSTEMS["c9"]
    policy = noisy_shortest("c9", keep=0.8)
    value = exact_values(policy, sub, LABYRINTH_MDP, deterministic=deterministic).value
    (counts,) = rollout_counts(policy, sub, 800, seed=4, deterministic=deterministic, env_factory=env_cls,
                               batch=200)
    assert counts.trials == 800
    assert within_4se(counts, value), (counts, value)


def test_counts_are_per_entry_state_in_order_and_feed_certify() -> None:
    entries = ((1, 1, 0), (1, 1, 1), (2, 3, 2), (4, 1, 3))
    sub = SubsystemTask("room", entries, ((3, 5, 0),), horizon=100)
    policy = noisy_shortest("c0", keep=0.9)
    counts = rollout_counts(policy, sub, 300, seed=7, deterministic=False, layout=LAYOUT)
    assert [c.state for c in counts] == list(entries)
    assert all(isinstance(c, RolloutCounts) and c.trials == 300 and 0 <= c.successes <= 300 for c in counts)
    exact = exact_values(policy, sub, LABYRINTH_MDP, deterministic=False)
    assert [x for x, _ in exact.entry_values] == list(entries)
    assert exact.value == min(v for _, v in exact.entry_values)
    for c, (_, v) in zip(counts, exact.entry_values, strict=True):
        assert within_4se(c, v), (c, v)
    bound = subsystem_bound("room", counts, 0.05, entry_states=entries, start_states=entries)
    assert bound.scope == "per-state"
    assert 0 < bound.lower <= min(c.success_rate for c in counts)
    # The i-th state's draws do not depend on the states after it; the seed reproduces them.
    assert rollout_counts(policy, SubsystemTask("one", entries[:1], ((3, 5, 0),), 100), 300, seed=7,
                          deterministic=False, layout=LAYOUT) == counts[:1]
    assert rollout_counts(policy, sub, 300, seed=7, deterministic=False, layout=LAYOUT) == counts
    assert rollout_counts(policy, sub, 300, seed=8, deterministic=False, layout=LAYOUT) != counts


def test_counts_of_every_labyrinth_subsystem_certify_the_task(models_dir: Path) -> None:
    """Shortest-path policies: the certified bound lies below the exact task value and near it."""
    hlm = load_hlm(str(models_dir / "labyrinth.yaml"))
    counts = {name: rollout_counts(shortest(name), sub, 2_000, seed=i, layout=LAYOUT)
              for i, (name, sub) in enumerate(SUBSYSTEMS.items())}
    exact = {name: exact_values(shortest(name), sub, LABYRINTH_MDP).value for name, sub in SUBSYSTEMS.items()}
    cert = certify(hlm, counts, confidence=0.95)
    route_value = math.prod(exact[name] for name in cert.route)
    assert 0.9 < cert.value < route_value
    assert certify(hlm, counts, confidence=0.95, exact=exact).value == pytest.approx(
        max_reach_probability(hlm, hlm.params(exact)).value)


def test_zero_rollouts() -> None:
    (counts,) = rollout_counts(shortest("c0"), SUBSYSTEMS["c0"], 0, seed=0, layout=LAYOUT)
    assert counts == RolloutCounts(0, 0, (1, 1, 0))


def test_validation_errors() -> None:
    policy = shortest("c0")
    with pytest.raises(ParameterError, match=re.escape("entry state: (3, 7, 0) is in lava")):
        rollout_counts(policy, SubsystemTask("x", ((3, 7, 0),), ((3, 5, 0),), 10), 10, seed=0, layout=LAYOUT)
    with pytest.raises(ParameterError, match=re.escape("exit state: (0, 0, 0) is in a wall")):
        rollout_counts(policy, SubsystemTask("x", ((1, 1, 0),), ((0, 0, 0),), 10), 10, seed=0, layout=LAYOUT)
    with pytest.raises(ParameterError) as info:
        rollout_counts(policy, SubsystemTask("x", ((1, 1, 0),), ((1, 1, 0),), 0), 10, seed=0, layout=LAYOUT)
    assert "horizon must be a positive integer, found 0" in str(info.value)
    assert "entry states that are exit states: (1, 1, 0)" in str(info.value)
    with pytest.raises(ParameterError, match=re.escape("n_rollouts must be an integer >= 0, found -1")):
        rollout_counts(policy, SUBSYSTEMS["c0"], -1, seed=0, layout=LAYOUT)
    with pytest.raises(ParameterError, match=re.escape("seed must be an integer >= 0, found 1.5")):
        rollout_counts(policy, SUBSYSTEMS["c0"], 1, seed=1.5, layout=LAYOUT)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="slip_prob applies only"):
        rollout_counts(policy, SUBSYSTEMS["c0"], 1, seed=0, env_factory=FastLabyrinthEnv, slip_prob=0.0)
    partial = TabularPolicy.from_actions({(1, 1, 0): 0}, 3)  # the table path asks about every state
    with pytest.raises(ParameterError, match=re.escape("no entry for state (1, 1, ")):
        rollout_counts(partial, SUBSYSTEMS["c0"], 1, seed=0, layout=LAYOUT)
    with pytest.raises(ParameterError, match=re.escape("no entry for state (1, 1, ")):
        exact_values(partial, SUBSYSTEMS["c0"], LABYRINTH_MDP)
    with pytest.raises(ParameterError, match="the gridworld has 3 actions; the policy has 2"):
        rollout_counts(TabularPolicy.uniform([(1, 1, 0)], 2), SUBSYSTEMS["c0"], 1, seed=0, layout=LAYOUT)


def test_tabular_policy_validation() -> None:
    with pytest.raises(ParameterError, match="each row of probs must sum to 1"):
        TabularPolicy(((1, 1, 0),), np.array([[0.5, 0.4, 0.0]]))
    with pytest.raises(ParameterError, match="modes must choose actions of maximal probability"):
        TabularPolicy(((1, 1, 0),), np.array([[0.5, 0.3, 0.2]]), modes=np.array([1]))
    with pytest.raises(ParameterError, match=re.escape("probs must have shape (2, n_actions)")):
        TabularPolicy(((1, 1, 0), (1, 1, 1)), np.array([[1.0, 0.0]]))
    with pytest.raises(ParameterError, match=re.escape("actions must be in 0 .. 2")):
        TabularPolicy.from_actions({(1, 1, 0): 3}, 3)


@settings(max_examples=15, deadline=None)
@given(keep=st.floats(0.34, 1.0), horizon=st.integers(1, 40))
def test_exact_values_are_probabilities_monotone_in_the_horizon(keep: float, horizon: int) -> None:
    policy = noisy_shortest("c4", keep)
    sub = SUBSYSTEMS["c4"]
    v = exact_values(policy, sub, LABYRINTH_MDP, deterministic=False, horizon=horizon).value
    w = exact_values(policy, sub, LABYRINTH_MDP, deterministic=False, horizon=horizon + 5).value
    assert 0.0 <= v <= w <= 1.0


def test_speed_of_300_rollouts_and_of_an_exact_value() -> None:
    """Measured about 5 ms and 5-15 ms here; the bounds leave room for a loaded machine."""
    policy = noisy_shortest("c4", keep=0.9)
    sub = SUBSYSTEMS["c4"]
    exact_values(policy, sub, LABYRINTH_MDP)  # builds and caches the labyrinth's MDP
    start = time.perf_counter()
    for seed in range(5):
        rollout_counts(policy, sub, 300, seed=seed, deterministic=False, layout=LAYOUT)
    rollouts = (time.perf_counter() - start) / 5
    start = time.perf_counter()
    for _ in range(5):
        exact_values(policy, sub, LABYRINTH_MDP, deterministic=False)
    exact = (time.perf_counter() - start) / 5
    assert rollouts < 0.1, rollouts
    assert exact < 0.2, exact
