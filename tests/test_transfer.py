"""Task transfer: subsystem libraries, model files that use them, verification without training, reuse.

The bundled library (models/transfer/lab.yaml) was exported from a trained run of the full
labyrinth; the transfer tasks (models/transfer/*.yaml) take subsystems from it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml

from hlm.build import build_hlm
from hlm.errors import HLMError, ModelValidationError
from hlm.io import dump_model, load_model, parse_model
from hlm.library import LIBRARY_FILE, library_data, load_library, parse_library, stamp_library_file
from hlm_cli.check import main as check
from hlm_cli.train import main as train
from learning.runs.run_folder import read_log
from verification.certify import certify_hlm

from .conftest import MODELS

torch.set_num_threads(1)
TRANSFER = MODELS / "transfer"
LIB = TRANSFER / "lab.yaml"
SMALL = str(MODELS / "small_labyrinth.yaml")
FAST = ["--n-train", "512", "--n-max", "1024", "--rollouts", "20", "--seed", "1", "--quiet"]


def check_json(path: Path | str, capsys: pytest.CaptureFixture[str], *flags: str) -> tuple[int, Any]:
    status = check([str(path), "--json", *flags])
    return status, json.loads(capsys.readouterr().out)


def copy_library(tmp_path: Path) -> Path:
    """The bundled library and the corridor task in a folder of their own."""
    shutil.copytree(TRANSFER, tmp_path / "transfer")
    return tmp_path / "transfer"


# -- the library format -----------------------------------------------------------------------


def test_the_bundled_library_round_trips_and_its_files_match_their_hashes() -> None:
    lib = load_library(LIB)
    assert list(lib.subsystems) == [f"c{i}" for i in range(12)]
    assert lib.environment["kind"] == "gridworld" and lib.environment["slip"] == 0.1
    lib.check_files(lib.subsystems)
    again = parse_library(yaml.safe_dump(library_data(lib)), str(LIB))
    assert library_data(again) == library_data(lib)
    c1 = lib.subsystems["c1"]
    assert c1.entry[0].states == ((1, 1, 0),) and c1.exit.states == ((5, 2, 1),)
    assert c1.figures.estimator == "exact" and c1.figures.exact_values[0][0] == (1, 1, 0)
    assert c1.figures.value == c1.figures.exact_values[0][1]


def test_a_task_from_the_library_answers_as_the_figures_written_out_by_hand(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """corridor.yaml ({from: lab}) and a model file with the library's figures typed in (read with
    plain YAML, not with the library reader) give the same verdict, value, route and certificate."""
    raw = yaml.safe_load(LIB.read_text())["subsystems"]
    conds: dict[str, Any] = {}
    subs: dict[str, Any] = {}
    for name in ("c1", "c3", "c8", "c10"):
        s = raw[name]
        conds.update(s["entry"])
        conds.update(s["exit"])
        subs[name] = {"entry": next(iter(s["entry"])), "exit": next(iter(s["exit"])),
                      "horizon": s["horizon"], "success_prob": s["figures"]["value"],
                      "max_success_prob": s["figures"]["value"],  # a stored policy is what it is
                      "exact_values": s["figures"]["exact_values"]}
    hand = tmp_path / "corridor_by_hand.yaml"
    hand.write_text(yaml.safe_dump({"version": 1, "name": "corridor", "initial": [1, 1, 0],
                                    "target": "corridor", "threshold": 0.95, "conditions": conds,
                                    "subsystems": subs}, sort_keys=False))
    flags = ("--confidence", "0.95", "--synthesize")
    status_lib, from_lib = check_json(TRANSFER / "corridor.yaml", capsys, *flags)
    status_hand, by_hand = check_json(hand, capsys, *flags)
    assert status_lib == status_hand == 0
    for key in ("check", "certificate", "synthesis"):
        a, b = from_lib[key], by_hand[key]
        a.pop("seconds", None), b.pop("seconds", None)
        assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True), key
    assert from_lib["certificate"]["kind"] == "exact"
    assert from_lib["certificate"]["value"] == pytest.approx(0.9530165, abs=1e-6)
    # and dump_model writes the same model out by value, which reads back to the same answers
    flat = tmp_path / "flat.yaml"
    flat.write_text(dump_model(load_model(TRANSFER / "corridor.yaml")))
    assert "library" not in yaml.safe_load(flat.read_text())
    assert check_json(flat, capsys, *flags)[1]["certificate"]["value"] == from_lib["certificate"]["value"]


def test_library_names_aliases_and_conditions_by_value(tmp_path: Path) -> None:
    """{from: lab, name: c3} takes c3 under another name; a library condition equal by value to one of
    the model's joins it (one HLM state), whatever either is called."""
    folder = copy_library(tmp_path)
    (folder / "alias.yaml").write_text(
        "version: 1\nlibrary: {lab: lab.yaml}\ninitial: [1, 1, 0]\ntarget: there\n"
        "conditions:\n  there: [[14, 5, 1]]\n"
        "subsystems:\n  first: {from: lab, name: c1}\n  fast_c3: {from: lab, name: c3}\n")
    model = load_model(folder / "alias.yaml")
    assert [s.name for s in model.subsystems] == ["first", "fast_c3"]
    assert model.subsystem("fast_c3").exit == "there"  # the library's right_door is 'there' by value
    assert set(model.conditions) == {"there", "start", "start_east_door"}
    assert model.subsystem("fast_c3").origin is not None and model.subsystem("fast_c3").origin.name == "c3"
    hlm = build_hlm(model)
    assert hlm.n_states == 4  # start, the east door, the target, failure
    cert = certify_hlm(hlm, 0.95)
    assert cert.kind == "exact" and cert.route == ("first", "fast_c3")


