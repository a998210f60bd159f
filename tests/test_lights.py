"""Direct light from every Blender light type and emissive triangles, against closed forms.

Texel convention: texel = (1/pi) * integral of L_i cos = E / pi.
"""

import numpy as np
import pytest

from baker.accel import Accel
from baker.envmap import Environment
from baker.integrators.fast_path import FastPathIntegrator
from baker.integrators.path import PathIntegrator, PathSettings, SurfacePoints
from baker.lights import LightSampler
from baker.scene import Light, Material

from _scenes import box_inside, centred_rect_ff, mat4, plane_scene, quad
from conftest import z_within

P = 1000.0


def z_powered(estimate, stderr, expected, rel=0.01):
    """``z_within`` with a power guard: the standard error (from the estimator's own variance)
    must be below ``rel`` (1 %) of the expected value, so a change that adds noise cannot make
    the Z-test looser (it fails here instead; add samples to the test if that is intended)."""
    se, ex = np.asarray(stderr, float), np.abs(np.asarray(expected, float))
    assert np.all(se < rel * ex), f"standard error {se} not below {rel:.0%} of {ex}: the Z-test has no power"
    z_within(estimate, stderr, expected)


INTEGRATOR = {"cls": PathIntegrator}


@pytest.fixture(autouse=True, params=[PathIntegrator, FastPathIntegrator], ids=["numpy", "compiled"])
def integrator(request):
    """Every closed-form test runs on the numpy reference and on the compiled kernels."""
    INTEGRATOR["cls"] = request.param
    yield request.param


def estimate(scene, points, normals=None, samples=256, bounces=0, seed=0, strategy="local"):
    accel = Accel(scene.positions, scene.triangles, threads=2)
    integ = INTEGRATOR["cls"](scene, accel, LightSampler(scene, strategy), Environment(scene))
    pts = np.asarray(points, float)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1)) if normals is None else np.asarray(normals, float)
    film = integ.render(len(pts), np.arange(len(pts)), lambda t, j: SurfacePoints(pts[t], nrm[t], nrm[t]),
                        PathSettings(samples=samples, bounces=bounces, seed=seed))
    return film.mean(), np.sqrt(film.variance_of_mean())


def test_point_light_inverse_square_cosine():
    """E = I cos(theta) / d^2 with I = P / (4 pi): exact for a point light (no noise)."""
    sc = plane_scene([Light("p", "POINT", (1, 1, 1), P, mat4([0, 0, 1.0]), radius=0.0)])
    pts = np.array([[0, 0, 0], [1, 0, 0], [0.5, -2, 0], [3, 3, 0]], float)
    m, _ = estimate(sc, pts, samples=4)
    d = np.linalg.norm(pts - [0, 0, 1], axis=1)
    cos = 1.0 / d
    expected = P / (4 * np.pi) * cos / d ** 2 / np.pi
    assert np.allclose(m[:, 0], expected, rtol=1e-5)
    assert abs(m[0, 0] - 25.330) < 0.01  # CYCLES_FACTS: 25.328


def test_point_light_colour_scales_channels():
    sc = plane_scene([Light("p", "POINT", (1.0, 0.5, 0.25), P, mat4([0, 0, 2.0]))])
    m, _ = estimate(sc, [[0, 0, 0]], samples=2)
    assert np.allclose(m[0] / m[0, 0], [1, 0.5, 0.25])


def test_soft_point_light_is_a_disk_facing_the_point():
    """Cycles' soft-falloff point light of radius r: on-axis E = P / (4 pi (d^2 + r^2))."""
    r = 0.5
    sc = plane_scene([Light("p", "POINT", (1, 1, 1), P, mat4([0, 0, 1.0]), radius=r)])
    m, se = estimate(sc, [[0, 0, 0]], samples=4096)
    z_powered(m[0, 0], se[0, 0], P / (4 * np.pi ** 2 * (1 + r * r)))
    assert abs(m[0, 0] - 20.26) < 0.1  # CYCLES_FACTS


