"""The path tracer compiled: `FastPathIntegrator`, the default integrator, runs the estimator
of the numpy reference `path.PathIntegrator` (same estimators, same sample dimensions;
tests/test_kernels.py checks the two agree) as numba kernels: one pass over all active paths
per stage, no temporaries, the GIL released so batches run on every core.

The kernels read named tables built once per bake (`Tables`): the lights
(`baker.lights_compiled.LightTable`), the world (`baker.envmap.EnvTable`) and the surfaces
(`baker.shading.SurfaceTable`); the per-point sampling they call lives beside each concept
(`baker.lights_compiled`, `baker.envmap`, `baker.sampling`, `baker.shading`, the guide's in
`baker.integrators.guide`). Per path they pass named records of arrays: `Vertices`,
`ShadowRays`, `Bounces`, `Hits`, `PathState`.

Stages per bounce (``u`` are the vertex's 8 uniforms: light select, light uv, world uv,
bounce uv, roulette):

1. `nee_rays`: one light sample and one world sample per path -> the shadow rays worth tracing
   (compacted) + their contributions
2. Embree ``occluded``; `nee_add` adds the unblocked contributions
3. `bounce_rays`: cosine-weighted bounce directions -> rays (on guided vertices
   `guide.guide_bounce`: a cosine / bright-cell mixture)
4. Embree ``intersect`` (and ``occluded`` for guided rays, then `guide.guide_mix`: the mixture's
   density); `bounce_resolve` adds world / emission found (MIS), moves the path to the hit,
   multiplies the albedo, plays Russian roulette.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numba import njit

from ..accel import Accel, ray_epsilon
from ..envmap import EnvTable, Environment, env_eval_pdf, env_lookup, env_sample
from ..jit import HELPER, JIT
from ..lights import LightSampler
from ..lights_compiled import G_NA, PMF, LightTable, entry_sample, light_sample, light_table, light_uv, triangle_pdf
from ..sampling import PI, TexelSampler, concentric_disk, local_to_world, power_weight, sobol_rotated
from ..scene import Scene
from ..shading import SurfaceTable, albedo_at, hit_normals, surface_table
from .path import DIMS_PER_VERTEX, PathIntegrator, PathSettings, SurfacePoints


# ----------------------------------------------------------------------------- records


@dataclass
class Tables:
    """What the kernels read about the scene, built once per bake."""

    lights: LightTable
    env: EnvTable
    surf: SurfaceTable
    extent: float  # the scene's size, for ray offsets (Accel.extent)

    @classmethod
    def build(cls, scene: Scene, accel: Accel, lights: LightSampler, env: Environment) -> "Tables":
        return cls(light_table(lights), env.table(), surface_table(scene, accel.geo_normals),
                   float(accel.extent))

    def with_emitters(self, lights: LightSampler, env: Environment) -> "Tables":
        """These tables with other lights and world (the surfaces shared, not copied)."""
        return replace(self, lights=light_table(lights), env=env.table())


class Vertices(NamedTuple):
    """One vertex per path: (n,3) float64 positions, unit shading and geometric normals."""

    P: np.ndarray
    Ns: np.ndarray
    Ng: np.ndarray


def vertices_of(pts: SurfacePoints) -> Vertices:
    """The `Vertices` (float64, C-contiguous) of surface points."""
    return Vertices(*(np.ascontiguousarray(a, np.float64) for a in (pts.position, pts.normal, pts.geo_normal)))


class ShadowRays(NamedTuple):
    """Rows of shadow rays (`nee_rays`): (R,3) float32 origins, (R,3) float32 directions,
    (R,) float32 lengths, (R,3) float64 contributions if unblocked, (R,) int64 the row of
    the path each belongs to."""

    org: np.ndarray
    dirs: np.ndarray
    tmax: np.ndarray
    contrib: np.ndarray
    src: np.ndarray


class Bounces(NamedTuple):
    """One bounce ray per path: (n,3) float32 origins, (n,3) float64 directions, (n,) float64
    solid-angle density drawn with, (n,) bool leaves on the geometric normal's side, (n,)
    float64 throughput scale ((cos/pi) / density: 1 for cosine bounces)."""

    org: np.ndarray
    dirs: np.ndarray
    pdf: np.ndarray
    above: np.ndarray
    scale: np.ndarray


class Hits(NamedTuple):
    """Embree's answer per bounce: (n,) int32 triangle (-1: none), float32 distance and
    barycentrics (b1, b2)."""

    tri: np.ndarray
    t: np.ndarray
    hu: np.ndarray
    hv: np.ndarray


class PathState(NamedTuple):
    """Per path (m paths of a batch): (m,3) float64 radiance so far and throughput, (m,) the
    product of the guide's throughput scales (Russian roulette divides it out)."""

    radiance: np.ndarray
    beta: np.ndarray
    g_scale: np.ndarray


