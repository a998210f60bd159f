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
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import BlenderError, InputError
from ..scene import Camera, Light, Material, Scene, World, from_objects

LIGHTMAP_UV = "LightmapUV"
ATLAS_PROP = "baker_lightmap_atlas"  # object custom property: atlas index of its LightmapUV
BAKE_PROP = "baker_bake"  # object custom property: False = occluder only, no lightmap
DEFAULT_MATERIAL = Material("baker_default_grey", (0.8, 0.8, 0.8))  # Cycles' default surface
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


def scene_from_current(bpy_scene=None, image_root: Path | None = None) -> Scene:
    """Extract ``bpy_scene`` (default: the context scene) of the file open in bpy.

    Meshes: every render-visible object of a geometry type (mesh, curve, surface, text,
    metaball) with at least one face, evaluated with its modifiers' *render* settings, in world
    space; objects sorted by name. Materials deduplicated by name over the whole scene.
    """
    bpy = import_bpy()
    if bpy_scene is None:
        bpy_scene = bpy.context.scene
    view_layer = bpy_scene.view_layers[0] if bpy.context.scene != bpy_scene else bpy.context.view_layer
    visible = render_visible_objects(bpy_scene, view_layer)
    reader = _Reader(bpy, image_root)
    meshes = []
    with render_evaluation(bpy, visible) as dg:
        for ob in visible:
            if ob.type not in GEOMETRY_TYPES:
                continue
            data = evaluated_triangles(ob, dg)
            if data is None:
                continue
            mats = reader.slot_materials(ob, data.pop("slot_materials"))
            local_mat = np.minimum(data.pop("material_index"), max(len(mats) - 1, 0))
            data["material"] = np.asarray([m[0] for m in mats], np.int32)[local_mat]
            data["corner_uvs"] = _material_uvs(data.pop("uv_layers"), data.pop("active_render_uv"),
                                               [m[1] for m in mats], local_mat,
                                               data["triangles"].shape[0])
            data["bake"] = bool(ob.get(BAKE_PROP, True))
            data["atlas"] = int(ob.get(ATLAS_PROP, 0))
            meshes.append(data)
        lights = tuple(_light(ob) for ob in visible if ob.type == "LIGHT")
        cameras = tuple(c for c in (_camera(ob, bpy_scene) for ob in bpy_scene.objects
                                    if ob.type == "CAMERA") if c is not None)
    world = reader.world(bpy_scene.world)
    atlas = np.array([m.pop("atlas") for m in meshes], np.int32)
    scene = from_objects(meshes, reader.materials, lights=lights, world=world, cameras=cameras,
                         textures=tuple(reader.textures), source=bpy.data.filepath)
    if scene.lightmap_uvs is not None:
        scene = replace(scene, lightmap_atlas=atlas)
    return scene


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


@contextlib.contextmanager
def render_evaluation(bpy, objects):
    """Evaluate ``objects`` as a render would: modifiers shown in render, render subdivision
    levels, objects hidden in the viewport unhidden. Restores every setting afterwards.
    Yields the evaluated depsgraph."""
    saved = []
    try:
        for ob in objects:
            if ob.hide_viewport:
                saved.append((ob, "hide_viewport", True))
                ob.hide_viewport = False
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
            setattr(thing, attr, value)
        if saved:
            bpy.context.evaluated_depsgraph_get().update()


def _matrix(m) -> np.ndarray:
    return np.array([list(row) for row in m], dtype=np.float64)


def evaluated_triangles(ob, dg, world: bool = True) -> dict | None:
    """Triangles of an object's evaluated mesh, in the order used everywhere in baker.

    Returns None if it has no faces. ``loops`` (T,3) are the evaluated mesh's loop indices of
    each triangle corner (corners 1 and 2 swapped for a mirrored, negative-determinant object
    so that world-space winding stays counter-clockwise about the normal). Positions and
    normals in world space unless ``world`` is False.
    """
    ob_eval = ob.evaluated_get(dg)
    me = ob_eval.to_mesh(preserve_all_data_layers=True, depsgraph=dg)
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
            "slot_materials": [s.material for s in ob_eval.material_slots],
        }
    finally:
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


class _Reader:
    """Collects materials and textures over a scene, deduplicated by name."""

    def __init__(self, bpy, image_root: Path | None = None):
        self.bpy = bpy
        self.image_root = image_root  # images must come from inside it (None: anywhere)
        self.materials: list[Material] = []
        self.textures: list[np.ndarray] = []
        self._mat_index: dict[str, tuple[int, str | None]] = {}
        self._tex_index: dict[str, int] = {}

    def texture(self, image) -> int:
        if image.name not in self._tex_index:
            check_image_path(self.bpy, image, self.image_root)
            self._tex_index[image.name] = len(self.textures)
            self.textures.append(image_pixels(image))
        return self._tex_index[image.name]

    def material(self, mat) -> tuple[int, str | None]:
        """(global index, UV map name of its texture or None) for a bpy material or None."""
        key = DEFAULT_MATERIAL.name if mat is None else mat.name
        if key in self._mat_index:
            return self._mat_index[key]
        uv = None
        if mat is None:
            m = DEFAULT_MATERIAL
        else:
            m, uv = self._convert(mat)
        self._mat_index[key] = (len(self.materials), uv)
        self.materials.append(m)
        return self._mat_index[key]

    def slot_materials(self, ob, slot_mats: list) -> list[tuple[int, str | None]]:
        return [self.material(m) for m in slot_mats] or [self.material(None)]

    def _convert(self, mat) -> tuple[Material, str | None]:
        shader = surface_shader(mat)
        base = _rgb(mat.diffuse_color)
        emission = (0.0, 0.0, 0.0)
        tex, uv = -1, None
        if shader is not None:
            t = shader.type
            if t == "BSDF_PRINCIPLED":
                base = _rgb(shader.inputs["Base Color"].default_value)
                s = float(shader.inputs["Emission Strength"].default_value)
                c = _rgb(shader.inputs["Emission Color"].default_value)
                emission = tuple(x * s for x in c)
            elif t == "BSDF_DIFFUSE":
                base = _rgb(shader.inputs["Color"].default_value)
            elif t == "EMISSION":
                base = (0.0, 0.0, 0.0)
                s = float(shader.inputs["Strength"].default_value)
                emission = tuple(x * s for x in _rgb(shader.inputs["Color"].default_value))
            img_node = base_color_image_node(mat)
            if img_node is not None:
                if img_node.image is None:
                    raise InputError("the Image Texture node has no image",
                                     subject=f'material "{mat.name}"',
                                     fix="choose an image or remove the node", code="E-BAD-IMAGE")
                tex = self.texture(img_node.image)
                base = (1.0, 1.0, 1.0)
                uv = image_uv_map(img_node)
        return Material(mat.name, base, tex, emission), uv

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
