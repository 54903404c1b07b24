"""learning.runs.records and learning.runs.run_folder's log: typed records round-trip through their JSON with
the keys the previous version wrote; records of schema 1 (no ``schema`` key, and older ones
without the newest fields) still load; a newer schema is refused with the file and line; reading a
log imports neither torch, Stable-Baselines3 nor Gymnasium; no learning module imports one that
imports it back."""

from __future__ import annotations

import ast
import copy
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from learning.runs.records import SCHEMA, CertificateRecord, IterationRecord, LookRecord
from learning.runs.run_folder import LOG_FILE, RunError, read_log, read_records

from .conftest import ROOT

SCHEMA_1 = {  # as the previous version wrote it: no "schema" key
    "iteration": 4, "total_steps": 2048, "trained": "a2", "steps": {"a1": 0, "a2": 2048},
    "estimates": {"a1": 0.625, "a2": 0.125},
    "entry_values": {"a1": [[[1, 1, 0], 0.625]], "a2": [[[2, 5, 1], 0.125], [[3, 5, 1], 0.25]]},
    "counts": {"a1": [[25, 40]], "a2": [[5, 40], [10, 40]]},
    "caps": {"a2": {"cap": 0.125, "reason": "n_max"}},
    "lower": {"a1": 0.5, "a2": 0.125},
    "synthesis": {"status": "optimal", "spec": {"a1": 0.75, "a2": 0.75}, "route": ["a1", "a2"],
                  "predicted_at_spec": 0.5625},
    "route": ["a1", "a2"], "predicted": 0.078125, "measured_policy": "certificate",
    "plan": {"route": ["a1", "a2"], "predicted": 0.078125},
    "measured": {"successes": 3, "trials": 40, "rate": 0.075, "ci99": [0.01, 0.25], "steps": 900,
                 "max_steps": 200, "route_horizon": 70},
    "certificate": {"value": 0.0625, "route": ["a1", "a2"], "policy": [0, 1, None, None],
                    "lower": {"a1": 0.5, "a2": 0.125}, "confidence": 0.9,
                    "statement": "not certified: look 2 at 0.983333 gave P(task) >= 0.0625 < 0.5",
                    "holds": False, "look": {"index": 2, "confidence": 0.9833333333333333,
                                             "guide_value": 0.5078125},
                    "kind": "rollouts"},
    "status": "running", "timings": {"synthesis": 0.01, "train": 1.5, "evaluate": 0.2, "composite": 0.01},
    "wall_time": 12.5, "restarted": False,
}
"""A record of a rollout-certifying run at its second look."""


def older(record: dict[str, Any]) -> dict[str, Any]:
    """The record as releases before the newest fields wrote it."""
    out = copy.deepcopy(record)
    for key in ("measured_policy", "plan"):
        del out[key]
    for key in ("max_steps", "route_horizon"):
        del out["measured"][key]
    for key in ("policy", "look", "kind"):
        del out["certificate"][key]
    return out


def write_log(folder: Path, *lines: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / LOG_FILE).write_text("".join(line + "\n" for line in lines))
    return folder


def test_a_record_round_trips_with_the_previous_versions_keys_and_a_schema() -> None:
    record = IterationRecord.from_json(SCHEMA_1)
    assert record.certificate == CertificateRecord(
        value=0.0625, route=("a1", "a2"), policy=(0, 1, None, None), lower={"a1": 0.5, "a2": 0.125},
        confidence=0.9, statement=SCHEMA_1["certificate"]["statement"], holds=False,
        look=LookRecord(2, 0.9833333333333333, 0.5078125), kind="rollouts")
    assert record.entry_values["a2"] == (((2, 5, 1), 0.125), ((3, 5, 1), 0.25))  # states are tuples
    assert record.counts["a1"] == ((25, 40),) and record.caps["a2"].reason == "n_max"
    data = record.to_json()
    assert next(iter(data)) == "schema" and data["schema"] == SCHEMA == 2
    assert {k: v for k, v in data.items() if k != "schema"} == SCHEMA_1
    assert json.loads(json.dumps(data)) == data
    assert IterationRecord.from_json(json.loads(json.dumps(data))) == record


