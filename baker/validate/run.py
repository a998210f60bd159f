"""`validate`: one validation from the bake folder to the report (load the bake, find or
compute the references, the metrics, the camera renders, the verdict, the report)."""

from __future__ import annotations

import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Callable

from .bake import load_bake
from .defaults import (DEFAULT_SPP, FAIL_RMSE, FAIL_RMSE_DENOISED, RESOLUTION, SEEDS, TIME_BUDGET,
                       Thresholds)
from .images import delta_e_map, flip_map
from .reference import (REFERENCE_UNBOUNDED_FILE, TRUNCATION_SEEDS, UNBOUNDED_BOUNCES, Reference,
                        _cached_reference, bounce_cap, compute_reference, reference_key)
from .report import REPORT_FORMAT, Report, verdict, write_report
from .stats import _summary, texel_metrics, truncation_gap

LIGHTMAPPED_SPP = 16  # camera render of the lightmapped scene: emission only, anti-aliasing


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
    from ..blender.render import render_cameras, view_settings
    from ..tonemap import display

    t0 = time.perf_counter()
    th = thresholds or Thresholds()
    say = progress or (lambda stage, frac: None)
    out_dir = Path(out_dir)
    report_dir = Path(report_dir) if report_dir is not None else out_dir / "validation"
    if spp < SEEDS:
        from ..errors import SettingsError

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

