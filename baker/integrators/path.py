"""Wavefront path tracer for lightmap texels.

A texel stores the incident diffuse lighting E/pi (outgoing radiance = albedo x texel). From a
point on the texel (jittered inside its footprint, like Cycles' bake) each path, at every
vertex, does next-event estimation of the lights and of the world, and continues with a
cosine-weighted bounce (pdf cos/pi, so the estimate of (1/pi) * integral L cos is just L). The
bounce ray's own finds -- an emissive triangle it hits, the world where it escapes -- are added
too, and the two strategies are combined by multiple importance sampling (power heuristic).
Lights that rays cannot hit (points, spots, suns, area lights) are next-event only.
Russian roulette from ``rr_depth`` on keeps it unbiased; ``bounces`` caps the path length
(0 = direct light only, as Cycles' Direct pass).

All paths of a chunk advance together; Embree is called on whole arrays.
"""

from __future__ import annotations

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
from ..shading import Albedo, shading_normal

DIMS_PER_VERTEX = 8  # light select, light uv (2), world uv (2), bounce uv (2), roulette
PATHS_PER_BATCH = 1 << 16


@dataclass(frozen=True)
class PathSettings:
    samples: int = 64
    bounces: int = 8
    seed: int = 0
    rr_depth: int = 3


@dataclass
class SurfacePoints:
    """(M,3) float64 positions, shading normals, geometric normals (unit, same side)."""

    position: np.ndarray
    normal: np.ndarray
    geo_normal: np.ndarray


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

    def _count(self, n: int) -> None:
        with self._lock:
            self.rays += n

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

    def direct(self, pts: SurfacePoints, u: np.ndarray) -> np.ndarray:
        """(M,3) NEE estimate of the texel quantity (1/pi) * integral L_i cos: one light
        sample (u[:, 0:3]) and one world sample (u[:, 3:5]), MIS-weighted against the bounce."""
        out = np.zeros((len(u), 3))
        if not len(u):
            return out
        if not self.lights.empty:
            ls = self.lights.sample(pts.position, u[:, 0], u[:, 1:3])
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
              settings: PathSettings) -> np.ndarray:
        """(M,3) one-sample estimate per path starting at ``pts`` (texel[i], sample s[i])."""
        m = len(texel)
        radiance = np.zeros((m, 3))
        beta = np.ones((m, 3))
        alive = np.arange(m)
        p = pts
        emissive_scene = len(self.lights.emissive_triangles) > 0
        for depth in range(settings.bounces + 1):
            d0 = 2 + DIMS_PER_VERTEX * depth
            u = sampler.get(texel[alive], s[alive], d0, DIMS_PER_VERTEX)
            radiance[alive] += beta[alive] * self.direct(p, u[:, :5])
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
                    pl = self.lights.triangle_pdf(tri[e], p.position[e], wi[e], t[e].astype(np.float64))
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
        return radiance

    # ------------------------------------------------------------------ driver

    def render(self, num_texels: int, keys: np.ndarray, points: Callable, settings: PathSettings,
               progress: Callable[[int], None] | None = None,
               cancel: Callable[[], bool] | None = None) -> Film:
        """Integrate ``settings.samples`` paths for each of ``num_texels`` texels.

        keys: (N,) int64 stable texel identities (seed the per-texel sequences)
        points(texel (M,), jitter (M,2)) -> SurfacePoints for jittered points on those texels
        progress(n): called with the number of paths just finished.
        """
        film = Film.zeros(num_texels)
        spp = int(settings.samples)
        dims = 2 + DIMS_PER_VERTEX * (min(settings.bounces, 16) + 1)
        sampler = TexelSampler(keys, spp, dims, settings.seed)
        per_batch = max(1, PATHS_PER_BATCH // max(spp, 1))  # texels per batch, all their samples
        starts = list(range(0, num_texels, per_batch))

        def run(start):
            tex = np.arange(start, min(start + per_batch, num_texels))
            texel = np.repeat(tex, spp)
            s = np.tile(np.arange(spp), len(tex))
            jitter = sampler.get(texel, s, 0, 2)
            return texel, self.trace(points(texel, jitter), sampler, texel, s, settings)

        # batches run concurrently (Embree and most numpy kernels release the GIL) but are
        # added to the film in order, so the result does not depend on the thread count
        workers = max(1, self.accel.threads)
        with ThreadPoolExecutor(workers) as pool:
            pending = []
            for start in starts:
                if cancel is not None and cancel():
                    for f in pending:
                        f.cancel()
                    raise Cancelled("the bake was cancelled", fix="earlier outputs are unchanged")
                pending.append(pool.submit(run, start))
                while len(pending) > workers:
                    self._accumulate(film, pending.pop(0), progress)
            for f in pending:
                self._accumulate(film, f, progress)
        return film

    @staticmethod
    def _accumulate(film, future, progress):
        texel, value = future.result()
        film.add(texel, value)
        if progress is not None:
            progress(len(texel))
