"""The run folder of an ICRL run: its files, its checkpoint, its log.

Layout::

    model.yaml                the run's copy of the model file (a resume needs no original)
    map.txt                   the map, for a gridworld drawn in a file (``--env FILE``)
    state.json                the checkpoint (:class:`Checkpoint`), replaced atomically
    log.jsonl                 one record per line (:mod:`learning.records`)
    subsystems.yaml           the subsystem library of the policies in use (:mod:`learning.library`)
    trainers/NAME.IIII.zip    each subsystem's trainer (Stable-Baselines3 zip) after iteration IIII
    policies/NAME.IIII.npz    the table of each subsystem's policy in use

Every iteration is committed in one order (:meth:`RunFolder.commit`): its
new zips and tables are already written under new names (``.tmp`` first,
then renamed); ``state.json`` is written to a temporary file, synced and
renamed over the old one, and so is ``subsystems.yaml``; then the record is
appended to the log, and the
files no subsystem uses any more are deleted. A run killed at any moment
therefore resumes from its last committed iteration: :meth:`RunFolder.load`
reads the checkpoint, and the loop cuts the log back to the checkpoint's
records (:meth:`RunFolder.rewrite_log`; a torn last line disappears).

Checkpoint formats. Format 2 (this version) keeps the look counter of a
rollout-certifying run (``looks``) and records of schema 2. Format 1, the
previous version's, resumes too: its records (schema 1) read as they are,
its look counter is the number of its records that looked, and a subsystem
saved without ``measured`` gets its estimate as the measured value (none
with ``start_from_file``, whose estimates may be the model file's guesses).
Any other format is a :class:`RunError` that says what to do.

Nothing here imports torch, Stable-Baselines3 or Gymnasium: :func:`read_log`
is cheap to import (the plots use it).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hlm.errors import HLMError
from hlm.library import LIBRARY_FILE
from learning.config import ICRLConfig
from learning.progress import SubsystemProgress
from learning.records import IterationRecord, Status, record_schema

STATE_FILE = "state.json"
LOG_FILE = "log.jsonl"
MODEL_FILE = "model.yaml"
MAP_FILE = "map.txt"
FORMAT_VERSION = 2
"""The checkpoint format this version writes."""
READABLE_FORMATS = (1, 2)
"""The checkpoint formats this version resumes (1: the previous version's)."""


class RunError(HLMError):
    """Raised when a run folder cannot be started or resumed (missing, foreign or corrupt)."""


class SavesTo(Protocol):
    """A trainer, as far as the run folder is concerned: something that saves itself to a path."""

    def save(self, path: str | Path) -> None:
        """Write to ``path``."""


@dataclass(frozen=True)
class Checkpoint:
    """Everything a run needs to go on from its last committed iteration (``state.json``).

    Attributes:
        world: The environment's name.
        map: The map file in the folder, for a gridworld drawn in a file; else None.
        config: The settings.
        status: The run's status.
        elapsed: Seconds the run has spent, over all sessions.
        lower: The lower bounds the next synthesis starts from.
        looks: Looks a rollout-certifying run has taken (:class:`learning.looks.Looks`).
        records: Every committed iteration's record.
        subsystems: Each subsystem's progress, by name.
        world_settings: The environment's settings besides its name (the continuous labyrinth's
            reward), for a resume to make the same environment.
    """

    world: str
    map: str | None
    config: ICRLConfig
    status: Status
    elapsed: float
    lower: Mapping[str, float]
    looks: int
    records: tuple[IterationRecord, ...]
    subsystems: Mapping[str, SubsystemProgress]
    world_settings: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The checkpoint as ``state.json``'s data (format :data:`FORMAT_VERSION`)."""
        return {"format": FORMAT_VERSION, "model": MODEL_FILE, "world": self.world, "map": self.map,
                "world_settings": dict(self.world_settings),
                "config": self.config.to_dict(), "status": self.status, "elapsed": self.elapsed,
                "lower": dict(self.lower), "looks": self.looks,
                "records": [r.to_json() for r in self.records],
                "subsystems": {n: s.to_json() for n, s in self.subsystems.items()}}


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file, sync it, and rename it over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class RunFolder:
    """The files of one run (see the module docstring for the layout and the commit order).

    Args:
        path: The folder.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @classmethod
    def create(cls, path: str | Path, model_path: str | Path, map_text: str | None,
               model_text: str | None = None) -> RunFolder:
        """Make the folder with its subfolders, its copy of the model file and the map (if any).

        ``model_text`` replaces the copy (a model that names libraries, written out by value).

        Raises:
            RunError: The folder already holds a run.
        """
        folder = cls(path)
        folder.check_free()
        for sub in ("trainers", "policies"):
            (folder.path / sub).mkdir(parents=True, exist_ok=True)
        if model_text is None:
            shutil.copyfile(model_path, folder.model_file)
        else:
            write_atomic(folder.model_file, model_text)
        if map_text is not None:
            write_atomic(folder.path / MAP_FILE, map_text)
        return folder

    def check_free(self) -> None:
        """Raise :class:`RunError` if the folder already holds a run."""
        if (self.path / STATE_FILE).exists():
            raise RunError(f"{self.path} already holds a run; resume it with --resume or choose another "
                           "--out")

    @property
    def model_file(self) -> Path:
        """The run's copy of the model file."""
        return self.path / MODEL_FILE

    @property
    def map_file(self) -> Path:
        """Where the map of a gridworld drawn in a file is kept."""
        return self.path / MAP_FILE

    def file(self, rel: str) -> Path:
        """A file named relative to the folder (as the checkpoint names them)."""
        return self.path / rel

    # -- trainers and policy tables ------------------------------------------------------------

    def save_trainer(self, name: str, iteration: int, trainer: SavesTo) -> str:
        """Save a subsystem's trainer after ``iteration``; returns its name relative to the folder."""
        rel = f"trainers/{name}.{iteration:04d}.zip"
        tmp = self.path / f"trainers/{name}.{iteration:04d}.tmp.zip"
        trainer.save(tmp)
        os.replace(tmp, self.path / rel)
        return rel

    def write_file(self, rel: str, data: bytes) -> str:
        """Write a file named relative to the folder (``.tmp`` first, then renamed); returns ``rel``."""
        path = self.path / rel
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
        return rel

    def load_policy(self, rel: str) -> tuple[np.ndarray, np.ndarray]:
        """The action probabilities and modes of a saved policy table.

        Raises:
            RunError: The table cannot be read.
        """
        path = self.path / rel
        try:
            with np.load(path) as f:
                return np.asarray(f["probs"]), np.asarray(f["modes"])
        except (OSError, KeyError, ValueError) as exc:
            raise RunError(f"{path}: unreadable policy table ({exc})") from None

    # -- checkpoint and log --------------------------------------------------------------------

    def commit(self, checkpoint: Checkpoint, record: IterationRecord, library: str | None = None) -> None:
        """Write the checkpoint (atomically), then the subsystem library (``library``'s text, if
        given; it names the checkpoint's files), append the record to the log, delete stale files.

        ``checkpoint.records`` ends with ``record``.
        """
        write_atomic(self.path / STATE_FILE, json.dumps(checkpoint.to_json()))
        if library is not None:
            write_atomic(self.path / LIBRARY_FILE, library)
        with open(self.path / LOG_FILE, "a", encoding="utf-8") as f:
            f.write(json.dumps(record.to_json()) + "\n")
        progress = checkpoint.subsystems.values()
        keep = {s.trainer_file for s in progress} | {s.policy_file for s in progress}
        for sub in ("trainers", "policies"):
            for p in (self.path / sub).iterdir():
                if f"{sub}/{p.name}" not in keep:
                    p.unlink()

    def rewrite_log(self, records: Sequence[IterationRecord]) -> None:
        """Replace the log by these records (a resume cuts it back to its checkpoint)."""
        write_atomic(self.path / LOG_FILE, "".join(json.dumps(r.to_json()) + "\n" for r in records))

    def load(self) -> Checkpoint:
        """The checkpoint, of format 1 or 2.

        Raises:
            RunError: No checkpoint, or one this version cannot read (with what to do).
        """
        path = self.path / STATE_FILE
        if not path.exists():
            raise RunError(f"{self.path}: no checkpoint ({STATE_FILE}) to resume; start the run without "
                           "--resume")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise RunError(f"{path}: unreadable checkpoint ({exc})") from None
        fmt = data.get("format") if isinstance(data, dict) else None
        if fmt not in READABLE_FORMATS:
            raise RunError(f"{path}: checkpoint format {fmt!r}, this version resumes formats "
                           f"{', '.join(map(str, READABLE_FORMATS))}; resume it with the hlm-toolkit "
                           "version that wrote it, or start a new run in another --out")
        try:
            config = ICRLConfig.from_dict(data["config"])
        except HLMError as exc:
            raise RunError(f"{path}: settings this version cannot use ({exc}); resume it with the "
                           "hlm-toolkit version that wrote it, or start a new run in another --out") from None
        try:
            records = tuple(IterationRecord.from_json(r) for r in data["records"])
            subsystems = {}
            for name, s in data["subsystems"].items():
                if "measured" not in s:  # format 1 before the field: the estimate is what was measured,
                    # except where it came from the model file
                    s = {**s, "measured": None if config.start_from_file else s["estimate"]}
                subsystems[name] = SubsystemProgress.from_json(s)
            looks = data["looks"] if fmt == 2 else sum(
                1 for r in records if r.certificate is not None and r.certificate.look is not None)
            return Checkpoint(world=data["world"], map=data.get("map"), config=config,
                              status=data["status"], elapsed=float(data["elapsed"]),
                              lower=dict(data["lower"]), looks=int(looks), records=records,
                              subsystems=subsystems, world_settings=dict(data.get("world_settings", {})))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RunError(f"{path}: corrupt checkpoint of format {fmt} ({type(exc).__name__}: {exc}); "
                           "start a new run in another --out") from None


def read_log(out: str | Path) -> list[dict[str, Any]]:
    """The records of a run folder's ``log.jsonl`` as JSON data (a torn last line is ignored).

    Records of schema 1 (the previous version's, without a ``schema`` key) and 2 are read as
    they are; :meth:`learning.records.IterationRecord.from_json` makes typed records of them.

    Raises:
        RunError: No log, or a record of a schema this version does not read.
    """
    path = Path(out) / LOG_FILE
    if not path.exists():
        raise RunError(f"{out}: no {LOG_FILE}; is this a run folder?")
    records = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            break
        try:
            record_schema(record)
        except ValueError as exc:
            raise RunError(f"{path}, line {number}: {exc}") from None
        records.append(record)
    return records


def read_records(out: str | Path) -> list[IterationRecord]:
    """The records of a run folder's log, typed.

    Raises:
        RunError: No log, or a record that is malformed or of a schema this version does not read.
    """
    out_records = []
    for number, data in enumerate(read_log(out), start=1):
        try:
            out_records.append(IterationRecord.from_json(data))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RunError(f"{Path(out) / LOG_FILE}, line {number}: malformed record "
                           f"({type(exc).__name__}: {exc})") from None
    return out_records
