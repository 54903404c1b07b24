"""Issue 22: verdicts a user can trust (items 2 and 3 of "Why", point 5 of "What to build").

Item 2: a library's figures never become a certificate by themselves: ``hlm-train`` measures a
reused subsystem's policy before its figures certify anything, and ``hlm-check`` says which
figures are a library's own. Item 3: "met" means every certificate the run requires meets the
model's threshold T; an end-to-end threshold adds a requirement and never replaces T. Point 5:
anything unexpected exits 2 with one line (``--debug``: the traceback), never 1.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any, SupportsFloat

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("stable_baselines3",
                    reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'")

import gymnasium as gym
import torch

from hlm.library import dump_library, load_library
from hlm_cli.check import main as check
from hlm_cli.train import main as train
from hlm_cli.train import verdict_line
from learning.core.adapter import GymAdapter
from learning.core.config import ICRLConfig
from learning.icrl.loop import ICRLRun
from learning.runs.run_folder import read_log
from learning.training.train import PPOConfig

from .conftest import MODELS

torch.set_num_threads(1)
TRANSFER = MODELS / "transfer"
FAST = ["--n-train", "512", "--n-max", "1024", "--rollouts", "20", "--seed", "1", "--quiet"]


# -- item 2: a library's figures become an "exact" certificate -----------------------------------


def swapped_library(tmp_path: Path) -> Path:
    """The bundled library and tasks copied to tmp_path, with c3's policy the genuine file of c2
    (its true SHA-256, so every hash checks) and c3's figures left as they were."""
    folder = tmp_path / "transfer"
    shutil.copytree(TRANSFER, folder)
    lib = load_library(folder / "lab.yaml")
    c2, c3 = lib.subsystems["c2"], lib.subsystems["c3"]
    assert c2.policy is not None and c3.figures.value is not None and c3.figures.value > 0.99
    tampered = replace(lib, subsystems={**lib.subsystems, "c3": replace(c3, policy=c2.policy)})
    (folder / "lab.yaml").write_text(dump_library(tampered))
    again = load_library(folder / "lab.yaml")
    again.check_files(again.subsystems)  # every file is genuine and matches its hash
    return folder


