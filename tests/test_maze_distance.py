"""Path distance through a maze map (``learning.envs.maze_distance``), against hand-solved ways."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")

from hlm.errors import ParameterError
from learning.envs.maze_distance import PathDistance

from .conftest import MODELS

OCTILE = 1.0 / math.cos(math.pi / 8)  # the most eight directions overestimate a straight line
OPEN = ("#" * 12, *(["#" + "." * 10 + "#"] * 10), "#" * 12)
# a wall x in [3, 4], y in [1, 3] between (1.5, 1.5) and (5.5, 1.5); the way goes round its foot
WALL = ("#######",
        "#..#..#",
        "#..#..#",
        "#.....#",
        "#######")
# lava squares x in [1, 4], y in [2, 3] and x in [5, 8], y in [4, 5]: the way zigzags
LAVA = ("#########",
        "#.......#",
        "#LLL....#",
        "#.......#",
        "#....LLL#",
        "#.......#",
        "#########")


def test_in_the_open_it_is_the_straight_line_within_the_grid_error() -> None:
    d = PathDistance(OPEN, (1.5, 1.5))
    pts = np.random.default_rng(0).uniform(1.0, 11.0, size=(20_000, 2))
    euclid = np.hypot(pts[:, 0] - 1.5, pts[:, 1] - 1.5)
    got = d(pts)
    assert np.all(got >= euclid - 1e-12)
    assert np.all(got <= OCTILE * euclid + 2 * d.h)
    assert d([1.5, 1.5]) == 0.0 and d.at(1.5, 1.5) == 0.0
    # from a grid point along a grid row, column or diagonal the grid is exact
    on_grid = PathDistance(OPEN, (1.55, 1.55))
    assert float(on_grid([9.55, 1.55])) == pytest.approx(8.0, abs=1e-9)
    assert float(on_grid([5.55, 5.55])) == pytest.approx(4.0 * math.sqrt(2.0), abs=1e-9)


def test_around_a_wall_the_way_is_hand_solved() -> None:
    d = PathDistance(WALL, (5.5, 1.5))
    way = 2 * math.hypot(1.5, 1.5) + 1.0  # to the wall's foot (3, 3), along it to (4, 3), up again
    got = float(d([1.5, 1.5]))
    assert way <= got <= OCTILE * way + 2 * d.h
    assert got > 4.0 + 1.0  # well above the straight line through the wall


def test_lava_is_not_crossed() -> None:
    d = PathDistance(LAVA, (6.5, 5.5))
    # the straight line from (2.5, 1.5) crosses the upper lava; the taut way passes the upper
    # lava's corner (4, 2) and the lower lava's corner (5, 5)
    way = math.hypot(1.5, 0.5) + math.hypot(1.0, 3.0) + math.hypot(1.5, 0.5)
    got = float(d([2.5, 1.5]))
    assert way <= got <= OCTILE * way + 2 * d.h
    assert got > math.hypot(4.0, 4.0) + 0.5
    assert math.isinf(float(d([2.5, 2.5])))  # in lava: no free corner
    assert math.isinf(float(d([0.5, 0.5])))  # in a wall


def test_one_position_and_many_agree() -> None:
    d = PathDistance(WALL, (5.5, 1.5))
    pts = np.random.default_rng(1).uniform(1.0, 6.0, size=(500, 2))
    many = d(pts)
    one = np.array([d.at(float(x), float(y)) for x, y in pts])
    assert np.array_equal(np.isinf(many), np.isinf(one))
    fin = np.isfinite(many)
    assert np.allclose(many[fin], one[fin], rtol=0, atol=1e-12)


def test_a_target_off_the_floor_or_a_bad_resolution_is_an_error() -> None:
    with pytest.raises(ParameterError, match="not on the floor"):
        PathDistance(WALL, (3.5, 1.5))
    with pytest.raises(ParameterError, match="not on the floor"):
        PathDistance(LAVA, (2.5, 2.5))
    with pytest.raises(ParameterError, match="resolution"):
        PathDistance(OPEN, (1.5, 1.5), resolution=0.3)


def test_the_path_reward_goes_round_the_lava() -> None:
    from hlm.io import load_model
    from learning.adapters.worlds import continuous_world
    from learning.core.tasks import subsystem_tasks

    tasks = {t.name: t for t in subsystem_tasks(load_model(MODELS / "continuous_labyrinth.yaml"))}
    exit_c4 = tasks["c4"].exit_condition  # the lava room's lower door (5.5, 10.5)
    assert exit_c4 is not None
    paper = continuous_world("point-maze", reward="paper")
    path = continuous_world("point-maze", reward="path")
    assert continuous_world("point-maze").reward == "progress"  # the default
    start = (3.5, 5.5, 0.0, 0.0)  # c4's entry, the start room's south door
    straight = -math.hypot(2.0, 5.0)  # through the lava at x in [2, 5], y in [7, 8]
    assert paper.subtask_reward(start, start, exit_c4, False, False) == pytest.approx(straight, abs=1e-12)
    way = -float(PathDistance(paper.rows, (5.5, 10.5))([3.5, 5.5]))
    assert path.subtask_reward(start, start, exit_c4, False, False) == pytest.approx(way, abs=1e-12)
    assert way < straight - 0.3
    # at the exit and in lava both give the paper's +100 and -10,000
    assert path.subtask_reward(start, start, exit_c4, True, False) == 100.0
    assert path.subtask_reward(start, start, exit_c4, False, True) == -10_000.0


def test_progress_adds_up_to_the_way_gained_over_an_episode() -> None:
    pytest.importorskip("gymnasium_robotics", reason="needs gymnasium-robotics and MuJoCo")
    from hlm.io import load_model
    from learning.adapters.worlds import continuous_world
    from learning.core.tasks import subsystem_tasks
    from learning.estimation.subtask import SubtaskEnv

    world = continuous_world("point-maze", reward="progress")
    task = {t.name: t for t in subsystem_tasks(load_model(MODELS / "continuous_labyrinth.yaml"))}["c8"]
    env = SubtaskEnv.for_adapter(world, task, seed=3)
    way = PathDistance(world.rows, (16.5, 15.5))  # c8's exit, the right room's bottom door
    rng = np.random.default_rng(3)
    for _ in range(3):
        _, info = env.reset()
        start = info["entry_state"]
        total, steps, done = 0.0, 0, False
        while not done:
            _, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, size=2))
            total += float(reward)
            steps += 1
            done = terminated or truncated
        assert not info["is_success"] and steps == task.horizon  # random forces: no exit, no lava here
        end = info["state"]
        assert total == pytest.approx(float(way(start[:2])) - float(way(np.asarray(end[:2]))), abs=1e-9)


def test_an_exit_the_reward_cannot_measure_is_a_located_error_before_training(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.train import main

    text = (MODELS / "small_maze.yaml").read_text()
    # 'east' moved up into the corridor's top wall: the regions still load, but no way leads there
    assert "center: [4.5, 1.5]" in text
    (tmp_path / "m.yaml").write_text(text.replace("center: [4.5, 1.5]", "center: [4.5, 0.5]"))
    env = f"point-maze:{MODELS / 'small_maze_map.txt'}"
    for reward in ("progress", "path"):
        out = tmp_path / reward
        assert main([str(tmp_path / "m.yaml"), "--env", env, "--reward", reward, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "the model does not fit the environment" in err
        for sub in ("dash", "c1"):
            assert (f"exit condition 'east' of '{sub}', for the '{reward}' reward: the target (4.5, 0.5) "
                    "is not on the floor outside lava") in err
        assert "'c0'" not in err and not out.exists()


def test_an_exit_with_no_centre_over_the_position_is_a_located_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.train import main

    text = (MODELS / "small_maze.yaml").read_text()
    ball = "- {ball: [x, y], center: [4.5, 1.5], radius: 0.5}"
    assert text.count(ball) == 1
    # 'east' as the strip x in [4, 5] at any y: a region, but no centre to measure a distance to
    (tmp_path / "m.yaml").write_text(text.replace(ball, "- {box: [x], low: [4.0], high: [5.0]}"))
    env = f"point-maze:{MODELS / 'small_maze_map.txt'}"
    assert main([str(tmp_path / "m.yaml"), "--env", env, "--reward", "paper",
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert ("exit condition 'east' of 'c1', for the 'paper' reward: condition 'east' has no centre over "
            "the position [x, y], which the subsystem rewards measure distances to (") in err
    assert "leaves [y] unconstrained" in err and not (tmp_path / "r").exists()
    # the sparse reward measures no distance, so the same model trains
    assert main([str(tmp_path / "m.yaml"), "--env", env, "--reward", "sparse", "--out", str(tmp_path / "s"),
                 "--n-train", "512", "--rollouts", "8", "--composite-rollouts", "8", "--max-iterations", "1",
                 "--quiet"]) in (0, 1)
