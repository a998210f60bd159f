"""Wavefront path tracer for lightmap texels.

A texel stores the incident diffuse lighting E/pi (outgoing radiance = albedo x texel). From a
point on the texel (jittered inside its footprint, like Cycles' bake) each path, at every
vertex, does next-event estimation of the lights and of the world, and continues with a
cosine-weighted bounce (pdf cos/pi, so the estimate of (1/pi) * integral L cos is just L). The
bounce ray's own finds -- an emissive triangle it hits, the world where it escapes -- are added
too, and the two strategies are combined by multiple importance sampling (power heuristic).
Lights that rays cannot hit (points, spots, suns, area lights) are next-event only.
Russian roulette from ``rr_depth`` on ends paths without bias, so path length is unbounded by
default (`settings.MAX_BOUNCES`, where roulette has ended every path); ``bounces`` is a
user's cap (0 = direct light only, as Cycles' Direct pass).

All paths of a chunk advance together; Embree is called on whole arrays.
"""

from __future__ import annotations

import copy
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..accel import Accel
from ..envmap import Environment
from ..errors import Cancelled
from ..film import Film
from ..lights import LightSampler
from ..sampling import TexelSampler, power_heuristic, sample_cosine_hemisphere, to_world
from ..scene import Scene
from ..settings import MAX_BOUNCES
from ..shading import Albedo, shading_normal

DIMS_PER_VERTEX = 8  # light select, light uv (2), world uv (2), bounce uv (2), roulette
TABLE_VERTICES = 17  # vertices whose dimensions come from the Sobol table (deeper: hashed)
ALL_LIGHTS_MAX = 8  # up to this many analytic lights are each sampled at every first vertex
PATHS_PER_BATCH = 1 << 16


@dataclass(frozen=True)
class PathSettings:
    """samples: paths per texel (the maximum when adaptive); adaptive_error: stop a texel once
    the standard error of its luminance is below this fraction of its mean (None: off);
    min_samples: paths every texel gets before adaptive sampling judges it."""

    samples: int = 64
    bounces: int = MAX_BOUNCES  # the path length cap (0: direct light only)
    seed: int = 0
    rr_depth: int = 3
    adaptive_error: float | None = None
    min_samples: int = 16


@dataclass
class SurfacePoints:
    """(M,3) float64 positions, shading normals, geometric normals (unit, same side)."""

    position: np.ndarray
    normal: np.ndarray
    geo_normal: np.ndarray
    triangle: np.ndarray | None = None  # (M,) int the points' triangles, where known


