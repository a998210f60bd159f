"""The global photon map and final gathering (Jensen's two-pass method), for ``--method photon``.

Pass 1 (`trace_maps`): photons leave every emitter (`light_trace.Emitters`, by power) and are
followed by `light_trace.trace_photons`; every arrival on a surface with a non-delta lobe goes
into the global map (`PhotonMap`: a `scipy.spatial.cKDTree` over the arrival points), and the
arrivals that reached a texel's surface from an analytic light through delta lobes only go into
the caustic map (`CausticPhotons`). One pass serves both maps.

Pass 2 (`final_gather`): from each texel's footprint points (the path tracer's jitter,
`raster.TexelJitter`) gather rays leave cosine-distributed about the shading normal (pdf
cos / pi, so a ray's estimate of the texel's E / pi is the radiance it finds). At each hit
y_j (j = 1 the first) the material's BSDF splits in two: its non-delta lobes (diffuse, GGX)
take the global map's radiance estimate

    L(y_j -> y_{j-1}) = sum_{photons p, d_p < r_K} f(wo, wi_p) cos_s(wi_p) Phi_p / (cos_g,p pi r_K^2 N)

(`bsdf_eval`: albedo / pi x E for a Lambertian; r_K the K-th nearest photon's distance, K from
`nearest`, capped; only photons arriving on the side the ray arrives at, on surfaces facing
within ~25 degrees of it and within a quarter radius of its tangent plane), its delta lobes
(mirrors, glass) continue the ray as the path tracer does (one lobe drawn, its weight kept).
A chain of delta vertices that ends on an emissive triangle or in the world adds that
emission (at j >= 2: at j = 1 it is direct light, not the gather's). A Lambertian hit closer
to the ray's origin than `NEAR` x r_K takes one path of the path tracer there instead (E / pi
x albedo): a footprint point on a crease sees the other face at once, where the map's disc
runs off the surface and under-estimates by up to half (the furnace's texels -1.4 % at any
photon count without it). `photon_bake`'s
docstring states the split of the paths between next-event estimation, the caustic map and
this gather, and the bias.

Everything is numpy over whole arrays of rays, with batched kd-tree queries and two compiled
kernels (`_estimate`: the radiance estimate over each query's neighbours; `_sample_delta`);
the random numbers come from numpy generators seeded per (seed, stream, atlas, chunk), the
kd-tree's answers do not depend on its worker threads: the same seed gives the same bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..jit import JIT
from ..materials import DELTA_ALPHA, METALLIC, ROUGHNESS, SPECULAR, TRANSMISSION, bsdf_eval, bsdf_sample

STREAM_PHOTONS = 0x6A0B  # the generators' streams: photon pass, gather pass
STREAM_GATHER = 0x6A7E
CHUNK = 1 << 16  # photons traced together; gather rays traced together
NORMAL_COS = 0.9  # a photon counts where its surface's normal is within ~25 degrees of the query's
PLANE = 0.25  # ... and it lies within this share of the radius of the query's tangent plane
MAX_RADIUS = 8.0  # the global map's radius cap, in mean texel sizes
MAX_CHAIN = 64  # delta vertices a gather ray may pass before it ends
RR_DEPTH = 3  # delta vertices after which Russian roulette ends gather rays
NEAR = 1.0  # a gather hit closer to its origin than this many map radii is path-traced


@dataclass
class CausticPhotons:
    """Caustic photons: position (P,3), value (P,3) the texel's share of the flux
    (`light_trace.arrival_value`), normal (P,3) the winding normal of their triangle, batch
    (P,) int64 the photon batch each came from."""

    position: np.ndarray
    value: np.ndarray
    normal: np.ndarray
    batch: np.ndarray | None = None


@dataclass
class PhotonMap:
    """The global map: every photon arrival on a surface with a non-delta lobe.

    position (P,3) float64, weight (P,3) float64 the arrival's flux over the geometric cosine
    of its arrival (Phi / cos_g: the shading cosine comes from the query's frame), normal (P,3)
    the geometric normal on the side the photon arrived at, wi (P,3) unit towards where it came
    from, batch (P,) int64 its photon batch, depth (P,) int64 scatterings before it arrived;
    per (B,) int64 photons traced in each batch."""

    position: np.ndarray
    weight: np.ndarray
    normal: np.ndarray
    wi: np.ndarray
    batch: np.ndarray
    depth: np.ndarray
    per: np.ndarray
    _tree: object = None

    @property
    def tree(self):
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.position)
        return self._tree

    def __len__(self) -> int:
        return len(self.position)


def delta_only(par: np.ndarray) -> np.ndarray:
    """(M,) bool: materials (`materials.MaterialTable.par` rows) that scatter by delta lobes
    only (a mirror metal, smooth glass): no diffuse lobe and no GGX lobe."""
    m, t, r, s = par[:, METALLIC], par[:, TRANSMISSION], par[:, ROUGHNESS], par[:, SPECULAR]
    diffuse = (m < 1) & (t < 1)
    glossy = (r * r >= DELTA_ALPHA) & ((m > 0) | ((s > 0) & (t < 1)))
    return ~diffuse & ~glossy


def nearest(per_texel: float) -> int:
    """Photons per global-map estimate for ``per_texel`` photons per texel: 2 sqrt(per_texel),
    8 to 128. The radius r_K^2 ~ K / photons then falls as photons^-1/2 (r_K as photons^-1/4),
    the bias with it."""
    return int(np.clip(round(2.0 * np.sqrt(max(per_texel, 0.0))), 8, 128))


def trace_maps(ctx, photons: int, batches: int, seed: int, cancel=None):
    """Pass 1: ``photons`` photons in ``batches`` batches -> (global `PhotonMap`, the caustic
    photons (`CausticPhotons` with ``batch``, or None), photons per batch (B,),
    rays traced)."""
    from ..errors import Cancelled
    from ..materials import material_table
    from .light_trace import Emitters, TraceSettings, Tracer, arrival_value, bounding_sphere, trace_photons

    scene = ctx.scene
    emitters = Emitters(scene, ctx.lights, ctx.env, *bounding_sphere(scene))
    tracer = Tracer(scene, ctx.accel)
    settings = TraceSettings(bounces=int(ctx.cfg.max_bounces))
    store = ~delta_only(material_table(scene.materials).par)
    per = np.full(batches, photons // batches, np.int64)
    per[: photons % batches] += 1
    parts: list = []
    caustic: list = []
    rays = 0
    if emitters.empty:
        per[:] = 0
    for b in range(batches):
        def deposit(arr, b=b):
            mat = scene.tri_material[arr.tri]
            keep = np.flatnonzero(store[mat] & (arr.flux.max(axis=1) > 0))
            if keep.size:
                a = arr.take(keep)
                ng = tracer.geo_normals[a.tri]
                cg = np.einsum("ij,ij->i", ng, a.wi)
                side = np.where(cg < 0, -1.0, 1.0)
                c = np.maximum(np.abs(cg), 1e-8)
                parts.append((a.position.copy(), a.flux / c[:, None], ng * side[:, None], a.wi.copy(),
                              np.full(keep.size, b, np.int64), a.depth.copy()))
            m = np.flatnonzero(arr.analytic & arr.all_specular & (arr.depth >= 1))
            if m.size:  # L S+ x_0 from an analytic light: the caustic map (photon_bake)
                a = arr.take(m)
                caustic.append(CausticPhotons(a.position.copy(), arrival_value(tracer, a.tri, a.bary, a.flux, a.wi),
                                              tracer.geo_normals[a.tri], np.full(m.size, b, np.int64)))

        for c0 in range(0, int(per[b]), CHUNK):
            if cancel is not None and cancel():
                raise Cancelled("cancelled", fix="earlier outputs are unchanged")
            n = int(min(CHUNK, per[b] - c0))
            rng = np.random.default_rng([int(seed), STREAM_PHOTONS, b, c0 // CHUNK])
            rays += trace_photons(tracer, emitters.sample(rng.random((n, 5))), settings, rng, deposit)
    if parts:
        cols = [np.concatenate([p[i] for p in parts]) for i in range(6)]
    else:
        cols = [np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)),
                np.zeros(0, np.int64), np.zeros(0, np.int64)]
    gmap = PhotonMap(*cols, per=per)
    cm = None
    if caustic:
        cm = CausticPhotons(*(np.concatenate([getattr(p, f) for p in caustic])
                              for f in ("position", "value", "normal", "batch")))
    return gmap, cm, per, rays


@njit(**JIT)
def _estimate(par, mat, lam, base, pos, ng, tt, bb, ns, wo, r, max_depth, idx, dist,
              p_pos, p_nrm, p_wi, p_w, p_batch, p_depth, out):
    """The map's radiance estimate at queries q (Q,): out[q, batch] (Q,B,3) += f(wo, wi_p)
    cos_s(wi_p) weight_p / (pi r_q^2) over each query's neighbours idx (Q,K) closer than r_q,
    arriving on the query's side (normal within NORMAL_COS, within PLANE r_q of its tangent
    plane), of depth <= max_depth[q]; lam (Q,) bool: a Lambertian, f = base / pi, without
    `bsdf_eval`. Frames: ng the geometric normal on the arrival side,
    (tt, bb, ns) the shading frame on that side, wo (Q,3) local unit towards the ray's origin."""
    f, tmp = np.empty(3), np.empty(3)
    n = p_pos.shape[0]
    for q in range(idx.shape[0]):
        rq = r[q]
        if not rq > 0.0:
            continue
        inv = 1.0 / (math.pi * rq * rq)
        for k in range(idx.shape[1]):
            j = idx[q, k]
            if j >= n or not dist[q, k] < rq:
                continue
            if p_depth[j] > max_depth[q]:
                continue
            if (p_nrm[j, 0] * ng[q, 0] + p_nrm[j, 1] * ng[q, 1] + p_nrm[j, 2] * ng[q, 2]) <= NORMAL_COS:
                continue
            h = ((p_pos[j, 0] - pos[q, 0]) * ng[q, 0] + (p_pos[j, 1] - pos[q, 1]) * ng[q, 1]
                 + (p_pos[j, 2] - pos[q, 2]) * ng[q, 2])
            if abs(h) > PLANE * rq:
                continue
            wx, wy, wz = p_wi[j, 0], p_wi[j, 1], p_wi[j, 2]
            iz = wx * ns[q, 0] + wy * ns[q, 1] + wz * ns[q, 2]
            if iz <= 0.0:
                continue
            if lam[q]:
                for c in range(3):
                    f[c] = base[q, c] * iz / math.pi
            else:
                ix = wx * tt[q, 0] + wy * tt[q, 1] + wz * tt[q, 2]
                iy = wx * bb[q, 0] + wy * bb[q, 1] + wz * bb[q, 2]
                bsdf_eval(par, mat[q], base[q], wo[q, 0], wo[q, 1], wo[q, 2], ix, iy, iz, f, tmp)
            b = p_batch[j]
            for c in range(3):
                out[q, b, c] += f[c] * p_w[j, c] * inv


