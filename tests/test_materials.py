"""The Principled scattering the path kernels run (`baker.materials`): its sampler draws what its
density says (chi-square), its weights are f cos / density (the same integral by quadrature),
its mirror and glass lobes are exact, and closed furnaces with glossy, glass, metal and
partly transparent objects inside keep every texel at Le / (1 - rho) through the whole bake."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

import baker
from baker.materials import eval_many, material_table, sample_many
from baker.scene import Material, from_objects

from _scenes import box_inside, quad

MATERIALS = {
    "coated diffuse": Material("coated", (0.6, 0.5, 0.4), roughness=0.4, specular=0.5),
    "rough metal": Material("metal", (0.9, 0.6, 0.3), metallic=1.0, roughness=0.5),
    "half metal": Material("half", (0.7, 0.7, 0.7), metallic=0.5, roughness=0.25, specular=0.8),
    "shiny plastic": Material("plastic", (0.2, 0.3, 0.8), roughness=0.15, specular=1.0),
}
WO = np.array([np.sin(0.9), 0.0, np.cos(0.9)])  # 52 degrees from the normal


def _draw(m, wo=WO, n=200_000, seed=0, entering=True):
    mt = material_table([m])
    rng = np.random.default_rng(seed)
    u = rng.random((n, 3))
    o = np.tile(wo, (n, 1))
    dirs, weight = np.empty((n, 3)), np.empty((n, 3))
    pdf, mirror = np.empty(n), np.empty(n, bool)
    base = np.asarray(m.base_color, float)
    sample_many(mt.par, 0, base, o, entering, u, dirs, weight, pdf, mirror)
    return mt, base, dirs, weight, pdf, mirror


def _grid(nt=40, nphi=80, sub=6):
    """Midpoints of a (cos theta, phi) grid over the upper hemisphere, sub x sub per cell, and
    each point's solid angle."""
    ct = (np.arange(nt * sub) + 0.5) / (nt * sub)
    phi = (np.arange(nphi * sub) + 0.5) / (nphi * sub) * 2 * np.pi
    C, P = np.meshgrid(ct, phi, indexing="ij")
    S = np.sqrt(1 - C ** 2)
    d = np.stack([S * np.cos(P), S * np.sin(P), C], -1).reshape(-1, 3)
    return d, (1.0 / (nt * sub)) * (2 * np.pi / (nphi * sub))


@pytest.mark.parametrize("name", list(MATERIALS))
def test_sampler_draws_its_density(name):
    """Chi-square of 200k drawn directions in 40 x 80 (cos theta, phi) cells against the
    density `bsdf_eval` returns, integrated over each cell (significance 1e-4)."""
    m = MATERIALS[name]
    mt, base, dirs, weight, pdf, mirror = _draw(m)
    assert not mirror.any()
    ok = pdf > 0
    nt, nphi = 40, 80
    ct = np.clip(dirs[ok, 2], 0, 1 - 1e-12)
    ph = np.mod(np.arctan2(dirs[ok, 1], dirs[ok, 0]), 2 * np.pi)
    obs = np.zeros((nt, nphi))
    np.add.at(obs, (np.minimum((ct * nt).astype(int), nt - 1), np.minimum((ph / (2 * np.pi) * nphi).astype(int),
                                                                          nphi - 1)), 1)
    sub = 6
    d, dw = _grid(nt, nphi, sub)
    f, p = np.empty((len(d), 3)), np.empty(len(d))
    eval_many(mt.par, 0, base, WO, d, f, p)
    exp = (p * dw).reshape(nt, sub, nphi, sub).sum(axis=(1, 3)) * len(dirs)
    keep = exp > 5
    stat = ((obs[keep] - exp[keep]) ** 2 / exp[keep]).sum()
    dof = keep.sum() - 1
    assert chi2.sf(stat, dof) > 1e-4, (stat, dof)
    # the density integrates to the share of draws that give a direction above the surface
    assert abs(p.sum() * dw - ok.mean()) < 5e-3


