"""Seams: edges that are one edge in 3D but two in the lightmap UVs, within an object and
across objects, and the least-squares stitch that makes bilinear lookups on both sides agree.

`find_seams` pairs triangle edges whose endpoints coincide in world space (within ``tol``)
and whose shading normals agree at both ends (a hard edge -- a box's corner -- is not a seam:
the light differs there) but whose lightmap UVs differ (another chart, another atlas, another
object). `seam_samples` puts samples along each pair (3 per texel of the longer side); each
sample is a bilinear lookup on side A and one on side B (`bilinear_taps`: the 4 texels around
the point, weights, as a GPU samples with linear filtering and clamp-to-edge).

`stitch` then solves, for the texels those lookups read (x, one channel at a time),

    min  SEAM_WEIGHT * sum_s (A_s x - B_s x)^2  +  sum_i lambda_i (x_i - x0_i)^2

(Castaño's seam stitching as in The Witness): lambda_i is 1 for baked texels and
`GUTTER_LAMBDA` for gutter texels (free to move: only lookups along the seam read them); one
sparse LU serves all three channels. Each chart then gets its light (texel sum weighted by
coverage) back exactly, by one shift of its baked texels that no seam lookup reads: xatlas
puts chart borders on texel centres, so a lookup on the border reads baked texels only, and
a constraint on the seam texels alone would forbid the common offset the two sides need.

`mismatch` is the measure: the mean over seam samples of |A_s x - B_s x| (RGB mean), and the
same relative to the mean of (|A_s x| + |B_s x|) / 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SEAM_WEIGHT = 64.0
GUTTER_LAMBDA = 0.01
NORMAL_COS = 0.95  # shading normals this close (18 degrees) at both ends: a smooth edge
UV_EPS = 1e-6  # UVs closer than this (in UV units) are the same edge of one chart
SAMPLES_PER_TEXEL = 3.0
_CORNERS = ((0, 1), (1, 2), (2, 0))


@dataclass
class SeamSamples:
    """Bilinear lookups on both sides of every seam sample (S of them).

    atlas_a, atlas_b: (S,) int64 atlas of each side
    taps_a, taps_b:   (S,4) int64 flat pixel index of the 4 texels read on each side
    w_a, w_b:         (S,4) float64 their bilinear weights (each row sums to 1)
    pairs:            number of seam edge pairs the samples lie on
    """

    atlas_a: np.ndarray
    atlas_b: np.ndarray
    taps_a: np.ndarray
    taps_b: np.ndarray
    w_a: np.ndarray
    w_b: np.ndarray
    pairs: int

    def __len__(self) -> int:
        return len(self.atlas_a)


def find_seams(positions: np.ndarray, triangles: np.ndarray, corner_normals: np.ndarray,
               uvs: np.ndarray, tri_atlas: np.ndarray, tol: float | None = None,
               normal_cos: float = NORMAL_COS) -> np.ndarray:
    """(E, 5) int64 seam edge pairs ``(tri_a, edge_a, tri_b, edge_b, flipped)``: edge k of a
    triangle runs from corner _CORNERS[k][0] to _CORNERS[k][1]; ``flipped`` says edge b runs
    the other way (its first corner is edge a's second).

    positions (V,3), triangles (T,3), corner_normals (T,3,3), uvs (T,3,2) lightmap UVs,
    tri_atlas (T,) atlas per triangle (-1: not baked, never part of a seam); ``tol``: the
    distance at which two points are one (default 1e-5 of the scene's extent)."""
    tri_atlas = np.asarray(tri_atlas)
    baked = np.flatnonzero(tri_atlas >= 0)
    if len(baked) == 0:
        return np.zeros((0, 5), np.int64)
    p = np.asarray(positions, np.float64)
    if tol is None:
        tol = 1e-5 * max(float(np.ptp(p, axis=0).max()), 1e-6)
    # weld: one id per position cell (a point on a cell border may split in two: its edges are
    # then not found, which leaves that seam as it was)
    _, vid = np.unique(np.round(p / tol).astype(np.int64), axis=0, return_inverse=True)
    vid = vid.reshape(-1)
    corner_vid = vid[np.asarray(triangles)[baked]]  # (B,3)
    tri = np.repeat(baked, 3)
    edge = np.tile(np.arange(3), len(baked))
    c0 = np.array([c[0] for c in _CORNERS])[edge]
    c1 = np.array([c[1] for c in _CORNERS])[edge]
    rows = np.repeat(np.arange(len(baked)), 3)
    v0, v1 = corner_vid[rows, c0], corner_vid[rows, c1]
    lo, hi = np.minimum(v0, v1), np.maximum(v0, v1)
    keep = lo != hi
    tri, edge, v0, lo, hi = tri[keep], edge[keep], v0[keep], lo[keep], hi[keep]
    order = np.lexsort((hi, lo))
    lo, hi, tri, edge, v0 = lo[order], hi[order], tri[order], edge[order], v0[order]
    start = np.flatnonzero(np.r_[True, (lo[1:] != lo[:-1]) | (hi[1:] != hi[:-1])])
    size = np.diff(np.r_[start, len(lo)])
    ia, ib = [], []
    for k in np.unique(size[size >= 2]):  # every pair within each group of coincident edges
        s = start[size == k]
        for i in range(k):
            for j in range(i + 1, k):
                ia.append(s + i)
                ib.append(s + j)
    if not ia:
        return np.zeros((0, 5), np.int64)
    ia, ib = np.concatenate(ia), np.concatenate(ib)
    flipped = v0[ia] != v0[ib]
    ta, ea, tb, eb = tri[ia], edge[ia], tri[ib], edge[ib]
    a0, a1 = _ends(ea)
    b0, b1 = _ends(eb)
    b0, b1 = np.where(flipped, b1, b0), np.where(flipped, b0, b1)  # b's corners at a's ends
    n = np.asarray(corner_normals, np.float64)
    smooth = ((np.einsum("ij,ij->i", n[ta, a0], n[tb, b0]) >= normal_cos)
              & (np.einsum("ij,ij->i", n[ta, a1], n[tb, b1]) >= normal_cos))
    uv = np.asarray(uvs, np.float64)
    same_uv = ((tri_atlas[ta] == tri_atlas[tb])
               & (np.abs(uv[ta, a0] - uv[tb, b0]).max(axis=1) <= UV_EPS)
               & (np.abs(uv[ta, a1] - uv[tb, b1]).max(axis=1) <= UV_EPS))
    seam = smooth & ~same_uv
    return np.stack([ta, ea, tb, eb, flipped.astype(np.int64)], axis=1)[seam].astype(np.int64)


def _ends(edge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([c[0] for c in _CORNERS])[edge], np.array([c[1] for c in _CORNERS])[edge])


def bilinear_taps(uv: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The 4 texels a bilinear lookup at ``uv`` (N,2) reads in a (height, width) image (row 0 =
    top, v = 1; texel centres at half-integers; clamp to edge): flat indices (N,4) int64 and
    weights (N,4) float64."""
    uv = np.asarray(uv, np.float64)
    px = uv[:, 0] * width - 0.5
    py = (1.0 - uv[:, 1]) * height - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = px - x0, py - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    xs = np.clip(np.stack([x0, x0 + 1, x0, x0 + 1], 1), 0, width - 1)
    ys = np.clip(np.stack([y0, y0, y0 + 1, y0 + 1], 1), 0, height - 1)
    w = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    return ys * width + xs, w


def seam_samples(pairs: np.ndarray, uvs: np.ndarray, tri_atlas: np.ndarray, sizes,
                 per_texel: float = SAMPLES_PER_TEXEL) -> SeamSamples:
    """Samples along every seam pair (`find_seams`): n = ceil(per_texel x the longer side's
    length in texels) per pair (at least 2), at the midpoints of n equal steps."""
    uv = np.asarray(uvs, np.float64)
    tri_atlas = np.asarray(tri_atlas)
    sizes = np.asarray(sizes, np.float64).reshape(-1, 2)
    ta, ea, tb, eb, fl = (pairs[:, k] for k in range(5))
    a0, a1 = _ends(ea)
    b0, b1 = _ends(eb)
    b0, b1 = np.where(fl == 1, b1, b0), np.where(fl == 1, b0, b1)
    ua0, ua1, ub0, ub1 = uv[ta, a0], uv[ta, a1], uv[tb, b0], uv[tb, b1]
    sa, sb = sizes[tri_atlas[ta]], sizes[tri_atlas[tb]]
    length = np.maximum(np.linalg.norm((ua1 - ua0) * sa, axis=1), np.linalg.norm((ub1 - ub0) * sb, axis=1))
    n = np.maximum(2, np.ceil(per_texel * length)).astype(np.int64)
    pair = np.repeat(np.arange(len(pairs)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    t = ((np.arange(len(pair)) - first) + 0.5) / n[pair]
    at = ua0[pair] + t[:, None] * (ua1 - ua0)[pair]
    bt = ub0[pair] + t[:, None] * (ub1 - ub0)[pair]
    atlas_a, atlas_b = tri_atlas[ta][pair].astype(np.int64), tri_atlas[tb][pair].astype(np.int64)
    taps_a, w_a = np.zeros((len(pair), 4), np.int64), np.zeros((len(pair), 4))
    taps_b, w_b = np.zeros((len(pair), 4), np.int64), np.zeros((len(pair), 4))
    for i, (w, h) in enumerate(sizes.astype(np.int64)):
        m = atlas_a == i
        taps_a[m], w_a[m] = bilinear_taps(at[m], w, h)
        m = atlas_b == i
        taps_b[m], w_b[m] = bilinear_taps(bt[m], w, h)
    return SeamSamples(atlas_a, atlas_b, taps_a, taps_b, w_a, w_b, len(pairs))


def lookups(images: list[np.ndarray], s: SeamSamples) -> tuple[np.ndarray, np.ndarray]:
    """(S,C) bilinear values on side A and side B of every seam sample."""
    flat = [np.asarray(im, np.float64).reshape(-1, im.shape[-1]) for im in images]
    out = []
    for atlas, taps, w in ((s.atlas_a, s.taps_a, s.w_a), (s.atlas_b, s.taps_b, s.w_b)):
        v = np.zeros((len(s), flat[0].shape[1]))
        for i, f in enumerate(flat):
            m = atlas == i
            v[m] = np.einsum("sk,skc->sc", w[m], f[taps[m]])
        out.append(v)
    return out[0], out[1]


def mismatch(images: list[np.ndarray], s: SeamSamples) -> dict:
    """How far the two sides of the seams disagree: ``abs`` (mean |A - B| over samples and
    channels), ``relative`` (that over the mean of (|A| + |B|) / 2), ``samples``, ``pairs``."""
    if len(s) == 0:
        return {"abs": 0.0, "relative": 0.0, "samples": 0, "pairs": 0}
    a, b = lookups(images, s)
    d = float(np.mean(np.abs(a - b)))
    scale = float(np.mean(0.5 * (np.abs(a) + np.abs(b))))
    return {"abs": d, "relative": d / scale if scale > 0 else 0.0, "samples": len(s),
            "pairs": int(s.pairs)}


def stitch(images: list[np.ndarray], baked: list[np.ndarray], s: SeamSamples,
           coverage: list[np.ndarray] | None = None, labels: list[np.ndarray] | None = None,
           seam_weight: float = SEAM_WEIGHT, gutter_lambda: float = GUTTER_LAMBDA) -> list[np.ndarray]:
    """The atlases with the texels the seam lookups read adjusted (the module's least squares);
    every other texel is unchanged.

    images: per atlas (H,W,C) float; baked: per atlas (H,W) bool, the baked texels;
    coverage: per atlas (H,W) float weights of the energy constraint (default: 1 on baked
    texels); labels: per atlas (H,W) int chart labels (0: none; default `denoise.chart_labels`
    of ``baked``). Returns float32 images."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    out = [np.array(im, np.float32) for im in images]
    if len(s) == 0:
        return out
    if labels is None:
        from .denoise import chart_labels

        labels = [chart_labels(np.asarray(b, bool)) for b in baked]
    sizes = [im.shape[0] * im.shape[1] for im in images]
    offset = np.r_[0, np.cumsum(sizes)[:-1]].astype(np.int64)
    ga = s.taps_a + offset[s.atlas_a][:, None]
    gb = s.taps_b + offset[s.atlas_b][:, None]
    unknown, inv = np.unique(np.concatenate([ga.ravel(), gb.ravel()]), return_inverse=True)
    n, S = len(unknown), len(s)
    ia, ib = inv[:ga.size].reshape(ga.shape), inv[ga.size:].reshape(gb.shape)
    rows = np.repeat(np.arange(S), 4)
    D = sp.csr_matrix((np.concatenate([s.w_a.ravel(), -s.w_b.ravel()]),
                       (np.concatenate([rows, rows]), np.concatenate([ia.ravel(), ib.ravel()]))),
                      shape=(S, n))
    atlas_of = np.searchsorted(offset, unknown, side="right") - 1
    pix = unknown - offset[atlas_of]
    flat = [o.reshape(-1, o.shape[-1]).astype(np.float64) for o in out]

    def gather(per_atlas, dtype):
        v = np.zeros((n,) + np.asarray(per_atlas[0]).reshape(sizes[0], -1).shape[1:], dtype)
        for a in range(len(out)):
            m = atlas_of == a
            v[m] = np.asarray(per_atlas[a]).reshape(sizes[a], -1)[pix[m]]
        return v

    x0 = gather(flat, np.float64)
    is_baked = gather(baked, bool)[:, 0]
    lam = np.where(is_baked, 1.0, gutter_lambda)
    DtD = seam_weight * (D.T @ D)
    x = splu((DtD + sp.diags(lam)).tocsc()).solve(lam[:, None] * x0)
    # no negative light: a gutter texel far out on a seam's stencil can overshoot below 0;
    # those keep their value (pinned) and the rest is solved again, then clipped at 0
    neg = (x < 0).any(axis=1) & (x0 >= 0).all(axis=1)
    if neg.any():
        lam = np.where(neg, 1e6, lam)
        x = splu((DtD + sp.diags(lam)).tocsc()).solve(lam[:, None] * x0)
    x = np.maximum(x, 0.0)
    for a in range(len(out)):
        m = atlas_of == a
        f = flat[a]
        f[pix[m]] = x[m]
        w = (np.asarray(coverage[a], np.float64).reshape(-1) if coverage is not None
             else np.ones(f.shape[0])) * np.asarray(baked[a]).reshape(-1)
        _restore_chart_light(f, np.asarray(labels[a]).reshape(-1), w, pix[m], (x[m] - x0[m]) * w[pix[m], None])
        out[a] = f.reshape(out[a].shape).astype(np.float32)
    return out


def _restore_chart_light(f: np.ndarray, lab: np.ndarray, w: np.ndarray, seam: np.ndarray, d: np.ndarray) -> None:
    """Give each chart its light back after the stitch moved its seam texels, in place: one
    shift over the chart's baked texels that no seam lookup reads (the seams keep their
    agreement), or over all its baked texels where every one is on a seam.

    f: (T,C) float64 atlas texels; lab: (T,) int chart labels (<= 0: none); w: (T,) float64
    energy weights (0 off the baked texels); seam: (K,) int the texels the stitch solved;
    d: (K,C) float64 their change times their weight. All charts at once (bincounts): a loop
    over charts costs charts x atlas texels, minutes on a building of 10^4 charts."""
    n = int(lab.max()) + 1 if lab.size else 1
    lab_s = lab[seam]
    ok = lab_s > 0
    delta = np.stack([np.bincount(lab_s[ok], d[ok, c], minlength=n) for c in range(d.shape[1])], axis=1)
    touched = np.zeros(n, bool)
    touched[lab_s[ok & (w[seam] > 0)]] = True
    changed = np.zeros(len(lab), bool)
    changed[seam] = True
    target = (lab > 0) & (w > 0)
    rest = target & ~changed
    rest_w = np.bincount(lab[rest], w[rest], minlength=n)
    all_seam = rest_w <= 0  # a chart all seam: shift every baked texel (seams barely move)
    use = np.flatnonzero(target & np.where(all_seam[np.maximum(lab, 0)], True, ~changed) & touched[np.maximum(lab, 0)])
    denom = np.where(all_seam, np.bincount(lab[target], w[target], minlength=n), rest_w)
    f[use] -= delta[lab[use]] / denom[lab[use], None]


def chart_energy(images: list[np.ndarray], labels: list[np.ndarray], coverage: list[np.ndarray]) -> np.ndarray:
    """(K, C) float64 light of every chart (coverage-weighted texel sums), K = charts over all
    atlases in order of (atlas, label)."""
    out = []
    for im, lab, cov in zip(images, labels, coverage):
        f = np.asarray(im, np.float64).reshape(-1, im.shape[-1])
        lab = np.asarray(lab).reshape(-1)
        w = np.asarray(cov, np.float64).reshape(-1)
        for c in range(1, int(lab.max()) + 1 if lab.size else 1):
            m = lab == c
            out.append((f[m] * w[m, None]).sum(axis=0))
    return np.array(out).reshape(-1, images[0].shape[-1] if images else 3)


def stitch_lightmaps(scene, atlas, texel_sets, images: list[np.ndarray]):
    """The bake's seam stage: (stitched images, stats) for the atlases of ``atlas`` (a
    charts.Atlas), their texels (raster.Texels, per atlas) and images (H,W,3). Stats, for the
    manifest: seam pairs, samples, mismatch before and after."""
    from .texels import scatter

    pairs = find_seams(scene.positions, scene.triangles, scene.corner_normals, atlas.uvs,
                       atlas.tri_atlas)
    samples = seam_samples(pairs, atlas.uvs, atlas.tri_atlas, atlas.sizes)
    before = mismatch(images, samples)
    if len(samples) == 0:
        return list(images), {"pairs": 0, "samples": 0, "before": before, "after": before}
    baked = [scatter(tx.pixel[tx.valid], np.ones(int(tx.valid.sum()), bool), tx.width, tx.height, False)
             for tx in texel_sets]
    cov = [scatter(tx.pixel[tx.valid], tx.coverage[tx.valid].astype(np.float64), tx.width, tx.height, 0.0)
           for tx in texel_sets]
    out = stitch(images, baked, samples, cov)
    after = mismatch(out, samples)
    r = {k: round(v, 6) if isinstance(v, float) else v for k, v in before.items()}
    q = {k: round(v, 6) if isinstance(v, float) else v for k, v in after.items()}
    return out, {"pairs": int(samples.pairs), "samples": len(samples), "before": r, "after": q,
                 "stitch": Stitch(samples, baked, cov)}


@dataclass
class Stitch:
    """What `stitch` needs to stitch images of the same atlases again (``baker relight``):
    the seam samples, the baked masks and coverage per atlas; saved as ``seams.npz``."""

    samples: SeamSamples
    baked: list
    coverage: list

    def __call__(self, images: list[np.ndarray]) -> list[np.ndarray]:
        return stitch(images, self.baked, self.samples, self.coverage)

    def save(self, path) -> None:
        from .io import atomic_path

        s = self.samples
        arrays = {"atlas_a": s.atlas_a, "atlas_b": s.atlas_b, "taps_a": s.taps_a, "taps_b": s.taps_b,
                  "w_a": s.w_a, "w_b": s.w_b, "pairs": np.int64(s.pairs)}
        for i, (b, c) in enumerate(zip(self.baked, self.coverage)):
            arrays[f"baked_{i}"], arrays[f"coverage_{i}"] = b, np.asarray(c, np.float32)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)

    @classmethod
    def load(cls, path) -> "Stitch":
        with np.load(path, allow_pickle=False) as z:
            s = SeamSamples(z["atlas_a"], z["atlas_b"], z["taps_a"], z["taps_b"], z["w_a"], z["w_b"],
                            int(z["pairs"]))
            n = sum(1 for k in z.files if k.startswith("baked_"))
            return cls(s, [z[f"baked_{i}"] for i in range(n)],
                       [z[f"coverage_{i}"].astype(np.float64) for i in range(n)])
