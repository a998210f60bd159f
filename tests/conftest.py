"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("BAKER_SHARED", REPO.parent / "shared"))
CORNELL_OBJ = REPO / "baker" / "data" / "CornellBox-Original.obj"
CORNELL_BLEND = REPO / "blend_files" / "cornell_box.blend"


def have_bpy() -> bool:
    try:
        import bpy  # noqa: F401
        return True
    except ImportError:
        return False


@pytest.fixture(autouse=True)
def _isolated_chart_cache(tmp_path_factory, monkeypatch):
    """Never touch the user's ~/.cache from tests."""
    monkeypatch.setenv("BAKER_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "chart-cache"))


def z_within(estimate, stderr, expected, z=4.0):
    """Assert a Monte Carlo estimate agrees with ``expected`` at |Z| < z (two-sided, ~6e-5)."""
    estimate, stderr, expected = map(np.asarray, (estimate, stderr, expected))
    zz = np.abs(estimate - expected) / np.maximum(stderr, 1e-12 * np.abs(expected) + 1e-300)
    assert np.all(zz < z), f"estimate {estimate} ± {stderr} vs expected {expected}: |Z| = {zz}"