def test_item2_hlm_train_measures_a_reused_policy_before_it_certifies(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Item 2: corridor.yaml from a library whose c3 points at c2's genuine policy file: the run
    measures the policy it loaded, certifies from that (far below the library's 0.953016) and
    does not exit 0."""
    folder = swapped_library(tmp_path)
    out = tmp_path / "run"
    status = train([str(folder / "corridor.yaml"), "--env", "labyrinth", "--out", str(out),
                    "--confidence", "0.95", "--max-iterations", "1", *FAST])
    printed = capsys.readouterr().out
    assert status == 1
    assert "0.953016" not in printed
    first = read_log(out)[0]
    assert first["reused"]["c3"]["figures"] == "measured"
    assert first["estimates"]["c3"] < 0.5  # c2's policy, measured on c3's task
    assert first["certificate"]["value"] < 0.5 and first["status"] != "met"
    assert first["reused"]["c3"]["library_value"] == pytest.approx(0.9975341570831872)


def test_item2_a_genuine_library_still_certifies_from_values_the_run_measured(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Item 2: the untampered library's policies, measured by the run, give the library's values
    (the same exact computation), so the corridor task is certified at iteration 0 as before."""
    out = tmp_path / "run"
    assert train([str(TRANSFER / "corridor.yaml"), "--env", "labyrinth", "--out", str(out),
                  "--confidence", "0.95", *FAST]) == 0
    capsys.readouterr()
    (first,) = read_log(out)
    assert all(r["figures"] == "measured" for r in first["reused"].values())
    assert first["certificate"]["statement"].startswith("P(task) >= 0.953016 (exact")


# -- item 3: "met" below the model's threshold ---------------------------------------------------


class Walk(gym.Env[np.ndarray, np.int64]):
    """x on a line; action 1 moves it +1 with probability 1/2, action 0 leaves it."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 100.0, (1,), np.float64)
        self.action_space = gym.spaces.Discrete(2)
        self.x = 0.0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        return np.array([self.x]), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        if int(action) == 1 and self.np_random.random() < 0.5:
            self.x += 1.0
        return np.array([self.x]), 0.0, False, False, {}


def _put(env: Any, state: Any, seed: int | None) -> np.ndarray:
    env.reset(seed=seed)
    env.unwrapped.x = float(state[0])
    return np.array([env.unwrapped.x])


WALK = GymAdapter(name="walk", make=Walk, start=_put, read_state=lambda env: (float(env.unwrapped.x),),
                  observe_states=lambda states: np.asarray(states, dtype=np.float64).reshape(-1, 1))
REGION_MODEL = """\
version: 1
name: walk
state: [x]
initial: [0.0]
target: far
threshold: 0.99
conditions:
  near: {region: [{box: x, low: -0.5, high: 0.5}]}
  far: {region: [{box: x, low: 1.5, high: 100.0}]}
subsystems:
  c0: {entry: near, exit: far, horizon: 10}
"""
"""A region model whose untrained policy (each action half the time) reaches the exit in about
3/4 of the rollouts: an end-to-end bound well above 0.2 and well below the threshold 0.99."""
WALK_CONFIG = ICRLConfig(
    threshold=0.99, n_train=256, n_max=512, n_rollouts=100, composite_rollouts=300,
    estimator="rollouts", confidence=0.95, end_to_end_threshold=0.2, deterministic=False, seed=0,
    plateau_patience=None, restart_patience=None, plateau_restart=False,
    ppo=PPOConfig(n_envs=1, train_horizon=None))


def test_item3_an_end_to_end_threshold_never_replaces_the_models_threshold(tmp_path: Path) -> None:
    """Item 3: on a region model (threshold 0.99) with --confidence 0.95 --end-to-end-threshold 0.2,
    an end-to-end bound between 0.2 and 0.99 is not "met"."""
    model = tmp_path / "walk.yaml"
    model.write_text(REGION_MODEL)
    run = ICRLRun.start(tmp_path / "run", str(model), WALK, WALK_CONFIG)
    first = run.history[0]
    assert first.end_to_end is not None and 0.2 <= first.end_to_end.value < 0.99
    status = run.run(max_iterations=1)
    assert status != "met" and run.status != "met"
    assert all(r.status != "met" for r in run.history)


def test_item3_the_summary_names_every_threshold_it_checked(tmp_path: Path) -> None:
    """Item 3: the verdict line names T and the end-to-end threshold, and says "not met" while the
    end-to-end bound is below T though above the end-to-end threshold."""
    model = tmp_path / "walk.yaml"
    model.write_text(REGION_MODEL)
    run = ICRLRun.start(tmp_path / "run", str(model), WALK, WALK_CONFIG)
    record = run.history[0]
    assert record.checks is not None
    assert [(c.what, c.against, c.threshold, c.holds) for c in record.checks] == [
        ("end-to-end bound", "T", 0.99, False), ("end-to-end bound", "end-to-end threshold", 0.2, True)]
    line = verdict_line(record.to_json())
    assert line.startswith("not met: end-to-end bound ") and "< T = 0.99" in line
    assert ">= the end-to-end threshold 0.2" in line
    assert record.end_to_end is not None and not record.end_to_end.holds
    met = {**record.to_json(), "checks": [{**c, "holds": True} for c in record.to_json()["checks"]]}
    assert verdict_line(met).startswith("met: end-to-end bound ")


def test_item2_hlm_check_says_the_figures_are_the_librarys_own(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Item 2: hlm-check on a model taking figures from a library names the library, its file and
    hash, and says that it measured none of them, in text and in JSON."""
    corridor = TRANSFER / "corridor.yaml"
    digest = hashlib.sha256((TRANSFER / "lab.yaml").read_bytes()).hexdigest()
    assert check([str(corridor), "--confidence", "0.95"]) == 0
    text = capsys.readouterr().out
    line = next(x for x in text.splitlines() if x.startswith("figures of "))
    assert line.startswith("figures of c1, c3, c8, c10 from library lab (")
    assert "lab.yaml" in line and digest in line
    assert line.endswith("the library's own, not measured by this command")
    assert check([str(corridor), "--confidence", "0.95", "--json"]) == 0
    (lib,) = json.loads(capsys.readouterr().out)["libraries"]
    assert lib["name"] == "lab" and lib["subsystems"] == ["c1", "c3", "c8", "c10"]
    assert lib["sha256"] == digest and lib["statement"] == line
    content_digest = getattr(load_library(TRANSFER / "lab.yaml"), "digest", None)
    if content_digest is not None:  # hlm.library's digest over the library's figures
        assert lib["digest"] == content_digest and f"digest {content_digest}" in line
    plain = tmp_path / "plain.yaml"
    plain.write_text("version: 1\ninitial: [0]\ntarget: b\nconditions: {a: [[0]], b: [[1]]}\n"
                     "subsystems:\n  s: {entry: a, exit: b, horizon: 3, success_prob: 0.5}\n")
    assert check([str(plain), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["libraries"] == []
    assert check([str(plain)]) == 0
    assert "figures of" not in capsys.readouterr().out


# -- point 5: exit status 2 for anything unexpected ----------------------------------------------

CORRIDOR = str(TRANSFER / "corridor.yaml")


def _raise(exc: BaseException) -> Any:
    def fail(*args: Any, **kwargs: Any) -> Any:
        raise exc
    return fail


@pytest.mark.parametrize("exc", [ZeroDivisionError("division by zero"), RecursionError("too deep"),
                                 OverflowError("math range error"), KeyError("p"),
                                 AssertionError("a\nb")])
def test_point5_hlm_check_internal_errors_exit_2_in_one_line(
        exc: BaseException, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """Point 5: any unexpected exception: exit 2 (never 1, "does not hold"), one line on stderr
    naming it, no traceback; with --debug, the traceback too."""
    import hlm_cli.check as cli

    monkeypatch.setattr(cli, "max_reach_graph", _raise(exc))
    assert check([CORRIDOR, "--threshold", "0.99"]) == 2
    out, err = capsys.readouterr()
    name = type(exc).__name__
    assert err.startswith(f"hlm-check: internal error: {name}: ") and err.count("\n") == 1
    assert err.rstrip().endswith("(please report it at the project's issue tracker; --debug shows the "
                                 "traceback)")
    assert "Traceback" not in err and out == ""
    assert check([CORRIDOR, "--threshold", "0.99", "--debug"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):") and f"{name}" in err
    assert err.splitlines()[-1].startswith(f"hlm-check: internal error: {name}: ")


def test_point5_hlm_check_memory_and_interrupts(monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Point 5: out of memory exits 2 with its own line; Ctrl-C exits 130 (nothing decided)."""
    import hlm_cli.check as cli

    monkeypatch.setattr(cli, "max_reach_graph", _raise(MemoryError()))
    assert check([CORRIDOR]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hlm-check: error: out of memory (MemoryError)") and err.count("\n") == 1
    monkeypatch.setattr(cli, "max_reach_graph", _raise(KeyboardInterrupt()))
    assert check([CORRIDOR]) == 130
    assert capsys.readouterr().err == "hlm-check: interrupted; nothing was decided\n"


def test_point5_hlm_train_internal_errors_and_interrupts(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """Point 5: hlm-train: an unexpected exception exits 2 in one line (--debug: the traceback), in
    the training form and in plot and export; Ctrl-C exits 130, never 1 (not met)."""
    import learning.plots.figures

    base = [CORRIDOR, "--env", "labyrinth", "--out", str(tmp_path / "run"), *FAST]
    monkeypatch.setattr(ICRLRun, "start", _raise(ValueError("bad\nthing")))
    assert train(base) == 2
    err = capsys.readouterr().err
    assert err == ("hlm-train: internal error: ValueError: bad thing (please report it at the project's "
                   "issue tracker; --debug shows the traceback)\n")
    assert train([*base, "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last):" in err and err.splitlines()[-1].startswith(
        "hlm-train: internal error: ValueError: bad thing")
    monkeypatch.setattr(ICRLRun, "start", _raise(KeyboardInterrupt()))
    assert train(base) == 130
    assert "interrupted: nothing was decided; continue with --resume" in capsys.readouterr().err
    monkeypatch.setattr(learning.plots.figures, "plot_run", _raise(IndexError("list index out of range")))
    assert train(["plot", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("hlm-train: internal error: IndexError: list index")
    monkeypatch.setattr(ICRLRun, "resume", _raise(TypeError("nope")))
    assert train(["export", str(tmp_path), "--out", str(tmp_path / "lib.yaml")]) == 2
    assert capsys.readouterr().err.startswith("hlm-train: internal error: TypeError: nope")


def test_point5_expected_errors_keep_their_messages(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """Point 5: bad input is still 'error:' (exit 2), not an internal error."""
    assert check([str(tmp_path / "missing.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hlm-check: error: ") and "internal" not in err
    assert check(["--no-such-flag"]) == 2
    assert capsys.readouterr().err.startswith("hlm-check: error: ")
    assert train([str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hlm-train: error: ") and "internal" not in err


@pytest.mark.parametrize("command, argv", [(check, ["--help"]), (train, ["--help"]),
                                           (train, ["plot", "--help"]), (train, ["export", "--help"])])
def test_point5_help_states_the_exit_statuses(command: Any, argv: list[str],
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert command(argv) == 0
    text = " ".join(capsys.readouterr().out.split())
    if argv == ["--help"]:
        assert "exit status: 0 " in text and "1 " in text and "130 interrupted" in text
        assert "internal error (one line; --debug shows its traceback)" in text
    assert "--debug" in text


_TWO_NINES = """version: 1
initial: 0
target: c
conditions: {a: [0], b: [1], c: [2]}
subsystems:
  s1: {entry: a, exit: b, horizon: 1, success_prob: 0.9}
  s2: {entry: b, exit: c, horizon: 1, success_prob: 0.9}
"""


@pytest.mark.parametrize("extra", [[], ["--instantiate", "s1=0.9"], ["--json"]])
def test_item8_command_line_decimals_are_decided_as_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str]) -> None:
    """Item 8 from the command line: --threshold 0.81 (and --instantiate 0.9) are 81/100 and 9/10,
    so 0.9 x 0.9 meets 0.81 as Storm and PRISM in exact mode say; 0.81 + 1 ulp does not."""
    model = tmp_path / "two.yaml"
    model.write_text(_TWO_NINES)
    assert check([str(model), "--threshold", "0.81", *extra]) == 0
    capsys.readouterr()
    assert check([str(model), "--threshold", "0.8100000000000001", *extra]) == 1
