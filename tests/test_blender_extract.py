"""baker.blender.extract: a .blend built here, read back as a Scene; bad inputs."""

import gzip
import math
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("bpy")

from baker.blender.extract import check_blend_file, import_bpy, load_blend  # noqa: E402
from baker.errors import BlenderError, InputError  # noqa: E402
from baker.io import read_exr  # noqa: E402
from baker.scene import validate  # noqa: E402

from test_blender_scenes import build_env_scene, build_extract_scene  # noqa: E402

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    path = build_extract_scene(tmp_path_factory.mktemp("extract") / "scene.blend")
    return path, load_blend(path)


def _obj(scene, name):
    i = [o.name for o in scene.objects].index(name)
    return i, scene.objects[i]


def _mat(scene, name):
    return next(m for m in scene.materials if m.name == name)


def test_objects_counts_and_validity(built):
    path, s = built
    validate(s)
    assert s.source == str(path)
    assert [o.name for o in s.objects] == ["Cube", "Lamp", "Mirrored", "Plane", "Text"]  # no Hidden
    counts = {o.name: o.tri_count for o in s.objects}
    assert counts["Plane"] == counts["Lamp"] == counts["Mirrored"] == 2
    assert counts["Cube"] == 44  # the render-only bevel is applied (26 faces -> 44 triangles)
    assert counts["Text"] > 20  # a text object is converted to triangles
    T = s.num_triangles
    assert s.positions.dtype == np.float32 and s.triangles.dtype == np.int32
    assert s.corner_normals.shape == (T, 3, 3) and s.corner_uvs.shape == (T, 3, 2)
    assert s.lightmap_uvs is None and s.lightmap_atlas is None


def test_world_space_positions_and_normals(built):
    _, s = built
    i, _ = _obj(s, "Cube")
    p = s.positions[s.triangles[s.object_triangles(i)]].reshape(-1, 3)
    np.testing.assert_allclose(p.min(0), [2, -0.5, -0.5], atol=1e-6)  # scale (2,1,1) at x=3
    np.testing.assert_allclose(p.max(0), [4, 0.5, 0.5], atol=1e-6)
    n = np.linalg.norm(s.corner_normals, axis=2)
    np.testing.assert_allclose(n, 1.0, atol=1e-5)
    i, _ = _obj(s, "Lamp")
    np.testing.assert_allclose(s.positions[s.triangles[s.object_triangles(i)]][..., 2], 4.0)
    # Mirrored (scale -1 in x): the winding is flipped back so that it agrees with the normals.
    for name in ("Plane", "Mirrored"):
        i, _ = _obj(s, name)
        tp = s.triangle_positions()[s.object_triangles(i)].astype(np.float64)
        ng = np.cross(tp[:, 1] - tp[:, 0], tp[:, 2] - tp[:, 0])
        assert (np.einsum("ij,ij->i", ng, s.corner_normals[s.object_triangles(i), 0]) > 0).all()
        np.testing.assert_allclose(s.corner_normals[s.object_triangles(i)], np.broadcast_to([0, 0, 1], (2, 3, 3)),
                                   atol=1e-6)


def test_materials_emission_and_default(built):
    _, s = built
    glow = _mat(s, "glow")
    np.testing.assert_allclose(glow.base_color, (0.2, 0.3, 0.4), rtol=1e-6)
    np.testing.assert_allclose(glow.emission, (4.0, 2.0, 1.0), rtol=1e-6)
    emit = _mat(s, "emit")
    assert emit.base_color == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(emit.emission, (5.0, 4.0, 3.0), rtol=1e-6)
    grey = _mat(s, "baker_default_grey")  # Text and Mirrored have no material
    assert grey.base_color == (0.8, 0.8, 0.8) and not grey.is_emissive
    for name, mat in (("Text", "baker_default_grey"), ("Mirrored", "baker_default_grey"),
                      ("Cube", "glow"), ("Lamp", "emit"), ("Plane", "textured")):
        i, _ = _obj(s, name)
        assert {s.materials[k].name for k in s.tri_material[s.object_triangles(i)]} == {mat}
    assert len({m.name for m in s.materials}) == len(s.materials)


