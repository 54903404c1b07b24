"""The README and the MkDocs site (docs/): their examples run, their pages build, nothing drifts.

Every fenced block of README.md and docs/*.md in one of the languages ``console``, ``sh``,
``bash`` and ``python`` is run, and its output compared where the page shows one:

- ``console``: lines ``$ COMMAND`` followed by the output the command prints (stdout and stderr
  together). All commands of a block run in one bash session (so ``$ echo $?`` works).
- ``sh`` / ``bash``: the block runs as a bash script with ``set -e``; it must exit 0.
- ``python``: the block runs in-process. A line ``print(...)  # TEXT`` claims its output: the
  printed line must equal TEXT, or TEXT must end in ``": "`` followed by it (``# ICRL's pick:
  ('c1', 0.98...)``). A python block followed by an unlabelled or ``text`` block is compared
  with that block instead.

Comparison of shown output with printed output, line by line, after normalising both:

- a line ``...`` stands for any number of lines (none included), and ``...`` inside a line for
  any text;
- timings, a number followed by ``s`` or ``ms`` (``0.0175 s``, ``(22 s)``, ``8.1 ms``), become
  ``<time>``; every other figure is compared exactly, digit for digit;
- the working folder's absolute path is removed (the pages show paths relative to the
  repository root);
- progress bars are dropped: of a line holding carriage returns only its last part is kept, and
  lines with a tqdm bar (``NN%|``) are dropped; trailing spaces and blank lines at the end are
  ignored.

Blocks run in a scratch folder holding copies of ``models/`` and ``examples/``, one folder per
page (README.md, and each page of docs/), shared by the page's blocks in their order, so a
block may use what an earlier one wrote. The comment line right above a block tags it:

- ``<!-- doctest: slow -->``: runs only with ``-m slow`` (training runs, anything over ~20 s);
- ``<!-- doctest: skip reason="..." -->``: never run; it must be in :data:`NOT_RUN`, which the
  test checks, so that no block is skipped silently;
- ``<!-- doctest: file path="P" -->`` on any block: its text is written to ``P`` in the page's
  folder (a file the next blocks read);
- ``fresh="why"``: the block gets a folder of its own; ``dir="PAGE"``: it runs in PAGE's folder.

Blocks of other languages (``yaml`` fragments, ``text`` outputs and synopses) are not run. The
site's own tests: ``mkdocs build --strict`` succeeds, and fails on a broken link; the commands
page equals a fresh render of the parsers (``tools/gen_commands.py``); the model-file
reference names every key the loader accepts; the set-up commands are the same everywhere.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.conftest import ROOT

RUN_LANGUAGES = ("console", "sh", "bash", "python")
NOT_RUN = {
    ("README.md", 'pip install -c constraints.txt ".[storm]"'),
    ("README.md", "python -m pytest"),
    ("docs/index.md", 'pip install -c constraints.txt ".[storm]"'),
    ("docs/index.md", "python -m pytest"),
    ("docs/reuse.md", "hlm-train my_task.yaml"),
    ("docs/scale-out.md", "--ray-address HEAD:6379"),
}
"""The blocks that are never run, each as (page, a text it holds); the reasons are on the pages."""
TIMEOUT_S = 120
SLOW_TIMEOUT_S = 3 * 3600
_TAG = re.compile(r"^<!--\s*doctest:\s*(.*?)\s*-->\s*$")
_ATTR = re.compile(r'(\w+)(?:="([^"]*)")?')
_TIME = re.compile(r"\b\d+(?:\.\d+)?(?:e-?\d+)? ?(?:s|ms)\b")
_BAR = re.compile(r"\d+%\|")


@dataclass(frozen=True)
class Block:
    """One fenced block of a page."""

    page: str
    line: int
    language: str
    text: str
    tags: dict[str, str]
    output: str | None = None
    """The shown output of a python block: the unlabelled or text block right after it."""

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}"


def pages() -> list[str]:
    """README.md, then the site's pages in mkdocs.yml's order."""
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    nav = [next(iter(item.values())) for item in config["nav"]]
    return ["README.md", *(f"docs/{p}" for p in nav)]


def blocks(page: str) -> list[Block]:
    """The fenced blocks of ``page`` with their tags."""
    lines = (ROOT / page).read_text(encoding="utf-8").splitlines()
    found: list[Block] = []
    i = 0
    while i < len(lines):
        m = re.match(r"^```(\w*)\s*$", lines[i])
        if not m:
            i += 1
            continue
        start, language = i, m.group(1)
        j = i + 1
        while j < len(lines) and lines[j].rstrip() != "```":
            j += 1
        tags: dict[str, str] = {}
        tag = _TAG.match(lines[start - 1]) if start else None
        if tag:
            tags = {k: v for k, v in _ATTR.findall(tag.group(1))}
        found.append(Block(page, start + 1, language, "\n".join(lines[start + 1:j]) + "\n", tags))
        i = j + 1
    out: list[Block] = []
    for k, b in enumerate(found):
        nxt = found[k + 1] if k + 1 < len(found) else None
        if b.language == "python" and nxt is not None and nxt.language in ("", "text") and \
                all(not x.strip() for x in lines[b.line + b.text.count("\n"):nxt.line - 1]):
            b = Block(b.page, b.line, b.language, b.text, b.tags, nxt.text)
        out.append(b)
    return out


def _all_blocks() -> list[Block]:
    return [b for p in pages() for b in blocks(p)]


def _runnable(b: Block) -> bool:
    return b.language in RUN_LANGUAGES or "file" in b.tags


def _params() -> list[Any]:
    out = []
    for b in _all_blocks():
        if not _runnable(b):
            continue
        marks: list[Any] = []
        if "skip" in b.tags:
            marks.append(pytest.mark.skip(reason=f"not run: {b.tags.get('skip') or b.tags.get('reason')}"))
        elif "slow" in b.tags:
            marks.append(pytest.mark.slow)
        out.append(pytest.param(b, id=b.id, marks=marks))
    return out


# --- comparison -------------------------------------------------------------------------------


def normalise(text: str, folder: Path | None = None) -> list[str]:
    """The lines of ``text`` as compared: see the module docstring."""
    if folder is not None:
        text = text.replace(str(folder) + os.sep, "").replace(str(folder), ".")
    out = []
    for line in text.splitlines():
        line = line.rsplit("\r", 1)[-1].rstrip()
        if _BAR.search(line):
            continue
        out.append(_TIME.sub("<time>", line))
    while out and not out[-1]:
        out.pop()
    return out


def _line_matches(shown: str, printed: str) -> bool:
    if "..." not in shown:
        return shown == printed
    pattern = ".*".join(re.escape(part) for part in shown.split("..."))
    return re.fullmatch(pattern, printed) is not None


def matches(shown: list[str], printed: list[str]) -> bool:
    """Whether ``printed`` is what ``shown`` shows (a line ``...``: any lines)."""
    memo: dict[tuple[int, int], bool] = {}

    def go(i: int, j: int) -> bool:
        if (i, j) not in memo:
            if i == len(shown):
                result = j == len(printed)
            elif shown[i] == "...":
                result = go(i + 1, j) or (j < len(printed) and go(i, j + 1))
            else:
                result = j < len(printed) and _line_matches(shown[i], printed[j]) and go(i + 1, j + 1)
            memo[(i, j)] = result
        return memo[(i, j)]

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * (len(shown) + len(printed)) + 1000))
    return go(0, 0)


def assert_shows(shown: str, printed: str, what: str, folder: Path | None = None) -> None:
    a, b = normalise(shown), normalise(printed, folder)
    assert matches(a, b), (f"{what}: the page shows\n" + "\n".join(a) + "\n\nbut it printed\n" + "\n".join(b))


# --- running ----------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The scratch folder of each page, made when first used."""
    return {}


