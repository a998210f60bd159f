"""The "Lightmaps" panel, in Properties > Render and in the 3D Viewport's sidebar (N > Lightmaps),
with sub-panels "Advanced" (every other bake setting) and "Object" (the active object's)."""

from __future__ import annotations

import bpy

from baker import settings as table

from . import jobs
from .properties import MAIN


def draw_setting(layout, group, s) -> None:
    """One setting of the table: an optional one as a Set switch beside its value."""
    if s.default is None:
        row = layout.row(align=True)
        row.prop(group, s.name + "_set", text="")
        sub = row.row(align=True)
        sub.active = getattr(group, s.name + "_set")
        sub.prop(group, s.name)
    else:
        layout.prop(group, s.name)


def draw_main(layout, context) -> None:
    b = context.scene.baker
    col = layout.column()
    if jobs.running() or b.running:
        col.progress(factor=b.progress, type="BAR", text=f"{b.stage} {100 * b.progress:.0f} %")
        col.operator("baker.cancel", icon="CANCEL")
    else:
        row = col.row(align=True)
        row.operator("baker.bake", icon="RENDER_STILL").selected_only = False
        row.operator("baker.bake", text="Rebake Selected").selected_only = True
    row = col.row(align=True)
    row.operator("baker.unwrap", icon="UV")
    row.operator("baker.texel_preview", icon="TEXTURE", text="Texel Preview")
    row = col.row(align=True)
    row.operator("baker.apply", icon="SHADING_TEXTURE")
    row.operator("baker.preview_off", text="Preview Off")
    row.operator("baker.clear", icon="TRASH", text="Clear")
    col.separator()
    for s in table.SETTINGS:
        if s.name in MAIN:
            draw_setting(col, b, s)
    col.prop(b, "output_dir")
    col.separator()
    row = col.row(align=True)
    row.prop(b, "validate_after")
    row.prop(b, "validate_spp", text="Samples")
    row = col.row(align=True)
    row.operator("baker.validate", icon="CHECKMARK")
    row.operator("baker.open_report", icon="URL")
    if b.verdict:
        col.label(text=f"Validation: {b.verdict}", icon="CHECKMARK" if b.verdict == "passed" else "ERROR")
    if b.message:
        col.label(text=b.message)


def draw_advanced(layout, context) -> None:
    b = context.scene.baker
    method = b.method
    col = layout.column()
    for s in table.SETTINGS:
        if s.name in MAIN:
            continue
        row = col.column()
        row.active = s.methods is None or method in s.methods  # greyed out: the method ignores it
        draw_setting(row, b, s)


def draw_object(layout, context) -> None:
    ob = context.object
    if ob is None:
        layout.label(text="No active object")
        return
    col = layout.column()
    col.prop(ob.baker, "receive")
    col.prop(ob.baker, "cast")
    sub = col.column()
    sub.active = ob.baker.receive
    sub.prop(ob.baker, "texel_scale")


class _Lightmaps:
    bl_label = "Lightmaps"

    def draw(self, context):
        draw_main(self.layout, context)


class _Advanced:
    bl_label = "Advanced"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        draw_advanced(self.layout, context)


class _Object:
    bl_label = "Object"

    def draw(self, context):
        draw_object(self.layout, context)


# where the panels are: Properties > Render, and the 3D Viewport's sidebar tab
PLACES = {
    "RENDER": {"bl_space_type": "PROPERTIES", "bl_region_type": "WINDOW", "bl_context": "render"},
    "VIEW3D": {"bl_space_type": "VIEW_3D", "bl_region_type": "UI", "bl_category": "Lightmaps"},
}


def _panels(prefix: str, place: dict) -> tuple:
    """The panel classes at one place: ``{prefix}_PT_baker`` and its sub-panels ``_advanced``
    and ``_object`` (Blender takes a panel's id from its class name)."""
    main = f"{prefix}_PT_baker"
    return (type(main, (_Lightmaps, bpy.types.Panel), dict(place)),
            type(f"{main}_advanced", (_Advanced, bpy.types.Panel), dict(place, bl_parent_id=main)),
            type(f"{main}_object", (_Object, bpy.types.Panel), dict(place, bl_parent_id=main)))


CLASSES = tuple(c for prefix, place in PLACES.items() for c in _panels(prefix, place))


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
