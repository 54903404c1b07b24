"""Export of the HLM as a PRISM MDP (parametric or instantiated) plus its properties.

The exported file has one module whose variable ``hlm_s`` numbers the HLM
states (the numbering of :attr:`hlm.build.HighLevelModel.states`, listed in
the header), one labelled command ``[<subsystem>]`` per (state, available
subsystem), a constant ``p_<subsystem>`` per subsystem (left undefined, so
the model is a pMDP, or given a value), explicit self-loops on the absorbing
goal and failure states, and the labels ``"goal"`` and ``"fail"``. The header
lists, per HLM state, the environment states of its class that the model
names and, for a model with region conditions, the exit conditions whose
sets make up the class (:attr:`hlm.build.HLMState.conditions`). PRISM and
Storm read it; the properties file beside it asks ``Pmax=? [ F "goal" ]``
and, given a threshold, ``Pmax>=T [ F "goal" ]``.

Every text written into the files is safe there: names and paths in comments
pass :func:`comment_text` (one line, control characters escaped; model names
also follow :data:`hlm.fields.NAME_RULE`), labels and keywords are fixed, and
subsystem names that are not PRISM identifiers (or are keywords) get an
identifier; every such renaming is written as a comment
(``// subsystem "c-1" = c_1``) and returned, and :func:`read_identifiers`
reads it back, so the mapping is reversible.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hlm.build import HighLevelModel, ParamValues
from hlm.io import format_state
from hlm.labelled import LabelledHLM
from hlm.task import TaskError

STATE_VARIABLE = "hlm_s"
MODULE_NAME = "hlm"
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
# PRISM's and Storm's reserved words (PRISM manual, "Reserved words"; Storm adds a few).
PRISM_KEYWORDS = frozenset({
    "A", "bool", "clock", "const", "ctmc", "C", "double", "dtmc", "E", "endinit", "endinvariant",
    "endmodule", "endobservables", "endplayer", "endrewards", "endsystem", "false", "formula",
    "filter", "func", "F", "global", "G", "init", "invariant", "I", "int", "label", "ma", "max",
    "mdp", "min", "module", "nondeterministic", "observable", "observables", "of", "Pmax", "Pmin",
    "P", "player", "pomdp", "popt", "probabilistic", "prob", "pta", "rate", "rewards", "Rmax",
    "Rmin", "R", "S", "smg", "stochastic", "system", "true", "U", "W", "X",
})
_MAPPING_LINE = re.compile(r'^// subsystem (".*") = ([A-Za-z_][A-Za-z0-9_]*)\s*$')


@dataclass(frozen=True)
class PrismExport:
    """A PRISM model of an HLM and its properties.

    Attributes:
        model: The PRISM model text.
        properties: The properties text.
        identifiers: Subsystem name -> PRISM identifier (action label; the
            parameter constant is ``p_`` + identifier).
        parametric: Whether some constant is left undefined.
    """

    model: str
    properties: str
    identifiers: Mapping[str, str]
    parametric: bool

    def constant(self, subsystem: str) -> str:
        """The PRISM constant holding the subsystem's success probability."""
        return "p_" + self.identifiers[subsystem]

    def write(self, path: str | os.PathLike[str]) -> tuple[Path, Path]:
        """Write the model to ``path`` and the properties beside it (suffix ``.props``)."""
        model_path = Path(path)
        props_path = properties_path(model_path)
        model_path.write_text(self.model, encoding="utf-8")
        props_path.write_text(self.properties, encoding="utf-8")
        return model_path, props_path


def properties_path(model_path: str | os.PathLike[str]) -> Path:
    """Where the properties of an exported model live: the same name with ``.props``."""
    return Path(model_path).with_suffix(".props")


def prism_identifiers(names: tuple[str, ...]) -> dict[str, str]:
    """An injective map from subsystem names to PRISM identifiers.

    Legal identifiers that are not reserved map to themselves; any other name
    gets its illegal characters replaced by ``_`` (and a leading ``_`` where
    it would start with a digit or be reserved), plus a numeric suffix where
    that collides. An action ``a`` also takes the constant ``p_a``, so no
    identifier may equal another's constant.
    """
    reserved = set(PRISM_KEYWORDS) | {STATE_VARIABLE, MODULE_NAME}
    used: set[str] = set(reserved)
    out: dict[str, str] = {}

    def free(ident: str) -> bool:
        return ident not in used and "p_" + ident not in used

    legal = [n for n in names if _IDENT.match(n) and n not in reserved]
    for n in legal:
        if free(n):
            out[n] = n
            used.update((n, "p_" + n))
    for n in names:
        if n in out:
            continue
        base = re.sub(r"[^A-Za-z0-9_]", "_", n) or "_"
        if not re.match(r"[A-Za-z_]", base) or base in reserved:
            base = "_" + base
        ident, k = base, 0
        while not free(ident):
            k += 1
            ident = f"{base}_{k}"
        out[n] = ident
        used.update((ident, "p_" + ident))
    return out


