"""Read a .blend into a `baker.scene.Scene` through bpy.

Everything is read the way Cycles renders it: render-visible objects, modifiers with their
render settings, world space, linear colours. Importing this module does not import bpy; the
functions do, and raise ``BlenderError(code="E-NO-BPY")`` when it is missing.

Arrays are read with ``foreach_get`` into numpy, never with per-vertex Python loops.
"""

from __future__ import annotations

import contextlib
import gzip
import math
import os
import sys
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import BlenderError, InputError
from ..scene import Camera, Light, Material, Scene, World, from_objects
from .material_bake import FALLBACK_SIZE

LIGHTMAP_UV = "LightmapUV"
ATLAS_PROP = "baker_lightmap_atlas"  # object custom property: atlas index of its LightmapUV
BAKE_PROP = "baker_bake"  # object custom property: False = occluder only, no lightmap
# a "Closest" image's pixels are repeated up to this many times (and to at most this side)
CLOSEST_REPEAT, CLOSEST_MAX_SIDE = 32, 1024
DEFAULT_MATERIAL = Material("baker_default_grey", (0.8, 0.8, 0.8), specular=0.0,
                            roughness=1.0)  # Cycles' default surface: a diffuse grey
GEOMETRY_TYPES = ("MESH", "CURVE", "SURFACE", "FONT", "META")

_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_GZIP_MAGIC = b"\x1f\x8b"


# ----------------------------------------------------------------------------- entry points

def import_bpy():
    """Return the bpy module or raise BlenderError E-NO-BPY."""
    try:
        import bpy  # noqa: PLC0415
    except ImportError:
        raise BlenderError("Blender as a Python module (bpy) is not installed",
                           subject="bpy", fix="pip install 'baker[blender]'",
                           code="E-NO-BPY") from None
    return bpy


def check_blend_file(path: str | Path) -> Path:
    """Check that ``path`` exists and starts like a .blend (plain, zstd or gzip); return it.

    Raises InputError E-NO-FILE or E-NOT-BLEND. Does not need bpy.
    """
    path = Path(path)
    subject = f'file "{path}"'
    if not path.exists():
        raise InputError("file not found", subject=subject,
                         fix="check the path of the .blend file", code="E-NO-FILE")
    if not path.is_file():
        raise InputError("not a file", subject=subject, fix="give the path of a .blend file",
                         code="E-NOT-BLEND")
    not_blend = InputError("not a Blender file (no BLENDER header)", subject=subject,
                           fix="give a .blend saved by Blender", code="E-NOT-BLEND")
    with open(path, "rb") as f:
        head = f.read(16)
        if head.startswith(b"BLENDER"):
            # An uncompressed .blend ends with an ENDB block; a truncated one does not.
            size = f.seek(0, 2)
            f.seek(max(0, size - 64))
            if b"ENDB" not in f.read():
                raise InputError("the .blend file is truncated (no ENDB block at its end)",
                                 subject=subject, fix="re-save or re-copy the file",
                                 code="E-NOT-BLEND")
            return path
    if head.startswith(_ZSTD_MAGIC):
        try:
            import zstandard  # optional: Blender itself checks the rest on opening
        except ImportError:
            return path
        try:
            with open(path, "rb") as f:
                inner = zstandard.ZstdDecompressor().stream_reader(f).read(16)
        except zstandard.ZstdError:
            inner = b""
        if not inner.startswith(b"BLENDER"):
            raise not_blend
        return path
    if head.startswith(_GZIP_MAGIC):
        try:
            with gzip.open(path, "rb") as f:
                inner = f.read(16)
        except (OSError, EOFError, zlib.error):
            inner = b""
        if not inner.startswith(b"BLENDER"):
            raise not_blend
        return path
    raise not_blend


@contextlib.contextmanager
def quiet_stdout():
    """Silence what Blender's C code prints on stdout ("Read blend: ...", "Info: Saved ...",
    "Fra: ...") so the CLI's own output stays readable. BAKER_BLENDER_VERBOSE=1 keeps it."""
    if os.environ.get("BAKER_BLENDER_VERBOSE"):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.close(null)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def open_blend(path: str | Path):
    """Check ``path`` and open it in bpy with Python auto-execution disabled; return bpy."""
    path = check_blend_file(path)
    bpy = import_bpy()
    bpy.context.preferences.filepaths.use_scripts_auto_execute = False
    try:
        with quiet_stdout():
            result = bpy.ops.wm.open_mainfile(filepath=str(path.resolve()), load_ui=False,
                                              use_scripts=False)
    except RuntimeError as e:
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else "Blender refused it"
        raise InputError(f"Blender cannot read the file ({msg})", subject=f'file "{path}"',
                         fix="re-save it from Blender or re-copy it", code="E-NOT-BLEND") from None
    if "FINISHED" not in result:
        raise InputError("Blender cannot read the file", subject=f'file "{path}"',
                         fix="re-save it from Blender", code="E-NOT-BLEND")
    return bpy


def load_blend(path: str | Path, allow_external_files: bool = False) -> Scene:
    """Open a .blend and extract its active scene (see `scene_from_current`).

    The file is untrusted: its scripts never run, and an image it reads from disk must lie in
    the .blend's folder or below it, or among Blender's own data files (packed images always
    work), unless
    ``allow_external_files`` -- a path like ``//../../secret.exr`` or ``/etc/...`` is refused.

    Raises InputError E-NO-FILE / E-NOT-BLEND / E-BAD-IMAGE / E-UNSAFE-PATH, BlenderError E-NO-BPY.
    """
    open_blend(path)
    root = None if allow_external_files else Path(path).resolve().parent
    return replace(scene_from_current(image_root=root), source=str(path))


def check_image_path(bpy, image, root: Path | None) -> None:
    """InputError E-UNSAFE-PATH when ``image`` would be read from a file outside ``root``."""
    if root is None or image.packed_file is not None or image.source not in ("FILE", "SEQUENCE", "TILED"):
        return
    raw = image.filepath_raw or image.filepath
    resolved = Path(bpy.path.abspath(raw, library=image.library)).resolve()
    allowed = [root.resolve()]
    datafiles = bpy.utils.system_resource("DATAFILES")  # Blender's own HDRIs, matcaps, ...
    if datafiles:
        allowed.append(Path(datafiles).resolve())
    if not any(resolved.is_relative_to(a) for a in allowed):
        raise InputError(f"the image is read from {raw!r}, outside the .blend's folder",
                         subject=f'image "{image.name}"', code="E-UNSAFE-PATH",
                         fix="pack it into the .blend (File > External Data > Pack Resources), "
                             "move it beside the file, or pass --allow-external-files if you trust it")


# ----------------------------------------------------------------------------- objects

def render_visible_objects(bpy_scene, view_layer) -> list:
    """Objects Cycles renders: not hidden for render, in a collection that is neither excluded
    from the view layer nor hidden for render. Sorted by name."""
    found = {}

    def walk(lc):
        if lc.exclude or lc.collection.hide_render:
            return
        for ob in lc.collection.objects:
            if not ob.hide_render:
                found[ob.name] = ob
        for child in lc.children:
            walk(child)

    walk(view_layer.layer_collection)
    return [found[k] for k in sorted(found)]


