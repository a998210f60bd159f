"""Defaults of ``baker validate``, read by its command line before numpy loads (imports
nothing). What each threshold judges, and how it was measured: baker/validate.py."""

SEEDS = 4
DEFAULT_SPP = 128  # Cycles samples per texel in all (SEEDS seeds) and per camera pixel
RESOLUTION = 256
FAIL_BIAS = 0.02
FAIL_RMSE = 0.75
FAIL_RMSE_DENOISED = 0.25  # denoised bakes: Cornell box 2.5 %, the room lit through a door 9 %
FAIL_Z = 0.005
FAIL_DELTA_E = 3.0
TIME_BUDGET = 180.0
