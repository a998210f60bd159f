"""The worker side of a distributed bake: what runs inside a Dask worker process.

A worker fetches the scene bundle once (`fetch`: the bytes the bake published on the cluster
as a Dask dataset) and builds its Embree scene, tracer tables and texel jitter from it once
(`built`, cached by the bundle's digest, the latest `KEEP` scenes); each chunk task
(`run_chunk`) then traces its texels' paths through the very function the local thread pool
runs (`batches._paths`) and returns their film; a radiosity task (`run_rows`) traces a block
of form-factor rows through `RadiosityIntegrator._trace_chunk`, on patches the worker builds
once per bake (`_radiosity`); an unwrap task (`unwrap`) runs `charts.unwrap_object`. A chunk
names the bundle instead of taking it as an argument: Dask would otherwise keep the bytes as
a replica on every worker and its memory manager drop and send them again between rounds.
`stats` says what the worker fetched, built and ran (the tests count with it); `fingerprint`
what code it runs.

Imports no Blender (and Dask only in `fetch`): a worker needs the baker package and its
numeric libraries.
"""

from __future__ import annotations

import copy
import hashlib
import os
import pickle
import sys
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..film import Film
from ..integrators.batches import _paths
from ..integrators.texel_points import ChunkRows, TexelPoints
from ..sampling import TexelSampler

KEEP = 2  # scenes a worker keeps built (a long-lived cluster serves bake after bake)


@dataclass(frozen=True)
class ChunkSpec:
    """One chunk of a round: samples s0 .. s0+n-1 of the texels with render indices ``tex``.

    digest, guide_digest: the scene bundle's and the guide's (None: unguided) digests
    scene, guide: the names they are published under on the cluster (`fetch`)
    tex:      (M,) int64 render indices, increasing, whole batches of ``per_batch`` texels
    keys:     (M,) int64 their sampler keys (atlas << 32 + pixel)
    texels:   their texel records (raster.Texels, row j for tex[j])
    num_texels, num_samples, dims, seed: the round's `TexelSampler` (its N keys, table size)
    settings: the path.PathSettings; split: a split film (direct and indirect apart)
    """

    digest: str
    guide_digest: str | None
    scene: str
    guide: str | None
    tex: np.ndarray
    keys: np.ndarray
    texels: object
    num_texels: int
    num_samples: int
    dims: int
    seed: int
    s0: int
    n: int
    per_batch: int
    settings: object
    split: bool

    def nbytes(self) -> int:
        """Bytes of the chunk's arrays (what a chunk costs to send, give or take pickling)."""
        return self.tex.nbytes + self.keys.nbytes + _arrays_nbytes(self.texels)


@dataclass
class ChunkResult:
    """A chunk's film (one row per texel of the chunk, in its order), rays traced, seconds of
    work (its paths, once the worker has the scene) and the worker process that did it."""

    film: Film
    rays: int
    seconds: float
    pid: int

    def nbytes(self) -> int:
        return _arrays_nbytes(self.film)


def _arrays_nbytes(obj) -> int:
    """Bytes of the numpy arrays among a dataclass's fields (films nested in it too)."""
    total = 0
    for v in vars(obj).values():
        if isinstance(v, np.ndarray):
            total += v.nbytes
        elif isinstance(v, Film):
            total += _arrays_nbytes(v)
    return total


class Built:
    """A scene as a worker traces it: the tracer (`FastPathIntegrator` over a one-thread Embree
    scene: the worker's Dask threads are its parallelism) and the texel jitter, and per guide a
    view of the tracer that follows it."""

    def __init__(self, bundle: bytes):
        from ..accel import Accel
        from ..integrators.fast_path import FastPathIntegrator
        from ..raster import TexelJitter

        t = time.perf_counter()
        parts = self.bundle_parts = pickle.loads(bundle)
        scene = parts["scene"]
        self.accel = Accel(scene.positions, scene.triangles, threads=1)
        self.integ = FastPathIntegrator(scene, self.accel, parts["lights"], parts["env"])
        self.jitter = TexelJitter(scene, parts["atlas"], self.accel.geo_normals, self.accel.extent)
        self.guides: dict[str, object] = {}
        self.seconds = time.perf_counter() - t

    def integrator(self, guide_digest: str | None, guide: str | None):
        """The tracer following the guide published as ``guide`` (a pickled guide.Guide;
        None: unguided)."""
        if guide_digest is None:
            return self.integ

        def make():
            v = copy.copy(self.integ)
            v.guide = pickle.loads(fetch(guide))
            with _lock:
                _counts["guides"] += 1
            return v

        return _once(self.guides, guide_digest, make)

    def close(self) -> None:
        self.accel.close()


