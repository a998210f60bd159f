"""Seam stitching (baker/seams.py) and the dilation guarantee (post.fill_footprint): seams are
found within an object and across objects, bilinear lookups on both sides agree >= 10x better
after stitching, each chart keeps its light, and no texel a bilinear lookup inside a chart
reads is left empty."""

from __future__ import annotations

import numpy as np
import pytest

from baker import seams
from baker.scene import Material, from_objects

RNG_SEED = 18


def _smooth(p, t, n):
    return {"positions": p, "triangles": t, "corner_normals": n[t].astype(np.float32)}


def uv_sphere(name, segments=16, rings=8, r=1.0, center=(0, 0, 0)):
    """A UV sphere with smooth normals, its vertices shared (the seam is xatlas' to cut)."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.sin(th)[:, None] * np.cos(ph), np.sin(th)[:, None] * np.sin(ph),
                     np.cos(th)[:, None] * np.ones_like(ph)], -1).reshape(-1, 3)
    p = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    tris = []
    idx = lambda i, j: 1 + i * segments + (j % segments)  # noqa: E731
    for j in range(segments):
        tris.append([0, idx(0, j), idx(0, j + 1)])
        tris.append([len(p) - 1, idx(rings - 2, j + 1), idx(rings - 2, j)])
        for i in range(rings - 2):
            tris += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    t = np.array(tris)
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    d = _smooth((r * p + center).astype(np.float32), t, n)
    d["name"] = name
    return d


def cylinder(name, segments=16, h=2.0, r=0.5):
    """An open-ended cylinder, smooth sides split in rows."""
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    zs = np.linspace(0, h, 5)
    p = np.array([[r * np.cos(a), r * np.sin(a), z] for z in zs for a in ph])
    n = np.array([[np.cos(a), np.sin(a), 0] for z in zs for a in ph])
    tris = []
    for i in range(len(zs) - 1):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            tris += [[a, b, b + segments], [a, b + segments, a + segments]]
    d = _smooth(p.astype(np.float32), np.array(tris), n)
    d["name"] = name
    return d


def box(name, lo, hi):
    """A closed box (flat normals: its edges are hard, never seams)."""
    lo, hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    c = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], np.float32)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    t = [[a, b, cc] for a, b, cc, d in quads] + [[a, cc, d] for a, b, cc, d in quads]
    return {"name": name, "positions": lo + c * (hi - lo), "triangles": np.array(t)}


def scene_of(*meshes):
    for m in meshes:
        m["material"] = np.zeros(len(m["triangles"]), np.int32)
    return from_objects(list(meshes), [Material("m")])


def baked_images(scene, tpu=24, noise=0.05, seed=RNG_SEED):
    """Atlas, texels and a bake-like image per atlas: a smooth function of the texel's world
    position with independent per-texel noise (a Monte Carlo bake's), gutters dilated."""
    from baker.charts import build_atlas
    from baker.post import texel_image
    from baker.raster import rasterize

    atlas = build_atlas(scene, texels_per_unit=tpu, max_size=512, padding=2)
    sc = scene.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    rng = np.random.default_rng(seed)
    txs, imgs = [], []
    for i in range(atlas.count):
        tx = rasterize(sc, atlas, i)
        p = tx.position[tx.valid].astype(np.float64)
        f = 1.0 + 0.4 * np.sin(2.0 * p[:, :1] + 1.0) * np.cos(1.5 * p[:, 1:2]) + 0.3 * p[:, 2:3]
        f = f * np.array([1.0, 0.8, 0.6]) * (1 + noise * rng.standard_normal((len(p), 3)))
        txs.append(tx)
        imgs.append(texel_image(tx.pixel[tx.valid], f.astype(np.float32), tx.width, tx.height, 4))
    return sc, atlas, txs, imgs


SCENES = {
    "uv sphere": lambda: scene_of(uv_sphere("sphere")),
    "cylinder": lambda: scene_of(cylinder("cylinder")),
    "two abutting boxes": lambda: scene_of(box("A", (0, 0, 0), (1, 1, 1)), box("B", (1, 0, 0), (2, 1, 1))),
}


@pytest.mark.parametrize("name", list(SCENES))
def test_stitching_cuts_seam_mismatch_tenfold_and_keeps_chart_energy(name):
    from baker.denoise import chart_labels
    from baker.texels import scatter

    sc, atlas, txs, imgs = baked_images(SCENES[name]())
    pairs = seams.find_seams(sc.positions, sc.triangles, sc.corner_normals, atlas.uvs, atlas.tri_atlas)
    assert len(pairs) > 0
    if name == "two abutting boxes":  # the seams are the shared top, bottom, front, back edges
        objs = sc.tri_object[pairs[:, [0, 2]]]
        assert np.all(objs[:, 0] != objs[:, 1]), "a box's own (hard) edges are not seams"
    out, stats = seams.stitch_lightmaps(sc, atlas, txs, imgs)
    before, after = stats["before"]["abs"], stats["after"]["abs"]
    assert after * 10 <= before, stats
    labels = [chart_labels(tx.valid_mask()) for tx in txs]
    cov = [scatter(tx.pixel[tx.valid], tx.coverage[tx.valid].astype(np.float64), tx.width, tx.height, 0.0)
           for tx in txs]
    e0, e1 = seams.chart_energy(imgs, labels, cov), seams.chart_energy(out, labels, cov)
    np.testing.assert_allclose(e1, e0, rtol=1e-4)  # exact up to float32 storage


def test_seams_across_objects_are_found_and_hard_edges_are_not():
    sc = SCENES["two abutting boxes"]()
    _, atlas, _, _ = baked_images(sc)
    pairs = seams.find_seams(sc.positions, sc.triangles, sc.corner_normals, atlas.uvs, atlas.tri_atlas)
    objs = sc.tri_object[pairs[:, [0, 2]]]
    # 4 shared edges (top, bottom, front, back faces), each split in at most 2 triangle edges
    # per side: at least 4 cross-object pairs, and none inside one box (all of a box's edges
    # are hard)
    assert (objs[:, 0] != objs[:, 1]).sum() >= 4 and np.all(objs[:, 0] != objs[:, 1])
    apart = scene_of(box("A", (0, 0, 0), (1, 1, 1)), box("B", (1.5, 0, 0), (2.5, 1, 1)))
    _, atlas2, _, _ = baked_images(apart)
    assert len(seams.find_seams(apart.positions, apart.triangles, apart.corner_normals, atlas2.uvs,
                                atlas2.tri_atlas)) == 0


def test_bilinear_taps_match_a_direct_bilinear_lookup():
    rng = np.random.default_rng(1)
    img = rng.random((5, 7, 1))
    uv = rng.random((50, 2))
    taps, w = seams.bilinear_taps(uv, 7, 5)
    got = np.einsum("sk,sk->s", w, img.reshape(-1)[taps])
    from scipy.ndimage import map_coordinates

    ref = map_coordinates(img[..., 0], [(1 - uv[:, 1]) * 5 - 0.5, uv[:, 0] * 7 - 0.5], order=1, mode="nearest")
    np.testing.assert_allclose(got, ref, atol=1e-12)


def test_no_empty_texel_in_any_charts_bilinear_footprint(tmp_path):
    """The dilation guarantee: even with --dilate 0, every texel a bilinear lookup inside a
    chart reads is filled. Baked here: the Cornell box's AO within 5 cm, > 0 on every baked
    texel, so a filled texel is > 0; without the guarantee every unbaked one is 0."""
    import baker
    from baker.post import footprint
    from conftest import CORNELL_OBJ

    res = baker.bake(CORNELL_OBJ, write=False, samples=16, denoise=False, texels_per_unit=10, dilate=0,
                     bake_pass="ao", ao_distance=0.05)
    for img, tx in zip(res.lightmaps, res.texels):
        assert np.all(img.reshape(-1, 3)[tx.pixel[tx.valid]] > 0)
        # the texels no sample wrote (gutters, the leak guard's)
        need = footprint(tx.pixel, tx.width, tx.height) & ~tx.valid_mask()
        assert need.sum() > 100
        assert np.all(img[need].max(axis=-1) > 0)


def test_a_bake_stitches_its_seams():
    """End to end: a sphere and a cylinder (two objects) under a sky, baked with 4 paths: the
    manifest's seam mismatch drops >= 10x; against the same bake without the seam stage the
    texels no seam lookup reads move by one small shift per chart (its light kept)."""
    import baker
    from baker.scene import World

    meshes = [uv_sphere("sphere", center=(0, 0, 3.5)), cylinder("cylinder")]
    for m in meshes:
        m["material"] = np.zeros(len(m["triangles"]), np.int32)
    sc = from_objects(meshes, [Material("m", (0.7, 0.7, 0.7))], world=World(color=(0.8, 0.9, 1.0)))
    res = baker.bake(sc, write=False, samples=4, denoise=False, texels_per_unit=10)
    st = res.manifest["seams"]
    assert st["pairs"] > 0 and st["after"]["abs"] * 10 <= st["before"]["abs"], st
    # the stage's input: the lightmaps before seams (stitching is the last step of post)
    from baker.post import guarantee

    raw = [f.mean() for f in res.films]
    from baker.stages import atlas_image

    before = guarantee([atlas_image(tx, r, 4) for tx, r in zip(res.texels, raw)], res.texels, 4)
    again, _ = seams.stitch_lightmaps(res.scene, res.atlas, res.texels, before)
    for a, b, c, tx in zip(res.lightmaps, again, before, res.texels):
        np.testing.assert_array_equal(a, b)  # the bake's seam stage is stitch_lightmaps
        valid = tx.valid_mask()
        rel = np.abs(a - c)[valid].max(-1) / c[valid].max(-1)
        assert np.median(rel) < 0.01, np.median(rel)
