"""Avoid sets inside a subsystem (``avoid: CONDITION``): an episode fails on entering the set.

The reference map is a ring of floor around one wall cell::

    #####
    #...#      start (1, 1) facing east; exit: the cell (3, 1); avoid: the cell (2, 1)
    #.#.#
    #...#
    #####

The short route east (two forwards) crosses the avoid cell; the long route round the ring
takes nine steps: turn right, two forwards, turn left, two forwards, turn left, two forwards.
With slip probability s every chosen action is executed with probability q = 1 - 2s/3
(:func:`learning.envs.gridworld.executed_action_probs`), and a route of exactly the horizon's
length succeeds only if no action slips into another (each such slip costs a step or enters
the avoid cell): so the best value with the avoid set and horizon 9 is q^9, and without it at
horizon 2 it is q^2 (the short route), against 0 with it.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path
from typing import Any, SupportsFloat

import numpy as np
import pytest

from hlm.errors import ModelSchemaError, ModelValidationError, ParameterError
from hlm.io import dump_model, model_data, parse_model
from hlm.library import Figures, Library, LibrarySubsystem, dump_library, library_data, parse_library
from hlm.model import Condition
from learning.core.tasks import SubsystemTask, subsystem_tasks
from verification.whitebox import (
    exact_subsystem_value,
    optimal_subsystem_value,
    reach_within,
    simulate_rollouts,
)

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")

import gymnasium as gym

from learning.adapters.worlds import World, check_world
from learning.core.adapter import GymAdapter
from learning.envs.gridworld import (
    FORWARD,
    TURN_LEFT,
    TURN_RIGHT,
    GridLayout,
    GridWorldEnv,
    optimal_values,
)
from learning.estimation.estimate import TabularPolicy, exact_values, rollout_counts
from learning.estimation.evaluation import evaluate
from learning.estimation.rollouts import estimate_counts, run_subsystem
from learning.estimation.subtask import SubtaskEnv
from learning.icrl.library import _matches

RING = GridLayout.from_text("ring", "#####\n#...#\n#.#.#\n#...#\n#####", (1, 1, 0))
START = (1, 1, 0)
GATE = tuple((3, 1, d) for d in range(4))
MIDDLE = tuple((2, 1, d) for d in range(4))
SLIP = 0.1
Q = 1 - 2 * SLIP / 3

MODEL_TEXT = """\
version: 1
name: ring
initial: [1, 1, 0]
target: gate
conditions:
  start: [[1, 1, 0]]
  gate: [[3, 1, 0], [3, 1, 1], [3, 1, 2], [3, 1, 3]]
  middle: [[2, 1, 0], [2, 1, 1], [2, 1, 2], [2, 1, 3]]
subsystems:
  go:
    entry: start
    exit: gate
    horizon: 9
    avoid: middle
"""

LOOP = {(1, 1, 0): TURN_RIGHT, (1, 1, 1): FORWARD, (1, 2, 1): FORWARD, (1, 3, 1): TURN_LEFT,
        (1, 3, 0): FORWARD, (2, 3, 0): FORWARD, (3, 3, 0): TURN_LEFT, (3, 3, 3): FORWARD,
        (3, 2, 3): FORWARD}
"""The nine actions of the long route, by state."""


def policy(route: dict[tuple[int, int, int], int]) -> TabularPolicy:
    """``route``'s actions, and forward at every other live state of the ring."""
    return TabularPolicy.from_actions({x: route.get(x, FORWARD) for x in RING.live_states}, 3)


def task(horizon: int, avoid: bool = True) -> SubsystemTask:
    return SubsystemTask("go", (START,), GATE, horizon, avoid_states=MIDDLE if avoid else ())


def index(states: tuple[tuple[int, int, int], ...]) -> list[int]:
    return [RING.state_index(x) for x in states]


def grid_world(slip: float, rollout_env: bool = False) -> World:
    """The ring as a world; ``rollout_env``: its rollouts step environments of its slip (the table's
    rollouts take the default slip)."""
    return World(name="ring", layout=RING, slip_prob=slip, rollout_env=rollout_env,
                 env_maker=lambda obs: GridWorldEnv(RING, observation=obs, slip_prob=slip))


