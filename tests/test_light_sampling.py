"""Chi-square tests of the light samplers themselves: the points they pick on each emitter are
distributed as intended (uniform over the area / disk / triangle, uniform in the cone), and the
returned weight is radiance / pdf for that distribution."""

import numpy as np
import pytest
from scipy import stats

from baker.lights import LightSampler
from baker.scene import Light, Material, from_objects

from _scenes import mat4, quad

ALPHA = 1e-4
N = 100_000


def sampler(light):
    sc = from_objects([quad("floor", (0, 0, -10.0), 0.5)], [Material("m")], lights=(light,))
    return LightSampler(sc)


def sample(ls, p, seed=0):
    rng = np.random.default_rng(seed)
    P = np.tile(np.asarray(p, float), (N, 1))
    s = ls.sample(P, rng.random(N), rng.random((N, 2)))
    return P + s.wi * s.dist[:, None], s


def uniform_2d_pvalue(x, y, bins=10):
    h, _, _ = np.histogram2d(x, y, bins=bins, range=[[0, 1], [0, 1]])
    return stats.chisquare(h.ravel()).pvalue


@pytest.mark.parametrize("shape,sx,sy", [("SQUARE", 0.5, 0.5), ("RECTANGLE", 0.8, 0.2)])
def test_rectangle_points_uniform(shape, sx, sy):
    rot = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1.0]])
    ls = sampler(Light("a", "AREA", (1, 1, 1), 10.0, mat4([0.1, 0.2, 1.0], rot), shape=shape, size=sx, size_y=sy))
    q, s = sample(ls, [0.3, -0.1, 0.0])
    local = (q - [0.1, 0.2, 1.0]) @ rot  # into the light's frame
    assert np.allclose(local[:, 2], 0, atol=1e-9)
    assert uniform_2d_pvalue(local[:, 0] / sx + 0.5, local[:, 1] / sy + 0.5) > ALPHA
    assert_area_weights(s, q, [0.3, -0.1, 0.0], rot @ [0, 0, -1.0], 10.0)


def assert_area_weights(s, q, p, axis, power):
    """weight = L / pdf for a point picked uniformly on the light (area A): the solid-angle pdf
    is d^2 / (A cos_l), L = P / (pi A), so weight = P cos_l / (pi d^2) whatever the shape and
    size -- every sample, not on average -- with wi and dist the point's direction and distance."""
    v = q - np.asarray(p, float)
    d = np.linalg.norm(v, axis=1)
    assert np.allclose(s.dist, d, rtol=1e-9) and np.allclose(s.wi, v / d[:, None], atol=1e-9)
    cos_l = -(s.wi @ np.asarray(axis, float))
    assert (cos_l > 0).all()
    expected = power * cos_l / (np.pi * d * d)
    for c in range(3):
        assert np.allclose(s.weight[:, c], expected, rtol=1e-6), (s.weight[:3, c], expected[:3])


@pytest.mark.parametrize("shape,sx,sy", [("DISK", 0.6, 0.6), ("ELLIPSE", 0.8, 0.3)])
def test_ellipse_points_uniform(shape, sx, sy):
    ls = sampler(Light("a", "AREA", (1, 1, 1), 10.0, mat4([0, 0, 1.0]), shape=shape, size=sx, size_y=sy))
    q, s = sample(ls, [0.2, 0.1, 0.0])
    x, y = q[:, 0] / (sx / 2), q[:, 1] / (sy / 2)
    r2 = x * x + y * y
    assert r2.max() <= 1 + 1e-9
    # uniform on an ellipse <=> (r^2, angle) of the unit-disk image uniform
    ang = (np.arctan2(y, x) + np.pi) / (2 * np.pi)
    assert uniform_2d_pvalue(r2, ang) > ALPHA
    assert_area_weights(s, q, [0.2, 0.1, 0.0], [0, 0, -1.0], 10.0)


def test_triangle_points_uniform_and_selection_by_power():
    tris = [dict(name="a", positions=[[0, 0, 1], [1, 0, 1], [0, 1, 1]], triangles=[[0, 1, 2]], material=[0]),
            dict(name="b", positions=[[2, 0, 1], [4, 0, 1], [2, 2, 1]], triangles=[[0, 2, 1]], material=[1])]
    sc = from_objects(tris, [Material("e1", emission=(1, 1, 1)), Material("e2", emission=(2, 2, 2))])
    ls = LightSampler(sc)
    # power = 2 pi A lum(Le): areas 0.5 and 2, radiance 1 and 2 -> 1 : 8
    assert np.allclose(ls.pmf, [1 / 9, 8 / 9])
    q, _ = sample(ls, [1.0, 1.0, -300.0])  # far: tiny solid angles are sampled by area
    on_a = q[:, 0] < 1.5
    assert stats.binomtest(int(on_a.sum()), N, 1 / 9).pvalue > ALPHA
    # uniform inside triangle a: barycentrics (x, y) with x + y <= 1; fold onto the unit square
    x, y = q[on_a, 0], q[on_a, 1]
    assert (x + y <= 1 + 1e-9).all()
    h, _, _ = np.histogram2d(x, y, bins=8, range=[[0, 1], [0, 1]])
    i, j = np.meshgrid(np.arange(8), np.arange(8), indexing="ij")
    area = np.where(i + j < 7, 1.0, np.where(i + j == 7, 0.5, 0.0))
    m = area > 0
    assert stats.chisquare(h[m], area[m] / area[m].sum() * h.sum()).pvalue > ALPHA


