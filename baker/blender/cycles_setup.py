"""Cycles set up for every bake and render baker runs (the reference Diffuse and AO bakes, the
validator's renders, the material fallback), in one place: a leaf module importing no other
baker module, so each of those can import it. Importing it does not import bpy.
"""

from __future__ import annotations

import os

# every setting `configure_cycles` may change, as dotted paths from the scene: what a caller
# running Cycles in a user's open scene saves and puts back (`saved_settings`, `restore_settings`)
SETTINGS = (
    "render.engine", "cycles.device", "cycles.samples", "cycles.use_adaptive_sampling",
    "cycles.use_denoising", "cycles.seed", "cycles.use_animated_seed", "cycles.sample_clamp_direct",
    "cycles.sample_clamp_indirect", "cycles.max_bounces", "cycles.diffuse_bounces", "cycles.glossy_bounces",
    "cycles.transmission_bounces", "cycles.transparent_max_bounces", "cycles.caustics_reflective",
    "cycles.caustics_refractive", "cycles.blur_glossy", "render.threads_mode", "render.threads",
    "render.bake.margin", "render.bake.use_clear", "render.bake.use_selected_to_active", "render.bake.target",
    "render.bake.use_pass_color",
)


def configure_cycles(sc, samples: int, seed: int = 0, threads: int | None = None,
                     max_bounces: int | None = None) -> None:
    """Set scene ``sc`` to render and bake with Cycles on the CPU: ``samples`` per pixel or
    texel, no adaptive sampling, no denoising, no clamping (an unbiased reference), a fixed
    ``seed``, ``threads`` (None: Blender's automatic count), every bounce kind capped at
    ``max_bounces`` (None: the scene's own caps), Cycles' caustics on, bakes into the image
    textures without margin."""
    sc.render.engine = "CYCLES"
    cy = sc.cycles
    cy.device = "CPU"
    cy.samples = int(samples)
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    cy.seed = int(seed)
    cy.use_animated_seed = False
    cy.sample_clamp_direct = 0.0
    cy.sample_clamp_indirect = 0.0
    if max_bounces is not None:
        cy.max_bounces = int(max_bounces)
        cy.diffuse_bounces = int(max_bounces)
        # real materials: light through glass, off metal and past cut-outs is bounded by the
        # total alone, as baker's paths are
        cy.glossy_bounces = int(max_bounces)
        cy.transmission_bounces = int(max_bounces)
        cy.transparent_max_bounces = int(max_bounces)
    cy.caustics_reflective = True  # Cycles' defaults, stated: no path is dropped
    cy.caustics_refractive = True
    cy.blur_glossy = 0.0
    r = sc.render
    if threads is None:
        r.threads_mode = "AUTO"
    else:
        r.threads_mode = "FIXED"
        r.threads = max(1, min(int(threads), os.cpu_count() or 1, 1024))
    b = r.bake
    b.margin = 0
    b.use_clear = True
    b.use_selected_to_active = False
    b.target = "IMAGE_TEXTURES"
    b.use_pass_color = False


def saved_settings(sc) -> list[tuple[str, object]]:
    """[(path, value)] of every setting in SETTINGS, as scene ``sc`` has them now."""
    out = []
    for path in SETTINGS:
        *groups, attr = path.split(".")
        owner = sc
        for g in groups:
            owner = getattr(owner, g)
        out.append((path, getattr(owner, attr)))
    return out


def restore_settings(sc, saved: list[tuple[str, object]]) -> None:
    """Put back what `saved_settings` read."""
    for path, value in saved:
        *groups, attr = path.split(".")
        owner = sc
        for g in groups:
            owner = getattr(owner, g)
        setattr(owner, attr, value)


def select_only(view_layer, objects) -> None:
    """Select exactly ``objects`` (bpy objects; shown and made selectable), the first active,
    as Cycles' bake operator bakes the selection."""
    for ob in view_layer.objects:
        ob.select_set(False)
    for ob in objects:
        ob.hide_viewport = False
        ob.hide_select = False
        ob.hide_set(False)
        ob.select_set(True)
    view_layer.objects.active = objects[0]
