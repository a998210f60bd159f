"""Environment maps: mapping, chi-square of importance sampling (real, tiny and sparse maps),
bad maps rejected."""

import numpy as np
import pytest
from scipy import stats

from baker.envmap import Distribution2D, Environment, direction_to_uv, uv_to_direction
from baker.errors import InputError
from baker.scene import World, validate
from _scenes import plane_scene

ALPHA = 1e-4


def env_with(img, rotation=(0.0, 0.0, 0.0), strength=1.0):
    sc = plane_scene(world=World(texture=0, strength=strength, rotation=rotation),
                     textures=(np.asarray(img, np.float32),))
    return Environment(sc)


def test_uv_direction_round_trip():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert np.allclose(uv_to_direction(direction_to_uv(d)), d, atol=1e-9)
    # zenith is the top row (v = 1); +X is the middle of the image (u = 0.5)
    assert np.isclose(direction_to_uv(np.array([[0, 0, 1.0]]))[0, 1], 1.0)
    assert np.allclose(direction_to_uv(np.array([[1.0, 0, 0]])), [[0.5, 0.5]])


def chi2_sphere(env, n=200_000, seed=1, n_t=12, n_p=24):
    """Sample directions, histogram on (cos theta, phi) bins, compare to the integrated pdf."""
    u = np.random.default_rng(seed).random((n, 2))
    d, pdf = env.sample(u)
    assert np.all(pdf > 0) and np.all(np.isfinite(d))
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    assert np.allclose(env.pdf(d), pdf, rtol=1e-6, atol=1e-12)
    th = np.arccos(np.clip(d[:, 2], -1, 1))
    ph = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
    h, _, _ = np.histogram2d(th, ph, bins=[n_t, n_p], range=[[0, np.pi], [0, 2 * np.pi]])
    # expected: integrate env.pdf * sin(theta) over each (theta, phi) bin on a fine grid; the
    # pdf times sin(theta) is piecewise constant over the map's pixels, so this is accurate
    k = 24
    tt = np.linspace(0, np.pi, n_t * k + 1)
    pp = np.linspace(0, 2 * np.pi, n_p * k + 1)
    tm, pm = 0.5 * (tt[1:] + tt[:-1]), 0.5 * (pp[1:] + pp[:-1])
    T, Pp = np.meshgrid(tm, pm, indexing="ij")
    dirs = np.stack([np.sin(T) * np.cos(Pp), np.sin(T) * np.sin(Pp), np.cos(T)], -1).reshape(-1, 3)
    dens = env.pdf(dirs).reshape(T.shape) * np.sin(T) * (tt[1] - tt[0]) * (pp[1] - pp[0])
    exp = dens.reshape(n_t, k, n_p, k).sum(axis=(1, 3)) * n
    assert np.isclose(exp.sum(), n, rtol=1e-2)  # the pdf integrates to 1 (grid quadrature)
    obs, ex = h.ravel(), exp.ravel()
    keep = ex > 5
    assert obs[ex == 0].sum() == 0 or obs[ex == 0].sum() < 1e-4 * n
    if keep.sum() == 1:  # everything in one bin: no degrees of freedom left
        return 1.0 if obs[keep].sum() > (1 - 1e-4) * n else 0.0
    return stats.chisquare(obs[keep], ex[keep] * obs[keep].sum() / ex[keep].sum()).pvalue


def test_chi2_blender_hdri():
    bpy = pytest.importorskip("bpy")
    from pathlib import Path
    folder = Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world"))
    files = sorted(folder.glob("*.exr"))
    assert files, "Blender ships HDRIs"
    import OpenEXR
    with OpenEXR.File(str(files[0])) as f:
        ch = f.channels()
        img = np.asarray(ch["RGB"].pixels if "RGB" in ch else ch["RGBA"].pixels[..., :3], np.float32)
    img = img[::8, ::8]  # keep the test fast; still a real map
    assert chi2_sphere(env_with(img)) > ALPHA


def test_chi2_constant_world():
    sc = plane_scene(world=World(color=(0.2, 0.3, 0.4), strength=2.0))
    env = Environment(sc)
    assert chi2_sphere(env) > ALPHA
    assert np.allclose(env.eval(np.array([[0, 0, 1.0]])), [[0.4, 0.6, 0.8]])


def test_chi2_one_lit_pixel():
    img = np.zeros((8, 16, 3))
    img[2, 5] = 100.0
    env = env_with(img)
    assert chi2_sphere(env, n_t=8, n_p=16) > ALPHA
    d, _ = env.sample(np.random.default_rng(0).random((4000, 2)))
    uv = direction_to_uv(d)
    col, row = (uv[:, 0] * 16).astype(int), ((1 - uv[:, 1]) * 8).astype(int)
    # the bilinear interpolant that eval returns is non-zero up to the centres of the 8 pixels
    # around the lit one; the pdf follows its means over half-pixel sub-cells, so every sample
    # lands where eval > 0, and (3/4)^2 of them inside the lit pixel
    assert np.all(np.abs(col - 5) <= 1) and np.all(np.abs(row - 2) <= 1)
    assert np.all(env.eval(d)[:, 0] > 0)
    centre = np.mean((col == 5) & (row == 2))
    assert abs(centre - 0.75 ** 2) < 0.03


