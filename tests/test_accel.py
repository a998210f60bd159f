"""Embree wrapper: hits, occlusion, offsets that avoid self-hits at any scale, threads."""

import numpy as np
import pytest

from baker.accel import Accel
from baker.sampling import sample_cosine_hemisphere, to_world


def grid_mesh(n=20, scale=1.0, offset=(0.0, 0.0, 0.0)):
    """A bumpy heightfield (n x n quads) of size `scale` — many slanted triangles."""
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    z = 0.05 * np.sin(7 * x) * np.cos(5 * y)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()]) * scale + np.asarray(offset)
    i = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    t = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return v, t


def test_intersect_and_occluded():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    acc = Accel(v, np.array([[0, 1, 2]]), threads=1)
    tri, t, u, w = acc.intersect(np.array([[0.2, 0.3, 1.0], [2, 2, 1]]), np.array([[0, 0, -1.0], [0, 0, -1]]))
    assert tri.tolist() == [0, -1]
    assert np.isclose(t[0], 1.0) and np.isclose(u[0], 0.2) and np.isclose(w[0], 0.3)
    occ = acc.occluded(np.array([[0.2, 0.3, 1.0]] * 2), np.array([[0, 0, -1.0]] * 2), np.array([0.5, 2.0]))
    assert occ.tolist() == [False, True]


@pytest.mark.parametrize("scale,offset", [(1e-3, 0), (1.0, 0), (1e3, 0), (1.0, 1e3), (1e2, -5e3)])
def test_self_hit_rate_across_scales(scale, offset):
    """Rays leaving a surface in its hemisphere must not hit the triangle they start on."""
    v, t = grid_mesh(scale=scale, offset=(offset, offset, offset))
    acc = Accel(v, t, threads=2)
    rng = np.random.default_rng(0)
    n = 200_000
    tri = rng.integers(0, len(t), n)
    b = rng.random((n, 2))
    flip = b.sum(1) > 1
    b[flip] = 1 - b[flip]
    p = v[t[tri]]
    pts = (1 - b[:, :1] - b[:, 1:]) * p[:, 0] + b[:, :1] * p[:, 1] + b[:, 1:] * p[:, 2]
    ng = acc.geo_normals[tri].astype(np.float64)
    d = to_world(sample_cosine_hemisphere(rng.random((n, 2))), ng)
    org = acc.offset_origins(pts, ng, d)
    hit, _, _, _ = acc.intersect(org, d)
    self_hits = np.mean(hit == tri)
    assert self_hits < 1e-4, f"self-hit rate {self_hits:.2e} at scale {scale}"
    # shadow rays towards the underside go the other way and must not see their own triangle either
    org2 = acc.offset_origins(pts, ng, -d)
    hit2, _, _, _ = acc.intersect(org2, -d)
    assert np.mean(hit2 == tri) < 1e-4


def test_threads_give_identical_results():
    v, t = grid_mesh(40)
    rng = np.random.default_rng(1)
    o = rng.random((300_000, 3)) + [0, 0, 0.5]
    d = rng.normal(size=(300_000, 3))
    r1 = Accel(v, t, threads=1).intersect(o, d)
    r2 = Accel(v, t, threads=2).intersect(o, d)
    for a, b in zip(r1, r2):
        assert np.array_equal(a, b)
