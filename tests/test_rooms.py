"""DiRL's 16 rooms (learning/envs/rooms.py) against hand-computed steps, and the models of models/rooms/.

The rules (docs/rooms.md): room (r, c) is [10r, 10r+8] x [10c, 10c+8], walls 2 thick, doors span
relative coordinates 3 to 5; an action (a0, a1) moves by (a0 cos(a1 pi/2), a0 sin(a1 pi/2)) in
(y, x); a step whose segment leaves the free space crashes in place; episodes start uniformly in
[3, 5]^2 and last 180 steps.
"""

from __future__ import annotations

import math
import re
from itertools import pairwise
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from hlm.io import load_model
from learning.adapters.worlds import get_world
from learning.core.adapter import EnvAdapter
from learning.core.tasks import subsystem_tasks
from learning.envs import ROOMS_ID
from learning.envs.rooms import (
    BLOCKED_DOORS,
    CRASH_PENALTY,
    EXIT_BONUS,
    HORIZON,
    RoomsEnv,
    RoomsMap,
    RoomsWorld,
    all_doors,
    centre_box,
    rooms_world,
    segment_clear,
    segment_clear_sampled,
    step_states,
)

ROOT = Path(__file__).resolve().parent.parent
OPEN = RoomsMap.open()
BLOCKED = RoomsMap.open(BLOCKED_DOORS)


def action_for(dy: float, dx: float) -> np.ndarray:
    """The action whose displacement is (dy, dx) (dy >= 0): speed hypot, angle atan2(dx, dy)."""
    return np.array([math.hypot(dy, dx), math.atan2(dx, dy) / (math.pi / 2)])


def one_step(rooms: RoomsMap, y: float, x: float, action: np.ndarray) -> tuple[float, float, float]:
    out = step_states(rooms, np.array([[y, x, 0.0]]), np.asarray(action, dtype=np.float64))[0]
    return float(out[0]), float(out[1]), float(out[2])


def test_action_scaling() -> None:
    assert one_step(OPEN, 4.0, 4.0, np.array([1.0, 0.0])) == pytest.approx((5.0, 4.0, 0.0))  # a0 = 1: 1 unit
    assert one_step(OPEN, 4.0, 4.0, np.array([0.5, 1.0])) == pytest.approx((4.0, 4.5, 0.0))  # angle pi/2: x
    assert one_step(OPEN, 4.0, 4.0, np.array([-1.0, 0.0])) == pytest.approx((3.0, 4.0, 0.0))  # backwards
    y, x, _ = one_step(OPEN, 4.0, 4.0, np.array([1.0, 0.5]))  # angle pi/4
    assert (y, x) == pytest.approx((4.0 + math.sqrt(0.5), 4.0 + math.sqrt(0.5)))
    assert one_step(OPEN, 4.0, 4.0, np.array([3.0, 0.0])) == pytest.approx((5.0, 4.0, 0.0))  # clipped to 1


def test_a_step_into_a_wall_fails_and_leaves_the_position() -> None:
    assert one_step(OPEN, 7.5, 2.0, np.array([1.0, 0.0])) == (7.5, 2.0, 1.0)  # the wall below (0,0), x = 2
    assert one_step(OPEN, 2.0, 7.5, np.array([1.0, 1.0])) == (2.0, 7.5, 1.0)  # the wall right of (0,0)
    assert one_step(OPEN, 0.5, 4.0, np.array([-1.0, 0.0])) == (0.5, 4.0, 1.0)  # off the grid
    assert one_step(OPEN, 37.5, 4.0, np.array([1.0, 0.0])) == (37.5, 4.0, 1.0)  # the outer wall
    # the end lies in the door (8.3, 3.2) but the segment meets the face y = 8 at x = 2.78 < 3
    assert one_step(OPEN, 7.8, 2.5, action_for(0.5, 0.7)) == (7.8, 2.5, 1.0)
    crashed = step_states(OPEN, np.array([[7.5, 2.0, 1.0]]), np.array([-1.0, 0.0]))[0]
    assert crashed.tolist() == [7.5, 2.0, 1.0]  # a crashed state stays as it is


