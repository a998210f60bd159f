"""Big meshes: a 125k-triangle building packs, pieces unwrap in parallel, instances share an
unwrap, the default density follows the surface, and a dropped face never passes."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO, load_script

from baker import charts
from baker.charts import _uv_area, build_atlas
from baker.errors import ChartError
from baker.obj import load_obj
from baker.scene import Material, from_objects, triangle_areas

big = load_script("make_big_scene")


@pytest.fixture(scope="module")
def building():
    return big.building_scene(125_000, 80, seed=0)


def _texel_areas(atlas) -> np.ndarray:
    wh = np.array([atlas.sizes[a] for a in atlas.tri_atlas], np.float64)
    return np.abs(_uv_area(atlas.uvs.astype(np.float64) * wh[:, None, :]))


def _check(scene, atlas):
    T = scene.num_triangles
    assert atlas.uvs.shape == (T, 3, 2) and np.isfinite(atlas.uvs).all()
    assert atlas.uvs.min() >= 0 and atlas.uvs.max() <= 1
    baked = np.array([scene.objects[o].bake for o in scene.tri_object])
    assert (atlas.tri_atlas[baked] >= 0).all() and (atlas.tri_atlas < atlas.count).all()


def test_building_packs_at_default_density_and_at_4(building, tmp_path, monkeypatch):
    """The reported failure: a 125k-triangle, 80-material, 120 m single object with 0.4 mm
    faces, 1 um slivers and zero-area faces stopped at packing with E-XATLAS-INVARIANT (the
    charts on a grid in metres: at ~33 km from the origin float32 rounds millimetre faces to
    zero area, and xatlas drops faces of UV area <= FLT_EPSILON). Now it packs at the default
    density and at 4 texels/m; every face xatlas had in hand keeps its area, and only faces
    the unwrap itself collapsed (well under one texel in all) get point UVs, said in a note.
    Mutations: the old layout (``_legacy_ok`` forced True: its faces that xatlas would drop are
    now left out before, and xatlas rounds thousands of small charts far from the origin to
    points) and one packer mesh per object (GROUP_SPAN unbounded, tiny charts packed too)
    both fail the collapsed-chart check."""
    sc = building
    assert sc.num_triangles > 120_000 and len(np.unique(sc.tri_material[sc.tri_object == 0])) == 80
    assert np.ptp(sc.positions[sc.triangles[sc.tri_object == 0]].reshape(-1, 3), axis=0).max() >= 119
    wa = triangle_areas(sc.triangle_positions())
    for tpu in (None, 4.0):
        a = build_atlas(sc, texels_per_unit=tpu, cache_dir=tmp_path, workers=2)
        _check(sc, a)
        ta = _texel_areas(a)
        on = sc.tri_object == 0
        lost = on & (ta <= 0)
        # faces with no UV area: the zero-area ones, the unwrap's collapsed slivers and the
        # charts under half a texel that share a neighbour's texel (bolts, caps): < 1 %
        assert wa[lost].sum() < 0.01 * wa[on].sum()
        # xatlas stretches sub-texel charts to whole texels, never shrinks one
        assert ta[on].sum() >= 0.99 * wa[on & ~lost].sum() * a.texels_per_unit ** 2
        assert any("texels in all" in n for n in a.notes) and any("nearest" in n for n in a.notes)
    assert a.count >= 2  # 4 texels/m over ~85 000 m^2: more than one 2048^2 atlas
    monkeypatch.setattr(charts, "_legacy_ok", lambda *args: True)
    with pytest.raises(ChartError) as e:
        build_atlas(sc, cache_dir=tmp_path, workers=2)
    assert e.value.code == "E-XATLAS-INVARIANT" and "collapsed" in e.value.message
    # one packer mesh per object, as far as 1000x a small chart's size from the origin:
    # xatlas' hull rounds those charts to points (they passed silently before)
    monkeypatch.undo()
    monkeypatch.setattr(charts, "GROUP_SPAN", 1e12)
    monkeypatch.setattr(charts, "TINY_CHART", 0.0)  # the bolts' charts packed too
    with pytest.raises(ChartError) as e:
        build_atlas(sc, cache_dir=tmp_path, workers=2)
    assert e.value.code == "E-XATLAS-INVARIANT" and "collapsed" in e.value.message


def test_building_obj_with_two_vertex_faces(tmp_path):
    """The model's OBJ, with 201 two-vertex faces, loads (they are counted) and packs."""
    sc = big.building_scene(30_000, 20, seed=1)
    path = tmp_path / "b.obj"
    big.write_obj(sc, path, lines=201, seed=1)
    rep = {}
    s = load_obj(path, report=rep)
    assert rep["two_vertex_faces"] == 201 and sum(o.skipped_edges for o in s.objects) == 201
    assert s.num_triangles == sc.num_triangles
    _check(s, build_atlas(s, cache_dir=None, workers=2))


