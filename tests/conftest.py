"""Shared fixtures and markers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"

HAS_STORM = importlib.util.find_spec("stormpy") is not None
requires_storm = pytest.mark.skipif(not HAS_STORM, reason="needs stormpy: pip install 'hlm-toolkit[storm]'")
HAS_SYNTHESIS = all(importlib.util.find_spec(m) is not None for m in ("pyomo", "highspy"))
requires_synthesis = pytest.mark.skipif(
    not HAS_SYNTHESIS, reason="needs Pyomo and HiGHS: pip install 'hlm-toolkit[synthesis]'")


@pytest.fixture
def models_dir() -> Path:
    return MODELS
