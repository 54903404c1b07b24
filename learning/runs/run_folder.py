"""The run folder of an ICRL run: its files, its checkpoint, its log.

Layout::

    model.yaml                the run's copy of the model file (a resume needs no original)
    map.txt                   the map, for a gridworld drawn in a file (``--env FILE``)
    state.json                the checkpoint (:class:`Checkpoint`), replaced atomically
    log.jsonl                 one record per line (:mod:`learning.runs.records`)
    subsystems.yaml           the subsystem library of the policies in use (:mod:`learning.icrl.library`)
    trainers/NAME.IIII.zip    each subsystem's trainer after iteration IIII (:mod:`learning.training.train`)
    policies/NAME.IIII.npz    the table of each subsystem's policy in use (or ``.zip``: a network)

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

Files are data, never code: a policy table is read with ``allow_pickle=False``
and checked (:func:`load_policy_table`), and every zip is opened through
:func:`read_zip`, which bounds its members' number and size and refuses
member names with path components, before anything is decoded.

Nothing here imports torch, Stable-Baselines3 or Gymnasium: :func:`read_log`
is cheap to import (the plots use it).
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hlm.errors import HLMError
from hlm.library import LIBRARY_FILE
from learning.core.config import ICRLConfig
from learning.runs.progress import SubsystemProgress
from learning.runs.records import IterationRecord, Status, record_schema

STATE_FILE = "state.json"
LOG_FILE = "log.jsonl"
MODEL_FILE = "model.yaml"
MAP_FILE = "map.txt"
FORMAT_VERSION = 2
"""The checkpoint format this version writes."""
READABLE_FORMATS = (1, 2)
"""The checkpoint formats this version resumes (1: the previous version's)."""


MAX_ZIP_MEMBERS = 256
"""The most members a zip this project reads may have (a trainer has about 50)."""
MAX_ZIP_BYTES = 256 * 2**20
"""The most bytes a zip this project reads may hold, uncompressed, over all its members."""
MAX_TABLE_ENTRIES = 2**24
"""The most action probabilities a policy table may hold (far more than any gridworld has)."""
_MEMBER_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,199}")


class RunError(HLMError):
    """Raised when a run folder cannot be started or resumed (missing, foreign or corrupt)."""


def read_zip(source: str | os.PathLike[str] | bytes, label: str, *, error: type[HLMError] = RunError,
             max_members: int = MAX_ZIP_MEMBERS, max_bytes: int = MAX_ZIP_BYTES) -> dict[str, bytes]:
    """The members of a zip file, checked before any is decompressed.

    At most ``max_members`` members, ``max_bytes`` bytes uncompressed in all (as the zip declares
    them; reading stops there, and a member longer or shorter than declared is refused), stored or
    deflated, not encrypted, each named by a plain file name (letters, digits, ``_.-``; no path
    component) that no other member repeats.

    Args:
        source: The file, or its bytes.
        label: What the error messages call it (the file's path).
        error: The exception raised.
        max_members: The most members.
        max_bytes: The most bytes, uncompressed, over all members.

    Returns:
        Each member's bytes, by name, in the zip's order.

    Raises:
        HLMError: ``error``, naming ``label`` and what is wrong.
    """
    try:
        archive = zipfile.ZipFile(io.BytesIO(source) if isinstance(source, bytes) else source)
    except (OSError, zipfile.BadZipFile, zipfile.LargeZipFile) as exc:
        raise error(f"{label}: not a readable zip file ({exc})") from None
    with archive:
        infos = archive.infolist()
        if len(infos) > max_members:
            raise error(f"{label}: {len(infos)} members, more than the {max_members} allowed")
        total = 0
        seen: set[str] = set()
        for info in infos:
            name = info.filename
            if not _MEMBER_NAME.fullmatch(name) or ".." in name:
                raise error(f"{label}: member name {name!r} is not a plain file name (a path component "
                            "or an odd character)")
            if name in seen:
                raise error(f"{label}: member {name!r} appears twice")
            seen.add(name)
            if info.flag_bits & 0x1:
                raise error(f"{label}: member {name!r} is encrypted")
            if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                raise error(f"{label}: member {name!r} uses compression method {info.compress_type}; "
                            "only stored or deflated members are read")
            total += info.file_size
            if total > max_bytes:
                raise error(f"{label}: more than {max_bytes} bytes uncompressed (at member {name!r}); "
                            "refusing to decompress it")
        out: dict[str, bytes] = {}
        for info in infos:
            try:
                with archive.open(info) as f:
                    data = f.read(info.file_size + 1)
            except (OSError, zipfile.BadZipFile, zlib.error, EOFError, RuntimeError, ValueError) as exc:
                raise error(f"{label}: member {info.filename!r} is corrupt ({exc})") from None
            if len(data) != info.file_size:
                raise error(f"{label}: member {info.filename!r} holds {len(data)} bytes, not the "
                            f"{info.file_size} it declares")
            out[info.filename] = data
    return out


def read_npy(data: bytes, label: str, *, error: type[HLMError] = RunError) -> np.ndarray:
    """An array from the bytes of a ``.npy`` file, never unpickled (``allow_pickle=False``).

    Raises:
        HLMError: ``error``, naming ``label``: not an array of numbers (an object array, say).
    """
    try:
        array = np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError, TypeError) as exc:
        raise error(f"{label}: not a plain numeric array ({exc})") from None
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "biuf":
        raise error(f"{label}: an array of {getattr(array, 'dtype', type(array))}, not of numbers")
    return array


