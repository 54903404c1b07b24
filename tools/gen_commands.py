"""Render docs/commands.md from the commands' argparse parsers, so the page cannot drift.

``python tools/gen_commands.py`` rewrites the page; ``python tools/gen_commands.py --check`` exits 1
if the committed page differs from a fresh render (``tests/test_docs.py`` asserts the same). The
help is formatted 100 columns wide, by the Python minor version named on the page (argparse's
layout changes between versions).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "commands.md"
WIDTH = 100
PYTHON = f"{sys.version_info.major}.{sys.version_info.minor}"


def _parsers() -> list[tuple[str, Callable[[], argparse.ArgumentParser]]]:
    sys.path.insert(0, str(ROOT))  # the repository's own hlm_cli, also where it is not installed
    from hlm_cli import check, train

    return [("hlm-check", check.build_parser), ("hlm-train", train.build_parser),
            ("hlm-train export", train.build_export_parser), ("hlm-train plot", train.build_plot_parser)]


def render() -> str:
    """The page: each command's ``--help``, as its parser prints it."""
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(WIDTH)
    try:
        parts = [
            "# Commands",
            "",
            "Every option of every command, as `--help` prints it. This page is generated from the",
            "commands' parsers by `python tools/gen_commands.py` (Python " + PYTHON + ", 100 columns); "
            "do not edit it:",
            "`tests/test_docs.py` fails when it differs from a fresh render. What the options do, with",
            "examples: [hlm-check](check.md), [hlm-train](train.md), [reuse](reuse.md).",
        ]
        for name, build in _parsers():
            parts += ["", f"## `{name}`", "", "```text", build().format_help().rstrip(), "```"]
    finally:
        if saved is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = saved
    return "\n".join(parts) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Render docs/commands.md from the commands' parsers.")
    parser.add_argument("--check", action="store_true", help="exit 1 if the page differs from a fresh render")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        if PAGE.read_text(encoding="utf-8") != text:
            print(f"{PAGE.relative_to(ROOT)} is out of date: run python tools/gen_commands.py",
                  file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
