"""Photon maps (``--method photon``) and the path tracer plus caustic photons (``path+caustics``).

``--method photon`` is the seed's two-pass method (Jensen's): photons from every emitter into a
global map and a caustic map (`photon_map.trace_maps`, one pass), then per texel three parts.
Write a texel's path from the light: x_k (the emitter), x_{k-1}, ..., x_1, x_0 (the texel),
and let x_j be its last vertex (the one nearest the texel) scattered by a non-delta lobe
(diffuse, GGX), if any. Each transport path is counted by exactly one part:

- L x_0 (no vertex between: direct light): next-event estimation, the path tracer at
  ``bounces=0`` (`path_bake`; emissive triangles and the world by MIS with its bounce);
- L S+ x_0 (every vertex a delta lobe: the caustic), from a point, spot, sun or area light:
  the caustic map at the texel (`caustic_estimate`, as ``path+caustics`` has it); from an
  emissive triangle or the world: the gather ray's delta chain reaching it, as the path
  tracer finds it (`photon_map.Gatherer.trace`);
- L ... x_j S* x_0 (a non-delta vertex x_j, j >= 1, then delta vertices only): final gathering,
  the gather ray's first non-delta hit x_j reads the global map's radiance estimate there
  (`photon_map`); the map holds every photon that reached x_j, from anywhere, so this is all
  light arriving at x_j, scattered towards x_0 by x_j's non-delta lobes.

Bias (density estimation). The texel's direct part is unbiased; the two maps' parts estimate
the irradiance (the BSDF-weighted flux) averaged over a disc of radius r_K about each query
(a texel's gather point for the caustic map, a gather ray's hit for the global map):
O(r_K^2 x the irradiance's curvature) where it is smooth; a disc that crosses a crease or an
edge of its surface (the normal filter drops the other face's photons) under-estimates, by up
to half the disc there. r_K^2 ~ K / photons with K ~ sqrt(photons per texel), so r_K falls as
photons^-1/4 and the bias with r_K^2 (or r_K at an edge): it vanishes as photons grow
(docs/light_tracing.md has the table, tests/test_photon_gather.py tests it). Variance: the
direct part's samples, the caustic map's batch spread, and the gather's: the spread of a
texel's gather rays / their count plus the spread of its estimate over the 16 photon batches
(each batch's photons an independent map) / 16. ``--samples N``: N next-event samples, N
gather rays and N photons per texel (at most `MAX_PHOTONS` in all).

``path+caustics`` (`CausticBake`, what ``auto`` picks where light reaches diffuse surfaces
through mirrors or glass) is the path tracer plus the paths it cannot find. The path tracer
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

Its bias is the caustic map's (above); the rest of the texel is the path tracer's, unbiased.
Variance: at each gather point the radius is the whole map's, and each of the 16 photon
batches' photons inside it make an independent estimate (their mean is the whole map's): the
spread of those 16, given the radii, added to the path tracer's. ``--samples N``: N paths
per texel and N photons per texel.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from ..stages import AtlasResult, Context, Integrated, Integrator, atlas_image
from .photon_map import CausticPhotons

GATHER_CHUNK = 1 << 14  # gather points per kd-tree query
MAX_RADIUS = 4.0  # the gather radius's cap, in texel sizes (Texels.world_size)
NORMAL_COS = 0.9  # a photon counts where its surface's normal is within ~25 degrees of the texel's
GATHER_JITTER = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])


def caustic_parts(ctx: Context, photons: int, batches: int | None = None, k: int | None = None,
                  max_radius: float = MAX_RADIUS):
    """Trace ``photons`` photons; -> (per atlas (caustic (V,3), its variance (V,3), deposit film),
    rays): the photon map's estimate from every photon, the variance of that estimate (the
    spread of the per-batch maps' estimates over the batches: each batch's map is an
    independent estimate with 1 / batches of the photons), and light tracing's film of the
    paths with a diffuse vertex after the caustic; V the atlas's valid texels."""
    from .light_bake import BATCHES, photon_sums, texel_films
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
    k = k or nearest(photons / max(sum(int(tx.valid.sum()) for tx in ctx.texel_sets), 1))
    est = caustic_estimate(ctx, _merge(stored), per, k, max_radius)
    return [(mean, var, film) for (mean, var, _), film in zip(est, films)], rays