def test_message_and_restarted_are_written_only_where_they_apply() -> None:
    initial = {k: v for k, v in SCHEMA_1.items() if k != "restarted"}
    assert "restarted" not in IterationRecord.from_json(initial).to_json()
    assert "message" not in IterationRecord.from_json(SCHEMA_1).to_json()
    ended = IterationRecord.from_json({**initial, "status": "infeasible", "message": "why"})
    assert ended.message == "why" and ended.to_json()["message"] == "why"


def test_records_of_older_releases_load_without_the_newest_fields() -> None:
    record = IterationRecord.from_json(older(SCHEMA_1))
    assert record.measured_policy is None and record.plan is None
    assert (record.measured.max_steps, record.measured.route_horizon) == (None, None)
    assert record.certificate is not None
    assert (record.certificate.policy, record.certificate.look, record.certificate.kind) == ((), None, None)
    assert record.route == ("a1", "a2") and record.measured.successes == 3


def test_read_log_reads_both_schemas_and_ignores_a_torn_last_line(tmp_path: Path) -> None:
    new = IterationRecord.from_json(SCHEMA_1).to_json()
    folder = write_log(tmp_path / "run", json.dumps(SCHEMA_1), json.dumps(older(SCHEMA_1)), json.dumps(new),
                       '{"iteration": 5, "tot')
    log = read_log(folder)
    assert log == [SCHEMA_1, older(SCHEMA_1), new]
    typed = read_records(folder)
    assert typed[0] == typed[2] and typed[1].plan is None


def test_a_newer_schema_or_a_malformed_record_is_refused_with_its_line(tmp_path: Path) -> None:
    folder = write_log(tmp_path / "new", json.dumps(SCHEMA_1), json.dumps({**SCHEMA_1, "schema": 3}))
    with pytest.raises(RunError, match=re.escape(f"{folder / LOG_FILE}, line 2: record schema 3, this "
                                                 "version reads schemas 1, 2: read it with the")):
        read_log(folder)
    broken = {k: v for k, v in SCHEMA_1.items() if k != "measured"}
    folder = write_log(tmp_path / "broken", json.dumps(broken))
    assert read_log(folder) == [broken]  # the JSON reader does not check fields
    with pytest.raises(RunError, match=re.escape("line 1: malformed record (KeyError: 'measured')")):
        read_records(folder)
    with pytest.raises(RunError, match=re.escape("no log.jsonl; is this a run folder?")):
        read_log(tmp_path / "nothing")


def test_reading_a_log_imports_neither_torch_nor_stable_baselines3(tmp_path: Path) -> None:
    folder = write_log(tmp_path / "run", json.dumps(SCHEMA_1), json.dumps(older(SCHEMA_1)))
    code = (
        "import sys\n"
        "from learning.runs.run_folder import read_log, read_records\n"
        "import learning, learning.plots.figures\n"
        "from learning.plots.figures import specifications_markdown\n"
        "records = read_log(sys.argv[1])\n"
        "assert len(records) == 2 and len(read_records(sys.argv[1])) == 2\n"
        "assert 'route at' in specifications_markdown(records)\n"
        "heavy = [m for m in ('torch', 'stable_baselines3', 'gymnasium', 'matplotlib') if m in sys.modules]\n"
        "assert not heavy, heavy\n")
    proc = subprocess.run([sys.executable, "-c", code, str(folder)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr


def _imports(path: Path) -> set[str]:
    """Every ``learning`` module a file imports, at module level or inside functions, with its
    packages (importing ``learning.envs.labyrinth`` runs ``learning.envs`` first)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = ([node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level
                 else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
        for name in names:
            parts = name.split(".")
            out |= {".".join(parts[:i]) for i in range(1, len(parts) + 1) if parts[0] == "learning"}
    return out


def test_no_learning_module_imports_one_that_imports_it_back() -> None:
    graph = {}
    for path in (ROOT / "learning").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        graph[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = _imports(path)
    assert "learning.estimation.estimate" in graph and "learning.estimation.subtask" in graph
    for start in graph:
        seen: set[str] = set()
        todo = list(graph[start])
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo.extend(graph.get(m, ()))
        assert start not in seen, f"{start} imports a module that imports it back"
