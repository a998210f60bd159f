"""Instances and modifiers in extraction: linked duplicates, collection instances,
geometry-nodes instances, negative scales, render-only modifiers, n-gons and loose edges,
hidden and excluded objects, curves (`make_blend_files.make_instances`)."""

import numpy as np
import pytest

pytest.importorskip("bpy")

from baker.blender.extract import instance_name, load_blend  # noqa: E402
from baker.scene import validate  # noqa: E402

from conftest import load_script  # noqa: E402

pytestmark = pytest.mark.blender
MB = load_script("make_blend_files")


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("instances")
    return load_blend(MB.INSTANCE_SCENES["instances"](d / "instances.blend"))


def _obj(s, name):
    i = [o.name for o in s.objects].index(name)
    return s.objects[i], s.positions[s.triangles[s.object_triangles(i)]], s.object_triangles(i)


def test_objects_names_and_counts(scene):
    s = validate(scene)
    names = [o.name for o in s.objects]
    assert names == sorted(names) and len(set(names)) == len(names)
    for gone in ("hidden", "hidden_prop", "excluded_thing", "cone"):  # cone: only as instances
        assert gone not in names
    assert {"crate", "crate_dup", "crate_mirror", "props_a/cone.0", "props_b/cone.0", "ground", "beveled",
            "ngon", "curve", "eye_hidden", "viewport_off", "custom_normals"} <= set(names)
    scatter = [n for n in names if n.startswith("ground/")]
    assert len(scatter) == 16  # one crate on each of the 4 x 4 grid vertices
    counts = {o.name: o.tri_count for o in s.objects}
    assert counts["crate"] == counts["crate_dup"] == counts["crate_mirror"] == 12
    assert all(counts[n] == 12 for n in scatter)
    assert counts["props_a/cone.0"] == counts["props_b/cone.0"] == 14  # 8 sides + an 8-gon cap
    assert counts["ground"] == 18
    assert counts["beveled"] > 12  # the render-only bevel is applied
    assert counts["ngon"] == 4  # a hexagon: 4 triangles
    assert counts["curve"] > 100  # the bevelled curve as a mesh


def test_mesh_keys(scene):
    key = {o.name: o.mesh_key for o in scene.objects}
    assert key["crate"] == key["crate_dup"] == key["crate_mirror"] != ""
    assert key["props_a/cone.0"] == key["props_b/cone.0"] != key["crate"]
    scatter = {k for n, k in key.items() if n.startswith("ground/")}
    assert len(scatter) == 1 and scatter.isdisjoint({key["ground"], key["crate"]})
    assert key["beveled"] != key["crate"] and len({key["beveled"], key["ngon"], key["curve"]}) == 3


def test_transforms(scene):
    _, crate, _ = _obj(scene, "crate")
    _, dup, _ = _obj(scene, "crate_dup")
    np.testing.assert_allclose(dup, crate + np.array([3.0, 0.0, 0.0]), atol=1e-6)
    _, a, _ = _obj(scene, "props_a/cone.0")
    _, b, _ = _obj(scene, "props_b/cone.0")
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 degrees about z
    np.testing.assert_allclose(b, (a - [0.0, 4.0, 0.0]) @ R.T + [0.0, 8.0, 0.0], atol=1e-5)
    # the scattered crates: scale 0.1, one on each grid vertex (the grid is 2 m at y = -4)
    centres = []
    for o in scene.objects:
        if o.name.startswith("ground/"):
            _, p, _ = _obj(scene, o.name)
            ext = np.ptp(p.reshape(-1, 3), axis=0)
            np.testing.assert_allclose(ext, 0.1, atol=1e-6)
            centres.append(p.reshape(-1, 3).min(0)[:2] + 0.05)
    want = {(round(x, 4), round(y, 4)) for x in np.linspace(-1, 1, 4) for y in np.linspace(-5, -3, 4)}
    assert {(round(float(x), 4), round(float(y), 4)) for x, y in centres} == want


def _geometric_normals(p):
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_negative_scale_keeps_winding(scene):
    """The mirrored crate's triangles stay counter-clockwise about their outward normals."""
    for name, x0 in (("crate", 0.0), ("crate_mirror", 6.0)):
        _, p, sl = _obj(scene, name)
        g = _geometric_normals(p.astype(np.float64))
        outward = p.mean(axis=1) - np.array([x0, 0.0, 0.5])
        assert (np.einsum("ij,ij->i", g, outward) > 0).all(), name
        shading = scene.corner_normals[sl].mean(axis=1)
        assert (np.einsum("ij,ij->i", g, shading) > 0.99).all(), name
    _, crate, _ = _obj(scene, "crate")
    _, mirror, _ = _obj(scene, "crate_mirror")
    np.testing.assert_allclose(np.sort(mirror.reshape(-1, 3)[:, 0]), np.sort(6.0 - crate.reshape(-1, 3)[:, 0]),
                               atol=1e-6)


def test_loose_edges_counted(scene):
    o, _, _ = _obj(scene, "ngon")
    assert o.skipped_edges == 2
    assert all(x.skipped_edges == 0 for x in scene.objects if x.name != "ngon")
    from baker.scene import scene_notes

    assert any("2 loose edges" in n and '"ngon" (2)' in n for n in scene_notes(scene))


def test_custom_normals(scene):
    _, _, sl = _obj(scene, "custom_normals")
    n = np.asarray(MB.CUSTOM_NORMAL) / np.linalg.norm(MB.CUSTOM_NORMAL)
    np.testing.assert_allclose(scene.corner_normals[sl].reshape(-1, 3), np.broadcast_to(n, (6, 3)), atol=1e-4)


def test_instance_name():
    assert instance_name("props_a", "cone", (0, 2147483647, 2147483647)) == "props_a/cone.0"
    assert instance_name("ground", "crate", (0, 12, 2147483647)) == "ground/crate.0-12"
    assert instance_name("x", "y", ()) == "x/y.0"


def test_lightmapped_copy_makes_instances_real(tmp_path, scene):
    """The lightmapped .blend has every instance as a real object of the same name, each with
    its own LightmapUV; extracted again it is the same scene (names, positions, UVs)."""
    from baker.blender.writeback import write_lightmapped_blend

    src = MB.INSTANCE_SCENES["instances"](tmp_path / "instances.blend")
    rng = np.random.default_rng(0)
    uvs = rng.random((scene.num_triangles, 3, 2), dtype=np.float32)
    out = write_lightmapped_blend(src, tmp_path / "lm.blend", scene, uvs, [0] * len(scene.objects))
    again = load_blend(out)
    assert [o.name for o in again.objects] == [o.name for o in scene.objects]
    np.testing.assert_allclose(again.positions, scene.positions, atol=1e-5)
    np.testing.assert_array_equal(again.lightmap_uvs, uvs)
    # the instancers instance nothing any more: the mesh keys are now the real objects' own
    assert all(not o.name.startswith(("props_a/", "props_b/")) or o.mesh_key.startswith("mesh:")
               for o in again.objects)
