"""The compiled kernels compute what the numpy reference computes.

Same scene, same texels, same sample numbers: per-path estimates agree to rounding (float32
ray origins are formed in slightly different order, so a rare path may take another branch).
"""

import numpy as np
import pytest

from baker.accel import Accel
from baker.charts import build_atlas
from baker.envmap import Environment
from baker.integrators.fast_path import FastPathIntegrator, Tables
from baker.integrators.path import PathIntegrator, PathSettings, SurfacePoints
from baker.lights import LightSampler
from baker.obj import load_obj
from baker.raster import rasterize, sample_points
from baker.sampling import TexelSampler
from baker.scene import Light, World

from _scenes import mat4
from conftest import CORNELL_OBJ


def cornell_with_everything():
    """The Cornell box plus one light of every kind and a rotated sparse environment map."""
    from dataclasses import replace

    sc = load_obj(CORNELL_OBJ)
    rot = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]])  # -Z -> +Y... any orientation will do
    lights = (
        Light("pt", "POINT", (1, 0.9, 0.8), 20.0, mat4([0.3, 1.5, 0.2]), radius=0.05),
        Light("sph", "POINT", (0.5, 1, 0.5), 10.0, mat4([-0.4, 1.2, 0.3]), radius=0.1, soft_falloff=False),
        Light("spot", "SPOT", (1, 1, 1), 40.0, mat4([0, 1.9, 0], np.diag([1, -1, -1.0]) @ rot),
              spot_size=1.0, spot_blend=0.4),
        Light("sun", "SUN", (1, 1, 0.9), 2.0, mat4([0, 5, 0], rot), angle=0.1),
        Light("area", "AREA", (1, 1, 1), 30.0, mat4([0.2, 1.8, -0.3], rot), shape="ELLIPSE", size=0.3, size_y=0.2),
        Light("rect", "AREA", (1, 1, 1), 30.0, mat4([-0.2, 1.8, 0.3], rot), shape="RECTANGLE", size=0.3, size_y=0.1),
    )
    img = np.full((8, 16, 3), 0.1, np.float32)
    img[2, 3] = 30.0
    return replace(sc, lights=lights, world=World(texture=0, strength=0.5, rotation=(0.2, 0.4, -0.3)),
                   textures=(img,))


