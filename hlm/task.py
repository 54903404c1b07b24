"""Temporal-logic tasks: a co-safe LTL formula over condition names, and its automaton of good prefixes.

A model states its task either as ``target: NAME`` (reach the set, ``F NAME``) or as
``task: FORMULA``, an LTL formula in Spot's syntax whose atomic propositions are condition
names (a name that is not a bare identifier is written in double quotes: ``F "room 1"``).

Only **co-safe** formulas are tasks: every run that satisfies one has a finite prefix after
which any continuation satisfies it too (a *good prefix*). Spot classes each formula in the
Manna-Pnueli hierarchy (``spot.mp_class``, a semantic test); the guarantee class and the class
below it (``B``: guarantee and safety, such as ``X a`` or ``true``) are accepted, any other is a
located error that names the class and, where making ``W`` strong (``U``) and ``R`` strong
(``M``) gives a co-safe formula, shows that stronger formula (it is not equivalent: it asks
more).

The automaton (:class:`CoSafeAutomaton`) is Spot's deterministic, complete Büchi automaton of
the formula, made plain data: per state its outgoing edges, each a propositional guard over the
atoms and a destination. A state is *accepting* when every infinite word read from it is
accepted (its language is universal): for a deterministic complete Büchi automaton that is when
no cycle of non-accepting edges can be reached from it. A word satisfies a co-safe formula
exactly when its run reaches such a state (a good prefix leads to a state whose residual
language is universal, and the residual of a deterministic automaton is its state's language),
so reachability of accepting states on a product decides the task. Everything after
:func:`parse_task` is pure Python; Spot is needed only to read a formula.

Input is bounded (files from others are hostile): at most :data:`MAX_FORMULA_CHARS` characters,
:data:`MAX_ATOMS` atoms and :data:`MAX_AUTOMATON_STATES` automaton states.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hlm.errors import ModelFileError, UnknownNameError

MAX_FORMULA_CHARS = 1000
"""Longest formula read."""
MAX_ATOMS = 16
"""Most distinct atomic propositions in a formula."""
MAX_AUTOMATON_STATES = 10_000
"""Most states of a formula's automaton."""

Tree = tuple[Any, ...]
"""A formula as nested tuples: ``("ap", name)``, ``("true",)``, ``("false",)``, ``(op, child, ...)``
with op one of ``! & | -> <-> xor X F G U R W M``."""

_CLASSES = {"B": "guarantee and safety", "G": "guarantee", "S": "safety", "O": "obligation",
            "P": "persistence", "R": "recurrence", "T": "reactivity"}
"""Spot's Manna-Pnueli classes (``spot.mp_class``), in words."""
CO_SAFE_CLASSES = frozenset({"B", "G"})


class TaskError(ModelFileError):
    """Raised when a ``task:`` formula cannot be read, is not co-safe or names an unknown condition."""


def _import_spot() -> Any:
    try:
        import spot  # the spottl wheel (mypy: ignore_missing_imports where it is absent)
    except ImportError as exc:
        raise ImportError("a task: formula needs Spot (pip install 'hlm-toolkit[ltl]', the spottl "
                          "wheel)") from exc
    return spot


def holds(guard: Tree, labels: Collection[str]) -> bool:
    """Whether a propositional guard holds where exactly the atoms ``labels`` are true."""
    op = guard[0]
    if op == "ap":
        return guard[1] in labels
    if op == "true":
        return True
    if op == "false":
        return False
    if op == "!":
        return not holds(guard[1], labels)
    if op == "&":
        return all(holds(g, labels) for g in guard[1:])
    if op == "|":
        return any(holds(g, labels) for g in guard[1:])
    if op == "->":
        return not holds(guard[1], labels) or holds(guard[2], labels)
    if op == "<->":
        return holds(guard[1], labels) == holds(guard[2], labels)
    if op == "xor":
        return holds(guard[1], labels) != holds(guard[2], labels)
    raise ValueError(f"not a propositional guard: {op!r}")


