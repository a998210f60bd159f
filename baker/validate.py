"""``baker validate``: check a bake against Cycles, in texel space and in camera space.

    baker validate OUTDIR [--out REPORT_DIR] [--spp N] [--fail-bias F] [--fail-rmse F]
                   [--fail-z F] [--fail-delta-e F] [--time-budget S] [--resolution N]
                   [--threads N] [--quiet] [--debug]

It reads a bake folder (``manifest.json``, the lightmap EXRs, ``lightmapped.blend``,
``scene.npz``) and writes ``report.html`` (opens from disk; PNG images beside it) and
``report.json`` (every number) into REPORT_DIR (default ``OUTDIR/validation``), atomically.
Exit status 0 when every threshold holds, 1 otherwise, 2 for bad input (BakeError).

Texel space. Cycles bakes its Diffuse pass (Direct + Indirect, Color off) into the same
``LightmapUV`` layer, every material reduced to a Diffuse BSDF of its base colour (textures
kept), adaptive sampling and denoising off, with ``SEEDS`` seeds of ``spp / SEEDS`` samples
each: every texel gets a reference mean and the variance of that mean. Cycles' total and
diffuse bounce limit is the bake's (`reference_bounces`): ``UNBOUNDED_BOUNCES`` (1024, Cycles'
maximum) for an unbounded bake (manifest ``bounces`` null), the cap for a capped one, and 8 for
a manifest without ``bounces`` (written when every bake was capped at 8).
Compared texels are those both bakers treat alike (valid, not moved by the leak guard, centre
inside its triangle, fully covered) and farther than two texel widths from an emitter (there
irradiance changes by orders of magnitude inside one texel and both estimators are
heavy-tailed). On luminance, per object and per atlas:

- bias: sum(baker) / sum(Cycles) - 1;
- noise-corrected relative RMSE: sqrt(mean((b - c)^2) - mean(var c)) / mean(c), i.e. the
  RMS error of the bake against the (noise-free) truth;
- Z-test: z = (b - c) / sqrt(var b + var c) per texel, with a Sidak-corrected two-sided
  significance ``ALPHA`` over all compared texels (|z| > z_crit fails); reported as the
  fraction of texels that pass. ``var b`` is the bake's own per-texel variance of the mean if
  the bake saved it (``variance_NN.exr``, RGB variance of the mean, combined into luminance
  with the Cauchy-Schwarz bound); otherwise it is estimated as Cycles' per-sample variance
  at that texel over the bake's sample count. Variances are smoothed over 5 x 5 texels of the
  same object (4 seeds give only 3 degrees of freedom per texel);
- the worst texels (largest |z|): object, atlas pixel, values.

Camera space. For every camera (or one default view framing the scene), a Cycles render of
the diffuse scene with full GI and a render of the lightmapped scene (emission = albedo x
lightmap through LightmapUV + the material's own emission; no lights, black world), both
through the scene's view transform (the Cornell box: AgX, display sRGB) with OpenColorIO and
Blender's config; CIEDE2000 maps (colour-science, sRGB display -> CIE Lab, D65) and FLIP
maps (flip-evaluator, LDR), with means and percentiles.

Denoised bakes (the default; the manifest names the raw lightmap beside the denoised one):
bias, RMSE, alignment and the cameras judge the denoised lightmap, the one that ships; the
Z-test and the dispersion check judge the raw one, whose noise the saved variance describes.

Truncation gap (capped bakes only; information, not judged): a capped bake is judged against
Cycles at its cap, so the light the cap leaves out is not an error there. A second texel
reference at ``UNBOUNDED_BOUNCES`` (``TRUNCATION_SEEDS`` seeds, no cameras, cached beside the
first as ``reference_unbounded.npz``) gives sum(capped Cycles) / sum(unbounded Cycles) - 1
over the compared texels (luminance): how much darker the bake is because of its cap. A gap
beyond ``TRUNCATION_FLAG`` (1 %) is a warning.

Besides those, two structural checks. Alignment: a matched filter for a sub-texel offset
(the residual b - c correlated with Cycles' lighting gradient along x and y, t-tested per
object, Sidak-corrected over the two tests of every object tested): a lightmap moved by one
texel, or smeared along the gradient, fails it. Dispersion (only when the bake saved its variance): a mean z^2 below ``DISPERSION_MIN``
means the lightmap is smoother than its own samples allow (blurred or filtered after baking).

Default thresholds, measured on the bundled Cornell box at default settings (64 samples):
``FAIL_BIAS`` 2 % per object and atlas (measured: within 0.9 %); ``FAIL_RMSE`` 75 % (measured
31-49 %: at 64 samples the bake's noise is heavy-tailed -- paths that reach the ceiling next
to the light -- so the RMSE only catches gross errors; bias, Z, alignment and dispersion catch
the subtle ones); ``FAIL_RMSE_DENOISED`` 25 % for denoised bakes (measured 2.5 % on the Cornell
box, 9 % in blend_files/room_door_ajar.blend, both against 4096+ spp references); ``FAIL_Z``
0.5 % of texels failing the Z-test, judged only when the bake
saved its variance (measured 0.07 %; with the estimate, 1.4 %, so it is then reported, not
judged); ``FAIL_DELTA_E`` mean CIEDE2000 3.0 per camera (measured 1.7). The camera reference
is denoised (OpenImageDenoise): at 128 spp two undenoised Cycles renders differ by a mean
ΔE of 2.6 from each other, more than the error looked for; the texel reference is never
denoised.
"""

from __future__ import annotations

import hashlib
import html
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from .errors import InputError
from .settings import MAX_BOUNCES as UNBOUNDED_BOUNCES  # Cycles' max_bounces maximum (1024)
from .validate_defaults import (DEFAULT_SPP, FAIL_BIAS, FAIL_DELTA_E, FAIL_RMSE,  # noqa: F401
                                FAIL_RMSE_DENOISED, FAIL_Z, RESOLUTION, SEEDS, TIME_BUDGET)

LUMA = np.array([0.2126, 0.7152, 0.0722])
LIGHTMAPPED_SPP = 16  # camera render of the lightmapped scene: emission only, anti-aliasing
ALPHA = 0.01  # Sidak-corrected significance of the per-texel Z-test (whole bake)
MIN_TEXELS = 64  # objects with fewer compared texels are reported, not judged
SMOOTH = 5  # variance smoothing window (texels)
WORST = 12
DISPERSION_MIN = 0.6  # mean z^2 below this (bake variance known): the lightmap is too smooth
REFERENCE_FILE = "reference.npz"
REFERENCE_UNBOUNDED_FILE = "reference_unbounded.npz"  # a capped bake's unbounded reference
OLD_DEFAULT_BOUNCES = 8  # manifests without "bounces" predate unbounded bakes: baked at 8
TRUNCATION_SEEDS = 2  # seeds of the unbounded reference (it only has to give one mean)
TRUNCATION_FLAG = 0.01  # a |truncation gap| above this is flagged in the summary (not judged)
REPORT_FORMAT = "baker-validation"


