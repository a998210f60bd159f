"""Checks of a lat-long world map that need no scene: its shape, finiteness and negative
pixels (`check_map`, which `baker.scene.validate` applies), and the rule deciding when negative
pixels are negligible encoding noise (`negligible_negatives`). Imports only numpy and
`baker.errors`, so the Scene layer can use it while `baker.envmap` builds on the Scene."""

from __future__ import annotations

import numpy as np

from .errors import InputError


NEGLIGIBLE_NEGATIVE = 1e-4
"""Largest `negative_fraction` a world map may have for its negative pixels to be set to 0
without being asked. Such pixels come from lossy or half-float encoding (7 of the 8 HDRIs
Blender 4.5 ships have some; the worst, night.exr, is at 1.2e-6, so the limit has ~80x
margin), and setting them to 0 adds at most this fraction of the map's power to the light
the scene gets from it, far below a bake's noise. Above it the negatives are content, not
encoding noise, and clamping them changes the lighting: that repair is left to
``--clamp-world``."""


def negative_fraction(img: np.ndarray) -> float:
    """How negative a world map is: per channel, the sum of the negative pixels' magnitude over
    the sum of the positive pixels, each pixel weighted by its solid angle in the lat-long map
    (what the light integral weighs); the largest over the channels. img: (H, W, 3) finite
    floats. 0.0 with no negative pixel; inf when a channel has negatives but no positive power.
    """
    img = np.asarray(img)
    if not (img < 0).any():
        return 0.0
    h, w = img.shape[:2]
    edges = np.cos(np.arange(h + 1) * (np.pi / h))  # row r spans theta in [r, r + 1] pi / h
    solid = (edges[:-1] - edges[1:]) * (2.0 * np.pi / w)  # (H,) steradians per pixel of each row
    neg = solid @ np.minimum(img, 0).sum(axis=1, dtype=np.float64)  # (3,) float64, <= 0
    pos = solid @ np.maximum(img, 0).sum(axis=1, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(neg < 0, -neg / pos, 0.0)
    return float(frac.max())


def negligible_negatives(img: np.ndarray) -> bool:
    """Whether a finite (H, W, 3) world map's negative pixels, if any, are few and faint enough
    to set to 0 by default (`NEGLIGIBLE_NEGATIVE`). The one rule that both `check_map` and
    `clamp_negative_world` apply."""
    return negative_fraction(img) <= NEGLIGIBLE_NEGATIVE


def _negatives(img: np.ndarray) -> str:
    """'N negative pixel(s) (lowest X, F of its power)' for a map with negative pixels."""
    n = int((img < 0).any(axis=2).sum())
    return (f"{n} negative pixel(s) (lowest {float(img.min()):.3g}, "
            f"{negative_fraction(img):.2g} of its power)")


def check_map(img: np.ndarray, what: str = "environment map") -> np.ndarray:
    """The (H, W, 3) world map as the bake uses it: negligible negative pixels
    (`negligible_negatives`) set to 0, dtype kept. InputError E-BAD-ENVMAP (not H x W x RGB),
    E-NAN-ENVMAP (NaN or infinite pixels), E-NEGATIVE-ENVMAP (materially negative)."""
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise InputError(f"{what} has shape {img.shape}, expected (H, W, 3)", subject="world",
                         fix="use an RGB lat-long image", code="E-BAD-ENVMAP")
    if not np.isfinite(img).all():
        n = int((~np.isfinite(img)).any(axis=2).sum())
        raise InputError(f"{what} has {n} NaN or infinite pixel(s)", subject="world",
                         fix="fix or replace the image", code="E-NAN-ENVMAP")
    if not (img < 0).any():
        return img
    if not negligible_negatives(img):
        raise InputError(f"{what} has {_negatives(img)}, more than the {NEGLIGIBLE_NEGATIVE:g} "
                         "repaired by default", subject="world", code="E-NEGATIVE-ENVMAP",
                         fix="set them to 0 with --clamp-world (clamp_world=True; a reported "
                             "repair that adds light where they were) or fix the image")
    return np.maximum(img, 0).astype(img.dtype)
