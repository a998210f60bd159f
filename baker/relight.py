"""``baker relight``: new strengths for lights, emissive materials or the world of a radiosity
bake, without tracing a ray.

    baker relight OUTDIR --emitter NAME=SCALE [--emitter NAME=SCALE ...] [--out DIR]

The light is linear in the emitter strengths, and a bake stores each emitter's solution
(transport.npz, see baker/integrators/radiosity/transport.py), so new strengths are a weighted
sum of them: no ray, no solve (a transport without them, written by an older baker, is
solved again from its form factors). The gutters are dilated and the atlas denoised as the bake did;
where every strength changes by one factor c (one emitter, always) the lightmaps are the folder's
own times c instead (`_uniform_ratio`): what that finishing gives, without running the denoiser.

- NAME is a name from the manifest's ``emitters`` list (a light, an emissive material, or
  ``World``); SCALE (>= 0) multiplies that emitter's strength *at bake time*: relighting twice
  with ``light=2`` gives twice the baked light, not four times. Emitters not named keep the
  scale the folder already has (``manifest["relight"]["scales"]``, 1 after a bake).
- Without ``--out`` the folder is replaced in place, atomically (a staging folder beside it is
  swapped in whole; a failure leaves it exactly as it was). With ``--out DIR`` a new folder in
  the same format is written and OUTDIR is untouched. Unchanged files (scene.npz,
  lightmapped.blend, transport.npz) are hard-linked when possible, else copied.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from pathlib import Path

# numpy and the transport load inside `relight`: every ``baker`` run imports this module to
# build its parser (`add_cli`)
from .errors import InputError, SettingsError


def parse_emitters(items: list[str]) -> dict[str, float]:
    out = {}
    for it in items or []:
        name, sep, val = it.rpartition("=")
        try:
            scale = float(val)
        except ValueError:
            scale = float("nan")
        if not sep or not name or not math.isfinite(scale) or scale < 0:
            raise SettingsError(f"bad --emitter {it!r}", subject="relight",
                                fix="use NAME=SCALE with a scale >= 0, e.g. --emitter Light=2",
                                code="E-RELIGHT-EMITTER")
        out[name] = scale
    return out


def _prepare_preview(view: dict | None):
    """A started thread that builds the previews' OpenColorIO processor for the bake's view
    (cached in `baker.tonemap`), or None: it runs while the denoiser does, which releases the
    interpreter, so its tenth of a second is not added to the relight."""
    if not view:
        return None
    import threading

    import numpy as np

    from .tonemap import preview as view_preview

    th = threading.Thread(target=view_preview, args=(np.zeros((1, 1, 3), np.float32), view), daemon=True)
    th.start()
    return th


def relight(folder, scales: dict[str, float], out=None) -> dict:
    """Relight a radiosity bake in ``folder`` for new emitter ``scales`` {name: scale};
    write the result to ``out`` (default: ``folder``, replaced atomically). Returns the new
    manifest."""
    import numpy as np

    from .integrators.radiosity.transport import Transport  # no tracer: no Embree, no xatlas
    from .io import preview, read_exr, staged_directory, write_exr, write_json, write_png
    from .manifest import load_manifest, resolve_inside

    t0 = time.perf_counter()
    folder = Path(folder)
    manifest = load_manifest(folder)  # checked: every file it names stays inside folder
    name = manifest.get("transport")
    if not name:
        raise InputError("this bake has no radiosity transport", subject=f'folder "{folder}"',
                         fix="re-bake with --method radiosity (within its memory limit)",
                         code="E-NO-TRANSPORT")
    warm = _prepare_preview(manifest.get("view"))
    # the form factors (95 % of the file) are read only for a transport that must be solved
    tp = Transport.load(resolve_inside(folder, name, what="transport"), form_factors=False)
    names = [e[0] for e in tp.emitters]
    unknown = sorted(set(scales) - set(names))
    if unknown:
        raise SettingsError(f"unknown emitter(s) {unknown}", subject="relight",
                            fix=f"use one of {names}", code="E-RELIGHT-EMITTER")
    current = dict(manifest.get("relight", {}).get("scales", {}))
    now = np.array([float(current.get(n, 1.0)) for n in names])  # what the folder holds
    s = np.array([float(scales.get(n, now[i])) for i, n in enumerate(names)])
    solved = not tp.solves_by_sum()
    values, res = tp.relit_values(s)
    denoised = manifest.get("settings", {}).get("denoise", False)  # as the bake did
    raw = tp.images(values) if denoised else []
    ratio = _uniform_ratio(s, now)  # the folder's float lightmaps x ratio, where one ratio
    scaled = ratio is not None and manifest.get("exr", {}).get("type") != "half"
    if scaled:
        images = [_scaled(read_exr(resolve_inside(folder, a["file"], what="lightmap")), ratio)
                  for a in manifest["atlases"]]
    else:
        images = _finished(tp, manifest, folder, raw if denoised else tp.images(values), denoised)
    target = Path(out) if out is not None else folder
    new = dict(manifest)
    new["relight"] = {"scales": dict(zip(names, map(float, s))), "from": str(folder),
                      "solved": solved,  # False: a sum of the stored per-emitter solutions
                      # "scaled": the folder's lightmaps x c; "finished": denoised, dilated, stitched
                      "images": "scaled" if scaled else "finished",
                      "iterations": len(res), "residuals": [float(f"{x:.4g}") for x in res],
                      "seconds": round(time.perf_counter() - t0, 4)}
    if warm is not None:
        warm.join()
    with staged_directory(target) as stage:
        exr = new.get("exr", {})  # the bake's EXR type and compression
        exr = {"half": exr.get("type") == "half", "compression": exr.get("compression", "zip")}
        for a, img in zip(new["atlases"], images):
            write_exr(stage / a["file"], img, **exr)
            if "view" in new:  # the bake's view transform (tonemap.py)
                from .tonemap import preview as view_preview

                write_png(stage / a["preview"], view_preview(img, new["view"]))
            else:
                write_png(stage / a["preview"], preview(img))
        for a, img in zip(new["atlases"], raw):
            write_exr(stage / a["raw"], img, **exr)
        from .encode import ENCODERS  # the bake's 8-bit encodings, of the new light

        for a, img in zip(new["atlases"], images):
            for enc, encoder in ENCODERS.items():
                if enc in a:
                    write_png(stage / a[enc], encoder(img), mode="RGBA")
        written = {a[k] for a in new["atlases"] for k in ("file", "preview", "raw", *ENCODERS) if k in a}
        for f in folder.iterdir():
            if f.is_file() and not f.is_symlink() and f.name not in written and f.name != "manifest.json":
                try:
                    os.link(f, stage / f.name)
                except OSError:
                    shutil.copy2(f, stage / f.name)
        new["relight"]["seconds"] = round(time.perf_counter() - t0, 4)
        write_json(stage / "manifest.json", new)
    return new


def _uniform_ratio(s, now) -> float | None:
    """c where the new strengths ``s`` (E,) are c times those the folder's images hold, ``now``
    (E,), else None. Then the new lightmaps are the folder's times c: the light is linear in
    the strengths and every step after the solve keeps a common factor (the denoiser is
    scale-equivariant to ~1e-6, `tests/test_denoise.py`; dilation copies; the seam stitch is a
    linear least squares whose clip at 0 commutes with c >= 0), so no denoiser runs."""
    import numpy as np

    if len(s) == 0 or not np.all(now > 0):
        return None
    r = s / now
    return float(r[0]) if np.all(r == r[0]) else None


def _scaled(image, c: float):
    """(H,W,3) float32 image x c; c = 1 returns it unchanged (bit for bit)."""
    import numpy as np

    return image if c == 1.0 else (image.astype(np.float64) * c).astype(np.float32)


def _finished(tp, manifest: dict, folder: Path, images: list, denoised: bool) -> list:
    """The final lightmaps from relit dilated images (H,W,3) float32 per atlas, as the bake
    finishes its own: denoised (when the bake was), the dilation guarantee, the seam stitch."""
    from .manifest import resolve_inside
    from .post import guarantee_image  # the bake's dilation guarantee (pipeline.finish)

    if denoised:
        from .denoise import denoise_atlas

        images = [denoise_atlas(img, tp.valid_mask(i), None, tp.dilate) for i, img in enumerate(images)]
    images = [guarantee_image(img, tp.texel_pixel[tp.texel_atlas == i],
                              tp.texel_pixel[(tp.texel_atlas == i) & tp.texel_valid], tp.dilate)
              for i, img in enumerate(images)]
    seams = (manifest.get("seams") or {}).get("file")
    if seams:  # the bake's seam stitch, on the same seams (seams.Stitch)
        from .seams import Stitch

        images = Stitch.load(resolve_inside(folder, seams, what="seams"))(images)
    return images


def _run(args) -> int:
    m = relight(args.folder, parse_emitters(args.emitter), out=args.out)
    if not args.quiet:
        r = m["relight"]
        print(f"relit {args.folder}: {', '.join(f'{k}={v:g}' for k, v in r['scales'].items())} "
              f"in {r['seconds']:.2f} s -> {args.out or args.folder}/")
    return 0


def add_cli(subparsers) -> None:
    p = subparsers.add_parser("relight", help="new light strengths for a radiosity bake, no ray tracing")
    p.add_argument("folder", help="a folder written by baker bake --method radiosity")
    p.add_argument("--emitter", action="append", default=[], metavar="NAME=SCALE",
                   help="multiply an emitter's baked strength (repeatable; names: manifest emitters)")
    p.add_argument("--out", help="write a new folder instead of replacing FOLDER in place")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.set_defaults(run=_run)
