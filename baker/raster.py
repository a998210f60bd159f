"""UV rasteriser: the texels of an atlas, each with its triangle, world position and normals;
and the leak guard, which moves or invalidates texels whose sample point lies inside
geometry and marks the parts of each texel's footprint that lie inside or behind it.

Texel coordinates: texel (column x, row y, row 0 at the top) is the square
``[x, x+1] x [y, y+1]`` in image coordinates ``(u * W, (1 - v) * H)``; its centre is
``(x + 0.5, y + 0.5)``.

Ownership. A texel whose centre lies inside a triangle belongs to it. Centres exactly on an
edge go to one side only (a top-left rule on edges evaluated in a canonical endpoint order, so
two triangles sharing an edge compute bit-identical, opposite edge functions: never both,
never neither). Overlapping UVs: the largest barycentric margin wins, then the lowest
triangle index. A texel whose centre is outside every triangle but whose square a triangle
overlaps (a border texel, needed for bilinear filtering) belongs to the triangle covering most
of its 4x4 subsamples, then the nearest one, then the lowest index; its sample point is the
centre clamped to the nearest point of that triangle.

Everything is vectorised over (triangle, texel) candidate pairs from bounding boxes, in
blocks of triangles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

from .accel import INSET, ray_epsilon
from .jit import JIT
from .scene import triangle_areas
from .texels import scatter

SUB = 4  # coverage supersampling: SUB x SUB points per texel
CELLS = 4  # footprint visibility: CELLS x CELLS cells per texel footprint (`Texels.visible`)
FULL_FOOTPRINT = (1 << CELLS * CELLS) - 1
# candidate pairs per block: the partly covered ones take 16 subsamples x 3 edges of float64
# (~400 bytes a pair), so a block's scratch is ~100 MB whatever the atlas
_BLOCK_PAIRS = 1 << 18
_POPCOUNT16 = np.array([bin(i).count("1") for i in range(1 << 16)], np.uint8)


@dataclass(frozen=True)
class Texels:
    """The covered texels of one atlas, sorted by ``pixel``.

    atlas, width, height: which atlas and its size
    pixel:         (N,) int64 flat index y * W + x (row 0 = top)
    triangle:      (N,) int32 scene triangle that owns the texel
    position:      (N, 3) float32 world position of the sample point (texel centre, clamped
                   into the triangle for border texels; moved by `leak_guard`)
    normal:        (N, 3) float32 unit interpolated shading normal
    geo_normal:    (N, 3) float32 unit geometric normal of the triangle (winding order)
    bary:          (N, 2) float32 barycentrics (b1, b2) of the sample point in ``triangle``
    coverage:      (N,) float32 fraction of the texel square covered by the atlas' triangles
    center_inside: (N,) bool the texel centre lies inside ``triangle``
    valid:         (N,) bool False where the leak guard found the texel buried in geometry
    moved:         (N,) bool the leak guard moved the sample point
    world_size:    (N,) float32 approximate world-space edge length of the texel
    visible:       (N,) uint16 bit ``CELLS * row + column`` set where that cell of the
                   texel's footprint (a CELLS x CELLS grid over the jitter square) is visible
                   from its sample point (`leak_guard`); FULL_FOOTPRINT: all of it; 0: only
                   the sample point itself (`TexelJitter` jitters over the visible cells)
    """

    atlas: int
    width: int
    height: int
    pixel: np.ndarray
    triangle: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    geo_normal: np.ndarray
    bary: np.ndarray
    coverage: np.ndarray
    center_inside: np.ndarray
    valid: np.ndarray
    moved: np.ndarray
    world_size: np.ndarray
    visible: np.ndarray

    def __len__(self) -> int:
        return int(self.pixel.shape[0])

    @property
    def x(self) -> np.ndarray:
        return (self.pixel % self.width).astype(np.int64)

    @property
    def y(self) -> np.ndarray:
        return (self.pixel // self.width).astype(np.int64)

    def take(self, idx) -> "Texels":
        """These texels restricted to rows ``idx``."""
        return replace(self, **{f.name: getattr(self, f.name)[idx] for f in fields(self)
                                if isinstance(getattr(self, f.name), np.ndarray)})

    def image(self, values: np.ndarray, fill=0.0) -> np.ndarray:
        """Scatter per-texel ``values`` (N, ...) into an (H, W, ...) image."""
        return scatter(self.pixel, values, self.width, self.height, fill)

    def valid_mask(self) -> np.ndarray:
        """(H, W) bool: the texels a bake writes (covered and not buried)."""
        return self.image(self.valid, False)


# ----------------------------------------------------------------------------- geometry

def _texel_coords(atlas, index: int, tris: np.ndarray) -> np.ndarray:
    """(n,3,2) float64 image coordinates of the given triangles' corners."""
    W, H = atlas.sizes[index]
    uv = atlas.uvs[tris].astype(np.float64)
    return np.stack([uv[..., 0] * W, (1.0 - uv[..., 1]) * H], axis=-1)


