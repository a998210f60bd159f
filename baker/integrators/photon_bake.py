"""The path tracer plus caustic photons (``--method photon``).

The split, so that each transport path counts once. Write a texel's path from the light:
x_k (the emitter), x_{k-1} (its first scattering), ..., x_0 (the texel). The path tracer
(`path_bake`, unchanged) reaches the lights of `baker.lights` (points, spots, suns, area
lights) by next-event estimation only, from a vertex with a non-delta lobe: the paths whose
x_{k-1} scatters by a mirror or refraction lobe (smooth glass, a mirror metal, the delta
reflection of a smooth dielectric) it never counts; those ending on emissive triangles or the
world it finds by bounces, through any specular chain. So the photons add exactly the paths
from analytic lights whose first scattering is a delta lobe (`Arrivals.first_specular`):

- L S+ x_0 (every scattering specular, the caustic proper): the caustic photon map, a
  `scipy.spatial.cKDTree` over every caustic photon, gathered at 4 points of each texel's footprint
  (the cell centres of a 2 x 2 grid over the jitter square, `raster.TexelJitter`) by the
  K-nearest estimate E = sum_{K-1 nearest} Phi / (pi r_K^2), K = 2 sqrt(photons per texel)
  (`nearest`), the radius capped at `MAX_RADIUS` texel sizes (then every photon within it);
- L S (S|D)* D x_0 (a diffuse vertex after the caustic): light tracing's unbiased deposits
  into the texel regions (`light_trace.TexelRegions`).

Bias (density estimation): the photon-map part estimates E averaged over a disc of radius r_K
around each gather point, and r_K shrinks as photons^-1/4 (`nearest`): the bias is O(r_K^2 x the
irradiance's curvature) where the caustic is smooth, O(r_K / width) across a caustic's edge, and
goes to 0 as photons grow (tests/test_light_tracing.py measures it against light tracing's
unbiased estimate of the same paths). The rest of the texel is the path tracer's, unbiased.
Variance: at each gather point the radius is the whole map's, and each of the 16 photon
batches' photons inside it make an independent estimate (their mean is the whole map's): the
spread of those 16, given the radii, added to the path tracer's. ``--samples N``: N paths
per texel and N photons per texel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from ..stages import AtlasResult, Context, Integrated, Integrator, atlas_image

GATHER_CHUNK = 1 << 14  # gather points per kd-tree query
MAX_RADIUS = 4.0  # the gather radius's cap, in texel sizes (Texels.world_size)
NORMAL_COS = 0.9  # a photon counts where its surface's normal is within ~25 degrees of the texel's
GATHER_JITTER = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])


@dataclass
class CausticPhotons:
    """Caustic photons: position (P,3), value (P,3) the texel's share of the flux
    (`light_trace.arrival_value`), normal (P,3) the winding normal of their triangle, batch
    (P,) int64 the photon batch each came from."""

    position: np.ndarray
    value: np.ndarray
    normal: np.ndarray
    batch: np.ndarray | None = None


def caustic_parts(ctx: Context, photons: int, batches: int | None = None, k: int | None = None,
                  max_radius: float = MAX_RADIUS):
    """Trace ``photons`` photons; -> (per atlas (caustic (V,3), its variance (V,3), deposit film),
    rays): the photon map's estimate from every photon, the variance of that estimate (the
    spread of the per-batch maps' estimates over the batches: each batch's map is an
    independent estimate with 1 / batches of the photons), and light tracing's film of the
    paths with a diffuse vertex after the caustic; V the atlas's valid texels."""
    from .light_bake import BATCHES, photon_sums, texel_films
    from ..raster import TexelJitter
    from .light_trace import Tracer, arrival_value

    batches = batches or BATCHES
    stored: dict[int, list] = {b: [] for b in range(batches)}
    tracer_box: list = []

    def keep(arr):  # light tracing's share: a diffuse vertex after a first specular one
        return arr.analytic & arr.first_specular & ~arr.all_specular

    def also(b, arr):
        m = np.flatnonzero(arr.analytic & arr.all_specular & (arr.depth >= 1))
        if m.size:
            a = arr.take(m)
            if not tracer_box:
                tracer_box.append(Tracer(ctx.scene, ctx.accel))
            tr = tracer_box[0]
            stored[b].append(CausticPhotons(a.position.copy(), arrival_value(tr, a.tri, a.bary, a.flux, a.wi),
                                            tr.geo_normals[a.tri]))

    sums, per, regions, rays = photon_sums(ctx.scene, ctx.atlas, ctx.accel, ctx.lights, ctx.env, ctx.texel_sets,
                                           photons, int(ctx.cfg.seed) + 0xCA, int(ctx.cfg.max_bounces),
                                           batches=batches, keep=keep, also=also, cancel=ctx.stages.cancel)
    films = texel_films(sums, per, regions, ctx.texel_sets)
    whole = _merge(stored)
    k = k or nearest(photons / max(sum(int(tx.valid.sum()) for tx in ctx.texel_sets), 1))
    out = []
    jitter = TexelJitter(ctx.scene, ctx.atlas, ctx.accel.geo_normals, ctx.accel.extent)
    for tx, film in zip(ctx.texel_sets, films):
        rows = np.flatnonzero(tx.valid)
        est = np.zeros((batches, len(rows), 3))
        if len(rows) and whole is not None:
            g = len(GATHER_JITTER)
            r = np.repeat(rows, g)
            pos, _, _ = jitter.points(tx, r, np.tile(GATHER_JITTER, (len(rows), 1)))
            nrm = tx.geo_normal[r].astype(np.float64)
            cap = max_radius * tx.world_size[r].astype(np.float64)
            e = gather(whole, pos, nrm, cap, k, batches)  # (Q, batches, 3)
            e = e / (np.pi * np.maximum(per, 1))[None, :, None]
            est = e.reshape(len(rows), g, batches, 3).mean(axis=1).transpose(1, 0, 2)
        mean = est.mean(axis=0)
        var = est.var(axis=0, ddof=1) / batches if batches > 1 else np.zeros_like(mean)
        out.append((mean, var, film))
    return out, rays


