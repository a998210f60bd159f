"""``baker`` command line.

    baker bake [INPUT] [--out DIR] [--texels-per-unit F] [--max-size N] [--samples N]
               [--bounces N] [--seed N] [--threads N] [--method path|radiosity] [--keep-uvs]
               [--validate] [--quiet] [--debug]

Errors print one line, ``baker: error[CODE]: subject: message; fix``, and exit non-zero
(2 for bad input or settings, 130 when cancelled with Ctrl-C); ``--debug`` adds the traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import importlib
import importlib.util

from .errors import BakeError, Cancelled
from .progress import CtrlC, Progress

# Modules that add their own subcommands: each has ``add_cli(subparsers)``, whose subparser
# sets ``run`` (args -> exit status) and may add ``--debug``. Every ``baker`` run imports them
# to build its parser, so they import nothing heavy (numpy, the tracer) at module level.
PLUGIN_COMMANDS = ("baker.validate_cli", "baker.relight")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="baker", description="Lightmap baker and validator for Blender scenes.")
    p.add_argument("--version", action="version", version=f"baker {__import__('baker').__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bake", help="bake lightmaps for a .blend or .obj scene")
    b.add_argument("input", nargs="?", help=".blend, .obj or .npz scene (default: the bundled Cornell box)")
    b.add_argument("--out", help="output folder (default: baked/<input stem>/)")
    b.add_argument("--texels-per-unit", type=float, default=None,
                   help="texels per metre (default: about 256x256 texels for the whole scene)")
    b.add_argument("--max-size", type=int, default=2048, help="largest atlas side in texels (default 2048)")
    b.add_argument("--samples", type=int, default=None,
                   help="paths per texel (default 128; radiosity: rays per texel, default 64)")
    b.add_argument("--bounces", type=int, default=None,
                   help="cap the indirect bounces, 0 = direct only (default: unbounded, paths end "
                        "by Russian roulette without bias)")
    b.add_argument("--adaptive-error", type=float, default=None, metavar="F",
                   help="adaptive sampling: stop a texel once its relative error is below F "
                        "(--samples is then the maximum)")
    b.add_argument("--min-samples", type=int, default=16,
                   help="samples every texel gets before adaptive sampling judges it (default 16)")
    b.add_argument("--guide-depth", type=int, default=0,
                   help="path vertices whose bounce may aim straight at bright surfaces, the "
                        "fireflies' source (default 0: plain cosine bounces; try 2 where a light "
                        "sits next to a surface)")
    b.add_argument("--light-selection", choices=("local", "power", "uniform"), default="local",
                   help="how next-event estimation picks a light: by its irradiance estimated at "
                        "each point (default), by power, or uniformly")
    b.add_argument("--no-denoise", dest="denoise", action="store_false",
                   help="write the raw Monte Carlo lightmap (by default OpenImageDenoise's lightmap "
                        "filter cleans it, energy kept per chart, and the raw one is kept beside it)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--threads", type=int, default=None, help="ray-query threads (default: all cores)")
    b.add_argument("--method", choices=("path", "radiosity"), default="path",
                   help="path tracer, or radiosity (saves its transport for `baker relight`)")
    b.add_argument("--solver", choices=("jacobi", "gauss-seidel", "progressive"), default="jacobi",
                   help="radiosity solver (default jacobi: one bounce per iteration)")
    b.add_argument("--tolerance", type=float, default=1e-4,
                   help="radiosity: relative residual at which the solver stops (default 1e-4)")
    b.add_argument("--memory-limit", type=float, default=2.0, metavar="GB",
                   help="radiosity: largest transport kept in memory; above it, matrix-free (default 2)")
    b.add_argument("--patch-size", type=int, default=0,
                   help="radiosity: texel block side of a patch (default 0: automatic)")
    b.add_argument("--keep-uvs", action="store_true", help="use the existing LightmapUV layer as is")
    b.add_argument("--clamp-world", action="store_true",
                   help="set negative pixels of the world map to 0 however many (reported); "
                        "negligible ones, like those of most HDRIs, are set to 0 without it")
    b.add_argument("--allow-external-files", action="store_true",
                   help="let the .blend read images from outside its folder (only for files you trust)")
    b.add_argument("--max-memory", type=float, default=None, metavar="GB",
                   help="refuse bakes estimated to need more memory (default: 80%% of this machine's)")
    b.add_argument("--max-seconds", type=float, default=None, metavar="S",
                   help="refuse bakes estimated to take longer (default: no limit)")
    b.add_argument("--validate", action="store_true",
                   help="then check the bake against Cycles (baker validate OUT); exit 1 if it fails")
    b.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    b.add_argument("--debug", action="store_true", help="show tracebacks")
    b.set_defaults(run=_bake)
    for module in PLUGIN_COMMANDS:
        if importlib.util.find_spec(module) is None:
            continue
        importlib.import_module(module).add_cli(sub)  # adds a subparser with set_defaults(run=function(args) -> exit status)
    return p


def _bake(args) -> int:
    from .pipeline import bake, bundled_scene

    source = args.input if args.input is not None else bundled_scene()
    progress = Progress(not args.quiet)
    ctrl_c = CtrlC(progress)
    try:
        with ctrl_c:
            result = bake(
                source, out=args.out, progress=ctrl_c, cancel=ctrl_c.cancel,
                texels_per_unit=args.texels_per_unit, max_size=args.max_size,
                samples=args.samples, bounces=args.bounces, seed=args.seed, threads=args.threads,
                guide_depth=args.guide_depth, denoise=args.denoise,
                light_selection=args.light_selection, method=args.method, keep_uvs=args.keep_uvs,
                adaptive_error=args.adaptive_error, min_samples=args.min_samples,
                max_memory=None if args.max_memory is None else args.max_memory * 1e9,
                max_seconds=args.max_seconds, clamp_world=args.clamp_world,
                allow_external_files=args.allow_external_files, solver=args.solver,
                tolerance=args.tolerance, memory_limit=args.memory_limit * 1e9,
                patch_size=args.patch_size)
    finally:
        progress.close()
    if not args.quiet:
        s = result.stats
        for w in result.manifest.get("warnings", []):
            print(f"baker: warning: {w}", file=sys.stderr)
        sizes = ", ".join(f"{a['width']}x{a['height']}" for a in result.manifest["atlases"])
        print(f"baked {Path(str(source)).name}: {len(result.lightmaps)} atlas(es) {sizes}, "
              f"{s['texels']} texels x {s['samples']} samples, {s['rays'] / 1e6:.1f} M rays "
              f"in {s['seconds']:.1f} s -> {result.out_dir}/")
    if getattr(args, "validate", False):
        from .validate_cli import run_cli

        return run_cli(args, outdir=result.out_dir)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return int(args.run(args))
    except BakeError as e:
        if getattr(args, "debug", False):
            raise
        print(f"baker: {e.one_line()}", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        if getattr(args, "debug", False):
            raise
        print(f"baker: {Cancelled('interrupted (Ctrl-C)', fix='earlier outputs are unchanged').one_line()}",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
