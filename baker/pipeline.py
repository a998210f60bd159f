"""The bake, stage by stage, as Godot's lightmapper runs it:

    load -> charts -> texels -> integrate -> denoise -> post -> write

each a function from one record (`baker.stages`) to the next, timed by `Stages.stage` (the
manifest's stats.stage_seconds; progress at each stage's start and end). `integrate` runs the
integrator `BakeSettings.method` names (`baker.integrators` registry); nothing here depends
on which.

`bake` is the Python API behind ``baker bake``. Outputs are assembled in a staging folder
beside the target and moved into place whole, so a failed or cancelled bake leaves the
previous output exactly as it was.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .version import __version__
from .errors import InputError, SettingsError
from .scene import Scene
from .settings import DEFAULT_SAMPLES, MAX_BOUNCES, PATH_SAMPLES_MAX, BakeSettings  # noqa: F401
from .stages import Charted, Context, Denoised, Integrated, Loaded, Stages

QUANTITY = "incident diffuse lighting E/pi, linear Rec.709 (outgoing radiance = albedo x texel)"
UV_LAYER = "LightmapUV"
BUNDLED = Path(__file__).parent / "data"


@dataclass
class BakeResult:
    """What a bake produced. ``lightmaps``: (H,W,3) float32 per atlas (row 0 = top)."""

    out_dir: Path | None
    scene: Scene
    atlas: object
    lightmaps: list[np.ndarray]
    manifest: dict
    texels: list = field(default_factory=list)
    films: list = field(default_factory=list)
    variances: list = field(default_factory=list)  # (H,W,3) float32 variance of each texel's mean
    raw: list = field(default_factory=list)  # denoised bakes: the (H,W,3) raw lightmaps, else []
    transport: object = None  # radiosity: the Transport saved as transport.npz (relighting)
    stitch: object = None  # seams.Stitch saved as seams.npz (relighting stitches with it), or None
    extras: list = field(default_factory=list)  # per atlas: file name -> (H,W,3) float32 more atlases

    @property
    def stats(self) -> dict:
        return self.manifest["stats"]


def bundled_scene() -> Path:
    """The default input: the Cornell box (.blend when bpy is available, else the OBJ)."""
    blend = Path(__file__).resolve().parents[1] / "blend_files" / "cornell_box.blend"
    try:
        import bpy  # noqa: F401
        if blend.is_file():
            return blend
    except ImportError:
        pass
    return BUNDLED / "CornellBox-Original.obj"


def load_scene(source, check: bool = True, allow_external_files: bool = False) -> Scene:
    """A Scene from a path (.blend, .obj, .npz bundle) or a Scene; ``check=False`` skips
    `scene.validate` (for opt-in repairs before it); ``allow_external_files`` lets a .blend
    read images from outside its folder."""
    from .scene import load, validate as _validate

    validate = _validate if check else (lambda s: s)
    if isinstance(source, Scene):
        return validate(source)
    path = Path(source)
    if not path.exists():
        raise InputError("file not found", subject=f'file "{path}"', fix="check the path",
                         code="E-NO-FILE")
    if path.is_dir():
        raise InputError("is a folder, not a scene file", subject=f'path "{path}"',
                         fix="give a .blend or .obj file", code="E-NOT-A-FILE")
    suffix = path.suffix.lower()
    if suffix == ".obj":
        from .obj import load_obj

        return load_obj(path)
    if suffix == ".npz":
        return validate(load(path))
    if suffix == ".blend":
        from .blender.extract import load_blend

        return validate(load_blend(path, allow_external_files=allow_external_files))
    raise InputError(f"unsupported file type {suffix or '(none)'}", subject=f'file "{path}"',
                     fix="give a .blend, .obj or .npz scene", code="E-FILE-TYPE")


def default_out_dir(source) -> Path:
    stem = Path(source).stem if not isinstance(source, Scene) else "scene"
    return Path("baked") / stem


def _emitters(scene: Scene, env) -> list[dict]:
    out = [{"name": li.name, "kind": "light", "type": li.type} for li in scene.lights]
    used = set(np.unique(scene.tri_material).tolist())
    out += [{"name": m.name, "kind": "material"} for i, m in enumerate(scene.materials)
            if m.is_emissive and i in used]
    if not env.black:
        out.append({"name": "World", "kind": "world"})
    return out


def bake(source=None, *, out: str | Path | None = None, write: bool = True,
         progress: Callable[[str, float], None] | None = None,
         cancel: Callable[[], bool] | None = None, lightmapped_blend: str | Path | None = None,
         **settings) -> BakeResult:
    """Bake lightmaps.

    source:   .blend / .obj / .npz path or a Scene (None: the bundled Cornell box)
    out:      output folder (default ``baked/<input stem>/``); ``write=False`` writes nothing
    progress: ``progress(stage, fraction)`` callback; cancel: returns True to stop
    lightmapped_blend: a .blend that already carries these lightmap UVs (the Blender add-on's
              open file, saved as a copy), written as the output's lightmapped.blend
    settings: fields of `BakeSettings` (`baker.settings.SETTINGS`)
    """
    t0 = time.perf_counter()
    unknown = set(settings) - {f.name for f in dataclasses.fields(BakeSettings)}
    if unknown:
        raise SettingsError(f"unknown setting(s) {sorted(unknown)}", subject="bake",
                            code="E-SETTINGS")
    cfg = BakeSettings(**settings).resolved().check()
    if source is None:
        source = bundled_scene()
    out_dir = Path(out) if out is not None else default_out_dir(source)
    if write:
        from .io import check_output_dir, recover_interrupted

        recover_interrupted(out_dir)
        check_output_dir(out_dir)
    run = Stages(progress, cancel)
    with run.stage("load"):
        loaded = load(source, cfg)
    with run.stage("charts"):
        charted = charts(loaded, cfg)
    with run.stage("texels"):
        ctx = texels(charted, cfg, run)
    try:
        # "integrate" is labelled "bake": the name the progress bar shows and Ctrl-C
        # (progress.CtrlC.COOPERATIVE) and scripts/bench.py read
        with run.stage("bake"):
            integrated = integrate(ctx)
        denoised = Denoised([a.image for a in integrated.atlases], raw=[])
        if cfg.denoise:
            with run.stage("denoise"):
                denoised = denoise(integrated)
        with run.stage("post"):
            result = post(source, out_dir if write else None, ctx, integrated, denoised,
                          time.perf_counter() - t0)
    finally:
        ctx.accel.close()
    if lightmapped_blend is not None:
        result.manifest["blend"] = "lightmapped.blend"
    if write:
        with run.stage("write"):
            write_outputs(result, source, lightmapped_blend)
        result.manifest["stats"]["seconds"] = round(time.perf_counter() - t0, 3)
    return result


def load(source, cfg: BakeSettings) -> Loaded:
    """The scene, its world map repaired where allowed, validated."""
    from .envmap import clamp_negative_world
    from .scene import validate

    scene = load_scene(source, check=False, allow_external_files=cfg.allow_external_files)
    # negligible negative world-map pixels are always repaired, material ones on request;
    # validate refuses what is left
    scene, note = clamp_negative_world(scene, force=cfg.clamp_world)
    from .scene import scene_notes  # materials Cycles baked or approximated, loose edges skipped

    return Loaded(validate(scene), ([note] if note else []) + scene_notes(scene))


def charts(loaded: Loaded, cfg: BakeSettings) -> Charted:
    """Unwrap (or keep) the lightmap UVs and pack the atlases; refuse a bake over the memory
    or time limits before any ray (`preflight`)."""
    from .charts import build_atlas
    from .distributed import unwrap_on

    # on a running cluster (--scheduler tcp://...) the unwraps that miss the chart cache run there
    with unwrap_on(getattr(cfg, "scheduler", None)) as where:
        atlas = build_atlas(loaded.scene, texels_per_unit=cfg.texels_per_unit, max_size=cfg.max_size,
                            padding=cfg.padding, keep_uvs=cfg.keep_uvs, unwrap_on=where)
    scene = loaded.scene.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    return Charted(scene, atlas, preflight(scene, atlas, cfg), loaded.warnings + list(getattr(atlas, "notes", ())))


def texels(charted: Charted, cfg: BakeSettings, stages: Stages) -> Context:
    """The ray accelerator (open until the bake ends: the caller closes ``ctx.accel``), the
    light and world samplers, and each atlas's texels, leak-guarded unless turned off."""
    from .accel import Accel
    from .envmap import Environment
    from .lights import LightSampler
    from .raster import leak_guard, rasterize

    scene, atlas = charted.scene, charted.atlas
    accel = Accel(scene.positions, scene.triangles, threads=cfg.threads)
    try:
        env = Environment(scene)
        lights = LightSampler(scene, cfg.light_selection)
        warnings = list(charted.warnings)
        if lights.empty and env.black:
            warnings.append("the scene has no light (no lights, emissive materials or world): "
                            "the lightmaps are black")
        texel_sets = [rasterize(scene, atlas, i) for i in range(atlas.count)]
        if cfg.leak_guard:
            texel_sets = [leak_guard(scene, accel, tx) for tx in texel_sets]
    except BaseException:
        accel.close()
        raise
    return Context(cfg, scene, atlas, accel, lights, env, texel_sets, stages, charted.estimate,
                   warnings)