def _edges(q: np.ndarray):
    """Edge functions of triangles q (n,3,2), edge i opposite vertex i, in canonical order.

    Returns (A, B, C, sgn, toplft): E_i(p) = A_i p.x + B_i p.y + C_i is twice the signed area
    of (edge i, p) with the triangle's own winding; sgn (n,) +-1 makes ``sgn * E >= 0``
    inside; toplft (n,3) bool says whether points exactly on edge i belong to the triangle.
    """
    s = q[:, [1, 2, 0]]  # edge i goes from vertex i+1 to vertex i+2
    e = q[:, [2, 0, 1]]
    swap = (s[..., 0] > e[..., 0]) | ((s[..., 0] == e[..., 0]) & (s[..., 1] > e[..., 1]))
    q0 = np.where(swap[..., None], e, s)
    q1 = np.where(swap[..., None], s, e)
    d = q1 - q0
    A = -d[..., 1]
    B = d[..., 0]
    C = -(A * q0[..., 0] + B * q0[..., 1])
    f = np.where(swap, -1.0, 1.0)  # back to the triangle's own edge direction
    A, B, C = A * f, B * f, C * f
    area2 = A[:, 0] * q[:, 0, 0] + B[:, 0] * q[:, 0, 1] + C[:, 0]  # E_0 at vertex 0
    sgn = np.where(area2 < 0, -1.0, 1.0)
    # oriented edge vector (inside on the left for sgn = +1); top-left tie rule, antisymmetric
    ox = (e[..., 0] - s[..., 0]) * sgn[:, None]
    oy = (e[..., 1] - s[..., 1]) * sgn[:, None]
    toplft = (oy > 0) | ((oy == 0) & (ox < 0))
    return A, B, C, sgn, toplft, np.abs(area2)


