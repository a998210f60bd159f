"""Bakes into a layout made once, and rebakes of some objects only (what the Blender add-on runs).

The add-on unwraps a scene once (`unwrap`: xatlas at the scene's texel density times each
object's own scale), writes the lightmap UVs into the open file, and records the atlas sizes
(the *layout*). Every later bake uses that layout as it is (`layout_atlas`), so the UVs in the
file and the texels of the bake always agree. `bake` bakes every object into the layout or,
with ``selected``, only those objects:

- the other objects stay in the ray-tracing scene: they still cast shadows and bounce light
  (the path tracer traces through them; radiosity solves the whole scene and keeps only the
  selected objects' texels);
- the previous bake in ``out`` is the base: every valid texel of an unselected object is
  copied from it unchanged, byte for byte (lightmap, raw lightmap, variance), the selected
  objects' texels are replaced, the gutters are dilated again around the merged texels, and
  the seams are stitched with only the selected objects' texels moving;
- the layout must be the previous bake's (same atlas sizes, same UVs for the unselected
  objects), else `E-REBAKE-LAYOUT` asks for a full bake.

Writing goes through `baker.pipeline.write_outputs` (a staging folder swapped in whole), so a
cancelled or failed rebake leaves the previous bake as it was. Imports no bpy.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import InputError, SettingsError
from .scene import ObjectInfo, Scene

SUBSET_SAFE = ("path", "ao")  # integrators whose texels are independent: a subset bakes alone


def _settings(settings: dict):
    from .settings import BakeSettings

    unknown = set(settings) - {f.name for f in dataclasses.fields(BakeSettings)}
    if unknown:
        raise SettingsError(f"unknown setting(s) {sorted(unknown)}", subject="bake", code="E-SETTINGS")
    return BakeSettings(**settings).resolved().check()


# ----------------------------------------------------------------------------- scene edits

def scaled_for_density(scene: Scene, scales: dict[str, float]) -> Scene:
    """``scene`` with each named object's vertices scaled by ``scales[name]`` about the object's
    centroid: unwrapped and packed at one texel density, such an object gets ``scale`` times
    the texels along each side. Only for charting (the lightmap UVs do not depend on where the
    object is). Raises SettingsError E-TEXEL-SCALE for a scale that is not positive."""
    pos = np.array(scene.positions, np.float64)
    for o in scene.objects:
        s = float(scales.get(o.name, 1.0))
        if not (np.isfinite(s) and s > 0):
            raise SettingsError(f"texel density scale must be positive, got {s}",
                                subject=f'object "{o.name}"', fix="use e.g. 1.0", code="E-TEXEL-SCALE")
        if s == 1.0 or o.vert_count == 0:
            continue
        sl = slice(o.vert_start, o.vert_start + o.vert_count)
        c = pos[sl].mean(axis=0)
        pos[sl] = c + (pos[sl] - c) * s
    return replace(scene, positions=pos.astype(np.float32))


def without_objects(scene: Scene, names) -> Scene:
    """``scene`` without the named objects (their triangles and vertices): objects that
    neither cast nor receive light. Arrays keep their dtypes; object ranges are renumbered."""
    names = set(names)
    keep = np.array([o.name not in names for o in scene.objects], bool)
    if keep.all():
        return scene
    tri_keep = keep[scene.tri_object]
    vert_keep = np.zeros(len(scene.positions), bool)
    objects, t0, v0, old_to_new = [], 0, 0, np.full(len(scene.objects), -1, np.int32)
    for i, o in enumerate(scene.objects):
        if not keep[i]:
            continue
        vert_keep[o.vert_start:o.vert_start + o.vert_count] = True
        old_to_new[i] = len(objects)
        objects.append(ObjectInfo(o.name, t0, o.tri_count, v0, o.vert_count, o.bake))
        t0 += o.tri_count
        v0 += o.vert_count
    remap = np.cumsum(vert_keep) - 1
    tris = remap[scene.triangles[tri_keep]].astype(np.int32)

    def pick(a):
        return None if a is None else a[tri_keep]

    return replace(scene, positions=scene.positions[vert_keep], triangles=tris,
                   corner_normals=scene.corner_normals[tri_keep], corner_uvs=scene.corner_uvs[tri_keep],
                   tri_object=old_to_new[scene.tri_object[tri_keep]].astype(np.int32),
                   tri_material=scene.tri_material[tri_keep], objects=tuple(objects),
                   lightmap_uvs=pick(scene.lightmap_uvs),
                   lightmap_atlas=None if scene.lightmap_atlas is None else scene.lightmap_atlas[keep])


# ----------------------------------------------------------------------------- the layout

def unwrap(scene: Scene, *, texel_scale: dict[str, float] | None = None, **settings):
    """Chart and pack every baked object of ``scene`` (`baker.charts.build_atlas`) at the
    settings' texel density (None: `baker.charts.default_texels_per_unit` of ``scene``) times
    each object's ``texel_scale``; returns ``(atlas, layout)``, ``layout`` the dict that
    `layout_atlas` rebuilds the atlas from (``sizes``, ``texels_per_unit``, ``padding``).

    Raises ChartError E-OBJECT-SPANS-ATLASES when packing spreads one object over two atlases
    (Blender's UV layer holds one atlas per object)."""
    from .charts import build_atlas, default_texels_per_unit
    from .errors import ChartError

    cfg = _settings(settings)
    tpu = cfg.texels_per_unit if cfg.texels_per_unit is not None else default_texels_per_unit(scene)
    charted = scaled_for_density(scene, texel_scale or {})
    atlas = build_atlas(charted, texels_per_unit=tpu, max_size=cfg.max_size, padding=cfg.padding)
    for i, o in enumerate(scene.objects):
        ta = atlas.tri_atlas[scene.object_triangles(i)]
        if o.bake and len(ta) and (ta != atlas.object_atlas[i]).any():
            raise ChartError("the object's charts were packed into two atlases", subject=f'object "{o.name}"',
                             fix="raise the max atlas size or lower the texel density", code="E-OBJECT-SPANS-ATLASES")
    layout = {"sizes": [list(s) for s in atlas.sizes], "texels_per_unit": float(tpu), "padding": int(cfg.padding)}
    return atlas, layout


def layout_atlas(scene: Scene, layout: dict):
    """The `baker.charts.Atlas` of ``scene``'s own lightmap UVs (``lightmap_uvs``,
    ``lightmap_atlas``: one atlas per object) at the sizes ``layout`` recorded (`unwrap`).

    Raises InputError E-NO-LIGHTMAP-UV (no layer: unwrap first) or E-BAD-LIGHTMAP-UV."""
    from .charts import Atlas

    objs = [i for i, o in enumerate(scene.objects) if o.bake]
    if not objs:
        raise InputError("no object is marked for baking", subject="scene",
                         fix="enable lightmap baking on at least one object", code="E-NOTHING-TO-BAKE")
    if scene.lightmap_uvs is None or scene.lightmap_atlas is None:
        raise InputError("the objects have no LightmapUV layer", subject="scene", fix="unwrap first",
                         code="E-NO-LIGHTMAP-UV")
    sizes = tuple((int(w), int(h)) for w, h in layout["sizes"])
    T = scene.num_triangles
    uvs = np.zeros((T, 3, 2), np.float32)
    tri_atlas = np.full(T, -1, np.int32)
    object_atlas = np.full(len(scene.objects), -1, np.int32)
    for i in objs:
        o, sl, a = scene.objects[i], scene.object_triangles(i), int(scene.lightmap_atlas[i])
        u = scene.lightmap_uvs[sl]
        if not 0 <= a < len(sizes):
            raise InputError(f"lightmap atlas {a} is not in the layout ({len(sizes)} atlases)",
                             subject=f'object "{o.name}"', fix="unwrap again", code="E-BAD-LIGHTMAP-UV")
        if not np.isfinite(u).all() or u.min() < -1e-4 or u.max() > 1 + 1e-4:
            raise InputError("the LightmapUV layer has UVs outside [0, 1] or NaN", subject=f'object "{o.name}"',
                             fix="unwrap again", code="E-BAD-LIGHTMAP-UV")
        uvs[sl] = np.clip(u, 0.0, 1.0)
        tri_atlas[sl] = a
        object_atlas[i] = a
    return Atlas(uvs=uvs, tri_atlas=tri_atlas, object_atlas=object_atlas, sizes=sizes,
                 texels_per_unit=float(layout["texels_per_unit"]), padding=int(layout["padding"]))


# ----------------------------------------------------------------------------- the previous bake

@dataclasses.dataclass
class Previous:
    """The bake a rebake starts from: per atlas its lightmap, raw lightmap and variance
    ((H,W,3) float32, or None where the bake did not write one), and its extra atlases (a
    directional bake's, file name -> (H,W,3) float32; empty where it wrote none)."""

    lightmaps: list
    raw: list
    variances: list
    extras: list = dataclasses.field(default_factory=list)


def _previous(out_dir: Path, scene: Scene, atlas, selected: set[str]) -> Previous:
    from .io import read_exr
    from .manifest import load_manifest, resolve_inside
    from .scene import load

    def layout_error(why):
        return InputError(f"the previous bake's layout differs ({why})", subject=f'folder "{out_dir}"',
                          code="E-REBAKE-LAYOUT", fix="bake every object (the layout changed since the last full bake)")

    if not (out_dir / "manifest.json").is_file():
        raise InputError("there is no previous bake to rebake into", subject=f'folder "{out_dir}"',
                         fix="bake every object first", code="E-REBAKE-NO-BAKE")
    manifest = load_manifest(out_dir)
    sizes = tuple((a["width"], a["height"]) for a in manifest["atlases"])
    if sizes != tuple(atlas.sizes):
        raise layout_error(f"atlas sizes {list(sizes)}, now {list(atlas.sizes)}")
    prev = load(resolve_inside(out_dir, manifest.get("scene", "scene.npz")))
    if [(o.name, o.tri_count) for o in prev.objects] != [(o.name, o.tri_count) for o in scene.objects]:
        raise layout_error("other objects or triangle counts")
    for i, o in enumerate(scene.objects):
        if not o.bake or o.name in selected:
            continue
        sl = scene.object_triangles(i)
        if (prev.lightmap_uvs is None or prev.lightmap_atlas is None
                or not np.array_equal(prev.lightmap_uvs[sl], atlas.uvs[sl])
                or int(prev.lightmap_atlas[i]) != int(atlas.object_atlas[i])):
            raise layout_error(f'object "{o.name}" has other lightmap UVs')

    def images(key):
        return [read_exr(resolve_inside(out_dir, a[key])) if a.get(key) else None for a in manifest["atlases"]]

    extras = [{} for _ in manifest["atlases"]]
    for d in (manifest.get("directional") or {}).get("atlases", []):  # names checked by load_manifest
        if _is_index(d.get("index"), len(extras)):
            names = [*d["sh"], d["direction"], d["ambient"], d["directional"]]
            extras[d["index"]] = {n: read_exr(resolve_inside(out_dir, n)) for n in names}
    return Previous(images("file"), images("raw"), images("variance"), extras)


def _is_index(i, n: int) -> bool:
    return isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n


def _subset(tx, keep: np.ndarray):
    """A raster.Texels with only the texels ``keep`` (N,) bool marks."""
    return replace(tx, **{f.name: getattr(tx, f.name)[keep] for f in dataclasses.fields(tx)
                          if isinstance(getattr(tx, f.name), np.ndarray)})


def merge(new: np.ndarray, old: np.ndarray, tx, selected_tri: np.ndarray, rings: int) -> np.ndarray:
    """(H,W,3) float32: the valid texels of ``tx`` (the whole atlas's raster.Texels) from
    ``new`` where their triangle is selected (``selected_tri`` (T,) bool), from ``old``
    elsewhere (bit for bit), the gutters dilated ``rings`` rings from them."""
    from .post import texel_image

    v = tx.valid
    pix = tx.pixel[v]
    own = selected_tri[tx.triangle[v]]
    vals = np.where(own[:, None], np.asarray(new, np.float32).reshape(-1, 3)[pix],
                    np.asarray(old, np.float32).reshape(-1, 3)[pix])
    return texel_image(pix, vals, tx.width, tx.height, rings)


# ----------------------------------------------------------------------------- the bake

def bake(source, *, layout: dict, out: str | Path, selected=None,
         progress: Callable[[str, float], None] | None = None, cancel: Callable[[], bool] | None = None,
         lightmapped_blend: str | Path | None = None, **settings):
    """Bake ``source`` (a .npz bundle or a Scene carrying its lightmap UVs) in ``layout``
    (`unwrap`) into ``out``; with ``selected`` (object names) rebake only those objects into
    the previous bake in ``out`` (see the module docstring). Other arguments as
    `baker.pipeline.bake`. Returns the `baker.pipeline.BakeResult` (``manifest["rebake"]``
    lists the objects rebaked, or is absent for a full bake).

    Raises InputError E-REBAKE-NO-BAKE, E-REBAKE-LAYOUT, E-REBAKE-SELECTION besides the bake's
    own errors."""
    from . import pipeline
    from .io import check_output_dir, recover_interrupted
    from .stages import Charted, Denoised, Stages

    t0 = time.perf_counter()
    cfg = _settings(settings)
    out_dir = Path(out)
    recover_interrupted(out_dir)
    check_output_dir(out_dir)
    run = Stages(progress, cancel)
    with run.stage("load"):
        loaded = pipeline.load(source, cfg)
    with run.stage("charts"):
        scene = loaded.scene
        atlas = layout_atlas(scene, layout)
        scene = scene.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
        previous, chosen = None, None
        if selected is not None:
            chosen = set(selected)
            baked = {o.name for o in scene.objects if o.bake}
            if not chosen or not chosen <= baked:
                raise InputError(f"not baked objects: {sorted(chosen - baked) or 'none selected'}",
                                 subject="selection", code="E-REBAKE-SELECTION",
                                 fix="select objects that get a lightmap")
            previous = _previous(out_dir, scene, atlas, chosen)
        charted = Charted(scene, atlas, pipeline.preflight(scene, atlas, cfg), loaded.warnings)
    with run.stage("texels"):
        full = pipeline.texels(charted, cfg, run)
    ctx = full
    try:
        sel_tri = None
        if chosen is not None:
            sel_obj = np.array([o.name in chosen for o in scene.objects], bool)
            sel_tri = sel_obj[scene.tri_object]
            method = getattr(cfg, "integrator", cfg.method)
            if method == "auto":  # what it runs on this scene
                from .integrators.auto_bake import choose

                method = choose(full.scene, full.lights, cfg)[0]
            if method in SUBSET_SAFE:
                ctx = replace(full, texel_sets=[_subset(tx, sel_tri[tx.triangle]) for tx in full.texel_sets])
        with run.stage("bake"):
            integrated = pipeline.integrate(ctx)
        denoised = Denoised([a.image for a in integrated.atlases], raw=[])
        if cfg.denoise:
            with run.stage("denoise"):
                denoised = pipeline.denoise(integrated)
        with run.stage("post"):
            result = pipeline.post(source, out_dir, ctx, integrated, denoised, time.perf_counter() - t0)
            if previous is not None:
                _merge_result(result, previous, full, ctx, denoised, sel_tri)
                result.manifest["rebake"] = {"objects": sorted(chosen)}
    finally:
        full.accel.close()
    if lightmapped_blend is not None:
        result.manifest["blend"] = "lightmapped.blend"
    with run.stage("write"):
        pipeline.write_outputs(result, source, lightmapped_blend)
    result.manifest["stats"]["seconds"] = round(time.perf_counter() - t0, 3)
    return result


def _restore(image: np.ndarray, old: np.ndarray, tx, selected_tri: np.ndarray) -> np.ndarray:
    """``image`` with every valid texel of an unselected object put back from ``old``."""
    keep = tx.valid & ~selected_tri[tx.triangle]
    out = np.array(image, np.float32).reshape(-1, 3)
    out[tx.pixel[keep]] = np.asarray(old, np.float32).reshape(-1, 3)[tx.pixel[keep]]
    return out.reshape(np.shape(image))


def _merge_result(result, previous: Previous, full, ctx, denoised, sel_tri) -> None:
    """Replace the result's images by the merge of its selected texels into the previous bake.

    The lightmaps are merged before the finishing steps the pipeline's post stage runs on a
    whole bake: the dilation guarantee over every chart, then the seams stitched with the
    selected texels the only ones that move (their partners across a seam read from the
    previous bake). The unselected texels are the previous bake's, bit for bit."""
    from .post import guarantee

    cfg = full.cfg
    lightmaps = [merge(denoised.lightmaps[i], previous.lightmaps[i], tx, sel_tri, cfg.dilate)
                 for i, tx in enumerate(full.texel_sets)]
    lightmaps = guarantee(lightmaps, full.texel_sets, cfg.dilate)
    if getattr(cfg, "seams", False):
        from .seams import stitch_lightmaps

        from .pipeline import seam_entry

        lightmaps, stats = stitch_lightmaps(full.scene, full.atlas, ctx.texel_sets, lightmaps)
        result.manifest["seams"], result.stitch = seam_entry(stats)
    for i, tx in enumerate(full.texel_sets):
        result.lightmaps[i] = _restore(lightmaps[i], previous.lightmaps[i], tx, sel_tri)
        if result.raw and previous.raw[i] is not None:
            result.raw[i] = merge(result.raw[i], previous.raw[i], tx, sel_tri, cfg.dilate)
        if result.variances[i] is not None and previous.variances[i] is not None:
            result.variances[i] = merge(result.variances[i], previous.variances[i], tx, sel_tri, 0)
        if i < len(result.extras):  # a directional bake's atlases: the others' texels kept too
            old = previous.extras[i] if i < len(previous.extras) else {}
            result.extras[i] = {name: guarantee([merge(img, old[name], tx, sel_tri, cfg.dilate)], [tx], cfg.dilate)[0]
                                if name in old else img for name, img in result.extras[i].items()}
    result.texels = list(full.texel_sets)