def integrate(ctx: Context) -> Integrated:
    """The light at every texel, by the integrator ``ctx.cfg.method`` names."""
    from . import integrators

    return integrators.get(ctx.cfg.integrator)().integrate(ctx)


def denoise(integrated: Integrated) -> Denoised:
    """Each atlas denoised the way its integrator chose, its extra atlases too where it gives a
    way; the raw images kept beside."""
    return Denoised([a.denoise() for a in integrated.atlases], raw=[a.image for a in integrated.atlases],
                    extras=[a.extra if a.denoise_extra is None else a.denoise_extra() for a in integrated.atlases])


def post(source, out_dir: Path | None, ctx: Context, integrated: Integrated, denoised: Denoised,
         seconds: float) -> BakeResult:
    """The lightmaps finished (`finish`: dilation guarantee, seams), the manifest, and the
    result that holds them."""
    atlases = integrated.atlases
    lightmaps, seam_stats = finish(ctx, denoised.lightmaps)
    manifest = _manifest(source, ctx.scene, ctx.atlas, ctx.cfg, ctx.env, seconds, integrated.rays,
                         sum(int(t.valid.sum()) for t in ctx.texel_sets),
                         ctx.warnings + integrated.warnings)
    stats = manifest["stats"]
    stats["stage_seconds"] = ctx.stages.seconds  # post and write add theirs as they end
    stats["estimate"] = ctx.estimate
    stats.update(integrated.stats)
    for entry, a in zip(manifest["atlases"], atlases):
        if a.variance is not None:
            entry["variance"] = f"variance_{entry['index']:02d}.exr"
        if denoised.raw:
            entry["raw"] = f"lightmap_{entry['index']:02d}_raw.exr"
    if denoised.raw:
        from .denoise import describe

        manifest["denoiser"] = describe()
    manifest.update(integrated.manifest)
    stitch = None
    if seam_stats is not None:
        manifest["seams"], stitch = seam_entry(seam_stats)
    manifest["view"] = scene_view(source, ctx.cfg).as_dict()
    manifest["exr"] = {"type": "half" if ctx.cfg.exr_half else "float", "compression": ctx.cfg.exr_compression}
    for entry in manifest["atlases"]:
        for enc in ctx.cfg.encoding_list:
            entry[enc] = f"lightmap_{entry['index']:02d}_{enc}.png"
    return BakeResult(out_dir, ctx.scene, ctx.atlas, lightmaps, manifest, ctx.texel_sets,
                      [a.film for a in atlases], variances=[a.variance for a in atlases],
                      raw=denoised.raw, transport=integrated.transport, stitch=stitch,
                      extras=extra_atlases(ctx, [a.extra for a in atlases] if denoised.extras is None
                                           else denoised.extras))