def _closest_bary(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Barycentrics (n,3) of the point of triangle q (n,3,2) nearest to p (n,2)."""
    a, b, c = q[:, 0], q[:, 1], q[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    den = np.where(den == 0, 1.0, den)
    b1 = (d11 * d20 - d01 * d21) / den
    b2 = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - b1 - b2, b1, b2], 1)
    out = bary.copy()
    outside = (bary < 0).any(1)
    if outside.any():
        qo, po = q[outside], p[outside]
        best = np.full(len(po), np.inf)
        res = np.zeros((len(po), 3))
        for i, j in ((0, 1), (1, 2), (2, 0)):  # three edges, each vectorised
            s, e = qo[:, i], qo[:, j]
            d = e - s
            L = (d * d).sum(1)
            t = np.clip(((po - s) * d).sum(1) / np.where(L > 0, L, 1.0), 0.0, 1.0)
            dist = (((s + t[:, None] * d) - po) ** 2).sum(1)
            better = dist < best
            best = np.where(better, dist, best)
            r = np.zeros((len(po), 3))
            r[np.arange(len(po)), i] = 1 - t
            r[np.arange(len(po)), j] += t
            res = np.where(better[:, None], r, res)
        out[outside] = res
    return out


def _world(scene, tri: np.ndarray, bary3: np.ndarray):
    """World position (n,3) and unit shading normal (n,3) at barycentrics bary3 (n,3); the
    position is pulled a few offset epsilons into the triangle (`accel.inset_points`)."""
    from .accel import inset_points

    p = scene.positions[scene.triangles[tri]].astype(np.float64)
    extent = float(np.ptp(scene.positions, axis=0).max()) if len(scene.positions) else 1.0
    pos = inset_points(np.einsum("nk,nkj->nj", bary3, p), p, extent)
    nrm = np.einsum("nk,nkj->nj", bary3, scene.corner_normals[tri].astype(np.float64))
    g = _geo_normals(scene, tri).astype(np.float64)
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.where(ln > 1e-12, nrm / np.where(ln > 1e-12, ln, 1.0), g)
    return pos.astype(np.float32), nrm.astype(np.float32)


def _geo_normals(scene, tri: np.ndarray) -> np.ndarray:
    p = scene.positions[scene.triangles[tri]].astype(np.float64)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(ln > 0, ln, 1.0)).astype(np.float32)


# ----------------------------------------------------------------------------- rasterise

def _candidate_pairs(bx0, bx1, by0, by1, rows):
    """(tri-row, x, y) for every texel in each bounding box of ``rows``."""
    bw = (bx1 - bx0)[rows]
    n = bw * (by1 - by0)[rows]
    r = np.repeat(rows, n)
    off = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(np.cumsum(n) - n, n)
    bwr = bw.repeat(n)
    return r, bx0[r] + off % bwr, by0[r] + off // bwr


def rasterize(scene, atlas, index: int) -> Texels:
    """Texels of atlas ``index`` (see the module docstring for the ownership rules)."""
    W, H = atlas.sizes[index]
    tris = np.flatnonzero(np.asarray(atlas.tri_atlas) == index).astype(np.int64)
    q = _texel_coords(atlas, index, tris)
    A, B, C, sgn, toplft, area2 = _edges(q)
    warea2 = 2.0 * triangle_areas(scene.positions[scene.triangles[tris]])
    ext = float(np.ptp(scene.positions, axis=0).max()) if len(scene.positions) else 1.0
    ok = (area2 > 1e-9) & (warea2 > 1e-12 * max(ext, 1e-6) ** 2) & np.isfinite(q).all((1, 2))
    lo = np.floor(q.min(1))
    hi = np.ceil(q.max(1))
    bx0 = np.clip(lo[:, 0], 0, W).astype(np.int64)
    by0 = np.clip(lo[:, 1], 0, H).astype(np.int64)
    bx1 = np.clip(hi[:, 0], 0, W).astype(np.int64)
    by1 = np.clip(hi[:, 1], 0, H).astype(np.int64)
    nbox = np.where(ok, (bx1 - bx0) * (by1 - by0), 0)
    elen = np.hypot(A, B)  # (n,3)
    eps = 1e-7 * np.maximum(elen, 1.0)
    offs = (np.arange(SUB) + 0.5) / SUB
    sox, soy = np.meshgrid(offs, offs)
    sox, soy = sox.reshape(-1), soy.reshape(-1)
    bits = (1 << np.arange(SUB * SUB)).astype(np.uint16)

    cols: dict[str, list] = {k: [] for k in ("pix", "tri", "inside", "k3", "dist", "mask", "b")}
    rows_all = np.flatnonzero(nbox > 0)
    csum = np.cumsum(nbox[rows_all])
    total = int(csum[-1]) if len(csum) else 0
    splits = np.searchsorted(csum, np.arange(_BLOCK_PAIRS, total, _BLOCK_PAIRS), side="left")
    bounds = np.unique(np.r_[0, splits, len(rows_all)])
    for a0, a1 in zip(bounds[:-1], bounds[1:]):
        rows = rows_all[a0:a1]
        if len(rows) == 0:
            continue
        r, px, py = _candidate_pairs(bx0, bx1, by0, by1, rows)
        cx, cy = px + 0.5, py + 0.5
        Ar, Br, Cr, sr = A[r], B[r], C[r], sgn[r][:, None]
        Ec = sr * (Ar * cx[:, None] + Br * cy[:, None] + Cr)  # (P,3) inside >= 0
        half = 0.5 * (np.abs(Ar) + np.abs(Br))
        overlap = (Ec + half > eps[r]).all(1)
        r, px, py, Ec, half = r[overlap], px[overlap], py[overlap], Ec[overlap], half[overlap]
        Ar, Br, Cr, sr = Ar[overlap], Br[overlap], Cr[overlap], sr[overlap]
        tl = toplft[r]
        inside = ((Ec > 0) | ((Ec == 0) & tl)).all(1)
        full = (Ec - half >= 0).all(1)
        mask = np.where(full, np.uint16(0xFFFF), np.uint16(0))
        part = np.flatnonzero(~full)
        if len(part):
            sx = px[part, None] + sox[None, :]
            sy = py[part, None] + soy[None, :]
            Es = sr[part, None, :] * (Ar[part, None, :] * sx[..., None] + Br[part, None, :] * sy[..., None]
                                      + Cr[part, None, :])
            inn = (Es >= 0).all(2)  # (p, 16)
            mask[part] = (inn * bits).sum(1).astype(np.uint16)
        count = _POPCOUNT16[mask].astype(np.float64)
        b3 = Ec / area2[r][:, None]
        margin = b3.min(1)
        # sample point: centre, or nearest point of the triangle
        bary = np.where(inside[:, None], b3, 0.0)
        out = np.flatnonzero(~inside)
        dist = np.zeros(len(r))
        if len(out):
            pc = np.stack([px[out] + 0.5, py[out] + 0.5], 1)
            bo = _closest_bary(q[r[out]], pc)
            bo = np.clip(bo, 0.0, None)
            bo /= bo.sum(1, keepdims=True)
            bary[out] = bo
            near = np.einsum("nk,nkj->nj", bo, q[r[out]])
            dist[out] = np.hypot(*(near - pc).T)
        cols["pix"].append(py * W + px)
        cols["tri"].append(tris[r])
        cols["inside"].append(inside)
        cols["k3"].append(np.where(inside, -margin, -count))
        cols["dist"].append(dist)
        cols["mask"].append(mask)
        cols["b"].append(bary)

    if not cols["pix"]:
        return _empty(index, W, H)
    pix = np.concatenate(cols["pix"])
    tri = np.concatenate(cols["tri"])
    inside = np.concatenate(cols["inside"])
    k3 = np.concatenate(cols["k3"])
    dist = np.concatenate(cols["dist"])
    mask = np.concatenate(cols["mask"])
    bary = np.concatenate(cols["b"])
    order = np.lexsort((tri, dist, k3, ~inside, pix))
    pix_s = pix[order]
    first = np.flatnonzero(np.r_[True, pix_s[1:] != pix_s[:-1]])
    own = order[first]
    cov = _POPCOUNT16[np.bitwise_or.reduceat(mask[order], first)].astype(np.float32) / (SUB * SUB)
    otri = tri[own].astype(np.int64)
    ob = bary[own]
    pos, nrm = _world(scene, otri, ob)
    g = _geo_normals(scene, otri)
    # texel edge length in metres: sqrt(world area / uv area in texels) of the owner
    inv = np.searchsorted(tris, otri)
    ws = np.sqrt(warea2[inv] / np.maximum(area2[inv], 1e-30)).astype(np.float32)
    n = len(own)
    return Texels(atlas=index, width=W, height=H, pixel=pix_s[first].astype(np.int64),
                  triangle=otri.astype(np.int32), position=pos, normal=nrm, geo_normal=g,
                  bary=ob[:, 1:].astype(np.float32), coverage=cov,
                  center_inside=inside[own], valid=np.ones(n, bool), moved=np.zeros(n, bool),
                  world_size=ws, visible=np.full(n, FULL_FOOTPRINT, np.uint16))


def _empty(index, W, H) -> Texels:
    z3 = np.zeros((0, 3), np.float32)
    return Texels(index, W, H, np.zeros(0, np.int64), np.zeros(0, np.int32), z3, z3, z3,
                  np.zeros((0, 2), np.float32), np.zeros(0, np.float32), np.zeros(0, bool),
                  np.zeros(0, bool), np.zeros(0, bool), np.zeros(0, np.float32),
                  np.zeros(0, np.uint16))


# The texel's footprint: sample points are jittered over the central FOOTPRINT x FOOTPRINT of the
# texel square. Cycles' bake jitters over the central half (measured: across a hard sun shadow
# edge, a full-texel box puts baker's edge texels 14 % of the lit level off Cycles' (RMS), half
# a texel 1.3 %, 0.7 and 0.3 of a texel 7.6 % and 16 %), and a texel stores what Cycles' bake gives.
FOOTPRINT = 0.5


def sample_points(scene, atlas, texels: Texels, jitter: np.ndarray):
    """Points inside each texel's footprint, mapped into its triangle.

    jitter: (N, 2) in [0, 1)^2, the point ``(x + 0.5 + FOOTPRINT (jx - 0.5), y + ...)`` in image
    coordinates (row 0 at the top; jitter (0.5, 0.5) is the centre). Barycentrics are clamped
    into the texel's triangle (nearest point in UV space).
    Returns (position (N,3) float32, unit shading normal (N,3) float32, bary (N,2) float32).
    With jitter (0.5, 0.5) this reproduces `rasterize`'s sample points.
    """
    jitter = np.asarray(jitter, np.float64).reshape(-1, 2)
    tri = texels.triangle.astype(np.int64)
    q = _texel_coords(atlas, texels.atlas, tri)
    j = 0.5 + FOOTPRINT * (jitter - 0.5)
    p = np.stack([texels.x + j[:, 0], texels.y + j[:, 1]], 1)
    A, B, C, sgn, _, area2 = _edges(q)
    b3 = sgn[:, None] * (A * p[:, :1] + B * p[:, 1:] + C) / np.maximum(area2, 1e-300)[:, None]
    out = (b3 < 0).any(1)
    if out.any():
        bo = np.clip(_closest_bary(q[out], p[out]), 0.0, None)
        b3[out] = bo / bo.sum(1, keepdims=True)
    pos, nrm = _world(scene, tri, b3)
    return pos, nrm, b3[:, 1:].astype(np.float32)


@njit(**JIT)
def jitter_points(x, y, tri, jit, q, P, N, G, extent, pos, nrm, bary):
    """Points inside texels' footprints (x[i] + 0.5 + FOOTPRINT (jit[i,0] - 0.5), ...) in image
    coordinates, mapped into triangle tri[i] (nearest point in UV space when outside), as
    raster.sample_points does.

    q (T,3,2) image coordinates of triangle corners in this atlas; P (T,3,3) corner positions;
    N (T,3,3) corner normals; G (T,3) geometric normals (used where the normal vanishes);
    extent: the scene's size (for the inset).
    Writes pos (M,3), nrm (M,3) and bary (M,2) = (b1, b2) of the point before the inset,
    float64."""
    m = x.shape[0]
    b = np.empty(3)
    for i in range(m):
        t = tri[i]
        px = x[i] + 0.5 + FOOTPRINT * (jit[i, 0] - 0.5)
        py = y[i] + 0.5 + FOOTPRINT * (jit[i, 1] - 0.5)
        ax, ay = q[t, 0, 0], q[t, 0, 1]
        bx, by = q[t, 1, 0], q[t, 1, 1]
        cx, cy = q[t, 2, 0], q[t, 2, 1]
        area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        inside = False
        if area2 != 0.0:
            b[0] = ((cx - bx) * (py - by) - (cy - by) * (px - bx)) / area2
            b[1] = ((ax - cx) * (py - cy) - (ay - cy) * (px - cx)) / area2
            b[2] = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) / area2
            inside = b[0] >= 0.0 and b[1] >= 0.0 and b[2] >= 0.0
        if not inside:  # nearest point of the triangle: on one of its edges
            best = math.inf
            for e in range(3):
                s0, s1 = q[t, e, 0], q[t, e, 1]
                f = (e + 1) % 3
                d0, d1 = q[t, f, 0] - s0, q[t, f, 1] - s1
                L = d0 * d0 + d1 * d1
                u = ((px - s0) * d0 + (py - s1) * d1) / L if L > 0.0 else 0.0
                u = min(max(u, 0.0), 1.0)
                ex, ey = s0 + u * d0 - px, s1 + u * d1 - py
                dist = ex * ex + ey * ey
                if dist < best:
                    best = dist
                    b[0] = b[1] = b[2] = 0.0
                    b[e] = 1.0 - u
                    b[f] += u
        bary[i, 0], bary[i, 1] = b[1], b[2]
        for c in range(3):
            pos[i, c] = b[0] * P[t, 0, c] + b[1] * P[t, 1, c] + b[2] * P[t, 2, c]
            nrm[i, c] = b[0] * N[t, 0, c] + b[1] * N[t, 1, c] + b[2] * N[t, 2, c]
        # pulled a few offset epsilons towards the centroid (baker.accel.inset_points)
        vx = (P[t, 0, 0] + P[t, 1, 0] + P[t, 2, 0]) / 3.0 - pos[i, 0]
        vy = (P[t, 0, 1] + P[t, 1, 1] + P[t, 2, 1]) / 3.0 - pos[i, 1]
        vz = (P[t, 0, 2] + P[t, 1, 2] + P[t, 2, 2]) / 3.0 - pos[i, 2]
        L = math.sqrt(vx * vx + vy * vy + vz * vz)
        if L > 0.0:
            step = min(INSET * float(ray_epsilon(pos[i, 0], pos[i, 1], pos[i, 2], extent)), 0.5 * L) / L
            pos[i, 0] += vx * step
            pos[i, 1] += vy * step
            pos[i, 2] += vz * step
        ln = math.sqrt(nrm[i, 0] ** 2 + nrm[i, 1] ** 2 + nrm[i, 2] ** 2)
        for c in range(3):
            nrm[i, c] = nrm[i, c] / ln if ln > 1e-12 else G[t, c]


def visible_jitter(jitter: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Map jitter (M,2) float64 in [0,1)^2 uniformly onto the visible cells of each footprint.

    visible: (M,) uint16 cell masks (`Texels.visible`, nonzero). The visible cells, in bit
    order, are laid side by side along x: ``jitter[:, 0] * count`` picks the cell and its
    fraction the x inside it, so stratified jitter stays stratified over the visible part
    (`TexelJitter` leaves texels with a full footprint alone). Returns (M,2) float64."""
    jitter = np.asarray(jitter, np.float64)
    bits = ((visible.astype(np.int64)[:, None] >> np.arange(CELLS * CELLS)) & 1).astype(bool)
    count = bits.sum(1)
    u = jitter[:, 0] * count
    k = np.minimum(u.astype(np.int64), count - 1)
    cell = np.argmax(bits & (np.cumsum(bits, 1) == (k + 1)[:, None]), axis=1)
    x = (cell % CELLS + np.clip(u - k, 0.0, 1.0)) / CELLS
    y = (cell // CELLS + jitter[:, 1]) / CELLS
    return np.minimum(np.stack([x, y], 1), 1.0 - 2.0 ** -53)


class TexelJitter:
    """Jittered sample points on the texels of a scene's atlases, compiled
    (`jitter_points`, the same map as `sample_points`). Jitter goes over the visible
    cells of each footprint only (`Texels.visible`, `visible_jitter`): a point inside or
    behind the geometry a texel runs into would add darkness (or, on the far side of a wall,
    light) that its visible part does not get. A texel with no visible cell keeps the leak
    guard's point. The path tracer's and radiosity's texel points."""

    def __init__(self, scene, atlas, geo_normals: np.ndarray, extent: float):
        self.atlas = atlas
        self.corner_pos = np.ascontiguousarray(scene.positions[scene.triangles], np.float64)
        self.corner_nrm = np.ascontiguousarray(scene.corner_normals, np.float64)
        self.geo = np.ascontiguousarray(geo_normals, np.float64)
        self.extent = float(extent)
        self._corners: dict[int, np.ndarray] = {}

    def corners(self, index: int) -> np.ndarray:
        """(T,3,2) float64 image coordinates of every triangle's corners in atlas ``index``."""
        if index not in self._corners:
            tris = np.arange(len(self.atlas.uvs))
            self._corners[index] = np.ascontiguousarray(_texel_coords(self.atlas, index, tris),
                                                        np.float64)
        return self._corners[index]

    def points(self, texels: Texels, rows: np.ndarray, jitter: np.ndarray):
        """(position (M,3), shading normal (M,3), bary (M,2)) float64 of texels ``rows`` at
        jitter (M,2) in [0,1)^2 (the footprint's coordinates, as `sample_points`)."""
        m = len(rows)
        pos, nrm, bary = np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 2))
        pix = texels.pixel[rows].astype(np.int64)  # not texels.x: that is every texel's
        jitter = np.array(jitter, np.float64).reshape(-1, 2)
        vis = texels.visible[rows]
        part = np.flatnonzero((vis != FULL_FOOTPRINT) & (vis != 0))
        if len(part):
            jitter[part] = visible_jitter(jitter[part], vis[part])
        jitter_points(pix % texels.width, pix // texels.width, texels.triangle[rows].astype(np.int64),
                      jitter, self.corners(texels.atlas),
                      self.corner_pos, self.corner_nrm, self.geo, self.extent, pos, nrm, bary)
        fixed = vis == 0
        if fixed.any():
            pos[fixed] = texels.position[rows[fixed]]
        return pos, nrm, bary