def folder_of(b: Block, folders: dict[str, Path], factory: pytest.TempPathFactory) -> Path:
    if "fresh" in b.tags:
        key = f"{b.id} (fresh)"
    elif "dir" in b.tags:
        key = b.tags["dir"] if b.tags["dir"] == "README.md" else f"docs/{b.tags['dir']}"
    else:
        key = b.page
    if key not in folders:
        path = factory.mktemp(re.sub(r"\W+", "_", key))
        for name in ("models", "examples"):
            shutil.copytree(ROOT / name, path / name)
        folders[key] = path
    return folders[key]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env["MPLBACKEND"] = "Agg"
    env.pop("COLUMNS", None)
    return env


def commands(text: str) -> list[tuple[str, str]]:
    """The ``$ COMMAND`` lines of a console block, each with the output shown after it."""
    out: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        if line.startswith("$ "):
            out.append((line[2:], []))
        elif out:
            out[-1][1].append(line)
        elif line.strip():
            raise AssertionError(f"a console block starts with output, not a $ command: {line!r}")
    return [(c, "\n".join(shown)) for c, shown in out]


def run_console(b: Block, folder: Path, timeout: int) -> None:
    cmds = commands(b.text)
    assert cmds, f"{b.id}: a console block without a $ command"
    script = ["__rc=0"]
    for k, (cmd, _) in enumerate(cmds):
        script += [f"printf '\\n@@doctest {k}@@\\n'", "(exit $__rc)", f"{cmd} 2>&1", "__rc=$?"]
    proc = subprocess.run(["bash", "-c", "\n".join(script)], cwd=folder, env=_env(), text=True,
                          capture_output=True, timeout=timeout)
    parts = re.split(r"\n@@doctest (\d+)@@\n", "\n" + proc.stdout)
    printed = {int(parts[i]): parts[i + 1] for i in range(1, len(parts) - 1, 2)}
    for k, (cmd, shown) in enumerate(cmds):
        assert k in printed, f"{b.id}: $ {cmd} did not run:\n{proc.stdout}{proc.stderr}"
        assert_shows(shown, printed[k], f"{b.id}: $ {cmd}", folder)


