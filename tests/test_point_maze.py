"""The continuous labyrinth on PointMaze: the frame conversion against PointMaze's own cell
positions and wall blocks, the unit-disk action set and the force it makes, lava and goal cells,
walls, exact resets, PointMaze's goal logic kept out, Gymnasium's checker and registration, the
batched simulator against single environments, and a PD controller through the east door."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("gymnasium_robotics", reason="needs gymnasium-robotics and MuJoCo")

import gymnasium as gym
from gymnasium.utils.env_checker import check_env

from hlm.errors import MissingDependencyError, ParameterError
from learning.envs import CONTINUOUS_LABYRINTH_ID
from learning.envs.labyrinth import DOORS, GOAL_CELL, LAVA_CELLS
from learning.envs.point_maze import (
    BALL_RADIUS,
    VELOCITY_LIMIT,
    ContinuousMazeEnv,
    MazeFrame,
    MazeGeometry,
    PointMazeBatch,
    check_rows,
    clip_to_disk,
    labyrinth_rows,
    make_point_maze,
    read_map,
)
from tests.conftest import ROOT

# A 7 x 4 map (not square, so that a swapped width and height shows) with a goal two cells east
# of the start and lava below it.
SMALL_ROWS = (
    "#######",
    "#...G.#",
    "#..L..#",
    "#######",
)


@pytest.fixture(scope="module")
def env() -> ContinuousMazeEnv:
    return ContinuousMazeEnv()


def run(env: ContinuousMazeEnv, state: tuple[float, float, float, float], actions: Sequence[object]
        ) -> np.ndarray:
    """The observations after each action from ``state`` (no stop at lava or goal)."""
    env.reset(options={"state": state})
    return np.array([env.step(a)[0] for a in actions])


# --- the map -----------------------------------------------------------------------------------

def test_labyrinth_rows_is_the_documented_map() -> None:
    doc = (ROOT / "docs" / "labyrinth.md").read_text(encoding="utf-8")
    drawn = [line[5:] for line in doc.split("### Map")[1].split("```")[1].splitlines()[2:]]
    expected = tuple(r.replace("D", ".").replace("S", ".") for r in drawn)
    rows = labyrinth_rows()
    assert rows == expected
    assert len(rows) == 20 and all(len(r) == 20 for r in rows)
    assert all(rows[y][x] == "L" for x, y in LAVA_CELLS)
    assert all(rows[y][x] == "." for x, y in DOORS)
    assert rows[GOAL_CELL[1]][GOAL_CELL[0]] == "G"


def test_read_map_and_its_errors(tmp_path: Path) -> None:
    path = tmp_path / "maze.txt"
    path.write_text("\n  " + "\n  ".join(SMALL_ROWS) + "\n\n", encoding="utf-8")
    assert read_map(path) == SMALL_ROWS
    with pytest.raises(ParameterError, match="cannot read"):
        read_map(tmp_path / "missing.txt")
    for rows, message in ((("###", "#.#", "#.."), "border"), (("###", "#x#", "###"), "unknown cell"),
                          (("###", "#.##", "###"), "row 1 has 4"), (("###", "#L#", "###"), "no floor")):
        with pytest.raises(ParameterError, match=message):
            check_rows(rows)
    with pytest.raises(ParameterError, match="sequence of strings"):
        check_rows("###")


# --- frames ------------------------------------------------------------------------------------

@pytest.mark.parametrize("rows", [labyrinth_rows(), SMALL_ROWS])
def test_cell_centres_map_to_pointmazes_cells_and_wall_blocks(rows: tuple[str, ...]) -> None:
    point_maze = make_point_maze(rows)
    model, maze = point_maze.point_env.model, point_maze.maze
    frame = MazeFrame(len(rows[0]), len(rows))
    blocks = 0
    for j, row in enumerate(rows):
        for i, c in enumerate(row):
            centre = frame.position_to_mujoco((i + 0.5, j + 0.5))
            np.testing.assert_array_equal(centre, maze.cell_rowcol_to_xy(np.array([j, i])))
            assert maze.cell_xy_to_rowcol(centre).tolist() == [j, i]
            if c == "#":
                np.testing.assert_array_equal(model.geom(f"block_{j}_{i}").pos[:2], centre)
                blocks += 1
    assert blocks == sum(r.count("#") for r in rows)
    # the top-left corner of the map is MuJoCo's (-W/2, H/2)
    np.testing.assert_array_equal(frame.position_to_mujoco((0.0, 0.0)), [-len(rows[0]) / 2, len(rows) / 2])
    point_maze.close()


def test_frame_conversion_round_trips_and_flips_y_of_vectors() -> None:
    frame = MazeFrame(7, 4)
    rng = np.random.default_rng(1)
    states = rng.uniform(0, 4, (50, 4))
    qpos, qvel = frame.state_to_mujoco(states)
    np.testing.assert_allclose(qpos, np.stack([states[:, 0] - 3.5, 2.0 - states[:, 1]], axis=1))
    np.testing.assert_array_equal(qvel, states[:, 2:] * [1, -1])
    np.testing.assert_allclose(frame.state_from_mujoco(qpos, qvel), states, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(frame.vector_from_mujoco(frame.vector_to_mujoco([0.3, -0.7])), [0.3, -0.7])


def test_reset_puts_the_ball_where_the_frames_say(env: ContinuousMazeEnv) -> None:
    obs, info = env.reset(options={"state": (1.5, 2.5, 0.5, -0.25)})
    assert info == {}
    np.testing.assert_array_equal(obs, [1.5, 2.5, 0.5, -0.25])
    np.testing.assert_array_equal(env.point_env.data.qpos, [-8.5, 7.5])
    np.testing.assert_array_equal(env.point_env.data.qvel, [0.5, 0.25])


def test_pushing_plus_y_moves_the_ball_down_the_map(env: ContinuousMazeEnv) -> None:
    down = run(env, (2.5, 2.5, 0.0, 0.0), [np.array([0.0, 1.0], np.float32)] * 20)
    assert np.all(np.diff(down[:, 1]) > 0) and down[-1, 1] > 2.6 and down[-1, 3] > 0
    np.testing.assert_array_equal(down[:, 0], 2.5)  # no sideways drift
    assert env.point_env.data.qpos[1] < 10 - 2.6  # MuJoCo's y went down (its y points up)
    right = run(env, (2.5, 2.5, 0.0, 0.0), [(1.0, 0.0)] * 20)
    assert np.all(np.diff(right[:, 0]) > 0) and right[-1, 2] > 0
    np.testing.assert_array_equal(right[:, 1], 2.5)


# --- dynamics facts ----------------------------------------------------------------------------

def test_pointmaze_facts(env: ContinuousMazeEnv) -> None:
    assert env.point_env.frame_skip == 1 and env.dt == 0.01 == env.point_env.model.opt.timestep
    assert env.ball_radius == BALL_RADIUS == 0.1
    assert env.point_env.model.actuator_gear[:, 0].tolist() == [100.0, 100.0]


def test_force_is_100_newton_per_unit_of_action(env: ContinuousMazeEnv) -> None:
    model = env.point_env.model
    mass, damping = float(model.body_mass[1]), float(model.dof_damping[0])
    assert mass == pytest.approx(4 / 3 * math.pi * 0.1**3 * 1000)
    obs = run(env, (2.5, 2.5, 0.0, 0.0), [(0.6, -0.8)])[0]
    # MuJoCo's Euler step treats joint damping implicitly: v1 = dt F / (m + dt b)
    dv = 0.01 * 100 / (mass + 0.01 * damping)
    np.testing.assert_allclose(obs[2:], [0.6 * dv, -0.8 * dv], rtol=1e-12)


def test_velocity_is_clipped_to_5_before_each_step(env: ContinuousMazeEnv) -> None:
    model = env.point_env.model
    mass, damping = float(model.body_mass[1]), float(model.dof_damping[0])
    obs = run(env, (10.5, 3.0, 8.0, -6.0), [(0.0, 0.0)])[0]
    decay = mass / (mass + 0.01 * damping)
    np.testing.assert_allclose(obs[2:], [VELOCITY_LIMIT * decay, -VELOCITY_LIMIT * decay], rtol=1e-12)


# --- actions -----------------------------------------------------------------------------------

def test_actions_are_clipped_to_the_unit_disk(env: ContinuousMazeEnv) -> None:
    np.testing.assert_array_equal(clip_to_disk([3.0, 4.0]), [0.6, 0.8])
    np.testing.assert_allclose(clip_to_disk([0.9, 0.9]), [math.sqrt(0.5)] * 2)  # not the box's (0.9, 0.9)
    rng = np.random.default_rng(2)
    inside = rng.uniform(-1, 1, (500, 2))
    inside = inside[np.hypot(inside[:, 0], inside[:, 1]) <= 1]
    np.testing.assert_array_equal(clip_to_disk(inside), inside)
    outside = rng.normal(size=(500, 2)) * 5
    outside = outside[np.hypot(outside[:, 0], outside[:, 1]) > 1]
    clipped = clip_to_disk(outside)
    np.testing.assert_allclose(np.hypot(clipped[:, 0], clipped[:, 1]), 1.0, rtol=1e-15)
    np.testing.assert_allclose(clipped * np.hypot(outside[:, 0], outside[:, 1])[:, None], outside)
    # in the environment (3, 4) acts exactly as (0.6, 0.8)
    start = (2.5, 2.5, 0.0, 0.0)
    np.testing.assert_array_equal(run(env, start, [(3.0, 4.0)] * 30), run(env, start, [(0.6, 0.8)] * 30))
    env.reset(options={"state": start})
    assert env.step(np.array([3, 4], np.float32))[4]["force"].tolist() == [0.6, 0.8]
    # forces of norm <= 1 pass unchanged: equal to stepping PointMaze's point_env by hand
    actions = [tuple(a) for a in inside[:30]]
    ours = run(env, start, actions)
    env.reset(options={"state": start})
    for a, o in zip(actions, ours, strict=True):
        env.point_env.step(np.array([a[0], -a[1]]))
        q, v = env.point_env.data.qpos, env.point_env.data.qvel
        np.testing.assert_array_equal([q[0] + 10, 10 - q[1], v[0], -v[1]], o)
    for bad in ([1.0], [1.0, np.nan], [[1.0, 0.0]]):
        with pytest.raises(ParameterError):
            env.step(bad)


# --- lava, goal, walls -------------------------------------------------------------------------

def test_lava_touch_ends_the_episode_as_failure(env: ContinuousMazeEnv) -> None:
    env.reset(options={"state": (3.5, 6.4, 0.0, 0.0)})
    y_before = 6.4
    for _ in range(100):
        obs, reward, terminated, truncated, info = env.step((0.0, 1.0))
        if terminated:
            break
        assert obs[1] < 7 and not info["failure"]
        y_before = obs[1]
    assert terminated and not truncated and reward == 0.0
    assert info["failure"] and not info["is_success"]
    assert y_before < 7 <= obs[1] < 7.1 and 3 <= obs[0] <= 4  # the first step into lava cell (3, 7)
    assert env.is_failure(env.get_state())
    with pytest.raises(ParameterError, match="lava"):
        env.reset(options={"state": (3.5, 7.5, 0.0, 0.0)})


def test_lava_cells_are_closed_squares(env: ContinuousMazeEnv) -> None:
    for point, lava in (((3.5, 7.0), True), ((3.5, 6.999), False), ((2.0, 7.5), True), ((1.999, 7.5), False),
                        ((5.0, 8.0), True), ((5.001, 7.5), False), ((6.0, 9.0), True), ((8.0, 9.0), True),
                        ((8.001, 8.5), False), ((5.5, 6.5), False)):
        assert env.is_failure((*point, 0.0, 0.0)) is lava, point
    rng = np.random.default_rng(3)
    points = np.concatenate([rng.uniform(0, 20, (3000, 2)), rng.integers(0, 21, (1000, 2)).astype(float),
                             np.round(rng.uniform(0, 20, (1000, 2)), 1)])
    np.testing.assert_array_equal(env.in_lava(points), [env.is_failure(p) for p in points])
    np.testing.assert_array_equal(env.in_goal(points), [env.is_goal(p) for p in points])
    geometry = MazeGeometry(labyrinth_rows())
    np.testing.assert_array_equal(geometry.in_lava(points), env.in_lava(points))
    valid = [env.is_valid_state((*p, 0.0, 0.0)) for p in points.tolist()]
    np.testing.assert_array_equal(geometry.on_floor(points), valid)
    assert 0 < sum(valid) < len(valid)
    inside = [(x + u, y + v) for x, y in LAVA_CELLS for u in (0.0, 0.3, 1.0) for v in (0.0, 0.6, 1.0)]
    assert env.in_lava(np.array(inside)).all()
    assert int(env.in_lava(rng.uniform(0, 20, (20000, 2))).sum()) == pytest.approx(20000 * 9 / 400, rel=0.2)


def test_entering_a_goal_cell_rewards_and_ends_the_episode() -> None:
    env = ContinuousMazeEnv(SMALL_ROWS, max_steps=500)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs, [1.5, 1.5, 0.0, 0.0])  # the first floor cell
    rewards = []
    for _ in range(500):
        obs, reward, terminated, truncated, info = env.step((1.0, 0.0))
        rewards.append(float(reward))
        if terminated:
            break
    assert terminated and info["is_success"] and not info["failure"] and not truncated
    assert rewards[-1] == 1.0 and sum(rewards) == 1.0
    assert 4 <= obs[0] < 4.1
    quiet = ContinuousMazeEnv(SMALL_ROWS, reward="none")
    quiet.reset(options={"state": (3.995, 1.5, 1.0, 0.0)})
    assert quiet.step((1.0, 0.0))[1:3] == (0.0, True)


def test_walls_stop_the_ball(env: ContinuousMazeEnv) -> None:
    # the start room (1..4, 1..4): push west, north, and east along row 1 (wall cell (5, 1))
    for force, axis, rest in (((-1.0, 0.0), 0, 1.0 + BALL_RADIUS), ((0.0, -1.0), 1, 1.0 + BALL_RADIUS),
                              ((1.0, 0.0), 0, 5.0 - BALL_RADIUS)):
        states = run(env, (2.5, 1.5, 0.0, 0.0), [force] * 300)
        sign = force[axis]  # the ball never gets more than 3 cm past where it rests on the wall
        assert np.all(sign * (states[:, axis] - rest) < 0.03)
        assert abs(states[-1, axis] - rest) < 0.01 and abs(states[-1, 2 + axis]) < 1e-6
    # a slam at full speed penetrates the wall's margin by a little only
    slam = run(env, (3.0, 3.5, -VELOCITY_LIMIT, 0.0), [(-1.0, 0.0)] * 100)
    assert 1.0 + BALL_RADIUS - 0.05 < slam[:, 0].min() < 1.0 + BALL_RADIUS
    assert all(env.is_valid_state(tuple(s)) for s in slam)


# --- resets and states -------------------------------------------------------------------------

def test_reset_is_exact_and_history_free(env: ContinuousMazeEnv) -> None:
    obs, _ = env.reset(seed=0)
    assert env.get_state() == env.initial_state == (1.5, 1.5, 0.0, 0.0)
    state = (2.25, 3.75, 1.5, -2.0)
    obs, _ = env.reset(options={"state": state})
    assert env.get_state() == state and obs.tolist() == list(state) and env.step_count == 0
    rng = np.random.default_rng(4)
    for _ in range(20):
        s = (float(rng.uniform(1.1, 4.9)), float(rng.uniform(1.1, 4.9)), *rng.uniform(-3, 3, 2).tolist())
        env.reset(options={"state": s})
        np.testing.assert_allclose(env.get_state(), s, rtol=0, atol=1e-14)
    actions = [tuple(a) for a in rng.uniform(-1, 1, (100, 2))]
    first = run(env, state, actions)
    for _ in range(37):
        env.step((1.0, 1.0))
    np.testing.assert_array_equal(run(env, state, actions), first)
    assert env.set_state(state).tolist() == list(state) and env.get_state() == state


def test_invalid_states(env: ContinuousMazeEnv) -> None:
    for bad in ((0.5, 0.5, 0.0, 0.0), (5.5, 1.5, 0.0, 0.0), (-1.0, 2.0, 0.0, 0.0), (21.0, 2.0, 0.0, 0.0),
                (1.5, float("nan"), 0.0, 0.0), (1.5, 1.5, float("inf"), 0.0), (1.5, 1.5, 0.0),
                (1.5, 1.5, 0.0, True), "1.5 1.5 0 0"):
        assert not env.is_valid_state(bad), bad
        with pytest.raises(ParameterError):
            env.reset(options={"state": bad})
    assert not env.is_valid_state(None)
    for good in ((1.0, 1.0, 0.0, 0.0), (5.0, 2.5, 0.0, 0.0), (5.5, 2.0, 9.0, -9.0), (3.5, 7.5, 0.0, 0.0),
                 np.array([1.5, 1.5, 0.0, 0.0]), [1.5, 1.5, 0, 0]):
        assert env.is_valid_state(good), good
    with pytest.raises(ParameterError, match="initial_state"):
        ContinuousMazeEnv(initial_state=(0.5, 0.5, 0.0, 0.0))
    for kwargs in ({"max_steps": 0}, {"reward": "dense"}, {"layout": "nowhere"},
                   {"layout": "labyrinth", "rows": SMALL_ROWS}):
        with pytest.raises(ParameterError):
            ContinuousMazeEnv(**kwargs)


def test_pointmazes_goal_logic_never_runs(env: ContinuousMazeEnv) -> None:
    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("PointMaze's goal logic ran")

    e = ContinuousMazeEnv(max_steps=400)
    for name in ("reset", "step", "compute_reward", "compute_terminated", "compute_truncated", "update_goal",
                 "generate_target_goal", "generate_reset_pos", "add_xy_position_noise"):
        setattr(e.point_maze, name, forbidden)
    e.reset(seed=5)
    e.action_space.seed(5)
    for k in range(1, 401):
        _, reward, terminated, truncated, info = e.step(e.action_space.sample())
        assert reward == 0.0 and not terminated and not info["failure"]
        assert truncated == (k == 400)
    e.set_state((2.0, 2.0, 0.0, 0.0))
    assert e.get_state() == (2.0, 2.0, 0.0, 0.0)


# --- Gymnasium ---------------------------------------------------------------------------------

def test_check_env(env: ContinuousMazeEnv) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # velocities have no hard bound (contacts can throw the ball faster than PointMaze's clip),
        # so their bounds are infinite, as in PointMaze's own observation space
        warnings.filterwarnings("ignore", message=r".*Box observation space m\w+ value is -?infinity")
        check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.dtype == np.float64 and env.observation_space.shape == (4,)
    assert env.action_space.dtype == np.float32 and env.action_space.shape == (2,)
    assert env.action_space.low.tolist() == [-1, -1] and env.action_space.high.tolist() == [1, 1]


def test_registered_id_makes_the_continuous_labyrinth() -> None:
    made = gym.make(CONTINUOUS_LABYRINTH_ID, max_steps=5)
    assert CONTINUOUS_LABYRINTH_ID == "hlm/ContinuousLabyrinth-v0"
    base = made.unwrapped
    assert isinstance(base, ContinuousMazeEnv) and base.rows == labyrinth_rows()
    obs, _ = made.reset(seed=0)
    assert obs.tolist() == [1.5, 1.5, 0.0, 0.0]
    truncated = [made.step(np.array([0.5, 0.5], np.float32))[3] for _ in range(5)]
    assert truncated == [False] * 4 + [True]
    made.close()
    small = gym.make(CONTINUOUS_LABYRINTH_ID, layout="small_labyrinth")
    assert isinstance(small.unwrapped, ContinuousMazeEnv) and small.unwrapped.rows[0] == "##########"
    assert small.reset()[0].tolist() == [1.5, 1.5, 0.0, 0.0]


def test_registration_does_not_import_mujoco() -> None:
    code = ("import sys, learning.envs, gymnasium; "
            "assert 'hlm/ContinuousLabyrinth-v0' in gymnasium.registry; "
            "import learning.envs.point_maze; "
            "assert 'mujoco' not in sys.modules and 'gymnasium_robotics' not in sys.modules, 'imported'")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_missing_gymnasium_robotics(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gymnasium_robotics.envs.maze.point_maze", None)
    with pytest.raises(MissingDependencyError, match=r"hlm-toolkit\[continuous\]"):
        ContinuousMazeEnv()
    with pytest.raises(MissingDependencyError):
        PointMazeBatch(labyrinth_rows(), 2)


# --- the batch ---------------------------------------------------------------------------------

BATCH_STARTS = np.array([
    [1.5, 1.5, 0.0, 0.0], [4.85, 2.5, 3.0, -1.0], [5.5, 2.5, 7.0, -6.0], [10.5, 3.0, -4.0, 4.0],
    [1.2, 4.8, -5.0, 5.0], [14.5, 5.5, 0.0, 5.0], [12.0, 10.0, 1.0, 2.0], [18.5, 1.5, 6.0, -9.0],
])
"""Eight starts: three faster than PointMaze's velocity clip, one (row 4) driven into the corner of the
start room at full speed, one in a door."""


def test_batch_follows_single_environments() -> None:
    rows = labyrinth_rows()
    batch = PointMazeBatch(rows, 8)
    assert batch.dt == 0.01 and batch.frame_skip == 1
    envs = [ContinuousMazeEnv(rows, max_steps=10_000) for _ in range(8)]
    for e, s in zip(envs, BATCH_STARTS, strict=True):
        e.reset(options={"state": tuple(s)})
    batch.set_states(BATCH_STARTS)
    np.testing.assert_array_equal(batch.states(), BATCH_STARTS)
    rng = np.random.default_rng(6)
    worst = 0.0
    moved = np.zeros(8)
    closest_to_corner = 1.0
    for _ in range(200):
        actions = rng.uniform(-1.5, 1.5, (8, 2))  # some outside the disk
        out = batch.step(actions)
        single = np.array([e.step(a)[0] for e, a in zip(envs, actions, strict=True)])
        worst = max(worst, float(np.abs(out - single).max()))
        moved = np.maximum(moved, np.abs(out[:, :2] - BATCH_STARTS[:, :2]).max(axis=1))
        closest_to_corner = min(closest_to_corner, out[4, 0] - 1.0, 5.0 - out[4, 1])
        np.testing.assert_array_equal(batch.in_lava(out), [e.is_failure(s) for e, s in zip(envs, single,
                                                                                           strict=True)])
    assert worst <= 1e-9
    assert np.all(moved > 0.05)
    assert closest_to_corner < BALL_RADIUS + 0.005  # row 4 hit a wall
    np.testing.assert_array_equal(batch.states(), [e.get_state() for e in envs])


def test_batch_active_rows() -> None:
    rows = labyrinth_rows()
    batch = PointMazeBatch(rows, 8)
    np.testing.assert_array_equal(batch.states(), np.tile([1.5, 1.5, 0.0, 0.0], (8, 1)))
    batch.set_states(BATCH_STARTS)
    env = ContinuousMazeEnv(rows)
    rng = np.random.default_rng(7)
    a = rng.uniform(-1, 1, (50, 2, 2))
    expected = [run(env, tuple(BATCH_STARTS[r]), list(a[:, k])) for k, r in enumerate((3, 1))]
    for t in range(50):
        out = batch.step(a[t], active=[3, 1])
        np.testing.assert_array_equal(out[[3, 1]], [expected[0][t], expected[1][t]])
        np.testing.assert_array_equal(np.delete(out, [1, 3], axis=0), np.delete(BATCH_STARTS, [1, 3], axis=0))
    mask = np.zeros(8, dtype=bool)
    mask[5] = True
    before = batch.states()
    out = batch.step(np.zeros((1, 2)), active=mask)
    assert not np.array_equal(out[5], before[5])
    np.testing.assert_array_equal(np.delete(out, 5, 0), np.delete(before, 5, 0))
    batch.set_states(np.array([[2.5, 2.5, 0.0, 0.0]]), active=[0])
    assert batch.states()[0].tolist() == [2.5, 2.5, 0.0, 0.0]
    np.testing.assert_array_equal(batch.step(np.zeros((0, 2)), active=[]), batch.states())
    for actions, active in ((np.zeros((8, 2)), [1]), (np.zeros((2, 2)), [1, 1]), (np.zeros((1, 2)), [8]),
                            (np.zeros((1, 2)), [True]), (np.full((8, 2), np.nan), None)):
        with pytest.raises(ParameterError):
            batch.step(actions, active=active)
    with pytest.raises(ParameterError, match=r"bad rows \[0, 2\]"):
        batch.set_states(np.array([[0.5, 0.5, 0, 0], [1.5, 1.5, 0, 0], [3.5, 7.5, 0, 0]]), active=[0, 1, 2])
    with pytest.raises(ParameterError):
        PointMazeBatch(rows, 0)


# --- a hand controller -------------------------------------------------------------------------

def test_pd_controller_reaches_the_east_door(env: ContinuousMazeEnv) -> None:
    target = np.array([5.5, 2.5])
    obs, _ = env.reset()
    arrived = None
    for k in range(1, 301):
        obs, _, terminated, _, _ = env.step(clip_to_disk(2 * (target - obs[:2]) - obs[2:]))
        assert not terminated
        if np.linalg.norm(obs[:2] - target) <= 0.5 and np.linalg.norm(obs[2:]) <= 0.5:
            arrived = k
            break
    assert arrived is not None and 100 <= arrived <= 200  # 153 steps when measured
