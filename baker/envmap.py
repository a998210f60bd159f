"""The world: a constant colour or a lat-long environment map, times strength, with
importance sampling.

Directions map to the image as Blender's Environment Texture does (equirectangular):
``u = (atan2(y, x) - pi) / (-2 pi)``, ``v = 0.5 + asin(z) / pi`` (zenith at the top row, v = 1;
image row 0 is the top) -- confirmed against Cycles 4.5 (CYCLES_NOTES.md). ``World.rotation``
is the Euler XYZ rotation R of a Mapping node of type Point (Blender's default), which
rotates the texture coordinate: the map is looked up at R d (Cycles' svm_mapping:
``rotate(vector * scale) + location``), so the picture appears turned by R^-1. A Texture-type
Mapping node (lookup at R^-1 d) is converted to the equivalent Point rotation on extraction.

Sampling: a 2D piecewise-constant distribution over half-pixel sub-cells, weighted by the mean of
the bilinearly interpolated luminance over each (`bilinear_subcell_means`) x sin(theta),
inverted with cumulative tables and binary search; a direction's solid-angle pdf is
p(u, v) / (2 pi^2 sin(theta)). The kernels read the same world as an `EnvTable` with compiled
lookups and sampling (`env_lookup`, `env_eval_pdf`, `env_sample`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .color import LUMA
from .errors import InputError
from .mapcheck import (NEGLIGIBLE_NEGATIVE, _negatives, check_map,  # noqa: F401 (baker.envmap.*)
                       negative_fraction, negligible_negatives)
from .jit import HELPER, f64
from .sampling import invert_cdf, sample_uniform_sphere, uniform_sphere_pdf
from .scene import Scene
from .shading import bilinear, bilinear_taps


def euler_xyz_matrix(rot: tuple[float, float, float]) -> np.ndarray:
    """Blender's XYZ Euler: R = Rz @ Ry @ Rx."""
    x, y, z = rot
    cx, sx, cy, sy, cz, sz = np.cos(x), np.sin(x), np.cos(y), np.sin(y), np.cos(z), np.sin(z)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def direction_to_uv(d: np.ndarray) -> np.ndarray:
    """(N,3) unit directions -> (N,2) equirectangular UV in [0,1]^2 (v = 1 at the zenith)."""
    u = (np.arctan2(d[:, 1], d[:, 0]) - np.pi) / (-2.0 * np.pi)
    v = 0.5 + np.arcsin(np.clip(d[:, 2], -1.0, 1.0)) / np.pi
    return np.column_stack([np.clip(u, 0.0, 1.0), np.clip(v, 0.0, 1.0)])


def uv_to_direction(uv: np.ndarray) -> np.ndarray:
    """Inverse of `direction_to_uv`."""
    phi = np.pi - 2.0 * np.pi * uv[:, 0]
    elev = (uv[:, 1] - 0.5) * np.pi
    c = np.cos(elev)
    return np.column_stack([c * np.cos(phi), c * np.sin(phi), np.sin(elev)])


def clamp_negative_world(scene: Scene, force: bool = False) -> tuple[Scene, str | None]:
    """The world map's negative pixels set to 0 where they are negligible
    (`negligible_negatives`: most HDRIs have a few from their encoding), or whatever their
    amount with ``force`` (``--clamp-world``). Returns the scene and a warning saying what was
    changed (None: nothing). A map that is not finite (H, W, 3) is left for `check_map` to
    refuse, as is a materially negative one without ``force``."""
    from dataclasses import replace

    t = scene.world.texture
    if t < 0:
        return scene, None
    img = np.asarray(scene.textures[t])
    if img.ndim != 3 or img.shape[2] != 3 or img.size == 0 or not np.isfinite(img).all():
        return scene, None
    if not (img < 0).any():
        return scene, None
    small = negligible_negatives(img)
    if not (small or force):
        return scene, None
    why = f"below {NEGLIGIBLE_NEGATIVE:g}: repaired by default" if small else "--clamp-world"
    note = f"the world map has {_negatives(img)}: set to 0 ({why})"
    textures = list(scene.textures)
    textures[t] = np.maximum(img, 0).astype(img.dtype)
    return replace(scene, textures=tuple(textures)), note


