"""The project's own checks: ruff on everything, mypy on hlm/ and verification/."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from tests.conftest import ROOT


@pytest.mark.parametrize("command", [["ruff", "check", "."], ["mypy"]])
def test_linters_clean(command: list[str]) -> None:
    if shutil.which(command[0]) is None:
        pytest.skip(f"{command[0]} is not installed (pip install 'hlm-toolkit[test]')")
    proc = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        name, sep, version = line.partition("==")
        if sep and not line.startswith("#"):
            pins[name.strip().lower().replace("_", "-")] = version.strip()
    return pins


@pytest.mark.parametrize("package", ["mypy", "ruff", "numpy", "types-pyyaml"])
def test_linters_are_the_pinned_versions(package: str) -> None:
    """Issue 22, item 10: the linters' verdict is the pinned tools' verdict (constraints.txt)."""
    from importlib import metadata

    try:
        installed = metadata.version(package)
    except metadata.PackageNotFoundError:
        pytest.skip(f"{package} is not installed")
    pinned = _pins()[package]
    assert installed == pinned, (f"{package} {installed} is installed, constraints.txt pins {pinned}: "
                                 "install with pip install -c constraints.txt (README, Set-up)")
