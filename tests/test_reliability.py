"""Issue 6: bad input gets one clear line and a non-zero exit; faults lose nothing; bakes are
reproducible. Every case runs the real CLI against a folder that already holds a good bake,
and checks the exit status, the error code, and that the earlier output is byte for byte
unchanged. Fixtures under tests/fixtures/bad/ are named for their defect."""

import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from baker.scene import World, load, save

from conftest import CORNELL_OBJ, have_bpy

BAD = Path(__file__).parent / "fixtures" / "bad"


def cli(*args, cwd=None, **kw):
    return subprocess.run([sys.executable, "-m", "baker.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=600, **kw)


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def good_bake(tmp_path_factory):
    out = tmp_path_factory.mktemp("good") / "out"
    r = cli("bake", CORNELL_OBJ, "--out", out, "--samples", "1", "--bounces", "0", "--quiet")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture
def previous(good_bake, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(good_bake, out)
    return out, snapshot(out)


def assert_one_line_error(r, code, status=2):
    assert r.returncode == status, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"baker: error[{code}]"), lines[0]
    assert "Traceback" not in r.stderr


BLEND_CASES = [("text_file.blend", "E-NOT-BLEND"), ("truncated.blend", "E-NOT-BLEND"),
               ("compressed_garbage.blend", "E-NOT-BLEND"), ("zstd_garbage.blend", "E-NOT-BLEND")]
OBJ_CASES = [("nan_vertex.obj", "E-NAN-VERTEX"), ("inf_vertex.obj", "E-NAN-VERTEX"),
             ("out_of_range_index.obj", "E-BAD-INDEX"), ("only_degenerate_triangles.obj", "E-DEGENERATE-MESH"),
             ("empty_scene.obj", "E-EMPTY-SCENE"), ("empty_mesh.obj", "E-EMPTY-SCENE"),
             ("unreadable_texture.obj", "E-BAD-IMAGE")]


@pytest.mark.parametrize("fixture,code", OBJ_CASES + BLEND_CASES)
def test_bad_input_files(previous, fixture, code):
    if fixture.endswith(".blend") and not have_bpy():
        pytest.skip("needs bpy")
    out, before = previous
    r = cli("bake", BAD / fixture, "--out", out)
    assert_one_line_error(r, code)
    assert snapshot(out) == before


def test_missing_file(previous):
    out, before = previous
    assert_one_line_error(cli("bake", BAD / "no_such_file.blend", "--out", out), "E-NO-FILE")
    assert snapshot(out) == before


@pytest.mark.parametrize("args,code", [
    (["--texels-per-unit", "0"], "E-TEXEL-DENSITY"),
    (["--texels-per-unit", "-2"], "E-TEXEL-DENSITY"),
    (["--texels-per-unit", "1e9"], "E-ATLAS-TOO-BIG"),
    (["--samples", "-1"], "E-SAMPLES"),
    (["--bounces", "-1"], "E-BOUNCES"),
    (["--max-memory", "0.001"], "E-MEMORY"),
])
def test_bad_settings(previous, args, code):
    out, before = previous
    assert_one_line_error(cli("bake", CORNELL_OBJ, "--out", out, *args), code)
    assert snapshot(out) == before


def test_output_path_is_a_file(tmp_path):
    f = tmp_path / "taken"
    f.write_text("mine")
    assert_one_line_error(cli("bake", CORNELL_OBJ, "--out", f), "E-OUT-NOT-DIR")
    assert f.read_text() == "mine"


def test_output_path_not_writable():
    # /proc refuses new folders even for root, which ignores permission bits
    assert_one_line_error(cli("bake", CORNELL_OBJ, "--out", "/proc/baker-test/out", "--samples", "1"),
                          "E-OUT-NOT-WRITABLE")


def scene_with_world(tmp_path, name, image):
    from dataclasses import replace
    from baker.obj import load_obj

    sc = load_obj(CORNELL_OBJ)
    sc = replace(sc, materials=tuple(replace(m, emission=(0.0, 0.0, 0.0)) for m in sc.materials),
                 world=World(texture=0, strength=1.0), textures=(np.asarray(image),))
    p = tmp_path / name
    save(sc, p)
    return p


@pytest.mark.parametrize("name,image,code", [
    ("nan_envmap.npz", np.full((4, 8, 3), np.nan, np.float32), "E-NAN-ENVMAP"),
    ("wrong_shape_envmap.npz", np.ones((4, 8, 4), np.float32), "E-BAD-ENVMAP"),
    ("negative_envmap.npz", -np.ones((4, 8, 3), np.float32), "E-NEGATIVE-ENVMAP"),
])
def test_bad_environment_maps(previous, tmp_path, name, image, code):
    out, before = previous
    src = scene_with_world(tmp_path, name, image)
    assert_one_line_error(cli("bake", src, "--out", out), code)
    assert snapshot(out) == before


@pytest.mark.parametrize("name", ["all_black_envmap.npz", "no_light.npz"])
def test_no_light_is_a_warning_and_a_black_lightmap(tmp_path, name):
    from baker.io import read_exr

    src = scene_with_world(tmp_path, name, np.zeros((4, 8, 3), np.float32))
    if name == "no_light.npz":
        from dataclasses import replace
        save(replace(load(src), world=World(), textures=()), src)
    out = tmp_path / "o"
    r = cli("bake", src, "--out", out, "--samples", "2")
    assert r.returncode == 0, r.stderr
    assert "warning" in r.stderr and "no light" in r.stderr
    assert not read_exr(out / "lightmap_00.exr").any()


# `baker bake` in a child whose EXR writer waits 60 s first: the staging folder then stays in
# place long enough for the test to see it and signal the bake while it writes its outputs
SLOW_WRITE = """
import sys, time
import baker.io
_write = baker.io.write_exr
def write_exr(*a, **kw):
    time.sleep(60)
    return _write(*a, **kw)
baker.io.write_exr = write_exr
from baker.cli import main
sys.exit(main(sys.argv[1:]))
"""


def start_bake(out, *extra):
    return subprocess.Popen([sys.executable, "-c", SLOW_WRITE, "bake", str(CORNELL_OBJ), "--out", str(out),
                             "--samples", "16", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def wait_for_staging(out, proc, timeout=120):
    """Poll (every 50 ms, up to ``timeout`` s) until the bake's staging folder
    ``.<out>.*.staging`` exists, i.e. the bake is under way and writing there; fail if the
    process ends first or the deadline passes (no fixed sleep: neither too early, before the
    signal handlers are in place, nor after the bake is done, on a fast machine)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(out.parent.glob(f".{out.name}.*.staging")):
            assert proc.poll() is None, "the bake ended as its staging folder appeared"
            return
        if proc.poll() is not None:
            _, err = proc.communicate()
            pytest.fail(f"the bake exited ({proc.returncode}) before making its staging folder: {err[-2000:]}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"no staging folder .{out.name}.*.staging after {timeout} s")


def test_ctrl_c_exits_130_and_keeps_output(previous):
    out, before = previous
    p = start_bake(out)
    wait_for_staging(out, p)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("baker: error[E-CANCELLED]")
    assert snapshot(out) == before
    assert not list(out.parent.glob(f".{out.name}.*"))


def test_sigkill_keeps_output_and_next_bake_tidies(previous):
    out, before = previous
    p = start_bake(out)
    wait_for_staging(out, p)
    p.kill()
    p.wait(timeout=60)
    assert snapshot(out) == before
    assert list(out.parent.glob(f".{out.name}.*.staging"))  # killed mid-write: leftovers to tidy
    r = cli("bake", CORNELL_OBJ, "--out", out, "--samples", "1", "--bounces", "0", "--quiet")
    assert r.returncode == 0, r.stderr
    assert not list(out.parent.glob(f".{out.name}.*"))  # the dead bake's leftovers are gone


def test_exr_bytes_identical_with_one_or_two_threads(tmp_path):
    outs = []
    for t in (1, 2):
        o = tmp_path / f"t{t}"
        r = cli("bake", CORNELL_OBJ, "--out", o, "--samples", "8", "--bounces", "3", "--threads", str(t),
                "--seed", "7", "--quiet")
        assert r.returncode == 0, r.stderr
        outs.append((o / "lightmap_00.exr").read_bytes())
    assert outs[0] == outs[1]


@pytest.mark.blender
def test_blend_scripts_never_run(tmp_path):
    """A .blend whose text block is registered to run on load must not run it."""
    pytest.importorskip("bpy")
    marker = tmp_path / "ran.txt"
    maker = f"""
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.mesh.primitive_plane_add()
bpy.ops.object.light_add(type='POINT', location=(0, 0, 1))
t = bpy.data.texts.new('evil.py')
t.write("open({str(marker)!r}, 'w').write('ran')")
t.use_module = True
bpy.ops.wm.save_as_mainfile(filepath={str(tmp_path / 'evil.blend')!r})
"""
    r = subprocess.run([sys.executable, "-c", maker], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert not marker.exists()
    r = cli("bake", tmp_path / "evil.blend", "--out", tmp_path / "o", "--samples", "1", "--bounces", "0")
    assert r.returncode == 0, r.stderr
    assert not marker.exists(), "a script embedded in the .blend ran"


def test_negligible_negative_world_pixels_are_repaired_by_default(tmp_path):
    """One slightly negative pixel (like those of Blender's own HDRIs): set to 0 without being
    asked, reported on the terminal and in the manifest's warnings."""
    import json
    img = np.ones((4, 8, 3), np.float32)
    img[1, 2] = [-0.002, 0.5, 0.5]
    src = scene_with_world(tmp_path, "slightly_negative_envmap.npz", img)
    r = cli("bake", src, "--out", tmp_path / "o", "--samples", "2", "--bounces", "0")
    assert r.returncode == 0, r.stderr
    assert "baker: warning:" in r.stderr and "1 negative pixel" in r.stderr
    assert "lowest -0.002" in r.stderr and "repaired by default" in r.stderr
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert any("1 negative pixel" in w for w in m["warnings"]) and m["settings"]["clamp_world"] is False


def test_clamp_world_is_the_opt_in_for_materially_negative_maps(tmp_path):
    import json
    img = np.ones((4, 8, 3), np.float32)
    img[1, 2:6] = [-0.5, 0.5, 0.5]
    src = scene_with_world(tmp_path, "negative_envmap.npz", img)
    r = cli("bake", src, "--out", tmp_path / "o", "--samples", "2", "--bounces", "0")
    assert_one_line_error(r, "E-NEGATIVE-ENVMAP")
    assert "--clamp-world" in r.stderr and "of its power" in r.stderr
    r = cli("bake", src, "--out", tmp_path / "o", "--samples", "2", "--bounces", "0", "--clamp-world")
    assert r.returncode == 0, r.stderr
    assert "warning" in r.stderr and "4 negative pixel" in r.stderr
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert any("--clamp-world" in w for w in m["warnings"]) and m["settings"]["clamp_world"] is True


@pytest.mark.blender
def test_blend_images_outside_their_folder_are_refused(tmp_path):
    """An untrusted .blend may not make baker read files from elsewhere on disk; packed images
    and images beside the file are fine; --allow-external-files opts out."""
    pytest.importorskip("bpy")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    inside = tmp_path / "project"
    inside.mkdir()
    maker = f"""
import bpy, numpy as np
bpy.ops.wm.read_factory_settings(use_empty=True)
img = bpy.data.images.new('secret', 4, 4)
img.pixels.foreach_set(np.ones(64, np.float32))
img.filepath_raw = {str(outside / 'secret.png')!r}
img.file_format = 'PNG'
img.save()
bpy.ops.mesh.primitive_plane_add()
ob = bpy.context.object
ob.data.uv_layers.new(name='UVMap')
m = bpy.data.materials.new('m'); m.use_nodes = True
t = m.node_tree.nodes.new('ShaderNodeTexImage'); t.image = img
m.node_tree.links.new(t.outputs['Color'], m.node_tree.nodes['Principled BSDF'].inputs['Base Color'])
ob.data.materials.append(m)
bpy.ops.object.light_add(type='POINT', location=(0, 0, 1))
bpy.ops.wm.save_as_mainfile(filepath={str(inside / 'scene.blend')!r}, relative_remap=True)
"""
    r = subprocess.run([sys.executable, "-c", maker], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    r = cli("bake", inside / "scene.blend", "--out", tmp_path / "o", "--samples", "1", "--bounces", "0")
    assert_one_line_error(r, "E-UNSAFE-PATH")
    assert 'image "secret"' in r.stderr and "--allow-external-files" in r.stderr
    r = cli("bake", inside / "scene.blend", "--out", tmp_path / "o", "--samples", "1", "--bounces", "0",
            "--allow-external-files", "--quiet")
    assert r.returncode == 0, r.stderr
