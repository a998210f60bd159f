"""Every method on the scenes where texel paths rarely find the light (issue 17), against
converged Cycles: not a test (minutes per scene on 2 cores; tests/test_hard_light.py checks
the scenes cheaply).

    python scripts/check_hard_light.py [--out DIR] [--methods all|path,light,...] [--json FILE]
                                       [--ref-spp N] [--ref-seconds S] [--camera-spp N]
                                       [--resolution N] [--references-only] [NAME ...]

The scenes are scripts/make_blend_files.py's HARD_LIGHT: a room lit only through a slit of
2, 5 or 10 cm beside a door from a corridor lamp (area or point light), a room lit round the
corner of an L-shaped passage (area or point light), a glass ball and a mirror on a floor
under a small area or point light. Each is baked at default settings, but for its texel
density (`TEXELS_PER_UNIT`: a few thousand texels, so that Cycles converges on 2 cores), with
every registered method but ``ao`` (`methods`: new ones are picked up as they are
registered), and compared with Cycles:

- **texel space**, by the validator (`baker.validate.texel_metrics`: bias = sum ratio - 1 and
  the relative RMSE with the reference's own noise removed, over the compared texels) against
  a Cycles Diffuse bake of ``K`` seeds of ``--ref-spp`` samples (seeds are added until
  ``--ref-seconds`` of Cycles time, at least 4, at most 64). Its own relative error is stated:
  ``ref_noise`` = RMS over the compared texels of (mean of the first half of the seeds -
  mean of the second half) / 2, relative to the mean, i.e. the RMS relative error per texel
  of the whole reference;
  ``rmse_resolution`` (`rmse_resolution`) is the smallest RMSE that subtraction resolves;
- **Cycles' time to the same error**: Cycles bakes at 16, 64 and 256 spp (fresh seeds, timed
  in the same process as the methods' bakes) and the reference's own seeds taken 1, 2 and K/2
  at a time (each against the seeds left out), scored with the same metric; a subset's time is
  time = a + b spp fitted through the fresh rungs (`retime`: the reference may have been
  computed in another run, under another load; its measured time is kept); the time
  at which Cycles reaches the method's RMSE is interpolated in log(time) against log(RMSE)
  between the two rungs that bracket it, or extrapolated beyond the ladder with RMSE ~
  1/sqrt(time) (``extrapolated``); speed-up = that time / the method's wall time (the whole
  ``baker.bake`` call, load to written files). A method's RMSE below the reference's
  resolution is shown as "< resolution", and Cycles' time to the resolution, a lower bound
  of its time to that error, gives a lower bound of the speed-up (``lower_bound``); the
  targets are then judged only where the bound settles them (``meets``: None otherwise);
- **camera space**: the scene's camera lit by the lightmaps (DiffCol x lightmap + Emit) against
  Cycles' full render (diffuse passes, the file's materials, denoised), mean CIEDE2000 through
  the scene's view transform (`baker.validate.camera_metrics`, as scripts/check_interiors.py).
  The reference is the mean of two denoised renders of ``--camera-spp / 2`` each; their own
  mean CIEDE2000 against each other is reported (``camera_self_delta_e``);
- **caustics** (the ``caustics_*`` scenes): the caustic texels are those where Cycles exceeds
  the path tracer (which cannot see a small light through glass or in a mirror) by more than
  20 % and 3 standard errors; ``caustic_ratio`` = a method's sum over them / Cycles' (1: all
  of the caustic; 0: none).

The issue's targets (`TARGETS`): |bias| <= 2 %, relative RMSE <= 5 %, >= 10x less time than
Cycles for the same error, mean CIEDE2000 <= 1.5, caustics where Cycles has them (here:
caustic ratio within 20 % of 1). The table says which method meets which on which scene.

References are cached under ``--out`` (default ``~/.cache/baker/hard_light``, or
``$BAKER_HARD_LIGHT_CACHE``; never the repository), keyed by the scene file, the atlas UVs,
the bounce limit and the samples per seed; a later run with a larger ``--ref-seconds`` adds
seeds to the cached ones. ``--references-only`` computes the references alone (one 1-sample
bake per scene for the atlas). The JSON (``--json``) holds per scene the reference and per
method a row in scripts/bench.py's format (``python scripts/bench.py --table-from FILE``
renders its markdown table) with this script's numbers under ``hard``.

Timings: a warm-up bake of every method on a tiny scene first, so that no method pays for
compiling the kernels (baker/jit.py recompiles after any edit of baker/); both bakers use
every core; on a shared machine the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from baker.blender.extract import quiet_stdout

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))  # make_blend_files, when imported

TEXELS_PER_UNIT = {"slit": 5.0, "corner": 5.0, "caustics": 18.0}  # by scene-name prefix
TARGETS = {"bias": 0.02, "rmse": 0.05, "speedup": 10.0, "delta_e": 1.5, "caustic": 0.2}
LADDER_SPP = (16, 64, 256)
REF_SEEDS_MIN, REF_SEEDS_MAX = 4, 64
CAUSTIC_EXCESS, CAUSTIC_SIGMAS = 0.2, 3.0
LABELS = {"slit_2cm_area": "slit 2 cm, area lamp", "slit_5cm_point": "slit 5 cm, point lamp",
          "slit_10cm_area": "slit 10 cm, area lamp", "corner_area": "round a corner, area lamp",
          "corner_point": "round a corner, point lamp", "caustics_area": "glass ball + mirror, area lamp",
          "caustics_point": "glass ball + mirror, point lamp"}


def log(msg: str) -> None:
    print(f"[hard-light {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)



def methods() -> list[str]:
    """Every registered integrator but ``ao`` (a different quantity), in registration order."""
    from baker.integrators import names

    return [n for n in names() if n != "ao"]


def scenes() -> dict:
    """{name: builder(out_path)} of the hard-light scenes (make_blend_files.HARD_LIGHT)."""
    import make_blend_files

    return dict(make_blend_files.HARD_LIGHT)


def texels_per_unit(name: str) -> float:
    return TEXELS_PER_UNIT[name.split("_")[0]]


def cache_root() -> Path:
    return Path(os.environ.get("BAKER_HARD_LIGHT_CACHE", Path.home() / ".cache" / "baker" / "hard_light"))


def scene_blend(name: str, out: Path) -> Path:
    """out/scenes/NAME.blend, built by make_blend_files when absent."""
    blend = Path(out) / "scenes" / f"{name}.blend"
    if not blend.is_file():
        with quiet_stdout():
            scenes()[name](blend)
    return blend


def bake(blend: Path, out_dir: Path, method: str, name: str, **settings) -> dict:
    """One ``baker.bake`` at default settings but the scene's density; wall time and the
    manifest's stats, or ``error`` (the exception's text) when the method fails."""
    import baker

    settings = {"method": method, "texels_per_unit": texels_per_unit(name), **settings}
    t0 = time.perf_counter()
    try:
        with quiet_stdout():
            res = baker.bake(blend, out=out_dir, **settings)
    except Exception as e:  # a method under construction: report it, go on with the others
        return {"method": method, "error": f"{type(e).__name__}: {e}"[:500]}
    wall = time.perf_counter() - t0
    st = res.manifest["stats"]
    return {"method": method, "wall_s": wall, "texels": int(st["texels"]), "rays": int(st.get("rays", 0)),
            "samples": int(st.get("samples", 0)), "stage_s": st.get("stage_seconds") or {},
            "denoised": bool(res.manifest["settings"].get("denoise")), "dir": str(out_dir),
            "uvs_sha": hashlib.sha256(np.ascontiguousarray(res.atlas.uvs, np.float32).tobytes()).hexdigest()[:16],
            "choice": res.manifest.get("method") if isinstance(res.manifest.get("method"), dict) else None}


def warm_up(methods_: list[str], work: Path) -> None:
    """Bake a tiny closed scene once per method (1 sample, no denoiser), so that compiling the
    kernels is not in any timed bake."""
    blend = scene_blend("slit_10cm_area", work)
    for m in methods_:
        t0 = time.perf_counter()
        r = bake(blend, work / f"warm_{m}", m, "slit_10cm_area", samples=1, denoise=False)
        log(f"warm-up {m}: {time.perf_counter() - t0:.1f} s" + (f" ({r['error']})" if "error" in r else ""))


# ----------------------------------------------------------------------------- Cycles

def _cycles_bake(bk, spp: int, seed: int, threads) -> tuple[np.ndarray, float]:
    """One Cycles Diffuse bake of a loaded bake's atlases: ((A, H, W, 3) stacked, seconds)."""
    from baker.blender.cycles import bake_diffuse
    from baker.validate import UNBOUNDED_BOUNCES

    atlas_of = {o["name"]: int(o["atlas"]) for o in bk.manifest["objects"]}
    t0 = time.perf_counter()
    with quiet_stdout():
        imgs = bake_diffuse(bk.blend, list(bk.atlas.sizes), atlas_of_object=atlas_of, samples=spp,
                            seed=seed, threads=threads, max_bounces=UNBOUNDED_BOUNCES)
    return np.stack(imgs).astype(np.float32), time.perf_counter() - t0