def test_sphere_light_directions_uniform_in_cone():
    r, d = 0.3, 1.0
    ls = sampler(Light("s", "POINT", (1, 1, 1), 10.0, mat4([0, 0, d]), radius=r, soft_falloff=False))
    _, s = sample(ls, [0, 0, 0])
    cos_max = np.sqrt(1 - (r / d) ** 2)
    ct = s.wi[:, 2]
    assert (ct >= cos_max - 1e-9).all()
    u = (1 - ct) / (1 - cos_max)  # uniform in [0, 1] for a uniform cone
    phi = (np.arctan2(s.wi[:, 1], s.wi[:, 0]) + np.pi) / (2 * np.pi)
    assert uniform_2d_pvalue(u, phi) > ALPHA
    # every sample hits the sphere surface
    hit = s.wi * s.dist[:, None]
    assert np.allclose(np.linalg.norm(hit - [0, 0, d], axis=1), r, atol=1e-9)
    # weight = L / pdf, pdf = 1 / (2 pi (1 - cos_max)), L = P / (4 pi^2 r^2)
    L = 10.0 / (4 * np.pi ** 2 * r * r)
    assert np.allclose(s.weight[:, 0], L * 2 * np.pi * (1 - cos_max))


def test_soft_point_disk_points_uniform():
    r = 0.25
    ls = sampler(Light("p", "POINT", (1, 1, 1), 10.0, mat4([0, 0, 1.0]), radius=r))
    q, _ = sample(ls, [0, 0, 0])
    assert np.allclose(q[:, 2], 1.0, atol=1e-9)  # the disk faces the shading point
    x, y = q[:, 0] / r, q[:, 1] / r
    r2 = x * x + y * y
    assert uniform_2d_pvalue(np.minimum(r2, 1 - 1e-12), (np.arctan2(y, x) + np.pi) / (2 * np.pi)) > ALPHA


def test_sun_cone_uniform():
    ls = sampler(Light("sun", "SUN", (1, 1, 1), 1.0, mat4([0, 0, 5.0]), angle=0.4))
    _, s = sample(ls, [0, 0, 0])
    cos_max = np.cos(0.2)
    ct = s.wi[:, 2]
    assert (ct >= cos_max - 1e-9).all() and np.isinf(s.dist).all()
    u = (1 - ct) / (1 - cos_max)
    phi = (np.arctan2(s.wi[:, 1], s.wi[:, 0]) + np.pi) / (2 * np.pi)
    assert uniform_2d_pvalue(u, phi) > ALPHA


def test_spherical_triangle_sampling_uniform_in_solid_angle():
    """Arvo's map: directions uniform over the spherical triangle. Project onto the triangle's
    plane and compare the histogram with the solid-angle density mapped there."""
    from baker.sampling import sample_spherical_triangle, spherical_triangle_area

    p0, p1, p2 = np.array([-0.3, -0.2, 0.5]), np.array([0.9, 0.1, 0.5]), np.array([0.1, 0.8, 0.5])
    rng = np.random.default_rng(7)
    def unit(v):
        return np.tile(v / np.linalg.norm(v), (N, 1))

    d, omega = sample_spherical_triangle(unit(p0), unit(p1), unit(p2), rng.random((N, 2)))
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    q = d * (0.5 / d[:, 2])[:, None]  # hit points on the plane z = 0.5
    # barycentrics of the hits: all inside
    T = np.column_stack([p1[:2] - p0[:2], p2[:2] - p0[:2]])
    b = np.linalg.solve(T, (q[:, :2] - p0[:2]).T).T
    assert (b >= -1e-9).all() and (b.sum(1) <= 1 + 1e-9).all()
    # density on the plane: (1/omega) * cos / r^2 -> expected counts per barycentric cell
    k = 8
    h, _, _ = np.histogram2d(b[:, 0], b[:, 1], bins=k, range=[[0, 1], [0, 1]])
    g = (np.arange(1024) + 0.5) / 1024  # fine: cells cut by the hypotenuse need it
    B1, B2 = np.meshgrid(g, g, indexing="ij")
    inside = B1 + B2 <= 1
    pts = p0 + B1[..., None] * (p1 - p0) + B2[..., None] * (p2 - p0)
    r = np.linalg.norm(pts, axis=-1)
    dens = np.where(inside, 0.5 / r ** 3, 0.0)  # cos(theta) / r^2 with cos = 0.5 / r
    exp = dens.reshape(k, 128, k, 128).sum(axis=(1, 3))
    m = exp > 0
    exp = exp / exp[m].sum() * N
    keep = exp > 5
    assert h[~m].sum() == 0
    assert stats.chisquare(h[keep], exp[keep] * h[keep].sum() / exp[keep].sum()).pvalue > ALPHA
    # the solid angle is the integral of that density
    cell = (1 / 1024) ** 2 * abs(np.linalg.det(T))
    assert np.isclose(omega[0], dens.sum() * cell, rtol=2e-3)
    assert np.allclose(spherical_triangle_area(unit(p0)[:1], unit(p1)[:1], unit(p2)[:1]), omega[0])


