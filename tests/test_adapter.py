"""The EnvAdapter layer on a toy Gymnasium chain solved by hand: batched rollouts of a subsystem
and of the composed system against closed forms, pooled counts from region entry sets, condition
membership and draws, and the subtask environment built on an adapter.

The chain: states 0..5; action 1 moves one step right with probability 1/2 (else the state
stays), action 0 stays; state 5 is a failure. Always pushing right, P(two steps within h) is
P(Binomial(h, 1/2) >= 2): 11/16 for h = 4.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")

import gymnasium as gym

from hlm.build import build_hlm
from hlm.io import parse_model
from hlm.model import Condition
from hlm.regions import Ball, Region
from learning.core.adapter import EnvCopies, GymAdapter, condition_contains, sample_condition
from learning.core.planning import ReachPlanner
from learning.core.tasks import subsystem_tasks
from learning.estimation.rollouts import estimate_counts, run_composed
from learning.estimation.subtask import SubtaskEnv


class Chain(gym.Env[np.int64, np.int64]):
    """States 0..5; action 1 moves right with probability 1/2; 5 is lava."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Discrete(6)
        self.action_space = gym.spaces.Discrete(2)
        self.s = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.int64, dict[str, Any]]:
        super().reset(seed=seed)
        return np.int64(self.s), {}

    def step(self, action: np.int64) -> tuple[np.int64, SupportsFloat, bool, bool, dict[str, Any]]:
        if int(action) == 1 and self.np_random.random() < 0.5:
            self.s = min(self.s + 1, 5)
        return np.int64(self.s), 0.0, self.s == 5, False, {}


def start(env: Any, state: Any, seed: int | None) -> int:
    env.reset(seed=seed)
    env.unwrapped.s = int(state)
    return int(state)


CHAIN = GymAdapter(name="chain", make=Chain, start=start, read_state=lambda env: int(env.unwrapped.s),
                   observe_states=lambda states: np.asarray(states, dtype=np.int64),
                   failure=lambda states: np.asarray(states) == 5)
MODEL = parse_model("""
version: 1
initial: 0
target: far
conditions: {start: [0], mid: [2], far: [4]}
subsystems:
  c0: {entry: start, exit: mid, horizon: 4}
  c1: {entry: mid, exit: far, horizon: 4}
""")


class Push:
    """Always action 1."""

    def actions(self, states: Any) -> np.ndarray:
        return np.ones(len(states), dtype=np.int64)

    def sample_actions(self, states: Any, rng: np.random.Generator) -> np.ndarray:
        return self.actions(states)


def within(k: int, n: int, p: float, sds: float = 4.0) -> bool:
    return abs(k / n - p) <= sds * math.sqrt(p * (1 - p) / n)


def test_subsystem_rollouts_match_the_binomial_closed_form() -> None:
    c0 = subsystem_tasks(MODEL)[0]
    (counts,) = estimate_counts(CHAIN, Push(), c0, 4000, seed=1, batch=64)
    assert counts.state == 0 and counts.trials == 4000
    assert within(counts.successes, 4000, 11 / 16)
    assert estimate_counts(CHAIN, Push(), c0, 4000, seed=1, batch=64) == (counts,)  # seeded


def test_composed_rollouts_are_the_product_of_the_legs() -> None:
    hlm = build_hlm(MODEL)
    tasks = subsystem_tasks(MODEL)
    meta = [0 if s.available == (0,) else 1 if s.available == (1,) else None for s in hlm.states]
    walk = ReachPlanner(hlm).walk(meta)
    done = run_composed(CHAIN, walk, tasks, MODEL.initial, {"c0": Push(), "c1": Push()}, 3000, seed=2,
                        batch=128, keep_paths=3)
    assert done.route == ("c0", "c1") and done.trials == 3000
    assert within(done.successes, 3000, (11 / 16) ** 2)
    assert len(done.paths) == 3 and all(p[0] == 0 for p in done.paths)
    assert set(done.outcomes) <= {"goal", "horizon"}
    for path, why in zip(done.paths, done.outcomes, strict=True):
        assert (path[-1] == 4) == (why == "goal")
    missing = run_composed(CHAIN, walk, tasks, MODEL.initial, {"c0": Push()}, 200, seed=2)
    assert missing.successes == 0  # c1 has no policy: every rollout stops at the middle


