"""Issue 28, item 2: an environment's identity is a checkable fingerprint.

An adapter with an explicit MDP is identified by the SHA-256 of its transitions
(:func:`verification.whitebox.mdp_sha256`: order-independent, probabilities exact); one without
by its declared ``identity()``, else by its name with a note. Libraries and run folders record
it; reusing a library of another environment, or resuming a run on one, is refused, naming both
fingerprints, unless the change is accepted: then every reused policy is measured on the new
environment and nothing is met on the library's figures.

The key-and-door example (examples/keydoor.py) trains its subsystem to_door to its optimum in
one iteration; the changed environment is the same world with slip 0.4 instead of 0.1, under the
same name. About 25 s on one core.
"""

from __future__ import annotations

import importlib.util
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

import torch

from hlm.library import LIBRARY_FILE, load_library, stamp_library_file
from hlm_cli.train import main as train
from learning.adapters.worlds import get_world
from learning.core.config import ICRLConfig, PPOConfig
from learning.core.tasks import subsystem_tasks
from learning.estimation.estimate import exact_values
from learning.icrl.library import (
    NAME_ONLY_NOTE,
    environment_identity,
    export_library,
    library_of,
    same_environment,
)
from learning.icrl.loop import ICRLRun
from learning.runs.run_folder import RunError, read_log
from tests.conftest import MODELS, ROOT
from verification.whitebox import explicit_mdp, mdp_sha256

torch.set_num_threads(1)
SMALL = str(MODELS / "small_labyrinth.yaml")
DOOR_TASK = """version: 1
name: to_the_door
initial: [0, 4, 1]
target: door
threshold: 0.9
conditions:
  key: [[0, 4, 1]]
  door: [[3, 2, 1]]
subsystems:
  to_door: {entry: key, exit: door, horizon: 8}
"""
"""The key-and-door example's to_door alone (optimum 0.95342 >= 0.9: one iteration meets it)."""