def test_local_selection_frequencies_and_probabilities():
    """At a shading point, `select` picks each analytic light and each emissive triangle with
    the probability `group_probs` x (triangle's share of its group's power) gives (chi-square),
    every light that can contribute keeps at least DEFENSIVE of its power share, and under an
    area light with a low sun behind the receiver the area light gets most samples."""
    from baker.lights import DEFENSIVE

    sun_rot = np.array([[1, 0, 0], [0, np.cos(2.0), -np.sin(2.0)], [0, np.sin(2.0), np.cos(2.0)]])
    tris = [dict(name="g", positions=[[2, 0, 1], [3, 0, 1], [2, 1, 1], [3, 1, 1.2]],
                 triangles=[[0, 1, 2], [1, 3, 2]], material=[1, 1])]
    sc = from_objects([quad("floor", (0, 0, 0), 5.0)] + tris,
                      [Material("m"), Material("e", emission=(3, 3, 3))],
                      lights=(Light("a", "AREA", (1, 1, 1), 500.0, mat4([0, 0, 2.0]), size=1.0),
                              Light("sun", "SUN", (1, 1, 1), 2.0, mat4([0, 0, 9.0], sun_rot), angle=0.05),
                              Light("p", "POINT", (1, 1, 1), 50.0, mat4([-3, 0, 1.0]), radius=0.1)))
    ls = LightSampler(sc)
    assert ls.local and ls.num_analytic == 3 and len(ls.emissive_triangles) == 2
    p = np.array([[0.2, 0.1, 0.0]])
    n = np.array([[0.0, 0.0, 1.0]])
    g = ls.group_probs(p, n)[0]
    assert np.isclose(g.sum(), 1.0) and (g >= DEFENSIVE * ls.group_pmf - 1e-15).all()
    assert g[0] > 0.7 > ls.group_pmf[0]  # the area light right above the point
    # expected probability of every entry, and observed picks
    expect = np.concatenate([g[:3], g[3] * ls.tri_pmf])
    rng = np.random.default_rng(3)
    idx, prob = ls.select(np.repeat(p, N, 0), np.repeat(n, N, 0), rng.random(N))
    assert np.allclose(prob, expect[idx])
    counts = np.bincount(idx, minlength=len(expect))
    assert stats.chisquare(counts, expect * N).pvalue > ALPHA
    # MIS needs the same probability for a triangle picked: selection_pdf
    t_entries = np.arange(3, 5)
    assert np.allclose(ls.selection_pdf(t_entries, np.repeat(p, 2, 0), np.repeat(n, 2, 0)),
                       expect[3:])
    # a light behind the receiver only keeps its defensive share
    down = ls.group_probs(p, -n)[0]
    assert np.isclose(down[0], DEFENSIVE * ls.group_pmf[0])


def test_local_selection_only_up_to_local_max_lights():
    """Local selection costs a pass over the analytic lights per vertex: beyond LOCAL_MAX of
    them, and with a single light, selection is by power."""
    from baker.lights import LOCAL_MAX

    def lights(k):
        return tuple(Light(f"p{i}", "POINT", (1, 1, 1), 10.0, mat4([0.1 * i, 0, 1.0])) for i in range(k))

    floor = [quad("floor", (0, 0, 0), 5.0)]
    assert LightSampler(from_objects(floor, [Material("m")], lights=lights(LOCAL_MAX))).local
    assert not LightSampler(from_objects(floor, [Material("m")], lights=lights(LOCAL_MAX + 1))).local
    assert not LightSampler(from_objects(floor, [Material("m")], lights=lights(1))).local
