"""The fast continuous scenario: ICRL on PointMaze (MuJoCo) end to end, with a route switch.

``models/small_maze.yaml`` on ``models/small_maze_map.txt``: a 4 m corridor, a one-leg route
('dash') whose 50-step horizon no policy can meet, and a two-leg route (c0, c1). The run starts
on 'dash', caps it once its training stalls, switches to c0 -> c1, and stops when the composed
system's end-to-end certificate (from its own rollouts from the initial state, valid over all
the run's looks) meets the threshold. The HLM certificate on region entry sets only bounds
averaged successes, and the records say so.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("gymnasium_robotics",
                    reason="needs gymnasium-robotics: pip install 'hlm-toolkit[continuous]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

from hlm_cli.train import main as hlm_train
from tests.conftest import MODELS

ARGS = ["--env", f"point-maze:{MODELS / 'small_maze_map.txt'}", "--n-train", "10240", "--rollouts", "100",
        "--composite-rollouts", "300", "--plateau", "1", "--restart", "off", "--confidence", "0.95",
        "--max-steps", "250000", "--quiet"]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path, list[dict[str, object]]]:
    out = tmp_path_factory.mktemp("continuous") / "run"
    status = hlm_train([str(MODELS / "small_maze.yaml"), "--out", str(out), *ARGS])
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    return status, out, records


def test_the_run_switches_route_and_certifies_the_composed_system(
        run: tuple[int, Path, list[dict[str, object]]]) -> None:
    status, _, records = run
    last = records[-1]
    assert status == 0 and last["status"] == "met"
    first = next(r for r in records if r.get("synthesis"))
    assert first["synthesis"]["route"] == ["dash"]  # type: ignore[index]
    assert last["route"] == ["c0", "c1"]
    assert last["caps"]["dash"]["reason"] == "plateau"  # type: ignore[index]
    e2e = last["end_to_end"]
    assert isinstance(e2e, dict) and e2e["holds"] and e2e["value"] >= 0.9
    assert e2e["confidence"] == 0.95 and e2e["look"] == last["iteration"] + 1  # type: ignore[operator]
    assert e2e["statement"].startswith("composed system: P(reach target from the initial state) >= ")
    cert = last["certificate"]
    assert isinstance(cert, dict) and cert["kind"] == "sampled"
    assert ("P(task) with c0, c1 averaged over entry states drawn uniformly from their entry regions"
            in cert["statement"])


def test_the_prediction_lies_in_the_measured_99_percent_interval(
        run: tuple[int, Path, list[dict[str, object]]]) -> None:
    _, _, records = run
    last = records[-1]
    lo, hi = last["measured"]["ci99"]  # type: ignore[index]
    assert lo <= last["predicted"] <= hi  # type: ignore[operator]
    assert last["measured"]["trials"] == 300  # type: ignore[index]


def test_estimates_of_region_subsystems_are_pooled_counts(
        run: tuple[int, Path, list[dict[str, object]]]) -> None:
    _, _, records = run
    last = records[-1]
    for name in ("dash", "c0", "c1"):
        assert last["entry_values"][name] == []  # type: ignore[index]
        ((k, n),) = last["counts"][name]  # type: ignore[index]
        assert n == 100 and last["estimates"][name] == k / n  # type: ignore[index]
    assert last["estimates"]["dash"] == 0.0  # type: ignore[index]


def test_a_resumed_run_repeats_the_uninterrupted_one(tmp_path: Path) -> None:
    """Two iterations in one go, and one then a resume for one more: the same records (wall times
    aside), the run folder keeping the map and the reward (``--reward sparse`` here)."""
    common = [str(MODELS / "small_maze.yaml"), "--env", f"point-maze:{MODELS / 'small_maze_map.txt'}",
              "--n-train", "1024", "--rollouts", "20", "--composite-rollouts", "20", "--reward", "sparse",
              "--quiet"]
    assert hlm_train([*common, "--out", str(tmp_path / "whole"), "--max-iterations", "2"]) == 1
    assert hlm_train([*common, "--out", str(tmp_path / "parts"), "--max-iterations", "1"]) == 1
    assert hlm_train([*common, "--out", str(tmp_path / "parts"), "--resume", "--max-iterations", "1"]) == 1

    def lines(run: str) -> list[dict[str, object]]:
        out = [json.loads(line) for line in (tmp_path / run / "log.jsonl").read_text().splitlines()]
        for r in out:
            del r["timings"], r["wall_time"]
        return out

    assert lines("parts") == lines("whole") and len(lines("whole")) == 3
    state = json.loads((tmp_path / "parts" / "state.json").read_text())
    assert state["world"] == "point-maze:small_maze_map.txt"
    assert state["world_settings"] == {"reward": "sparse"}


def test_deterministic_policies_on_deterministic_physics_certify_nothing(tmp_path: Path) -> None:
    """A composed rollout of a deterministic policy from the one initial state is one trajectory."""
    from learning.adapters.worlds import get_world
    from learning.core.config import ICRLConfig
    from learning.icrl.loop import ICRLRun, RunError

    world = get_world(f"point-maze:{MODELS / 'small_maze_map.txt'}")
    config = ICRLConfig(confidence=0.95, estimator="rollouts", deterministic=True)
    with pytest.raises(RunError, match="deterministic dynamics"):
        ICRLRun.start(tmp_path / "run", str(MODELS / "small_maze.yaml"), world, config)
    assert not (tmp_path / "run").exists()  # refused before anything is written