# ----------------------------------------------------------------------------- kernels


@njit(**HELPER)
def _nee_rays(v, u, a_all, extent, alpha_v, has_lights, lt, et, sr, ls, le, scratch):
    """Shadow rays of each path at its vertex v (`Vertices`) towards a light and the world,
    only those that need tracing, in path order: row k of sr (`ShadowRays`) is a ray of path
    sr.src[k]. Returns the number of rows.
    alpha_v (m,): the share of each path's bounce drawn by cosine sampling (1 unless guided):
    the MIS weights use alpha * cos/pi, the bounce's density towards lights and the world,
    which the guide never picks.
    a_all > 0: each of the first a_all (analytic) lights is sampled too, light j at
    `light_uv`(u[:, 1:3], j), and the selected sample then only counts where it chose an
    emissive triangle (what the analytic lights would have given it is theirs now)."""
    P, Ns, Ng = v.P, v.Ns, v.Ng
    org, dirs, tmax, contrib, src = sr.org, sr.dirs, sr.tmax, sr.contrib, sr.src
    lf = lt.f
    m = P.shape[0]
    k = 0
    for i in range(m):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        gx, gy, gz = Ng[i, 0], Ng[i, 1], Ng[i, 2]
        eps = ray_epsilon(px, py, pz, extent)
        alpha = alpha_v[i]
        for r in range(2 + a_all):
            if r != 1:
                if not has_lights:
                    continue
                if r == 0:
                    light_sample(px, py, pz, nx, ny, nz, u[i, 0], u[i, 1], u[i, 2], lt, scratch, ls)
                    if ls[9] < a_all:
                        continue
                else:
                    j = r - 2
                    if not lf[j, PMF] > 0.0:
                        continue
                    v0, v1 = light_uv(u[i, 1], u[i, 2], j)
                    entry_sample(j, 1.0, px, py, pz, v0, v1, lt, ls)
                wx, wy, wz, dist = ls[0], ls[1], ls[2], ls[3]
                cos = nx * wx + ny * wy + nz * wz
                if not (cos > 0.0 and gx * wx + gy * wy + gz * wz > 0.0):
                    continue
                if max(ls[4], ls[5], ls[6]) <= 0.0:
                    continue
                c = cos / PI
                w = power_weight(ls[7], alpha * c) if ls[8] > 0.0 else 1.0
                val0, val1, val2 = ls[4] * c * w, ls[5] * c * w, ls[6] * c * w
            else:
                if et.mode == 0:
                    continue
                wx, wy, wz, pdf, mu, mv = env_sample(et, u[i, 3], u[i, 4])
                dist = math.inf
                cos = nx * wx + ny * wy + nz * wz
                if not (cos > 0.0 and pdf > 0.0 and gx * wx + gy * wy + gz * wz > 0.0):
                    continue
                c = cos / PI
                env_lookup(et, mu, mv, le)  # where it was sampled
                w = power_weight(pdf, alpha * c) * c / pdf
                val0, val1, val2 = le[0] * w, le[1] * w, le[2] * w
            side = 1.0 if gx * wx + gy * wy + gz * wz >= 0.0 else -1.0
            ox, oy, oz = px + gx * side * eps, py + gy * side * eps, pz + gz * side * eps
            ox, oy, oz = np.float32(ox), np.float32(oy), np.float32(oz)
            if math.isfinite(dist):
                # aim from the offset origin at the light point itself (grazing angles)
                qx, qy, qz = px + wx * dist, py + wy * dist, pz + wz * dist
                sxx, syy, szz = qx - ox, qy - oy, qz - oz
                sl = math.sqrt(sxx * sxx + syy * syy + szz * szz)
                sm = max(sl, 1e-30)
                wx, wy, wz = sxx / sm, syy / sm, szz / sm
                t = sl * (1.0 - 1e-5) - 4.0 * eps
            else:
                t = 1e30
            if t <= 0.0:
                continue
            org[k, 0], org[k, 1], org[k, 2] = ox, oy, oz
            dirs[k, 0], dirs[k, 1], dirs[k, 2] = wx, wy, wz
            tmax[k] = t
            contrib[k, 0], contrib[k, 1], contrib[k, 2] = val0, val1, val2
            src[k] = i
            k += 1
    return k


