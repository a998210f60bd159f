"""Rules of the test suite itself: it needs nothing outside the repository, and under CI a
skipped test fails (tests/conftest.py)."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_nothing_outside_the_repository():
    """No test, script or module reads a folder beside the clone (a user's clone has nothing
    there); .ci/run also runs the suite from a copy of the files alone to prove it."""
    outside = re.compile(r"""parents\[[2-9]\]|REPO\.parent|\.parent\.parent""")
    hits = [f"{p.relative_to(REPO)}:{i}" for p in [*REPO.glob("tests/*.py"), *REPO.glob("scripts/*.py"),
                                                    *REPO.glob("baker/**/*.py")]
            if p.name != Path(__file__).name
            for i, line in enumerate(p.read_text().splitlines(), 1) if outside.search(line)]
    assert not hits, hits


def test_a_skip_fails_under_ci(tmp_path):
    shutil.copy(REPO / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_x.py").write_text("import pytest\n\ndef test_s():\n    pytest.skip('why')\n\n"
                                        "def test_p():\n    pass\n")
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    run = lambda **e: subprocess.run(  # noqa: E731
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
        cwd=tmp_path, env={**env, **e}, capture_output=True, text=True)
    assert run().returncode == 0
    r = run(CI="true")
    assert r.returncode == 1 and "1 failed, 1 passed" in r.stdout, r.stdout
