"""L1 spherical harmonics of the incident radiance: the basis directional lightmaps use, and
how they are shaded (docs/directional.md).

The convention (the manifest's ``directional``): real, orthonormal SH (the integral of
Y_lm^2 over the sphere is 1), in ACN order, on Blender's world axes (right-handed, Z up):

    Y_00 = 1 / (2 sqrt(pi))                       coefficient 0
    Y_1-1 = c1 y,  Y_10 = c1 z,  Y_11 = c1 x       coefficients 1, 2, 3;  c1 = sqrt(3 / (4 pi))

and a texel's coefficient is L_lm = integral of L(w) Y_lm(w) dw over the directions light
arrives from (the hemisphere above the surface; nothing from below it), L the incident
radiance (W m^-2 sr^-1), so L_lm is in W m^-2. Irradiance for a normal n from them is the
Ramamoorthi-Hanrahan convolution E(n) = pi L_00 Y_00 + (2 pi / 3) sum_m L_1m Y_1m(n); the
lightmap's quantity is E / pi (`irradiance_l1` returns it).

Numpy only (`estimator_weights` is the numpy oracle's; the kernels' are
`baker.integrators.fast_path.sh_weights`).
"""

from __future__ import annotations

import math

import numpy as np

from .color import LUMA

Y00 = 0.5 / math.sqrt(math.pi)  # 0.2820948
C1 = math.sqrt(3.0 / (4.0 * math.pi))  # 0.4886025
A0, A1 = math.pi, 2.0 * math.pi / 3.0  # the clamped cosine's SH convolution (Ramamoorthi-Hanrahan)
ORDER = ("L00", "L1-1 (y)", "L10 (z)", "L11 (x)")

CONVENTION = {
    "quantity": "L1 spherical harmonics of the incident radiance: L_lm = integral over the "
                "hemisphere above the surface of L(w) Y_lm(w) dw (W/m^2, linear Rec.709)",
    "basis": "real orthonormal SH (integral of Y_lm^2 over the sphere = 1): Y00 = 0.282095, "
             "Y1-1 = 0.488603 y, Y10 = 0.488603 z, Y11 = 0.488603 x",
    "order": "ACN: sh[0] = L00, sh[1] = L1-1 (y), sh[2] = L10 (z), sh[3] = L11 (x)",
    "axes": "Blender world axes, right-handed, Z up; in glTF and other Y-up right-handed axes a "
            "Blender vector (x, y, z) is (x, z, -y), so there L1 = (L11, L10, -L1-1)",
    "shading": "lightmap value E(n)/pi = 0.282095 L00 + 0.325735 (L1-1 n.y + L10 n.z + L11 n.x) "
               "(Ramamoorthi-Hanrahan: A0 = pi, A1 = 2 pi / 3, divided by pi)",
    "direction": "unit dominant direction d (luminance of L1, towards the light), world axes; "
                 "0 where there is none",
    "ambient_directional": "E(n)/pi ~ ambient + directional * dot(n, d): ambient = 0.282095 L00, "
                           "directional = 0.325735 (L1 . d) per channel",
    "denoised": False,
}
DENOISED = ("L00 as the lightmap (OpenImageDenoise's RTLightmap filter, blended with the raw bake by "
            "its variance); band 1 as L1m / (sqrt(3) L00), in [-1, 1], through the filter's directional "
            "mode, times sqrt(3) L00")  # the manifest's directional.denoised in a denoised bake


def basis(dirs: np.ndarray) -> np.ndarray:
    """(..., 3) unit directions -> (..., 4) float64 Y_lm in ACN order (Y00, Y1-1, Y10, Y11)."""
    d = np.asarray(dirs, np.float64)
    return np.stack([np.full(d.shape[:-1], Y00), C1 * d[..., 1], C1 * d[..., 2], C1 * d[..., 0]], axis=-1)


def estimator_weights(dirs: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(M,4) pi Y_lm(w) / (n . w) for directions ``dirs`` (M,3) from points with unit normals
    ``normal`` (M,3); 0 where n . w <= 0. A term f of a texel's E/pi estimate found through w
    (f = (cos/pi) L W / p) times this is the term's estimate of L_lm."""
    cos = np.einsum("ij,ij->i", np.asarray(dirs, np.float64), np.asarray(normal, np.float64))
    pos = cos > 0
    return np.where(pos[:, None], math.pi * basis(dirs) / np.where(pos, cos, 1.0)[:, None], 0.0)


def l1_vector(sh: np.ndarray) -> np.ndarray:
    """(..., 4, C) coefficients -> (..., 3, C) the band-1 coefficients as a vector on the
    world axes (x, y, z) = (L11, L1-1, L10)."""
    sh = np.asarray(sh)
    return np.stack([sh[..., 3, :], sh[..., 1, :], sh[..., 2, :]], axis=-2)


def irradiance_l1(sh: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """E(n)/pi from L1 coefficients: sh (..., 4, C), normal (..., 3) unit -> (..., C). The
    lightmap's quantity (`albedo x value` = outgoing radiance) for a surface facing ``normal``."""
    y = basis(normal)
    return ((A0 / math.pi) * sh[..., 0, :] * y[..., 0, None]
            + (A1 / math.pi) * np.einsum("...mc,...m->...c", sh[..., 1:, :], y[..., 1:]))


def dominant(sh: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dominant direction + ambient from L1 coefficients (..., 4, 3) RGB:

    direction (..., 3) float32: the unit direction of the luminance's band-1 vector (towards
    the light; 0 where it vanishes); ambient (..., 3) = Y00 L00 and directional (..., 3) =
    (2/3) C1 (L1 . d) per channel, so that E(n)/pi ~ ambient + directional * dot(n, d) -- the
    L1 irradiance exactly where the three channels' band-1 vectors are parallel."""
    v = l1_vector(sh)  # (..., 3 axes, 3 channels)
    lum = v @ LUMA
    norm = np.linalg.norm(lum, axis=-1, keepdims=True)
    d = np.where(norm > 0, lum / np.where(norm > 0, norm, 1.0), 0.0)
    ambient = Y00 * sh[..., 0, :]
    directional = (A1 / math.pi) * C1 * np.einsum("...ac,...a->...c", v, d)
    return d.astype(np.float32), ambient.astype(np.float32), directional.astype(np.float32)
