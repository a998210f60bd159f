"""Build the demo / test .blend files, reproducibly, from files in the repository alone.

    python scripts/make_blend_files.py [--out DIR]

blend_files/cornell_box.blend: the original Cornell box (public-domain OBJ by Cardenas and
McGuire) imported with Blender's OBJ importer (forward -Z, up Y), one object per surface
(floor, ceiling, backWall, rightWall, leftWall, shortBox, tallBox, light), Lambertian
Principled BSDFs (Base Color = Kd, Roughness 1, Specular IOR Level 0), the light quad emitting
Ke = (17, 12, 4), a black world, a camera looking into the open side (+Y) with a 39.3 degree
field of view at 512 x 512, Cycles.

The OBJ's ``g`` lines come *after* the faces of the two boxes (so grouping by ``g`` would put
the short box into leftWall, etc.); its ``usemtl`` names are right, so the import is split by
material. Each box's "Bottom Face" duplicates its right face (a quirk of the data set); the
importer drops the exact duplicates, so each box has 5 faces.

The Cornell box's OBJ/MTL are the package's own copy (``baker/data/``, with its README).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from baker.obj import read_mtl

REPO = Path(__file__).resolve().parents[1]
OBJECT_NAMES = ("floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox",
                "light")
CAMERA_FOV_DEG = 39.3077  # the classic Cornell box camera
CAMERA_LOCATION = (0.0, -3.94, 1.0)  # Blender coordinates: the open side faces -Y


def lambertian(bpy, name: str, kd, ke=(0.0, 0.0, 0.0)):
    """A Principled BSDF that Cycles reduces to a Lambertian of colour ``kd``, emitting ``ke``."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*kd, 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Metallic"].default_value = 0.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    strength = max(ke)
    if strength > 0:
        bsdf.inputs["Emission Color"].default_value = (*(c / strength for c in ke), 1.0)
        bsdf.inputs["Emission Strength"].default_value = strength
    else:
        bsdf.inputs["Emission Strength"].default_value = 0.0
    mat.diffuse_color = (*kd, 1.0)
    return mat


def make_cornell_box(out: Path) -> Path:
    import bpy

    src = REPO / "baker" / "data"
    obj = src / "CornellBox-Original.obj"
    mtl = read_mtl(src / "CornellBox-Original.mtl")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    res = bpy.ops.wm.obj_import(filepath=str(obj), forward_axis="NEGATIVE_Z", up_axis="Y",
                                use_split_objects=False, use_split_groups=False)
    if "FINISHED" not in res:
        raise RuntimeError(f"OBJ import of {obj} failed")
    (box,) = list(bpy.context.scene.objects)
    bpy.context.view_layer.objects.active = box
    box.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.separate(type="MATERIAL")
    bpy.ops.object.mode_set(mode="OBJECT")

    new_mats = {name: lambertian(bpy, name + ".lambert", mtl[name]["Kd"], mtl[name]["Ke"])
                for name in OBJECT_NAMES}
    for ob in list(bpy.context.scene.objects):
        used = {ob.data.materials[p.material_index].name for p in ob.data.polygons}
        (name,) = used
        ob.data.materials.clear()
        ob.data.materials.append(new_mats[name])
        ob.name = name
        ob.data.name = name
    for m in list(bpy.data.materials):
        if m.users == 0:
            bpy.data.materials.remove(m)
    for m in new_mats.values():
        m.name = m.name.removesuffix(".lambert")
    names = sorted(o.name for o in bpy.context.scene.objects)
    if names != sorted(OBJECT_NAMES):
        raise RuntimeError(f"unexpected objects after the import: {names}")

    world = bpy.data.worlds.new("black")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    bg.inputs["Strength"].default_value = 0.0
    world.color = (0.0, 0.0, 0.0)
    bpy.context.scene.world = world

    cam_data = bpy.data.cameras.new("Camera")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.angle = math.radians(CAMERA_FOV_DEG)
    cam = bpy.data.objects.new("Camera", cam_data)
    cam.location = CAMERA_LOCATION
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)  # local -Z -> +Y, local +Y -> +Z
    bpy.context.scene.collection.objects.link(cam)
    bpy.context.scene.camera = cam

    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.render.resolution_x = sc.render.resolution_y = 512
    sc.render.resolution_percentage = 100
    sc.cycles.device = "CPU"
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(out), compress=False)
    return out


# ----------------------------------------------------------------------------- benchmark scenes
#
# Three more scenes for scripts/bench.py, built from code alone and
# deterministically (a seeded random.Random, meshes from explicit vertex lists or bpy.ops
# primitives with explicit sizes). Every surface is Lambertian (Principled BSDF, roughness 1,
# Specular IOR Level 0, metallic 0), which Cycles reduces to a Diffuse BSDF.


def _empty_scene(bpy):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def _box(bpy, name: str, lo, hi, mat, rot_z: float = 0.0, pivot=None):
    """An axis-aligned box object [lo, hi] (world metres; mesh data holds the real size),
    optionally turned by ``rot_z`` about the vertical axis through ``pivot`` (default its
    centre): the mesh is built around the pivot and the object placed there."""
    import mathutils

    lo, hi = mathutils.Vector(lo), mathutils.Vector(hi)
    piv = mathutils.Vector(pivot) if pivot is not None else (lo + hi) / 2
    a, b = lo - piv, hi - piv
    verts = [(x, y, z) for x in (a.x, b.x) for y in (a.y, b.y) for z in (a.z, b.z)]
    # vertex i = (x, y, z) bits (4, 2, 1); quads wound counter-clockwise seen from outside
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    ob.location = piv
    ob.rotation_euler = (0.0, 0.0, rot_z)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _cylinder(bpy, name: str, base, radius: float, depth: float, mat, vertices: int = 16,
              rot_z: float = 0.0):
    """A closed cylinder standing on ``base`` (bpy.ops primitive, flat shaded)."""
    bpy.ops.mesh.primitive_cylinder_add(vertices=vertices, radius=radius, depth=depth,
                                        location=(base[0], base[1], base[2] + depth / 2),
                                        rotation=(0.0, 0.0, rot_z))
    ob = bpy.context.active_object
    ob.name = name
    ob.data.name = name
    ob.data.materials.clear()
    ob.data.materials.append(mat)
    return ob


def _aim(ob, direction):
    """Point a light's or camera's local -Z along ``direction`` (local +Y up)."""
    import mathutils

    ob.rotation_euler = mathutils.Vector(direction).to_track_quat("-Z", "Y").to_euler()


def _camera(bpy, location, target, fov_deg: float = 60.0, res=(640, 480)):
    import mathutils

    data = bpy.data.cameras.new("Camera")
    data.sensor_fit = "HORIZONTAL"
    data.angle = math.radians(fov_deg)
    cam = bpy.data.objects.new("Camera", data)
    cam.location = location
    _aim(cam, mathutils.Vector(target) - mathutils.Vector(location))
    sc = bpy.context.scene
    sc.collection.objects.link(cam)
    sc.camera = cam
    sc.render.resolution_x, sc.render.resolution_y = res
    sc.render.resolution_percentage = 100
    return cam


def _colour_world(bpy, name: str, color, strength: float):
    world = bpy.data.worlds.new(name)
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*color, 1.0)
    bg.inputs["Strength"].default_value = strength
    world.color = tuple(color)
    bpy.context.scene.world = world
    return world


def _save(bpy, out: Path) -> Path:
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    for m in list(bpy.data.materials):
        if m.users == 0:
            bpy.data.materials.remove(m)
    for me in list(bpy.data.meshes):
        if me.users == 0:
            bpy.data.meshes.remove(me)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.unlink(missing_ok=True)  # no .blend1 backup beside it
    bpy.ops.wm.save_as_mainfile(filepath=str(out), compress=True)  # zstd: small files
    return out


