"""The bake folder read back (`load_bake`, `Bake`) and the texels both bakers treat alike
(`compared_texels`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError


@dataclass
class Bake:
    """A bake folder, read back. ``texels[i]`` are re-rasterised from ``scene.npz`` exactly as
    the bake did (same UVs, same leak guard); ``variances[i]`` is the bake's (H, W, 3) variance
    of the mean, or None when it did not save one."""

    out_dir: Path
    manifest: dict
    scene: object
    atlas: object
    lightmaps: list
    texels: list
    variances: list
    blend: Path
    raw: list = None  # denoised bakes: the (H,W,3) raw lightmap per atlas; else None per atlas


def load_bake(out_dir: str | Path, *, threads: int | None = None) -> Bake:
    """Read a bake folder. Raises InputError naming the missing or bad file."""
    from ..accel import Accel
    from ..charts import Atlas
    from ..io import read_exr
    from ..raster import leak_guard, rasterize
    from ..scene import load

    from ..manifest import load_manifest, resolve_inside

    out_dir = Path(out_dir)
    m = load_manifest(out_dir)  # types checked, every named file inside out_dir
    if not m.get("blend"):
        raise InputError("the bake has no lightmapped .blend (it was baked from an OBJ or a "
                         "scene bundle); Cycles needs one", subject=f'path "{out_dir}"',
                         fix="bake the .blend file", code="E-VALIDATE-NO-BLEND")
    blend = resolve_inside(out_dir, m["blend"])
    scene_file = resolve_inside(out_dir, m.get("scene", "scene.npz"))
    for f in [blend, scene_file] + [resolve_inside(out_dir, a["file"]) for a in m["atlases"]]:
        if not f.is_file():
            raise InputError("file missing from the bake", subject=f'file "{f}"',
                             fix="re-bake into this folder", code="E-NO-FILE")
    scene = load(scene_file)
    if scene.lightmap_uvs is None or scene.lightmap_atlas is None:
        raise InputError("the scene bundle has no lightmap UVs", subject=f'file "{out_dir / "scene.npz"}"',
                         fix="re-bake into this folder", code="E-NO-LIGHTMAP-UV")
    sizes = tuple((int(a["width"]), int(a["height"])) for a in m["atlases"])
    oa = np.asarray(scene.lightmap_atlas, np.int32)
    baked = np.array([o.bake for o in scene.objects])
    tri_atlas = np.where(baked[scene.tri_object], oa[scene.tri_object], -1).astype(np.int32)
    atlas = Atlas(uvs=np.asarray(scene.lightmap_uvs, np.float32), tri_atlas=tri_atlas,
                  object_atlas=np.where(baked, oa, -1).astype(np.int32), sizes=sizes,
                  texels_per_unit=float(m["settings"].get("texels_per_unit") or 0.0),
                  padding=int(m["settings"].get("padding", 2)))
    lightmaps, variances, raws = [], [], []
    for a in m["atlases"]:
        img = read_exr(resolve_inside(out_dir, a["file"]))
        if img.shape[:2] != (int(a["height"]), int(a["width"])):
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]}, the manifest says "
                             f"{a['width']}x{a['height']}", subject=f'file "{out_dir / a["file"]}"',
                             fix="re-bake into this folder", code="E-BAD-EXR")
        lightmaps.append(img)
        vf = resolve_inside(out_dir, a.get("variance", f"variance_{int(a['index']):02d}.exr"))
        variances.append(read_exr(vf) if vf.is_file() else None)
        rf = resolve_inside(out_dir, a["raw"]) if "raw" in a else None
        if rf is not None and not rf.is_file():
            raise InputError("the raw lightmap the manifest names is missing", subject=f'file "{rf}"',
                             fix="re-bake into this folder", code="E-NO-FILE")
        raws.append(read_exr(rf) if rf is not None else None)
    if any(v is None for v in variances):
        variances = [None] * len(variances)
    texels = [rasterize(scene, atlas, i) for i in range(atlas.count)]
    if m["settings"].get("leak_guard", True):
        accel = Accel(scene.positions, scene.triangles, threads=threads)
        try:
            texels = [leak_guard(scene, accel, tx) for tx in texels]
        finally:
            accel.close()
    return Bake(out_dir, m, scene, atlas, lightmaps, texels, variances, blend, raws)


DIFFUSE_MIN = 1e-3  # diffuse weight (max channel) below which Cycles' Diffuse bake has nothing


def diffuse_weight(scene, tx) -> np.ndarray:
    """(N, 3) float64 diffuse weight of each texel's material at its sample point: base colour
    (texture applied) x (1 - metallic) x (1 - transmission) x alpha (texture applied)."""
    from ..shading import Albedo, bilinear, interpolate

    tri, bary = tx.triangle, tx.bary.astype(np.float64)
    w = Albedo(scene)(tri, bary)
    mats = scene.materials
    k = np.array([(1 - m.metallic) * (1 - m.transmission) * m.alpha for m in mats], np.float64)
    w = w * k[scene.tri_material[tri]][:, None]
    at = np.array([m.alpha_texture for m in mats], np.int64)[scene.tri_material[tri]]
    for t in np.unique(at[at >= 0]):
        sel = np.flatnonzero(at == t)
        uv = interpolate(scene.corner_uvs, tri[sel], bary[sel])
        w[sel] *= bilinear(scene.textures[int(t)], uv)[:, :1]
    return w


def diffuse_texels(scene, tx, floor: float = DIFFUSE_MIN) -> np.ndarray:
    """(N,) bool over ``tx``: the texel's surface has a diffuse lobe (`diffuse_weight` above
    ``floor`` in some channel). Elsewhere (metal, glass, the clear part of a cut-out, a black
    surface) Cycles' Diffuse bake divides nothing and gives 0 whatever light arrives, so those
    texels are not compared (the report counts them)."""
    n = len(tx.pixel)
    if getattr(scene, "materials", None) is None:  # a stand-in scene without materials
        return np.ones(n, bool)
    if not n:
        return np.zeros(0, bool)
    return diffuse_weight(scene, tx).max(axis=1) > floor


def compared_texels(scene, tx, gap: float = 2.0, diffuse: bool = True) -> np.ndarray:
    """(N,) bool over ``tx``: valid, not moved, centre inside, fully covered, farther than
    ``gap`` texel widths from every emissive object's bounding box and (``diffuse``) with a
    diffuse lobe (`diffuse_texels`). The one rule of which texels baker and Cycles bake alike
    (the validator, scripts/bench.py and the tests)."""
    ok = tx.valid & ~tx.moved & tx.center_inside & (tx.coverage > 0.999)
    if diffuse and ok.any():
        ok &= diffuse_texels(scene, tx)
    em = scene.triangle_emission().max(axis=1) > 0
    if gap > 0 and em.any() and len(tx):
        p = tx.position.astype(np.float64)
        tp = scene.triangle_positions()
        for o in np.unique(scene.tri_object[em]):
            pts = tp[em & (scene.tri_object == o)].reshape(-1, 3)
            lo, hi = pts.min(0), pts.max(0)
            dist = np.linalg.norm(np.maximum(0, np.maximum(lo - p, p - hi)), axis=1)
            ok &= dist >= gap * tx.world_size
    return ok