# -- the model file ---------------------------------------------------------------------------


def test_the_loader_reads_avoid_and_the_task_carries_it() -> None:
    model = parse_model(MODEL_TEXT)
    assert model.subsystem("go").avoid == "middle"
    (go,) = subsystem_tasks(model)
    assert go.avoid_states == MIDDLE and go.avoid_condition == model.conditions["middle"]
    assert not go.has_regions and not go.avoid_region


def test_dump_and_load_round_trip() -> None:
    model = parse_model(MODEL_TEXT)
    assert model_data(model)["subsystems"]["go"]["avoid"] == "middle"
    again = parse_model(dump_model(model))
    assert again == model and again.subsystem("go").avoid == "middle"
    plain = parse_model(MODEL_TEXT.replace("    avoid: middle\n", ""))
    assert "avoid" not in model_data(plain)["subsystems"]["go"]


def problems_of(text: str) -> str:
    with pytest.raises(ModelValidationError) as info:
        parse_model(text)
    return str(info.value)


def test_an_unknown_avoid_condition_is_located_with_a_suggestion() -> None:
    text = MODEL_TEXT.replace("avoid: middle", "avoid: midle")
    assert problems_of(text) == ("<string>:14: subsystems.go.avoid: unknown condition 'midle'; "
                                 "did you mean 'middle'?")


def test_an_avoid_that_is_no_name_is_refused() -> None:
    with pytest.raises(ModelSchemaError, match=re.escape(
            "<string>:14: subsystems.go.avoid: expected the name of the condition to avoid (text), found a "
            "list; define one condition that holds every state to avoid")):
        parse_model(MODEL_TEXT.replace("avoid: middle", "avoid: [middle, gate]"))
    with pytest.raises(ModelSchemaError, match=re.escape(
            "subsystems.go.avoid: expected the name of the condition to avoid (text), found the int 3")):
        parse_model(MODEL_TEXT.replace("avoid: middle", "avoid: 3"))


def test_an_avoid_set_that_meets_the_exit_set_is_an_error() -> None:
    text = MODEL_TEXT.replace("middle: [[2, 1, 0]", "middle: [[3, 1, 2], [2, 1, 0]")
    assert problems_of(text) == (
        "<string>:14: subsystems.go.avoid: the avoid set of 'go' ('middle') meets its exit set ('gate') "
        "(state [3, 1, 2] is in both): an episode would succeed and fail in the same state; the avoid "
        "set must be disjoint from the exit set")


def test_an_entry_state_in_the_avoid_set_is_an_error() -> None:
    text = MODEL_TEXT.replace("middle: [[2, 1, 0]", "middle: [[1, 1, 0], [2, 1, 0]")
    assert problems_of(text) == (
        "<string>:14: subsystems.go.avoid: the avoid set of 'go' ('middle') meets its entry set ('start') "
        "(state [1, 1, 0] is in both): an episode started there would fail before its first step; the "
        "avoid set must be disjoint from the entry set")


def test_region_avoid_sets_are_checked_exactly() -> None:
    text = """\
version: 1
state: [x]
initial: [0.5]
target: far
conditions:
  near: {region: [{box: x, low: 0.0, high: 1.0}]}
  far: {region: [{box: x, low: 2.0, high: 3.0}]}
  middle: {region: [{box: x, low: 1.0, high: 1.5}]}
subsystems:
  c0: {entry: near, exit: far, horizon: 3, avoid: middle}
"""
    # [0, 1] and [1, 1.5] share the point 1 (closed sets)
    assert problems_of(text) == (
        "<string>:10: subsystems.c0.avoid: the avoid set of 'c0' ('middle') meets its entry set ('near'): an "
        "episode started there would fail before its first step; the avoid set must be disjoint from the "
        "entry set")
    model = parse_model(text.replace("low: 1.0, high: 1.5", "low: 1.2, high: 1.4"))
    (c0,) = subsystem_tasks(model)
    assert c0.avoid_states == () and c0.avoid_region and c0.has_regions


