"""Per-texel values into atlas images (a leaf: imports no baker module, so that the radiosity
transport can write lightmaps without the rasteriser)."""

from __future__ import annotations

import numpy as np


def scatter(pixel: np.ndarray, values, width: int, height: int, fill=0.0, dtype=None) -> np.ndarray:
    """(height, width, ...) image holding ``values`` (N, ...), or one value for all, at the
    flat pixel indices ``pixel`` (N,) and ``fill`` elsewhere; ``dtype`` defaults to that of
    ``values``."""
    values = np.asarray(values)
    out = np.full((height * width,) + values.shape[1:], fill, values.dtype if dtype is None else dtype)
    out[pixel] = values
    return out.reshape((height, width) + values.shape[1:])