def scene_from_current(bpy_scene=None, image_root: Path | None = None,
                       fallback_size: int = FALLBACK_SIZE) -> Scene:
    """Extract ``bpy_scene`` (default: the context scene) of the file open in bpy.

    Meshes: every render-visible object of a geometry type (mesh, curve, surface, text,
    metaball) with at least one face, evaluated with its modifiers' *render* settings, in world
    space, and every instance the depsgraph makes of one (collection instances, geometry-nodes
    instances, particles), each its own object (`instance_name`) with a ``mesh_key`` that
    instances of one mesh share; objects sorted by name. Materials deduplicated by name over
    the whole scene; node trees baker cannot read are baked by Cycles (``fallback_size``
    texels square, `material_bake`).
    """
    bpy = import_bpy()
    if bpy_scene is None:
        bpy_scene = bpy.context.scene
    view_layer = bpy_scene.view_layers[0] if bpy.context.scene != bpy_scene else bpy.context.view_layer
    visible = render_visible_objects(bpy_scene, view_layer)
    reader = _Reader(bpy, image_root, fallback_size)
    meshes = []
    with render_evaluation(bpy, visible) as dg:
        for data in _evaluated_objects(dg, {ob.name for ob in visible}, set(bpy.data.objects.keys())):
            data.pop("instance")
            bake_on = data.pop("bake_object")
            mats = reader.slot_materials(bake_on, data.pop("slot_materials"))
            local_mat = np.minimum(data.pop("material_index"), max(len(mats) - 1, 0))
            data["material"] = np.asarray([m[0] for m in mats], np.int32)[local_mat]
            data["corner_uvs"] = _material_uvs(data.pop("uv_layers"), data.pop("active_render_uv"),
                                               [m[1] for m in mats], local_mat,
                                               data["triangles"].shape[0])
            meshes.append(data)
        lights = tuple(_light(ob) for ob in visible if ob.type == "LIGHT")
        cameras = tuple(c for c in (_camera(ob, bpy_scene) for ob in bpy_scene.objects
                                    if ob.type == "CAMERA") if c is not None)
        reader.run_fallbacks()
    world = reader.world(bpy_scene.world)
    atlas = np.array([m.pop("atlas") for m in meshes], np.int32)
    keys = [(m.pop("mesh_key"), m.pop("skipped_edges")) for m in meshes]
    scene = from_objects(meshes, reader.materials, lights=lights, world=world, cameras=cameras,
                         textures=tuple(reader.textures), source=bpy.data.filepath)
    scene = replace(scene, objects=tuple(replace(o, mesh_key=k, skipped_edges=n)
                                         for o, (k, n) in zip(scene.objects, keys)))
    if scene.lightmap_uvs is not None:
        scene = replace(scene, lightmap_atlas=atlas)
    return scene


def instance_name(parent_name: str, mesh_name: str, persistent_id) -> str:
    """The name of an instance in a Scene: ``"<instancer>/<mesh>.<id>"``, the id Blender's
    persistent instance id (stable across evaluations; ``"3"``, nested ones ``"1-3"``)."""
    ids = []
    for x in persistent_id:
        if x == 2147483647:  # INT_MAX pads the unused levels
            break
        ids.append(str(int(x)))
    return f"{parent_name}/{mesh_name}.{'-'.join(ids) or '0'}"


MAX_NAME = 63  # bytes in a Blender object name


def _unique_names(found: list[dict], taken: set) -> None:
    """Make the ``name`` of every dict in ``found`` unique among them and, for instances, apart
    from every object name in the file (``taken``), and fit for a Blender object (at most
    MAX_NAME bytes), so that `realize_instances` can give the same names to real objects."""
    import hashlib

    used = set()
    for d in found:
        name = d["name"]
        if d.get("instance"):
            if len(name.encode()) > MAX_NAME:
                h = hashlib.sha1(name.encode()).hexdigest()[:8]
                name = name.encode()[:MAX_NAME - 10].decode(errors="ignore") + "~" + h
            base, n = name, 0
            while name in used or name in taken:
                n += 1
                name = f"{base}~{n}"
        used.add(name)
        d["name"] = name


def _evaluated_objects(dg, visible_names: set, taken: set = frozenset(), on_instance=None) -> list[dict]:
    """Each render-visible geometry object and each instance the depsgraph makes, as the
    dicts of `evaluated_triangles` plus ``mesh_key``, ``skipped_edges``, ``bake``, ``atlas``
    and ``bake_object`` (the original object a Cycles fallback bakes on, or None); sorted by
    name. One evaluated mesh is read once however many instances it has. ``taken``: object
    names of the file (instances are named apart from them); ``on_instance(inst)``, called
    for each instance kept, during the iteration: its result is the dict's ``handle``."""
    local: dict[int, dict | None] = {}
    keys: dict[int, str] = {}
    found = []
    for inst in dg.object_instances:
        ob = inst.object
        if ob.type not in GEOMETRY_TYPES:
            continue
        if inst.is_instance:
            parent = inst.parent
            if parent is None or parent.original.name not in visible_names or ob.original.hide_render:
                continue
            gn = ob.original.name == parent.original.name  # geometry made by the parent's nodes
            if gn and parent.original.type != "MESH":
                # a curve, text, surface or metaball's own mesh, which `to_mesh` of the object
                # itself gives (geometry-nodes instances on such objects are not read)
                continue
            data_name = ob.data.name if ob.data is not None else ob.original.name
            name = instance_name(parent.original.name, data_name if gn else ob.original.name,
                                 inst.persistent_id)
            source = None if gn else ob.original
            props = parent.original
        else:
            if ob.original.name not in visible_names or not inst.show_self:
                continue
            name, source, props = ob.original.name, ob.original, ob.original
        geom = ob.data.as_pointer() if (inst.is_instance and ob.type == "MESH") else None
        if geom is None or geom not in local:
            got = evaluated_triangles(ob, dg, world=False, direct=inst.is_instance and ob.type == "MESH")
            if geom is None:
                geom = -len(found) - 1  # not shared
            local[geom] = got
            keys[geom] = _mesh_key(ob, inst, gn=inst.is_instance and source is None, index=len(keys))
        data = local[geom]
        if data is None:
            continue
        M = np.array([list(r) for r in inst.matrix_world], dtype=np.float64)
        placed = _placed(data, M)
        placed.update(name=name, mesh_key=keys[geom], bake_object=source, instance=inst.is_instance,
                      bake=bool(props.get(BAKE_PROP, True)), atlas=int(props.get(ATLAS_PROP, 0)))
        if on_instance is not None and inst.is_instance:
            placed["handle"] = on_instance(inst, props)
        found.append(placed)
    _unique_names(found, set(taken))
    return sorted(found, key=lambda d: d["name"])