@njit(**JIT)
def nee_rays(v, u, a_all, extent, alpha_v, has_lights, lt, et, sr):
    """`_nee_rays` with its work arrays (which it, compiled without reference counting, cannot
    allocate). Returns the number of shadow rays."""
    ls, le, scratch = np.empty(10), np.empty(3), np.empty(int(lt.g[G_NA]) + 1)
    return _nee_rays(v, u, a_all, extent, alpha_v, has_lights, lt, et, sr, ls, le, scratch)


@njit(**JIT)
def nee_add(radiance, beta, alive, contrib, blocked, src, count):
    """radiance[alive[src[k]]] += beta[...] * contrib[k] where shadow ray k (< count) is clear."""
    for k in range(count):
        if not blocked[k]:
            a = alive[src[k]]
            for c in range(3):
                radiance[a, c] += beta[a, c] * contrib[k, c]


@njit(**JIT)
def bounce_rays(v, u, extent, b):
    """Cosine-weighted bounces from the vertices v (`Vertices`) into b (`Bounces`: origin,
    direction, density; above: the ray leaves on the geometric normal's side)."""
    P, Ns, Ng = v.P, v.Ns, v.Ng
    org, dirs, pdf_bsdf, above = b.org, b.dirs, b.pdf, b.above
    m = P.shape[0]
    for i in range(m):
        dx, dy = concentric_disk(u[i, 5], u[i, 6])
        dz = math.sqrt(max(0.0, 1.0 - dx * dx - dy * dy))
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        wx, wy, wz = local_to_world(dx, dy, dz, nx, ny, nz)
        pdf_bsdf[i] = max(wx * nx + wy * ny + wz * nz, 0.0) / PI
        gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
        above[i] = gd > 0.0
        side = 1.0 if gd >= 0.0 else -1.0
        eps = ray_epsilon(P[i, 0], P[i, 1], P[i, 2], extent)
        for c in range(3):
            org[i, c] = np.float32(P[i, c] + Ng[i, c] * side * eps)
        dirs[i, 0], dirs[i, 1], dirs[i, 2] = wx, wy, wz