def reference_file(out: Path, name: str, blend: Path, bk, spp: int) -> Path:
    from baker.validate import UNBOUNDED_BOUNCES

    h = hashlib.sha256(Path(blend).read_bytes())
    h.update(np.ascontiguousarray(bk.atlas.uvs, np.float32).tobytes())
    h.update(f"{bk.atlas.sizes}|{UNBOUNDED_BOUNCES}|{spp}".encode())
    return Path(out) / "refs" / f"{name}-{h.hexdigest()[:16]}.npz"


def texel_reference(bk, path: Path, spp: int, budget_s: float, threads) -> dict:
    """The cached reference at ``path``, with seeds added until ``budget_s`` seconds of Cycles
    (REF_SEEDS_MIN..REF_SEEDS_MAX seeds): {"seeds": (K, A, H, W, 3) float32, "seconds": [K]}."""
    seeds, secs = [], []
    if path.is_file():
        with np.load(path) as z:
            seeds, secs = list(z["seeds"]), [float(s) for s in z["seconds"]]
    added = 0
    while len(seeds) < REF_SEEDS_MAX and (len(seeds) < REF_SEEDS_MIN or sum(secs) < budget_s):
        img, dt = _cycles_bake(bk, spp, 1000 + len(seeds), threads)
        seeds.append(img)
        secs.append(dt)
        added += 1
        log(f"  reference seed {len(seeds)} ({spp} spp): {dt:.1f} s, {sum(secs):.0f} s in all")
        if added % 4 == 0 or len(seeds) >= REF_SEEDS_MIN:
            _save_npz(path, seeds=np.stack(seeds), seconds=np.array(secs))
    if added:
        _save_npz(path, seeds=np.stack(seeds), seconds=np.array(secs))
    return {"seeds": np.stack(seeds), "seconds": secs}