ROOM = {"x": 2.5, "y": 2.0, "h": 3.0, "wall": 0.2}  # interior 5 x 4 x 3 m, 0.2 m walls
DOOR = {"x0": 0.5, "width": 0.9, "height": 2.1, "thickness": 0.04, "open_deg": 25.0}


def _quads(bpy, name: str, quads, mat, bake: bool = True):
    """One object of quads, each four (x, y, z) corners counter-clockwise seen from the side
    its normal points to. ``bake=False``: an occluder only (``baker_bake`` property)."""
    verts, faces = [], []
    for q in quads:
        faces.append(tuple(range(len(verts), len(verts) + 4)))
        verts.extend(q)
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    if not bake:
        ob["baker_bake"] = False
    return ob


def _rect(axis: str, c: float, a0: float, a1: float, b0: float, b1: float, facing: int):
    """An axis-aligned rectangle in the plane ``axis = c`` spanning [a0, a1] x [b0, b1] of the
    other two axes (in x, y, z order), its normal along +axis (facing 1) or -axis (-1)."""
    def p(a, b):
        return {"x": (c, a, b), "y": (a, c, b), "z": (a, b, c)}[axis]

    q = [p(a0, b0), p(a1, b0), p(a1, b1), p(a0, b1)]
    # (a, b) CCW gives normal +axis for x and z, -axis for y (y = z cross x)
    plus = axis != "y"
    return q if (facing > 0) == plus else q[::-1]


def make_room_door_ajar(out: Path) -> Path:
    """A closed 5 x 4 x 3 m room whose only opening is a 0.9 x 2.1 m door in the front wall
    (y = -2, facing -Y) left 25 degrees ajar, inward. Baked: the inside faces (floor, ceiling,
    four walls, the door's reveal) and the door leaf; the outside of the 0.2 m thick shell is
    one occluder-only object (``baker_bake = False``). Outside: a sun (5 W/m^2, 1 degree)
    shining in through the door and a pale blue sky (world colour, strength 1.5). Inside,
    nearly everything is indirect light through the gap."""
    import bpy

    _empty_scene(bpy)
    X, Y, H, T = ROOM["x"], ROOM["y"], ROOM["h"], ROOM["wall"]
    d0, d1, dh = DOOR["x0"], DOOR["x0"] + DOOR["width"], DOOR["height"]
    wall = lambertian(bpy, "wall", (0.8, 0.78, 0.72))
    floor = lambertian(bpy, "floor", (0.45, 0.3, 0.2))
    ceiling = lambertian(bpy, "ceiling", (0.85, 0.85, 0.85))
    door = lambertian(bpy, "door", (0.3, 0.45, 0.6))
    outside = lambertian(bpy, "outside", (0.6, 0.6, 0.6))
    _quads(bpy, "floor", [_rect("z", 0.0, -X, X, -Y, Y, +1)], floor)
    _quads(bpy, "ceiling", [_rect("z", H, -X, X, -Y, Y, -1)], ceiling)
    _quads(bpy, "backWall", [_rect("y", Y, -X, X, 0.0, H, -1)], wall)
    _quads(bpy, "leftWall", [_rect("x", -X, -Y, Y, 0.0, H, +1)], wall)
    _quads(bpy, "rightWall", [_rect("x", X, -Y, Y, 0.0, H, -1)], wall)
    _quads(bpy, "frontWall", [_rect("y", -Y, -X, d0, 0.0, H, +1),
                              _rect("y", -Y, d1, X, 0.0, H, +1),
                              _rect("y", -Y, d0, d1, dh, H, +1)], wall)
    _quads(bpy, "doorReveal", [_rect("x", d0, -Y - T, -Y, 0.0, dh, +1),
                               _rect("x", d1, -Y - T, -Y, 0.0, dh, -1),
                               _rect("z", dh, d0, d1, -Y - T, -Y, -1)], wall)
    Xo, Yo = X + T, Y + T
    _quads(bpy, "shell", [_rect("z", -T, -Xo, Xo, -Yo, Yo, -1), _rect("z", H + T, -Xo, Xo, -Yo, Yo, +1),
                          _rect("y", Yo, -Xo, Xo, -T, H + T, +1),
                          _rect("x", -Xo, -Yo, Yo, -T, H + T, -1),
                          _rect("x", Xo, -Yo, Yo, -T, H + T, +1),
                          _rect("y", -Yo, -Xo, d0, -T, H + T, -1),
                          _rect("y", -Yo, d1, Xo, -T, H + T, -1),
                          _rect("y", -Yo, d0, d1, dh, H + T, -1),
                          _rect("y", -Yo, d0, d1, -T, 0.0, -1)], outside, bake=False)
    # the door leaf, hinged on the inner face of the frame at x = d0, swung into the room
    th = DOOR["thickness"]
    _box(bpy, "door", (d0 + 0.005, -Y, 0.01), (d1 - 0.005, -Y + th, dh - 0.01), door,
         rot_z=math.radians(DOOR["open_deg"]), pivot=(d0, -Y, 0.0))

    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy = 5.0
    sun.angle = math.radians(1.0)
    sun_ob = bpy.data.objects.new("Sun", sun)
    sun_ob.location = (1.0, -6.0, 4.0)
    _aim(sun_ob, (0.15, 1.0, -0.5))  # in through the gap, onto the floor and back wall
    bpy.context.scene.collection.objects.link(sun_ob)
    _colour_world(bpy, "sky", (0.4, 0.6, 1.0), 1.5)
    _camera(bpy, (-2.2, 1.7, 1.7), (0.9, -2.0, 0.9), fov_deg=75.0)
    return _save(bpy, out)


# One of the eight CC0 HDRIs shipped with Blender, the only one without negative pixels (the
# others bake too, their few negative pixels set to 0 and reported; this one needs no repair).
HDRI = "city.exr"


def shipped_hdri(name: str = HDRI) -> Path:
    import bpy

    return Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world")) / name


def make_courtyard_hdri(out: Path) -> Path:
    """An open 14 x 14 m courtyard: floor slab, 4 m walls on three sides and half of the
    fourth (an entrance), a portico (roof slab on four pillars) along the east wall and four
    free-standing pillars; lit only by Blender's shipped ``city.exr`` HDRI (packed into the
    file, strength 1, no rotation)."""
    import bpy

    _empty_scene(bpy)
    S, T, H = 7.0, 0.3, 4.0
    stone = lambertian(bpy, "stone", (0.7, 0.66, 0.6))
    paving = lambertian(bpy, "paving", (0.5, 0.5, 0.48))
    plaster = lambertian(bpy, "plaster", (0.75, 0.55, 0.45))
    _box(bpy, "floor", (-S - T, -S - T, -T), (S + T, S + T, 0.0), paving)
    _box(bpy, "northWall", (-S - T, S, 0.0), (S + T, S + T, H), plaster)
    _box(bpy, "westWall", (-S - T, -S, 0.0), (-S, S, H), plaster)
    _box(bpy, "eastWall", (S, -S, 0.0), (S + T, S, H), plaster)
    _box(bpy, "southWall", (-S - T, -S - T, 0.0), (-1.0, -S, H), plaster)  # entrance at x > -1
    _box(bpy, "porticoRoof", (3.5, -S, 3.4), (S, S, 3.7), stone)
    for i, y in enumerate((-5.0, -1.7, 1.7, 5.0)):
        _cylinder(bpy, f"porticoPillar.{i}", (3.9, y, 0.0), 0.22, 3.4, stone)
    for i, (x, y) in enumerate(((-3.0, -2.5), (-3.0, 2.5), (0.0, -2.5), (0.0, 2.5))):
        _box(bpy, f"pillar.{i}", (x - 0.3, y - 0.3, 0.0), (x + 0.3, y + 0.3, 3.0), stone)

    img = bpy.data.images.load(str(shipped_hdri()), check_existing=False)
    img.name = HDRI
    img.pack()
    world = bpy.data.worlds.new("hdri")
    world.use_nodes = True
    nt = world.node_tree
    bg = nt.nodes["Background"]
    bg.inputs["Strength"].default_value = 1.0
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = img
    env.projection = "EQUIRECTANGULAR"
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    bpy.context.scene.world = world
    _camera(bpy, (-6.0, -6.0, 2.0), (2.0, 2.0, 1.0), fov_deg=70.0)
    return _save(bpy, out)


