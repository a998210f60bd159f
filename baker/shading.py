"""Surface attributes at hit points: shading normals and (textured) albedo; numpy for whole
arrays, and compiled for one hit at a time (`SurfaceTable`, read by the path kernels).

Barycentrics follow Embree: a point is (1-b1-b2) p0 + b1 p1 + b2 p2 of its triangle.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .jit import HELPER, f64, i64
from .materials import ALPHA, material_table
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


# ----------------------------------------------------------------------------- compiled


class SurfaceTable(NamedTuple):
    """The surfaces as the kernels read them (float64 / int64, C-contiguous)."""

    geo_n: np.ndarray  # (T,3) unit geometric normals (Accel.geo_normals)
    corner_n: np.ndarray  # (T,3,3) corner shading normals
    corner_uv: np.ndarray  # (T,3,2) corner texture coordinates
    tri_mat: np.ndarray  # (T,) material of each triangle
    tri_emission: np.ndarray  # (T,3) emitted radiance of each triangle
    mat_base: np.ndarray  # (M,3) base colour
    mat_tex: np.ndarray  # (M,) base colour texture index, or -1
    tex_data: np.ndarray  # every texture, flattened, one after the other
    tex_off: np.ndarray  # (K,) where each texture starts in tex_data
    tex_h: np.ndarray  # (K,) heights
    tex_w: np.ndarray  # (K,) widths
    mat_par: np.ndarray  # (M, materials.NPAR) the Principled parameters (`materials.MaterialTable`)
    mat_alpha_tex: np.ndarray  # (M,) alpha texture index, or -1
    mat_lambert: np.ndarray  # (M,) bool: a plain opaque Lambertian (the kernels' fast path)
    has_alpha: bool  # some material lets light through by its alpha


def surface_table(scene: Scene, geo_normals: np.ndarray) -> SurfaceTable:
    """The `SurfaceTable` of ``scene``; geo_normals (T,3): its unit geometric normals."""
    texs = scene.textures
    mt = material_table(scene.materials)
    off = np.cumsum([0] + [t.size for t in texs])[:-1] if texs else np.zeros(0)
    data = np.concatenate([np.asarray(t, np.float64).ravel() for t in texs]) if texs else np.zeros(1)
    return SurfaceTable(
        geo_n=f64(geo_normals), corner_n=f64(scene.corner_normals), corner_uv=f64(scene.corner_uvs),
        tri_mat=i64(scene.tri_material), tri_emission=f64(scene.triangle_emission()),
        mat_base=f64([m.base_color for m in scene.materials], (-1, 3)),
        mat_tex=i64([m.base_color_texture for m in scene.materials]),
        tex_data=f64(data), tex_off=i64(off), tex_h=i64([t.shape[0] for t in texs]),
        tex_w=i64([t.shape[1] for t in texs]), mat_par=mt.par, mat_alpha_tex=mt.alpha_tex,
        mat_lambert=mt.lambert, has_alpha=bool(any(m.alpha < 1 or getattr(m, "alpha_texture", -1) >= 0
                                                   for m in scene.materials)))


@njit(**HELPER)
def bilinear_taps(h, w, u, v):
    """The four texels and weights of a bilinear lookup at (u, v), repeat-wrapped, as
    baker.shading.bilinear: (x0, x1, y0, y1, fx, fy)."""
    x = u * w - 0.5
    y = (1.0 - v) * h - 0.5
    x0f = math.floor(x)
    y0f = math.floor(y)
    x0 = int(x0f) % w
    y0 = int(y0f) % h
    return x0, (x0 + 1) % w, y0, (y0 + 1) % h, x - x0f, y - y0f


@njit(**HELPER)
def bilinear_flat(data, off, h, w, u, v, out):
    """Bilinear RGB lookup in an (h, w, 3) image stored flat at data[off:]."""
    x0, x1, y0, y1, fx, fy = bilinear_taps(h, w, u, v)
    for c in range(3):
        a = data[off + (y0 * w + x0) * 3 + c]
        b = data[off + (y0 * w + x1) * 3 + c]
        cc = data[off + (y1 * w + x0) * 3 + c]
        d = data[off + (y1 * w + x1) * 3 + c]
        out[c] = (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (cc * (1.0 - fx) + d * fx) * fy


@njit(**HELPER)
def hit_normals(st, h, b1, b2, wx, wy, wz):
    """(gx, gy, gz, sx, sy, sz) at the point (b1, b2) of triangle h hit by a ray along w: the
    geometric normal turned against w, and the interpolated shading normal (as
    `shading_normal`) turned to its side."""
    b0 = 1.0 - b1 - b2
    gx, gy, gz = st.geo_n[h, 0], st.geo_n[h, 1], st.geo_n[h, 2]
    if gx * wx + gy * wy + gz * wz > 0.0:
        gx, gy, gz = -gx, -gy, -gz
    cn = st.corner_n
    sx = b0 * cn[h, 0, 0] + b1 * cn[h, 1, 0] + b2 * cn[h, 2, 0]
    sy = b0 * cn[h, 0, 1] + b1 * cn[h, 1, 1] + b2 * cn[h, 2, 1]
    sz = b0 * cn[h, 0, 2] + b1 * cn[h, 1, 2] + b2 * cn[h, 2, 2]
    ln = math.sqrt(sx * sx + sy * sy + sz * sz)
    if ln > 0.0:
        sx, sy, sz = sx / ln, sy / ln, sz / ln
    if sx * gx + sy * gy + sz * gz < 0.0:
        sx, sy, sz = -sx, -sy, -sz
    return gx, gy, gz, sx, sy, sz


@njit(**HELPER)
def albedo_at(st, h, b1, b2, alb, tmp):
    """alb[:3] = the albedo at the point (b1, b2) of triangle h (as `Albedo`); tmp: (3,) work."""
    b0 = 1.0 - b1 - b2
    mat = st.tri_mat[h]
    alb[0], alb[1], alb[2] = st.mat_base[mat, 0], st.mat_base[mat, 1], st.mat_base[mat, 2]
    tx = st.mat_tex[mat]
    if tx >= 0:
        uv = st.corner_uv
        uu = b0 * uv[h, 0, 0] + b1 * uv[h, 1, 0] + b2 * uv[h, 2, 0]
        vv = b0 * uv[h, 0, 1] + b1 * uv[h, 1, 1] + b2 * uv[h, 2, 1]
        bilinear_flat(st.tex_data, st.tex_off[tx], st.tex_h[tx], st.tex_w[tx], uu, vv, tmp)
        for c in range(3):
            alb[c] *= tmp[c]


@njit(**HELPER)
def alpha_at(st, h, b1, b2, tmp):
    """The coverage (alpha, 0..1) of triangle h's material at the point (b1, b2); tmp: (3,) work."""
    mat = st.tri_mat[h]
    a = st.mat_par[mat, ALPHA]
    tx = st.mat_alpha_tex[mat]
    if tx >= 0:
        b0 = 1.0 - b1 - b2
        uv = st.corner_uv
        uu = b0 * uv[h, 0, 0] + b1 * uv[h, 1, 0] + b2 * uv[h, 2, 0]
        vv = b0 * uv[h, 0, 1] + b1 * uv[h, 1, 1] + b2 * uv[h, 2, 1]
        bilinear_flat(st.tex_data, st.tex_off[tx], st.tex_h[tx], st.tex_w[tx], uu, vv, tmp)
        a *= tmp[0]
    return min(max(a, 0.0), 1.0)