def nearest(per_texel: float) -> int:
    """Photons per density estimate for ``per_texel`` photons per texel: 2 sqrt(per_texel),
    8 to 256. Growing as the square root, the estimate's radius falls as photons^-1/4 (its
    bias with it) and its relative noise as photons^-1/4 too: both vanish as photons grow."""
    return int(np.clip(round(2.0 * np.sqrt(max(per_texel, 0.0))), 8, 256))


def _merge(stored: dict):
    """Every batch's caustic photons in one `CausticPhotons`, ``batch`` (P,) saying whose."""
    parts = [(b, p) for b in sorted(stored) for p in stored[b]]
    if not parts:
        return None
    cat = [np.concatenate([getattr(p, f) for _, p in parts]) for f in ("position", "value", "normal")]
    batch = np.concatenate([np.full(len(p.position), b, np.int64) for b, p in parts])
    return CausticPhotons(*cat, batch=batch)


def gather(cm: CausticPhotons, pos: np.ndarray, nrm: np.ndarray, cap: np.ndarray, k: int,
           batches: int) -> np.ndarray:
    """(Q, batches, 3): at points pos (Q,3) with normals nrm (Q,3), each batch's photons' sum
    of value / (pi r^2), r the K-th nearest photon's distance over every batch (or the cap
    (Q,) where fewer lie within it), the photons closer than r on surfaces facing like the
    point's. Over the batches' photon counts, their mean is the whole map's K-nearest
    estimate sum_{d < r} value / (pi r^2 photons); their spread its variance."""
    from scipy.spatial import cKDTree

    n = len(cm.position)
    tree = cKDTree(cm.position)
    kk = int(min(k, n))
    out = np.zeros((len(pos), batches, 3))
    for a in range(0, len(pos), GATHER_CHUNK):
        b = min(len(pos), a + GATHER_CHUNK)
        d, i = tree.query(pos[a:b], k=kk, distance_upper_bound=float(cap[a:b].max()))
        d, i = d.reshape(b - a, kk), i.reshape(b - a, kk)
        found = i < n
        d = np.where(found, d, np.inf)
        full = np.isfinite(d[:, -1]) & (d[:, -1] <= cap[a:b]) & (kk == k)
        r = np.where(full, d[:, -1], cap[a:b])
        ii = np.where(found, i, 0)
        facing = np.einsum("qkj,qj->qk", cm.normal[ii], nrm[a:b]) > NORMAL_COS
        use = found & facing & (d < r[:, None])
        q, j = np.nonzero(use)
        slot = q * batches + cm.batch[ii[q, j]]
        w = 1.0 / (np.pi * r[q] ** 2)
        for c in range(3):
            out[a:b, :, c] = np.bincount(slot, weights=cm.value[ii[q, j], c] * w,
                                         minlength=(b - a) * batches).reshape(b - a, batches)
    return out


