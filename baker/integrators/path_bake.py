"""The path tracer as a bake's integrator (``--method path``): every valid texel of every
atlas gets ``samples`` paths (`FastPathIntegrator`), optionally guided to bright surfaces
by a short pilot; a denoised bake keeps the direct and indirect parts apart and measures
how far the direct part's sample variance over-states its error (`direct_gain`).
A directional bake (``--directional``) also gets, from the same paths, each texel's L1 SH of
the incident radiance and the dominant direction + ambient derived from them (`baker.sh`),
as extra atlases (`directional_atlases`) the manifest's ``directional`` names."""

from __future__ import annotations

from functools import partial

import numpy as np

from ..stages import AtlasResult, Context, Integrated, Integrator, atlas_image

GAIN_CHECK_EVERY, GAIN_CHECK_MIN, GAIN_MAX = 16, 256, 64.0


class PathBake(Integrator):
    def integrate(self, ctx: Context) -> Integrated:
        from ..distributed import farm_for

        with farm_for(ctx) as farm:  # None without --scheduler: the local thread pool
            result = self._integrate(ctx, farm)
            if farm is not None:
                result.stats["distributed"] = farm.stats()
            return result

    def _integrate(self, ctx: Context, farm) -> Integrated:
        from ..raster import TexelJitter
        from .fast_path import FastPathIntegrator
        from .path import PathSettings

        cfg, stages = ctx.cfg, ctx.stages
        integ = FastPathIntegrator(ctx.scene, ctx.accel, ctx.lights, ctx.env)
        integ.farm = farm  # batches.render sends its rounds to the cluster (baker.distributed)
        jitter = TexelJitter(ctx.scene, ctx.atlas, ctx.accel.geo_normals, ctx.accel.extent)
        points_of = partial(texel_points, jitter)
        if cfg.guide_depth > 0 and cfg.max_bounces > 0 and not ctx.lights.empty:
            with stages.stage("guide"):
                integ.guide = plan_guide(ctx, integ, points_of)
        directional = bool(getattr(cfg, "directional", False))
        ps = PathSettings(samples=cfg.samples, bounces=cfg.max_bounces, seed=cfg.seed,
                          adaptive_error=cfg.adaptive_error, min_samples=cfg.min_samples,
                          directional=directional)
        total = sum(int(tx.valid.sum()) for tx in ctx.texel_sets) * cfg.samples
        done = [0]

        def tick(n):
            done[0] += n
            stages.tick(done[0] / max(total, 1))

        atlases, gains = [], []  # gains: per atlas, see direct_gain
        for i, tx in enumerate(ctx.texel_sets):
            idx, keys, points = points_of(i, tx)
            stages.tick(done[0] / max(total, 1))
            film = integ.render(len(idx), keys, points, ps, progress=tick, cancel=stages.cancel,
                                split=cfg.denoise)
            gain = direct_gain(integ, film, keys, points, ps, stages.cancel) if cfg.denoise else 1.0
            if cfg.denoise:
                gains.append(gain)
            atlases.append(AtlasResult(
                image=atlas_image(tx, film.mean(), cfg.dilate),
                variance=atlas_image(tx, film.variance_of_mean()), film=film,
                denoise=partial(_denoise_split, tx, film, gain, cfg.dilate),
                extra=directional_atlases(i, tx, directional_sh(film), cfg.dilate) if directional else {},
                denoise_extra=partial(_denoise_directional, i, tx, film, cfg.dilate) if directional else None))
        stats = {"guide_cells": integ.guide.cells if integ.guide is not None else 0}
        if gains:
            stats["direct_variance_gain"] = [round(g, 3) for g in gains]
        manifest = {}
        if directional:
            from ..sh import CONVENTION, DENOISED

            manifest["directional"] = dict(CONVENTION, denoised=DENOISED if cfg.denoise else False, atlases=[
                {"index": i, **directional_files(i)} for i in range(len(atlases))])
        return Integrated(atlases, rays=integ.rays, stats=stats, manifest=manifest)


def directional_files(i: int) -> dict:
    """The file names of atlas i's directional atlases, as the manifest's ``directional`` lists them."""
    return {"sh": [f"lightmap_{i:02d}_sh{j}.exr" for j in range(4)],
            "direction": f"lightmap_{i:02d}_direction.exr", "ambient": f"lightmap_{i:02d}_ambient.exr",
            "directional": f"lightmap_{i:02d}_directional.exr"}


def directional_sh(film) -> "np.ndarray":
    """(N,4,3) float64 the L1 SH of each texel's incident radiance (`baker.sh`: ACN order, RGB
    last) from a directional film's extra channels."""
    return film.extra_mean(12).reshape(-1, 4, 3)


