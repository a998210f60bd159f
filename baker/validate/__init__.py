"""``baker validate``: check a bake against Cycles, in texel space and in camera space.

    baker validate OUTDIR [--out REPORT_DIR] [--spp N] [--fail-bias F] [--fail-rmse F]
                   [--fail-z F] [--fail-delta-e F] [--time-budget S] [--resolution N]
                   [--threads N] [--quiet] [--debug]

It reads a bake folder (``manifest.json``, the lightmap EXRs, ``lightmapped.blend``,
``scene.npz``) and writes ``report.html`` (opens from disk; PNG images beside it) and
``report.json`` (every number) into REPORT_DIR (default ``OUTDIR/validation``), atomically.
Exit status 0 when every threshold holds, 1 otherwise, 2 for bad input (BakeError).

Texel space. Cycles bakes its Diffuse pass (Direct + Indirect, Color off) into the same
``LightmapUV`` layer, with the file's own materials (glass, metal, alpha cut-outs transport
light as Cycles computes it), adaptive sampling and denoising off, with ``SEEDS`` seeds of
``spp / SEEDS`` samples each: every texel gets a reference mean and the variance of that mean. Cycles' total and
diffuse bounce limit is the bake's (`reference_bounces`): ``UNBOUNDED_BOUNCES`` (1024, Cycles'
maximum) for an unbounded bake (manifest ``bounces`` null), the cap for a capped one, and 8 for
a manifest without ``bounces`` (written when every bake was capped at 8).
Compared texels are those both bakers treat alike (valid, not moved by the leak guard, centre
inside its triangle, fully covered), farther than two texel widths from an emitter (there
irradiance changes by orders of magnitude inside one texel and both estimators are
heavy-tailed) and on a surface with a diffuse lobe: where base x (1 - metallic) x
(1 - transmission) x alpha is below ``bake.DIFFUSE_MIN`` (metal, glass, the clear part of a
cut-out, black paint) Cycles' Diffuse bake has no colour to divide by and gives 0 whatever
light arrives; those texels are counted (``no_diffuse_texels`` per atlas), not compared.
On luminance, per object and per atlas:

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

Camera space. For every camera (or one default view framing the scene), the diffuse part of
a Cycles render with full GI and the file's materials, DiffCol x (DiffDir + DiffInd) + Emit
(what a lightmap can show), and the lightmapped scene, DiffCol x lightmap (through
LightmapUV, a shader AOV) + Emit (no lights, black world), both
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
texel, or smeared along the gradient, fails it. Dispersion (only when the bake saved its
variance): a mean z^2 below ``DISPERSION_MIN`` means the lightmap is smoother than its own
samples allow (blurred or filtered after baking).

Default thresholds, measured on the bundled Cornell box at default settings (64 samples):
``FAIL_BIAS`` 2 % per object and atlas (measured: within 0.9 %); ``FAIL_RMSE`` 75 % (measured
31-49 %: at 64 samples the bake's noise is heavy-tailed -- paths that reach the ceiling next
to the light -- so the RMSE only catches gross errors; bias, Z, alignment and dispersion catch
the subtle ones); ``FAIL_RMSE_DENOISED`` 25 % for denoised bakes (measured 2.5 % on the Cornell
box, 9 % in blend_files/room_door_ajar.blend, both against 4096+ spp references); ``FAIL_Z``
0.5 % of texels failing the Z-test, judged only when the bake
saved its variance (measured 0.07 %; with the estimate, 1.4 %, so it is then reported, not
judged); ``FAIL_DELTA_E`` mean CIEDE2000 3.0 per camera (measured 1.7). The camera reference
is denoised (OpenImageDenoise on the diffuse product, DiffCol as albedo): at 128 spp two
undenoised Cycles renders differ by a mean ΔE of 2.6 from each other, more than the error
looked for; the texel reference is never denoised.

The package, one job a module (each imports only the ones before it, ``defaults`` none):

- ``defaults``: the thresholds and defaults above, and `Thresholds` (no numpy: the command
  line reads them to build ``baker validate --help``);
- ``bake``: `load_bake`, `Bake`, `compared_texels`;
- ``reference``: `Reference`, `reference_key`, `compute_reference`, the cached references,
  the bounce limits (`bounce_cap`, `reference_bounces`);
- ``stats``: `sidak_z`, `group_stats`, `smooth_masked`, `alignment`, `texel_metrics`,
  `truncation_gap`;
- ``images``: `delta_e_map`, `flip_map`, `colormap`, display helpers;
- ``report``: `verdict`, `Report`, `write_report`, `render_html`;
- ``run``: `validate`, the whole validation;
- ``cli``: ``baker validate`` on the command line.

This package's own names are the public API, re-exported from those modules on first use
(``from baker import validate as V; V.texel_metrics``): importing the package loads only
``defaults``, so that the command line stays light.
"""