PROPS = {"count": 120, "seed": 5, "floor": 5.0}


def make_props_floor(out: Path) -> Path:
    """A 10 x 10 m floor slab with 120 small props (boxes and 12-sided cylinders, 0.1-0.6 m,
    placed without overlaps by a seeded random.Random), six colours; a 2 m square area light
    (800 W) 4 m up facing down and a low sun (2 W/m^2, 3 degrees); black world."""
    import random

    import bpy

    _empty_scene(bpy)
    rng = random.Random(PROPS["seed"])
    F = PROPS["floor"]
    floor = lambertian(bpy, "floor", (0.6, 0.6, 0.6))
    palette = [lambertian(bpy, f"prop.{i}", c) for i, c in enumerate(
        [(0.8, 0.2, 0.15), (0.2, 0.6, 0.25), (0.2, 0.3, 0.8), (0.85, 0.75, 0.2),
         (0.75, 0.75, 0.75), (0.5, 0.3, 0.6)])]
    _box(bpy, "floor", (-F, -F, -0.1), (F, F, 0.0), floor)
    placed: list[tuple[float, float, float]] = []
    while len(placed) < PROPS["count"]:
        r = rng.uniform(0.06, 0.3)  # footprint radius
        x, y = rng.uniform(-F + 0.4, F - 0.4), rng.uniform(-F + 0.4, F - 0.4)
        if any((x - a) ** 2 + (y - b) ** 2 < (r + c + 0.05) ** 2 for a, b, c in placed):
            continue
        i = len(placed)
        placed.append((x, y, r))
        mat = palette[rng.randrange(len(palette))]
        h = rng.uniform(0.1, 0.6)
        rot = rng.uniform(0.0, math.pi)
        if rng.random() < 0.5:
            s = r / math.sqrt(2.0)
            _box(bpy, f"box.{i:03d}", (x - s, y - s, 0.0), (x + s, y + s, h), mat, rot_z=rot)
        else:
            _cylinder(bpy, f"cylinder.{i:03d}", (x, y, 0.0), r, h, mat, vertices=12, rot_z=rot)

    area = bpy.data.lights.new("Area", "AREA")
    area.shape = "SQUARE"
    area.size = 2.0
    area.energy = 800.0
    area_ob = bpy.data.objects.new("Area", area)
    area_ob.location = (0.5, -0.5, 4.0)  # default rotation: facing down (-Z)
    bpy.context.scene.collection.objects.link(area_ob)
    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy = 2.0
    sun.angle = math.radians(3.0)
    sun_ob = bpy.data.objects.new("Sun", sun)
    sun_ob.location = (0.0, 0.0, 6.0)
    _aim(sun_ob, (0.6, 0.5, -0.45))
    bpy.context.scene.collection.objects.link(sun_ob)
    _colour_world(bpy, "black", (0.0, 0.0, 0.0), 0.0)
    _camera(bpy, (0.0, -8.0, 5.0), (0.0, 0.0, 0.0), fov_deg=60.0)
    return _save(bpy, out)


# ----------------------------------------------------------------------------- interior scenes
#
# Rooms lit mostly or only by indirect light, built as level designers build them: boxes that
# run into each other (walls 10 cm into the floor and ceiling slabs, partitions into the outer
# walls), a table whose legs are sunk into the floor. Sealed unless said otherwise. For the
# camera-view checks against Cycles (tests/test_interiors.py, scripts/check_interiors.py);
# not committed as files, built where they are used.


def _shell(bpy, lo, hi, wall, floor, ceiling, t: float = 0.2, dig: float = 0.1):
    """A sealed room of six boxes around the interior [lo, hi]: floor and ceiling slabs of
    thickness t reaching t/2 past the walls, walls of thickness t running ``dig`` into both
    slabs. Returns {name: object}."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    e, c = t / 2, 0.01
    return {
        "floor": _box(bpy, "floor", (x0 - t - e, y0 - t - e, z0 - t), (x1 + t + e, y1 + t + e, z0), floor),
        "ceiling": _box(bpy, "ceiling", (x0 - t - e, y0 - t - e, z1), (x1 + t + e, y1 + t + e, z1 + t), ceiling),
        # at each corner both walls stop 1 cm short of the other's outer face: boxes that fill
        # the corner square alike have coplanar faces there, which Cycles renders as
        # z-fighting (black where it picks the buried one)
        "westWall": _box(bpy, "westWall", (x0 - t, y0 - t + c, z0 - dig), (x0, y1 + t - c, z1 + dig), wall),
        "eastWall": _box(bpy, "eastWall", (x1, y0 - t + c, z0 - dig), (x1 + t, y1 + t - c, z1 + dig), wall),
        "northWall": _box(bpy, "northWall", (x0 - t + c, y1, z0 - dig), (x1 + t - c, y1 + t, z1 + dig), wall),
        "southWall": _box(bpy, "southWall", (x0 - t + c, y0 - t, z0 - dig), (x1 + t - c, y0, z1 + dig), wall),
    }


def _table(bpy, name: str, x0, y0, x1, y1, height: float, mat, sink: float = 0.02):
    """A table: a 4 cm top on four 6 cm legs sunk ``sink`` into the floor (z = 0)."""
    _box(bpy, f"{name}Top", (x0, y0, height - 0.04), (x1, y1, height), mat)
    for i, (x, y) in enumerate(((x0 + 0.05, y0 + 0.05), (x1 - 0.11, y0 + 0.05),
                                (x0 + 0.05, y1 - 0.11), (x1 - 0.11, y1 - 0.11))):
        _box(bpy, f"{name}Leg.{i}", (x, y, -sink), (x + 0.06, y + 0.06, height - 0.03), mat)


def _area_light(bpy, name: str, location, size: float, energy: float, direction=(0, 0, -1)):
    light = bpy.data.lights.new(name, "AREA")
    light.shape = "SQUARE"
    light.size = size
    light.energy = energy
    ob = bpy.data.objects.new(name, light)
    ob.location = location
    _aim(ob, direction)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def make_two_rooms(out: Path, opening: str = "door") -> Path:
    """Two 5 x 5 x 3 m rooms side by side (one sealed shell of overlapping boxes), a 20 cm
    partition between them running into the outer walls, floor and ceiling. The east room has a
    1 m square area light (400 W) under its ceiling; the west room gets light only through the
    partition's opening: a 0.9 x 2.1 m doorway (``opening="door"``) or a 1.6 x 0.5 m interior
    window 1.1 m up (``"window"``). A table stands in the west room; the camera looks from the
    west room's corner at the partition. Black world."""
    import bpy

    _empty_scene(bpy)
    wall = lambertian(bpy, "wall", (0.8, 0.78, 0.74))
    floor = lambertian(bpy, "floor", (0.5, 0.36, 0.24))
    ceiling = lambertian(bpy, "ceiling", (0.85, 0.85, 0.85))
    wood = lambertian(bpy, "wood", (0.55, 0.4, 0.25))
    _shell(bpy, (-5.0, -2.5, 0.0), (5.0, 2.5, 3.0), wall, floor, ceiling)
    t, dig = 0.1, 0.1  # the partition's half thickness; how far it runs into its neighbours
    if opening == "door":
        a, b, lo, hi = -0.45, 0.45, 0.0, 2.1
    elif opening == "window":
        a, b, lo, hi = -0.8, 0.8, 1.1, 1.6
    else:
        raise ValueError(opening)
    # lintel and sill fill the opening's width exactly: overlapping the partition's pieces
    # would make coplanar faces, which Cycles renders as black z-fighting stripes
    _box(bpy, "partitionSouth", (-t, -2.5 - dig, -dig), (t, a, 3.0 + dig), wall)
    _box(bpy, "partitionNorth", (-t, b, -dig), (t, 2.5 + dig, 3.0 + dig), wall)
    _box(bpy, "lintel", (-t, a, hi), (t, b, 3.0 + dig), wall)
    if lo > 0:
        _box(bpy, "sill", (-t, a, -dig), (t, b, lo), wall)
    _table(bpy, "table", -3.4, -0.9, -1.8, 0.3, 0.75, wood)
    _area_light(bpy, "Light", (2.5, 0.0, 2.9), 1.0, 400.0)
    _colour_world(bpy, "black", (0.0, 0.0, 0.0), 0.0)
    _camera(bpy, (-4.7, -2.2, 1.7), (0.0, 0.6, 0.9), fov_deg=70.0, res=(320, 240))
    return _save(bpy, out)