def texel_paths(texels: int, spp: int, dims: int, seed: int):
    """The scene with everything, about ``texels`` of its texels with ``spp`` jittered paths
    each: (scene, texel (M,), sample (M,), sampler, SurfacePoints, Accel)."""
    sc = cornell_with_everything()
    atlas = build_atlas(sc)
    sc = sc.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    tx = rasterize(sc, atlas, 0)
    idx = np.arange(0, len(tx), max(1, len(tx) // texels))
    texel = np.repeat(np.arange(len(idx)), spp)
    s = np.tile(np.arange(spp), len(idx))
    sampler = TexelSampler(idx.astype(np.int64), spp, dims, seed=seed)
    pos, nrm, _ = sample_points(sc, atlas, tx.take(idx[texel]), sampler.get(texel, s, 0, 2))
    pts = SurfacePoints(pos.astype(np.float64), nrm.astype(np.float64),
                        tx.geo_normal[idx[texel]].astype(np.float64))
    return sc, texel, s, sampler, pts, Accel(sc.positions, sc.triangles, threads=1)


@pytest.mark.parametrize("bounces", [0, 3])
def test_trace_matches_reference(bounces):
    spp = 8
    sc, texel, s, sampler, pts, acc = texel_paths(3000, spp, 2 + 8 * (bounces + 1), 5)
    ls, env = LightSampler(sc), Environment(sc)
    ps = PathSettings(samples=spp, bounces=bounces)
    ref = PathIntegrator(sc, acc, ls, env).trace(pts, sampler, texel, s, ps)
    fast = FastPathIntegrator(sc, acc, ls, env).trace(pts, sampler, texel, s, ps)
    assert ref.shape == fast.shape and np.isfinite(fast).all()
    close = np.isclose(fast, ref, rtol=1e-6, atol=1e-9).all(axis=1)
    assert close.mean() > 0.995, f"only {close.mean():.4f} of paths agree"
    assert np.isclose(fast.sum(), ref.sum(), rtol=2e-3)
    assert ref.sum() > 0


@pytest.mark.parametrize("fast", [False, True])
def test_direct_part_is_what_the_first_vertex_found(fast):
    """trace(direct_out=...) hands back the direct part of each path: exactly what a
    direct-only trace (bounces=0) of the same samples finds -- the first vertex's next-event
    estimates and what its bounce hit (the world, an emitter) -- and the rest is >= 0."""
    spp = 4
    sc, texel, s, sampler, pts, acc = texel_paths(2000, spp, 2 + 8 * 5, 3)
    cls = FastPathIntegrator if fast else PathIntegrator
    integ = cls(sc, acc, LightSampler(sc), Environment(sc))
    direct = np.full((len(texel), 3), np.nan)
    full = integ.trace(pts, sampler, texel, s, PathSettings(samples=spp, bounces=4), direct)
    only = integ.trace(pts, sampler, texel, s, PathSettings(samples=spp, bounces=0))
    assert np.allclose(direct, only, rtol=1e-12, atol=0)
    assert (full - direct >= -1e-12).all() and (full - direct).sum() > 0.05 * full.sum()
    d0 = np.full((len(texel), 3), np.nan)
    assert np.array_equal(integ.trace(pts, sampler, texel, s, PathSettings(samples=spp, bounces=0), d0), d0)


def test_direct_light_matches_reference_for_all_emitters_and_each_alone():
    """FastPathIntegrator.direct (nee_rays + shadow rays) = PathIntegrator.direct, also for
    the per-emitter views radiosity builds (one light, the world alone)."""
    import copy

    from baker.integrators.radiosity import _restricted

    sc = cornell_with_everything()
    atlas = build_atlas(sc)
    sc = sc.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    tx = rasterize(sc, atlas, 0)
    idx = np.arange(0, len(tx), max(1, len(tx) // 4000))
    rng = np.random.default_rng(4)
    pos, nrm, _ = sample_points(sc, atlas, tx.take(idx), rng.random((len(idx), 2)))
    pts = SurfacePoints(pos.astype(np.float64), nrm.astype(np.float64),
                        tx.geo_normal[idx].astype(np.float64))
    u = rng.random((len(idx), 5))
    acc = Accel(sc.positions, sc.triangles, threads=1)
    ls, env = LightSampler(sc), Environment(sc)
    ref_i, fast_i = PathIntegrator(sc, acc, ls, env), FastPathIntegrator(sc, acc, ls, env)
    black = copy.copy(env)
    black.black = True
    no_lights = copy.copy(ls)
    no_lights.count = 0
    mask = np.zeros(ls.count, bool)
    mask[2] = True  # the spot alone
    for lights, world in ((ls, env), (_restricted(ls, mask), black), (no_lights, env)):
        ref = ref_i.with_emitters(lights, world).direct(pts, u)
        fast = fast_i.with_emitters(lights, world).direct(pts, u)
        close = np.isclose(fast, ref, rtol=1e-6, atol=1e-9).all(axis=1)
        assert close.mean() > 0.995 and ref.sum() > 0, close.mean()
        assert np.isclose(fast.sum(), ref.sum(), rtol=2e-3)


@pytest.mark.parametrize("strategy", ["local", "power"])
def test_light_sampling_matches_reference(strategy):
    """light_sample = LightSampler.sample, and triangle_pdf = LightSampler.triangle_pdf, for
    every light kind, with local selection (the default) and by power."""
    from baker.lights_compiled import light_sample, triangle_pdf

    sc = cornell_with_everything()
    ls = LightSampler(sc, strategy=strategy)
    assert ls.local == (strategy == "local")
    env = Environment(sc)
    acc = Accel(sc.positions, sc.triangles)
    tb = Tables.build(sc, acc, ls, env)
    rng = np.random.default_rng(0)
    n = 500
    p = rng.uniform([-1, 0, -1], [1, 2, 1], (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    u = rng.random((n, 3))
    ref = ls.sample(p, u[:, 0], u[:, 1:], nrm)
    out = np.empty(10)
    scratch = np.empty(ls.num_analytic + 1)
    for i in range(n):
        light_sample(p[i, 0], p[i, 1], p[i, 2], *nrm[i], u[i, 0], u[i, 1], u[i, 2], tb.lights, scratch, out)
        assert out[9] == ref.entry[i]
        assert np.allclose(out[:3], ref.wi[i], atol=1e-9)
        assert np.isclose(out[3], ref.dist[i]) or (np.isinf(out[3]) and np.isinf(ref.dist[i]))
        assert np.allclose(out[4:7], ref.weight[i], rtol=1e-9, atol=1e-12)
        assert bool(out[8]) == bool(ref.hittable[i])
        if ref.hittable[i]:
            assert np.isclose(out[7], ref.pdf[i], rtol=1e-9)
            tri = ls.emissive_triangles[0]
            pdf = ls.triangle_pdf(np.array([tri]), p[i:i + 1], ref.wi[i:i + 1], ref.dist[i:i + 1],
                                  nrm[i:i + 1])[0]
            k = triangle_pdf(tri, *p[i], *nrm[i], *ref.wi[i], ref.dist[i], tb.lights, scratch)
            assert np.isclose(k, pdf, rtol=1e-9)
    assert ref.hittable.any() and (~ref.hittable).any()


def test_environment_matches_reference():
    from baker.envmap import env_eval_pdf, env_lookup, env_sample

    sc = cornell_with_everything()
    env = Environment(sc)
    et = env.table()
    rng = np.random.default_rng(1)
    u = rng.random((300, 2))
    d_ref, pdf_ref = env.sample(u)
    le = np.empty(3)
    for i in range(len(u)):
        dx, dy, dz, pdf, mu, mv = env_sample(et, u[i, 0], u[i, 1])
        assert np.allclose([dx, dy, dz], d_ref[i], atol=1e-9)
        assert np.isclose(pdf, pdf_ref[i], rtol=1e-9)
        env_lookup(et, mu, mv, le)  # at the sampled (u, v)
        assert np.allclose(le, env.eval(d_ref[i:i + 1])[0], rtol=1e-9)
        pe = env_eval_pdf(et, dx, dy, dz, le)
        assert np.isclose(pe, pdf_ref[i], rtol=1e-6)
        assert np.allclose(le, env.eval(d_ref[i:i + 1])[0], rtol=1e-9)


def test_jittered_texel_points_match_raster():
    """raster.TexelJitter (raster.jitter_points) = raster.sample_points."""
    from baker.raster import TexelJitter

    sc = cornell_with_everything()
    atlas = build_atlas(sc)
    tx = rasterize(sc, atlas, 0)
    rng = np.random.default_rng(2)
    idx = rng.integers(0, len(tx), 20000)
    jit = rng.random((len(idx), 2))
    jit[:50] = [0.0, 0.0]  # texel corners: often outside the triangle (border texels)
    ref_p, ref_n, ref_b = sample_points(sc, atlas, tx.take(idx), jit)
    acc = Accel(sc.positions, sc.triangles)
    pos, nrm, bary = TexelJitter(sc, atlas, acc.geo_normals, acc.extent).points(tx, idx, jit)
    assert np.allclose(pos, ref_p, atol=1e-5) and np.allclose(nrm, ref_n, atol=1e-5)
    assert np.allclose(bary, ref_b, atol=1e-5)


def test_sobol_rotation_matches_the_sampler():
    sampler = TexelSampler(np.arange(500, dtype=np.int64) * 31, 32, 26, seed=9)
    rng = np.random.default_rng(3)
    texel, s = rng.integers(0, 500, 4000), rng.integers(0, 32, 4000)
    for d0 in (0, 2, 18):
        assert np.array_equal(FastPathIntegrator._uniforms(sampler, texel, s, d0), sampler.get(texel, s, d0, 8))
    far = FastPathIntegrator._uniforms(sampler, texel, s, 24)  # past the table: hashed numbers
    assert np.array_equal(far, sampler.get(texel, s, 24, 8))
