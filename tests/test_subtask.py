"""SubtaskEnv: reward, termination and truncation on hand-built action sequences, uniform and
reproducible entry states, validation errors, Gymnasium's env checker, and the success rate of
a fixed policy against the exported MDP's exact value (within 4 standard errors)."""

from __future__ import annotations

import math
import re
import warnings
from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("minigrid", reason="needs minigrid: pip install 'hlm-toolkit[learning]'")

import gymnasium as gym
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

from hlm.errors import ParameterError
from learning.envs import LABYRINTH_FAST_ID
from learning.envs.labyrinth import (
    FORWARD,
    SUBSYSTEMS,
    TURN_LEFT,
    TURN_RIGHT,
    FastLabyrinthEnv,
    LabyrinthEnv,
    labyrinth_mdp,
    shortest_path_policy,
)
from learning.estimation.subtask import SubtaskEnv
from verification.whitebox import exact_subsystem_value

ENVS = (LabyrinthEnv, FastLabyrinthEnv)
GO = (0.0, False, False, False, False)  # (reward, terminated, truncated, is_success, failure)


def run(env: SubtaskEnv, actions: list[int]) -> list[tuple[float, bool, bool, bool, bool]]:
    """(reward, terminated, truncated, is_success, failure) of each step."""
    out = []
    for a in actions:
        _, reward, terminated, truncated, info = env.step(a)
        out.append((float(reward), terminated, truncated, info["is_success"], info["failure"]))
    return out


@pytest.mark.parametrize("cls", ENVS)
def test_reward_once_at_the_exit_then_terminated(cls: type) -> None:
    env = SubtaskEnv(cls(slip_prob=0.0), [(1, 1, 0)], [(3, 1, 0)], horizon=5, seed=0)
    _, info = env.reset()
    assert info["entry_state"] == (1, 1, 0)
    assert run(env, [FORWARD, FORWARD]) == [GO, (1.0, True, False, True, False)]
    with pytest.raises(ResetNeeded):
        env.step(FORWARD)


@pytest.mark.parametrize("cls", ENVS)
def test_lava_terminates_without_reward(cls: type) -> None:
    env = SubtaskEnv(cls(slip_prob=0.0), [(2, 6, 1)], [(5, 10, 1)], horizon=100, seed=0)
    env.reset()
    assert run(env, [FORWARD]) == [(0.0, True, False, False, True)]


@pytest.mark.parametrize("cls", ENVS)
def test_truncated_at_the_horizon_and_only_there(cls: type) -> None:
    env = SubtaskEnv(cls(slip_prob=0.0), [(1, 1, 0)], [(3, 1, 0)], horizon=3, seed=0)
    env.reset()
    assert run(env, [TURN_LEFT, TURN_LEFT, TURN_LEFT]) == [GO, GO, (0.0, False, True, False, False)]
    assert env.steps == 3
    # Reaching the exit on the last step is a success, not a truncation.
    env = SubtaskEnv(cls(slip_prob=0.0), [(1, 1, 0)], [(3, 1, 0)], horizon=2, seed=0)
    env.reset()
    assert run(env, [FORWARD, FORWARD])[-1] == (1.0, True, False, True, False)


@pytest.mark.parametrize("cls", ENVS)
def test_the_base_envs_goal_and_time_limit_do_not_apply(cls: type) -> None:
    """Passing the goal cell (which ends the base env's episode) is no exit here, and the base
    env's 2-step limit does not truncate a 10-step subtask."""
    env = SubtaskEnv(cls(slip_prob=0.0, max_steps=2), [(2, 18, 2)], [(1, 17, 3)], horizon=10, seed=0)
    env.reset()
    assert run(env, [FORWARD, TURN_RIGHT, FORWARD]) == [GO, GO, (1.0, True, False, True, False)]


def test_entry_states_uniform_and_reproducible() -> None:
    entries = [(1, 1, 0), (2, 2, 1), (3, 3, 2), (4, 4, 3), (2, 3, 0)]
    n = 5000

    def draws(env: SubtaskEnv, k: int, seed: int | None = None) -> list[Any]:
        first = env.reset(seed=seed)[1]["entry_state"]
        return [first] + [env.reset()[1]["entry_state"] for _ in range(k - 1)]

    env = SubtaskEnv(FastLabyrinthEnv(), entries, [(5, 2, 1)], horizon=10, seed=42)
    sample = draws(env, n)
    counts = np.array([sample.count(s) for s in entries])
    p = 1 / len(entries)
    assert np.all(np.abs(counts / n - p) <= 4 * math.sqrt(p * (1 - p) / n)), counts
    assert draws(SubtaskEnv(FastLabyrinthEnv(), entries, [(5, 2, 1)], 10, seed=42), 50) == sample[:50]
    assert draws(env, 50, seed=42) == sample[:50]  # reset(seed=...) reseeds
    assert draws(SubtaskEnv(FastLabyrinthEnv(), entries, [(5, 2, 1)], 10, seed=43), 50) != sample[:50]