def run_shell(b: Block, folder: Path, timeout: int) -> None:
    proc = subprocess.run(["bash", "-e", "-c", b.text], cwd=folder, env=_env(), text=True,
                          capture_output=True, timeout=timeout)
    assert proc.returncode == 0, f"{b.id}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"


_PRINT = re.compile(r"^\s*print\(.*\)\s+#\s?(.*?)\s*$")


def run_python(b: Block, folder: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(folder)
    monkeypatch.syspath_prepend(str(folder))
    printed: dict[int, list[str]] = {}
    name = f"<{b.id}>"
    stream = io.StringIO()

    def recording_print(*args: Any, **kwargs: Any) -> None:
        frame = sys._getframe(1)
        buffer = io.StringIO()
        print(*args, **{**kwargs, "file": buffer})
        if frame.f_code.co_filename == name and kwargs.get("file") is None:
            printed.setdefault(frame.f_lineno, []).append(buffer.getvalue().rstrip("\n"))
        print(*args, **{**kwargs, "file": kwargs.get("file") or stream})

    namespace: dict[str, Any] = {"__name__": "__main__", "print": recording_print}
    with contextlib.redirect_stderr(stream):
        exec(compile(b.text, name, "exec"), namespace)
    if b.output is not None:
        assert_shows(b.output, stream.getvalue(), b.id, folder)
        return
    for number, line in enumerate(b.text.splitlines(), 1):
        m = _PRINT.match(line)
        if not m:
            continue
        shown, got = m.group(1), "\n".join(printed.get(number, []))
        assert shown == got or shown.endswith(": " + got), \
            f"{b.id}, line {number}: the page shows {shown!r}, it printed {got!r}"


@pytest.mark.parametrize("block", _params())
def test_block(block: Block, folders: dict[str, Path], tmp_path_factory: pytest.TempPathFactory,
               monkeypatch: pytest.MonkeyPatch) -> None:
    folder = folder_of(block, folders, tmp_path_factory)
    timeout = SLOW_TIMEOUT_S if "slow" in block.tags else TIMEOUT_S
    if "file" in block.tags:
        target = folder / block.tags["path"]
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(block.text, encoding="utf-8")
    if block.language == "console":
        run_console(block, folder, timeout)
    elif block.language in ("sh", "bash"):
        run_shell(block, folder, timeout)
    elif block.language == "python":
        run_python(block, folder, monkeypatch)


def test_not_run_blocks_are_the_listed_ones() -> None:
    skipped = [b for b in _all_blocks() if "skip" in b.tags]
    for b in skipped:
        assert b.tags.get("reason"), f"{b.id}: a block tagged skip needs reason=\"...\""
    found = {(page, text) for page, text in NOT_RUN
             for b in skipped if b.page == page and text in b.text}
    assert found == NOT_RUN, f"listed in NOT_RUN but not a skipped block: {sorted(NOT_RUN - found)}"
    unlisted = [b.id for b in skipped if not any(p == b.page and t in b.text for p, t in NOT_RUN)]
    assert not unlisted, f"skipped blocks missing from NOT_RUN: {unlisted}"


def test_every_shell_and_python_block_is_run_or_listed() -> None:
    """No block in a language that runs escapes the harness (a typo'd tag, a bare fence)."""
    counts = {"default": 0, "slow": 0, "skip": 0}
    for b in _all_blocks():
        if b.language in RUN_LANGUAGES:
            counts["skip" if "skip" in b.tags else "slow" if "slow" in b.tags else "default"] += 1
        unknown = set(b.tags) - {"slow", "skip", "file", "path", "reason", "fresh", "dir"}
        assert not unknown, f"{b.id}: unknown doctest tags {sorted(unknown)}"
        if b.language in ("", "text"):
            assert not b.text.startswith("$ "), f"{b.id}: a block of $ commands should be ```console"
    assert counts["skip"] == len(NOT_RUN)
    assert counts["default"] >= 10


def _setup_commands(page: str) -> list[str]:
    return [b.text.strip() for b in blocks(page) if b.language == "sh" and "python3 -m venv" in b.text]


def test_setup_commands_are_the_same_everywhere() -> None:
    readme = _setup_commands("README.md")
    assert len(readme) == 2
    assert _setup_commands("docs/index.md") == readme
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").strip().splitlines()[-1]
    assert ci == readme[1], f".ci/run runs\n{ci}\nthe README says\n{readme[1]}"


# --- the site ---------------------------------------------------------------------------------

requires_mkdocs = pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or shutil.which("mkdocs") is None,
    reason="needs MkDocs: pip install -c constraints.txt '.[docs]'")