def test_conditions_listed_and_regions() -> None:
    listed = Condition("ends", (1, 3))
    assert condition_contains(listed, [0, 1, 3, 4]).tolist() == [False, True, True, False]
    draws = sample_condition(listed, 4000, np.random.default_rng(0))
    assert set(draws) == {1, 3} and within(sum(x == 1 for x in draws), 4000, 0.5)
    disc = Condition("disc", (), Region((Ball((0, 1), (0.0, 0.0), 1.0),), 2))
    points = np.asarray(sample_condition(disc, 4000, np.random.default_rng(1)))
    assert points.shape == (4000, 2) and condition_contains(disc, points).all()
    inner = float(np.mean(np.hypot(points[:, 0], points[:, 1]) <= 0.5))  # area ratio 1/4
    assert within(round(inner * 4000), 4000, 0.25)
    assert condition_contains(disc, np.array([[1.0, 0.0], [0.8, 0.8]])).tolist() == [True, False]


def test_region_entry_sets_give_one_pooled_count() -> None:
    model = parse_model("""
version: 1
state: [x]
initial: [0.0]
target: far
conditions:
  near: {region: [{box: x, low: 0.0, high: 1.0}]}
  far: {region: [{box: x, low: 2.0, high: 3.0}]}
subsystems:
  c0: {entry: near, exit: far, horizon: 3}
""")
    (task,) = subsystem_tasks(model)
    assert task.has_regions and task.entry_states == ()

    class Line(gym.Env[np.ndarray, np.ndarray]):
        """x moves by the action (clipped to [-1, 1]), deterministically."""

        def __init__(self) -> None:
            self.observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float64)
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)
            self.x = 0.0

        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
                  ) -> tuple[np.ndarray, dict[str, Any]]:
            super().reset(seed=seed)
            return np.array([self.x]), {}

        def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
            self.x += float(np.clip(np.asarray(action).reshape(-1)[0], -1, 1))
            return np.array([self.x]), 0.0, False, False, {}

    def put(env: Any, state: Any, seed: int | None) -> np.ndarray:
        env.reset(seed=seed)
        env.unwrapped.x = float(state[0])
        return np.array([env.unwrapped.x])

    line = GymAdapter(name="line", make=Line, start=put, read_state=lambda env: (float(env.unwrapped.x),),
                      observe_states=lambda states: np.asarray(states, dtype=np.float64).reshape(-1, 1))

    class Half:
        """Moves by 0.5 per step: from x in [0, 1] it reaches [2, 3] within 3 steps iff x >= 0.5."""

        def actions(self, states: Any) -> np.ndarray:
            return np.full((len(states), 1), 0.5)

        def sample_actions(self, states: Any, rng: np.random.Generator) -> np.ndarray:
            return self.actions(states)

    (counts,) = estimate_counts(line, Half(), task, 4000, seed=3)
    assert counts.state is None and counts.trials == 4000  # pooled: an average over the draws
    assert within(counts.successes, 4000, 0.5)


def test_the_subtask_environment_on_an_adapter() -> None:
    c0 = subsystem_tasks(MODEL)[0]
    env = SubtaskEnv.for_adapter(CHAIN, c0, seed=5)
    obs, info = env.reset()
    assert info["entry_state"] == 0 and obs == 0
    rewards, done, steps = [], False, 0
    while not done:
        _, r, terminated, truncated, info = env.step(np.int64(1))
        rewards.append(r)
        done = terminated or truncated
        steps += 1
    assert steps <= 4 and (rewards[-1] == 1.0) == info["is_success"] and sum(rewards) <= 1.0
    copies = EnvCopies(CHAIN, 3, seed=0)
    copies.reset([0, 1, 2])
    assert copies.step(np.array([0, 0, 0]), np.arange(3)) == [0, 1, 2]
