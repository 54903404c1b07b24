"""Untrusted files (issue 22): a library, a run folder or a Ray payload is data, never code.

Item 1: trainer and policy files are this project's own format (``meta.json`` and ``.npy`` arrays,
:mod:`learning.training.train`), read without unpickling anything. A genuine Stable-Baselines3 zip whose
``data`` entry carries a pickle that creates a marker file when unpickled is refused, with an error
that names the file, on every path that reads one, and the marker never appears. Zip bombs,
tensor-shape mismatches and malformed policy tables are refused too; the package sources call no
unpickling loader. Item 11: a Ray pool that cannot start or reach its cluster fails within seconds.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import pickle
import re
import shutil
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'hlm-toolkit[learning]'")
pytest.importorskip("minigrid", reason="needs minigrid: pip install 'hlm-toolkit[learning]'")
pytest.importorskip(
    "stable_baselines3", reason="needs stable-baselines3: pip install 'hlm-toolkit[learning]'"
)

import torch
from stable_baselines3 import PPO

from hlm.errors import ParameterError
from hlm.io import load_model
from hlm.library import sha256_of, stamp_library_file
from hlm_cli.train import main as train
from learning.adapters.worlds import World, get_world
from learning.core.config import ICRLConfig
from learning.core.tasks import subsystem_tasks
from learning.envs.labyrinth import (
    SUBSYSTEMS,
    FastLabyrinthEnv,
    index_state,
    labyrinth_observer,
    transition_table,
)
from learning.estimation.evaluation import Evaluation
from learning.runs.run_folder import MAX_ZIP_BYTES, RunError, load_policy_table, read_zip
from learning.training.jobs import TrainJob, TrainOutcome, make_trainer, run_job
from learning.training.train import META_FILE, PPOConfig, SB3PPOTrainer, TrainerFileError, check_file

from .conftest import MODELS, ROOT

SMALL = str(MODELS / "small_labyrinth.yaml")
FAST = ["--n-train", "512", "--n-max", "2048", "--rollouts", "20", "--seed", "1", "--quiet"]
LIVE = [
    index_state(int(s)) for s in np.flatnonzero(transition_table().walkable & ~transition_table().failure)
]


class _Touch:
    """Unpickled, it creates its marker file (``open(marker, "w")``): a stand-in for any code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (open, (self.marker, "w"))


def _members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return {n: z.read(n) for n in z.namelist()}


def _zip(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buffer.getvalue()


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=True)
    return buffer.getvalue()


def evil_sb3_zip(tmp: Path, marker: Path) -> bytes:
    """A genuine Stable-Baselines3 zip (PPO on the labyrinth) whose ``data`` entry unpickles ``_Touch``."""
    PPO("MlpPolicy", FastLabyrinthEnv(), n_steps=64, batch_size=64, device="cpu").save(tmp / "plain.zip")
    members = _members((tmp / "plain.zip").read_bytes())
    data = json.loads(members["data"])
    data["policy_class"][":serialized:"] = base64.b64encode(pickle.dumps(_Touch(marker))).decode()
    members["data"] = json.dumps(data).encode()
    return _zip(members)


@pytest.fixture(scope="module")
def evil(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, Path]:
    """The malicious zip's bytes and its (absent) marker; its control shows that the payload works."""
    tmp = tmp_path_factory.mktemp("evil")
    from stable_baselines3.common.save_util import load_from_zip_file

    control = tmp / "control-marker"
    (tmp / "control.zip").write_bytes(evil_sb3_zip(tmp, control))
    with contextlib.suppress(Exception):  # it fails after unpickling; the marker is what counts
        load_from_zip_file(tmp / "control.zip", device="cpu")  # Stable-Baselines3's own loader
    assert control.exists(), (
        "the payload must run under Stable-Baselines3's loader, else the test proves nothing"
    )
    marker = tmp / "marker"
    return evil_sb3_zip(tmp, marker), marker


def small_trainer(config: PPOConfig | None = None) -> SB3PPOTrainer:
    config = (
        PPOConfig(seed=4, n_envs=2, train_horizon=50, net_arch=(32,), steps_per_update=256, batch_size=64)
        if config is None
        else config
    )
    return SB3PPOTrainer(SUBSYSTEMS["c5"], config, **on_labyrinth(config.observation))


