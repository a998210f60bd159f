"""``baker`` command line.

    baker bake [INPUT] [--out DIR] [--method M] [--samples N] [--bounces N] ...
               [--validate] [--quiet] [--debug]

The bake's options come from the settings table (`baker.settings.SETTINGS`, one per
`BakeSettings` field); ``baker bake --help`` lists them.

Errors print one line, ``baker: error[CODE]: subject: message; fix``, and exit non-zero
(2 for bad input or settings, 130 when cancelled with Ctrl-C); ``--debug`` adds the traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import importlib
import importlib.util

from . import settings
from .errors import BakeError, Cancelled
from .progress import CtrlC, Progress

# Modules that add their own subcommands: each has ``add_cli(subparsers)``, whose subparser
# sets ``run`` (args -> exit status) and may add ``--debug``. Every ``baker`` run imports them
# to build its parser, so they import nothing heavy (numpy, the tracer) at module level.
PLUGIN_COMMANDS = ("baker.validate.cli", "baker.relight", "baker.blender.gltf")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="baker", description="Lightmap baker and validator for Blender scenes.")
    p.add_argument("--version", action="version", version=f"baker {__import__('baker').__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bake", help="bake lightmaps for a .blend or .obj scene")
    b.add_argument("input", nargs="?", help=".blend, .obj or .npz scene (default: the bundled Cornell box)")
    b.add_argument("--out", help="output folder (default: baked/<input stem>/)")
    settings.add_arguments(b)  # one option per bake setting (baker/settings.py)
    b.add_argument("--validate", action="store_true",
                   help="then check the bake against Cycles (baker validate OUT); exit 1 if it fails")
    b.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    b.add_argument("--debug", action="store_true", help="show tracebacks")
    b.set_defaults(run=_bake)
    for module in PLUGIN_COMMANDS:
        if importlib.util.find_spec(module) is None:
            continue
        # adds a subparser with set_defaults(run=function(args) -> exit status)
        importlib.import_module(module).add_cli(sub)
    return p


def _bake(args) -> int:
    from .pipeline import bake, bundled_scene

    source = args.input if args.input is not None else bundled_scene()
    progress = Progress(not args.quiet)
    ctrl_c = CtrlC(progress)
    try:
        with ctrl_c:
            result = bake(source, out=args.out, progress=ctrl_c, cancel=ctrl_c.cancel,
                          **settings.from_args(args))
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
        from .validate.cli import run_cli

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
