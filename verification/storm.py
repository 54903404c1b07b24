"""Cross-checking with Storm (stormpy 2.0).

:func:`check_prism` parses an exported PRISM model, instantiates its
parameters, builds it (exact rational arithmetic, or floating point with
Storm's sound environment), checks ``Pmax=? [ F "goal" ]`` with scheduler
extraction, and maps the result back to the HLM: states through the
valuation of ``hlm_s`` and choices through their PRISM action labels, never
through Storm's internal state or choice indices. :func:`check_sparse_mdp`
checks an explicitly built sparse model (no PRISM text), which is how the
benchmarks time Storm's solver alone.

stormpy is imported lazily; without it these functions raise
:class:`~hlm.errors.MissingDependencyError` naming ``hlm-toolkit[storm]``.
"""

from __future__ import annotations

import importlib
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from hlm.build import HighLevelModel, ParamValues
from hlm.errors import BackendError, MissingDependencyError
from hlm.labelled import LabelledHLM
from verification.mdp import SparseMDP
from verification.prism import (
    STATE_VARIABLE,
    instantiation,
    labelled_to_prism,
    properties_path,
    read_identifiers,
    to_prism,
)

DEFAULT_PROPERTY = 'Pmax=? [ F "goal" ]'


def import_stormpy() -> ModuleType:
    """Import stormpy, or raise MissingDependencyError naming the extra to install."""
    try:
        return importlib.import_module("stormpy")
    except ImportError:
        raise MissingDependencyError("stormpy", "storm") from None


@dataclass(frozen=True)
class StormResult:
    """Storm's answer for an exported HLM.

    Attributes:
        value: Pmax of reaching "goal" from the initial state.
        values: Pmax per HLM state (keyed by the value of ``hlm_s``) that
            Storm built, i.e. every state reachable from the initial one.
        policy: Per built HLM state, the subsystem Storm's optimal scheduler
            runs (None for the unlabelled self-loops of goal and failure).
        holds: Storm's verdict on ``Pmax>=T [ F "goal" ]`` if the
            properties hold such a bound, else None.
        exact: Whether exact rational arithmetic was used.
        n_states: States of the built model.
        n_choices: Choices of the built model.
        build_seconds: Time to parse and build.
        check_seconds: Time to model-check.
    """

    value: float
    values: Mapping[int, float] = field(repr=False)
    policy: Mapping[int, str | None] = field(repr=False)
    holds: bool | None
    exact: bool
    n_states: int
    n_choices: int
    build_seconds: float
    check_seconds: float


SOUND_PRECISION = Fraction(1, 10**12)


def _environment(stormpy: ModuleType, exact: bool) -> Any:
    """Storm's exact environment, or its sound one with an absolute precision of 1e-12.

    Storm's sound default stops at a *relative* precision of 1e-6, too loose
    to compare with our results at 1e-9.
    """
    if exact:
        return stormpy.environments.exact()
    env = stormpy.environments.sound()
    minmax = env.solver().min_max()
    minmax.precision = stormpy.Rational(SOUND_PRECISION)
    minmax.relative_termination_criterion = False
    return env


def _instantiated(stormpy: ModuleType, path: Path, props_text: str,
                  constants: Mapping[str, float] | None) -> tuple[Any, Any]:
    """The PRISM program at ``path`` and its properties, every undefined constant given a value.

    Raises:
        BackendError: Some undefined constant has no value in ``constants``.
    """
    program = stormpy.parse_prism_program(str(path))
    properties = stormpy.parse_properties(props_text, program)
    undefined = sorted(c.name for c in program.constants if not c.defined)
    given = dict(constants or {})
    missing = [c for c in undefined if c not in given]
    if missing:
        raise BackendError(f"{path}: no values for the parameters {', '.join(missing)}")
    if undefined:
        program, properties = stormpy.instantiate_constants(
            program, {c: given[c] for c in undefined}, properties)
    return program, properties


