"""``baker export-gltf OUTDIR``: a bake's lightmapped scene as a .glb through Blender's bundled
glTF exporter, with the lightmap UVs as ``TEXCOORD_1`` and the lightmaps beside it.

Per baked object: its UV maps reordered so that ``LightmapUV`` comes last after the material
UVs (the exporter numbers UV maps in order: a mesh with one material UV map gets it as
``TEXCOORD_0`` and the lightmap as ``TEXCOORD_1``; a mesh with none gets a copy of the lightmap
UVs as ``TEXCOORD_0``); its atlas index and UV scale / offset (``[1, 1, 0, 0]``: baker packs
the atlas itself) in the node's extras (``baker_lightmap``) and in ``OUTDIR/gltf/manifest.json``;
its materials get the atlas's PNG preview as the glTF occlusion texture on ``TEXCOORD_1`` (the
slot three.js's ``aoMap`` and Godot's importer read through the second UV set), so the .glb
carries the lightmaps; the linear EXRs are copied beside it for engines that want HDR.

Importing this module does not import bpy; `add_cli` is the ``baker`` plugin hook.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from ..errors import InputError

# imports nothing heavy at module level: every `baker` run imports it to build its parser
LIGHTMAP_UV = "LightmapUV"  # == extract.LIGHTMAP_UV (tests/test_gltf.py)
GLTF_OUTPUT_GROUP = "glTF Material Output"  # the exporter's node group for occlusion


def export_gltf(bake_dir: str | Path, out: str | Path | None = None) -> Path:
    """Write ``<out>/scene.glb`` (default ``<bake_dir>/gltf/``), the lightmaps and a manifest
    from bake folder ``bake_dir`` (it must hold ``lightmapped.blend``). Returns the .glb path."""
    from ..io import read_json, write_json
    from .extract import open_blend, quiet_stdout

    bake_dir = Path(bake_dir)
    manifest = read_json(bake_dir / "manifest.json")
    if not manifest.get("blend"):
        raise InputError("the bake has no lightmapped.blend (baked from an OBJ or a bundle)",
                         subject=f'folder "{bake_dir}"', fix="bake the .blend to export glTF",
                         code="E-NO-BLEND")
    out = Path(out) if out is not None else bake_dir / "gltf"
    out.mkdir(parents=True, exist_ok=True)
    atlases = manifest["atlases"]
    for a in atlases:
        for key in ("file", "preview"):
            shutil.copyfile(bake_dir / a[key], out / a[key])
    bpy = open_blend(bake_dir / manifest["blend"])
    images = [bpy.data.images.load(str((out / a["preview"]).resolve()), check_existing=False)
              for a in atlases]
    atlas_of = {o["name"]: int(o["atlas"]) for o in manifest["objects"]}
    objects = []
    for ob in bpy.context.scene.objects:
        if ob.type != "MESH" or ob.name not in atlas_of or LIGHTMAP_UV not in ob.data.uv_layers:
            continue
        if ob.data.users > 1:
            ob.data = ob.data.copy()
        _lightmap_uv_last(ob.data)
        entry = {"name": ob.name, "atlas": atlas_of[ob.name], "uv_scale_offset": [1.0, 1.0, 0.0, 0.0],
                 "texcoord": 1, "lightmap": atlases[atlas_of[ob.name]]["file"],
                 "preview": atlases[atlas_of[ob.name]]["preview"]}
        ob["baker_lightmap"] = entry
        objects.append(entry)
        _occlusion_lightmap(bpy, ob, images[atlas_of[ob.name]])
    glb = out / "scene.glb"
    with quiet_stdout():
        bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB", export_extras=True,
                                  export_texcoords=True, export_normals=True, export_apply=True)
    write_json(out / "manifest.json", {"format": "baker-gltf", "version": 1, "glb": glb.name,
                                       "quantity": manifest.get("quantity"), "uv_layer": "TEXCOORD_1",
                                       "atlases": atlases, "objects": objects})
    return glb


def _lightmap_uv_last(me) -> None:
    """Reorder ``me``'s UV maps: the material ones first (a copy of the lightmap UVs if none),
    LightmapUV last."""
    import numpy as np

    layers = [(uv.name, _uv_data(me, uv, np)) for uv in me.uv_layers]
    lm = [d for n, d in layers if n == LIGHTMAP_UV][0]
    rest = [(n, d) for n, d in layers if n != LIGHTMAP_UV] or [("UVMap", lm.copy())]
    while me.uv_layers:
        me.uv_layers.remove(me.uv_layers[0])
    for name, data in rest + [(LIGHTMAP_UV, lm)]:
        layer = me.uv_layers.new(name=name)
        layer.data.foreach_set("uv", data.ravel())
    me.uv_layers.active_index = 0


def _uv_data(me, uv, np):
    """(2 L,) float32 the UVs of every loop of ``me`` in ``uv``."""
    data = np.empty(len(me.loops) * 2, np.float32)
    uv.data.foreach_get("uv", data)
    return data


def _occlusion_lightmap(bpy, ob, image) -> None:
    """Give every material of ``ob`` (private copies) the lightmap as its glTF occlusion
    texture, read through LightmapUV."""
    group = bpy.data.node_groups.get(GLTF_OUTPUT_GROUP)
    if group is None:
        group = bpy.data.node_groups.new(GLTF_OUTPUT_GROUP, "ShaderNodeTree")
        group.interface.new_socket("Occlusion", in_out="INPUT", socket_type="NodeSocketFloat")
    if len(ob.material_slots) == 0:
        ob.data.materials.append(bpy.data.materials.new(f"{ob.name}.baker"))
    for slot in ob.material_slots:
        mat = slot.material.copy() if slot.material is not None else bpy.data.materials.new(f"{ob.name}.baker")
        mat.use_nodes = True
        nt = mat.node_tree
        uv = nt.nodes.new("ShaderNodeUVMap")
        uv.uv_map = LIGHTMAP_UV
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = image
        g = nt.nodes.new("ShaderNodeGroup")
        g.node_tree = group
        nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
        nt.links.new(tex.outputs["Color"], g.inputs["Occlusion"])
        slot.material = mat


def add_cli(sub) -> None:
    """``baker export-gltf OUTDIR [--out DIR]`` (the `baker.cli.PLUGIN_COMMANDS` hook)."""
    p = sub.add_parser("export-gltf", help="export a bake as a .glb with the lightmaps (TEXCOORD_1)")
    p.add_argument("outdir", help="a bake folder (baker bake --out)")
    p.add_argument("--out", help="where to write (default: OUTDIR/gltf/)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.set_defaults(run=_run)


def _run(args) -> int:
    glb = export_gltf(args.outdir, args.out)
    print(f"wrote {glb}")
    return 0