def test_chi2_three_by_two_map():
    img = np.array([[[1, 1, 1], [5, 5, 5], [0, 0, 0]], [[2, 0, 0], [0, 0, 0], [0, 0, 9]]], float)
    assert chi2_sphere(env_with(img), n_t=6, n_p=9) > ALPHA


def test_chi2_rotated_map():
    img = np.zeros((8, 16, 3))
    img[1:3, 3:6] = 1.0
    img[5, 10] = 4.0
    assert chi2_sphere(env_with(img, rotation=(0.3, -0.5, 1.2))) > ALPHA


def test_rotation_moves_lookup():
    img = np.zeros((4, 8, 3))
    img[:, 4] = 1.0  # column around u = 0.5..0.625: direction near +X
    env = env_with(img)
    env_r = env_with(img, rotation=(0.0, 0.0, np.pi / 2))  # Mapping (Point) 90 degrees about Z
    d = uv_to_direction(np.array([[4.5 / 8, 0.5]]))
    rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    assert env.eval(d)[0, 0] > 0.9
    # Cycles looks the map up at R w, so the feature at map direction d shows at w = R^-1 d
    # (measured against Cycles 4.5: tests/test_cycles_lights.py, CYCLES_NOTES.md)
    assert env_r.eval(d @ rz)[0, 0] > 0.9 and env_r.eval(d)[0, 0] < 0.1
    assert env_r.eval(d @ rz.T)[0, 0] < 0.1


def test_all_black_map_is_black_and_never_sampled():
    env = env_with(np.zeros((4, 8, 3)))
    assert env.black
    assert np.all(env.pdf(np.array([[0, 0, 1.0]])) == 0)


def test_distribution_2d_tiny():
    d = Distribution2D(np.array([[0.0, 1.0]]))
    uv, p = d.sample(np.random.default_rng(0).random((100, 2)))
    assert np.all(uv[:, 0] >= 0.5) and np.allclose(p, 2.0)
    assert Distribution2D(np.zeros((2, 2))).empty


@pytest.mark.parametrize("img,code", [
    (np.full((4, 8, 3), np.nan), "E-NAN-ENVMAP"),
    (np.where(np.arange(96).reshape(4, 8, 3) == 7, np.inf, 1.0), "E-NAN-ENVMAP"),
    (np.ones((4, 8)), "E-BAD-ENVMAP"),
    (np.ones((4, 8, 2)), "E-BAD-ENVMAP"),
    (-np.ones((4, 8, 3)), "E-NEGATIVE-ENVMAP"),
])
def test_bad_maps(img, code):
    from dataclasses import replace
    sc = plane_scene(world=World(texture=0))
    sc = replace(sc, textures=(img,))
    with pytest.raises(InputError) as e:
        Environment(sc)
    assert e.value.code == code


def test_negative_fraction_weighs_pixels_by_solid_angle():
    """A uniform map's fraction is the pixel's share of the sphere: a pole-row pixel of a
    2 x 4 map covers (1 - cos 90°) 2 pi / 4 = pi / 2 sr of 4 pi; a value of -a against ones
    elsewhere gives a (pi / 2) / (4 pi - pi / 2)."""
    from baker.envmap import negative_fraction
    img = np.ones((2, 4, 3))
    assert negative_fraction(img) == 0.0
    img[0, 1, 2] = -0.5
    assert negative_fraction(img) == pytest.approx(0.5 * (np.pi / 2) / (4 * np.pi - np.pi / 2))
    img[:, :, 2] = -1.0  # negatives and no positive power in a channel
    assert negative_fraction(img) == np.inf


def _world_scene(img):
    return plane_scene(world=World(texture=0), textures=(np.asarray(img, np.float32),))


def test_negligible_negatives_are_repaired_by_default_and_reported():
    from baker.envmap import NEGLIGIBLE_NEGATIVE, clamp_negative_world, negative_fraction
    img = np.ones((8, 16, 3), np.float32)
    img[3, 5] = [0.5, -1e-3, 0.5]
    img[4, 9] = [-2e-4, 0.5, 0.5]
    frac = negative_fraction(img)
    assert 0 < frac < NEGLIGIBLE_NEGATIVE
    sc, note = clamp_negative_world(_world_scene(img))
    assert note is not None and "2 negative pixel(s)" in note and "lowest -0.001" in note
    assert f"{frac:.2g} of its power" in note and "repaired by default" in note
    fixed = sc.textures[0]
    assert fixed.dtype == np.float32 and fixed.min() == 0.0 and fixed[3, 5, 1] == 0.0
    np.testing.assert_array_equal(fixed[img >= 0], img[img >= 0])
    assert clamp_negative_world(sc) == (sc, None)  # nothing left to repair
    validate(_world_scene(img))  # validation accepts what the repair handles by default
    assert Environment(_world_scene(img)).image.min() == 0.0  # and the map in use has no negative


