"""Denoising of a baked atlas: OpenImageDenoise's lightmap filter, kept honest by the raw bake.

A raw Monte Carlo lightmap is noisy: about 24 % relative RMSE on the Cornell box at the default
128 paths (fireflies from paths that find the slit round the light). OIDN's ``RTLightmap``
filter (a network trained on HDR lightmaps) takes that to about 2.5 % against a converged
Cycles bake, but on its own it errs in two ways, and the raw bake (unbiased, with a variance
per texel) corrects both:

1. It smooths real detail (contact shadows, the edge of a sun patch: on a floor of props its
   output is further from converged Cycles than the raw bake) and shifts clean texels (up to
   2 %, partly between colour channels, on a nearly noise-free bake under a point light).
   Each texel becomes the blend of raw and filtered with the least expected squared error,
   the filter's error estimated from how far it moved the texel's neighbourhood beyond its
   noise (`blend_by_error`), and where raw and filtered still differ by more
   than 2-4 raw standard deviations the raw texel is kept (`keep_significant`).
2. It treats the rare bright samples as noise and drops their energy: 0.5-2 % too dark per
   object. The atlas, then each chart (8-connected run of baked texels) in it, is rescaled,
   per channel, to the raw bake's texel sum -- shrunk towards no change by how far that
   difference stands above the raw sum's own noise (James-Stein: ``w = max(0, 1 - var /
   d^2)``), so charts whose sums are mostly noise keep the atlas-level correction
   (`restore_energy`). On the Cornell box at 128 paths the small box's bias is -0.2 % with
   this correction and -0.9 % without it; the atlas's, -0.1 % and -0.2 %.

The path tracer's bakes are filtered in two parts (`denoise_split`): the direct light (what
each path found at its first vertex), which holds the sharp detail and is clean, and the
indirect light, smooth and noisy; each with its own variance, the direct one corrected for
the stratification of its samples (measured on each bake). The direct light's sharp detail is
what one filter on the whole light blurs: against converged Cycles at 128 paths, RMSE with one
filter / with the split (and the blend's margin) is 2.7 / 2.0 % on the props floor, 4.1 / 3.5 %
in the room lit through a door, 1.17 / 1.05 % in the HDRI courtyard, 2.55 / 2.0 % on the
Cornell box.

The filter sees the dilated image (gutters hold their own chart's values, so it does not
pull black in at chart borders); afterwards the gutters are dilated again from the
denoised texels. The filter is scale-equivariant (HDR, auto-exposed), which relighting needs:
twice the light gives twice the denoised lightmap.
"""

from __future__ import annotations

import sys

import numpy as np

from .errors import BakeError


OIDN_MEMORY_MB = 1024
"""OpenImageDenoise's scratch memory cap: above it the filter splits the atlas into overlapping
tiles, so its memory stays about this (its own use is ~540 bytes per pixel: 1.5 GB on a
1695^2 atlas, 905 MB under the cap at the same speed). Atlases up to ~1400^2 are not tiled."""

_FILTER: dict = {}  # the one OIDN device and RTLightmap filter, made on first use


