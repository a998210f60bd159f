"""baker.blender.writeback: LightmapUV written per corner, everything else kept."""

import hashlib

import numpy as np
import pytest

pytest.importorskip("bpy")

from baker.blender.extract import load_blend  # noqa: E402
from baker.blender.writeback import write_lightmapped_blend  # noqa: E402
from baker.errors import OutputError  # noqa: E402

from test_blender_scenes import build_extract_scene  # noqa: E402

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def roundtrip(tmp_path_factory):
    d = tmp_path_factory.mktemp("writeback")
    src = build_extract_scene(d / "src.blend")
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    s = load_blend(src)
    rng = np.random.default_rng(1)
    uvs = rng.random((s.num_triangles, 3, 2), dtype=np.float32)  # every corner its own UV
    atlas = {o.name: k % 2 for k, o in enumerate(s.objects)}
    images = [rng.random((8, 16, 3), dtype=np.float32), rng.random((4, 4, 3), dtype=np.float32)]
    out = write_lightmapped_blend(src, d / "out" / "lightmapped.blend", s, uvs, atlas, images)
    assert hashlib.sha256(src.read_bytes()).hexdigest() == digest  # input untouched
    assert not [p for p in out.parent.iterdir() if p.name != out.name]  # no temp files left
    return src, out, s, uvs, atlas, images


def test_lightmap_uvs_round_trip(roundtrip):
    _, out, s, uvs, atlas, _ = roundtrip
    r = load_blend(out)
    np.testing.assert_array_equal(r.lightmap_uvs, uvs)
    assert r.lightmap_atlas.tolist() == [atlas[o.name] for o in s.objects]


def test_everything_else_unchanged(roundtrip):
    _, out, s, _, _, _ = roundtrip
    r = load_blend(out)
    assert [(o.name, o.tri_count, o.vert_count) for o in r.objects] == \
        [(o.name, o.tri_count, o.vert_count) for o in s.objects]
    np.testing.assert_array_equal(r.positions, s.positions)
    np.testing.assert_array_equal(r.triangles, s.triangles)
    np.testing.assert_array_equal(r.tri_object, s.tri_object)
    np.testing.assert_array_equal(r.tri_material, s.tri_material)
    np.testing.assert_allclose(r.corner_normals, s.corner_normals, atol=2e-4)  # custom normals
    np.testing.assert_allclose(r.corner_uvs, s.corner_uvs, atol=1e-6)
    assert r.materials == s.materials
    assert r.lights == s.lights and r.world == s.world and r.cameras == s.cameras
    assert len(r.textures) == len(s.textures)
    for a, b in zip(r.textures, s.textures):
        np.testing.assert_array_equal(a, b)


def test_meshes_triangulated_and_images_packed(roundtrip):
    import bpy

    _, out, _, _, _, images = roundtrip
    load_blend(out)
    for name in ("Cube", "Plane", "Text"):  # the text object became a mesh object
        ob = bpy.data.objects[name]
        assert ob.type == "MESH" and not ob.modifiers
        assert all(p.loop_total == 3 for p in ob.data.polygons)
        assert "LightmapUV" in ob.data.uv_layers and ob.data.has_custom_normals
    plane = bpy.data.objects["Plane"].data
    assert {u.name for u in plane.uv_layers} == {"UVMap", "Other", "LightmapUV"}
    assert plane.uv_layers.active.name == "UVMap"
    assert next(u for u in plane.uv_layers if u.active_render).name == "UVMap"
    for k, img in enumerate(images):
        im = bpy.data.images[f"baker_lightmap_{k:02d}"]
        assert im.packed_file is not None and tuple(im.size) == (img.shape[1], img.shape[0])
        px = np.empty(img.shape[0] * img.shape[1] * 4, np.float32)
        im.pixels.foreach_get(px)
        px = px.reshape(img.shape[0], img.shape[1], 4)[::-1, :, :3]
        np.testing.assert_allclose(px, img, rtol=1e-3, atol=1e-3)  # EXR half precision


def test_refuses_to_overwrite_input(roundtrip):
    src, _, s, uvs, atlas, _ = roundtrip
    with pytest.raises(OutputError) as e:
        write_lightmapped_blend(src, src, s, uvs, atlas)
    assert e.value.code == "E-OUT-IS-INPUT"