def bilinear_subcell_means(img: np.ndarray) -> np.ndarray:
    """(H, W) -> (2H, 2W): the mean of the bilinear interpolant that `Environment.eval` returns
    (wrapping like `baker.shading.bilinear`) over each half-pixel sub-cell. A sub-cell lies
    between one pixel centre and a pixel edge, so its mean is 3/4 of that pixel plus 1/4 of the
    neighbour across the edge, per axis; it is zero exactly where the interpolant is.

    Sampling by raw pixels would give a dark pixel next to a tiny bright sun (Blender's city.exr
    has a pixel of 35 456) a tiny pdf although the interpolant there is up to half the sun: an
    unbiased but heavy-tailed estimator that is usually low (measured: -1 % against Cycles on a
    face that sees the sky). On sub-cells, L / pdf is within a factor 4 of its mean in each.
    """
    a = np.asarray(img, np.float64)
    out = np.empty((a.shape[0], 2 * a.shape[1]))
    out[:, 0::2] = 0.75 * a + 0.25 * np.roll(a, 1, axis=1)
    out[:, 1::2] = 0.75 * a + 0.25 * np.roll(a, -1, axis=1)
    res = np.empty((2 * a.shape[0], out.shape[1]))
    res[0::2] = 0.75 * out + 0.25 * np.roll(out, 1, axis=0)
    res[1::2] = 0.75 * out + 0.25 * np.roll(out, -1, axis=0)
    return res


