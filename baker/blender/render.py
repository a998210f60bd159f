"""Cycles camera renders for the validator, through the scene's cameras, with the file's own
materials: the reference (the file's lights and world, full GI) and the lightmapped scene
(lights off, black world; every baked surface writes its lightmap, read through
``LightmapUV``, to the AOV ``LIGHTMAP_AOV``).

What a lightmap can show is the diffuse part of the light a camera sees, so both images are
composed from Cycles' passes at the first surface the camera sees: the reference is
DiffCol x (DiffDir + DiffInd) + Emit, the lightmapped image DiffCol x lightmap + Emit. The
specular reflections and what is seen through glass are in neither (mode ``"diffuse"`` with
``materials="diffuse"`` reduces the materials to Diffuse BSDFs, the reference of bakes made
before baker read materials).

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
from .cycles import _reduced_material
from .cycles_setup import configure_cycles
from .extract import (BAKE_PROP, GEOMETRY_TYPES, LIGHTMAP_UV, open_blend,
                      quiet_stdout, render_visible_objects)

DEFAULT_CAMERA = "baker_default_view"
LIGHTMAP_IMAGE = "baker_validate_lightmap_{:02d}"
LIGHTMAP_AOV = "baker_lightmap"


def view_settings(blend_path) -> dict:
    """The scene's colour management: display, view transform, look, exposure, gamma."""
    bpy = open_blend(blend_path)
    return _view_settings(bpy.context.scene)


def _view_settings(sc) -> dict:
    v = sc.view_settings
    return {"display": sc.display_settings.display_device, "view": v.view_transform,
            "look": v.look, "exposure": float(v.exposure), "gamma": float(v.gamma)}


