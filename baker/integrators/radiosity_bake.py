"""Radiosity as a bake's integrator (``--method radiosity``): every atlas at once, since light
bounces between them (`baker.integrators.radiosity`); the transport is kept for relighting."""

from __future__ import annotations

from functools import partial

from ..stages import AtlasResult, Context, Integrated, Integrator


class RadiosityBake(Integrator):
    @classmethod
    def check(cls, cfg) -> None:
        from .radiosity.settings import RadiositySettings

        RadiositySettings.from_bake(cfg)  # raises SettingsError for bad radiosity settings

    def integrate(self, ctx: Context) -> Integrated:
        from .fast_path import FastPathIntegrator
        from .radiosity import TRANSPORT_FILE, bake_radiosity

        # the first bounce is the path tracer's next-event estimate (radiosity's docstring)
        integ = FastPathIntegrator(ctx.scene, ctx.accel, ctx.lights, ctx.env)
        rad = bake_radiosity(ctx.scene, ctx.atlas, ctx.accel, ctx.lights, ctx.env, integ,
                             ctx.texel_sets, ctx.cfg, ctx.stages.say, ctx.stages.cancel)
        atlases = [AtlasResult(image=img, variance=None, film=film,
                               denoise=partial(_denoise, img, tx.valid_mask(), ctx.cfg.dilate))
                   for img, film, tx in zip(rad.images, rad.films, ctx.texel_sets)]
        saved = TRANSPORT_FILE if rad.transport is not None else None  # matrix-free: none
        return Integrated(atlases, rays=rad.rays, stats=dict(rad.stats),
                          warnings=list(rad.warnings) + _lambertian_only(ctx.scene),
                          manifest={"transport": saved}, transport=rad.transport)


def _denoise(image, filled, rings: int):
    """(H,W,3) float32: OpenImageDenoise on the image alone (its variance is not known)."""
    from ..denoise import denoise_atlas

    return denoise_atlas(image, filled, None, rings)


def _lambertian_only(scene) -> list[str]:
    """The warning for materials radiosity reads as Lambertians of their base colour (its
    patches exchange light diffusely: no gloss, metal, glass or alpha)."""
    from ..materials import is_lambertian

    used = set(scene.tri_material.tolist())
    other = [m.name for i, m in enumerate(scene.materials) if i in used and not is_lambertian(m)]
    if not other:
        return []
    return [f"radiosity treats {len(other)} material(s) as Lambertian of their base colour "
            f"({', '.join(sorted(other)[:5])}{', ...' if len(other) > 5 else ''}): their gloss, "
            "metal, glass and alpha are left out; --method path scatters them as Cycles does"]