def caustic_estimate(ctx: Context, whole, per: np.ndarray, k: int, max_radius: float = MAX_RADIUS):
    """The caustic map's estimate per atlas -> [(mean (V,3), variance of it (V,3), each batch's
    estimate (V,B,3))] over the valid texels: the mean over the 4 gather points of each
    footprint (`GATHER_JITTER`) of the K-nearest estimate (`gather`), its variance the spread of
    the batches' estimates / batches. whole: `CausticPhotons` with ``batch`` (or None: no
    caustic photons); per (B,) photons per batch."""
    from ..raster import TexelJitter

    batches = len(per)
    out = []
    jitter = TexelJitter(ctx.scene, ctx.atlas, ctx.accel.geo_normals, ctx.accel.extent)
    for tx in ctx.texel_sets:
        rows = np.flatnonzero(tx.valid)
        est = np.zeros((batches, len(rows), 3))
        if len(rows) and whole is not None and len(whole.position):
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
        out.append((mean, var, est.transpose(1, 0, 2)))
    return out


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


class CausticBake(Integrator):
    """``path+caustics``: the path tracer, plus the caustic photons it cannot count."""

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


MAX_PHOTONS = 1 << 21  # the photon pass's cap (the global map holds ~3 arrivals per photon)


class PhotonBake(Integrator):
    """``--method photon``: next-event estimation, the caustic map and final gathering over the
    global photon map (the split and the bias: this module's docstring)."""

    def integrate(self, ctx: Context, photons: int | None = None, gather_rays: int | None = None,
                  k: int | None = None) -> Integrated:
        import dataclasses

        from .light_bake import BATCHES
        from .path_bake import PathBake
        from .photon_map import final_gather, nearest as global_nearest, trace_maps

        cfg = ctx.cfg
        texels = max(sum(int(tx.valid.sum()) for tx in ctx.texel_sets), 1)
        photons = int(photons if photons is not None else min(int(cfg.samples) * texels, MAX_PHOTONS))
        gather_rays = int(gather_rays or cfg.samples)
        direct_ctx = dataclasses.replace(ctx, cfg=dataclasses.replace(cfg, bounces=0))
        base = PathBake().integrate(direct_ctx)
        rays0 = ctx.accel.rays_traced
        with ctx.stages.stage("photons"):
            gmap, cmap, per, _ = trace_maps(ctx, photons, BATCHES, int(cfg.seed) + 0x6A, cancel=ctx.stages.cancel)
        caustic = caustic_estimate(ctx, cmap, per, nearest(photons / texels))
        kg = int(k or global_nearest(photons / texels))
        with ctx.stages.stage("gather"):
            gathered, _, queries = final_gather(ctx, gmap, gather_rays, kg, int(cfg.seed) + 0x6A7)
        gains = base.stats.get("direct_variance_gain")
        atlases = []
        for i, (tx, res, (c_mean, c_var, c_b), (g_mean, g_var, g_ray, g_b)) in enumerate(
                zip(ctx.texel_sets, base.atlases, caustic, gathered)):
            total = SumFilm(res.film, c_mean + g_mean, c_var + g_var)
            total.independent_var = g_ray  # the maps' noise is shared between texels: see sum_variance
            total.batches = c_b + g_b
            gain = gains[i] if gains else 1.0
            atlases.append(AtlasResult(
                image=atlas_image(tx, total.mean(), cfg.dilate),
                variance=atlas_image(tx, total.variance_of_mean()), film=total,
                denoise=partial(_denoise, tx, total, gain, cfg.dilate) if cfg.denoise else res.denoise))
        stats = dict(base.stats, photons=photons, photon_batches=BATCHES, global_photons=len(gmap),
                     caustic_photons=0 if cmap is None else len(cmap.position), photons_per_estimate=kg,
                     caustic_photons_per_estimate=nearest(photons / texels), gather_rays=gather_rays,
                     gather_queries=int(queries))
        return Integrated(atlases, rays=base.rays + ctx.accel.rays_traced - rays0, stats=stats,
                          warnings=base.warnings, manifest=base.manifest)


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

    def sum_variance(self, rows=None) -> np.ndarray:
        """(3,) the variance of the sum of the texels ``rows`` (default all): the base film's and
        the extra's independent parts summed, the photon maps' part (shared between texels)
        from the spread of the batches' sums, where the film has ``batches`` (V,B,3)."""
        rows = slice(None) if rows is None else rows
        batches = getattr(self, "batches", None)
        if batches is None:
            return self.variance_of_mean()[rows].sum(axis=0)
        b = batches[rows].sum(axis=0)  # (B,3)
        shared = b.var(axis=0, ddof=1) / len(b) if len(b) > 1 else np.zeros(3)
        return self.base.variance_of_mean()[rows].sum(axis=0) + self.independent_var[rows].sum(axis=0) + shared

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
