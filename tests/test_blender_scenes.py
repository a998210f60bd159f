"""Test scenes built with bpy, shared by the tests/test_blender_*.py files (no tests here)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

# Pixels of the test image, Blender order (row 0 = bottom), RGBA, exact in 8 bits.
IMAGE_BLENDER_ROWS = np.zeros((2, 4, 4), np.float32)
IMAGE_BLENDER_ROWS[..., 3] = 1.0
IMAGE_BLENDER_ROWS[0, :, 0] = 1.0  # bottom row red
IMAGE_BLENDER_ROWS[1, :, 1] = 128 / 255  # top row green (sRGB 128)
IMAGE_BLENDER_ROWS[1, 0, 2] = 1.0  # top-left also blue


def _principled(bpy, name, base=(0.8, 0.8, 0.8), emission=(0, 0, 0), strength=0.0):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    b = m.node_tree.nodes["Principled BSDF"]
    b.inputs["Base Color"].default_value = (*base, 1.0)
    b.inputs["Emission Color"].default_value = (*emission, 1.0)
    b.inputs["Emission Strength"].default_value = strength
    return m


def build_extract_scene(path: Path) -> Path:
    """Plane (image texture through a second UV map), bevelled cube (render-only modifier,
    scaled, emissive Principled), mirrored plane, Emission-shader plane, text, a render-hidden
    sphere, lights of every type and area shape, a world colour and two cameras."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene

    bpy.ops.mesh.primitive_plane_add(size=2, location=(0, 0, 0))
    plane = bpy.context.object
    plane.name = "Plane"
    me = plane.data
    other = me.uv_layers.new(name="Other")
    uv = np.empty(len(me.loops) * 2, np.float32)
    me.uv_layers["UVMap"].data.foreach_get("uv", uv)
    other.data.foreach_set("uv", uv * 0.5)
    me.uv_layers.active = me.uv_layers["UVMap"]
    img = bpy.data.images.new("test_image", 4, 2, alpha=True)
    img.pixels.foreach_set(IMAGE_BLENDER_ROWS.ravel())
    img.pack()
    mat = _principled(bpy, "textured", base=(0.3, 0.3, 0.3))
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    uvn = nt.nodes.new("ShaderNodeUVMap")
    uvn.uv_map = "Other"
    nt.links.new(uvn.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    me.materials.append(mat)

    bpy.ops.mesh.primitive_cube_add(size=1, location=(3, 0, 0))
    cube = bpy.context.object
    cube.name = "Cube"
    cube.scale = (2, 1, 1)
    bev = cube.modifiers.new("bevel", "BEVEL")
    bev.show_viewport = False  # render-only: extraction must still apply it
    cube.data.materials.append(_principled(bpy, "glow", (0.2, 0.3, 0.4), (1, 0.5, 0.25), 4.0))

    bpy.ops.mesh.primitive_plane_add(size=1, location=(0, 3, 0))
    mirrored = bpy.context.object
    mirrored.name = "Mirrored"
    mirrored.scale = (-1, 1, 1)

    bpy.ops.mesh.primitive_plane_add(size=0.5, location=(0, 0, 4))
    lamp = bpy.context.object
    lamp.name = "Lamp"
    em = bpy.data.materials.new("emit")
    em.use_nodes = True
    nt = em.node_tree
    nt.nodes.remove(nt.nodes["Principled BSDF"])
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (1.0, 0.8, 0.6, 1.0)
    e.inputs["Strength"].default_value = 5.0
    nt.links.new(e.outputs["Emission"], nt.nodes["Material Output"].inputs["Surface"])
    lamp.data.materials.append(em)

    bpy.ops.object.text_add(location=(0, -3, 0))
    bpy.context.object.name = "Text"

    bpy.ops.mesh.primitive_uv_sphere_add(location=(0, 0, -5))
    bpy.context.object.name = "Hidden"
    bpy.context.object.hide_render = True

    def light(name, kind, loc, rot=(0, 0, 0), scale=(1, 1, 1), **props):
        data = bpy.data.lights.new(name, kind)
        for k, v in props.items():
            setattr(data, k, v)
        ob = bpy.data.objects.new(name, data)
        ob.location, ob.rotation_euler, ob.scale = loc, rot, scale
        sc.collection.objects.link(ob)

    light("L_point", "POINT", (0, 0, 3), scale=(3, 3, 3), energy=100.0, color=(1, 0.5, 0.25),
          shadow_soft_size=0.2, use_soft_falloff=False)
    light("L_spot", "SPOT", (1, 2, 3), rot=(math.pi / 2, 0, 0), energy=50.0, spot_size=0.8,
          spot_blend=0.3, shadow_soft_size=0.05)
    light("L_sun", "SUN", (0, 0, 10), rot=(0.3, 0, 0), energy=3.0, angle=0.1)
    light("L_square", "AREA", (0, 0, 5), scale=(2, 2, 2), energy=200.0, shape="SQUARE", size=0.5)
    light("L_rect", "AREA", (1, 0, 5), scale=(2, 3, 1), energy=300.0, shape="RECTANGLE",
          size=1.0, size_y=2.0, spread=1.0)
    light("L_disk", "AREA", (2, 0, 5), scale=(1, 2, 1), energy=10.0, shape="DISK", size=0.5)
    light("L_ellipse", "AREA", (3, 0, 5), energy=20.0, shape="ELLIPSE", size=0.5, size_y=0.25)

    world = bpy.data.worlds.new("W")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    bg.inputs["Strength"].default_value = 2.0
    sc.world = world

    for name, fit in (("Cam_auto", "AUTO"), ("Cam_vertical", "VERTICAL")):
        cd = bpy.data.cameras.new(name)
        cd.lens, cd.sensor_width, cd.sensor_height, cd.sensor_fit = 50.0, 36.0, 24.0, fit
        co = bpy.data.objects.new(name, cd)
        co.location = (0, -10, 2)
        co.rotation_euler = (math.pi / 2, 0, 0)
        sc.collection.objects.link(co)
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 640, 480, 50
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=False)
    return path


def build_env_scene(path: Path, hdri: str = "forest.exr") -> Path:
    """A plane under an Environment Texture world (one of Blender's HDRIs) rotated by a
    Mapping node."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=1)
    world = bpy.data.worlds.new("Env")
    world.use_nodes = True
    nt = world.node_tree
    bg = nt.nodes["Background"]
    bg.inputs["Strength"].default_value = 1.5
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    folder = Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world"))
    env.image = bpy.data.images.load(str(folder / hdri))
    mapping = nt.nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, 0.5)
    coord = nt.nodes.new("ShaderNodeTexCoord")
    nt.links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    bpy.context.scene.world = world
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=False)
    return folder / hdri


def build_point_light_plane(path: Path, light_location=(0.0, 0.0, 1.0)) -> Path:
    """A 0.1 m plane at the origin facing +Z under a 1000 W point light of radius 1 mm."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=0.1)
    bpy.context.object.name = "Plane"
    data = bpy.data.lights.new("Point", "POINT")
    data.energy, data.shadow_soft_size = 1000.0, 0.001
    ob = bpy.data.objects.new("Point", data)
    ob.location = light_location
    bpy.context.scene.collection.objects.link(ob)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=False)
    return path