def test_image_texture_orientation_colorspace_and_uv_map(built):
    _, s = built
    tex = _mat(s, "textured")
    assert tex.base_color == (1.0, 1.0, 1.0) and tex.base_color_texture == 0
    img = s.textures[0]
    assert img.shape == (2, 4, 3) and img.dtype == np.float32
    g = ((128 / 255 + 0.055) / 1.055) ** 2.4  # sRGB 128 -> linear
    np.testing.assert_allclose(img[0, :, 1], g, rtol=1e-5)  # row 0 is the top row
    np.testing.assert_allclose(img[0, 0], (0, g, 1), rtol=1e-5)  # top-left blue
    np.testing.assert_allclose(img[1], np.broadcast_to((1, 0, 0), (4, 3)))  # bottom row red
    # The texture reads the "Other" UV map (= 0.5 x UVMap), not the active one.
    i, _ = _obj(s, "Plane")
    uv = s.corner_uvs[s.object_triangles(i)]
    assert uv.max() == pytest.approx(0.5) and uv.min() == pytest.approx(0.0)


def test_lights(built):
    _, s = built
    L = {light.name: light for light in s.lights}
    assert set(L) == {"L_point", "L_spot", "L_sun", "L_square", "L_rect", "L_disk", "L_ellipse"}
    p = L["L_point"]
    assert p.type == "POINT" and p.power == pytest.approx(100.0) and not p.soft_falloff
    assert p.radius == pytest.approx(0.2)
    np.testing.assert_allclose(p.color, (1, 0.5, 0.25))
    np.testing.assert_allclose(p.position, (0, 0, 3), atol=1e-6)
    np.testing.assert_allclose(np.array(p.matrix)[:3, :3], np.eye(3), atol=1e-6)  # scale removed
    sp = L["L_spot"]
    assert sp.spot_size == pytest.approx(0.8) and sp.spot_blend == pytest.approx(0.3)
    assert sp.radius == pytest.approx(0.05) and sp.soft_falloff
    np.testing.assert_allclose(sp.direction, (0, 1, 0), atol=1e-6)  # rot x 90: -Z -> +Y
    sun = L["L_sun"]
    assert sun.power == pytest.approx(3.0) and sun.angle == pytest.approx(0.1)
    np.testing.assert_allclose(sun.direction, (0, math.sin(0.3), -math.cos(0.3)), atol=1e-6)
    sq = L["L_square"]
    assert (sq.shape, sq.size, sq.size_y) == ("SQUARE", pytest.approx(1.0), pytest.approx(1.0))
    r = L["L_rect"]
    assert (r.shape, r.size, r.size_y) == ("RECTANGLE", pytest.approx(2.0), pytest.approx(6.0))
    assert r.spread == pytest.approx(1.0) and r.power == pytest.approx(300.0)
    d = L["L_disk"]  # a disk scaled (1, 2) is an ellipse
    assert (d.shape, d.size, d.size_y) == ("ELLIPSE", pytest.approx(0.5), pytest.approx(1.0))
    e = L["L_ellipse"]
    assert (e.shape, e.size, e.size_y) == ("ELLIPSE", pytest.approx(0.5), pytest.approx(0.25))
    for light in s.lights:
        m = np.array(light.matrix)
        np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-6)


def test_world_colour_and_cameras(built):
    _, s = built
    assert s.world.texture == -1 and s.world.strength == pytest.approx(2.0)
    np.testing.assert_allclose(s.world.color, (0.1, 0.2, 0.3), rtol=1e-6)
    cams = {c.name: c for c in s.cameras}
    a, v = cams["Cam_auto"], cams["Cam_vertical"]
    assert a.resolution == v.resolution == (320, 240)  # 640 x 480 at 50 %
    assert a.fov == pytest.approx(2 * math.atan(18 / 50))
    assert v.fov == pytest.approx(2 * math.atan(12 * (640 / 480) / 50))
    np.testing.assert_allclose(np.array(a.matrix)[:3, 3], (0, -10, 2), atol=1e-6)
    np.testing.assert_allclose(-np.array(a.matrix)[:3, 2], (0, 1, 0), atol=1e-6)  # looks +Y


def test_environment_texture_world(tmp_path):
    hdri = build_env_scene(tmp_path / "env.blend")
    s = load_blend(tmp_path / "env.blend")
    w = s.world
    assert w.texture == 0 and w.strength == pytest.approx(1.5)
    np.testing.assert_allclose(w.rotation, (0, 0, 0.5))
    env = s.textures[0]
    assert env.shape == (512, 1024, 3) and env.dtype == np.float32
    np.testing.assert_array_equal(env, read_exr(hdri))  # linear, row 0 = top, like the file


# ----------------------------------------------------------------------------- bad input

def _code(path):
    with pytest.raises(InputError) as e:
        load_blend(path)
    return e.value


def test_missing_file(tmp_path):
    e = _code(tmp_path / "nope.blend")
    assert e.code == "E-NO-FILE" and "nope.blend" in e.subject


