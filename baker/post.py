"""Post-processing of lightmap images: pure array -> array functions.

`dilate` fills the gutters two ways, bit for bit alike (tests/test_denoise.py checks them
against each other and a brute force): `dilate_numpy`, vectorised (each ring gathers the filled
neighbours of its frontier texels only), and `dilate_compiled`, a numba loop. The compiled loop
is faster once numba is loaded (Cornell box atlas 320 x 284: ~2 ms against ~4-5 ms; a 4096 x
4096 atlas: ~0.6-0.9 s against ~2-2.5 s, on 2 loaded cores), but numba's import and the loop's
cache load cost ~0.6-1 s, which is most of what dilation costs a process that has no other use
for numba (``baker relight``). So `dilate` takes the compiled loop where numba is loaded
already (a bake: the tracer's kernels), the numpy one elsewhere; this module imports numpy only.
"""

from __future__ import annotations

import sys

import numpy as np

# (dy, dx): the neighbour (y - dy, x - dx), in the order every version of `dilate` sums in
# (floating-point sums depend on it: this order keeps the two versions bit-identical)
_ORDER = tuple((dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0))


def texel_image(pixel: np.ndarray, values, width: int, height: int, rings: int = 0) -> np.ndarray:
    """(height, width, 3) float32 atlas image: texel ``values`` (N,3) at the flat pixel indices
    ``pixel`` (N,), 0 elsewhere, or, with ``rings``, the gutters dilated that far from them."""
    from .texels import scatter

    img = scatter(pixel, values, width, height, dtype=np.float32)
    if rings:
        img, _ = dilate(img, scatter(pixel, np.ones(len(pixel), bool), width, height, False), rings)
    return img


def footprint(pixel: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width) bool: every texel a bilinear lookup inside the charts can read -- the
    texels the charts' triangles touch (``pixel``, flat indices: every texel of a
    raster.Texels, valid or not) and their 8 neighbours."""
    from .texels import scatter

    return _grow(scatter(pixel, np.ones(len(pixel), bool), width, height, False))


def fill_footprint(image: np.ndarray, filled: np.ndarray, need: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The dilation guarantee: ``image`` (H,W,C) with every texel of ``need`` (H,W) bool that
    ``filled`` (H,W) bool lacks filled by further rings of `dilate` (as many as it takes);
    texels outside ``need`` and filled ones are unchanged. Returns (image float32, filled).
    An atlas with no filled texel at all is returned as it is."""
    filled = np.asarray(filled, bool)
    missing = need & ~filled
    if not missing.any() or not filled.any():
        return np.asarray(image, np.float32), filled
    grown, grown_mask = dilate(image, filled, int(max(image.shape[:2])))
    out = np.array(image, np.float32)
    out[missing] = grown[missing]
    return out, filled | (missing & grown_mask)


def guarantee(images: list[np.ndarray], texel_sets, rings: int) -> list[np.ndarray]:
    """The bake's dilation guarantee: each atlas image (H,W,3) with every texel of its charts'
    bilinear `footprint` filled (`guarantee_image`), for raster.Texels ``texel_sets``."""
    return [guarantee_image(img, tx.pixel, tx.pixel[tx.valid], rings) for img, tx in zip(images, texel_sets)]


def guarantee_image(image: np.ndarray, pixel: np.ndarray, valid_pixel: np.ndarray, rings: int) -> np.ndarray:
    """`fill_footprint` of one atlas image (H,W,C): ``pixel`` (N,) the flat pixels of all its
    texels (valid or not: the footprint), ``valid_pixel`` those of the baked ones, which the
    bake's ``rings`` rings of `dilate` grew into the texels it filled."""
    from .texels import scatter

    h, w = image.shape[:2]
    filled = scatter(valid_pixel, np.ones(len(valid_pixel), bool), w, h, False)
    for _ in range(int(rings)):
        filled = _grow(filled)
    return fill_footprint(image, filled, footprint(pixel, w, h))[0]


def _grow(mask: np.ndarray) -> np.ndarray:
    """(H,W) bool grown by one ring of 8-neighbours (numpy: relight loads no scipy)."""
    pad = np.pad(mask, 1)
    rows = pad[:-2] | pad[1:-1] | pad[2:]
    return rows[:, :-2] | rows[:, 1:-1] | rows[:, 2:]


def dilate(image: np.ndarray, filled: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Grow filled texels into empty neighbours (mean of the filled 8-neighbours), so bilinear
    and mip-mapped lookups near chart borders do not fetch black gutter texels.

    image: (H,W,C) or (H,W) float; filled: (H,W) bool. Returns (image float32, filled) after
    ``iterations`` rings; texels that were filled are never changed. Each ring reads only the
    texels filled before it: float64 sums of the filled neighbours in `_ORDER`, divided by
    their count. (`dilate_compiled` where numba is loaded already, else `dilate_numpy`: the
    same bits.)
    """
    if "numba" in sys.modules:
        return dilate_compiled(image, filled, iterations)
    return dilate_numpy(image, filled, iterations)


def dilate_numpy(image: np.ndarray, filled: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """`dilate`, vectorised with numpy (no numba)."""
    src = np.asarray(image)
    h, w = src.shape[:2]
    c = src.shape[2] if src.ndim == 3 else 1
    W = w + 2  # padded: a one-texel border of empty texels, so no neighbour is out of range
    pad = np.zeros((h + 2, W, c))
    pad[1:-1, 1:-1] = src.reshape(h, w, c)
    flat = pad.reshape(-1, c)
    pm = np.zeros((h + 2, W), bool)
    pm[1:-1, 1:-1] = filled
    pmf = pm.reshape(-1)
    offsets = [-dy * W - dx for dy, dx in _ORDER]
    for _ in range(int(iterations)):
        rows = pm[:-2] | pm[1:-1] | pm[2:]  # 3 x 3 dilation of the mask, separably
        front = rows[:, :-2] | rows[:, 1:-1] | rows[:, 2:]
        front &= ~pm[1:-1, 1:-1]
        p = np.flatnonzero(front)  # the frontier: empty, with a filled neighbour
        if not p.size:
            break
        p += 2 * (p // w) + W + 1  # -> padded index
        acc = np.zeros((p.size, c))
        n = np.zeros(p.size, np.int64)
        for o in offsets:
            q = p + o
            ok = pmf[q]
            acc += np.where(ok[:, None], flat[q], 0.0)  # + 0.0 leaves a sum as it is
            n += ok
        flat[p] = acc / n[:, None]  # every frontier texel has n >= 1
        pmf[p] = True
    out = pad[1:-1, 1:-1].astype(np.float32)
    return (out if src.ndim == 3 else out[..., 0]), pm[1:-1, 1:-1].copy()


def dilate_compiled(image: np.ndarray, filled: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """`dilate` as a numba loop (the reference; loads numba on first use)."""
    img = np.array(image, np.float64)
    flat = img.reshape(img.shape[0], img.shape[1], -1)
    mask = np.array(filled, bool)
    _compiled_grow()(flat, mask, int(iterations))
    return img.astype(np.float32), mask


_GROW = []


def _compiled_grow():
    if not _GROW:
        from numba import njit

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

        _GROW.append(_grow)
    return _GROW[0]
