"""Between the open file and baker: the scene out (with the add-on's per-object settings), the
lightmap UVs and the lightmaps in, and the material previews (albedo x lightmap, the texel
checker) that come off again without a trace. No bake logic: that is ``baker``'s."""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path

import bpy

from baker.blender.extract import ATLAS_PROP, LIGHTMAP_UV
from baker.errors import InputError, SettingsError

from .properties import bake_settings

LIGHTMAP_IMAGE = "baker_lightmap_{:02d}"  # == baker.blender.writeback.LIGHTMAP_IMAGE
PREVIEW = "baker_preview"  # prefix of the preview's nodes; the material property that undoes it


# ----------------------------------------------------------------------------- settings and paths

def settings_of(scene) -> dict:
    return bake_settings(scene.baker)


def output_dir(scene) -> Path:
    """The scene's output folder: the setting, else ``baked/<file name>/`` beside the .blend
    (an unsaved file: under the system's temporary folder)."""
    if scene.baker.output_dir:
        return Path(bpy.path.abspath(scene.baker.output_dir)).resolve()
    if bpy.data.filepath:
        f = Path(bpy.data.filepath)
        return f.parent / "baked" / f.stem
    return Path(tempfile.gettempdir()) / "baker" / "baked" / "untitled"


def layout_of(scene) -> dict | None:
    return json.loads(scene.baker.layout) if scene.baker.layout else None


# ----------------------------------------------------------------------------- the scene out

def extract(context, *, require_uvs: bool = False):
    """The context scene as a `baker.scene.Scene`, the objects' add-on settings applied: Bake
    This Object off -> no lightmap; Cast and Bounce off too -> left out. Raises SettingsError
    E-CAST-RECEIVE for an object that would get a lightmap without casting."""
    from baker.blender.extract import scene_from_current
    from baker.rebake import without_objects

    cfg = settings_of(context.scene)
    root = None if cfg["allow_external_files"] or not bpy.data.filepath else Path(bpy.data.filepath).parent
    sc = scene_from_current(context.scene, image_root=root)
    objects, drop = [], []
    for o in sc.objects:
        ob = bpy.data.objects.get(o.name)
        props = ob.baker if ob is not None else None
        receive = o.bake and (props is None or props.receive)
        if props is not None and not props.cast:
            if receive:
                raise SettingsError("an object that gets a lightmap also casts and bounces light",
                                    subject=f'object "{o.name}"', code="E-CAST-RECEIVE",
                                    fix="turn Cast and Bounce on, or Bake This Object off")
            drop.append(o.name)
        objects.append(replace(o, bake=receive))
    sc = without_objects(replace(sc, objects=tuple(objects)), drop)
    if require_uvs and sc.lightmap_uvs is None:
        raise InputError("some objects have no LightmapUV layer", subject="scene", fix="unwrap first",
                         code="E-NO-LIGHTMAP-UV")
    return sc


def _layout_inputs(context) -> dict:
    """What a layout depends on besides the meshes: the charting settings and the objects'
    texel density scales."""
    cfg = settings_of(context.scene)
    return {"texels_per_unit": cfg["texels_per_unit"], "max_size": cfg["max_size"], "padding": cfg["padding"],
            "scales": {ob.name: round(ob.baker.texel_scale, 6) for ob in context.scene.objects
                       if ob.type in ("MESH", "CURVE", "SURFACE", "FONT", "META")}}


def needs_unwrap(context) -> bool:
    """No layout yet, one made with other charting settings or texel scales, or a baked mesh
    without its LightmapUV layer / atlas index."""
    layout = layout_of(context.scene)
    if layout is None or layout.get("inputs") != json.loads(json.dumps(_layout_inputs(context))):
        return True
    for ob in context.scene.objects:
        if ob.type == "MESH" and ob.baker.receive and not ob.hide_render:
            if LIGHTMAP_UV not in ob.data.uv_layers or ATLAS_PROP not in ob:
                return True
    return False


def unwrap(context) -> dict:
    """Chart and pack the scene (`baker.rebake.unwrap`), write the LightmapUV layers into the
    open file (each baked object's mesh becomes its triangulated evaluated mesh, as in the
    lightmapped .blend of a command-line bake) and record the layout. Returns the layout."""
    from baker.rebake import unwrap as unwrap_scene

    if context.mode != "OBJECT" and bpy.ops.object.mode_set.poll():
        bpy.ops.object.mode_set(mode="OBJECT")
    sc = extract(context)
    scales = {o.name: bpy.data.objects[o.name].baker.texel_scale for o in sc.objects}
    atlas, layout = unwrap_scene(sc, texel_scale=scales, **settings_of(context.scene))
    write_uvs(context, sc, atlas.uvs, atlas.object_atlas)
    context.scene.baker.layout = json.dumps(dict(layout, inputs=_layout_inputs(context)))
    return layout