# -- optimal and exact values ---------------------------------------------------------------


@pytest.mark.parametrize(("slip", "horizon", "avoid", "expected"), [
    (0.0, 2, False, 1.0), (0.0, 2, True, 0.0), (0.0, 8, True, 0.0), (0.0, 9, True, 1.0),
    (SLIP, 2, False, Q ** 2), (SLIP, 2, True, 0.0), (SLIP, 8, True, 0.0), (SLIP, 9, True, Q ** 9)])
def test_the_optimum_treats_the_avoid_set_as_failure(slip: float, horizon: int, avoid: bool,
                                                     expected: float) -> None:
    table_value = optimal_values(RING.table, index(GATE), horizon, slip, index(MIDDLE) if avoid else ())
    assert table_value[RING.state_index(START)] == pytest.approx(expected, abs=1e-12)
    mdp_value = optimal_subsystem_value(RING.mdp(slip), [START], GATE, horizon, MIDDLE if avoid else ())
    assert mdp_value.value == pytest.approx(expected, abs=1e-12)


def test_without_the_avoid_set_the_short_route_does_better() -> None:
    with_avoid = optimal_subsystem_value(RING.mdp(SLIP), [START], GATE, 9, MIDDLE).value
    without = optimal_subsystem_value(RING.mdp(SLIP), [START], GATE, 9).value
    assert with_avoid == pytest.approx(Q ** 9) and without > Q ** 2 > with_avoid


@pytest.mark.parametrize("deterministic", [True, False])
def test_the_exact_value_of_a_policy_through_the_avoid_set_is_zero(deterministic: bool) -> None:
    straight = policy({})
    mdp = RING.mdp(SLIP)
    assert exact_values(straight, task(2), mdp, deterministic=deterministic).value == 0.0
    assert exact_values(straight, task(2, avoid=False), mdp, deterministic=deterministic).value == \
        pytest.approx(Q ** 2)
    calm = RING.mdp(0.0)
    assert exact_values(straight, task(9), calm).entry_values == ((START, 0.0),)
    assert exact_values(straight, task(9, avoid=False), calm).entry_values == ((START, 1.0),)


def test_the_exact_value_of_the_long_route_is_the_optimum() -> None:
    value = exact_values(policy(LOOP), task(9), RING.mdp(SLIP))
    assert value.value == pytest.approx(Q ** 9, abs=1e-12)
    table = {x: LOOP.get(x, FORWARD) for x in RING.live_states}
    direct = exact_subsystem_value(RING.mdp(SLIP), table, [START], GATE, 9, MIDDLE)
    assert direct.entry_values == value.entry_values


def test_the_whitebox_refuses_contradictory_sets() -> None:
    mdp = RING.mdp(SLIP)
    with pytest.raises(ParameterError, match=re.escape(
            "the avoid set and the exit set share state(s) (3, 1, 0); they must be disjoint")):
        reach_within(mdp, dict.fromkeys(RING.live_states, FORWARD), GATE, 2, [(3, 1, 0)])
    with pytest.raises(ParameterError, match=re.escape(
            "entry state(s) (1, 1, 0) lie in the avoid set; an episode would fail before its first step")):
        optimal_subsystem_value(mdp, [START], GATE, 9, [START])
    with pytest.raises(ParameterError, match=re.escape("invalid subsystem:\n  entry states that are avoid "
                                                       "states: (1, 1, 0)")):
        exact_values(policy({}), replace(task(2), avoid_states=(START,)), mdp)
    both = RING.state_index((3, 1, 2))
    with pytest.raises(ParameterError, match=re.escape(f"share state index(es) {both}; they must be")):
        optimal_values(RING.table, index(GATE), 2, SLIP, [both])


# -- rollouts ---------------------------------------------------------------------------------