def test_sphere_light_matches_point_when_above_horizon():
    """A uniform sphere of radius r acts as a point of the same power when fully visible."""
    sc = plane_scene([Light("p", "POINT", (1, 1, 1), P, mat4([0, 0, 1.0]), radius=0.5,
                            soft_falloff=False)])
    pts = [[0, 0, 0], [0.4, 0.3, 0]]
    m, se = estimate(sc, pts, samples=4096)
    d = np.linalg.norm(np.array(pts) - [0, 0, 1], axis=1)
    z_powered(m[:, 0], se[:, 0], P / (4 * np.pi ** 2) * (1 / d) / d ** 2)


def test_spot_light_cone_and_blend():
    size, blend = np.radians(60), 0.3
    sc = plane_scene([Light("s", "SPOT", (1, 1, 1), P, mat4([0, 0, 1.0]), spot_size=size, spot_blend=blend)])
    ch = np.cos(size / 2)
    # a point at the cone's centre, one in the blend band, one outside
    ang = np.array([0.0, np.arccos(ch + 0.5 * (1 - ch) * blend), size / 2 + 0.1])
    pts = np.column_stack([np.tan(ang), np.zeros(3), np.zeros(3)])
    m, _ = estimate(sc, pts, samples=4)
    d = np.sqrt(1 + pts[:, 0] ** 2)
    point = P / (4 * np.pi ** 2) * (1 / d) / d ** 2
    x = 0.5
    assert np.isclose(m[0, 0], point[0], rtol=1e-5)
    assert np.isclose(m[1, 0], point[1] * (3 * x * x - 2 * x ** 3), rtol=1e-4)
    assert m[2, 0] == 0.0


@pytest.mark.parametrize("angle", [0.0, np.radians(10)])
def test_sun_irradiance(angle):
    """Sun strength S is irradiance at normal incidence: texel = S cos / pi."""
    tilt = np.radians(30)
    rot = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    sc = plane_scene([Light("sun", "SUN", (1, 1, 1), 3.0, mat4([0, 0, 5.0], rot), angle=angle)])
    m, se = estimate(sc, [[0, 0, 0]], samples=4096)
    expected = 3.0 * np.cos(tilt) / np.pi
    if angle == 0:
        assert np.isclose(m[0, 0], expected, rtol=1e-6)
    else:  # a cap of half-angle a above the horizon: E = L pi sin^2(a) cos(tilt) = S cos(tilt)
        z_powered(m[0, 0], se[0, 0], expected)


@pytest.mark.parametrize("shape,sx,sy", [("SQUARE", 0.6, 0.6), ("RECTANGLE", 0.8, 0.3),
                                          ("DISK", 0.7, 0.7), ("ELLIPSE", 0.9, 0.4)])
def test_area_light_on_axis(shape, sx, sy):
    """One-sided Lambertian area light, L = P / (pi A), parallel to the receiver at d = 1."""
    sc = plane_scene([Light("a", "AREA", (1, 1, 1), P, mat4([0, 0, 1.0]), shape=shape, size=sx, size_y=sy)])
    m, se = estimate(sc, [[0, 0, 0]], samples=8192)
    if shape in ("SQUARE", "RECTANGLE"):
        A = sx * sy
        F = centred_rect_ff(sx, sy, 1.0)
    elif shape == "DISK":
        R = sx / 2
        A = np.pi * R * R
        F = R * R / (R * R + 1)
    else:  # ellipse on axis: integrate numerically in polar coordinates of the ellipse
        a, b = sx / 2, sy / 2
        A = np.pi * a * b
        t = np.linspace(0, 2 * np.pi, 20001)[:-1]
        # parallel emitter at d = 1: F = (1/pi) int d^2/(d^2+rho^2)^2 dA = mean_phi R^2/(1+R^2)
        rmax = a * b / np.sqrt((b * np.cos(t)) ** 2 + (a * np.sin(t)) ** 2)
        F = np.mean(rmax ** 2 / (1 + rmax ** 2))
    L = P / (np.pi * A)
    z_powered(m[0, 0], se[0, 0], L * F)  # texel = E / pi = L F


def test_area_light_is_one_sided():
    flip = np.diag([1.0, -1.0, -1.0])  # -Z now points up: the light faces away from the plane
    sc = plane_scene([Light("a", "AREA", (1, 1, 1), P, mat4([0, 0, 1.0], flip), size=0.5)])
    m, _ = estimate(sc, [[0, 0, 0]], samples=64)
    assert m[0, 0] == 0.0


