"""Directional lightmaps (``--directional``, docs/directional.md): each texel's L1 SH of the
incident radiance, L_lm = integral over the upper hemisphere of L(w) Y_lm(w) dw (`baker.sh`),
against closed forms.

- A sun of irradiance E (W/m^2, colour c) from unit direction s: L(w) = E c delta(w - s), so
  L_lm = E c Y_lm(s). The sun is a delta light sampled by next-event estimation only, so
  every path's estimate is exact (no noise): checked to 1e-5 relative.
- A uniform sky of radiance L over a plane facing +Z: L00 = 2 pi Y00 L = sqrt(pi) L,
  L10 = pi C1 L, L1-1 = L11 = 0. Monte Carlo (world sample + cosine bounce with MIS): each of
  the 12 coefficient-channels over all texels at |Z| < 4 (two-sided 6e-5 each, 8e-4 for the
  12), seed 0.
- The L0 / L1 terms against the plain lightmap E/pi: under the uniform sky the
  Ramamoorthi-Hanrahan irradiance pi L00 Y00 + (2 pi/3) L1 . Y1(n) is exact and equals E = pi
  texel (half from each band); and, for any light, n . (L11, L1-1, L10) / (pi C1) = E/pi
  sample by sample (the band-1 estimate contains the plain one), checked texel by texel on
  the Cornell box (area light, indirect light, emission all in it) to 1e-6.
- The compiled kernels against the numpy oracle (`path.PathIntegrator`, its own weights in
  `baker.sh.estimator_weights`), path by path, on the kernels' scene with every light type.
- The written files and the manifest's ``directional``; a one-object rebake keeping the other
  objects' directional texels bit for bit.

Mutations caught (each run against this file): in `fast_path.sh_weights`, the sign of an axis
(Y1-1 = -C1 y: the sun, Cornell, output and oracle tests fail; Y10 = -C1 z: sun, sky, Cornell,
outputs), a missing cosine (weights pi Y instead of pi Y / cos: sun, sky, Cornell, outputs), Y00 doubled
(sun, sky, outputs); the first bounce's SH left out (`add_sh` not called: sky, Cornell); the
rebake's merge of the directional atlases left out (the rebake test); in `baker.sh.basis`, x
and y swapped (the normal-mapped test, through its closed-form L1 check).

The user-visible claim (normal-mapped shading with the SH is closer to Cycles than the plain
lightmap) is `test_normal_mapped_shading_beats_plain_lightmap`, with scripts/check_directional.py.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import baker
from baker import sh as SH
from baker.integrators.path_bake import directional_sh
from baker.scene import Light, World

from _scenes import mat4, plane_scene
from conftest import have_bpy, load_script, z_within


def _sun(direction, strength=3.0, color=(1.0, 0.5, 0.25)):
    """A sun shining from unit ``direction`` (towards the sun): its local -Z is -direction."""
    z = np.asarray(direction, float) / np.linalg.norm(direction)
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z])
    return Light("sun", "SUN", color, strength, mat4([0.0, 0.0, 5.0], rot))


def _bake(scene, **kw):
    settings = dict(samples=16, texels_per_unit=4, denoise=False, directional=True, seams=False, threads=2)
    settings.update(kw)
    res = baker.bake(scene, write=False, **settings)
    film = res.films[0]
    return res, film, directional_sh(film)


def test_sun_projection_is_the_delta_projection():
    s = np.array([0.4, -0.3, 0.8])
    s /= np.linalg.norm(s)
    e, col = 3.0, np.array([1.0, 0.5, 0.25])
    res, film, sh = _bake(plane_scene([_sun(s, e, tuple(col))], half=1.0))
    expected = e * SH.basis(s)[:, None] * col[None, :]  # (4, 3)
    assert len(sh) > 30
    np.testing.assert_allclose(sh, np.broadcast_to(expected, sh.shape), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(film.mean(), np.broadcast_to(e * s[2] / math.pi * col, (len(sh), 3)), rtol=1e-5)


def test_uniform_sky_projection_is_the_upper_hemisphere_of_a_constant():
    sky = np.array([0.5, 1.0, 2.0])
    res, film, sh = _bake(plane_scene(world=World(color=tuple(sky)), half=1.0), samples=64)
    n = len(sh)
    assert n > 30
    mean = sh.mean(axis=0)  # (4, 3)
    se = np.sqrt(film.extra_variance_of_mean(12).reshape(-1, 4, 3).sum(axis=0)) / n
    expected = np.zeros((4, 3))
    expected[0] = 2 * math.pi * SH.Y00 * sky
    expected[2] = math.pi * SH.C1 * sky
    z_within(mean, se + 1e-12, expected)
    # the L0 and L1 terms against the plain lightmap (E/pi = the sky's radiance here): the
    # Ramamoorthi-Hanrahan irradiance is exact for a uniform hemisphere, half from each band
    e_over_pi = film.mean().mean(axis=0)
    z_within(e_over_pi, np.sqrt(film.variance_of_mean().sum(axis=0)) / n, sky)
    up = np.array([0.0, 0.0, 1.0])
    rh = SH.irradiance_l1(mean, up)
    z_within(rh, np.sqrt(se[0] ** 2 * SH.Y00 ** 2 + (se[2] * 2 / 3 * SH.C1) ** 2), e_over_pi)
    z_within(math.pi * mean[0] * SH.Y00, se[0] * math.pi * SH.Y00, math.pi * e_over_pi / 2)


def test_band_one_gives_back_the_plain_lightmap_on_the_cornell_box():
    """n . L1 / (pi C1) = E/pi for every sample of every path, so for every texel's mean."""
    from baker.pipeline import BUNDLED

    res, film, sh = _bake(str(BUNDLED / "CornellBox-Original.obj"), samples=8, texels_per_unit=6)
    tx = res.texels[0]
    n = tx.normal[tx.valid].astype(np.float64)
    flat = np.abs(np.einsum("ij,ij->i", n, tx.geo_normal[tx.valid])) > 1 - 1e-6  # one normal per texel
    assert flat.mean() > 0.9
    band1 = np.einsum("ia,iac->ic", n, SH.l1_vector(sh)) / (math.pi * SH.C1)
    plain = film.mean()
    assert plain[flat].max() > 0
    # to 1e-6: the texels' normals here are float32, the paths' float64 (measured: 2e-8)
    np.testing.assert_allclose(band1[flat], plain[flat], rtol=1e-6, atol=1e-12 * plain.max())