class Distribution2D:
    """Piecewise-constant density on [0,1]^2 over an (H, W) grid of non-negative weights,
    row 0 at v = 1 (the top), as images are stored.

    sample(u (N,2)) -> (uv (N,2), pdf (N,)); pdf(uv) -> (N,), densities w.r.t. du dv.
    """

    def __init__(self, weights: np.ndarray):
        w = np.asarray(weights, np.float64)
        self.h, self.w = w.shape
        row_sum = w.sum(axis=1)
        self.total = float(row_sum.sum())
        self.empty = not self.total > 0
        if self.empty:
            return
        self.func = w / (self.total / (self.h * self.w))  # mean 1 -> pdf on [0,1]^2
        self.marginal_cdf = np.concatenate([[0.0], np.cumsum(row_sum)]) / self.total
        safe = np.where(row_sum > 0, row_sum, 1.0)
        self.cond_cdf = np.concatenate([np.zeros((self.h, 1)), np.cumsum(w, axis=1)], axis=1) / safe[:, None]
        self._flat_cdf = (self.cond_cdf + 2.0 * np.arange(self.h)[:, None]).ravel()

    @staticmethod
    def _invert(cdf: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cdf (K+1,) or per-row (N, K+1); returns (bin, continuous offset in [0,1))."""
        if cdf.ndim == 1:
            k = np.clip(np.searchsorted(cdf, u, side="right") - 1, 0, len(cdf) - 2)
            lo, hi = cdf[k], cdf[k + 1]
        else:
            k = np.clip((cdf <= u[:, None]).sum(axis=1) - 1, 0, cdf.shape[1] - 2)
            rows = np.arange(len(u))
            lo, hi = cdf[rows, k], cdf[rows, k + 1]
        width = hi - lo
        off = np.where(width > 0, (u - lo) / np.where(width > 0, width, 1.0), 0.5)
        return k, np.clip(off, 0.0, 1.0 - 1e-12)

    def _invert_rows(self, row: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`_invert` on the conditional cdf of each sample's row, by one binary search in the
        rows' cdfs laid end to end (row r's values shifted by 2 r, so the whole is sorted)."""
        k_max = self.cond_cdf.shape[1] - 2
        pos = np.searchsorted(self._flat_cdf, 2.0 * row + u, side="right") - 1
        k = np.clip(pos - row * self.cond_cdf.shape[1], 0, k_max)
        lo, hi = self.cond_cdf[row, k], self.cond_cdf[row, k + 1]
        width = hi - lo
        off = np.where(width > 0, (u - lo) / np.where(width > 0, width, 1.0), 0.5)
        return k, np.clip(off, 0.0, 1.0 - 1e-12)

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        row, fy = self._invert(self.marginal_cdf, u[:, 1])
        col, fx = self._invert_rows(row, u[:, 0])
        uv = np.column_stack([(col + fx) / self.w, 1.0 - (row + fy) / self.h])
        return uv, self.func[row, col]

    def pdf(self, uv: np.ndarray) -> np.ndarray:
        col = np.clip((uv[:, 0] * self.w).astype(np.int64), 0, self.w - 1)
        row = np.clip(((1.0 - uv[:, 1]) * self.h).astype(np.int64), 0, self.h - 1)
        return self.func[row, col]


class Environment:
    """World radiance: ``eval(dirs)``, and importance sampling ``sample(u)`` / ``pdf(dirs)``.

    A constant world samples the sphere uniformly; a map by luminance x sin(theta).
    """

    def __init__(self, scene: Scene):
        w = scene.world
        self.strength = float(w.strength)
        if not np.isfinite(self.strength) or self.strength < 0:
            raise InputError(f"world strength is {self.strength}", subject="world",
                             fix="use a strength >= 0", code="E-BAD-WORLD")
        self.color = np.array(w.color, np.float64) * self.strength
        self.image = None
        self.dist = None
        if w.texture >= 0:
            img = check_map(scene.textures[w.texture]).astype(np.float64)
            self.image = img * self.strength
            h, wd = img.shape[:2]
            theta = (np.arange(2 * h) + 0.5) / (2 * h) * np.pi  # sub-rows; row 0 = zenith
            self.dist = Distribution2D(bilinear_subcell_means(self.image @ LUMA) * np.sin(theta)[:, None])
            self.black = self.dist.empty
        else:
            self.black = not self.color.any()
        # rot: map -> world (what compiled kernels read too). The Mapping node looks the map up
        # at R d, so the picture is turned by R^-1: rot = R^T, and a lookup is at rot^T d = R d.
        self.rot = euler_xyz_matrix(w.rotation).T if any(w.rotation) else None

    def _to_map(self, d: np.ndarray) -> np.ndarray:
        return d if self.rot is None else d @ self.rot  # rot^-1 d = rot^T d for row vectors

    def _from_map(self, d: np.ndarray) -> np.ndarray:
        return d if self.rot is None else d @ self.rot.T  # rot m

    def eval(self, dirs: np.ndarray) -> np.ndarray:
        """(N,3) unit world directions -> (N,3) radiance."""
        if self.image is None:
            return np.broadcast_to(self.color, (len(dirs), 3)).copy()
        return bilinear(self.image, direction_to_uv(self._to_map(np.asarray(dirs, np.float64))))

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,2) uniforms -> (directions (N,3), solid-angle pdf (N,)). Not for a black world."""
        if self.image is None:
            d = sample_uniform_sphere(u)
            return d, np.full(len(u), uniform_sphere_pdf())
        uv, p = self.dist.sample(u)
        d = uv_to_direction(uv)
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - d[:, 2] ** 2))
        pdf = np.where(sin_t > 0, p / (2 * np.pi ** 2 * np.maximum(sin_t, 1e-12)), 0.0)
        return self._from_map(d), pdf

    def pdf(self, dirs: np.ndarray) -> np.ndarray:
        """Solid-angle pdf of `sample` producing ``dirs`` (N,3)."""
        if self.black:
            return np.zeros(len(dirs))
        if self.image is None:
            return np.full(len(dirs), uniform_sphere_pdf())
        d = self._to_map(np.asarray(dirs, np.float64))
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - d[:, 2] ** 2))
        p = self.dist.pdf(direction_to_uv(d))
        return np.where(sin_t > 0, p / (2 * np.pi ** 2 * np.maximum(sin_t, 1e-12)), 0.0)

    def table(self) -> "EnvTable":
        """This world as the kernels read it."""
        mode = 0 if self.black else (1 if self.image is None else 2)
        if mode == 2:
            d = self.dist
            img, func, marg, cond = f64(self.image), f64(d.func), f64(d.marginal_cdf), f64(d.cond_cdf)
        else:
            img, func, marg, cond = np.zeros((1, 1, 3)), np.zeros((1, 1)), np.zeros(2), np.zeros((1, 2))
        return EnvTable(mode=mode, color=f64(self.color), img=img, func=func, marg=marg, cond=cond,
                        to_map=f64(self._to_map(np.eye(3))), from_map=f64(self._from_map(np.eye(3))))


# ----------------------------------------------------------------------------- compiled

PI = math.pi


class EnvTable(NamedTuple):
    """The world as the kernels read it (`Environment.table`; float64, C-contiguous)."""

    mode: int  # 0 black, 1 constant, 2 map
    color: np.ndarray  # (3,) constant radiance
    img: np.ndarray  # (H,W,3) the map times strength
    func: np.ndarray  # (H,W) the sampling density's cells
    marg: np.ndarray  # (H+1,) its marginal CDF over rows
    cond: np.ndarray  # (H,W+1) its conditional CDFs
    to_map: np.ndarray  # (3,3) X: map coordinate = d @ X (Environment._to_map)
    from_map: np.ndarray  # (3,3) Y: world direction = m @ Y (Environment._from_map)


@njit(**HELPER)
def _dir_to_uv(dx, dy, dz):
    u = (math.atan2(dy, dx) - PI) / (-2.0 * PI)
    v = 0.5 + math.asin(min(max(dz, -1.0), 1.0)) / PI
    return min(max(u, 0.0), 1.0), min(max(v, 0.0), 1.0)


@njit(**HELPER)
def _apply(x, dx, dy, dz):
    """Row vector d times the 3x3 matrix x."""
    return (dx * x[0, 0] + dy * x[1, 0] + dz * x[2, 0],
            dx * x[0, 1] + dy * x[1, 1] + dz * x[2, 1],
            dx * x[0, 2] + dy * x[1, 2] + dz * x[2, 2])


@njit(**HELPER)
def env_lookup(et, u, v, out):
    """out[:3] = the world's radiance at map coordinates (u, v): bilinear, as Environment.eval."""
    if et.mode == 1:
        out[0], out[1], out[2] = et.color[0], et.color[1], et.color[2]
        return
    img = et.img
    x0, x1, y0, y1, fx, fy = bilinear_taps(img.shape[0], img.shape[1], u, v)
    for c in range(3):
        top = img[y0, x0, c] * (1.0 - fx) + img[y0, x1, c] * fx
        bot = img[y1, x0, c] * (1.0 - fx) + img[y1, x1, c] * fx
        out[c] = top * (1.0 - fy) + bot * fy


