"""Camera-view check of the interior scenes (scripts/make_blend_files.py INTERIORS) against
converged Cycles: bake each at default settings, render its camera lit by the lightmaps and
with Cycles' full global illumination, and print the camera-view bias, the mean CIEDE2000 and
the low-frequency error (blotches). Not a test (minutes per scene on 2 cores); the tests in
tests/test_interiors.py check the same numbers at lower cost.

    python scripts/check_interiors.py [--spp 1024] [--resolution 320] [--out DIR]
                                      [--set samples=512 ...] [NAME ...]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


REPO = Path(__file__).resolve().parents[1]


def check(name: str, blend: Path, out: Path, spp: int, resolution: int, **settings) -> dict:
    """Bake ``blend`` into out/name with ``settings`` (else defaults) and compare its camera
    views with converged Cycles' (cached as out/name_ref_SPP_RES.npz: the reference depends on
    the scene only), and so Cycles' own render given the bake's time (denoised)."""
    import baker
    from baker.blender.render import render_cameras, view_settings
    from baker.tonemap import display
    from baker.validate import camera_metrics
    from baker.settings import MAX_BOUNCES

    t0 = time.perf_counter()
    res = baker.bake(blend, out=out / name, **settings)
    t_bake = time.perf_counter() - t0
    lm_blend = out / name / "lightmapped.blend"
    lm = [out / name / a["file"] for a in res.manifest["atlases"]]
    cache = out / f"{name}_ref_{spp}_{resolution}.npz"
    t0 = time.perf_counter()
    if cache.exists():
        with np.load(cache) as z:
            ref = {k: z[k] for k in z.files}
    else:
        ref = render_cameras(lm_blend, "diffuse", resolution=resolution, samples=spp, seed=7,
                             bounces=MAX_BOUNCES, denoise=True)
        np.savez(cache, **ref)
    t_ref = time.perf_counter() - t0
    lit = render_cameras(lm_blend, "lightmapped", lightmaps=lm, resolution=resolution, samples=16, seed=7)
    # Cycles given the bake's time (its samples scaled from a timed 16-spp render), denoised
    t0 = time.perf_counter()
    render_cameras(lm_blend, "diffuse", resolution=resolution, samples=16, seed=11,
                   bounces=MAX_BOUNCES, denoise=True)
    per_spp = (time.perf_counter() - t0) / 16
    eq_spp = max(1, int(t_bake / per_spp))
    eq = render_cameras(lm_blend, "diffuse", resolution=resolution, samples=eq_spp, seed=11,
                        bounces=MAX_BOUNCES, denoise=True)
    vs = view_settings(lm_blend)
    rows = {}
    from PIL import Image

    tag = "_".join(f"{k}{v}" for k, v in settings.items())
    for cam, r in ref.items():
        rows[cam] = camera_metrics(r, lit[cam], vs)
        rows[cam]["cycles_equal_time"] = dict(camera_metrics(r, eq[cam], vs), spp=eq_spp)
        pic = np.concatenate([display(r, vs), display(lit[cam], vs)], axis=1)
        Image.fromarray((np.clip(pic, 0, 1) * 255 + 0.5).astype(np.uint8)).save(
            out / f"{name}_{cam}{'_' + tag if tag else ''}.png")
    return {"scene": name, "settings": settings, "bake_s": round(t_bake, 1),
            "cycles_camera_s": round(t_ref, 1), "cameras": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--resolution", type=int, default=320)
    ap.add_argument("--out", type=Path, default=Path("baked/interiors"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a bake setting (e.g. samples=512), repeatable")
    args = ap.parse_args()
    settings = {k: json.loads(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    from make_blend_files import INTERIORS as scenes  # scripts/ is this script's path
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.names or scenes:
        blend = args.out / f"{name}.blend"
        if not blend.exists():
            scenes[name](blend)
        print(json.dumps(check(name, blend, args.out, args.spp, args.resolution, **settings)),
              flush=True)


if __name__ == "__main__":
    main()
