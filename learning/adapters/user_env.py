"""Environments of one's own for ``hlm-train --env``: a Python file, a module, or a Gymnasium id.

Three forms of ``--env`` name an environment that is not built in:

- ``FILE.py:NAME``: the Python file FILE.py (a path) is loaded as a module of its own (its folder is
  on the import path while it loads and while NAME runs) and ``NAME()`` is called;
- ``module.path:NAME``: the module is imported, with the current directory on the import path as
  with ``python -m``, and ``NAME()`` is called;
- ``gym:ID``: a registered Gymnasium environment of the toy-text kind (FrozenLake-v1,
  CliffWalking-v1, Taxi-v4, ...): one whose ``unwrapped.P`` is its transition table
  ``{state: {action: [(probability, next state, reward, done), ...]}}`` over integer states and
  whose ``unwrapped.s`` is the state, which can be set (:func:`gym_adapter`).

``NAME()`` must return an :class:`~learning.core.adapter.EnvAdapter`, most simply a
:class:`~learning.core.adapter.GymAdapter` (``examples/keydoor.py``); anything else is a
:class:`~hlm.errors.ParameterError` naming the spec. :func:`learning.adapters.worlds.get_world` tells
the forms apart, in this order: a built-in name and ``point-maze[:MAP]``; ``gym:ID``; a spec whose
part before the last ``:`` ends in ``.py`` (a file); an existing file (a gridworld map); ``a.b:c``
(a module) (:func:`code_spec`).

Trust. Loading a file or a module runs its code. A run folder records the ``--env`` spec it was
trained on, and is someone else's as often as one's own, so it never runs code of itself: a
recorded spec that imports code is imported again (to resume, plot or export the run) only when
the same spec is passed again (:func:`spec_to_load`). Built-in worlds, maps (the run keeps a copy)
and ``gym:ID`` need nothing.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hlm.errors import ParameterError
from learning.core.adapter import EnvAdapter, GymAdapter
from learning.runs.run_folder import RunError

if TYPE_CHECKING:
    from hlm.model import Model
    from verification.whitebox import ExplicitMDP

__all__ = ["EnvSpec", "code_spec", "gym_adapter", "load_adapter", "same_spec", "spec_file", "spec_to_load"]

GYM_PREFIX = "gym:"
"""The prefix of ``--env gym:ID``."""
_MODULE = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
_NAME = re.compile(r"[A-Za-z_]\w*")
FORMS = "FILE.py:NAME, module.path:NAME or gym:ID"
"""The forms of an ``--env`` that is not built in, for messages."""


@dataclass(frozen=True)
class EnvSpec:
    """An ``--env`` spec that names code or a Gymnasium id.

    Attributes:
        text: The spec as given.
        kind: ``file`` (FILE.py:NAME), ``module`` (module.path:NAME) or ``gym`` (gym:ID).
        target: The file's path, the module's name, or the Gymnasium id.
        name: The function to call (None for ``gym``).
    """

    text: str
    kind: Literal["file", "module", "gym"]
    target: str
    name: str | None

    @property
    def imports_code(self) -> bool:
        """Whether making the environment imports a file or a module (which runs its code)."""
        return self.kind != "gym"


def code_spec(text: str) -> EnvSpec | None:
    """The spec ``text`` if it is ``gym:ID``, ``FILE.py:NAME`` or ``module.path:NAME``; None if it is
    an existing file (a map) or none of these (the caller's other forms, or an unknown name).

    Raises:
        ParameterError: ``gym:`` without an id, a ``.py`` file without ``:NAME`` or with a NAME that
            is not an identifier.
    """
    if text.startswith(GYM_PREFIX):
        env_id = text[len(GYM_PREFIX):]
        if not env_id:
            raise ParameterError(f"--env {text}: expected gym:ID, a registered Gymnasium id such as "
                                 "gym:FrozenLake-v1")
        return EnvSpec(text, "gym", env_id, None)
    head, colon, name = text.rpartition(":")
    if colon and head.endswith(".py"):
        if not _NAME.fullmatch(name):
            raise ParameterError(f"--env {text}: expected FILE.py:NAME with NAME the function that "
                                 f"returns the adapter, found NAME '{name}'")
        return EnvSpec(text, "file", head, name)
    if text.endswith(".py"):
        raise ParameterError(f"--env {text}: a Python file needs :NAME, the function in it that returns "
                             f"the adapter (e.g. --env {text}:adapter)")
    if Path(text).is_file():
        return None
    if colon and _MODULE.fullmatch(head) and _NAME.fullmatch(name):
        return EnvSpec(text, "module", head, name)
    return None


def load_adapter(spec: EnvSpec, model: Model | None = None) -> EnvAdapter:
    """The adapter a spec makes: the file's or module's ``NAME()``, or :func:`gym_adapter`.

    Args:
        spec: The spec (:func:`code_spec`).
        model: The model the run trains (``gym:ID`` needs it: its exits decide the failures).

    Raises:
        ParameterError: A missing file or module, no NAME in it, code that raises while it loads
            or while NAME runs, or a NAME that does not return an EnvAdapter; each naming the spec.
    """
    if spec.kind == "gym":
        return gym_adapter(spec.target, model)
    assert spec.name is not None
    if spec.kind == "file":
        module, where = _load_file(spec), spec.target
        scope = _on_path(str(Path(spec.target).resolve().parent))
    else:
        module, where = _import_module(spec), f"module {spec.target}"
        scope = _on_path(os.getcwd())
    made = getattr(module, spec.name, None)
    if made is None:
        defined = sorted(n for n, v in vars(module).items() if callable(v) and not n.startswith("_")
                         and getattr(v, "__module__", None) == module.__name__)
        raise ParameterError(f"--env {spec.text}: {where} defines no '{spec.name}'"
                             + (f" (it defines {', '.join(defined[:8])})" if defined else ""))
    if not callable(made):
        raise ParameterError(f"--env {spec.text}: '{spec.name}' in {where} is not a function (its type is "
                             f"{type(made).__name__}); NAME must be the function that returns the adapter")
    with scope:
        try:
            adapter = made()
        except Exception as exc:
            raise ParameterError(f"--env {spec.text}: {spec.name}() raised {type(exc).__name__}: "
                                 f"{exc}") from exc
    if not isinstance(adapter, EnvAdapter):
        raise ParameterError(f"--env {spec.text}: {spec.name}() returned an object of type "
                             f"{type(adapter).__name__}, not an EnvAdapter (learning.core.adapter; e.g. a "
                             "GymAdapter: README, 'Your own environment')")
    return adapter


@contextmanager
def _on_path(folder: str) -> Iterator[None]:
    """``folder`` first on the import path for the duration (removed again if it was not there)."""
    added = folder not in sys.path
    if added:
        sys.path.insert(0, folder)
    try:
        yield
    finally:
        if added and folder in sys.path:
            sys.path.remove(folder)


_LOADED: dict[str, Any] = {}
"""The modules ``FILE.py:NAME`` and ``module.path:NAME`` specs loaded in this process, by name."""


def loaded_modules() -> list[Any]:
    """The modules environment specs loaded here (:func:`learning.distributed.ray_pool.RayPool` sends their
    functions to Ray workers by value: a file's module, or one found in the driver's current
    directory, cannot be imported on a worker)."""
    return list(_LOADED.values())


def _load_file(spec: EnvSpec) -> Any:
    """The module of a ``FILE.py:NAME`` spec's file, loaded under a name of its own."""
    path = Path(spec.target)
    if not path.is_file():
        raise ParameterError(f"--env {spec.text}: no file {spec.target}")
    name = "hlm_env_" + re.sub(r"\W", "_", path.stem)
    found = importlib.util.spec_from_file_location(name, path)
    if found is None or found.loader is None:
        raise ParameterError(f"--env {spec.text}: {spec.target} cannot be loaded as Python")
    module = importlib.util.module_from_spec(found)
    sys.modules[name] = module  # dataclasses and pickling look classes up by module name
    try:
        with _on_path(str(path.resolve().parent)):
            found.loader.exec_module(module)
    except Exception as exc:
        sys.modules.pop(name, None)
        raise ParameterError(f"--env {spec.text}: loading {spec.target} raised {type(exc).__name__}: "
                             f"{exc}") from exc
    _LOADED[name] = module
    return module


def _import_module(spec: EnvSpec) -> Any:
    """The module of a ``module.path:NAME`` spec (the current directory on the import path)."""
    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.insert(0, here)  # as python -m does; kept, for the module's own later imports
    try:
        module = importlib.import_module(spec.target)
        _LOADED[module.__name__] = module
        return module
    except ModuleNotFoundError as exc:
        if exc.name is not None and spec.target.startswith(exc.name):
            raise ParameterError(f"--env {spec.text}: no module {spec.target} (looked in the current "
                                 f"directory {here} and the installed packages; a file is "
                                 "FILE.py:NAME)") from exc
        raise ParameterError(f"--env {spec.text}: importing {spec.target} raised ModuleNotFoundError: "
                             f"{exc}") from exc
    except Exception as exc:
        raise ParameterError(f"--env {spec.text}: importing {spec.target} raised {type(exc).__name__}: "
                             f"{exc}") from exc


# -- gym:ID ------------------------------------------------------------------------------------


def gym_adapter(env_id: str, model: Model | None = None) -> GymAdapter:
    """A :class:`~learning.core.adapter.GymAdapter` of a toy-text Gymnasium environment (``--env gym:ID``).

    States are Gymnasium's integers (the model file's states), the policy observes them (SB3
    one-hot encodes a ``Discrete`` space), an episode starts at a state by resetting and setting
    ``unwrapped.s``, and the explicit MDP is ``unwrapped.P`` (so estimates are exact). The
    environment runs unwrapped: its own time limit does not apply (a subsystem's episode ends at its
    exit, a failure or its horizon).

    Failures: a state that some transition of ``P`` enters with ``done=True`` is *terminal*
    (Gymnasium ends the episode there: FrozenLake's holes and goal, CliffWalking's goal, Taxi's
    drop-offs). A terminal state that is the exit state of a subsystem of ``model`` is where that
    subsystem succeeds; every other terminal state is a failure, where the episode ends and the
    task fails (no subsystem of the task continues from a state the environment ended): FrozenLake's
    holes, say. Failures absorb in the MDP; every other state keeps ``P``'s transitions, as the
    unwrapped environment steps them. Without a model every terminal state is a failure.

    Raises:
        ParameterError: An unknown or unregistered id, an environment without ``unwrapped.P`` over
            integer states, or a model whose conditions name states that are not the environment's
            (all of them, together).
    """
    import gymnasium as gym

    spec_text = GYM_PREFIX + env_id

    def make() -> Any:
        return gym.make(env_id).unwrapped

    try:
        probe = make()
    except gym.error.Error as exc:
        raise ParameterError(f"--env {spec_text}: {exc}") from None
    table = getattr(probe, "P", None)
    if not isinstance(table, dict) or not table or not all(
            isinstance(s, int | np.integer) and not isinstance(s, bool) for s in table):
        raise ParameterError(f"--env {spec_text}: {type(probe).__name__} has no transition table "
                             "unwrapped.P over integer states; gym:ID takes environments of the toy-text "
                             "kind (FrozenLake-v1, CliffWalking-v1, Taxi-v4); for another one write an "
                             "adapter and pass --env FILE.py:NAME or module.path:NAME")
    transitions: dict[Any, dict[Any, dict[Any, float]]] = {}
    terminal: set[int] = set()
    for s, acts in table.items():
        out: dict[Any, dict[Any, float]] = {}
        for a, outcomes in acts.items():
            dist: dict[Any, float] = {}
            for p, nxt, _reward, done in outcomes:
                if float(p) <= 0.0:
                    continue
                y = int(nxt)
                dist[y] = dist.get(y, 0.0) + float(p)
                if done:
                    terminal.add(y)
            out[int(a)] = dist
        transitions[int(s)] = out
    exits: set[int] = set()
    if model is not None:
        _check_states(spec_text, model, set(transitions))
        exits = {x for sub in model.subsystems for x in model.conditions[sub.exit].states
                 if isinstance(x, int)}
    failures = sorted(terminal - exits)
    failure_set = frozenset(failures)

    def start(env: Any, state: Any, seed: int | None) -> int:
        env.reset(seed=seed)
        env.unwrapped.s = int(state)
        return int(state)

    def mdp() -> ExplicitMDP:
        from verification.whitebox import explicit_mdp

        return explicit_mdp({s: acts for s, acts in transitions.items() if s not in failure_set},
                            failure=failures)

    def failure(states: Any) -> np.ndarray:
        return np.array([int(x) in failure_set for x in states], dtype=bool)

    return GymAdapter(name=spec_text, make=make, start=start, read_state=lambda env: int(env.unwrapped.s),
                      observe_states=lambda states: np.asarray([int(x) for x in states], dtype=np.int64),
                      failure=failure, mdp=mdp)


def _check_states(spec_text: str, model: Model, states: set[int]) -> None:
    """Every condition of ``model`` lists states of the environment (integers of ``P``)."""
    problems = []
    for name, condition in model.conditions.items():
        if getattr(condition, "region", None) is not None:
            problems.append(f"condition '{name}' is a region; {spec_text} has integer states: list them")
            continue
        bad = [x for x in condition.states
               if isinstance(x, bool) or not isinstance(x, int) or x not in states]
        if bad:
            problems.append(f"condition '{name}': {', '.join(map(repr, bad[:5]))} "
                            f"{'is not a state' if len(bad) == 1 else 'are not states'} of {spec_text} "
                            f"(integers 0 .. {max(states)})")
    if problems:
        raise ParameterError("the model does not fit the environment:\n  " + "\n  ".join(problems))


# -- what a run folder's recorded spec allows ---------------------------------------------------


def spec_file(text: str | None) -> str | None:
    """For ``FILE.py:NAME``, the file's absolute path (what a run folder records beside the spec);
    None for any other spec."""
    if text is None:
        return None
    try:
        spec = code_spec(text)
    except ParameterError:
        return None
    return str(Path(spec.target).resolve()) if spec is not None and spec.kind == "file" else None


def same_spec(given: str, recorded: str, recorded_file: str | None = None) -> bool:
    """Whether ``--env given`` names the environment a run recorded: the same text, or, for
    ``FILE.py:NAME``, the same NAME in the file the run recorded (``recorded_file``, its absolute
    path), however the path is written now."""
    if given == recorded:
        return True
    try:
        mine, theirs = code_spec(given), code_spec(recorded)
    except ParameterError:
        return False
    if mine is None or theirs is None or mine.kind != "file" or theirs.kind != "file":
        return False
    if mine.name != theirs.name:
        return False
    target = Path(recorded_file) if recorded_file else Path(theirs.target).resolve()
    return Path(mine.target).resolve() == target


def spec_to_load(run: str | Path, recorded: str | None, given: str | None,
                 recorded_file: str | None = None) -> str | None:
    """The ``--env`` spec to make a run's environment from, by the trust rule (module docstring).

    Args:
        run: The run folder (for messages).
        recorded: The spec its checkpoint records (None: a run started from Python, or by a version
            that did not record it).
        given: The ``--env`` passed now, if any.
        recorded_file: For a recorded ``FILE.py:NAME``, the file's absolute path.

    Returns:
        ``given`` where it may be loaded (it names code or a Gymnasium id, and the run recorded the
        same spec or none); the recorded ``gym:ID`` where nothing was passed; None where the run's
        own record (a built-in world, the folder's copy of a map) makes the environment.

    Raises:
        RunError: A recorded spec that imports code and no ``--env`` (saying what to pass), or an
            ``--env`` other than the recorded one.
    """
    if given is not None and recorded is not None and not same_spec(given, recorded, recorded_file):
        raise RunError(f"{run} was trained on --env {recorded}, not --env {given}; pass --env {recorded} "
                       "(a run resumes, plots and exports only on the environment it was trained on)")
    ours = code_spec(recorded) if recorded is not None else None
    if given is None:
        if ours is not None and ours.imports_code:
            raise RunError(f"{run} was trained on --env {recorded}; pass --env {recorded} to import it "
                           "(a run folder names code but never runs it unasked)")
        return recorded if ours is not None else None
    return given if code_spec(given) is not None else None