@dataclass(frozen=True)
class CoSafeAutomaton:
    """A deterministic complete automaton of a co-safe formula's good prefixes.

    Attributes:
        atoms: The atomic propositions (condition names), sorted.
        initial: The initial state.
        edges: Per state, its outgoing edges ``(guard, destination)``; for every set of true
            atoms exactly one guard of each state holds.
        accepting: The states whose language is universal (module docstring); every edge of
            one leads to an accepting state.
    """

    atoms: tuple[str, ...]
    initial: int
    edges: tuple[tuple[tuple[Tree, int], ...], ...]
    accepting: frozenset[int]
    _steps: dict[tuple[int, frozenset[str]], int] = field(default_factory=dict, init=False, repr=False,
                                                          compare=False)

    @property
    def n_states(self) -> int:
        """Number of automaton states."""
        return len(self.edges)

    def step(self, q: int, labels: frozenset[str]) -> int:
        """The state after reading, in state ``q``, a letter where exactly ``labels`` hold."""
        key = (q, labels)
        out = self._steps.get(key)
        if out is None:
            found = [dst for guard, dst in self.edges[q] if holds(guard, labels)]
            if len(found) != 1:
                raise ValueError(f"automaton state {q} has {len(found)} edges for {sorted(labels)}")
            out = self._steps[key] = found[0]
        return out

    def accepts_forever(self, q: int, labels: frozenset[str]) -> bool:
        """Whether reading the letter ``labels`` forever from ``q`` reaches an accepting state."""
        seen: set[int] = set()
        while q not in seen:
            if q in self.accepting:
                return True
            seen.add(q)
            q = self.step(q, labels)
        return q in self.accepting

    def accepts(self, word: Sequence[frozenset[str]]) -> bool:
        """Whether the word ``word[0] word[1] ... word[-1] word[-1] ...`` (its last letter repeated
        forever) satisfies the formula."""
        q = self.initial
        for letter in word[:-1]:
            q = self.step(q, letter)
            if q in self.accepting:
                return True
        return bool(word) and self.accepts_forever(q, word[-1])


@dataclass(frozen=True)
class Task:
    """A co-safe LTL task over condition names.

    Attributes:
        text: The formula as written in the model file.
        formula: Spot's rendering of it (its normal form).
        tree: The formula as nested tuples (:data:`Tree`).
        atoms: The condition names it uses, sorted.
        automaton: Its automaton of good prefixes.
        mp_class: Spot's Manna-Pnueli class letter (``B`` or ``G``).
    """

    text: str
    formula: str
    tree: Tree
    atoms: tuple[str, ...]
    automaton: CoSafeAutomaton
    mp_class: str

    def prism(self, label: Mapping[str, str]) -> str:
        """The formula in PRISM's (and Storm's) property syntax, atom ``a`` written ``"label[a]"``.

        Storm's parser takes ``U``, ``F``, ``G``, ``X``, ``!``, ``&`` and ``|`` inside path formulas,
        so the rest is written with them: ``a W b`` is ``(a U b) | G a``, ``a R b`` is
        ``!(!a U !b)``, ``a M b`` is ``b U (a & b)``, ``a -> b`` is ``!a | b``, ``a <-> b`` is
        ``(a & b) | (!a & !b)`` and ``xor`` its negation.
        """
        return to_prism(self.tree, label)


MAX_PRISM_CHARS = 1_000_000
"""Longest PRISM rendering of a formula (``<->`` doubles its operands: nested, it grows fast)."""


def to_prism(tree: Tree, label: Mapping[str, str]) -> str:
    """A formula tree in PRISM's property syntax (:meth:`Task.prism`).

    Raises:
        ValueError: The rendering would be longer than :data:`MAX_PRISM_CHARS`.
    """
    op = str(tree[0])

    def sub(k: int) -> str:
        return to_prism(tree[k], label)

    if op == "ap":
        out = f'"{label[tree[1]]}"'
    elif op in ("true", "false"):
        out = op
    elif op == "!":
        out = f"!({sub(1)})"
    elif op in ("&", "|"):
        out = "(" + f" {op} ".join(to_prism(t, label) for t in tree[1:]) + ")"
    elif op == "->":
        out = f"(!({sub(1)}) | {sub(2)})"
    elif op in ("<->", "xor"):
        a, b = sub(1), sub(2)
        out = f"(({a} & {b}) | (!({a}) & !({b})))" if op == "<->" else f"(({a} & !({b})) | (!({a}) & {b}))"
    elif op in ("X", "F", "G"):
        out = f"({op} {sub(1)})"
    elif op == "U":
        out = f"({sub(1)} U {sub(2)})"
    elif op == "W":
        a = sub(1)
        out = f"(({a} U {sub(2)}) | (G {a}))"
    elif op == "R":
        out = f"!((!({sub(1)})) U (!({sub(2)})))"
    elif op == "M":
        b = sub(2)
        out = f"({b} U ({sub(1)} & {b}))"
    else:
        raise ValueError(f"unknown operator {op!r}")
    if len(out) > MAX_PRISM_CHARS:
        raise ValueError(f"the formula in PRISM's syntax has more than {MAX_PRISM_CHARS:,} characters")
    return out


