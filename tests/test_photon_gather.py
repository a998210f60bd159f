"""Photon maps with final gathering (``--method photon``) and the ``auto`` method.

Every Monte Carlo assertion is a Z-test at fixed seeds with its significance in the comment
and a power guard (the standard error it can resolve). The photon method's texels carry a
density-estimation bias (`photon_bake`'s docstring): each closed-form test allows the bound
measured for its photon count (docs/light_tracing.md's table) on top of 4 standard errors.
"""

import hashlib

import numpy as np

import baker
from baker.scene import Light, Material, from_objects

from _scenes import box_inside, mat4, quad
from conftest import CORNELL_OBJ
from test_light_tracing import P, SIZE, HEIGHT, _area_light_plane, _inner, _mirror_scene, _rect_ff


def _furnace():
    return from_objects([box_inside("box")], [Material("m", (0.5, 0.5, 0.5), emission=(1, 1, 1))])


def _context(source, **settings):
    """The bake's Context (pipeline stages load .. texels) for calling an integrator directly."""
    from baker import pipeline
    from baker.settings import BakeSettings
    from baker.stages import Stages

    cfg = BakeSettings(**settings).resolved().check()
    run = Stages()
    run.open.append("bake")
    return pipeline.texels(pipeline.charts(pipeline.load(source, cfg), cfg), cfg, run)


def test_furnace_photon_map():
    """A closed box of albedo 0.5 emitting 1: every texel is 2 (1 direct, 1 by final gathering
    over the global map). Mean over the texels within 4 standard errors (6e-5 two-sided) plus
    the density estimate's bias bound at 32 photons per texel (0.5 %; the table's furnace rows
    measure -0.2 % to +0.4 % at 4 to 64), the standard error below 0.4 % (power: the map's noise
    is common to the texels, so it comes from the batches' sums); per texel few |Z| > 3 (< 3 %)."""
    r = baker.bake(_furnace(), write=False, method="photon", samples=32, texels_per_unit=8, denoise=False, seed=5)
    f = r.films[0]
    m, var = f.mean()[:, 0], f.variance_of_mean()[:, 0]
    se = np.sqrt(f.sum_variance()[0]) / len(m)  # the map's noise is shared: from the batches' sums
    assert se < 0.004 * 2.0
    assert abs(m.mean() - 2.0) < 4 * se + 0.005 * 2.0, f"furnace: {m.mean():.4f} +- {se:.4f}"
    z = (m - 2.0) / np.sqrt(np.maximum(var, 1e-30))
    assert np.mean(np.abs(z) > 3) < 0.03, f"{np.mean(np.abs(z) > 3):.3f} of texels at |Z| > 3"
    assert r.stats["global_photons"] > 0 and r.stats["gather_queries"] > 0


def test_area_light_over_plane_photon():
    """A square area light over a plane, unbounded: the plane's only light is direct (its gather
    rays escape), so the photon method's texels are next-event estimation's: against L F (F the
    rectangle's form factor), the mean relative error over the inner texels at |Z| < 4 with its
    standard error below 0.5 % (power); the density estimate adds nothing here (bound 0)."""
    sc = _area_light_plane()
    r = baker.bake(sc, write=False, method="photon", samples=16, texels_per_unit=16, denoise=False, seed=3)
    tx, f = r.texels[0], r.films[0]
    inner = _inner(tx)
    pos = tx.position[tx.valid].astype(np.float64)
    h = SIZE / 2
    e = (P / (np.pi * SIZE ** 2) * _rect_ff(pos[:, 0], pos[:, 1], 0.2 - h, 0.2 + h, -0.1 - h, -0.1 + h, HEIGHT))[inner]
    m, var = f.mean()[inner, 0], f.variance_of_mean()[inner, 0]
    rel = m / e - 1
    se = np.sqrt(np.sum(var / e ** 2)) / len(e)
    assert inner.sum() > 800 and se < 0.005
    assert abs(rel.mean()) < 4 * se, f"photon vs closed form: {rel.mean():+.4f} +- {se:.4f}"


