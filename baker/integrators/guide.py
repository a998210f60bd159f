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
-- what the kernels evaluate for cosine bounces that hit a guided cell (`kernels._guide_pdf`).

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

from dataclasses import dataclass

import numpy as np

from ..color import LUMA

CONTRAST = 4.0  # a cell is guided when brighter than this many times the mean radiance
PILOT_SAMPLES = 8
ALPHA = 0.75  # share of a guided vertex's bounces drawn by cosine sampling
MAX_CELLS = 4096  # the brightest cells are guided, at most this many
DIMS = 2  # per guided vertex: technique, cell (the point in the cell uses the bounce's two)


@dataclass
class Guide:
    """Flat int64 / float64 tables read by `kernels.guide_bounce` / `guide_mix`.

    base, width, height: (T,) offset of each triangle's atlas in the cell arrays (-1: none)
        and that atlas' size; q: (T,3,2) image coordinates of its corners; jac: (T,) cells
        per square metre; corner_pos: (T,3,3); tri_object: (T,) the object of each triangle.
    owner: (C,) the triangle owning each cell (-1: none); cand: (C,) the cell's index among
        the guided cells (-1: not guided).
    prob, cdf: (O, K) each receiving object's probability of each guided cell and its running
        sum; alpha: (O,) the share of that object's bounces drawn by cosine sampling (1: the
        object sees none of the bright cells and is never guided).
    tri, x, y: (K,) each guided cell's owner, column and row.
    depth: guided vertices are those with depth < ``depth``.
    """

    base: np.ndarray
    width: np.ndarray
    height: np.ndarray
    q: np.ndarray
    jac: np.ndarray
    corner_pos: np.ndarray
    tri_object: np.ndarray
    owner: np.ndarray
    cand: np.ndarray
    prob: np.ndarray
    cdf: np.ndarray
    alpha: np.ndarray
    tri: np.ndarray
    x: np.ndarray
    y: np.ndarray
    depth: int = 2

    def pdf_args(self):
        return (self.base, self.width, self.height, self.q, self.jac, self.owner, self.cand,
                self.prob)

    def sample_args(self):
        return self.pdf_args() + (self.cdf, self.alpha, self.tri, self.x, self.y, self.corner_pos)

    @property
    def cells(self) -> int:
        return int(self.tri.size)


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

    return Guide(base=i64(base), width=i64(width), height=i64(height), q=c64(q), jac=c64(jac),
                 corner_pos=c64(p), tri_object=i64(tri_object), owner=i64(owner), cand=i64(cand),
                 prob=c64(prob), cdf=c64(cdf), alpha=c64(alpha), tri=i64(k_tri), x=i64(x),
                 y=i64(y), depth=int(depth))