def test_compiled_sh_match_the_numpy_oracle_path_by_path():
    """`fast_path` and the numpy oracle `path.PathIntegrator` estimate the same SH from the same
    samples, path by path, on the Cornell box with a light of every kind and an HDRI (the
    kernels' test scene, tests/test_kernels.py), 3 bounces: to 1e-6 of each path's largest
    value for 99.5 % of the paths (measured: all to 1e-11; a rare path may take another branch
    on float32 rounding, as in tests/test_kernels.py)."""
    from baker.envmap import Environment
    from baker.integrators.fast_path import FastPathIntegrator
    from baker.integrators.path import PathIntegrator, PathSettings
    from baker.lights import LightSampler

    from test_kernels import texel_paths

    spp, bounces = 4, 3
    sc, texel, s, sampler, pts, acc = texel_paths(1500, spp, 2 + 8 * (bounces + 1), 5)
    ls, env = LightSampler(sc), Environment(sc)
    ps = PathSettings(samples=spp, bounces=bounces, directional=True)
    ref = PathIntegrator(sc, acc, ls, env).trace(pts, sampler, texel, s, ps)
    fast = FastPathIntegrator(sc, acc, ls, env).trace(pts, sampler, texel, s, ps)
    acc.close()
    assert ref.shape == fast.shape == (len(texel), 15) and np.isfinite(fast).all()
    scale = np.abs(ref).max(axis=1, keepdims=True) + 1e-12
    close = (np.abs(fast - ref) <= 1e-6 * scale).all(axis=1)
    assert close.mean() > 0.995, f"only {close.mean():.4f} of paths agree"
    np.testing.assert_allclose(fast.sum(axis=0), ref.sum(axis=0), rtol=2e-3, atol=1e-6 * np.abs(ref).sum())
    assert np.abs(ref[:, 3:]).sum() > 0