def test_seed_reproduces_the_slips() -> None:
    def trace(seed: int) -> list[Any]:
        env = SubtaskEnv(FastLabyrinthEnv(), [(1, 1, 0)], [(5, 2, 1)], horizon=100, seed=seed)
        env.reset()
        return [env.step(FORWARD)[4]["state"] for _ in range(60)]

    assert trace(1) == trace(1) != trace(2)


def test_validation_reports_every_problem() -> None:
    with pytest.raises(ParameterError) as err:
        SubtaskEnv(FastLabyrinthEnv(), [(1, 1, 0), (0, 0, 0), (2, 7, 1)], [(1, 1, 0), (99, 1, 0)], horizon=0)
    message = str(err.value)
    for part in ("horizon must be a positive integer, found 0",
                 "entry state (0, 0, 0) is not a state of the environment",
                 "entry state (2, 7, 1) is a failure state",
                 "exit state (99, 1, 0) is not a state of the environment",
                 "entry states that are exit states: (1, 1, 0)"):
        assert part in message, part
    with pytest.raises(ParameterError, match=re.escape("no entry states")):
        SubtaskEnv(FastLabyrinthEnv(), [], [(1, 1, 0)], horizon=5)


class _NoStates(gym.Env[np.ndarray, int]):
    observation_space = gym.spaces.Box(0.0, 1.0, (1,))
    action_space = gym.spaces.Discrete(2)


def test_env_without_states_is_rejected() -> None:
    with pytest.raises(ParameterError, match=re.escape("_NoStates has not all of them")):
        SubtaskEnv(_NoStates(), [0], [1], horizon=5)


def test_list_states_from_model_files_are_accepted() -> None:
    env = SubtaskEnv(FastLabyrinthEnv(), [[1, 1, 0]], [[5, 2, 1]], horizon=5, seed=0)
    assert env.entry_states == ((1, 1, 0),) and env.reset()[1]["entry_state"] == (1, 1, 0)


@pytest.mark.parametrize("observation", ["raw", "onehot"])
@pytest.mark.parametrize("cls", ENVS)
def test_env_checker_passes(cls: type, observation: str) -> None:
    c4 = SUBSYSTEMS["c4"]
    env = SubtaskEnv(cls(observation=observation), [*c4.entry_states, (1, 6, 1)], c4.exit_states,
                     c4.horizon, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*not having a spec.*")
        check_env(env)


def test_over_a_registered_env_and_from_subsystem() -> None:
    base = gym.make(LABYRINTH_FAST_ID, observation="onehot")
    env = SubtaskEnv.from_subsystem(base, SUBSYSTEMS["c9"], seed=0)
    obs, info = env.reset()
    assert info["entry_state"] == (3, 15, 1) and obs.shape == (44,)
    assert env.horizon == 100 and set(env.exit_states) == {(1, 18, d) for d in range(4)}


@pytest.mark.parametrize("cls", ENVS)
def test_success_rate_matches_the_exact_value(cls: type) -> None:
    """c5 (through the lower lava room) from two entry states under the shortest-path policy,
    horizon 12 (the shortest path from (5, 10, 1) is 9 steps); 2,000 episodes; the exact value
    averaged over the entry states, as uniform entry draws average it."""
    c5 = SUBSYSTEMS["c5"]
    entries = [*c5.entry_states, (1, 11, 0)]
    policy = shortest_path_policy(c5.exit_states)
    horizon = 12
    exact = exact_subsystem_value(labyrinth_mdp(), policy, entries, c5.exit_states, horizon)
    mean = float(np.mean([v for _, v in exact.entry_values]))
    assert 0.1 < mean < 0.99
    env = SubtaskEnv(cls(), entries, c5.exit_states, horizon, seed=5)
    n = 2000
    successes = 0
    for _ in range(n):
        env.reset()
        done = False
        while not done:
            _, reward, terminated, truncated, _ = env.step(policy[env.unwrapped.get_state()])
            done = terminated or truncated
        successes += int(reward)
    assert abs(successes / n - mean) <= 4 * math.sqrt(mean * (1 - mean) / n)
