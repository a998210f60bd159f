"""Light tracing into the lightmap (``--method light``): closed forms, the path tracer, and the
caustic photon map (``--method path+caustics``; the photon maps with final gathering,
``--method photon``, are tests/test_photon_gather.py's).

Every Monte Carlo assertion is a Z-test at fixed seeds with its significance in the comment,
and a power guard (the standard error it can resolve) so that a test cannot pass by being too
noisy to see a bias. A light-traced texel's variance comes from 16 independent photon
batches (`light_bake.BATCHES`): its Z is t-distributed with about 15 degrees of freedom where
the light tracer's noise dominates, so per-texel tail bounds below allow P(|t_15| > 3) ~ 0.9 %.
"""

import numpy as np
import pytest

import baker
from baker.scene import Light, Material, from_objects

from _scenes import box_inside, mat4, quad, rect_form_factor
from conftest import CORNELL_OBJ

P = 400.0  # area light power (W)
SIZE, HEIGHT = 0.5, 1.0  # its side and height over the plane


def _rect_ff(px, py, x0, x1, y0, y1, d):
    """Form factor from points (px, py) of a plane to a parallel rectangle [x0,x1] x [y0,y1] at
    height d (facing it): four corner rectangles with signs."""
    def f(a, b):
        return np.sign(a) * np.sign(b) * rect_form_factor(np.abs(a), np.abs(b), d)

    return f(x1 - px, y1 - py) - f(x0 - px, y1 - py) - f(x1 - px, y0 - py) + f(x0 - px, y0 - py)


def _area_light_plane():
    return from_objects([quad("plane", (0, 0, 0), 1.0)], [Material("grey", (0.8, 0.8, 0.8))],
                        lights=(Light("panel", "AREA", (1, 1, 1), P, mat4([0.2, -0.1, HEIGHT]), size=SIZE),))


def _inner(tx):
    """Valid texels whose footprint lies inside one triangle (no edge: the closed form at the
    centre is the footprint mean to ~1e-5 here, the irradiance's curvature over 3 cm)."""
    v = tx.valid
    return (tx.coverage[v] > 0.999) & tx.center_inside[v]


def test_area_light_over_plane_closed_form_and_path():
    """A square area light over a plane, direct light: the light-traced texels against the
    closed form L F (F the rectangle's form factor) and against the path tracer.

    Statistic: the mean relative error over the inner texels, Z against its standard error
    from the texels' variances (independent texels), |Z| < 4 (two-sided, 6e-5). Power: that
    standard error is below 0.5 % of the mean, so a 2 % bias would show at Z > 4."""
    sc = _area_light_plane()
    kw = dict(write=False, bounces=0, texels_per_unit=16, denoise=False)
    lt = baker.bake(sc, method="light", samples=512, seed=3, **kw)
    tx, f = lt.texels[0], lt.films[0]
    inner = _inner(tx)
    pos = tx.position[tx.valid].astype(np.float64)
    L = P / (np.pi * SIZE ** 2)
    h = SIZE / 2
    expected = L * _rect_ff(pos[:, 0], pos[:, 1], 0.2 - h, 0.2 + h, -0.1 - h, -0.1 + h, HEIGHT)
    m, var = f.mean()[inner, 0], f.variance_of_mean()[inner, 0]
    e = expected[inner]
    rel = m / e - 1
    se = np.sqrt(np.sum(var / e ** 2)) / len(e)
    assert inner.sum() > 800
    assert se < 0.005, f"power: standard error {se:.4f}"
    assert abs(rel.mean()) < 4 * se, f"light tracing vs closed form: {rel.mean():+.4f} +- {se:.4f}"
    # per texel: few |Z| > 3 (t_15 tail ~0.9 %; a 10 % texel bias gives ~30 %)
    z = (m - e) / np.sqrt(np.maximum(var, 1e-30))
    assert np.mean(np.abs(z) > 3) < 0.03

    # the path tracer on the same texels: the totals agree at |Z| < 4
    pt = baker.bake(sc, method="path", samples=16, seed=4, **kw)
    fp = pt.films[0]
    d = f.mean()[:, 0] - fp.mean()[:, 0]
    s2 = f.variance_of_mean()[:, 0] + fp.variance_of_mean()[:, 0]
    total = fp.mean()[:, 0].sum()
    assert np.sqrt(s2.sum()) < 0.005 * total  # power
    assert abs(d.sum()) < 4 * np.sqrt(s2.sum()), f"light - path: {d.sum() / total:+.4f}"


