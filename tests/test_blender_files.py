"""blend_files/ are generated reproducibly by scripts/make_blend_files.py."""

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

from baker.blender.extract import load_blend  # noqa: E402
from baker.scene import validate  # noqa: E402

from conftest import load_script  # noqa: E402

pytestmark = pytest.mark.blender

REPO = Path(__file__).resolve().parents[1]
CORNELL = REPO / "blend_files" / "cornell_box.blend"


def _meta(scene):
    d = {k: getattr(scene, k) for k in ("objects", "materials", "lights", "world", "cameras")}
    return repr({k: [asdict(x) for x in v] if isinstance(v, tuple) else asdict(v)
                 for k, v in d.items()})


def test_cornell_box_is_reproducible(tmp_path):
    mod = load_script("make_blend_files")
    rebuilt = mod.make_cornell_box(tmp_path / "cornell_box.blend")
    a, b = load_blend(CORNELL), load_blend(rebuilt)
    for k in ("positions", "triangles", "corner_normals", "corner_uvs", "tri_object",
              "tri_material"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert len(a.textures) == len(b.textures) == 0
    assert _meta(a) == _meta(b)


def test_cornell_box_contents():
    s = validate(load_blend(CORNELL))
    assert sorted(o.name for o in s.objects) == sorted(
        ["floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox", "light"])
    counts = {o.name: o.tri_count for o in s.objects}
    assert counts["shortBox"] == counts["tallBox"] == 10 and counts["floor"] == 2
    mats = {m.name: m for m in s.materials}
    np.testing.assert_allclose(mats["light"].emission, (17, 12, 4), rtol=1e-6)
    np.testing.assert_allclose(mats["leftWall"].base_color, (0.63, 0.065, 0.05), rtol=1e-6)
    np.testing.assert_allclose(mats["rightWall"].base_color, (0.14, 0.45, 0.091), rtol=1e-6)
    assert sum(m.is_emissive for m in s.materials) == 1
    assert s.lights == () and s.world.color == (0, 0, 0)
    # OBJ +Y up / -Z forward -> Blender +Z up, open side at -Y, back wall at +Y.
    np.testing.assert_allclose(s.positions.min(0), (-1.02, -0.99, 0.0), atol=1e-5)
    np.testing.assert_allclose(s.positions.max(0), (1.0, 1.04, 1.99), atol=1e-5)
    i = [o.name for o in s.objects].index("light")
    np.testing.assert_allclose(s.corner_normals[s.object_triangles(i)], np.broadcast_to(
        (0, 0, -1), (2, 3, 3)), atol=1e-6)  # the light quad faces down
    (cam,) = s.cameras
    assert cam.resolution == (512, 512) and math.degrees(cam.fov) == pytest.approx(39.3077)
    m = np.array(cam.matrix)
    np.testing.assert_allclose(-m[:3, 2], (0, 1, 0), atol=1e-6)  # looks into the box (+Y)
    # The whole box is in view: every vertex projects inside the frame.
    p = (s.positions - m[:3, 3]) @ m[:3, :3]  # camera space, looking down -Z
    x, y = p[:, 0] / -p[:, 2], p[:, 1] / -p[:, 2]
    t = math.tan(cam.fov / 2)
    assert (p[:, 2] < 0).all() and np.abs(x).max() < t and np.abs(y).max() < t


def test_cornell_box_file_settings():
    import bpy

    load_blend(CORNELL)
    sc = bpy.context.scene
    assert sc.render.engine == "CYCLES"
    for mat in bpy.data.materials:
        b = mat.node_tree.nodes["Principled BSDF"]
        assert b.inputs["Roughness"].default_value == 1.0
        assert b.inputs["Specular IOR Level"].default_value == 0.0
        assert b.inputs["Metallic"].default_value == 0.0


BENCH_SCENES = ("room_door_ajar", "courtyard_hdri", "props_floor")


@pytest.mark.parametrize("name", BENCH_SCENES)
def test_bench_scene_is_reproducible(tmp_path, name):
    """blend_files/<name>.blend is what scripts/make_blend_files.py builds (no shared data)."""
    mod = load_script("make_blend_files")
    rebuilt = mod.SCENES[name](tmp_path / f"{name}.blend")
    a, b = load_blend(REPO / "blend_files" / f"{name}.blend"), load_blend(rebuilt)
    for k in ("positions", "triangles", "corner_normals", "corner_uvs", "tri_object",
              "tri_material"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert len(a.textures) == len(b.textures)
    for ta, tb in zip(a.textures, b.textures):
        np.testing.assert_array_equal(ta, tb)
    assert _meta(a) == _meta(b)
    assert not list(tmp_path.glob("*.blend1"))


def test_bench_scene_contents():
    room = validate(load_blend(REPO / "blend_files" / "room_door_ajar.blend"))
    assert {light.type for light in room.lights} == {"SUN"} and room.world.strength > 0
    shell = [o for o in room.objects if o.name == "shell"]
    assert len(shell) == 1 and not shell[0].bake  # the outside is an occluder only
    lo, hi = room.positions.min(0), room.positions.max(0)
    np.testing.assert_allclose(hi - lo, (5.4, 4.4, 3.4), atol=1e-5)

    yard = validate(load_blend(REPO / "blend_files" / "courtyard_hdri.blend"))
    assert yard.lights == () and yard.world.texture >= 0  # lit by the HDRI alone
    assert yard.textures[yard.world.texture].shape == (512, 1024, 3)
    assert sum(m.is_emissive for m in yard.materials) == 0

    props = validate(load_blend(REPO / "blend_files" / "props_floor.blend"))
    assert 50 <= len(props.objects) - 1 <= 200
    assert sorted(light.type for light in props.lights) == ["AREA", "SUN"]
    assert props.world.color == (0, 0, 0) or props.world.strength == 0


@pytest.mark.parametrize("name", BENCH_SCENES)
def test_bench_scene_materials_are_lambertian(name):
    import bpy

    load_blend(REPO / "blend_files" / f"{name}.blend")
    for mat in bpy.data.materials:
        b = mat.node_tree.nodes["Principled BSDF"]
        assert b.inputs["Roughness"].default_value == 1.0
        assert b.inputs["Specular IOR Level"].default_value == 0.0
        assert b.inputs["Metallic"].default_value == 0.0