_lock = threading.RLock()
_built: OrderedDict[str, Built] = OrderedDict()
_counts: Counter = Counter()
_builds: Counter = Counter()  # digest -> how many times this process built it (until `forget`)
_fetches: Counter = Counter()  # digest -> how many times this process fetched its bundle


def fetch(name: str) -> bytes:
    """The bytes published on the cluster as ``name`` (`farm.Farm.publish`), from whichever
    worker holds them. The task leaves its thread meanwhile (secede): on a cluster whose every
    worker died, the one that replaces them must run the task holding the bytes first."""
    from distributed import get_client, rejoin, secede

    client = get_client()
    secede()
    try:
        return client.get_dataset(name).result()
    finally:
        rejoin()


def built(digest: str, name: str) -> Built:
    """The scene of bundle ``digest`` (published as ``name``), fetched and built on this
    worker's first chunk of it."""
    def make():
        bundle = fetch(name)
        b = Built(bundle)
        with _lock:
            _fetches[digest] += 1
            _builds[digest] += 1
            _counts["bundle_bytes"] += len(bundle)
            _counts["build_ms"] += round(1000 * b.seconds)
        return b

    b = _once(_built, digest, make)
    with _lock:
        if digest in _built:
            _built.move_to_end(digest)
        while len(_built) > KEEP:
            _built.popitem(last=False)[1].close()
    return b


_making: dict = {}  # (id(cache), key) -> threading.Event set when its first task has made it


def _once(cache: dict, key, make):
    """cache[key], made by ``make()`` in the first task that asks, outside the lock: making
    fetches from the cluster (`fetch`, which leaves the task's thread), and the worker may
    start another chunk on that thread meanwhile. Tasks that ask while it is being made leave
    their threads too until it is made: a thread held waiting could be the one the maker
    needs to come back."""
    from distributed import rejoin, secede

    with _lock:
        if key in cache:
            return cache[key]
        event = _making.get((id(cache), key))
        maker = event is None
        if maker:
            event = _making[(id(cache), key)] = threading.Event()
    if maker:
        try:
            value = make()
            with _lock:
                cache[key] = value
            return value
        finally:
            with _lock:
                del _making[(id(cache), key)]
            event.set()
    secede()
    event.wait()
    rejoin()
    with _lock:
        if key not in cache:
            raise RuntimeError(f"{key}: making it failed in another task on this worker")
        return cache[key]


def hold(data: bytes) -> bytes:
    """The task that holds a bundle on the cluster: its bytes stay in the task, so the
    scheduler can run it again on a worker that replaces a dead one."""
    return data


def chunk_sampler(spec: ChunkSpec) -> TexelSampler:
    """The round's `TexelSampler` on the chunk's texels (`TexelSampler.subset`): their keys at
    their render indices (the kernels index keys by render index; the other rows are zero and
    never read, and np.zeros maps untouched pages lazily), shifts made for the chunk alone."""
    keys = np.zeros(spec.num_texels, np.int64)
    keys[spec.tex] = spec.keys
    return TexelSampler(keys, spec.num_samples, spec.dims, spec.seed).subset(spec.tex)


def run_chunk(spec: ChunkSpec) -> ChunkResult:
    """Trace a chunk: its batches exactly as the local thread pool runs them (`batches._paths`,
    the same texels per batch), each texel's samples added in order into a film of the
    chunk's rows."""
    scene = built(spec.digest, spec.scene)
    integ = copy.copy(scene.integrator(spec.guide_digest, spec.guide))
    t = time.perf_counter()  # the chunk's own work (not waiting for the scene with others)
    integ.rays = 0  # this chunk's rays
    sampler = chunk_sampler(spec)
    points = TexelPoints(scene.jitter, spec.texels, ChunkRows(spec.tex))
    m, n = len(spec.tex), spec.n
    film = Film.zeros(m, spec.split)
    for b0 in range(0, m, spec.per_batch):
        tex = spec.tex[b0:b0 + spec.per_batch]
        _, value, direct = _paths(integ, tex, spec.s0, n, sampler, points, spec.settings, spec.split)
        film.add(np.repeat(np.arange(b0, b0 + len(tex)), n), value, direct)
    with _lock:
        _counts["chunks"] += 1
    return ChunkResult(film, int(integ.rays), time.perf_counter() - t, os.getpid())


def unwrap(positions: np.ndarray, triangles: np.ndarray, options: dict) -> dict:
    """An unwrap task (`unwrap.ClusterUnwrap`): `charts.unwrap_object` of one object piece,
    (P,3) float32 positions and (T,3) int32 triangles, here as in the bake's own worker
    processes (xatlas is deterministic: the same charts)."""
    from ..charts import unwrap_object

    res = unwrap_object(positions, triangles, options)
    with _lock:
        _counts["unwraps"] += 1
    return res