def render_cameras(blend_path, mode: str, *, lightmaps: list[str | Path] | None = None,
                   resolution: int = 256, samples: int = 128, seed: int = 0,
                   bounces: int | None = None, threads: int | None = None,
                   denoise: bool = False, progress=None, materials: str = "real") -> dict[str, np.ndarray]:
    """Render every scene camera (or one default view framing the scene) of a lightmapped
    .blend; {camera name: (H, W, 3) float32 scene-linear image}.

    mode:       ``"diffuse"``: the file's materials, lights and world, full GI with ``bounces``
                (the bake's; glossy, transmission and transparent bounces alike), the image
                DiffCol x (DiffDir + DiffInd) + Emit -- the reference; ``"lightmapped"``:
                DiffCol x lightmap (``lightmaps[atlas]``, EXR paths, bilinear, through
                ``LightmapUV``; 0 on objects not baked) + Emit; lights off, world black
    materials:  "real" or "diffuse" (``"diffuse"`` mode only: every material reduced to a
                Diffuse BSDF of its base colour plus its emission, rendered whole)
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
    passes = None
    if mode == "diffuse":
        if materials == "diffuse":
            _diffuse_materials(bpy, visible)
        else:
            passes = "diffuse"
        configure_cycles(sc, samples, seed, threads, bounces)
        if denoise and materials == "diffuse":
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
        _lightmap_aovs(bpy, visible, images)
        passes = "lightmapped"
        for ob in visible:
            if ob.type == "LIGHT":
                ob.hide_render = True
        world = bpy.data.worlds.new("baker_black_world")
        world.use_nodes = False
        world.color = (0.0, 0.0, 0.0)
        sc.world = world
        configure_cycles(sc, samples, seed, threads, 0)
    r = sc.render
    W0 = max(1, int(r.resolution_x * r.resolution_percentage / 100))
    H0 = max(1, int(r.resolution_y * r.resolution_percentage / 100))
    s = resolution / max(W0, H0)
    r.resolution_x = max(8, int(round(W0 * s)))
    r.resolution_y = max(8, int(round(H0 * s)))
    r.resolution_percentage = 100
    r.film_transparent = False
    r.use_compositing = passes is not None
    r.use_sequencer = False
    if passes is not None:
        _pass_compositor(sc, bpy.context.view_layer, passes, denoise and passes == "diffuse")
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


def _lightmap_aovs(bpy, visible, images) -> None:
    """Every baked object's materials (private copies) also write albedo-free lightmap
    values, through ``LightmapUV``, to the AOV ``LIGHTMAP_AOV``; objects not baked write 0."""
    from .cycles import real_material_copy
    from .extract import ATLAS_PROP

    copies = {}
    for ob in _geometry(visible):
        baked = (ob.type == "MESH" and LIGHTMAP_UV in ob.data.uv_layers
                 and bool(ob.get(BAKE_PROP, True)))
        atlas = int(ob.get(ATLAS_PROP, 0)) if baked else None
        if atlas is not None and not 0 <= atlas < len(images):
            raise InputError(f"atlas index {atlas} but the bake has {len(images)} atlas(es)",
                             subject=f'object "{ob.name}"', code="E-BAD-ATLAS")
        _private_slots(ob)
        for slot in ob.material_slots:
            key = (slot.material.name if slot.material is not None else None, atlas)
            if key not in copies:
                m = real_material_copy(bpy, slot.material)
                nt = m.node_tree
                aov = nt.nodes.new("ShaderNodeOutputAOV")
                aov.aov_name = LIGHTMAP_AOV
                if atlas is not None:
                    uv = nt.nodes.new("ShaderNodeUVMap")
                    uv.uv_map = LIGHTMAP_UV
                    lm = nt.nodes.new("ShaderNodeTexImage")
                    lm.image = images[atlas]
                    lm.interpolation = "Linear"
                    lm.extension = "EXTEND"
                    nt.links.new(uv.outputs["UV"], lm.inputs["Vector"])
                    nt.links.new(lm.outputs["Color"], aov.inputs["Color"])
                else:
                    aov.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
                copies[key] = m
            slot.material = copies[key]


def _pass_compositor(sc, view_layer, passes: str, denoise: bool) -> None:
    """The compositor that writes DiffCol x (DiffDir + DiffInd) + Emit (``"diffuse"``) or
    DiffCol x AOV(lightmap) + Emit (``"lightmapped"``) as the image; ``denoise``: the diffuse
    product through OpenImageDenoise (DiffCol as albedo, the Normal pass) before Emit is
    added."""
    view_layer.use_pass_diffuse_color = True
    view_layer.use_pass_emit = True
    if passes == "diffuse":
        view_layer.use_pass_diffuse_direct = True
        view_layer.use_pass_diffuse_indirect = True
        view_layer.use_pass_normal = True
    else:
        if LIGHTMAP_AOV not in [a.name for a in view_layer.aovs]:
            aov = view_layer.aovs.add()
            aov.name = LIGHTMAP_AOV
            aov.type = "COLOR"
    sc.use_nodes = True
    nt = sc.node_tree
    nt.nodes.clear()
    rl = nt.nodes.new("CompositorNodeRLayers")
    rl.scene = sc
    rl.layer = view_layer.name
    out = nt.nodes.new("CompositorNodeComposite")

    def mix(kind, a, b):
        n = nt.nodes.new("CompositorNodeMixRGB")
        n.blend_type = kind
        n.use_clamp = False
        n.inputs[0].default_value = 1.0
        nt.links.new(a, n.inputs[1])
        nt.links.new(b, n.inputs[2])
        return n.outputs[0]

    if passes == "diffuse":
        light = mix("ADD", rl.outputs["DiffDir"], rl.outputs["DiffInd"])
    else:
        light = rl.outputs[LIGHTMAP_AOV]
    diffuse = mix("MULTIPLY", rl.outputs["DiffCol"], light)
    if denoise:
        dn = nt.nodes.new("CompositorNodeDenoise")
        dn.use_hdr = True
        nt.links.new(diffuse, dn.inputs["Image"])
        nt.links.new(rl.outputs["Normal"], dn.inputs["Normal"])
        nt.links.new(rl.outputs["DiffCol"], dn.inputs["Albedo"])
        diffuse = dn.outputs["Image"]
    nt.links.new(mix("ADD", diffuse, rl.outputs["Emit"]), out.inputs["Image"])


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
