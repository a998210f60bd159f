"""Build the demo / test .blend files from the shared scenes, reproducibly.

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

``BAKER_SHARED`` overrides the location of the shared folder (default: ``../shared`` beside
the repository).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OBJECT_NAMES = ("floor", "ceiling", "backWall", "rightWall", "leftWall", "shortBox", "tallBox",
                "light")
CAMERA_FOV_DEG = 39.3077  # the classic Cornell box camera
CAMERA_LOCATION = (0.0, -3.94, 1.0)  # Blender coordinates: the open side faces -Y


def shared_dir() -> Path:
    env = os.environ.get("BAKER_SHARED")
    return Path(env) if env else REPO.parent / "shared"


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


def make_cornell_box(out: Path, shared: Path | None = None) -> Path:
    import bpy

    src = (shared or shared_dir()) / "scenes" / "cornell_box"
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "blend_files")
    args = ap.parse_args(argv)
    path = make_cornell_box(args.out / "cornell_box.blend")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
