"""The numbers of a validation: Sidak thresholds, per-group statistics, variance smoothing,
the alignment test, `texel_metrics` over every atlas and object, the truncation gap of a capped
bake, and percentile summaries of camera-space maps."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..color import LUMA
from ..texels import scatter
from .bake import Bake, compared_texels, diffuse_texels
from .defaults import ALPHA, MIN_TEXELS, TRUNCATION_FLAG
from .reference import Reference

SMOOTH = 5  # variance smoothing window (texels)
WORST = 12


def sidak_z(alpha: float, n: int) -> float:
    """Two-sided |z| threshold of a Sidak-corrected test of ``n`` texels at family-wise
    significance ``alpha``."""
    from scipy.stats import norm

    n = max(int(n), 1)
    per = -math.expm1(math.log1p(-alpha) / n)  # 1 - (1 - alpha)^(1/n), accurately
    return float(norm.isf(per / 2))


def group_stats(b, c, var_c, z, z_crit) -> dict:
    """Metrics of one group of texels (luminance arrays of equal length)."""
    n = int(len(b))
    if n == 0:
        return {"texels": 0}
    sc = float(c.sum())
    bias = float(b.sum() / sc - 1.0) if sc > 0 else (0.0 if b.sum() == 0 else math.inf)
    mse = float(np.mean((b - c) ** 2) - np.mean(var_c))
    mc = float(c.mean())
    rmse = math.sqrt(max(mse, 0.0)) / mc if mc > 0 else math.inf
    fail = np.abs(z) > z_crit
    return {"texels": n, "baker_mean": float(b.mean()), "cycles_mean": mc, "bias": bias,
            "rmse": rmse, "z_pass": float(1.0 - fail.mean()), "z_fail_count": int(fail.sum()),
            "mean_z2": float(np.mean(z ** 2))}


def smooth_masked(img: np.ndarray, mask: np.ndarray, labels: np.ndarray, size: int = SMOOTH) -> np.ndarray:
    """Mean of ``img`` over a size x size window, counting only texels of ``mask`` with the
    same label as the centre (no mixing across objects). (H, W) float64."""
    from scipy.ndimage import uniform_filter

    out = np.zeros(img.shape, np.float64)
    for lab in np.unique(labels[mask]):
        m = (mask & (labels == lab)).astype(np.float64)
        num = uniform_filter(img * m, size, mode="constant")
        den = uniform_filter(m, size, mode="constant")
        sel = m > 0
        out[sel] = num[sel] / np.maximum(den[sel], 1e-12)
    return out


def alignment(b_img: np.ndarray, c_img: np.ndarray, var_img: np.ndarray, mask: np.ndarray) -> dict:
    """Does the lightmap line up with Cycles texel for texel? A matched filter for a sub-texel
    shift: with r = b - c and g the central difference of Cycles' image along x (y), a
    lightmap moved by s has r ~ -s g, so u = r g / var (var = var b + var c) has mean -s g^2
    / var; aligned, its mean is zero (g is built from the neighbours, independent of c's own
    noise at the texel). t-test of u per axis over the texels of ``mask`` whose two
    neighbours along that axis are in ``mask`` too. Returns ``t`` = (t_x, t_y) and the shift
    estimate s = -sum(u) / sum(g^2 / var) in texels (the lightmap shows at x what Cycles has
    at x - s; its sign is the direction, its size a lower bound: Cycles' noise in g inflates
    the denominator)."""
    out = {"texels": 0}
    ts, shifts = [], []
    if not mask.any():
        return out
    for axis in (1, 0):
        m = mask & np.roll(mask, 1, axis=axis) & np.roll(mask, -1, axis=axis)
        if axis == 1:
            m[:, 0] = m[:, -1] = False
        else:
            m[0, :] = m[-1, :] = False
        n = int(m.sum())
        out["texels"] = max(out["texels"], n)
        if n < MIN_TEXELS:
            return {"texels": n}
        g = (np.roll(c_img, -1, axis=axis) - np.roll(c_img, 1, axis=axis))[m] / 2
        cm = c_img[m]
        k = float(b_img[m].sum() / cm.sum()) if cm.sum() > 0 else 1.0  # a scale is not a shift
        r = b_img[m] - k * cm
        v = np.maximum(var_img[m], 1e-30)
        u = r * g / v
        se = float(u.std(ddof=1) / math.sqrt(n))
        ts.append(float(u.mean() / se) if se > 0 else 0.0)
        shifts.append(float(-u.sum() / max(float((g * g / v).sum()), 1e-30)))
    out.update(t=ts, shift=shifts)
    return out


class _AtlasPart(NamedTuple):
    """One atlas's per-texel inputs to the metrics, H x W its size, N its covered texels.

    index:       atlas index
    texels:      its `baker.raster.Texels`
    compared:    (N,) bool over ``texels``, the texels compared (`compared_texels`)
    baker:       (H, W) float64 luminance of the lightmap that ships (denoised if denoised)
    raw:         (H, W) float64 luminance of the raw lightmap (``baker`` when not denoised)
    cycles:      (H, W) float64 luminance of Cycles' mean over its seeds
    var_cycles:  (H, W) float64 variance of that mean, smoothed over SMOOTH x SMOOTH texels
    var_baker:   (H, W) float64 variance of the raw lightmap's mean, smoothed likewise
    source:      where ``var_baker`` comes from, in words
    align:       {object index: `alignment` result} for the objects with compared texels
    denoised:    the atlas has a raw lightmap beside the denoised one
    """

    index: int
    texels: object
    compared: np.ndarray
    baker: np.ndarray
    raw: np.ndarray
    cycles: np.ndarray
    var_cycles: np.ndarray
    var_baker: np.ndarray
    source: str
    align: dict
    denoised: bool


def texel_metrics(bake: Bake, ref: Reference, alpha: float = ALPHA, worst: int = WORST) -> dict:
    """Texel-space metrics of every atlas and object; see baker/validate/__init__.py. Besides the
    metrics, the dict gives the Sidak thresholds and the test counts they were computed for:
    ``z_critical`` over ``texels_compared`` texels, ``t_critical_alignment`` over
    ``alignment_tests`` t-tests (two axes per object with enough texels)."""
    names = [o.name for o in bake.scene.objects]
    spp_bake = int(bake.manifest["settings"].get("samples", bake.manifest["stats"].get("samples", 64)))
    per_seed = int(ref.key.get("spp_per_seed", 1))
    parts, no_diffuse = [], []
    for i, tx in enumerate(bake.texels):
        ok_any = compared_texels(bake.scene, tx, diffuse=False)
        ok = ok_any & diffuse_texels(bake.scene, tx) if ok_any.any() else ok_any
        no_diffuse.append(int((ok_any & ~ok).sum()))
        H, W = tx.height, tx.width
        seeds_l = ref.texel_seeds[i].astype(np.float64) @ LUMA  # (K, H, W)
        K = seeds_l.shape[0]
        c_img = seeds_l.mean(axis=0)
        s2 = seeds_l.var(axis=0, ddof=1) if K > 1 else np.zeros((H, W))
        mask = scatter(tx.pixel, ok, W, H, False)
        labels = scatter(tx.pixel, bake.scene.tri_object[tx.triangle], W, H, -1, np.int64)
        s2s = smooth_masked(s2, mask, labels)
        var_c = s2s / K
        if bake.variances[i] is not None:
            sd = np.sqrt(np.maximum(bake.variances[i].astype(np.float64), 0)) @ LUMA
            var_b = smooth_masked(sd ** 2, mask, labels)
            source = "bake"
        else:
            var_b = s2s * per_seed / spp_bake
            source = "estimated: Cycles' per-sample variance over the bake's samples"
        b_img = bake.lightmaps[i].astype(np.float64) @ LUMA
        raw = bake.raw[i] if bake.raw else None
        # a denoised bake: the raw estimate is what its variance describes (Z-test,
        # dispersion); what ships, the denoised one, is judged by bias, RMSE and alignment (its
        # error is smaller than var_b says, so the alignment test is conservative there)
        r_img = raw.astype(np.float64) @ LUMA if raw is not None else b_img
        align = {}
        for o in np.unique(labels[mask]):
            align[int(o)] = alignment(b_img, c_img, var_b + var_c, mask & (labels == o))
        parts.append(_AtlasPart(i, tx, ok, b_img, r_img, c_img, var_c, var_b, source, align,
                                raw is not None))
    n_all = sum(int(p.compared.sum()) for p in parts)
    z_crit = sidak_z(alpha, n_all)
    # the family of alignment tests: two axes of every object that `alignment` t-tested (one
    # with too few texels gets no t and is not judged)
    n_align = 2 * sum("t" in al for p in parts for al in p.align.values())
    t_crit = sidak_z(alpha, n_align) if n_align else 0.0
    atlases, worst_rows = [], []
    for part in parts:
        i, tx, ok, align, has_raw = part.index, part.texels, part.compared, part.align, part.denoised
        pix = tx.pixel[ok]
        b = part.baker.reshape(-1)[pix]
        r = part.raw.reshape(-1)[pix]
        c = part.cycles.reshape(-1)[pix]
        vc = part.var_cycles.reshape(-1)[pix]
        vb = part.var_baker.reshape(-1)[pix]
        sd = np.sqrt(vb + vc)
        z = np.where(sd > 0, (r - c) / np.where(sd > 0, sd, 1), np.where(r == c, 0.0, np.inf))
        obj = bake.scene.tri_object[tx.triangle[ok]]

        def stats(m=slice(None), b=b, r=r, c=c, vc=vc, z=z, has_raw=has_raw):  # this atlas's arrays
            g = group_stats(b[m], c[m], vc[m], z[m], z_crit)
            if has_raw and g["texels"]:
                gr = group_stats(r[m], c[m], vc[m], z[m], z_crit)
                g["raw"] = {"bias": gr["bias"], "rmse": gr["rmse"]}
            return g

        st = stats()
        st["bias_stderr"] = float(np.sqrt((vb + vc).sum()) / c.sum()) if c.sum() > 0 else 0.0
        objects = {}
        for o in np.unique(bake.scene.tri_object[tx.triangle]):
            m = obj == o
            g = stats(m)
            g["judged"] = bool(g["texels"] >= MIN_TEXELS)
            al = align.get(int(o), {"texels": 0})
            if "t" in al:
                al["aligned"] = bool(max(abs(t) for t in al["t"]) <= t_crit)
            g["alignment"] = al
            if g["texels"]:
                f = m & (np.abs(z) > z_crit)
                if f.any():
                    xs, ys = pix[f] % tx.width, pix[f] // tx.width
                    g["failing_box"] = [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]
            else:
                g["note"] = "no compared texels (all next to an emitter or not comparable)"
            objects[names[o]] = g
        st["objects"] = objects
        st["index"] = i
        st["no_diffuse_texels"] = no_diffuse[i]  # comparable but without a diffuse lobe: not compared
        st["width"], st["height"] = tx.width, tx.height
        st["variance_source"] = part.source
        st["variance_from_bake"] = bake.variances[i] is not None
        st["denoised"] = has_raw
        atlases.append(st)
        order = np.argsort(-np.abs(z))[:worst]
        for j in order:
            p = int(pix[j])
            worst_rows.append({"atlas": i, "object": names[int(obj[j])], "x": p % tx.width,
                               "y": p // tx.width, "baker": float(b[j]), "cycles": float(c[j]),
                               "raw": float(r[j]), "sigma": float(sd[j]), "z": float(z[j]),
                               "relative": float(b[j] / c[j] - 1) if c[j] > 0 else None})
        # images for the report
        rel = np.where(c > 0, b / np.where(c > 0, c, 1) - 1, 0)
        st["_images"] = {"z": scatter(pix, z, tx.width, tx.height, np.nan),
                         "rel": scatter(pix, rel, tx.width, tx.height, np.nan),
                         "covered": scatter(tx.pixel, True, tx.width, tx.height, False, bool),
                         "cycles_rgb": ref.texel_seeds[i].mean(axis=0)}
    worst_rows.sort(key=lambda r: -abs(r["z"]))
    return {"alpha": alpha, "z_critical": z_crit, "t_critical_alignment": t_crit,
            "texels_compared": n_all, "alignment_tests": n_align,
            "seeds": int(ref.texel_seeds[0].shape[0]), "spp_per_seed": per_seed,
            "bake_samples": spp_bake, "atlases": atlases, "worst_texels": worst_rows[:worst]}


def truncation_gap(bake: Bake, capped: Reference, unbounded: Reference) -> dict:
    """How much light a capped bake loses to its cap, measured on Cycles' side: over the
    compared texels of every atlas, gap = sum(capped) / sum(unbounded) - 1 of Cycles'
    luminance (negative: the cap makes it darker), with the 1-sigma standard error from the
    spread of each reference's per-seed sums. ``texel_seeds[i]`` of both: (K, H, W, 3)
    float32, K the seeds of that reference."""
    pix = [tx.pixel[compared_texels(bake.scene, tx)] for tx in bake.texels]

    def sums(ref):  # (K,) float64: luminance summed over the compared texels, per seed
        return sum((s.reshape(len(s), -1, 3)[:, p].astype(np.float64) @ LUMA).sum(axis=1)
                   for s, p in zip(ref.texel_seeds, pix))

    c, u = sums(capped), sums(unbounded)
    mc, mu = float(c.mean()), float(u.mean())
    ratio = mc / mu if mu > 0 else 1.0
    rel_var = sum(float(x.var(ddof=1)) / len(x) / m ** 2 for x, m in ((c, mc), (u, mu))
                  if len(x) > 1 and m > 0)
    gap = ratio - 1.0
    return {"bake_bounces": capped.key["bounces"], "reference_bounces": unbounded.key["bounces"],
            "gap": gap, "gap_stderr": ratio * math.sqrt(rel_var),
            "texels": int(sum(len(p) for p in pix)), "seeds": len(u),
            "spp_per_seed": unbounded.key.get("spp_per_seed"),
            "flagged": abs(gap) > TRUNCATION_FLAG}



def _summary(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64).reshape(-1)
    p = np.percentile(x, [50, 95, 99])
    return {"mean": float(x.mean()), "p50": float(p[0]), "p95": float(p[1]),
            "p99": float(p[2]), "max": float(x.max())}