def test_cornell_box_photon_against_the_path_tracer():
    """The Cornell box (every bounce), the photon method (32 samples: next-event samples, gather
    rays and photons per texel) against the path tracer (128 paths) texel for texel and in
    total. The difference of the totals is the density estimate's bias plus noise: within 4
    standard errors plus 1.5 % (the table's bound; measured -0.3 % to -0.9 % at 16 to 1024
    photons per texel, within its noise), with the standard error below 1 % (power; the maps'
    shared noise from the batches' sums). Per texel: |z| > 3 for under 3 % of texels (normal:
    0.27 %), chi^2 / n below 1.5."""
    kw = dict(write=False, texels_per_unit=8, denoise=False)
    fp = baker.bake(CORNELL_OBJ, method="path", samples=128, seed=2, **kw).films[0]
    f = baker.bake(CORNELL_OBJ, method="photon", samples=32, seed=1, **kw).films[0]
    d = f.mean() - fp.mean()
    s2 = f.variance_of_mean() + fp.variance_of_mean()
    z = d / np.sqrt(np.maximum(s2, 1e-30))
    assert np.mean(np.abs(z) > 3) < 0.03, f"{np.mean(np.abs(z) > 3):.4f} of texels at |z| > 3"
    assert np.mean(z ** 2) < 1.5
    tot = fp.mean().sum(axis=0)
    rel, se = d.sum(axis=0) / tot, np.sqrt(f.sum_variance() + fp.variance_of_mean().sum(axis=0)) / tot
    assert np.all(se < 0.01)
    assert np.all(np.abs(rel) < 4 * se + 0.015), (rel, se)


SPOT_SIZE, SPOT_POWER = 1.0, 500.0  # a hard-edged spot 1 m over a floor: its disc's radius tan(0.5)


def _spot_floor():
    return from_objects([quad("floor", (0, 0, 0), 1.5)], [Material("grey", (0.8, 0.8, 0.8))],
                        lights=(Light("spot", "SPOT", (1, 1, 1), SPOT_POWER, mat4([0, 0, 1.0]), radius=0.0,
                                      spot_size=SPOT_SIZE, spot_blend=0.0),))


def map_bias(photons: int, k: int = 16, seed: int = 3, points: int = 4000):
    """The global map's radiance estimate (`photon_map.Gatherer.radiance`, white BSDF: E / pi)
    on the spot-lit floor against the closed form I / (pi d^3) -> (relative error of the mean
    over points well inside the disc (rho 0.1 - 0.4), its standard error; the light the disc
    blurs across the spot's edge: the mean outside it (within 5 cm; closed form 0) over the
    closed form's mean just inside (5 cm), its standard error). Standard errors from the 16
    photon batches (each an independent map)."""
    from baker.integrators.photon_map import Gatherer, trace_maps
    from baker.sampling import orthonormal_basis

    ctx = _context(_spot_floor(), method="photon", samples=1, texels_per_unit=4, denoise=False, bounces=0)
    gm, _, per, _ = trace_maps(ctx, photons, 16, seed)
    edge = np.tan(SPOT_SIZE / 2)
    rng = np.random.default_rng(0)

    def at(lo, hi):
        rho = np.sqrt(rng.uniform(lo ** 2, hi ** 2, points))
        phi = rng.uniform(0, 2 * np.pi, points)
        pos = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), np.zeros(points)])
        n = np.tile([0, 0, 1.0], (points, 1))
        t, b = orthonormal_basis(n)
        est, _ = Gatherer(ctx, gm, k, 1.0).radiance(pos, n, t, b, n, n, np.zeros(points, np.int64),
                                                    np.ones((points, 3)), np.zeros(points, np.int64))
        per_batch = est[:, :, 0].mean(axis=0) / per  # (B,) each batch's map
        exact = SPOT_POWER / (4 * np.pi) / (np.pi * (1 + rho ** 2) ** 1.5)
        return est[:, :, 0].sum(axis=1).mean() / per.sum(), per_batch, exact.mean()

    m, b, e = at(0.1, 0.4)
    _, _, inside = at(edge - 0.05, edge)
    o, ob, _ = at(edge, edge + 0.05)
    se = b.std(ddof=1) / np.sqrt(len(b))
    return m / e - 1, se / e, o / inside, ob.std(ddof=1) / np.sqrt(len(ob)) / inside


def test_global_map_bias_shrinks_as_photons_grow():
    """The density estimate's bias at the gather points, on a floor under a hard-edged spot: the
    K-nearest disc (K = 16) moves light across the edge, where the closed form is 0. At 20k
    photons the light just outside the edge is significant (Z > 4); at 16 x the photons the
    radius is 1/4 (r_K^2 ~ K / photons) and the blurred light at most half (measured ~1/4),
    the difference at Z > 4. Well inside the disc, where the irradiance is smooth, the estimate
    is within 4 standard errors plus 1 % (its O(r_K^2) bias) of the closed form, the standard
    error below 1 % (power)."""
    _, _, b0, s0 = map_bias(20_000)
    t1, ts1, b1, s1 = map_bias(320_000)
    assert b0 > 4 * s0, f"blur at 20k photons: {b0:+.4f} +- {s0:.4f}"
    assert b1 < 0.5 * b0 and b0 - b1 > 4 * np.hypot(s0, s1), (b0, b1)
    assert ts1 < 0.01 and abs(t1) < 4 * ts1 + 0.01, f"inside the disc: {t1:+.4f} +- {ts1:.4f}"