@pytest.mark.parametrize("name", list(MATERIALS))
def test_weights_are_f_cos_over_density(name):
    """The mean throughput factor of the draws = the integral of f cos over the hemisphere
    (by quadrature of `bsdf_eval`), per channel, within 4 standard errors + 0.5 %."""
    m = MATERIALS[name]
    mt, base, dirs, weight, pdf, mirror = _draw(m, seed=1)
    w = np.where((pdf > 0)[:, None], weight, 0.0)
    d, dw = _grid()
    f, p = np.empty((len(d), 3)), np.empty(len(d))
    eval_many(mt.par, 0, base, WO, d, f, p)
    albedo = f.sum(axis=0) * dw
    se = w.std(axis=0) / np.sqrt(len(w))
    assert np.all(np.abs(w.mean(axis=0) - albedo) < 4 * se + 5e-3 * albedo), (w.mean(axis=0), albedo)
    assert np.all(albedo <= 1.0 + 1e-3) and np.all(albedo > 0.05)


def test_mirror_and_glass_lobes_are_exact():
    """Roughness 0: a metal reflects into the mirror direction with its Fresnel colour; glass
    reflects with Fresnel's exact reflectance and refracts by Snell's law, tinted by the square
    root of its base colour (Cycles' tint per interface); from inside, beyond the critical
    angle, everything reflects."""
    metal = Material("mirror", (0.9, 0.5, 0.2), metallic=1.0, roughness=0.0)
    mt, base, dirs, weight, pdf, mirror = _draw(metal, n=1000)
    assert mirror.all() and np.isinf(pdf).all()
    assert np.allclose(dirs, [-WO[0], -WO[1], WO[2]])
    c = WO[2]
    schlick = base + (1 - base) * (1 - c) ** 5
    assert np.allclose(weight, schlick)
    glass = Material("glass", (0.8, 0.9, 1.0), transmission=1.0, roughness=0.0, ior=1.5, specular=0.0)
    mt, base, dirs, weight, pdf, mirror = _draw(glass, n=100_000)
    assert mirror.all()
    refl = dirs[:, 2] > 0
    s2 = (1 - c * c) / 1.5 ** 2
    ct = np.sqrt(1 - s2)
    rs, rp = (c - 1.5 * ct) / (c + 1.5 * ct), (1.5 * c - ct) / (1.5 * c + ct)
    fresnel = 0.5 * (rs * rs + rp * rp)
    assert abs(refl.mean() - fresnel) < 4 * np.sqrt(fresnel * (1 - fresnel) / len(refl))
    assert np.allclose(dirs[~refl], [-WO[0] / 1.5, 0.0, -ct])
    assert np.allclose(weight[~refl], np.sqrt(base)) and np.allclose(weight[refl], 1.0)
    steep = np.array([np.sin(1.2), 0.0, np.cos(1.2)])  # 69 degrees > asin(1 / 1.5) = 42
    _, _, dirs, _, _, _ = _draw(glass, wo=steep, n=1000, entering=False)
    assert (dirs[:, 2] > 0).all()


WALL = Material("wall", (0.5, 0.5, 0.5), emission=(1.0, 1.0, 1.0), specular=0.0)
INSIDE = {
    # each conserves energy exactly, so the box's radiance stays uniform: Le / (1 - 0.5) = 2
    "alpha": Material("veil", (1.0, 1.0, 1.0), alpha=0.5, specular=0.0),
    "mirror metal": Material("chrome", (1.0, 1.0, 1.0), metallic=1.0, roughness=0.0),
    "glass": Material("glass", (1.0, 1.0, 1.0), transmission=1.0, roughness=0.0, ior=1.5, specular=0.0),
    "coated white": Material("gloss", (1.0, 1.0, 1.0), roughness=0.0, specular=0.5),
}


def _slab(name, material):
    """A closed 0.8 x 0.8 x 0.2 box, normals outwards, in the furnace's middle."""
    b = box_inside(name, half=1.0, material=material)
    p = np.asarray(b["positions"]) * [0.4, 0.4, 0.1]
    return dict(name=name, positions=p, triangles=np.asarray(b["triangles"])[:, ::-1], material=b["material"])


