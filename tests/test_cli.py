"""The command line: summary line, one-line errors with codes and exit statuses."""

import json
import subprocess
import sys

import pytest

from conftest import CORNELL_OBJ, have_bpy


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "baker.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def test_bake_obj_summary(tmp_path):
    r = run("bake", CORNELL_OBJ, "--out", tmp_path / "o", "--samples", "2", "--bounces", "1")
    assert r.returncode == 0, r.stderr
    assert "baked CornellBox-Original.obj" in r.stdout and str(tmp_path / "o") in r.stdout
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert m["settings"]["bounces"] == 1


def test_default_out_dir(tmp_path):
    r = run("bake", CORNELL_OBJ, "--samples", "1", "--bounces", "0", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""
    assert (tmp_path / "baked" / "CornellBox-Original" / "manifest.json").is_file()


@pytest.mark.parametrize("make,args,code", [
    (None, ["missing.blend"], "E-NO-FILE"),
    (("scene.blend", b"this is text, not a blend file\n"), ["scene.blend"], "E-NOT-BLEND"),
    (("bad.obj", b"v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), ["bad.obj"], "E-NAN-VERTEX"),
    (("idx.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"), ["idx.obj"], "E-BAD-INDEX"),
    (None, [CORNELL_OBJ, "--texels-per-unit", "0"], "E-TEXEL-DENSITY"),
    (None, [CORNELL_OBJ, "--samples", "-4"], "E-SAMPLES"),
])
def test_errors_are_one_line(tmp_path, make, args, code):
    if make is not None:
        (tmp_path / make[0]).write_bytes(make[1])
    if code == "E-NOT-BLEND" and not have_bpy():
        pytest.skip("needs bpy")
    r = run("bake", *args, "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"baker: error[{code}]"), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


def test_debug_shows_traceback(tmp_path):
    r = run("bake", tmp_path / "missing.obj", "--debug")
    assert r.returncode != 0 and "Traceback" in r.stderr


def test_ctrl_c_while_tracing_asks_the_bake_to_stop_and_elsewhere_interrupts():
    """baker.cli._CtrlC: in the stages that poll the cancel callback the first Ctrl-C only
    sets it (the bake raises Cancelled between batches); a second one, or one in any other
    stage, raises KeyboardInterrupt at once. Python's handler is back afterwards."""
    import signal

    from baker.progress import CtrlC as _CtrlC

    seen = []
    before = signal.getsignal(signal.SIGINT)
    with _CtrlC(lambda stage, f: seen.append(stage)) as c:
        assert signal.getsignal(signal.SIGINT) == c._on_sigint
        c("charts", 0.5)
        with pytest.raises(KeyboardInterrupt):
            c._on_sigint(signal.SIGINT, None)
        assert not c.cancel()
        c("bake", 0.1)
        c._on_sigint(signal.SIGINT, None)
        assert c.cancel()
        with pytest.raises(KeyboardInterrupt):
            c._on_sigint(signal.SIGINT, None)
    assert seen == ["charts", "bake"]
    assert signal.getsignal(signal.SIGINT) == before
