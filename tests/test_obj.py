"""OBJ/MTL reading and the .npz scene bundle."""

import numpy as np
import pytest

from baker.errors import InputError
from baker.obj import load_obj
from baker.scene import Light, World, Camera, load, save, triangle_areas, validate

from conftest import CORNELL_OBJ, XATLAS_MODELS


def test_cornell_box_objects_and_materials():
    s = load_obj(CORNELL_OBJ)
    names = [o.name for o in s.objects]
    assert names == ["floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox", "light"]
    assert s.num_triangles == 36
    light = s.materials[s.tri_material[s.objects[-1].tri_start]]
    assert light.emission == (17.0, 12.0, 4.0)
    left = s.materials[s.tri_material[s.objects[4].tri_start]]
    assert left.base_color == (0.63, 0.065, 0.05)
    # the light quad faces down, the floor up (OBJ is +Y up)
    assert s.corner_normals[s.objects[-1].tri_start, 0, 1] < -0.99
    assert s.corner_normals[0, 0, 1] > 0.99
    area = triangle_areas(s.triangle_positions()).sum()
    assert 25 < area < 28


def write(tmp_path, text, name="m.obj"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_polygons_negative_indices_uvs_normals(tmp_path):
    p = write(tmp_path, """
mtllib m.mtl
o A
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
usemtl red
f -4/-4/1 -3/-3/1 -2/-2/1 -1/-1/1
o B
v 0 0 1
v 1 0 1
v 0 1 1
f 5 6 7
""")
    (tmp_path / "m.mtl").write_text("newmtl red\nKd 1 0 0\nKe 0 0 0\n")
    s = load_obj(p)
    assert [o.name for o in s.objects] == ["A", "B"]
    assert s.objects[0].tri_count == 2 and s.objects[1].tri_count == 1
    assert np.allclose(s.corner_uvs[1], [[0, 0], [1, 1], [0, 1]])
    assert s.materials[s.tri_material[0]].base_color == (1.0, 0.0, 0.0)
    assert s.materials[s.tri_material[2]].base_color == (1.0, 0.0, 0.0)  # usemtl carries over


@pytest.mark.parametrize("text,code", [
    ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "E-BAD-INDEX"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "E-BAD-INDEX"),
    ("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "E-NAN-VERTEX"),
    ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "E-DEGENERATE-MESH"),
    ("v 0 0 0\n", "E-EMPTY-SCENE"),
    ("v 0 zero 0\n", "E-BAD-OBJ"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "E-EMPTY-SCENE"),  # a loose edge only: nothing to bake
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 7\n", "E-BAD-INDEX"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nl 1 x\n", "E-BAD-OBJ"),
])
def test_bad_obj(tmp_path, text, code):
    with pytest.raises(InputError) as e:
        load_obj(write(tmp_path, text))
    assert e.value.code == code
    assert "\n" not in e.value.one_line()


def test_binary_and_missing(tmp_path):
    b = tmp_path / "x.obj"
    b.write_bytes(b"\xff\xfe\x00garbage\x81")
    with pytest.raises(InputError) as e:
        load_obj(b)
    assert e.value.code == "E-BAD-OBJ"
    with pytest.raises(InputError) as e:
        load_obj(tmp_path / "missing.obj")
    assert e.value.code == "E-NO-FILE"


def test_xatlas_fixtures_read():
    for name in ("cube", "degenerate_edge", "double_sided", "duplicate_edge", "zero_length_edge", "gazebo"):
        s = load_obj(XATLAS_MODELS / f"{name}.obj")
        assert s.num_triangles > 0
    with pytest.raises(InputError) as e:
        load_obj(XATLAS_MODELS / "zero_area_face.obj")
    assert e.value.code == "E-DEGENERATE-MESH"


def test_bundle_round_trip(tmp_path):
    s = load_obj(CORNELL_OBJ)
    from dataclasses import replace
    m = tuple(map(tuple, np.eye(4)))
    s = replace(s, lights=(Light("L", "AREA", (1, 0.5, 0.2), 12.0, m, shape="DISK", size=0.3),),
                world=World((0.1, 0.2, 0.3), 2.0, texture=0, rotation=(0, 0, 1.0)),
                cameras=(Camera("cam", m, 0.7, (320, 200)),),
                textures=(np.random.default_rng(0).random((4, 8, 3)).astype(np.float32),))
    s = s.with_lightmap_uvs(np.random.default_rng(1).random((s.num_triangles, 3, 2)), np.zeros(8))
    save(s, tmp_path / "s.npz")
    t = load(tmp_path / "s.npz")
    for k in ("positions", "triangles", "corner_normals", "corner_uvs", "tri_object", "tri_material",
              "lightmap_uvs", "lightmap_atlas"):
        assert np.array_equal(getattr(s, k), getattr(t, k)), k
    assert t.objects == s.objects and t.materials == s.materials
    assert t.lights == s.lights and t.world == s.world and t.cameras == s.cameras
    assert np.array_equal(t.textures[0], s.textures[0])
    validate(t)


def test_bad_bundle(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(InputError) as e:
        load(p)
    assert e.value.code == "E-BAD-BUNDLE"


def test_loose_edges_and_points_are_skipped_and_counted(tmp_path):
    """Two-vertex faces, ``l`` polylines, ``p`` points and one-vertex faces (Blender's importer
    keeps them as loose edges and vertices) are skipped, counted in the report and, the edges,
    in the object's ``skipped_edges``; the faces around them load as before."""
    p = write(tmp_path, """
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
o A
f 1 2 3
f 1 2
f -1 -2
l 1 2 3 4
p 1 2
f 4
o B
f 1 3 4
l 2 4
""")
    rep = {}
    s = load_obj(p, report=rep)
    assert s.num_triangles == 2 and [o.name for o in s.objects] == ["A", "B"]
    assert rep == {"two_vertex_faces": 2, "lines": 4, "points": 3}
    assert [o.skipped_edges for o in s.objects] == [5, 1]
    plain = load_obj(write(tmp_path, "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\n", "plain.obj"), report=rep)
    assert rep == {"two_vertex_faces": 0, "lines": 0, "points": 0} and plain.objects[0].skipped_edges == 0