@pytest.mark.parametrize("name", list(INSIDE))
def test_furnace_with_materials_inside(name):
    """A closed box of albedo 0.5 emitting 1, with an object inside whose material scatters
    without loss (a veil of alpha 0.5 and albedo 1, a mirror, glass, a smooth coated white):
    every texel of the walls and of the object is 2. Paths through the object's lobes, the
    MIS weights of the light they find and transparent shadows must all hold for that."""
    inner = (_slab("thing", 1) if name in ("glass", "mirror metal") else quad("thing", (0, 0, 0), 0.4, material=1))
    sc = from_objects([box_inside("box"), inner], [WALL, INSIDE[name]])
    r = baker.bake(sc, write=False, samples=64, texels_per_unit=6, denoise=False)
    means = []
    for f in r.films:
        m = f.mean()[:, 0]
        se = np.sqrt(f.variance_of_mean()[:, 0])
        z = (m - 2.0) / np.maximum(se, 1e-12)
        assert np.abs(z).max() < 5.0, (name, m[np.abs(z).argmax()], np.abs(z).max())
        means.append((m.mean(), np.sqrt((se ** 2).sum()) / len(m)))
    for mean, se in means:
        assert se < 0.004 and abs(mean - 2.0) < 4 * se + 1e-3, (name, mean, se)


@pytest.mark.parametrize("alpha", [0.3, 0.75])
def test_light_through_a_partly_transparent_sheet(alpha):
    """A black sheet of alpha a far wider than its height over a plane, under a constant white
    world: the plane's texels see the world through it, E/pi = 1 - a. The world's samples
    (transparent shadows) and the bounces that cross the sheet (by chance, 1 - a of them) are
    weighed against each other by MIS, so the result holds only if both do."""
    from baker.scene import World

    sheet = quad("sheet", (0, 0, 1.0), 1000.0, normal_z=-1.0, material=1)
    sc = from_objects([quad("ground", (0, 0, 0), 0.5), sheet],
                      [Material("ground", (0.5, 0.5, 0.5), specular=0.0),
                       Material("veil", (0.0, 0.0, 0.0), alpha=alpha, specular=0.0)],
                      world=World(color=(1.0, 1.0, 1.0)))
    sc = replace(sc, objects=(sc.objects[0], replace(sc.objects[1], bake=False)))
    r = baker.bake(sc, write=False, samples=64, bounces=0, texels_per_unit=16, denoise=False)
    f = r.films[0]
    m, se = f.mean()[:, 0], np.sqrt(f.variance_of_mean()[:, 0])
    assert np.abs((m - (1 - alpha)) / se).max() < 5.0
    assert abs(m.mean() - (1 - alpha)) < 4 * np.sqrt((se ** 2).sum()) / len(m) + 1e-3


@pytest.mark.cycles
@pytest.mark.parametrize("name", ["glass_room", "cutout_fence"])
def test_real_materials_agree_with_cycles(name, tmp_path):
    """Scenes whose light reaches the texels through glass, off a glossy floor and a metal
    sphere (a closed room lit by the sky through a glazed window), and past alpha cut-outs
    (a fence and leaves under the sun): baked at default settings, against Cycles baking the
    same file with its materials unchanged (the validator's texel comparison; texels with no
    diffuse lobe, which Cycles' Diffuse bake leaves 0, are not compared): every object's bias
    within 2 %, the atlas' relative RMSE within 5 %."""
    pytest.importorskip("bpy")
    from conftest import load_script

    from baker.validate import validate

    blend = load_script("make_blend_files").MATERIAL_SCENES[name](tmp_path / f"{name}.blend")
    out = tmp_path / "bake"
    baker.bake(blend, out=out)
    rep = validate(out, spp=128, cameras=False)
    atlas = rep.data["texel"]["atlases"][0]
    biases = {k: o["bias"] for k, o in atlas["objects"].items() if o.get("texels")}
    assert len(biases) >= 3, biases
    assert all(abs(b) <= 0.02 for b in biases.values()), biases
    assert abs(atlas["bias"]) <= 0.02 and atlas["rmse"] <= 0.05, (atlas["bias"], atlas["rmse"])
