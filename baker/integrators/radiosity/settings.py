"""Radiosity settings: `RadiositySettings`, checked before a bake starts (imports no numpy:
the pipeline checks settings before anything heavy loads)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ...errors import SettingsError
from ...settings import DEFAULT_SAMPLES, FIELDS, MAX_BOUNCES, default

SOLVERS = FIELDS["solver"].choices  # the settings table's: one list for the CLI and the solver


@dataclass(frozen=True)
class RadiositySettings:
    # defaults: the settings table's (baker/settings.py)
    samples: int = DEFAULT_SAMPLES["radiosity"]  # rays (and next-event samples) per texel
    bounces: int = MAX_BOUNCES  # most Jacobi iterations (0: first bounce only); ends at tolerance
    seed: int = default("seed")
    solver: str = default("solver")  # jacobi | gauss-seidel | progressive
    tolerance: float = default("tolerance")  # relative residual at which a solver stops
    memory_limit: float = default("memory_limit")  # bytes for the transport; above it: larger
    # patches, then matrix-free
    patch_size: int = default("patch_size")  # texel block side; 0: automatic (1 if it fits)

    def check(self) -> "RadiositySettings":
        def bad(name, msg, fix):
            raise SettingsError(msg, subject=name, fix=fix, code="E-SETTINGS")

        if self.solver not in SOLVERS:
            bad("solver", f"unknown radiosity solver {self.solver!r}", f"use one of {', '.join(SOLVERS)}")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            bad("tolerance", f"must be a positive number, got {self.tolerance}", "use e.g. 1e-4")
        if not (self.memory_limit > 0):
            bad("memory_limit", f"must be positive, got {self.memory_limit}", "use e.g. 2e9 (bytes)")
        if int(self.patch_size) < 0 or int(self.patch_size) > 64:
            bad("patch_size", f"must be between 0 and 64, got {self.patch_size}",
                "use 0 (automatic) or e.g. 4")
        return self

    @classmethod
    def from_bake(cls, cfg) -> "RadiositySettings":
        return cls(samples=int(cfg.samples), bounces=int(cfg.max_bounces), seed=int(cfg.seed),
                   solver=cfg.solver, tolerance=float(cfg.tolerance),
                   memory_limit=float(cfg.memory_limit), patch_size=int(cfg.patch_size)).check()