def test_rollouts_through_the_avoid_set_all_fail() -> None:
    straight = policy({})
    for kwargs in ({"layout": RING, "slip_prob": SLIP},
                   {"env_factory": lambda: GridWorldEnv(RING, slip_prob=SLIP), "batch": 16}):
        (counts,) = rollout_counts(straight, task(2), 200, seed=1, **kwargs)  # type: ignore[arg-type]
        assert (counts.successes, counts.trials) == (0, 200)
        (free,) = rollout_counts(straight, task(2, avoid=False), 200, seed=1, **kwargs)  # type: ignore[arg-type]
        assert abs(free.successes / 200 - Q ** 2) < 4 * (Q ** 2 * (1 - Q ** 2) / 200) ** 0.5


def test_simulated_rollouts_on_the_mdp_fail_in_the_avoid_set() -> None:
    table = dict.fromkeys(RING.live_states, FORWARD)
    rng = np.random.default_rng(0)
    assert simulate_rollouts(RING.mdp(0.0), table, START, GATE, 9, 50, rng, MIDDLE).successes == 0
    assert simulate_rollouts(RING.mdp(0.0), table, START, GATE, 9, 50, rng).successes == 50


def test_the_evaluation_of_a_world_fails_in_the_avoid_set() -> None:
    world = grid_world(0.0, rollout_env=True)
    (go,) = subsystem_tasks(parse_model(MODEL_TEXT))
    for estimator in ("exact", "rollouts"):
        assert evaluate(world, policy({}), go, estimator, 20, seed=0).value == 0.0  # type: ignore[arg-type]
        assert evaluate(world, policy(LOOP), go, estimator, 20, seed=0).value == 1.0  # type: ignore[arg-type]
    slippery = grid_world(SLIP)
    assert evaluate(slippery, policy(LOOP), go, "exact", 0, seed=0).value == pytest.approx(Q ** 9)
    rate = evaluate(slippery, policy(LOOP), go, "rollouts", 400, seed=0).value  # on the table
    assert abs(rate - Q ** 9) < 4 * (Q ** 9 * (1 - Q ** 9) / 400) ** 0.5


def test_run_subsystem_on_an_adapter_stops_in_the_avoid_set() -> None:
    world = grid_world(0.0)
    (go,) = subsystem_tasks(parse_model(MODEL_TEXT))
    starts = [START, (3, 3, 3)]  # forward: east through the avoid cell; north, clear of it, to the exit
    assert run_subsystem(world, policy(LOOP), go, starts, seed=0).tolist() == [True, True]
    assert run_subsystem(world, policy({}), go, starts, seed=0).tolist() == [False, True]
    assert run_subsystem(world, policy({}), replace(go, avoid_condition=None), starts, seed=0).tolist() == \
        [True, True]


# -- the training environment -----------------------------------------------------------------


def steps(env: SubtaskEnv, actions: list[int]) -> list[tuple[float, bool, bool, bool, bool]]:
    """(reward, terminated, is_success, failure, avoided) of each step."""
    out = []
    for a in actions:
        _, reward, terminated, _, info = env.step(a)
        out.append((float(reward), terminated, info["is_success"], info["failure"], info["avoided"]))
    return out


def test_the_wrapper_ends_the_episode_with_failure_on_entering() -> None:
    env = SubtaskEnv(GridWorldEnv(RING, slip_prob=0.0), [START], GATE, 9, seed=0, avoid_states=MIDDLE)
    env.reset()
    assert steps(env, [FORWARD]) == [(0.0, True, False, True, True)]
    env.reset()
    route = [TURN_RIGHT, FORWARD, FORWARD, TURN_LEFT, FORWARD, FORWARD, TURN_LEFT, FORWARD, FORWARD]
    outcome = steps(env, route)
    assert outcome[-1] == (1.0, True, True, False, False)
    assert all(o == (0.0, False, False, False, False) for o in outcome[:-1])
    free = SubtaskEnv(GridWorldEnv(RING, slip_prob=0.0), [START], GATE, 9, seed=0)
    free.reset()
    assert steps(free, [FORWARD, FORWARD]) == [(0.0, False, False, False, False),
                                               (1.0, True, True, False, False)]


