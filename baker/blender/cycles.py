"""The Cycles reference: bake Cycles' Diffuse pass (Color off) into the lightmap UVs.

The texel convention is the README's ("How to read a lightmap"): outgoing radiance = albedo x texel for a Lambertian
surface, which is exactly what Cycles' Diffuse bake gives with the Color contribution off.
Materials stay as they are (``materials="real"``, the default): light reaches a texel through
glass, off metal and past alpha cut-outs as Cycles computes it, and the texel stores what
falls on its diffuse lobe (Cycles divides the lobe's light by its colour). Where a surface has
no diffuse lobe (diffuse weight base x (1 - metallic) x (1 - transmission) x alpha of 0: a
metal, a glass pane, the clear part of a cut-out) Cycles has nothing to divide and bakes 0;
the validator does not compare those texels (`baker.validate.bake.diffuse_texels`).
``materials="diffuse"`` reduces every material to a Diffuse BSDF of its base colour (image
texture kept) plus its emission, the reference of bakes made before baker read materials.

Importing this module does not import bpy.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..errors import BlenderError, InputError, SettingsError
from .cycles_setup import configure_cycles, select_only
from .extract import (ATLAS_PROP, BAKE_PROP, DEFAULT_MATERIAL, GEOMETRY_TYPES, LIGHTMAP_UV,
                      _rgb, base_color_image_node, image_uv_map, open_blend, quiet_stdout,
                      render_visible_objects, surface_shader)

TARGET_IMAGE = "baker_cycles_{:02d}"
TARGET_NODE = "baker_bake_target"


def bake_diffuse(blend_path: str | Path, atlas_sizes: list[tuple[int, int]], *,
                 atlas_of_object: Mapping[str, int] | None = None, direct: bool = True,
                 indirect: bool = True, samples: int = 256, seed: int = 0,
                 uv_layer: str = LIGHTMAP_UV, threads: int | None = None,
                 max_bounces: int | None = None, materials: str = "real") -> list[np.ndarray]:
    """Bake Cycles' Diffuse pass of a lightmapped .blend; one (H, W, 3) float32 image per atlas
    (linear, row 0 = top, texel = irradiance / pi, the README's convention).

    atlas_sizes:     (width, height) of each atlas
    atlas_of_object: {object name: atlas index} of the objects to bake; default: every
                     render-visible mesh with ``uv_layer``, at its ``baker_lightmap_atlas``
                     property (0 if absent), skipping objects marked ``baker_bake = False``
    direct/indirect: Cycles' pass_filter contributions (at least one)
    samples, seed:   Cycles samples per texel (adaptive sampling off) and seed
    threads:         CPU threads (None: all cores)
    max_bounces:     if given, Cycles' total and diffuse bounce limits (else the file's; the
                     glossy, transmission and transparent limits follow the total)
    materials:       "real" (the file's materials) or "diffuse" (reduced, see the module)

    The input file is not modified. Raises BlenderError if Cycles refuses the bake.
    """
    if not (direct or indirect):
        raise SettingsError("bake needs direct or indirect light (or both)", subject="bake",
                            code="E-BAKE-PASS")
    if materials not in ("real", "diffuse"):
        raise SettingsError(f"materials must be 'real' or 'diffuse', got {materials!r}", subject="bake",
                            code="E-BAKE-MATERIALS")
    if samples < 1:
        raise SettingsError(f"samples must be >= 1, got {samples}", subject="bake",
                            code="E-BAKE-SAMPLES")
    sizes = [(int(w), int(h)) for w, h in atlas_sizes]
    if not sizes or min(min(s) for s in sizes) < 1:
        raise SettingsError(f"bad atlas sizes {atlas_sizes}", subject="bake", code="E-BAKE-SIZE")
    bpy = open_blend(blend_path)
    sc = bpy.context.scene
    view_layer = bpy.context.view_layer
    visible = render_visible_objects(sc, view_layer)
    targets = _bake_targets(bpy, visible, atlas_of_object, uv_layer, len(sizes))
    if not targets:
        raise InputError(f"no object has a UV map named {uv_layer!r} to bake into",
                         subject=f'file "{blend_path}"',
                         fix="write the lightmap UVs first (baker.blender.writeback)",
                         code="E-NO-LIGHTMAP-UV")

    images = []
    for i, (w, h) in enumerate(sizes):
        img = bpy.data.images.new(TARGET_IMAGE.format(i), w, h, alpha=False, float_buffer=True,
                                  is_data=True)
        img.colorspace_settings.name = "Non-Color"
        images.append(img)

    reduced: dict[str, object] = {}
    for ob in visible:
        if ob.type not in GEOMETRY_TYPES:
            continue
        atlas = targets.get(ob.name)
        if atlas is not None and ob.data.users > 1:
            ob.data = ob.data.copy()  # private mesh: its material slots may change
        if len(ob.material_slots) == 0 and hasattr(ob.data, "materials"):
            ob.data.materials.append(None)
        for slot in ob.material_slots:
            if materials == "real":
                if atlas is None:
                    continue  # left as it is (no material: Cycles' default grey diffuse)
                m = real_material_copy(bpy, slot.material)
            elif atlas is None:
                key = slot.material.name if slot.material is not None else None
                if key not in reduced:
                    reduced[key] = _reduced_material(bpy, slot.material)
                slot.material = reduced[key]
                continue
            else:
                m = _reduced_material(bpy, slot.material)
            _add_target(m, images[atlas])  # a private copy per baked object: its own target node
            slot.material = m

    configure_cycles(sc, samples, seed, threads, max_bounces)
    select_for_bake(bpy, view_layer, targets)
    passes = ({"DIRECT"} if direct else set()) | ({"INDIRECT"} if indirect else set())
    try:
        with quiet_stdout():
            result = bpy.ops.object.bake(type="DIFFUSE", pass_filter=passes, margin=0,
                                         use_clear=True, uv_layer=uv_layer,
                                         target="IMAGE_TEXTURES", save_mode="INTERNAL",
                                         use_selected_to_active=False)
    except RuntimeError as e:
        raise BlenderError(f"Cycles refused the bake ({str(e).strip()})",
                           subject=f'file "{blend_path}"',
                           fix="check that every baked object has the lightmap UV map",
                           code="E-CYCLES-BAKE") from None
    if "FINISHED" not in result:
        raise BlenderError(f"Cycles did not bake (returned {sorted(result)})",
                           subject=f'file "{blend_path}"',
                           fix="check the bake targets and UV maps", code="E-CYCLES-BAKE")
    return [_read_image(img) for img in images]


def _bake_targets(bpy, visible, atlas_of_object, uv_layer, n_atlases) -> dict[str, int]:
    """{object name: atlas} of the objects to bake."""
    if atlas_of_object is not None:
        out = {}
        for name, atlas in atlas_of_object.items():
            ob = bpy.data.objects.get(name)
            if ob is None or ob.type != "MESH":
                raise InputError("no mesh object of this name in the file",
                                 subject=f'object "{name}"', code="E-NO-OBJECT")
            if uv_layer not in ob.data.uv_layers:
                raise InputError(f"the mesh has no UV map {uv_layer!r}", subject=f'object "{name}"',
                                 fix="write the lightmap UVs first", code="E-NO-LIGHTMAP-UV")
            out[name] = int(atlas)
    else:
        out = {ob.name: int(ob.get(ATLAS_PROP, 0)) for ob in visible
               if ob.type == "MESH" and uv_layer in ob.data.uv_layers
               and bool(ob.get(BAKE_PROP, True)) and len(ob.data.polygons) > 0}
    for name, a in out.items():
        if not 0 <= a < n_atlases:
            raise InputError(f"atlas index {a} but only {n_atlases} atlas sizes given",
                             subject=f'object "{name}"', code="E-BAD-ATLAS")
    return out


def real_material_copy(bpy, mat):
    """A copy of ``mat`` to hold a bake target node; for no material, a node material of
    Cycles' default surface (a grey 0.8 Diffuse BSDF)."""
    if mat is not None and mat.use_nodes and mat.node_tree is not None:
        return mat.copy()
    base = DEFAULT_MATERIAL.base_color if mat is None else _rgb(mat.diffuse_color)
    name = f"{DEFAULT_MATERIAL.name if mat is None else mat.name}.baker_default"
    m, nt, out = new_node_material(bpy, name)
    diffuse = nt.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (*base, 1.0)
    diffuse.inputs["Roughness"].default_value = 0.0
    nt.links.new(diffuse.outputs["BSDF"], out.inputs["Surface"])
    return m


def material_parts(mat):
    """(base colour, emission colour x strength, base-colour Image Texture node or None) of a
    material as baker reads it: Principled, Diffuse or Emission shader. ``None`` gives
    Cycles' default grey."""
    base = DEFAULT_MATERIAL.base_color
    emission = (0.0, 0.0, 0.0)
    img_node = None
    if mat is not None:
        base = _rgb(mat.diffuse_color)
        shader = surface_shader(mat)
        if shader is not None:
            if shader.type == "BSDF_PRINCIPLED":
                base = _rgb(shader.inputs["Base Color"].default_value)
                s = float(shader.inputs["Emission Strength"].default_value)
                emission = tuple(c * s for c in _rgb(shader.inputs["Emission Color"].default_value))
            elif shader.type == "BSDF_DIFFUSE":
                base = _rgb(shader.inputs["Color"].default_value)
            elif shader.type == "EMISSION":
                base = (0.0, 0.0, 0.0)
                s = float(shader.inputs["Strength"].default_value)
                emission = tuple(c * s for c in _rgb(shader.inputs["Color"].default_value))
            img_node = base_color_image_node(mat)
    return base, emission, img_node


def _reduced_material(bpy, mat):
    """A new material: Diffuse BSDF of ``mat``'s base colour (its image texture and UV map
    kept) plus its emission. ``None`` gives Cycles' default grey."""
    name = f"{DEFAULT_MATERIAL.name if mat is None else mat.name}.baker_diffuse"
    base, emission, img_node = material_parts(mat)
    m, nt, out = new_node_material(bpy, name)
    diffuse = nt.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (*base, 1.0)
    diffuse.inputs["Roughness"].default_value = 0.0
    if img_node is not None and img_node.image is not None:
        tex = copy_texture_node(nt, img_node)
        nt.links.new(tex.outputs["Color"], diffuse.inputs["Color"])
    nt.links.new(add_emission(nt, diffuse.outputs["BSDF"], emission), out.inputs["Surface"])
    return m


def add_emission(nt, shader, emission):
    """The node output to render: ``shader`` (an output, or None) plus an Emission of colour
    ``emission`` at strength 1, where that colour is not black."""
    if max(emission) <= 0:
        return shader
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*emission, 1.0)
    em.inputs["Strength"].default_value = 1.0
    if shader is None:
        return em.outputs["Emission"]
    add = nt.nodes.new("ShaderNodeAddShader")
    nt.links.new(shader, add.inputs[0])
    nt.links.new(em.outputs["Emission"], add.inputs[1])
    return add.outputs["Shader"]


