"""Post-processing of lightmap images: pure array -> array functions."""

from __future__ import annotations

import numpy as np


def dilate(image: np.ndarray, filled: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Grow filled texels into empty neighbours (mean of the filled 8-neighbours), so bilinear
    and mip-mapped lookups near chart borders do not fetch black gutter texels.

    image: (H,W,3) float32; filled: (H,W) bool. Returns (image, filled) after ``iterations``
    rings; texels that were filled are never changed.
    """
    img = np.asarray(image, np.float64).copy()
    mask = np.asarray(filled, bool).copy()
    h, w = mask.shape
    for _ in range(iterations):
        if mask.all():
            break
        acc = np.zeros((h + 2, w + 2, 3))
        cnt = np.zeros((h + 2, w + 2))
        src = np.where(mask[..., None], img, 0.0)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                acc[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx] += src
                cnt[1 + dy:h + 1 + dy, 1 + dx:w + 1 + dx] += mask
        acc, cnt = acc[1:-1, 1:-1], cnt[1:-1, 1:-1]
        grow = ~mask & (cnt > 0)
        img[grow] = acc[grow] / cnt[grow, None]
        mask |= grow
    return img.astype(np.float32), mask