def test_the_wrapper_of_a_world_and_of_a_task_fails_in_the_avoid_set() -> None:
    (go,) = subsystem_tasks(parse_model(MODEL_TEXT))
    for env in (SubtaskEnv.from_subsystem(GridWorldEnv(RING, slip_prob=0.0), go, seed=0),
                SubtaskEnv.for_adapter(grid_world(0.0), go, seed=0)):
        env.reset()
        assert steps(env, [FORWARD]) == [(0.0, True, False, True, True)]


def test_the_wrapper_refuses_contradictory_sets() -> None:
    with pytest.raises(ParameterError, match=re.escape(
            "invalid subtask:\n  avoid state (9, 9, 0) is not a state of the environment\n"
            "  entry states that are avoid states: (1, 1, 0)\n"
            "  exit states that are avoid states: (3, 1, 0)")):
        SubtaskEnv(GridWorldEnv(RING), [START], GATE, 9, avoid_states=[(9, 9, 0), START, (3, 1, 0)])


def test_a_gridworld_takes_only_live_avoid_states() -> None:
    with pytest.raises(ParameterError, match=re.escape(
            "subsystem 'go': avoid state (2, 2, 0) is not a walkable, lava-free state of 'ring'")):
        check_world(grid_world(SLIP), [replace(task(9), avoid_states=((2, 2, 0),))])
    check_world(grid_world(SLIP), [task(9)])


def test_a_trainer_file_keeps_the_avoid_states(tmp_path: Path) -> None:
    pytest.importorskip("stable_baselines3", reason="needs stable-baselines3: pip install "
                        "'hlm-toolkit[learning]'")
    from learning.training.train import PPOConfig, SB3PPOTrainer

    env = {"env_factory": lambda: GridWorldEnv(RING, slip_prob=SLIP), "observe": RING.observer("raw")}
    config = PPOConfig(seed=0, n_envs=1, net_arch=(8,), steps_per_update=64, batch_size=32)
    trainer = SB3PPOTrainer(task(9), config, **env)  # type: ignore[arg-type]
    assert trainer.vec_env.get_attr("avoid_states") == [MIDDLE]
    trainer.save(tmp_path / "go.zip")
    loaded = SB3PPOTrainer.load(tmp_path / "go.zip", **env)  # type: ignore[arg-type]
    assert loaded.subsystem == task(9) and loaded.vec_env.get_attr("avoid_states") == [MIDDLE]


# -- a continuous case: a line, regions ------------------------------------------------------

LINE_MODEL = """\
version: 1
state: [x]
initial: [0.5]
target: far
conditions:
  near: {region: [{box: x, low: 0.0, high: 1.0}]}
  far: {region: [{box: x, low: 2.0, high: 3.0}]}
  middle: {region: [{box: x, low: 1.2, high: 1.4}]}
subsystems:
  c0: {entry: near, exit: far, horizon: 3, avoid: middle}
"""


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


def _put(env: Any, state: Any, seed: int | None) -> np.ndarray:
    env.reset(seed=seed)
    env.unwrapped.x = float(state[0])
    return np.array([env.unwrapped.x])


LINE = GymAdapter(name="line", make=Line, start=_put, read_state=lambda env: (float(env.unwrapped.x),),
                  observe_states=lambda states: np.asarray(states, dtype=np.float64).reshape(-1, 1))


class Half:
    """Moves by 0.5 per step: from x it visits x + 0.5, x + 1, x + 1.5 (the exit [2, 3] iff x >= 0.5)."""

    def actions(self, states: Any) -> np.ndarray:
        return np.full((len(states), 1), 0.5)

    def sample_actions(self, states: Any, rng: np.random.Generator) -> np.ndarray:
        return self.actions(states)


