"""The labyrinth environments: the layout against the benchmark's facts, MiniGrid and the table
identical over every state and executed action, the slip distribution, the exported MDP against
hand-derived values and against rollouts of the fast environment (within 4 standard errors), and
the subsystem data against models/labyrinth.yaml."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("minigrid", reason="needs minigrid: pip install 'hlm-toolkit[learning]'")

import gymnasium as gym
from gymnasium.utils.env_checker import check_env
from minigrid.core.world_object import Goal, Lava, Wall
from minigrid.minigrid_env import MiniGridEnv

from hlm import load_model
from hlm.errors import ParameterError
from learning.envs import LABYRINTH_FAST_ID, LABYRINTH_ID
from learning.envs.labyrinth import (
    DOORS,
    FORWARD,
    GOAL_STATES,
    HEIGHT,
    INITIAL_STATE,
    LAVA_CELLS,
    N_ACTIONS,
    N_STATES,
    OBSERVATIONS,
    SUBSYSTEMS,
    WALL_RECTS,
    WIDTH,
    FastLabyrinthEnv,
    LabyrinthEnv,
    executed_action_probs,
    index_state,
    labyrinth_grid,
    labyrinth_mdp,
    observation_table,
    shortest_path_lengths,
    shortest_path_policy,
    slip_action,
    state_index,
    transition_table,
)
from tests.conftest import MODELS
from verification.whitebox import exact_subsystem_value, reach_within

Q = 0.9 + 0.1 / 3  # the chosen action runs
R = 0.1 / 3  # each other action runs
ENVS = (LabyrinthEnv, FastLabyrinthEnv)


def walkable_states() -> list[tuple[int, int, int]]:
    table = transition_table()
    return [index_state(s) for s in np.flatnonzero(table.walkable).tolist()]


def on_rect_border(x: int, y: int) -> bool:
    return any((x in (x0, x0 + w - 1) and y0 <= y < y0 + h) or (y in (y0, y0 + h - 1) and x0 <= x < x0 + w)
               for x0, y0, w, h in WALL_RECTS)


def test_layout_matches_the_facts() -> None:
    grid = labyrinth_grid()
    table = transition_table()
    for x in range(WIDTH):
        for y in range(HEIGHT):
            cell = grid.get(x, y)
            walkable = bool(table.walkable[state_index((x, y, 0))])
            assert isinstance(cell, Wall) == (not walkable), (x, y)
            assert isinstance(cell, Wall) == (on_rect_border(x, y) and (x, y) not in DOORS), (x, y)
            lava = (x, y) in LAVA_CELLS
            assert isinstance(cell, Lava) == lava == bool(table.failure[state_index((x, y, 0))]), (x, y)
            assert isinstance(cell, Goal) == ((x, y) == (1, 18))
    assert all(on_rect_border(x, y) for x, y in DOORS)  # every door is a gap in some wall
    assert int(table.walkable.sum()) == 4 * 266
    assert int(table.failure.sum()) == 4 * len(LAVA_CELLS)


def test_every_subsystem_can_reach_its_exit_without_lava() -> None:
    lengths = {name: int(shortest_path_lengths(c.exit_states)[state_index(c.entry_states[0])])
               for name, c in SUBSYSTEMS.items()}
    # c0: forward, forward, right, 4 x forward, left.
    assert lengths["c0"] == 8
    assert all(n > 0 for n in lengths.values()), lengths


def test_minigrid_movement_is_the_table_over_every_state_and_action() -> None:
    """MiniGrid's own step (walls, lava, goal) from every walkable state, lava and goal included."""
    env = LabyrinthEnv(slip_prob=0.0)
    env.reset(seed=0)
    table = transition_table()
    checked = 0
    for state in walkable_states():
        for executed in range(N_ACTIONS):
            env.agent_pos, env.agent_dir = state[:2], state[2]
            env.step_count = 0
            _, _, terminated, _, _ = MiniGridEnv.step(env, executed)
            nxt = int(table.next_state[state_index(state), executed])
            assert env.get_state() == index_state(nxt), (state, executed)
            # MiniGrid ends the episode on moving into lava or onto the goal.
            moved_in = executed == FORWARD and env.get_state() != state
            assert terminated == (moved_in and bool(table.failure[nxt] or table.goal[nxt])), (state, executed)
            checked += 1
    assert checked == 1064 * 3
    states = np.arange(N_STATES)
    for executed in range(N_ACTIONS):  # the batch path is the same table
        np.testing.assert_array_equal(table.step(states, np.full(N_STATES, executed)),
                                      table.next_state[:, executed])