@njit(**JIT)
def _sample_delta(par, mat, base, wo, entering, u, dirs, weight):
    """One lobe drawn per row (`bsdf_sample`, local wo (N,3), entering (N,), u (N,3)): dirs
    (N,3) local; weight (N,3) the throughput where a delta lobe was drawn, 0 elsewhere (the
    non-delta lobes are the map's)."""
    out, tmp = np.empty(6), np.empty(3)
    for i in range(wo.shape[0]):
        pdf, mirror = bsdf_sample(par, mat[i], base[i], wo[i, 0], wo[i, 1], wo[i, 2], entering[i],
                                  u[i, 0], u[i, 1], u[i, 2], out, tmp)
        for c in range(3):
            dirs[i, c] = out[c]
            weight[i, c] = out[3 + c] if (mirror and pdf > 0.0) else 0.0


class Gatherer:
    """The scene as gather rays see it (Embree, normals, materials, emission, the world) and
    the global map they read. ``radiance`` is the map's estimate at hits; ``trace`` follows
    gather rays to their end."""

    def __init__(self, ctx, gmap: PhotonMap, k: int, radius_cap: float):
        from ..materials import material_table
        from ..shading import Albedo

        self.ctx, self.gmap, self.k, self.cap = ctx, gmap, int(k), float(radius_cap)
        self.accel = ctx.accel
        self.scene = ctx.scene
        self.geo = ctx.accel.geo_normals.astype(np.float64)
        self.albedo = Albedo(ctx.scene)
        self.table = material_table(ctx.scene.materials)
        self.delta = delta_only(self.table.par)
        self.lambert = self.table.lambert
        self.emission = ctx.scene.triangle_emission().astype(np.float64)
        self.batches = len(gmap.per)
        self.total = max(int(gmap.per.sum()), 1)
        self._arrays = tuple(np.ascontiguousarray(a) for a in (gmap.position, gmap.normal, gmap.wi, gmap.weight,
                                                                 gmap.batch, gmap.depth))
        self.queries = 0
        self.path_points = 0
        self._path = None

    def radiance(self, pos, ng, tt, bb, ns, wo_loc, mat, base, max_depth):
        """-> ((Q, B, 3) each batch's photons' share of the radiance estimate at the queries (sum
        over batches / total photons: the whole map's estimate; each over its own batch's
        photons: an independent one), (Q,) the radius r_K of each)."""
        Q, B = len(pos), self.batches
        out = np.zeros((Q, B, 3))
        n = len(self.gmap)
        if not Q or not n:
            return out, np.full(Q, self.cap)
        kk = int(min(self.k, n))
        d, i = self.gmap.tree.query(pos, k=kk, distance_upper_bound=self.cap, workers=-1)
        d, i = d.reshape(Q, kk), i.reshape(Q, kk)
        full = np.isfinite(d[:, -1]) & (kk == self.k)
        r = np.where(full, d[:, -1], self.cap)
        self.queries += Q
        _estimate(self.table.par, mat, np.ascontiguousarray(self.lambert[mat]), np.ascontiguousarray(base), pos, ng,
                  tt, bb, ns, wo_loc, r, max_depth, np.ascontiguousarray(i, np.int64), np.ascontiguousarray(d),
                  *self._arrays, out)
        return out, r

    def path_traced(self, pos, ns, ng, tri, bounces: int, rng) -> np.ndarray:
        """(M,3) one path each of the path tracer (`fast_path`, up to ``bounces`` bounces) from
        surface points pos (M,3) (normals ns, ng on the side to integrate): E / pi there."""
        from .fast_path import FastPathIntegrator
        from .path import PathSettings, SurfacePoints

        if self._path is None:
            self._path = FastPathIntegrator(self.scene, self.accel, self.ctx.lights, self.ctx.env)
        sp = SurfacePoints(pos, ns, ng, tri)
        keys = rng.integers(0, 1 << 62, len(pos), dtype=np.int64)  # fresh streams per point
        ps = PathSettings(samples=1, bounces=max(int(bounces), 0), seed=int(self.ctx.cfg.seed) + 0x6A7E)
        film = self._path.render(len(pos), keys, lambda t, jit: SurfacePoints(sp.position[t], sp.normal[t],
                                                                              sp.geo_normal[t], sp.triangle[t]), ps)
        self.path_points += len(pos)
        return film.mean()

    def trace(self, org, d, max_bounces: int, rng):
        """Gather rays from texel points (org (N,3) already offset, d (N,3) unit) -> (whole (N,3),
        per batch (N,B,3)): each ray's estimate of the texel's E / pi beyond direct light (the
        map's estimate at its first non-delta hit, emission after a delta chain), with the
        whole map and with each batch's photons (scaled by total / batch photons)."""
        from ..sampling import orthonormal_basis
        from ..shading import shading_normal

        N, B = len(org), self.batches
        whole = np.zeros((N, 3))
        batch = np.zeros((N, B, 3))
        beta = np.ones((N, 3))
        alive = np.arange(N)
        scale = np.where(self.gmap.per > 0, 1.0 / np.maximum(self.gmap.per, 1), 0.0)
        env = self.ctx.env
        for j in range(1, min(max_bounces, MAX_CHAIN) + 1):
            if not alive.size:
                break
            tri, t, hu, hv = self.accel.intersect(org.astype(np.float32), d.astype(np.float32))
            tri = tri.astype(np.int64)
            miss = tri < 0
            if j >= 2 and miss.any() and not env.black:  # a delta chain into the world
                m = np.flatnonzero(miss)
                e = beta[m] * env.eval(d[m])
                whole[alive[m]] += e
                batch[alive[m]] += e[:, None, :]
            h = np.flatnonzero(~miss)
            alive, org, d, beta, tri = alive[h], org[h], d[h], beta[h], tri[h]
            if not alive.size:
                break
            bary = np.column_stack([hu[h], hv[h]]).astype(np.float64)
            pos = org + d * t[h, None].astype(np.float64)
            if j >= 2:  # a delta chain onto an emissive triangle (j = 1: direct light)
                le = beta * self.emission[tri]
                whole[alive] += le
                batch[alive] += le[:, None, :]
            wo = -d
            ng_w = self.geo[tri]
            front = np.einsum("ij,ij->i", ng_w, wo) > 0
            ng = np.where(front[:, None], ng_w, -ng_w)
            ns = shading_normal(self.scene, tri, bary)
            ns = np.where((np.einsum("ij,ij->i", ns, ng) < 0)[:, None], -ns, ns)
            tt, bb = orthonormal_basis(ns)
            wo_loc = np.column_stack([np.einsum("ij,ij->i", wo, tt), np.einsum("ij,ij->i", wo, bb),
                                      np.einsum("ij,ij->i", wo, ns)])
            ok = wo_loc[:, 2] > 0
            mat = self.scene.tri_material[tri].astype(np.int64)
            base = self.albedo(tri, bary)
            q = np.flatnonzero(ok & ~self.delta[mat])
            if q.size:
                est, r = self.radiance(pos[q], ng[q], tt[q], bb[q], ns[q], wo_loc[q], mat[q], base[q],
                                       np.full(q.size, max_bounces - j, np.int64))
                # a hit closer than NEAR radii to the ray's origin (a footprint point on a crease
                # sees the other face at once): the path tracer's estimate there instead
                near = (t[h][q] < NEAR * r) & self.lambert[mat[q]]
                est[near] = 0.0
                est *= beta[q][:, None, :]
                whole[alive[q]] += est.sum(axis=1) / self.total
                batch[alive[q]] += est * scale[None, :, None]
                if near.any():
                    n_ = q[near]
                    pt = self.path_traced(pos[n_], ns[n_], ng[n_], tri[n_], max_bounces - j, rng)
                    pt *= beta[n_] * base[n_]
                    whole[alive[n_]] += pt
                    batch[alive[n_]] += pt[:, None, :]
            go = np.flatnonzero(ok & ~self.lambert[mat])
            if j == min(max_bounces, MAX_CHAIN) or not go.size:
                break
            u = rng.random((go.size, 4))
            dirs, w = np.zeros((go.size, 3)), np.zeros((go.size, 3))
            _sample_delta(self.table.par, mat[go], np.ascontiguousarray(base[go]), np.ascontiguousarray(wo_loc[go]),
                          np.ascontiguousarray(front[go]), np.ascontiguousarray(u[:, :3]), dirs, w)
            nd = dirs[:, :1] * tt[go] + dirs[:, 1:2] * bb[go] + dirs[:, 2:3] * ns[go]
            through = dirs[:, 2] < 0
            side_ok = (np.einsum("ij,ij->i", nd, ng[go]) > 0) != through
            beta_g = beta[go] * w * side_ok[:, None]
            if j >= RR_DEPTH:
                p = np.minimum(beta_g.max(axis=1), 0.95)
                live = u[:, 3] < p
                beta_g = np.where(live[:, None], beta_g / np.where(p > 0, p, 1.0)[:, None], 0.0)
            keep = np.flatnonzero(beta_g.max(axis=1) > 0)
            g = go[keep]
            side = ng[g] * np.where(through[keep], -1.0, 1.0)[:, None]
            org = self.accel.offset_origins(pos[g], side, nd[keep]).astype(np.float64)
            d, beta, alive = nd[keep], beta_g[keep], alive[g]
        return whole, batch