def check_prism(model_path: str | os.PathLike[str], constants: Mapping[str, float] | None = None,
                *, exact: bool = False) -> StormResult:
    """Model-check an exported HLM with Storm.

    Args:
        model_path: A PRISM file written by :func:`verification.prism.to_prism`;
            the properties file beside it is used when present.
        constants: Values of undefined constants (``{"p_c0": 0.95}``).
        exact: Exact rational arithmetic instead of Storm's sound floating point.

    Raises:
        BackendError: Storm fails, or constants remain undefined.
    """
    stormpy = import_stormpy()
    path = Path(model_path)
    text = path.read_text(encoding="utf-8")
    names = read_identifiers(text)
    props_file = properties_path(path)
    props_text = (props_file.read_text(encoding="utf-8") if props_file.exists()
                  else DEFAULT_PROPERTY)
    t0 = time.perf_counter()
    try:
        program, properties = _instantiated(stormpy, path, props_text, constants)
        options = stormpy.BuilderOptions(properties)
        options.set_build_choice_labels(True)
        options.set_build_state_valuations(True)
        model = stormpy.build_model[stormpy.Rational if exact else float](program, options=options)
    except BackendError:
        raise
    except Exception as exc:  # stormpy raises its own C++-derived exceptions
        raise BackendError(f"{path}: Storm could not parse or build the model: {exc}") from None
    t1 = time.perf_counter()
    env = _environment(stormpy, exact)
    quantitative = [p for p in properties if "=?" in str(p.get_raw_formula())]
    bounded = [p for p in properties if "=?" not in str(p.get_raw_formula())]
    if not quantitative:
        raise BackendError(f"{props_file}: no Pmax=? property to check")
    result = stormpy.model_checking(model, quantitative[0], extract_scheduler=True, environment=env)
    holds = None
    if bounded:
        verdict = stormpy.model_checking(model, bounded[0], only_initial_states=True, environment=env)
        holds = bool(verdict[model.initial_states[0]])
    t2 = time.perf_counter()

    var = next(v for v in model.state_valuations.get_all_variables() if v.name == STATE_VARIABLE)
    scheduler = result.get_scheduler()
    # Choice -> action label, one pass per label (asking per choice costs O(labels) each time).
    label_of: dict[int, str] = {}
    labeling = model.choice_labeling
    for label in labeling.get_labels():
        for choice in labeling.get_choices(label):
            label_of[int(choice)] = label
    starts = model.nondeterministic_choice_indices
    n = model.nr_states
    values: dict[int, float] = {}
    policy: dict[int, str | None] = {}
    for s in range(n):
        h = int(model.state_valuations.get_value(s, var))
        values[h] = float(result.get_value(s))
        local = scheduler.get_choice(s).get_deterministic_choice()
        ident = label_of.get(int(starts[s]) + int(local))
        policy[h] = None if ident is None else names.get(ident, ident)
    initial = int(model.state_valuations.get_value(model.initial_states[0], var))
    return StormResult(value=values[initial], values=values, policy=policy,
                       holds=holds, exact=exact, n_states=n, n_choices=model.nr_choices,
                       build_seconds=t1 - t0, check_seconds=t2 - t1)


def check_hlm(hlm: HighLevelModel, params: ParamValues, *, exact: bool = False,
              threshold: float | None = None) -> StormResult:
    """Export the HLM (parametric), instantiate it with ``params`` and check it with Storm."""
    export = to_prism(hlm, None, threshold=threshold)
    with tempfile.TemporaryDirectory(prefix="hlm-storm-") as tmp:
        model_path, _ = export.write(Path(tmp) / "hlm.prism")
        return check_prism(model_path, instantiation(export, hlm, params), exact=exact)


def explicit_mdp(stormpy: ModuleType, value_type: Any, row_group: np.ndarray, indptr: np.ndarray,
                 indices: np.ndarray, value: Callable[[int], Any], loop: Any,
                 labels: Mapping[str, Sequence[int] | np.ndarray]) -> Any:
    """A Storm sparse MDP from CSR rows grouped by state (the layout of :class:`SparseMDP`).

    Args:
        stormpy: The stormpy module.
        value_type: The matrix entries' type: ``float``, or ``stormpy.Interval`` for an interval MDP.
        row_group: Per state, the first of its rows (length n_states + 1).
        indptr: The CSR row pointers.
        indices: The CSR column (successor state) of each entry.
        value: The Storm value of entry k (a float, or an interval).
        loop: The value of the self-loop given to a state without rows (Storm
            needs a choice in every state).
        labels: State labels and the states that carry them.

    Complexity: O(states + rows + entries) calls into stormpy.
    """
    n = int(row_group.shape[0] - 1)
    builder = stormpy.datastructures.SparseMatrixBuilder[value_type](0, 0, 0, False, True, n)
    row = 0
    for s in range(n):
        builder.new_row_group(row)
        lo, hi = int(row_group[s]), int(row_group[s + 1])
        if lo == hi:
            builder.add_next_value(row, s, loop)
            row += 1
            continue
        for r in range(lo, hi):
            for k in range(int(indptr[r]), int(indptr[r + 1])):
                builder.add_next_value(row, int(indices[k]), value(k))
            row += 1
    matrix = builder.build(row, n, n)
    labeling = stormpy.models.StateLabeling(n)
    for name, states in labels.items():
        labeling.add_label(name)
        labeling.set_states(name, stormpy.datastructures.BitVector(n, [int(x) for x in states]))
    components = stormpy.models.SparseModelComponents[value_type](
        transition_matrix=matrix, state_labeling=labeling)
    return stormpy.models.SparseMdp[value_type](components)


