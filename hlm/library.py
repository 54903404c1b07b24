"""Subsystem libraries: trained subsystems, their files and figures, for reuse in other tasks.

A library file (``subsystems.yaml`` in every ``hlm-train`` run folder, or
written by ``hlm-train export``) records, per subsystem, everything a new
task needs to use it without training it again::

    library: 1
    environment: {kind: gridworld, map_sha256: ..., slip: 0.1}   # where it was trained
    state: [x, y, vx, vy]                                        # only with region conditions
    subsystems:
      c1:
        entry: {start: [[1, 1, 0]]}              # conditions by value, as in a model file
        exit: {start_east_door: [[5, 2, 1]]}
        # avoid: {lava_nook: [[2, 3, 0], ...]}   # optional: the subsystem's avoid condition
        horizon: 100
        steps: 150000                            # training steps its policy took
        policy: {file: policies/c1.0006.npz, sha256: 9f...}   # relative to the library file
        trainer: {file: trainers/c1.0006.zip, sha256: 41...}  # optional: to train it further
        training: {observation: onehot}          # settings the trainer was made with
        figures:
          estimator: exact                       # exact (values on the known MDP) or rollouts
          actions: greedy                        # greedy or sampled
          value: 0.9934                          # the estimate: least value over entry states
          exact_values: [{state: [1, 1, 0], value: 0.9934}]
          estimate_rollouts: [...]               # counts that chose the policy: an estimate only
          rollouts: [...]                        # fresh counts, independent of that choice
          cap: 0.99                              # optional, with cap_reason
          cap_reason: n_max

Only ``figures.rollouts`` and ``figures.exact_values`` can enter a
certificate. ``estimate_rollouts`` are the counts the run used to pick and
stop training the policy (with its best snapshot kept, the best of several
evaluations): their success rate is a fair estimate to plan with, but a
bound computed from them would be biased upwards, so they are never used as
one. ``hlm-train export RUN --rollouts N`` measures fresh ``rollouts``.

Every file a library names carries its SHA-256; :func:`load_library`
checks the files of the subsystems asked for and refuses a missing or
changed one. Those files are relative paths to regular files inside the
library file's folder (symbolic links resolved; absolute paths, ``..``,
devices, FIFOs and directories refused), read with a size cap.

The library carries its own digest (``digest:``, written by
:func:`dump_library`): the SHA-256 of its canonical content
(:func:`library_digest`: everything :func:`library_data` holds, the
environment, conditions, horizons, steps, file references with their hashes,
training settings and figures, numbers as written), so an edited figure is
detected as surely as an edited policy file. A library without the line
(written before digests) is still read, with :attr:`Library.sealed` False:
edits of it go unnoticed, which the caller states. A model file names
libraries under ``library:`` (``lab: FILE``, or ``lab: {file: FILE, sha256:
DIGEST}`` to pin the content) and takes subsystems with ``{from: NAME}``
(:mod:`hlm.io`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from hlm.errors import ModelFileError, ModelReadError, UnknownNameError, did_you_mean
from hlm.fields import (
    Doc,
    check_keys,
    check_names,
    condition,
    condition_data,
    coordinates,
    describe,
    dump_yaml,
    exact_values,
    exact_values_data,
    integer,
    located_error,
    name_field,
    probability,
    read_document,
    read_file_text,
    rollouts,
    rollouts_data,
    shown_text,
)
from hlm.model import Condition, RolloutCounts, State
from hlm.numbers import Exact, exact_ratio

LIBRARY_FORMAT = 1
"""The library format this version reads and writes."""
LIBRARY_FILE = "subsystems.yaml"
"""A run folder's library."""

MAX_POLICY_BYTES = 1 << 30
"""Largest policy or trainer file a library may name (1 GiB); hashing reads at most this much."""

_TOP_KEYS = {"library": True, "digest": False, "environment": True, "state": False, "subsystems": True}
_HEX64 = re.compile(r"[0-9a-f]{64}\Z")
_SUBSYSTEM_KEYS = {"entry": True, "exit": True, "avoid": False, "horizon": True, "steps": True,
                   "policy": False, "trainer": False, "training": False, "figures": True}
_FILE_KEYS = {"file": True, "sha256": True}
_FIGURE_KEYS = {"estimator": True, "actions": True, "value": False, "exact_values": False,
                "estimate_rollouts": False, "rollouts": False, "cap": False, "cap_reason": False}
ESTIMATORS = ("exact", "rollouts")
ACTIONS = ("greedy", "sampled")


