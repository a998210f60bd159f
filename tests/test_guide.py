"""Guided bounces (baker.integrators.guide): the sampler draws points with exactly the density
the kernels evaluate, and a guided bake estimates the same lightmap as a plain one."""

import numpy as np
import pytest

import baker
from baker.color import LUMA
from baker.errors import SettingsError
from baker.integrators.guide import _guide_pdf, build, guide_bounce
from baker.scene import triangle_areas

from conftest import CORNELL_OBJ


def _cornell_guide(tpu=12.0):
    """The guide the bake would build for the Cornell box (light 1 cm under the ceiling)."""
    from baker.accel import Accel
    from baker.charts import build_atlas
    from baker.integrators.fast_path import FastPathIntegrator
    from baker.integrators.path import PathSettings, SurfacePoints
    from baker.lights import LightSampler
    from baker.envmap import Environment
    from baker.pipeline import load_scene
    from baker.raster import rasterize, sample_points

    scene = load_scene(CORNELL_OBJ)
    atlas = build_atlas(scene, texels_per_unit=tpu, workers=0)
    scene = scene.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    accel = Accel(scene.positions, scene.triangles)
    integ = FastPathIntegrator(scene, accel, LightSampler(scene), Environment(scene))
    tx = rasterize(scene, atlas, 0)
    keys = tx.pixel.astype(np.int64)

    def points(t, jitter):
        sub = tx.take(t)
        pos, nrm, _ = sample_points(scene, atlas, sub, jitter)
        return SurfacePoints(pos.astype(np.float64), nrm.astype(np.float64),
                             sub.geo_normal.astype(np.float64), sub.triangle)

    film = integ.render(len(tx), keys, points, PathSettings(samples=8, bounces=0))
    reflected = integ.albedo(tx.triangle, tx.bary.astype(np.float64)) * film.mean()
    return scene, build(scene, atlas, [tx], [reflected]), accel


@pytest.fixture(scope="module")
def cornell_guide():
    scene, guide, accel = _cornell_guide()
    yield scene, guide
    accel.close()


def test_cornell_guide_finds_the_gap_above_the_light(cornell_guide):
    scene, g = cornell_guide
    assert g is not None and g.cells > 0
    names = [o.name for o in scene.objects]
    owners = {names[scene.tri_object[t]] for t in g.tri}
    assert "ceiling" in owners  # the gap above the two-sided light
    assert "light" not in owners  # emitters are sampled as lights, never guided
    # the floor sees the bright cells; no object aims at cells in its own plane
    assert g.alpha[names.index("floor")] < 1.0
    for o in range(len(names)):  # every Cornell object is planar or convex: its own cells face away
        own = scene.tri_object[g.tri] == o
        assert g.prob[o, own].sum() == 0.0, names[o]
    np.testing.assert_allclose(g.cdf[g.alpha < 1, -1], 1.0)


def test_guided_points_have_the_density_the_kernels_evaluate(cornell_guide):
    """E_guide[f(y) / pdf(y)] over the accepted points == integral of f over the guided region,
    the latter by uniform points on the triangles (a sampler / pdf consistency test)."""
    scene, g = cornell_guide
    names = [o.name for o in scene.objects]
    o = names.index("floor")
    rng = np.random.default_rng(3)
    n = 400_000
    P = np.tile([0.0, 0.5, 0.0], (n, 1))  # above the floor (the OBJ is y-up)
    Ns = np.tile([0.0, 1.0, 0.0], (n, 1))
    u = rng.random((n, 8))
    ug = np.column_stack([np.full(n, 0.999999), rng.random(n)])
    org, dirs = np.empty((n, 3), np.float32), np.empty((n, 3))
    pdf_cos, above, tmax = np.empty(n), np.empty(n, bool), np.empty(n, np.float32)
    hit, b1, b2, gt = np.empty(n, np.int64), np.empty(n), np.empty(n), np.empty(n)
    geo_n = np.ascontiguousarray(np.cross(*(np.diff(scene.triangle_positions(), axis=1)
                                            .transpose(1, 0, 2))), np.float64)
    geo_n /= np.linalg.norm(geo_n, axis=1, keepdims=True)
    guide_bounce(P, Ns, Ns.copy(), np.full(n, o, np.int64), u, ug, 10.0, g.table, geo_n, org, dirs, pdf_cos,
                 above, tmax, hit, b1, b2, gt)
    ok = hit >= 0
    assert 0.2 < ok.mean() <= 1.0  # most points fall inside their cell's triangle
    tri_pos = scene.triangle_positions().astype(np.float64)

    def f(y):
        return 1.0 + y[:, 0] ** 2 + 0.5 * y[:, 1]

    def point(t, c1, c2):
        return (tri_pos[t, 0] * (1 - c1 - c2)[:, None] + tri_pos[t, 1] * c1[:, None]
                + tri_pos[t, 2] * c2[:, None])

    pdf = np.array([_guide_pdf(o, h, x1, x2, g.table) for h, x1, x2 in
                    zip(hit[ok][:60_000], b1[ok][:60_000], b2[ok][:60_000])])
    assert (pdf > 0).all()
    scale = ok[: np.flatnonzero(ok)[59_999] + 1].size  # samples drawn to get 60k accepted
    vals = f(point(hit[ok][:60_000], b1[ok][:60_000], b2[ok][:60_000])) / pdf
    est, err = vals.sum() / scale, vals.std() * np.sqrt(60_000) / scale
    # the same integral by uniform points on every triangle that owns guided cells
    tris = np.unique(g.tri)
    area = triangle_areas(tri_pos)
    ref, ref_var = 0.0, 0.0
    m = 200_000
    for t in tris:
        r1, r2 = rng.random(m), rng.random(m)
        flip = r1 + r2 > 1
        r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
        inside = np.array([_guide_pdf(o, int(t), x1, x2, g.table) > 0 for x1, x2 in zip(r1, r2)])
        v = f(point(np.full(m, t), r1, r2)) * inside * area[t]
        ref += v.mean()
        ref_var += v.var() / m
    assert abs(est - ref) < 4 * np.sqrt(err ** 2 + ref_var), (est, err, ref, np.sqrt(ref_var))
    assert abs(est / ref - 1) < 0.02