def _corrupt(field: str):
    real = charts._pack_target

    def target(uv_meshes, *args):
        p = real(uv_meshes, *args)
        k = int(np.argmax([len(m[1]) for m in uv_meshes]))
        at, ch = (x.copy() for x in p.assignments[k])
        xref, idx, uv = p.meshes[k]
        v = int(idx[len(idx) // 2, 1])
        if field == "atlas":
            at[v] = charts._NO_CHART
        else:
            ch[v] = ch[v] + 1
        p.assignments[k] = (at, ch)
        return p
    return target


@pytest.mark.parametrize("field,what", [("atlas", "dropped"), ("chart", "two charts")])
def test_a_dropped_face_never_passes(monkeypatch, field, what):
    """A face xatlas left out of the packing (a corner with no atlas), or one whose corners
    come back in two charts, is an E-XATLAS-INVARIANT error, checked face by face (the check
    was per vertex: a face whose corners all lay in other faces' charts passed)."""
    sc = big.building_scene(3_000, 4, seed=2)
    monkeypatch.setattr(charts, "_pack_target", _corrupt(field))
    with pytest.raises(ChartError) as e:
        build_atlas(sc, cache_dir=None, workers=0)
    assert e.value.code == "E-XATLAS-INVARIANT" and what in e.value.message
    assert e.value.subject == 'object "Building"'


def test_tiny_charts_take_the_texel_under_them():
    """A chart under TINY_CHART texels across is not packed: its faces get the UV of the
    packed surface nearest to them (a 1 cm box on a 20 m floor at 4 texels/m lands in the
    floor's texel under it); with the rule off (TINY_CHART = 0) it is packed as a chart."""
    floor = np.array([[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0.0]])
    bp, bt = big.boxes([[13.3, 6.7, 0.005]], [[0.01, 0.01, 0.01]])
    sc = from_objects([{"name": "floor", "positions": floor, "triangles": [[0, 1, 2], [0, 2, 3]],
                        "material": [0, 0]},
                       {"name": "bolt", "positions": bp, "triangles": bt, "material": np.zeros(12, np.int32)}],
                      [Material("m")])
    a = build_atlas(sc, texels_per_unit=4, cache_dir=None, workers=0)
    _check(sc, a)
    W, H = a.sizes[0]
    fl = a.uvs[:2].astype(np.float64)
    # the floor's UV is affine in x, y: solve it, then evaluate at the bolt
    X = np.c_[floor[[0, 1, 2, 0, 2, 3]][:, :2], np.ones(6)]
    A, *_ = np.linalg.lstsq(X, fl.reshape(-1, 2), rcond=None)
    want = np.array([13.3, 6.7, 1.0]) @ A
    got = a.uvs[2:].reshape(-1, 2)
    assert np.allclose(got, got[0]) and np.all(np.abs(got[0] - want) * [W, H] < 1.0)
    assert a.tri_atlas[2] == a.tri_atlas[0] and any("nearest packed surface" in n for n in a.notes)
    try:
        charts.TINY_CHART, keep = 0.0, charts.TINY_CHART
        b = build_atlas(sc, texels_per_unit=4, cache_dir=None, workers=0)
    finally:
        charts.TINY_CHART = keep
    assert (_texel_areas(b)[2:] > 0).any() and not any("nearest" in n for n in b.notes)


def _terrain(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 40, n + 1), np.linspace(0, 40, n + 1))
    z = np.sin(x * 0.4) * np.cos(y * 0.3) * 2 + rng.normal(0, 0.01, x.shape)
    p = np.c_[x.ravel(), y.ravel(), z.ravel()]
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None]).ravel()
    return p, np.concatenate([np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]])