class PhotonBake(Integrator):
    """``--method photon``: the path tracer, plus the caustic photons it cannot count."""

    def integrate(self, ctx: Context) -> Integrated:
        from .path_bake import PathBake

        base = PathBake().integrate(ctx)
        cfg = ctx.cfg
        texels = sum(int(tx.valid.sum()) for tx in ctx.texel_sets)
        parts, rays = caustic_parts(ctx, int(cfg.samples) * texels)
        gains = base.stats.get("direct_variance_gain")
        atlases = []
        for i, (tx, res, (pm_mean, pm_var, film)) in enumerate(zip(ctx.texel_sets, base.atlases, parts)):
            extra = pm_mean + film.mean()
            extra_var = pm_var + film.variance_of_mean()
            total = SumFilm(res.film, extra, extra_var)
            gain = gains[i] if gains else 1.0
            atlases.append(AtlasResult(
                image=atlas_image(tx, total.mean(), cfg.dilate),
                variance=atlas_image(tx, total.variance_of_mean()), film=total,
                denoise=partial(_denoise, tx, total, gain, cfg.dilate) if cfg.denoise else res.denoise,
                **({"extra": res.extra} if getattr(res, "extra", None) else {})))
        stats = dict(base.stats, photons=int(cfg.samples) * texels, photons_per_estimate=nearest(cfg.samples))
        return Integrated(atlases, rays=base.rays + rays, stats=stats, warnings=base.warnings,
                          manifest=base.manifest)


class SumFilm:
    """A path tracer's film.Film plus an independent estimate added to every texel (mean
    extra (V,3), variance of that mean extra_var (V,3)): what the pipeline and the denoiser
    read of a film (mean, variance_of_mean, count, relative_error, direct and indirect)."""

    def __init__(self, film, extra: np.ndarray, extra_var: np.ndarray):
        self.base, self.extra, self.extra_var = film, extra, extra_var
        self.count = film.count
        self.direct = film.direct
        self.indirect = film.indirect

    def mean(self) -> np.ndarray:
        return self.base.mean() + self.extra

    def variance_of_mean(self) -> np.ndarray:
        return self.base.variance_of_mean() + self.extra_var

    def relative_error(self) -> np.ndarray:
        from ..color import LUMA

        m = self.mean() @ LUMA
        se = np.sqrt(self.variance_of_mean() @ (LUMA ** 2))
        return np.where(m > 0, se / np.where(m > 0, m, 1), np.inf)


def _denoise(tx, film: SumFilm, gain: float, rings: int):
    """Denoised (H,W,3): the path tracer's direct part apart, its indirect part with the
    photons' added."""
    from ..denoise import denoise_split

    d, ind = film.direct, film.indirect
    if d is None:
        from ..denoise import denoise_atlas

        return denoise_atlas(atlas_image(tx, film.mean(), rings), tx.valid_mask(),
                             atlas_image(tx, film.variance_of_mean()), rings)
    return denoise_split(
        atlas_image(tx, d.mean(), rings), atlas_image(tx, d.variance_of_mean() / gain),
        atlas_image(tx, ind.mean() + film.extra, rings),
        atlas_image(tx, ind.variance_of_mean() + film.extra_var), tx.valid_mask(), rings)
