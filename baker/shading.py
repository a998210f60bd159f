"""Surface attributes at hit points: shading normals and (textured) albedo.

Barycentrics follow Embree: a point is (1-b1-b2) p0 + b1 p1 + b2 p2 of its triangle.
"""

from __future__ import annotations

import numpy as np

from .scene import Scene


def interpolate(corner_values: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """corner_values (T,3,C), tri (N,), bary (N,2) -> (N,C) float64."""
    c = corner_values[tri].astype(np.float64)
    b1, b2 = bary[:, 0:1], bary[:, 1:2]
    return (1.0 - b1 - b2) * c[:, 0] + b1 * c[:, 1] + b2 * c[:, 2]


def shading_normal(scene: Scene, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(N,3) float64 unit interpolated shading normal."""
    n = interpolate(scene.corner_normals, tri, bary)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample an (H,W,C) image (row 0 = top, v = 1) at (N,2) UVs with repeat wrapping -> (N,C)."""
    h, w = image.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64) % w
    y0 = y0.astype(np.int64) % h
    x1 = (x0 + 1) % w
    y1 = (y0 + 1) % h
    img = image.astype(np.float64, copy=False)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


class Albedo:
    """Diffuse reflectance lookup, textures included."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.base = np.array([m.base_color for m in scene.materials], np.float64).reshape(-1, 3)
        self.texture = np.array([m.base_color_texture for m in scene.materials], np.int64)
        self.textured = bool((self.texture >= 0).any())

    def __call__(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """tri (N,), bary (N,2) -> (N,3) float64 albedo."""
        mat = self.scene.tri_material[tri]
        out = self.base[mat]
        if self.textured:
            tex = self.texture[mat]
            for t in np.unique(tex[tex >= 0]):
                m = np.flatnonzero(tex == t)
                uv = interpolate(self.scene.corner_uvs, tri[m], bary[m])
                out[m] *= bilinear(self.scene.textures[int(t)], uv)
        return out