def directional_atlases(i: int, tx, sh, rings: int) -> dict:
    """Atlas i's directional atlases from its valid texels' SH (V,4,3), file name -> (H,W,3)
    float32: the four SH coefficients, the dominant direction, the ambient and directional
    colours (`baker.sh.dominant`)."""
    from ..sh import dominant

    direction, ambient, strength = dominant(sh)
    names = directional_files(i)
    out = {name: atlas_image(tx, sh[:, j], rings) for j, name in enumerate(names["sh"])}
    out[names["direction"]] = atlas_image(tx, direction, rings)
    out[names["ambient"]] = atlas_image(tx, ambient, rings)
    out[names["directional"]] = atlas_image(tx, strength, rings)
    return out


def _denoise_directional(i: int, tx, film, rings: int) -> dict:
    """Atlas i's directional atlases from its SH denoised (`denoise.denoise_sh`)."""
    from ..denoise import denoise_sh

    sh = directional_sh(film)
    var = film.extra_variance_of_mean(12).reshape(-1, 4, 3)
    den = denoise_sh(atlas_image(tx, sh[:, 0], rings), atlas_image(tx, var[:, 0]),
                     np.stack([atlas_image(tx, sh[:, j], rings) for j in (1, 2, 3)], axis=2), tx.valid_mask(), 0)
    return directional_atlases(i, tx, den.reshape(-1, 4, 3)[tx.pixel[tx.valid]].astype(np.float64), rings)


def _denoise_split(tx, film, gain: float, rings: int):
    """The denoised (H,W,3) float32 atlas: direct and indirect parts filtered apart, the
    direct variance divided by its measured over-statement ``gain``."""
    from ..denoise import denoise_split

    d, ind = film.direct, film.indirect
    return denoise_split(
        atlas_image(tx, d.mean(), rings), atlas_image(tx, d.variance_of_mean() / gain),
        atlas_image(tx, ind.mean(), rings), atlas_image(tx, ind.variance_of_mean()),
        tx.valid_mask(), rings)


def texel_points(jitter, i: int, tx, every: bool = False):
    """rows (N,) int64, keys (N,) int64 and points(t, jit) -> SurfacePoints for atlas i's
    valid texels (every: all of them, the leak guard's invalid ones too). A key is
    (atlas << 32) + pixel: the sampler's per-texel stream, whatever the order of the bake."""
    from .texel_points import TexelPoints

    idx = np.arange(len(tx)) if every else np.flatnonzero(tx.valid)
    keys = (np.int64(i) << np.int64(32)) + tx.pixel[idx].astype(np.int64)
    return idx, keys, TexelPoints(jitter, tx, idx)


def direct_gain(integ, film, keys, points, ps, cancel) -> float:
    """How many times the direct part's sample variance over-states its squared error in this
    bake (>= 1). The samples are stratified (Sobol): for direct light (a few dimensions,
    discontinuous only at shadow edges) the error falls about as n^-0.75, not as the n^-0.5
    the sample variance assumes, by how much depends on the scene. One randomisation cannot
    tell its own error, so every 16th texel (at least 256 of them) gets a second direct-light
    estimate from an independent one (another seed, as many samples): E[(a - b)^2] = 2 e^2
    there. At 128 paths it reads 12 on the props floor (11 against a 4096-path bake), 7 on
    the HDRI courtyard, 6 in the room lit through a door. Costs about a sixteenth of a
    direct-light bake."""
    from .path import PathSettings

    n = len(keys)
    sub = np.arange(0, n, max(1, min(GAIN_CHECK_EVERY, n // GAIN_CHECK_MIN)))
    counts = film.direct.count[sub]
    check = np.zeros((len(sub), 3))
    for c in np.unique(counts):
        rows = np.flatnonzero(counts == c)
        settings = PathSettings(samples=int(c), bounces=0, seed=ps.seed + 0x5EED)
        f = integ.render(len(rows), keys[sub[rows]], points.subset(sub[rows]), settings, cancel=cancel)
        check[rows] = f.mean()
    err2 = 0.5 * float(np.sum((film.direct.mean()[sub] - check) ** 2))
    var = float(np.sum(film.direct.variance_of_mean()[sub]))
    return float(np.clip(var / err2, 1.0, GAIN_MAX)) if err2 > 0 and var > 0 else 1.0


def plan_guide(ctx: Context, integ, points_of):
    """A short direct-light pilot on every atlas -> the guide to its bright texels (or None).
    Every texel takes part: the leak guard's invalid ones are real surfaces too (the ceiling
    hidden above a light, the brightest of all)."""
    from .guide import PILOT_SAMPLES, build
    from .path import PathSettings

    pilot = PathSettings(samples=PILOT_SAMPLES, bounces=0, seed=ctx.cfg.seed + 7919)
    reflected = []
    for i, tx in enumerate(ctx.texel_sets):
        idx, keys, points = points_of(i, tx, every=True)
        film = integ.render(len(idx), keys, points, pilot, cancel=ctx.stages.cancel)
        albedo = integ.albedo(tx.triangle[idx], tx.bary[idx].astype(np.float64))
        reflected.append(albedo * film.mean())
    return build(ctx.scene, ctx.atlas, ctx.texel_sets, reflected, depth=ctx.cfg.guide_depth)