def test_text_file_and_garbage(tmp_path):
    (tmp_path / "a.blend").write_text("hello, not a blend\n")
    assert _code(tmp_path / "a.blend").code == "E-NOT-BLEND"
    (tmp_path / "g.blend").write_bytes(gzip.compress(b"not a blend either" * 10))
    assert _code(tmp_path / "g.blend").code == "E-NOT-BLEND"
    (tmp_path / "g2.blend").write_bytes(b"\x1f\x8b" + b"\x00garbage" * 20)
    assert _code(tmp_path / "g2.blend").code == "E-NOT-BLEND"
    (tmp_path / "z.blend").write_bytes(b"\x28\xb5\x2f\xfd" + b"garbage" * 20)
    assert _code(tmp_path / "z.blend").code == "E-NOT-BLEND"
    assert _code(tmp_path).code == "E-NOT-BLEND"  # a folder


def test_truncated_blend(tmp_path, built):
    data = built[0].read_bytes()
    (tmp_path / "t.blend").write_bytes(data[: len(data) // 2])
    e = _code(tmp_path / "t.blend")
    assert e.code == "E-NOT-BLEND" and "truncated" in e.message
    # A compressed (zstd) file cut short: Blender itself refuses it.
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "c.blend"), compress=True)
    data = (tmp_path / "c.blend").read_bytes()
    assert data[:4] == b"\x28\xb5\x2f\xfd"
    assert check_blend_file(tmp_path / "c.blend") == tmp_path / "c.blend"
    assert load_blend(tmp_path / "c.blend").num_triangles == 12
    (tmp_path / "ct.blend").write_bytes(data[: len(data) // 2])
    e = _code(tmp_path / "ct.blend")
    assert e.code == "E-NOT-BLEND" and "Blender cannot read" in e.message


def test_unreadable_image(tmp_path):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add()
    mat = bpy.data.materials.new("m")
    mat.use_nodes = True
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    from PIL import Image

    Image.new("RGB", (2, 2)).save(tmp_path / "missing.png")
    tex.image = bpy.data.images.load(str(tmp_path / "missing.png"), check_existing=False)
    mat.node_tree.links.new(tex.outputs["Color"],
                            mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    bpy.context.object.data.materials.append(mat)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "img.blend"))
    (tmp_path / "missing.png").unlink()  # the .blend now refers to a file that is gone
    e = _code(tmp_path / "img.blend")
    assert e.code == "E-BAD-IMAGE" and e.subject == 'image "missing.png"'


def test_no_bpy(monkeypatch):
    monkeypatch.setitem(sys.modules, "bpy", None)
    with pytest.raises(BlenderError) as e:
        import_bpy()
    assert e.value.code == "E-NO-BPY" and "baker[blender]" in e.value.fix


def test_import_does_not_load_bpy():
    code = ("import sys, baker, baker.blender.extract, baker.blender.writeback, "
            "baker.blender.cycles; assert 'bpy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_light_exposure_normalize_temperature(tmp_path):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add()
    specs = {
        "exp": ("POINT", dict(energy=10.0, exposure=1.5, shadow_soft_size=0.1)),
        "area_raw": ("AREA", dict(energy=10.0, shape="RECTANGLE", size=0.5, size_y=2.0,
                                  normalize=False)),
        "sun_raw": ("SUN", dict(energy=2.0, angle=0.5, normalize=False)),
        "warm": ("SPOT", dict(energy=5.0, use_temperature=True, temperature=3000.0,
                              color=(1.0, 0.5, 1.0))),
        "bad": ("POINT", dict(energy=5.0, shadow_soft_size=0.3, normalize=False)),
    }
    for name, (kind, props) in specs.items():
        data = bpy.data.lights.new(name, kind)
        for k, v in props.items():
            setattr(data, k, v)
        bpy.context.scene.collection.objects.link(bpy.data.objects.new(name, data))
    temp = tuple(bpy.data.lights["warm"].temperature_color)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "l.blend"))
    with pytest.raises(InputError) as e:  # point light, Normalize off, radius > 0
        load_blend(tmp_path / "l.blend")
    assert e.value.code == "E-BAD-LIGHT" and e.value.subject == 'light "bad"'
    bpy.data.objects.remove(bpy.data.objects["bad"])
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "l.blend"))
    L = {light.name: light for light in load_blend(tmp_path / "l.blend").lights}
    assert L["exp"].power == pytest.approx(10.0 * 2 ** 1.5)
    assert L["area_raw"].power == pytest.approx(10.0 * 0.5 * 2.0)  # energy per m^2
    assert L["sun_raw"].power == pytest.approx(2.0 * math.pi * math.sin(0.25) ** 2)
    np.testing.assert_allclose(L["warm"].color, np.array(temp) * (1.0, 0.5, 1.0), rtol=1e-6)
    assert temp[0] > temp[2]  # 3000 K is reddish