def test_a_step_through_a_door_span_succeeds() -> None:
    assert one_step(OPEN, 7.5, 4.0, np.array([1.0, 0.0])) == pytest.approx((8.5, 4.0, 0.0))  # into the door
    assert one_step(OPEN, 9.5, 4.0, np.array([1.0, 0.0])) == pytest.approx((10.5, 4.0, 0.0))  # into (1,0)
    assert one_step(OPEN, 4.0, 7.5, np.array([1.0, 1.0])) == pytest.approx((4.0, 8.5, 0.0))  # door to (0,1)
    # the span is closed: (7.75, 2.75) -> (8.25, 3.25) meets the face y = 8 at x = 3 exactly
    assert segment_clear(OPEN, np.array([[7.75, 2.75]]), np.array([[8.25, 3.25]])).tolist() == [True]
    assert segment_clear(OPEN, np.array([[7.75, 2.7]]), np.array([[8.25, 3.2]])).tolist() == [False]
    assert segment_clear(OPEN, np.array([[10.25, 2.75]]), np.array([[9.75, 3.25]])).tolist() == [True]
    assert one_step(OPEN, 8.5, 4.9, action_for(0.6, 0.0)) == pytest.approx((9.1, 4.9, 0.0))  # in the door


def test_blocked_doors_are_walls() -> None:
    assert set(all_doors()) - BLOCKED.doors == set(BLOCKED_DOORS)
    assert len(all_doors()) == 24 and len(BLOCKED.doors) == 20
    assert ((2, 3), (3, 3)) in BLOCKED.doors
    for (r, c), (r2, _) in BLOCKED_DOORS:
        if r2 == r + 1:  # a door below (r, c): step down through its middle
            y, x, move = 10.0 * r + 7.5, 10.0 * c + 4.0, np.array([1.0, 0.0])
        else:  # a door to the right
            y, x, move = 10.0 * r + 4.0, 10.0 * c + 7.5, np.array([1.0, 1.0])
        assert one_step(OPEN, y, x, move)[2] == 0.0
        assert one_step(BLOCKED, y, x, move) == (y, x, 1.0)
    assert one_step(BLOCKED, 27.5, 34.0, np.array([1.0, 0.0]))[2] == 0.0  # (2,3)-(3,3) kept


def test_segment_test_agrees_with_points_along_the_segment() -> None:
    rng = np.random.default_rng(7)
    for rooms in (OPEN, BLOCKED):
        starts = rng.uniform(0.0, 40.0, (20_000, 2))
        starts = starts[rooms.free(starts)][:1500]
        # many starts near walls and doors: a step from a random free point rarely meets one
        starts = np.concatenate([starts, np.array([[7.6, 3.1], [7.9, 4.9], [9.2, 3.05], [4.0, 8.95]])])
        ends = starts + rng.uniform(-0.7, 0.7, starts.shape)
        fast = segment_clear(rooms, starts, ends)
        slow = np.array([segment_clear_sampled(rooms, a, b) for a, b in zip(starts, ends, strict=True)])
        assert (fast == slow).all(), np.flatnonzero(fast != slow)
        assert 0 < int((~fast).sum()) < len(fast)


def test_start_distribution_and_horizon() -> None:
    env = RoomsEnv()
    starts = np.array([env.reset(seed=s)[0] for s in range(400)])
    assert (starts >= 3.0).all() and (starts <= 5.0).all()
    assert starts.min(axis=0) == pytest.approx([3.0, 3.0], abs=0.05)
    assert starts.max(axis=0) == pytest.approx([5.0, 5.0], abs=0.05)
    assert centre_box((0, 0)) == ((3.0, 3.0), (5.0, 5.0))
    assert centre_box((2, 3)) == ((23.0, 33.0), (25.0, 35.0))
    assert HORIZON == 180
    env.reset(seed=0)
    for t in range(1, HORIZON + 1):
        _, _, terminated, truncated, _ = env.step(np.zeros(2))  # a0 = 0 stays
        assert not terminated and truncated == (t == HORIZON)


def test_the_registered_environment_crashes_and_succeeds() -> None:
    env = gym.make(ROOMS_ID, blocked=True, goal_room=(0, 0))
    obs, _ = env.reset(seed=0, options={"state": (7.5, 14.0)})
    assert obs.tolist() == [7.5, 14.0]
    obs, reward, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))  # door (0,1)-(1,1)
    assert obs.tolist() == [7.5, 14.0] and terminated and info["failure"] and reward == 0.0
    env.reset(options={"state": (5.5, 4.0)})
    _, reward, terminated, _, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
    assert terminated and info["is_success"] and reward == 1.0
    with pytest.raises(Exception, match=re.escape("options['state']: expected (y, x) or (y, x, 0.0)")):
        env.reset(options={"state": (9.0, 1.0)})  # inside a wall