def _tree(spot: Any, f: Any) -> Tree:
    """Spot's formula as a :data:`Tree` (LTL operators only)."""
    k = f.kind()
    if k == spot.op_ap:
        return ("ap", f.ap_name())
    if k == spot.op_tt:
        return ("true",)
    if k == spot.op_ff:
        return ("false",)
    ops = {spot.op_Not: "!", spot.op_And: "&", spot.op_Or: "|", spot.op_Implies: "->",
           spot.op_Equiv: "<->", spot.op_Xor: "xor", spot.op_X: "X", spot.op_F: "F", spot.op_G: "G",
           spot.op_U: "U", spot.op_R: "R", spot.op_W: "W", spot.op_M: "M"}
    if k not in ops:
        raise ValueError(f"operator {f.kindstr()} is not LTL")
    return (ops[k], *(_tree(spot, f[i]) for i in range(f.size())))


def _strengthen(tree: Tree) -> Tree:
    """The formula with every ``W`` made ``U`` and every ``R`` made ``M`` (it implies the original)."""
    if tree[0] in ("ap", "true", "false"):
        return tree
    op = {"W": "U", "R": "M"}.get(tree[0], tree[0])
    return (op, *(_strengthen(t) for t in tree[1:]))


def _text(tree: Tree) -> str:
    """A tree in Spot's syntax (atoms quoted)."""
    op = str(tree[0])
    if op == "ap":
        return f'"{tree[1]}"'  # condition names hold no quote (hlm.fields.NAME_RULE)
    if op in ("true", "false"):
        return op
    if op in ("!", "X", "F", "G"):
        return f"{op}({_text(tree[1])})"
    return "(" + f" {op} ".join(_text(t) for t in tree[1:]) + ")"


def _universal_states(edges: Sequence[Sequence[tuple[int, bool]]]) -> frozenset[int]:
    """States of a deterministic complete Büchi automaton whose language is universal.

    ``edges[q]`` lists ``(destination, accepting)``. A word is rejected when its run ends in a
    cycle of non-accepting edges, so a state is universal when it reaches no state on such a
    cycle.
    """
    n = len(edges)
    # States on a cycle of non-accepting edges: iteratively drop states without a non-accepting
    # successor in the remaining set (what is left lies on or leads into such cycles), then keep
    # those that can reach themselves.
    succ: list[list[int]] = [[d for d, acc in edges[q] if not acc] for q in range(n)]
    pred: list[list[int]] = [[] for _ in range(n)]
    for q in range(n):
        for d in succ[q]:
            pred[d].append(q)
    out_deg = [len(s) for s in succ]
    alive = [True] * n
    stack = [q for q in range(n) if out_deg[q] == 0]
    while stack:
        q = stack.pop()
        if not alive[q]:
            continue
        alive[q] = False
        for p in pred[q]:
            if alive[p]:
                out_deg[p] -= 1
                if out_deg[p] == 0:
                    stack.append(p)
    # Every alive state has an infinite non-accepting path: a rejected word starts there.
    # Universal: states that reach no alive state along any edges.
    back: list[list[int]] = [[] for _ in range(n)]
    for q in range(n):
        for d, _ in edges[q]:
            back[d].append(q)
    bad = [False] * n
    stack = [q for q in range(n) if alive[q]]
    for q in stack:
        bad[q] = True
    while stack:
        q = stack.pop()
        for p in back[q]:
            if not bad[p]:
                bad[p] = True
                stack.append(p)
    return frozenset(q for q in range(n) if not bad[q])


