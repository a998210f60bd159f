"""Cycles camera renders for the validator: the diffuse scene with full GI (the reference) and
the lightmapped scene (every baked surface emits albedo x lightmap through ``LightmapUV``,
plus its own emission; no lights, black world), through the scene's cameras.

Renders are written as linear float EXR (scene-referred, no view transform) and read back as
(H, W, 3) float32 arrays, row 0 = top. `display` applies the scene's view transform (AgX,
Standard, Filmic, ...) with OpenColorIO and Blender's own OCIO config, as Blender does when
it saves a PNG.

Importing this module does not import bpy.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from ..errors import BlenderError, InputError
from .cycles import (_configure_cycles, _reduced_material, add_emission, copy_texture_node,
                     material_parts, new_node_material)
from .extract import (BAKE_PROP, GEOMETRY_TYPES, LIGHTMAP_UV, open_blend,
                      quiet_stdout, render_visible_objects)

DEFAULT_CAMERA = "baker_default_view"
LIGHTMAP_IMAGE = "baker_validate_lightmap_{:02d}"


def view_settings(blend_path) -> dict:
    """The scene's colour management: display, view transform, look, exposure, gamma."""
    bpy = open_blend(blend_path)
    return _view_settings(bpy.context.scene)


def _view_settings(sc) -> dict:
    v = sc.view_settings
    return {"display": sc.display_settings.display_device, "view": v.view_transform,
            "look": v.look, "exposure": float(v.exposure), "gamma": float(v.gamma)}


def ocio_config_path() -> Path:
    """Blender's OCIO config (``config.ocio``), the one its view transforms come from."""
    import bpy

    folder = bpy.utils.system_resource("DATAFILES", path="colormanagement")
    path = Path(folder) / "config.ocio"
    if not path.is_file():
        raise BlenderError("Blender's OCIO config is missing", subject=f'file "{path}"',
                           fix="reinstall bpy", code="E-NO-OCIO")
    return path


def display(linear: np.ndarray, settings: dict) -> np.ndarray:
    """(H, W, 3) scene-linear Rec.709 -> display-encoded values in [0, 1] through the view
    transform in ``settings`` (see `view_settings`), as Blender does when saving a PNG."""
    import PyOpenColorIO as OCIO

    cfg = OCIO.Config.CreateFromFile(str(ocio_config_path()))
    t = OCIO.DisplayViewTransform(src=OCIO.ROLE_SCENE_LINEAR, display=settings["display"],
                                  view=settings["view"])
    look = settings.get("look") or "None"
    if look != "None":
        pipe = OCIO.LegacyViewingPipeline()
        pipe.setDisplayViewTransform(t)
        pipe.setLooksOverrideEnabled(True)
        pipe.setLooksOverride(look)
        proc = pipe.getProcessor(cfg)
    else:
        proc = cfg.getProcessor(t)
    cpu = proc.getDefaultCPUProcessor()
    img = np.ascontiguousarray(np.asarray(linear, np.float32) * np.float32(2.0 ** settings.get("exposure", 0.0)))
    flat = img.reshape(-1, 3).copy()
    cpu.applyRGB(flat)
    out = np.clip(flat.reshape(img.shape), 0.0, 1.0)
    g = float(settings.get("gamma", 1.0))
    if g != 1.0 and g > 0:
        out = out ** (1.0 / g)
    return out.astype(np.float32)