def on_labyrinth(observation: Any = "raw") -> dict[str, Any]:
    return {
        "env_factory": lambda: FastLabyrinthEnv(observation=observation),
        "observe": labyrinth_observer(observation),
    }


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A trainer file of this project's format, after one update."""
    trainer = small_trainer()
    trainer.train(256)
    path = tmp_path_factory.mktemp("saved") / "t.zip"
    trainer.save(path)
    return path.read_bytes()


# -- item 1: a genuine SB3 zip is refused everywhere, and its payload never runs --------------------


def test_item_1_an_sb3_zip_is_refused_by_the_trainer_and_policy_loaders(
    evil: tuple[bytes, Path], tmp_path: Path
) -> None:
    data, marker = evil
    path = tmp_path / "c5.0003.zip"
    path.write_bytes(data)
    for load in (
        lambda: SB3PPOTrainer.load(path, **on_labyrinth()),
        lambda: SB3PPOTrainer.load_policy(path, labyrinth_observer("raw")),
        lambda: check_file(data, str(path)),
    ):
        with pytest.raises(
            TrainerFileError,
            match=re.escape(f"{path}: not a zip written by SB3PPOTrainer.save: a Stable-Baselines3 zip"),
        ):
            load()
    assert not marker.exists()


def test_item_1_an_sb3_zip_is_refused_on_the_job_and_ray_paths(
    evil: tuple[bytes, Path], tmp_path: Path
) -> None:
    """make_trainer (run folders, libraries), run_job (a Ray worker's trainer bytes) and the driver's check
    of what a worker returns (TrainOutcome.from_plain)."""
    data, marker = evil
    world = get_world("small")
    config = ICRLConfig()
    task = subsystem_tasks(load_model(SMALL))[0]
    (tmp_path / "t.zip").write_bytes(data)
    with pytest.raises(TrainerFileError, match="a Stable-Baselines3 zip"):
        make_trainer(world, config, task, 0, tmp_path / "t.zip")
    job = TrainJob(
        name=task.name,
        index=0,
        iteration=1,
        world=world,
        config=config,
        task=task,
        trainer_zip=data,
        init_seed=0,
        steps=256,
        train_seed=1,
        eval_seed=2,
    )
    with pytest.raises(TrainerFileError, match="a Stable-Baselines3 zip"):
        run_job(job)
    plain = {
        "name": task.name,
        "steps_done": 256,
        "trainer_zip": data,
        "policy_ext": ".zip",
        "policy_file": data,
        "evaluation": {"value": 0.5, "entry_values": [], "counts": []},
        "train_seconds": 1.0,
        "evaluate_seconds": 0.1,
    }
    with pytest.raises(
        TrainerFileError,
        match=re.escape(f"the outcome of job '{task.name}' (iteration 1): trainer file: not a zip written"),
    ):
        TrainOutcome.from_plain(plain, job)
    with pytest.raises(ParameterError, match=re.escape("policy file extension '/../x'")):
        TrainOutcome.from_plain({**plain, "policy_ext": "/../x"}, job)
    with pytest.raises(ParameterError, match="names the subsystem 'b1'"):
        TrainOutcome.from_plain({**plain, "name": "b1"}, job)
    assert not marker.exists()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("small") / "run"
    assert train([SMALL, "--env", "small", "--out", str(out), *FAST, "--max-iterations", "1"]) == 1
    return out


