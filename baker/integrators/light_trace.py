"""Light tracing into the lightmap (particle tracing): photons leave the emitters and every
surface vertex they reach deposits its flux into the texel it lands in.

What a texel estimates. The path tracer's texel (`path_bake`, `raster.TexelJitter`) is the mean
of E/pi over its jittered footprint: the central `raster.FOOTPRINT` x FOOTPRINT square of the
texel in image space, restricted to the footprint's visible cells (`Texels.visible`). A
photon of flux Phi arriving at a point of that region adds Phi / (N A pi) to the texel, N the
photons traced and A the region's world area -- the exact area of the triangle pieces in it
(`footprint_areas`, polygon clipping, every triangle of the atlas that covers it, not only the
texel's owner) -- so the texel gets an unbiased estimate of the region's mean irradiance / pi.
Where that region covers less than `MIN_FOOTPRINT` of the footprint (border texels whose
triangle only grazes the central square; a texel with no visible cell), the region is the
whole texel square's covered part instead, so that every texel gets photons. The path tracer
maps the part of a footprint outside the owner triangle onto that triangle's nearest edge; the
two quantities differ only where the irradiance varies within a quarter texel of an edge.

Emitters (`Emitters`): every light of `baker.lights` with Cycles' conventions, emissive
triangles (two-sided) and the world, each an entry chosen by its power; the world and suns are
distant sources: a disc across the scene's bounding sphere, perpendicular to each photon's
direction, so every ray from that direction that reaches the scene crosses it. Point and spot
lights with a radius: a sphere (soft falloff off, exact); with soft falloff (a disc facing the
receiver, which no emitter can be) photons leave the centre and the first surface takes
d^2 / (d^2 + r^2) of their flux, exact at normal incidence, like the disc's form factor.

Transport (`trace_photons`). Shading normals enter as in the adjoint of the path tracer's
estimator: a photon arriving along wi is weighed cos_s / cos_g (the shading cosine the path
tracer's integrand has, over the geometric one of the area measure); a diffuse bounce draws
the new direction cosine-weighted about the geometric normal (weight = albedo). Specular
vertices (`baker.materials`: smooth glass, low-roughness metal) reflect or refract the photon
without a deposit of their own choice: they still deposit (a texel on glass stores
irradiance, like every texel). Russian roulette from ``rr_depth`` scatterings on.

Everything is numpy over whole batches of photons with Embree queries; the random numbers
come from a counter-based generator per (seed, batch, chunk), so a bake is the same whatever
the threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..color import LUMA
from ..jit import JIT
from ..lights import AREA, POINT, SPOT, SUN, TRIANGLE, smoothstep
from ..materials import IOR, bsdf_eval, bsdf_sample
from ..raster import CELLS, FOOTPRINT
from ..sampling import (orthonormal_basis, sample_concentric_disk, sample_cosine_hemisphere,
                        sample_discrete, sample_triangle, sample_uniform_cone, sample_uniform_sphere,
                        to_world)

MIN_FOOTPRINT = 0.25  # covered share of the visible footprint below which a texel takes its whole square
WORLD = 5  # the world's entry kind (after lights.TRIANGLE)
DISC_MARGIN = 1.01  # the distant sources' disc: this much wider than the bounding sphere


# ----------------------------------------------------------------------------- texel regions


@njit(**JIT)
def _clip_area(q, x0, y0, x1, y1):
    """Area of triangle q (3,2) (image coordinates) inside the box [x0,x1] x [y0,y1]
    (Sutherland-Hodgman against the four sides)."""
    px = np.empty(12)
    py = np.empty(12)
    qx = np.empty(12)
    qy = np.empty(12)
    n = 3
    for i in range(3):
        px[i], py[i] = q[i, 0], q[i, 1]
    for side in range(4):
        m = 0
        for i in range(n):
            j = (i + 1) % n
            ax, ay, bx, by = px[i], py[i], px[j], py[j]
            if side == 0:
                da, db = ax - x0, bx - x0
            elif side == 1:
                da, db = x1 - ax, x1 - bx
            elif side == 2:
                da, db = ay - y0, by - y0
            else:
                da, db = y1 - ay, y1 - by
            if da >= 0.0:
                qx[m], qy[m] = ax, ay
                m += 1
            if (da >= 0.0) != (db >= 0.0):
                t = da / (da - db)
                qx[m], qy[m] = ax + t * (bx - ax), ay + t * (by - ay)
                m += 1
        n = m
        for i in range(n):
            px[i], py[i] = qx[i], qy[i]
        if n < 3:
            return 0.0
    a = 0.0
    for i in range(n):
        j = (i + 1) % n
        a += px[i] * py[j] - px[j] * py[i]
    return abs(0.5 * a)


@njit(**JIT)
def footprint_areas(q, scale, W, H, lut, visible, lo, hi, cells, out_fp, out_img, out_full):
    """Per texel row, the world area of its footprint region and of its whole square.

    q (T,3,2) image coordinates of the atlas's triangles; scale (T,) world area per image
    area of each; lut (H*W,) int64 texel row of each pixel or -1; visible (R,) uint16 cell
    masks; lo, hi: the footprint square [lo, hi] inside a texel (in texel units); cells: cells
    per side. Adds to out_fp (R,) world area of the visible footprint, out_img (R,) its image
    area, out_full (R,) world area of the covered texel square."""
    cs = (hi - lo) / cells
    for t in range(q.shape[0]):
        xa = min(q[t, 0, 0], min(q[t, 1, 0], q[t, 2, 0]))
        xb = max(q[t, 0, 0], max(q[t, 1, 0], q[t, 2, 0]))
        ya = min(q[t, 0, 1], min(q[t, 1, 1], q[t, 2, 1]))
        yb = max(q[t, 0, 1], max(q[t, 1, 1], q[t, 2, 1]))
        for py in range(max(int(math.floor(ya)), 0), min(int(math.ceil(yb)), H)):
            for px in range(max(int(math.floor(xa)), 0), min(int(math.ceil(xb)), W)):
                r = lut[py * W + px]
                if r < 0:
                    continue
                full = _clip_area(q[t], px, py, px + 1.0, py + 1.0)
                if full <= 0.0:
                    continue
                out_full[r] += full * scale[t]
                vis = visible[r]
                if vis == (1 << (cells * cells)) - 1:
                    a = _clip_area(q[t], px + lo, py + lo, px + hi, py + hi)
                else:
                    a = 0.0
                    for c in range(cells * cells):
                        if (vis >> c) & 1:
                            cx = px + lo + (c % cells) * cs
                            cy = py + lo + (c // cells) * cs
                            a += _clip_area(q[t], cx, cy, cx + cs, cy + cs)
                out_fp[r] += a * scale[t]
                out_img[r] += a


@dataclass
class TexelRegions:
    """Where photons land, texel by texel, over every atlas (rows: each atlas's texels in order,
    atlases one after the other; ``offset[i]`` is atlas i's first row).

    lut:       per atlas (H*W,) int64 global row of each pixel's texel, -1 where none
    point:     (R,) bool texels whose footprint region is not an area light tracing can fill:
               no visible cell (the path tracer samples the leak guard's one point there), or
               covered below `MIN_FOOTPRINT` (its samples lie mostly on an edge of its triangle);
               the integrator path-traces these
    visible:   (R,) uint16 footprint cell masks (`Texels.visible`)
    area:      (R,) float64 world area of each texel's footprint region (m^2)
    dup_src, dup_dst, dup_perm: coincident triangles (the same three corners, e.g. a face
               written twice): a photon landing on dup_src[k] lands on dup_dst[k] too, its
               corner j being dup_src's corner dup_perm[k, j]
    """

    lut: list
    point: np.ndarray
    visible: np.ndarray
    area: np.ndarray
    offset: np.ndarray
    sizes: list
    dup_src: np.ndarray
    dup_dst: np.ndarray
    dup_perm: np.ndarray

    @classmethod
    def build(cls, scene, atlas, texel_sets) -> "TexelRegions":
        lo, hi = 0.5 - 0.5 * FOOTPRINT, 0.5 + 0.5 * FOOTPRINT
        luts, point, visible, area, offs, sizes = [], [], [], [], [0], []
        tri_pos = scene.positions[scene.triangles].astype(np.float64)
        warea = 0.5 * np.linalg.norm(np.cross(tri_pos[:, 1] - tri_pos[:, 0], tri_pos[:, 2] - tri_pos[:, 0]), axis=1)
        popcount = np.array([bin(v).count("1") for v in range(1 << 16)])
        for i, tx in enumerate(texel_sets):
            W, H = atlas.sizes[i]
            tris = np.flatnonzero(np.asarray(atlas.tri_atlas) == i)
            uv = atlas.uvs[tris].astype(np.float64)
            q = np.ascontiguousarray(np.stack([uv[..., 0] * W, (1.0 - uv[..., 1]) * H], axis=-1))
            e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
            iarea = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            scale = np.where(iarea > 0, warea[tris] / np.maximum(iarea, 1e-300), 0.0)
            n = len(tx)
            lut = np.full(W * H, -1, np.int64)
            lut[tx.pixel] = np.arange(n)
            fp, img, full = np.zeros(n), np.zeros(n), np.zeros(n)
            vis = np.ascontiguousarray(tx.visible, np.uint16)
            footprint_areas(q, scale, W, H, lut, vis, lo, hi, CELLS, fp, img, full)
            need = MIN_FOOTPRINT * FOOTPRINT ** 2 * popcount[vis] / (CELLS * CELLS)
            lut[tx.pixel] = offs[-1] + np.arange(n)
            luts.append(lut)
            point.append((vis == 0) | (img < need) | ~(fp > 0))
            visible.append(vis)
            area.append(fp)
            offs.append(offs[-1] + n)
            sizes.append((W, H))

        def cat(xs, dt):
            return np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)

        return cls(luts, cat(point, bool), cat(visible, np.uint16), cat(area, np.float64),
                   np.array(offs, np.int64), sizes, *coincident(tri_pos))

    @property
    def rows(self) -> int:
        return int(self.offset[-1])

    def duplicates(self, tri: np.ndarray, bary: np.ndarray):
        """Arrivals (index (K,) into tri, triangles (K,), bary (K,2)) on the triangles that
        coincide with tri (M,) at bary (M,2)."""
        if not len(self.dup_src):
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2))
        order = np.argsort(self.dup_src, kind="stable")
        src = self.dup_src[order]
        lo = np.searchsorted(src, tri, side="left")
        hi = np.searchsorted(src, tri, side="right")
        cnt = hi - lo
        idx = np.repeat(np.arange(len(tri)), cnt)
        if not idx.size:
            return idx, idx, np.zeros((0, 2))
        k = order[np.repeat(lo, cnt) + (np.arange(idx.size) - np.repeat(np.cumsum(cnt) - cnt, cnt))]
        w = np.column_stack([1.0 - bary[idx].sum(axis=1), bary[idx]])
        w2 = np.take_along_axis(w, self.dup_perm[k], axis=1)
        return idx, self.dup_dst[k], w2[:, 1:]

    def locate(self, atlas, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(M,) int64 global texel row whose footprint region holds the surface point (tri (M,),
        bary (M,2) Embree barycentrics), -1 where none (an unbaked object, a gutter, outside
        the footprint, an invisible cell, a `point` texel)."""
        out = np.full(len(tri), -1, np.int64)
        a = np.asarray(atlas.tri_atlas)[tri]
        for i, lut in enumerate(self.lut):
            m = np.flatnonzero(a == i)
            if not m.size:
                continue
            W, H = self.sizes[i]
            uv = atlas.uvs[tri[m]].astype(np.float64)
            b1, b2 = bary[m, 0:1], bary[m, 1:2]
            p = (1.0 - b1 - b2) * uv[:, 0] + b1 * uv[:, 1] + b2 * uv[:, 2]
            x, y = p[:, 0] * W, (1.0 - p[:, 1]) * H
            px, py = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
            inside = (px >= 0) & (px < W) & (py >= 0) & (py < H)
            row = np.where(inside, lut[np.clip(py, 0, H - 1) * W + np.clip(px, 0, W - 1)], -1)
            ok = row >= 0
            r = np.where(ok, row, 0)
            jx = (x - px - (0.5 - 0.5 * FOOTPRINT)) / FOOTPRINT  # the jitter square's coordinates
            jy = (y - py - (0.5 - 0.5 * FOOTPRINT)) / FOOTPRINT
            infp = (jx >= 0) & (jx < 1) & (jy >= 0) & (jy < 1)
            cell = (np.clip((jy * CELLS).astype(np.int64), 0, CELLS - 1) * CELLS
                    + np.clip((jx * CELLS).astype(np.int64), 0, CELLS - 1))
            seen = ((self.visible[r].astype(np.int64) >> cell) & 1).astype(bool)
            out[m] = np.where(ok & infp & seen & ~self.point[r], row, -1)
        return out


def coincident(tri_pos: np.ndarray):
    """Pairs of triangles with the same three corners (tri_pos (T,3,3)): (src (K,), dst (K,),
    perm (K,3)) with dst's corner j at src's corner perm[k, j], both ways round."""
    if not len(tri_pos):
        z = np.zeros(0, np.int64)
        return z, z, np.zeros((0, 3), np.int64)
    flat = np.ascontiguousarray(tri_pos.astype(np.float32)).view(np.uint32).reshape(len(tri_pos), 3, 3)
    keyed = [tuple(map(tuple, c)) for c in flat]
    groups: dict = {}
    for t, c in enumerate(keyed):
        groups.setdefault(tuple(sorted(c)), []).append(t)
    src, dst, perm = [], [], []
    for members in groups.values():
        for a in members:
            for b in members:
                if a != b:
                    src.append(a)
                    dst.append(b)
                    perm.append([keyed[a].index(keyed[b][j]) for j in range(3)])
    return (np.array(src, np.int64), np.array(dst, np.int64),
            np.array(perm, np.int64).reshape(-1, 3))


# ----------------------------------------------------------------------------- emitters


@dataclass
class Photons:
    """A batch of photons leaving the emitters: origin (N,3), direction (N,3) unit, flux (N,3)
    float64; normal (N,3) the surface normal to offset the origin along (zeros: not on a
    surface); soft_r2 (N,) the radius^2 of a soft-falloff light (0: none), applied at the
    first surface; analytic (N,) bool: left a light of `baker.lights` (no emissive triangle,
    not the world), which the path tracer reaches by next-event estimation only."""

    origin: np.ndarray
    direction: np.ndarray
    flux: np.ndarray
    normal: np.ndarray
    soft_r2: np.ndarray
    analytic: np.ndarray


class Emitters:
    """Every emitter of a scene as one distribution by power: the lights (entries of a
    `baker.lights.LightSampler`, the same order), the emissive triangles, then the world.

    ``sample(u)`` with u (N,5) uniforms gives `Photons` whose flux averages to the scene's
    emitted power; power (K,) float64 is each entry's luminous flux, pmf its share."""

    def __init__(self, scene, lights, env, center: np.ndarray, radius: float):
        self.ls, self.env = lights, env
        self.center = np.asarray(center, np.float64)
        self.radius = float(radius) * DISC_MARGIN
        disc = np.pi * self.radius ** 2
        n_an = lights.num_analytic
        col = np.zeros((lights.count + 1, 3))
        for j, light in enumerate(scene.lights[:n_an]):
            col[j] = np.array(light.color, np.float64) * light.power
        kind = np.concatenate([lights.kind, [WORLD]]).astype(np.int64)
        power = np.zeros(len(kind))
        for j in range(n_an):
            k = lights.kind[j]
            lum = max(float(col[j] @ LUMA), 0.0)
            if k == SPOT:
                power[j] = lum * 0.5 * (1.0 - lights.cos_half[j])  # the cone's share of 4 pi
            elif k == SUN:
                power[j] = lum * disc
            else:
                power[j] = lum
        tri = slice(n_an, lights.count)
        power[tri] = 2 * np.pi * lights.area[tri] * np.maximum(lights.radiance[tri] @ LUMA, 0.0)
        if not env.black:
            power[-1] = disc * self._world_lum(env)
        self.col, self.kind, self.power = col, kind, power
        total = power.sum()
        self.pmf = power / total if total > 0 else np.zeros_like(power)
        self.cdf = np.cumsum(self.pmf)
        if total > 0:
            self.cdf[self.cdf >= self.cdf[-1]] = 1.0
        self.empty = not total > 0

    @staticmethod
    def _world_lum(env) -> float:
        """Integral of the world's luminance over the sphere (sr)."""
        if env.image is None:
            return 4 * np.pi * max(float(env.color @ LUMA), 0.0)
        h, w = env.image.shape[:2]
        theta = (np.arange(h) + 0.5) / h * np.pi
        lum = np.maximum(env.image @ LUMA, 0.0)
        return float((lum * np.sin(theta)[:, None]).sum() * (np.pi / h) * (2 * np.pi / w))

    def sample(self, u: np.ndarray) -> Photons:
        n = len(u)
        o, d, f = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        nrm, r2 = np.zeros((n, 3)), np.zeros(n)
        if self.empty or not n:
            return Photons(o, d, f, nrm, r2, np.zeros(n, bool))
        idx = sample_discrete(self.cdf, u[:, 0])
        kind = self.kind[idx]
        for k in np.unique(kind):
            m = np.flatnonzero(kind == k)
            j, uu = idx[m], u[m, 1:]
            if k in (POINT, SPOT):
                oo, dd, ff, rr = self._point(j, uu)
                r2[m] = rr
            elif k == SUN:
                dd = self._distant_dir_sun(j, uu[:, :2])
                oo = self._disc_origin(dd, uu[:, 2:4])
                ff = self._sun_flux(j)
            elif k == AREA:
                oo, dd, ff = self._area(j, uu)
            elif k == TRIANGLE:
                oo, dd, ff, nn = self._triangle(j, uu)
                nrm[m] = nn
            else:
                wi, pdf = self.env.sample(uu[:, :2])
                dd = -wi
                oo = self._disc_origin(dd, uu[:, 2:4])
                ok = pdf > 0
                ff = np.where(ok[:, None], self.env.eval(wi) * (np.pi * self.radius ** 2)
                              / np.where(ok, pdf, 1.0)[:, None], 0.0)
            o[m], d[m] = oo, dd
            f[m] = ff / self.pmf[j][:, None]
        f = np.where(np.isfinite(f), f, 0.0)
        return Photons(o, d, f, nrm, r2, kind < TRIANGLE)

    def _point(self, j, u):
        ls = self.ls
        c, r = ls.pos[j], ls.radius[j]
        sphere = (r > 0) & ~ls.soft[j]
        spot = ls.kind[j] == SPOT
        # directions: uniform over the sphere, or over a spot's cone
        ch = np.where(spot, ls.cos_half[j], -1.0)
        d = to_world(sample_uniform_cone(u[:, :2], ch), np.where(spot[:, None], ls.axis[j], [[0, 0, 1.0]]))
        flux = self.col[j] / (4 * np.pi) * (2 * np.pi * (1 - ch))[:, None]  # intensity x solid angle
        o = c.copy()
        if sphere.any():  # a Lambertian sphere: a uniform point, a cosine direction about it
            s = np.flatnonzero(sphere)
            nrm = sample_uniform_sphere(u[s, 2:4])
            o[s] = c[s] + r[s, None] * nrm
            d[s] = to_world(sample_cosine_hemisphere(u[s, :2]), nrm)
            flux[s] = self.col[j[s]]
            sp = s[spot[s]]
            if sp.size:  # the cone evaluated on the ray, from a direction over the sphere
                cos_a = np.einsum("ij,ij->i", ls.axis[j[sp]], d[sp])
                flux[sp] *= self._cone(j[sp], cos_a)[:, None]
        spd = np.flatnonzero(spot & ~sphere)
        if spd.size:
            cos_a = np.einsum("ij,ij->i", ls.axis[j[spd]], d[spd])
            flux[spd] *= self._cone(j[spd], cos_a)[:, None]
        r2 = np.where((r > 0) & ls.soft[j], r * r, 0.0)
        return o, d, flux, r2

    def _cone(self, j, cos_a):
        ls = self.ls
        ch, si = ls.cos_half[j], ls.smooth_inv[j]
        hard = np.isinf(si)
        return np.where(hard, (cos_a > ch).astype(float), smoothstep((cos_a - ch) * np.where(hard, 0, si)))

    def _distant_dir_sun(self, j, u):
        ls = self.ls
        travel = ls.axis[j]  # the sun shines along its axis
        ch = ls.cos_half[j]
        loc = sample_uniform_cone(u, np.minimum(ch, 1.0))
        return np.where((ch >= 1.0)[:, None], travel, to_world(loc, travel))

    def _sun_flux(self, j):
        ls = self.ls
        ch = ls.cos_half[j]
        disc = np.pi * self.radius ** 2
        # radiance x cone solid angle x disc area; a delta sun: its irradiance S x disc area
        return ls.radiance[j] * np.where(ch >= 1.0, 1.0, 2 * np.pi * (1 - ch))[:, None] * disc

    def _disc_origin(self, d, u):
        """Points on the disc across the bounding sphere, perpendicular to d, on the side the
        photons come from."""
        t, b = orthonormal_basis(d)
        q = sample_concentric_disk(u) * self.radius
        return self.center - d * (2.0 * self.radius) + q[:, :1] * t + q[:, 1:] * b

    def _area(self, j, u):
        ls = self.ls
        disk = ls.disk[j]
        local = np.where(disk[:, None], 0.5 * sample_concentric_disk(u[:, :2]), u[:, :2] - 0.5)
        o = ls.pos[j] + (local[:, :1] * ls.size_x[j, None]) * ls.ex[j] + (local[:, 1:] * ls.size_y[j, None]) * ls.ey[j]
        d = to_world(sample_cosine_hemisphere(u[:, 2:4]), ls.axis[j])
        return o, d, self.col[j].copy()  # L pi A = P

    def _triangle(self, j, u):
        ls = self.ls
        b = sample_triangle(u[:, :2])
        o = ls.pos[j] + b[:, :1] * ls.ex[j] + b[:, 1:] * ls.ey[j]
        side = np.where(u[:, 3] < 0.5, 1.0, -1.0)
        n = ls.axis[j] * side[:, None]
        uu = np.column_stack([u[:, 2], np.where(u[:, 3] < 0.5, 2 * u[:, 3], 2 * u[:, 3] - 1)])
        d = to_world(sample_cosine_hemisphere(np.minimum(uu, 1 - 1e-16)), n)
        return o, d, ls.radiance[j] * (2 * np.pi * ls.area[j])[:, None], n


def bounding_sphere(scene) -> tuple[np.ndarray, float]:
    """Centre (3,) and radius of a sphere around the scene's geometry."""
    p = np.asarray(scene.positions, np.float64)
    if not len(p):
        return np.zeros(3), 1.0
    c = 0.5 * (p.min(axis=0) + p.max(axis=0))
    return c, max(float(np.linalg.norm(p - c, axis=1).max()), 1e-6)


# ----------------------------------------------------------------------------- tracing


@dataclass(frozen=True)
class TraceSettings:
    """bounces: the cap on scatterings before a deposit (0: direct light only); rr_depth:
    scatterings after which Russian roulette ends photons; specular: follow glass and metal
    lobes (False: every surface is a Lambertian of its base colour)."""

    bounces: int
    rr_depth: int = 3
    specular: bool = True


def arrival_value(tracer, tri, bary, flux, wi) -> np.ndarray:
    """(M,3) what photons of flux (M,3) arriving along -wi (M,3) at (tri, bary) give the texel
    there: the flux weighed by cos_s / cos_g on the triangle's front (winding) side, the side
    its texels face; 0 from behind."""
    cg = np.einsum("ij,ij->i", tracer.geo_normals[tri], wi)
    cs = np.einsum("ij,ij->i", tracer.shading_normal(tri, bary), wi)
    front = (cg > 0) & (cs > 0)
    return flux * np.where(front, cs / np.where(front, cg, 1.0), 0.0)[:, None]


@dataclass
class Arrivals:
    """Photons arriving at surfaces: tri (M,) int64, bary (M,2), position (M,3), flux (M,3),
    wi (M,3) the unit direction back along the arrival (`arrival_value` turns these into a
    texel's share), depth (M,) scatterings so far, all_specular (M,) every scattering so far
    was specular (a caustic photon where depth >= 1), first_specular (M,) the first
    scattering was specular (a mirror or refraction lobe), analytic (M,) `Photons.analytic`."""

    tri: np.ndarray
    bary: np.ndarray
    position: np.ndarray
    flux: np.ndarray
    wi: np.ndarray
    depth: np.ndarray
    all_specular: np.ndarray
    first_specular: np.ndarray
    analytic: np.ndarray

    def take(self, idx) -> "Arrivals":
        return Arrivals(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def trace_photons(tracer, photons: Photons, settings: TraceSettings, rng, deposit) -> int:
    """Trace one batch of photons to their end; ``deposit(arrivals)`` receives every surface
    arrival (`Arrivals`). tracer: a `Tracer`. Returns the rays traced."""
    org = photons.origin.astype(np.float64)
    d = photons.direction.astype(np.float64)
    beta = photons.flux.astype(np.float64)
    keep = np.flatnonzero(beta.max(axis=1) > 0)
    org, d, beta = org[keep], d[keep], beta[keep]
    nrm = photons.normal[keep]
    soft = photons.soft_r2[keep]
    analytic = photons.analytic[keep]
    on_surface = np.abs(nrm).sum(axis=1) > 0
    if on_surface.any():
        s = np.flatnonzero(on_surface)
        org[s] = tracer.accel.offset_origins(org[s], nrm[s], d[s]).astype(np.float64)
    throughput = np.ones(len(org))  # max channel of beta over the photon's emitted flux
    depth = np.zeros(len(org), np.int64)
    spec = np.ones(len(org), bool)
    first = np.zeros(len(org), bool)
    travel = np.zeros(len(org))  # distance from the emitter of photons not yet scattered
    rays = 0
    while len(org):
        tri, t, hu, hv = tracer.accel.intersect(org.astype(np.float32), d.astype(np.float32))
        rays += len(org)
        hit = np.flatnonzero(tri >= 0)
        org, d, beta, depth, spec, first, analytic, throughput, soft, travel = (
            x[hit] for x in (org, d, beta, depth, spec, first, analytic, throughput, soft, travel))
        tri = tri[hit].astype(np.int64)
        t = t[hit].astype(np.float64)
        bary = np.column_stack([hu[hit], hv[hit]]).astype(np.float64)
        if not len(tri):
            break
        # cut-outs: a photon crosses a surface unscattered with probability 1 - alpha there;
        # it arrives all the same (the texel stores the light reaching it, whatever its alpha)
        cross = tracer.crossing(tri, bary, rng)
        beta_soft = beta  # the soft falloff is the first receiver's: crossing photons keep theirs
        first_soft = soft > 0
        if first_soft.any():
            beta_soft = beta.copy()
            dist = travel[first_soft] + t[first_soft]
            beta_soft[first_soft] *= (dist ** 2 / (dist ** 2 + soft[first_soft]))[:, None]
        pos = org + d * t[:, None]
        wi = -d
        ng_w = tracer.geo_normals[tri]
        ns_w = tracer.shading_normal(tri, bary)
        cg = np.einsum("ij,ij->i", ng_w, wi)
        deposit(Arrivals(tri, bary, pos, beta_soft, wi, depth, spec, first, analytic))
        crossed = None
        if cross is not None and cross.any():
            c = np.flatnonzero(cross)
            crossed = (tracer.accel.offset_origins(pos[c], ng_w[c], d[c]).astype(np.float64), d[c], beta[c],
                       throughput[c], depth[c], spec[c], first[c], soft[c], travel[c] + t[c], analytic[c])
        beta = beta_soft
        go = depth < settings.bounces
        if cross is not None:
            go &= ~cross
        # the path tracer's frame at a later vertex: ng towards the arrival, ns on its side
        flip = cg < 0
        ng = np.where(flip[:, None], -ng_w, ng_w)
        ns = np.where((np.einsum("ij,ij->i", ns_w, ng) < 0)[:, None], -ns_w, ns_w)
        c_s = np.einsum("ij,ij->i", ns, wi)
        c_g = np.abs(cg)
        go &= (c_s > 0) & (c_g > 0)
        k = np.flatnonzero(go)
        if not k.size and crossed is None:
            break
        u = rng.random((k.size, 4))
        new_d, w, is_spec, through = tracer.scatter(tri[k], bary[k], wi[k], ng[k], ns[k], cg[k] > 0,
                                                    u[:, :3], settings.specular)
        arrive = (c_s[k] / c_g[k])[:, None]
        beta_k = beta[k] * arrive * w
        thr = throughput[k] * np.max(arrive * w, axis=1)
        dk = depth[k] + 1
        ok = beta_k.max(axis=1) > 0
        rr = ok & (dk >= settings.rr_depth)
        q = np.minimum(thr, 0.95)
        survive = ~rr | (u[:, 3] < q)
        beta_k = np.where((rr & survive)[:, None], beta_k / np.where(rr, q, 1.0)[:, None], beta_k)
        thr = np.where(rr & survive, thr / np.where(rr, q, 1.0), thr)
        alive = np.flatnonzero(ok & survive)
        side = ng[k[alive]] * np.where(through[alive], -1.0, 1.0)[:, None]
        org = tracer.accel.offset_origins(pos[k[alive]], side, new_d[alive]).astype(np.float64)
        d, beta, throughput = new_d[alive], beta_k[alive], thr[alive]
        first = np.where(depth[k] == 0, is_spec, first[k])[alive]
        depth, spec, soft = dk[alive], (spec[k] & is_spec)[alive], np.zeros(alive.size)
        analytic, travel = analytic[k[alive]], np.zeros(alive.size)
        if crossed is not None:
            org, d, beta, throughput, depth, spec, first, soft, travel, analytic = (
                np.concatenate([a, b]) for a, b in zip(
                    (org, d, beta, throughput, depth, spec, first, soft, travel, analytic), crossed))
    return rays


class Tracer:
    """The scene as photons see it: Embree, normals, and the scattering of each material.

    ``scatter(tri, bary, wi, ng, ns, front, u, specular)``: photons arriving along -wi at
    (tri, bary), the frame ng / ns on the arrival side, front (M,) bool arriving on the
    triangle's winding side, uniforms u (M,3) -> (new direction (M,3), weight (M,3): f cos_g(new)
    / pdf, the factor beyond the arrival's cos_s / cos_g; specular (M,) bool: a mirror or
    refraction lobe; through (M,) bool: refracted)."""

    def __init__(self, scene, accel):
        from ..materials import is_lambertian, material_table
        from ..shading import Albedo

        self.scene, self.accel = scene, accel
        self.geo_normals = accel.geo_normals.astype(np.float64)
        self.albedo = Albedo(scene)
        self.table = material_table(scene.materials)
        self.lambert = np.array([is_lambertian(m) for m in scene.materials] or [True])
        self.surf = None  # the kernels' surface table, for alpha lookups (cut-out scenes only)
        if any(m.alpha < 1.0 or m.alpha_texture >= 0 for m in scene.materials):
            from ..shading import surface_table

            self.surf = surface_table(scene, accel.geo_normals)

    def crossing(self, tri, bary, rng):
        """(M,) bool: photons arriving at (tri (M,), bary (M,2)) cross the surface there (a
        uniform from ``rng`` >= its alpha), or None in a scene without cut-outs (no numbers
        drawn, so such scenes trace the photons they always did)."""
        if self.surf is None:
            return None
        from .fast_path import alpha_values

        alpha = np.empty(len(tri))
        alpha_values(np.asarray(tri, np.int64), bary[:, 0].astype(np.float32), bary[:, 1].astype(np.float32),
                     self.surf, alpha)
        return rng.random(len(tri)) >= alpha

    def shading_normal(self, tri, bary):
        from ..shading import shading_normal

        return shading_normal(self.scene, tri, bary)

    def scatter(self, tri, bary, wi, ng, ns, front, u, specular: bool = True):
        m = len(tri)
        alb = self.albedo(tri, bary)
        # Lambertian: cosine about the geometric normal, so every direction on the arrival
        # side that the path tracer's bounce into this vertex can come from is drawn; weight
        # f cos_g / pdf = albedo
        new_d = to_world(sample_cosine_hemisphere(u[:, :2]), ng)
        w = alb.copy()
        is_spec = np.zeros(m, bool)
        through = np.zeros(m, bool)
        mat = self.scene.tri_material[tri].astype(np.int64)
        other = np.flatnonzero(~self.lambert[mat]) if specular else np.zeros(0, np.int64)
        if other.size:
            k = other
            t, b = orthonormal_basis(ns[k])
            loc = np.column_stack([np.einsum("ij,ij->i", wi[k], t), np.einsum("ij,ij->i", wi[k], b),
                                   np.einsum("ij,ij->i", wi[k], ns[k])])
            dirs, wt = np.zeros((k.size, 3)), np.zeros((k.size, 3))
            delta, thr = np.zeros(k.size, bool), np.zeros(k.size, bool)
            scatter_adjoint(self.table.par, mat[k], np.ascontiguousarray(alb[k]), np.ascontiguousarray(loc),
                            np.ascontiguousarray(front[k]), np.ascontiguousarray(u[k]), dirs, wt, delta, thr)
            d = dirs[:, :1] * t + dirs[:, 1:2] * b + dirs[:, 2:3] * ns[k]
            cg = np.abs(np.einsum("ij,ij->i", d, ng[k]))
            # weight f cos_s(new) / pdf from the kernel -> f cos_g(new) / pdf; the geometric
            # side must agree with the lobe's (reflection above ng, refraction below)
            side_ok = (np.einsum("ij,ij->i", d, ng[k]) > 0) != thr
            cz = np.abs(dirs[:, 2])
            wt = wt * np.where(side_ok & (cz > 0), cg / np.where(cz > 0, cz, 1.0), 0.0)[:, None]
            new_d[k], w[k], is_spec[k], through[k] = d, wt, delta, thr
        return new_d, w, is_spec, through


@njit(**JIT)
def scatter_adjoint(par, mat, base, wi, front, u, dirs, weight, delta, through):
    """The photon's bounce off a Principled material, the adjoint of the path tracer's
    (`materials.bsdf_sample` / `bsdf_eval`): wi (N,3) local (z the shading normal on the
    arrival side) points back along the photon's arrival, towards the light. A direction o is
    drawn by `bsdf_sample` seen from wi; the weight is f(o, wi) cos_o / pdf(o) with the
    material's f evaluated the other way round, as the path tracer sees it (o towards the texel,
    wi towards the light: the albedo scaling 1 - E(cos_o) is not symmetric). Mirror lobes keep
    the sampler's weight (symmetric); a refraction from index n_a into n_b takes (n_a / n_b)^2
    more (the path tracer carries radiance across the interface unscaled, so its adjoint scales
    the flux by the solid angle's compression). Writes dirs (N,3), weight (N,3) with cos_o in
    the shading frame, delta (N,), through (N,)."""
    out, tmp, f = np.empty(6), np.empty(3), np.empty(3)
    for i in range(wi.shape[0]):
        m = mat[i]
        pdf, mirror = bsdf_sample(par, m, base[i], wi[i, 0], wi[i, 1], wi[i, 2], front[i],
                                  u[i, 0], u[i, 1], u[i, 2], out, tmp)
        for k in range(3):
            dirs[i, k] = out[k]
            weight[i, k] = 0.0
        delta[i] = mirror
        through[i] = out[2] < 0.0
        if not pdf > 0.0:
            continue
        if mirror:
            scale = 1.0
            if out[2] < 0.0:
                ior = par[m, IOR]
                scale = (1.0 / ior) ** 2 if front[i] else ior * ior
            for k in range(3):
                weight[i, k] = out[3 + k] * scale
            continue
        pf = bsdf_eval(par, m, base[i], out[0], out[1], out[2], wi[i, 0], wi[i, 1], wi[i, 2], f, tmp)
        if not pf >= 0.0 or wi[i, 2] <= 0.0:
            continue
        for k in range(3):  # f(o, wi) cos_wi / cos_wi x cos_o / pdf
            weight[i, k] = f[k] / wi[i, 2] * out[2] / pdf