def render_cameras(blend_path, mode: str, *, lightmaps: list[str | Path] | None = None,
                   resolution: int = 256, samples: int = 128, seed: int = 0,
                   bounces: int | None = None, threads: int | None = None,
                   denoise: bool = False, progress=None) -> dict[str, np.ndarray]:
    """Render every scene camera (or one default view framing the scene) of a lightmapped
    .blend; {camera name: (H, W, 3) float32 scene-linear image}.

    mode:       ``"diffuse"``: every material reduced to a Diffuse BSDF of its base colour
                (textures kept) plus its emission, the file's lights and world, full GI with
                ``bounces`` (the bake's) -- the reference; ``"lightmapped"``: every baked
                object emits albedo x lightmap (``lightmaps[atlas]``, EXR paths, bilinear,
                through ``LightmapUV``) plus its material's emission; lights off, world black
    resolution: longest image side in pixels (the scene's aspect is kept)
    samples, seed: Cycles samples per pixel (adaptive sampling off) and seed
    denoise:    run OpenImageDenoise (albedo + normal guides) on the render
    progress:   optional ``progress(fraction)``
    """
    if mode not in ("diffuse", "lightmapped"):
        raise ValueError(f"unknown mode {mode!r}")
    bpy = open_blend(blend_path)
    sc = bpy.context.scene
    view_layer = bpy.context.view_layer
    visible = render_visible_objects(sc, view_layer)
    cameras = [ob for ob in visible if ob.type == "CAMERA"]
    if not cameras:
        cameras = [_default_camera(bpy, sc, visible)]
    if mode == "diffuse":
        _diffuse_materials(bpy, visible)
        _configure_cycles(sc, samples, seed, threads, bounces)
        if denoise:
            sc.cycles.use_denoising = True
            sc.cycles.denoiser = "OPENIMAGEDENOISE"
            sc.cycles.denoising_input_passes = "RGB_ALBEDO_NORMAL"
    else:
        if not lightmaps:
            raise InputError("no lightmap images to render with", subject=f'file "{blend_path}"',
                             code="E-NO-LIGHTMAP")
        images = []
        for i, p in enumerate(lightmaps):
            with quiet_stdout():
                img = bpy.data.images.load(str(Path(p).resolve()), check_existing=False)
            img.name = LIGHTMAP_IMAGE.format(i)
            img.colorspace_settings.name = "Non-Color"
            images.append(img)
        _lightmapped_materials(bpy, visible, images)
        for ob in visible:
            if ob.type == "LIGHT":
                ob.hide_render = True
        world = bpy.data.worlds.new("baker_black_world")
        world.use_nodes = False
        world.color = (0.0, 0.0, 0.0)
        sc.world = world
        _configure_cycles(sc, samples, seed, threads, 0)
    r = sc.render
    W0 = max(1, int(r.resolution_x * r.resolution_percentage / 100))
    H0 = max(1, int(r.resolution_y * r.resolution_percentage / 100))
    s = resolution / max(W0, H0)
    r.resolution_x = max(8, int(round(W0 * s)))
    r.resolution_y = max(8, int(round(H0 * s)))
    r.resolution_percentage = 100
    r.film_transparent = False
    r.use_compositing = False
    r.use_sequencer = False
    im = r.image_settings
    im.file_format = "OPEN_EXR"
    im.color_mode = "RGB"
    im.color_depth = "32"
    im.exr_codec = "ZIP"
    from ..io import read_exr

    out = {}
    with tempfile.TemporaryDirectory(prefix="baker-render-") as tmp:
        for k, cam in enumerate(cameras):
            sc.camera = cam
            path = Path(tmp) / f"render_{k:02d}.exr"
            r.filepath = str(path)
            try:
                with quiet_stdout():
                    result = bpy.ops.render.render(write_still=True)
            except RuntimeError as e:
                raise BlenderError(f"Cycles refused the render ({str(e).strip()})",
                                   subject=f'camera "{cam.name}"', code="E-CYCLES-RENDER") from None
            if "FINISHED" not in result or not path.is_file():
                raise BlenderError(f"Cycles did not render (returned {sorted(result)})",
                                   subject=f'camera "{cam.name}"', code="E-CYCLES-RENDER")
            out[cam.name] = read_exr(path)
            if progress:
                progress((k + 1) / len(cameras))
    return out


def _geometry(visible):
    return [ob for ob in visible if ob.type in GEOMETRY_TYPES]


def _private_slots(ob):
    if ob.data.users > 1:
        ob.data = ob.data.copy()
    if len(ob.material_slots) == 0 and hasattr(ob.data, "materials"):
        ob.data.materials.append(None)


def _diffuse_materials(bpy, visible) -> None:
    reduced = {}
    for ob in _geometry(visible):
        if len(ob.material_slots) == 0 and hasattr(ob.data, "materials"):
            _private_slots(ob)
        for slot in ob.material_slots:
            key = slot.material.name if slot.material is not None else None
            if key not in reduced:
                reduced[key] = _reduced_material(bpy, slot.material)
            slot.material = reduced[key]


