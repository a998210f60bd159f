"""``baker validate`` on the command line: its arguments (`add_cli`, imported by every
``baker`` run to build the parser, so it imports no numpy: the package's ``__init__`` and
``defaults`` load nothing heavy) and its run (`run_cli`, which loads baker/validate/run.py)."""

from __future__ import annotations

import sys

from ..progress import Progress
from .defaults import (DEFAULT_SPP, FAIL_BIAS, FAIL_DELTA_E, FAIL_RMSE, FAIL_RMSE_DENOISED, FAIL_Z,
                       RESOLUTION, SEEDS, TIME_BUDGET, TRUNCATION_FLAG, Thresholds)


def add_cli(subparsers) -> None:
    v = subparsers.add_parser("validate", help="check a bake against Cycles and write a report")
    v.add_argument("outdir", help="the bake folder (holds manifest.json)")
    v.add_argument("--out", help="report folder (default OUTDIR/validation), replaced whole")
    v.add_argument("--spp", type=int, default=DEFAULT_SPP,
                   help=f"Cycles samples per texel (over {SEEDS} seeds) and per pixel (default {DEFAULT_SPP})")
    v.add_argument("--fail-bias", type=float, default=FAIL_BIAS, help=f"largest |bias| (default {FAIL_BIAS})")
    v.add_argument("--fail-rmse", type=float, default=None,
                   help=f"largest noise-corrected relative RMSE (default {FAIL_RMSE}, "
                        f"{FAIL_RMSE_DENOISED} for a denoised bake)")
    v.add_argument("--fail-z", type=float, default=FAIL_Z,
                   help=f"largest fraction of texels failing the Z-test (default {FAIL_Z})")
    v.add_argument("--fail-delta-e", type=float, default=FAIL_DELTA_E,
                   help=f"largest mean CIEDE2000 per camera (default {FAIL_DELTA_E})")
    v.add_argument("--time-budget", type=float, default=TIME_BUDGET,
                   help=f"seconds: fewer Cycles seeds (at least 2) to stay within it (default {TIME_BUDGET:g})")
    v.add_argument("--resolution", type=int, default=RESOLUTION, help=f"camera render size (default {RESOLUTION})")
    v.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    v.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    v.add_argument("--debug", action="store_true", help="show tracebacks")
    v.set_defaults(run=run_cli)


def run_cli(args, outdir=None) -> int:
    """Run a validation from parsed arguments (``baker validate``, or ``baker bake --validate``
    with the bake's ``outdir``); 0 pass, 1 fail."""
    from .run import validate

    progress = Progress(not getattr(args, "quiet", False))
    th = Thresholds(bias=getattr(args, "fail_bias", FAIL_BIAS), rmse=getattr(args, "fail_rmse", None),
                    z_fail=getattr(args, "fail_z", FAIL_Z),
                    delta_e=getattr(args, "fail_delta_e", FAIL_DELTA_E))
    target = outdir if outdir is not None else args.outdir
    report_dir = getattr(args, "report_out", None) if outdir is not None else args.out
    try:
        rep = validate(target, report_dir, spp=getattr(args, "spp", DEFAULT_SPP), thresholds=th,
                       time_budget=getattr(args, "time_budget", TIME_BUDGET),
                       resolution=getattr(args, "resolution", RESOLUTION),
                       threads=getattr(args, "threads", None), progress=progress)
    finally:
        progress.close()
    if not getattr(args, "quiet", False):
        d = rep.data
        for w in d["warnings"]:
            print(f"baker: warning: {w}", file=sys.stderr)
        for a in d["texel"]["atlases"]:
            print(f"atlas {a['index']}: bias {a['bias']:+.2%}, RMSE {a['rmse']:.2%}, "
                  f"Z pass {a['z_pass']:.2%} over {a['texels']} texels")
        tr = d["truncation"]
        if tr:
            print(f"truncation gap {tr['gap']:+.2%} ± {tr['gap_stderr']:.2%} (Cycles at "
                  f"{tr['bake_bounces']} vs {tr['reference_bounces']} bounces; not judged)"
                  f"{f' -- over {TRUNCATION_FLAG:.0%}' if tr['flagged'] else ''}")
        for c in (d["camera"] or {}).get("cameras", []):
            print(f"camera {c['name']}: mean ΔE2000 {c['delta_e']['mean']:.2f}, "
                  f"FLIP {c['flip']['mean']:.3f}")
        for f in rep.failures:
            print(f"FAIL {f}")
        print(f"{'PASS' if rep.passed else 'FAIL'} in {d['timing']['seconds']:.1f} s -> "
              f"{rep.report_dir / 'report.html'}")
    return 0 if rep.passed else 1
