"""One's own environment from the command line, end to end (README, "Your own environment").

The key-and-door gridworld of ``examples/keydoor.py`` goes through ``hlm-train`` as the README walks
it: trained with ``--env examples/keydoor.py:adapter`` to a certified 0.8, plotted, exported as a
library, and a new task made only of that library's subsystems met without training. Around it:
a run folder that names code never imports it unless the same ``--env`` is passed again (a resume,
an export, a plot with a planted spec whose file would leave a mark if it ran), bad specs are
exit 2 with a message naming them, and ``--env gym:FrozenLake-v1`` builds its MDP from
Gymnasium's table (the optima of ``models/frozen_lake.yaml``'s comment) and runs an iteration.
In-process (``hlm_cli.train.main``); about 45-60 s on one core, most of it the training.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

from hlm.errors import ParameterError
from hlm.io import load_model
from hlm_cli.check import main as check_main
from hlm_cli.train import main
from learning.adapters.user_env import code_spec, gym_adapter, same_spec
from learning.core.tasks import subsystem_tasks
from tests.conftest import MODELS, ROOT
from tests.test_own_env import OPTIMA, optimum

ENV = "examples/keydoor.py:adapter"
TRAIN = ["--threshold", "0.8", "--n-train", "2048", "--n-max", "40960", "--seed", "1"]
"""The training flags: seed 1 meets 0.8 after 4 iterations (8,192 steps) here; seeds 2-6 met it
after 10,240-16,384 steps."""
REFUSED = ("was trained on --env examples/keydoor.py:adapter; pass --env examples/keydoor.py:adapter "
           "to import it (a run folder names code but never runs it unasked)")
REUSE_MODEL = """\
version: 1
name: keydoor_reuse
initial: [0, 0, 0]
target: goal
threshold: 0.8
library:
  kd: LIB
subsystems:
  fetch_key: {from: kd}
  to_door: {from: kd}
  to_goal: {from: kd}
"""
"""A task made only of the exported library's route (no conditions of its own)."""


@pytest.fixture(scope="module")
def keydoor(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, object]]:
    """The walk-through's run and library (made once; the tests read them)."""
    tmp = tmp_path_factory.mktemp("keydoor")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)  # the README's relative paths
        run, lib = tmp / "run", tmp / "lib" / "keydoor.yaml"
        trained = main(["models/keydoor.yaml", "--env", ENV, "--out", str(run), "--quiet", *TRAIN])
        plotted = main(["plot", str(run), "--out", str(tmp / "plots")])
        exported = main(["export", str(run), "--env", ENV, "--out", str(lib)])
        yield {"tmp": tmp, "run": run, "lib": lib, "status": (trained, plotted, exported)}


def _last_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    return lines[-1] if lines else ""