def test_directional_outputs_and_manifest(tmp_path):
    from baker.io import read_exr
    from baker.manifest import load_manifest

    s = np.array([0.0, 0.6, 0.8])
    out = tmp_path / "bake"
    res = baker.bake(plane_scene([_sun(s, 2.0, (1.0, 1.0, 1.0))], half=1.0), out=out, samples=4,
                     texels_per_unit=4, directional=True, denoise=False)
    m = load_manifest(out)
    d = m["directional"]
    assert d["order"].startswith("ACN") and "Z up" in d["axes"]
    files = d["atlases"][0]
    tx = res.texels[0]
    px = tx.pixel[tx.valid]
    sh = np.stack([read_exr(out / f).reshape(-1, 3)[px] for f in files["sh"]], axis=1)
    np.testing.assert_allclose(sh[:, :, 0], np.broadcast_to(2.0 * SH.basis(s), (len(px), 4)), rtol=1e-5)
    direction = read_exr(out / files["direction"]).reshape(-1, 3)[px]
    np.testing.assert_allclose(direction, np.broadcast_to(s, direction.shape), atol=1e-5)
    amb = read_exr(out / files["ambient"]).reshape(-1, 3)[px]
    dirc = read_exr(out / files["directional"]).reshape(-1, 3)[px]
    # ambient + directional (n . d) is the L1 irradiance over pi: E (1/4 + n.s/2) / pi at n = up
    np.testing.assert_allclose(amb + dirc * s[2], 2.0 * (0.25 + 0.5 * s[2]) / math.pi, rtol=1e-5)
    assert json.loads((out / "manifest.json").read_text())["settings"]["directional"] is True


def test_rebake_keeps_the_other_texels_directional_atlases(tmp_path):
    """A one-object rebake (the add-on's Rebake Selected, `baker.rebake`) of a directional bake
    keeps every other valid texel of every directional atlas bit for bit and re-estimates the
    rebaked object's. Mutation: writing the subset's own extra atlases (no merge) zeroes the
    others' texels and fails."""
    from baker.io import read_exr
    from baker.obj import load_obj
    from baker.pipeline import BUNDLED
    from baker.rebake import bake, unwrap
    from baker.scene import save

    fast = dict(samples=4, texels_per_unit=6.0, max_size=256, directional=True, denoise=False)
    sc = load_obj(BUNDLED / "CornellBox-Original.obj")
    atlas, layout = unwrap(sc, **fast)
    npz = tmp_path / "scene.npz"
    save(sc.with_lightmap_uvs(atlas.uvs, atlas.object_atlas), npz)
    out = tmp_path / "lm"
    first = bake(npz, layout=layout, out=out, **fast)
    d = first.manifest["directional"]["atlases"][0]
    files = [*d["sh"], d["direction"], d["ambient"], d["directional"]]
    before = [read_exr(out / f).reshape(-1, 3) for f in files]
    box = next(o.name for o in sc.objects if "tall" in o.name.lower())
    r = bake(npz, layout=layout, out=out, selected=[box], seed=7, **fast)
    after = [read_exr(out / f).reshape(-1, 3) for f in files]
    tx = first.texels[0]
    mine = np.array([o.name == box for o in r.scene.objects])[r.scene.tri_object][tx.triangle]
    others, own = tx.pixel[tx.valid & ~mine], tx.pixel[tx.valid & mine]
    assert len(others) > 300 and len(own) > 20
    for b, a in zip(before, after):
        np.testing.assert_array_equal(a[others], b[others])
    assert np.mean(np.any(after[0][own] != before[0][own], axis=1)) > 0.9  # rebaked: new noise