def test_furnace():
    """A closed box of albedo 0.5 emitting 1 everywhere: every texel is Le / (1 - rho) = 2,
    crease texels included (each texel region's own area divides its flux). The mean over the
    texels at |Z| < 4 with its standard error below 0.5 % (power), and per texel few |Z| > 3."""
    sc = from_objects([box_inside("box")], [Material("m", (0.5, 0.5, 0.5), emission=(1, 1, 1))])
    r = baker.bake(sc, write=False, method="light", samples=256, texels_per_unit=8, denoise=False, seed=5)
    f = r.films[0]
    m, var = f.mean()[:, 0], f.variance_of_mean()[:, 0]
    se = np.sqrt(var.sum()) / len(m)
    assert se < 0.005 * 2.0
    assert abs(m.mean() - 2.0) < 4 * se, f"furnace: {m.mean():.4f} +- {se:.4f}"
    z = (m - 2.0) / np.sqrt(np.maximum(var, 1e-30))
    assert np.mean(np.abs(z) > 3) < 0.03, f"{np.mean(np.abs(z) > 3):.3f} of texels at |Z| > 3"


def test_cornell_box_agrees_with_the_path_tracer():
    """The bundled Cornell box (every bounce): light tracing and the path tracer texel for
    texel. z = (light - path) / sqrt(var_light + var_path) per texel: the share with |z| > 3
    stays below 2 % (normal: 0.27 %, t_15: 0.9 %; the light tracer's areas off by 10 % give
    ~9 %), chi^2 / n below 1.5, and the totals agree at |Z| < 4 with a standard error below 1 %
    of the total (power)."""
    kw = dict(write=False, texels_per_unit=8, denoise=False)
    lt = baker.bake(CORNELL_OBJ, method="light", samples=256, seed=1, **kw)
    pt = baker.bake(CORNELL_OBJ, method="path", samples=128, seed=2, **kw)
    fl, fp = lt.films[0], pt.films[0]
    d = fl.mean() - fp.mean()
    s2 = fl.variance_of_mean() + fp.variance_of_mean()
    ok = (s2 > 0).all(axis=1)
    z = d[ok] / np.sqrt(s2[ok])
    assert ok.mean() > 0.98
    assert np.mean(np.abs(z) > 3) < 0.02, f"{np.mean(np.abs(z) > 3):.4f} of texels at |z| > 3"
    assert np.mean(z ** 2) < 1.5
    total, se = fp.mean().sum(axis=0), np.sqrt(s2.sum(axis=0))
    assert np.all(se < 0.01 * total)
    assert np.all(np.abs(d.sum(axis=0)) < 4 * se), f"light - path: {d.sum(axis=0) / total}"


@pytest.mark.parametrize("method", ["light", "path+caustics"])
def test_same_bytes_whatever_the_threads(method):
    """Light tracing and the caustic photons are deterministic per seed, whatever --threads;
    another seed differs (the mirror scene below: diffuse and specular bounces)."""
    kw = dict(write=False, method=method, samples=8, texels_per_unit=8, denoise=False)
    a = baker.bake(_mirror_scene(), threads=1, **kw)
    b = baker.bake(_mirror_scene(), threads=2, **kw)
    c = baker.bake(_mirror_scene(), threads=2, seed=1, **kw)
    assert np.array_equal(a.lightmaps[0], b.lightmaps[0])
    assert not np.array_equal(a.lightmaps[0], c.lightmaps[0])


@pytest.mark.parametrize("kind", ["SUN", "POINT", "SPOT"])
def test_analytic_lights_against_the_path_tracer(kind):
    """Suns (a distant disc source), sphere lights and spots: light tracing's direct light over a
    plane agrees with the path tracer's in total (|Z| < 4; standard error below 1.5 %)."""
    lights = {"SUN": Light("s", "SUN", (1, 1, 1), 3.0, mat4([0, 0, 3], _tilt(0.4)), angle=0.1),
              "POINT": Light("p", "POINT", (1, 1, 1), 200.0, mat4([0.2, 0, 0.8]), radius=0.1,
                             soft_falloff=False),
              "SPOT": Light("p", "SPOT", (1, 1, 1), 300.0, mat4([0.2, 0, 0.8], _tilt(0.3)), radius=0.0,
                            spot_size=1.2, spot_blend=0.3)}
    sc = from_objects([quad("plane", (0, 0, 0), 1.0)], [Material("grey")], lights=(lights[kind],))
    kw = dict(write=False, bounces=0, texels_per_unit=12, denoise=False)
    fl = baker.bake(sc, method="light", samples=256, seed=7, **kw).films[0]
    fp = baker.bake(sc, method="path", samples=16, seed=8, **kw).films[0]
    d = fl.mean()[:, 0] - fp.mean()[:, 0]
    se = np.sqrt((fl.variance_of_mean()[:, 0] + fp.variance_of_mean()[:, 0]).sum())
    total = fp.mean()[:, 0].sum()
    assert se < 0.015 * total
    assert abs(d.sum()) < 4 * se, f"{kind}: light - path = {d.sum() / total:+.4f} (+- {se / total:.4f})"