def read_identifiers(model_text: str) -> dict[str, str]:
    """PRISM identifier -> subsystem name, from an exported model's comments.

    Identifiers without a mapping comment are subsystem names themselves.
    """
    out: dict[str, str] = {}
    for line in model_text.splitlines():
        m = _MAPPING_LINE.match(line)
        if m:
            out[m.group(2)] = json.loads(m.group(1))
    return out


def comment_text(text: str) -> str:
    """Text safe inside a PRISM ``//`` comment: one line, every non-printable character escaped.

    A newline (or any control or separator character) in a name or path would end
    the comment and leave the rest as PRISM code; it is written ``\\n`` or ``\\uXXXX``.
    """
    if text.isprintable():
        return text
    out = []
    for ch in text:
        if ch.isprintable():
            out.append(ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\r":
            out.append("\\r")
        elif ch == "\t":
            out.append("\\t")
        else:
            out.append(f"\\u{ord(ch):04x}" if ord(ch) < 0x10000 else f"\\U{ord(ch):08x}")
    return "".join(out)


def _fmt_prob(x: float) -> str:
    return repr(float(x))


def _renaming_comments(kind: str, heading: str, ids: Mapping[str, str]) -> list[str]:
    """Comments ``// KIND "NAME" = IDENT`` for every name written as another identifier."""
    renamed = [(n, i) for n, i in ids.items() if n != i]
    if not renamed:
        return []
    return [f"// {heading}:", *(f"// {kind} {json.dumps(n)} = {i}" for n, i in renamed)]


def _constants(names: tuple[str, ...], ids: Mapping[str, str], p: np.ndarray | None) -> list[str]:
    """One ``const double p_<ident>`` per subsystem: undefined (parametric) or with its value."""
    return [f"const double p_{ids[n]};" if p is None else f"const double p_{ids[n]} = {_fmt_prob(p[c])};"
            for c, n in enumerate(names)]


def _choice(ident: str, state: int, succ: int, fail: int) -> str:
    """Subsystem ``ident``'s command in HLM state ``state``: succ(c) with p_c, else the failure state."""
    v, const = STATE_VARIABLE, "p_" + ident
    return f"  [{ident}] {v}={state} -> {const} : ({v}'={succ}) + (1 - {const}) : ({v}'={fail});"


def to_prism(hlm: HighLevelModel, params: ParamValues | None = None, *,
             threshold: float | None = None, max_listed_states: int = 4) -> PrismExport:
    """Export the HLM as a PRISM MDP.

    Args:
        hlm: The HLM.
        params: Values for the constants ``p_<subsystem>``; None leaves every
            constant undefined (a parametric model).
        threshold: If given, the properties file also holds
            ``Pmax>=threshold [ F "goal" ]``.
        max_listed_states: Environment states (and conditions) listed per HLM state in the header.
    """
    ids = prism_identifiers(hlm.subsystems)
    p = None if params is None else hlm.params(params)
    v = STATE_VARIABLE
    spec = hlm.model
    lines = [
        f"// hlm-toolkit: high-level model of '{comment_text(spec.name)}' ({comment_text(spec.source)})",
        f"// {hlm.n_states} HLM states, {len(hlm.subsystems)} subsystems; "
        f"{v} numbers the HLM states:",
    ]
    for st in hlm.states:
        shown = ", ".join(format_state(x) for x in st.env_states[:max_listed_states])
        more = len(st.env_states) - max_listed_states
        if more > 0:
            shown += f", ... ({more} more)"
        if st.conditions:  # a region model: the exit conditions whose sets make up the class
            regions = ", ".join(st.conditions[:max_listed_states])
            if len(st.conditions) > max_listed_states:
                regions += f", ... ({len(st.conditions) - max_listed_states} more)"
            shown = "; ".join(filter(None, [shown, f"conditions {regions}"]))
        line = f"//   {v}={st.index}: {st.label}" + (f"  {shown}" if shown else "")
        lines.append(comment_text(line))
    lines += _renaming_comments("subsystem", "subsystem names mapped to PRISM identifiers", ids)
    lines += ["", "mdp", "", *_constants(hlm.subsystems, ids, p)]
    lines += ["", f"module {MODULE_NAME}", f"  {v} : [0..{hlm.n_states - 1}] init {hlm.initial};", ""]
    fail = hlm.fail
    for st in hlm.states:
        lines.extend(_choice(ids[hlm.subsystems[c]], st.index, hlm.succ[c], fail) for c in st.available)
    lines += [f"  [] {v}={hlm.goal} -> 1 : ({v}'={hlm.goal});",
              f"  [] {v}={fail} -> 1 : ({v}'={fail});",
              "endmodule", "",
              f'label "goal" = {v}={hlm.goal};',
              f'label "fail" = {v}={fail};', ""]
    props = [f"// properties of the HLM of '{comment_text(spec.name)}'", 'Pmax=? [ F "goal" ];']
    if threshold is not None:
        props.append(f'Pmax>={_fmt_prob(threshold)} [ F "goal" ];')
    return PrismExport(model="\n".join(lines), properties="\n".join(props) + "\n",
                       identifiers=ids, parametric=p is None)


def instantiation(export: PrismExport, hlm: HighLevelModel | LabelledHLM,
                  params: ParamValues) -> dict[str, float]:
    """Constant name -> value for instantiating a parametric export."""
    p: np.ndarray = hlm.params(params)
    return {export.constant(n): float(p[c]) for c, n in enumerate(hlm.subsystems)}


LABEL_RESERVED = frozenset({"init", "deadlock", "fail"})
"""Labels PRISM and Storm define themselves, and the export's own."""


def label_identifiers(atoms: tuple[str, ...]) -> dict[str, str]:
    """An injective map from the task's condition names to PRISM label names (as
    :func:`prism_identifiers`, also avoiding ``init``, ``deadlock`` and ``fail``)."""
    ids = prism_identifiers(atoms)
    taken = set(ids.values())
    for a, i in list(ids.items()):
        if i in LABEL_RESERVED:
            k, new = 0, "_" + i
            while new in taken:
                k += 1
                new = f"_{i}_{k}"
            ids[a] = new
            taken.add(new)
    return ids


def labelled_to_prism(hlm: LabelledHLM, params: ParamValues | None = None, *,
                      threshold: float | None = None) -> PrismExport:
    """Export the labelled HLM of a ``task:`` model as a PRISM MDP, its task as an LTL property.

    As :func:`to_prism`, with: a self-loop on every absorbing state (``end`` classes and the
    failure state), one label per condition the formula names (true in the states that satisfy
    it; mapping comments ``// condition "NAME" = LABEL`` where the label is not the name), the
    label ``"fail"``, and the properties ``Pmax=? [ FORMULA ]`` (:meth:`hlm.task.Task.prism`)
    and, given a threshold, ``Pmax>=T [ FORMULA ]``.
    """
    ids = prism_identifiers(hlm.subsystems)
    labels = label_identifiers(hlm.task.atoms)
    p = None if params is None else hlm.params(params)
    v = STATE_VARIABLE
    spec = hlm.model
    lines = [
        f"// hlm-toolkit: labelled high-level model of '{comment_text(spec.name)}' "
        f"({comment_text(spec.source)})",
        f"// task: {comment_text(hlm.task.text)}",
        f"// {hlm.n_states} HLM states, {len(hlm.subsystems)} subsystems; {v} numbers the HLM states:",
    ]
    for st in hlm.states:
        made = ", ".join(st.sets[:4]) + (f", ... ({len(st.sets) - 4} more)" if len(st.sets) > 4 else "")
        lines.append(comment_text(f"//   {v}={st.index}: {st.label}" + (f"  ({made})" if made else "")))
    lines += _renaming_comments("subsystem", "subsystem names mapped to PRISM identifiers", ids)
    lines += _renaming_comments("condition", "condition names mapped to PRISM labels", labels)
    lines += ["", "mdp", "", *_constants(hlm.subsystems, ids, p)]
    lines += ["", f"module {MODULE_NAME}", f"  {v} : [0..{hlm.n_states - 1}] init {hlm.initial};", ""]
    for st in hlm.states:
        if st.kind != "inner":
            lines.append(f"  [] {v}={st.index} -> 1 : ({v}'={st.index});")
            continue
        lines.extend(_choice(ids[hlm.subsystems[c]], st.index, hlm.succ[c], hlm.fail) for c in st.available)
    lines += ["endmodule", ""]
    for atom in hlm.task.atoms:
        where = " | ".join(f"{v}={st.index}" for st in hlm.states if atom in st.labels) or "false"
        lines.append(f'label "{labels[atom]}" = {where};')
    lines += [f'label "fail" = {v}={hlm.fail};', ""]
    try:
        formula = hlm.task.prism(labels)
    except ValueError as exc:  # the rendering's size limit: <-> and xor double their operands
        raise TaskError(f"{exc}; --export-prism and --storm need a smaller formula", file=spec.source,
                        path="task", line=spec.line_of("task")) from None
    props = [f"// properties of the labelled HLM of '{comment_text(spec.name)}'", f"Pmax=? [ {formula} ];"]
    if threshold is not None:
        props.append(f"Pmax>={_fmt_prob(threshold)} [ {formula} ];")
    return PrismExport(model="\n".join(lines), properties="\n".join(props) + "\n",
                       identifiers=ids, parametric=p is None)