@pytest.mark.parametrize("facing,height", [(-1.0, 1.0), (1.0, 1.0), (-1.0, 0.2), (-1.0, 3.0)])
def test_emissive_quad_two_sided(facing, height):
    """An emissive square of radiance Le at a height h gives texel = Le F, from either side;
    its triangles are sampled by solid angle from near (h = 0.2, 1: closer than 4 x the square
    root of their area) and by area from afar (h = 3)."""
    from baker.sampling import SOLID_ANGLE_NEAR

    Le, half = 5.0, 0.25
    em = quad("emitter", (0, 0, height), half, normal_z=facing, material=1)
    sc = plane_scene(extra=[em], materials=[Material("grey"), Material("glow", emission=(Le, Le, Le))])
    near = height ** 2 < SOLID_ANGLE_NEAR * 0.5 * (2 * half) ** 2
    assert near == (height < 2)
    m, se = estimate(sc, [[0, 0, 0]], samples=8192)
    z_powered(m[0, 0], se[0, 0], Le * centred_rect_ff(2 * half, 2 * half, height))
    assert se[0, 0] < 0.01 * m[0, 0]  # both ways, a few per cent per sample


def test_light_selection_power_and_uniform_agree():
    lights = [Light("p", "POINT", (1, 1, 1), P, mat4([0, 0, 1.0]), radius=0.2),
              Light("a", "AREA", (1, 1, 1), 50.0, mat4([1, 0, 1.0]), size=0.5)]
    sc = plane_scene(lights)
    both, se = estimate(sc, [[0.2, 0, 0]], samples=8192)
    parts = [estimate(plane_scene([light]), [[0.2, 0, 0]], samples=8192) for light in lights]
    total = sum(p[0][0, 0] for p in parts)
    total_se = np.sqrt(sum(p[1][0, 0] ** 2 for p in parts) + se[0, 0] ** 2)
    z_powered(both[0, 0], total_se, total)
    assert np.isclose(LightSampler(sc).pmf.sum(), 1.0)
    uni = LightSampler(sc, strategy="uniform")
    assert np.allclose(uni.pmf, 0.5)


def test_local_light_selection_agrees_with_selection_by_power():
    """Local selection (the default: each light weighed by its irradiance at the point, the
    emissive triangles as one group) estimates what selection by power does, for every kind of
    light and an emissive quad, on surfaces facing several ways, with one bounce so that the
    quad found by bounce rays is MIS-weighted with the point-dependent selection pdf."""
    rot = np.array([[1, 0, 0], [0, np.cos(2.5), -np.sin(2.5)], [0, np.sin(2.5), np.cos(2.5)]])
    lights = [Light("p", "POINT", (1, 0.8, 0.6), 200.0, mat4([0.5, 0.3, 1.0]), radius=0.1),
              Light("s", "SPOT", (1, 1, 1), 300.0, mat4([-0.6, 0, 1.2]), spot_size=1.2, spot_blend=0.3),
              Light("sun", "SUN", (1, 1, 1), 3.0, mat4([0, 0, 5.0], rot), angle=0.05),
              Light("a", "AREA", (0.6, 0.8, 1), 150.0, mat4([0, -0.7, 0.9]), size=0.4)]
    glow = quad("glow", (0.8, -0.6, 0.4), 0.15, normal_z=-1, material=1)
    sc = plane_scene(lights, extra=[glow], materials=[Material("grey"), Material("e", emission=(8, 8, 8))])
    assert LightSampler(sc).local and not LightSampler(sc, "power").local
    pts = [[0.2, 0, 0], [-0.5, 0.1, 0], [0.7, -0.5, 0.05], [0, -0.6, 0.3]]
    nrm = [[0, 0, 1.0], [0.6, 0, 0.8], [0, 0, 1.0], [0, -0.6, 0.8]]
    kw = dict(normals=nrm, samples=4096, bounces=1)
    loc, se_l = estimate(sc, pts, **kw)
    pw, se_p = estimate(sc, pts, strategy="power", seed=1, **kw)
    assert (loc > 0).all()
    for c in range(3):
        z_powered(loc[:, c], np.sqrt(se_l[:, c] ** 2 + se_p[:, c] ** 2), pw[:, c])