@dataclass(frozen=True)
class Thresholds:
    """A check fails when its number is beyond its threshold (see the module docstring)."""

    bias: float = FAIL_BIAS  # |sum(b)/sum(c) - 1|, per object and per atlas
    rmse: float | None = None  # noise-corrected relative RMSE, per object and atlas (None:
    # FAIL_RMSE, or FAIL_RMSE_DENOISED for a denoised bake)
    z_fail: float = FAIL_Z  # fraction of texels failing the Sidak-corrected Z-test
    delta_e: float = FAIL_DELTA_E  # mean CIEDE2000 per camera
    alpha: float = ALPHA


# ----------------------------------------------------------------------------- the bake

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
    from .accel import Accel
    from .charts import Atlas
    from .io import read_exr
    from .raster import leak_guard, rasterize
    from .scene import load

    from .manifest import load_manifest, resolve_inside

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


def compared_texels(scene, tx) -> np.ndarray:
    """(N,) bool over ``tx``: valid, not moved, centre inside, fully covered, and farther than
    two texel widths from every emissive object's bounding box."""
    ok = tx.valid & ~tx.moved & tx.center_inside & (tx.coverage > 0.999)
    em = scene.triangle_emission().max(axis=1) > 0
    if em.any() and len(tx):
        p = tx.position.astype(np.float64)
        tp = scene.triangle_positions()
        for o in np.unique(scene.tri_object[em]):
            pts = tp[em & (scene.tri_object == o)].reshape(-1, 3)
            lo, hi = pts.min(0), pts.max(0)
            gap = np.linalg.norm(np.maximum(0, np.maximum(lo - p, p - hi)), axis=1)
            ok &= gap >= 2 * tx.world_size
    return ok


# ----------------------------------------------------------------------------- the reference

@dataclass
class Reference:
    """Cycles' side, cached between validations of bakes of the same ``lightmapped.blend``.

    texel_seeds: per atlas, (K, H, W, 3) float32 Cycles Diffuse bakes, one per seed
    cameras:     {camera name: (H, W, 3) float32 scene-linear diffuse render}
    key:         what it was computed from (blend hash, sizes, samples, Cycles' bounce
                 limit, ...); `reference_key`, plus the seeds it got
    """

    texel_seeds: list
    cameras: dict
    key: dict
    seconds: dict = field(default_factory=dict)

    def save(self, path: Path) -> None:
        from .io import atomic_path

        arrays = {f"atlas_{i}": a for i, a in enumerate(self.texel_seeds)}
        names = list(self.cameras)
        arrays.update({f"camera_{i}": self.cameras[n] for i, n in enumerate(names)})
        meta = {"key": self.key, "cameras": names, "atlases": len(self.texel_seeds),
                "seconds": self.seconds}
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: Path) -> "Reference | None":
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                seeds = [z[f"atlas_{i}"] for i in range(meta["atlases"])]
                cams = {n: z[f"camera_{i}"] for i, n in enumerate(meta["cameras"])}
        except (OSError, ValueError, KeyError):
            return None
        return cls(seeds, cams, meta["key"], meta.get("seconds", {}))


def bounce_cap(settings: dict) -> int | None:
    """The bake's bounce cap from its manifest ``settings``; None for an unbounded bake.

    ``bounces`` null is unbounded (Russian roulette ends the paths), and so is a cap of
    UNBOUNDED_BOUNCES or more (the bake's own path length limit); a missing ``bounces`` is a
    manifest written before bakes were unbounded, when every bake was capped at
    OLD_DEFAULT_BOUNCES."""
    if "bounces" not in settings:
        return OLD_DEFAULT_BOUNCES
    b = settings["bounces"]
    return None if b is None or int(b) >= UNBOUNDED_BOUNCES else int(b)


def reference_bounces(settings: dict) -> int:
    """Cycles' total and diffuse bounce limit for the reference of a bake with manifest
    ``settings``: the bake's cap, UNBOUNDED_BOUNCES for an unbounded bake."""
    cap = bounce_cap(settings)
    return UNBOUNDED_BOUNCES if cap is None else cap


