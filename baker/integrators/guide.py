"""Guiding bounces to bright secondary surfaces: the ceiling round a light, a sunlit patch.

Cosine bounces find such surfaces rarely and then return a large value: fireflies, the
noise that dominates a lightmap lit by a light close to a wall (the Cornell box's light
hangs 1 cm under the ceiling and, being two-sided, fills the gap with light that leaks out
through a 1 cm slit). A guided vertex draws its bounce from a mixture: with probability
alpha the usual cosine-weighted direction, otherwise a point y picked directly on a bright
surface (the ray p -> y is then a shadow ray, and y the next vertex if it is visible). The
throughput is divided by the mixture's density of the point actually reached
(one-sample MIS, balance heuristic), so the estimate stays unbiased whatever the guide picks;
the guide only moves variance.

The guide's density is piecewise constant on the lightmap grid: a cell (texel) c of atlas a
is picked with probability ``prob[o, c]`` for a vertex on object o, then a uniform point of
the cell's square in image space, kept only if it falls inside the triangle that owns the
cell (``owner``). A point of triangle t in cell c therefore has area density
``prob[o, c] * jac[t]`` (``jac``: cells per square metre of t) when ``owner[c] == t``, else 0
-- what the kernels evaluate for cosine bounces that hit a guided cell (`_guide_pdf`).

The cells come from a short direct-light pilot (`path_bake.plan_guide`): reflected radiance
albedo x (E/pi) of each texel, the leak guard's invalid texels included (the ceiling hidden
above a light is the brightest surface of all), over the texels brighter than ``CONTRAST``
times the scene's area-weighted mean. Each object weighs them by power times an unoccluded
form factor from its triangles, so a vertex never aims at cells behind it or in its own plane;
an object that sees none is not guided. Guiding stops after ``depth`` vertices: each guided
bounce that finds no bright cell carries a factor up to 1/alpha, and paths that stay long in
a cavity (the gap above the light) would compound it.

Guiding helps where one bright surface lights the rest: on the Cornell box (256 spp, noise of
the compared texels) the walls' relative error is 0.095 guided against 0.14 unguided, the whole
box's 0.111 against 0.135, in 10 % less time (guided rays that find their point hidden end
the path). It is off by default (``--guide-depth 0``) because on the room and the props floor
it makes the bake noisier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ..accel import ray_epsilon
from ..color import LUMA
from ..jit import HELPER, JIT
from ..sampling import PI, concentric_disk, local_to_world

CONTRAST = 4.0  # a cell is guided when brighter than this many times the mean radiance
PILOT_SAMPLES = 8
ALPHA = 0.75  # share of a guided vertex's bounces drawn by cosine sampling
MAX_CELLS = 4096  # the brightest cells are guided, at most this many
DIMS = 2  # per guided vertex: technique, cell (the point in the cell uses the bounce's two)


class GuideTable(NamedTuple):
    """The guide's flat int64 / float64 tables, what `guide_bounce` / `guide_mix` read.

    base, width, height: (T,) offset of each triangle's atlas in the cell arrays (-1: none)
        and that atlas' size; q: (T,3,2) image coordinates of its corners; jac: (T,) cells
        per square metre; corner_pos: (T,3,3).
    owner: (C,) the triangle owning each cell (-1: none); cand: (C,) the cell's index among
        the guided cells (-1: not guided).
    prob, cdf: (O, K) each receiving object's probability of each guided cell and its running
        sum; alpha: (O,) the share of that object's bounces drawn by cosine sampling (1: the
        object sees none of the bright cells and is never guided).
    tri, x, y: (K,) each guided cell's owner, column and row.
    """

    base: np.ndarray
    width: np.ndarray
    height: np.ndarray
    q: np.ndarray
    jac: np.ndarray
    owner: np.ndarray
    cand: np.ndarray
    prob: np.ndarray
    cdf: np.ndarray
    alpha: np.ndarray
    tri: np.ndarray
    x: np.ndarray
    y: np.ndarray
    corner_pos: np.ndarray


@dataclass
class Guide:
    """A bake's guide: its `GuideTable` (whose arrays read as the guide's own: ``g.alpha``),
    tri_object (T,) the object of each triangle, and depth: guided vertices are those with
    depth < ``depth``."""

    table: GuideTable
    tri_object: np.ndarray
    depth: int = 2

    def __getattr__(self, name):
        if name == "table":  # not set yet (copy, pickle): no table to look in
            raise AttributeError(name)
        return getattr(self.table, name)

    @property
    def cells(self) -> int:
        return int(self.table.tri.size)


def build(scene, atlas, texel_sets, radiance, depth: int = 2,
          contrast: float = CONTRAST, max_cells: int = MAX_CELLS) -> Guide | None:
    """The guide for reflected radiance ``radiance[i]`` ((N_i,3) for every texel of
    texel_sets[i], valid or not) on the atlases' texels; None when no texel stands out."""
    from ..raster import _texel_coords

    T = len(scene.triangles)
    sizes = [(int(w), int(h)) for w, h in atlas.sizes]
    offsets = np.cumsum([0] + [w * h for w, h in sizes])
    tri_atlas = np.asarray(atlas.tri_atlas, np.int64)
    base = np.where(tri_atlas >= 0, offsets[np.maximum(tri_atlas, 0)], -1).astype(np.int64)
    width = np.array([sizes[a][0] if a >= 0 else 0 for a in tri_atlas], np.int64)
    height = np.array([sizes[a][1] if a >= 0 else 0 for a in tri_atlas], np.int64)
    q = np.zeros((T, 3, 2))
    for a in range(atlas.count):
        tris = np.flatnonzero(tri_atlas == a)
        q[tris] = _texel_coords(atlas, a, tris)
    uv_area = 0.5 * np.abs((q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1])
                           - (q[:, 1, 1] - q[:, 0, 1]) * (q[:, 2, 0] - q[:, 0, 0]))
    p = scene.positions[scene.triangles].astype(np.float64)
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    world_area = 0.5 * np.linalg.norm(cross, axis=1)
    normal = cross / np.maximum(2.0 * world_area, 1e-300)[:, None]
    jac = np.where((world_area > 0) & (tri_atlas >= 0), uv_area / np.maximum(world_area, 1e-300), 0.0)

    C = int(offsets[-1])
    owner = np.full(C, -1, np.int64)
    flat_cells, flat_lum, flat_area, flat_pos = [], [], [], []
    for tx, rad in zip(texel_sets, radiance):
        cells = offsets[tx.atlas] + tx.pixel.astype(np.int64)
        owner[cells] = tx.triangle
        tri = tx.triangle
        flat_cells.append(cells)
        flat_lum.append(np.asarray(rad, np.float64) @ LUMA)
        flat_area.append(np.where(jac[tri] > 0, tx.coverage / np.maximum(jac[tri], 1e-300), 0.0))
        flat_pos.append(tx.position.astype(np.float64))
    if not flat_cells:
        return None
    cells, lum, area, pos = map(np.concatenate, (flat_cells, flat_lum, flat_area, flat_pos))
    lum = np.where(np.isfinite(lum), np.maximum(lum, 0.0), 0.0)
    mean = float((lum * area).sum() / max(area.sum(), 1e-300))
    emissive = scene.triangle_emission().max(axis=1) > 0  # lights are sampled as lights
    bright = np.flatnonzero((lum > contrast * mean) & (area > 0) & ~emissive[owner[cells]])
    if not mean > 0 or not bright.size:
        return None
    power = lum[bright] * area[bright]
    if bright.size > max_cells:
        bright = bright[np.argsort(-power)[:max_cells]]
        power = lum[bright] * area[bright]
    k_cell, k_pos, k_tri = cells[bright], pos[bright], owner[cells[bright]]
    k_nrm = normal[k_tri]

    # each receiving object's share of each cell: the cell's power times an unoccluded form
    # factor to the object's triangles (so cells behind it, or in its own plane, get none)
    n_obj = len(scene.objects)
    weight = np.zeros((n_obj, bright.size))
    centre = p.mean(axis=1)
    tri_object = np.asarray(scene.tri_object, np.int64)
    for o in range(n_obj):
        tris = np.flatnonzero(tri_object == o)
        for chunk in np.array_split(tris, max(1, tris.size // 256)):
            d = k_pos[None, :, :] - centre[chunk, None, :]  # receiver -> cell
            d2 = np.maximum((d * d).sum(-1), 1e-300)
            cos_r = np.abs((normal[chunk, None, :] * d).sum(-1))
            cos_c = np.maximum(-(k_nrm[None, :, :] * d).sum(-1), 0.0)
            weight[o] += (world_area[chunk, None] * cos_r * cos_c / (d2 * d2)).sum(0)
    weight *= power[None, :]
    total = weight.sum(1)
    alpha = np.where(total > 0, ALPHA, 1.0)
    prob = weight / np.where(total > 0, total, 1.0)[:, None]
    cdf = np.cumsum(prob, axis=1)
    cdf /= np.where(cdf[:, -1:] > 0, cdf[:, -1:], 1.0)
    cand = np.full(C, -1, np.int64)
    cand[k_cell] = np.arange(bright.size)
    local = k_cell - base[k_tri]
    x, y = local % width[k_tri], local // width[k_tri]
    def c64(a):
        return np.ascontiguousarray(a, np.float64)

    def i64(a):
        return np.ascontiguousarray(a, np.int64)

    table = GuideTable(base=i64(base), width=i64(width), height=i64(height), q=c64(q), jac=c64(jac),
                       owner=i64(owner), cand=i64(cand), prob=c64(prob), cdf=c64(cdf), alpha=c64(alpha),
                       tri=i64(k_tri), x=i64(x), y=i64(y), corner_pos=c64(p))
    return Guide(table, tri_object=i64(tri_object), depth=int(depth))


# ----------------------------------------------------------------------------- compiled


@njit(**HELPER)
def _guide_pdf(o, h, b1, b2, gt):
    """Area density (1/m^2) with which `guide_bounce` picks the point (b1, b2) of triangle h
    for a vertex on object o."""
    g_base, g_w, g_h, g_q, g_jac = gt.base, gt.width, gt.height, gt.q, gt.jac
    g_owner, g_cand, g_prob = gt.owner, gt.cand, gt.prob
    base = g_base[h]
    if base < 0:
        return 0.0
    b0 = 1.0 - b1 - b2
    x = b0 * g_q[h, 0, 0] + b1 * g_q[h, 1, 0] + b2 * g_q[h, 2, 0]
    y = b0 * g_q[h, 0, 1] + b1 * g_q[h, 1, 1] + b2 * g_q[h, 2, 1]
    ix, iy = int(math.floor(x)), int(math.floor(y))
    if ix < 0 or iy < 0 or ix >= g_w[h] or iy >= g_h[h]:
        return 0.0
    c = base + iy * g_w[h] + ix
    k = g_cand[c]
    if g_owner[c] != h or k < 0:
        return 0.0
    return g_prob[o, k] * g_jac[h]


@njit(**JIT)
def guide_bounce(P, Ns, Ng, obj, u, ug, extent, gt, geo_n, org, dirs, pdf_cos, above, tmax, g_hit, g_b1,
                 g_b2, g_t):
    """Guided bounces from vertices on objects obj (m,): a share g_alpha[obj] of the paths
    bounce cosine-weighted (as `bounce_rays`,
    tmax = inf, g_hit = -1); the others aim at a point y of a bright cell (`_guide_pdf`):
    their ray is a shadow ray p -> y (tmax), and y (triangle g_hit, barycentrics g_b1, g_b2,
    at distance g_t along dirs) becomes the next vertex if nothing blocks it. ug: (m, 2) technique and cell uniforms;
    u[:, 5:7] place the cosine direction or the point in the cell. pdf_cos: cos/pi of the
    direction taken; above: it leaves on the geometric normal's side (False: the path ends)."""
    g_q, g_cdf, g_alpha, g_tri, g_x, g_y = gt.q, gt.cdf, gt.alpha, gt.tri, gt.x, gt.y
    corner_pos = gt.corner_pos
    m = P.shape[0]
    n = g_cdf.shape[1]
    for i in range(m):
        o = obj[i]
        g_hit[i] = -1
        g_b1[i] = g_b2[i] = 0.0
        tyx = tyy = tyz = 0.0
        tmax[i] = np.float32(1e30)
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        if ug[i, 0] < g_alpha[o]:
            dx, dy = concentric_disk(u[i, 5], u[i, 6])
            dz = math.sqrt(max(0.0, 1.0 - dx * dx - dy * dy))
            wx, wy, wz = local_to_world(dx, dy, dz, nx, ny, nz)
        else:
            above[i] = False
            pdf_cos[i] = 0.0
            dirs[i, 0], dirs[i, 1], dirs[i, 2] = 0.0, 0.0, 1.0
            for c in range(3):
                org[i, c] = np.float32(P[i, c])
            lo, hi = 0, n
            while lo < hi:
                mid = (lo + hi) // 2
                if g_cdf[o, mid] <= ug[i, 1]:
                    lo = mid + 1
                else:
                    hi = mid
            k = min(lo, n - 1)
            h = g_tri[k]
            qx, qy = g_x[k] + u[i, 5], g_y[k] + u[i, 6]
            ax, ay = g_q[h, 0, 0], g_q[h, 0, 1]
            bx, by = g_q[h, 1, 0], g_q[h, 1, 1]
            cx, cy = g_q[h, 2, 0], g_q[h, 2, 1]
            area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            if area2 == 0.0:
                continue
            b0 = ((cx - bx) * (qy - by) - (cy - by) * (qx - bx)) / area2
            b1 = ((ax - cx) * (qy - cy) - (ay - cy) * (qx - cx)) / area2
            b2 = 1.0 - b0 - b1
            if b0 < 0.0 or b1 < 0.0 or b2 < 0.0:
                continue  # outside the cell's triangle: this path ends here
            yx = b0 * corner_pos[h, 0, 0] + b1 * corner_pos[h, 1, 0] + b2 * corner_pos[h, 2, 0]
            yy = b0 * corner_pos[h, 0, 1] + b1 * corner_pos[h, 1, 1] + b2 * corner_pos[h, 2, 1]
            yz = b0 * corner_pos[h, 0, 2] + b1 * corner_pos[h, 1, 2] + b2 * corner_pos[h, 2, 2]
            vx, vy, vz = yx - px, yy - py, yz - pz
            d = math.sqrt(vx * vx + vy * vy + vz * vz)
            if not d > 0.0:
                continue
            wx, wy, wz = vx / d, vy / d, vz / d
            gx, gy, gz = geo_n[h, 0], geo_n[h, 1], geo_n[h, 2]
            if gx * wx + gy * wy + gz * wz > 0.0:
                gx, gy, gz = -gx, -gy, -gz
            eps_y = ray_epsilon(yx, yy, yz, extent)
            g_hit[i], g_b1[i], g_b2[i] = h, b1, b2
            tmax[i] = np.float32(-1.0)  # set below once the origin is known
            tyx, tyy, tyz = yx + gx * eps_y, yy + gy * eps_y, yz + gz * eps_y
        gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
        side = 1.0 if gd >= 0.0 else -1.0
        eps = ray_epsilon(px, py, pz, extent)
        for c in range(3):
            org[i, c] = np.float32(P[i, c] + Ng[i, c] * side * eps)
        if g_hit[i] >= 0:  # aim from the offset origin at y lifted towards p
            sx_, sy_, sz_ = tyx - org[i, 0], tyy - org[i, 1], tyz - org[i, 2]
            sl = math.sqrt(sx_ * sx_ + sy_ * sy_ + sz_ * sz_)
            if not sl > 0.0:
                g_hit[i] = -1
                continue
            wx, wy, wz = sx_ / sl, sy_ / sl, sz_ / sl
            tmax[i] = np.float32(sl * (1.0 - 1e-5) - 4.0 * eps_y)
            g_t[i] = sl  # the next vertex: y, lifted by one offset towards p
            gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
        pdf_cos[i] = max(wx * nx + wy * ny + wz * nz, 0.0) / PI
        above[i] = gd > 0.0 and pdf_cos[i] > 0.0
        dirs[i, 0], dirs[i, 1], dirs[i, 2] = wx, wy, wz


@njit(**JIT)
def guide_mix(obj, gt, dirs, pdf_cos, above, tri, t, hu, hv, geo_n, pdf_mix, scale):
    """The mixture's solid-angle density of each bounce, alpha cos/pi + (1 - alpha) x the
    guide's density of the point hit (area density x t^2 / |cos|), and scale = cos/pi / it."""
    for i in range(tri.shape[0]):
        o = obj[i]
        alpha = gt.alpha[o]
        p = alpha * pdf_cos[i]
        h = tri[i]
        if above[i] and h >= 0 and alpha < 1.0:
            pg = _guide_pdf(o, h, float(hu[i]), float(hv[i]), gt)
            if pg > 0.0:
                cos_y = abs(geo_n[h, 0] * dirs[i, 0] + geo_n[h, 1] * dirs[i, 1]
                            + geo_n[h, 2] * dirs[i, 2])
                th = float(t[i])
                p += (1.0 - alpha) * pg * th * th / cos_y if cos_y > 0.0 else math.inf
        pdf_mix[i] = p
        scale[i] = pdf_cos[i] / p if p > 0.0 else 0.0