def test_split_pieces_partition():
    """Pieces cover every triangle once, stay under the limit, keep small connected parts whole
    and depend on the mesh alone."""
    p, t = _terrain(60)  # one connected 7200-triangle surface
    bp, bt = big.boxes(np.random.default_rng(0).uniform(0, 40, (300, 3)), np.full((300, 3), 0.5))
    P = np.concatenate([p, bp])
    T = np.concatenate([t, bt + len(p)])
    pieces = charts.split_pieces(P, T, 2000)
    allt = np.concatenate(pieces)
    assert np.array_equal(np.sort(allt), np.arange(len(T)))
    assert max(len(x) for x in pieces) <= 2000 and len(pieces) >= 5
    box_of = (np.arange(len(T)) - len(t)) // 12
    for x in pieces:  # a box (12 triangles, connected) is never cut
        b = box_of[x[x >= len(t)]]
        assert all(np.sum(b == k) == 12 for k in np.unique(b))
    again = charts.split_pieces(P.copy(), T.copy(), 2000)
    assert all(np.array_equal(a, b) for a, b in zip(pieces, again))
    assert len(charts.split_pieces(P, T, 10 ** 6)) == 1


def test_pieces_unwrap_in_parallel_deterministically(monkeypatch, tmp_path):
    """An object above PIECE_TRIANGLES unwraps as pieces (cached one file each) and packs
    into the same atlas whatever the number of workers, in-process included."""
    p, t = _terrain(50)
    sc = from_objects([{"name": "terrain", "positions": p, "triangles": t,
                        "material": np.zeros(len(t), np.int32)}], [Material("m")])
    monkeypatch.setattr(charts, "PIECE_TRIANGLES", 1500)
    n = len(charts.split_pieces(p, t, 1500))
    assert n >= 3
    a0 = build_atlas(sc, texels_per_unit=8, cache_dir=None, workers=0)
    a2 = build_atlas(sc, texels_per_unit=8, cache_dir=tmp_path, workers=2)
    a1 = build_atlas(sc, texels_per_unit=8, cache_dir=None, workers=1)
    assert len(list(tmp_path.rglob("*.npz"))) == n
    assert np.array_equal(a0.uvs, a2.uvs) and np.array_equal(a0.uvs, a1.uvs) and a0.sizes == a2.sizes
    _check(sc, a0)
    ta = _texel_areas(a0)
    assert (ta > 0).all()


def _rot(yaw, pitch):
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    return np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])


def _instance_scene():
    protos = big._prototypes(np.random.default_rng(0))
    cp, ct = protos["chair"]
    meshes = [{"name": "floor", "positions": np.array([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0.0]]),
               "triangles": np.array([[0, 1, 2], [0, 2, 3]]), "material": [0, 0]}]
    keys = [""]
    rng = np.random.default_rng(3)
    poses = [(1.0, 0.0, False), (1.25, 0.7, False), (0.8, 2.0, True), (1.1, 4.0, False)]
    for k, (s, yaw, mirror) in enumerate(poses):
        r = _rot(yaw, 0.3 * k)
        if mirror:
            r = r @ np.diag([-1.0, 1, 1])
        pos = cp @ r.T * s + rng.uniform(-4, 4, 3)
        tri = ct[:, [0, 2, 1]] if mirror else ct
        meshes.append({"name": f"chair.{k}", "positions": pos, "triangles": tri,
                       "material": np.zeros(len(ct), np.int32)})
        keys.append("chair")
    # the same key on a different shape: unwrapped on its own
    meshes.append({"name": "chair.odd", "positions": cp * [1, 2, 1] + [0, 0, 1], "triangles": ct,
                   "material": np.zeros(len(ct), np.int32)})
    keys.append("chair")
    sc = from_objects(meshes, [Material("m")])
    return big.with_mesh_keys(sc, keys), poses


