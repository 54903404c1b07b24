"""The layers: hlm <- verification <- learning <- hlm_cli, no upward import and no import cycle.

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