def test_guided_bake_estimates_the_same_lightmap():
    """Per object, the guided and the plain bake of the Cornell box agree within their noise
    (sums over texels, Z < 4), and guiding lowers the noise of the walls."""
    kw = dict(write=False, texels_per_unit=10, samples=256)
    plain = baker.bake(CORNELL_OBJ, guide_depth=0, **kw)
    guided = baker.bake(CORNELL_OBJ, guide_depth=2, **kw)
    assert plain.manifest["stats"]["guide_cells"] == 0
    assert guided.manifest["stats"]["guide_cells"] > 0
    tx = plain.texels[0]
    obj = plain.scene.tri_object[tx.triangle[tx.valid]]
    noise = {}
    for name, res in (("plain", plain), ("guided", guided)):
        f = res.films[0]
        noise[name] = (f.mean() @ LUMA, f.variance_of_mean() @ LUMA ** 2)
    for o, ob in enumerate(plain.scene.objects):
        sel = obj == o
        if sel.sum() < 20:
            continue
        (a, va), (b, vb) = noise["plain"], noise["guided"]
        z = (a[sel].sum() - b[sel].sum()) / np.sqrt(va[sel].sum() + vb[sel].sum())
        assert abs(z) < 4, (ob.name, z, a[sel].sum(), b[sel].sum())
    walls = np.isin(obj, [i for i, ob in enumerate(plain.scene.objects) if ob.name.endswith("Wall")])
    rel = {k: np.sqrt(v[walls].mean()) / m[walls].mean() for k, (m, v) in noise.items()}
    assert rel["guided"] < rel["plain"], rel


def test_no_guide_without_bright_cells_and_guide_depth_checked(tmp_path):
    from _scenes import box_inside
    from baker.scene import Material, from_objects

    furnace = from_objects([box_inside("box")], [Material("m", (0.5,) * 3, emission=(1.0,) * 3)])
    res = baker.bake(furnace, write=False, texels_per_unit=4, samples=4, bounces=2, guide_depth=2)
    assert res.manifest["stats"]["guide_cells"] == 0  # every cell is emissive: nothing to guide
    with pytest.raises(SettingsError) as e:
        baker.bake(furnace, write=False, guide_depth=-1)
    assert "guide_depth" in str(e.value)


def test_guided_bake_with_world_and_a_bright_patch_is_unbiased():
    """A floor under a constant world, and a shelf whose underside a point light 3 cm below
    it makes the brightest surface: the floor's bounces are guided to the shelf, and the world
    and the light found by those bounces keep their full weight (guided vs plain, Z < 4)."""
    from _scenes import mat4, quad
    from baker.scene import Light, Material, World, from_objects

    scene = from_objects([quad("floor", (0, 0, 0), 2.0), quad("shelf", (0, 0, 1.0), 0.4, normal_z=-1)],
                         [Material("grey", (0.8, 0.8, 0.8))],
                         lights=(Light("bulb", "POINT", (1, 1, 1), 50.0, mat4([0.1, 0.0, 0.97])),),
                         world=World(color=(0.5, 0.5, 0.5)))
    kw = dict(write=False, texels_per_unit=8, samples=512, bounces=2)
    plain = baker.bake(scene, guide_depth=0, **kw)
    guided = baker.bake(scene, guide_depth=2, **kw)
    assert guided.manifest["stats"]["guide_cells"] > 0
    tx = plain.texels[0]
    obj = plain.scene.tri_object[tx.triangle[tx.valid]]
    for o, name in enumerate(("floor", "shelf")):
        sel = obj == o
        (a, va), (b, vb) = [(r.films[0].mean() @ LUMA, r.films[0].variance_of_mean() @ LUMA ** 2)
                            for r in (plain, guided)]
        z = (a[sel].sum() - b[sel].sum()) / np.sqrt(va[sel].sum() + vb[sel].sum())
        assert abs(z) < 4, (name, z, a[sel].sum(), b[sel].sum())