def make_window_room(out: Path) -> Path:
    """A 6 x 5 x 2.8 m room of overlapping boxes with a 2 x 0.6 m window slot in its south
    wall, 1.2 m up: a low sun (4 W/m^2, 2 degrees) shines in through it onto the floor, and a
    pale sky (strength 1) fills it; a ground slab outside. A table by the east wall; the camera
    looks from the window side at the back (north) wall and floor."""
    import bpy

    _empty_scene(bpy)
    wall = lambertian(bpy, "wall", (0.75, 0.75, 0.72))
    floor = lambertian(bpy, "floor", (0.45, 0.42, 0.4))
    ceiling = lambertian(bpy, "ceiling", (0.85, 0.85, 0.85))
    wood = lambertian(bpy, "wood", (0.6, 0.42, 0.28))
    ground = lambertian(bpy, "ground", (0.3, 0.3, 0.28))
    parts = _shell(bpy, (-3.0, -2.5, 0.0), (3.0, 2.5, 2.8), wall, floor, ceiling)
    bpy.data.objects.remove(parts["southWall"])
    x0, x1, z0, z1, dig = -1.0, 1.0, 1.2, 1.8, 0.1
    _box(bpy, "southWallWest", (-3.19, -2.7, -dig), (x0, -2.5, 2.8 + dig), wall)  # as _shell's
    _box(bpy, "southWallEast", (x1, -2.7, -dig), (3.19, -2.5, 2.8 + dig), wall)
    _box(bpy, "belowWindow", (x0, -2.7, -dig), (x1, -2.5, z0), wall)  # no coplanar overlaps
    _box(bpy, "aboveWindow", (x0, -2.7, z1), (x1, -2.5, 2.8 + dig), wall)
    _box(bpy, "ground", (-15.0, -15.0, -0.4), (15.0, 15.0, -0.2), ground)
    _table(bpy, "table", 1.4, -0.6, 2.6, 0.8, 0.75, wood)
    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy = 4.0
    sun.angle = math.radians(2.0)
    sun_ob = bpy.data.objects.new("Sun", sun)
    sun_ob.location = (0.0, -6.0, 4.0)
    _aim(sun_ob, (0.2, 1.0, -0.55))
    bpy.context.scene.collection.objects.link(sun_ob)
    _colour_world(bpy, "sky", (0.55, 0.7, 1.0), 1.0)
    _camera(bpy, (-2.6, -2.2, 1.6), (0.8, 2.5, 0.7), fov_deg=75.0, res=(320, 240))
    return _save(bpy, out)


def make_uplit_room(out: Path) -> Path:
    """A 6 x 6 x 3 m room of overlapping boxes with a pillar running from floor slab to
    ceiling slab and a low wall across one corner; lit only by an upward spot light (600 W,
    70 degree cone) whose light reaches walls and floor by bouncing off the ceiling. A table
    sunk 2 cm into the floor; black world."""
    import bpy

    _empty_scene(bpy)
    wall = lambertian(bpy, "wall", (0.7, 0.72, 0.78))
    floor = lambertian(bpy, "floor", (0.55, 0.5, 0.42))
    ceiling = lambertian(bpy, "ceiling", (0.85, 0.85, 0.85))
    wood = lambertian(bpy, "wood", (0.5, 0.3, 0.2))
    _shell(bpy, (-3.0, -3.0, 0.0), (3.0, 3.0, 3.0), wall, floor, ceiling)
    _box(bpy, "pillar", (0.8, 0.8, -0.1), (1.2, 1.2, 3.1), wall)
    _box(bpy, "lowWall", (-3.1, 1.5, -0.05), (-1.0, 1.65, 1.2), wall)
    _table(bpy, "table", -1.6, -1.8, -0.2, -0.8, 0.75, wood)
    spot = bpy.data.lights.new("Uplight", "SPOT")
    spot.energy = 600.0
    spot.spot_size = math.radians(70.0)
    spot.spot_blend = 0.3
    spot_ob = bpy.data.objects.new("Uplight", spot)
    spot_ob.location = (0.0, 0.0, 1.0)
    _aim(spot_ob, (0.0, 0.0, 1.0))
    bpy.context.scene.collection.objects.link(spot_ob)
    _colour_world(bpy, "black", (0.0, 0.0, 0.0), 0.0)
    _camera(bpy, (-2.7, -2.7, 1.7), (1.5, 1.5, 0.8), fov_deg=75.0, res=(320, 240))
    return _save(bpy, out)


INTERIORS = {
    "two_rooms_door": make_two_rooms,
    "two_rooms_window": lambda out: make_two_rooms(out, opening="window"),
    "window_room": make_window_room,
    "uplit_room": make_uplit_room,
}


# ----------------------------------------------------------------------------- materials, instances
# Scenes for issue 15: real materials (glass, gloss, metal, alpha cut-outs, node trees only
# Cycles can read) and instances (linked duplicates, a collection instance, a geometry-nodes
# scatter, a mirror). Small, so that tests build them in a temporary folder in seconds.