@dataclass(frozen=True)
class FileRef:
    """A file a library names, with its hash.

    Attributes:
        file: As written in the library (relative to the library file's folder).
        sha256: Its SHA-256, hex.
        path: The file's path (resolved against the library file's folder).
    """

    file: str
    sha256: str
    path: str


@dataclass(frozen=True)
class Figures:
    """How well a library's subsystem does, and how that was found out.

    Attributes:
        estimator: ``exact`` or ``rollouts``.
        actions: ``greedy`` or ``sampled``.
        value: The estimate (least value over entry states), if any.
        exact_values: Per entry state, the exact value (estimator ``exact``).
        estimate_rollouts: The counts behind the estimate (an estimate only).
        rollouts: Fresh counts for certificates.
        cap: The cap, if the subsystem was capped.
        cap_reason: Why (``n_max``, ``plateau``, ``optimal``, ``file``).
    """

    estimator: str
    actions: str
    value: float | None = None
    exact_values: tuple[tuple[State, float], ...] = ()
    estimate_rollouts: tuple[RolloutCounts, ...] = ()
    rollouts: tuple[RolloutCounts, ...] = ()
    cap: float | None = None
    cap_reason: str | None = None

    @property
    def estimate(self) -> float | None:
        """The success probability to plan with: the least exact value; else the rate of the fresh
        ``rollouts`` (least over entry states), which the choice of the policy did not bias; else
        ``value``."""
        if self.exact_values:
            return min(v for _, v in self.exact_values)
        if self.rollouts:
            per_state = [r for r in self.rollouts if r.state is not None]
            if per_state:
                return min((exact_ratio(r.successes, r.trials) for r in per_state), key=float)
            return exact_ratio(sum(r.successes for r in self.rollouts), sum(r.trials for r in self.rollouts))
        return self.value


@dataclass(frozen=True)
class LibrarySubsystem:
    """One subsystem of a library.

    Attributes:
        name: Its name in the library.
        entry: Its entry conditions, by value.
        exit: Its exit condition, by value.
        horizon: Its horizon.
        steps: Training steps its policy took.
        policy: Its policy file, if any.
        trainer: Its trainer file, if any.
        training: Settings its trainer was made with.
        figures: Its figures.
        avoid: Its avoid condition, by value (an episode fails on entering it), or None.
    """

    name: str
    entry: tuple[Condition, ...]
    exit: Condition
    horizon: int
    steps: int
    policy: FileRef | None
    trainer: FileRef | None
    figures: Figures
    training: Mapping[str, Any] = field(default_factory=dict)
    avoid: Condition | None = None

    @property
    def conditions(self) -> tuple[Condition, ...]:
        """Its entry conditions, its exit condition and its avoid condition (where it has one)."""
        return (*self.entry, self.exit, *(() if self.avoid is None else (self.avoid,)))


@dataclass(frozen=True)
class Library:
    """A library file's content.

    Attributes:
        file: The library file.
        environment: Where its subsystems were trained (compared for equality, never read).
        coordinates: The state's coordinate names, for regions; else None.
        subsystems: Its subsystems by name, in file order.
        lines: Line of each dotted path, for messages.
        sealed: Whether the file recorded its digest (and it matched); False for a library
            written before digests, whose edits go unnoticed.
    """

    file: str
    environment: Mapping[str, Any]
    coordinates: tuple[str, ...] | None
    subsystems: Mapping[str, LibrarySubsystem]
    lines: Mapping[str, int] = field(default_factory=dict, compare=False, repr=False)
    sealed: bool = field(default=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "subsystems", MappingProxyType(dict(self.subsystems)))

    @property
    def digest(self) -> str:
        """The SHA-256 of the library's canonical content (:func:`library_digest`), hex."""
        return library_digest(self)

    def error(self, problem: str, path: str) -> ModelFileError:
        """A located error in this library file."""
        return located_error(self.lines, self.file, problem, path)

    def check_files(self, names: Iterable[str]) -> None:
        """Check that the files of these subsystems exist and have their recorded SHA-256.

        Raises:
            ModelSchemaError: A file is missing, unreadable or changed (located in the library).
        """
        for name in names:
            sub = self.subsystems[name]
            for key, ref in (("policy", sub.policy), ("trainer", sub.trainer)):
                if ref is None:
                    continue
                where = f"subsystems.{name}.{key}.file"
                try:
                    digest = sha256_of(ref.path)
                except (OSError, ModelReadError) as exc:
                    reason = exc.problem if isinstance(exc, ModelReadError) else exc.strerror or str(exc)
                    raise self.error(f"cannot read {key} file {ref.path}: {reason}", where) from None
                if digest != ref.sha256:
                    raise self.error(
                        f"{key} file {ref.path} does not have the SHA-256 the library recorded "
                        f"({ref.sha256[:12]}...): the file changed after the library was written; "
                        "refusing to use it", f"subsystems.{name}.{key}.sha256")


