"""Cycles' AO bake into the lightmap UVs: the reference for ``baker bake --pass ao``.

Drives Cycles as `baker.blender.cycles.bake_diffuse` does (same targets, reduced materials,
settings), with ``type="AO"`` and the world's AO distance set to the bake's.

Importing this module does not import bpy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import BlenderError, InputError
from .cycles import _add_target, _bake_targets, _read_image, _reduced_material, select_for_bake
from .cycles_setup import configure_cycles
from .extract import GEOMETRY_TYPES, LIGHTMAP_UV, open_blend, quiet_stdout, render_visible_objects

TARGET_IMAGE = "baker_cycles_ao_{:02d}"


def bake_ao(blend_path: str | Path, atlas_sizes: list[tuple[int, int]], *, distance: float = 10.0,
            samples: int = 64, seed: int = 0, threads: int | None = None,
            uv_layer: str = LIGHTMAP_UV) -> list[np.ndarray]:
    """Bake Cycles' AO pass of a lightmapped .blend; one (H, W, 3) float32 image per atlas
    (row 0 = top), texels in [0, 1]. ``distance``: the world's AO distance (metres)."""
    bpy = open_blend(blend_path)
    sc = bpy.context.scene
    visible = render_visible_objects(sc, bpy.context.view_layer)
    targets = _bake_targets(bpy, visible, None, uv_layer, len(atlas_sizes))
    if not targets:
        raise InputError(f"no object has a UV map named {uv_layer!r} to bake into",
                         subject=f'file "{blend_path}"', code="E-NO-LIGHTMAP-UV")
    images = []
    for i, (w, h) in enumerate(atlas_sizes):
        img = bpy.data.images.new(TARGET_IMAGE.format(i), int(w), int(h), alpha=False,
                                  float_buffer=True, is_data=True)
        img.colorspace_settings.name = "Non-Color"
        images.append(img)
    for ob in visible:
        atlas = targets.get(ob.name)
        if ob.type not in GEOMETRY_TYPES or atlas is None:
            continue
        if ob.data.users > 1:
            ob.data = ob.data.copy()
        if len(ob.material_slots) == 0:
            ob.data.materials.append(None)
        for slot in ob.material_slots:
            m = _reduced_material(bpy, slot.material)
            _add_target(m, images[atlas])
            slot.material = m
    if sc.world is None:
        sc.world = bpy.data.worlds.new("baker_ao_world")
    sc.world.light_settings.distance = float(distance)
    configure_cycles(sc, samples, seed, threads, None)
    select_for_bake(bpy, bpy.context.view_layer, targets)
    try:
        with quiet_stdout():
            result = bpy.ops.object.bake(type="AO", margin=0, use_clear=True, uv_layer=uv_layer,
                                         target="IMAGE_TEXTURES", save_mode="INTERNAL",
                                         use_selected_to_active=False)
    except RuntimeError as e:
        raise BlenderError(f"Cycles refused the AO bake ({str(e).strip()})",
                           subject=f'file "{blend_path}"', code="E-CYCLES-BAKE") from None
    if "FINISHED" not in result:
        raise BlenderError(f"Cycles did not bake (returned {sorted(result)})",
                           subject=f'file "{blend_path}"', code="E-CYCLES-BAKE")
    return [_read_image(img) for img in images]