# ----------------------------------------------------------------------------- leak guard

TANGENT_RAYS = 8
HEMISPHERE_RAYS = 16
INVALID_BACKFACE_FRACTION = 0.5


def _frames(n: np.ndarray):
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t = np.cross(n, a)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return t, np.cross(n, t)


def _hemisphere_dirs(k: int) -> np.ndarray:
    """k fixed, well spread, cosine-distributed local directions (z up)."""
    i = np.arange(k) + 0.5
    r = np.sqrt(i / k)
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - r * r)], 1)


LEAK_GUARD_TEXELS = 1 << 16
"""Texels per pass of the leak guard: each texel's rays (8 tangent, 16 hemisphere, 25 footprint
segments) and their hits take ~2.5 KB, so a pass's scratch is ~170 MB whatever the atlas. Each
texel's verdict depends on its own rays only: the passes give what one would."""


def leak_guard(scene, accel, texels: Texels, atlas=None) -> Texels:
    """`guard_texels` over `LEAK_GUARD_TEXELS` texels at a time. Returns a new Texels."""
    n = len(texels)
    if n <= LEAK_GUARD_TEXELS:
        return guard_texels(scene, accel, texels, atlas)
    parts = [guard_texels(scene, accel, texels.take(slice(a, a + LEAK_GUARD_TEXELS)), atlas)
             for a in range(0, n, LEAK_GUARD_TEXELS)]
    return replace(texels, **{k: np.concatenate([getattr(t, k) for t in parts])
                              for k in ("position", "moved", "valid", "visible")})


