"""Bidirectional path tracing as a bake's integrator (``--method bdpt``, `bdpt.BDPT`): texel
subpaths and light subpaths joined at every pair of vertices with MIS weights, light tracing
(deposits into the texels' footprint regions) as the technique with every vertex on the light
side. Each texel gets the path tracer's quantity, the mean E / pi over its footprint.

``--samples N``: N texel subpaths per valid texel, each with a light subpath of its own (which
also lands in whatever texels it reaches). The samples are traced in `bdpt.BATCHES`
independent batches; a texel's batch estimates are its film's samples, so its variance is their
spread (as light tracing's). The same seed gives the same bytes whatever ``--threads``.
"""

from __future__ import annotations

from ..stages import Context, Integrated, Integrator, film_atlas


class BDPTBake(Integrator):
    """``--method bdpt``: `bdpt.BDPT` over every atlas, ``samples`` texel subpaths per texel."""

    @staticmethod
    def settings(cfg):
        """The estimator's `bdpt.BDPTSettings` for a bake's settings (tests replace it to run
        one technique alone)."""
        from .bdpt import BDPTSettings

        return BDPTSettings(samples=int(cfg.samples), bounces=int(cfg.max_bounces), seed=int(cfg.seed))

    def integrate(self, ctx: Context) -> Integrated:
        from .bdpt import BATCHES, BDPT

        cfg, stages = ctx.cfg, ctx.stages
        settings = self.settings(cfg)
        est = BDPT(ctx.scene, ctx.accel, ctx.lights, ctx.env, ctx.atlas, ctx.texel_sets, settings)
        rays0 = ctx.accel.rays_traced
        films = est.render(cancel=stages.cancel, tick=stages.tick)
        atlases = [film_atlas(tx, film, cfg.dilate) for tx, film in zip(ctx.texel_sets, films)]
        texels = sum(int(tx.valid.sum()) for tx in ctx.texel_sets)
        return Integrated(atlases, rays=ctx.accel.rays_traced - rays0,
                          stats={"light_subpaths": int(cfg.samples) * texels,
                                 "bdpt_batches": min(BATCHES, int(cfg.samples)), "mis": "power heuristic"})