def test_material_negatives_are_refused_unless_clamp_world():
    from baker.envmap import clamp_negative_world
    img = np.ones((8, 16, 3), np.float32)
    img[2:4, :, 0] = -0.5
    sc = _world_scene(img)
    assert clamp_negative_world(sc) == (sc, None)
    with pytest.raises(InputError) as e:
        validate(sc)
    assert e.value.code == "E-NEGATIVE-ENVMAP"
    msg = e.value.one_line()
    assert "32 negative pixel(s)" in msg and "of its power" in msg and "--clamp-world" in msg
    fixed, note = clamp_negative_world(sc, force=True)
    assert note is not None and "--clamp-world" in note and "32 negative pixel(s)" in note
    assert validate(fixed).textures[0].min() == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_maps_are_refused_even_with_clamp_world(bad):
    from baker.envmap import clamp_negative_world
    img = np.ones((4, 8, 3), np.float32)
    img[1, 1, 1] = bad
    img[2, 2, 2] = -1e-6
    sc, note = clamp_negative_world(_world_scene(img), force=True)
    assert note is None
    with pytest.raises(InputError) as e:
        validate(sc)
    assert e.value.code == "E-NAN-ENVMAP"


def _bake_points(sc, pts, normals, samples=4096, bounces=0):
    from baker.accel import Accel
    from baker.integrators.path import PathIntegrator, PathSettings, SurfacePoints
    from baker.lights import LightSampler

    acc = Accel(sc.positions, sc.triangles, threads=2)
    integ = PathIntegrator(sc, acc, LightSampler(sc), Environment(sc))
    P, N = np.asarray(pts, float), np.asarray(normals, float)
    f = integ.render(len(P), np.arange(len(P)), lambda t, j: SurfacePoints(P[t], N[t], N[t]),
                     PathSettings(samples=samples, bounces=bounces))
    return f.mean(), np.sqrt(f.variance_of_mean())


def hemisphere_quadrature(env, n, k=400):
    """(1/pi) * integral over the hemisphere about n of L cos, on a fine (theta, phi) grid."""
    from baker.sampling import to_world
    t = (np.arange(k) + 0.5) / k * (np.pi / 2)
    ph = (np.arange(2 * k) + 0.5) / (2 * k) * 2 * np.pi
    T, Ph = np.meshgrid(t, ph, indexing="ij")
    loc = np.stack([np.sin(T) * np.cos(Ph), np.sin(T) * np.sin(Ph), np.cos(T)], -1).reshape(-1, 3)
    d = to_world(loc, np.tile(n, (len(loc), 1)))
    w = (np.cos(T) * np.sin(T)).reshape(-1) * (np.pi / 2 / k) * (np.pi / k)
    return (env.eval(d) * w[:, None]).sum(0) / np.pi


def test_constant_world_lights_a_plane():
    from conftest import z_within
    sc = plane_scene(world=World(color=(0.5, 1.0, 2.0), strength=1.5))
    m, se = _bake_points(sc, [[0, 0, 0]], [[0, 0, 1]], samples=1024)
    assert (se[0] < 0.01 * np.array([0.75, 1.5, 3.0])).all(), se[0]  # power guard
    z_within(m[0], se[0] + 1e-9, [0.75, 1.5, 3.0])  # texel = L for an open hemisphere


@pytest.mark.parametrize("rotation", [(0.0, 0.0, 0.0), (0.4, 0.2, 1.0)])
def test_map_world_matches_quadrature(rotation):
    """A sparse, high-contrast map (importance sampling matters) on a tilted receiver."""
    from conftest import z_within
    rng = np.random.default_rng(3)
    img = np.full((16, 32, 3), 0.05)
    img[3, 7] = [200.0, 100.0, 50.0]
    img[5:7, 20:23] = 5.0
    img *= rng.uniform(0.5, 1.5, img.shape)
    sc = plane_scene(world=World(texture=0, strength=1.0, rotation=rotation),
                     textures=(img.astype(np.float32),))
    n = np.array([0.3, -0.2, 1.0])
    n /= np.linalg.norm(n)
    # far from the (10 m) plane, which would hide part of the tilted hemisphere
    m, se = _bake_points(sc, [[500.0, 500.0, 0.01]], [n], samples=8192)
    ref = hemisphere_quadrature(Environment(sc), n)
    # power guard: a standard error below 1 % (a sampler that lost its importance sampling
    # would be noisier and must not pass on a looser Z-test)
    assert (se[0] < 0.01 * ref).all(), se[0] / ref
    z_within(m[0], se[0], ref)
