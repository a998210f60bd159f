"""baker.raster: ownership, coverage, positions, normals, jitter, leak guard."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _meshes import CORNELL, XATLAS_MODELS, box, obj_scene, quad, scene_from_parts  # noqa: E402

from baker import raster  # noqa: E402
from baker.accel import Accel  # noqa: E402
from baker.charts import Atlas, _uv_area, build_atlas  # noqa: E402


@pytest.fixture(scope="module")
def cornell():
    scene = obj_scene(CORNELL)
    atlas = build_atlas(scene, texels_per_unit=40, cache_dir=None)
    return scene, atlas, raster.rasterize(scene, atlas, 0)


def _centre_owners_bruteforce(atlas, index, tris, tol):
    """Independent count: texel centres inside any triangle (barycentrics >= -tol)."""
    W, H = atlas.sizes[index]
    hit = np.zeros(W * H, bool)
    for t in tris:  # a loop over triangles, numpy over its bounding box
        uv = atlas.uvs[t].astype(np.float64)
        q = np.c_[uv[:, 0] * W, (1 - uv[:, 1]) * H]
        x0, y0 = np.floor(q.min(0)).astype(int)
        x1, y1 = np.ceil(q.max(0)).astype(int)
        xs, ys = np.meshgrid(np.arange(max(x0, 0), min(x1, W)), np.arange(max(y0, 0), min(y1, H)))
        p = np.c_[xs.ravel() + 0.5, ys.ravel() + 0.5]
        M = np.c_[q[1] - q[0], q[2] - q[0]]
        if abs(np.linalg.det(M)) < 1e-9:
            continue
        b = np.linalg.solve(M, (p - q[0]).T).T
        inside = (b >= -tol).all(1) & (b.sum(1) <= 1 + tol)
        hit[ys.ravel()[inside] * W + xs.ravel()[inside]] = True
    return hit


def test_every_texel_once_and_sorted(cornell):
    scene, atlas, tx = cornell
    assert len(tx) > 0
    assert (np.diff(tx.pixel) > 0).all()  # sorted, no texel owned twice
    W, H = atlas.sizes[0]
    assert tx.width == W and tx.height == H
    assert tx.pixel.min() >= 0 and tx.pixel.max() < W * H
    for a in (tx.position, tx.normal, tx.geo_normal):
        assert a.shape == (len(tx), 3) and a.dtype == np.float32
    assert tx.valid.all() and not tx.moved.any()


def test_triangles_get_texels_and_coverage_matches_uv_area(cornell):
    scene, atlas, tx = cornell
    W, H = atlas.sizes[0]
    area = np.abs(_uv_area(atlas.uvs * [W, H]))
    big = np.flatnonzero(area >= 1)
    owned = np.unique(tx.triangle)
    assert set(big) <= set(owned)
    # union coverage ~ UV area; 4x4 supersampling errs along chart borders only
    border = (~tx.center_inside).sum() + (tx.coverage < 1).sum()
    assert abs(tx.coverage.sum() - area.sum()) < 0.1 * border + 0.005 * area.sum()
    assert (tx.coverage[tx.center_inside] > 0).all()
    assert (tx.coverage <= 1).all() and (tx.coverage >= 0).all()


def test_centre_coverage_matches_bruteforce(cornell):
    scene, atlas, tx = cornell
    tris = np.flatnonzero(atlas.tri_atlas == 0)
    open_ = _centre_owners_bruteforce(atlas, 0, tris, -1e-6)  # strictly inside
    closed = _centre_owners_bruteforce(atlas, 0, tris, 1e-6)  # inside or on an edge
    mine = np.zeros_like(open_)
    mine[tx.pixel[tx.center_inside]] = True
    # xatlas puts chart borders on half-texel lines, i.e. through texel centres: those
    # centres go by the top-left rule, everything else must agree exactly
    assert not (open_ & ~mine).any() and not (mine & ~closed).any()
    assert (closed & ~mine).sum() < 0.05 * mine.sum()


def test_positions_on_triangles_and_unit_normals(cornell):
    scene, atlas, tx = cornell
    p = scene.positions[scene.triangles[tx.triangle]].astype(np.float64)
    b = tx.bary.astype(np.float64)
    assert (b >= -1e-6).all() and (b.sum(1) <= 1 + 1e-5).all()
    interp = (1 - b[:, :1] - b[:, 1:]) * p[:, 0] + b[:, :1] * p[:, 1] + b[:, 1:] * p[:, 2]
    # positions are the barycentric point pulled INSET offset epsilons towards the centroid
    from baker.accel import INSET, offset_epsilon

    ext = float(np.ptp(scene.positions, axis=0).max())
    pull = np.linalg.norm(interp - tx.position, axis=1)
    assert (pull <= INSET * offset_epsilon(ext, interp) * 1.01 + 1e-6).all()
    to_centroid = p.mean(1) - interp
    assert (np.einsum("ij,ij->i", tx.position - interp, to_centroid) >= -1e-9).all()
    plane = np.einsum("ij,ij->i", tx.position - p[:, 0], tx.geo_normal)
    assert np.abs(plane).max() < 1e-5
    assert np.allclose(np.linalg.norm(tx.normal, axis=1), 1, atol=1e-5)
    assert np.allclose(np.linalg.norm(tx.geo_normal, axis=1), 1, atol=1e-5)
    # texel world size ~ 1 / density (charts are stretched a little, never shrunk)
    assert np.median(tx.world_size) == pytest.approx(1 / 40, rel=0.1)


def test_sample_points_centre_and_jitter(cornell):
    scene, atlas, tx = cornell
    pos, nrm, bary = raster.sample_points(scene, atlas, tx, np.full((len(tx), 2), 0.5))
    assert np.abs(pos - tx.position).max() < 1e-6
    assert np.abs(bary - tx.bary).max() < 1e-6
    j = np.random.default_rng(1).random((len(tx), 2))
    pos, nrm, bary = raster.sample_points(scene, atlas, tx, j)
    assert (bary >= -1e-6).all() and (bary.sum(1) <= 1 + 1e-5).all()
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1, atol=1e-5)
    # every jittered point lies in the footprint: the central FOOTPRINT x FOOTPRINT of the
    # texel, so at most half its diagonal, FOOTPRINT / sqrt(2) texels, from the centre (clamping
    # into the triangle only brings points closer); 2 % for float32 and the charts' slight
    # anisotropy (world_size is the mean scale of the texel's triangle; measured 1.1 %)
    reach = raster.FOOTPRINT / np.sqrt(2) * tx.world_size
    d = np.linalg.norm(pos - tx.position, axis=1)
    assert (d <= 1.02 * reach).all(), (d / reach).max()
    # ... and fills it: the footprint's corners are (almost everywhere) at that distance
    pos, _, _ = raster.sample_points(scene, atlas, tx, np.zeros((len(tx), 2)))
    d = np.linalg.norm(pos - tx.position, axis=1)
    assert (d <= 1.02 * reach).all() and np.median(d / reach) > 0.98


def _manual_atlas(uvs, W, H):
    T = len(uvs)
    return Atlas(uvs=np.asarray(uvs, np.float32), tri_atlas=np.zeros(T, np.int32),
                 object_atlas=np.zeros(1, np.int32), sizes=((W, H),), texels_per_unit=1.0, padding=2)


def test_shared_edges_through_texel_centres():
    # a quad split along its diagonal, and a fan with edges through texel centres:
    # every centre-covered texel is owned once
    W = H = 8
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.4375, 0.5, 0]], np.float32)
    t = np.array([[0, 1, 2], [0, 2, 3]])
    scene = scene_from_parts([("q", p, t)])
    uv = p[t][..., :2]
    tx = raster.rasterize(scene, _manual_atlas(uv, W, H), 0)
    assert len(tx) == 64 and tx.center_inside.all() and np.allclose(tx.coverage, 1)
    # the diagonal passes through the centres (x+.5, y+.5) with x == 7 - y: each once
    t2 = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])  # fan around (3.5, 4) texels
    scene2 = scene_from_parts([("f", p, t2)])
    tx2 = raster.rasterize(scene2, _manual_atlas(p[t2][..., :2], W, H), 0)
    assert len(tx2) == 64 and tx2.center_inside.all()
    assert np.allclose(tx2.coverage, 1)


def test_border_texels_are_clamped_into_their_triangle():
    W = H = 16
    p = np.array([[0.1, 0.1, 0], [0.83, 0.17, 0], [0.3, 0.77, 0]], np.float32)
    scene = scene_from_parts([("t", p, np.array([[0, 1, 2]]))])
    tx = raster.rasterize(scene, _manual_atlas(p[None, :, :2], W, H), 0)
    border = ~tx.center_inside
    assert border.any() and tx.center_inside.any()
    assert (tx.coverage[border] < 1).all()
    b = tx.bary
    assert (b >= -1e-6).all() and (b.sum(1) <= 1 + 1e-5).all()
    # the clamped point is the nearest point of the triangle: within half a texel diagonal
    uv = np.c_[tx.position[:, 0], tx.position[:, 1]]
    centre = np.c_[(tx.x + 0.5) / W, 1 - (tx.y + 0.5) / H]
    assert (np.linalg.norm(uv - centre, axis=1) <= np.sqrt(0.5) / W + 1e-6).all()


def test_degenerate_triangles_rasterise_to_nothing():
    scene = obj_scene(XATLAS_MODELS / "degenerate_edge.obj")
    atlas = build_atlas(scene, texels_per_unit=8, cache_dir=None)
    tx = raster.rasterize(scene, atlas, 0)
    assert len(tx) > 0 and set(np.unique(tx.triangle)) == {0}


def test_leak_guard_box_on_plane():
    floor = quad("floor", [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    scene = scene_from_parts([floor, box("box", [-0.25, -0.25, 0.0], [0.25, 0.25, 0.5])],
                             bake=[True, False])
    atlas = build_atlas(scene, texels_per_unit=24, cache_dir=None)
    tx = raster.rasterize(scene, atlas, 0)
    accel = Accel(scene.positions, scene.triangles)
    g = raster.leak_guard(scene, accel, tx)
    p0, p1 = tx.position, g.position
    ws = float(np.median(tx.world_size))
    inner = (np.abs(p0[:, :2]) < 0.25 - 1e-4).all(1)
    assert inner.sum() > 50
    # under the box: invalid, or moved to outside the footprint
    out = (np.abs(p1[:, :2]) >= 0.25 - 1e-4).any(1)
    assert (~g.valid[inner] | (g.moved[inner] & out[inner])).all()
    assert (~g.valid[inner]).mean() > 0.5
    # moved points stay on the floor plane
    assert np.abs(p1[g.moved, 2]).max() < 1e-4
    # far from the box: untouched
    far = (np.abs(p0[:, :2]) > 0.25 + 3 * ws).any(1)
    assert g.valid[far].all() and not g.moved[far].any()
    assert np.array_equal(p1[far], p0[far])
    # near the box edge (inside by < 1 texel): moved out rather than dropped
    edge = inner & ((0.25 - np.abs(p0[:, :2])).min(1) < ws)
    assert edge.any() and g.moved[edge].mean() > 0.5
    accel.close()
