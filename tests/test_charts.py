"""baker.charts: xatlas invariants, packing, density, padding, atlases, cache, workers, errors."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import xatlas

sys.path.insert(0, str(Path(__file__).parent))
import _meshes  # noqa: E402
from _meshes import CORNELL, XATLAS_MODELS, components, obj_scene, read_obj, scene_from_parts  # noqa: E402

from baker import charts  # noqa: E402
from baker.charts import _uv_area, build_atlas  # noqa: E402
from baker.scene import triangle_areas  # noqa: E402
from baker.errors import ChartError, InputError, SettingsError  # noqa: E402

FIXTURE_CHARTS = {"cube": 6, "degenerate_edge": 1, "double_sided": 2, "duplicate_edge": 2,
                  "zero_area_face": 0, "zero_length_edge": 1, "gazebo": 304}


def _check_atlas(scene, atlas):
    T = scene.num_triangles
    assert atlas.uvs.shape == (T, 3, 2) and atlas.uvs.dtype == np.float32
    assert np.isfinite(atlas.uvs).all() and atlas.uvs.min() >= 0 and atlas.uvs.max() <= 1
    baked = np.array([scene.objects[o].bake for o in scene.tri_object])
    assert (atlas.tri_atlas[baked] >= 0).all() and (atlas.tri_atlas[~baked] == -1).all()
    assert (atlas.tri_atlas < len(atlas.sizes)).all()
    assert (atlas.uvs[~baked] == 0).all()
    for w, h in atlas.sizes:
        assert 0 < w and 0 < h


@pytest.mark.parametrize("name", sorted(FIXTURE_CHARTS))
def test_unwrap_alone_chart_counts_and_invariants(name):
    (_, p, t), = read_obj(XATLAS_MODELS / f"{name}.obj")
    res = charts.unwrap_object(p, t, charts.chart_options_for(len(t), 1.0))  # asserts inside
    assert res["idx"].shape == (len(t), 3)
    assert np.array_equal(res["xref"][res["idx"]], t)
    live = res["chart"] >= 0
    assert len(np.unique(res["chart"][live])) == FIXTURE_CHARTS[name]
    # every chart: UV area (m^2) == world area
    idx = res["idx"]
    keep = (res["chart"][idx] >= 0).all(1)
    if keep.any():
        assert np.isclose(np.abs(_uv_area(res["uv"][idx[keep]])).sum(),
                          triangle_areas(p[t[keep]]).sum(), rtol=1e-3)


@pytest.mark.parametrize("name", sorted(set(FIXTURE_CHARTS) - {"zero_area_face"}))
def test_build_atlas_on_fixtures(name):
    scene = obj_scene(XATLAS_MODELS / f"{name}.obj")
    atlas = build_atlas(scene, texels_per_unit=16, cache_dir=None)
    _check_atlas(scene, atlas)
    # zero-area triangles get a point UV (rasterise to nothing)
    deg = charts._degenerate(scene)
    assert np.allclose(_uv_area(atlas.uvs[deg]), 0)


def test_all_faces_degenerate_is_an_input_error():
    scene = obj_scene(XATLAS_MODELS / "zero_area_face.obj")
    with pytest.raises(InputError) as e:
        build_atlas(scene, cache_dir=None)
    assert e.value.code == "E-DEGENERATE-MESH"


def test_default_density_gives_cornell_about_256_squared():
    scene = obj_scene(CORNELL)
    area = triangle_areas(scene.triangle_positions()).sum()
    assert 20 < area < 30
    tpu = charts.default_texels_per_unit(scene)
    assert np.isclose(area * tpu ** 2, 256 ** 2)
    atlas = build_atlas(scene, cache_dir=None)
    _check_atlas(scene, atlas)
    W, H = atlas.sizes[0]
    assert len(atlas.sizes) == 1 and 256 <= W <= 400 and 256 <= H <= 400
    texels = np.abs(_uv_area(atlas.uvs * [W, H])).sum()
    # xatlas snaps charts to whole texels by stretching them a little: never below the density
    assert 1.0 <= np.sqrt(texels / area) / tpu < 1.1


def test_packing_keeps_charts_and_scales_to_density():
    (_, p, t), = read_obj(XATLAS_MODELS / "gazebo.obj")
    scene = scene_from_parts([("gazebo", p, t)])
    res = charts.unwrap_object(p, t, charts.chart_options_for(len(t), 1.0))
    tpu = 40.0
    atlas = build_atlas(scene, texels_per_unit=tpu, cache_dir=None)
    W, H = atlas.sizes[0]
    out = atlas.uvs.astype(np.float64) * [W, H]
    src = res["uv"][res["idx"]].astype(np.float64)  # (T,3,2) metres
    tri_chart = res["chart"][res["idx"][:, 0]]
    scales = []
    for c in np.unique(tri_chart):  # per chart: packed = affine(source), a similarity + snap
        m = tri_chart == c
        X = np.c_[src[m].reshape(-1, 2), np.ones(3 * m.sum())]
        Y = out[m].reshape(-1, 2)
        A, *_ = np.linalg.lstsq(X, Y, rcond=None)
        assert np.abs(X @ A - Y).max() < 1e-2  # affine: the chart was kept, not re-cut
        scales.append(np.linalg.svd(A[:2], compute_uv=False))
    scales = np.array(scales) / tpu
    # the gazebo's planks are a few texels wide: xatlas' snapping to whole texels stretches
    # small charts by up to ~3 texels, never shrinks them
    assert scales.min() > 0.99 and 1.0 < np.median(scales) < 1.2 and scales.max() < 2.0


def test_padding_between_objects():
    from scipy.spatial import cKDTree

    from baker import raster
    scene = obj_scene(CORNELL)
    atlas = build_atlas(scene, texels_per_unit=20, padding=2, cache_dir=None)
    tx = raster.rasterize(scene, atlas, 0)
    obj = scene.tri_object[tx.triangle]
    xy = np.c_[tx.x, tx.y]
    for i in np.unique(obj):
        a, b = xy[obj == i], xy[obj != i]
        d, _ = cKDTree(b).query(a, p=np.inf)
        # every covered texel (border texels included) is >= padding free texels away
        assert d.min() >= atlas.padding + 1, scene.objects[i].name


def test_multiple_atlases_when_max_size_is_small():
    scene = obj_scene(CORNELL)
    atlas = build_atlas(scene, max_size=128, cache_dir=None)
    _check_atlas(scene, atlas)
    assert len(atlas.sizes) > 1
    assert all(w <= 128 and h <= 128 for w, h in atlas.sizes)
    assert set(np.unique(atlas.tri_atlas)) == set(range(len(atlas.sizes)))
    for i in range(len(scene.objects)):
        ta = atlas.tri_atlas[scene.object_triangles(i)]
        assert atlas.object_atlas[i] == np.bincount(ta).argmax()


def test_unbaked_objects_get_no_uvs():
    parts = read_obj(CORNELL)
    scene = scene_from_parts(parts, bake=[p[0] != "light" for p in parts])
    atlas = build_atlas(scene, cache_dir=None)
    _check_atlas(scene, atlas)
    light = [p[0] for p in parts].index("light")
    assert atlas.object_atlas[light] == -1


def test_cache_hit_does_not_unwrap(tmp_path):
    scene = obj_scene(CORNELL)
    n0 = charts.UNWRAP_CALLS  # counts in-process unwraps: workers=0
    a1 = build_atlas(scene, cache_dir=tmp_path, workers=0)
    assert charts.UNWRAP_CALLS - n0 == len(scene.objects)
    assert len(list(tmp_path.rglob("*.npz"))) == len(scene.objects)
    n1 = charts.UNWRAP_CALLS
    a2 = build_atlas(scene, cache_dir=tmp_path, workers=0)
    assert charts.UNWRAP_CALLS == n1
    assert np.array_equal(a1.uvs, a2.uvs) and a1.sizes == a2.sizes


def test_small_objects_unwrap_no_finer_than_the_lightmap_needs(tmp_path):
    """An object whose own unwrap rule (UNWRAP_RESOLUTION texels across) is finer than
    UNWRAP_OVERSAMPLE x the lightmap's density is unwrapped at that cap: its charts keep their
    shapes to a fraction of a lightmap texel, the cap is part of the cache key, and large
    objects (the Cornell box's walls) keep the options they had."""
    (_, p, t), = read_obj(XATLAS_MODELS / "cube.obj")
    p = np.asarray(p, np.float64) * 0.1  # a 10-20 cm box
    area = float(triangle_areas(p[t]).sum())
    own = charts.UNWRAP_RESOLUTION / np.sqrt(area / 0.6)
    tpu = 4.0
    cap = charts.unwrap_density(area, tpu)
    assert cap == charts.UNWRAP_OVERSAMPLE * tpu < own
    assert charts.unwrap_density(area, own) is None and charts.unwrap_density(0.0, tpu) is None
    assert charts.unwrap_density(4.0, 50.0) is None  # a 2 m wall at the Cornell box's density
    opts = charts.chart_options_for(len(t), area)
    fine = charts.unwrap_object(p, t, opts)
    coarse = charts.unwrap_object(p, t, {**opts, charts.UNWRAP_TPU: cap})
    assert np.array_equal(fine["idx"], coarse["idx"]) and np.array_equal(fine["chart"], coarse["chart"])
    edges = lambda r: np.linalg.norm(r["uv"][r["idx"]] - np.roll(r["uv"][r["idx"]], 1, axis=1), axis=2)  # noqa: E731
    assert np.abs(edges(fine) - edges(coarse)).max() < 0.05 / tpu  # a twentieth of a texel
    assert charts.cache_key(p, t, opts) != charts.cache_key(p, t, {**opts, charts.UNWRAP_TPU: cap})
    sc = scene_from_parts([("box", p, t)])
    a = build_atlas(sc, texels_per_unit=tpu, cache_dir=tmp_path, workers=0)
    assert len(list(tmp_path.rglob("*.npz"))) == 1 and a.uvs.any()


def test_cache_dir_env(monkeypatch, tmp_path):
    monkeypatch.setenv("BAKER_CACHE_DIR", str(tmp_path / "c"))
    assert charts.default_cache_dir() == tmp_path / "c" / "charts"


def test_cache_key_changes_with_geometry_and_options():
    p = np.random.default_rng(0).random((4, 3)).astype(np.float32)
    t = np.array([[0, 1, 2], [0, 2, 3]])
    k = charts.cache_key(p, t, {"a": 1})
    assert k == charts.cache_key(p.copy(), t.copy(), {"a": 1})
    assert k != charts.cache_key(p + np.float32(1e-3), t, {"a": 1})
    assert k != charts.cache_key(p, t[:, ::-1], {"a": 1})
    assert k != charts.cache_key(p, t, {"a": 2})


def _gazebo_objects(n=4):
    (_, p, t), = read_obj(XATLAS_MODELS / "gazebo.obj")
    comps = components(p, t)
    parts = []
    for k in range(n):  # merge the 56 connected pieces into n objects
        group = comps[k::n]
        off = np.cumsum([0] + [len(c[1]) for c in group])
        parts.append((f"gazebo{k}", np.concatenate([c[1] for c in group]),
                      np.concatenate([c[2] + o for c, o in zip(group, off)])))
    return scene_from_parts(parts)


def test_gazebo_unwraps_in_workers_and_packs(monkeypatch, tmp_path):
    scene = _gazebo_objects()
    monkeypatch.setattr(charts, "INPROCESS_MAX_TRIANGLES", 0)
    n0 = charts.UNWRAP_CALLS
    a = build_atlas(scene, texels_per_unit=40, workers=2, cache_dir=tmp_path)
    assert charts.UNWRAP_CALLS == n0  # nothing unwrapped in this process
    _check_atlas(scene, a)
    assert len(list(tmp_path.rglob("*.npz"))) == 4
    b = build_atlas(scene, texels_per_unit=40, workers=2, cache_dir=tmp_path)  # cached
    assert np.array_equal(a.uvs, b.uvs)
    # the same charts as unwrapping in-process
    monkeypatch.setattr(charts, "INPROCESS_MAX_TRIANGLES", 10 ** 9)
    c = build_atlas(scene, texels_per_unit=40, workers=0, cache_dir=None)
    assert np.array_equal(a.uvs, c.uvs)


@pytest.mark.parametrize("fault,code", [("hang", "E-XATLAS-TIMEOUT"), ("crash", "E-XATLAS-CRASH")])
def test_worker_faults_become_chart_errors(monkeypatch, fault, code):
    scene = _gazebo_objects(2)
    monkeypatch.setattr(charts, "INPROCESS_MAX_TRIANGLES", 0)
    monkeypatch.setattr(charts, "_worker_target", getattr(_meshes, fault))
    with pytest.raises(ChartError) as e:
        build_atlas(scene, workers=2, cache_dir=None, timeout=2.0)
    # a hung worker is stopped by the timeout (E-XATLAS-TIMEOUT, not the hang's end 60 s later);
    # how long unwrapping takes is measured by scripts/bench.py --checks
    assert e.value.code == code
    assert e.value.subject.startswith('object "gazebo')


@pytest.mark.parametrize("tpu", [0.0, -3.0, float("nan"), float("inf"), "x"])
def test_bad_texel_density(tpu):
    with pytest.raises(SettingsError) as e:
        build_atlas(obj_scene(CORNELL), texels_per_unit=tpu, cache_dir=None)
    assert e.value.code == "E-TEXEL-DENSITY" and e.value.fix


@pytest.mark.parametrize("kw", [{"texels_per_unit": 1e5}, {"texels_per_unit": 2000, "max_size": 64}])
def test_absurd_atlas_is_refused_before_xatlas(kw):
    n0 = charts.UNWRAP_CALLS
    with pytest.raises(SettingsError) as e:
        build_atlas(obj_scene(CORNELL), cache_dir=None, **kw)
    assert e.value.code == "E-ATLAS-TOO-BIG" and "texels per unit" in e.value.fix
    assert charts.UNWRAP_CALLS == n0


@pytest.mark.parametrize("kw,code", [({"padding": 1}, "E-PADDING"), ({"max_size": 8}, "E-ATLAS-SIZE")])
def test_bad_padding_and_size(kw, code):
    with pytest.raises(SettingsError) as e:
        build_atlas(obj_scene(CORNELL), cache_dir=None, **kw)
    assert e.value.code == code


def test_keep_uvs():
    scene = obj_scene(CORNELL)
    with pytest.raises(InputError) as e:
        build_atlas(scene, keep_uvs=True)
    assert e.value.code == "E-NO-LIGHTMAP-UV" and "keep-uvs" in e.value.fix
    tpu = 30.0
    made = build_atlas(scene, texels_per_unit=tpu, cache_dir=None)
    kept = build_atlas(scene.with_lightmap_uvs(made.uvs, made.object_atlas), keep_uvs=True,
                       texels_per_unit=tpu)
    assert np.array_equal(kept.uvs, made.uvs)
    (w, h), = kept.sizes
    W, H = made.sizes[0]
    assert abs(w - np.sqrt(W * H)) < 0.15 * np.sqrt(W * H)
    bad = scene.with_lightmap_uvs(np.zeros_like(made.uvs), made.object_atlas)
    with pytest.raises(InputError) as e:
        build_atlas(bad, keep_uvs=True)
    assert e.value.code == "E-NO-LIGHTMAP-UV" and e.value.subject == 'object "floor"'


def test_xatlas_version_pinned():
    assert xatlas.__version__ == "0.0.11"


def test_packing_crash_becomes_a_chart_error(monkeypatch):
    monkeypatch.setattr(charts, "_pack_target", _meshes.crash_packing)
    with pytest.raises(ChartError) as e:
        build_atlas(obj_scene(CORNELL), cache_dir=None)
    assert e.value.code == "E-XATLAS-CRASH" and "packing" in e.value.subject


def test_scripts_without_a_main_guard_run_once(tmp_path):
    """Workers must not re-run the caller's script (forkserver/spawn import __main__ again)."""
    import subprocess
    import sys

    counter = tmp_path / "runs.txt"
    script = tmp_path / "no_guard.py"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        f"open({str(counter)!r}, 'a').write('x')\n"
        "from baker.charts import build_atlas\n"
        "from _meshes import obj_scene, CORNELL\n"
        "a = build_atlas(obj_scene(CORNELL), cache_dir=None)\n"
        "print(a.count)\n")
    for how in (["python", str(script)], ["python", "-"]):
        args = [sys.executable] + how[1:]
        r = subprocess.run(args, input=script.read_text() if how[1] == "-" else None,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == "1"
    assert counter.read_text() == "xx"