from __future__ import annotations

from dataclasses import asdict  # noqa: F401  (re-exported: callers use V.asdict(V.Thresholds()))
from typing import TYPE_CHECKING

from .defaults import (ALPHA, DEFAULT_SPP, DISPERSION_MIN, FAIL_BIAS, FAIL_DELTA_E, FAIL_RMSE,
                       FAIL_RMSE_DENOISED, FAIL_Z, MIN_TEXELS, RESOLUTION, SEEDS, TIME_BUDGET,
                       TRUNCATION_FLAG, Thresholds)

if TYPE_CHECKING:  # what __getattr__ loads, for type checkers and readers
    from .bake import Bake, compared_texels, load_bake
    from .images import camera_metrics, colormap, delta_e_map, flip_map
    from .reference import (OLD_DEFAULT_BOUNCES, REFERENCE_FILE, REFERENCE_UNBOUNDED_FILE, TRUNCATION_SEEDS,
                            UNBOUNDED_BOUNCES, Reference, bounce_cap, compute_reference, reference_bounces,
                            reference_key)
    from .report import REPORT_FORMAT, Report, render_html, verdict, write_report
    from .run import LIGHTMAPPED_SPP, validate
    from .stats import SMOOTH, WORST, alignment, group_stats, sidak_z, smooth_masked, texel_metrics, truncation_gap

# {module: the names it gives the package}, loaded by __getattr__ on first use
_LAZY = {
    "bake": ("Bake", "compared_texels", "load_bake"),
    "images": ("camera_metrics", "colormap", "delta_e_map", "flip_map"),
    "reference": ("OLD_DEFAULT_BOUNCES", "REFERENCE_FILE", "REFERENCE_UNBOUNDED_FILE", "TRUNCATION_SEEDS",
                  "UNBOUNDED_BOUNCES", "Reference", "bounce_cap", "compute_reference", "reference_bounces",
                  "reference_key"),
    "report": ("REPORT_FORMAT", "Report", "render_html", "verdict", "write_report"),
    "run": ("LIGHTMAPPED_SPP", "validate"),
    "stats": ("SMOOTH", "WORST", "alignment", "group_stats", "sidak_z", "smooth_masked", "texel_metrics",
              "truncation_gap"),
}
_MODULE_OF = {name: module for module, names in _LAZY.items() for name in names}

__all__ = [  # defaults' names, then _LAZY's (tests/test_validate.py checks they agree)
    "ALPHA", "DEFAULT_SPP", "DISPERSION_MIN", "FAIL_BIAS", "FAIL_DELTA_E", "FAIL_RMSE", "FAIL_RMSE_DENOISED",
    "FAIL_Z", "MIN_TEXELS", "RESOLUTION", "SEEDS", "TIME_BUDGET", "TRUNCATION_FLAG", "Thresholds",
    "Bake", "compared_texels", "load_bake",
    "camera_metrics", "colormap", "delta_e_map", "flip_map",
    "OLD_DEFAULT_BOUNCES", "REFERENCE_FILE", "REFERENCE_UNBOUNDED_FILE", "TRUNCATION_SEEDS", "UNBOUNDED_BOUNCES",
    "Reference", "bounce_cap", "compute_reference", "reference_bounces", "reference_key",
    "REPORT_FORMAT", "Report", "render_html", "verdict", "write_report",
    "LIGHTMAPPED_SPP", "validate",
    "SMOOTH", "WORST", "alignment", "group_stats", "sidak_z", "smooth_masked", "texel_metrics", "truncation_gap",
]


def __getattr__(name: str):
    """The public name ``name`` from the module that holds it (PEP 562), imported on first use."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib import import_module

    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # later look-ups find it without __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))