def realize_instances(bpy, bpy_scene=None) -> list[str]:
    """Make every instance that `scene_from_current` extracts a real object of the file open
    in bpy, with the same name, mesh, materials and world matrix (linked into a new collection
    ``baker_instances``), and stop the instancers from instancing: collection / vertex / face
    instancers instance nothing, geometry-nodes objects keep their own evaluated mesh with the
    modifiers removed, particle systems are turned off for render. The lightmapped copy of a
    .blend (`baker.blender.writeback`) does this first, so each instance gets its own
    ``LightmapUV`` and Cycles bakes it. Returns the new objects' names."""
    if bpy_scene is None:
        bpy_scene = bpy.context.scene
    view_layer = bpy_scene.view_layers[0] if bpy.context.scene != bpy_scene else bpy.context.view_layer
    visible = render_visible_objects(bpy_scene, view_layer)
    coll = bpy.data.collections.new("baker_instances")
    parents = {}

    def make(inst, props):
        ob = inst.object
        if ob.type == "MESH":
            me = ob.data.copy()  # the evaluated mesh, as a datablock of the file
        else:
            me = bpy.data.meshes.new_from_object(ob, preserve_all_data_layers=True, depsgraph=dg)
        new = bpy.data.objects.new("baker_instance", me)
        new.matrix_world = inst.matrix_world.copy()
        for k, slot in enumerate(ob.material_slots):
            if slot.link == "OBJECT" and k < len(new.material_slots):
                new.material_slots[k].link = "OBJECT"
                new.material_slots[k].material = slot.material.original if slot.material else None
        for prop in (BAKE_PROP, ATLAS_PROP):
            if prop in props:
                new[prop] = props[prop]
        parents[inst.parent.original.name] = inst.object.original.name == inst.parent.original.name
        return new

    with render_evaluation(bpy, visible) as dg:
        found = _evaluated_objects(dg, {ob.name for ob in visible}, set(bpy.data.objects.keys()), make)
        owners = {}
        for name, gn in parents.items():
            owner = bpy.data.objects[name]
            if gn and owner.type == "MESH":
                owners[name] = bpy.data.meshes.new_from_object(owner.evaluated_get(dg),
                                                               preserve_all_data_layers=True, depsgraph=dg)
    names = []
    for d in found:
        new = d.get("handle")
        if new is None:
            continue
        coll.objects.link(new)
        new.name = d["name"]
        names.append(new.name)
    if names:
        bpy_scene.collection.children.link(coll)
    for name in parents:
        owner = bpy.data.objects[name]
        if owner.instance_type != "NONE":
            owner.instance_type = "NONE"
        for md in list(owner.modifiers):
            if md.type == "PARTICLE_SYSTEM":
                md.show_render = md.show_viewport = False
        if name in owners:
            old = owner.data
            owner.modifiers.clear()
            owner.data = owners[name]
            if old.users == 0:
                bpy.data.meshes.remove(old)
    return names


def _mesh_key(ob, inst, gn: bool, index: int) -> str:
    """What instances of one local-space mesh share: ``mesh:<datablock>`` for a mesh object
    without modifiers (its evaluated mesh is the datablock: linked duplicates share it),
    ``object:<object>`` for one whose modifiers or type make its own mesh (its collection
    instances share it), ``nodes:<object>/<mesh>#<n>`` for geometry a geometry-nodes tree makes."""
    orig = ob.original
    if gn:
        return f"nodes:{orig.name}/{ob.data.name}#{index}"
    if orig.type == "MESH" and not any(m.show_render for m in orig.modifiers) and orig.data is not None:
        return f"mesh:{orig.data.name}"
    return f"object:{orig.name}"


def _placed(local: dict, M: np.ndarray) -> dict:
    """A local-space `evaluated_triangles` dict moved to world space by the 4x4 ``M``: positions,
    normals (inverse transpose), and corners 1 and 2 swapped where ``M`` mirrors."""
    out = dict(local)
    A = M[:3, :3]
    out["positions"] = (local["positions"].astype(np.float64) @ A.T + M[:3, 3]).astype(np.float32)
    # normals by the inverse transpose, det(A) A^-T = the cofactor matrix (no LAPACK call per
    # instance; only its sign matters, as the normals are normalised)
    (a, b, c), (d, e, f), (g, h, i) = A.tolist()
    cof = np.array([[e * i - f * h, f * g - d * i, d * h - e * g],
                    [c * h - b * i, a * i - c * g, b * g - a * h],
                    [b * f - c * e, c * d - a * f, a * e - b * d]])
    det = a * cof[0, 0] + b * cof[0, 1] + c * cof[0, 2]
    ln = local["corner_normals"].reshape(-1, 3).astype(np.float64) @ (cof.T if det >= 0 else -cof.T)
    lnl = np.linalg.norm(ln, axis=1, keepdims=True)
    out["corner_normals"] = (ln / np.where(lnl > 0, lnl, 1.0)).reshape(-1, 3, 3).astype(np.float32)
    if det < 0:
        swap = [0, 2, 1]
        out["triangles"] = local["triangles"][:, swap]
        out["loops"] = local["loops"][:, swap]
        out["corner_normals"] = out["corner_normals"][:, swap]
        out["uv_layers"] = {k: v[:, swap] for k, v in local["uv_layers"].items()}
        if local["lightmap_uvs"] is not None:
            out["lightmap_uvs"] = local["lightmap_uvs"][:, swap]
    return out


@contextlib.contextmanager
def render_evaluation(bpy, objects):
    """Evaluate ``objects`` as a render would: modifiers shown in render, render subdivision
    levels, objects hidden in the viewport or the view layer unhidden. Restores every setting afterwards.
    Yields the evaluated depsgraph."""
    saved = []
    try:
        for ob in objects:
            if ob.hide_viewport:
                saved.append((ob, "hide_viewport", True))
                ob.hide_viewport = False
            if ob.hide_get():  # hidden in the view layer (the eye): Cycles renders it
                saved.append((ob, None, True))
                ob.hide_set(False)
            for md in getattr(ob, "modifiers", ()):
                if md.show_viewport != md.show_render:
                    saved.append((md, "show_viewport", md.show_viewport))
                    md.show_viewport = md.show_render
                if md.type in ("SUBSURF", "MULTIRES") and md.levels != md.render_levels:
                    saved.append((md, "levels", md.levels))
                    md.levels = md.render_levels
        dg = bpy.context.evaluated_depsgraph_get()
        dg.update()
        yield dg
    finally:
        for thing, attr, value in reversed(saved):
            if attr is None:
                thing.hide_set(value)
            else:
                setattr(thing, attr, value)
        if saved:
            bpy.context.evaluated_depsgraph_get().update()