def test_directional_needs_the_path_tracer():
    from baker.errors import SettingsError

    with pytest.raises(SettingsError, match="directional"):
        baker.bake(plane_scene(world=World(color=(1, 1, 1)), half=1.0), write=False, directional=True,
                   method="radiosity")


@pytest.mark.blender
@pytest.mark.cycles
@pytest.mark.skipif(not have_bpy(), reason="needs bpy")
def test_normal_mapped_shading_beats_plain_lightmap(tmp_path):
    """A normal-mapped plane under a sun 35 degrees up and a sky: Cycles' Diffuse bake of it
    (normal map applied) against E/pi shaded from baker's L1 SH at Cycles' own perturbed
    normals (its NORMAL bake), and against the plain lightmap (which cannot see the normal
    map). scripts/check_directional.py measures it (numbers in docs/directional.md). At these
    settings: RMSE 13 % with the SH, 28 % plain; the closed form at Cycles' normals is within
    2.3 %, which checks the normals' axes and the reference, and the SH shade within 0.6 % of
    the closed-form L1 projection of the sun and sky at those normals (their axes, order and
    normalisation). Asserted: the SH's RMSE below 0.7x the plain one's (Cycles' noise, 0.3 %,
    and baker's are far below the gap), the two checks below 5 % and 3 %."""
    check = load_script("check_directional")
    r = check.measure(tmp_path, samples=64, cycles_samples=64, texels_per_unit=12)
    print(r)
    assert r["texels"] > 300
    assert r["rmse_closed_form"] < 0.05, r
    assert r["sh_vs_l1_closed_form"] < 0.03, r  # the SH shade as these lights' L1 projection does
    assert r["rmse_sh"] < 0.7 * r["rmse_plain"], r


def test_denoised_sh_is_closer_to_the_converged_sh_than_the_raw():
    """A denoised directional bake (the default with --directional) denoises the SH too
    (`denoise.denoise_sh`): on the Cornell box at 16 paths, against a 1024-path raw bake of the
    same texels, each valid texel's relative error of L00 and of the band-1 vector (luminance):
    the denoised maps' median below 0.7x the raw ones' (the ceiling texels beside the light,
    1 cm below it, take a heavy-tailed share of any RMSE, hence medians), the mean L00 within
    3 % of the reference's (the filter keeps L00's energy per chart), and the manifest says so."""
    from baker.pipeline import bundled_scene

    kw = dict(texels_per_unit=6, directional=True, seams=False, write=False, seed=3)
    ref = baker.bake(bundled_scene(), samples=1024, denoise=False, **kw)
    raw = baker.bake(bundled_scene(), samples=16, denoise=False, **kw)
    den = baker.bake(bundled_scene(), samples=16, **kw)
    assert den.manifest["directional"]["denoised"] and not raw.manifest["directional"]["denoised"]
    tx = ref.texels[0]
    px = tx.pixel[tx.valid]
    names = ref.manifest["directional"]["atlases"][0]["sh"]

    def coefficients(res):
        sh = np.stack([res.extras[0][n].reshape(-1, 3)[px] for n in names], axis=1)  # (V,4,3)
        return sh[:, 0] @ SH.LUMA, SH.l1_vector(sh) @ SH.LUMA  # (V,), (V,3)

    r00, r1 = coefficients(ref)
    errors = {}
    for name, res in (("raw", raw), ("denoised", den)):
        c00, c1 = coefficients(res)
        errors[name] = (np.median(np.abs(c00 - r00) / r00),
                        np.median(np.linalg.norm(c1 - r1, axis=1) / np.linalg.norm(r1, axis=1)))
        assert abs(c00.mean() / r00.mean() - 1) < 0.03, (name, c00.mean(), r00.mean())
    print(errors)
    assert errors["denoised"][0] < 0.7 * errors["raw"][0], errors
    assert errors["denoised"][1] < 0.7 * errors["raw"][1], errors
