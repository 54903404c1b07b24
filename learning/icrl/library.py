"""A run's subsystem library: written at every checkpoint, exported, and matched for reuse.

:func:`run_library` turns an ICRL run's per-subsystem progress into a
:class:`hlm.library.Library` (format in :mod:`hlm.library`), which the run
keeps as ``RUN/subsystems.yaml`` (:func:`library_text`, written at every
commit). :func:`export_library` copies it with the files it names (policy
tables or zips, trainer zips) to a folder of its own, so that it can move;
with ``rollouts`` it also measures fresh rollout counts of every policy,
independent of the counts the run chose the policy by, which certificates
may then use.

Reuse (:func:`reuse_sources`): in a new task, a subsystem taken from a
library with ``{from: LIB}`` is reused, and with ``hlm-train --reuse SRC``
so is every subsystem of the model equal *by value* to one of SRC's (same
entry conditions, exit condition and horizon). The environment must be the
one the library was trained on (:func:`environment_identity`), else
:class:`learning.runs.run_folder.RunError`.

Environment identity (:func:`environment_identity`): the kind of world, the
SHA-256 of its map and what changes its dynamics (a gridworld's slip
probability; PointMaze's package versions); for any other adapter with an
explicit MDP the SHA-256 of that MDP's transitions
(:func:`verification.whitebox.mdp_sha256`), else the version and parameters
its ``identity()`` declares, else only its name, noted as such. A run on
another map, or with other dynamics, has figures that mean nothing here.
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from importlib import metadata
from pathlib import Path
from typing import Any

from hlm.errors import HLMError
from hlm.library import (
    LIBRARY_FILE,
    Figures,
    FileRef,
    Library,
    LibrarySubsystem,
    describe_environment,
    dump_library,
    load_library,
    same_environment,
    sha256_of,
)
from hlm.model import Model, RolloutCounts, Subsystem
from learning.adapters.worlds import ContinuousWorld, World
from learning.core.adapter import EnvAdapter
from learning.core.config import ICRLConfig
from learning.runs.progress import SubsystemProgress
from learning.runs.run_folder import RunError, write_atomic
from verification.whitebox import mdp_sha256

__all__ = ["ReuseSource", "environment_identity", "environment_mismatch", "export_library", "library_text",
           "reuse_sources", "run_library", "same_environment"]


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "none"


def map_sha256(rows: Sequence[str]) -> str:
    """The SHA-256 of a map's rows, one line each (hex)."""
    return hashlib.sha256("".join(r + "\n" for r in rows).encode()).hexdigest()


NAME_ONLY_NOTE = ("name only: the adapter has no explicit MDP and declares no identity(), so nothing "
                  "more is checked")
"""The note of an adapter's identity that holds only its name."""
_DIGESTS: list[tuple[Any, str]] = []
"""The fingerprints of the last few explicit MDPs (a run records its identity at every commit)."""


def _mdp_digest(mdp: Any) -> str:
    for seen, digest in _DIGESTS:
        if seen is mdp:
            return digest
    digest = mdp_sha256(mdp)
    _DIGESTS.insert(0, (mdp, digest))
    del _DIGESTS[8:]
    return digest


def environment_identity(world: EnvAdapter) -> dict[str, Any]:
    """What makes two environments the same for a trained policy and its figures.

    A gridworld: its map's SHA-256 and slip probability. The continuous labyrinth: its map's
    SHA-256 and the versions of gymnasium-robotics and MuJoCo that simulate it. Any other
    adapter: ``{kind: adapter, name, mdp_sha256}`` where it has an explicit MDP (the SHA-256 of
    its transitions in a canonical, order-independent form with exact probabilities,
    :func:`verification.whitebox.mdp_sha256`; building the MDP is then part of starting a run);
    else ``{kind: adapter, name}`` and what its ``identity()`` returns (its version and
    parameters), if it declares one; else ``{kind: adapter, name, note}``, the note saying that
    only the name is checked (:data:`NAME_ONLY_NOTE`).
    """
    if isinstance(world, World):
        return {"kind": "gridworld", "map_sha256": map_sha256(world.layout.rows),
                "slip": float(world.slip_prob)}
    if isinstance(world, ContinuousWorld):
        return {"kind": "point-maze", "map_sha256": map_sha256(world.rows),
                "gymnasium_robotics": _version("gymnasium-robotics"), "mujoco": _version("mujoco")}
    out: dict[str, Any] = {"kind": "adapter", "name": world.name}
    mdp = world.explicit_mdp()
    if mdp is not None:
        return {**out, "mdp_sha256": _mdp_digest(mdp)}
    identity = getattr(world, "identity", None)
    if callable(identity):
        declared = dict(identity())
        return {**out, **{k: v for k, v in declared.items() if k not in out}}
    return {**out, "note": NAME_ONLY_NOTE}