def _build(root: Path, site: Path) -> subprocess.CompletedProcess[str]:
    env = _env()
    env["NO_MKDOCS_2_WARNING"] = "1"
    return subprocess.run(["mkdocs", "build", "--strict", "--config-file", str(root / "mkdocs.yml"),
                           "--site-dir", str(site)], cwd=root, env=env, text=True, capture_output=True,
                          timeout=300)


@requires_mkdocs
def test_site_builds_strict(tmp_path: Path) -> None:
    proc = _build(ROOT, tmp_path / "site")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "site" / "commands" / "index.html").is_file()
    assert "max_reach_graph" in (tmp_path / "site" / "reference" / "index.html").read_text(encoding="utf-8")


@contextlib.contextmanager
def _copy_of_site(tmp_path: Path) -> Iterator[Path]:
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(ROOT / "mkdocs.yml", copy)
    shutil.copytree(ROOT / "docs", copy / "docs")
    for package in ("hlm", "verification", "learning"):
        shutil.copytree(ROOT / package, copy / package, ignore=shutil.ignore_patterns("__pycache__"))
    yield copy


@requires_mkdocs
@pytest.mark.parametrize("broken", ["[the guarantees](guarantes.md)", "[a section](check.md#no-such-section)",
                                    "::: verification.no_such_module"])
def test_site_build_fails_on_a_broken_link_or_reference(tmp_path: Path, broken: str) -> None:
    with _copy_of_site(tmp_path) as copy:
        page = copy / "docs" / "glossary.md"
        page.write_text(page.read_text(encoding="utf-8") + f"\n{broken}\n", encoding="utf-8")
        proc = _build(copy, tmp_path / "site")
    assert proc.returncode != 0, f"the build passed with {broken!r} on a page"


def test_commands_page_is_a_fresh_render() -> None:
    spec = importlib.util.spec_from_file_location("gen_commands", ROOT / "tools" / "gen_commands.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    page = (ROOT / "docs" / "commands.md").read_text(encoding="utf-8")
    rendered_by = re.search(r"\(Python (\d+\.\d+),", page)
    assert rendered_by, "docs/commands.md does not name the Python version that rendered it"
    if rendered_by.group(1) != gen.PYTHON:
        pytest.skip(f"docs/commands.md was rendered by Python {rendered_by.group(1)}, this is "
                    f"{gen.PYTHON}: argparse lays out help differently across versions")
    assert page == gen.render(), "docs/commands.md is out of date: run python tools/gen_commands.py"


def test_model_file_reference_names_every_key() -> None:
    from hlm import fields
    from hlm import io as model_io

    text = (ROOT / "docs" / "model-file.md").read_text(encoding="utf-8")
    reference = text[text.index("## Reference: every key"):]
    listed = set(re.findall(r"^\| `(\w+)` \|", reference, re.M))
    accepted = set().union(*(d for d in (
        model_io._TOP_KEYS, model_io._SUBSYSTEM_KEYS, model_io._FROM_KEYS, model_io._LIBRARY_KEYS,
        fields.POOLED_KEYS, fields.PER_STATE_KEYS, fields.EXACT_VALUE_KEYS, fields.REGION_KEYS,
        fields.BALL_KEYS, fields.BOX_KEYS)))
    assert accepted <= listed, f"keys the loader accepts, missing from the reference: {accepted - listed}"
    assert listed <= accepted, f"keys in the reference the loader does not accept: {listed - accepted}"
