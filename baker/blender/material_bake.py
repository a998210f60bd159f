"""The Cycles fallback for node trees baker cannot read: Cycles bakes a material input (base
colour, alpha, emission, a scalar such as roughness) to an image on the object's UV map.

An input is baked by wiring whatever feeds it into an Emission shader (strength 1, or the
material's Emission Strength for ``Emission``) on a copy of the material and baking Cycles'
``EMIT`` pass, so a procedural texture, a math node, a Color Attribute (vertex colours) or a
node group gives exactly the values Cycles' own shading sees at each texel centre (jittered
over the texel by the ``samples``: the image is the texel's average). ``Diffuse Color`` is the
one input baked otherwise: Cycles' ``DIFFUSE`` pass with Color only, the diffuse albedo of a
shader baker does not model (a Toon or Sheen BSDF, a shader node group).

Images come back as (H, W, 3) float32 linear, row 0 = top (v = 1), as ``Scene.textures``.
Importing this module does not import bpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cycles_setup import configure_cycles, restore_settings, saved_settings, select_only

FALLBACK_SIZE = 128  # texels on a side of each baked input image
FALLBACK_SAMPLES = 16  # Cycles samples per texel (anti-aliasing of the procedural pattern)
FALLBACK_MARGIN = 4  # texels of Cycles' bake margin (bilinear lookups near chart edges)
_IMAGE = "baker_fallback_{}"


@dataclass(frozen=True)
class Request:
    """One input of one material slot to bake.

    kind:     "Base Color", "Alpha", "Emission", "Diffuse Color" or a scalar input's name
    node:     name of the node whose input is baked ("" for "Diffuse Color")
    socket:   identifier of that input ("" for "Diffuse Color")
    strength: identifier of the node's Emission Strength input ("Emission" only, else "")
    invert:   the value used is 1 - the baked one (a Mix Shader's factor whose second shader
              is the transparent one)
    constant: the (r, g, b) value used where Cycles cannot bake it (no UV map, an object that
              is not in the view layer): the input's own constant
    """

    kind: str
    node: str = ""
    socket: str = ""
    strength: str = ""
    invert: bool = False
    constant: tuple = ()


def bake_inputs(bpy, ob, requests: dict[int, list[Request]], uv_map: str | None, *,
                size: int = FALLBACK_SIZE, samples: int = FALLBACK_SAMPLES) -> dict:
    """Bake ``requests`` ({material slot index: [Request]}) of object ``ob`` on its UV map
    ``uv_map`` (None: the active render map); {(slot, kind): (size, size, 3) float32 image}
    and {(slot, "coverage"): (size, size) bool texels baked}.

    The object's materials, selection, visibility and the render settings are restored
    afterwards; the temporary materials and images are removed. Raises RuntimeError when
    Cycles refuses the bake (no UV map, the object not in the view layer).
    """
    sc = bpy.context.scene
    view_layer = bpy.context.view_layer
    if ob.name not in view_layer.objects:
        raise RuntimeError(f"object {ob.name!r} is not in the view layer")
    uv_layers = getattr(ob.data, "uv_layers", None)
    if uv_layers is None or len(uv_layers) == 0:
        raise RuntimeError(f"object {ob.name!r} has no UV map")
    if uv_map is None:
        uv_map = next((u.name for u in uv_layers if u.active_render), uv_layers[0].name)
    saved = _Saved(bpy, sc, view_layer, ob)
    out = {}
    try:
        configure_cycles(sc, samples)
        kinds = sorted({r.kind for reqs in requests.values() for r in reqs})
        for kind in kinds:
            images, temp, shared = {}, [], {}
            # a material in several slots: every slot of it bakes into the first one's image
            first = {}
            for s in sorted(requests):
                if saved.materials[s] is not None:
                    first.setdefault(saved.materials[s].name, s)
            for s, slot in enumerate(ob.material_slots):
                src = saved.materials[s]
                owner = first.get(src.name) if src is not None else None
                req = next((r for r in requests.get(owner, ()) if r.kind == kind), None) if owner is not None else None
                if owner is not None and owner in shared:
                    img = shared[owner]
                else:
                    img = bpy.data.images.new(_IMAGE.format(f"{s}_{kind}"), size, size, alpha=True,
                                              float_buffer=True, is_data=True)
                    img.generated_color = (0.0, 0.0, 0.0, 0.0)  # alpha 0: texels the bake leaves
                    img.colorspace_settings.name = "Non-Color"
                    temp.append(img)
                    if owner is not None:
                        shared[owner] = img
                if req is None or src is None:
                    m = _black(bpy)
                elif kind == "Diffuse Color" or not req.node:
                    m = src.copy()  # the whole material: its Diffuse Color or Emit bake
                else:
                    m = _wired(src.copy(), req)
                temp.append(m)
                _target(m, img)
                slot.material = m
                if req is not None and src is not None and owner == s:
                    images[s] = (img, req)
            select_only(view_layer, [ob])
            btype = "DIFFUSE" if kind == "Diffuse Color" else "EMIT"
            extra = {"pass_filter": {"COLOR"}} if btype == "DIFFUSE" else {}
            result = bpy.ops.object.bake(type=btype, margin=FALLBACK_MARGIN, margin_type="EXTEND",
                                         use_clear=True, uv_layer=uv_map, target="IMAGE_TEXTURES",
                                         save_mode="INTERNAL", use_selected_to_active=False, **extra)
            if "FINISHED" not in result:
                raise RuntimeError(f"Cycles did not bake {kind} (returned {sorted(result)})")
            for s, (img, req) in images.items():
                px, covered = read_image(img, coverage=True)
                out[(s, kind)] = (1.0 - px) if req.invert else px
                out[(s, "coverage")] = covered
            for s, slot in enumerate(ob.material_slots):
                slot.material = saved.materials[s]
            for t in temp:
                (bpy.data.images if isinstance(t, bpy.types.Image) else bpy.data.materials).remove(t)
    finally:
        saved.restore()
    return out


def read_image(img, coverage: bool = False):
    """(H, W, 3) float32 linear pixels of a float bpy image, row 0 = top; with ``coverage``
    also the (H, W) bool texels Cycles baked (alpha > 0, margin included)."""
    w, h = (int(s) for s in img.size)
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(h, w, 4)[::-1]
    rgb = np.ascontiguousarray(px[..., :3])
    return (rgb, px[..., 3] > 0) if coverage else rgb


def _wired(m, req: Request):
    """Material ``m`` (a copy) with what feeds input ``req`` wired into an Emission shader on
    its active output: the input's link, or its constant value."""
    nt = m.node_tree
    node = nt.nodes[req.node]
    sock = next(i for i in node.inputs if i.identifier == req.socket)
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 1.0
    _feed(nt, sock, em.inputs["Color"])
    if req.strength:
        st = next(i for i in node.inputs if i.identifier == req.strength)
        _feed(nt, st, em.inputs["Strength"])
    out = _output(nt)
    for link in list(out.inputs["Surface"].links):
        nt.links.remove(link)
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return m