def environment_mismatch(where: str, recorded: Mapping[str, Any], here: Mapping[str, Any], *,
                         way_out: str | None = None, accepted: bool = False, plural: bool = False) -> str:
    """The message of a mismatch of environments: where (``plural``: naming several libraries),
    both fingerprints shortly (values cut to 12 characters), and the way out (default: accepting
    the change; ``accepted``: it was)."""
    head = (f"{where} {'were' if plural else 'was'} trained on another environment "
            f"({describe_environment(recorded, 12)}) than this one ({describe_environment(here, 12)})")
    if accepted:
        return (f"{head}; the change was accepted (accept_env_change): every reused policy was measured "
                "on this environment, and the library's figures are not comparable")
    return head + "; its figures mean nothing here. " + (way_out or (
        "Use the environment it was trained on, or accept the change (accept_env_change=True, "
        "hlm-train --accept-env-change): every reused policy is then measured on this environment "
        "before any figure of it counts"))


def _actions(config: ICRLConfig) -> str:
    return "greedy" if config.deterministic else "sampled"


def _estimate_counts(progress: SubsystemProgress) -> tuple[RolloutCounts, ...]:
    """The counts behind a subsystem's estimate, with their entry states (pooled: state None)."""
    if not progress.counts:
        return ()
    if len(progress.counts) == len(progress.entry_values):
        return tuple(RolloutCounts(k, n, x) for (k, n), (x, _) in zip(progress.counts,
                                                                      progress.entry_values, strict=True))
    k = sum(c[0] for c in progress.counts)
    n = sum(c[1] for c in progress.counts)
    return (RolloutCounts(k, n),)


def _ref(folder: Path, rel: str) -> FileRef | None:
    if not rel:
        return None
    path = folder / rel
    return FileRef(rel, sha256_of(path), str(path))


def run_library(model: Model, progress: Mapping[str, SubsystemProgress], config: ICRLConfig,
                world: EnvAdapter, folder: Path, *,
                rollouts: Mapping[str, tuple[RolloutCounts, ...]] | None = None) -> Library:
    """The library of a run: each subsystem's conditions, files and figures.

    A subsystem the run has not measured (its estimate is the model file's guess) has no value.

    Args:
        model: The run's model.
        progress: Each subsystem's progress.
        config: The run's settings (estimator, actions, observation).
        world: The environment.
        folder: The run folder (file paths are relative to it).
        rollouts: Fresh certifying counts per subsystem, if measured.
    """
    subs: dict[str, LibrarySubsystem] = {}
    for s in model.subsystems:
        p = progress[s.name]
        exact = config.estimator == "exact" and p.measured is not None
        figures = Figures(
            estimator=config.estimator, actions=_actions(config),
            value=None if p.measured is None else float(p.estimate),
            exact_values=tuple((x, float(v)) for x, v in p.entry_values) if exact else (),
            estimate_rollouts=_estimate_counts(p) if p.measured is not None else (),
            rollouts=tuple((rollouts or {}).get(s.name, ())),
            cap=p.cap, cap_reason=p.cap_reason if p.cap is not None else None)
        subs[s.name] = LibrarySubsystem(
            name=s.name, entry=tuple(model.conditions[c] for c in s.entry),
            exit=model.conditions[s.exit], horizon=s.horizon,
            avoid=None if s.avoid is None else model.conditions[s.avoid],
            steps=p.policy_steps,
            policy=_ref(folder, p.policy_file), trainer=_ref(folder, p.trainer_file),
            figures=figures, training={"observation": config.ppo.observation})
    return Library(str(folder / LIBRARY_FILE), environment_identity(world), model.coordinates, subs)


def library_text(library: Library) -> str:
    """A run's ``subsystems.yaml`` (the run folder writes it at every commit)."""
    return dump_library(library, header=(
        "Subsystem library of this run, rewritten at every checkpoint (format: hlm/library.py).\n"
        "Use it in a model file with  library: {NAME: PATH}  and  SUB: {from: NAME}."))


def export_library(library: Library, out: str | Path, *, trainers: bool = True) -> Path:
    """Copy a library and the files it names beside ``out``, as a library of its own.

    The files go to ``OUT_STEM.files/`` next to ``out``, with their hashes checked before and
    after the copy, and ``out`` names them relative to itself. Without ``trainers`` only the
    policies are copied (a reused subsystem that must train further then starts a fresh network).

    Raises:
        RunError: A file is missing or changed.
    """
    out = Path(out)
    files = out.with_name(out.stem + ".files")
    files.mkdir(parents=True, exist_ok=True)
    try:
        library.check_files(library.subsystems)
    except HLMError as exc:
        raise RunError(str(exc)) from None
    subs: dict[str, LibrarySubsystem] = {}
    for name, sub in library.subsystems.items():
        refs: dict[str, FileRef | None] = {}
        for key in ("policy", "trainer"):
            ref: FileRef | None = getattr(sub, key)
            if ref is None or (key == "trainer" and not trainers):
                refs[key] = None
                continue
            target = files / Path(ref.file).name
            shutil.copyfile(ref.path, target)
            if sha256_of(target) != ref.sha256:
                raise RunError(f"{target}: the copy of {ref.path} does not match its SHA-256")
            refs[key] = FileRef(f"{files.name}/{target.name}", ref.sha256, str(target))
        subs[name] = replace(sub, policy=refs["policy"], trainer=refs["trainer"],
                             training=sub.training if refs["trainer"] is not None else {})
    exported = replace(library, file=str(out), subsystems=subs)
    write_atomic(out, dump_library(exported, header=(
        f"Subsystem library exported with copies of its files (by hlm-train export or "
        f"learning.icrl.library.export_library; format: hlm/library.py); its files are in {files.name}/.")))
    return out


