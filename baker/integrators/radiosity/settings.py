"""Radiosity settings: `RadiositySettings`, checked before a bake starts (imports no numpy:
the pipeline checks settings before anything heavy loads)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ...errors import SettingsError
from ...settings import MAX_BOUNCES

SOLVERS = ("jacobi", "gauss-seidel", "progressive")


@dataclass(frozen=True)
class RadiositySettings:
    samples: int = 64          # rays (and next-event samples) per texel
    bounces: int = MAX_BOUNCES  # most Jacobi iterations (0: first bounce only); ends at tolerance
    seed: int = 0
    solver: str = "jacobi"     # jacobi | gauss-seidel | progressive
    tolerance: float = 1e-4    # relative residual at which a solver stops
    memory_limit: float = 2e9  # bytes for the transport; above it: larger patches, then matrix-free
    patch_size: int = 0        # texel block side; 0: automatic (1 if it fits)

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
                   solver=getattr(cfg, "solver", "jacobi"),
                   tolerance=float(getattr(cfg, "tolerance", 1e-4)),
                   memory_limit=float(getattr(cfg, "memory_limit", 2e9)),
                   patch_size=int(getattr(cfg, "patch_size", 0))).check()