SMALL_FORMULA = 6
"""Formulas with at most this many temporal operators are classified and translated in-process;
larger ones in a child process bounded by :data:`TRANSLATE_CPU_SECONDS` and
:data:`TRANSLATE_MEMORY_BYTES` (their automata can grow exponentially: ``F a1 & ... & F a12``
takes Spot 25 s and 0.9 GB, ``F a1 & ... & F a10`` 2 s)."""
TRANSLATE_CPU_SECONDS = 3
TRANSLATE_MEMORY_BYTES = 512 << 20


class _TooCostly(Exception):
    """The bounded child ran out of time or memory."""


def _temporal_operators(tree: Tree) -> int:
    if tree[0] in ("ap", "true", "false"):
        return 0
    return int(tree[0] in ("X", "F", "G", "U", "R", "W", "M")) + sum(_temporal_operators(t) for t in tree[1:])


def _untuple(x: Any) -> Any:
    """JSON lists back to the tuples of a :data:`Tree`."""
    return tuple(_untuple(v) for v in x) if isinstance(x, list) else x


def _classify_and_translate(text: str) -> dict[str, Any]:
    """Spot's class of a formula (already read and checked) and, if co-safe, its automaton as plain
    data: ``class``, ``stronger`` (a co-safe strengthening, or None), ``initial`` and per state the
    edges ``[guard, destination, accepting]``; or ``problem``, a message."""
    spot = _import_spot()
    f = spot.formula(text)
    cls = str(spot.mp_class(f))
    out: dict[str, Any] = {"class": cls, "stronger": None}
    if cls not in CO_SAFE_CLASSES:
        tree = _tree(spot, f)
        stronger = _strengthen(tree)
        if stronger != tree:
            g = spot.formula(_text(stronger))
            if str(spot.mp_class(g)) in CO_SAFE_CLASSES:
                out["stronger"] = str(g)
        return out
    aut = spot.translate(f, "Buchi", "deterministic", "complete", "state-based")
    if aut.num_states() > MAX_AUTOMATON_STATES:
        out["problem"] = (f"the formula's automaton has {aut.num_states()} states; at most "
                          f"{MAX_AUTOMATON_STATES} are allowed")
        return out
    acc = aut.acc()
    all_accepting = bool(acc.is_t())
    if not (spot.is_deterministic(aut) and spot.is_complete(aut)) or not (
            all_accepting or acc.is_f() or acc.is_buchi()):  # pragma: no cover - Spot's duty
        out["problem"] = "Spot gave no deterministic complete Büchi automaton for the formula"
        return out
    bdict = aut.get_dict()
    edges: list[list[list[Any]]] = [[] for _ in range(aut.num_states())]
    for e in aut.edges():
        guard = _tree(spot, spot.bdd_to_formula(e.cond, bdict))
        edges[e.src].append([guard, int(e.dst), all_accepting or (not acc.is_f() and bool(e.acc.count()))])
    out["initial"] = int(aut.get_init_state_number())
    out["edges"] = edges
    return out