def load_policy_table(source: str | os.PathLike[str] | bytes, label: str | None = None, *,
                      n_states: int | None = None, n_actions: int | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The action probabilities and modes of a policy table (``np.savez(probs=, modes=)``), checked.

    The file must hold exactly ``probs`` (floats, shape (states, actions)) and ``modes`` (integers,
    one per state, each an action). Probabilities must be finite, in [0, 1], each row summing to 1
    within 1e-6; sizes are bounded by ``n_states`` and ``n_actions`` where given (the world's
    counts: the shapes must then be exactly these) and by :data:`MAX_TABLE_ENTRIES`.

    Args:
        source: The ``.npz`` file, or its bytes.
        label: Its name in messages (default: the path).
        n_states: The number of rows the world needs, if known.
        n_actions: The number of actions, if known.

    Raises:
        RunError: An unreadable or malformed table, naming the file and what is wrong.
    """
    where = label if label is not None else ("<bytes>" if isinstance(source, bytes) else str(source))
    members = read_zip(source, where, max_members=2)
    if set(members) != {"probs.npy", "modes.npy"}:
        raise RunError(f"{where}: a policy table holds probs.npy and modes.npy, found "
                       f"{', '.join(sorted(members)) or 'nothing'}")
    probs = read_npy(members["probs.npy"], f"{where}: probs")
    modes = read_npy(members["modes.npy"], f"{where}: modes")
    problems = []
    if probs.ndim != 2 or probs.dtype.kind != "f" or probs.shape[0] < 1 or probs.shape[1] < 1:
        problems.append(f"probs must be a 2-D array of floats, found {probs.dtype} of shape {probs.shape}")
    elif probs.size > MAX_TABLE_ENTRIES:
        problems.append(f"probs has {probs.size} entries, more than {MAX_TABLE_ENTRIES}")
    elif ((n_states is not None and probs.shape[0] != n_states)
          or (n_actions is not None and probs.shape[1] != n_actions)):
        problems.append(f"probs has shape {probs.shape}, the world needs ({n_states}, {n_actions})")
    elif not np.all(np.isfinite(probs)) or np.any(probs < 0) or np.any(probs > 1):
        problems.append("probabilities must be finite and in [0, 1]")
    elif np.any(np.abs(probs.sum(axis=1) - 1.0) > 1e-6):
        problems.append("each row of probs must sum to 1 (within 1e-6)")
    if not problems:
        if modes.dtype.kind not in "iu" or modes.shape != (probs.shape[0],):
            problems.append(f"modes must be {probs.shape[0]} integers, found {modes.dtype} of shape "
                            f"{modes.shape}")
        elif np.any(modes < 0) or np.any(modes >= probs.shape[1]):
            problems.append(f"modes must be actions in 0 .. {probs.shape[1] - 1}")
    if problems:
        raise RunError(f"{where}: malformed policy table: " + "; ".join(problems))
    return probs.astype(np.float64), modes.astype(np.int64)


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
        looks: Looks a rollout-certifying run has taken (:class:`learning.icrl.looks.Looks`).
        records: Every committed iteration's record.
        subsystems: Each subsystem's progress, by name.
        world_settings: The environment's settings besides its name (the continuous labyrinth's
            reward), for a resume to make the same environment.
        env: The ``--env`` spec the run was made from (:mod:`learning.adapters.user_env`; None: an
            environment passed from Python, or a checkpoint written before it was recorded).
            A resume imports a spec that names code only when it is passed again.
        env_file: For ``--env FILE.py:NAME``, the file's absolute path (the spec may name it
            relative to another directory).
        environment: The environment's identity (:func:`learning.icrl.library.environment_identity`),
            which a resume checks; None in checkpoints written before it was recorded.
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
    env: str | None = None
    env_file: str | None = None
    environment: Mapping[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The checkpoint as ``state.json``'s data (format :data:`FORMAT_VERSION`)."""
        return {"format": FORMAT_VERSION, "model": MODEL_FILE, "world": self.world, "map": self.map,
                "world_settings": dict(self.world_settings), "env": self.env, "env_file": self.env_file,
                "environment": None if self.environment is None else dict(self.environment),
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

    def load_policy(self, rel: str, *, n_states: int | None = None, n_actions: int | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The action probabilities and modes of a saved policy table (:func:`load_policy_table`).

        Raises:
            RunError: The table cannot be read, or is malformed.
        """
        return load_policy_table(self.path / rel, n_states=n_states, n_actions=n_actions)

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
            env, env_file = data.get("env"), data.get("env_file")
            if not all(v is None or isinstance(v, str) for v in (env, env_file)):
                raise TypeError("env and env_file must be strings")
            return Checkpoint(world=data["world"], map=data.get("map"), env=env, env_file=env_file,
                              config=config,
                              status=data["status"], elapsed=float(data["elapsed"]),
                              lower=dict(data["lower"]), looks=int(looks), records=records,
                              subsystems=subsystems, world_settings=dict(data.get("world_settings", {})),
                              environment=(None if data.get("environment") is None
                                           else dict(data["environment"])))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RunError(f"{path}: corrupt checkpoint of format {fmt} ({type(exc).__name__}: {exc}); "
                           "start a new run in another --out") from None


def read_log(out: str | Path) -> list[dict[str, Any]]:
    """The records of a run folder's ``log.jsonl`` as JSON data (a torn last line is ignored).

    Records of schema 1 (the previous version's, without a ``schema`` key) and 2 are read as
    they are; :meth:`learning.runs.records.IterationRecord.from_json` makes typed records of them.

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