def new_node_material(bpy, name: str):
    """A new material with an empty node tree and its active output: (material, tree, output)."""
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    nt = m.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.target = "ALL"
    out.is_active_output = True
    return m, nt, out


def copy_texture_node(nt, img_node):
    """A new Image Texture node in node tree ``nt`` reading ``img_node``'s image the same way
    (interpolation, extension, projection) through the same UV map."""
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img_node.image
    tex.interpolation = img_node.interpolation
    tex.extension = img_node.extension
    tex.projection = img_node.projection
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = image_uv_map(img_node) or ""
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    return tex


def select_for_bake(bpy, view_layer, names) -> None:
    """Select exactly the objects ``names`` (shown, selectable; the first by name active), as
    Cycles' bake operator bakes the selection."""
    select_only(view_layer, [bpy.data.objects[n] for n in sorted(names)])


def _add_target(mat, image) -> None:
    """Add an unconnected float Image Texture node holding ``image`` as the active node."""
    nt = mat.node_tree
    node = nt.nodes.new("ShaderNodeTexImage")
    node.name = TARGET_NODE
    node.image = image
    node.interpolation = "Closest"
    for n in nt.nodes:
        n.select = False
    node.select = True
    nt.nodes.active = node


def _read_image(img) -> np.ndarray:
    w, h = (int(s) for s in img.size)
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    return np.ascontiguousarray(px.reshape(h, w, 4)[::-1, :, :3])
