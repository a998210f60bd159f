"""Write a lightmapped copy of a .blend: a ``LightmapUV`` layer on every baked object and,
optionally, the lightmaps packed as images.

A lightmap UV is per triangle corner and a polygon may be split across charts, so each baked
object's mesh is replaced by a triangulated copy of its evaluated mesh (modifiers applied and
removed), built so that polygon ``t`` of the new mesh is loop triangle ``t`` of the extraction,
corner for corner. Every attribute is carried over (UV maps, colours, material indices,
creases, ...); the evaluated corner normals are stored as custom normals so that shading (and
a re-extraction) gives the same normals as the source.

The input file is never written; the output is saved beside its final name and renamed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError
from ..io import atomic_path
from ..scene import Scene
from .extract import (ATLAS_PROP, LIGHTMAP_UV, _matrix, open_blend, quiet_stdout, realize_instances,
                      render_evaluation, render_visible_objects)

LIGHTMAP_IMAGE = "baker_lightmap_{:02d}"

# attribute data_type -> (foreach key, components, numpy dtype)
_ATTR = {
    "FLOAT": ("value", 1, np.float32),
    "INT": ("value", 1, np.int32),
    "INT8": ("value", 1, np.int32),
    "BOOLEAN": ("value", 1, np.bool_),
    "FLOAT2": ("vector", 2, np.float32),
    "INT32_2D": ("value", 2, np.int32),
    "FLOAT_VECTOR": ("vector", 3, np.float32),
    "FLOAT_COLOR": ("color", 4, np.float32),
    "BYTE_COLOR": ("color", 4, np.float32),
    "QUATERNION": ("value", 4, np.float32),
    "FLOAT4X4": ("value", 16, np.float32),
}
_SKIP_ATTRS = {"position", "sharp_face", "custom_normal"}


def write_lightmapped_blend(src_blend: str | Path, out_path: str | Path, scene: Scene,
                            uvs: np.ndarray, atlas_of_object: Mapping[str, int] | Sequence[int],
                            images: Sequence[np.ndarray] | None = None) -> Path:
    """Save a copy of ``src_blend`` at ``out_path`` with lightmap UVs (and images).

    scene:           the Scene extracted from ``src_blend`` (`load_blend`); its objects say
                     which Blender objects get a layer and their triangle ranges
    uvs:             (T, 3, 2) float32 lightmap UV of every triangle corner, scene order
    atlas_of_object: {object name: atlas index} or a sequence, one per scene object; stored
                     as the object property ``baker_lightmap_atlas``
    images:          optional list of (H, W, 3) float32 linear lightmaps (row 0 = top),
                     packed as float images ``baker_lightmap_00``, ``_01``, ...
    Returns the output path. Objects with ``bake=False`` get no layer and are left as they are.
    """
    src, out = Path(src_blend), Path(out_path)
    if out.exists() and src.exists() and out.resolve() == src.resolve():
        raise OutputError("the output would overwrite the input file", subject=f'file "{out}"',
                          fix="write the lightmapped .blend to another path",
                          code="E-OUT-IS-INPUT")
    uvs = np.asarray(uvs, np.float32)
    if uvs.shape != (scene.num_triangles, 3, 2):
        raise InputError(f"lightmap UVs have shape {uvs.shape}, expected "
                         f"{(scene.num_triangles, 3, 2)}", subject="lightmap UVs",
                         code="E-BAD-SCENE")
    if isinstance(atlas_of_object, Mapping):
        atlas = [int(atlas_of_object.get(o.name, 0)) for o in scene.objects]
    else:
        atlas = [int(a) for a in atlas_of_object]
        if len(atlas) != len(scene.objects):
            raise InputError(f"{len(atlas)} atlas indices for {len(scene.objects)} objects",
                             subject="atlas_of_object", code="E-BAD-SCENE")

    bpy = open_blend(src)
    realize_instances(bpy)  # each instance a real object named as the Scene names it
    bpy_scene = bpy.context.scene
    view_layer = bpy.context.view_layer
    baked = [(i, o) for i, o in enumerate(scene.objects) if o.bake]
    built = {}
    visible = render_visible_objects(bpy_scene, view_layer)
    with render_evaluation(bpy, visible) as dg:
        for i, info in baked:
            ob = bpy.data.objects.get(info.name)
            if ob is None:
                raise InputError("the object is not in the file", subject=f'object "{info.name}"',
                                 fix="extract the scene from this very .blend", code="E-NO-OBJECT")
            built[info.name] = _triangulated_copy(bpy, ob, dg, uvs[scene.object_triangles(i)])
    for i, info in baked:
        ob = install_mesh(bpy, bpy.data.objects[info.name], built[info.name])
        ob[ATLAS_PROP] = atlas[i]
    if images is not None:
        for k, img in enumerate(images):
            pack_image(bpy, LIGHTMAP_IMAGE.format(k), img)
    with atomic_path(out) as tmp:
        tmp_blend = tmp.with_name(tmp.name + ".blend")
        try:
            with quiet_stdout():
                bpy.ops.wm.save_as_mainfile(filepath=str(tmp_blend), copy=True, compress=False,
                                            relative_remap=True)
            tmp_blend.replace(tmp)
        except RuntimeError as e:
            raise OutputError(f"Blender cannot save the file ({e})", subject=f'file "{out}"',
                              fix="choose a writable output path", code="E-OUT-NOT-WRITABLE") from None
        finally:
            tmp_blend.unlink(missing_ok=True)
    return out


def pack_image(bpy, name: str, image: np.ndarray):
    """Create (or replace) a packed float image ``name`` from (H, W, 3) float32, row 0 = top."""
    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"lightmap image has shape {img.shape}, expected (H, W, 3)",
                         subject=f'image "{name}"', code="E-BAD-IMAGE")
    H, W = img.shape[:2]
    old = bpy.data.images.get(name)
    if old is not None:
        bpy.data.images.remove(old)
    im = bpy.data.images.new(name, W, H, alpha=False, float_buffer=True, is_data=False)
    rgba = np.ones((H, W, 4), np.float32)
    rgba[..., :3] = img[::-1]
    im.pixels.foreach_set(rgba.ravel())
    im.file_format = "OPEN_EXR"
    im.pack()
    im.use_fake_user = True
    return im


def install_mesh(bpy, ob, new_me):
    """Give object ``ob`` the mesh ``new_me`` (its evaluated, triangulated copy with the
    lightmap UVs: modifiers already applied), in place for a mesh object (the old mesh removed
    when nothing else uses it), as a new mesh object of the same name otherwise (curves,
    text). Returns the object that holds it; the mesh takes its name."""
    if ob.type == "MESH":
        old = ob.data
        ob.modifiers.clear()  # already applied in new_me
        ob.data = new_me
        if old.users == 0:
            bpy.data.meshes.remove(old)
    else:
        ob = _replace_with_mesh_object(bpy, ob, new_me)
    new_me.name = ob.name
    return ob


def _triangulated_copy(bpy, ob, dg, lm_uvs: np.ndarray):
    """A new local-space triangle mesh whose polygon t is the evaluated mesh's loop triangle t
    (corners in the extraction's order), with every attribute and the corner normals kept and
    ``LightmapUV`` set from ``lm_uvs`` (T,3,2) in scene corner order."""
    ob_eval = ob.evaluated_get(dg)
    me = ob_eval.to_mesh(preserve_all_data_layers=True, depsgraph=dg)
    try:
        me.calc_loop_triangles()
        T, nv, nl = len(me.loop_triangles), len(me.vertices), len(me.loops)
        if T != lm_uvs.shape[0]:
            raise InputError(f"the object has {T} triangles, the scene {lm_uvs.shape[0]}",
                             subject=f'object "{ob.name}"',
                             fix="extract the scene from this very .blend", code="E-NO-OBJECT")
        tl = np.empty(T * 3, np.int32)
        me.loop_triangles.foreach_get("loops", tl)
        tp = np.empty(T, np.int32)
        me.loop_triangles.foreach_get("polygon_index", tp)
        corner_vert = np.empty(nl, np.int32)
        me.loops.foreach_get("vertex_index", corner_vert)
        co = np.empty(nv * 3, np.float32)
        me.vertices.foreach_get("co", co)
        cn = np.empty(nl * 3, np.float32)
        me.corner_normals.foreach_get("vector", cn)
        cn = cn.reshape(nl, 3)[tl]
        # Scene corners are swapped for mirrored objects (see extract.evaluated_triangles).
        if np.linalg.det(_matrix(ob_eval.matrix_world)[:3, :3]) < 0:
            lm_uvs = lm_uvs[:, [0, 2, 1]]

        new = bpy.data.meshes.new(ob.name + ".baker")
        new.vertices.add(nv)
        new.vertices.foreach_set("co", co)
        new.loops.add(3 * T)
        new.loops.foreach_set("vertex_index", corner_vert[tl])
        new.polygons.add(T)
        new.polygons.foreach_set("loop_start", np.arange(0, 3 * T, 3, dtype=np.int32))
        new.update(calc_edges=True)
        edge_map = _edge_map(me, new)
        index = {"POINT": None, "FACE": tp, "CORNER": tl, "EDGE": edge_map}
        for a in me.attributes:
            if a.name.startswith(".") or a.name in _SKIP_ATTRS or a.data_type not in _ATTR:
                continue
            if a.domain not in index:
                continue
            key, n, dt = _ATTR[a.data_type]
            src = np.empty(len(a.data) * n, dt)
            a.data.foreach_get(key, src)
            src = src.reshape(len(a.data), n)
            idx = index[a.domain]
            if idx is None:
                dst = src
            elif a.domain == "EDGE":
                dst = np.zeros((len(new.edges), n), dt)
                dst[idx >= 0] = src[idx[idx >= 0]]
            else:
                dst = src[idx]
            na = new.attributes.get(a.name) or new.attributes.new(a.name, a.data_type, a.domain)
            na.data.foreach_set(key, np.ascontiguousarray(dst).ravel())
        for m in me.materials:  # to_mesh's materials are evaluated copies: use the originals
            new.materials.append(None if m is None else m.original)
        _copy_active_layers(me, new)
        lm = new.uv_layers.get(LIGHTMAP_UV) or new.uv_layers.new(name=LIGHTMAP_UV, do_init=False)
        lm.data.foreach_set("uv", np.ascontiguousarray(lm_uvs, np.float32).ravel())
        new.normals_split_custom_set(cn)  # all faces smooth: custom normals decide everything
        new.update()
        return new
    finally:
        ob_eval.to_mesh_clear()


def _copy_active_layers(src, dst) -> None:
    act = src.uv_layers.active
    ren = next((u for u in src.uv_layers if u.active_render), None)
    if act is not None and act.name in dst.uv_layers:
        dst.uv_layers.active = dst.uv_layers[act.name]
    if ren is not None and ren.name in dst.uv_layers:
        dst.uv_layers[ren.name].active_render = True
    ca = src.color_attributes
    if ca.active_color_name and ca.active_color_name in dst.color_attributes:
        dst.color_attributes.active_color = dst.color_attributes[ca.active_color_name]
    if ca.default_color_name and ca.default_color_name in dst.color_attributes:
        dst.color_attributes.render_color_index = dst.color_attributes.find(ca.default_color_name)


def _edge_map(src, dst) -> np.ndarray:
    """For each edge of ``dst``, the index of the same (unordered) vertex pair in ``src``, or -1."""
    def keys(me):
        e = np.empty(len(me.edges) * 2, np.int64)
        me.edges.foreach_get("vertices", e)
        e = np.sort(e.reshape(-1, 2), axis=1)
        return e[:, 0] * (len(me.vertices) + 1) + e[:, 1]

    ks, kd = keys(src), keys(dst)
    if len(ks) == 0:
        return np.full(len(kd), -1, np.int64)
    order = np.argsort(ks, kind="stable")
    pos = np.clip(np.searchsorted(ks[order], kd), 0, len(ks) - 1)
    found = ks[order][pos] == kd
    return np.where(found, order[pos], -1)


def _replace_with_mesh_object(bpy, ob, new_me):
    """Swap a curve / text / surface / metaball object for a mesh object of the same name,
    transform, parent, children, collections, material slots and custom properties."""
    name = ob.name
    new_ob = bpy.data.objects.new(name + ".baker", new_me)
    for coll in ob.users_collection:
        coll.objects.link(new_ob)
    new_ob.parent = ob.parent
    new_ob.parent_type = ob.parent_type
    new_ob.matrix_parent_inverse = ob.matrix_parent_inverse.copy()
    new_ob.matrix_basis = ob.matrix_basis.copy()
    for attr in ("hide_render", "hide_viewport", "visible_camera", "visible_diffuse",
                 "visible_glossy", "visible_transmission", "visible_volume_scatter",
                 "visible_shadow", "is_holdout", "is_shadow_catcher"):
        if hasattr(ob, attr):
            setattr(new_ob, attr, getattr(ob, attr))
    for k in ob.keys():
        new_ob[k] = ob[k]
    for s_old, s_new in zip(ob.material_slots, new_ob.material_slots):
        if s_old.link == "OBJECT":
            s_new.link = "OBJECT"
            s_new.material = s_old.material
    for child in list(ob.children):
        mpi = child.matrix_parent_inverse.copy()
        child.parent = new_ob
        child.matrix_parent_inverse = mpi
    bpy.data.objects.remove(ob)
    new_ob.name = name
    return new_ob