@pytest.mark.parametrize("observation", OBSERVATIONS)
def test_both_envs_step_identically_from_every_state(observation: str) -> None:
    envs = [cls(observation=observation, slip_prob=0.0) for cls in ENVS]  # type: ignore[arg-type]
    for env in envs:
        env.reset(seed=0)
    for state in walkable_states():
        if envs[1].is_failure(state):
            continue
        for action in range(N_ACTIONS):
            results = []
            for env in envs:
                env.set_state(state)
                obs, reward, terminated, truncated, info = env.step(action)
                results.append((env.get_state(), obs.tolist(), reward, terminated, truncated, info))
            assert results[0] == results[1], (state, action)


def test_slip_action_partitions_the_unit_interval() -> None:
    """slip_action maps [0, 1) onto the executed actions with exactly the slip mixture's measure."""
    n = 30_000
    u = (np.arange(n) + 0.5) / n
    probs = executed_action_probs(0.1)
    for chosen in range(N_ACTIONS):
        executed = np.array([slip_action(chosen, float(v), 0.1) for v in u])
        freq = np.bincount(executed, minlength=N_ACTIONS) / n
        np.testing.assert_allclose(freq, probs[chosen], atol=1 / n)
    np.testing.assert_allclose(probs[FORWARD], [R, R, Q])
    assert slip_action(0, 0.1, 0.1) == 0 and slip_action(0, 0.0999999, 0.1) == 2
    assert slip_action(2, 0.0, 0.1) == 0 and slip_action(1, 0.05, 0.0) == 1


def test_same_seed_same_trajectory_in_both_envs() -> None:
    """Same seed, same chosen actions, same start states: the same trajectories, slips included."""
    rng = np.random.default_rng(3)
    actions = rng.integers(N_ACTIONS, size=3000).tolist()
    starts = [s for s in walkable_states() if not transition_table().failure[state_index(s)]]
    episode_starts = [starts[i] for i in rng.integers(len(starts), size=3000).tolist()]
    traces = []
    for cls in ENVS:
        env = cls(slip_prob=0.1, max_steps=30)
        env.reset(seed=7, options={"state": episode_starts[0]})
        trace = []
        episodes = 1
        for a in actions:
            _, reward, terminated, truncated, info = env.step(a)
            trace.append((env.get_state(), info["executed_action"], reward, terminated, truncated))
            if terminated or truncated:
                env.reset(options={"state": episode_starts[episodes]})
                episodes += 1
        traces.append(trace)
    assert traces[0] == traces[1]
    slips = sum(t[1] != a for t, a in zip(traces[0], actions, strict=True))
    assert 140 < slips < 260  # expected 3000 x 0.1 x 2/3 = 200, standard deviation about 14
    assert any(t[3] for t in traces[0]) and any(t[4] for t in traces[0])  # lava or goal; time limit


@pytest.mark.parametrize("cls", ENVS)
def test_executed_action_frequencies(cls: type) -> None:
    env = cls()
    env.reset(seed=11)
    n = 20_000
    counts = np.zeros(N_ACTIONS)
    for _ in range(n):
        env.set_state((1, 1, 3))  # facing the outer wall
        _, _, _, _, info = env.step(FORWARD)
        counts[info["executed_action"]] += 1
    for p, c in zip([R, R, Q], counts, strict=True):
        assert abs(c / n - p) <= 4 * math.sqrt(p * (1 - p) / n)