def test_world_adapter() -> None:
    world = get_world("rooms:blocked")
    assert world == rooms_world(blocked=True) and get_world("rooms") == rooms_world()
    model = load_model(str(ROOT / "models" / "rooms" / "spec1.yaml"))
    centre = model.conditions["centre_2_0"]
    states = np.array([[24.0, 4.0, 0.0], [24.0, 4.0, 1.0], [22.0, 4.0, 0.0]])
    assert world.contains(centre, states).tolist() == [True, False, False]
    assert world.is_failure(states).tolist() == [False, True, False]
    assert world.observe(states)[0].tolist() == pytest.approx([0.2, -0.8])
    drawn = np.asarray(world.sample_states(centre, 200, np.random.default_rng(0)))
    assert (drawn[:, 0] >= 23).all() and (drawn[:, 0] <= 25).all() and (drawn[:, 2] == 0).all()
    sim = world.simulator(2, 0)
    sim.reset(np.array([[7.5, 4.0, 0.0], [7.5, 2.0, 0.0]]))
    assert np.asarray(sim.step(np.array([[1.0, 0.0]]), np.array([1]))).tolist() == [[7.5, 2.0, 1.0]]
    env = world.make_env()
    obs = world.reset_to(env, (7.5, 4.0, 0.0), seed=0)
    assert obs.tolist() == pytest.approx([-0.625, -0.8])
    env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert world.state_of(env) == (8.5, 4.0, 0.0)
    # progress along the way around the walls: from (0,0) towards (2,0)'s centre, through the doors
    assert world.subtask_reward((7.5, 4.0, 0.0), (8.5, 4.0, 0.0), centre, False, False) == pytest.approx(1.0)
    assert world.subtask_reward((4.0, 7.0, 0.0), (4.0, 8.0, 0.0), centre, False, False) < 0
    assert world.subtask_reward((22.0, 4.0, 0.0), (23.5, 4.0, 0.0), centre, True, False) == EXIT_BONUS
    assert world.subtask_reward((7.5, 2.0, 0.0), (7.5, 2.0, 1.0), centre, False, True) == CRASH_PENALTY
    adapter: EnvAdapter = world
    assert isinstance(world, RoomsWorld) and world.deterministic_dynamics and adapter.explicit_mdp() is None


MODELS = sorted((ROOT / "models" / "rooms").rglob("spec*.yaml"))


def _room(name: str) -> tuple[int, int]:
    r, c = name.removeprefix("centre_").split("_")
    return int(r), int(c)


@pytest.mark.parametrize("path", MODELS, ids=lambda p: str(p.relative_to(ROOT)))
def test_models_fit_the_rooms(path: Path) -> None:
    model = load_model(str(path))
    blocked = path.parent.name == "blocked"
    rooms = BLOCKED if blocked else OPEN
    rooms_world(blocked).check_model(subsystem_tasks(model))
    for c in model.conditions.values():  # each condition is its room's centre box, crashed bounded to 0
        (ly, lx), (hy, hx) = centre_box(_room(c.name))
        assert c.region is not None
        inside = np.array([[ly, lx, 0.0], [hy, hx, 0.0], [(ly + hy) / 2, (lx + hx) / 2, 0.0]])
        outside = np.array([[ly - 0.01, lx, 0.0], [hy, hx + 0.01, 0.0], [ly, lx, 1.0]])
        assert c.region.contains(inside).all() and not c.region.contains(outside).any()
    avoids = {"s00_20": "centre_1_0", "s11_13": "centre_2_3", "s33_13": "centre_2_3"}  # DiRL's specs 1, 4
    for s in model.subsystems:  # neighbours, or two rooms apart with the room between them
        a, b = _room(s.entry[0]), _room(s.exit)
        assert a[0] == b[0] or a[1] == b[1], s.name
        apart = abs(a[0] - b[0]) + abs(a[1] - b[1])
        way = [a, ((a[0] + b[0]) // 2, (a[1] + b[1]) // 2), b] if apart == 2 else [a, b]
        assert apart in (1, 2) and {(min(u, v), max(u, v)) for u, v in pairwise(way)} <= rooms.doors, s.name
        assert s.avoid == avoids.get(s.name), s.name
        bends = s.avoid is not None and _room(s.avoid) in way  # the way goes around the avoided centre
        assert s.horizon == (30 if bends else 25 if apart == 2 else 15), s.name
    closed = {"s02_22", "s22_32", "s33_13", "s11_01"}  # their ways cross a door env 4 closes
    names = {s.name for s in model.subsystems}
    assert not (blocked and names & closed)


@pytest.mark.parametrize("path", MODELS, ids=lambda p: str(p.relative_to(ROOT)))
def test_hlm_check_synthesizes_every_spec(path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.check import main

    assert main([str(path), "--threshold", "0.9", "--synthesize"]) == 0
    out = capsys.readouterr().out
    assert "route:" in out
    if path.parent.name == "blocked" and path.name != "spec1.yaml":
        assert "s02_22" not in out.split("route:")[1]
    assert main([str(path), "--threshold", "0.9"]) == 2  # no figures: it says so
    assert "no success_prob, exact_values or rollouts" in capsys.readouterr().err