def extra_atlases(ctx: Context, extras: list) -> list[dict]:
    """Per atlas the extra atlases (``extras``: file name -> (H,W,3) float32 dicts), each with
    the lightmap's dilation guarantee (`post.guarantee`; not seam-stitched)."""
    from .post import guarantee

    return [{name: guarantee([img], [tx], ctx.cfg.dilate)[0] for name, img in (extra or {}).items()}
            for extra, tx in zip(extras, ctx.texel_sets)]


def scene_view(source, cfg: BakeSettings):
    """The previews' view settings (a tonemap.ViewSettings): the .blend's own colour management
    (`baker.blender.render.view_settings`), Blender's defaults for a new scene for anything
    else, with the ``view_transform`` / ``look`` / ``exposure`` / ``gamma`` given in their place."""
    from .tonemap import ViewSettings

    base = ViewSettings()
    given = (cfg.view_transform, cfg.look, cfg.exposure, cfg.gamma)
    is_blend = not isinstance(source, Scene) and Path(source).suffix.lower() == ".blend"
    if is_blend and any(v is None for v in given):
        from .blender.render import view_settings

        base = ViewSettings.of(view_settings(source))
    return base.override(*given)


def seam_entry(stats: dict) -> tuple[dict, object]:
    """The manifest's ``seams`` of `seams.stitch_lightmaps`' stats, and the stitch itself
    (written as seams.npz, for baker relight; None when nothing was stitched)."""
    stats = dict(stats)
    stitch = stats.pop("stitch", None)
    return dict(stats, file="seams.npz" if stitch is not None else None), stitch


