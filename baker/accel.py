"""Embree ray queries (embreex) in large batches from a thread pool.

embreex has no ray tmin (tnear is fixed at 0), so every secondary ray's origin must be moved
off the surface first: `offset_origins` pushes it along the geometric normal by an amount that
scales with the scene's size and the point's magnitude (float32 spacing), which keeps the
self-hit rate negligible at any scale (see tests/test_accel.py).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from embreex import mesh_construction, rtcore_scene
from numba import njit

from .jit import HELPER

CHUNK = 1 << 16  # rays per embreex call; large enough to amortise the call, small enough to balance


def default_threads() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def offset_epsilon(extent: float, points: np.ndarray) -> np.ndarray:
    """(N,) float32 safe offset distance at each point (N,3): grows with the scene's extent
    and with |p| (float32 has ~7 digits, so a point at 1000 m needs a larger push)."""
    mag = np.abs(np.asarray(points, np.float32)).max(axis=-1)
    return (1e-5 * extent + 4e-6 * mag + 1e-7).astype(np.float32)


@njit(**HELPER)
def ray_epsilon(px, py, pz, extent):
    """`offset_epsilon` at one point (px, py, pz), compiled for the kernels."""
    m = max(abs(np.float32(px)), abs(np.float32(py)), abs(np.float32(pz)))
    return np.float32(1e-5 * extent + 4e-6 * m + 1e-7)


INSET = 8.0  # texel sample points sit this many offset epsilons inside their triangle


def inset_points(points: np.ndarray, corners: np.ndarray, extent: float) -> np.ndarray:
    """Move surface points (N,3) towards the centroid of their triangles (corners (N,3,3)) by
    INSET offset epsilons (at most half-way). A point clamped onto an edge where two surfaces
    meet (a crease) would otherwise start its rays on the other surface's plane and leak through
    it; pulled inside, that surface is safely in front of it."""
    p = np.asarray(points, np.float64)
    v = corners.astype(np.float64).mean(axis=1) - p
    L = np.linalg.norm(v, axis=1)
    step = np.minimum(INSET * offset_epsilon(extent, p).astype(np.float64), 0.5 * L)
    return p + v * (step / np.where(L > 0, L, 1.0))[:, None]


class Accel:
    """An Embree BVH over triangles.

    positions: (V, 3) float  world positions
    triangles: (T, 3) int    indices
    threads:   worker threads for queries (embreex releases the GIL inside ``run``)
    """

    def __init__(self, positions: np.ndarray, triangles: np.ndarray, threads: int | None = None):
        tri_pos = np.ascontiguousarray(np.asarray(positions, np.float32)[np.asarray(triangles)])
        self.scene = rtcore_scene.EmbreeScene()
        self._mesh = mesh_construction.TriangleMesh(self.scene, tri_pos)
        self.num_triangles = int(tri_pos.shape[0])
        p = np.asarray(positions, np.float64)
        self.extent = float(np.ptp(p, axis=0).max()) if len(p) else 1.0
        self.center = p.mean(axis=0) if len(p) else np.zeros(3)
        e1 = tri_pos[:, 1].astype(np.float64) - tri_pos[:, 0]
        e2 = tri_pos[:, 2].astype(np.float64) - tri_pos[:, 0]
        n = np.cross(e1, e2)
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        self.geo_normals = (n / np.where(ln > 0, ln, 1.0)).astype(np.float32)  # (T,3)
        self.threads = threads or default_threads()
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.rays_traced = 0

    # ------------------------------------------------------------------ queries

    def _batched(self, fn, n: int):
        starts = list(range(0, n, CHUNK))
        if self._pool is None or len(starts) == 1:
            for s in starts:
                fn(s, min(s + CHUNK, n))
        else:
            list(self._pool.map(lambda s: fn(s, min(s + CHUNK, n)), starts))

    def intersect(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | None = None):
        """Closest hits.

        origins, directions: (N, 3) float32 (directions need not be unit; t is in their units)
        tmax: optional (N,) float32 upper bound on t
        Returns (tri (N,) int32 with -1 for a miss, t (N,) float32, u (N,), v (N,) float32),
        where the hit point is (1-u-v) p0 + u p1 + v p2 of triangle ``tri``.
        """
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        n = len(o)
        tri = np.full(n, -1, np.int32)
        t = np.full(n, np.inf, np.float32)
        u = np.zeros(n, np.float32)
        v = np.zeros(n, np.float32)
        dist = None if tmax is None else np.ascontiguousarray(tmax, np.float32)

        def run(a, b):
            r = self.scene.run(o[a:b], d[a:b], dists=None if dist is None else dist[a:b].copy(),
                               output=1)
            hit = r["geomID"] >= 0
            tri[a:b] = np.where(hit, r["primID"], -1)
            t[a:b] = np.where(hit, r["tfar"], np.inf)
            u[a:b] = r["u"]
            v[a:b] = r["v"]

        self._batched(run, n)
        self.rays_traced += n
        return tri, t, u, v

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """Shadow rays: (N,) bool, True where something lies on the segment t in (0, tmax)."""
        o = np.ascontiguousarray(origins, np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        dist = np.ascontiguousarray(np.broadcast_to(np.asarray(tmax, np.float32), (len(o),)))
        n = len(o)
        out = np.zeros(n, bool)

        def run(a, b):
            out[a:b] = self.scene.run(o[a:b], d[a:b], dists=dist[a:b].copy(), query="OCCLUDED") >= 0

        self._batched(run, n)
        self.rays_traced += n
        return out

    # ------------------------------------------------------------------ offsets

    def epsilon(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 safe offset distance at each point: grows with the scene's extent and
        with |p| (float32 has ~7 digits, so a point at 1000 m needs a larger push)."""
        return offset_epsilon(self.extent, points)

    def offset_origins(self, points: np.ndarray, geo_normals: np.ndarray, directions: np.ndarray):
        """Move points off their surface to the side that ``directions`` leave towards.

        points, geo_normals, directions: (N, 3). Returns (N, 3) float32.
        """
        side = np.sign(np.einsum("ij,ij->i", geo_normals, directions))
        side = np.where(side == 0, 1.0, side)
        eps = self.epsilon(points)
        return (points + geo_normals * (side * eps)[:, None]).astype(np.float32)

    def visible(self, points: np.ndarray, geo_normals: np.ndarray, dirs: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """(N,) bool: nothing blocks the shadow segment from points (N,3) on their surfaces
        (geometric normals (N,3)) along unit dirs (N,3) over dist (N,) (inf: to infinity).
        A finite segment is aimed from the offset origin at its end point itself (at grazing
        angles the offset alone would move where the ray meets the emitter's plane by offset
        / sin(angle)) and stops a few offsets short of it."""
        p = np.asarray(points)  # its own dtype: the origins round as the callers' did
        org = self.offset_origins(p, geo_normals, dirs).astype(np.float64)
        finite = np.isfinite(dist)
        target = p + dirs * np.where(finite, dist, 0.0)[:, None]
        seg = target - org
        seg_len = np.linalg.norm(seg, axis=1)
        w = np.where(finite[:, None], seg / np.maximum(seg_len, 1e-30)[:, None], dirs)
        eps = self.epsilon(p).astype(np.float64)
        tmax = np.where(finite, seg_len * (1 - 1e-5) - 4 * eps, 1e30)
        return ~self.occluded(org, w, np.maximum(tmax, 0).astype(np.float32)) & (tmax > 0)

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None
