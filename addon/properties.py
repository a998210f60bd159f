"""The add-on's settings, saved in the .blend: PropertyGroups generated from
``baker.settings.SETTINGS`` (one source of truth: the command line's defaults), plus the
add-on's own (output folder, validation) and the per-object settings.

A setting whose default is None ("the method's default", "unbounded", "all cores") becomes two
properties: ``<name>_set`` (off: the default) and ``<name>`` (the value used when it is on).
Values are in the command line's units (GB where the option says GB); `bake_settings` turns
them into `baker.bake` keywords.
"""

from __future__ import annotations

import re

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from baker import settings as table
from baker.validate.defaults import DEFAULT_SPP

# the value an optional setting (default None) starts from when an artist turns it on
PLACEHOLDERS = {"samples": 128, "bounces": 8, "texels_per_unit": 32.0, "threads": 4,
                "adaptive_error": 0.02, "max_memory": 8.0, "max_seconds": 600.0}
MAIN = ("method", "texels_per_unit", "max_size", "samples", "bounces", "denoise")  # the main panel's


def plain(text: str) -> str:
    """Markdown help -> a tooltip (links and backticks dropped)."""
    return re.sub(r"\[([^\]]+)\]\([^)]*\)", r"\1", text).replace("`", "")


def _label(name: str) -> str:
    return name.replace("_", " ").capitalize()


def setting_properties() -> dict:
    """{property name: bpy property} for every row of SETTINGS (and the ``_set`` switches)."""
    props = {}
    for s in table.SETTINGS:
        tip = plain(s.help) + f" (default: {plain(s.default_text())})"
        value = s.cli_default if s.default is not None else PLACEHOLDERS.get(s.name, s.type())
        choices = s.allowed()
        if s.type is bool:
            props[s.name] = BoolProperty(name=_label(s.name), description=tip, default=bool(s.default))
        elif choices:
            items = [(c, c, "") for c in choices]
            props[s.name] = EnumProperty(name=_label(s.name), description=tip, items=items,
                                         default=value if value in choices else choices[0])
        elif s.type is int:
            props[s.name] = IntProperty(name=_label(s.name), description=tip, default=int(value), min=0)
        elif s.type is float:
            props[s.name] = FloatProperty(name=_label(s.name), description=tip, default=float(value),
                                          min=0.0, precision=4)
        else:
            props[s.name] = StringProperty(name=_label(s.name), description=tip, default=str(value or ""))
        if s.default is None:
            props[s.name + "_set"] = BoolProperty(
                name="Set", description=f"use the value given (off: {plain(s.default_text())})", default=False)
    return props


def bake_settings(group) -> dict:
    """{setting: value} keywords of `baker.bake` from a `BakerSceneSettings` (every setting;
    an optional one left off is None, its default)."""
    out = {}
    for s in table.SETTINGS:
        if s.default is None and not getattr(group, s.name + "_set"):
            out[s.name] = None
            continue
        v = getattr(group, s.name)
        if s.type is float:
            v = float(f"{v:.7g}")  # Blender stores float32: back to the decimal that was typed
        out[s.name] = s.from_cli(s.type(v))
    return out


class BakerObjectSettings(bpy.types.PropertyGroup):
    receive: BoolProperty(name="Bake This Object", default=True,
                          description="the object gets a lightmap (off: it only casts shadows and bounces light)")
    cast: BoolProperty(name="Cast and Bounce", default=True,
                       description="the object casts shadows and bounces light onto others (off with Bake "
                                   "This Object off: the bake ignores it)")
    texel_scale: FloatProperty(name="Texel Density Scale", default=1.0, min=0.01, max=100.0,
                               description="multiplies the scene's texels per unit on this object (2: twice "
                                           "the texels along each side); applied by Unwrap")


def _scene_annotations() -> dict:
    ann = setting_properties()
    ann.update(
        output_dir=StringProperty(name="Output Folder", subtype="DIR_PATH", default="",
                                  description="where the lightmaps are written, replaced whole by each bake "
                                              "(empty: baked/<file name>/ beside the .blend, like the command line)"),
        validate_after=BoolProperty(name="Validate After Bake", default=False,
                                    description="check each bake against Cycles when it ends (baker validate)"),
        validate_spp=IntProperty(name="Validation Samples", default=DEFAULT_SPP, min=4,
                                 description="Cycles samples per texel of the validation's reference"),
        layout=StringProperty(name="Layout", default="", options={"HIDDEN"},
                              description="the atlas sizes of the last unwrap (JSON)"),
        running=BoolProperty(name="Running", default=False, options={"SKIP_SAVE"}),
        progress=FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype="FACTOR",
                               options={"SKIP_SAVE"}),
        stage=StringProperty(name="Stage", default="", options={"SKIP_SAVE"}),
        message=StringProperty(name="Message", default=""),
        verdict=StringProperty(name="Verdict", default=""),
        report=StringProperty(name="Report", subtype="FILE_PATH", default=""),
        last_output=StringProperty(name="Last Output", subtype="DIR_PATH", default=""),
        preview=StringProperty(name="Preview", default="", description="the preview applied (LIGHTMAP, CHECKER)"),
    )
    return ann


BakerSceneSettings = type("BakerSceneSettings", (bpy.types.PropertyGroup,),
                          {"__annotations__": _scene_annotations(),
                           "__doc__": "Every bake setting (baker.settings.SETTINGS) and the add-on's own."})

CLASSES = (BakerObjectSettings, BakerSceneSettings)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.baker = PointerProperty(type=BakerSceneSettings)
    bpy.types.Object.baker = PointerProperty(type=BakerObjectSettings)


def unregister():
    del bpy.types.Object.baker
    del bpy.types.Scene.baker
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