def write_uvs(context, sc, uvs, object_atlas) -> None:
    """LightmapUV from ``uvs`` (T,3,2) onto every baked object of ``sc`` in the open file."""
    from baker.blender.extract import render_evaluation, render_visible_objects
    from baker.blender.writeback import _triangulated_copy, install_mesh

    baked = [(i, o) for i, o in enumerate(sc.objects) if o.bake]
    visible = render_visible_objects(context.scene, context.view_layer)
    built = {}
    with render_evaluation(bpy, visible) as dg:
        for i, o in baked:
            built[o.name] = _triangulated_copy(bpy, bpy.data.objects[o.name], dg, uvs[sc.object_triangles(i)])
    for i, o in baked:
        ob = install_mesh(bpy, bpy.data.objects[o.name], built[o.name])
        ob[ATLAS_PROP] = int(object_atlas[i])


def export(context, job_dir: Path) -> tuple[Path, Path]:
    """The scene bundle (``scene.npz``) and a copy of the open file (the lightmapped .blend a
    validation reads) in ``job_dir``, both with any preview taken off."""
    from baker.blender.extract import quiet_stdout
    from baker.scene import save

    mode = context.scene.baker.preview
    if mode:  # the preview's emission shaders are not the scene's materials
        remove_preview(context)
    try:
        sc = extract(context, require_uvs=True)
        npz, blend = job_dir / "scene.npz", job_dir / "lightmapped.blend"
        save(sc, npz)
        with quiet_stdout():
            bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True, compress=False)
    finally:
        if mode:
            apply_preview(context, mode)
    return npz, blend


# ----------------------------------------------------------------------------- the lightmaps in

def load_results(context, out: Path) -> list:
    """The bake in ``out`` as images ``baker_lightmap_00``, ... of the open file (read from the
    EXRs there, reloaded when they exist already). Returns the images."""
    from baker.manifest import load_manifest, resolve_inside

    manifest = load_manifest(out)
    images = []
    for a in manifest["atlases"]:
        path = str(resolve_inside(out, a["file"]))
        name = LIGHTMAP_IMAGE.format(a["index"])
        img = bpy.data.images.get(name)
        if img is None:
            img = bpy.data.images.load(path)
            img.name = name
        else:
            img.filepath = path
            img.reload()
        img.use_fake_user = True  # saved with the file while no material uses it yet
        if bpy.data.filepath:
            try:
                img.filepath = bpy.path.relpath(path)
            except ValueError:  # another drive
                pass
        images.append(img)
    context.scene.baker.last_output = str(out)
    return images


def clear(context) -> None:
    """Take the preview off, delete the lightmap images, the LightmapUV layers, the atlas
    indices and the layout."""
    remove_preview(context)
    for img in [i for i in bpy.data.images if i.name.startswith("baker_lightmap_")]:
        bpy.data.images.remove(img)
    for ob in context.scene.objects:
        if ob.type == "MESH" and LIGHTMAP_UV in ob.data.uv_layers:
            ob.data.uv_layers.remove(ob.data.uv_layers[LIGHTMAP_UV])
        if ATLAS_PROP in ob:
            del ob[ATLAS_PROP]
    b = context.scene.baker
    b.layout = b.verdict = b.report = b.message = b.last_output = ""


# ----------------------------------------------------------------------------- previews

def _baked_materials(context) -> list:
    mats = []
    for ob in context.scene.objects:
        if ob.type != "MESH" or LIGHTMAP_UV not in ob.data.uv_layers:
            continue
        for slot in ob.material_slots:
            m = slot.material
            if m is not None and m.use_nodes and m not in mats:
                mats.append(m)
    return mats


def _output(nt):
    outs = [n for n in nt.nodes if n.type == "OUTPUT_MATERIAL"]
    return next((n for n in outs if n.is_active_output), outs[0] if outs else None)