def test_photon_same_bytes_whatever_the_threads():
    """The photon method is deterministic per seed whatever --threads (kd-tree queries on every
    core, Embree on 1 or 2 threads); another seed differs. The mirror scene: caustic and global
    maps, delta chains in the gather."""
    kw = dict(write=False, method="photon", samples=8, texels_per_unit=8, denoise=False)
    a = baker.bake(_mirror_scene(), threads=1, **kw)
    b = baker.bake(_mirror_scene(), threads=2, **kw)
    c = baker.bake(_mirror_scene(), threads=2, seed=1, **kw)
    assert np.array_equal(a.lightmaps[0], b.lightmaps[0])
    assert not np.array_equal(a.lightmaps[0], c.lightmaps[0])
    assert a.stats["caustic_photons"] > 0


def _hashes(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.exr"))}


def test_auto_picks_path_on_the_cornell_box(tmp_path):
    """``auto`` on the Cornell box (no mirror, no glass): the path tracer, byte for byte (every
    EXR the bake writes hashes the same as --method path's), and the manifest says so."""
    kw = dict(samples=8, texels_per_unit=8)
    a = baker.bake(CORNELL_OBJ, out=tmp_path / "auto", method="auto", **kw)
    p = baker.bake(CORNELL_OBJ, out=tmp_path / "path", method="path", **kw)
    ha, hp = _hashes(tmp_path / "auto"), _hashes(tmp_path / "path")
    assert ha and ha == hp
    m = a.manifest["method"]
    assert m["requested"] == "auto" and m["chosen"] == "path" and "delta" in m["why"]
    assert "method" not in p.manifest


def test_auto_picks_caustic_photons_under_a_mirror():
    """``auto`` on a point light under a mirror picks the path tracer plus caustic photons (the
    same lightmap as --method path+caustics) and explains it; with only an emissive panel
    instead of the point light it picks the path tracer (it finds emitters through mirrors)."""
    kw = dict(write=False, samples=8, texels_per_unit=8, denoise=False, bounces=1)
    a = baker.bake(_mirror_scene(), method="auto", **kw)
    c = baker.bake(_mirror_scene(), method="path+caustics", **kw)
    m = a.manifest["method"]
    assert m["chosen"] == "path+caustics" and "mirror" in m["why"], m
    assert np.array_equal(a.lightmaps[0], c.lightmaps[0])
    mats = [Material("grey", (0.8, 0.8, 0.8)), Material("mirror", (1, 1, 1), metallic=1.0, roughness=0.0),
            Material("panel", (0, 0, 0), emission=(5, 5, 5))]
    sc = from_objects([quad("floor", (0, 0, 0), 1.0), quad("mirror", (0, 0, 1.0), 0.2, normal_z=-1, material=1),
                       quad("panel", (0.5, 0, 0.5), 0.1, material=2)], mats)
    e = baker.bake(sc, method="auto", **kw)
    assert e.manifest["method"]["chosen"] == "path", e.manifest["method"]


def test_auto_rule_on_the_material_table():
    """`auto_bake.choose` reads the material table and the lights: glass (transmission), a
    mirror metal and a smooth dielectric count as delta lobes, a rough metal does not; no
    analytic light -> path; the path tracer's own features -> path."""
    from baker.integrators.auto_bake import choose, delta_materials
    from baker.lights import LightSampler
    from baker.settings import BakeSettings

    point = (Light("p", "POINT", (1, 1, 1), 10.0, mat4([0, 0, 1])),)

    def scene(mat, lights=point):
        return from_objects([quad("floor", (0, 0, 0), 1.0), quad("thing", (0, 0, 0.5), 0.2, material=1)],
                            [Material("grey"), mat], lights=tuple(lights))

    cfg = BakeSettings()
    glass = Material("glass", (1, 1, 1), transmission=1.0, roughness=0.0)
    cases = {"glass": glass, "mirror": Material("mirror", (1, 1, 1), metallic=1.0, roughness=0.01),
             "varnish": Material("varnish", (0.5, 0.5, 0.5), specular=0.5, roughness=0.0),
             "brushed": Material("brushed", (1, 1, 1), metallic=1.0, roughness=0.4)}
    for name, mat in cases.items():
        sc = scene(mat)
        chosen, why = choose(sc, LightSampler(sc), cfg)
        assert delta_materials(sc) == ([] if name == "brushed" else [name])
        assert chosen == ("path" if name == "brushed" else "path+caustics"), (name, why)
    sc = scene(glass, lights=())
    assert choose(sc, LightSampler(sc), cfg)[0] == "path"
    sc = scene(glass)
    assert choose(sc, LightSampler(sc), BakeSettings(adaptive_error=0.05))[0] == "path"
