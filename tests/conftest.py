"""Shared fixtures and markers."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest
from hypothesis import settings

# The default run (CI, the README's command) draws the same examples every time, so a failure
# is reproducible and a pass means the same thing on every machine. HYPOTHESIS_PROFILE=explore
# (or --hypothesis-profile=explore) draws new random examples on every run
# (500 where a test does not set its own number).
settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=500)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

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