@dataclass(frozen=True)
class RowsSpec:
    """One chunk of a radiosity first pass (`RadiosityIntegrator._trace_chunk`): a block of
    form-factor rows, the sources [lo, hi) of a round.

    digest, scene: the scene bundle's digest and name (`built`)
    radiosity, name: the radiosity bundle's digest and name (texel sets, settings, patch size)
    fb_key:   (F,) int64 the fallback patches made before this round, in order
    keys:     (hi-lo,) int64 the sources' sampler keys
    lo, hi, offset: local source indices of the round and the round's first global source
    """

    digest: str
    scene: str
    radiosity: str
    name: str
    fb_key: np.ndarray
    keys: np.ndarray
    lo: int
    hi: int
    offset: int

    def nbytes(self) -> int:
        return self.fb_key.nbytes + self.keys.nbytes


def _radiosity(spec: RowsSpec):
    """This worker's `RadiosityIntegrator` for the bake, its patches and lookup tables built
    once (as the client's: the same texels and patch size), with the round's fallback patches."""
    scene = built(spec.digest, spec.scene)

    def make():
        parts = pickle.loads(fetch(spec.name))  # its "kind": the client's RadiosityIntegrator class
        b = scene.bundle_parts
        r = parts["kind"](b["scene"], b["atlas"], scene.accel, b["lights"], b["env"], scene.integ,
                                parts["texel_sets"], parts["settings"], parts["dilate"])
        patch_of_texel = r._patch_ids(parts["patch_size"])
        r._lookup_tables(patch_of_texel)
        r.p_tex = int(patch_of_texel.max()) + 1 if r.num_texels else 0
        with _lock:
            _counts["radiosity_builds"] += 1
        return r

    base = _once(scene.guides, ("radiosity", spec.radiosity), make)

    def round_view():  # fb_patch as run() makes it: fallback key -> patch, in order of creation
        v = copy.copy(base)
        v.fb_key = spec.fb_key
        v.fb_patch = np.full(2 * base.scene.num_triangles + base.num_texels, -1, np.int64)
        v.fb_patch[spec.fb_key] = base.p_tex + np.arange(len(spec.fb_key))
        return v

    return _once(scene.guides, ("radiosity-round", spec.radiosity, len(spec.fb_key)), round_view)


def run_rows(spec: RowsSpec) -> dict:
    """Trace a block of form-factor rows: `_trace_chunk` of its sources, as the local bake
    does (the round's sampler over the block's keys alone: a source's numbers depend on its
    key only); plus the rays traced, the seconds and the process."""
    r = _radiosity(spec)
    t = time.perf_counter()
    sampler = r._sampler(spec.keys)
    before = r.accel.rays_traced
    part = r._trace_chunk(sampler, spec.lo, spec.hi, spec.offset, first=spec.lo)
    part["rays_traced"] = int(r.accel.rays_traced - before)  # exact with one thread per worker
    part["seconds"] = time.perf_counter() - t
    part["pid"] = os.getpid()
    with _lock:
        _counts["row_blocks"] += 1
    return part


def stats() -> dict:
    """What this worker process did: ``fetches`` and ``builds`` {digest: times} (1 each: the
    scene is sent to and built on a worker once), guides loaded, chunks run, bundle bytes
    received and build time, object pieces unwrapped (`unwrap`), and whether Blender was ever
    imported here (it must not be)."""
    with _lock:
        return {"pid": os.getpid(), "fetches": dict(_fetches), "builds": dict(_builds), "cached": list(_built),
                "chunks": _counts["chunks"], "guides": _counts["guides"], "unwraps": _counts["unwraps"],
                "row_blocks": _counts["row_blocks"], "radiosity_builds": _counts["radiosity_builds"],
                "bundle_bytes": _counts["bundle_bytes"], "build_ms": _counts["build_ms"],
                "bpy": "bpy" in sys.modules}


def forget(digest: str) -> bool:
    """Drop scene ``digest`` from this worker's cache (the bake that needed it is over)."""
    with _lock:
        b = _built.pop(digest, None)
        _builds.pop(digest, None)
        _fetches.pop(digest, None)
    if b is not None:
        b.close()
    return b is not None


def fingerprint() -> dict:
    """The code a process runs: Python's and the numeric libraries' versions and a digest of
    the baker sources. Client and workers must agree for bit-identical lightmaps."""
    import embreex
    import numba
    import xatlas

    from ..version import __version__

    h = hashlib.sha1()
    root = Path(__file__).resolve().parents[1]
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return {"python": sys.version.split()[0], "numpy": np.__version__, "numba": numba.__version__,
            "embreex": getattr(embreex, "__version__", "?"),
            "xatlas": getattr(xatlas, "__version__", "?"), "baker": __version__,
            "sources": h.hexdigest()[:16]}