@njit(**HELPER)
def _bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, rr_depth, last, has_emissive, lt, et, st,
                    le, alb, scratch):
    """World / emission found by the bounces b (`Bounces`, MIS), then each path moves to its
    hit (`Hits`), takes the albedo there and plays Russian roulette. Row i is path alive[i]
    of paths (`PathState`), at vertex v[i] (`Vertices`). b.pdf[i]: the solid-angle density
    the bounce was drawn with (cos/pi, or the guide's mixture); b.scale[i]: (cos/pi) /
    b.pdf[i], which the throughput takes with the albedo; paths.g_scale[alive[i]]: the
    product of a path's scales so far (roulette ignores them).
    Returns the number c of paths that go on: path kept[j] (j < c) has its new vertex at
    nxt[j]."""
    org, dirs, pdf_bsdf, above, scale = b.org, b.dirs, b.pdf, b.above, b.scale
    tri, t, hu, hv = hit.tri, hit.t, hit.hu, hit.hv
    radiance, beta, g_scale = paths.radiance, paths.beta, paths.g_scale
    P, Ns = v.P, v.Ns
    P_new, Ns_new, Ng_new = nxt.P, nxt.Ns, nxt.Ng
    m = alive.shape[0]
    n_kept = 0
    for i in range(m):
        a = alive[i]
        wx, wy, wz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        if not above[i]:
            continue
        h = tri[i]
        if h < 0:
            if et.mode != 0:
                pe = env_eval_pdf(et, wx, wy, wz, le)
                # scale: cos/pi over the density drawn with (1 without a guide)
                w = power_weight(pdf_bsdf[i], pe) * scale[i]
                for c in range(3):
                    radiance[a, c] += beta[a, c] * le[c] * w
            continue
        th = float(t[i])
        if has_emissive and lt.entry_of_tri[h] >= 0:
            pl = triangle_pdf(h, P[i, 0], P[i, 1], P[i, 2], Ns[i, 0], Ns[i, 1], Ns[i, 2], wx, wy,
                              wz, th, lt, scratch)
            w = power_weight(pdf_bsdf[i], pl) * scale[i]
            for c in range(3):
                radiance[a, c] += beta[a, c] * st.tri_emission[h, c] * w
        if last:
            continue
        hx = float(org[i, 0]) + wx * th
        hy = float(org[i, 1]) + wy * th
        hz = float(org[i, 2]) + wz * th
        b1 = float(hu[i])
        b2 = float(hv[i])
        gx, gy, gz, sx_, sy_, sz_ = hit_normals(st, h, b1, b2, wx, wy, wz)
        albedo_at(st, h, b1, b2, alb, le)
        if not scale[i] > 0.0:
            continue
        for c in range(3):
            beta[a, c] *= alb[c] * scale[i]
        # roulette on the throughput without the guide's scales (g_scale): a path the guide
        # weighted down must go on with its small weight, not be boosted back to full weight
        g_scale[a] *= scale[i]
        q = min(max(beta[a, 0], beta[a, 1], beta[a, 2]) / g_scale[a], 0.95)
        if depth + 1 >= rr_depth:
            if not (u[i, 7] < q):
                continue
            for c in range(3):
                beta[a, c] /= q
        j = n_kept
        kept[j] = i
        P_new[j, 0], P_new[j, 1], P_new[j, 2] = hx, hy, hz
        Ns_new[j, 0], Ns_new[j, 1], Ns_new[j, 2] = sx_, sy_, sz_
        Ng_new[j, 0], Ng_new[j, 1], Ng_new[j, 2] = gx, gy, gz
        n_kept += 1
    return n_kept


@njit(**JIT)
def bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, rr_depth, last, has_emissive, lt, et, st):
    """`_bounce_resolve` with its work arrays. Returns the number of paths that go on."""
    le, alb, scratch = np.empty(3), np.empty(3), np.empty(int(lt.g[G_NA]) + 1)
    return _bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, rr_depth, last, has_emissive, lt, et,
                           st, le, alb, scratch)


# ----------------------------------------------------------------------------- driver


