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

This numpy version is the test oracle of the compiled one (`fast_path`) and reads every
material as a Lambertian of its base colour; the compiled one scatters the others too.
"""

from __future__ import annotations

import copy
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..accel import Accel
from ..envmap import Environment
from ..film import Film
from ..lights import LightSampler
from ..sampling import TexelSampler, power_heuristic, sample_cosine_hemisphere, to_world
from ..scene import Scene
from ..settings import MAX_BOUNCES
from ..shading import Albedo, shading_normal
from ..sh import estimator_weights

DIMS_PER_VERTEX = 8  # light select, light uv (2), world uv (2), bounce uv (2), roulette
TABLE_VERTICES = 17  # vertices whose dimensions come from the Sobol table (deeper: hashed)
ALL_LIGHTS_MAX = 8  # up to this many analytic lights are each sampled at every first vertex


@dataclass(frozen=True)
class PathSettings:
    """samples: paths per texel (the maximum when adaptive); adaptive_error: stop a texel once
    the standard error of its luminance is below this fraction of its mean (None: off);
    min_samples: paths every texel gets before adaptive sampling judges it; directional: each
    path also brings the L1 SH of the incident radiance it found (`baker.sh`, the estimator in
    `fast_path`'s docstring): its estimate is (M, 3 + 12)."""

    samples: int = 64
    bounces: int = MAX_BOUNCES  # the path length cap (0: direct light only)
    seed: int = 0
    rr_depth: int = 3
    adaptive_error: float | None = None
    min_samples: int = 16
    directional: bool = False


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
        self._count(len(ok))
        return self.accel.visible(pts.position[ok], pts.geo_normal[ok], wi, dist)

    def direct(self, pts: SurfacePoints, u: np.ndarray, every_light: int = 0,
               sh_out: np.ndarray | None = None) -> np.ndarray:
        """(M,3) NEE estimate of the texel quantity (1/pi) * integral L_i cos: one light
        sample (u[:, 0:3]) and one world sample (u[:, 3:5]), MIS-weighted against the bounce.
        every_light > 0: the first that many (analytic) lights are each sampled too, at
        `lights_compiled.light_uv` of u[:, 1:3]; the selected sample then counts only where it chose
        an emissive triangle. sh_out (M,12), if given, gets each sample's L1 SH added
        (`baker.sh.estimator_weights` of its direction; coefficient-major, RGB minor)."""
        from ..sampling import R2_X, R2_Y

        def add_sh(rows, term, wi):
            if sh_out is not None:
                w = estimator_weights(wi, pts.normal[rows])
                sh_out[rows] += (w[:, :, None] * term[:, None, :]).reshape(len(rows), 12)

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
                    term = ls.weight[ok] * (vis * c * mis)[:, None]
                    out[ok] += term
                    add_sh(ok, term, ls.wi[ok])
        if not self.env.black:
            wi, pdf = self.env.sample(u[:, 3:5])
            cos = np.einsum("ij,ij->i", pts.normal, wi)
            ok = np.flatnonzero((cos > 0) & (pdf > 0) & (np.einsum("ij,ij->i", pts.geo_normal, wi) > 0))
            if ok.size:
                vis = self._visible(pts, ok, wi[ok], np.full(ok.size, np.inf))
                c = cos[ok] / np.pi
                w = power_heuristic(pdf[ok], c) * vis * c / pdf[ok]
                term = self.env.eval(wi[ok]) * w[:, None]
                out[ok] += term
                add_sh(ok, term, wi[ok])
        return out

    def trace(self, pts: SurfacePoints, sampler: TexelSampler, texel: np.ndarray, s: np.ndarray,
              settings: PathSettings, direct_out: np.ndarray | None = None) -> np.ndarray:
        """(M,3) one-sample estimate per path starting at ``pts`` (texel[i], sample s[i]).
        direct_out (M,3), if given, receives each estimate's direct part: what the path found
        at its first vertex (next-event estimates, and what the first bounce hit)."""
        m = len(texel)
        sh = np.zeros((m, 12)) if settings.directional else None  # see fast_path's docstring
        sh_before, sh_w0 = None, None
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
            radiance[alive] += beta[alive] * self.direct(p, u[:, :5], n_all if depth == 0 else 0,
                                                         sh if depth == 0 else None)
            if sh is not None and depth == 0:
                sh_before = radiance.copy()
            if self.env.black and not emissive_scene and depth == settings.bounces:
                break
            wi = to_world(sample_cosine_hemisphere(u[:, 5:7]), p.normal)
            if sh is not None and depth == 0:
                sh_w0 = estimator_weights(wi, p.normal)  # everything found after it came through wi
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
        if sh is None:
            return radiance
        if sh_w0 is not None:
            sh += (sh_w0[:, :, None] * (radiance - sh_before)[:, None, :]).reshape(m, 12)
        return np.concatenate([radiance, sh], axis=1)

    # ------------------------------------------------------------------ driver

    def render(self, num_texels: int, keys: np.ndarray, points: Callable, settings: PathSettings,
               progress: Callable[[int], None] | None = None,
               cancel: Callable[[], bool] | None = None, split: bool = False) -> Film:
        """Integrate up to ``settings.samples`` paths for each of ``num_texels`` texels, in
        batches over threads (`batches.render`, whose docstring has the arguments)."""
        from .batches import render

        return render(self, num_texels, keys, points, settings, progress, cancel, split)

    def _dims(self, settings: PathSettings) -> int:
        """Sample dimensions a path uses (`_vertex_dim`), up to TABLE_VERTICES vertices."""
        return 2 + DIMS_PER_VERTEX * min(settings.bounces + 1, TABLE_VERTICES)
