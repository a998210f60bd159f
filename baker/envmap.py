"""The world: a constant colour or a lat-long environment map, times strength.

Directions map to the map as Blender's Environment Texture does (equirectangular): the
horizontal coordinate runs with -atan2(y, x), the vertical with the elevation, zenith at the top
row. The Mapping node's Euler XYZ rotation rotates the lookup vector.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .scene import Scene
from .shading import bilinear


def euler_xyz_matrix(rot: tuple[float, float, float]) -> np.ndarray:
    """Blender's XYZ Euler: R = Rz @ Ry @ Rx."""
    x, y, z = rot
    cx, sx, cy, sy, cz, sz = np.cos(x), np.sin(x), np.cos(y), np.sin(y), np.cos(z), np.sin(z)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def direction_to_uv(d: np.ndarray) -> np.ndarray:
    """(N,3) unit directions -> (N,2) equirectangular UV (v = 1 at the zenith)."""
    u = (np.arctan2(d[:, 1], d[:, 0]) - np.pi) / (-2.0 * np.pi)
    v = 0.5 + np.arcsin(np.clip(d[:, 2], -1.0, 1.0)) / np.pi
    return np.column_stack([u, v])


class Environment:
    """World radiance lookup: ``eval(dirs (N,3)) -> (N,3) float64``."""

    def __init__(self, scene: Scene):
        w = scene.world
        self.strength = float(w.strength)
        self.color = np.array(w.color, np.float64) * self.strength
        self.image = None
        if w.texture >= 0:
            img = np.asarray(scene.textures[w.texture], np.float64)
            if img.ndim != 3 or img.shape[2] != 3:
                raise InputError(f"environment map has shape {img.shape}, expected (H, W, 3)",
                                 subject="world", fix="use an RGB lat-long image", code="E-BAD-ENVMAP")
            if not np.isfinite(img).all():
                raise InputError("environment map contains NaN or infinite pixels", subject="world",
                                 fix="fix or replace the image", code="E-NAN-ENVMAP")
            self.image = img * self.strength
        # lookup vector = R^-1 d: the Mapping node (type Point) rotates the texture coordinate
        self.inv_rot = euler_xyz_matrix(w.rotation).T if any(w.rotation) else None
        self.black = self.image is None and not self.color.any() or (
            self.image is not None and not self.image.any())

    def eval(self, dirs: np.ndarray) -> np.ndarray:
        if self.image is None:
            return np.broadcast_to(self.color, (len(dirs), 3)).copy()
        d = np.asarray(dirs, np.float64)
        if self.inv_rot is not None:
            d = d @ self.inv_rot.T
        return bilinear(self.image, direction_to_uv(d))