class PathIntegrator:
    def __init__(self, scene: Scene, accel: Accel, lights: LightSampler, env: Environment):
        self.scene = scene
        self.accel = accel
        self.lights = lights
        self.env = env
        self.albedo = Albedo(scene)
        self.geo_normals = accel.geo_normals.astype(np.float64)
        self.scene_emission = scene.triangle_emission().astype(np.float64)
        self.rays = 0
        self._lock = threading.Lock()

    def with_emitters(self, lights: LightSampler, env: Environment) -> "PathIntegrator":
        """A view that sees only these lights and this world (radiosity's per-emitter terms)."""
        v = copy.copy(self)
        v.lights, v.env = lights, env
        return v

    def _count(self, n: int) -> None:
        with self._lock:
            self.rays += n

    def all_lights(self) -> int:
        """How many analytic lights a path's first vertex samples each of (0: it samples one
        emitter by selection, as every later vertex does). Every one of them, up to
        ALL_LIGHTS_MAX, wherever there is more than one emitter group (analytic lights, the
        emissive triangles): the first vertex is the texel's direct light, which the denoiser
        keeps nearly raw, and splitting one sample between a sun and an area light costs the
        area light's soft shadows half their samples (props floor at 128 paths, against
        converged Cycles: raw 2.54 % RMSE with every light against 2.72 % with one, denoised
        1.77 % against 1.99 %, for 22 % more rays)."""
        a = self.lights.num_analytic
        groups = a + (len(self.lights.emissive_triangles) > 0)
        return a if 0 < a <= ALL_LIGHTS_MAX and groups >= 2 else 0

    @staticmethod
    def _vertex_dim(depth: int) -> int:
        """The first sample dimension of a path's vertex ``depth``: after the texel jitter (2),
        DIMS_PER_VERTEX each. Vertices from TABLE_VERTICES on start far beyond every table:
        they get hashed numbers of their own and never reuse the dimensions laid out after
        the vertices' (the guide's)."""
        if depth >= TABLE_VERTICES:
            return (1 << 20) + DIMS_PER_VERTEX * depth
        return 2 + DIMS_PER_VERTEX * depth

    # ------------------------------------------------------------------ estimators

    def _visible(self, pts: SurfacePoints, ok: np.ndarray, wi: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Shadow rays from pts[ok] along wi (len(ok),3) over dist (inf: to infinity)."""
        p = pts.position[ok]
        org = self.accel.offset_origins(p, pts.geo_normal[ok], wi).astype(np.float64)
        finite = np.isfinite(dist)
        # aim from the offset origin at the light point itself: at grazing angles the offset
        # alone would move where the ray meets the emitter's plane by offset / sin(angle)
        target = p + wi * np.where(finite, dist, 0.0)[:, None]
        seg = target - org
        seg_len = np.linalg.norm(seg, axis=1)
        wi = np.where(finite[:, None], seg / np.maximum(seg_len, 1e-30)[:, None], wi)
        eps = self.accel.epsilon(p).astype(np.float64)
        tmax = np.where(finite, seg_len * (1 - 1e-5) - 4 * eps, 1e30)
        blocked = self.accel.occluded(org, wi, np.maximum(tmax, 0).astype(np.float32))
        self._count(len(ok))
        return ~blocked & (tmax > 0)

    def direct(self, pts: SurfacePoints, u: np.ndarray, every_light: int = 0) -> np.ndarray:
        """(M,3) NEE estimate of the texel quantity (1/pi) * integral L_i cos: one light
        sample (u[:, 0:3]) and one world sample (u[:, 3:5]), MIS-weighted against the bounce.
        every_light > 0: the first that many (analytic) lights are each sampled too, at
        `kernels._light_uv` of u[:, 1:3]; the selected sample then counts only where it chose
        an emissive triangle."""
        from .kernels import R2_X, R2_Y

        out = np.zeros((len(u), 3))
        if not len(u):
            return out
        if not self.lights.empty:
            samples = [self.lights.sample(pts.position, u[:, 0], u[:, 1:3], pts.normal)]
            samples[0].weight[samples[0].entry < every_light] = 0.0
            ones = np.ones(len(u))
            for j in range(every_light):
                if self.lights.pmf[j] > 0:
                    uv = u[:, 1:3] + (j + 1) * np.array([R2_X, R2_Y])
                    samples.append(self.lights.sample_entries(np.full(len(u), j), ones, pts.position,
                                                              uv - np.floor(uv), pts.normal))
            for ls in samples:
                cos = np.einsum("ij,ij->i", pts.normal, ls.wi)
                ok = np.flatnonzero((cos > 0) & (np.einsum("ij,ij->i", pts.geo_normal, ls.wi) > 0)
                                    & (ls.weight.max(axis=1) > 0))
                if ok.size:
                    vis = self._visible(pts, ok, ls.wi[ok], ls.dist[ok])
                    c = cos[ok] / np.pi
                    mis = np.where(ls.hittable[ok], power_heuristic(ls.pdf[ok], c), 1.0)
                    out[ok] += ls.weight[ok] * (vis * c * mis)[:, None]
        if not self.env.black:
            wi, pdf = self.env.sample(u[:, 3:5])
            cos = np.einsum("ij,ij->i", pts.normal, wi)
            ok = np.flatnonzero((cos > 0) & (pdf > 0) & (np.einsum("ij,ij->i", pts.geo_normal, wi) > 0))
            if ok.size:
                vis = self._visible(pts, ok, wi[ok], np.full(ok.size, np.inf))
                c = cos[ok] / np.pi
                w = power_heuristic(pdf[ok], c) * vis * c / pdf[ok]
                out[ok] += self.env.eval(wi[ok]) * w[:, None]
        return out

    def trace(self, pts: SurfacePoints, sampler: TexelSampler, texel: np.ndarray, s: np.ndarray,
              settings: PathSettings, direct_out: np.ndarray | None = None) -> np.ndarray:
        """(M,3) one-sample estimate per path starting at ``pts`` (texel[i], sample s[i]).
        direct_out (M,3), if given, receives each estimate's direct part: what the path found
        at its first vertex (next-event estimates, and what the first bounce hit)."""
        m = len(texel)
        radiance = np.zeros((m, 3))
        beta = np.ones((m, 3))
        alive = np.arange(m)
        p = pts
        emissive_scene = len(self.lights.emissive_triangles) > 0
        if direct_out is not None:
            direct_out[:] = 0.0
        n_all = self.all_lights()
        for depth in range(settings.bounces + 1):
            if depth == 1 and direct_out is not None:
                direct_out[:] = radiance
            u = sampler.get(texel[alive], s[alive], self._vertex_dim(depth), DIMS_PER_VERTEX)
            radiance[alive] += beta[alive] * self.direct(p, u[:, :5], n_all if depth == 0 else 0)
            if self.env.black and not emissive_scene and depth == settings.bounces:
                break
            wi = to_world(sample_cosine_hemisphere(u[:, 5:7]), p.normal)
            pdf_bsdf = np.maximum(np.einsum("ij,ij->i", wi, p.normal), 0.0) / np.pi
            above = np.einsum("ij,ij->i", wi, p.geo_normal) > 0
            org = self.accel.offset_origins(p.position, p.geo_normal, wi)
            tri, t, hu, hv = self.accel.intersect(org, wi)
            self._count(len(org))
            miss = np.flatnonzero((tri < 0) & above)
            if miss.size and not self.env.black:
                w = power_heuristic(pdf_bsdf[miss], self.env.pdf(wi[miss]))
                radiance[alive[miss]] += beta[alive[miss]] * self.env.eval(wi[miss]) * w[:, None]
            keep = (tri >= 0) & above
            if emissive_scene:
                e = np.flatnonzero(keep & (self.lights.entry_of_triangle[np.maximum(tri, 0)] >= 0))
                if e.size:
                    pl = self.lights.triangle_pdf(tri[e], p.position[e], wi[e], t[e].astype(np.float64),
                                                  p.normal[e])
                    w = power_heuristic(pdf_bsdf[e], pl)
                    le = self.scene_emission[tri[e]]
                    radiance[alive[e]] += beta[alive[e]] * le * w[:, None]
            if depth == settings.bounces or not keep.any():
                break
            k = np.flatnonzero(keep)
            alive, tri, wi = alive[k], tri[k], wi[k]
            hit = org[k].astype(np.float64) + wi * t[k, None].astype(np.float64)
            bary = np.column_stack([hu[k], hv[k]]).astype(np.float64)
            ng = self.geo_normals[tri]
            flip = np.einsum("ij,ij->i", ng, wi) > 0
            ng = np.where(flip[:, None], -ng, ng)
            ns = shading_normal(self.scene, tri, bary)
            ns = np.where((np.einsum("ij,ij->i", ns, ng) < 0)[:, None], -ns, ns)
            beta[alive] *= self.albedo(tri, bary)
            if depth + 1 >= settings.rr_depth:
                q = np.minimum(beta[alive].max(axis=1), 0.95)
                survive = u[k, 7] < q
                beta[alive[survive]] /= q[survive, None]
                sv = np.flatnonzero(survive)
                alive, hit, ns, ng = alive[sv], hit[sv], ns[sv], ng[sv]
            if not alive.size:
                break
            p = SurfacePoints(hit, ns, ng)
        if direct_out is not None and depth == 0:
            direct_out[:] = radiance
        return radiance

    # ------------------------------------------------------------------ driver

    def render(self, num_texels: int, keys: np.ndarray, points: Callable, settings: PathSettings,
               progress: Callable[[int], None] | None = None,
               cancel: Callable[[], bool] | None = None, split: bool = False) -> Film:
        """Integrate up to ``settings.samples`` paths for each of ``num_texels`` texels.

        keys: (N,) int64 stable texel identities (seed the per-texel sequences)
        points(texel (M,), jitter (M,2)) -> SurfacePoints for jittered points on those texels
        progress(n): called with the number of paths just finished.
        split: a split film (`Film`: the direct and indirect parts kept apart too).

        Adaptive sampling: a pilot of ``min_samples`` paths per texel estimates each texel's
        relative variance, which sets how many paths it needs for ``adaptive_error`` (a power of
        two between ``min_samples`` and ``samples``). The lightmap is then estimated from that
        many *fresh* paths: the pilot only decides, so stopping early cannot bias the result
        (keeping the pilot would: texels that have not met their rare bright paths yet look
        converged and stop low). Texels are judged on their own samples only, so the result
        does not depend on threads or batching.
        """
        film = Film.zeros(num_texels, split)
        spp = int(settings.samples)
        dims = self._dims(settings)
        everything = np.arange(num_texels)
        if settings.adaptive_error is None:
            sampler = TexelSampler(keys, spp, dims, settings.seed)
            self._render_round(film, everything, 0, spp, sampler, points, settings, progress, cancel)
            return film
        pilot_n = min(spp, max(2, int(settings.min_samples)))
        sampler = TexelSampler(keys, pilot_n + spp, dims, settings.seed)
        pilot = Film.zeros(num_texels)
        self._render_round(pilot, everything, 0, pilot_n, sampler, points, settings, progress, cancel)
        rel_var = (pilot.relative_error() ** 2) * pilot_n  # per-sample relative variance
        need = np.where(np.isfinite(rel_var), rel_var / settings.adaptive_error ** 2, pilot_n)
        need = np.clip(need, pilot_n, spp)
        counts = np.minimum(spp, 2 ** np.ceil(np.log2(need)).astype(np.int64))
        counts = np.maximum(counts, pilot_n)
        for n in np.unique(counts):
            texels = np.flatnonzero(counts == n)
            self._render_round(film, texels, pilot_n, int(n), sampler, points, settings, progress,
                               cancel)
        return film

    def _dims(self, settings: PathSettings) -> int:
        """Sample dimensions a path uses (`_vertex_dim`), up to TABLE_VERTICES vertices."""
        return 2 + DIMS_PER_VERTEX * min(settings.bounces + 1, TABLE_VERTICES)

    def _render_round(self, film, texels, s0, n, sampler, points, settings, progress, cancel):
        """Samples s0 .. s0+n-1 of ``texels`` (M,) into ``film``."""
        per_batch = max(1, PATHS_PER_BATCH // max(n, 1))  # texels per batch, all their samples

        def run(start):
            tex = texels[start:start + per_batch]
            texel = np.repeat(tex, n)
            s = np.tile(np.arange(s0, s0 + n), len(tex))
            jitter = sampler.get(texel, s, 0, 2)
            direct = np.empty((len(texel), 3)) if film.direct is not None else None
            return texel, self.trace(points(texel, jitter), sampler, texel, s, settings, direct), direct

        # batches run concurrently (Embree and the compiled kernels release the GIL) but are
        # added to the film in order, so the result does not depend on the thread count
        workers = max(1, self.accel.threads)
        with ThreadPoolExecutor(workers) as pool:
            pending = []
            for start in range(0, len(texels), per_batch):
                if cancel is not None and cancel():
                    for f in pending:
                        f.cancel()
                    raise Cancelled("the bake was cancelled", fix="earlier outputs are unchanged")
                pending.append(pool.submit(run, start))
                while len(pending) > workers:
                    self._accumulate(film, pending.pop(0), progress)
            for f in pending:
                self._accumulate(film, f, progress)

    @staticmethod
    def _accumulate(film, future, progress):
        texel, value, direct = future.result()
        film.add(texel, value, direct)
        if progress is not None:
            progress(len(texel))


class FastPathIntegrator(PathIntegrator):
    """The same estimator as `PathIntegrator`, with every per-path stage compiled (numba,
    `kernels`) so that batches run without the GIL on all cores. The default integrator."""

    def __init__(self, scene: Scene, accel: Accel, lights: LightSampler, env: Environment):
        super().__init__(scene, accel, lights, env)
        from .kernels import Tables

        self.tables = Tables.build(scene, accel, lights, env)
        self.guide = None  # a guide.Guide: light paths to bright surfaces sampled directly too

    def with_emitters(self, lights: LightSampler, env: Environment) -> "FastPathIntegrator":
        v = super().with_emitters(lights, env)
        v.guide = None
        v.tables = self.tables.with_emitters(lights, env)
        return v

    def direct(self, pts: SurfacePoints, u: np.ndarray, every_light: int = 0) -> np.ndarray:
        """`PathIntegrator.direct`, compiled: the light and world samples of `kernels.nee_rays`
        (u[:, 0:5]; every_light: that many lights each sampled too), their shadow rays, the
        unblocked contributions summed. (M,3)."""
        m = len(u)
        out = np.zeros((m, 3))
        tb = self.tables
        if not m or (self.lights.empty and tb.env_mode == 0):
            return out
        uu = np.zeros((m, max(u.shape[1], 5)))
        uu[:, :u.shape[1]] = u
        self._nee(np.ascontiguousarray(pts.position, np.float64),
                  np.ascontiguousarray(pts.normal, np.float64),
                  np.ascontiguousarray(pts.geo_normal, np.float64), uu, np.ones(m), out,
                  np.ones((m, 3)), np.arange(m), every_light)
        return out

    def _nee(self, P, Ns, Ng, u, alpha, radiance, beta, alive, every_light=0) -> None:
        """Next-event estimation at vertices P, Ns, Ng (n,3) of paths alive (n,): the light and
        world samples of `kernels.nee_rays` (u[:, 0:5], MIS shares alpha (n,); every_light:
        that many lights each sampled too), their shadow rays, radiance[alive] += beta[alive]
        x the unblocked contributions."""
        from . import kernels as K

        n = len(P)
        rows = (2 + every_light) * n
        org, dirs = np.empty((rows, 3), np.float32), np.empty((rows, 3), np.float32)
        tmax, contrib, src = np.empty(rows, np.float32), np.empty((rows, 3)), np.empty(rows, np.int64)
        tb = self.tables
        k = K.nee_rays(P, Ns, Ng, u, every_light, tb.extent, alpha, not self.lights.empty,
                       *tb.light_args(), *tb.env_args(), org, dirs, tmax, contrib, src)
        blocked = self.accel.occluded(org[:k], dirs[:k], tmax[:k])
        self._count(k)
        K.nee_add(radiance, beta, alive, contrib, blocked, src, k)

    def _dims(self, settings: PathSettings) -> int:
        from .guide import DIMS

        depth = 0 if self.guide is None else min(self.guide.depth, settings.bounces)
        return super()._dims(settings) + DIMS * depth

    @staticmethod
    def _uniforms(sampler: TexelSampler, texel: np.ndarray, s: np.ndarray, d0: int,
                  n: int = DIMS_PER_VERTEX) -> np.ndarray:
        """sampler.get(texel, s, d0, n), compiled where the Sobol table reaches."""
        from . import kernels as K

        if d0 + n > sampler.dims:
            return np.ascontiguousarray(sampler.get(texel, s, d0, n))
        out = np.empty((len(texel), n))
        K.sobol_rotated(sampler.table, sampler.shift, texel, s, d0, n, out)
        return out

    def trace(self, pts: SurfacePoints, sampler: TexelSampler, texel: np.ndarray, s: np.ndarray,
              settings: PathSettings, direct_out: np.ndarray | None = None) -> np.ndarray:
        from . import kernels as K
        from .guide import DIMS

        tb = self.tables
        m = len(texel)
        radiance = np.zeros((m, 3))
        beta = np.ones((m, 3))
        g_scale = np.ones(m)
        alive = np.arange(m)
        P = np.ascontiguousarray(pts.position, np.float64)
        Ns = np.ascontiguousarray(pts.normal, np.float64)
        Ng = np.ascontiguousarray(pts.geo_normal, np.float64)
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
                direct_out[:] = radiance
            n = len(alive)
            guided = depth < g_depth
            alpha = g.alpha[obj] if guided else ones[:n]
            u = self._uniforms(sampler, texel[alive], s[alive], self._vertex_dim(depth))
            if has_lights or tb.env_mode:
                self._nee(P, Ns, Ng, u, alpha, radiance, beta, alive, n_all if depth == 0 else 0)
            last = depth == settings.bounces
            if last and tb.env_mode == 0 and not has_emissive:
                break
            org = np.empty((n, 3), np.float32)
            dirs = np.empty((n, 3), np.float64)
            pdf_b = np.empty(n)
            above = np.empty(n, np.bool_)
            if guided:
                ug = self._uniforms(sampler, texel[alive], s[alive], g_d0 + DIMS * depth, DIMS)
                tri, t, hu, hv, pdf_b, scale = self._guided_bounce(g, P, Ns, Ng, obj, u, ug, org,
                                                                   dirs, pdf_b, above)
            else:
                K.bounce_rays(P, Ns, Ng, u, tb.extent, org, dirs, pdf_b, above)
                tri, t, hu, hv = self.accel.intersect(org, dirs)
                self._count(n)
                scale = ones[:n]
            kept = np.empty(n, np.int64)
            P2, Ns2, Ng2 = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
            c = K.bounce_resolve(alive, u, org, dirs, pdf_b, above, tri, t, hu, hv, radiance, beta,
                                 scale, g_scale, P, Ns, Ng, P2, Ns2, Ng2, kept, depth,
                                 settings.rr_depth, last, has_emissive, tb.entry_of_tri,
                                 *tb.light_args(), tb.env_mode, tb.env_color, tb.env_img,
                                 tb.env_func, tb.env_to_map, *tb.surface_args())
            if last:
                break
            if not c:
                break
            k = kept[:c]
            alive, P, Ns, Ng = alive[k], P2[:c], Ns2[:c], Ng2[:c]
            if depth + 1 < g_depth:
                obj = g.tri_object[tri[k]]
        if direct_out is not None and depth == 0:
            direct_out[:] = radiance
        return radiance

    def _guided_bounce(self, g, P, Ns, Ng, obj, u, ug, org, dirs, pdf_cos, above):
        """Bounces drawn from the guide's mixture (`kernels.guide_bounce`): cosine rays are
        intersected, guided ones are shadow rays to their chosen point. Returns the hits (tri,
        t, hu, hv) and the mixture density and throughput scale of each bounce."""
        from . import kernels as K

        tb = self.tables
        n = len(P)
        tmax = np.empty(n, np.float32)
        g_hit = np.empty(n, np.int64)
        g_b1, g_b2, g_t = np.empty(n), np.empty(n), np.empty(n)
        K.guide_bounce(P, Ns, Ng, obj, u, ug, tb.extent, *g.sample_args(), tb.geo_n, org, dirs,
                       pdf_cos, above, tmax, g_hit, g_b1, g_b2, g_t)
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
        K.guide_mix(obj, g.alpha, dirs, pdf_cos, above, tri, t, hu, hv, tb.geo_n, *g.pdf_args(),
                    pdf_mix, scale)
        return tri, t, hu, hv, pdf_mix, scale
