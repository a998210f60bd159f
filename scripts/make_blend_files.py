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

REPO = Path(__file__).resolve().parents[1]
OBJECT_NAMES = ("floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox",
                "light")
CAMERA_FOV_DEG = 39.3077  # the classic Cornell box camera
CAMERA_LOCATION = (0.0, -3.94, 1.0)  # Blender coordinates: the open side faces -Y


def read_mtl(path: Path) -> dict[str, dict[str, tuple[float, float, float]]]:
    """{material: {"Kd": rgb, "Ke": rgb}} from an MTL file (only what is needed here)."""
    mats: dict[str, dict] = {}
    cur = None
    for line in path.read_text().splitlines():
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        if parts[0] == "newmtl":
            cur = mats.setdefault(parts[1], {"Kd": (0.8, 0.8, 0.8), "Ke": (0.0, 0.0, 0.0)})
        elif cur is not None and parts[0] in ("Kd", "Ke"):
            cur[parts[0]] = tuple(float(v) for v in parts[1:4])
    return mats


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


# One of the eight CC0 HDRIs shipped with Blender. city.exr is the only one without negative
# pixels (courtyard.exr has 9, down to -1.6e-4; forest.exr 826): baker refuses negative
# environment maps (E-NEGATIVE-ENVMAP) rather than clamp them silently.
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
