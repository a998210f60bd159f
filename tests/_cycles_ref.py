"""Helpers for the comparisons of baker against Cycles' Diffuse bake on the same UVs (no tests
here): which texels to compare, per-object and per-region statistics, and a small receiver
scene built with bpy for one-light tests.

Compared texels: valid (not buried), not moved by the leak guard, centre inside a triangle and
fully covered -- the texels Cycles' rasteriser bakes the same way -- and optionally not within
two texel widths of an emissive triangle (there the irradiance changes by orders of magnitude
inside one texel and both estimators are heavy-tailed, which says nothing about bias).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from baker.color import LUMA
from baker.validate import compared_texels as _validator_compared

EMITTER_GAP_TEXELS = 5


def compared_texels(res, atlas: int = 0, emitter_gap: bool = True) -> np.ndarray:
    """(N,) bool over ``res.texels[atlas]``: the validator's rule
    (`baker.validate.compared_texels`) with a wider gap: the texels both bakes treat the same
    way, and (``emitter_gap``) at least EMITTER_GAP_TEXELS texel widths from every emitting
    object's bounding box. Next to an emitter the irradiance changes by orders of magnitude
    inside one texel, so the two bakers' sub-texel sampling decides the texel mean: on the
    Cornell ceiling, 1 cm above the light's back, baker/Cycles over the texels 2, 3, 5, 10
    widths away and beyond is +2.0, +1.2, +0.7, +0.4 % with Cycles at 512 spp (+2.2, +1.3,
    +0.7, +0.4 % at 128), i.e. the difference sits in the first few texels and is not light
    transport."""
    return _validator_compared(res.scene, res.texels[atlas], EMITTER_GAP_TEXELS if emitter_gap else 0)


def texel_values(res, ref, atlas: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(baker, cycles) luminance of every texel of ``res.texels[atlas]``."""
    tx = res.texels[atlas]
    b = res.lightmaps[atlas].reshape(-1, 3)[tx.pixel].astype(np.float64) @ LUMA
    c = ref[atlas].reshape(-1, 3)[tx.pixel].astype(np.float64) @ LUMA
    return b, c


def per_object(res, ref, atlas: int = 0, min_texels: int = 100) -> dict:
    """{object name: (bias = ratio of sums - 1, relative RMSE, texel count)}."""
    tx = res.texels[atlas]
    ok = compared_texels(res, atlas)
    b, c = texel_values(res, ref, atlas)
    obj = res.scene.tri_object[tx.triangle]
    out = {}
    for i, o in enumerate(res.scene.objects):
        m = ok & (obj == i)
        if m.sum() > min_texels and c[m].sum() > 0:
            out[o.name] = (b[m].sum() / c[m].sum() - 1.0,
                           float(np.sqrt(np.mean((b[m] - c[m]) ** 2)) / c[m].mean()), int(m.sum()))
    return out


# ----------------------------------------------------------------------------- bpy scenes

def principled(bpy, name, base=(0.8, 0.8, 0.8), emission=(0, 0, 0), strength=0.0):
    """A Principled BSDF that Cycles reduces to a Lambertian (roughness 1, specular 0)."""
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    b = m.node_tree.nodes["Principled BSDF"]
    b.inputs["Base Color"].default_value = (*base, 1.0)
    b.inputs["Roughness"].default_value = 1.0
    b.inputs["Specular IOR Level"].default_value = 0.0
    b.inputs["Emission Color"].default_value = (*emission, 1.0)
    b.inputs["Emission Strength"].default_value = strength
    return m


def receiver(bpy, cube: bool = True):
    """Empty file with a 2 x 2 m floor at z = 0 (facing +Z) and, optionally, a 0.5 m cube
    floating at (0.5, -0.5, 0.5) whose five faces look along +-X, +-Y, +Z, -Z; black world."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    grey = principled(bpy, "grey")
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    bpy.context.object.name = "Floor"
    bpy.context.object.data.materials.append(grey)
    if cube:
        bpy.ops.mesh.primitive_cube_add(size=0.5, location=(0.5, -0.5, 0.5))
        bpy.context.object.name = "Cube"
        bpy.context.object.data.materials.append(grey)
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
    bpy.context.scene.world = world
    return grey


def add_light(bpy, kind, location, rotation=(0.0, 0.0, 0.0), scale=(1, 1, 1), **props):
    data = bpy.data.lights.new(f"L_{kind.lower()}", kind)
    for k, v in props.items():
        setattr(data, k, v)
    ob = bpy.data.objects.new(data.name, data)
    ob.location, ob.rotation_euler, ob.scale = location, rotation, scale
    bpy.context.scene.collection.objects.link(ob)
    return ob


def hdri_world(bpy, name: str = "forest.exr", strength: float = 1.0,
               rotation=None):
    """Environment Texture world of one of Blender's bundled HDRIs, optionally through a
    Mapping node (Point type) with Euler ``rotation``."""
    world = bpy.context.scene.world
    nt = world.node_tree
    bg = nt.nodes["Background"]
    bg.inputs["Strength"].default_value = strength
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    folder = Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world"))
    env.image = bpy.data.images.load(str(folder / name))
    if rotation is not None:
        mapping = nt.nodes.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value = rotation
        coord = nt.nodes.new("ShaderNodeTexCoord")
        nt.links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
        nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])


def save(bpy, path: Path) -> Path:
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=False)
    return path


# ----------------------------------------------------------------------------- regions

def regions(res, centre=(0.0, 0.0), rings: int = 4, atlas: int = 0) -> dict[str, np.ndarray]:
    """Named boolean masks over the compared texels: the floor split into ``rings`` rings of
    equal texel count around ``centre`` (x, y) -- near to far -- and each face of any other
    object by the axis its normal points along (e.g. "Cube+X")."""
    tx = res.texels[atlas]
    ok = compared_texels(res, atlas)
    obj = res.scene.tri_object[tx.triangle]
    names = [o.name for o in res.scene.objects]
    out = {}
    floor = ok & (obj == names.index("Floor")) if "Floor" in names else np.zeros(len(ok), bool)
    if floor.any():
        r = np.linalg.norm(tx.position[:, :2].astype(np.float64) - np.asarray(centre), axis=1)
        edges = np.quantile(r[floor], np.linspace(0, 1, rings + 1))
        edges[-1] += 1e-6
        for k in range(rings):
            out[f"ring{k}"] = floor & (r >= edges[k]) & (r < edges[k + 1])
    n = tx.geo_normal.astype(np.float64)
    axis = np.argmax(np.abs(n), axis=1)
    sign = np.sign(n[np.arange(len(n)), axis])
    for i, name in enumerate(names):
        if name == "Floor":
            continue
        for a in range(3):
            for s, ch in ((1, "+"), (-1, "-")):
                m = ok & (obj == i) & (axis == a) & (sign == s)
                if m.sum() >= 16:
                    out[f"{name}{ch}{'XYZ'[a]}"] = m
    return out


def region_stats(res, ref, masks: dict, atlas: int = 0) -> dict[str, tuple[float, float, float, int]]:
    """{region: (ratio of sums - 1, baker mean, cycles mean, texel count)}."""
    b, c = texel_values(res, ref, atlas)
    out = {}
    for k, m in masks.items():
        cb, cc = b[m].sum(), c[m].sum()
        out[k] = (cb / cc - 1.0 if cc > 0 else (0.0 if cb == 0 else math.inf),
                  float(b[m].mean()), float(c[m].mean()), int(m.sum()))
    return out
