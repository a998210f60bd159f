"""baker.blender.cycles: the Cycles Diffuse-bake reference on analytic cases."""

import math

import numpy as np
import pytest

pytest.importorskip("bpy")

from baker.blender.cycles import bake_diffuse  # noqa: E402
from baker.blender.extract import load_blend  # noqa: E402
from baker.blender.writeback import write_lightmapped_blend  # noqa: E402
from baker.errors import InputError, SettingsError  # noqa: E402

from test_blender_scenes import build_point_light_plane  # noqa: E402

pytestmark = pytest.mark.blender


def _lightmapped(tmp_path, name, **kw):
    src = build_point_light_plane(tmp_path / f"{name}.blend", **kw)
    s = load_blend(src)
    out = tmp_path / f"{name}_lm.blend"
    # The plane's own UVMap covers [0,1]^2 (u along +X, v along +Y): use it as the lightmap.
    write_lightmapped_blend(src, out, s, s.corner_uvs, {"Plane": 0})
    return src, out


def test_point_light_direct(tmp_path):
    _, out = _lightmapped(tmp_path, "point")
    (img,) = bake_diffuse(out, [(32, 32)], direct=True, indirect=False, samples=4, seed=0,
                          threads=2)
    assert img.shape == (32, 32, 3) and img.dtype == np.float32
    centre = img[15:17, 15:17].mean(axis=(0, 1))
    expected = 1000.0 / (4 * math.pi ** 2 * 1.0 ** 2)  # P / (4 pi^2 d^2) = 25.33
    np.testing.assert_allclose(centre, expected, rtol=0.02)
    # Indirect only: nothing else in the scene, so nothing comes back.
    (ind,) = bake_diffuse(out, [(8, 8)], direct=False, indirect=True, samples=1)
    assert np.abs(ind).max() < 1e-6


def test_orientation_row0_is_top(tmp_path):
    # Light over the +Y edge (v = 1): row 0 (the top of the image) must be the brightest.
    _, out = _lightmapped(tmp_path, "offset", light_location=(0.0, 0.05, 0.05))
    (img,) = bake_diffuse(out, [(16, 16)], direct=True, indirect=False, samples=1)
    rows = img[..., 0].mean(axis=1)
    assert rows[0] > 2 * rows[-1]
    assert np.all(np.diff(rows) < 0)


def test_bad_requests(tmp_path):
    src, out = _lightmapped(tmp_path, "bad")
    with pytest.raises(SettingsError):
        bake_diffuse(out, [(8, 8)], direct=False, indirect=False)
    with pytest.raises(InputError) as e:
        bake_diffuse(src, [(8, 8)])  # no LightmapUV in the source
    assert e.value.code == "E-NO-LIGHTMAP-UV"
    with pytest.raises(InputError) as e:
        bake_diffuse(out, [(8, 8)], atlas_of_object={"Plane": 1})
    assert e.value.code == "E-BAD-ATLAS"


def _square_texel(h=1.0, a=1.0, n=800):
    """Diffuse texel (E / pi) at the centre below a unit-radiance square of side a at height h."""
    x = (np.arange(n) + 0.5) / n * a - a / 2
    X, Y = np.meshgrid(x, x)
    return float((h * h / (X * X + Y * Y + h * h) ** 2).sum() * (a / n) ** 2 / math.pi)


def test_emitter_and_two_atlases(tmp_path):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=1.0)
    bpy.context.object.name = "Floor"
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(0, 0, 1), rotation=(math.pi, 0, 0))
    bpy.context.object.name = "Emitter"
    shared = bpy.data.materials.new("shared")  # both objects share one material
    shared.use_nodes = True
    b = shared.node_tree.nodes["Principled BSDF"]
    b.inputs["Roughness"].default_value = 1.0
    b.inputs["Specular IOR Level"].default_value = 0.0
    for name in ("Floor", "Emitter"):
        bpy.data.objects[name].data.materials.append(shared)
    glow = bpy.data.materials.new("glow")
    glow.use_nodes = True
    g = glow.node_tree.nodes["Principled BSDF"]
    g.inputs["Emission Color"].default_value = (1, 1, 1, 1)
    g.inputs["Emission Strength"].default_value = 1.0
    bpy.data.objects["Emitter"].data.materials[0] = glow
    bpy.data.objects["Floor"].data.materials[0] = shared
    src = tmp_path / "two.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    s = load_blend(src)
    out = tmp_path / "two_lm.blend"
    write_lightmapped_blend(src, out, s, s.corner_uvs, {"Floor": 0, "Emitter": 1})
    floor, emitter = bake_diffuse(out, [(16, 16), (8, 8)], samples=64, seed=3, indirect=False)
    assert floor.shape == (16, 16, 3) and emitter.shape == (8, 8, 3)
    centre = floor[7:9, 7:9].mean()
    assert centre == pytest.approx(_square_texel(), rel=0.03)  # 0.2395: direct from the emitter
    assert np.abs(emitter).max() < 1e-6  # faces away from every light: no direct light
    # The emitter is baked too: it gets the light bounced back by the floor, not its own.
    floor2, emitter2 = bake_diffuse(out, [(16, 16), (8, 8)], samples=16, seed=3)
    assert floor2.mean() > floor.mean()  # + light bounced back by the emitter's diffuse side
    assert 0 < emitter2.mean() < 0.5 * floor.mean()


def test_unnormalised_area_light_matches_extraction(tmp_path):
    # Cycles with Normalize off: the same texel as a normalised light of power x area, which
    # is what the extractor reports.
    import bpy

    values = []
    for normalize in (True, False):
        src = build_point_light_plane(tmp_path / f"a{normalize}.blend")
        L = bpy.data.lights["Point"]
        L.type = "AREA"
        L = bpy.data.lights["Point"]
        L.size, L.normalize = 0.5, normalize
        bpy.ops.wm.save_as_mainfile(filepath=str(src))
        s = load_blend(src)
        write_lightmapped_blend(src, tmp_path / "lm.blend", s, s.corner_uvs, {"Plane": 0})
        (img,) = bake_diffuse(tmp_path / "lm.blend", [(8, 8)], indirect=False, samples=16)
        values.append((img[3:5, 3:5].mean(), s.lights[0].power))
    (t1, p1), (t0, p0) = values
    assert p0 == pytest.approx(p1 * 0.25)
    assert t0 / t1 == pytest.approx(p0 / p1, rel=0.02)