def test_item_1_a_resume_refuses_an_sb3_trainer_and_a_pickled_table(
    small_run: Path, evil: tuple[bytes, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data, marker = evil
    run = tmp_path / "run"
    shutil.copytree(small_run, run)
    state = json.loads((run / "state.json").read_text())
    for progress in state["subsystems"].values():
        (run / progress["trainer_file"]).write_bytes(data)
    capsys.readouterr()
    assert train([SMALL, "--out", str(run), "--resume", "--max-iterations", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert re.match(
        r"hlm-train: error: the trainer file of '\w+' sent with its job \(iteration 2\): not a zip "
        "written by SB3PPOTrainer.save: a Stable-Baselines3 zip",
        err,
    ), err
    # a policy table holding a pickled object array
    run2 = tmp_path / "run2"
    shutil.copytree(small_run, run2)
    table = run2 / state["subsystems"]["b1"]["policy_file"]
    table.write_bytes(
        _zip(
            {
                "probs.npy": _npy(np.array([_Touch(marker)], dtype=object)),
                "modes.npy": _npy(np.zeros(1, dtype=np.int64)),
            }
        )
    )
    assert train([SMALL, "--out", str(run2), "--resume", "--max-iterations", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{table}: probs: not a plain numeric array" in err and "allow_pickle=False" in err
    assert not marker.exists()


def test_item_1_a_library_policy_zip_with_a_correct_hash_is_refused(
    small_run: Path, evil: tuple[bytes, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """{from: LIB}: the library's file has the SHA-256 the library names, and is still refused unread."""
    data, marker = evil
    assert train(["export", str(small_run), "--out", str(tmp_path / "lib.yaml")]) == 0
    files = tmp_path / "lib.files"
    (files / "b1.evil.zip").write_bytes(data)
    text = (tmp_path / "lib.yaml").read_text()
    b1 = text.index("  b1:")
    policy = re.compile(r"policy: \{file: lib\.files/b1\.\d+\.npz, sha256: [0-9a-f]{64}\}")
    match = policy.search(text, b1)
    assert match is not None
    text = (
        text[: match.start()]
        + f"policy: {{file: lib.files/b1.evil.zip, sha256: {sha256_of(files / 'b1.evil.zip')}}}"
        + text[match.end() :]
    )
    (tmp_path / "lib.yaml").write_text(text)
    stamp_library_file(tmp_path / "lib.yaml")  # the library's own digest agrees: it is self-consistent
    (tmp_path / "task.yaml").write_text(
        "version: 1\nlibrary: {small: lib.yaml}\ninitial: [1, 1, 0]\ntarget: east_door\n"
        "conditions: {}\nsubsystems:\n  b1: {from: small}\n"
    )
    capsys.readouterr()
    assert train([str(tmp_path / "task.yaml"), "--env", "small", "--out", str(tmp_path / "out"), *FAST]) == 2
    err = capsys.readouterr().err
    assert "policies/b1.0000.zip: not a zip written by SB3PPOTrainer.save: a Stable-Baselines3 zip" in err
    assert not marker.exists()


# -- item 1: the format round-trips, and refuses what it did not write --------------------------------


def test_item_1_the_format_round_trips_and_training_continues(tmp_path: Path) -> None:
    config = PPOConfig(
        seed=3,
        observation="onehot",
        n_envs=2,
        train_horizon=50,
        net_arch=(32,),
        steps_per_update=256,
        normalize_observation=True,
        normalize_reward=True,
    )
    trainer = small_trainer(config)
    trainer.train(512)
    trainer.save(tmp_path / "a")  # .zip appended
    trainer.save(tmp_path / "b.zip")
    data = (tmp_path / "a.zip").read_bytes()
    assert data == (tmp_path / "b.zip").read_bytes()  # the same trainer gives the same bytes
    names = set(_members(data))
    assert META_FILE in names and all(n == META_FILE or n.endswith(".npy") for n in names)
    assert {"policy.action_net.weight.npy", "optimizer.0.exp_avg.npy", "optimizer.0.step.npy"} <= names
    meta = json.loads(_members(data)[META_FILE])
    assert meta["format"] == "hlm-toolkit PPO trainer" and meta["version"] == 1 and meta["steps_done"] == 512
    assert meta["obs_stats"]["count"] > 0 and meta["action_space"] == {"type": "Discrete", "n": 3, "start": 0}
    loaded = SB3PPOTrainer.load(tmp_path / "a.zip", **on_labyrinth("onehot"))
    assert loaded.config == config and loaded.steps_done == 512
    assert loaded.model._n_updates == trainer.model._n_updates == 2 * config.n_epochs
    for a, b in zip(
        loaded.model.policy.state_dict().values(), trainer.model.policy.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)
    opt_a, opt_b = loaded.model.policy.optimizer.state_dict(), trainer.model.policy.optimizer.state_dict()
    assert opt_a["param_groups"] == opt_b["param_groups"]
    assert all(
        torch.equal(opt_a["state"][i][k], opt_b["state"][i][k])
        for i in opt_b["state"]
        for k in opt_b["state"][i]
    )
    rms_a, rms_b = loaded.vec_env.obs_rms, trainer.vec_env.obs_rms  # type: ignore[attr-defined]
    assert np.array_equal(rms_a.mean, rms_b.mean) and rms_a.count == rms_b.count
    assert np.array_equal(loaded.policy.action_probs(LIVE), trainer.policy.action_probs(LIVE))
    frozen = SB3PPOTrainer.load_policy(tmp_path / "a.zip", labyrinth_observer("onehot"))
    assert np.array_equal(frozen.actions(LIVE), trainer.policy.actions(LIVE))
    # training continues, and a second load of the file continues alike (loading seeds the random
    # streams with the configuration's seed, as Stable-Baselines3's loader did)
    loaded.train(256)
    again = SB3PPOTrainer.load(tmp_path / "a.zip", **on_labyrinth("onehot"))
    again.train(256)
    assert loaded.steps_done == again.steps_done == 768
    before = trainer.model.policy.state_dict()
    after = loaded.model.policy.state_dict()
    assert not all(torch.equal(before[k], after[k]) for k in after)
    assert all(torch.equal(after[k], v) for k, v in again.model.policy.state_dict().items())


def _replace(data: bytes, name: str, content: bytes) -> bytes:
    members = _members(data)
    members[name] = content
    return _zip(members)


def test_item_1_a_tensor_of_another_shape_or_a_pickled_array_is_refused(saved: bytes, tmp_path: Path) -> None:
    path = tmp_path / "t.zip"
    path.write_bytes(
        _replace(saved, "policy.action_net.weight.npy", _npy(np.zeros((3, 7), dtype=np.float32)))
    )
    with pytest.raises(
        TrainerFileError, match=re.escape(f"{path}: parameter action_net.weight has shape (3, 7)")
    ):
        SB3PPOTrainer.load(path, **on_labyrinth())
    with pytest.raises(TrainerFileError, match=re.escape("parameter action_net.weight has shape")):
        SB3PPOTrainer.load_policy(path, labyrinth_observer("raw"))
    path.write_bytes(_replace(saved, "optimizer.0.exp_avg.npy", _npy(np.zeros(5, dtype=np.float32))))
    with pytest.raises(
        TrainerFileError, match=re.escape("optimizer entry optimizer.0.exp_avg has shape (5,)")
    ):
        SB3PPOTrainer.load(path, **on_labyrinth())
    marker = tmp_path / "marker"
    path.write_bytes(
        _replace(saved, "policy.action_net.bias.npy", _npy(np.array([_Touch(marker)], dtype=object)))
    )
    with pytest.raises(
        TrainerFileError, match=re.escape("policy.action_net.bias.npy: not a plain numeric array")
    ):
        SB3PPOTrainer.load(path, **on_labyrinth())
    assert not marker.exists()
    # the environment must be the recorded one
    path.write_bytes(saved)
    with pytest.raises(TrainerFileError, match=r"the file's observation space .* is not the environment's"):
        SB3PPOTrainer.load(path, **on_labyrinth("onehot"))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"steps_done": "512"}, "steps_done: expected an integer >= 0"),
        ({"version": 2}, "trainer file version 2"),
        ({"format": "other"}, "format 'other'"),
        ({"extra": 1}, "unexpected keys ['extra']"),
        ({"config": {"seed": 1}}, "config: expected PPOConfig's fields"),
        (
            {"observation_space": {"type": "Tuple"}},
            "observation_space: expected a Box, Discrete or MultiDiscrete",
        ),
        ({"optimizer": {"lr": "fast"}}, "optimizer: expected Adam's settings"),
    ],
)
def test_item_1_malformed_metadata_is_refused(
    saved: bytes, tmp_path: Path, change: dict[str, Any], message: str
) -> None:
    meta = json.loads(_members(saved)[META_FILE])
    meta.update(change)
    path = tmp_path / "t.zip"
    path.write_bytes(_replace(saved, META_FILE, json.dumps(meta).encode()))
    with pytest.raises(TrainerFileError, match=re.escape(message)):
        SB3PPOTrainer.load(path, **on_labyrinth())
    meta = json.loads(_members(saved)[META_FILE])
    path.write_bytes(_replace(saved, META_FILE, json.dumps(meta).replace("0.99", "NaN").encode()))
    with pytest.raises(TrainerFileError, match=re.escape("meta.json is not JSON")):
        SB3PPOTrainer.load(path, **on_labyrinth())


def test_item_1_a_zip_bomb_and_odd_members_are_refused_before_decompressing(
    saved: bytes, tmp_path: Path
) -> None:
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in _members(saved).items():
            z.writestr(name, data)
        with z.open("policy.bomb.npy", "w", force_zip64=True) as f:
            chunk = bytes(2**20)
            for _ in range(MAX_ZIP_BYTES // 2**20 + 1):
                f.write(chunk)
    assert bomb.stat().st_size < 2 * 2**20  # a megabyte that declares more than 256 MiB
    t0 = time.perf_counter()
    with pytest.raises(
        TrainerFileError, match=re.escape(f"{bomb}: more than {MAX_ZIP_BYTES} bytes uncompressed")
    ):
        SB3PPOTrainer.load(bomb, **on_labyrinth())
    assert time.perf_counter() - t0 < 5
    for members, message in (
        (({f"m{i}.npy": b"" for i in range(300)}), "300 members, more than the 256"),
        ({"../x.npy": b""}, "member name '../x.npy' is not a plain file name"),
        ({"sub/x.npy": b""}, "member name 'sub/x.npy' is not a plain file name"),
    ):
        with pytest.raises(RunError, match=re.escape(message)):
            read_zip(_zip(members), "f.zip")
    with pytest.raises(TrainerFileError, match="not a readable zip file"):
        check_file(b"not a zip", "f.zip")
    with pytest.raises(TrainerFileError, match=re.escape("unexpected member 'notes.txt'")):
        check_file(_replace(saved, "notes.txt", b"hello"), "f.zip")


# -- item 1: policy tables --------------------------------------------------------------------------


def _table(probs: Any, modes: Any) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, probs=np.asarray(probs), modes=np.asarray(modes))
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("probs", "modes", "message"),
    [
        ([[0.5, 0.5], [1.0, 0.0]], [0, 2], "modes must be actions in 0 .. 1"),
        ([[0.5, 0.6], [1.0, 0.0]], [0, 0], "each row of probs must sum to 1"),
        ([[1.5, -0.5], [1.0, 0.0]], [0, 0], "probabilities must be finite and in [0, 1]"),
        ([[np.nan, 1.0], [1.0, 0.0]], [0, 0], "probabilities must be finite and in [0, 1]"),
        ([[1, 0], [1, 0]], [0, 0], "probs must be a 2-D array of floats"),
        ([[0.5, 0.5], [1.0, 0.0]], [0.0, 0.0], "modes must be 2 integers"),
        ([[0.5, 0.5], [1.0, 0.0], [1.0, 0.0]], [0, 0, 0], "probs has shape (3, 2), the world needs (2, 2)"),
    ],
)
def test_item_1_policy_tables_are_checked(probs: Any, modes: Any, message: str) -> None:
    with pytest.raises(RunError, match=re.escape(f"t.npz: malformed policy table: {message}")):
        load_policy_table(_table(probs, modes), "t.npz", n_states=2, n_actions=2)
    good, modes_ok = load_policy_table(
        _table([[0.5, 0.5], [1.0, 0.0]], [1, 0]), "t.npz", n_states=2, n_actions=2
    )
    assert good.tolist() == [[0.5, 0.5], [1.0, 0.0]] and modes_ok.tolist() == [1, 0]


def test_item_1_the_bundled_libraries_load_without_pickle() -> None:
    grid = get_world("labyrinth")
    assert isinstance(grid, World)
    tables = sorted((MODELS / "transfer" / "lab.files").glob("*.npz"))
    assert len(tables) == 12
    for path in tables:
        probs, modes = load_policy_table(path, n_states=len(grid.live_states), n_actions=3)
        assert probs.shape == (len(grid.live_states), 3) and modes.shape == (len(grid.live_states),)
    zips = sorted((MODELS / "transfer" / "continuous" / "maze.files").glob("*.zip"))
    assert len(zips) == 5
    for path in zips:
        meta = json.loads(read_zip(path, str(path))[META_FILE])
        assert meta["format"] == "hlm-toolkit PPO trainer" and meta["config"]["normalize_observation"]
        policy = SB3PPOTrainer.load_policy(path, lambda states: np.asarray(states, dtype=np.float64))
        assert policy.actions([(1.5, 1.5, 0.0, 0.0)]).shape == (1, 2)


def test_item_1_evaluations_cross_as_plain_data() -> None:
    from hlm.model import RolloutCounts

    ev = Evaluation(
        0.25,
        (((1, 1, 0), 0.25), ((2, 1, 0), 0.5)),
        (RolloutCounts(5, 20, (1, 1, 0)), RolloutCounts(10, 20, (2, 1, 0))),
    )
    plain = ev.to_plain()
    assert json.loads(json.dumps(plain)) == plain and Evaluation.from_plain(plain) == ev
    with pytest.raises(ParameterError, match="counts must be"):
        Evaluation.from_plain({**plain, "counts": [[30, 20, None]]})
    with pytest.raises(ParameterError, match=re.escape("value 1.5 is not in [0, 1]")):
        Evaluation.from_plain({**plain, "value": 1.5})


# -- item 1: no unpickling loader in the package sources ----------------------------------------------

FORBIDDEN = {
    "PPO.load / BaseAlgorithm.load": re.compile(r"\b(?:PPO|A2C|DQN|SAC|TD3|model|algo)\.load\("),
    "Stable-Baselines3's zip loaders": re.compile(
        r"\b(?:load_from_zip_file|load_from_pkl|VecNormalize\.load)\b"
    ),
    "pickle": re.compile(
        r"\b(?:pickle|cloudpickle|dill|joblib|marshal|shelve)\b\s*(?:\.\s*loads?\b|\.\s*Unpickler)"
    ),
    "cloudpickle": re.compile(r"\bimport\s+cloudpickle\b|\bfrom\s+cloudpickle\b"),
    "torch.load without weights_only=True": re.compile(
        r"\b(?:torch|th)\.load\((?![^)]*weights_only\s*=\s*True)"
    ),
    "np.load without allow_pickle=False": re.compile(
        r"\b(?:np|numpy)\.load\((?![^)]*allow_pickle\s*=\s*False)"
    ),
    "allow_pickle=True": re.compile(r"allow_pickle\s*=\s*True"),
}


def _offences(text: str) -> list[str]:
    return [what for what, pattern in FORBIDDEN.items() if pattern.search(text)]


def test_item_1_the_sources_call_no_unpickling_loader() -> None:
    # the patterns catch what they are meant to (else the scan below proves nothing)
    assert _offences("m = PPO.load(path)") == ["PPO.load / BaseAlgorithm.load"]
    assert _offences("x = pickle.loads(b)") == ["pickle"]
    assert _offences("torch.load(f)") == ["torch.load without weights_only=True"]
    assert _offences("torch.load(f, weights_only=True)") == []
    assert _offences("np.load(path)") == ["np.load without allow_pickle=False"]
    assert _offences("np.load(path, allow_pickle=False)") == []
    files = [
        p
        for package in ("hlm", "learning", "verification", "hlm_cli", "bench", "examples")
        for p in (ROOT / package).rglob("*.py")
    ]
    assert len(files) > 40
    found = {
        f"{p.relative_to(ROOT)}: {what}" for p in files for what in _offences(p.read_text(encoding="utf-8"))
    }
    assert found == set()


# -- item 11: Ray fails fast --------------------------------------------------------------------------


def _has_ray() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def _can_unshare() -> bool:
    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


def test_item_11_the_connect_timeout_is_read_and_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    from learning.distributed.ray_pool import CONNECT_TIMEOUT_S, DistributedError, connect_timeout

    monkeypatch.delenv("HLM_RAY_TIMEOUT", raising=False)
    assert connect_timeout() == CONNECT_TIMEOUT_S == 60.0
    monkeypatch.setenv("HLM_RAY_TIMEOUT", "7.5")
    assert connect_timeout() == 7.5
    monkeypatch.setenv("HLM_RAY_TIMEOUT", "soon")
    with pytest.raises(DistributedError, match="HLM_RAY_TIMEOUT='soon': expected a positive number"):
        connect_timeout()


@pytest.mark.skipif(not _has_ray(), reason="needs Ray: pip install 'hlm-toolkit[distributed]'")
def test_item_11_an_address_where_nothing_listens_fails_at_once() -> None:
    from learning.distributed.ray_pool import DistributedError, RayPool

    with socket.socket() as s:  # a loopback port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.perf_counter()
    with pytest.raises(
        DistributedError,
        match=re.escape(
            f"cannot reach the Ray cluster at 127.0.0.1:{port}: "
            f"nothing accepts a connection at 127.0.0.1:{port}"
        ),
    ):
        RayPool(2, address=f"127.0.0.1:{port}", timeout=5)
    assert time.perf_counter() - t0 < 5


SCRIPT = """
import sys, time
t0 = time.perf_counter()
import learning.distributed.ray_pool as d
if sys.argv[1] == "no-precheck":
    d.check_reachable = lambda address, timeout: None
try:
    d.RayPool(2, timeout=3)
except d.DistributedError as exc:
    print(f"DistributedError after {time.perf_counter() - t0:.1f} s: {exc}")
"""


@pytest.mark.skipif(not _has_ray(), reason="needs Ray: pip install 'hlm-toolkit[distributed]'")
@pytest.mark.skipif(
    not _can_unshare(), reason="needs 'unshare -n' (a network namespace whose loopback is down)"
)
def test_item_11_without_loopback_the_pool_and_the_command_fail_fast(tmp_path: Path) -> None:
    """In a network namespace whose lo is down (Ray retried its services there for minutes): the
    loopback check fails at once; without it, ray.init is cut off after the timeout, its time-outs in a
    log file, not on the terminal, and the process exits 2 with one line (Ray waits in C++, where
    nothing interrupts it); hlm-train --workers 2 exits 2 with one line."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        ["unshare", "-n", sys.executable, "-c", SCRIPT, "precheck"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )
    assert "DistributedError after" in out.stdout, out.stdout + out.stderr[-2000:]
    assert "the loopback interface (127.0.0.1) carries no connection" in out.stdout
    t0 = time.perf_counter()
    out = subprocess.run(
        ["unshare", "-n", sys.executable, "-c", SCRIPT, "no-precheck"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )
    assert time.perf_counter() - t0 < 40  # Ray alone: minutes of GCS time-outs
    assert out.returncode == 2, out.stdout + out.stderr[-2000:]
    (line,) = out.stderr.strip().splitlines()  # Ray's time-outs went to the log, not here
    assert re.fullmatch(
        r"python: error: cannot start or reach a Ray cluster \(local\): Ray did not start within 3 s "
        r"\(set HLM_RAY_TIMEOUT to wait longer; Ray's messages are in (\S+)\)",
        line,
    ), line
    log = Path(line.rsplit(" in ", 1)[1].rstrip(")"))
    assert re.match(r"\[\d{4}-\d\d-\d\d [\d:,]+ [WIE] ", log.read_text())  # Ray's own lines, off the terminal
    log.unlink()
    run = subprocess.run(
        [
            "unshare",
            "-n",
            sys.executable,
            "-m",
            "hlm_cli.train",
            SMALL,
            "--env",
            "small",
            "--out",
            str(tmp_path / "run"),
            *FAST,
            "--workers",
            "2",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=300,
    )
    assert run.returncode == 2, run.stdout[-2000:] + run.stderr[-2000:]
    (line,) = run.stderr.strip().splitlines()
    assert line.startswith(
        "hlm-train: error: cannot start a local Ray cluster: the loopback interface "
        "(127.0.0.1) carries no connection ("
    )
    assert line.endswith("); bring it up (ip link set lo up)")