def test_first_vertex_samples_every_light_unbiased_and_cleaner(monkeypatch):
    """Every analytic light sampled at the first vertex (the default for up to ALL_LIGHTS_MAX)
    estimates what one selected sample does -- with an emissive quad (which the selected sample
    keeps, MIS-weighted) and one bounce -- and, under a sun and an area light with a blocker
    casting both shadows, with a fraction of the variance (standard errors 50-60 % of the
    single sample's)."""
    import baker.integrators.path as PM

    rot = np.array([[1, 0, 0], [0, np.cos(2.6), -np.sin(2.6)], [0, np.sin(2.6), np.cos(2.6)]])
    lights = [Light("sun", "SUN", (1, 1, 0.9), 3.0, mat4([0, 0, 5.0], rot), angle=0.05),
              Light("a", "AREA", (0.6, 0.8, 1), 150.0, mat4([0, -0.3, 1.2]), size=0.8),
              Light("p", "POINT", (1, 0.8, 0.6), 100.0, mat4([0.5, 0.3, 1.0]), radius=0.1)]
    glow = quad("glow", (0.8, -0.6, 0.4), 0.15, normal_z=-1, material=1)
    blocker = quad("blocker", (0.0, 0.1, 0.3), 0.12, material=0)
    sc = plane_scene(lights, extra=[glow, blocker],
                     materials=[Material("grey"), Material("e", emission=(8, 8, 8))])
    pts = [[0.2, 0, 0], [-0.1, 0.2, 0], [0.05, 0.05, 0], [0, -0.6, 0.3]]
    kw = dict(samples=40960, bounces=1)  # the shadowed points need it for a 1 % standard error
    every, se_e = estimate(sc, pts, **kw)
    monkeypatch.setattr(PM, "ALL_LIGHTS_MAX", 0)
    one, se_o = estimate(sc, pts, seed=1, **kw)
    for c in range(3):
        z_powered(every[:, c], np.sqrt(se_e[:, c] ** 2 + se_o[:, c] ** 2), one[:, c])
    assert (se_e[:3, 0] < 0.8 * se_o[:3, 0]).all(), (se_e[:, 0], se_o[:, 0])


def test_which_first_vertices_sample_every_light(monkeypatch):
    import baker.integrators.path as PM

    def n_all(lights, extra=(), mats=None):
        sc = plane_scene(lights, extra=extra, materials=mats)
        return PathIntegrator(sc, Accel(sc.positions, sc.triangles, threads=1), LightSampler(sc),
                              Environment(sc)).all_lights()

    pt = [Light(f"p{i}", "POINT", (1, 1, 1), 10.0, mat4([i, 0, 1.0])) for i in range(9)]
    glow = [quad("glow", (0, 0, 1.0), 0.1, normal_z=-1, material=1)]
    mats = [Material("grey"), Material("e", emission=(1, 1, 1))]
    assert n_all(pt[:1]) == 0  # one light: its sample is the selection's
    assert n_all(pt[:2]) == 2 and n_all(pt[:8]) == 8
    assert n_all(pt[:9]) == 0  # many lights: selection
    assert n_all(pt[:1], glow, mats) == 1  # a light beside emissive triangles
    assert n_all([], glow, mats) == 0
    monkeypatch.setattr(PM, "ALL_LIGHTS_MAX", 0)
    assert n_all(pt[:2]) == 0


def test_occluder_casts_a_shadow():
    blocker = quad("blocker", (0, 0, 0.5), 0.2, material=0)
    sc = plane_scene([Light("p", "POINT", (1, 1, 1), P, mat4([0, 0, 1.0]))], extra=[blocker])
    m, _ = estimate(sc, [[0, 0, 0], [1.5, 0, 0]], samples=4)
    assert m[0, 0] == 0.0 and m[1, 0] > 0


def test_furnace():
    """Closed box, albedo rho, uniform emission Le everywhere: every texel = Le / (1 - rho)."""
    rho, Le = 0.5, 1.0
    sc = __import__("baker.scene", fromlist=["from_objects"]).from_objects(
        [box_inside("box")], [Material("m", (rho, rho, rho), emission=(Le, Le, Le))])
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.9, 0.9, 16), rng.uniform(-0.9, 0.9, 16), np.full(16, -1.0)])
    m, se = estimate(sc, pts, samples=1024, bounces=64)
    z_powered(m.mean(), np.sqrt((se ** 2).mean() / se.size), Le / (1 - rho))
    assert np.all(np.abs(m - 2.0) < 6 * se + 1e-9)