def finish(ctx: Context, lightmaps: list) -> tuple[list, dict | None]:
    """post: every texel a bilinear lookup in a chart reads filled (`post.guarantee`), then,
    unless ``--no-seams``, the seams stitched (`seams.stitch_lightmaps`; its stats, else None)."""
    from .post import guarantee

    lightmaps = guarantee(lightmaps, ctx.texel_sets, ctx.cfg.dilate)
    if not ctx.cfg.seams:
        return lightmaps, None
    from .seams import stitch_lightmaps

    return stitch_lightmaps(ctx.scene, ctx.atlas, ctx.texel_sets, lightmaps)


SECONDS_PER_RAY = 8e-7  # one core, compiled kernels and Embree together (Cornell box, measured)


def _resident_bytes() -> float:
    """This process's resident memory now (bytes; 0 where the system does not say)."""
    try:
        with open("/proc/self/statm") as f:
            return float(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError, AttributeError):
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB on Linux, bytes on macOS
        return float(peak if sys.platform == "darwin" else peak * 1024)


def _total_memory() -> float:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8e9


# the peak memory model of `preflight` (bytes), fitted to the measured peak RSS of the
# 125k-triangle building (one 1695^2 atlas, 643k texels: 2.1 GB, in the denoise stage) and the
# Cornell box (320 x 284, 67k texels: 0.64 GB)
BAKE_FIXED = 234e6  # the tracer's working set: batches of paths in flight, compiled kernels
BAKE_PER_TEXEL = 270  # texel records, films (direct and indirect too), sampler state
BAKE_PER_PIXEL = 48  # every atlas's raw image and variance, held until the bake is written
DENOISE_PER_PIXEL = 157  # the denoiser's blend and energy arrays over the atlas it works on
OIDN_PER_PIXEL = 540  # OpenImageDenoise's own scratch, up to denoise.OIDN_MEMORY_MB


def texel_estimate(atlas) -> int:
    """Texels the rasteriser will make: per atlas, the charts' UV area in texels plus half their
    triangles' perimeter (the border texels a chart's edge adds; shared edges count too, so this
    is an upper estimate: +2 % on the Cornell box, +30 % on a building of thin parts)."""
    uv = np.asarray(atlas.uvs, np.float64)
    tri_atlas = np.asarray(atlas.tri_atlas)
    total = 0.0
    for i, (w, h) in enumerate(atlas.sizes):
        q = uv[tri_atlas == i] * np.array([w, h], np.float64)
        e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
        area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
        perimeter = sum(np.hypot(*(q[:, (k + 1) % 3] - q[:, k]).T).sum() for k in range(3))
        total += min(area + 0.5 * perimeter, w * h)
    return int(total)


def preflight(scene: Scene, atlas, cfg: BakeSettings) -> dict:
    """Estimate the bake's peak memory (bytes) and time (seconds) before any ray is traced;
    refuse (SettingsError E-MEMORY / E-TIME) above the limits, naming the setting to change.

    Memory: what the process holds now (the scene, its charts, Blender where loaded) plus the
    larger of the bake stage's working set and the denoise stage's (the bake's texels and
    images, and the denoiser's arrays and OpenImageDenoise's scratch over its largest atlas);
    the texel and leak-guard stages work in fixed-size chunks and stay below both."""
    from .accel import default_threads
    from .denoise import OIDN_MEMORY_MB
    from .integrators.path import ALL_LIGHTS_MAX

    texels = float(texel_estimate(atlas))
    pixels = [float(w * h) for w, h in atlas.sizes]
    threads = cfg.threads or default_threads()
    held = _resident_bytes() + BAKE_FIXED + BAKE_PER_TEXEL * texels + BAKE_PER_PIXEL * sum(pixels)
    biggest = max(pixels, default=0.0)
    denoise = (DENOISE_PER_PIXEL * biggest + min(OIDN_PER_PIXEL * biggest, OIDN_MEMORY_MB * 2 ** 20)
               if cfg.denoise else 0.0)
    memory = held + denoise
    depth = 1 + min(cfg.max_bounces, 1.75)  # vertices per path: Russian roulette keeps them few
    # a shadow ray and a bounce per vertex; the first vertex samples every light (up to 8)
    extra = max(0, min(len(scene.lights), ALL_LIGHTS_MAX) - 1)
    rays = texels * cfg.samples * (2 * depth + extra)
    seconds = rays * SECONDS_PER_RAY / max(threads, 1)
    limit = cfg.max_memory if cfg.max_memory is not None else 0.8 * _total_memory()
    if memory > limit:
        raise SettingsError(f"the bake would need about {memory / 1e9:.1f} GB of memory "
                            f"({texels / 1e6:.1f} M texels), more than the {limit / 1e9:.1f} GB allowed",
                            subject="texels_per_unit", code="E-MEMORY",
                            fix="lower --texels-per-unit, or raise --max-memory")
    if cfg.max_seconds is not None and seconds > cfg.max_seconds:
        raise SettingsError(f"the bake would take about {seconds:.0f} s, more than the "
                            f"{cfg.max_seconds:g} s allowed", subject="samples", code="E-TIME",
                            fix="lower --samples or --texels-per-unit, or raise --max-seconds")
    return {"memory_bytes": int(memory), "seconds": round(seconds, 1), "rays": int(rays),
            "texels": int(texels)}