def test_instances_share_one_unwrap():
    """Instances of one mesh (same mesh_key, same shape up to a rotation, a uniform scale,
    a mirror) are unwrapped once and placed whole: each instance's UVs are the shared block's
    UVs times its scale plus its offset (the Atlas' Instance record), at the same texel
    density; a member whose shape differs unwraps on its own."""
    sc, poses = _instance_scene()
    n0 = charts.UNWRAP_CALLS
    a = build_atlas(sc, texels_per_unit=40, cache_dir=None, workers=0)
    assert charts.UNWRAP_CALLS - n0 == 3  # floor, the chairs' source, the odd one
    _check(sc, a)
    rec = {r.object: r for r in a.instances}
    assert sorted(rec) == [1, 2, 3, 4] and all(r.source == 1 for r in rec.values())
    assert [r.mirrored for r in (rec[1], rec[2], rec[3], rec[4])] == [False, False, True, False]
    assert np.allclose([rec[i].world_scale for i in (1, 2, 3, 4)], [p[0] for p in poses], rtol=1e-5)
    src = sc.object_triangles(1)
    r1 = rec[1]
    block = (a.uvs[src] - r1.offset) / r1.scale  # the shared unwrap, in [0, 1]^2
    assert block.min() > -1e-4 and block.max() < 1 + 1e-4
    ta, wa = _texel_areas(a), triangle_areas(sc.triangle_positions())
    for i in (2, 3, 4):
        r = rec[i]
        b = block[:, [0, 2, 1]] if r.mirrored else block
        uv = b * r.scale + r.offset
        assert np.abs(a.uvs[sc.object_triangles(i)] - uv).max() < 2e-6
    dens = [np.sqrt(ta[sc.object_triangles(i)].sum() / wa[sc.object_triangles(i)].sum()) for i in (1, 2, 3, 4)]
    assert np.allclose(dens, 40.0, rtol=1e-3)  # not snapped: the squares' slack is left around
    # instances do not overlap each other or the floor (their squares are packed as charts)
    from baker import raster
    tx = raster.rasterize(sc, a, 0)
    obj = sc.tri_object[tx.triangle]
    seen = {}
    for o, x, y in zip(obj, tx.x, tx.y):
        seen.setdefault((int(x), int(y)), set()).add(int(o))
    assert max(len(v) for v in seen.values()) == 1


def test_default_density_rule(building):
    """256^2 texels for any scene up to DENSITY_AREA (so every bundled scene keeps its
    density), then a budget growing as sqrt(area): the 120 m building gets texels under half a
    metre, ~6.5 x the small scenes' texel count; a 2 m box ~50 texels/m."""
    box = from_objects([{"name": "box", "positions": big.boxes([[0, 0, 1]], [[2, 2, 2]])[0],
                         "triangles": big.boxes([[0, 0, 1]], [[2, 2, 2]])[1], "material": np.zeros(12, np.int32)}],
                       [Material("m")])
    assert np.isclose(charts.default_texels_per_unit(box), 256 / np.sqrt(24.0))
    sc = building
    on = np.array([o.bake for o in sc.objects])[sc.tri_object]
    A = triangle_areas(sc.triangle_positions()[on]).sum()
    assert A > 20 * charts.DENSITY_AREA
    tpu = charts.default_texels_per_unit(sc)
    assert np.isclose(A * tpu ** 2, 256 ** 2 * np.sqrt(A / charts.DENSITY_AREA))
    assert 1 / tpu < 0.5
    # continuous at DENSITY_AREA
    s = np.sqrt(charts.DENSITY_AREA / 24.0)
    edge = from_objects([{"name": "b", "positions": box.positions * s, "triangles": box.triangles,
                          "material": np.zeros(12, np.int32)}], [Material("m")])
    assert np.isclose(charts.default_texels_per_unit(edge), 256 / np.sqrt(charts.DENSITY_AREA))


def test_bundled_scenes_keep_their_density_and_layout():
    """Every bundled scene is under DENSITY_AREA, so its default density is 256 / sqrt(area)
    as before, and packs the way it did (the small-scene layout: `_legacy_ok`)."""
    from baker.pipeline import load_scene
    for name in ("cornell_box", "courtyard_hdri", "props_floor", "room_door_ajar"):
        sc = load_scene(REPO / "blend_files" / f"{name}.blend")
        on = np.array([o.bake for o in sc.objects])[sc.tri_object]
        A = triangle_areas(sc.triangle_positions()[on]).sum()
        assert A < charts.DENSITY_AREA, name
        assert charts.default_texels_per_unit(sc) == pytest.approx(256 / np.sqrt(A), rel=1e-12)
        objs = charts._baked_objects(sc)
        got = charts._unwrap_all(sc, objs, None, 0, 60.0, None, charts.default_texels_per_unit(sc))
        assert charts._legacy_ok({i: charts._grid(got[i]) for i in objs}, got,
                                 charts.default_texels_per_unit(sc)), name


def test_scene_generator_is_reproducible():
    a = big.building(50_000, 10, seed=5)
    b = big.building(50_000, 10, seed=5)
    c = big.building(50_000, 10, seed=6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])
    assert abs(len(a[1]) - 50_000) < 50 and set(np.unique(a[2])) == set(range(10))
    city = big.city(40_000, seed=1)
    keys = [o.mesh_key for o in city.objects if o.mesh_key]
    assert len(city.objects) >= 200 and len(set(keys)) >= 5 and len(keys) > 150
    assert 20_000 < city.num_triangles < 80_000
