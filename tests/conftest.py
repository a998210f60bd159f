"""Shared fixtures and helpers for the test suite."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
XATLAS_MODELS = REPO / "tests" / "fixtures" / "xatlas_models"
CORNELL_OBJ = REPO / "baker" / "data" / "CornellBox-Original.obj"
CORNELL_BLEND = REPO / "blend_files" / "cornell_box.blend"


def load_script(name: str):
    """scripts/<name>.py as a module (the scripts are not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def have_bpy() -> bool:
    try:
        import bpy  # noqa: F401
        return True
    except ImportError:
        return False


def _skip_fails_in_ci(rep) -> None:
    """Under CI (CI=true) a skip is a failure: everything CI needs is installed there, so a
    skipped test is a test that silently stopped running."""
    if rep.skipped and os.environ.get("CI", "").lower() in ("1", "true", "yes") \
            and not hasattr(rep, "wasxfail"):
        rep.outcome = "failed"
        rep.longrepr = f"skipped under CI (a skip is a failure there): {rep.longrepr}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _skip_fails_in_ci(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _skip_fails_in_ci(outcome.get_result())


@pytest.fixture(autouse=True)
def _isolated_chart_cache(tmp_path_factory, monkeypatch):
    """Never touch the user's ~/.cache from tests."""
    monkeypatch.setenv("BAKER_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "chart-cache"))


def z_within(estimate, stderr, expected, z=4.0):
    """Assert a Monte Carlo estimate agrees with ``expected`` at |Z| < z (two-sided, ~6e-5)."""
    estimate, stderr, expected = map(np.asarray, (estimate, stderr, expected))
    zz = np.abs(estimate - expected) / np.maximum(stderr, 1e-12 * np.abs(expected) + 1e-300)
    assert np.all(zz < z), f"estimate {estimate} ± {stderr} vs expected {expected}: |Z| = {zz}"
