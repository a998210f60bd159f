"""Ambient occlusion as a bake's integrator (``--pass ao``, registered as ``ao``): per texel the
cosine-weighted fraction of the hemisphere about the shading normal that no geometry closes
within ``ao_distance``, as Cycles' AO bake computes it (``integrate_surface_ao``: a cosine
direction about N, one that points below the geometric surface counts as occluded, an occlusion
ray of length ``distance``). Grey, in all three channels, into the same atlases as the lighting.

Samples are Owen-scrambled Sobol points (texel jitter 2 dims, direction 2 dims), shifted per
texel by a hash of its key (Cranley-Patterson), so the same seed gives the same bytes whatever
the threads. Lights and materials play no part; transparency is not modelled (every triangle
occludes).
"""

from __future__ import annotations

from functools import partial

import numpy as np

from ..stages import AtlasResult, Context, Integrated, Integrator, atlas_image

BATCH = 1 << 18  # rays per batch (texels x samples)
STREAM = 0xA0  # the hash stream of the per-texel shifts


def ao_film(jitter, accel, tx, keys: np.ndarray, rows: np.ndarray, samples: int, distance: float,
            seed: int, cancel=None, tick=None):
    """The AO film of texels ``rows`` of ``tx`` (a raster.Texels): a film.Film (len(rows) rows)
    whose mean is the unoccluded fraction (RGB alike) and whose variance is its sample variance.

    jitter: raster.TexelJitter; accel: accel.Accel; keys (len(rows),) int64 per-texel keys."""
    from ..errors import Cancelled
    from ..film import Film
    from ..sampling import hash_uniform, orthonormal_basis, sample_cosine_hemisphere, sobol_table

    n = len(rows)
    film = Film.zeros(n)
    table = sobol_table(samples, 4, seed)
    shift = hash_uniform(keys, STREAM + seed, 4)
    per = max(1, BATCH // max(samples, 1))
    for a in range(0, n, per):
        if cancel is not None and cancel():
            raise Cancelled("cancelled", fix="earlier outputs are unchanged")
        b = min(n, a + per)
        t = np.repeat(np.arange(a, b), samples)
        u = (table[np.tile(np.arange(samples), b - a)] + shift[t]) % 1.0
        pos, nrm, _ = jitter.points(tx, rows[t], u[:, :2])
        ng = tx.geo_normal[rows[t]].astype(np.float64)
        # the geometric normal on the shading normal's side (Cycles flips Ng to face N)
        ng = np.where((np.einsum("ij,ij->i", ng, nrm) < 0)[:, None], -ng, ng)
        s, tt = orthonormal_basis(nrm)
        loc = sample_cosine_hemisphere(u[:, 2:])
        d = loc[:, :1] * s + loc[:, 1:2] * tt + loc[:, 2:] * nrm
        up = np.einsum("ij,ij->i", d, ng) > 0
        org = accel.offset_origins(pos, ng, d)
        open_ = np.zeros(len(t), bool)
        if up.any():
            open_[up] = ~accel.occluded(org[up], d[up].astype(np.float32),
                                        np.full(int(up.sum()), distance, np.float32))
        film.add(t, np.repeat(open_.astype(np.float64)[:, None], 3, axis=1))
        if tick is not None:
            tick(len(t))
    return film


class AOBake(Integrator):
    """``--pass ao``: `ao_film` on every valid texel of every atlas, ``samples`` rays each."""

    def integrate(self, ctx: Context) -> Integrated:
        from ..raster import TexelJitter

        cfg, stages = ctx.cfg, ctx.stages
        jitter = TexelJitter(ctx.scene, ctx.atlas, ctx.accel.geo_normals, ctx.accel.extent)
        total = sum(int(tx.valid.sum()) for tx in ctx.texel_sets) * cfg.samples
        done = [0]
        rays0 = ctx.accel.rays_traced

        def tick(k):
            done[0] += k
            stages.tick(done[0] / max(total, 1))

        atlases = []
        for i, tx in enumerate(ctx.texel_sets):
            rows = np.flatnonzero(tx.valid)
            keys = (np.int64(i) << np.int64(32)) + tx.pixel[rows].astype(np.int64)
            film = ao_film(jitter, ctx.accel, tx, keys, rows, int(cfg.samples), float(cfg.ao_distance),
                           int(cfg.seed), cancel=stages.cancel, tick=tick)
            image = atlas_image(tx, film.mean(), cfg.dilate)
            variance = atlas_image(tx, film.variance_of_mean())
            atlases.append(AtlasResult(image=image, variance=variance, film=film,
                                       denoise=partial(_denoise, tx, image, variance, cfg.dilate)))
        return Integrated(atlases, rays=ctx.accel.rays_traced - rays0,
                          manifest={"pass": "ao", "ao_distance": float(cfg.ao_distance)})


def _denoise(tx, image, variance, rings):
    """The AO atlas through the same lightmap filter as the lighting (one part: AO has no
    direct / indirect split), clipped to [0, 1]."""
    from ..denoise import denoise_atlas

    return np.clip(denoise_atlas(image, tx.valid_mask(), variance, rings), 0.0, 1.0)