def test_a_region_avoid_set_stops_continuous_rollouts() -> None:
    (c0,) = subsystem_tasks(parse_model(LINE_MODEL))
    # x + 0.5 in [1.2, 1.4] for x in [0.7, 0.9]; x + 1 in it for x in [0.2, 0.4] (failures anyway)
    starts = [(0.6,), (0.8,), (0.95,), (0.3,), (1.0,)]
    assert run_subsystem(LINE, Half(), c0, starts, seed=0).tolist() == [True, False, True, False, True]
    assert run_subsystem(LINE, Half(), replace(c0, avoid_condition=None), starts, seed=0).tolist() == \
        [True, True, True, False, True]
    assert LINE.contains(c0.avoid_condition, [(1.2,), (1.3,), (1.45,)]).tolist() == [True, True, False]  # type: ignore[arg-type]
    # uniform entry states: success iff x in [0.5, 0.7) or (0.9, 1], probability 0.3
    (counts,) = estimate_counts(LINE, Half(), c0, 4000, seed=3)
    assert counts.state is None and abs(counts.successes / 4000 - 0.3) < 4 * (0.3 * 0.7 / 4000) ** 0.5


def test_a_region_avoid_set_ends_the_adapter_wrapper_episode() -> None:
    (c0,) = subsystem_tasks(parse_model(LINE_MODEL))
    seen = set()
    for seed in range(30):
        env = SubtaskEnv.for_adapter(LINE, c0, seed=seed)
        _, info = env.reset()
        x = float(info["entry_state"][0])
        outcome = None
        while outcome is None:
            _, _, terminated, truncated, info = env.step(np.array([0.5]))
            if terminated or truncated:
                outcome = "success" if info["is_success"] else "avoided" if info["avoided"] else "other"
        expected = ("avoided" if 0.7 <= x <= 0.9 else "success" if x >= 0.5 else
                    "avoided" if 0.2 <= x <= 0.4 else "other")
        assert outcome == expected, x
        seen.add(outcome)
    assert seen == {"success", "avoided", "other"}


# -- libraries --------------------------------------------------------------------------------


def library(avoid: Condition | None) -> Library:
    model = parse_model(MODEL_TEXT)
    cond = model.conditions
    sub = LibrarySubsystem(name="go", entry=(cond["start"],), exit=cond["gate"], horizon=9, steps=1000,
                           policy=None, trainer=None, figures=Figures("exact", "greedy", value=0.5),
                           avoid=avoid)
    return Library("lib.yaml", {"kind": "gridworld", "map": "ring"}, None, {"go": sub})


def test_a_library_subsystem_carries_its_avoid_set() -> None:
    middle = parse_model(MODEL_TEXT).conditions["middle"]
    with_avoid, without = library(middle), library(None)
    assert library_data(with_avoid)["subsystems"]["go"]["avoid"] == {"middle": [list(x) for x in MIDDLE]}
    assert "avoid" not in library_data(without)["subsystems"]["go"]
    assert with_avoid.digest != without.digest
    again = parse_library(dump_library(with_avoid), "lib.yaml")
    assert again.sealed and again.subsystems["go"].avoid == middle and again.digest == with_avoid.digest


def test_reuse_matches_the_avoid_set_by_value() -> None:
    model = parse_model(MODEL_TEXT)
    sub = model.subsystem("go")
    middle = model.conditions["middle"]
    assert _matches(model, sub, library(replace(middle, name="centre")).subsystems["go"])
    assert not _matches(model, sub, library(None).subsystems["go"])
    assert not _matches(model, sub, library(Condition("other", MIDDLE[:2])).subsystems["go"])
    plain = replace(sub, avoid=None)
    assert _matches(model, plain, library(None).subsystems["go"])
    assert not _matches(model, plain, library(middle).subsystems["go"])


def test_a_model_takes_the_avoid_set_from_its_library(tmp_path: Path) -> None:
    (tmp_path / "lib.yaml").write_text(dump_library(library(Condition("centre", MIDDLE))), encoding="utf-8")
    text = ("version: 1\ninitial: [1, 1, 0]\ntarget: gate\nlibrary: {lab: lib.yaml}\n"
            "subsystems:\n  go: {from: lab}\n")
    model = parse_model(text, str(tmp_path / "model.yaml"))
    go = model.subsystem("go")
    assert go.avoid == "centre" and model.conditions["centre"].states == MIDDLE
    (t,) = subsystem_tasks(model)
    assert t.avoid_states == MIDDLE