def test_train_plot_export_on_ones_own_environment(keydoor: dict[str, object],
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert keydoor["status"] == (0, 0, 0)
    run, lib = Path(str(keydoor["run"])), Path(str(keydoor["lib"]))
    saved = json.loads((run / "state.json").read_text())
    assert saved["env"] == ENV and saved["world"] == "keydoor"
    assert saved["env_file"] == str((ROOT / "examples" / "keydoor.py").resolve())
    assert saved["status"] == "met"
    last = json.loads((run / "log.jsonl").read_text().splitlines()[-1])
    cert = last["certificate"]
    assert cert["kind"] == "exact" and cert["holds"] and cert["value"] >= 0.8
    assert last["route"] == ["fetch_key", "to_door", "to_goal"]
    assert "dead_end" not in last["route"] and last["steps"]["dead_end"] == 0
    plots = Path(str(keydoor["tmp"])) / "plots"
    assert {"task_success.png", "schedule.png", "specifications.png", "specifications.md"} <= {
        p.name for p in plots.iterdir()}
    text = lib.read_text()
    assert text.startswith("# Subsystem library exported with copies of its files (by hlm-train export")
    assert (lib.parent / "keydoor.files").is_dir()
    assert "hlm-train export" in text.splitlines()[0] and "export_library" in text.splitlines()[0]


def test_a_task_of_library_subsystems_is_met_without_training(
        keydoor: dict[str, object], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    lib = Path(str(keydoor["lib"]))
    model = lib.parent / "reuse.yaml"
    model.write_text(REUSE_MODEL.replace("LIB", lib.name))
    capsys.readouterr()
    assert check_main([str(model)]) == 0
    checked = capsys.readouterr().out
    assert "from library kd" in checked and "holds" in checked
    monkeypatch.chdir(ROOT)
    assert main([str(model), "--env", ENV, "--out", str(tmp_path / "reuse"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "met: after 0 iterations and 0 training steps" in out
    assert out.startswith("reused: fetch_key (fetch_key of ")
    assert "certificate: P(task) >= " in out
    # The same task on the world with slip 0.4 under the same name: the library's fingerprint
    # (the SHA-256 of the MDP it was trained on) is not this one's, so the reuse is refused.
    variant = tmp_path / "slippery.py"
    variant.write_text("from tests.test_env_identity import slipped\n\n\ndef adapter():\n"
                       "    return slipped(0.4)\n")
    assert main([str(model), "--env", f"{variant}:adapter", "--out", str(tmp_path / "slip"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "were trained on another environment" in err and "mdp_sha256" in err
    assert not (tmp_path / "slip").exists()


def test_a_run_folder_never_imports_code_unasked(keydoor: dict[str, object], tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    run = Path(str(keydoor["run"]))
    monkeypatch.chdir(ROOT)
    capsys.readouterr()
    # resume and export without --env: refused, saying what to pass
    assert main(["models/keydoor.yaml", "--out", str(run), "--resume"]) == 2
    assert _last_line(capsys.readouterr().err) == f"hlm-train: error: {run} {REFUSED}"
    assert main(["export", str(run), "--out", str(tmp_path / "x.yaml")]) == 2
    assert _last_line(capsys.readouterr().err) == f"hlm-train: error: {run} {REFUSED}"
    assert not (tmp_path / "x.yaml").exists()
    # another spec than the recorded one: refused, for plot too
    for argv in (["models/keydoor.yaml", "--out", str(run), "--resume", "--env", "gym:FrozenLake-v1"],
                 ["plot", str(run), "--env", "examples/frozen_lake.py:make", "--out", str(tmp_path)]):
        assert main(argv) == 2
        assert f"was trained on --env {ENV}, not --env " in capsys.readouterr().err
    # the same file named another way is the same spec; the recorded spec resumes the ended run
    assert same_spec(f"{ROOT}/examples/keydoor.py:adapter", ENV, str(ROOT / "examples" / "keydoor.py"))
    assert not same_spec(f"{ROOT}/examples/keydoor.py:other", ENV, str(ROOT / "examples" / "keydoor.py"))
    assert main(["models/keydoor.yaml", "--out", str(run), "--resume", "--env", ENV, "--quiet"]) == 0
    assert capsys.readouterr().out.startswith("met: ")

    # a planted spec whose file leaves a mark when it runs: never imported without --env
    planted = tmp_path / "planted"
    shutil.copytree(run, planted)
    mark = tmp_path / "ran"
    evil = tmp_path / "evil.py"
    evil.write_text(f"from pathlib import Path\nPath({str(mark)!r}).write_text('ran')\n"
                    "def adapter():\n    return None\n")
    state = json.loads((planted / "state.json").read_text())
    state["env"], state["env_file"] = f"{evil}:adapter", str(evil)
    (planted / "state.json").write_text(json.dumps(state))
    assert main(["models/keydoor.yaml", "--out", str(planted), "--resume"]) == 2
    assert main(["export", str(planted), "--out", str(tmp_path / "y.yaml")]) == 2
    assert main(["plot", str(planted), "--out", str(tmp_path / "plots")]) == 0  # reads only the log
    err = capsys.readouterr().err
    assert f"was trained on --env {evil}:adapter; pass --env {evil}:adapter to import it" in err
    assert not mark.exists()


def test_a_run_started_from_python_exports_with_the_code_passed(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """A run started from Python records no spec: its export needs --env, and the adapter made must
    have the recorded name."""
    from examples.keydoor import adapter
    from learning.core.config import ICRLConfig
    from learning.icrl.loop import ICRLRun

    monkeypatch.chdir(ROOT)
    run = ICRLRun.start(tmp_path / "py", "models/keydoor.yaml", adapter(), ICRLConfig(threshold=0.8))
    assert run.env_spec is None and json.loads((run.out / "state.json").read_text())["env"] is None
    lines = run.summary()
    assert lines[0].startswith("running: after 0 iterations and 0 training steps")
    assert lines[-1] == f"log: {run.out / 'log.jsonl'}"
    capsys.readouterr()
    assert main(["export", str(run.out), "--out", str(tmp_path / "a.yaml")]) == 2
    err = capsys.readouterr().err
    assert "was trained on 'keydoor', an environment passed from Python" in err
    assert "pass --env FILE.py:NAME or module:NAME of the code that makes it" in err
    other = tmp_path / "other.py"
    other.write_text("from dataclasses import replace\n\nfrom examples.keydoor import adapter as kd\n\n\n"
                     "def adapter():\n    return replace(kd(), name='keydoor-2')\n")
    assert main(["export", str(run.out), "--env", f"{other}:adapter", "--out", str(tmp_path / "b")]) == 2
    assert f"was trained on 'keydoor'; --env {other}:adapter makes 'keydoor-2'" in capsys.readouterr().err
    assert main(["export", str(run.out), "--env", ENV, "--out", str(tmp_path / "c.yaml")]) == 0
    assert (tmp_path / "c.yaml").is_file()


def test_bad_specs_are_located_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(ROOT)
    (tmp_path / "answer.py").write_text("def adapter():\n    return 42\n\nVALUE = 3\n")
    (tmp_path / "broken.py").write_text("raise RuntimeError('no such world')\n")
    cases = {
        "missing.py:adapter": "--env missing.py:adapter: no file missing.py",
        "examples/keydoor.py:nope": ("--env examples/keydoor.py:nope: examples/keydoor.py defines no "
                                     "'nope' (it defines KeyDoorEnv, adapter, outcomes, step_to)"),
        f"{tmp_path}/answer.py:adapter": (f"--env {tmp_path}/answer.py:adapter: adapter() returned an "
                                          "object of type int, not an EnvAdapter"),
        f"{tmp_path}/answer.py:VALUE": f"'VALUE' in {tmp_path}/answer.py is not a function",
        f"{tmp_path}/broken.py:adapter": "raised RuntimeError: no such world",
        "examples/keydoor.py": "--env examples/keydoor.py: a Python file needs :NAME",
        "no_such_module.sub:adapter": "--env no_such_module.sub:adapter: no module no_such_module.sub",
        "gym:NoSuchGame-v0": "--env gym:NoSuchGame-v0: ",
        "gym:Blackjack-v1": "BlackjackEnv has no transition table unwrapped.P",
        "keydor": "unknown environment 'keydor'",
    }
    for spec, message in cases.items():
        out = tmp_path / "out"
        assert main(["models/keydoor.yaml", "--env", spec, "--out", str(out)]) == 2, spec
        err = capsys.readouterr().err
        assert err.startswith("hlm-train: error: ") and message in err, (spec, err)
        assert not out.exists(), spec  # nothing written
    # the forms are told apart as the README says
    assert code_spec("examples/keydoor.py:adapter").kind == "file"  # type: ignore[union-attr]
    assert code_spec("examples.keydoor:adapter").kind == "module"  # type: ignore[union-attr]
    assert code_spec("gym:Taxi-v4").kind == "gym"  # type: ignore[union-attr]
    assert code_spec("models/small_maze_map.txt") is None  # an existing file: a map
    assert code_spec("point-maze") is None


def test_a_module_spec_imports_from_the_current_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """``--env examples.keydoor:adapter`` from the repository root is the file's adapter."""
    from learning.adapters.worlds import get_world

    monkeypatch.chdir(ROOT)
    world = get_world("examples.keydoor:adapter")
    assert world.name == "keydoor" and world.explicit_mdp() is not None
    with pytest.raises(ParameterError, match=re.escape("--env examples.keydoor:nothing: module "
                                                       "examples.keydoor defines no 'nothing'")):
        get_world("examples.keydoor:nothing")


def test_gym_frozen_lake_from_its_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = load_model(str(MODELS / "frozen_lake.yaml"))
    lake = gym_adapter("FrozenLake-v1", model)
    # failures: the holes (entered with done=True); the goal 15 is c's exit, a success
    assert lake.is_failure([5, 7, 11, 12, 15, 0]).tolist() == [True] * 4 + [False, False]
    mdp = lake.explicit_mdp()
    assert mdp is not None
    for task in subsystem_tasks(model):
        (entry,), (exit_state,) = task.entry_states, task.exit_states
        assert round(optimum(mdp, entry, exit_state, task.horizon), 4) == OPTIMA[task.name]
    with pytest.raises(ParameterError, match=re.escape("condition 'start': (0, 0, 0) is not a state of "
                                                       "gym:FrozenLake-v1 (integers 0 .. 15)")):
        gym_adapter("FrozenLake-v1", load_model(str(MODELS / "keydoor.yaml")))

    out = tmp_path / "lake"
    status = main([str(MODELS / "frozen_lake.yaml"), "--env", "gym:FrozenLake-v1", "--out", str(out),
                   "--n-train", "512", "--max-iterations", "1", "--quiet"])
    assert status == 1  # stopped after one iteration
    printed = capsys.readouterr().out
    assert printed.startswith("stopped: after 1 iterations and 512 training steps")
    assert "certificate: P(task) >= " in printed and "(exact: " in printed
    saved = json.loads((out / "state.json").read_text())
    assert saved["env"] == "gym:FrozenLake-v1" and saved["world"] == "gym:FrozenLake-v1"
    # a Gymnasium id runs no code of the folder's: it resumes without --env
    assert main([str(MODELS / "frozen_lake.yaml"), "--out", str(out), "--resume", "--max-iterations", "1",
                 "--quiet"]) == 1
    assert "after 2 iterations" in capsys.readouterr().out