def _feed(nt, src_input, dst_input) -> None:
    """Link what feeds ``src_input`` to ``dst_input``, or copy its constant value."""
    if src_input.is_linked:
        nt.links.new(src_input.links[0].from_socket, dst_input)
        return
    v = src_input.default_value
    if dst_input.type == "RGBA":
        dst_input.default_value = (*v[:3], 1.0) if hasattr(v, "__len__") else (v, v, v, 1.0)
    else:
        dst_input.default_value = float(v) if not hasattr(v, "__len__") else float(sum(v[:3]) / 3)


def _output(nt):
    outs = [n for n in nt.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
    for n in outs:
        if n.is_active_output and n.target in ("ALL", "CYCLES"):
            return n
    if outs:
        return outs[0]
    return nt.nodes.new("ShaderNodeOutputMaterial")


def _black(bpy):
    m = bpy.data.materials.new("baker_fallback_black")
    m.use_nodes = True
    nt = m.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return m


def _target(m, img) -> None:
    nt = m.node_tree
    node = nt.nodes.new("ShaderNodeTexImage")
    node.image = img
    for n in nt.nodes:
        n.select = False
    node.select = True
    nt.nodes.active = node


class _Saved:
    """What the fallback changes, to put back: slot materials, selection, visibility, the
    render and bake settings."""

    def __init__(self, bpy, sc, view_layer, ob):
        self.sc, self.view_layer, self.ob = sc, view_layer, ob
        self.materials = [slot.material for slot in ob.material_slots]
        self.selected = [o for o in view_layer.objects if o.select_get()]
        self.active = view_layer.objects.active
        self.vis = (ob.hide_viewport, ob.hide_select, ob.hide_get())
        self.settings = saved_settings(sc)

    def restore(self) -> None:
        ob = self.ob
        for s, slot in enumerate(ob.material_slots):
            if s < len(self.materials):
                slot.material = self.materials[s]
        for o in self.view_layer.objects:
            o.select_set(o in self.selected)
        self.view_layer.objects.active = self.active
        ob.hide_viewport, ob.hide_select = self.vis[0], self.vis[1]
        ob.hide_set(self.vis[2])
        restore_settings(self.sc, self.settings)
