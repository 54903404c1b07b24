"""The layers: hlm <- verification <- learning <- hlm_cli, no upward import and no import cycle;
inside ``learning``, its subpackages import only along :data:`LEARNING_IMPORTS`, a DAG.

Every import statement of every module is read from its syntax tree, those inside functions, classes
and ``if TYPE_CHECKING:`` blocks included, so an import hidden in a function cannot hide a cycle.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = {"hlm": 0, "verification": 1, "learning": 2, "hlm_cli": 3}
"""Each package may import only from packages of a lower (or its own) layer."""


LEARNING_IMPORTS: dict[str, set[str]] = {
    "core": set(),
    "runs": {"core"},
    "envs": {"core"},
    "adapters": {"core", "runs", "envs"},
    "estimation": {"core", "envs", "adapters"},
    "training": {"core", "runs", "adapters", "estimation"},
    "distributed": {"core", "runs", "adapters", "estimation", "training"},
    "icrl": {"core", "runs", "envs", "adapters", "estimation", "training", "distributed"},
    "plots": {"core", "runs", "envs", "adapters", "estimation", "training", "icrl"},
}
"""The subpackages of ``learning`` and the other subpackages each may import (a DAG, listed bottom
up: each imports only some of those before it)."""

MAX_SUBPACKAGE_LINES = 2_500
"""No subpackage of ``learning`` is longer than this, its modules' lines together."""


def _modules() -> dict[str, Path]:
    out = {}
    for package in LAYERS:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module an imported name lives in (the longest known prefix), or None."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in MODULES:
            return candidate
        parts.pop()
    return None


def imports(module: str) -> set[str]:
    """Project modules that ``module`` imports anywhere in its source."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    found: set[str] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative imports: resolve against the module's package
                base = module.split(".")
                is_package = MODULES[module].name == "__init__.py"
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            names = [f"{prefix}.{a.name}" for a in node.names] + [prefix]
        for name in names:
            target = _resolve(name)
            if target is not None and target != module:
                found.add(target)
    return found


GRAPH = {m: imports(m) for m in MODULES}


def _layer(module: str) -> int:
    return LAYERS[module.split(".")[0]]


def test_every_package_has_modules() -> None:
    for package in LAYERS:
        assert package in MODULES
    assert "verification.certify" in MODULES and "hlm_cli.check" in MODULES


def test_no_module_imports_from_a_higher_layer() -> None:
    upward = sorted(f"{m} imports {t}" for m, ts in GRAPH.items() for t in ts if _layer(t) > _layer(m))
    assert upward == []


def _cycles() -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), ignoring edges from a package
    to its own submodules' re-exports (``pkg/__init__`` importing ``pkg.x`` is not a cycle unless
    ``pkg.x`` imports something that imports it back)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def edges(m: str) -> list[str]:
        # a submodule importing its own package __init__ is an import of the names it re-exports;
        # treat it as importing nothing from the package itself
        return [t for t in sorted(GRAPH[m]) if not m.startswith(t + ".")]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for m in sorted(GRAPH):
        if m not in index:
            visit(m)
    return out


def test_no_import_cycles() -> None:
    assert _cycles() == []


def test_the_cycle_detector_finds_cycles() -> None:
    """The check itself: a cycle added to the graph is found."""
    saved = {k: set(v) for k, v in GRAPH.items()}
    try:
        GRAPH["verification.bounds"].add("verification.certify")
        assert any({"verification.bounds", "verification.certify"} <= set(c) for c in _cycles())
    finally:
        GRAPH.clear()
        GRAPH.update(saved)


@pytest.mark.parametrize("package", ["hlm", "verification"])
def test_lower_layers_import_without_the_learning_extra(package: str) -> None:
    """``import hlm`` and the verification modules pull in neither torch nor gymnasium."""
    mods = [m for m in MODULES if m.split(".")[0] == package
            and m not in ("verification.storm", "verification.interval", "verification.external_solvers")]
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "bad = [m for m in ('torch', 'gymnasium', 'stable_baselines3') if m in sys.modules]\n"
            + "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def _subpackage(module: str) -> str | None:
    """The subpackage of ``learning`` that ``module`` lies in (None: outside ``learning``'s)."""
    parts = module.split(".")
    return parts[1] if parts[0] == "learning" and len(parts) > 1 else None


def test_learning_has_no_module_outside_a_subpackage() -> None:
    loose = sorted(p.name for p in (ROOT / "learning").glob("*.py") if p.name != "__init__.py")
    assert loose == []


def test_learning_subpackages_are_the_listed_ones() -> None:
    found = {p.parent.name for p in (ROOT / "learning").glob("*/__init__.py")}
    assert found == set(LEARNING_IMPORTS)


def test_every_learning_subpackage_says_what_it_holds_and_may_import() -> None:
    for name in LEARNING_IMPORTS:
        doc = ast.get_docstring(ast.parse((ROOT / "learning" / name / "__init__.py").read_text("utf-8")))
        assert doc and "May import" in doc, f"learning/{name}/__init__.py: no docstring with 'May import'"


def test_the_allowed_imports_between_subpackages_form_a_dag_listed_bottom_up() -> None:
    order = list(LEARNING_IMPORTS)
    for name, allowed in LEARNING_IMPORTS.items():
        assert allowed <= set(order[: order.index(name)]), f"{name} may import a later subpackage"


def _subpackage_edges() -> set[tuple[str, str]]:
    edges = set()
    for m, targets in GRAPH.items():
        source = _subpackage(m)
        for t in targets:
            target = _subpackage(t)
            if source is not None and target is not None and target != source:
                edges.add((source, target))
    return edges


def test_learning_subpackages_import_only_what_they_may() -> None:
    offending = sorted(f"{m} imports {t}" for m, ts in GRAPH.items() for t in ts
                       if (s := _subpackage(m)) is not None and (d := _subpackage(t)) is not None
                       and d != s and d not in LEARNING_IMPORTS[s])
    assert offending == []


def test_the_subpackage_check_finds_a_forbidden_import() -> None:
    """The check itself: an import from envs up to icrl is not among the allowed ones."""
    assert ("envs", "icrl") not in {(a, b) for a, bs in LEARNING_IMPORTS.items() for b in bs}
    assert ("icrl", "envs") in _subpackage_edges()


def test_no_learning_subpackage_passes_the_line_limit() -> None:
    def length(path: Path) -> int:
        return len(path.read_text("utf-8").splitlines())

    lines = {name: sum(map(length, (ROOT / "learning" / name).rglob("*.py"))) for name in LEARNING_IMPORTS}
    over = {name: n for name, n in lines.items() if n > MAX_SUBPACKAGE_LINES}
    assert over == {}


def test_import_learning_and_its_light_subpackages_pull_in_no_heavy_back_end() -> None:
    """``import learning`` imports no subpackage; the settings, a run's records and folder, and the
    live display import neither torch, Stable-Baselines3, Ray, MuJoCo nor matplotlib."""
    mods = ["learning", "learning.core.config", "learning.core.tasks", "learning.core.adapter",
            "learning.core.planning", "learning.runs.records", "learning.runs.progress",
            "learning.runs.run_folder", "learning.icrl.report", "learning.plots.figures"]
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods)
            + "heavy = ('torch', 'stable_baselines3', 'ray', 'mujoco', 'matplotlib', 'gymnasium')\n"
            + "bad = [m for m in heavy if m in sys.modules]\n"
            + "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