def principled(bpy, name: str, **inputs):
    """A Principled BSDF material; ``inputs`` by Blender 4.5 input name with spaces as
    underscores (``Base_Color=(r, g, b)``: alpha 1 is added to colours)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    for k, v in inputs.items():
        sock = bsdf.inputs[k.replace("_", " ")]
        sock.default_value = (*v, 1.0) if sock.type == "RGBA" else v
    return mat


GLASS_ROOM = {"size": 2.0, "window": (-0.5, 0.5, 0.6, 1.4), "pane": 0.01, "sky": 4.0}


def make_glass_room(out: Path) -> Path:
    """A closed 2 x 2 x 2 m room (inward faces, floor at z = 0) whose only opening, a 1 x 0.8 m
    window in the south wall (y = -1), is glazed with a 1 cm glass pane (Principled,
    Transmission 1, IOR 1.5, roughness 0); a glossy floor (roughness 0.2), a metal sphere
    (metallic 1, roughness 0.3) and a white sky (strength ``sky``) outside. The floor carries a
    ``LightmapUV`` layer (its x, y mapped to [0, 1]) so Cycles can bake it directly."""
    import bpy

    _empty_scene(bpy)
    h, (x0, x1, z0, z1), t = GLASS_ROOM["size"] / 2, GLASS_ROOM["window"], GLASS_ROOM["pane"]
    wall = principled(bpy, "wall", Base_Color=(0.7, 0.7, 0.7), Roughness=1.0, Specular_IOR_Level=0.0)
    floor_m = principled(bpy, "glossy_floor", Base_Color=(0.5, 0.4, 0.3), Roughness=0.2)
    metal = principled(bpy, "metal", Base_Color=(0.9, 0.6, 0.3), Metallic=1.0, Roughness=0.3)
    glass = principled(bpy, "glass", Base_Color=(1.0, 1.0, 1.0), Transmission_Weight=1.0,
                       Roughness=0.0, IOR=1.5)
    floor = _quads(bpy, "floor", [_rect("z", 0.0, -h, h, -h, h, 1)], floor_m)
    lm = floor.data.uv_layers.new(name="LightmapUV")
    for loop in floor.data.loops:
        x, y, _ = floor.data.vertices[loop.vertex_index].co
        lm.data[loop.index].uv = ((x + h) / (2 * h), (y + h) / (2 * h))
    _quads(bpy, "ceiling", [_rect("z", 2 * h, -h, h, -h, h, -1)], wall)
    _quads(bpy, "walls", [_rect("x", -h, -h, h, 0, 2 * h, 1), _rect("x", h, -h, h, 0, 2 * h, -1),
                          _rect("y", h, -h, h, 0, 2 * h, -1),
                          # the south wall around the window
                          _rect("y", -h, -h, x0, 0, 2 * h, 1), _rect("y", -h, x1, h, 0, 2 * h, 1),
                          _rect("y", -h, x0, x1, 0, z0, 1), _rect("y", -h, x0, x1, z1, 2 * h, 1)], wall)
    _box(bpy, "pane", (x0, -h - t / 2, z0), (x1, -h + t / 2, z1), glass)
    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12, radius=0.3, location=(0.4, 0.3, 0.3))
    ball = bpy.context.active_object
    ball.name = "metal_sphere"
    ball.data.materials.append(metal)
    bpy.ops.object.shade_smooth()
    _colour_world(bpy, "sky", (1.0, 1.0, 1.0), GLASS_ROOM["sky"])
    _camera(bpy, (0.0, 0.9, 1.5), (0.0, -0.6, 0.5), fov_deg=80.0, res=(64, 48))
    return _save(bpy, out)


def _packed_image(bpy, name: str, rgba):
    """A float image packed into the .blend from an (H, W, 4) array (row 0 = bottom, as
    Blender stores pixels)."""
    import numpy as np

    a = np.asarray(rgba, np.float32)
    img = bpy.data.images.new(name, a.shape[1], a.shape[0], alpha=True, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(a.reshape(-1))
    img.pack()
    return img


CUTOUT = {"stripes": 4, "size": 8}


def cutout_alpha():
    """(size, size) float32 alpha of the fence image, row 0 = top: vertical bars, the left
    half of each of ``stripes`` periods opaque."""
    import numpy as np

    n, k = CUTOUT["size"], CUTOUT["stripes"]
    col = ((np.arange(n) * k // n) * 0 + (np.arange(n) % (n // k) < n // (2 * k))).astype(np.float32)
    return np.repeat(col[None, :], n, axis=0)


def make_cutout_fence(out: Path) -> Path:
    """A ground plane under a sun, a 'fence' plane standing on it whose Principled Alpha is an
    image's alpha (bars, `cutout_alpha`), and 'leaves', a plane whose Mix Shader mixes a
    Transparent BSDF (factor 0) with a green Principled (factor 1) by the same image's alpha."""
    import bpy
    import numpy as np

    _empty_scene(bpy)
    a = cutout_alpha()
    rgba = np.zeros(a.shape + (4,), np.float32)
    rgba[..., 0], rgba[..., 1], rgba[..., 2], rgba[..., 3] = 0.6, 0.5, 0.3, a
    img = _packed_image(bpy, "bars", rgba[::-1])
    ground = principled(bpy, "ground", Base_Color=(0.5, 0.5, 0.5), Roughness=1.0, Specular_IOR_Level=0.0)
    _quads(bpy, "ground", [_rect("z", 0.0, -2, 2, -2, 2, 1)], ground)
    fence_m = principled(bpy, "fence", Roughness=1.0, Specular_IOR_Level=0.0)
    nt = fence_m.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Closest"
    bsdf = nt.nodes["Principled BSDF"]
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    nt.links.new(tex.outputs["Alpha"], bsdf.inputs["Alpha"])
    fence = _quads(bpy, "fence", [_rect("y", 0.0, -1, 1, 0, 2, -1)], fence_m)
    fence.data.uv_layers.new(name="UVMap")
    leaves_m = bpy.data.materials.new("leaves")
    leaves_m.use_nodes = True
    nt = leaves_m.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.1, 0.5, 0.1, 1.0)
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    mix = nt.nodes.new("ShaderNodeMixShader")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Closest"
    nt.links.new(tex.outputs["Alpha"], mix.inputs[0])
    nt.links.new(tr.outputs[0], mix.inputs[1])
    nt.links.new(bsdf.outputs[0], mix.inputs[2])
    nt.links.new(mix.outputs[0], nt.nodes["Material Output"].inputs["Surface"])
    leaves = _quads(bpy, "leaves", [_rect("x", 1.5, -1, 1, 0, 2, -1)], leaves_m)
    leaves.data.uv_layers.new(name="UVMap")
    for ob in (fence, leaves):  # the UV square over the quad: corner k -> (u, v) of corner k
        for loop, uv in zip(ob.data.loops, ((0, 0), (1, 0), (1, 1), (0, 1))):
            ob.data.uv_layers["UVMap"].data[loop.index].uv = uv
    sun = bpy.data.lights.new("sun", "SUN")
    sun.energy = 3.0
    sun_ob = bpy.data.objects.new("sun", sun)
    _aim(sun_ob, (0.3, 0.5, -1.0))
    bpy.context.scene.collection.objects.link(sun_ob)
    _colour_world(bpy, "black", (0.0, 0.0, 0.0), 0.0)
    return _save(bpy, out)


PROCEDURAL = {"checker_scale": 4.0, "colors": ((0.8, 0.1, 0.1), (0.1, 0.1, 0.8)),
              "tint": (0.5, 0.8, 0.25), "tint_factor": 0.5,
              "vertex_colors": ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1))}


