"""The code passes ruff (its configuration: ``[tool.ruff]`` in pyproject.toml), so CI lints
through pytest. ruff comes with the ``test`` extra."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise",
                        "baker", "scripts", "tests", "addon"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert "No module named ruff" not in r.stderr, "ruff is not installed: pip install -e '.[test]'"
    assert r.returncode == 0, f"ruff check found:\n{r.stdout}{r.stderr}"