def check_sparse_mdp(mdp: SparseMDP, target: np.ndarray, initial: int, *,
                     exact: bool = False) -> tuple[np.ndarray, float, float]:
    """Pmax(F target) of every state of an explicit MDP, computed by Storm.

    States without rows get a self-loop (Storm needs a choice in every state).

    Returns:
        (values, build_seconds, check_seconds).
    """
    stormpy = import_stormpy()
    t0 = time.perf_counter()
    data = mdp.matrix.data
    model = explicit_mdp(stormpy, float, mdp.row_group, mdp.matrix.indptr, mdp.matrix.indices,
                         lambda k: float(data[k]), 1.0, {"goal": np.flatnonzero(target), "init": [initial]})
    prop = stormpy.parse_properties(DEFAULT_PROPERTY)[0]
    t1 = time.perf_counter()
    result = stormpy.model_checking(model, prop, environment=_environment(stormpy, exact))
    values = np.array(result.get_value_vector(), dtype=np.float64)
    t2 = time.perf_counter()
    return values, t1 - t0, t2 - t1


@dataclass(frozen=True)
class StormTaskResult:
    """Storm's answer for an exported labelled HLM (:func:`verification.prism.labelled_to_prism`).

    Attributes:
        value: ``Pmax=? [ FORMULA ]`` from the initial state (Storm's LTL engine: its own
            product with a deterministic automaton from its bundled Spot).
        holds: Storm's verdict on ``Pmax>=T [ FORMULA ]`` if the properties hold such a bound.
        exact: Whether exact rational arithmetic was used.
        n_states: States of the built model (the labelled HLM's reachable states).
        build_seconds: Time to parse and build.
        check_seconds: Time to model-check.
    """

    value: float
    holds: bool | None
    exact: bool
    n_states: int
    build_seconds: float
    check_seconds: float
    exact_value: Fraction | None = None


def check_task_prism(model_path: str | os.PathLike[str], constants: Mapping[str, float] | None = None,
                     *, exact: bool = False) -> StormTaskResult:
    """Model-check an exported labelled HLM's LTL properties with Storm.

    Raises:
        BackendError: Storm fails, or constants remain undefined.
    """
    stormpy = import_stormpy()
    path = Path(model_path)
    props_text = properties_path(path).read_text(encoding="utf-8")
    t0 = time.perf_counter()
    try:
        program, properties = _instantiated(stormpy, path, props_text, constants)
        model = stormpy.build_model[stormpy.Rational if exact else float](
            program, options=stormpy.BuilderOptions(properties))
        t1 = time.perf_counter()
        env = _environment(stormpy, exact)
        init = model.initial_states[0]
        values = []
        for prop in properties:
            res = stormpy.model_checking(model, prop, only_initial_states=True, environment=env)
            values.append(res.get_value(init) if res.is_quantitative() else bool(res[init]))
    except BackendError:
        raise
    except Exception as exc:  # stormpy raises its own C++-derived exceptions
        raise BackendError(f"{path}: Storm could not check the task: {exc}") from None
    t2 = time.perf_counter()
    raw = values[0]
    exact_value = Fraction(str(raw)) if exact else None
    holds = bool(values[1]) if len(values) > 1 else None
    return StormTaskResult(value=float(exact_value) if exact_value is not None else float(raw), holds=holds,
                           exact=exact, n_states=model.nr_states, build_seconds=t1 - t0,
                           check_seconds=t2 - t1, exact_value=exact_value)


def check_labelled(hlm: LabelledHLM, params: ParamValues, *, exact: bool = False,
                   threshold: float | None = None) -> StormTaskResult:
    """Export the labelled HLM (parametric), instantiate it with ``params`` and check its task with Storm."""
    export = labelled_to_prism(hlm, None, threshold=threshold)
    with tempfile.TemporaryDirectory(prefix="hlm-storm-") as tmp:
        model_path, _ = export.write(Path(tmp) / "hlm.prism")
        return check_task_prism(model_path, instantiation(export, hlm, params), exact=exact)