def guard_texels(scene, accel, texels: Texels, atlas=None) -> Texels:
    """Move texel sample points out of geometry, or mark them invalid, and mark the visible
    part of each footprint.

    1. From each point (lifted off its surface) cast TANGENT_RAYS rays in the tangent plane,
       tilted slightly up, as long as the texel diagonal. A hit on a *back* face (the ray
       leaves through a surface from behind: we are inside or behind it) offers a point just
       past the hit, projected back onto the texel's surface plane. The nearest offer that
       lies on the texel's own surface (`_on_own_surface`) moves the point (``moved``): past
       the end of its face the plane holds only air, or another object's face (the room
       beyond a shared wall, whose light the texel must not take).
    2. From the (moved) point cast HEMISPHERE_RAYS cosine-spread rays; if at least
       INVALID_BACKFACE_FRACTION of them hit back faces, the point is still enclosed
       (``valid`` = False).
    3. Texels with geometry within their diagonal, or moved: a segment from the point to
       each corner of the footprint's CELLS x CELLS cells; a cell whose four corners are all
       in sight is visible (``visible``). Cells inside a box the texel runs into, or behind
       a wall it reaches across, are not; a jittered sample there would darken a junction or
       bring in the far side's light. Needs the lightmap UVs (``atlas``, else
       ``scene.lightmap_uvs``); without them moved texels keep their one point.
    The rays are made and judged by compiled loops and go to ``accel`` in four batches.
    Returns a new Texels.
    """
    N = len(texels)
    if N == 0:
        return texels
    p = np.ascontiguousarray(texels.position, np.float64)
    n = np.ascontiguousarray(texels.geo_normal, np.float64)
    s = texels.world_size.astype(np.float64) * np.sqrt(2.0)
    t, b = _frames(n)
    gn = np.ascontiguousarray(accel.geo_normals, np.float32)
    eps = accel.epsilon(p).astype(np.float64)
    # 1. tangent rays; their offers, kept where they land on the texel's own surface
    K = TANGENT_RAYS
    org = np.empty((N * K, 3), np.float32)
    dirs = np.empty((N * K, 3), np.float64)
    tmax = np.empty(N * K, np.float32)
    _tangent_rays(p, n, t, b, s, eps, org, dirs, tmax)
    hit, th, _, _ = accel.intersect(org, dirs.astype(np.float32), tmax)
    offer = np.empty((N * K, 3))
    ok = np.zeros(N * K, np.bool_)
    _move_offers(p, n, s, eps, dirs, hit, th, gn, K, offer, ok)
    r = np.flatnonzero(ok)
    ok[r] = _on_own_surface(scene, accel, offer[r], n[r // K], eps[r // K],
                            texels.triangle[r // K])
    newp = p.copy()
    moved = np.zeros(N, np.bool_)
    _take_nearest(th, ok, offer, K, newp, moved)
    # 2. enclosure test
    loc = _hemisphere_dirs(HEMISPHERE_RAYS)
    eps2 = accel.epsilon(newp).astype(np.float64)
    org2 = np.empty((N * HEMISPHERE_RAYS, 3), np.float32)
    dirs2 = np.empty((N * HEMISPHERE_RAYS, 3), np.float64)
    _hemisphere_rays(newp, n, t, b, eps2, loc, org2, dirs2)
    hh, _, _, _ = accel.intersect(org2, dirs2.astype(np.float32))
    frac = np.empty(N)
    _back_fraction(dirs2, hh, gn, HEMISPHERE_RAYS, frac)
    valid = texels.valid & (frac < INVALID_BACKFACE_FRACTION)
    moved |= texels.moved
    # 3. the visible part of the footprint, where geometry is near
    near = (hit.reshape(N, K) >= 0).any(1) | moved
    visible = np.where(moved, np.uint16(0), texels.visible).astype(np.uint16)
    uvs = atlas.uvs if atlas is not None else scene.lightmap_uvs
    rows = np.flatnonzero(near & valid)
    if uvs is not None and len(rows):
        visible[rows] = _footprint_cells(scene, accel, texels, uvs, rows, newp[rows], eps2[rows])
    return replace(texels, position=newp.astype(np.float32), moved=moved, valid=valid,
                   visible=visible)


def _on_own_surface(scene, accel, q, n, eps, tri) -> np.ndarray:
    """(M,) bool: points q (M,3) lie on a front face of the object of triangle tri (M,), in
    the plane with unit normal n (M,3): a short ray down through q from just above it hits
    such a face (eps (M,): the offset distance)."""
    lift = 2.0 * eps
    h, _, _, _ = accel.intersect((q + n * lift[:, None]).astype(np.float32), (-n).astype(np.float32),
                                 (2.0 * lift).astype(np.float32))
    hs = np.maximum(h, 0)
    obj = np.asarray(scene.tri_object)
    same = obj[hs] == obj[np.asarray(tri, np.int64)]
    coplanar = np.einsum("ij,ij->i", accel.geo_normals[hs].astype(np.float64), n) > 0.999
    return (h >= 0) & same & coplanar


def _footprint_cells(scene, accel, texels, uvs, rows, origin, eps) -> np.ndarray:
    """(M,) uint16 `Texels.visible` masks of texels ``rows`` (M,) seen from their points
    origin (M,3) float64: the (CELLS+1)^2 cell corners (mapped into the texel's triangle as
    the jitter is) each get a segment from the point, both lifted eps (M,) off the surface;
    a cell is visible when nothing blocks the segments to its four corners."""
    W, H = texels.width, texels.height
    uv = np.asarray(uvs, np.float64)
    q = np.ascontiguousarray(np.stack([uv[..., 0] * W, (1.0 - uv[..., 1]) * H], -1))
    g = np.arange(CELLS + 1) / CELLS
    gx, gy = np.meshgrid(g, g)
    grid = np.c_[gx.ravel(), gy.ravel()]  # corner (i, j) at row j * (CELLS + 1) + i
    C = len(grid)
    m = len(rows)
    rr = np.repeat(rows, C)
    pix = texels.pixel[rr].astype(np.int64)
    pos, nrm, _ = np.empty((m * C, 3)), np.empty((m * C, 3)), np.empty((m * C, 2))
    jitter_points(pix % W, pix // W, texels.triangle[rr].astype(np.int64), np.tile(grid, (m, 1)),
                  q, np.ascontiguousarray(scene.positions[scene.triangles], np.float64),
                  np.ascontiguousarray(scene.corner_normals, np.float64),
                  np.ascontiguousarray(accel.geo_normals, np.float64), accel.extent, pos, nrm,
                  np.empty((m * C, 2)))
    nn = texels.geo_normal[rr].astype(np.float64)
    e = np.repeat(eps, C)[:, None]
    o = np.repeat(origin, C, axis=0) + nn * e
    d = pos + nn * e - o
    short = np.einsum("ij,ij->i", d, d) < 1e-18
    blocked = accel.occluded(o.astype(np.float32), np.where(short[:, None], nn, d).astype(np.float32),
                             np.where(short, 0.0, 1.0).astype(np.float32))
    clear = (~blocked | short).reshape(m, CELLS + 1, CELLS + 1)  # [texel, j, i]
    cell = clear[:, :-1, :-1] & clear[:, :-1, 1:] & clear[:, 1:, :-1] & clear[:, 1:, 1:]
    bits = (1 << np.arange(CELLS * CELLS)).astype(np.int64)
    return (cell.reshape(m, -1) * bits).sum(1).astype(np.uint16)


@njit(nogil=True, cache=True)
def _tangent_rays(p, n, t, b, s, eps, org, dirs, tmax):
    """Ray k of texel i (row i * K + k): from p + eps n along the unit of
    cos(a_k) t + sin(a_k) b + 0.05 n, a_k = (k + 1/2) 2 pi / K, as long as s[i]."""
    m = p.shape[0]
    k_n = org.shape[0] // max(m, 1)
    for i in range(m):
        for k in range(k_n):
            a = (k + 0.5) * (2.0 * np.pi / k_n)
            ca, sa = np.cos(a), np.sin(a)
            r = i * k_n + k
            ln = 0.0
            for c in range(3):
                v = ca * t[i, c] + sa * b[i, c] + 0.05 * n[i, c]
                dirs[r, c] = v
                ln += v * v
            ln = np.sqrt(ln)
            for c in range(3):
                dirs[r, c] /= ln
                org[r, c] = np.float32(p[i, c] + eps[i] * n[i, c])
            tmax[r] = np.float32(s[i])


@njit(nogil=True, cache=True)
def _move_offers(p, n, s, eps, dirs, hit, th, gn, k_n, offer, ok):
    """Each tangent ray's back-face hit (within s) offers a point past the hit, back on the
    texel's plane: offer[r], ok[r]."""
    m = p.shape[0]
    for i in range(m):
        for k in range(k_n):
            r = i * k_n + k
            h = hit[r]
            if h < 0 or not th[r] <= s[i]:
                continue
            if dirs[r, 0] * gn[h, 0] + dirs[r, 1] * gn[h, 1] + dirs[r, 2] * gn[h, 2] <= 0.0:
                continue
            ok[r] = True
            step = th[r] + max(0.05 * s[i], 4.0 * eps[i])
            q0 = p[i, 0] + eps[i] * n[i, 0] + dirs[r, 0] * step
            q1 = p[i, 1] + eps[i] * n[i, 1] + dirs[r, 1] * step
            q2 = p[i, 2] + eps[i] * n[i, 2] + dirs[r, 2] * step
            off = (q0 - p[i, 0]) * n[i, 0] + (q1 - p[i, 1]) * n[i, 1] + (q2 - p[i, 2]) * n[i, 2]
            offer[r, 0] = q0 - n[i, 0] * off
            offer[r, 1] = q1 - n[i, 1] * off
            offer[r, 2] = q2 - n[i, 2] * off


@njit(nogil=True, cache=True)
def _take_nearest(th, ok, offer, k_n, newp, moved):
    """Each texel takes the offer of its nearest accepted hit (newp[i], moved[i])."""
    for i in range(newp.shape[0]):
        best, rb = np.inf, -1
        for k in range(k_n):
            r = i * k_n + k
            if ok[r] and th[r] < best:
                best, rb = th[r], r
        if rb >= 0:
            moved[i] = True
            for c in range(3):
                newp[i, c] = offer[rb, c]


@njit(nogil=True, cache=True)
def _hemisphere_rays(p, n, t, b, eps, loc, org, dirs):
    """Ray k of texel i: from p + eps n along loc[k] in the frame (t, b, n)."""
    m = p.shape[0]
    k_n = loc.shape[0]
    for i in range(m):
        for k in range(k_n):
            r = i * k_n + k
            for c in range(3):
                dirs[r, c] = loc[k, 0] * t[i, c] + loc[k, 1] * b[i, c] + loc[k, 2] * n[i, c]
                org[r, c] = np.float32(p[i, c] + eps[i] * n[i, c])


@njit(nogil=True, cache=True)
def _back_fraction(dirs, hit, gn, k_n, out):
    """out[i]: the share of texel i's k_n rays that hit a back face."""
    for i in range(out.shape[0]):
        cnt = 0
        for k in range(k_n):
            r = i * k_n + k
            h = hit[r]
            if h >= 0 and dirs[r, 0] * gn[h, 0] + dirs[r, 1] * gn[h, 1] + dirs[r, 2] * gn[h, 2] > 0.0:
                cnt += 1
        out[i] = cnt / k_n