def keydoor() -> ModuleType:
    """examples/keydoor.py, imported from its path."""
    spec = importlib.util.spec_from_file_location("keydoor_example", ROOT / "examples" / "keydoor.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


KD = keydoor()


def outcomes(state: tuple[int, int, int], action: int, slip: float) -> dict[tuple[int, int, int], float]:
    """The example's next-state distribution with another slip probability."""
    out: dict[tuple[int, int, int], float] = {}
    for move, p in ((action, 1 - slip), ((action + 1) % 4, slip / 2), ((action + 3) % 4, slip / 2)):
        nxt = KD.step_to(state, move)
        out[nxt] = out.get(nxt, 0.0) + p
    return out


def slipped(slip: float) -> Any:
    """The example's adapter, under the same name, on a world that slips with probability ``slip``."""

    class SlipperyEnv(KD.KeyDoorEnv):  # type: ignore[misc, name-defined]
        def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
            dist = outcomes(self.state, int(action), slip)
            nexts = list(dist)
            self.state = nexts[int(self.np_random.choice(len(nexts), p=list(dist.values())))]
            at = self.state[:2]
            return KD.INDEX[self.state], float(at == KD.GOAL), at in (KD.GOAL, KD.LAVA), False, {}

    def mdp() -> Any:
        return explicit_mdp({s: {a: outcomes(s, a, slip) for a in range(4)} for s in KD.STATES
                             if s[:2] != KD.LAVA}, failure=[s for s in KD.STATES if s[:2] == KD.LAVA])

    return replace(KD.adapter(), make=SlipperyEnv, mdp=mdp)


def config(**kw: Any) -> ICRLConfig:
    settings: dict[str, Any] = dict(threshold=0.9, n_train=4096, n_max=40960, confidence=0.95, seed=0,
                                    ppo=PPOConfig(learning_rate=1e-3, ent_coef=0.01, train_horizon=None))
    return ICRLConfig(**{**settings, **kw})


@pytest.fixture(scope="module")
def door_library(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(the task, its run folder, the library exported from it): to_door trained on slip 0.1."""
    folder = tmp_path_factory.mktemp("keydoor")
    task = folder / "door.yaml"
    task.write_text(DOOR_TASK)
    run = ICRLRun.start(folder / "run", str(task), KD.adapter(), config())
    assert run.run() == "met"
    lib = export_library(run.library(), folder / "door_lib.yaml")
    return task, folder / "run", lib


# -- the fingerprint ------------------------------------------------------------------------------


def test_the_mdp_fingerprint_is_order_independent_and_exact() -> None:
    transitions = {s: {a: KD.outcomes(s, a) for a in range(4)} for s in KD.STATES if s[:2] != KD.LAVA}
    lava = [s for s in KD.STATES if s[:2] == KD.LAVA]
    digest = mdp_sha256(explicit_mdp(transitions, failure=lava))
    assert digest == mdp_sha256(KD.adapter().explicit_mdp())
    # the same MDP given in another order: states, actions and successors reversed
    backwards = {s: {a: dict(reversed(list(acts[a].items()))) for a in reversed(list(acts))}
                 for s, acts in reversed(list(transitions.items()))}
    assert mdp_sha256(explicit_mdp(backwards, failure=list(reversed(lava)))) == digest
    # one probability one float step off (and its partner, so that the row still sums to 1)
    nudged = {s: {a: dict(d) for a, d in acts.items()} for s, acts in transitions.items()}
    row = nudged[(0, 0, 0)][1]
    first, second = list(row)[:2]
    row[first] = float(np.nextafter(row[first], 1.0))
    row[second] = float(np.nextafter(row[second], 0.0))
    assert mdp_sha256(explicit_mdp(nudged, failure=lava)) != digest
    # another failure set: a lava state absorbs without counting as a failure
    assert mdp_sha256(explicit_mdp(transitions, failure=lava[1:])) != digest
    # another slip
    assert mdp_sha256(slipped(0.4).explicit_mdp()) != digest
    assert mdp_sha256(slipped(0.1).explicit_mdp()) == digest


@dataclass(frozen=True)
class Declared:
    """An adapter without an MDP that declares its version and parameters."""

    name: str = "declared"

    def explicit_mdp(self) -> None:
        return None

    def identity(self) -> dict[str, Any]:
        return {"version": "2.1", "slip": 0.25}


def test_identity_of_each_kind_of_adapter() -> None:
    adapter = KD.adapter()
    assert environment_identity(adapter) == {"kind": "adapter", "name": "keydoor",
                                             "mdp_sha256": mdp_sha256(adapter.explicit_mdp())}
    other = environment_identity(slipped(0.4))
    assert other["name"] == "keydoor" and not same_environment(other, environment_identity(adapter))
    assert environment_identity(Declared()) == {"kind": "adapter", "name": "declared", "version": "2.1",  # type: ignore[arg-type]
                                                "slip": 0.25}
    blind = replace(adapter, mdp=None)
    assert environment_identity(blind) == {"kind": "adapter", "name": "keydoor", "note": NAME_ONLY_NOTE}
    assert "nothing more is checked" in NAME_ONLY_NOTE
    assert same_environment({"kind": "adapter", "name": "keydoor"}, environment_identity(blind))
    # the gridworlds keep their record (map and slip), so that existing libraries still match
    assert environment_identity(get_world("small"))["kind"] == "gridworld"


def test_libraries_and_run_folders_record_the_fingerprint(door_library: tuple[Path, Path, Path]) -> None:
    _, run, lib = door_library
    here = environment_identity(KD.adapter())
    assert dict(load_library(lib).environment) == here
    assert dict(load_library(run / LIBRARY_FILE).environment) == here
    assert json.loads((run / "state.json").read_text())["environment"] == here


# -- reuse and resume on a changed environment ---------------------------------------------------


def short(env: dict[str, Any]) -> str:
    return env["mdp_sha256"][:12]


def test_reuse_of_a_library_of_another_environment_is_refused(
        door_library: tuple[Path, Path, Path], tmp_path: Path) -> None:
    task, _, lib = door_library
    old, new = environment_identity(KD.adapter()), environment_identity(slipped(0.4))
    with pytest.raises(RunError) as info:
        ICRLRun.start(tmp_path / "a", str(task), slipped(0.4), config(), reuse=library_of(lib))
    message = str(info.value)
    assert message.startswith(f"the reused library {lib} (--reuse) was trained on another environment")
    assert f"mdp_sha256 {short(old)}" in message and f"mdp_sha256 {short(new)}" in message
    assert "accept_env_change=True, hlm-train --accept-env-change" in message
    # a model that takes it with {from: LIB}: the error names the model file and its line
    model = tmp_path / "from.yaml"
    model.write_text(f"version: 1\nlibrary: {{door: {lib}}}\ninitial: [0, 4, 1]\ntarget: door\n"
                     "threshold: 0.9\nconditions: {}\nsubsystems:\n  to_door: {from: door}\n")
    with pytest.raises(RunError, match=re.escape(f"{model}, line 2 (library door: {lib}): its libraries "
                                                 "were trained on another environment")):
        ICRLRun.start(tmp_path / "b", str(model), slipped(0.4), config())
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_accepting_the_change_measures_every_reused_policy_on_the_new_environment(
        door_library: tuple[Path, Path, Path], tmp_path: Path) -> None:
    task, _, lib = door_library
    figure = load_library(lib).subsystems["to_door"].figures.estimate
    assert figure is not None and figure >= 0.9
    # on the environment it was trained on, the library meets the task without training
    same = ICRLRun.start(tmp_path / "same", str(task), KD.adapter(), config(), reuse=library_of(lib))
    assert same.history[0].status == "met" and same.history[0].estimates["to_door"] == figure
    assert same.reused["to_door"].comparable is True
    # on slip 0.4 it is measured there: far below the library's figure, and nothing is met
    world = slipped(0.4)
    run = ICRLRun.start(tmp_path / "new", str(task), world, config(), reuse=library_of(lib),
                        accept_env_change=True)
    first = run.history[0]
    sub = subsystem_tasks(run.model_spec)[0]
    here = exact_values(run.policies["to_door"], sub, world.explicit_mdp()).value  # type: ignore[arg-type]
    assert first.estimates["to_door"] == here < 0.9 <= figure
    assert first.status != "met" and first.certificate is not None and not first.certificate.holds
    assert first.certificate.value < 0.9
    reused = run.reused["to_door"]
    assert reused.library_value == figure and reused.comparable is False
    assert first.message is not None and "the change was accepted" in first.message
    assert json.loads((tmp_path / "new" / "state.json").read_text())["environment"] == \
        environment_identity(world)


def test_a_run_resumes_only_on_its_own_environment(door_library: tuple[Path, Path, Path]) -> None:
    _, run, _ = door_library
    with pytest.raises(RunError) as info:
        ICRLRun.resume(run, world=slipped(0.4), read_only=True)
    message = str(info.value)
    assert message.startswith(f"{run}: the run was trained on another environment")
    assert "--reuse" in message and "--accept-env-change" in message
    assert ICRLRun.resume(run, world=KD.adapter(), read_only=True).status == "met"


# -- the command line -------------------------------------------------------------------------------


FAST = ["--n-train", "512", "--n-max", "1024", "--rollouts", "20", "--seed", "1", "--quiet"]


def test_hlm_train_refuses_a_changed_environment_unless_accepted(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = ICRLRun.start(tmp_path / "src", SMALL, get_world("small"), ICRLConfig(
        n_train=512, n_max=1024, confidence=None, ppo=PPOConfig(observation="onehot", train_horizon=None)))
    other = tmp_path / "src" / "other.yaml"  # an honest library of the same map with slip 0.2
    other.write_text((source.out / LIBRARY_FILE).read_text().replace("slip: 0.1", "slip: 0.2"))
    stamp_library_file(other)
    base = [SMALL, "--env", "small", *FAST, "--reuse", str(other), "--max-iterations", "1"]
    assert train([*base, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "trained on another environment (kind gridworld, map_sha256 " in err and "slip 0.2" in err
    assert "--accept-env-change" in err and not (tmp_path / "x").exists()
    assert train([*base, "--out", str(tmp_path / "y"), "--accept-env-change"]) == 1
    out = capsys.readouterr().out
    assert "from another environment, not used" in out and "the change was accepted" in out
    log = read_log(tmp_path / "y")
    assert all(not r["comparable"] for r in log[0]["reused"].values())
    assert train([SMALL, "--out", str(tmp_path / "y"), "--resume", "--accept-env-change", "--quiet"]) == 2
    assert "--accept-env-change starts a run" in capsys.readouterr().err


def test_hlm_train_on_ones_own_changed_environment(door_library: tuple[Path, Path, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """``--env FILE.py:NAME`` of the same world with slip 0.4 under the same name: the reuse of the
    library trained at slip 0.1 exits 2; accepted, the policy is measured at slip 0.4."""
    task, _, lib = door_library
    variant = tmp_path / "slippery.py"
    variant.write_text("from tests.test_env_identity import slipped\n\n\ndef adapter():\n"
                       "    return slipped(0.4)\n")
    base = [str(task), "--env", f"{variant}:adapter", "--n-train", "512", "--quiet", "--reuse", str(lib),
            "--max-iterations", "1"]
    assert train([*base, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    old, new = environment_identity(KD.adapter()), environment_identity(slipped(0.4))
    assert (f"mdp_sha256 {short(old)}) than this one (kind adapter, name keydoor, mdp_sha256 "
            f"{short(new)})") in err
    assert not (tmp_path / "x").exists()
    assert train([*base, "--out", str(tmp_path / "y"), "--accept-env-change"]) == 1
    out = capsys.readouterr().out
    figure = load_library(lib).subsystems["to_door"].figures.estimate
    assert f"the library's figure {figure:.4f}, from another environment, not used" in out
    first = read_log(tmp_path / "y")[0]
    assert first["estimates"]["to_door"] < 0.9 and first["status"] != "met"


def test_the_name_only_note_is_no_part_of_the_identity_for_the_model_loader_either() -> None:
    """hlm.io compares a model's libraries with the same rule as reuse does."""
    from hlm.library import same_environment

    old = {"kind": "adapter", "name": "keydoor"}
    new = {**old, "note": "only the name is recorded"}
    assert same_environment(old, new) and same_environment(new, old)
    assert not same_environment(old, {**old, "name": "other"})