def apply_preview(context, mode: str) -> int:
    """Show the lightmaps (``mode`` "LIGHTMAP": albedo x lightmap through LightmapUV, as
    emission) or the texel grid ("CHECKER": one checker cell per lightmap texel) on every
    material of a lightmapped object. Returns the number of materials changed."""
    remove_preview(context)
    layout = layout_of(context.scene) or {"sizes": []}
    sizes = [tuple(s) for s in layout["sizes"]]
    n = len(sizes) if mode == "CHECKER" else len([i for i in bpy.data.images if i.name.startswith("baker_lightmap_")])
    if n == 0:
        return 0
    count = 0
    for mat in _baked_materials(context):
        nt = mat.node_tree
        out = _output(nt)
        if out is None:
            continue
        link = out.inputs["Surface"].links[0] if out.inputs["Surface"].is_linked else None
        record = {"mode": mode, "output": out.name,
                  "from_node": link.from_node.name if link else "",
                  "from_socket": link.from_socket.identifier if link else ""}
        _build_preview(nt, out, link.from_node if link else None, mode, n, sizes)
        mat[PREVIEW] = json.dumps(record)
        count += 1
    context.scene.baker.preview = mode
    return count


def _build_preview(nt, out, shader, mode, n, sizes) -> None:
    def node(kind, **attrs):
        nd = nt.nodes.new(kind)
        nd.name = nd.label = f"{PREVIEW}.{kind}.{len(nt.nodes)}"
        nd.location = (out.location.x - 200, out.location.y - 300)
        for k, v in attrs.items():
            setattr(nd, k, v)
        return nd

    uv = node("ShaderNodeUVMap", uv_map=LIGHTMAP_UV)
    attr = node("ShaderNodeAttribute", attribute_type="OBJECT", attribute_name=ATLAS_PROP)
    total = None
    for k in range(n):
        if mode == "CHECKER":
            scale = node("ShaderNodeVectorMath", operation="MULTIPLY")
            w, h = sizes[k]
            scale.inputs[1].default_value = (float(w), float(h), 1.0)
            nt.links.new(uv.outputs["UV"], scale.inputs[0])
            src = node("ShaderNodeTexChecker")
            src.inputs["Scale"].default_value = 1.0
            nt.links.new(scale.outputs["Vector"], src.inputs["Vector"])
        else:
            src = node("ShaderNodeTexImage", image=bpy.data.images.get(LIGHTMAP_IMAGE.format(k)),
                       interpolation="Linear", extension="EXTEND")
            nt.links.new(uv.outputs["UV"], src.inputs["Vector"])
        color = src.outputs["Color"]
        if n > 1:  # objects on atlas k see image k: the object's atlas index, compared with k
            cmp = node("ShaderNodeMath", operation="COMPARE")
            cmp.inputs[1].default_value, cmp.inputs[2].default_value = float(k), 0.5
            nt.links.new(attr.outputs["Fac"], cmp.inputs[0])
            sc = node("ShaderNodeVectorMath", operation="SCALE")
            nt.links.new(color, sc.inputs[0])
            nt.links.new(cmp.outputs["Value"], sc.inputs["Scale"])
            color = sc.outputs["Vector"]
        if total is not None:
            add = node("ShaderNodeVectorMath", operation="ADD")
            nt.links.new(total, add.inputs[0])
            nt.links.new(color, add.inputs[1])
            color = add.outputs["Vector"]
        total = color
    if mode == "LIGHTMAP":  # outgoing radiance = albedo x texel
        mul = node("ShaderNodeVectorMath", operation="MULTIPLY")
        albedo = None
        if shader is not None:
            albedo = shader.inputs.get("Base Color") or shader.inputs.get("Color")
        if albedo is not None and albedo.is_linked:
            nt.links.new(albedo.links[0].from_socket, mul.inputs[0])
        else:
            mul.inputs[0].default_value = tuple(albedo.default_value)[:3] if albedo is not None else (0.8, 0.8, 0.8)
        nt.links.new(total, mul.inputs[1])
        total = mul.outputs["Vector"]
    emit = node("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    nt.links.new(total, emit.inputs["Color"])
    nt.links.new(emit.outputs["Emission"], out.inputs["Surface"])


def remove_preview(context=None) -> int:
    """Undo `apply_preview` on every material: its nodes gone, the surface linked as before,
    the record deleted. Returns the number of materials restored."""
    count = 0
    for mat in bpy.data.materials:
        if PREVIEW not in mat:
            continue
        record = json.loads(mat[PREVIEW])
        nt = mat.node_tree
        for nd in [nd for nd in nt.nodes if nd.name.startswith(PREVIEW + ".")]:
            nt.nodes.remove(nd)
        out = nt.nodes.get(record["output"])
        src = nt.nodes.get(record["from_node"]) if record["from_node"] else None
        if out is not None and src is not None:
            sock = next((s for s in src.outputs if s.identifier == record["from_socket"]), None)
            if sock is not None:
                nt.links.new(sock, out.inputs["Surface"])
        del mat[PREVIEW]
        count += 1
    if context is not None:
        context.scene.baker.preview = ""
    return count
