"""Images of a validation: CIEDE2000 and FLIP maps of display-encoded renders, colour maps
and display helpers for the report's PNGs."""

from __future__ import annotations

import numpy as np


def _lab(srgb_display: np.ndarray) -> np.ndarray:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour

        xyz = colour.RGB_to_XYZ(np.asarray(srgb_display, np.float64), "sRGB", apply_cctf_decoding=True)
        return colour.XYZ_to_Lab(xyz)


def delta_e_map(ref_display: np.ndarray, test_display: np.ndarray) -> np.ndarray:
    """(H, W) CIEDE2000 between two sRGB display-encoded images in [0, 1]."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour

        return np.asarray(colour.delta_E(_lab(ref_display), _lab(test_display), method="CIE 2000"))


def camera_metrics(ref: np.ndarray, test: np.ndarray, vs: dict) -> dict:
    """Camera-view numbers of a lightmapped render against a reference render, both (H, W, 3)
    float32 scene-linear, through view settings ``vs`` (`blender.render.view_settings`): bias
    (mean luminance ratio - 1), mean / p95 CIEDE2000 of the display images, and the
    low-frequency error: the RMS of (test - ref) after a Gaussian blur of sigma = 1/40 of the
    image width, relative to the mean luminance (what reads as blotches)."""
    from scipy.ndimage import gaussian_filter

    from ..tonemap import display
    from ..color import LUMA

    lr, lt = ref.astype(np.float64) @ LUMA, test.astype(np.float64) @ LUMA
    de = delta_e_map(display(ref, vs), display(test, vs))
    low = gaussian_filter(lt - lr, ref.shape[1] / 40)
    return {"bias": float(lt.mean() / lr.mean() - 1), "delta_e": float(de.mean()),
            "delta_e_p95": float(np.percentile(de, 95)),
            "low_freq": float(np.sqrt((low ** 2).mean()) / lr.mean())}


def flip_map(ref_display: np.ndarray, test_display: np.ndarray) -> np.ndarray:
    """(H, W) FLIP error (LDR, sRGB display-encoded inputs in [0, 1])."""
    import flip_evaluator

    m, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(ref_display, np.float32),
                                      np.ascontiguousarray(test_display, np.float32), "LDR",
                                      applyMagma=False)
    return np.asarray(m, np.float64).reshape(m.shape[0], m.shape[1])



_MAGMA = np.array([[0, 0, 4], [28, 16, 68], [79, 18, 123], [129, 37, 129], [181, 54, 122],
                   [229, 80, 100], [251, 135, 97], [254, 194, 135], [252, 253, 191]], np.float64)
_DIVERGING = np.array([[59, 76, 192], [141, 176, 254], [221, 221, 221], [244, 154, 123],
                       [180, 4, 38]], np.float64)


def colormap(t: np.ndarray, table: np.ndarray = _MAGMA) -> np.ndarray:
    """t in [0, 1] (NaN: dark grey) -> (..., 3) uint8."""
    t = np.asarray(t, np.float64)
    nan = ~np.isfinite(t)
    x = np.clip(np.nan_to_num(t), 0, 1) * (len(table) - 1)
    i = np.minimum(x.astype(int), len(table) - 2)
    f = (x - i)[..., None]
    rgb = table[i] * (1 - f) + table[i + 1] * f
    rgb[nan] = (40, 40, 40)
    return (rgb + 0.5).astype(np.uint8)


def _png_display(img: np.ndarray) -> np.ndarray:
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)

