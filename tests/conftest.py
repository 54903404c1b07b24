"""Shared fixtures and markers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"

HAS_STORM = importlib.util.find_spec("stormpy") is not None
requires_storm = pytest.mark.skipif(not HAS_STORM, reason="needs stormpy: pip install 'hlm-toolkit[storm]'")


@pytest.fixture
def models_dir() -> Path:
    return MODELS