def make_procedural(out: Path) -> Path:
    """Materials only Cycles can read, each on a unit quad with a UV map over [0, 1]^2:
    'checker' (Base Color from a Checker Texture through the UV map, Roughness from a Noise
    Texture), 'tinted' (Base Color = a constant colour through a Math-style Mix node,
    Multiply by ``tint_factor``), 'painted' (Base Color from a Color Attribute of the four
    ``vertex_colors``) and 'glow' (Emission Strength from a Value node, 2)."""
    import bpy

    _empty_scene(bpy)
    P = PROCEDURAL

    def quad(name, x, mat):
        ob = _quads(bpy, name, [_rect("z", 0.0, x, x + 1, 0, 1, 1)], mat)
        uv = ob.data.uv_layers.new(name="UVMap")
        for loop in ob.data.loops:
            co = ob.data.vertices[loop.vertex_index].co
            uv.data[loop.index].uv = (co.x - x, co.y)
        return ob

    m = principled(bpy, "checker", Specular_IOR_Level=0.5)
    nt = m.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    ch = nt.nodes.new("ShaderNodeTexChecker")
    ch.inputs["Scale"].default_value = P["checker_scale"]
    ch.inputs["Color1"].default_value = (*P["colors"][0], 1.0)
    ch.inputs["Color2"].default_value = (*P["colors"][1], 1.0)
    tc = nt.nodes.new("ShaderNodeTexCoord")
    nt.links.new(tc.outputs["UV"], ch.inputs["Vector"])
    nt.links.new(ch.outputs["Color"], bsdf.inputs["Base Color"])
    noise = nt.nodes.new("ShaderNodeTexNoise")
    nt.links.new(noise.outputs["Fac"], bsdf.inputs["Roughness"])
    quad("checker", 0.0, m)

    m = principled(bpy, "tinted", Roughness=1.0, Specular_IOR_Level=0.0)
    nt = m.node_tree
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    mix.inputs["Factor"].default_value = 1.0
    mix.inputs["A"].default_value = (*P["tint"], 1.0)
    mix.inputs["B"].default_value = (P["tint_factor"],) * 3 + (1.0,)
    nt.links.new(mix.outputs["Result"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    quad("tinted", 2.0, m)

    m = principled(bpy, "painted", Roughness=1.0, Specular_IOR_Level=0.0)
    nt = m.node_tree
    ca = nt.nodes.new("ShaderNodeVertexColor")
    ca.layer_name = "Col"
    nt.links.new(ca.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    ob = quad("painted", 4.0, m)
    col = ob.data.color_attributes.new("Col", "FLOAT_COLOR", "CORNER")
    for loop in ob.data.loops:
        col.data[loop.index].color = (*P["vertex_colors"][loop.vertex_index], 1.0)

    m = principled(bpy, "glow", Emission_Color=(1.0, 0.5, 0.25))
    nt = m.node_tree
    val = nt.nodes.new("ShaderNodeValue")
    val.outputs[0].default_value = 2.0
    nt.links.new(val.outputs[0], nt.nodes["Principled BSDF"].inputs["Emission Strength"])
    quad("glow", 6.0, m)
    _colour_world(bpy, "grey", (0.5, 0.5, 0.5), 1.0)
    return _save(bpy, out)


def make_instances(out: Path) -> Path:
    """Instances and modifiers: 'crate' (a 1 m cube) and 'crate_dup' (a linked duplicate at
    x = 3), 'crate_mirror' (the same mesh scaled (-1, 1, 1) at x = 6); a collection 'props'
    excluded from the view layer holding 'cone' (8 sides) and 'hidden_prop' (render-hidden),
    instanced by two empties 'props_a' (at y = 4) and 'props_b' (at y = 8, turned 90 degrees);
    'ground', a 2 x 2 m grid of 3 x 3 quads (16 vertices) whose geometry-nodes modifier puts the
    'crate' on each vertex at scale 0.1 and keeps the grid; 'beveled' (a cube with a render-only bevel),
    'ngon' (one hexagon face and two loose edges), 'hidden' (hide_render), 'curve' (a bevelled
    Bezier circle), 'excluded_thing' in an excluded collection, 'eye_hidden' and
    'viewport_off' (hidden in the viewport only) and 'custom_normals' (a quad whose corners
    all have the custom normal CUSTOM_NORMAL)."""
    import bpy

    sc = _empty_scene(bpy)
    grey = principled(bpy, "grey", Roughness=1.0, Specular_IOR_Level=0.0)
    crate = _box(bpy, "crate", (-0.5, -0.5, 0.0), (0.5, 0.5, 1.0), grey)
    dup = crate.copy()
    dup.name = "crate_dup"
    dup.location = (3.0, 0.0, 0.5)
    sc.collection.objects.link(dup)
    mirror = crate.copy()
    mirror.name = "crate_mirror"
    mirror.location = (6.0, 0.0, 0.5)
    mirror.scale = (-1.0, 1.0, 1.0)
    sc.collection.objects.link(mirror)

    props = bpy.data.collections.new("props")
    sc.collection.children.link(props)
    bpy.ops.mesh.primitive_cone_add(vertices=8, radius1=0.5, depth=1.0, location=(0, 0, 0.5))
    cone = bpy.context.active_object
    cone.name = "cone"
    cone.data.materials.append(grey)
    hp = _box(bpy, "hidden_prop", (1, 0, 0), (1.5, 0.5, 0.5), grey)
    hp.hide_render = True
    for ob in (cone, hp):
        for c in list(ob.users_collection):
            c.objects.unlink(ob)
        props.objects.link(ob)
    bpy.context.view_layer.layer_collection.children["props"].exclude = True
    for name, y, rz in (("props_a", 4.0, 0.0), ("props_b", 8.0, math.pi / 2)):
        e = bpy.data.objects.new(name, None)
        e.instance_type = "COLLECTION"
        e.instance_collection = props
        e.location = (0.0, y, 0.0)
        e.rotation_euler = (0.0, 0.0, rz)
        sc.collection.objects.link(e)

    bpy.ops.mesh.primitive_grid_add(x_subdivisions=3, y_subdivisions=3, size=2.0, location=(0, -4, 0))
    ground = bpy.context.active_object
    ground.name = "ground"
    ground.data.materials.append(grey)
    ng = bpy.data.node_groups.new("scatter", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    pts = ng.nodes.new("GeometryNodeMeshToPoints")
    iop = ng.nodes.new("GeometryNodeInstanceOnPoints")
    iop.inputs["Scale"].default_value = (0.1, 0.1, 0.1)
    oi = ng.nodes.new("GeometryNodeObjectInfo")
    oi.inputs["Object"].default_value = crate
    join = ng.nodes.new("GeometryNodeJoinGeometry")
    ng.links.new(gi.outputs[0], pts.inputs["Mesh"])
    ng.links.new(pts.outputs["Points"], iop.inputs["Points"])
    ng.links.new(oi.outputs["Geometry"], iop.inputs["Instance"])
    ng.links.new(iop.outputs["Instances"], join.inputs[0])
    ng.links.new(gi.outputs[0], join.inputs[0])
    ng.links.new(join.outputs[0], go.inputs[0])
    ground.modifiers.new("scatter", "NODES").node_group = ng

    bev = _box(bpy, "beveled", (9.5, -0.5, 0.0), (10.5, 0.5, 1.0), grey)
    md = bev.modifiers.new("bevel", "BEVEL")
    md.segments = 2
    md.show_viewport = False
    import math as _m

    hexagon = [(12 + _m.cos(k * _m.pi / 3), _m.sin(k * _m.pi / 3), 0.0) for k in range(6)]
    me = bpy.data.meshes.new("ngon")
    me.from_pydata(hexagon + [(12, 0, 1), (12, 0, 2), (13, 0, 2)], [(6, 7), (7, 8)], [tuple(range(6))])
    me.materials.append(grey)
    sc.collection.objects.link(bpy.data.objects.new("ngon", me))
    hid = _box(bpy, "hidden", (0, -8, 0), (1, -7, 1), grey)
    hid.hide_render = True
    bpy.ops.curve.primitive_bezier_circle_add(radius=0.5, location=(0, -10, 1))
    curve = bpy.context.active_object
    curve.name = "curve"
    curve.data.bevel_depth = 0.05
    excl = bpy.data.collections.new("excluded")
    sc.collection.children.link(excl)
    ex = _box(bpy, "excluded_thing", (0, 12, 0), (1, 13, 1), grey)
    for c in list(ex.users_collection):
        c.objects.unlink(ex)
    excl.objects.link(ex)
    bpy.context.view_layer.layer_collection.children["excluded"].exclude = True
    eye = _box(bpy, "eye_hidden", (3, -8, 0), (4, -7, 1), grey)
    eye.hide_set(True)  # hidden in the viewport only: Cycles renders it
    off = _box(bpy, "viewport_off", (6, -8, 0), (7, -7, 1), grey)
    off.hide_viewport = True  # disabled in viewports only: Cycles renders it
    me = bpy.data.meshes.new("custom_normals")
    me.from_pydata([(15, 0, 0), (16, 0, 0), (16, 1, 0), (15, 1, 0)], [], [(0, 1, 2, 3)])
    me.materials.append(grey)
    me.normals_split_custom_set([CUSTOM_NORMAL] * 4)
    sc.collection.objects.link(bpy.data.objects.new("custom_normals", me))
    sun = bpy.data.lights.new("sun", "SUN")
    sun_ob = bpy.data.objects.new("sun", sun)
    sc.collection.objects.link(sun_ob)
    return _save(bpy, out)


CUSTOM_NORMAL = (0.6, 0.0, 0.8)  # every corner of 'custom_normals' (a flat quad facing +z)


MATERIAL_SCENES = {
    "glass_room": make_glass_room,
    "cutout_fence": make_cutout_fence,
    "procedural": make_procedural,
}

INSTANCE_SCENES = {
    "instances": make_instances,
}


# ----------------------------------------------------------------------------- hard light (issue 17)
# Scenes where a texel's path rarely finds the light (scripts/check_hard_light.py,
# tests/test_hard_light.py): a room lit only through a slit beside a door, a room lit from a
# lamp room round the corner of an L-shaped passage, a glass ball and a mirror on a floor
# under a small light. Built from single-sided quads: every space is the inward faces of its
# box, openings are holes joined by reveals as deep as the walls, so that each scene is closed
# except where it says; what is not the lit room (corridor, passage, lamp room) is
# occluder-only (``baker_bake = False``) so that the atlas holds the room alone.
# Point lights have soft falloff off: a true sphere light, which every method models exactly.

def _holed(axis: str, c: float, a0: float, a1: float, b0: float, b1: float, facing: int, hole=None):
    """`_rect`'s rectangle with the rectangular ``hole`` (ha0, ha1, hb0, hb1) cut out: up to
    four rectangles (left, right, below, above the hole), zero-area ones left out."""
    if hole is None:
        return [_rect(axis, c, a0, a1, b0, b1, facing)]
    ha0, ha1, hb0, hb1 = hole
    parts = [(a0, ha0, b0, b1), (ha1, a1, b0, b1), (ha0, ha1, b0, hb0), (ha0, ha1, hb1, b1)]
    return [_rect(axis, c, *r, facing) for r in parts if r[1] - r[0] > 1e-9 and r[3] - r[2] > 1e-9]


def _space(lo, hi, holes=None, skip=()):
    """The six inward faces of the box [lo, hi] as quads; ``holes`` {face: hole} cuts a
    `_holed` hole into a face, ``skip`` leaves faces out (fully open). Faces: "x0", "x1",
    "y0", "y1", "z0", "z1" (the face at lo / hi of that axis); a hole is given in the face's
    other two axes, in x, y, z order."""
    holes = holes or {}
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    spans = {"x": ((y0, y1), (z0, z1)), "y": ((x0, x1), (z0, z1)), "z": ((x0, x1), (y0, y1))}
    out = []
    for axis, (c0, c1) in (("x", (x0, x1)), ("y", (y0, y1)), ("z", (z0, z1))):
        (a0, a1), (b0, b1) = spans[axis]
        for end, c, facing in (("0", c0, +1), ("1", c1, -1)):
            if axis + end not in skip:
                out += _holed(axis, c, a0, a1, b0, b1, facing, holes.get(axis + end))
    return out


def _reveal(axis: str, c0: float, c1: float, a0: float, a1: float, b0: float, b1: float):
    """The four inward side faces of a tunnel along ``axis`` from c0 to c1 whose cross-section
    is [a0, a1] x [b0, b1] (the other two axes, in x, y, z order)."""
    if axis == "x":
        return [_rect("y", a0, c0, c1, b0, b1, +1), _rect("y", a1, c0, c1, b0, b1, -1),
                _rect("z", b0, c0, c1, a0, a1, +1), _rect("z", b1, c0, c1, a0, a1, -1)]
    if axis == "y":
        return [_rect("x", a0, c0, c1, b0, b1, +1), _rect("x", a1, c0, c1, b0, b1, -1),
                _rect("z", b0, a0, a1, c0, c1, +1), _rect("z", b1, a0, a1, c0, c1, -1)]
    raise ValueError(axis)


def _room_objects(bpy, quads, floor, ceiling, wall) -> None:
    """A `_space`'s quads as three baked objects: "floor" (the lowest horizontal quads),
    "ceiling" (the highest) and "walls" (the vertical ones)."""
    flat = [q for q in quads if len({v[2] for v in q}) == 1]
    lo, hi = min(q[0][2] for q in flat), max(q[0][2] for q in flat)
    _quads(bpy, "floor", [q for q in flat if q[0][2] == lo], floor)
    _quads(bpy, "ceiling", [q for q in flat if q[0][2] == hi], ceiling)
    _quads(bpy, "walls", [q for q in quads if len({v[2] for v in q}) > 1], wall)


def _lamp(bpy, kind: str, location, energy: float, size: float):
    """A small light: ``"area"`` (square of side ``size``, facing down) or ``"point"`` (radius
    ``size``, soft falloff off)."""
    if kind == "area":
        return _area_light(bpy, "Lamp", location, size, energy)
    if kind != "point":
        raise ValueError(kind)
    light = bpy.data.lights.new("Lamp", "POINT")
    light.energy = energy
    light.shadow_soft_size = size
    light.use_soft_falloff = False
    ob = bpy.data.objects.new("Lamp", light)
    ob.location = location
    bpy.context.scene.collection.objects.link(ob)
    return ob


SLIT_DOOR = {"room": ((-1.5, 0.0, 0.0), (1.5, 3.0, 2.4)), "corridor": ((-1.5, -1.6, 0.0), (1.5, -0.2, 2.4)),
             "doorway": (-0.45, 0.45, 0.0, 2.1), "slab": (-0.12, -0.08)}


def make_slit_door(out: Path, gap: float = 0.05, lamp: str = "area") -> Path:
    """A 3 x 3 x 2.4 m room (white walls) lit only through a door slid almost shut: the room's
    south wall (20 cm thick) has a 0.9 x 2.1 m doorway, and a 4 cm door slab in the middle of
    the wall's depth covers it but for a vertical slit ``gap`` metres wide at its west side
    (``gap=0``: shut, the room sealed). Beyond is a 3 x 1.4 m corridor (occluder-only) lit by
    ``lamp``: a 0.4 m square area light under its ceiling (150 W) or a point light of radius
    5 cm (150 W). Baked: the room's inner faces, the doorway's reveal on the room's side of
    the slab and the slab's room face. Black world; the camera looks from the room's far
    corner at the door."""
    import bpy

    _empty_scene(bpy)
    (rx0, ry0, _), (rx1, ry1, rz1) = SLIT_DOOR["room"]
    (cx0, cy0, _), (cx1, cy1, cz1) = SLIT_DOOR["corridor"]
    d0, d1, _, dh = SLIT_DOOR["doorway"]
    s0, s1 = SLIT_DOOR["slab"]
    wall = lambertian(bpy, "wall", (0.8, 0.78, 0.74))
    floor = lambertian(bpy, "floor", (0.5, 0.4, 0.3))
    ceiling = lambertian(bpy, "ceiling", (0.85, 0.85, 0.85))
    door = lambertian(bpy, "door", (0.35, 0.45, 0.6))
    corridor = lambertian(bpy, "corridor", (0.7, 0.7, 0.7))
    e = d0 + gap if gap > 0 else d0 - 0.05  # the slab's west edge (shut: into the wall)
    room = _space(SLIT_DOOR["room"][0], SLIT_DOOR["room"][1], holes={"y0": (d0, d1, 0.0, dh)})
    _room_objects(bpy, room, floor, ceiling, wall)
    _quads(bpy, "reveal", _reveal("y", s1, ry0, d0, d1, 0.0, dh), wall)
    _quads(bpy, "door", [_rect("y", s1, max(e, d0), d1, 0.0, dh, +1)], door)
    # occluder only: the corridor, the reveal on its side, the slab's corridor face and edge
    hidden = _space((cx0, cy0, 0.0), (cx1, cy1, cz1), holes={"y1": (d0, d1, 0.0, dh)})
    hidden += _reveal("y", cy1, s1, d0, d1, 0.0, dh)
    hidden.append(_rect("y", s0, max(e, d0), d1, 0.0, dh, -1))
    if gap > 0:
        hidden.append(_rect("x", e, s0, s1, 0.0, dh, -1))
    _quads(bpy, "corridor", hidden, corridor, bake=False)
    if lamp == "area":
        _lamp(bpy, "area", (0.6, -1.0, cz1 - 0.05), 150.0, 0.4)
    else:
        _lamp(bpy, "point", (0.6, -1.0, 2.0), 150.0, 0.05)
    _colour_world(bpy, "black", (0.0, 0.0, 0.0), 0.0)
    _camera(bpy, (rx1 - 0.3, ry1 - 0.3, 1.6), (d0, 0.0, 0.9), fov_deg=75.0, res=(320, 240))
    return _save(bpy, out)


CORNER_ROOMS = {"room": ((-3.0, 0.0, 0.0), (0.0, 3.4, 2.4)), "doorway": (2.2, 3.0, 0.0, 2.1),
                "p2": ((0.2, 2.2, 0.0), (1.2, 3.0, 2.4)), "p1": ((1.2, 0.2, 0.0), (2.0, 3.0, 2.4)),
                "lamp_room": ((0.5, -2.5, 0.0), (3.5, 0.0, 2.4))}


def make_corner_rooms(out: Path, lamp: str = "area", closed: bool = False) -> Path:
    """A 3 x 3.4 x 2.4 m room (baked) lit from a lamp room round a corner: its east wall's
    doorway (0.8 x 2.1 m, 20 cm reveal) opens on a passage that runs 1 m east, turns, and runs
    2.8 m south to the lamp room's doorway; no straight line joins the lamp and the room, so
    its light arrives after at least one bounce in the passage. The passage and the lamp room
    are occluder-only. ``lamp``: a 0.5 m square area light under the lamp room's ceiling (500 W)
    or a point light of radius 5 cm (400 W) low in its west corner. ``closed``: a wall across
    the passage (the room sealed). Black world; the camera looks from the room's south-west
    corner at the doorway."""
    import bpy

    _empty_scene(bpy)
    c = CORNER_ROOMS
    (rx0, ry0, _), (rx1, ry1, rz1) = c["room"]
    d0, d1, _, dh = c["doorway"]
    (p2x0, _, _), (p2x1, _, _) = c["p2"]
    (p1x0, p1y0, _), (p1x1, _, _) = c["p1"]
    (_, _, _), (_, ly1, _) = c["lamp_room"]
    wall = lambertian(bpy, "wall", (0.8, 0.78, 0.74))
    floor = lambertian(bpy, "floor", (0.5, 0.4, 0.3))
    ceiling = lambertian(bpy, "ceiling", (0.85, 0.85, 0.85))
    passage = lambertian(bpy, "passage", (0.75, 0.75, 0.72))
    room = _space(c["room"][0], c["room"][1], holes={"x1": (d0, d1, 0.0, dh)})
    _room_objects(bpy, room, floor, ceiling, wall)
    _quads(bpy, "reveal", _reveal("x", rx1, p2x0, d0, d1, 0.0, dh), wall)
    hidden = _space(*c["p2"], holes={"x0": (d0, d1, 0.0, dh)}, skip=("x1",))
    hidden += _space(*c["p1"], holes={"x0": (d0, d1, 0.0, rz1), "y0": (p1x0, p1x1, 0.0, dh)})
    hidden += _reveal("y", ly1, p1y0, p1x0, p1x1, 0.0, dh)
    hidden += _space(*c["lamp_room"], holes={"y1": (p1x0, p1x1, 0.0, dh)})
    if closed:
        hidden.append(_rect("x", 0.7, d0, d1, 0.0, rz1, +1))
    _quads(bpy, "passage", hidden, passage, bake=False)
    if lamp == "area":
        _lamp(bpy, "area", (2.5, -1.5, 2.35), 500.0, 0.5)
    else:
        _lamp(bpy, "point", (0.9, -2.1, 1.0), 400.0, 0.05)
    _colour_world(bpy, "black", (0.0, 0.0, 0.0), 0.0)
    _camera(bpy, (rx0 + 0.3, ry0 + 0.3, 1.6), (rx1, 0.5 * (d0 + d1), 0.9), fov_deg=75.0, res=(320, 240))
    return _save(bpy, out)


CAUSTICS = {"floor": 1.5, "ball": ((-0.7, 0.0, 0.55), 0.25), "mirror": ((0.8, 0.0, 0.3), 0.5, 70.0),
            "lamp": (0.0, 0.0, 2.0)}


def make_caustics(out: Path, lamp: str = "area") -> Path:
    """A 3 x 3 m floor (albedo 0.7) under a small light, with a glass ball (radius 0.25 m,
    Principled Transmission 1, IOR 1.45, roughness 0, its centre 0.55 m up) that focuses the
    light into a caustic on the floor below it, and a 0.5 m square mirror (2 cm slab, metallic
    1, roughness 0) standing at 70 degrees from the floor, facing the lamp, which throws a
    patch of reflected light back onto the floor between the two. ``lamp``: a 0.25 m square
    area light (100 W) or a point light of radius 8 cm (100 W), 2 m up. Black world. Baked:
    the floor, the ball and the mirror (whose texels Cycles' Diffuse bake leaves at 0: no
    diffuse lobe, so the validator does not compare them)."""
    import bpy

    _empty_scene(bpy)
    c = CAUSTICS
    h = c["floor"]
    floor = lambertian(bpy, "floor", (0.7, 0.7, 0.7))
    glass = principled(bpy, "glass", Base_Color=(1.0, 1.0, 1.0), Transmission_Weight=1.0,
                       Roughness=0.0, IOR=1.45)
    mirror = principled(bpy, "mirror", Base_Color=(0.9, 0.9, 0.9), Metallic=1.0, Roughness=0.0)
    _quads(bpy, "floor", [_rect("z", 0.0, -h, h, -h, h, +1)], floor)
    (centre, radius) = c["ball"]
    bpy.ops.mesh.primitive_uv_sphere_add(segments=48, ring_count=24, radius=radius, location=centre)
    ball = bpy.context.active_object
    ball.name = "ball"
    ball.data.name = "ball"
    ball.data.materials.append(glass)
    bpy.ops.object.shade_smooth()
    (mc, side, tilt) = c["mirror"]
    m = _box(bpy, "mirror", (mc[0] - side / 2, mc[1] - side / 2, mc[2] - 0.01),
             (mc[0] + side / 2, mc[1] + side / 2, mc[2] + 0.01), mirror)
    m.rotation_euler = (0.0, math.radians(-tilt), 0.0)  # its top face turned towards -x, the lamp's side
    if lamp == "area":
        _lamp(bpy, "area", c["lamp"], 100.0, 0.25)
    else:
        _lamp(bpy, "point", c["lamp"], 100.0, 0.08)
    _colour_world(bpy, "black", (0.0, 0.0, 0.0), 0.0)
    _camera(bpy, (0.0, -2.6, 1.9), (0.0, 0.0, 0.2), fov_deg=60.0, res=(320, 240))
    return _save(bpy, out)


HARD_LIGHT = {
    "slit_2cm_area": lambda out: make_slit_door(out, gap=0.02, lamp="area"),
    "slit_5cm_point": lambda out: make_slit_door(out, gap=0.05, lamp="point"),
    "slit_10cm_area": lambda out: make_slit_door(out, gap=0.10, lamp="area"),
    "corner_area": lambda out: make_corner_rooms(out, lamp="area"),
    "corner_point": lambda out: make_corner_rooms(out, lamp="point"),
    "caustics_area": lambda out: make_caustics(out, lamp="area"),
    "caustics_point": lambda out: make_caustics(out, lamp="point"),
}
# the same scenes sealed (no opening), for the leak tests
HARD_LIGHT_CLOSED = {
    "slit_shut": lambda out: make_slit_door(out, gap=0.0, lamp="area"),
    "corner_closed": lambda out: make_corner_rooms(out, lamp="area", closed=True),
}


SCENES = {
    "cornell_box": make_cornell_box,
    "room_door_ajar": make_room_door_ajar,
    "courtyard_hdri": make_courtyard_hdri,
    "props_floor": make_props_floor,
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "blend_files")
    ap.add_argument("scenes", nargs="*", choices=[[]] + list(SCENES), default=[],
                    help="which files to build (default: all)")
    args = ap.parse_args(argv)
    for name in args.scenes or SCENES:
        path = SCENES[name](args.out / f"{name}.blend")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