@dataclass(frozen=True)
class ReuseSource:
    """Where a subsystem of a new task comes from.

    Attributes:
        name: The subsystem in the new task.
        library: The library file.
        source: Its name there.
        subsystem: The library's record of it.
    """

    name: str
    library: str
    source: str
    subsystem: LibrarySubsystem


def _matches(model: Model, s: Subsystem, lib: LibrarySubsystem) -> bool:
    """Whether a model's subsystem equals a library's by value (entry set, exit set, avoid set, horizon).

    An avoid set changes what the policy was trained for, so a subsystem with one and a subsystem
    without one (or with another) are different subsystems.
    """
    if s.horizon != lib.horizon or not model.conditions[s.exit].same_set(lib.exit):
        return False
    mine_avoid = None if s.avoid is None else model.conditions[s.avoid]
    if (mine_avoid is None) != (lib.avoid is None) or (
            mine_avoid is not None and lib.avoid is not None and not mine_avoid.same_set(lib.avoid)):
        return False
    mine = [model.conditions[c] for c in s.entry]
    if all(c.region is None for c in (*mine, *lib.entry)):
        union = set().union(*(c.state_set for c in mine))
        return union == set().union(*(c.state_set for c in lib.entry))
    return len(mine) == len(lib.entry) and all(any(a.same_set(b) for b in lib.entry) for a in mine)


def library_of(source: str | Path) -> Library:
    """The library of ``--reuse SRC``: a run folder (its ``subsystems.yaml``) or a library file.

    Raises:
        RunError: Neither, or unreadable.
    """
    path = Path(source)
    if path.is_dir():
        path = path / LIBRARY_FILE
    if not path.is_file():
        raise RunError(f"--reuse {source}: no subsystem library there (a run folder with {LIBRARY_FILE}, "
                       "or a library file)")
    try:
        return load_library(path)
    except HLMError as exc:
        raise RunError(str(exc)) from None


def reuse_sources(model: Model, world: EnvAdapter, reuse: Library | None, *,
                  accept_env_change: bool = False) -> dict[str, ReuseSource]:
    """The subsystems of a new task that start from a library, by name.

    Those taken with ``{from: LIB}`` come from their library; with ``reuse``, so does every
    other subsystem equal by value to one of its subsystems (the first such, in file order).
    File hashes are checked, and so is each library's environment against ``world``'s
    (:func:`same_environment`), unless ``accept_env_change``: the run then measures every reused
    policy on ``world`` before its figures count, as it always does
    (:meth:`learning.icrl.loop.ICRLRun.start`).

    Raises:
        RunError: A library was trained on another environment than ``world`` (naming the model
            file's line or the library and both fingerprints), or names a missing or changed file.
    """
    here = environment_identity(world)
    if model.environment is not None and not accept_env_change and not same_environment(model.environment,
                                                                                          here):
        names = ", ".join(f"{n}: {f}" for n, f in model.libraries.items())
        line = model.lines.get("library")
        where = f"{model.source}{f', line {line}' if line else ''} (library {names}): its libraries"
        raise RunError(environment_mismatch(where, model.environment, here, plural=True))
    if reuse is not None and not accept_env_change and not same_environment(reuse.environment, here):
        raise RunError(environment_mismatch(f"the reused library {reuse.file} (--reuse)", reuse.environment,
                                            here))
    out: dict[str, ReuseSource] = {}
    loaded = {} if reuse is None else {reuse.file: reuse}
    for s in model.subsystems:
        if s.origin is not None:
            if s.origin.file not in loaded:
                loaded[s.origin.file] = load_library(s.origin.file)
            lib = loaded[s.origin.file]
            out[s.name] = ReuseSource(s.name, s.origin.file, s.origin.name, lib.subsystems[s.origin.name])
        elif reuse is not None:
            match = next((sub for sub in reuse.subsystems.values() if _matches(model, s, sub)), None)
            if match is not None:
                try:
                    reuse.check_files([match.name])
                except HLMError as exc:
                    raise RunError(str(exc)) from None
                out[s.name] = ReuseSource(s.name, reuse.file, match.name, match)
    return out


def figures_fit(figures: Figures, config: ICRLConfig) -> bool:
    """Whether a library's figures were obtained as this run obtains its own (estimator, actions).

    Such figures are comparable with the run's own measurement of the stored policy; they are
    never taken in its place (a run measures every policy it loads, :meth:`learning.icrl.loop.ICRLRun.start`).
    """
    return figures.estimator == config.estimator and figures.actions == _actions(config) and \
        figures.estimate is not None