def _tilt(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


# ----------------------------------------------------------------------------- caustic photons

BULB, MIRROR_Z, MIRROR_HALF = np.array([0.1, 0.0, 0.5]), 1.0, 0.2


def _mirror_scene():
    """A point light between a floor and a small mirror above it (metal, roughness 0, base 1:
    reflectance 1 at every angle): the floor's caustic is the bulb's mirror image at
    z = 2 MIRROR_Z - z_bulb, seen through the mirror's square."""
    mats = [Material("grey", (0.8, 0.8, 0.8)), Material("mirror", (1, 1, 1), metallic=1.0, roughness=0.0)]
    return from_objects([quad("floor", (0, 0, 0), 1.0), quad("mirror", (0, 0, MIRROR_Z), MIRROR_HALF, normal_z=-1,
                                                             material=1)],
                        mats, lights=(Light("bulb", "POINT", (1, 1, 1), 300.0, mat4(BULB), radius=0.0),))


def _mirror_closed_form(pos):
    """Direct and caustic texel values (E / pi) at floor points pos (N,3), and each point's
    distance from the caustic's edge in mirror-plane metres (> 0 inside)."""
    intensity = 300.0 / (4 * np.pi)

    def point(src):
        d = src - pos
        r = np.linalg.norm(d, axis=1)
        return intensity * d[:, 2] / r ** 3 / np.pi

    image = BULB * [1, 1, -1] + [0, 0, 2 * MIRROR_Z]
    t = (image[2] - MIRROR_Z) / (image[2] - pos[:, 2])
    m = image + (pos - image) * t[:, None]
    edge = np.minimum(MIRROR_HALF - np.abs(m[:, 0]), MIRROR_HALF - np.abs(m[:, 1]))
    return point(BULB), point(image) * (edge > 0), edge


def _at_gather_points(r, tx):
    """The closed-form caustic of each valid texel averaged over the photon map's 4 gather
    points in its footprint (`photon_bake.GATHER_JITTER`): what the map converges to."""
    from baker.integrators.photon_bake import GATHER_JITTER
    from baker.raster import sample_points

    sub = tx.take(np.flatnonzero(tx.valid))
    g = len(GATHER_JITTER)
    rows = np.repeat(np.arange(len(sub)), g)
    pos, _, _ = sample_points(r.scene, r.atlas, sub.take(rows), np.tile(GATHER_JITTER, (len(sub), 1)))
    return _mirror_closed_form(pos.astype(np.float64))[1].reshape(-1, g).mean(axis=1)


def test_caustic_photons_count_once_and_their_bias_shrinks():
    """--method path+caustics at one bounce: the path tracer gives the direct light (it never finds a
    point light through a mirror), the caustic photon map the mirror's caustic. Against the
    closed form, averaged over the map's gather points in each footprint (the estimate's
    limit), on the floor's inner texels:

    - over the caustic, the total's relative error: the path tracer alone misses the caustic
      (-100 %), photons counted twice would give +100 %; with the photons it is within 4
      standard errors, the standard error below 1.5 % (power), at 1024 photons per texel;
    - the density estimate's bias: the K-nearest disc blurs the caustic's sharp edge, so the
      texels just outside it (within 2 texels; closed form 0) get light, as a share of the
      caustic just inside. Significant at 64 photons per texel (Z > 4) and shrinking with the
      radius, as photons^-1/4: at 1024 (radius / 2) at most 0.65 of it, the difference at Z > 4."""
    sc = _mirror_scene()
    kw = dict(write=False, bounces=1, texels_per_unit=16, denoise=False)
    out = {}
    for method, samples in (("path", 16), ("path+caustics", 64), ("path+caustics", 1024)):
        r = baker.bake(sc, method=method, samples=samples, seed=11, **kw)
        tx, f = r.texels[0], r.films[0]
        v = tx.valid
        floor = (sc.tri_object[tx.triangle[v]] == 0) & (tx.coverage[v] > 0.999)
        direct, _, edge = _mirror_closed_form(tx.position[v].astype(np.float64))
        caustic = _at_gather_points(r, tx)
        err, var = f.mean()[:, 0] - direct - caustic, f.variance_of_mean()[:, 0]
        c = floor & (caustic > 0)
        band = 3 * edge  # metres from the edge on the floor (the mirror image magnifies 3 x)
        inside, outside = c & (band < 2 / 16), floor & (caustic == 0) & (band > -2 / 16)
        ref = caustic[inside].sum()
        out[method, samples] = (err[c].sum() / caustic[c].sum(), np.sqrt(var[c].sum()) / caustic[c].sum(),
                                err[outside].sum() / ref, np.sqrt(var[outside].sum()) / ref)
    assert out["path", 16][0] < -0.95  # the path tracer cannot see the bulb in the mirror
    (_, _, b0, s0), (t1, ts1, b1, s1) = out["path+caustics", 64], out["path+caustics", 1024]
    assert abs(t1) < 4 * ts1, f"caustic at 1024 photons per texel: {t1:+.4f} +- {ts1:.4f}"
    assert ts1 < 0.015  # power
    assert b0 > 4 * s0, f"the blur at 64 photons per texel: {b0:+.4f} +- {s0:.4f}"
    assert b1 < 0.65 * b0 and b0 - b1 > 4 * np.hypot(s0, s1), (b0, b1)


def _slab_scene():
    """A 1 x 1 m glass slab, 4 cm thick, 0.5 m over a floor, under a sun at normal incidence."""
    b = box_inside("slab", material=1)
    slab = dict(name="slab", positions=np.asarray(b["positions"], float) * [0.5, 0.5, 0.02] + [0, 0, 0.5],
                triangles=np.asarray(b["triangles"])[:, ::-1], material=[1] * 12)  # faces out
    mats = [Material("grey", (0.8, 0.8, 0.8)), Material("glass", (1, 1, 1), transmission=1.0, roughness=0.0, ior=1.5)]
    return from_objects([quad("floor", (0, 0, 0), 1.0), slab], mats,
                        lights=(Light("sun", "SUN", (1, 1, 1), 2.0, mat4([0, 0, 3])),))


def test_sun_through_a_glass_slab():
    """Sunlight through a smooth glass slab at normal incidence, two bounces: the floor under it
    gets S (1 - F)^2 / pi (F = 0.04, Fresnel's at ior 1.5; the paths with internal reflections
    need four bounces) plus what the path tracer finds there itself (light off the sunlit floor
    through the slab). The path tracer alone cannot find the sun through the glass. Light
    tracing, the path tracer plus caustic photons, and the photon maps (the caustic map, and
    the floor's light through the slab by final gathering) against that: mean over the texels
    under the slab at |Z| < 4, standard error below 1.5 % (power; F = 0 would be +8.5 %)."""
    sc = _slab_scene()
    kw = dict(write=False, bounces=2, texels_per_unit=12, denoise=False)
    res = {m: baker.bake(sc, method=m, samples=s, seed=13, **kw) for m, s in (("path", 64), ("light", 256),
                                                                               ("path+caustics", 128),
                                                                               ("photon", 128))}
    tx = res["path"].texels[0]
    v = tx.valid
    pos = tx.position[v]
    under = ((sc.tri_object[tx.triangle[v]] == 0) & (tx.coverage[v] > 0.999)
             & (np.abs(pos[:, 0]) < 0.45) & (np.abs(pos[:, 1]) < 0.45))
    caustic = 2.0 * (1 - 0.04) ** 2 / np.pi

    def stats(m):
        f = res[m].films[0]
        var = f.sum_variance(under)[0] if hasattr(f, "sum_variance") else f.variance_of_mean()[under, 0].sum()
        return f.mean()[under, 0].mean(), np.sqrt(var) / under.sum()  # sum_variance: the maps' shared noise

    p, sp = stats("path")
    assert p < 0.05 * caustic
    for m in ("light", "path+caustics", "photon"):
        x, sx = stats(m)
        se = np.hypot(sx, sp)
        assert se < 0.015 * caustic
        assert abs(x - p - caustic) < 4 * se, f"{m}: {x:.4f} vs {p + caustic:.4f} +- {se:.4f}"