def _oidn(image: np.ndarray, directional: bool = False) -> np.ndarray:
    """(H,W,3) float32: OpenImageDenoise's RTLightmap filter (high quality) on ``image``: HDR
    values, or with ``directional`` normalised directional coefficients in [-1, 1]."""
    try:
        import pyoidn
        from pyoidn.device import Device
        from pyoidn.filter import Filter
    except ImportError as e:  # pragma: no cover - a dependency of the package
        raise BakeError("OpenImageDenoise (pyoidn) is not installed", subject="denoise",
                        fix="pip install pyoidn, or bake with --no-denoise",
                        code="E-DENOISE") from e
    color = np.ascontiguousarray(image, np.float32)
    out = np.empty_like(color)
    try:
        if not _FILTER:
            dev = Device()
            dev.commit()
            _check(dev)
            _FILTER.update(device=dev, filter=Filter(dev, pyoidn.OIDN_FILTER_TYPE_RT_LIGHTMAP))
            import atexit

            atexit.register(_release)
        dev, flt = _FILTER["device"], _FILTER["filter"]
        flt.set_image("color", color, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_image("output", out, pyoidn.OIDN_FORMAT_FLOAT3)
        flt.set_quality(pyoidn.OIDN_QUALITY_HIGH)
        flt.set_int("maxMemoryMB", OIDN_MEMORY_MB)
        flt.set_bool("directional", bool(directional))
        flt.commit()
        _check(dev)
        flt.execute()
        _check(dev)
    except (RuntimeError, ValueError) as e:
        raise BakeError(f"OpenImageDenoise failed: {e}", subject="denoise",
                        fix="bake with --no-denoise", code="E-DENOISE") from e
    return out


def _release() -> None:
    """The filter, then its device (at exit)."""
    flt, dev = _FILTER.pop("filter", None), _FILTER.pop("device", None)
    if flt is not None:
        flt.release()
    if dev is not None:
        dev.release()


def _check(device) -> None:
    """Raise RuntimeError with OpenImageDenoise's message if its last call failed."""
    message = device.get_error()
    if message:
        raise RuntimeError(message)


def describe() -> dict:
    """What the manifest records about the denoiser."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("pyoidn")
    except PackageNotFoundError:  # pragma: no cover
        v = None
    return {"filter": "OpenImageDenoise RTLightmap", "pyoidn": v,
            "raw_kept": True, "blend": "least expected squared error (3x3)",
            "trust_sigmas": [TRUST_FROM, TRUST_FULL],
            "energy": "atlas, then chart sums of the raw bake (James-Stein shrinkage)"}


def chart_labels(filled: np.ndarray) -> np.ndarray:
    """(H,W) int64 region id per texel, -1 where not filled: the 8-connected runs of filled
    texels (the charts: the atlas pads them apart), numbered in raster order of their first
    texel (as ``scipy.ndimage.label`` numbers them). filled: (H,W) bool.

    ``scipy.ndimage.label`` where scipy.ndimage is loaded already or the atlas is large; else
    `_labels_numpy` (the same labels): importing scipy.ndimage (~0.2-0.3 s, with scipy.special)
    costs about a third of what ``baker relight`` spends denoising the Cornell box."""
    filled = np.asarray(filled, bool)
    if "scipy.ndimage" in sys.modules or filled.size > NUMPY_LABELS_UP_TO:
        from scipy import ndimage

        comp, _ = ndimage.label(filled, structure=np.ones((3, 3), bool))
        return np.where(filled, comp.astype(np.int64) - 1, -1)
    return _labels_numpy(filled)


# texels up to which `_labels_numpy` beats importing scipy.ndimage (measured, 2 loaded cores:
# 320 x 284 in ~0.03 s; it grows about linearly, ~0.45 s per million texels)
NUMPY_LABELS_UP_TO = 1 << 19


def _labels_numpy(filled: np.ndarray) -> np.ndarray:
    """`chart_labels` in numpy: hook-and-jump union-find over the 8-neighbour pairs."""
    h, w = filled.shape
    node = np.full(filled.shape, -1, np.int64)
    idx = np.flatnonzero(filled)
    node.reshape(-1)[idx] = np.arange(idx.size)
    a_parts, b_parts = [], []
    for dy, dx in ((0, 1), (1, -1), (1, 0), (1, 1)):  # each 8-neighbour pair once
        x0, x1 = max(-dx, 0), w - max(dx, 0)  # texel (y, x) and its neighbour (y+dy, x+dx)
        a, b = node[:h - dy, x0:x1], node[dy:, x0 + dx:x1 + dx]
        ok = (a >= 0) & (b >= 0)
        a_parts.append(a[ok])
        b_parts.append(b[ok])
    A, B = np.concatenate(a_parts), np.concatenate(b_parts)
    root = np.arange(idx.size)
    while True:
        ra, rb = root[A], root[B]
        diff = ra != rb
        if not diff.any():
            break
        lo = np.minimum(ra[diff], rb[diff])
        np.minimum.at(root, ra[diff], lo)  # hook each root to the smallest root next to it
        np.minimum.at(root, rb[diff], lo)
        while True:  # and jump: every node to its root
            nxt = root[root]
            if np.array_equal(nxt, root):
                break
            root = nxt
    _, comp = np.unique(root, return_inverse=True)  # roots are the smallest raster index
    out = np.full(h * w, -1, np.int64)
    out[idx] = comp.reshape(-1)
    return out.reshape(h, w)


def restore_energy(raw: np.ndarray, den: np.ndarray, labels: np.ndarray,
                   variance: np.ndarray | None = None) -> np.ndarray:
    """Rescale ``den`` per region and channel towards the raw bake's texel sum.

    raw, den: (H,W,3) float; labels: (H,W) int64 region ids (-1: outside); variance: (H,W,3)
    variance of each raw texel's mean, or None (then the squared residual raw - den stands
    in, which over-states the noise, so it corrects less). Texels weigh the same (the sum a
    texel-space comparison judges). Returns (H,W,3) float32."""
    m = labels >= 0
    lab = labels[m]
    n = int(lab.max()) + 1 if lab.size else 0
    out = den.astype(np.float32).copy()
    if n == 0:
        return out
    r, d = raw[m].astype(np.float64), den[m].astype(np.float64)
    v = variance[m].astype(np.float64) if variance is not None else (r - d) ** 2
    sum_r = np.stack([np.bincount(lab, r[:, c], n) for c in range(3)], 1)
    sum_d = np.stack([np.bincount(lab, d[:, c], n) for c in range(3)], 1)
    var_r = np.stack([np.bincount(lab, v[:, c], n) for c in range(3)], 1)
    diff = sum_r - sum_d
    w = np.clip(1.0 - var_r / np.maximum(diff * diff, 1e-300), 0.0, 1.0)
    scale = np.where(sum_d > 0, (sum_d + w * diff) / np.where(sum_d > 0, sum_d, 1.0), 1.0)
    scale[sum_r <= 0] = 0.0  # a chart no light reached stays black (the filter leaks ~1e-7)
    out[m] = (d * scale[lab]).astype(np.float32)
    return out


def _box_mean(a: np.ndarray, filled: np.ndarray, size: int) -> np.ndarray:
    """Mean of ``a`` over the filled texels of each size x size window. (H,W) float64."""
    from scipy.ndimage import uniform_filter

    cnt = uniform_filter(filled.astype(np.float64), size, mode="constant")
    return uniform_filter(np.where(filled, a, 0.0), size, mode="constant") / np.maximum(cnt, 1e-12)


def _texel_noise(variance: np.ndarray, filled: np.ndarray, size: int) -> np.ndarray:
    """(H,W) float64: the larger of each texel's variance of the mean (H,W) and its average
    over ``size`` x ``size`` baked texels (see `keep_significant`)."""
    own = np.maximum(variance.astype(np.float64), 0.0)
    return np.maximum(own, _box_mean(own, filled, size))


BLEND_MARGIN = 2.0  # the filter's squared error counts where it exceeds this many times the noise


def blend_by_error(raw: np.ndarray, den: np.ndarray, variance: np.ndarray, filled: np.ndarray,
                   size: int = 3, noise_size: int = 5) -> np.ndarray:
    """The per-texel blend of the two estimates with the least expected squared error.

    raw is unbiased with variance s^2 (the texel's own variance of the mean, or its
    ``noise_size`` x ``noise_size`` average if larger: see `keep_significant`); the filtered
    value has an unknown error b, and E[(raw - den)^2] = b^2 + s^2, so b^2 is estimated from
    the ``size`` x ``size`` averages of (raw - den)^2 and s^2, and each texel becomes
    den + b^2 / (b^2 + s^2) (raw - den), channel by channel. A 3 x 3 average of squares is
    itself noisy (for b = 0 it exceeds s^2 by half of s^2 at random): only what stands
    ``BLEND_MARGIN`` times the averaged s^2 above it counts as the filter's error, or the
    blend would take raw noise back where the filter was right.
    Where the filter smooths real detail (the contact shadows of a floor of props, a sun
    patch's edge) the raw texels come back; where it only removed noise, it stays. Measured
    on split bakes (`denoise_split`: RMSE against converged Cycles at 128 paths, margin 1 /
    2): props floor 1.95 / 1.99 %, room lit through a door 3.84 / 3.47 %, HDRI courtyard 1.18 /
    1.05 %, Cornell box 2.09 / 2.02 %.

    raw, den, variance: (H,W,3); filled: (H,W) bool. Returns (H,W,3) float64."""
    out = den.astype(np.float64).copy()
    for c in range(3):
        s2 = _texel_noise(variance[..., c], filled, noise_size)
        d = raw[..., c].astype(np.float64) - den[..., c]
        b2 = np.maximum(_box_mean(d * d, filled, size) - BLEND_MARGIN * _box_mean(s2, filled, size),
                        0.0)
        w = np.where(filled, b2 / np.maximum(b2 + s2, 1e-300), 0.0)
        out[..., c] += w * d
    return out


TRUST_FROM, TRUST_FULL = 2.0, 4.0  # |raw - denoised| in raw standard deviations


def keep_significant(raw: np.ndarray, den: np.ndarray, variance: np.ndarray, filled: np.ndarray,
                     size: int = 5) -> np.ndarray:
    """Where the raw texel differs from the filter's by far more than its own noise, the filter
    erred (it smooths real gradients a little: 2 % at the peak under a point light) and the raw
    texel is kept; between ``TRUST_FROM`` and ``TRUST_FULL`` standard deviations the two are
    blended, channel by channel (the filter's errors are partly colour shifts: +-2 % between
    the channels of a white texel). The noise is the larger of the texel's own variance of the mean
    and that variance averaged over ``size`` x ``size`` baked texels: a texel whose samples
    missed the rare bright paths reports too small a variance, and a firefly's variance is
    its own (averaged away, the firefly would look significant and be kept).

    raw, den, variance: (H,W,3); filled: (H,W) bool. Returns (H,W,3) float64."""
    out = den.astype(np.float64).copy()
    for c in range(3):  # per channel: the filter's errors are partly colour shifts
        v = _texel_noise(variance[..., c], filled, size)
        diff = raw[..., c].astype(np.float64) - den[..., c]
        t = np.abs(diff) / np.maximum(np.sqrt(np.maximum(v, 0.0)), 1e-30)
        w = np.where(filled, np.clip((t - TRUST_FROM) / (TRUST_FULL - TRUST_FROM), 0.0, 1.0), 0.0)
        out[..., c] += w * diff
    return out


def _unlit(image: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """(H,W) bool: the baked texels of raw image(s) (H,W,3) that no path brought light to
    (samples are never negative, so a zero mean means every sample was zero)."""
    return filled & ~(np.nan_to_num(np.asarray(image, np.float64)) > 0).any(-1)


def _filtered(image: np.ndarray, filled: np.ndarray, variance: np.ndarray | None,
              labels: np.ndarray | None = None, unlit: np.ndarray | None = None) -> np.ndarray:
    """The baked texels of one dilated image (H,W,3) denoised, blended with the raw bake and
    their energy restored per chart (``labels``: `chart_labels` of ``filled``, if known); 0
    elsewhere and at ``unlit`` (H,W) bool texels (default `_unlit` of ``image``): the filter
    spreads light across sharp edges, e.g. from a room's floor into the part of the same
    floor box that sticks out beyond the wall, which nothing lights. (H,W,3) float32."""
    clean = np.maximum(np.nan_to_num(np.asarray(image, np.float32), nan=0.0, posinf=0.0), 0.0)
    den = np.maximum(_oidn(clean), 0.0).astype(np.float64)
    if variance is not None:
        den = keep_significant(clean, blend_by_error(clean, den, variance, filled), variance, filled)
    den[_unlit(clean, filled) if unlit is None else unlit] = 0.0
    # the filter's loss is mostly systematic (fireflies' share of the light): the whole atlas's
    # sum corrects it first with little noise, then each chart what is left locally
    whole = np.where(filled, 0, -1)
    labels = chart_labels(filled) if labels is None else labels
    out = restore_energy(clean, restore_energy(clean, den, whole, variance), labels, variance)
    out[~filled] = 0.0
    return out


def denoise_atlas(image: np.ndarray, filled: np.ndarray, variance: np.ndarray | None = None,
                  rings: int = 4) -> np.ndarray:
    """Denoise one baked atlas.

    image: (H,W,3) float32, the raw bake with its gutters dilated; filled: (H,W) bool, the
    baked texels; variance: (H,W,3) variance of each texel's mean, or None (radiosity);
    rings: gutter rings to dilate afterwards. Returns (H,W,3) float32: the baked texels
    denoised, the rest (gutters, buried texels) dilated from them as in the raw image."""
    from .post import dilate

    filled = np.asarray(filled, bool)
    out = _filtered(image, filled, variance)
    if rings:
        out, _ = dilate(out, filled, rings)
    return out


def denoise_split(direct: np.ndarray, direct_var: np.ndarray, indirect: np.ndarray,
                  indirect_var: np.ndarray, filled: np.ndarray, rings: int = 4) -> np.ndarray:
    """Denoise the direct and the indirect parts of one baked atlas apart, and add them.

    Indirect light is smooth and carries most of the noise: the filter can take it hard.
    Direct light holds the detail (contact shadows, sun patches) and, stratified, is far
    cleaner than its sample variance says: its variance should come in divided by that
    factor (the path integrator measures it: `path_bake.direct_gain`), so the blend keeps its raw
    texels wherever the filter would blur them. Measured (RMSE against converged Cycles at
    128 paths; one filter / the split): props floor 2.73 / 1.99 %, room lit through a door
    4.14 / 3.47 %, HDRI courtyard 1.17 / 1.05 %, Cornell box 2.55 / 2.02 %.

    direct, indirect: (H,W,3) float32 dilated raw parts; direct_var, indirect_var: (H,W,3)
    variances of their texel means; filled (H,W) bool; rings: as `denoise_atlas`.
    Returns (H,W,3) float32."""
    from .post import dilate

    filled = np.asarray(filled, bool)
    labels = chart_labels(filled)
    unlit = _unlit(direct, filled) & _unlit(indirect, filled)  # no light at all, not one part
    out = (_filtered(direct, filled, direct_var, labels, unlit)
           + _filtered(indirect, filled, indirect_var, labels, unlit))
    if rings:
        out, _ = dilate(out, filled, rings)
    return out


def denoise_sh(l00: np.ndarray, l00_var: np.ndarray | None, band1: np.ndarray, filled: np.ndarray,
               rings: int = 4) -> np.ndarray:
    """Denoise one atlas's L1 SH (`baker.sh`) as OpenImageDenoise does directional lightmaps:
    L00 as a lightmap (`_filtered`: the filter, blended with the raw bake by its variance, its
    energy kept per chart), and the band-1 coefficients normalised by L00, a = L1m / (sqrt(3)
    L00) in [-1, 1] (the bound of any incident radiance), through the filter's directional
    mode; then L1m = sqrt(3) L00 a.

    l00: (H,W,3) float32 raw L00, gutters dilated; l00_var: (H,W,3) its variance of the mean,
    or None; band1: (H,W,3,3) raw L1-1, L10, L11 (ACN order, RGB last), dilated; filled: (H,W)
    bool baked texels; rings: gutter rings dilated afterwards. Returns (H,W,4,3) float32."""
    from .post import dilate

    filled = np.asarray(filled, bool)
    s3 = np.sqrt(3.0)
    raw00 = np.maximum(np.nan_to_num(np.asarray(l00, np.float64)), 0.0)
    b1 = np.nan_to_num(np.asarray(band1, np.float64))
    ratio = np.clip(np.where(raw00[:, :, None, :] > 0, b1 / (s3 * np.where(raw00 > 0, raw00, 1.0)[:, :, None, :]),
                             0.0), -1.0, 1.0)
    den00 = _filtered(l00, filled, l00_var)
    out = np.zeros(l00.shape[:2] + (4, 3), np.float32)
    out[:, :, 0] = den00
    for m in range(3):
        a = np.clip(_oidn(ratio[:, :, m].astype(np.float32), directional=True), -1.0, 1.0)
        out[:, :, 1 + m] = np.where(filled[:, :, None], s3 * den00 * a, 0.0)
    if rings:
        flat, _ = dilate(out.reshape(out.shape[0], out.shape[1], 12), filled, rings)
        out = flat.reshape(out.shape)
    return out