def sha256_of(path: str | os.PathLike[str], limit: int = MAX_POLICY_BYTES) -> str:
    """The SHA-256 of a regular file's bytes, hex, reading at most ``limit`` bytes.

    Raises:
        OSError: It cannot be opened or read.
        ModelReadError: It is no regular file (a directory, a device, a FIFO) or larger than ``limit``.
    """
    file = os.fspath(path)
    fd = os.open(file, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ModelReadError("expected a regular file, found "
                                 + ("a directory" if stat.S_ISDIR(info.st_mode) else
                                    "a FIFO" if stat.S_ISFIFO(info.st_mode) else "a device or socket"),
                                 file=file)
        if info.st_size > limit:
            raise ModelReadError(f"expected at most {limit // 2 ** 20} MiB, found {info.st_size} bytes",
                                 file=file)
        h = hashlib.sha256()
        size = 0
        while True:
            block = os.read(fd, 1 << 20)
            if not block:
                break
            size += len(block)
            if size > limit:
                raise ModelReadError(f"expected at most {limit // 2 ** 20} MiB, found more", file=file)
            h.update(block)
    finally:
        os.close(fd)
    return h.hexdigest()


def same_environment(recorded: Mapping[str, Any], here: Mapping[str, Any]) -> bool:
    """Whether a recorded environment identity is this one's (a name-only note is no part of it)."""
    def key(env: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in env.items() if k != "note"}

    return key(recorded) == key(here)


def describe_environment(environment: Mapping[str, Any], width: int | None = None) -> str:
    """A library's environment record in one line, for messages (values cut to ``width`` characters)."""
    return ", ".join(f"{k} {str(v)[:width]}" for k, v in environment.items())


def sha256_field(doc: Doc, value: Any, path: str) -> str:
    """A SHA-256 field: 64 lowercase hex digits."""
    digest = name_field(doc, value, path)
    if not _HEX64.match(digest):
        raise doc.error(f"expected a SHA-256 (64 lowercase hex digits), found {shown_text(digest)}", path)
    return digest


def _file_ref(doc: Doc, value: Any, path: str, folder: Path) -> FileRef:
    """A policy or trainer file: a relative path to a file inside the library file's folder."""
    check_keys(doc, value, path, _FILE_KEYS, "a file reference")
    where = f"{path}.file"
    file = name_field(doc, value["file"], where)
    digest = sha256_field(doc, value["sha256"], f"{path}.sha256")
    rule = ("expected a relative path to a file inside the library's folder (such as "
            "policies/c1.0006.npz)")
    parts = file.replace("\\", "/").split("/")
    if (os.path.isabs(file) or file.startswith(("/", "\\")) or "\\" in file or ".." in parts
            or (len(file) > 1 and file[1] == ":") or not file.isprintable()):
        raise doc.error(f"{rule}, found {shown_text(file)}", where)
    target = folder / file
    try:
        base = folder.resolve(strict=False)
        real = target.resolve(strict=False)
    except (OSError, RuntimeError) as exc:  # a symbolic-link loop
        raise doc.error(f"cannot resolve {shown_text(file)}: {exc}", where) from None
    if not real.is_relative_to(base) or real == base:
        raise doc.error(f"{rule}, found {shown_text(file)}, which leads to {shown_text(os.fspath(real))} "
                        "outside it", where)
    try:
        mode = os.stat(real).st_mode
    except OSError:
        mode = None  # a missing file: check_files says so when the subsystem is used
    if mode is not None and not stat.S_ISREG(mode):
        raise doc.error(f"{rule}, found {shown_text(file)}, which is no regular file", where)
    return FileRef(file, digest, os.fspath(target))


def _single(doc: Doc, value: Any, path: str, coords: tuple[str, ...] | None, what: str
            ) -> list[Condition]:
    if not isinstance(value, dict) or not value:
        raise doc.error(f"expected {what}: a mapping of condition names to their states or regions, "
                        f"found {describe(value)}", path)
    check_names(doc, value, path, "condition name")
    return [condition(doc, name, v, f"{path}.{name}", coords) for name, v in value.items()]


def _figures(doc: Doc, value: Any, path: str, coords: tuple[str, ...] | None) -> Figures:
    check_keys(doc, value, path, _FIGURE_KEYS, "figures")
    estimator = name_field(doc, value["estimator"], f"{path}.estimator")
    if estimator not in ESTIMATORS:
        raise doc.error(f"expected estimator {' or '.join(ESTIMATORS)}, found '{estimator}'",
                        f"{path}.estimator")
    actions = name_field(doc, value["actions"], f"{path}.actions")
    if actions not in ACTIONS:
        raise doc.error(f"expected actions {' or '.join(ACTIONS)}, found '{actions}'", f"{path}.actions")
    out: dict[str, Any] = {}
    for key in ("value", "cap"):
        if value.get(key) is not None:
            out[key] = probability(doc, value[key], f"{path}.{key}")
    if value.get("cap_reason") is not None:
        out["cap_reason"] = name_field(doc, value["cap_reason"], f"{path}.cap_reason")
    if "exact_values" in value:
        out["exact_values"] = exact_values(doc, value["exact_values"], f"{path}.exact_values", coords)
    for key in ("estimate_rollouts", "rollouts"):
        if key in value:
            out[key] = rollouts(doc, value[key], f"{path}.{key}", coords)
    return Figures(estimator, actions, **out)


def parse_library(text: str, file: str = "<string>") -> Library:
    """Parse a library document (format :data:`LIBRARY_FORMAT`); file paths resolve against ``file``'s folder.

    Raises:
        ModelSyntaxError: Not YAML.
        ModelSchemaError: A field is missing, unknown, mistyped or out of range.
    """
    doc, raw = read_document(text, file, f"a subsystem library (library: {LIBRARY_FORMAT}, ...)",
                             f"a subsystem library (a mapping with library: {LIBRARY_FORMAT}, ...)")
    if "library" not in raw:
        raise doc.error(f"missing required key 'library' (expected library: {LIBRARY_FORMAT}); is this "
                        "a subsystem library?", "")
    if isinstance(raw["library"], bool) or raw["library"] != LIBRARY_FORMAT:
        raise doc.error(f"unsupported library format: expected {LIBRARY_FORMAT}, found "
                        f"{describe(raw['library'])}", "library")
    check_keys(doc, raw, "", _TOP_KEYS, "a subsystem library")
    if not isinstance(raw["environment"], dict):
        raise doc.error(f"expected the environment (a mapping), found {describe(raw['environment'])}",
                        "environment")
    coords = coordinates(doc, raw["state"]) if "state" in raw else None
    folder = Path(file).parent
    subs_raw = raw["subsystems"]
    if not isinstance(subs_raw, dict):
        raise doc.error(f"expected a mapping of subsystems, found {describe(subs_raw)}", "subsystems")
    check_names(doc, subs_raw, "subsystems", "subsystem name")
    subsystems: dict[str, LibrarySubsystem] = {}
    for name, value in subs_raw.items():
        path = f"subsystems.{name}"
        check_keys(doc, value, path, _SUBSYSTEM_KEYS, f"library subsystem '{name}'")
        entry = _single(doc, value["entry"], f"{path}.entry", coords, "entry conditions")
        exits = _single(doc, value["exit"], f"{path}.exit", coords, "the exit condition")
        if len(exits) != 1:
            raise doc.error(f"expected one exit condition, found {len(exits)}", f"{path}.exit")
        avoid = None
        if "avoid" in value:
            avoids = _single(doc, value["avoid"], f"{path}.avoid", coords, "the avoid condition")
            if len(avoids) != 1:
                raise doc.error(f"expected one avoid condition, found {len(avoids)}", f"{path}.avoid")
            avoid = avoids[0]
        training = value.get("training", {})
        if not isinstance(training, dict):
            raise doc.error(f"expected training settings (a mapping), found {describe(training)}",
                            f"{path}.training")
        subsystems[name] = LibrarySubsystem(
            name=name, entry=tuple(entry), exit=exits[0],
            horizon=integer(doc, value["horizon"], f"{path}.horizon", 1, "a positive horizon"),
            steps=integer(doc, value["steps"], f"{path}.steps", 0, "a step count"),
            policy=_file_ref(doc, value["policy"], f"{path}.policy", folder) if "policy" in value else None,
            trainer=(_file_ref(doc, value["trainer"], f"{path}.trainer", folder)
                     if "trainer" in value else None),
            figures=_figures(doc, value["figures"], f"{path}.figures", coords),
            training=dict(training), avoid=avoid)
    library = Library(file, dict(raw["environment"]), coords, subsystems, doc.lines)
    if "digest" not in raw:
        return library
    recorded = sha256_field(doc, raw["digest"], "digest")
    actual = library.digest
    if recorded != actual:
        raise doc.error(f"the library's content has SHA-256 {actual}, its digest records {recorded}: the "
                        "library was edited after it was written (its figures, conditions or file "
                        "references); refusing it", "digest")
    return replace(library, sealed=True)


def load_library(path: str | os.PathLike[str]) -> Library:
    """Read a library file (:func:`parse_library`).

    Raises:
        ModelReadError: It cannot be read.
    """
    file = os.fspath(path)
    return parse_library(read_file_text(file, "subsystem library"), file)


def subsystem_of(library: Library, name: str, doc: Doc, path: str) -> LibrarySubsystem:
    """The library's subsystem ``name``; a located error in ``doc`` if it has none."""
    if name not in library.subsystems:
        raise doc.error(f"library {library.file} has no subsystem '{name}'"
                        f"{did_you_mean(name, library.subsystems)}", path, UnknownNameError)
    return library.subsystems[name]


def _ref_data(ref: FileRef | None) -> dict[str, str] | None:
    return None if ref is None else {"file": ref.file, "sha256": ref.sha256}


def library_data(library: Library) -> dict[str, Any]:
    """The library as YAML data, as :func:`parse_library` reads it."""
    subs: dict[str, Any] = {}
    for name, sub in library.subsystems.items():
        fig = sub.figures
        figures: dict[str, Any] = {"estimator": fig.estimator, "actions": fig.actions,
                                   "value": fig.value}
        if fig.exact_values:
            figures["exact_values"] = exact_values_data(fig.exact_values)
        if fig.estimate_rollouts:
            figures["estimate_rollouts"] = rollouts_data(fig.estimate_rollouts)
        if fig.rollouts:
            figures["rollouts"] = rollouts_data(fig.rollouts)
        if fig.cap is not None:
            figures["cap"] = fig.cap
            figures["cap_reason"] = fig.cap_reason
        data: dict[str, Any] = {
            "entry": {c.name: condition_data(c) for c in sub.entry},
            "exit": {sub.exit.name: condition_data(sub.exit)}}
        if sub.avoid is not None:  # only where set: the digests of libraries without avoid sets stay
            data["avoid"] = {sub.avoid.name: condition_data(sub.avoid)}
        data.update({"horizon": sub.horizon, "steps": sub.steps})
        for key, ref in (("policy", sub.policy), ("trainer", sub.trainer)):
            if ref is not None:
                data[key] = _ref_data(ref)
        if sub.training:
            data["training"] = dict(sub.training)
        data["figures"] = figures
        subs[name] = data
    out: dict[str, Any] = {"library": LIBRARY_FORMAT, "environment": dict(library.environment)}
    if library.coordinates is not None:
        out["state"] = list(library.coordinates)
    out["subsystems"] = subs
    return out


def _canonical(value: Any) -> str:
    """Canonical JSON-like text of YAML data: numbers as written, keys in order, types kept apart."""
    if value is None or isinstance(value, bool):
        return json.dumps(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return value.decimal() if isinstance(value, Exact) else repr(float(value))
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ",".join(_canonical(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ",".join(f"{json.dumps(str(k), ensure_ascii=False)}:{_canonical(v)}"
                              for k, v in value.items()) + "}"
    return json.dumps(f"{type(value).__name__}:{value}", ensure_ascii=False)


def library_digest(library: Library) -> str:
    """The SHA-256 of the library's canonical content, hex: what ``digest:`` records.

    It covers everything :func:`library_data` holds (the format, environment,
    coordinates, and per subsystem its conditions (its avoid condition included),
    horizon, steps, file references with their hashes, training settings and
    figures) in file order, numbers as
    written (``0.9`` and ``0.90`` are one number, ``1`` and ``1.0`` two). Comments
    and layout are not content.
    """
    return hashlib.sha256(_canonical(library_data(library)).encode("utf-8")).hexdigest()


def dump_library(library: Library, header: str = "") -> str:
    """The library as YAML text with its digest (``header`` lines become comments at the top)."""
    data = library_data(library)
    out = {"library": data.pop("library"), "digest": library_digest(library), **data}
    return dump_yaml(out, header)


def stamp_library_file(path: str | os.PathLike[str]) -> str:
    """Write (or replace) the ``digest:`` line of a library file in place, keeping its layout; the digest.

    For libraries written before digests, and for bundled ones whose files were converted.

    Raises:
        ModelFileError: The file is no valid library (a wrong digest line is replaced).
    """
    file = os.fspath(path)
    text = read_file_text(file, "subsystem library")
    lines = [line for line in text.splitlines(keepends=True) if not line.startswith("digest:")]
    digest = parse_library("".join(lines), file).digest
    at = next(i for i, line in enumerate(lines) if line.startswith("library:"))
    lines.insert(at + 1, f"digest: {digest}\n")
    Path(file).write_text("".join(lines), encoding="utf-8")
    return digest
