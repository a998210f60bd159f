"""Post-processing of lightmap images: pure array -> array functions."""

from __future__ import annotations

import numpy as np
from numba import njit


def dilate(image: np.ndarray, filled: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Grow filled texels into empty neighbours (mean of the filled 8-neighbours), so bilinear
    and mip-mapped lookups near chart borders do not fetch black gutter texels.

    image: (H,W,C) or (H,W) float; filled: (H,W) bool. Returns (image float32, filled) after
    ``iterations`` rings; texels that were filled are never changed. Compiled (`_grow`): each
    ring reads only the texels filled before it.
    """
    img = np.array(image, np.float64)
    flat = img.reshape(img.shape[0], img.shape[1], -1)
    mask = np.array(filled, bool)
    _grow(flat, mask, int(iterations))
    return img.astype(np.float32), mask


@njit(nogil=True, cache=True)
def _grow(img, mask, iterations):
    h, w, c = img.shape
    acc = np.empty(c)
    for _ in range(iterations):
        grow = np.zeros((h, w), np.bool_)
        for y in range(h):
            for x in range(w):
                if mask[y, x]:
                    continue
                n = 0
                acc[:] = 0.0
                for dy in (-1, 0, 1):  # the order numpy's version summed in
                    for dx in (-1, 0, 1):
                        yy, xx = y - dy, x - dx
                        if (dy == 0 and dx == 0) or not (0 <= yy < h and 0 <= xx < w):
                            continue
                        if mask[yy, xx]:
                            n += 1
                            for k in range(c):
                                acc[k] += img[yy, xx, k]
                if n:
                    grow[y, x] = True
                    for k in range(c):
                        img[y, x, k] = acc[k] / n
        if not grow.any():
            break
        mask |= grow
