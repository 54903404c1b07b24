"""Fuzz the loaders and ``hlm-check`` with hostile mutations of the bundled model and library files.

Every bundled model file (``models/*.yaml``, ``models/transfer/**.yaml``) and
library file (``models/transfer/lab.yaml``, ``models/transfer/continuous/maze.yaml``)
is a seed. Mutant ``i`` is made from seed ``i mod (number of seeds)`` by a few
mutations drawn from a random stream seeded with ``(--seed, i)``, so a run is
repeatable and any mutant can be rebuilt alone (``--show I``):

- structure: a key deleted, added, renamed or duplicated; a value replaced by
  another type, a huge or non-finite number, a huge string or list, deep
  nesting, a hostile name (path separators, ``..``, control characters); a
  list element repeated many times; two values swapped;
- paths: a library's ``file:`` made absolute, ``../``-relative, a symlink out
  of the folder, a FIFO, a device, a directory; its ``sha256`` changed;
- text: YAML anchors and aliases (nested "billion laughs", a recursive
  alias), deep brackets, byte flips, truncation, invalid UTF-8, a huge comment.

Each mutant runs in a child forked from a process that has already imported
the toolkit (so a child costs milliseconds, not an interpreter start), with
its address space capped at its size at the fork plus ``--memory-mb`` and
killed after ``--time-limit`` seconds of CPU per run (user and system time of
all its threads: a figure that does not depend on what else the machine runs),
or after :data:`WALL_FACTOR` times as many seconds of wall time (a run that
blocks without computing, on a FIFO say). A model mutant is run
through ``build_hlm(load_model(...))`` (``build_labelled_hlm`` for a ``task:`` model) and through
``hlm-check`` in every
mode of :data:`MODES`; a library mutant through ``load_library`` as well,
and the model is the bundled task that takes subsystems from it. Where
``build_hlm(load_model(...))`` refuses the file (exit 2), ``hlm-check`` runs
in two modes only (plain and ``--json``): every mode loads and builds the
model the same way before any code of its own runs, so the others would
repeat the same rejection. The synthesis modes run with ``--time-limit 5``
(:data:`SYNTHESIS_LIMIT`). A run is a failure if it:

- prints a traceback or an internal error, or exits with a status other than 0, 1, 2;
- exits 2 with an error line that names neither a file of the task (the
  mutated file, or the model or a library it names) nor the flag it is about;
- takes more CPU time than the time limit (or blocks past the wall-time
  backstop), or grows its resident memory by more than the memory limit
  (a ``MemoryError`` at the address-space cap counts).

Usage: ``python bench/fuzz.py --mutants 20000 --jobs 2`` prints the counts;
``--show I`` prints mutant I's text and what each mode printed.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

WALL_FACTOR = 6
"""The wall-time backstop of a run, in multiples of ``--time-limit``."""
SYNTHESIS_LIMIT = "5"
"""``--time-limit`` of the synthesis modes: half the run limit, so that a run past 10 s means the
solver did not keep to its stated limit (the default, 60 s, would let a valid model whose
branch-and-bound is slow pass 10 s: mutant 18394, a route of five subsystems, needs 6 s)."""

MODES: tuple[tuple[str, ...], ...] = (
    (),
    ("--json",),
    ("--threshold", "0.5"),
    ("--instantiate",),
    ("--export-prism", "{scratch}/out.prism"),
    ("--export-prism", "{scratch}/out.prism", "--instantiate"),
    ("--synthesize", "--time-limit", SYNTHESIS_LIMIT),
    ("--synthesize", "--solver", "minlp", "--time-limit", SYNTHESIS_LIMIT),
    ("--confidence", "0.95"),
    ("--confidence", "0.9", "--bound", "hoeffding"),
    ("--confidence", "0.9", "--bound", "anytime", "--accept-pooled"),
    ("--synthesize", "--confidence", "0.95", "--json", "--time-limit", SYNTHESIS_LIMIT),
    ("--storm",),
)
"""The ``hlm-check`` modes every mutant runs through (``{scratch}`` is the child's scratch folder)."""

MEMORY_MB = 500
"""Default limit on a mutant's memory growth, MB."""

LIBRARY_TASKS = {"lab.yaml": "corner.yaml", "maze.yaml": "corridor.yaml"}
"""A bundled task that takes subsystems from each bundled library (same folder)."""


ONLY: str | None = None
"""``--only GLOB``: the seed files whose path (relative to ``models/``) matches, else all."""


def seed_files() -> list[Path]:
    """The bundled model and library files, relative to ``models/`` (those ``--only`` matches)."""
    base = ROOT / "models"
    files = sorted(p.relative_to(base) for p in base.rglob("*.yaml"))
    pattern = ONLY or os.environ.get("HLM_FUZZ_ONLY")
    return [f for f in files if f.match(pattern)] if pattern else files


def _is_library(text: str) -> bool:
    return re.search(r"^library:\s*\d", text, re.MULTILINE) is not None


# --- mutations -------------------------------------------------------------------------------------

HOSTILE_NAMES = ("../../../escape", "/etc/passwd", "a/b", "a\\b", "..", ".", "", "a\nb", "a\x00b",
                 "a\tb", "x" * 5000, "ä名前", "a b", "-", "0", "a:b", "\u202e", "a;b", "a\"b", "a'b")
HOSTILE_NUMBERS: tuple[Any, ...] = (
    10 ** 400, -(10 ** 400), 2 ** 53 + 1, 2 ** 63, 2 ** 64 + 1, -1, 0, 1, 2, 1e308, 1.7976931348623157e308,
    5e-324, float("inf"), float("-inf"), float("nan"), -0.0, 0.5, 1.0000000000000002, 0.9999999999999999,
    True, False, 10 ** 18, 123456789012345678901234567890)


def _hostile_value(rng: random.Random) -> Any:
    kind = rng.randrange(12)
    if kind == 0:
        return rng.choice(HOSTILE_NUMBERS)
    if kind == 1:
        return rng.choice(HOSTILE_NAMES)
    if kind == 2:
        return None
    if kind == 3:
        return []
    if kind == 4:
        return {}
    if kind == 5:
        deep: Any = 1
        for _ in range(rng.choice((10, 60, 400))):
            deep = [deep]
        return deep
    if kind == 6:
        return [rng.choice(HOSTILE_NUMBERS) for _ in range(rng.choice((3, 1000, 50_000)))]
    if kind == 7:
        return {f"k{j}": j for j in range(rng.choice((3, 1000, 20_000)))}
    if kind == 8:
        return "x" * rng.choice((1, 10_000, 10_000, 10_000, 2_000_000))
    if kind == 9:
        return rng.random()
    if kind == 10:
        return rng.randint(-5, 5)
    return {"region": [{"ball": ["x", "y"], "center": [rng.choice(HOSTILE_NUMBERS), 1], "radius": 1}]}


def _nodes(data: Any) -> list[tuple[tuple[Any, ...], Any]]:
    """(path, node) of the first 5,000 nodes of a document, the first 50 items of each list, 30 levels
    deep (a document of aliases that a previous mutation wrote may stand for billions)."""
    out: list[tuple[tuple[Any, ...], Any]] = []
    stack: list[tuple[tuple[Any, ...], Any]] = [((), data)]
    while stack and len(out) < 5_000:
        path, node = stack.pop()
        out.append((path, node))
        if len(path) >= 30:
            continue
        if isinstance(node, dict):
            stack.extend(((*path, k), v) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend(((*path, i), v) for i, v in enumerate(node[:50]))
    return out


def _parent(data: Any, path: tuple[Any, ...]) -> Any:
    for k in path[:-1]:
        data = data[k]
    return data


def _nudges(node: int | float) -> tuple[int | float, ...]:
    """A number's nudges; one a float cannot hold (a huge integer divided by 3) stays the number."""
    def safe(f: Any) -> int | float:
        try:
            return f()  # type: ignore[no-any-return]
        except OverflowError:
            return node
    return (node + 1, node - 1, -node, node * 2, safe(lambda: node / 3), 0, 1, safe(lambda: node + 1e-16))


def _hostile_formula(rng: random.Random, formula: str) -> str:
    """A formula that is deep, exponential to translate, long, unbalanced, not co-safe or odd."""
    atoms = re.findall(r"[A-Za-z_][A-Za-z0-9_]*", formula) or ["goal"]
    atoms = [a for a in atoms if a not in ("F", "G", "X", "U", "R", "W", "M", "true", "false")] or ["goal"]
    pick = rng.randrange(10)
    if pick == 0:  # deep nesting
        return "F (" * 300 + atoms[0] + ")" * 300
    if pick == 1:  # many eventualities: an automaton of 2^k states
        k = rng.choice((8, 14, 40))
        return " & ".join(f"F ({atoms[i % len(atoms)]} & X {atoms[(i + 1) % len(atoms)]})" for i in range(k))
    if pick == 2:  # long
        return " | ".join([formula] * rng.choice((20, 200)))
    if pick == 3:  # unbalanced
        return formula + " & (" * rng.choice((1, 50))
    if pick == 4:  # not co-safe
        return rng.choice(("G " + formula, "G F " + atoms[0], "(" + formula + ") W " + atoms[-1]))
    if pick == 5:  # quoted names, escapes, control characters
        return rng.choice(('F "a\\"b"', 'F "\x00"', "F \"" + "x" * 5000 + "\"", "F \"goal\n\"", "F 'goal'"))
    if pick == 6:  # nested X
        return "X " * rng.choice((50, 500)) + atoms[0]
    if pick == 7:  # PSL, SERE
        return rng.choice(("{a;b}<>-> F goal", "F[2..9999999] " + atoms[0], "{" + atoms[0] + "[*]}"))
    if pick == 8:  # alternations of until and release
        f = atoms[0]
        for i in range(rng.choice((10, 60))):
            f = f"({atoms[i % len(atoms)]} {'UM'[i % 2]} {f})"
        return f
    return rng.choice(("", " ", "true", "false", "!" * 1000 + atoms[0], formula[::-1]))


def _mutate_structure(data: Any, rng: random.Random, extra: dict[str, str]) -> Any:
    if isinstance(data, dict) and isinstance(data.get("task"), str) and rng.random() < 0.4:
        data["task"] = _hostile_formula(rng, data["task"])  # a model's formula, more often than its share
        return data
    nodes = _nodes(data)
    path, node = rng.choice(nodes)
    op = rng.randrange(10)
    if not path:
        if isinstance(node, dict) and node and op < 3:
            del node[rng.choice(list(node))]
            return data
        return _hostile_value(rng) if op == 9 else data
    parent = _parent(data, path)
    key = path[-1]
    if op <= 2:  # replace the value
        parent[key] = _hostile_value(rng)
    elif op == 3 and isinstance(parent, dict):  # delete the key
        del parent[key]
    elif op == 4 and isinstance(parent, dict):  # rename the key (a name: subsystem, condition, ...)
        parent[rng.choice(HOSTILE_NAMES)] = parent.pop(key)
    elif op == 5 and isinstance(parent, dict):  # an unknown key
        parent[f"unknown_{rng.randrange(100)}"] = _hostile_value(rng)
    elif op == 6 and isinstance(parent, list):  # repeat an element many times
        parent.extend([parent[key]] * rng.choice((1, 100, 10_000)))
    elif op == 7 and isinstance(node, int | float) and not isinstance(node, bool):  # nudge a number
        parent[key] = rng.choice(_nudges(node))
    elif op == 8 and key == "file":  # a library file reference that leaves its folder or is no file
        parent[key] = rng.choice(tuple(extra.values()))
    elif op == 8 and key == "task":  # a hostile formula
        parent[key] = _hostile_formula(rng, parent[key])
    elif op == 8 and key == "sha256":
        parent[key] = rng.choice(("0" * 64, "g" * 64, "ab", parent[key].upper(), parent[key][::-1]))
    elif op == 9:
        other_path, other = rng.choice(nodes)
        if other_path and other_path[:len(path)] != path and path[:len(other_path)] != other_path:
            _parent(data, other_path)[other_path[-1]], parent[key] = node, other
    else:
        parent[key] = _hostile_value(rng)
    return data


def _mutate_text(text: str, rng: random.Random) -> str | bytes:
    op = rng.randrange(9)
    lines = text.splitlines(keepends=True)
    if op == 0:  # nested aliases ("billion laughs"), appended as a value of a known or new key
        depth = rng.choice((3, 6, 9, 12))
        block = ["lol0: &a0 [x, x, x, x, x, x, x, x, x]\n"]
        block += [f"lol{j}: &a{j} [{', '.join([f'*a{j - 1}'] * 9)}]\n" for j in range(1, depth)]
        if rng.random() < 0.5:
            block.append(f"initial: *a{depth - 1}\n")
        return "".join(block) + text
    if op == 1:  # a recursive alias
        return text.replace("initial:", "initial: &r [*r]\nx_initial:", 1) if rng.random() < 0.5 else \
            text + "\nextra: &r [1, *r]\n"
    if op == 2:  # an anchor and alias that are harmless in size
        return text.replace("conditions:", "conditions: &c", 1) + "\nmore: *c\n"
    if op == 3:  # deep brackets
        depth = rng.choice((100, 10_000, 200_000))
        return text + "\ndeep: " + "[" * depth + "]" * depth + "\n"
    if op == 4:  # byte flips
        raw = bytearray(text.encode())
        for _ in range(rng.randint(1, 8)):
            if raw:
                raw[rng.randrange(len(raw))] = rng.randrange(256)
        return bytes(raw)
    if op == 5:  # truncation
        return text[: rng.randrange(len(text) + 1)]
    if op == 6:  # invalid UTF-8, a BOM, a NUL
        return rng.choice((b"\xff\xfe", b"\xef\xbb\xbf", b"\x00", b"\xc3\x28")) + text.encode()
    if op == 7:  # a huge comment or a long line
        return text + "#" + "x" * rng.choice((10_000, 10_000, 10_000, 5_000_000)) + "\n"
    i = rng.randrange(len(lines) + 1)  # a line duplicated (duplicate keys) or dropped
    if lines and rng.random() < 0.5:
        return "".join(lines[:i] + lines[i - 1:i] + lines[i:])
    return "".join(lines[:i] + lines[i + 1:])


MAX_MUTANT_NODES = 400_000
"""Mutants keep at most this many nodes (twice the loader's budget), so that making them stays cheap."""


def _small(data: Any) -> bool:
    """Whether a document has at most :data:`MAX_MUTANT_NODES` nodes (repeated objects counted each time)."""
    count, stack = 0, [data]
    while stack:
        node = stack.pop()
        count += 1
        if count > MAX_MUTANT_NODES:
            return False
        items = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        if count + len(stack) + len(items) > MAX_MUTANT_NODES:
            return False
        stack.extend(items)
    return True


class _Dumper(yaml.CSafeDumper):
    """Writes repeated objects out in full (an alias is a text mutation of its own)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _dump(data: Any) -> str | None:
    """The document as YAML text; None if it is too deep for the dumper (mutations stacked)."""
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 20_000))
    try:
        return yaml.dump(data, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=1 << 30)
    except RecursionError:
        return None
    finally:
        sys.setrecursionlimit(limit)


def mutant(index: int, seed: int, seeds: list[Path], scratch: Path) -> tuple[Path, str | bytes]:
    """Mutant ``index``: the seed file it replaces (relative to ``models/``) and its content."""
    rel = seeds[index % len(seeds)]
    rng = random.Random(f"{seed}:{index}")
    text = (ROOT / "models" / rel).read_text(encoding="utf-8")
    extra = _hostile_files(scratch)
    content: str | bytes = text
    for _ in range(rng.choice((1, 1, 2, 3))):
        if rng.random() < 0.65 and isinstance(content, str):
            try:
                data = yaml.load(content, Loader=yaml.CSafeLoader)
            except (yaml.YAMLError, RecursionError):
                data = None
            if isinstance(data, dict):
                data = _mutate_structure(data, rng, extra)
                dumped = _dump(data) if _small(data) else None
                if dumped is not None:
                    content = dumped
                    continue
        if isinstance(content, str):
            content = _mutate_text(content, rng)
    return rel, content


def _hostile_files(scratch: Path) -> dict[str, str]:
    """File references a library may not follow, made once per scratch folder."""
    files = scratch / "models" / "transfer" / "lab.files"
    made = files / "fuzz_fifo"
    if not made.exists():
        os.mkfifo(made)
        (files / "fuzz_out").symlink_to("/etc/hostname")
        (files / "fuzz_up").symlink_to("../lab.yaml")
        (files / "fuzz_dir").mkdir()
    return {"absolute": "/etc/hostname", "up": "../../../../etc/hostname", "dev": "/dev/zero",
            "fifo": "lab.files/fuzz_fifo", "symlink": "lab.files/fuzz_out", "dir": "lab.files/fuzz_dir",
            "symlink_up": "lab.files/fuzz_up", "null": "/dev/null", "proc": "/proc/self/mem",
            "empty": "", "dot": "."}


# --- running one mutant in a forked child ------------------------------------------------------------

def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _cpu() -> float:
    """CPU seconds (user and system, every thread) this process has used."""
    use = resource.getrusage(resource.RUSAGE_SELF)
    return use.ru_utime + use.ru_stime


def _timers(time_limit: float) -> None:
    """End this process (SIGPROF's or SIGALRM's default action) past the run's CPU or wall limit."""
    signal.setitimer(signal.ITIMER_PROF, time_limit)
    signal.setitimer(signal.ITIMER_REAL, time_limit * WALL_FACTOR)


def _child(file: Path, task: Path | None, scratch: Path, memory_mb: int, time_limit: float,
           out: Path) -> None:
    """Run in a forked child: every loader and mode on ``file``; write the results to ``out``."""
    from hlm.build import build_hlm
    from hlm.io import load_model
    from hlm.labelled import build_labelled_hlm
    from hlm.library import load_library
    from hlm_cli.check import main as check_main

    size_kb = _status_kb("VmSize")
    limit = (size_kb + memory_mb * 1024) * 1024
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    rss0 = _status_kb("VmRSS")
    runs: list[dict[str, Any]] = []
    target = task if task is not None else file

    def build(path: Path) -> Any:
        model = load_model(path)  # a task: model has its labelled HLM, a target: model its HLM
        return build_labelled_hlm(model) if model.task is not None else build_hlm(model)

    loaders: list[tuple[str, Any]] = [("build_hlm(load_model)", lambda: build(target))]
    if task is not None:
        loaders.append(("load_library", lambda: load_library(file)))
    for name, load in loaders:
        _timers(time_limit)
        err = io.StringIO()
        status: int | str = 0
        try:
            with contextlib.redirect_stderr(err):
                load()
        except Exception as exc:  # an HLMError is expected; anything else is a finding
            from hlm.errors import HLMError
            status = 2 if isinstance(exc, HLMError) else f"{type(exc).__name__}: {exc}"[:300]
            err.write(f"{name}: error: {exc}\n")
        runs.append({"mode": name, "status": status, "stderr": err.getvalue()[-2000:]})
    rejected = runs[0]["status"] == 2
    for mode in MODES[:2] if rejected else MODES:
        argv = [str(target), *(a.format(scratch=scratch) for a in mode)]
        _timers(time_limit)
        t_mode, cpu_mode = time.perf_counter(), _cpu()
        with tempfile.TemporaryFile("w+") as o, tempfile.TemporaryFile("w+") as e:
            sys.stdout.flush()
            sys.stderr.flush()
            saved = os.dup(1), os.dup(2)
            os.dup2(o.fileno(), 1)
            os.dup2(e.fileno(), 2)
            sys.stdout, sys.stderr = os.fdopen(os.dup(1), "w"), os.fdopen(os.dup(2), "w")
            try:
                status = check_main(argv)
            except BaseException as exc:  # a traceback the command let through
                status = f"{type(exc).__name__}: {exc}"[:300]
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
            e.seek(0)
            runs.append({"mode": " ".join(mode) or "(plain)", "status": status, "stderr": e.read()[-2000:],
                         "seconds": round(time.perf_counter() - t_mode, 4),
                         "cpu_seconds": round(_cpu() - cpu_mode, 4)})
    grown_mb = (_status_kb("VmHWM") - rss0) / 1024
    out.write_text(json.dumps({"runs": runs, "grown_mb": grown_mb,
                               "modes_run": 2 if rejected else len(MODES)}))


def _located(line: str, named: tuple[str, ...]) -> bool:
    """Whether an error line names a file of the task, or a file the task names, or a flag."""
    if any(n in line for n in named) or re.search(r"error: --[a-z]", line):
        return True
    where = re.match(r".*?error: (\S+?)(:\d+)?: ", line)
    return where is not None and os.path.lexists(where.group(1))


def judge(result: dict[str, Any], named: tuple[str, ...], memory_mb: float) -> list[str]:
    """The findings in one mutant's results (empty: it passed)."""
    found = []
    for run in result["runs"]:
        status, err = run["status"], run["stderr"]
        mode = run["mode"]
        if not isinstance(status, int) or status not in (0, 1, 2):
            found.append(f"{mode}: exit {status}")
        elif "Traceback (most recent call last)" in err:
            found.append(f"{mode}: traceback")
        elif "internal error" in err:
            found.append(f"{mode}: internal error: {err.strip().splitlines()[-1][:200]}")
        elif status == 2:
            lines = [ln for ln in err.splitlines() if "error:" in ln]
            if not lines:
                found.append(f"{mode}: exit 2 without an error line")
            for ln in lines:
                if not _located(ln, named):
                    found.append(f"{mode}: unlocated: {ln[:200]}")
                    break
    if result["grown_mb"] > memory_mb:
        found.append(f"memory: grew {result['grown_mb']:.0f} MB")
    return found


def run_one(index: int, args: argparse.Namespace, seeds: list[Path], scratch: Path) -> dict[str, Any]:
    """Write mutant ``index`` into the scratch copy of ``models/``, run it in a child, restore the seed."""
    rel, content = mutant(index, args.seed, seeds, scratch)
    models = scratch / "models"
    file = models / rel
    original = (ROOT / "models" / rel).read_bytes()
    file.write_bytes(content.encode() if isinstance(content, str) else content)
    task = None
    if _is_library(original.decode()):
        task = file.parent / LIBRARY_TASKS[file.name]
    named = (str(models) + os.sep,)
    out = scratch / "result.json"
    out.unlink(missing_ok=True)
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # the child
        code = 0
        try:
            os.setpgid(0, 0)
            _child(file, task, scratch, args.memory_mb, args.time_limit, out)
        except BaseException:
            code = 3
        os._exit(code)
    deadline = t0 + args.time_limit * WALL_FACTOR * (len(MODES) + 2) + 5  # each run has its own timers
    timed_out: str | None = None
    while True:
        done, wait_status, _ = os.wait4(pid, os.WNOHANG)
        if done:
            if os.WIFSIGNALED(wait_status) and os.WTERMSIG(wait_status) == signal.SIGPROF:
                timed_out = f"a run over {args.time_limit} s of CPU"
            elif os.WIFSIGNALED(wait_status) and os.WTERMSIG(wait_status) == signal.SIGALRM:
                timed_out = f"a run over {args.time_limit * WALL_FACTOR} s of wall time"
            break
        if time.perf_counter() > deadline:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
            os.wait4(pid, 0)
            timed_out = "the mutant past its backstop"
            break
        time.sleep(0.002)
    seconds = time.perf_counter() - t0
    file.write_bytes(original)
    findings: list[str]
    grown_mb = None
    if timed_out:
        findings = [f"time: {timed_out}"]
        runs: list[dict[str, Any]] = []
    elif not out.exists():
        findings, runs = ["child died without a result"], []
    else:
        result = json.loads(out.read_text())
        runs, grown_mb = result["runs"], round(result["grown_mb"], 1)
        findings = judge(result, named, args.memory_mb)
    statuses = [r["status"] for r in runs]
    return {"index": index, "seed_file": str(rel), "library": task is not None, "seconds": round(seconds, 3),
            "findings": findings, "rejected": bool(runs) and runs[0]["status"] == 2,
            "statuses": statuses, "mode_seconds": [r.get("seconds", 0.0) for r in runs],
            "mode_cpu_seconds": [r.get("cpu_seconds", 0.0) for r in runs],
            "grown_mb": grown_mb}


def _scratch() -> Path:
    scratch = Path(tempfile.mkdtemp(prefix="hlm-fuzz-"))
    shutil.copytree(ROOT / "models", scratch / "models", symlinks=True)
    return scratch


def worker(args: argparse.Namespace) -> None:
    """Run mutants ``args.worker``, ``args.worker + jobs``, ... and write one JSON line each."""
    import hlm_cli.check  # noqa: F401  (imported before forking: children start warm)
    import verification.storm  # noqa: F401
    with contextlib.suppress(ImportError):
        import stormpy  # noqa: F401
    with contextlib.suppress(ImportError):
        import pyomo.environ  # noqa: F401
    seeds = seed_files()
    scratch = _scratch()
    cap = 8 << 30  # the worker itself (making mutants) never takes the machine's memory
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    try:
        with open(args.results, "w") as f:
            for i in range(args.start + args.worker, args.start + args.mutants, args.jobs):
                f.write(json.dumps(run_one(i, args, seeds, scratch)) + "\n")
                f.flush()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def summarize(lines: list[dict[str, Any]], wall: float) -> dict[str, Any]:
    """Counts over all mutants."""
    failing = [r for r in lines if r["findings"]]
    kinds = Counter(f.split(":")[1].strip() if f.split(":")[0] in ("time", "memory") else
                    re.sub(r"^[^:]*: ", "", f).split(":")[0] for r in failing for f in r["findings"])
    exits = Counter(s if isinstance(s, int) else "other" for r in lines for s in r["statuses"])
    return {"mutants": len(lines), "library_mutants": sum(r["library"] for r in lines),
            "model_mutants": sum(not r["library"] for r in lines),
            "runs": sum(len(r["statuses"]) for r in lines),
            "rejected_at_load": sum(r["rejected"] for r in lines),
            "exit_statuses": dict(sorted(exits.items(), key=str)),
            "failing_mutants": len(failing), "finding_kinds": dict(kinds),
            "slowest_mutant_s": max((r["seconds"] for r in lines), default=0.0),
            "slowest_run_cpu_s": max((s for r in lines for s in r.get("mode_cpu_seconds", ())),
                                     default=0.0),
            "slowest_run_wall_s": max((s for r in lines for s in r["mode_seconds"]), default=0.0),
            "over_time_limit": sum(any(f.startswith("time") for f in r["findings"]) for r in lines),
            "over_memory_limit": sum(any(f.startswith("memory") for f in r["findings"]) for r in lines),
            "most_memory_growth_mb": max((r.get("grown_mb") or 0.0 for r in lines), default=0.0),
            "first_failures": [{k: r[k] for k in ("index", "seed_file", "findings")} for r in failing[:20]],
            "wall_s": round(wall, 1)}


def show(args: argparse.Namespace) -> None:
    """Print mutant ``args.show`` and the result of every mode on it."""
    import hlm_cli.check  # noqa: F401
    seeds = seed_files()
    scratch = _scratch()
    try:
        rel, content = mutant(args.show, args.seed, seeds, scratch)
        text = content if isinstance(content, str) else content.decode("utf-8", "replace")
        print(f"# mutant {args.show} of models/{rel} ({len(text)} characters)")
        print(text[:4000] + ("\n# ... cut" if len(text) > 4000 else ""))
        print(json.dumps(run_one(args.show, args, seeds, scratch), indent=1))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mutants", type=int, default=20_000, help="number of mutants (default 20000)")
    p.add_argument("--start", type=int, default=0, help="index of the first mutant")
    p.add_argument("--seed", type=int, default=0, help="seed of the mutations")
    p.add_argument("--jobs", type=int, default=2, help="worker processes")
    p.add_argument("--time-limit", type=float, default=10.0, help="CPU seconds per run (a loader or a mode); "
                   f"{WALL_FACTOR} times as many of wall time")
    p.add_argument("--memory-mb", type=int, default=MEMORY_MB, help="memory per mutant above its start")
    p.add_argument("--out", help="write every mutant's result here (JSON lines) and the summary beside it")
    p.add_argument("--show", type=int, metavar="I", help="print mutant I and what each mode printed")
    p.add_argument("--only", metavar="GLOB", help="mutate only the seed files matching GLOB (relative to "
                   "models/, e.g. 'labyrinth_tasks/*')")
    p.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    p.add_argument("--results", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.only:
        os.environ["HLM_FUZZ_ONLY"] = args.only  # the workers inherit it
    if args.show is not None:
        show(args)
        return 0
    if args.worker is not None:
        worker(args)
        return 0
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        procs = []
        for k in range(args.jobs):
            cmd = [sys.executable, __file__, "--worker", str(k), "--results", f"{tmp}/{k}.jsonl",
                   "--mutants", str(args.mutants), "--start", str(args.start), "--seed", str(args.seed),
                   "--jobs", str(args.jobs), "--time-limit", str(args.time_limit),
                   "--memory-mb", str(args.memory_mb)]
            procs.append(subprocess.Popen(cmd))
        codes = [proc.wait() for proc in procs]
        lines = [json.loads(ln) for k in range(args.jobs)
                 for ln in Path(f"{tmp}/{k}.jsonl").read_text().splitlines()]
    lines.sort(key=lambda r: r["index"])
    summary = summarize(lines, time.perf_counter() - t0)
    summary["workers_failed"] = [k for k, code in enumerate(codes) if code]  # their mutants are missing
    if args.out:
        Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in lines))
        Path(args.out).with_suffix(".summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0 if not summary["failing_mutants"] and not any(codes) else 1


if __name__ == "__main__":
    sys.exit(main())