def _bounded(fn: Callable[[str], dict[str, Any]], arg: str) -> dict[str, Any]:
    """``fn(arg)`` in a forked child limited to :data:`TRANSLATE_CPU_SECONDS` of CPU and
    :data:`TRANSLATE_MEMORY_BYTES` more address space; its answer comes back as JSON.

    Raises:
        _TooCostly: The child hit a limit (or died).
    """
    import json
    import os
    import resource
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child (coverage does not follow it)
        code = 0
        try:
            os.close(read_end)
            resource.setrlimit(resource.RLIMIT_CPU, (TRANSLATE_CPU_SECONDS, TRANSLATE_CPU_SECONDS + 1))
            with open("/proc/self/statm") as fh:
                size = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
            limit = size + TRANSLATE_MEMORY_BYTES
            hard = resource.getrlimit(resource.RLIMIT_AS)[1]
            if hard != resource.RLIM_INFINITY:
                limit = min(limit, hard)
            resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
            data = json.dumps(fn(arg)).encode()
            view = memoryview(data)
            while view:
                view = view[os.write(write_end, view):]
        except BaseException:
            code = 3
        finally:
            os._exit(code)
    os.close(write_end)
    chunks = []
    with os.fdopen(read_end, "rb") as fh:
        while True:
            chunk = fh.read(1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
    _, status = os.waitpid(pid, 0)
    if not os.WIFEXITED(status) or os.WEXITSTATUS(status) != 0:
        raise _TooCostly(f"{TRANSLATE_CPU_SECONDS} s of CPU and {TRANSLATE_MEMORY_BYTES >> 20} MiB")
    result: dict[str, Any] = json.loads(b"".join(chunks))
    return result


def parse_task(text: str, conditions: Collection[str], *, file: str = "<string>", path: str = "task",
               line: int | None = None, did_you_mean: Callable[[str], str] | None = None) -> Task:
    """Read a ``task:`` formula and build its automaton.

    Args:
        text: The formula as written.
        conditions: The model's condition names (the atoms allowed).
        file, path, line: Where the formula stands, for messages.
        did_you_mean: Suggestion text for an unknown name (``" (did you mean 'x'?)"``).

    Raises:
        TaskError: The formula is too long, unreadable, not LTL, not co-safe, names an unknown
            condition, or its automaton is too large.
        ImportError: Spot is not installed.
    """
    def error(msg: str) -> TaskError:
        return TaskError(msg, file=file, path=path, line=line)

    if len(text) > MAX_FORMULA_CHARS:
        raise error(f"the formula has {len(text)} characters; at most {MAX_FORMULA_CHARS} are read")
    if not text.strip():
        raise error("expected an LTL formula over condition names, found an empty text")
    spot = _import_spot()
    try:
        f = spot.formula(text)
    except SyntaxError as exc:
        detail = " ".join(ln.strip() for ln in str(exc).splitlines()
                          if ln.strip() and not ln.startswith(">>>") and set(ln.strip()) != {"^"})
        raise error(f"not an LTL formula in Spot's syntax: {detail or 'syntax error'}") from None
    if not f.is_ltl_formula():
        raise error("not an LTL formula: regular expressions (SERE, PSL) are not tasks")
    try:
        tree = _tree(spot, f)
    except ValueError as exc:
        raise error(f"not an LTL formula: {exc}") from None
    atoms = tuple(sorted({a.ap_name() for a in spot.atomic_prop_collect(f)}))
    unknown = [a for a in atoms if a not in conditions]
    if unknown:
        hint = did_you_mean(unknown[0]) if did_you_mean else ""
        raise UnknownNameError(f"unknown condition '{unknown[0]}' in the task{hint}", file=file, path=path,
                               line=line)
    if len(atoms) > MAX_ATOMS:
        raise error(f"the formula names {len(atoms)} conditions; at most {MAX_ATOMS} are allowed")
    temporal = _temporal_operators(tree)
    try:
        if temporal <= SMALL_FORMULA:
            work = _classify_and_translate(str(f))
        else:
            work = _bounded(_classify_and_translate, str(f))
    except _TooCostly as exc:
        raise error(f"Spot did not classify and translate the formula within {exc}; a task's formula "
                    f"must be smaller (this one has {temporal} temporal operators)") from None
    cls = work["class"]
    if cls not in CO_SAFE_CLASSES:
        hint = f"; a co-safe formula that asks more (W made U, R made M): '{work['stronger']}'" \
            if work.get("stronger") else ""
        raise error(f"the task '{f}' is not co-safe (Spot classes it as {_CLASSES.get(cls, cls)}): a run "
                    "can satisfy it without a finite prefix that settles it, and only co-safe formulas "
                    f"(the guarantee class, such as F, U and M over conditions) are tasks{hint}")
    if "problem" in work:
        raise error(work["problem"])
    raw = [[(_untuple(g), d, a) for g, d, a in row] for row in work["edges"]]
    universal = _universal_states([[(d, a) for _, d, a in row] for row in raw])
    automaton = CoSafeAutomaton(
        atoms=atoms, initial=int(work["initial"]),
        edges=tuple(tuple((g, d) for g, d, _ in row) for row in raw), accepting=universal)
    return Task(text=text, formula=str(f), tree=tree, atoms=atoms, automaton=automaton, mp_class=cls)