class FastPathIntegrator(PathIntegrator):
    """The same estimator as `PathIntegrator`, with every per-path stage compiled (the kernels
    above) so that batches run without the GIL on all cores. The default integrator."""

    def __init__(self, scene: Scene, accel: Accel, lights: LightSampler, env: Environment):
        super().__init__(scene, accel, lights, env)
        self.tables = Tables.build(scene, accel, lights, env)
        self.guide = None  # a guide.Guide: light paths to bright surfaces sampled directly too

    def with_emitters(self, lights: LightSampler, env: Environment) -> "FastPathIntegrator":
        v = super().with_emitters(lights, env)
        v.guide = None
        v.tables = self.tables.with_emitters(lights, env)
        return v

    def direct(self, pts: SurfacePoints, u: np.ndarray, every_light: int = 0) -> np.ndarray:
        """`PathIntegrator.direct`, compiled: the light and world samples of `nee_rays`
        (u[:, 0:5]; every_light: that many lights each sampled too), their shadow rays, the
        unblocked contributions summed. (M,3)."""
        m = len(u)
        out = np.zeros((m, 3))
        tb = self.tables
        if not m or (self.lights.empty and tb.env.mode == 0):
            return out
        uu = np.zeros((m, max(u.shape[1], 5)))
        uu[:, :u.shape[1]] = u
        v = vertices_of(pts)
        self._nee(v, uu, np.ones(m), PathState(out, np.ones((m, 3)), np.ones(m)), np.arange(m), every_light)
        return out

    def _nee(self, v: Vertices, u, alpha, paths: PathState, alive, every_light=0) -> None:
        """Next-event estimation at the vertices v (n) of paths alive (n,): the light and world
        samples of `nee_rays` (u[:, 0:5], MIS shares alpha (n,); every_light: that many lights
        each sampled too), their shadow rays, radiance[alive] += beta[alive] x the unblocked
        contributions."""
        n = len(v.P)
        rows = (2 + every_light) * n
        sr = ShadowRays(np.empty((rows, 3), np.float32), np.empty((rows, 3), np.float32),
                        np.empty(rows, np.float32), np.empty((rows, 3)), np.empty(rows, np.int64))
        tb = self.tables
        k = nee_rays(v, u, every_light, tb.extent, alpha, not self.lights.empty, tb.lights, tb.env, sr)
        blocked = self.accel.occluded(sr.org[:k], sr.dirs[:k], sr.tmax[:k])
        self._count(k)
        nee_add(paths.radiance, paths.beta, alive, sr.contrib, blocked, sr.src, k)

    def _dims(self, settings: PathSettings) -> int:
        from .guide import DIMS

        depth = 0 if self.guide is None else min(self.guide.depth, settings.bounces)
        return super()._dims(settings) + DIMS * depth

    @staticmethod
    def _uniforms(sampler: TexelSampler, texel: np.ndarray, s: np.ndarray, d0: int,
                  n: int = DIMS_PER_VERTEX) -> np.ndarray:
        """sampler.get(texel, s, d0, n), compiled where the Sobol table reaches."""
        if d0 + n > sampler.dims:
            return np.ascontiguousarray(sampler.get(texel, s, d0, n))
        out = np.empty((len(texel), n))
        sobol_rotated(sampler.table, sampler.shift, texel, s, d0, n, out)
        return out

    def trace(self, pts: SurfacePoints, sampler: TexelSampler, texel: np.ndarray, s: np.ndarray,
              settings: PathSettings, direct_out: np.ndarray | None = None) -> np.ndarray:
        from .guide import DIMS

        tb = self.tables
        m = len(texel)
        paths = PathState(np.zeros((m, 3)), np.ones((m, 3)), np.ones(m))
        alive = np.arange(m)
        v = vertices_of(pts)
        has_lights = not self.lights.empty
        has_emissive = len(self.lights.emissive_triangles) > 0
        g = self.guide if pts.triangle is not None else None
        g_depth = 0 if g is None else min(g.depth, settings.bounces)  # guided: depth < g_depth
        obj = g.tri_object[pts.triangle] if g is not None else None  # each vertex's object
        ones = np.ones(m)
        g_d0 = super()._dims(settings)
        n_all = self.all_lights()
        if direct_out is not None:
            direct_out[:] = 0.0
        for depth in range(settings.bounces + 1):
            if depth == 1 and direct_out is not None:
                direct_out[:] = paths.radiance
            n = len(alive)
            guided = depth < g_depth
            alpha = g.alpha[obj] if guided else ones[:n]
            u = self._uniforms(sampler, texel[alive], s[alive], self._vertex_dim(depth))
            if has_lights or tb.env.mode:
                self._nee(v, u, alpha, paths, alive, n_all if depth == 0 else 0)
            last = depth == settings.bounces
            if last and tb.env.mode == 0 and not has_emissive:
                break
            if guided:
                ug = self._uniforms(sampler, texel[alive], s[alive], g_d0 + DIMS * depth, DIMS)
                b, hit = self._guided_bounce(g, v, obj, u, ug)
            else:
                b = Bounces(np.empty((n, 3), np.float32), np.empty((n, 3), np.float64), np.empty(n),
                            np.empty(n, np.bool_), ones[:n])
                bounce_rays(v, u, tb.extent, b)
                hit = Hits(*self.accel.intersect(b.org, b.dirs))
                self._count(n)
            kept = np.empty(n, np.int64)
            nxt = Vertices(np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)))
            c = bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, settings.rr_depth, last,
                               has_emissive, tb.lights, tb.env, tb.surf)
            if last or not c:
                break
            k = kept[:c]
            alive = alive[k]
            v = Vertices(nxt.P[:c], nxt.Ns[:c], nxt.Ng[:c])
            if depth + 1 < g_depth:
                obj = g.tri_object[hit.tri[k]]
        if direct_out is not None and depth == 0:
            direct_out[:] = paths.radiance
        return paths.radiance

    def _guided_bounce(self, g, v: Vertices, obj, u, ug) -> tuple[Bounces, Hits]:
        """Bounces drawn from the guide's mixture (`guide.guide_bounce`): cosine rays are
        intersected, guided ones are shadow rays to their chosen point. Returns the bounces
        (with the mixture's density and throughput scale) and their hits."""
        from .guide import guide_bounce, guide_mix

        tb = self.tables
        gt = g.table
        n = len(v.P)
        org, dirs = np.empty((n, 3), np.float32), np.empty((n, 3), np.float64)
        pdf_cos, above = np.empty(n), np.empty(n, np.bool_)
        tmax = np.empty(n, np.float32)
        g_hit = np.empty(n, np.int64)
        g_b1, g_b2, g_t = np.empty(n), np.empty(n), np.empty(n)
        guide_bounce(v.P, v.Ns, v.Ng, obj, u, ug, tb.extent, gt, tb.surf.geo_n, org, dirs, pdf_cos, above,
                     tmax, g_hit, g_b1, g_b2, g_t)
        tri = np.full(n, -1, np.int32)
        t = np.zeros(n, np.float32)
        hu, hv = np.zeros(n, np.float32), np.zeros(n, np.float32)
        cos_rows = np.flatnonzero((g_hit < 0) & above)
        if cos_rows.size:
            tri[cos_rows], t[cos_rows], hu[cos_rows], hv[cos_rows] = self.accel.intersect(
                org[cos_rows], dirs[cos_rows])
        g_rows = np.flatnonzero((g_hit >= 0) & above & (tmax > 0))
        if g_rows.size:
            blocked = self.accel.occluded(org[g_rows], dirs[g_rows], tmax[g_rows])
            above[g_rows[blocked]] = False  # the chosen point is hidden: the path ends
            ok = g_rows[~blocked]
            tri[ok], t[ok], hu[ok], hv[ok] = g_hit[ok], g_t[ok], g_b1[ok], g_b2[ok]
        above[(g_hit >= 0) & ~(tmax > 0)] = False
        self._count(int(cos_rows.size + g_rows.size))
        pdf_mix, scale = np.empty(n), np.empty(n)
        guide_mix(obj, gt, dirs, pdf_cos, above, tri, t, hu, hv, tb.surf.geo_n, pdf_mix, scale)
        return Bounces(org, dirs, pdf_mix, above, scale), Hits(tri, t, hu, hv)
