"""The bake, stage by stage: load -> charts -> texels -> integrate -> post -> write.

`bake` is the Python API behind ``baker bake``. Outputs are assembled in a staging folder
beside the target and moved into place whole, so a failed or cancelled bake leaves the
previous output exactly as it was.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .version import __version__
from .errors import InputError, SettingsError
from .scene import Scene
from .settings import MAX_BOUNCES

QUANTITY = "incident diffuse lighting E/pi, linear Rec.709 (outgoing radiance = albedo x texel)"
UV_LAYER = "LightmapUV"
BUNDLED = Path(__file__).parent / "data"
PATH_SAMPLES_MAX = 1 << 20
# denoised, the Cornell box is within 2.0 % RMSE of a converged Cycles bake at 128 paths (64 give
# 2.5 %); 128 also has the least error^2 x time on the props floor and the room (96 and 64 paths:
# props 2.35 / 2.86 %, room 4.1 / 4.9 %); radiosity gets 2.4 % at 64 rays
DEFAULT_SAMPLES = {"path": 128, "radiosity": 64}


@dataclass(frozen=True)
class BakeSettings:
    """Every setting of a bake (the manifest records them)."""

    texels_per_unit: float | None = None  # None: about 256^2 texels for the whole scene
    max_size: int = 2048
    padding: int = 2
    samples: int | None = None  # paths (radiosity: rays) per texel; None: DEFAULT_SAMPLES[method]
    bounces: int | None = None  # a cap on the path length; None: unbounded (Russian roulette)
    seed: int = 0
    threads: int | None = None
    max_memory: float | None = None  # bytes; None: 80 % of this machine's memory
    max_seconds: float | None = None  # refuse bakes estimated to take longer (None: no limit)
    method: str = "path"
    keep_uvs: bool = False
    leak_guard: bool = True
    clamp_world: bool = False  # negative world-map pixels -> 0 however many (reported); negligible
    # ones (envmap.NEGLIGIBLE_NEGATIVE) are set to 0 without it
    allow_external_files: bool = False  # let a .blend read images from outside its folder
    adaptive_error: float | None = None  # stop texels whose relative error is below this
    min_samples: int = 16  # samples every texel gets before adaptive sampling judges it
    dilate: int = 4  # rings of gutter texels filled after the bake
    solver: str = "jacobi"  # radiosity: jacobi | gauss-seidel | progressive
    tolerance: float = 1e-4  # radiosity: relative residual at which the solver stops
    memory_limit: float = 2e9  # radiosity: bytes for the transport; above it, matrix-free
    patch_size: int = 0  # radiosity: texel block side of a patch (0: automatic)
    guide_depth: int = 0  # path: vertices (from the texel) whose bounce may aim at bright surfaces; 0: off
    # (off by default: measured at equal samples it makes the room's and the props' bakes noisier
    #  and only the Cornell box's raw bake better, 20 % vs 24 % RMSE, 2.38 % vs 2.50 % denoised)
    denoise: bool = True  # OpenImageDenoise's lightmap filter, energy kept per chart; the raw bake is kept too
    light_selection: str = "local"  # local (by irradiance at the point) | power | uniform

    @property
    def max_bounces(self) -> int:
        """The path length the integrators run to: the user's cap, else MAX_BOUNCES (where
        Russian roulette has ended every path)."""
        return MAX_BOUNCES if self.bounces is None else int(self.bounces)

    def resolved(self) -> "BakeSettings":
        """These settings with the method's default filled in where ``samples`` is None."""
        if self.samples is not None:
            return self
        return dataclasses.replace(self, samples=DEFAULT_SAMPLES.get(self.method, 64))

    def check(self) -> "BakeSettings":
        def bad(name, msg, fix, code="E-SETTINGS"):
            raise SettingsError(msg, subject=name, fix=fix, code=code)

        if self.texels_per_unit is not None and not (np.isfinite(self.texels_per_unit)
                                                     and self.texels_per_unit > 0):
            bad("texels_per_unit", f"must be a positive number, got {self.texels_per_unit}",
                "use e.g. --texels-per-unit 32", "E-TEXEL-DENSITY")
        if not 1 <= int(self.samples) <= PATH_SAMPLES_MAX:
            bad("samples", f"must be between 1 and {PATH_SAMPLES_MAX}, got {self.samples}",
                "use e.g. --samples 64", "E-SAMPLES")
        if self.bounces is not None and not 0 <= int(self.bounces) <= MAX_BOUNCES:
            bad("bounces", f"must be between 0 and {MAX_BOUNCES}, got {self.bounces}",
                "omit it (unbounded, the default) or use e.g. --bounces 8", "E-BOUNCES")
        if not 16 <= int(self.max_size) <= 16384:
            bad("max_size", f"must be between 16 and 16384, got {self.max_size}",
                "use e.g. --max-size 2048", "E-ATLAS-SIZE")
        if self.adaptive_error is not None and not (np.isfinite(self.adaptive_error)
                                                    and 0 < self.adaptive_error < 1):
            bad("adaptive_error", f"must be between 0 and 1, got {self.adaptive_error}",
                "use e.g. --adaptive-error 0.02", "E-ADAPTIVE")
        if not 1 <= int(self.min_samples) <= PATH_SAMPLES_MAX:
            bad("min_samples", f"must be at least 1, got {self.min_samples}",
                "use e.g. --min-samples 16", "E-SAMPLES")
        for name in ("max_memory", "max_seconds"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                bad(name, f"must be a positive number, got {v}", f"omit --{name.replace('_', '-')}",
                    "E-SETTINGS")
        if self.threads is not None and int(self.threads) < 1:
            bad("threads", f"must be at least 1, got {self.threads}", "omit it to use all cores",
                "E-THREADS")
        if not 0 <= int(self.guide_depth) <= 16:
            bad("guide_depth", f"must be between 0 and 16, got {self.guide_depth}",
                "use e.g. --guide-depth 1 (0 turns guiding off)", "E-SETTINGS")
        from .lights import STRATEGIES

        if self.light_selection not in STRATEGIES:
            bad("light_selection", f"unknown light selection {self.light_selection!r}",
                f"use one of {', '.join(STRATEGIES)}", "E-SETTINGS")
        if self.method not in ("path", "radiosity"):
            bad("method", f"unknown method {self.method!r}", "use path or radiosity", "E-METHOD")
        if self.method == "radiosity":
            from .integrators.radiosity import RadiositySettings

            RadiositySettings.from_bake(self)  # raises SettingsError for bad radiosity settings
        return self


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
    out = [{"name": l.name, "kind": "light", "type": l.type} for l in scene.lights]
    used = set(np.unique(scene.tri_material).tolist())
    out += [{"name": m.name, "kind": "material"} for i, m in enumerate(scene.materials)
            if m.is_emissive and i in used]
    if not env.black:
        out.append({"name": "World", "kind": "world"})
    return out


def bake(source=None, *, out: str | Path | None = None, write: bool = True,
         progress: Callable[[str, float], None] | None = None,
         cancel: Callable[[], bool] | None = None, **settings) -> BakeResult:
    """Bake lightmaps.

    source:   .blend / .obj / .npz path or a Scene (None: the bundled Cornell box)
    out:      output folder (default ``baked/<input stem>/``); ``write=False`` writes nothing
    progress: ``progress(stage, fraction)`` callback; cancel: returns True to stop
    settings: fields of `BakeSettings`
    """
    from .accel import Accel
    from .charts import build_atlas
    from .envmap import Environment
    from .integrators.path import FastPathIntegrator, PathSettings, SurfacePoints
    from .lights import LightSampler
    from .raster import leak_guard, rasterize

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
    user_progress = progress or (lambda stage, frac: None)
    stage_start: dict[str, float] = {}

    def say(stage, frac):
        stage_start.setdefault(stage, time.perf_counter())
        user_progress(stage, frac)

    say("load", 0.0)
    scene = load_scene(source, check=False, allow_external_files=cfg.allow_external_files)
    from .envmap import clamp_negative_world

    # negligible negative world-map pixels are always repaired, material ones on request;
    # validate refuses what is left
    scene, note = clamp_negative_world(scene, force=cfg.clamp_world)
    repairs = [note] if note else []
    from .scene import validate

    scene = validate(scene)
    say("charts", 0.0)
    atlas = build_atlas(scene, texels_per_unit=cfg.texels_per_unit, max_size=cfg.max_size,
                        padding=cfg.padding, keep_uvs=cfg.keep_uvs)
    scene = scene.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    estimate = preflight(scene, atlas, cfg)
    accel = Accel(scene.positions, scene.triangles, threads=cfg.threads)
    try:
        env = Environment(scene)
        lights = LightSampler(scene, cfg.light_selection)
        warnings = list(repairs)
        if lights.empty and env.black:
            warnings.append("the scene has no light (no lights, emissive materials or world): "
                            "the lightmaps are black")
        integ = FastPathIntegrator(scene, accel, lights, env)
        say("texels", 0.0)
        texel_sets = [rasterize(scene, atlas, i) for i in range(atlas.count)]
        if cfg.leak_guard:
            texel_sets = [leak_guard(scene, accel, tx) for tx in texel_sets]
        total = sum(int(tx.valid.sum()) for tx in texel_sets) * cfg.samples
        done = [0]
        images, films, variances = [], [], []
        gains = []  # per atlas: how far the direct part's sample variance over-states its error
        rad = None
        if cfg.method == "radiosity":  # every atlas at once: light bounces between them
            from .integrators.radiosity import bake_radiosity

            rad = bake_radiosity(scene, atlas, accel, lights, env, integ, texel_sets, cfg, say, cancel)
            images, films = rad.images, rad.films
            variances = [None] * len(images)
        ps = PathSettings(samples=cfg.samples, bounces=cfg.max_bounces, seed=cfg.seed,
                          adaptive_error=cfg.adaptive_error, min_samples=cfg.min_samples)
        from .raster import TexelJitter

        jitter = TexelJitter(scene, atlas, accel.geo_normals, accel.extent)

        def texel_points(i, tx, every=False):
            """rows (N,), keys (N,) and points(t, jitter) -> SurfacePoints for atlas i's valid
            texels (every: all of them, the leak guard's invalid ones too)."""
            idx = np.arange(len(tx)) if every else np.flatnonzero(tx.valid)
            keys = (np.int64(i) << np.int64(32)) + tx.pixel[idx].astype(np.int64)

            def points(t, jit):
                rows = idx[t]
                pos, nrm, _ = jitter.points(tx, rows, jit)
                ng = tx.geo_normal[rows].astype(np.float64)
                return SurfacePoints(pos, nrm, ng, tx.triangle[rows].astype(np.int64))

            return idx, keys, points

        if rad is None and cfg.guide_depth > 0 and cfg.max_bounces > 0 and not lights.empty:
            say("guide", 0.0)
            integ.guide = _plan_guide(scene, atlas, integ, texel_sets, texel_points, cfg, cancel)
        for i, tx in enumerate(texel_sets if rad is None else ()):
            idx, keys, points = texel_points(i, tx)

            def tick(n):
                done[0] += n
                say("bake", done[0] / max(total, 1))

            say("bake", done[0] / max(total, 1))
            film = integ.render(len(idx), keys, points, ps, progress=tick, cancel=cancel,
                                split=cfg.denoise)
            if cfg.denoise:
                gains.append(_direct_gain(integ, film, keys, points, ps, cancel))
            images.append(_atlas_image(tx, film.mean(), cfg.dilate))
            films.append(film)
            variances.append(_atlas_image(tx, film.variance_of_mean()))
        raw = []
        if cfg.denoise:
            from .denoise import denoise_atlas, denoise_split

            say("denoise", 0.0)
            raw, images = images, []
            for i, (tx, img, var, f) in enumerate(zip(texel_sets, raw, variances, films)):
                if f.direct is None:  # radiosity
                    images.append(denoise_atlas(img, tx.valid_mask(), var, cfg.dilate))
                    continue
                d, ind, gain = f.direct, f.indirect, gains[i]
                images.append(denoise_split(
                    _atlas_image(tx, d.mean(), cfg.dilate), _atlas_image(tx, d.variance_of_mean() / gain),
                    _atlas_image(tx, ind.mean(), cfg.dilate), _atlas_image(tx, ind.variance_of_mean()),
                    tx.valid_mask(), cfg.dilate))
        say("post", 1.0)
        seconds = time.perf_counter() - t0
        marks = sorted(stage_start.items(), key=lambda kv: kv[1]) + [("end", time.perf_counter())]
        stage_seconds = {a: round(tb - ta, 3) for (a, ta), (_, tb) in zip(marks, marks[1:])}
        manifest = _manifest(source, scene, atlas, cfg, env, seconds, integ.rays + 0,
                             sum(int(t.valid.sum()) for t in texel_sets), warnings)
        manifest["stats"]["stage_seconds"] = stage_seconds
        manifest["stats"]["estimate"] = estimate
        manifest["stats"]["guide_cells"] = integ.guide.cells if integ.guide is not None else 0
        if gains:
            manifest["stats"]["direct_variance_gain"] = [round(g, 3) for g in gains]
        for a, var in zip(manifest["atlases"], variances):
            if var is not None:
                a["variance"] = f"variance_{a['index']:02d}.exr"
            if raw:
                a["raw"] = f"lightmap_{a['index']:02d}_raw.exr"
        if raw:
            from .denoise import describe

            manifest["denoiser"] = describe()
        if rad is not None:
            manifest["stats"].update(rays=rad.rays, **rad.stats)
            manifest["warnings"] = manifest["warnings"] + rad.warnings
            manifest["transport"] = "transport.npz" if rad.transport is not None else None
    finally:
        accel.close()
    result = BakeResult(out_dir if write else None, scene, atlas, images, manifest, texel_sets, films,
                        variances=variances, raw=raw)
    result.transport = rad.transport if rad is not None else None
    if write:
        say("write", 0.0)
        write_outputs(result, source)
        result.manifest["stats"]["seconds"] = round(time.perf_counter() - t0, 3)
    return result


SECONDS_PER_RAY = 8e-7  # one core, compiled kernels and Embree together (Cornell box, measured)


GAIN_CHECK_EVERY, GAIN_CHECK_MIN, GAIN_MAX = 16, 256, 64.0


def _direct_gain(integ, film, keys, points, ps, cancel) -> float:
    """How many times the direct part's sample variance over-states its squared error in this
    bake (>= 1). The samples are stratified (Sobol): for direct light (a few dimensions,
    discontinuous only at shadow edges) the error falls about as n^-0.75, not as the n^-0.5
    the sample variance assumes, by how much depends on the scene. One randomisation cannot
    tell its own error, so every 16th texel (at least 256 of them) gets a second direct-light
    estimate from an independent one (another seed, as many samples): E[(a - b)^2] = 2 e^2
    there. At 128 paths it reads 12 on the props floor (11 against a 4096-path bake), 7 on
    the HDRI courtyard, 6 in the room lit through a door. Costs about a sixteenth of a
    direct-light bake."""
    from .integrators.path import PathSettings

    n = len(keys)
    sub = np.arange(0, n, max(1, min(GAIN_CHECK_EVERY, n // GAIN_CHECK_MIN)))
    counts = film.direct.count[sub]
    check = np.zeros((len(sub), 3))
    for c in np.unique(counts):
        rows = np.flatnonzero(counts == c)
        settings = PathSettings(samples=int(c), bounces=0, seed=ps.seed + 0x5EED)
        f = integ.render(len(rows), keys[sub[rows]], lambda t, jit, r=rows: points(sub[r[t]], jit),
                         settings, cancel=cancel)
        check[rows] = f.mean()
    err2 = 0.5 * float(np.sum((film.direct.mean()[sub] - check) ** 2))
    var = float(np.sum(film.direct.variance_of_mean()[sub]))
    return float(np.clip(var / err2, 1.0, GAIN_MAX)) if err2 > 0 and var > 0 else 1.0


def _atlas_image(tx, values: np.ndarray, rings: int = 0) -> np.ndarray:
    """(H,W,3) float32 image of one atlas: values (V,3), one row per valid texel of ``tx`` in
    order, at their pixels; 0 elsewhere, or, with ``rings``, the gutters dilated that far."""
    from .post import dilate

    idx = np.flatnonzero(tx.valid)
    out = np.zeros((tx.height * tx.width, 3), np.float32)
    out[tx.pixel[idx]] = values
    out = out.reshape(tx.height, tx.width, 3)
    if rings:
        out, _ = dilate(out, tx.valid_mask(), rings)
    return out


def _plan_guide(scene, atlas, integ, texel_sets, texel_points, cfg, cancel):
    """A short direct-light pilot on every atlas -> the guide to its bright texels (or None).
    Every texel takes part: the leak guard's invalid ones are real surfaces too (the ceiling
    hidden above a light, the brightest of all)."""
    from .integrators.guide import PILOT_SAMPLES, build
    from .integrators.path import PathSettings

    pilot = PathSettings(samples=PILOT_SAMPLES, bounces=0, seed=cfg.seed + 7919)
    reflected = []
    for i, tx in enumerate(texel_sets):
        idx, keys, points = texel_points(i, tx, every=True)
        film = integ.render(len(idx), keys, points, pilot, cancel=cancel)
        albedo = integ.albedo(tx.triangle[idx], tx.bary[idx].astype(np.float64))
        reflected.append(albedo * film.mean())
    return build(scene, atlas, texel_sets, reflected, depth=cfg.guide_depth)


def _total_memory() -> float:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8e9


def preflight(scene: Scene, atlas, cfg: BakeSettings) -> dict:
    """Estimate the bake's peak memory (bytes) and time (seconds) before any ray is traced;
    refuse (SettingsError E-MEMORY / E-TIME) above the limits, naming the setting to change.

    Texels are bounded by the atlas area (covered texels are usually 50-80 % of it); per texel
    the raster data, the film and the per-texel sample shifts; per path in flight ~1 KB."""
    from .accel import default_threads
    from .integrators.path import ALL_LIGHTS_MAX, DIMS_PER_VERTEX, PATHS_PER_BATCH

    texels = float(sum(w * h for w, h in atlas.sizes))
    dims = 2 + DIMS_PER_VERTEX * (min(cfg.max_bounces, 16) + 1)
    threads = cfg.threads or default_threads()
    film = 56 * (3 if cfg.denoise else 1)  # a denoised bake keeps the direct and indirect parts too
    per_texel = 96 + film + 8 * dims + 24  # raster, film, sampler shift, image
    memory = (texels * per_texel + PATHS_PER_BATCH * 1024 * (threads + 1)
              + scene.num_triangles * 400 + 64e6)
    depth = 1 + min(cfg.max_bounces, 1.75)  # vertices per path: Russian roulette keeps them few
    # a shadow ray and a bounce per vertex; the first vertex samples every light (up to 8)
    extra = max(0, min(len(scene.lights), ALL_LIGHTS_MAX) - 1)
    rays = 0.73 * texels * cfg.samples * (2 * depth + extra)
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
        "emitters": _emitters(scene, env),
        "settings": {k: v for k, v in dataclasses.asdict(cfg).items()},
        "stats": {"seconds": round(seconds, 3), "rays": int(rays), "texels": int(texels),
                  "samples": int(cfg.samples)},
        "warnings": warnings,
    }


def write_outputs(result: BakeResult, source) -> None:
    """Write every output into a staging folder, then swap it in place of ``out_dir``."""
    from .io import preview, staged_directory, write_exr, write_json, write_png
    from .scene import save

    with staged_directory(result.out_dir) as stage:
        for a, img in zip(result.manifest["atlases"], result.lightmaps):
            write_exr(stage / a["file"], img)
            write_png(stage / a["preview"], preview(img))
        for a, var in zip(result.manifest["atlases"], result.variances):
            if "variance" in a:
                write_exr(stage / a["variance"], var)
        for a, img in zip(result.manifest["atlases"], result.raw):
            write_exr(stage / a["raw"], img)
        save(result.scene, stage / "scene.npz")
        if result.transport is not None:
            result.transport.save(stage / result.manifest["transport"])
        if result.manifest["blend"]:
            from .blender.writeback import write_lightmapped_blend

            write_lightmapped_blend(source, stage / result.manifest["blend"], result.scene,
                                    result.atlas.uvs, result.atlas.object_atlas)
        write_json(stage / "manifest.json", result.manifest)
