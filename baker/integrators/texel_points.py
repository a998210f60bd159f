"""Which texels a path-tracer render samples, and their jittered surface points.

`TexelPoints` is the ``points`` argument of `batches.render` for texels of an atlas: called
with render indices t (M,) and jitter (M,2) it gives the `SurfacePoints` of texel rows
``idx[t]``. It also says which texel records those are (`texels`), which is what lets a
Dask worker (`baker.distributed.worker`) rebuild the same points from the rows of one chunk
alone instead of the whole atlas.
"""

from __future__ import annotations

import numpy as np

from .path import SurfacePoints


def surface_points(jitter, tx, rows, jit) -> SurfacePoints:
    """The jittered points of texels ``rows`` (M,) of ``tx`` (a raster.Texels) at jitter (M,2)
    (`raster.TexelJitter.points`), with their geometric normals and triangles."""
    pos, nrm, _ = jitter.points(tx, rows, jit)
    ng = tx.geo_normal[rows].astype(np.float64)
    return SurfacePoints(pos, nrm, ng, tx.triangle[rows].astype(np.int64))


class TexelPoints:
    """points(t, jit) -> SurfacePoints of texel rows ``idx[t]`` of ``tx``.

    jitter: a raster.TexelJitter; tx: a raster.Texels; idx: the texel row of each render
    index ((N,) int64, or anything that maps an index array to rows)."""

    def __init__(self, jitter, tx, idx):
        self.jitter, self.tx, self.idx = jitter, tx, idx

    def __call__(self, t: np.ndarray, jit: np.ndarray) -> SurfacePoints:
        return surface_points(self.jitter, self.tx, self.idx[t], jit)

    def subset(self, sel: np.ndarray) -> "TexelPoints":
        """The points of render indices ``sel`` (K,), renumbered 0 .. K-1."""
        return TexelPoints(self.jitter, self.tx, self.idx[sel])

    def texels(self, t: np.ndarray):
        """The texel records (raster.Texels, one row per index of t (M,)) of render indices t."""
        return self.tx.take(self.idx[t])


class ChunkRows:
    """Render indices -> rows of a chunk's own texel records: row j of the records belongs to
    render index tex[j] (tex (M,) distinct)."""

    def __init__(self, tex: np.ndarray):
        self.tex = np.asarray(tex, np.int64)
        self.order = np.argsort(self.tex, kind="stable")

    def __getitem__(self, t: np.ndarray) -> np.ndarray:
        return self.order[np.searchsorted(self.tex, t, sorter=self.order)]
