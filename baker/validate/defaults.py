"""Defaults and thresholds of ``baker validate``, read by its command line before numpy loads
(imports nothing heavy: dataclasses only). What each threshold judges, and how it was
measured: the docstring of baker/validate/__init__.py."""

from __future__ import annotations

from dataclasses import dataclass

SEEDS = 4
DEFAULT_SPP = 128  # Cycles samples per texel in all (SEEDS seeds) and per camera pixel
RESOLUTION = 256
FAIL_BIAS = 0.02
FAIL_RMSE = 0.75
FAIL_RMSE_DENOISED = 0.25  # denoised bakes: Cornell box 2.5 %, the room lit through a door 9 %
FAIL_Z = 0.005
FAIL_DELTA_E = 3.0
TIME_BUDGET = 180.0
ALPHA = 0.01  # Sidak-corrected significance of the per-texel Z-test (whole bake)
MIN_TEXELS = 64  # objects with fewer compared texels are reported, not judged
DISPERSION_MIN = 0.6  # mean z^2 below this (bake variance known): the lightmap is too smooth
TRUNCATION_FLAG = 0.01  # a |truncation gap| above this is flagged in the summary (not judged)


@dataclass(frozen=True)
class Thresholds:
    """A check fails when its number is beyond its threshold (see baker/validate/__init__.py)."""

    bias: float = FAIL_BIAS  # |sum(b)/sum(c) - 1|, per object and per atlas
    rmse: float | None = None  # noise-corrected relative RMSE, per object and atlas (None:
    # FAIL_RMSE, or FAIL_RMSE_DENOISED for a denoised bake)
    z_fail: float = FAIL_Z  # fraction of texels failing the Sidak-corrected Z-test
    delta_e: float = FAIL_DELTA_E  # mean CIEDE2000 per camera
    alpha: float = ALPHA