@njit(**HELPER)
def _env_map_pdf(func, u, v, lz):
    """Solid-angle density of `env_sample` at map coordinates (u, v), lz = sin(elevation)."""
    st = math.sqrt(max(0.0, 1.0 - lz * lz))
    if st <= 0.0:
        return 0.0
    h, w = func.shape[0], func.shape[1]
    col = min(max(int(u * w), 0), w - 1)
    row = min(max(int((1.0 - v) * h), 0), h - 1)
    return func[row, col] / (2.0 * PI * PI * max(st, 1e-12))


@njit(**HELPER)
def env_eval_pdf(et, dx, dy, dz, out):
    """out[:3] = the world's radiance in direction d (mode 1 or 2); returns the density
    `env_sample` draws d with: Environment.eval and .pdf, the map lookup done once."""
    if et.mode == 1:
        env_lookup(et, 0.0, 0.0, out)
        return 1.0 / (4.0 * PI)
    lx, ly, lz = _apply(et.to_map, dx, dy, dz)
    u, v = _dir_to_uv(lx, ly, lz)
    env_lookup(et, u, v, out)
    return _env_map_pdf(et.func, u, v, lz)


@njit(**HELPER)
def env_sample(et, u0, u1):
    """-> (dx, dy, dz, pdf, u, v): the direction, its density and (maps) its map coordinates."""
    if et.mode == 1:
        z = 1.0 - 2.0 * u0
        r = math.sqrt(max(0.0, 1.0 - z * z))
        phi = 2.0 * PI * u1
        return r * math.cos(phi), r * math.sin(phi), z, 1.0 / (4.0 * PI), 0.0, 0.0
    func = et.func
    h, w = func.shape[0], func.shape[1]
    row, fy = invert_cdf(et.marg, 0, h, u1)
    condrow = et.cond[row]
    col, fx = invert_cdf(condrow, 0, w, u0)
    u = (col + fx) / w
    v = 1.0 - (row + fy) / h
    phi = PI - 2.0 * PI * u
    elev = (v - 0.5) * PI
    c = math.cos(elev)
    lx, ly, lz = c * math.cos(phi), c * math.sin(phi), math.sin(elev)
    st = math.sqrt(max(0.0, 1.0 - lz * lz))
    pdf = func[row, col] / (2.0 * PI * PI * max(st, 1e-12)) if st > 0.0 else 0.0
    dx, dy, dz = _apply(et.from_map, lx, ly, lz)
    return dx, dy, dz, pdf, u, v