def _save_npz(path: Path, **arrays) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def camera_reference(bk, path: Path, spp: int, resolution: int, threads) -> dict:
    """Two denoised Cycles renders of ``spp // 2`` each, cached: {"images": {camera: (2, H, W, 3)},
    "seconds": s}."""
    from baker.blender.render import render_cameras
    from baker.validate import UNBOUNDED_BOUNCES

    if path.is_file():
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            return {"images": {c: z[f"camera_{i}"] for i, c in enumerate(meta["cameras"])},
                    "seconds": meta["seconds"]}
    t0 = time.perf_counter()
    runs = [render_cameras(bk.blend, "diffuse", resolution=resolution, samples=max(1, spp // 2), seed=7 + k,
                           bounces=UNBOUNDED_BOUNCES, threads=threads, denoise=True) for k in range(2)]
    secs = time.perf_counter() - t0
    images = {c: np.stack([r[c] for r in runs]).astype(np.float32) for c in runs[0]}
    meta = {"cameras": list(images), "seconds": secs}
    _save_npz(path, meta=np.array(json.dumps(meta)), **{f"camera_{i}": images[c] for i, c in enumerate(images)})
    return {"images": images, "seconds": secs}


def _reference(seeds: np.ndarray, key: dict):
    from baker.validate import Reference

    return Reference([seeds[:, i] for i in range(seeds.shape[1])], {}, dict(key, spp_per_seed=key["spp"]))


def texel_error(bk, images: np.ndarray, ref) -> dict:
    """The validator's atlas numbers of lightmaps ``images`` (A, H, W, 3) against ``ref``:
    {"bias", "rmse", "bias_stderr", "z_pass", "texels"} (the first atlas; these scenes have one)."""
    from baker.validate import texel_metrics

    b = replace(bk, lightmaps=list(images), raw=[None] * len(images), variances=[None] * len(images))
    a = texel_metrics(b, ref)["atlases"][0]
    return {k: a.get(k) for k in ("bias", "rmse", "bias_stderr", "z_pass", "texels")}


def ladder(bk, ref_seeds: dict, spp: int, threads) -> list[dict]:
    """Cycles' error against time: fresh bakes at LADDER_SPP against the whole reference, then
    the reference's own seeds 1, 2 and K/2 at a time against the rest."""
    seeds, secs = ref_seeds["seeds"], ref_seeds["seconds"]
    K = len(seeds)
    whole = _reference(seeds, {"spp": spp})
    rungs = []
    for n in LADDER_SPP:
        if n >= spp:
            continue
        img, dt = _cycles_bake(bk, n, 5000 + n, threads)
        rungs.append({"spp": n, "seconds": dt, **texel_error(bk, img, whole)})
    for m in sorted({1, 2, K // 2}):
        if m < 1 or K - m < 2:
            continue
        rest = _reference(seeds[m:], {"spp": spp})
        rungs.append({"spp": m * spp, "seconds": float(sum(secs[:m])), "held_out_seeds": K - m,
                      **texel_error(bk, seeds[:m].mean(axis=0), rest)})
    return retime(rungs)


def retime(rungs: list[dict]) -> list[dict]:
    """Give the reference's seed subsets the time of Cycles in this process: time = a + b spp
    fitted (least squares) through the fresh rungs, which are timed here, beside the methods'
    bakes (the reference's seeds may have been timed in another run, under another load: their
    own time is kept as ``measured_seconds``). Sorted by time."""
    fresh = [r for r in rungs if "held_out_seeds" not in r]
    if len(fresh) >= 2:
        n = np.array([r["spp"] for r in fresh], float)
        t = np.array([r["seconds"] for r in fresh], float)
        b, a = np.polyfit(n, t, 1)
        for r in rungs:
            if "held_out_seeds" in r:
                r.setdefault("measured_seconds", r["seconds"])
                r["seconds"] = float(max(a + b * r["spp"], 1e-3))
    return sorted(rungs, key=lambda r: r["seconds"])


def time_to_error(rungs: list[dict], rmse: float) -> dict:
    """Cycles seconds to reach ``rmse``: log-log interpolation between the bracketing rungs,
    else RMSE ~ time^-1/2 from the nearest rung (``extrapolated``)."""
    pts = [(r["seconds"], r["rmse"]) for r in rungs if r.get("rmse") and r["rmse"] > 0]
    if not pts or not rmse or rmse <= 0 or not math.isfinite(rmse):
        return {"seconds": None}
    for (t0, e0), (t1, e1) in zip(pts, pts[1:]):
        if (e0 - rmse) * (e1 - rmse) <= 0 and e0 != e1:
            f = (math.log(rmse) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return {"seconds": math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0))), "extrapolated": False}
    t, e = min(pts, key=lambda p: abs(math.log(p[1] / rmse)))
    return {"seconds": t * (e / rmse) ** 2, "extrapolated": True}


def score(rungs: list[dict], rmse: float | None, resolution: float, wall_s: float) -> dict:
    """Cycles' seconds to a method's ``rmse`` and the speed-up. Below the reference's
    ``resolution`` the RMSE is not told apart from 0: Cycles' time to the resolution is then
    a lower bound of its time to the method's error, and so is the speed-up (``lower_bound``)."""
    below = rmse is not None and rmse < resolution
    tte = time_to_error(rungs, resolution if below else rmse)
    return {"rmse_resolution": resolution, "lower_bound": bool(below), "cycles_seconds": tte["seconds"],
            "extrapolated": tte.get("extrapolated"),
            "speedup": tte["seconds"] / wall_s if tte["seconds"] else None}


def rescore(results: list[dict], out: Path) -> None:
    """Recompute ``rmse_resolution`` (from the cached reference, on the compared texels of a
    1-sample bake's atlas), the Cycles times, speed-ups and targets of an earlier run's
    ``results`` in place (for runs from before the resolution and `retime` were recorded)."""
    from baker.color import LUMA
    from baker.validate import compared_texels, load_bake

    with tempfile.TemporaryDirectory(prefix="hard-light-rescore-") as tmp:
        for res in results:
            name, ri = res["scene"], res.get("reference")
            if not ri:
                continue
            blend = scene_blend(name, out)
            r = bake(blend, Path(tmp) / name, "path", name, samples=1, denoise=False)
            bk = load_bake(r["dir"])
            with np.load(ri["file"]) as z:
                seeds = z["seeds"][: ri["seeds"]]
            tx = bk.texels[0]
            pix = tx.pixel[compared_texels(bk.scene, tx)]
            lum = seeds[:, 0].reshape(len(seeds), -1, 3)[:, pix].astype(np.float64) @ LUMA
            ri["rmse_resolution"] = rmse_resolution(lum)
            ri["ladder"] = retime(ri["ladder"])
            for row in res["rows"]:
                h = row.get("hard")
                if not h:
                    continue
                h.update(score(ri["ladder"], h["rmse"], ri["rmse_resolution"], row["baker"]["wall_s"]))
                h["meets"] = meets(h)
                row["speedup"] = h["speedup"]
                row["cycles"]["seconds_needed"] = h["cycles_seconds"]


# ----------------------------------------------------------------------------- one scene

def evaluate_scene(name: str, methods_: list[str], out: Path, work: Path, *, ref_spp: int = 1024,
                   ref_seconds: float = 300.0, camera_spp: int = 512, resolution: int = 256,
                   threads=None, cameras: bool = True) -> dict:
    """Bake ``name`` with every method of ``methods_`` into ``work``, compare with the cached
    (or computed) Cycles references under ``out``; {"scene", "reference", "rows"}, rows in
    scripts/bench.py's format (``scene``, ``method``, ``baker``, ``cycles``, ``speedup``) with
    this script's numbers under ``hard``."""
    from baker.blender.render import render_cameras, view_settings
    from baker.validate import camera_metrics, load_bake

    blend = scene_blend(name, out)
    bakes = []
    for m in methods_:
        log(f"{name}: bake --method {m}")
        r = bake(blend, work / name / m, m, name)
        log(f"  {r['wall_s']:.1f} s" if "error" not in r else f"  failed: {r['error']}")
        bakes.append(r)
    ok = [b for b in bakes if "error" not in b]
    if not ok:
        return {"scene": name, "rows": [_row(name, b, None, None) for b in bakes]}
    first = load_bake(ok[0]["dir"])
    rfile = reference_file(out, name, blend, first, ref_spp)
    ref_seeds = texel_reference(first, rfile, ref_spp, ref_seconds, threads)
    seeds = ref_seeds["seeds"]
    K = len(seeds)
    ref = _reference(seeds, {"spp": ref_spp})
    from baker.color import LUMA
    from baker.validate import compared_texels

    tx = first.texels[0]
    mask = compared_texels(first.scene, tx)
    pix = tx.pixel[mask]
    lum = seeds[:, 0].reshape(K, -1, 3)[:, pix].astype(np.float64) @ LUMA  # (K, M)
    half_a, half_b = lum[: K // 2].mean(0), lum[K // 2:].mean(0)
    ref_info = {"seeds": K, "spp_per_seed": ref_spp, "seconds": float(sum(ref_seeds["seconds"])),
                "compared_texels": int(mask.sum()), "mean": float(lum.mean()),
                "ref_noise": float(np.sqrt(np.mean((half_a - half_b) ** 2)) / 2 / lum.mean()),
                "ref_noise_from_seeds": float(np.sqrt(np.mean(lum.var(0, ddof=1) / K)) / lum.mean()),
                "rmse_resolution": rmse_resolution(lum), "file": str(rfile)}
    log(f"  reference {K} x {ref_spp} spp ({ref_info['seconds']:.0f} s): own relative error "
        f"{100 * ref_info['ref_noise']:.2f} % per texel")
    rungs = ladder(first, ref_seeds, ref_spp, threads)
    ref_info["ladder"] = rungs
    cam = None
    if cameras:
        cam = camera_reference(first, rfile.with_name(rfile.stem + f"-camera-{camera_spp}-{resolution}.npz"),
                               camera_spp, resolution, threads)
        vs = view_settings(first.blend)
        ref_info["camera_self_delta_e"] = {c: camera_metrics(im[0], im[1], vs)["delta_e"]
                                           for c, im in cam["images"].items()}
        ref_info["camera_seconds"] = cam["seconds"]
    path_img = None
    rows = []
    for b in bakes:
        if "error" in b:
            rows.append(_row(name, b, None, None))
            continue
        bk = load_bake(b["dir"])
        if not np.array_equal(bk.atlas.uvs, first.atlas.uvs):
            rows.append(_row(name, dict(b, error="a different atlas from the first method's"), None, None))
            continue
        err = texel_error(bk, np.stack(bk.lightmaps), ref)
        hard = dict(err, **score(rungs, err["rmse"], ref_info["rmse_resolution"], b["wall_s"]))
        if cam is not None:
            lit = render_cameras(bk.blend, "lightmapped", lightmaps=[Path(b["dir"]) / a["file"]
                                                                       for a in bk.manifest["atlases"]],
                                 resolution=resolution, samples=16, seed=7, threads=threads)
            cams = {c: camera_metrics(im.mean(axis=0), lit[c], vs) for c, im in cam["images"].items()}
            hard["cameras"] = cams
            hard["delta_e"] = max(c["delta_e"] for c in cams.values())
        if b["method"] == "path":
            path_img = bk
        rows.append(_row(name, b, hard, ref_info))
    if name.startswith("caustics") and path_img is not None:
        _caustics(rows, path_img, seeds, mask, pix)
    for r in rows:
        if r.get("hard"):
            r["hard"]["meets"] = meets(r["hard"])
    return {"scene": name, "reference": ref_info, "rows": rows}


def rmse_resolution(lum: np.ndarray) -> float:
    """The smallest relative RMSE the reference resolves (two standard errors): the
    noise-corrected RMSE subtracts the mean of the reference's texel variances of the mean,
    itself estimated from ``lum`` (K seeds, M texels, luminance) with standard error
    sd(s2 / K) / sqrt(M) over the texels; an RMSE below sqrt(2 x that) / mean is not told
    apart from 0."""
    K, M = lum.shape
    v = lum.var(0, ddof=1) / K
    return float(np.sqrt(2 * v.std(ddof=1) / np.sqrt(M)) / lum.mean())


def _caustics(rows, path_bake, seeds, mask, pix) -> None:
    """Each row's ``caustic_ratio`` over the caustic texels (Cycles above the path tracer by
    CAUSTIC_EXCESS and CAUSTIC_SIGMAS standard errors)."""
    from baker.color import LUMA

    K = len(seeds)
    lum = seeds[:, 0].reshape(K, -1, 3)[:, pix].astype(np.float64) @ LUMA
    c, var_c = lum.mean(0), lum.var(0, ddof=1) / K
    p = path_bake.lightmaps[0].reshape(-1, 3)[pix].astype(np.float64) @ LUMA
    var_p = 0.0
    if path_bake.variances[0] is not None:
        var_p = path_bake.variances[0].reshape(-1, 3)[pix].astype(np.float64) @ LUMA ** 2
    region = (c - p > CAUSTIC_EXCESS * c) & (c - p > CAUSTIC_SIGMAS * np.sqrt(var_c + var_p))
    for r in rows:
        h = r.get("hard")
        if not h:
            continue
        h["caustic_texels"] = int(region.sum())
        if region.any():
            from baker.validate import load_bake

            bk = load_bake(r["baker"]["dir"])
            x = bk.lightmaps[0].reshape(-1, 3)[pix].astype(np.float64) @ LUMA
            h["caustic_ratio"] = float(x[region].sum() / c[region].sum())


def meets(h: dict) -> dict:
    """Which of TARGETS the numbers ``h`` meet (None: not measured)."""
    def ok(v, f):
        return None if v is None else bool(f(v))

    out = {"bias": ok(h.get("bias"), lambda v: abs(v) <= TARGETS["bias"]),
           "rmse": ok(h.get("rmse"), lambda v: v <= TARGETS["rmse"]),
           "speedup": ok(h.get("speedup"), lambda v: v >= TARGETS["speedup"]),
           "delta_e": ok(h.get("delta_e"), lambda v: v <= TARGETS["delta_e"])}
    if h.get("lower_bound"):  # RMSE below the reference's resolution, speed-up a lower bound
        out["rmse"] = True if h["rmse_resolution"] <= TARGETS["rmse"] else None
        out["speedup"] = True if out["speedup"] else None
    if "caustic_ratio" in h:
        out["caustic"] = ok(h["caustic_ratio"], lambda v: abs(v - 1) <= TARGETS["caustic"])
    return out


def _row(name: str, b: dict, hard: dict | None, ref_info: dict | None) -> dict:
    """A row in scripts/bench.py's format."""
    row = {"scene": name, "method": b["method"], "baker": {k: v for k, v in b.items() if k != "method"}}
    if "error" in b:
        row["error"] = b["error"]
        row["baker"].setdefault("wall_s", None)
        return row
    row["hard"] = hard
    if hard is not None:
        row["cycles"] = {"baker": {"rmse": hard["rmse"], "bias": hard["bias"]},
                         "seconds_needed": hard["cycles_seconds"],
                         "reference": f"{ref_info['seeds']} x {ref_info['spp_per_seed']} spp",
                         "ref_noise_rel": ref_info["ref_noise"]}
        row["speedup"] = hard["speedup"]
    return row


# ----------------------------------------------------------------------------- table

def _pct(v, digits=1):
    return "-" if v is None else f"{100 * v:.{digits}f}"


def table(results: list[dict]) -> str:
    head = ("scene", "method", "baker s", "bias %", "rRMSE %", "Cycles s", "speedup", "dE", "caustic",
            "ref noise %", "ref res %", "ref dE", "meets")
    lines = []
    for res in results:
        ri = res.get("reference") or {}
        for r in res["rows"]:
            if "error" in r:
                lines.append((res["scene"], r["method"], *["-"] * (len(head) - 3), "error: " + r["error"][:60]))
                continue
            h = r["hard"] or {}
            m = h.get("meets") or {}
            sp, lb = h.get("speedup"), ">=" if h.get("lower_bound") else ""
            cam_self = ri.get("camera_self_delta_e") or {}
            lines.append((
                res["scene"], r["method"], f"{r['baker']['wall_s']:.1f}", _pct(h.get("bias"), 1),
                ("<" + _pct(h["rmse_resolution"], 1)) if h.get("lower_bound") else _pct(h.get("rmse"), 1),
                "-" if h.get("cycles_seconds") is None
                else lb + f"{h['cycles_seconds']:.0f}" + ("*" if h.get("extrapolated") else ""),
                "-" if sp is None else f"{lb}{sp:.1f}x", "-" if h.get("delta_e") is None else f"{h['delta_e']:.2f}",
                "-" if "caustic_ratio" not in h else f"{h['caustic_ratio']:.2f}",
                _pct(ri.get("ref_noise"), 1), _pct(ri.get("rmse_resolution"), 1),
                f"{max(cam_self.values()):.2f}" if cam_self else "-",
                " ".join(k for k, v in m.items() if v) or "none"))
    widths = [max(len(h), *(len(x[i]) for x in lines)) if lines else len(h) for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, widths))]
    out += ["  ".join(v.ljust(w) for v, w in zip(x, widths)) for x in lines]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="scenes (default: all of make_blend_files.HARD_LIGHT)")
    ap.add_argument("--out", type=Path, default=None, help="cache of scenes and references "
                    "(default $BAKER_HARD_LIGHT_CACHE or ~/.cache/baker/hard_light)")
    ap.add_argument("--methods", default="all", help="comma-separated, or all (every registered but ao)")
    ap.add_argument("--ref-spp", type=int, default=1024, help="Cycles samples per reference seed")
    ap.add_argument("--ref-seconds", type=float, default=300.0, help="Cycles seconds per reference (more seeds)")
    ap.add_argument("--camera-spp", type=int, default=512, help="camera reference samples (2 renders)")
    ap.add_argument("--resolution", type=int, default=256, help="camera image size")
    ap.add_argument("--no-cameras", action="store_true")
    ap.add_argument("--no-warmup", action="store_true")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--references-only", action="store_true",
                    help="compute (or extend) the references, bake nothing else")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--rescore", type=Path, default=None, metavar="JSON",
                    help="bake nothing new: recompute an earlier run's Cycles times and targets with "
                         "the references' RMSE resolution (`rescore`), rewrite it (or --json) and print it")
    args = ap.parse_args(argv)
    out = args.out or cache_root()
    if args.rescore:
        data = json.loads(args.rescore.read_text())
        rescore(data["results"], out)
        data["scenes"] = [r for res in data["results"] for r in res["rows"]]
        (args.json or args.rescore).write_text(json.dumps(data, indent=1, default=float))
        print(table(data["results"]))
        return 0
    names = args.names or list(scenes())
    for n in names:
        if n not in scenes():
            ap.error(f"unknown scene {n!r}: choose from {', '.join(scenes())}")
    ms = methods() if args.methods == "all" else [m.strip() for m in args.methods.split(",") if m.strip()]
    load0 = os.getloadavg()
    results = []
    with tempfile.TemporaryDirectory(prefix="hard-light-") as tmp:
        work = Path(tmp)
        if args.references_only:
            from baker.validate import load_bake

            for n in names:
                blend = scene_blend(n, out)
                r = bake(blend, work / n, "path", n, samples=1, denoise=False)
                bk = load_bake(r["dir"])
                texel_reference(bk, reference_file(out, n, blend, bk, args.ref_spp), args.ref_spp,
                                args.ref_seconds, args.threads)
                if not args.no_cameras:
                    rf = reference_file(out, n, blend, bk, args.ref_spp)
                    camera_reference(bk, rf.with_name(rf.stem + f"-camera-{args.camera_spp}-{args.resolution}.npz"),
                                     args.camera_spp, args.resolution, args.threads)
                log(f"{n}: reference ready")
            return 0
        if not args.no_warmup:
            warm_up(ms, work)
        for n in names:
            results.append(evaluate_scene(n, ms, out, work, ref_spp=args.ref_spp, ref_seconds=args.ref_seconds,
                                          camera_spp=args.camera_spp, resolution=args.resolution,
                                          threads=args.threads, cameras=not args.no_cameras))
            if args.json:  # after every scene: a stopped run keeps what it measured
                _write(args.json, results, load0, ms)
    print(table(results))
    load1 = os.getloadavg()
    print(f"methods {', '.join(ms)}; load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end "
          f"on {os.cpu_count()} CPUs; uptime {_uptime()}; Cycles s: * = extrapolated beyond the ladder; "
          f"targets |bias| <= {100 * TARGETS['bias']:.0f} %, rRMSE <= {100 * TARGETS['rmse']:.0f} %, "
          f"speedup >= {TARGETS['speedup']:.0f}x, dE <= {TARGETS['delta_e']}, caustic ratio 1 +- {TARGETS['caustic']}")
    if args.json:
        _write(args.json, results, load0, ms)
    return 0


def _uptime() -> str:
    import subprocess

    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "?"


def _write(path: Path, results, load0, ms) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [r for res in results for r in res["rows"]]
    data = {"info": {"loadavg_start": load0, "loadavg_now": os.getloadavg(), "uptime": _uptime(),
                     "methods": ms, "cpus": os.cpu_count(), "targets": TARGETS},
            "results": results, "scenes": rows}
    path.write_text(json.dumps(data, indent=1, default=float))


if __name__ == "__main__":
    sys.exit(main())