def reference_key(bake: Bake, spp: int, resolution: int, bounces: int | None = None) -> dict:
    """What a reference is computed from; ``bounces`` is Cycles' bounce limit (default
    `reference_bounces` of the bake). A reference is reused only when its key is equal."""
    if bounces is None:
        bounces = reference_bounces(bake.manifest["settings"])
    h = hashlib.sha256()
    with open(bake.blend, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return {"blend_sha256": h.hexdigest(), "sizes": [list(s) for s in bake.atlas.sizes],
            "spp": int(spp), "bounces": int(bounces),
            "resolution": int(resolution), "camera_denoise": True, "reference_version": 1}


def compute_reference(bake: Bake, *, spp: int = DEFAULT_SPP, resolution: int = RESOLUTION,
                      threads: int | None = None, time_budget: float | None = None,
                      cameras: bool = True, progress=None, t0: float | None = None,
                      bounces: int | None = None, seeds: int = SEEDS) -> Reference:
    """Cycles Diffuse bakes (``seeds`` seeds of spp // SEEDS samples; fewer seeds, at least 2,
    when the time budget would be exceeded) and the diffuse camera renders, at Cycles' bounce
    limit ``bounces`` (default `reference_bounces` of the bake)."""
    from .blender.cycles import bake_diffuse
    from .blender.extract import quiet_stdout
    from .blender.render import render_cameras

    say = progress or (lambda stage, frac: None)
    t0 = time.perf_counter() if t0 is None else t0
    per_seed = max(1, int(spp) // SEEDS)
    if bounces is None:
        bounces = reference_bounces(bake.manifest["settings"])
    atlas_of = {o["name"]: int(o["atlas"]) for o in bake.manifest["objects"]}
    runs, seconds = [], {}
    for k in range(seeds):
        ts = time.perf_counter()
        say("cycles", k / seeds)
        with quiet_stdout():
            imgs = bake_diffuse(bake.blend, list(bake.atlas.sizes), atlas_of_object=atlas_of,
                                samples=per_seed, seed=1000 + k, threads=threads,
                                max_bounces=bounces)
        runs.append(imgs)
        dt = time.perf_counter() - ts
        seconds.setdefault("texel_seeds", []).append(round(dt, 2))
        elapsed = time.perf_counter() - t0
        # keep room for the camera renders (about as long as two seeds here)
        if time_budget is not None and k >= 1 and elapsed + dt * 3 > time_budget:
            break
    say("cycles", 1.0)
    seeds = [np.stack([r[i] for r in runs]).astype(np.float32) for i in range(len(bake.atlas.sizes))]
    cams = {}
    if cameras:
        ts = time.perf_counter()
        cams = render_cameras(bake.blend, "diffuse", resolution=resolution, samples=int(spp),
                              seed=7, bounces=bounces, threads=threads, denoise=True,
                              progress=lambda f: say("camera", f))
        seconds["camera_renders"] = round(time.perf_counter() - ts, 2)
    key = reference_key(bake, spp, resolution, bounces)
    key["seeds"] = len(runs)
    key["spp_per_seed"] = per_seed
    return Reference(seeds, cams, key, seconds)


def _key_matches(ref: Reference, key: dict, cameras: bool) -> bool:
    if ref is None:
        return False
    k = {a: b for a, b in ref.key.items() if a not in ("seeds", "spp_per_seed")}
    return k == key and (bool(ref.cameras) or not cameras)


def _cached_reference(candidates, key: dict, cameras: bool, name: str = REFERENCE_FILE):
    """The first of ``candidates`` (References, ``.npz`` files, report folders) whose reference
    has ``key``; a folder's is its file ``name``, a file's the file itself or, for another
    ``name``, the file ``name`` beside it. None when none matches."""
    for cand in candidates:
        if isinstance(cand, Reference):
            r = cand
        else:
            f = Path(cand)
            f = f / name if f.is_dir() else (f if name == REFERENCE_FILE else f.with_name(name))
            r = Reference.load(f) if f.exists() else None
        if _key_matches(r, key, cameras):
            return r
    return None


# ----------------------------------------------------------------------------- metrics

def sidak_z(alpha: float, n: int) -> float:
    """Two-sided |z| threshold of a Sidak-corrected test of ``n`` texels at family-wise
    significance ``alpha``."""
    from scipy.stats import norm

    n = max(int(n), 1)
    per = -math.expm1(math.log1p(-alpha) / n)  # 1 - (1 - alpha)^(1/n), accurately
    return float(norm.isf(per / 2))


def group_stats(b, c, var_c, z, z_crit) -> dict:
    """Metrics of one group of texels (luminance arrays of equal length)."""
    n = int(len(b))
    if n == 0:
        return {"texels": 0}
    sc = float(c.sum())
    bias = float(b.sum() / sc - 1.0) if sc > 0 else (0.0 if b.sum() == 0 else math.inf)
    mse = float(np.mean((b - c) ** 2) - np.mean(var_c))
    mc = float(c.mean())
    rmse = math.sqrt(max(mse, 0.0)) / mc if mc > 0 else math.inf
    fail = np.abs(z) > z_crit
    return {"texels": n, "baker_mean": float(b.mean()), "cycles_mean": mc, "bias": bias,
            "rmse": rmse, "z_pass": float(1.0 - fail.mean()), "z_fail_count": int(fail.sum()),
            "mean_z2": float(np.mean(z ** 2))}


def smooth_masked(img: np.ndarray, mask: np.ndarray, labels: np.ndarray, size: int = SMOOTH) -> np.ndarray:
    """Mean of ``img`` over a size x size window, counting only texels of ``mask`` with the
    same label as the centre (no mixing across objects). (H, W) float64."""
    from scipy.ndimage import uniform_filter

    out = np.zeros(img.shape, np.float64)
    for lab in np.unique(labels[mask]):
        m = (mask & (labels == lab)).astype(np.float64)
        num = uniform_filter(img * m, size, mode="constant")
        den = uniform_filter(m, size, mode="constant")
        sel = m > 0
        out[sel] = num[sel] / np.maximum(den[sel], 1e-12)
    return out


def alignment(b_img: np.ndarray, c_img: np.ndarray, var_img: np.ndarray, mask: np.ndarray) -> dict:
    """Does the lightmap line up with Cycles texel for texel? A matched filter for a sub-texel
    shift: with r = b - c and g the central difference of Cycles' image along x (y), a
    lightmap moved by s has r ~ -s g, so u = r g / var (var = var b + var c) has mean -s g^2
    / var; aligned, its mean is zero (g is built from the neighbours, independent of c's own
    noise at the texel). t-test of u per axis over the texels of ``mask`` whose two
    neighbours along that axis are in ``mask`` too. Returns ``t`` = (t_x, t_y) and the shift
    estimate s = -sum(u) / sum(g^2 / var) in texels (the lightmap shows at x what Cycles has
    at x - s; its sign is the direction, its size a lower bound: Cycles' noise in g inflates
    the denominator)."""
    out = {"texels": 0}
    ts, shifts = [], []
    if not mask.any():
        return out
    for axis in (1, 0):
        m = mask & np.roll(mask, 1, axis=axis) & np.roll(mask, -1, axis=axis)
        if axis == 1:
            m[:, 0] = m[:, -1] = False
        else:
            m[0, :] = m[-1, :] = False
        n = int(m.sum())
        out["texels"] = max(out["texels"], n)
        if n < MIN_TEXELS:
            return {"texels": n}
        g = (np.roll(c_img, -1, axis=axis) - np.roll(c_img, 1, axis=axis))[m] / 2
        cm = c_img[m]
        k = float(b_img[m].sum() / cm.sum()) if cm.sum() > 0 else 1.0  # a scale is not a shift
        r = b_img[m] - k * cm
        v = np.maximum(var_img[m], 1e-30)
        u = r * g / v
        se = float(u.std(ddof=1) / math.sqrt(n))
        ts.append(float(u.mean() / se) if se > 0 else 0.0)
        shifts.append(float(-u.sum() / max(float((g * g / v).sum()), 1e-30)))
    out.update(t=ts, shift=shifts)
    return out


class _AtlasPart(NamedTuple):
    """One atlas's per-texel inputs to the metrics, H x W its size, N its covered texels.

    index:       atlas index
    texels:      its `baker.raster.Texels`
    compared:    (N,) bool over ``texels``, the texels compared (`compared_texels`)
    baker:       (H, W) float64 luminance of the lightmap that ships (denoised if denoised)
    raw:         (H, W) float64 luminance of the raw lightmap (``baker`` when not denoised)
    cycles:      (H, W) float64 luminance of Cycles' mean over its seeds
    var_cycles:  (H, W) float64 variance of that mean, smoothed over SMOOTH x SMOOTH texels
    var_baker:   (H, W) float64 variance of the raw lightmap's mean, smoothed likewise
    source:      where ``var_baker`` comes from, in words
    align:       {object index: `alignment` result} for the objects with compared texels
    denoised:    the atlas has a raw lightmap beside the denoised one
    """

    index: int
    texels: object
    compared: np.ndarray
    baker: np.ndarray
    raw: np.ndarray
    cycles: np.ndarray
    var_cycles: np.ndarray
    var_baker: np.ndarray
    source: str
    align: dict
    denoised: bool


def texel_metrics(bake: Bake, ref: Reference, alpha: float = ALPHA, worst: int = WORST) -> dict:
    """Texel-space metrics of every atlas and object; see the module docstring. Besides the
    metrics, the dict gives the Sidak thresholds and the test counts they were computed for:
    ``z_critical`` over ``texels_compared`` texels, ``t_critical_alignment`` over
    ``alignment_tests`` t-tests (two axes per object with enough texels)."""
    names = [o.name for o in bake.scene.objects]
    spp_bake = int(bake.manifest["settings"].get("samples", bake.manifest["stats"].get("samples", 64)))
    per_seed = int(ref.key.get("spp_per_seed", 1))
    parts = []
    for i, tx in enumerate(bake.texels):
        ok = compared_texels(bake.scene, tx)
        H, W = tx.height, tx.width
        seeds_l = ref.texel_seeds[i].astype(np.float64) @ LUMA  # (K, H, W)
        K = seeds_l.shape[0]
        c_img = seeds_l.mean(axis=0)
        s2 = seeds_l.var(axis=0, ddof=1) if K > 1 else np.zeros((H, W))
        mask = np.zeros(H * W, bool)
        mask[tx.pixel[ok]] = True
        mask = mask.reshape(H, W)
        labels = np.full(H * W, -1, np.int64)
        labels[tx.pixel] = bake.scene.tri_object[tx.triangle]
        labels = labels.reshape(H, W)
        s2s = smooth_masked(s2, mask, labels)
        var_c = s2s / K
        if bake.variances[i] is not None:
            sd = np.sqrt(np.maximum(bake.variances[i].astype(np.float64), 0)) @ LUMA
            var_b = smooth_masked(sd ** 2, mask, labels)
            source = "bake"
        else:
            var_b = s2s * per_seed / spp_bake
            source = "estimated: Cycles' per-sample variance over the bake's samples"
        b_img = bake.lightmaps[i].astype(np.float64) @ LUMA
        raw = bake.raw[i] if bake.raw else None
        # a denoised bake: the raw estimate is what its variance describes (Z-test,
        # dispersion); what ships, the denoised one, is judged by bias, RMSE and alignment (its
        # error is smaller than var_b says, so the alignment test is conservative there)
        r_img = raw.astype(np.float64) @ LUMA if raw is not None else b_img
        align = {}
        for o in np.unique(labels[mask]):
            align[int(o)] = alignment(b_img, c_img, var_b + var_c, mask & (labels == o))
        parts.append(_AtlasPart(i, tx, ok, b_img, r_img, c_img, var_c, var_b, source, align,
                                raw is not None))
    n_all = sum(int(p.compared.sum()) for p in parts)
    z_crit = sidak_z(alpha, n_all)
    # the family of alignment tests: two axes of every object that `alignment` t-tested (one
    # with too few texels gets no t and is not judged)
    n_align = 2 * sum("t" in al for p in parts for al in p.align.values())
    t_crit = sidak_z(alpha, n_align) if n_align else 0.0
    atlases, worst_rows = [], []
    for part in parts:
        i, tx, ok, align, has_raw = part.index, part.texels, part.compared, part.align, part.denoised
        pix = tx.pixel[ok]
        b = part.baker.reshape(-1)[pix]
        r = part.raw.reshape(-1)[pix]
        c = part.cycles.reshape(-1)[pix]
        vc = part.var_cycles.reshape(-1)[pix]
        vb = part.var_baker.reshape(-1)[pix]
        sd = np.sqrt(vb + vc)
        z = np.where(sd > 0, (r - c) / np.where(sd > 0, sd, 1), np.where(r == c, 0.0, np.inf))
        obj = bake.scene.tri_object[tx.triangle[ok]]

        def stats(m=slice(None)):
            g = group_stats(b[m], c[m], vc[m], z[m], z_crit)
            if has_raw and g["texels"]:
                gr = group_stats(r[m], c[m], vc[m], z[m], z_crit)
                g["raw"] = {"bias": gr["bias"], "rmse": gr["rmse"]}
            return g

        st = stats()
        st["bias_stderr"] = float(np.sqrt((vb + vc).sum()) / c.sum()) if c.sum() > 0 else 0.0
        objects = {}
        for o in np.unique(bake.scene.tri_object[tx.triangle]):
            m = obj == o
            g = stats(m)
            g["judged"] = bool(g["texels"] >= MIN_TEXELS)
            al = align.get(int(o), {"texels": 0})
            if "t" in al:
                al["aligned"] = bool(max(abs(t) for t in al["t"]) <= t_crit)
            g["alignment"] = al
            if g["texels"]:
                f = m & (np.abs(z) > z_crit)
                if f.any():
                    xs, ys = pix[f] % tx.width, pix[f] // tx.width
                    g["failing_box"] = [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]
            else:
                g["note"] = "no compared texels (all next to an emitter or not comparable)"
            objects[names[o]] = g
        st["objects"] = objects
        st["index"] = i
        st["width"], st["height"] = tx.width, tx.height
        st["variance_source"] = part.source
        st["variance_from_bake"] = bake.variances[i] is not None
        st["denoised"] = has_raw
        atlases.append(st)
        order = np.argsort(-np.abs(z))[:worst]
        for j in order:
            p = int(pix[j])
            worst_rows.append({"atlas": i, "object": names[int(obj[j])], "x": p % tx.width,
                               "y": p // tx.width, "baker": float(b[j]), "cycles": float(c[j]),
                               "raw": float(r[j]), "sigma": float(sd[j]), "z": float(z[j]),
                               "relative": float(b[j] / c[j] - 1) if c[j] > 0 else None})
        # images for the report
        zimg = np.full(tx.height * tx.width, np.nan)
        zimg[pix] = z
        rel = np.full(tx.height * tx.width, np.nan)
        rel[pix] = np.where(c > 0, b / np.where(c > 0, c, 1) - 1, 0)
        covered = np.zeros(tx.height * tx.width, bool)
        covered[tx.pixel] = True
        st["_images"] = {"z": zimg.reshape(tx.height, tx.width), "rel": rel.reshape(tx.height, tx.width),
                         "covered": covered.reshape(tx.height, tx.width),
                         "cycles_rgb": ref.texel_seeds[i].mean(axis=0)}
    worst_rows.sort(key=lambda r: -abs(r["z"]))
    return {"alpha": alpha, "z_critical": z_crit, "t_critical_alignment": t_crit,
            "texels_compared": n_all, "alignment_tests": n_align,
            "seeds": int(ref.texel_seeds[0].shape[0]), "spp_per_seed": per_seed,
            "bake_samples": spp_bake, "atlases": atlases, "worst_texels": worst_rows[:worst]}


def truncation_gap(bake: Bake, capped: Reference, unbounded: Reference) -> dict:
    """How much light a capped bake loses to its cap, measured on Cycles' side: over the
    compared texels of every atlas, gap = sum(capped) / sum(unbounded) - 1 of Cycles'
    luminance (negative: the cap makes it darker), with the 1-sigma standard error from the
    spread of each reference's per-seed sums. ``texel_seeds[i]`` of both: (K, H, W, 3)
    float32, K the seeds of that reference."""
    pix = [tx.pixel[compared_texels(bake.scene, tx)] for tx in bake.texels]

    def sums(ref):  # (K,) float64: luminance summed over the compared texels, per seed
        return sum((s.reshape(len(s), -1, 3)[:, p].astype(np.float64) @ LUMA).sum(axis=1)
                   for s, p in zip(ref.texel_seeds, pix))

    c, u = sums(capped), sums(unbounded)
    mc, mu = float(c.mean()), float(u.mean())
    ratio = mc / mu if mu > 0 else 1.0
    rel_var = sum(float(x.var(ddof=1)) / len(x) / m ** 2 for x, m in ((c, mc), (u, mu))
                  if len(x) > 1 and m > 0)
    gap = ratio - 1.0
    return {"bake_bounces": capped.key["bounces"], "reference_bounces": unbounded.key["bounces"],
            "gap": gap, "gap_stderr": ratio * math.sqrt(rel_var),
            "texels": int(sum(len(p) for p in pix)), "seeds": len(u),
            "spp_per_seed": unbounded.key.get("spp_per_seed"),
            "flagged": abs(gap) > TRUNCATION_FLAG}


def _lab(srgb_display: np.ndarray) -> np.ndarray:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour

        xyz = colour.RGB_to_XYZ(np.asarray(srgb_display, np.float64), "sRGB", apply_cctf_decoding=True)
        return colour.XYZ_to_Lab(xyz)


def delta_e_map(ref_display: np.ndarray, test_display: np.ndarray) -> np.ndarray:
    """(H, W) CIEDE2000 between two sRGB display-encoded images in [0, 1]."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour

        return np.asarray(colour.delta_E(_lab(ref_display), _lab(test_display), method="CIE 2000"))


def flip_map(ref_display: np.ndarray, test_display: np.ndarray) -> np.ndarray:
    """(H, W) FLIP error (LDR, sRGB display-encoded inputs in [0, 1])."""
    import flip_evaluator

    m, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(ref_display, np.float32),
                                      np.ascontiguousarray(test_display, np.float32), "LDR",
                                      applyMagma=False)
    return np.asarray(m, np.float64).reshape(m.shape[0], m.shape[1])


def _summary(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64).reshape(-1)
    p = np.percentile(x, [50, 95, 99])
    return {"mean": float(x.mean()), "p50": float(p[0]), "p95": float(p[1]),
            "p99": float(p[2]), "max": float(x.max())}


# ----------------------------------------------------------------------------- images

_MAGMA = np.array([[0, 0, 4], [28, 16, 68], [79, 18, 123], [129, 37, 129], [181, 54, 122],
                   [229, 80, 100], [251, 135, 97], [254, 194, 135], [252, 253, 191]], np.float64)
_DIVERGING = np.array([[59, 76, 192], [141, 176, 254], [221, 221, 221], [244, 154, 123],
                       [180, 4, 38]], np.float64)


def colormap(t: np.ndarray, table: np.ndarray = _MAGMA) -> np.ndarray:
    """t in [0, 1] (NaN: dark grey) -> (..., 3) uint8."""
    t = np.asarray(t, np.float64)
    nan = ~np.isfinite(t)
    x = np.clip(np.nan_to_num(t), 0, 1) * (len(table) - 1)
    i = np.minimum(x.astype(int), len(table) - 2)
    f = (x - i)[..., None]
    rgb = table[i] * (1 - f) + table[i + 1] * f
    rgb[nan] = (40, 40, 40)
    return (rgb + 0.5).astype(np.uint8)


def _png_display(img: np.ndarray) -> np.ndarray:
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


# ----------------------------------------------------------------------------- verdict

def verdict(texel: dict, camera: dict | None, th: Thresholds) -> list[str]:
    """The failed checks, one line each (empty: the bake passes)."""
    out = []

    def check(subject, st):
        if abs(st["bias"]) > th.bias:
            out.append(f"{subject}: bias {st['bias']:+.1%} (limit ±{th.bias:.1%})")
        if st["rmse"] > rmse_limit:
            out.append(f"{subject}: relative RMSE {st['rmse']:.1%} (limit {rmse_limit:.1%})")
        if judge_z and 1 - st["z_pass"] > th.z_fail:
            out.append(f"{subject}: {1 - st['z_pass']:.2%} of texels fail the Z-test "
                       f"(|z| > {texel['z_critical']:.2f}; limit {th.z_fail:.2%})")
        if judge_z and st.get("mean_z2", 1.0) < DISPERSION_MIN:
            out.append(f"{subject}: smoother than its own sample variance allows (mean z² "
                       f"{st['mean_z2']:.2f} < {DISPERSION_MIN}): blurred or filtered after baking?")
        al = st.get("alignment", {})
        if al.get("aligned") is False:
            tc = texel["t_critical_alignment"]
            axes = [f"{'+' if al['shift'][k] > 0 else '-'}{'xy'[k]}" for k in (0, 1)
                    if abs(al["t"][k]) > tc]
            out.append(f"{subject}: the error follows the lighting gradient, as if the lightmap "
                       f"were offset from Cycles along {' and '.join(axes)} "
                       f"(t = {al['t'][0]:+.1f}, {al['t'][1]:+.1f}; limit ±{tc:.1f})")

    for a in texel["atlases"]:
        judge_z = a.get("variance_from_bake", False)
        rmse_limit = th.rmse if th.rmse is not None else (
            FAIL_RMSE_DENOISED if a.get("denoised") else FAIL_RMSE)
        if a["texels"]:
            check(f"atlas {a['index']}", a)
        for name, st in a["objects"].items():
            if st.get("judged"):
                check(f'object "{name}"', st)
    for cam in (camera or {}).get("cameras", []):
        if cam["delta_e"]["mean"] > th.delta_e:
            out.append(f'camera "{cam["name"]}": mean ΔE2000 {cam["delta_e"]["mean"]:.2f} '
                       f"(limit {th.delta_e:.2f})")
    return out


# ----------------------------------------------------------------------------- validate

@dataclass
class Report:
    passed: bool
    failures: list
    data: dict
    report_dir: Path | None


def validate(out_dir: str | Path, report_dir: str | Path | None = None, *, spp: int = DEFAULT_SPP,
             thresholds: Thresholds | None = None, time_budget: float | None = TIME_BUDGET,
             resolution: int = RESOLUTION, cameras: bool = True, threads: int | None = None,
             reference: "str | Path | Reference | None" = None,
             progress: Callable[[str, float], None] | None = None, write: bool = True) -> Report:
    """Validate the bake in ``out_dir`` against Cycles; write the report to ``report_dir``
    (default ``out_dir/validation``).

    reference: a `Reference`, a ``reference.npz`` or a report folder holding one (an earlier
               validation of a bake of the same lightmapped.blend): reused when it was
               computed with the same settings. By default the report folder's own cached
               reference is reused the same way.
    """
    from .blender.render import display, render_cameras, view_settings

    t0 = time.perf_counter()
    th = thresholds or Thresholds()
    say = progress or (lambda stage, frac: None)
    out_dir = Path(out_dir)
    report_dir = Path(report_dir) if report_dir is not None else out_dir / "validation"
    if spp < SEEDS:
        from .errors import SettingsError

        raise SettingsError(f"spp must be at least {SEEDS}, got {spp}", subject="spp",
                            fix="use e.g. --spp 128", code="E-SPP")
    say("load", 0.0)
    bake = load_bake(out_dir, threads=threads)
    if th.rmse is None:
        denoised = bool(bake.raw) and all(r is not None for r in bake.raw)
        th = replace(th, rmse=FAIL_RMSE_DENOISED if denoised else FAIL_RMSE)
    key = reference_key(bake, spp, resolution)
    candidates = [c for c in (reference, report_dir) if c is not None]
    ref = _cached_reference(candidates, key, cameras)
    reused = ref is not None
    if ref is None:
        ref = compute_reference(bake, spp=spp, resolution=resolution, threads=threads,
                                time_budget=time_budget, cameras=cameras, progress=say, t0=t0)
    cap = bounce_cap(bake.manifest["settings"])
    unbounded, unbounded_reused = None, False
    if cap is not None:
        # a capped bake is judged at its cap; an unbounded reference says what the cap costs.
        # It only has to give one mean over many texels: fewer seeds, no cameras
        ukey = reference_key(bake, spp, resolution, UNBOUNDED_BOUNCES)
        unbounded = _cached_reference(candidates, ukey, False, REFERENCE_UNBOUNDED_FILE)
        unbounded_reused = unbounded is not None
        if unbounded is None:
            unbounded = compute_reference(bake, spp=spp, resolution=resolution, threads=threads,
                                          cameras=False, progress=say, bounces=UNBOUNDED_BOUNCES,
                                          seeds=TRUNCATION_SEEDS)
    t_ref = time.perf_counter() - t0
    say("metrics", 0.0)
    texel = texel_metrics(bake, ref, th.alpha)
    truncation = None
    if unbounded is not None:
        truncation = dict(truncation_gap(bake, ref, unbounded), reference_reused=unbounded_reused)
    camera = None
    cam_images = {}
    if cameras:
        vs = view_settings(bake.blend)
        lm_paths = [bake.out_dir / a["file"] for a in bake.manifest["atlases"]]
        lit = render_cameras(bake.blend, "lightmapped", lightmaps=lm_paths, resolution=resolution,
                             samples=LIGHTMAPPED_SPP, seed=7, threads=threads,
                             progress=lambda f: say("render", f))
        rows = []
        for name, ref_img in ref.cameras.items():
            if name not in lit:
                continue
            a, b = display(ref_img, vs), display(lit[name], vs)
            de, fl = delta_e_map(a, b), flip_map(a, b)
            rows.append({"name": name, "width": int(a.shape[1]), "height": int(a.shape[0]),
                         "delta_e": _summary(de), "flip": _summary(fl)})
            cam_images[name] = (a, b, de, fl)
        camera = {"view_transform": vs, "reference_spp": int(spp), "lightmapped_spp": LIGHTMAPPED_SPP,
                  "cameras": rows,
                  "note": "both renders through the scene's view transform (OpenColorIO, "
                          "Blender's config); CIEDE2000 on sRGB display values (D65); FLIP LDR"}
    failures = verdict(texel, camera, th)
    elapsed = time.perf_counter() - t0
    warnings = []
    if time_budget is not None and elapsed > time_budget:
        warnings.append(f"validation took {elapsed:.0f} s, over the {time_budget:.0f} s budget")
    if ref.key.get("seeds", SEEDS) < SEEDS:
        warnings.append(f"time budget: {ref.key['seeds']} Cycles seeds instead of {SEEDS}")
    if truncation and truncation["flagged"]:
        warnings.append(f"truncation gap {truncation['gap']:+.1%}: the bounce cap of {cap} makes "
                        f"the bake {-truncation['gap']:.1%} darker than unbounded light transport "
                        f"(Cycles at {cap} vs {UNBOUNDED_BOUNCES} bounces; not judged: the bake "
                        f"is compared with Cycles at its cap)")
    data = {
        "format": REPORT_FORMAT, "version": 1, "bake": str(out_dir.resolve()),
        "passed": not failures, "failures": failures, "warnings": warnings,
        "thresholds": asdict(th),
        "settings": {"spp": int(spp), "seeds": ref.key.get("seeds"),
                     "spp_per_seed": ref.key.get("spp_per_seed"), "bounces": ref.key["bounces"],
                     "bake_bounces": cap, "resolution": int(resolution),
                     "reference_reused": reused},
        "texel": texel, "camera": camera, "truncation": truncation,
        "timing": {"seconds": round(elapsed, 2), "reference_seconds": round(t_ref, 2),
                   "reference": ref.seconds, "time_budget": time_budget},
    }
    report = Report(not failures, failures, data, report_dir if write else None)
    if write:
        say("report", 0.0)
        write_report(report, bake, ref, cam_images, unbounded)
    say("report", 1.0)
    return report


def _strip(x):
    """JSON-ready copy of the report data (no arrays, no private keys)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, (list, tuple)):
        return [_strip(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else (1e308 if x > 0 else -1e308)
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _strip(x.item())
    return x


def write_report(report: Report, bake: Bake, ref: Reference, cam_images: dict,
                 unbounded: Reference | None = None) -> None:
    """report.html, report.json, PNGs and the cached references (the unbounded one of a capped
    bake too), into a staged folder."""
    from .io import preview, staged_directory, write_json, write_png

    d = report.data
    with staged_directory(report.report_dir) as stage:
        ref.save(stage / REFERENCE_FILE)
        if unbounded is not None:
            unbounded.save(stage / REFERENCE_UNBOUNDED_FILE)
        for a in d["texel"]["atlases"]:
            im = a.get("_images")
            if im is None:
                continue
            i = a["index"]
            c_rgb = im["cycles_rgb"]
            lum = c_rgb @ LUMA.astype(np.float32)
            lit = lum[im["covered"]]
            p99 = float(np.percentile(lit[lit > 0], 99)) if (lit > 0).any() else 1.0
            exposure = 0.8 / p99 if p99 > 0 else 1.0
            files = {"baker": f"atlas_{i:02d}_baker.png", "cycles": f"atlas_{i:02d}_cycles.png",
                     "z": f"atlas_{i:02d}_z.png", "relative": f"atlas_{i:02d}_relative.png"}
            write_png(stage / files["baker"], preview(bake.lightmaps[i], exposure))
            write_png(stage / files["cycles"], preview(c_rgb, exposure))
            zc = d["texel"]["z_critical"]
            zt = np.abs(im["z"]) / zc
            zimg = colormap(np.where(np.isfinite(zt), np.minimum(zt, 1.0), zt))
            zimg[np.abs(im["z"]) > zc] = (0, 255, 255)
            zimg[~im["covered"]] = (0, 0, 0)
            write_png(stage / files["z"], zimg)
            rimg = colormap(np.clip(im["rel"], -0.25, 0.25) / 0.5 + 0.5, _DIVERGING)
            rimg[~im["covered"]] = (0, 0, 0)
            write_png(stage / files["relative"], rimg)
            a["images"] = files
        for k, cam in enumerate((d.get("camera") or {}).get("cameras", [])):
            a, b, de, fl = cam_images[cam["name"]]
            files = {"baker": f"camera_{k:02d}_baker.png", "cycles": f"camera_{k:02d}_cycles.png",
                     "delta_e": f"camera_{k:02d}_delta_e.png", "flip": f"camera_{k:02d}_flip.png"}
            write_png(stage / files["baker"], _png_display(b))
            write_png(stage / files["cycles"], _png_display(a))
            write_png(stage / files["delta_e"], colormap(de / 10.0))
            write_png(stage / files["flip"], colormap(fl))
            cam["images"] = files
        write_json(stage / "report.json", _strip(d))
        (stage / "report.html").write_text(render_html(_strip(d)))


# ----------------------------------------------------------------------------- HTML

_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:24px;color:#222;background:#fafafa}
h1{margin:0 0 8px} .pass{color:#0a7d2c} .fail{color:#b00020}
.verdict{font-size:20px;font-weight:600;margin:8px 0 16px}
table{border-collapse:collapse;margin:8px 0 16px} td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#eee} td:first-child,th:first-child{text-align:left}
td.bad{background:#fdd;color:#900;font-weight:600}
.row{display:flex;gap:12px;flex-wrap:wrap;align-items:flex-start}
figure{margin:0;background:#fff;border:1px solid #ddd;padding:6px}
figure img{display:block;width:320px;image-rendering:pixelated}
figcaption{font-size:12px;color:#555;max-width:320px}
.small{font-size:12px;color:#555}
"""


def _fmt(v, pct=False, digits=3):
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if pct:
        return f"{v * 100:+.2f} %" if pct == "signed" else f"{v * 100:.2f} %"
    return f"{v:.{digits}g}"


def render_html(d: dict) -> str:
    esc = html.escape
    th = d["thresholds"]
    ok = d["passed"]
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>baker validation</title>"
             f"<style>{_CSS}</style></head><body>",
             "<h1>baker validation</h1>",
             f"<div class='small'>bake: {esc(d['bake'])}</div>",
             f"<div class='verdict {'pass' if ok else 'fail'}' id='verdict'>"
             f"{'PASS' if ok else 'FAIL'}</div>"]
    if d["failures"]:
        parts.append("<ul id='failures'>" + "".join(f"<li class='fail'>{esc(f)}</li>" for f in d["failures"]) + "</ul>")
    for w in d.get("warnings", []):
        parts.append(f"<p class='small'>warning: {esc(w)}</p>")
    s = d["settings"]
    tx = d["texel"]
    parts.append(
        f"<p class='small'>Thresholds: |bias| ≤ {th['bias']:.1%}, relative RMSE ≤ "
        f"{'auto' if th['rmse'] is None else format(th['rmse'], '.1%')}, "
        f"Z-test failures ≤ {th['z_fail']:.2%} (Šidák α = {th['alpha']}, |z| ≤ {tx['z_critical']:.2f} "
        f"over {tx['texels_compared']} texels), mean ΔE2000 ≤ {th['delta_e']:.2f}. "
        f"Cycles: {s['seeds']} seeds × {s['spp_per_seed']} spp per texel, {s['spp']} spp per pixel, "
        f"{s['bounces']} bounces; bake: {tx['bake_samples']} samples, "
        f"{'unbounded' if s.get('bake_bounces') is None else 'bounce cap %d' % s['bake_bounces']}. "
        f"Time {d['timing']['seconds']:.1f} s"
        f"{' (reference reused)' if s['reference_reused'] else ''}.</p>")
    parts.append("<h2>Texel space</h2>")
    parts.append("<p class='small'>Compared texels: valid, not moved by the leak guard, centre inside "
                 "the triangle, fully covered, and more than two texel widths from an emitter. "
                 "Bias = Σbaker/ΣCycles − 1; RMSE corrected for Cycles' own noise, relative to the "
                 "mean; Z = (baker − Cycles)/σ. Luminance.</p>")
    tr = d.get("truncation")
    if tr:
        flag = f" <b>(over {TRUNCATION_FLAG:.0%})</b>" if tr["flagged"] else ""
        parts.append(f"<p id='truncation'>Truncation gap: {tr['gap']:+.2%} ± {tr['gap_stderr']:.2%}"
                     f"{flag}: Cycles at the bake's bounce cap of {tr['bake_bounces']} against Cycles "
                     f"at {tr['reference_bounces']} bounces ({tr['seeds']} seeds × {tr['spp_per_seed']} spp) "
                     f"over {tr['texels']} texels, i.e. how much darker the bake is because of its "
                     f"cap. Information, not judged: the bake is compared with Cycles at its cap.</p>")
    for a in tx["atlases"]:
        if a.get("denoised") and "raw" in a:
            parts.append(f"<p class='small'>Atlas {a['index']} is denoised: bias, RMSE and alignment "
                         f"judge the denoised lightmap, the Z-test and dispersion the raw bake beside "
                         f"it (raw: bias {a['raw']['bias']:+.2%}, RMSE {a['raw']['rmse']:.1%}).</p>")

    def cells(st):
        def c(v, limit, kind):
            bad = v is not None and limit is not None and st.get("judged", True) and (
                abs(v) > limit if kind == "bias" else (v > limit if kind == "rmse" else (1 - v) > limit))
            txt = _fmt(v, "signed" if kind == "bias" else True)
            return f"<td class='bad'>{txt}</td>" if bad else f"<td>{txt}</td>"
        return (f"<td>{st.get('texels', 0)}</td>" + c(st.get("bias"), th["bias"], "bias")
                + c(st.get("rmse"), th["rmse"], "rmse") + c(st.get("z_pass"), th["z_fail"], "z")
                + f"<td>{st.get('z_fail_count', '–')}</td><td>{_fmt(st.get('baker_mean'))}</td>"
                f"<td>{_fmt(st.get('cycles_mean'))}</td>")

    head = ("<tr><th>object</th><th>texels</th><th>bias</th><th>rel. RMSE</th><th>Z pass</th>"
            "<th>Z fails</th><th>baker mean</th><th>Cycles mean</th><th>failing texels (x0,y0–x1,y1)</th></tr>")
    for a in tx["atlases"]:
        i = a["index"]
        parts.append(f"<h3>Atlas {i} ({a['width']}×{a['height']})</h3>")
        im = a.get("images", {})
        if im:
            parts.append("<div class='row'>"
                         f"<figure><img src='{im['baker']}' alt='baker atlas {i}'><figcaption>baker</figcaption></figure>"
                         f"<figure><img src='{im['cycles']}' alt='Cycles atlas {i}'><figcaption>Cycles (mean of seeds, same exposure)</figcaption></figure>"
                         f"<figure><img src='{im['z']}' alt='Z map atlas {i}'><figcaption>|z| / z_crit, 0 … 1 (cyan: fails; grey: not compared)</figcaption></figure>"
                         f"<figure><img src='{im['relative']}' alt='relative difference atlas {i}'><figcaption>baker/Cycles − 1, blue −25 % … red +25 %</figcaption></figure>"
                         "</div>")
        parts.append(f"<p class='small'>baker variance: {esc(a['variance_source'])}; "
                     f"bias ± {a.get('bias_stderr', 0):.2%} (1σ)</p>")
        parts.append("<table>" + head + f"<tr><td><b>atlas {i}</b></td>{cells(a)}<td></td></tr>")
        for name, st in a["objects"].items():
            note = st.get("note") or ("" if st.get("judged") else "too few texels to judge")
            box = st.get("failing_box")
            extra = f"{box[0]},{box[1]}–{box[2]},{box[3]}" if box else esc(note)
            parts.append(f"<tr><td>{esc(name)}</td>{cells(st)}<td>{extra}</td></tr>")
        parts.append("</table>")
    parts.append("<h3>Worst texels</h3><table><tr><th>object</th><th>atlas</th><th>x</th><th>y</th>"
                 "<th>baker</th><th>Cycles</th><th>σ</th><th>z</th><th>relative</th></tr>")
    for r in tx["worst_texels"]:
        parts.append(f"<tr><td>{esc(r['object'])}</td><td>{r['atlas']}</td><td>{r['x']}</td><td>{r['y']}</td>"
                     f"<td>{_fmt(r['baker'])}</td><td>{_fmt(r['cycles'])}</td><td>{_fmt(r['sigma'])}</td>"
                     f"<td>{r['z']:+.1f}</td><td>{_fmt(r['relative'], 'signed')}</td></tr>")
    parts.append("</table>")
    cam = d.get("camera")
    if cam:
        vt = cam["view_transform"]
        parts.append("<h2>Camera space</h2>")
        parts.append(f"<p class='small'>View transform: {esc(vt['view'])} (look {esc(str(vt['look']))}, "
                     f"exposure {vt['exposure']}, gamma {vt['gamma']}), display {esc(vt['display'])}. "
                     f"Cycles: diffuse scene, full GI, {cam['reference_spp']} spp; baker: emission = "
                     f"albedo × lightmap, {cam['lightmapped_spp']} spp.</p>")
        parts.append("<table><tr><th>camera</th><th>ΔE mean</th><th>ΔE p50</th><th>ΔE p95</th>"
                     "<th>ΔE p99</th><th>FLIP mean</th><th>FLIP p95</th><th>FLIP p99</th></tr>")
        for c in cam["cameras"]:
            de, fl = c["delta_e"], c["flip"]
            bad = de["mean"] > th["delta_e"]
            parts.append(f"<tr><td>{esc(c['name'])}</td><td{' class=bad' if bad else ''}>{de['mean']:.2f}</td>"
                         f"<td>{de['p50']:.2f}</td><td>{de['p95']:.2f}</td><td>{de['p99']:.2f}</td>"
                         f"<td>{fl['mean']:.3f}</td><td>{fl['p95']:.3f}</td><td>{fl['p99']:.3f}</td></tr>")
        parts.append("</table>")
        for c in cam["cameras"]:
            im = c.get("images", {})
            if not im:
                continue
            n = esc(c["name"])
            parts.append(f"<h3>{n}</h3><div class='row'>"
                         f"<figure><img src='{im['baker']}' alt='baker {n}'><figcaption>baker (lightmapped)</figcaption></figure>"
                         f"<figure><img src='{im['cycles']}' alt='Cycles {n}'><figcaption>Cycles (full GI)</figcaption></figure>"
                         f"<figure><img src='{im['delta_e']}' alt='Delta E {n}'><figcaption>ΔE2000, 0 … 10</figcaption></figure>"
                         f"<figure><img src='{im['flip']}' alt='FLIP {n}'><figcaption>FLIP, 0 … 1</figcaption></figure>"
                         "</div>")
    parts.append("</body></html>\n")
    return "\n".join(parts)