def _lightmapped_materials(bpy, visible, images) -> None:
    from .extract import ATLAS_PROP

    for ob in _geometry(visible):
        baked = (ob.type == "MESH" and LIGHTMAP_UV in ob.data.uv_layers
                 and bool(ob.get(BAKE_PROP, True)))
        atlas = int(ob.get(ATLAS_PROP, 0)) if baked else None
        if atlas is not None and not 0 <= atlas < len(images):
            raise InputError(f"atlas index {atlas} but the bake has {len(images)} atlas(es)",
                             subject=f'object "{ob.name}"', code="E-BAD-ATLAS")
        _private_slots(ob)
        for slot in ob.material_slots:
            slot.material = _emission_material(bpy, slot.material,
                                               images[atlas] if atlas is not None else None)


def _emission_material(bpy, mat, lightmap):
    """Emission = albedo x lightmap (through LightmapUV) + the material's own emission."""
    base, emission, img_node = material_parts(mat)
    m, nt, out = new_node_material(bpy, f"{'default' if mat is None else mat.name}.baker_lightmapped")
    shader = None
    if lightmap is not None:
        uv = nt.nodes.new("ShaderNodeUVMap")
        uv.uv_map = LIGHTMAP_UV
        lm = nt.nodes.new("ShaderNodeTexImage")
        lm.image = lightmap
        lm.interpolation = "Linear"
        lm.extension = "EXTEND"
        nt.links.new(uv.outputs["UV"], lm.inputs["Vector"])
        mul = nt.nodes.new("ShaderNodeMix")
        mul.data_type = "RGBA"
        mul.blend_type = "MULTIPLY"
        mul.inputs["Factor"].default_value = 1.0
        mul.inputs["A"].default_value = (*base, 1.0)
        if img_node is not None and img_node.image is not None:
            tex = copy_texture_node(nt, img_node)
            nt.links.new(tex.outputs["Color"], mul.inputs["A"])
        nt.links.new(lm.outputs["Color"], mul.inputs["B"])
        em = nt.nodes.new("ShaderNodeEmission")
        em.inputs["Strength"].default_value = 1.0
        nt.links.new(mul.outputs["Result"], em.inputs["Color"])
        shader = em.outputs["Emission"]
    shader = add_emission(nt, shader, emission)
    if shader is None:  # not baked, not emissive: black (it only occludes)
        em = nt.nodes.new("ShaderNodeEmission")
        em.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        shader = em.outputs["Emission"]
    nt.links.new(shader, out.inputs["Surface"])
    return m


def _default_camera(bpy, sc, visible):
    """A perspective camera looking at the render-visible geometry's bounding box from the
    front (-Y), slightly above, framing all of it."""
    import mathutils

    pts = []
    for ob in _geometry(visible):
        pts += [ob.matrix_world @ mathutils.Vector(c) for c in ob.bound_box]
    if not pts:
        raise InputError("nothing to render: the scene has no visible geometry", subject="scene",
                         code="E-NOTHING-TO-RENDER")
    lo = mathutils.Vector([min(p[i] for p in pts) for i in range(3)])
    hi = mathutils.Vector([max(p[i] for p in pts) for i in range(3)])
    centre = (lo + hi) / 2
    radius = max((hi - lo).length / 2, 1e-3)
    cam_data = bpy.data.cameras.new(DEFAULT_CAMERA)
    cam_data.lens_unit = "FOV"
    cam_data.angle = math.radians(50.0)
    cam_data.clip_end = max(100.0, 10 * radius)
    ob = bpy.data.objects.new(DEFAULT_CAMERA, cam_data)
    sc.collection.objects.link(ob)
    d = mathutils.Vector((0.35, -1.0, 0.45)).normalized()
    dist = radius / math.sin(math.radians(50.0) / 2) * 1.05
    ob.location = centre + d * dist
    ob.rotation_euler = (-d).to_track_quat("-Z", "Y").to_euler()
    return ob
