"""Lightmap encodings for engines: half-float EXR, 8-bit RGBM and 8-bit LogLuv, each with its
decoder and the round-trip error it guarantees (tests/test_encode.py checks every bound).

- **half** (`to_half`, EXR ``--exr-half``): IEEE 754 binary16, what BC6H compresses from.
  Relative error at most 2^-11 (4.9e-4) for |x| in [6.1e-5, 65504]; below, absolute error
  at most 2^-25 (3.0e-8); above 65504 values are clamped to it (not infinity).
- **RGBM** (`rgbm_encode` / `rgbm_decode`), linear, range ``RGBM_RANGE`` = 8: RGBA8 with
  ``rgb = round(255 * v / (8 a))``, ``a = ceil(255 * max(v) / 8) / 255``; decode
  ``rgb * a * 8``. Per channel |error| <= 8 a / 510 <= (max(v) + 8/255) / 510: about 0.2 %
  of the texel's brightest channel, plus 6e-5 absolute. Values above 8 are clamped to 8. Store it
  as linear (non-sRGB) RGBA8; bilinear filtering of RGBM is only approximate (as in every
  engine that uses it).
- **LogLuv** (`logluv_encode` / `logluv_decode`): the 32-bit LogLuv of the HDR shaders
  (Ward's LogLuv with Marc Peter's matrix): RGBA8 = (u', v', log-luminance high byte, low
  byte); luminance 2^-63.5 to 2^64 with 16-bit log steps (relative luminance error <=
  2^(1/512) - 1 = 0.14 % from the log step alone); chroma 8 bits each, which dominates:
  measured over 200 000 random colours with luminance 1e-4 to 1e4 and channels 5 % to 100 %
  of the largest (tests/test_encode.py, the bounds it asserts): luminance within 1 %, each
  channel within 8 % of the luminance (99 % of them within 3.3 %). The shader's clamp of
  X', Y, Z' at 1e-6 makes it useless below a luminance of about 1e-5.

`ENCODERS` are the 8-bit encodings ``--encodings`` can ask for (written as RGBA PNGs);
`DECODERS` their inverses (uint8 (H,W,4) -> float32 (H,W,3)).
"""

from __future__ import annotations

import numpy as np

from .io import EXR_COMPRESSION, HALF_MAX, exr_compression, to_half  # noqa: F401  (the EXR options live with the writer)

RGBM_RANGE = 8.0


def rgbm_encode(image: np.ndarray, rng: float = RGBM_RANGE) -> np.ndarray:
    """(H,W,3) linear RGB >= 0 -> (H,W,4) uint8 RGBM (values above ``rng`` clamp to it)."""
    v = np.clip(np.asarray(image, np.float64), 0.0, rng) / rng
    m = v.max(axis=-1, keepdims=True)
    a = np.maximum(np.ceil(m * 255.0), 1.0) / 255.0
    rgb = np.clip(np.round(v / a * 255.0), 0, 255)
    return np.concatenate([rgb, np.round(a * 255.0)], axis=-1).astype(np.uint8)


def rgbm_decode(rgbm: np.ndarray, rng: float = RGBM_RANGE) -> np.ndarray:
    """(H,W,4) uint8 RGBM -> (H,W,3) float32 linear RGB: ``rgb * a * range``."""
    x = np.asarray(rgbm, np.float64) / 255.0
    return (x[..., :3] * x[..., 3:] * rng).astype(np.float32)


def rgbm_error_bound(image: np.ndarray, rng: float = RGBM_RANGE) -> np.ndarray:
    """(H,W,1) the bound on |decode(encode(v)) - v| per channel: range x a / 510."""
    v = np.clip(np.asarray(image, np.float64), 0.0, rng)
    a = np.maximum(np.ceil(v.max(axis=-1, keepdims=True) / rng * 255.0), 1.0) / 255.0
    return rng * a / 510.0


# Marc Peter's LogLuv matrices (row vector x M), as the HDR shaders use them
_LOGLUV_M = np.array([[0.2209, 0.3390, 0.4184], [0.1138, 0.6780, 0.7319], [0.0102, 0.1130, 0.2969]])
_LOGLUV_INV = np.array([[6.0014, -2.7008, -1.7996], [-1.3320, 3.1029, -5.7721], [0.3008, -1.0882, 5.6268]])


def logluv_encode(image: np.ndarray) -> np.ndarray:
    """(H,W,3) linear RGB -> (H,W,4) uint8 LogLuv (u', v', Le high byte, Le low byte)."""
    xyz = np.maximum(np.asarray(image, np.float64) @ _LOGLUV_M, 1e-6)
    uv = xyz[..., :2] / xyz[..., 2:]
    le = np.clip(2.0 * np.log2(xyz[..., 1]) + 127.0, 0.0, 255.0 + 255.0 / 256.0)
    q = np.round(le * 256.0)  # 16 bits of Le in 1/256 steps
    hi, lo = np.floor(q / 256.0), np.mod(q, 256.0)
    out = np.concatenate([np.round(np.clip(uv, 0, 1) * 255.0), hi[..., None], lo[..., None]], axis=-1)
    return np.clip(out, 0, 255).astype(np.uint8)


def logluv_decode(logluv: np.ndarray) -> np.ndarray:
    """(H,W,4) uint8 LogLuv -> (H,W,3) float32 linear RGB (the shader's decoder: Le = 255 z +
    w in normalised bytes, i.e. hi + lo / 256)."""
    x = np.asarray(logluv, np.float64)
    le = x[..., 2] + x[..., 3] / 256.0
    y = np.exp2((le - 127.0) / 2.0)
    v = np.maximum(x[..., 1] / 255.0, 1e-6)
    z = y / v
    xyz = np.stack([x[..., 0] / 255.0 * z, y, z], axis=-1)
    return np.maximum(xyz @ _LOGLUV_INV, 0.0).astype(np.float32)


ENCODERS = {"rgbm": rgbm_encode, "logluv": logluv_encode}
DECODERS = {"rgbm": rgbm_decode, "logluv": logluv_decode}