def test_mdp_structure() -> None:
    mdp = labyrinth_mdp()
    assert mdp.n_states == 1064
    assert len(mdp.failure) == 36
    assert mdp.mdp.matrix.shape == ((1064 - 36) * 3, 1064)
    np.testing.assert_allclose(np.asarray(mdp.mdp.matrix.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert {mdp.states[i] for i in mdp.failure} == {(x, y, d) for x, y in LAVA_CELLS for d in range(4)}
    assert all(mdp.actions[mdp.index[s]] == (0, 1, 2) for s in GOAL_STATES)


def row(mdp_slip: float, state: tuple[int, int, int], action: int) -> dict[tuple[int, int, int], float]:
    mdp = labyrinth_mdp(mdp_slip)
    s = mdp.index[state]
    r = mdp.mdp.matrix.getrow(int(mdp.mdp.row_group[s]) + mdp.actions[s].index(action))
    return {mdp.states[j]: p for j, p in zip(r.indices.tolist(), r.data.tolist(), strict=True)}


def test_mdp_hand_facts() -> None:
    # Facing the outer wall north: forward keeps the state unless a turn slips in.
    got = row(0.1, (1, 1, 3), FORWARD)
    assert got.keys() == {(1, 1, 3), (1, 1, 2), (1, 1, 0)}
    assert got[(1, 1, 3)] == pytest.approx(14 / 15) and got[(1, 1, 0)] == pytest.approx(1 / 30)
    # Facing lava (2, 7) from (2, 6): forward falls in with probability 14/15.
    got = row(0.1, (2, 6, 1), FORWARD)
    assert got[(2, 7, 1)] == pytest.approx(14 / 15)
    mdp = labyrinth_mdp()
    assert mdp.index[(2, 7, 1)] in mdp.failure and mdp.actions[mdp.index[(2, 7, 1)]] == ()
    # Turning left in the door (3, 5), facing east: north with Q, south with R, and a slipped
    # forward runs into the wall (4, 5) and stays.
    got = row(0.1, (3, 5, 0), 0)
    assert got.keys() == {(3, 5, 3), (3, 5, 1), (3, 5, 0)}
    assert got[(3, 5, 3)] == pytest.approx(Q) and got[(3, 5, 1)] == pytest.approx(R)
    assert got[(3, 5, 0)] == pytest.approx(R)  # forward from the door faces the wall (4, 5): stays
    # Without slips the MDP is deterministic.
    assert row(0.0, (1, 1, 0), FORWARD) == {(2, 1, 0): 1.0}


def test_always_forward_reaches_the_next_cell_as_derived_by_hand() -> None:
    """From (1, 1, 0), "always forward" reaches (2, 1, 0) within T steps with probability
    T=1: Q (forward runs). T=2: still Q: after a slipped turn (to (1, 1, 3) or (1, 1, 1), R each)
    one step cannot reach (2, 1, 0). T=3: Q + 2 R (R Q): a slipped turn, a slipped turn back to
    (1, 1, 0) (R; from (1, 1, 1) forward leads to (1, 2, 1), from (1, 1, 3) it stays), then
    forward (Q). That is 14/15 x 902/900."""
    mdp = labyrinth_mdp()
    policy = {s: FORWARD for s in mdp.states}
    start = mdp.index[INITIAL_STATE]
    values = [float(reach_within(mdp, policy, [(2, 1, 0)], t)[start]) for t in (1, 2, 3)]
    assert values == pytest.approx([Q, Q, Q + 2 * R * R * Q], abs=1e-12)
    assert values[2] == pytest.approx(14 / 15 * 902 / 900, abs=1e-12)


def test_exact_value_matches_fast_env_rollouts() -> None:
    """c4 (past the upper lava room) under the shortest-path policy, with a horizon of 4 steps over
    the shortest path so that the value is far from 0 and 1; 4,000 rollouts of the fast env."""
    c4 = SUBSYSTEMS["c4"]
    policy = shortest_path_policy(c4.exit_states)
    horizon = int(shortest_path_lengths(c4.exit_states)[state_index(c4.entry_states[0])]) + 4
    exact = exact_subsystem_value(labyrinth_mdp(), policy, c4.entry_states, c4.exit_states, horizon).value
    assert 0.1 < exact < 0.99
    env = FastLabyrinthEnv()
    env.reset(seed=2024)
    exits = set(c4.exit_states)
    n = 4000
    successes = lava = 0
    for _ in range(n):
        env.set_state(c4.entry_states[0])
        for _ in range(horizon):
            _, _, terminated, _, info = env.step(policy[env.get_state()])
            if env.get_state() in exits:
                successes += 1
                break
            if terminated:
                lava += info["failure"]
                break
    assert abs(successes / n - exact) <= 4 * math.sqrt(exact * (1 - exact) / n)
    assert lava > 0  # the policy skirts the lava; slips sometimes send it in


def test_shortest_path_policy_values_at_the_papers_horizon() -> None:
    mdp = labyrinth_mdp()
    for name in ("c0", "c4", "c11"):
        c = SUBSYSTEMS[name]
        value = exact_subsystem_value(mdp, shortest_path_policy(c.exit_states), c.entry_states,
                                      c.exit_states, c.horizon).value
        assert 0.95 < value <= 1.0, name


def test_subsystems_match_the_model_file() -> None:
    spec = load_model(str(MODELS / "labyrinth.yaml"))
    assert {s.name for s in spec.subsystems} == set(SUBSYSTEMS)
    assert spec.initial == INITIAL_STATE
    assert spec.conditions[spec.target].state_set == set(GOAL_STATES)
    for sub in spec.subsystems:
        ours = SUBSYSTEMS[sub.name]
        assert spec.entry_set(sub) == set(ours.entry_states), sub.name
        assert spec.conditions[sub.exit].state_set == set(ours.exit_states), sub.name
        assert sub.horizon == ours.horizon, sub.name


@pytest.mark.parametrize("observation", OBSERVATIONS)
def test_observation_encodings(observation: str) -> None:
    space, table = observation_table(observation)
    assert table.shape[0] == N_STATES
    env = FastLabyrinthEnv(observation=observation)  # type: ignore[arg-type]
    obs, _ = env.reset(options={"state": (7, 3, 2)})
    assert space.contains(obs) and env.observation_space == space
    if observation in ("onehot", "view"):
        assert obs.shape == ((44,) if observation == "onehot" else (53,)) and obs[:44].sum() == 3
        assert (obs[:20].argmax(), obs[20:40].argmax(), obs[40:44].argmax()) == (7, 3, 2)
    else:
        assert obs.tolist() == [7, 3, 2]
    obs[:] = 0  # a copy: the table is untouched
    assert env.set_state((7, 3, 2)).tolist() == table[state_index((7, 3, 2))].tolist()


@pytest.mark.parametrize(("state", "ahead", "left", "right"), [
    ((1, 1, 3), "wall", "wall", "floor"),     # start room's top-left corner, facing north
    ((6, 3, 2), "wall", "floor", "floor"),    # corridor, facing the start room's east wall
    ((2, 6, 1), "lava", "floor", "floor"),    # upper lava room, lava (2, 7) ahead
    ((4, 4, 1), "wall", "wall", "floor"),     # start room's bottom, facing the wall by its south door
])
def test_the_view_observation_sees_the_cells_ahead_left_and_right(
        state: tuple[int, int, int], ahead: str, left: str, right: str) -> None:
    """docs/labyrinth.md's map: rows y = 0 .. 19; dir 0 east, 1 south, 2 west, 3 north."""
    _, table = observation_table("view")
    obs = table[state_index(state)]
    kinds = ("wall", "lava", "floor")
    seen = [kinds[int(np.argmax(obs[44 + 3 * k:47 + 3 * k]))] for k in range(3)]
    assert obs[44:].sum() == 3 and seen == [ahead, left, right]


def test_unknown_encoding_and_bad_states_are_errors() -> None:
    with pytest.raises(ParameterError, match=re.escape("observation must be one of raw, onehot, "
                                                       "multidiscrete, view, found 'image'")):
        FastLabyrinthEnv(observation="image")  # type: ignore[arg-type]
    env = FastLabyrinthEnv()
    with pytest.raises(ParameterError, match=re.escape("state: (0, 0, 0) is in a wall")):
        env.set_state((0, 0, 0))
    with pytest.raises(ParameterError, match=re.escape("options['state']: (2, 7, 1) is in lava")):
        env.reset(options={"state": (2, 7, 1)})
    with pytest.raises(ParameterError, match=re.escape("expected (x, y, dir)")):
        LabyrinthEnv(initial_state=(1, 1))  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=re.escape("slip_prob must be in [0, 1], found 1.5")):
        LabyrinthEnv(slip_prob=1.5)
    env.reset(seed=0)
    with pytest.raises(ParameterError, match=re.escape("action must be 0, 1 or 2, found 3")):
        env.step(3)


@pytest.mark.parametrize("cls", ENVS)
def test_goal_reward_termination_and_time_limit(cls: type) -> None:
    env = cls(slip_prob=0.0, max_steps=3)
    env.reset(seed=0, options={"state": (2, 18, 2)})
    _, reward, terminated, truncated, info = env.step(FORWARD)
    assert (env.get_state(), reward, terminated, truncated, info["is_success"]) == ((1, 18, 2), 1.0, True,
                                                                                   False, True)
    env = cls(slip_prob=0.0, max_steps=3, terminate_at_goal=False)
    env.reset(seed=0, options={"state": (2, 18, 2)})
    outcomes = [env.step(a)[1:4] for a in (FORWARD, 0, 0)]
    assert outcomes == [(1.0, False, False), (0.0, False, False), (0.0, False, True)]
    env.reset(options={"state": (2, 6, 1)})
    _, reward, terminated, _, info = env.step(FORWARD)
    assert (reward, terminated, info["failure"], env.get_state()) == (0.0, True, True, (2, 7, 1))


def test_both_envs_render_the_same_frames() -> None:
    envs = [cls(render_mode="rgb_array", tile_size=8) for cls in ENVS]
    for state in [(1, 1, 0), (10, 13, 1), (16, 15, 3)]:
        frames = []
        for env in envs:
            env.reset(seed=0, options={"state": state})
            frames.append(env.render())
        assert frames[0].shape == (HEIGHT * 8, WIDTH * 8, 3)
        np.testing.assert_array_equal(frames[0], frames[1])
    assert FastLabyrinthEnv().render() is None


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("cls", ENVS)
def test_env_checker_passes(cls: type, observation: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*not having a spec.*")
        check_env(cls(observation=observation, render_mode="rgb_array"))


def test_registered_ids() -> None:
    for env_id, cls in ((LABYRINTH_ID, LabyrinthEnv), (LABYRINTH_FAST_ID, FastLabyrinthEnv)):
        env = gym.make(env_id, observation="onehot", slip_prob=0.0)
        assert isinstance(env.unwrapped, cls)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (44,)
        env.close()
