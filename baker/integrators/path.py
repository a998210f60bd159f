"""Wavefront path tracer for lightmap texels.

A texel stores the incident diffuse lighting E/pi (outgoing radiance = albedo x texel). From a
point on the texel (jittered inside its footprint, like Cycles' bake) each path does next-event
estimation at every vertex, continues with a cosine-weighted bounce (pdf cos/pi, so the estimate
of (1/pi) * integral L cos is just L), and adds the world where a ray escapes. Emission found by
a bounce is not added: next-event estimation already counts every emitter (no double counting).
Russian roulette from ``rr_depth`` on keeps it unbiased; ``bounces`` caps the path length
(0 = direct light only, as Cycles' Direct pass).

All paths of a chunk advance together; Embree is called on whole arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..accel import Accel
from ..envmap import Environment
from ..errors import Cancelled
from ..film import Film
from ..lights import LightSampler
from ..sampling import TexelSampler, sample_cosine_hemisphere, to_world
from ..scene import Scene
from ..shading import Albedo, shading_normal

DIMS_PER_VERTEX = 6  # light select, light uv (2), bounce uv (2), roulette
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
        self.rays = 0

    # ------------------------------------------------------------------ estimators

    def direct(self, pts: SurfacePoints, u_sel: np.ndarray, u_light: np.ndarray) -> np.ndarray:
        """(M,3) one-sample NEE estimate of the texel quantity (1/pi) * integral L_i cos."""
        out = np.zeros((len(u_sel), 3))
        if self.lights.empty or not len(u_sel):
            return out
        ls = self.lights.sample(pts.position, u_sel, u_light)
        cos = np.einsum("ij,ij->i", pts.normal, ls.wi)
        ok = np.flatnonzero((cos > 0) & (np.einsum("ij,ij->i", pts.geo_normal, ls.wi) > 0)
                            & (ls.weight.max(axis=1) > 0))
        if not ok.size:
            return out
        p = pts.position[ok]
        org = self.accel.offset_origins(p, pts.geo_normal[ok], ls.wi[ok])
        dist = ls.dist[ok]
        finite = np.isfinite(dist)
        eps = self.accel.epsilon(p).astype(np.float64)
        tmax = np.where(finite, dist * (1 - 1e-5) - 4 * eps, 1e30)
        blocked = self.accel.occluded(org, ls.wi[ok], np.maximum(tmax, 0).astype(np.float32))
        self.rays += ok.size
        vis = ~blocked & (tmax > 0)
        out[ok] = np.where(vis[:, None], ls.weight[ok] * (cos[ok] / np.pi)[:, None], 0.0)
        return out

    def trace(self, pts: SurfacePoints, sampler: TexelSampler, texel: np.ndarray, s: np.ndarray,
              settings: PathSettings) -> np.ndarray:
        """(M,3) one-sample estimate per path starting at ``pts`` (texel[i], sample s[i])."""
        m = len(texel)
        radiance = np.zeros((m, 3))
        beta = np.ones((m, 3))
        alive = np.arange(m)
        p = pts
        for depth in range(settings.bounces + 1):
            d0 = 2 + DIMS_PER_VERTEX * depth
            t_a, s_a = texel[alive], s[alive]
            u = sampler.get(t_a, s_a, d0, DIMS_PER_VERTEX)
            radiance[alive] += beta[alive] * self.direct(p, u[:, 0], u[:, 1:3])
            if self.env.black and depth == settings.bounces:
                break
            wi = to_world(sample_cosine_hemisphere(u[:, 3:5]), p.normal)
            above = np.einsum("ij,ij->i", wi, p.geo_normal) > 0
            org = self.accel.offset_origins(p.position, p.geo_normal, wi)
            tri, t, hu, hv = self.accel.intersect(org, wi)
            self.rays += len(org)
            miss = (tri < 0) & above
            if miss.any() and not self.env.black:
                radiance[alive[miss]] += beta[alive[miss]] * self.env.eval(wi[miss])
            keep = (tri >= 0) & above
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
                survive = u[k, 5] < q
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
        for start in range(0, num_texels, per_batch):
            if cancel is not None and cancel():
                raise Cancelled("the bake was cancelled", fix="earlier outputs are unchanged")
            tex = np.arange(start, min(start + per_batch, num_texels))
            texel = np.repeat(tex, spp)
            s = np.tile(np.arange(spp), len(tex))
            jitter = sampler.get(texel, s, 0, 2)
            pts = points(texel, jitter)
            value = self.trace(pts, sampler, texel, s, settings)
            film.add(texel, value)
            if progress is not None:
                progress(len(texel))
        return film