@pytest.mark.parametrize("change, message", [
    ("subsystems:\n  c1: {from: lib}\n", "unknown library 'lib'; did you mean 'lab'? (libraries: lab)"),
    ("subsystems:\n  c1: {from: lab, name: c13}\n", "has no subsystem 'c13'"),
    ("subsystems:\n  c1: {from: lab, horizon: 3}\n", "unknown key 'horizon'"),
])
def test_bad_library_references_exit_2(tmp_path: Path, change: str, message: str,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_library(tmp_path)
    bad = folder / "bad.yaml"
    bad.write_text("version: 1\nlibrary: {lab: lab.yaml}\ninitial: [1, 1, 0]\ntarget: start_east_door\n"
                   "conditions: {}\n" + change)
    assert check([str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hlm-check: error: ") and message in err and err.count("\n") == 1


def test_a_changed_or_missing_policy_file_is_refused(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_library(tmp_path)
    policy = next((folder / "lab.files").glob("c3.*.npz"))
    data = bytearray(policy.read_bytes())
    data[-1] ^= 1
    policy.write_bytes(bytes(data))
    assert check([str(folder / "corridor.yaml")]) == 2
    err = capsys.readouterr().err
    assert "SHA-256" in err and "changed after the library was written" in err and "c3" in err
    policy.unlink()
    assert check([str(folder / "corridor.yaml")]) == 2
    assert "cannot read policy file" in capsys.readouterr().err
    (folder / "lab.yaml").unlink()
    assert check([str(folder / "corridor.yaml")]) == 2
    assert "cannot read the subsystem library" in capsys.readouterr().err


def test_libraries_of_two_environments_are_refused_together(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    folder = copy_library(tmp_path)
    text = (folder / "lab.yaml").read_text()
    other = text.replace("slip: 0.1", "slip: 0.2")
    assert other != text
    (folder / "other.yaml").write_text(other)
    stamp_library_file(folder / "other.yaml")  # an honest library of another environment
    (folder / "two.yaml").write_text(
        "version: 1\nlibrary: {lab: lab.yaml, other: other.yaml}\ninitial: [1, 1, 0]\n"
        "target: right_door\nconditions: {}\nsubsystems:\n  c1: {from: lab}\n  c3: {from: other}\n")
    assert check([str(folder / "two.yaml")]) == 2
    assert "library 'other' was trained on another environment than library 'lab'" in \
        capsys.readouterr().err


def test_a_library_exit_partly_overlapping_an_entry_is_not_composable(tmp_path: Path) -> None:
    folder = copy_library(tmp_path)
    (folder / "overlap.yaml").write_text(
        "version: 1\nlibrary: {lab: lab.yaml}\ninitial: [3, 15, 1]\ntarget: done\n"
        "conditions:\n  part: [[1, 18, 0]]\n  done: [[2, 18, 0]]\n"
        "subsystems:\n  c9: {from: lab}\n  d: {entry: part, exit: done, horizon: 10}\n")
    with pytest.raises(ModelValidationError,
                       match=r"the exit set of 'c9' \('goal'\) partly overlaps the entry set of 'd'"):
        build_hlm(load_model(folder / "overlap.yaml"))


def test_exact_values_cover_only_the_states_they_were_computed_at(tmp_path: Path) -> None:
    """A subsystem whose exact values miss an entry state the new task may start it in gets no exact
    bound there; the certificate says so instead of using the other states' values."""
    text = ("version: 1\ninitial: [0]\ntarget: goal\nconditions:\n  a: [[0]]\n  b: [[0], [1]]\n"
            "  goal: [[2]]\n  mid: [[1]]\nsubsystems:\n"
            "  s: {entry: a, exit: mid, horizon: 5, exact_values: [{state: [0], value: 0.9}]}\n"
            "  t: {entry: b, exit: goal, horizon: 5, exact_values: [{state: [0], value: 0.99}]}\n")
    cert = certify_hlm(build_hlm(parse_model(text)), 0.95)
    assert cert.bound_of("s").scope == "exact" and cert.bound_of("s").lower == 0.9
    assert cert.bound_of("t").lower == 0.0 and cert.value == 0.0
    assert any("t: no exact value at entry state [1]" in n for n in cert.notes)
    full = text.replace("value: 0.99}]", "value: 0.99}, {state: [1], value: 0.98}]")
    cert = certify_hlm(build_hlm(parse_model(full)), 0.95)
    assert cert.bound_of("t").lower == 0.98 and cert.value == 0.98 and cert.route == ("t",)


# -- runs keep a library; export; reuse -------------------------------------------------------


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("small") / "run"
    assert train([SMALL, "--env", "small", "--out", str(out), *FAST, "--max-iterations", "2"]) == 1
    return out


def test_every_run_keeps_its_library_and_export_copies_it_with_its_files(
        small_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lib = load_library(small_run / LIBRARY_FILE)
    state = json.loads((small_run / "state.json").read_text())
    assert list(lib.subsystems) == ["a1", "a2", "b1", "b2", "b3"]
    for name, sub in lib.subsystems.items():
        progress = state["subsystems"][name]
        assert sub.policy is not None and sub.policy.file == progress["policy_file"]
        assert sub.trainer is not None and sub.trainer.file == progress["trainer_file"]
        assert sub.steps == progress["steps"] and sub.figures.value == progress["estimate"]
        assert [list(x) for x, _ in sub.figures.exact_values] == [x for x, _ in progress["entry_values"]]
    lib.check_files(lib.subsystems)
    assert train(["export", str(small_run), "--out", str(tmp_path / "lib.yaml"), "--rollouts", "30"]) == 0
    capsys.readouterr()
    exported = load_library(tmp_path / "lib.yaml")
    exported.check_files(exported.subsystems)
    assert all(Path(s.policy.path).parent == tmp_path / "lib.files"
               for s in exported.subsystems.values() if s.policy is not None)
    b1 = exported.subsystems["b1"].figures
    assert [r.trials for r in b1.rollouts] == [30] and b1.rollouts[0].state == (1, 1, 0)
    # a model using the exported library verifies without training, and its rollouts certify
    (tmp_path / "task.yaml").write_text(
        "version: 1\nlibrary: {small: lib.yaml}\ninitial: [1, 1, 0]\ntarget: east_door\n"
        "conditions: {}\nsubsystems:\n  b1: {from: small}\n")
    _, doc = check_json(tmp_path / "task.yaml", capsys, "--confidence", "0.9")
    assert doc["check"]["max_probability"] == pytest.approx(b1.value)
    assert doc["certificate"]["kind"] == "exact"
    # the run folder is left as it was
    assert json.loads((small_run / "state.json").read_text()) == state


def test_reuse_trains_nothing_when_the_library_meets_the_task(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "corridor"
    assert train([str(TRANSFER / "corridor.yaml"), "--env", "labyrinth", "--out", str(out), "--quiet",
                  "--confidence", "0.95"]) == 0
    assert "reused: c1 (c1 of" in capsys.readouterr().out
    log = read_log(out)
    assert len(log) == 1 and log[0]["status"] == "met" and log[0]["total_steps"] == 0
    assert set(log[0]["reused"]) == {"c1", "c3", "c8", "c10"}
    assert all(r["figures"] == "measured" for r in log[0]["reused"].values())
    assert log[0]["certificate"]["statement"].startswith("P(task) >= 0.953016 (exact")
    run_model = yaml.safe_load((out / "model.yaml").read_text())
    assert "library" not in run_model and set(run_model["subsystems"]) == {"c1", "c3", "c8", "c10"}
    assert sorted(p.name for p in (out / "policies").iterdir()) == [
        "c1.0000.npz", "c10.0000.npz", "c3.0000.npz", "c8.0000.npz"]


def test_reuse_by_value_trains_only_the_new_subsystem_and_resumes(
        small_run: Path, tmp_path: Path) -> None:
    """--reuse RUN: subsystems equal by value to the run's start from them (under any name); a new one
    trains; a run stopped and resumed gives the records of one that was not stopped."""
    task = tmp_path / "task.yaml"
    task.write_text(
        "version: 1\ninitial: [1, 1, 0]\ntarget: goal\nthreshold: 0.99\nconditions:\n"
        "  s: [[1, 1, 0]]\n  door: [[5, 2, 0]]\n  goal: [[8, 5, 1]]\nsubsystems:\n"
        "  first: {entry: s, exit: door, horizon: 50}\n  new: {entry: door, exit: goal, horizon: 40}\n")
    base = [str(task), "--env", "small", *FAST]
    assert train([*base, "--out", str(tmp_path / "whole"), "--reuse", str(small_run),
                  "--max-iterations", "2"]) == 1
    whole = read_log(tmp_path / "whole")
    assert set(whole[0]["reused"]) == {"first"} and whole[0]["reused"]["first"]["name"] == "b1"
    assert {r["trained"] for r in whole[1:]} <= {"first", "new"}
    b1 = load_library(small_run / LIBRARY_FILE).subsystems["b1"]
    assert whole[0]["estimates"]["first"] == b1.figures.value
    assert train([*base, "--out", str(tmp_path / "split"), "--reuse", str(small_run),
                  "--max-iterations", "1"]) == 1
    assert train([*base, "--out", str(tmp_path / "split"), "--resume", "--max-iterations", "1"]) == 1
    split = read_log(tmp_path / "split")

    def strip(r: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in r.items() if k not in ("wall_time", "timings")}
    assert [strip(r) for r in split] == [strip(r) for r in whole]


def test_reuse_on_another_environment_is_refused(small_run: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """A library trained with other dynamics (here: its record says slip 0.2) is refused, whether the
    model names it or --reuse does, before anything is written."""
    folder = copy_library(tmp_path)
    lib = folder / "lab.yaml"
    lib.write_text(lib.read_text().replace("slip: 0.1", "slip: 0.2"))
    stamp_library_file(lib)  # an honest library of another environment (an edit is refused otherwise)
    assert train([str(folder / "corridor.yaml"), "--env", "labyrinth", "--out", str(tmp_path / "x"),
                  "--quiet"]) == 2
    assert "its libraries were trained on another environment" in capsys.readouterr().err
    other = tmp_path / "other.yaml"
    other.write_text((small_run / LIBRARY_FILE).read_text().replace("slip: 0.1", "slip: 0.2"))
    stamp_library_file(other)
    assert train([SMALL, "--env", "small", "--out", str(tmp_path / "y"), "--quiet",
                  "--reuse", str(other)]) == 2
    assert "trained on another environment" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_reuse_of_a_missing_library_is_a_usage_error(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert train([SMALL, "--env", "small", "--out", str(tmp_path / "z"), "--quiet",
                  "--reuse", str(tmp_path / "nothing")]) == 2
    assert "no subsystem library there" in capsys.readouterr().err


def test_hlm_errors_name_the_library_file(tmp_path: Path) -> None:
    folder = copy_library(tmp_path)
    text = (folder / "lab.yaml").read_text().replace("horizon: 100", "horizon: 0", 1)
    (folder / "lab.yaml").write_text(text)
    with pytest.raises(HLMError, match=r"lab\.yaml.*horizon"):
        load_model(folder / "corridor.yaml")
