"""`pip install .` without the blender extra: baker imports and bakes OBJ files without bpy.

bpy is blocked in a subprocess (``sys.modules['bpy'] = None`` makes ``import bpy`` fail), and
the core dependencies are checked not to include it.
"""

import subprocess
import sys
import tomllib

from conftest import CORNELL_OBJ, REPO

BLOCK = "import sys; sys.modules['bpy'] = None\n"


def run_py(code, cwd):
    return subprocess.run([sys.executable, "-c", BLOCK + code], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def test_core_dependencies_have_no_bpy():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert not any(d.lower().startswith("bpy") for d in meta["dependencies"])
    assert any(d.lower().startswith("bpy") for d in meta["optional-dependencies"]["blender"])


def test_bake_obj_without_bpy(tmp_path):
    r = run_py(f"""
import baker, baker.pipeline
assert 'bpy' not in sys.modules or sys.modules['bpy'] is None
assert baker.pipeline.bundled_scene().suffix == '.obj'
res = baker.bake({str(CORNELL_OBJ)!r}, out={str(tmp_path / 'o')!r}, samples=2, bounces=1)
print(len(res.lightmaps), res.lightmaps[0].max() > 0)
""", tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["1", "True"]
    assert (tmp_path / "o" / "lightmap_00.exr").is_file()
    assert not (tmp_path / "o" / "lightmapped.blend").exists()


def test_cli_default_scene_without_bpy(tmp_path):
    r = run_py("from baker.cli import main; sys.exit(main(['bake', '--samples', '1', '--bounces', '0']))",
               tmp_path)
    assert r.returncode == 0, r.stderr
    assert "CornellBox-Original.obj" in r.stdout
    assert (tmp_path / "baked" / "CornellBox-Original" / "manifest.json").is_file()


def test_blend_input_without_bpy_is_a_clear_error(tmp_path):
    blend = repr(str(REPO / "blend_files" / "cornell_box.blend"))
    r = run_py(f"from baker.cli import main; sys.exit(main(['bake', {blend}]))", tmp_path)
    assert r.returncode == 2
    assert r.stderr.startswith("baker: error[E-NO-BPY]") and "pip install" in r.stderr