def final_gather(ctx, gmap: PhotonMap, rays_per_texel: int, k: int, seed: int, radius_cap: float | None = None):
    """Pass 2 -> (per atlas (mean (V,3), variance of that mean (V,3), its gather rays' part
    (V,3), the texel's estimate from each photon batch (V,B,3)) over its valid texels, rays
    traced, kd-tree queries). A texel's estimate is the mean of its ``rays_per_texel`` gather
    rays' (`Gatherer.trace`); its variance the spread of those rays / their count, plus the
    map's: the spread of the texel's estimate over the photon batches (each batch's photons an
    independent map, the rays and radii held fixed) / batches. The map's noise is common to
    neighbouring texels: a sum over texels takes its variance from the batches' sums
    (`photon_bake.SumFilm.sum_variance`)."""
    from ..raster import TexelJitter
    from ..sampling import sample_cosine_hemisphere, to_world
    from .texel_points import surface_points

    if radius_cap is None:
        sizes = np.concatenate([tx.world_size[tx.valid] for tx in ctx.texel_sets] or [np.ones(1)])
        radius_cap = MAX_RADIUS * float(np.mean(sizes)) if len(sizes) else 1.0
    g = Gatherer(ctx, gmap, k, radius_cap)
    jitter = TexelJitter(ctx.scene, ctx.atlas, ctx.accel.geo_normals, ctx.accel.extent)
    G, B = int(rays_per_texel), g.batches
    rays0 = ctx.accel.rays_traced
    out = []
    for a, tx in enumerate(ctx.texel_sets):
        rows = np.flatnonzero(tx.valid)
        V = len(rows)
        s1, s2 = np.zeros((V, 3)), np.zeros((V, 3))
        sb = np.zeros((V, B, 3))
        step = max(1, CHUNK // max(G, 1))
        for c, v0 in enumerate(range(0, V, step)):
            if ctx.stages.cancel is not None and ctx.stages.cancel():
                from ..errors import Cancelled

                raise Cancelled("cancelled", fix="earlier outputs are unchanged")
            v = np.arange(v0, min(V, v0 + step))
            owner = np.repeat(v, G)
            rng = np.random.default_rng([int(seed), STREAM_GATHER, a, c])
            pts = surface_points(jitter, tx, rows[owner], rng.random((owner.size, 2)))
            d = to_world(sample_cosine_hemisphere(rng.random((owner.size, 2))), pts.normal)
            above = np.flatnonzero(np.einsum("ij,ij->i", d, pts.geo_normal) > 0)
            whole = np.zeros((owner.size, 3))
            per = np.zeros((owner.size, B, 3))
            if above.size and int(ctx.cfg.max_bounces) > 0:
                org = ctx.accel.offset_origins(pts.position[above], pts.geo_normal[above], d[above]).astype(np.float64)
                whole[above], per[above] = g.trace(org, d[above], int(ctx.cfg.max_bounces), rng)
            loc = owner - v0
            for ch in range(3):
                s1[v, ch] = np.bincount(loc, weights=whole[:, ch], minlength=v.size)
                s2[v, ch] = np.bincount(loc, weights=whole[:, ch] ** 2, minlength=v.size)
            sb[v] = per.reshape(v.size, G, B, 3).sum(axis=1)
        mean = s1 / G
        ray_var = np.maximum(s2 / G - mean ** 2, 0.0) / max(G - 1, 1)
        mb = sb / G  # (V,B,3): the texel's estimate from each batch's photons
        map_var = mb.var(axis=1, ddof=1) / B if B > 1 else np.zeros_like(mean)
        out.append((mean, ray_var + map_var, ray_var, mb))
    return out, ctx.accel.rays_traced - rays0, g.queries
