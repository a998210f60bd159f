"""The batching driver of the texel path tracers: texels' paths in batches of about
``PATHS_PER_BATCH`` over a thread pool (Embree and the compiled kernels release the GIL), added
to the film in order so that the result does not depend on the thread count; adaptive sampling
by a pilot round; cancel between batches. The estimator (``integ.trace``) is the numpy
`path.PathIntegrator` or the compiled `fast_path.FastPathIntegrator`: this module only decides
which paths run where.

An integrator with a ``farm`` (a `baker.distributed.farm.Farm`, ``--scheduler``) sends each
round's batches, in chunks of whole batches, to a Dask cluster instead of the thread pool
(when ``points`` says which texels it samples: a `path_bake.TexelPoints`). A worker runs a
chunk's batches as `_paths` here does and returns their film, which is added row for row: each
texel's samples of a round lie in one batch and a texel's film row is zero before its round,
so the sums are the local ones bit for bit, whatever the chunking or the order chunks finish.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

from ..errors import Cancelled
from ..film import Film
from ..sampling import TexelSampler

PATHS_PER_BATCH = 1 << 16


def render(integ, num_texels: int, keys: np.ndarray, points: Callable, settings,
       progress: Callable[[int], None] | None = None,
       cancel: Callable[[], bool] | None = None, split: bool = False) -> Film:
    """Integrate up to ``settings.samples`` paths of ``integ`` (a `PathIntegrator`: its
    ``trace``) for each of ``num_texels`` texels, with ``settings`` (a `path.PathSettings`).

    keys: (N,) int64 stable texel identities (seed the per-texel sequences)
    points(texel (M,), jitter (M,2)) -> SurfacePoints for jittered points on those texels
    progress(n): called with the number of paths just finished.
    split: a split film (`Film`: the direct and indirect parts kept apart too).

    Adaptive sampling: a pilot of ``min_samples`` paths per texel estimates each texel's
    relative variance, which sets how many paths it needs for ``adaptive_error`` (a power of
    two between ``min_samples`` and ``samples``). The lightmap is then estimated from that
    many *fresh* paths: the pilot only decides, so stopping early cannot bias the result
    (keeping the pilot would: texels that have not met their rare bright paths yet look
    converged and stop low). Texels are judged on their own samples only, so the result
    does not depend on threads or batching.
    """
    film = Film.zeros(num_texels, split)
    spp = int(settings.samples)
    dims = integ._dims(settings)
    everything = np.arange(num_texels)
    if settings.adaptive_error is None:
        sampler = TexelSampler(keys, spp, dims, settings.seed)
        _round(integ, film, everything, 0, spp, sampler, points, settings, progress, cancel)
        return film
    pilot_n = min(spp, max(2, int(settings.min_samples)))
    sampler = TexelSampler(keys, pilot_n + spp, dims, settings.seed)
    pilot = Film.zeros(num_texels)
    _round(integ, pilot, everything, 0, pilot_n, sampler, points, settings, progress, cancel)
    rel_var = (pilot.relative_error() ** 2) * pilot_n  # per-sample relative variance
    need = np.where(np.isfinite(rel_var), rel_var / settings.adaptive_error ** 2, pilot_n)
    need = np.clip(need, pilot_n, spp)
    counts = np.minimum(spp, 2 ** np.ceil(np.log2(need)).astype(np.int64))
    counts = np.maximum(counts, pilot_n)
    for n in np.unique(counts):
        texels = np.flatnonzero(counts == n)
        _round(integ, film, texels, pilot_n, int(n), sampler, points, settings, progress,
                           cancel)
    return film


def batch_texels(n: int) -> int:
    """Texels per batch in a round of n samples each (every sample of a texel in one batch)."""
    return max(1, PATHS_PER_BATCH // max(n, 1))


def _paths(integ, tex, s0, n, sampler, points, settings, split):
    """One batch: samples s0 .. s0+n-1 of texels ``tex`` (B,) -> texel (B*n,) int64, each
    path's estimate (B*n, 3 or more) and, for a split film, its direct part (B*n, 3) (else None).
    The local thread pool and the Dask workers (`baker.distributed.worker`) both run it."""
    sampler = sampler.subset(tex)  # the batch's texels' shifts only (`TexelSampler.shift`)
    texel = np.repeat(tex, n)
    s = np.tile(np.arange(s0, s0 + n), len(tex))
    jitter = sampler.get(texel, s, 0, 2)
    direct = np.empty((len(texel), 3)) if split else None
    return texel, integ.trace(points(texel, jitter), sampler, texel, s, settings, direct), direct


def _round(integ, film, texels, s0, n, sampler, points, settings, progress, cancel):
    """Samples s0 .. s0+n-1 of ``texels`` (M,) into ``film``."""
    per_batch = batch_texels(n)  # texels per batch, all their samples
    farm = getattr(integ, "farm", None)
    if farm is not None and farm.serves(points):
        farm.round(integ, film, texels, s0, n, sampler, points, settings, progress, cancel, per_batch)
        return

    def run(start):
        return _paths(integ, texels[start:start + per_batch], s0, n, sampler, points, settings,
                      film.direct is not None)

    # batches run concurrently (Embree and the compiled kernels release the GIL) but are
    # added to the film in order, so the result does not depend on the thread count
    workers = max(1, integ.accel.threads)
    with ThreadPoolExecutor(workers) as pool:
        pending = []
        for start in range(0, len(texels), per_batch):
            if cancel is not None and cancel():
                for f in pending:
                    f.cancel()
                raise Cancelled("the bake was cancelled", fix="earlier outputs are unchanged")
            pending.append(pool.submit(run, start))
            while len(pending) > workers:
                _accumulate(film, pending.pop(0), progress)
        for f in pending:
            _accumulate(film, f, progress)

def _accumulate(film, future, progress):
    texel, value, direct = future.result()
    film.add(texel, value, direct)
    if progress is not None:
        progress(len(texel))