def _matrix(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


def evaluated_triangles(ob, dg, world: bool = True, direct: bool = False) -> dict | None:
    """Triangles of an object's evaluated mesh, in the order used everywhere in baker.

    Returns None if it has no faces. ``loops`` (T,3) are the evaluated mesh's loop indices of
    each triangle corner (corners 1 and 2 swapped for a mirrored, negative-determinant object
    so that world-space winding stays counter-clockwise about the normal). Positions and
    normals in world space unless ``world`` is False. ``skipped_edges``: the mesh's loose
    edges (no face uses them), which are not baked. ``direct``: read the evaluated object's
    mesh itself (a geometry-nodes instance, whose ``to_mesh`` gives its instancer's mesh).
    """
    ob_eval = ob.evaluated_get(dg) if not direct else ob
    me = ob_eval.data if direct else ob_eval.to_mesh(preserve_all_data_layers=True, depsgraph=dg)
    if me is None:
        return None
    try:
        me.calc_loop_triangles()
        T = len(me.loop_triangles)
        if T == 0:
            return None
        nv, nl = len(me.vertices), len(me.loops)
        co = np.empty(nv * 3, np.float32)
        me.vertices.foreach_get("co", co)
        co = co.reshape(nv, 3).astype(np.float64)
        tv = np.empty(T * 3, np.int32)
        me.loop_triangles.foreach_get("vertices", tv)
        tl = np.empty(T * 3, np.int32)
        me.loop_triangles.foreach_get("loops", tl)
        tm = np.empty(T, np.int32)
        me.loop_triangles.foreach_get("material_index", tm)
        ln = np.empty(nl * 3, np.float32)
        me.corner_normals.foreach_get("vector", ln)
        tv, tl, ln = tv.reshape(T, 3), tl.reshape(T, 3), ln.reshape(nl, 3).astype(np.float64)
        M = _matrix(ob_eval.matrix_world)
        if world:
            A = M[:3, :3]
            co = co @ A.T + M[:3, 3]
            ln = ln @ np.linalg.inv(A)  # (A^-T n)^T = n^T A^-1
            lnl = np.linalg.norm(ln, axis=1, keepdims=True)
            ln = ln / np.where(lnl > 0, lnl, 1.0)
            if np.linalg.det(A) < 0:
                tv, tl = tv[:, [0, 2, 1]], tl[:, [0, 2, 1]]
        uv_layers = {}
        active_render = None
        for layer in me.uv_layers:
            a = np.empty(nl * 2, np.float32)
            layer.data.foreach_get("uv", a)
            uv_layers[layer.name] = a.reshape(nl, 2)
            if layer.active_render:
                active_render = layer.name
        lm = uv_layers.get(LIGHTMAP_UV)
        le = np.empty(nl, np.int32)
        me.loops.foreach_get("edge_index", le)
        skipped = len(me.edges) - int(np.unique(le).size) if nl else len(me.edges)
        slots = [sl.material for sl in ob_eval.material_slots]
        if direct and len(slots) != len(me.materials):
            slots = list(me.materials)
        slots = [getattr(m, "original", m) if m is not None else None for m in slots]
        return {
            "name": ob.name,
            "positions": co.astype(np.float32),
            "triangles": tv,
            "loops": tl,
            "corner_normals": ln[tl].astype(np.float32),
            "material_index": tm,
            "uv_layers": {k: v[tl] for k, v in uv_layers.items()},
            "active_render_uv": active_render,
            "lightmap_uvs": None if lm is None else lm[tl],
            "slot_materials": slots,
            "skipped_edges": skipped,
        }
    finally:
        if not direct:
            ob_eval.to_mesh_clear()


def _material_uvs(layers: dict, active: str | None, slot_uv: list, local_mat: np.ndarray,
                  T: int) -> np.ndarray:
    """(T,3,2) UVs: for each triangle, the UV map its material's base-colour texture reads."""
    out = np.zeros((T, 3, 2), np.float32)
    default = active if active is not None else (next(iter(layers)) if layers else None)
    for s, name in enumerate(slot_uv or [None]):
        name = name or default
        if name not in layers:
            continue
        sel = local_mat == s
        out[sel] = layers[name][sel]
    return out


# ----------------------------------------------------------------------------- materials

def _follow(socket):
    """The node feeding ``socket`` (skipping reroutes) and its output socket, or (None, None)."""
    seen = 0
    while socket is not None and socket.is_linked and seen < 64:
        link = socket.links[0]
        if not link.is_valid or link.is_muted:
            return None, None
        node = link.from_node
        if node.type == "REROUTE":
            socket = node.inputs[0]
            seen += 1
            continue
        return node, link.from_socket
    return None, None


def _active_output(tree, kind: str):
    outs = [n for n in tree.nodes if n.bl_idname == kind]
    for n in outs:
        if n.is_active_output and n.target in ("ALL", "CYCLES"):
            return n
    for n in outs:
        if n.target in ("ALL", "CYCLES"):
            return n
    return None


def _rgb(v) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def surface_shader(mat):
    """The shader node feeding a material's active output (or None)."""
    if mat is None or not mat.use_nodes or mat.node_tree is None:
        return None
    out = _active_output(mat.node_tree, "ShaderNodeOutputMaterial")
    if out is None:
        return None
    node, _ = _follow(out.inputs["Surface"])
    return node


def base_color_image_node(mat):
    """The Image Texture node linked to the base colour of a material's shader, or None."""
    shader = surface_shader(mat)
    if shader is None:
        return None
    sock = {"BSDF_PRINCIPLED": "Base Color", "BSDF_DIFFUSE": "Color"}.get(shader.type)
    if sock is None:
        return None
    node, _ = _follow(shader.inputs[sock])
    return node if node is not None and node.type == "TEX_IMAGE" else None


def image_uv_map(img_node) -> str | None:
    """Name of the UV map an Image Texture node reads ('' / None: the active render map)."""
    node, sock = _follow(img_node.inputs["Vector"])
    while node is not None and node.type == "MAPPING":
        node, sock = _follow(node.inputs["Vector"])
    if node is not None and node.type == "UVMAP":
        return node.uv_map or None
    return None


def _srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


_LINEAR_SPACES = {"Non-Color", "Linear Rec.709", "Linear", "Linear CIE-XYZ E", "Raw", "scene_linear"}


def image_pixels(image) -> np.ndarray:
    """(H, W, 3) float32 linear pixels of a bpy image, row 0 = top. InputError E-BAD-IMAGE."""
    subject = f'image "{image.name}"'
    try:
        w, h = (int(s) for s in image.size)
        has = image.has_data or (w > 0 and h > 0)
    except (RuntimeError, ReferenceError):
        w = h = 0
        has = False
    if not has or w == 0 or h == 0:
        raise InputError("the image cannot be read (missing file or no pixels)", subject=subject,
                         fix="fix the image path or pack the image into the .blend",
                         code="E-BAD-IMAGE")
    ch = int(image.channels)
    px = np.empty(w * h * ch, np.float32)
    image.pixels.foreach_get(px)
    px = px.reshape(h, w, ch)[::-1]
    if ch >= 3:
        rgb = px[..., :3]
    else:
        rgb = np.repeat(px[..., :1], 3, axis=2)
    rgb = np.ascontiguousarray(rgb, np.float32)
    space = image.colorspace_settings.name
    if not image.is_float:
        if space == "sRGB":
            rgb = _srgb_to_linear(rgb)
        elif space not in _LINEAR_SPACES:
            raise InputError(f"colour space {space!r} is not supported", subject=subject,
                             fix="set the image's colour space to sRGB or Non-Color",
                             code="E-BAD-IMAGE")
    if not np.isfinite(rgb).all():
        raise InputError("the image has NaN or infinite pixels", subject=subject,
                         fix="fix or replace the image", code="E-BAD-IMAGE")
    return rgb


# ----------------------------------------------------------------------------- material reading
#
# A shader is read into a `_Surface`: Material's fields plus, for each texture, where it comes
# from: ("image", Image Texture node, output name) read directly, or a material_bake.Request
# for Cycles to bake. What baker cannot read at all is named in ``approx``.

_PRINCIPLED_SCALARS = (("metallic", "Metallic"), ("roughness", "Roughness"), ("ior", "IOR"),
                       ("specular", "Specular IOR Level"), ("transmission", "Transmission Weight"))
_UNMODELLED = (("Coat Weight", "coat"), ("Sheen Weight", "sheen"), ("Subsurface Weight", "subsurface"),
               ("Thin Film Thickness", "thin film"), ("Anisotropic", "anisotropy"),
               ("Diffuse Roughness", "diffuse roughness"))
_MIXED_FIELDS = ("metallic", "roughness", "ior", "specular", "transmission")


@dataclass
class _Surface:
    base: tuple = (0.8, 0.8, 0.8)
    emission: tuple = (0.0, 0.0, 0.0)
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular: float = 0.5
    specular_tint: tuple = (1.0, 1.0, 1.0)
    transmission: float = 0.0
    alpha: float = 1.0
    base_src: object = None  # ("image", node, output) | Request | None
    emission_src: object = None
    alpha_src: object = None
    scalar_src: dict = field(default_factory=dict)  # field name -> Request (baked, its mean used)
    approx: list = field(default_factory=list)


def _read_emission(s: _Surface, node, color, strength) -> None:
    """Set ``s``'s emission from a shader's colour and strength sockets: a linked strength is
    baked by Cycles with the colour (emission 1, a `Request`); else colour x strength, with
    an image on the colour read directly (emission = the strength, the image the colour)."""
    from .material_bake import Request

    if strength.is_linked and _follow(strength)[0] is not None:
        s.emission = (1.0, 1.0, 1.0)
        s.emission_src = Request("Emission", node.name, color.identifier, strength.identifier,
                                 constant=_constant(color, float(strength.default_value)))
        return
    k = float(strength.default_value)
    s.emission = tuple(c * k for c in _rgb(color.default_value))
    src = _source(node, color, "Emission", "Color") if k != 0 else None
    if src is not None:
        s.emission_src, s.emission = src, (k, k, k)


def _identity_mapping(node) -> bool:
    if any(s.is_linked for s in node.inputs if s.name != "Vector"):
        return False
    loc = node.inputs.get("Location")
    rot = node.inputs.get("Rotation")
    sc = node.inputs.get("Scale")
    return ((loc is None or not any(abs(v) > 0 for v in loc.default_value))
            and (rot is None or not any(abs(v) > 0 for v in rot.default_value))
            and (sc is None or all(abs(v - 1.0) < 1e-9 for v in sc.default_value)))


def readable_image(node) -> bool:
    """An Image Texture node baker reads as Cycles does: flat projection of an image through a
    UV map (or the default UVs), no mapping other than the identity."""
    if node is None or node.type != "TEX_IMAGE" or node.image is None or node.projection != "FLAT":
        return False
    if node.image.source not in ("FILE", "GENERATED", "MOVIE", "SEQUENCE") and node.image.packed_file is None:
        return False
    src, _ = _follow(node.inputs["Vector"])
    while src is not None and src.type == "MAPPING":
        if not _identity_mapping(src):
            return False
        src, _ = _follow(src.inputs["Vector"])
    if src is None:
        return True
    if src.type == "UVMAP":
        return not src.from_instancer
    return src.type == "TEX_COORD" and _follow(node.inputs["Vector"])[1].name == "UV"


def _source(node, sock, kind: str, want: str):
    """How input ``sock`` of ``node`` is read: None (its constant), ("image", img, output) or a
    Request to bake. ``want``: "Color" or "Alpha" -- the Image Texture output that baker reads
    directly for this input."""
    from .material_bake import Request

    if not sock.is_linked:
        return None
    src, out = _follow(sock)
    if src is None:  # a muted or invalid link: Cycles uses the constant
        return None
    if readable_image(src) and out.name == want:
        return ("image", src, want)
    return Request(kind, node.name, sock.identifier, constant=_constant(sock))


def _constant(sock, k: float = 1.0) -> tuple:
    """An input's constant value as (r, g, b), times ``k``."""
    v = sock.default_value
    if hasattr(v, "__len__"):
        return tuple(float(x) * k for x in v[:3])
    return (float(v) * k,) * 3


def _read_principled(node) -> _Surface:
    from .material_bake import Request

    inp = node.inputs
    s = _Surface()
    s.base = _rgb(inp["Base Color"].default_value)
    s.base_src = _source(node, inp["Base Color"], "Base Color", "Color")
    if s.base_src is not None:
        s.base = (1.0, 1.0, 1.0)
    for name, sock in _PRINCIPLED_SCALARS:
        setattr(s, name, float(inp[sock].default_value))
        if inp[sock].is_linked and _follow(inp[sock])[0] is not None:
            s.scalar_src[name] = Request(sock, node.name, inp[sock].identifier, constant=_constant(inp[sock]))
    s.specular_tint = _rgb(inp["Specular Tint"].default_value)
    if inp["Specular Tint"].is_linked:
        s.approx.append("Specular Tint is linked: its constant value is used")
    s.alpha = float(inp["Alpha"].default_value)
    s.alpha_src = _source(node, inp["Alpha"], "Alpha", "Alpha")
    if s.alpha_src is not None:
        s.alpha = 1.0
    _read_emission(s, node, inp["Emission Color"], inp["Emission Strength"])
    for sock, what in _UNMODELLED:
        x = inp.get(sock)
        if x is not None and (x.is_linked or float(x.default_value) != 0.0):
            s.approx.append(f"{what} ({sock}) is not modelled")
    if node.distribution == "GGX" and (s.metallic > 0 or s.specular > 0 or "metallic" in s.scalar_src):
        s.approx.append("single-scattering GGX read as multiple-scattering GGX (the energy of multiple "
                        "scattering added back)")
    if s.transmission > 0 and s.roughness > 0:
        s.approx.append("rough transmission read as smooth")
    if any(inp[n].is_linked for n in ("Normal", "Coat Normal")):
        s.approx.append("normal / bump map not applied")
    return s


def _read_shader(node, depth: int = 0) -> _Surface | None:
    """The `_Surface` of the shader ``node`` outputs; None for a shader baker does not model
    (its diffuse colour and emission are then baked by Cycles)."""
    if node is None:
        s = _Surface(base=(0.0, 0.0, 0.0), specular=0.0, roughness=1.0)  # unlinked: black
        return s
    t = node.type
    if depth > 16:
        return None
    if t == "BSDF_PRINCIPLED":
        return _read_principled(node)
    if t == "BSDF_DIFFUSE":
        s = _Surface(specular=0.0, roughness=1.0)
        s.base = _rgb(node.inputs["Color"].default_value)
        s.base_src = _source(node, node.inputs["Color"], "Base Color", "Color")
        if s.base_src is not None:
            s.base = (1.0, 1.0, 1.0)
        if node.inputs["Roughness"].is_linked or float(node.inputs["Roughness"].default_value) > 0:
            s.approx.append("Diffuse BSDF roughness (Oren-Nayar) read as Lambertian")
        return s
    if t in ("BSDF_GLOSSY", "BSDF_ANISOTROPIC"):
        s = _Surface(metallic=1.0, specular=0.0)
        s.base = _rgb(node.inputs["Color"].default_value)
        s.base_src = _source(node, node.inputs["Color"], "Base Color", "Color")
        if s.base_src is not None:
            s.base = (1.0, 1.0, 1.0)
        s.roughness = float(node.inputs["Roughness"].default_value)
        s.approx.append("Glossy BSDF read as a metal of F0 = its colour (Schlick Fresnel, not constant)")
        return s
    if t in ("BSDF_GLASS", "BSDF_REFRACTION"):
        s = _Surface(transmission=1.0)
        s.base = _rgb(node.inputs["Color"].default_value)
        s.specular_tint = s.base
        s.roughness = float(node.inputs["Roughness"].default_value)
        s.ior = float(node.inputs["IOR"].default_value)
        if t == "BSDF_REFRACTION":
            s.specular = 0.0
            s.approx.append("Refraction BSDF read as glass without reflection")
        if any(node.inputs[n].is_linked for n in ("Color", "Roughness", "IOR")):
            s.approx.append("glass inputs are linked: their constant values are used")
        return s
    if t == "BSDF_TRANSPARENT":
        c = _rgb(node.inputs["Color"].default_value)
        s = _Surface(base=(0.0, 0.0, 0.0), specular=0.0, alpha=0.0)
        if min(c) < 1.0:
            s.approx.append(f"Transparent BSDF colour {tuple(round(x, 3) for x in c)} read as white")
        return s
    if t == "EMISSION":
        s = _Surface(base=(0.0, 0.0, 0.0), specular=0.0, roughness=1.0)
        _read_emission(s, node, node.inputs["Color"], node.inputs["Strength"])
        return s
    if t == "MIX_SHADER":
        return _read_mix(node, depth)
    if t == "ADD_SHADER":
        a = _read_shader(_follow(node.inputs[0])[0], depth + 1)
        b = _read_shader(_follow(node.inputs[1])[0], depth + 1)
        if a is None or b is None:
            return None
        if _is_pure_emission(b):
            a, b = b, a
        if not _is_pure_emission(a):
            return None
        b.emission = tuple(x + y for x, y in zip(a.emission, b.emission))
        if a.emission_src is not None:
            if b.emission_src is not None or max(b.emission) > max(a.emission):
                return None
            b.emission_src = a.emission_src
        b.approx += a.approx
        return b
    return None


def _is_pure_emission(s: _Surface) -> bool:
    return max(s.base) == 0 and s.base_src is None and s.specular == 0 and s.metallic == 0 and s.transmission == 0


def _read_mix(node, depth: int) -> _Surface | None:
    from .material_bake import Request

    fac = node.inputs[0]
    a = _read_shader(_follow(node.inputs[1])[0], depth + 1)
    b = _read_shader(_follow(node.inputs[2])[0], depth + 1)
    if a is None or b is None:
        return None
    f = float(fac.default_value)
    linked = fac.is_linked and _follow(fac)[0] is not None
    a_clear = a.alpha == 0 and a.alpha_src is None and _is_pure_emission(a) and max(a.emission) == 0
    b_clear = b.alpha == 0 and b.alpha_src is None and _is_pure_emission(b) and max(b.emission) == 0
    if a_clear or b_clear:
        keep, clear = (b, a) if a_clear else (a, b)
        keep.approx += clear.approx
        if keep.alpha_src is not None:  # two alphas: Cycles multiplies them; baked together
            keep.approx.append("two alpha sources multiplied: the Mix Shader's factor is baked")
        if linked:
            src, out = _follow(fac)
            if a_clear and readable_image(src) and out.name == "Alpha" and keep.alpha_src is None:
                keep.alpha_src = ("image", src, "Alpha")
            else:
                f = float(fac.default_value)
                keep.alpha_src = Request("Alpha", node.name, fac.identifier, invert=not a_clear,
                                         constant=((f if a_clear else 1.0 - f),) * 3)
        else:
            keep.alpha *= f if a_clear else 1.0 - f
        return keep
    # two surfaces: Cycles mixes the closures; baker mixes their parameters
    if linked:
        a.approx.append("Mix Shader factor is linked: its constant value is used")
    s = _Surface()
    for name in _MIXED_FIELDS + ("alpha",):
        setattr(s, name, (1 - f) * getattr(a, name) + f * getattr(b, name))
    for name in ("base", "emission", "specular_tint"):
        setattr(s, name, tuple((1 - f) * x + f * y for x, y in zip(getattr(a, name), getattr(b, name))))
    for name in ("base_src", "emission_src", "alpha_src"):
        x, y = getattr(a, name), getattr(b, name)
        if x is not None or y is not None:
            return None  # a textured mix: Cycles bakes its diffuse colour and emission
    if a.scalar_src or b.scalar_src:
        return None
    s.approx = a.approx + b.approx + ["Mix Shader of two surfaces read as a mix of their parameters"]
    return s


def image_alpha(image) -> np.ndarray:
    """(H, W, 3) float32 alpha of a bpy image in all three channels, row 0 = top (1 where the
    image has no alpha channel). InputError E-BAD-IMAGE as `image_pixels`."""
    image_pixels(image)  # the same checks
    w, h = (int(x) for x in image.size)
    ch = int(image.channels)
    if ch < 4:
        return np.ones((h, w, 3), np.float32)
    px = np.empty(w * h * ch, np.float32)
    image.pixels.foreach_get(px)
    a = px.reshape(h, w, ch)[::-1, :, 3:4]
    return np.ascontiguousarray(np.repeat(a, 3, axis=2), np.float32)


def _unbaked(m: Material, requests: list, why: str) -> Material:
    """``m`` with the inputs Cycles could not bake at their constant values, noted."""
    kw = {}
    for r in requests:
        c = tuple(max(0.0, x) for x in r.constant) if r.constant else None
        if c is None:
            continue
        if r.kind in ("Base Color", "Diffuse Color"):
            kw["base_color"] = c
        elif r.kind == "Emission":
            kw["emission"] = c
        elif r.kind == "Alpha":
            kw["alpha"] = float(min(1.0, c[0]))
    note = f"{', '.join(r.kind for r in requests)} not baked by Cycles ({why}): constant values used"
    return replace(m, approximations=m.approximations + (note,), **kw)


class _Reader:
    """Collects materials and textures over a scene, deduplicated by name.

    A material whose node tree needs the Cycles fallback (`material_bake`) becomes one
    Material per object it is baked on (``"<material>@<object>"``): its images lie on that
    object's UVs. The bakes wait in ``pending`` until `run_fallbacks` (after the depsgraph is
    no longer iterated)."""

    def __init__(self, bpy, image_root: Path | None = None, fallback_size: int = FALLBACK_SIZE):
        self.bpy = bpy
        self.image_root = image_root  # images must come from inside it (None: anywhere)
        self.fallback_size = int(fallback_size)
        self.materials: list[Material] = []
        self.textures: list[np.ndarray] = []
        self._mat_index: dict[str, tuple[int, str | None]] = {}
        self._tex_index: dict[str, int] = {}
        self._surfaces: dict[str, tuple] = {}
        self.pending: dict[str, dict] = {}  # object name -> {"uv": str|None, "slots": {slot: (index, surface)}}

    def texture(self, image, channel: str = "Color", closest: bool = False) -> int:
        """The index of ``image``'s ``channel`` ("Color" or "Alpha") among the scene's textures.
        ``closest``: the Image Texture node looks it up without interpolation (Cycles'
        "Closest"): the pixels are repeated until bilinear lookups between them blur at most
        1/CLOSEST_REPEAT of a pixel (a cut-out's 1-pixel bars stay bars, not ramps)."""
        key = (image.name if channel == "Color" else f"{image.name}\x00{channel}") + ("\x00closest" if closest else "")
        if key not in self._tex_index:
            check_image_path(self.bpy, image, self.image_root)
            self._tex_index[key] = len(self.textures)
            px = image_pixels(image) if channel == "Color" else image_alpha(image)
            if closest:
                k = max(1, min(CLOSEST_REPEAT, CLOSEST_MAX_SIDE // max(px.shape[:2])))
                px = np.ascontiguousarray(np.repeat(np.repeat(px, k, axis=0), k, axis=1))
            self.textures.append(px)
        return self._tex_index[key]

    def add_texture(self, pixels: np.ndarray) -> int:
        self.textures.append(np.ascontiguousarray(pixels, np.float32))
        return len(self.textures) - 1

    def material(self, mat, ob=None, slot: int = 0) -> tuple[int, str | None]:
        """(global index, UV map name its textures read or None) for a bpy material (or None)
        in slot ``slot`` of object ``ob`` (the object a Cycles fallback bakes on, or None)."""
        if mat is None:
            key = DEFAULT_MATERIAL.name
            if key not in self._mat_index:
                self._mat_index[key] = (len(self.materials), None)
                self.materials.append(DEFAULT_MATERIAL)
            return self._mat_index[key]
        if mat.name not in self._surfaces:
            self._surfaces[mat.name] = self._surface(mat)
        surface, uv, requests = self._surfaces[mat.name]
        key = mat.name
        if requests and ob is not None:
            key = f"{mat.name}@{ob.name}"
        if key in self._mat_index:
            return self._mat_index[key]
        m = self._material(key, surface, uv)
        if requests:
            if ob is None:
                m = _unbaked(m, requests, "no object to bake on")
            else:
                job = self.pending.setdefault(ob.name, {"uv": uv, "slots": {}})
                job["slots"][slot] = (len(self.materials), requests)
        self._mat_index[key] = (len(self.materials), uv)
        self.materials.append(m)
        return self._mat_index[key]

    def slot_materials(self, ob, slot_mats: list) -> list[tuple[int, str | None]]:
        return [self.material(m, ob, s) for s, m in enumerate(slot_mats)] or [self.material(None)]

    def _surface(self, mat):
        """(_Surface, UV map name or None, [Request]) of a material."""
        from .material_bake import Request

        shader = surface_shader(mat)
        if shader is None:  # no nodes: Cycles shades the viewport colour as a diffuse surface
            return _Surface(base=_rgb(mat.diffuse_color), specular=0.0, roughness=1.0), None, []
        s = _read_shader(shader)
        if s is None:
            s = _Surface(base=(1.0, 1.0, 1.0), specular=0.0, roughness=1.0, emission=(1.0, 1.0, 1.0))
            s.base_src = Request("Diffuse Color", constant=_rgb(mat.diffuse_color))
            s.emission_src = Request("Emission", constant=(0.0, 0.0, 0.0))  # the whole material's Emit bake
            s.approx.append(f"{shader.bl_label or shader.type} read as its diffuse colour and emission "
                            "(Cycles' Diffuse Color and Emit bakes)")
        uvs = {image_uv_map(src[1]) for src in (s.base_src, s.emission_src, s.alpha_src)
               if isinstance(src, tuple)}
        if len(uvs) > 1:
            s.approx.append(f"textures read through different UV maps {sorted(map(str, uvs))}: all "
                            "through the first")
        uv = sorted(uvs, key=str)[0] if uvs else None
        requests = [src for src in (s.base_src, s.emission_src, s.alpha_src) if isinstance(src, Request)]
        requests += list(s.scalar_src.values())
        return s, uv, requests

    def _material(self, name: str, s: _Surface, uv) -> Material:
        def tex(src):
            if isinstance(src, tuple):
                return self.texture(src[1].image, src[2], closest=getattr(src[1], "interpolation", "") == "Closest")
            return -1

        clamp = lambda x: float(min(1.0, max(0.0, x)))  # noqa: E731
        return Material(
            name, tuple(max(0.0, float(c)) for c in s.base), tex(s.base_src),
            tuple(max(0.0, float(c)) for c in s.emission), emission_texture=tex(s.emission_src),
            metallic=clamp(s.metallic), roughness=clamp(s.roughness), ior=max(float(s.ior), 1e-6),
            specular=max(0.0, float(s.specular)),
            specular_tint=tuple(max(0.0, float(c)) for c in s.specular_tint),
            transmission=clamp(s.transmission), alpha=clamp(s.alpha), alpha_texture=tex(s.alpha_src),
            approximations=tuple(dict.fromkeys(s.approx)))

    def run_fallbacks(self, size: int | None = None) -> None:
        """Bake every pending input with Cycles (`material_bake.bake_inputs`) and put the
        images into the materials; an object Cycles cannot bake on keeps the constants, noted
        in the material's approximations."""
        from .material_bake import bake_inputs

        size = self.fallback_size if size is None else size
        for ob_name, job in sorted(self.pending.items()):
            ob = self.bpy.data.objects.get(ob_name)
            requests = {slot: reqs for slot, (_, reqs) in job["slots"].items()}
            try:
                images = None
                if ob is not None:
                    with quiet_stdout():  # Cycles' bake progress on stdout
                        images = bake_inputs(self.bpy, ob, requests, job["uv"], size=size)
            except RuntimeError as e:
                images = None
                why = str(e).strip().splitlines()[-1] if str(e).strip() else "Cycles refused the bake"
            for slot, (index, reqs) in job["slots"].items():
                m = self.materials[index]
                if images is None:
                    self.materials[index] = _unbaked(m, reqs, why if ob is not None else "object not found")
                    continue
                kw, baked, notes = {}, [], []
                for r in reqs:
                    px = images[(slot, r.kind)]
                    baked.append(r.kind)
                    if r.kind in ("Base Color", "Diffuse Color"):
                        kw["base_color_texture"] = self.add_texture(px)
                    elif r.kind == "Emission":
                        kw["emission_texture"] = self.add_texture(px)
                    elif r.kind == "Alpha":
                        kw["alpha_texture"] = self.add_texture(np.repeat(px[..., :1], 3, axis=2))
                    else:  # a scalar: the material holds one value, the image's mean
                        name = next(f for f, sock in _PRINCIPLED_SCALARS if sock == r.kind)
                        cov = images.get((slot, "coverage"))
                        vals = px[..., 0][cov] if cov is not None and cov.any() else px[..., 0]
                        v = float(np.clip(vals.mean(), 0.0, None))
                        kw[name] = min(v, 1.0) if name != "ior" else max(v, 1e-6)
                        notes.append(f"{r.kind} is textured: its mean over the baked texels ({v:.3g}) is used")
                self.materials[index] = replace(m, fallback=tuple(baked),
                                                approximations=m.approximations + tuple(notes), **kw)
        self.pending.clear()

    def world(self, world) -> World:
        if world is None:
            return World(color=(0.0, 0.0, 0.0), strength=1.0)
        if not world.use_nodes or world.node_tree is None:
            return World(color=_rgb(world.color), strength=1.0)
        out = _active_output(world.node_tree, "ShaderNodeOutputWorld")
        node, _ = _follow(out.inputs["Surface"]) if out is not None else (None, None)
        if node is None:
            return World(color=(0.0, 0.0, 0.0), strength=1.0)
        if node.type != "BACKGROUND":
            raise InputError(f"the world shader is a {node.type} node, not a Background",
                             subject=f'world "{world.name}"',
                             fix="use a Background node (with an Environment Texture)",
                             code="E-BAD-WORLD")
        strength = float(node.inputs["Strength"].default_value)
        color = _rgb(node.inputs["Color"].default_value)
        env, _ = _follow(node.inputs["Color"])
        if env is None:
            return World(color=color, strength=strength)
        if env.type != "TEX_ENVIRONMENT":
            raise InputError(f"the world colour comes from a {env.type} node",
                             subject=f'world "{world.name}"',
                             fix="use a constant colour or an Environment Texture",
                             code="E-BAD-WORLD")
        if env.image is None:
            raise InputError("the Environment Texture has no image", subject=f'world "{world.name}"',
                             fix="choose an image", code="E-BAD-IMAGE")
        if env.projection != "EQUIRECTANGULAR":
            raise InputError(f"projection {env.projection} is not supported",
                             subject=f'world "{world.name}"', fix="use Equirectangular",
                             code="E-BAD-WORLD")
        rotation = (0.0, 0.0, 0.0)
        mp, _ = _follow(env.inputs["Vector"])
        if mp is not None and mp.type == "MAPPING":
            rotation = _mapping_rotation(mp, world.name)
        return World(color=(1.0, 1.0, 1.0), strength=strength, texture=self.texture(env.image),
                     rotation=rotation)


def _euler_xyz_of(R: np.ndarray) -> tuple[float, float, float]:
    """Euler XYZ angles (Blender's R = Rz Ry Rx) of a rotation matrix."""
    y = math.asin(max(-1.0, min(1.0, -float(R[2, 0]))))
    if abs(R[2, 0]) < 1 - 1e-9:
        x = math.atan2(float(R[2, 1]), float(R[2, 2]))
        z = math.atan2(float(R[1, 0]), float(R[0, 0]))
    else:  # gimbal lock: put it all in x
        x, z = math.atan2(-float(R[1, 2]), float(R[1, 1])), 0.0
    return (x, y, z)


def _mapping_rotation(mp, world_name: str) -> tuple[float, float, float]:
    """The Point-type Euler rotation equivalent to a world Mapping node (the map is looked up
    at R d; Cycles' svm_mapping). Location, non-uniform or negative scale and linked inputs
    change the lookup in ways World does not describe: refused."""
    from ..envmap import euler_xyz_matrix

    subject = f'world "{world_name}"'
    for name in ("Location", "Rotation", "Scale"):
        sock = mp.inputs.get(name)
        if sock is not None and sock.is_linked:
            raise InputError(f"the Mapping node's {name} input is linked", subject=subject,
                             fix="use a constant rotation on the Mapping node", code="E-BAD-WORLD")
    kind = mp.vector_type
    rot = _rgb(mp.inputs["Rotation"].default_value)
    if kind in ("POINT", "TEXTURE") and any(abs(v) > 0 for v in mp.inputs["Location"].default_value):
        raise InputError("the Mapping node has a location offset", subject=subject,
                         fix="set the Mapping node's Location to 0", code="E-BAD-WORLD")
    sc = _rgb(mp.inputs["Scale"].default_value)
    if not (sc[0] > 0 and math.isclose(sc[0], sc[1], rel_tol=1e-6)
            and math.isclose(sc[0], sc[2], rel_tol=1e-6)):
        raise InputError(f"the Mapping node's scale {sc} is not uniform and positive",
                         subject=subject, fix="set the Mapping node's Scale to (1, 1, 1)",
                         code="E-BAD-WORLD")
    if kind == "TEXTURE":  # looked up at R^-1 d
        return _euler_xyz_of(euler_xyz_matrix(rot).T)
    return rot  # POINT, VECTOR, NORMAL: R d


# ----------------------------------------------------------------------------- lights, cameras

def _rigid(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a 4x4 into (rotation+translation with unit axes, axis scales)."""
    scale = np.linalg.norm(M[:3, :3], axis=0)
    R = M.copy()
    R[:3, :3] = M[:3, :3] / np.where(scale > 0, scale, 1.0)
    return R, scale


def _tuple4(M: np.ndarray):
    return tuple(tuple(float(x) for x in row) for row in M)


def _light(ob) -> Light:
    L = ob.data
    R, scale = _rigid(_matrix(ob.matrix_world))
    color = _rgb(L.color)
    if getattr(L, "use_temperature", False):
        color = tuple(c * t for c, t in zip(color, _rgb(L.temperature_color)))
    power = float(L.energy) * 2.0 ** float(getattr(L, "exposure", 0.0))
    kw = {}
    normalize = bool(getattr(L, "normalize", True))
    if L.type in ("POINT", "SPOT"):
        if not normalize and L.shadow_soft_size > 0:
            # Measured with Cycles 4.5: not a simple area factor; Light has no field for it.
            raise InputError("lights with Normalize off and a radius are not supported",
                             subject=f'light "{ob.name}"', fix="turn on the light's Normalize",
                             code="E-BAD-LIGHT")
        kw["radius"] = float(L.shadow_soft_size)
        kw["soft_falloff"] = bool(getattr(L, "use_soft_falloff", True))
        if L.type == "SPOT":
            if not np.allclose(scale, scale[0], rtol=1e-6):
                # Cycles scales the cone with the object (spot.h: the ray in scaled axes): an
                # elliptical cone that Light does not describe
                raise InputError(f"spot light with non-uniform scale {tuple(np.round(scale, 4))}",
                                 subject=f'light "{ob.name}"',
                                 fix="apply a uniform scale to the light object",
                                 code="E-BAD-LIGHT")
            kw["spot_size"] = float(L.spot_size)
            kw["spot_blend"] = float(L.spot_blend)
    elif L.type == "SUN":
        kw["angle"] = float(L.angle)
        if not normalize and L.angle > 0:
            # Un-normalised sun: strength is radiance-like; irradiance = S pi sin^2(angle/2)
            # (measured with Cycles 4.5: 0.1923 for angle 0.5).
            power *= math.pi * math.sin(0.5 * float(L.angle)) ** 2
    elif L.type == "AREA":
        shape = L.shape
        sx, sy = float(scale[0]), float(scale[1])
        size = float(L.size) * sx
        size_y = float(L.size_y if shape in ("RECTANGLE", "ELLIPSE") else L.size) * sy
        if shape == "SQUARE" and not math.isclose(size, size_y, rel_tol=1e-6):
            shape = "RECTANGLE"
        elif shape == "DISK" and not math.isclose(size, size_y, rel_tol=1e-6):
            shape = "ELLIPSE"
        if not normalize:
            # Un-normalised: energy is per unit area (Cycles skips the 1/area factor;
            # measured with Cycles 4.5: exactly x area for a square).
            area = size * size_y * (math.pi / 4 if shape in ("DISK", "ELLIPSE") else 1.0)
            power *= area
        kw.update(shape=shape, size=size, size_y=size_y, spread=float(L.spread))
    return Light(name=ob.name, type=L.type, color=color, power=power, matrix=_tuple4(R), **kw)


def _camera(ob, bpy_scene) -> Camera | None:
    cam = ob.data
    if cam.type != "PERSP":
        return None
    r = bpy_scene.render
    W = max(1, int(r.resolution_x * r.resolution_percentage / 100))
    H = max(1, int(r.resolution_y * r.resolution_percentage / 100))
    aspect = (W * r.pixel_aspect_x) / (H * r.pixel_aspect_y)
    fit = cam.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if aspect >= 1 else "VERTICAL"
        sensor = cam.sensor_width
    else:
        sensor = cam.sensor_width if fit == "HORIZONTAL" else cam.sensor_height
    half = sensor / (2.0 * cam.lens)
    if fit == "VERTICAL":
        half *= aspect
    R, _ = _rigid(_matrix(ob.matrix_world))
    return Camera(name=ob.name, matrix=_tuple4(R), fov=float(2.0 * math.atan(half)),
                  resolution=(W, H))