def test_textured_albedo_at_bounces():
    """A floor of albedo 1 lit by a sun; the ceiling texel above gets the floor's light times
    the floor's texture. Halving the texture halves the ceiling's indirect light."""

    sun = Light("sun", "SUN", (1, 1, 1), 1.0, mat4([0, 0, 5.0]))
    floor = quad("floor", (0, 0, 0), 50.0, material=0)
    floor["corner_uvs"] = np.zeros((2, 3, 2))
    ceil_pts = [[0, 0, 1.0]]
    down = [[0, 0, -1.0]]
    res = []
    for value in (1.0, 0.5):
        tex = np.full((2, 2, 3), value, np.float32)
        sc = __import__("baker.scene", fromlist=["from_objects"]).from_objects(
            [floor], [Material("tex", (1, 1, 1), base_color_texture=0)], lights=(sun,), textures=(tex,))
        res.append(estimate(sc, ceil_pts, normals=down, samples=4096, bounces=1))
    # ceiling (facing down) sees an infinite floor of radiance rho * S / pi: texel = rho S / pi
    for (m, se), rho in zip(res, (1.0, 0.5)):
        z_powered(m[0, 0], se[0, 0], rho / np.pi)


def test_grazing_shadow_rays_reach_the_emitter():
    """A ceiling point 1 cm above the back of an emissive quad, 0.28 m to the side: every shadow
    ray meets the emitter at ~2 degrees. The origin offset must not make it hit the emitter's
    plane early (that once lost 99 % of this light)."""
    from baker.scene import from_objects

    Le = 10.0
    em = quad("emitter", (0, 0, 0.0), 0.2, normal_z=-1.0, material=1)
    ceiling = quad("ceiling", (0, 0, 0.01), 2.0, normal_z=-1.0, material=0)
    sc = from_objects([ceiling, em], [Material("grey"), Material("glow", emission=(Le, Le, Le))])
    p = np.array([[0.0, 0.48, 0.01]])
    m, se = estimate(sc, p, normals=[[0, 0, -1.0]], samples=8192)
    k = 400
    g = (np.arange(k) + 0.5) / k * 0.4 - 0.2
    X, Y = np.meshgrid(g, g)
    q = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    v = q - p
    d = np.linalg.norm(v, axis=1)
    w = v / d[:, None]
    ref = Le * (np.maximum(-w[:, 2], 0) * np.abs(w[:, 2]) / d ** 2).sum() * (0.4 / k) ** 2 / np.pi
    z_powered(m[0, 0], se[0, 0] + 1e-3 * ref, ref)


def test_light_selection_setting_reaches_the_sampler_and_is_checked(monkeypatch):
    """--light-selection / BakeSettings.light_selection picks the LightSampler strategy (the
    manifest records it; every strategy estimates the same lightmap); a bad name is refused.
    (First vertices sample every light here, so the selection is measured with that off.)"""
    import baker
    import baker.integrators.path as PM
    from baker.cli import _parser
    from baker.errors import SettingsError

    monkeypatch.setattr(PM, "ALL_LIGHTS_MAX", 0)

    assert _parser().parse_args(["bake"]).light_selection == "local"
    assert _parser().parse_args(["bake", "--light-selection", "power"]).light_selection == "power"
    sc = plane_scene([Light("p", "POINT", (1, 1, 1), P, mat4([0, 0, 1.0])),
                      Light("a", "AREA", (1, 1, 1), 200.0, mat4([1.5, 0, 1.0]), size=0.5)], half=2.0)
    means = {}
    for strategy in ("local", "uniform"):
        res = baker.bake(sc, write=False, texels_per_unit=4, samples=256, bounces=0,
                         denoise=False, light_selection=strategy)
        assert res.manifest["settings"]["light_selection"] == strategy
        f = res.films[0]
        means[strategy] = (f.mean()[:, 0].sum(), f.variance_of_mean()[:, 0].sum())
    (a, va), (b, vb) = means["local"], means["uniform"]
    z_powered(a, np.sqrt(va + vb), b)
    assert va < vb  # the point light right above dominates where it is, the area light elsewhere
    with pytest.raises(SettingsError) as e:
        baker.bake(sc, write=False, light_selection="nearest")
    assert "light_selection" in str(e.value)