def _manifest(source, scene, atlas, cfg, env, seconds, rays, texels, warnings) -> dict:
    is_blend = not isinstance(source, Scene) and Path(source).suffix.lower() == ".blend"
    return {
        "format": "baker-lightmaps",
        "version": 1,
        "baker": __version__,
        "quantity": QUANTITY,
        "uv_layer": UV_LAYER,
        "blend": "lightmapped.blend" if is_blend else None,
        "scene": "scene.npz",
        "source": str(source) if not isinstance(source, Scene) else scene.source,
        "atlases": [{"index": i, "file": f"lightmap_{i:02d}.exr", "preview": f"lightmap_{i:02d}.png",
                     "width": w, "height": h} for i, (w, h) in enumerate(atlas.sizes)],
        "objects": [{"name": o.name, "atlas": int(atlas.object_atlas[i])}
                    for i, o in enumerate(scene.objects) if o.bake],
        # instances of one mesh share an unwrap: lightmap UV = shared UV x scale + offset
        "instances": atlas.instance_records(scene),
        "emitters": _emitters(scene, env),
        "settings": {k: v for k, v in dataclasses.asdict(cfg).items()},
        "stats": {"seconds": round(seconds, 3), "rays": int(rays), "texels": int(texels),
                  "samples": int(cfg.samples)},
        "warnings": warnings,
    }


def write_encodings(stage: Path, entry: dict, image) -> None:
    """The 8-bit encodings the manifest's atlas ``entry`` names (`baker.encode`), as RGBA PNGs."""
    from .encode import ENCODERS
    from .io import write_png

    for name, encoder in ENCODERS.items():
        if name in entry:
            write_png(stage / entry[name], encoder(image), mode="RGBA")


def write_outputs(result: BakeResult, source, lightmapped_blend: str | Path | None = None) -> None:
    """Write every output into a staging folder, then swap it in place of ``out_dir``;
    ``lightmapped_blend`` (a .blend already carrying the lightmap UVs) is copied as the
    lightmapped .blend instead of one made from ``source``."""
    from . import tonemap
    from .io import staged_directory, write_exr, write_json, write_png
    from .scene import save

    m = result.manifest
    exr = {"half": m.get("exr", {}).get("type") == "half", "compression": m.get("exr", {}).get("compression", "zip")}
    with staged_directory(result.out_dir) as stage:
        for a, img in zip(m["atlases"], result.lightmaps):
            write_exr(stage / a["file"], img, **exr)
            write_png(stage / a["preview"], tonemap.preview(img, m["view"]))
            write_encodings(stage, a, img)
        for a, var in zip(m["atlases"], result.variances):
            if "variance" in a:  # the variance stays float32: its small values underflow in half
                write_exr(stage / a["variance"], var, compression=exr["compression"])
        for a, img in zip(m["atlases"], result.raw):
            write_exr(stage / a["raw"], img, **exr)
        for extra in result.extras:
            for name, img in extra.items():
                write_exr(stage / name, img, **exr)
        save(result.scene, stage / "scene.npz")
        if result.stitch is not None:
            result.stitch.save(stage / m["seams"]["file"])
        if result.transport is not None:
            result.transport.save(stage / result.manifest["transport"])
        if lightmapped_blend is not None:
            import shutil

            shutil.copyfile(lightmapped_blend, stage / result.manifest["blend"])
        elif result.manifest["blend"]:
            from .blender.writeback import write_lightmapped_blend

            write_lightmapped_blend(source, stage / result.manifest["blend"], result.scene,
                                    result.atlas.uvs, result.atlas.object_atlas)
        write_json(stage / "manifest.json", result.manifest)
