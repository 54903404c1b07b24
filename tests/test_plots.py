"""learning.plots.figures and learning.plots.maze_picture: the figures of discrete and continuous runs.

The figure tests build a run folder from records (no training); one test trains a tiny continuous
run (a corridor of two subsystems, one iteration of 512 steps: about 15 s here) and draws its maze.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import pytest

from hlm.io import parse_model

CORRIDOR_MAP = "#######\n#.....#\n#######\n"
CORRIDOR = """\
version: 1
name: corridor
state: [x, y, vx, vy]
initial: [1.5, 1.5, 0.0, 0.0]
target: end
threshold: 0.9
conditions:
  start:
    region:
      - {ball: [x, y], center: [1.5, 1.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  middle:
    region:
      - {ball: [x, y], center: [3.5, 1.5], radius: 0.5}
      - {ball: [vx, vy], center: [0, 0], radius: 0.5}
  end:
    region:
      - {ball: [x, y, vx], center: [5.5, 1.5, 0], radius: 0.6}
      - {box: [vy], low: [-1], high: [1]}
subsystems:
  a: {entry: start, exit: middle, horizon: 300}
  b: {entry: middle, exit: end, horizon: 300}
"""


def png_size(path: Path) -> tuple[int, int]:
    """A PNG's width and height, from its header (and that it is a PNG at all)."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    width, height = struct.unpack(">II", head[16:24])
    return int(width), int(height)


def record(iteration: int, a: float, b: float, *, kind: str | None = "sampled", look: bool = False,
           end_to_end: float | None = None, holds: bool = False) -> dict[str, Any]:
    """A schema-2 record of a two-subsystem run (route a -> b) at these estimates."""
    value = a * b * 0.9
    data: dict[str, Any] = {
        "schema": 2, "iteration": iteration, "total_steps": 1000 * iteration,
        "trained": None if iteration == 0 else "ab"[iteration % 2 - 1],
        "steps": {"a": 500 * iteration, "b": 500 * iteration}, "estimates": {"a": a, "b": b},
        "entry_values": {"a": [], "b": []},
        "counts": {"a": [[int(100 * a), 100]], "b": [[int(100 * b), 100]]},
        "caps": {}, "lower": {"a": a * 0.95, "b": b * 0.95},
        "synthesis": None if iteration == 0 else {"status": "optimal", "spec": {"a": 0.95, "b": 0.95},
                                                  "route": ["a", "b"], "predicted_at_spec": 0.9025},
        "route": ["a", "b"], "predicted": a * b, "measured_policy": "certificate",
        "plan": {"route": ["a", "b"], "predicted": a * b},
        "measured": {"successes": int(100 * a * b), "trials": 100, "rate": a * b,
                     "ci99": [max(0.0, a * b - 0.1), min(1.0, a * b + 0.1)], "steps": 5000,
                     "max_steps": None, "route_horizon": 600},
        "certificate": None if kind is None else {
            "value": value, "route": ["a", "b"], "policy": [0, 1, None, None], "lower": {"a": a, "b": b},
            "confidence": 0.95, "statement": "...", "holds": holds,
            "look": {"index": 1, "confidence": 0.975, "guide_value": value} if look else None, "kind": kind},
        "status": "met" if holds else "running", "timings": {}, "wall_time": 1.0 * iteration,
    }
    if end_to_end is not None:
        data["end_to_end"] = {"value": end_to_end, "confidence": 0.95, "look": iteration + 1,
                              "level": 0.99, "successes": 90, "trials": 100, "holds": holds,
                              "statement": "composed system: ..."}
    return data


def fake_run(folder: Path, records: list[dict[str, Any]], world: str = "labyrinth") -> Path:
    """A run folder with only what the figures read: the log and the checkpoint's world and threshold."""
    folder.mkdir(parents=True)
    (folder / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records), encoding="utf-8")
    (folder / "state.json").write_text(json.dumps({"world": world, "config": {"threshold": 0.9}}),
                                       encoding="utf-8")
    return folder


SAMPLED_RUN = [record(0, 0.1, 0.2, end_to_end=0.01), record(1, 0.5, 0.2, end_to_end=0.05),
               record(2, 0.5, 1.0, end_to_end=0.4),
               record(3, 1.0, 1.0, look=True, end_to_end=0.93, holds=True)]


def test_figures_of_a_run_with_sampled_and_end_to_end_certificates(tmp_path: Path) -> None:
    from learning.plots.figures import plot_run

    run = fake_run(tmp_path / "run", SAMPLED_RUN)
    paths = plot_run(run, out=tmp_path / "plots")
    assert [p.name for p in paths] == ["task_success.png", "schedule.png", "specifications.png",
                                       "specifications.md"]
    for p in paths[:3]:
        assert p.stat().st_size > 1000 and min(png_size(p)) > 100
    assert "**0.950" in paths[3].read_text(encoding="utf-8")


def test_a_continuous_run_asked_for_no_trajectories_reads_only_its_log(tmp_path: Path) -> None:
    from learning.plots.figures import plot_run

    run = fake_run(tmp_path / "run", SAMPLED_RUN, world="point-maze:corridor.txt")
    paths = plot_run(run, out=tmp_path / "plots", trajectories=0)  # no policies: the maze would fail
    assert "maze.png" not in [p.name for p in paths] and len(paths) == 4


@pytest.mark.parametrize(("kinds", "words"), [
    (["sampled", "sampled"], "averaged over\nsampled entry states"),
    (["rollouts", "sampled"], "averaged over\nsampled entry states"),
    (["rollouts"], "from rollouts (certified at looks"),
    (["exact"], "exact values"),
    ([None], "certified lower bound"),
])
def test_the_certificate_line_is_labelled_by_its_kind(kinds: list[str | None], words: str) -> None:
    from learning.plots.figures import certificate_label

    records = [record(i, 0.5, 0.5, kind="exact") for i in range(len(kinds))]
    for r, kind in zip(records, kinds, strict=True):
        r["certificate"]["kind"] = kind
        if kind is None:
            del r["certificate"]["kind"]
    assert words in certificate_label(records)


def test_the_task_success_figure_draws_the_end_to_end_bound_where_records_have_it(tmp_path: Path) -> None:
    """Old records (schema 1 style: no kind, no end-to-end record) and partial end-to-end records draw."""
    from learning.plots.figures import plot_task_success

    records = [record(0, 0.1, 0.2, kind=None), record(1, 0.3, 0.2, end_to_end=0.02),
               record(2, 0.9, 0.9, kind="rollouts", look=True)]
    for i, r in enumerate(records):
        r["steps"] = {"a": i, "b": 0}
    out = plot_task_success(records, tmp_path / "t.png", threshold=None)
    assert out.stat().st_size > 1000
    one = plot_task_success(records[:1], tmp_path / "one.png", threshold=0.5)  # a single iteration
    assert one.stat().st_size > 1000


def test_position_shapes_of_balls_boxes_and_listed_states() -> None:
    from learning.plots.maze_picture import position_shape

    spec = parse_model(CORRIDOR)
    start = position_shape(spec.conditions["start"], 7.0, 3.0)
    assert start.discs == ((1.5, 1.5, 0.5),) and start.box == (0.0, 0.0, 7.0, 3.0) and start.bounded
    assert start.center == (1.5, 1.5) and start.top == 1.0
    end = position_shape(spec.conditions["end"], 7.0, 3.0)  # a ball over x, y, vx; a box on vy
    assert end.discs == ((5.5, 1.5, 0.6),) and end.box == (0.0, 0.0, 7.0, 3.0)
    assert end.top == pytest.approx(0.9)
    listed = parse_model(
        "version: 1\nname: l\ninitial: [0, 1, 0, 0]\ntarget: t\n"
        "conditions:\n  s: [[0, 1, 0, 0]]\n  t: [[2, 1, 0, 0], [3, 1, 0, 0]]\n"
        "subsystems:\n  a: {entry: s, exit: t, horizon: 5}\n")
    shape = position_shape(listed.conditions["t"], 7.0, 3.0)
    assert shape.points == ((2.0, 1.0), (3.0, 1.0)) and shape.center == (2.0, 1.0) and shape.top == 1.0
    speed = parse_model(CORRIDOR.replace("{ball: [x, y], center: [1.5, 1.5], radius: 0.5}",
                                        "{box: [y], low: [1], high: [2]}"))
    only_y = position_shape(speed.conditions["start"], 7.0, 3.0)
    assert only_y.discs == () and only_y.box == (0.0, 1.0, 7.0, 2.0) and only_y.center == (3.5, 1.5)


def test_draw_maze_of_a_scene_without_a_run(tmp_path: Path) -> None:
    """Walls, lava, a goal cell, every outcome's colour; no torch needed."""
    from learning.plots.maze_picture import MazeScene, draw_maze

    spec = parse_model(CORRIDOR)
    scene = MazeScene(
        rows=("#######", "#..L.G#", "#######"), conditions=dict(spec.conditions),
        subsystems=tuple((s.name, tuple(s.entry), s.exit) for s in spec.subsystems), target="end",
        initial=(1.5, 1.5, 0.0, 0.0), route=("a", "b"),
        paths=(((1.5, 1.5, 0, 0), (3.5, 1.5, 0, 0), (5.5, 1.5, 0, 0)), ((1.5, 1.5, 0, 0), (3.4, 1.5, 0, 0)),
               ((1.5, 1.5, 0, 0), (2.5, 1.2, 0, 0)), ((1.5, 1.5, 0, 0), (2.0, 1.5, 0, 0))),
        outcomes=("goal", "failure", "horizon", "cycle"), title="a corridor")
    out = draw_maze(scene, tmp_path / "maze.png")
    assert out.stat().st_size > 1000 and min(png_size(out)) > 100


@pytest.fixture(scope="module")
def corridor_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A continuous run of one iteration of 512 steps on a corridor (hlm-train, as a user makes it)."""
    pytest.importorskip("gymnasium_robotics")
    from hlm_cli.train import main

    folder = tmp_path_factory.mktemp("corridor")
    (folder / "corridor.txt").write_text(CORRIDOR_MAP, encoding="utf-8")
    (folder / "corridor.yaml").write_text(CORRIDOR, encoding="utf-8")
    out = folder / "run"
    assert main([str(folder / "corridor.yaml"), "--env", f"point-maze:{folder / 'corridor.txt'}",
                 "--out", str(out), "--n-train", "512", "--rollouts", "8", "--composite-rollouts", "8",
                 "--confidence", "0.95", "--max-iterations", "1", "--quiet"]) in (0, 1)
    return out


def test_plots_of_a_continuous_run_with_its_maze(corridor_run: Path, tmp_path: Path) -> None:
    from learning.plots.figures import plot_run

    log = (corridor_run / "log.jsonl").read_text(encoding="utf-8")
    paths = plot_run(corridor_run, out=tmp_path, trajectories=5)
    assert [p.name for p in paths] == ["task_success.png", "schedule.png", "specifications.png",
                                       "specifications.md", "hlm.png", "maze.png"]
    for p in paths:
        assert p.exists() and p.stat().st_size > 0
    for p in (*paths[:3], *paths[4:]):
        assert min(png_size(p)) > 100
    assert (corridor_run / "log.jsonl").read_text(encoding="utf-8") == log  # drawn read-only
    records = [json.loads(line) for line in log.splitlines()]
    assert all(r["certificate"]["kind"] == "sampled" and r.get("end_to_end") for r in records)


def test_the_maze_trajectories_start_at_the_initial_state(corridor_run: Path) -> None:
    from learning.plots.maze_picture import composed_scene

    scene = composed_scene(corridor_run, n_paths=6, seed=3)
    assert len(scene.paths) == len(scene.outcomes) == 6
    assert scene.initial == (1.5, 1.5, 0.0, 0.0) and scene.route == ("a", "b")
    for states, outcome in zip(scene.paths, scene.outcomes, strict=True):
        assert states[0] == scene.initial and len(states) >= 2
        assert outcome in ("goal", "failure", "horizon", "no subsystem", "cycle", "steps")
        if outcome == "goal":
            x, y = states[-1][:2]
            assert (x - 5.5) ** 2 + (y - 1.5) ** 2 <= 0.6**2 + 1e-9
        # the ball's centre stays on the corridor's floor
        assert all(1.0 <= s[0] <= 6.0 and 1.0 <= s[1] <= 2.0 for s in states)
    assert scene.rows == tuple(CORRIDOR_MAP.split())
    assert set(scene.conditions) == {"start", "middle", "end"} and scene.target == "end"
    assert "route a -> b" in scene.title
    again = composed_scene(corridor_run, n_paths=6, seed=3)
    assert again.paths == scene.paths  # the seed fixes the rollouts


def test_hlm_train_plot_draws_the_maze_and_checks_its_flags(corridor_run: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    from hlm_cli.train import main

    assert main(["plot", str(corridor_run), "--out", str(tmp_path), "--trajectories", "3",
                 "--seed", "1"]) == 0
    printed = capsys.readouterr().out.split()
    assert printed[-1] == str(tmp_path / "maze.png") and (tmp_path / "maze.png").stat().st_size > 0
    assert main(["plot", str(corridor_run), "--out", str(tmp_path / "none"), "--trajectories", "0"]) == 0
    assert not (tmp_path / "none" / "maze.png").exists()
    assert main(["plot", str(corridor_run), "--trajectories", "-1"]) == 2
    assert "--trajectories: expected an integer >= 0, found -1" in capsys.readouterr().err
