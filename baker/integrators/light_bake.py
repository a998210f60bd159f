"""Light tracing as a bake's integrator (``--method light``): photons from every emitter
(`light_trace.Emitters`, chosen by power) deposit their flux into the texels they land in
(`light_trace.TexelRegions`), so each texel gets an unbiased estimate of the mean E / pi over
its footprint, the path tracer's quantity (`light_trace`'s docstring says exactly which).

``--samples N`` is photons per texel: N x (valid texels) photons in all, split into
`BATCHES` independent batches; a texel's batch estimates are its film's samples, so its
variance is the batches' spread (each batch is an independent light-tracing estimate).
The same seed gives the same bytes whatever ``--threads`` (a counter-based generator per
seed, batch and chunk; Embree's hits do not depend on the threads).
"""

from __future__ import annotations


import numpy as np

from ..stages import Context, Integrated, Integrator, film_atlas

BATCHES = 16  # independent photon batches: the film's samples per texel
CHUNK = 1 << 16  # photons traced together
STREAM = 0x11E7  # the generator's stream for light tracing


def photon_sums(scene, atlas, accel, lights, env, texel_sets, photons: int, seed: int, bounces: int,
                batches: int = BATCHES, specular: bool = True, keep=None, also=None, cancel=None, tick=None):
    """Trace ``photons`` photons in ``batches`` batches -> (sums (batches, R, 3) float64 flux
    landed in each texel region, per-batch photon counts (batches,) int64, regions, rays).

    keep(arrivals) -> (M,) bool, if given, says which arrivals (`light_trace.Arrivals`) the
    texels take (default: all); also(batch, arrivals), if given, sees every arrival;
    R: `TexelRegions.rows`."""
    from ..errors import Cancelled
    from .light_trace import (Emitters, TexelRegions, TraceSettings, Tracer, arrival_value, bounding_sphere,
                              trace_photons)

    regions = TexelRegions.build(scene, atlas, texel_sets)
    emitters = Emitters(scene, lights, env, *bounding_sphere(scene))
    tracer = Tracer(scene, accel)
    settings = TraceSettings(bounces=bounces, specular=specular)
    R = regions.rows
    sums = np.zeros((batches, R, 3))
    per = np.full(batches, photons // batches, np.int64)
    per[: photons % batches] += 1
    rays = 0
    if emitters.empty or R == 0:
        return sums, per, regions, rays
    for b in range(batches):
        acc = sums[b]

        def deposit(arr, acc=acc, b=b):
            if also is not None:
                also(b, arr)
            if keep is not None:
                arr = arr.take(np.flatnonzero(keep(arr)))
            tri, bary, flux, wi = arr.tri, arr.bary, arr.flux, arr.wi
            i, dt, db = regions.duplicates(tri, bary)
            if i.size:
                tri, bary = np.concatenate([tri, dt]), np.concatenate([bary, db])
                flux, wi = np.concatenate([flux, flux[i]]), np.concatenate([wi, wi[i]])
            rows = regions.locate(atlas, tri, bary)
            ok = np.flatnonzero(rows >= 0)
            if ok.size:
                value = arrival_value(tracer, tri[ok], bary[ok], flux[ok], wi[ok])
                for c in range(3):
                    acc[:, c] += np.bincount(rows[ok], weights=value[:, c], minlength=R)

        for c0 in range(0, int(per[b]), CHUNK):
            if cancel is not None and cancel():
                raise Cancelled("cancelled", fix="earlier outputs are unchanged")
            n = int(min(CHUNK, per[b] - c0))
            rng = np.random.default_rng([int(seed), STREAM, b, c0 // CHUNK])
            ph = emitters.sample(rng.random((n, 5)))
            rays += trace_photons(tracer, ph, settings, rng, deposit)
            if tick is not None:
                tick(n)
    return sums, per, regions, rays


def texel_films(sums, per, regions, texel_sets):
    """Per atlas the film.Film of its valid texels: one sample per batch, the batch's flux
    over (its photons x the region's area x pi)."""
    from ..film import Film

    films = []
    for i, tx in enumerate(texel_sets):
        rows = regions.offset[i] + np.flatnonzero(tx.valid)
        area = regions.area[rows]
        scale = np.where(area > 0, 1.0 / (np.pi * np.maximum(area, 1e-300)), 0.0)
        film = Film.zeros(len(rows))
        idx = np.arange(len(rows))
        for b in range(len(per)):
            if per[b] > 0:
                film.add(idx, sums[b, rows] * (scale / per[b])[:, None])
        films.append(film)
    return films


class LightBake(Integrator):
    """``--method light``: light tracing, ``samples`` photons per valid texel; the few texels
    whose footprint is no area (`TexelRegions.point`) get ``samples`` paths of the path
    tracer instead (the same quantity, see `light_trace`)."""

    def integrate(self, ctx: Context) -> Integrated:
        cfg, stages = ctx.cfg, ctx.stages
        texels = sum(int(tx.valid.sum()) for tx in ctx.texel_sets)
        photons = int(cfg.samples) * texels
        done = [0]

        def tick(n):
            done[0] += n
            stages.tick(done[0] / max(photons, 1))

        rays0 = ctx.accel.rays_traced
        sums, per, regions, _ = photon_sums(ctx.scene, ctx.atlas, ctx.accel, ctx.lights, ctx.env,
                                            ctx.texel_sets, photons, int(cfg.seed), int(cfg.max_bounces),
                                            cancel=stages.cancel, tick=tick)
        films = texel_films(sums, per, regions, ctx.texel_sets)
        pathed = path_point_texels(ctx, regions, films)
        atlases = [film_atlas(tx, film, cfg.dilate) for tx, film in zip(ctx.texel_sets, films)]
        return Integrated(atlases, rays=ctx.accel.rays_traced - rays0,
                          stats={"photons": photons, "photon_batches": BATCHES, "path_traced_texels": pathed})


def path_point_texels(ctx: Context, regions, films, samples: int | None = None) -> int:
    """Fill the rows of ``films`` (per atlas, valid texels) that are `TexelRegions.point` with
    the path tracer's estimate (``samples`` paths each, default the bake's); returns how many."""
    from ..raster import TexelJitter
    from .fast_path import FastPathIntegrator
    from .path import PathSettings
    from .path_bake import texel_points

    cfg = ctx.cfg
    integ = jitter = None
    ps = PathSettings(samples=int(samples or cfg.samples), bounces=cfg.max_bounces, seed=cfg.seed + 0x11E7)
    count = 0
    for i, (tx, film) in enumerate(zip(ctx.texel_sets, films)):
        valid = np.flatnonzero(tx.valid)
        sub = np.flatnonzero(regions.point[regions.offset[i] + valid])
        if not sub.size:
            continue
        if integ is None:
            integ = FastPathIntegrator(ctx.scene, ctx.accel, ctx.lights, ctx.env)
            jitter = TexelJitter(ctx.scene, ctx.atlas, ctx.accel.geo_normals, ctx.accel.extent)
        _, keys, points = texel_points(jitter, i, tx)
        f = integ.render(len(sub), keys[sub], lambda t, jit, points=points, sub=sub: points(sub[t], jit), ps,
                         cancel=ctx.stages.cancel)
        film.sum[sub], film.sum_sq[sub], film.count[sub] = f.sum, f.sum_sq, f.count
        count += int(sub.size)
    return count
