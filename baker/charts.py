"""Lightmap atlases: xatlas charts per object, then one packing of every baked object.

Two stages, so that the slow one is parallel, isolated and cached:

1. **Unwrap** (`unwrap_object`): xatlas segments a mesh into charts and parametrises them.
   An object above PIECE_TRIANGLES is cut into pieces first (`split_pieces`: connected parts
   kept whole where they fit, grouped by a k-d split of their centroids; a larger connected
   part cut the same way), and the pieces unwrap in parallel; xatlas runs one thread per mesh
   at ~0.1-0.2 ms per triangle of connected surface, so pieces are what puts both cores to
   work. Each piece runs alone in a worker process (``forkserver``/``spawn`` context, started
   without re-running the caller's script), so a freeze or crash inside xatlas becomes a
   `ChartError` naming the object instead of a hung or dead bake. Each chart is rescaled so
   its UV area equals its world area (UV unit = metre) and stored in its own coordinates; the
   result is cached on disk under a sha256 of the piece's geometry, the chart options and the
   xatlas version. The pieces' charts are merged back per object in piece order, so the atlas
   is the same whatever the number of workers. Objects that share a mesh (`_instances`: the
   same ``ObjectInfo.mesh_key``, the same shape up to a similarity, a mirror included) unwrap
   once.
2. **Pack**: the charts of every baked object go into one ``xatlas.Atlas`` with
   ``add_uv_mesh`` (charts are kept as they are) and are packed with padding and
   bilinear-safe borders. When the packed atlas would exceed ``max_size`` (or clearly will),
   it is packed at ``resolution = max_size`` and xatlas spreads the charts over several
   atlases, each cropped to what it uses. Packing runs in a worker process too.
   ``workers=0`` runs everything in-process. Three things xatlas does to UV meshes decide
   how the charts are handed over (the reported ``xatlas dropped a packed face`` on a 125k-
   triangle, 120 m model came from the first two):

   - it ignores UV faces of area <= FLT_EPSILON *in the units it is given* (and drops the
     vertices only they use): the charts go in units of 1/PACK_UNITS_PER_TEXEL texel, not
     metres, and a face still under the limit (collapsed by the unwrap: < 2e-9 texel^2) is
     left out and gets a point UV, counted in the atlas' notes;
   - it finds a chart's bounding box from a convex hull on absolute float32 coordinates, so
     a chart far from the origin for its size comes back as a point: charts are laid out on
     shelves in meshes that span at most GROUP_SPAN x their smallest chart (`_chart_groups`);
   - it joins faces whose UVs coincide into one chart: the charts never touch.

   Charts under TINY_CHART texels across (bolts, end caps) are not packed: they take the
   texel of the packed surface nearest to them (`_share_tiny`), rather than xatlas' smallest
   footprint of 8 x 8 texels. Instances are packed as one square each (their shared charts on
   a sheet, `_sheet`), so each instance's UVs are the shared UVs times a scale plus an offset
   (`Instance`, in `Atlas.instances`). Scenes whose charts the layout of earlier versions
   packs exactly (`_legacy_ok`: the bundled scenes) keep it, in metres, block-aligned, and
   their committed layouts with it. Every packed face is checked (`_check_packed`): a
   dropped face, a face in two charts, a collapsed chart is ``E-XATLAS-INVARIANT``.

What xatlas 0.0.11's Python binding does (checked, see tests/test_charts.py):

- ``get_mesh`` returns ``(xref, indices, uvs)`` with uvs normalised by the atlas width and
  height; ``get_mesh_vertex_assignment`` returns ``(atlas, chart)`` per output vertex,
  ``0xFFFFFFFF`` for vertices of dropped (zero-area) faces, whose UVs may be NaN.
- ``add_uv_mesh`` may be called many times (one call per chart group); every output vertex
  keeps its index (``xref`` is the identity) and a chart never spans two atlases. A call
  whose declaration (data pointers and counts) equals an earlier one's is taken as an
  instance of that mesh, and each call scans the earlier ones (quadratic in the number of
  meshes: 50k meshes take 6 s), so the arrays stay alive and the meshes few. ``use_input_mesh_uvs``
  with ``add_mesh(uvs=...)`` also keeps the charts but rescales each one to its own 3D area,
  so we normalise ourselves and use ``add_uv_mesh``.
- The packer snaps each chart's bounding box to whole texels by stretching it a little (up to
  ~3 texels on small charts, with ``blockAlign`` more), so the achieved density is
  ``texels_per_unit`` or somewhat more, never less (unless a chart is larger than
  ``max_size``, which xatlas then shrinks to fit).
- No progress callback, no cancel, no thread control; ``generate`` holds the GIL.

Texel convention of `Atlas.uvs`: v = 0 is the bottom of the image (Blender); texel
(column x, row y, row 0 at the top) covers u in [x/W, (x+1)/W], v in [1-(y+1)/H, 1-y/H].
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import multiprocessing
import os
import sys
import time
import types
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xatlas

from .errors import ChartError, InputError, SettingsError
from .scene import triangle_areas

FORMAT = 3  # bump when the cached chart format or the unwrap policy changes
INPROCESS_MAX_TRIANGLES = 0  # objects up to this size unwrap in-process (0: every one in a worker)
# objects above this many triangles unwrap in pieces (`split_pieces`), in parallel: xatlas runs
# one thread per mesh, at ~0.1-0.2 ms per triangle of connected surface
PIECE_TRIANGLES = 20_000
# the packer's UV unit: 1/16 texel, so xatlas' zero-area test (UV area <= FLT_EPSILON units^2)
# only drops faces below 2e-9 texel^2, whatever the texel density (in metres, as before, a
# 1 mm^2 face at 1 texel/m met it)
PACK_UNITS_PER_TEXEL = 16.0
# xatlas' 4 x 4 block alignment widens every chart to 3, 7, 11... texels plus padding: a 5 cm
# window frame at 2 texels/m becomes 3 texels wide. Off for scenes past the small-scene layout
# (`_legacy_ok`); the bundled scenes keep it, and their layouts
BLOCK_ALIGN = False
TINY_CHART = 0.5  # texels: a chart smaller than this across shares its neighbour's texel
_EPS32 = float(np.finfo(np.float32).eps)
MAX_TEXELS = 2 ** 28
MAX_ATLASES = 64
UNWRAP_RESOLUTION = 2048  # per-object unwrap packs at ~this size so chart snapping is negligible
# ... but never finer than this many unwrap texels per lightmap texel: xatlas' cost grows with
# the pixels it packs (20 ms for a 12-triangle box at 2048), and at their own density small
# objects would be packed up to 300 times finer than the lightmap needs (a floor of 120 props
# would spend seconds unwrapping); 1/128 of a texel is exact enough
UNWRAP_OVERSAMPLE = 128
UNWRAP_TPU = "unwrap_texels_per_unit"  # the options' key for a capped unwrap density
_NO_CHART = 0xFFFFFFFF

_default = object()


@dataclass(frozen=True)
class Atlas:
    """Lightmap UVs of every scene triangle.

    uvs:          (T, 3, 2) float32 lightmap UV of every triangle corner, in [0, 1];
                  v = 0 is the bottom of the image. Zeros for unbaked objects.
    tri_atlas:    (T,) int32 atlas index of each triangle, -1 for unbaked objects. This is
                  the authority: xatlas may spread one object's charts over several atlases.
    object_atlas: (num_objects,) int32 the atlas holding most of the object's triangles
                  (-1: unbaked) -- what a single-atlas-per-object consumer (Blender's image
                  per object) should use.
    sizes:        (width, height) of each atlas
    texels_per_unit: texel density asked for (texels per metre)
    padding:      texels kept free around each chart
    instances:    `Instance` of every object that shares an unwrap (``ObjectInfo.mesh_key``)
    notes:        what packing repaired, one sentence each (manifest warnings)
    """

    uvs: np.ndarray
    tri_atlas: np.ndarray
    object_atlas: np.ndarray
    sizes: tuple[tuple[int, int], ...]
    texels_per_unit: float
    padding: int
    instances: tuple = ()  # tuple[Instance, ...], object order
    notes: tuple[str, ...] = ()  # repairs made while packing, for the manifest's warnings

    @property
    def count(self) -> int:
        return len(self.sizes)

    def instance_records(self, scene) -> list[dict]:
        """The manifest's ``instances``: one dict per `Instance`, objects by name:
        ``{"object", "source", "atlas", "scale": [su, sv], "offset": [ou, ov], "world_scale",
        "mirrored"}`` (lightmap UV = shared unwrap UV x scale + offset)."""
        name = [o.name for o in scene.objects]
        return [{"object": name[r.object], "source": name[r.source], "atlas": r.atlas,
                 "scale": [float(x) for x in r.scale], "offset": [float(x) for x in r.offset],
                 "world_scale": r.world_scale, "mirrored": r.mirrored} for r in self.instances]


@dataclass(frozen=True)
class Instance:
    """Where one instance of a shared unwrap lies in the atlas: its lightmap UVs are
    ``block_uv * scale + offset`` (per axis), ``block_uv`` the shared unwrap in [0, 1]^2 (the
    same for every instance of ``source``, as a game engine's per-instance lightmap scale and
    offset expect). object / source: object indices (the source is also an instance of itself);
    atlas: its atlas; world_scale: its size over the source's (the similarity's scale, so the
    texel density is the same on every instance); mirrored: its triangles' corners 1 and 2 are
    the source's 2 and 1."""

    object: int
    source: int
    atlas: int
    scale: tuple[float, float]
    offset: tuple[float, float]
    world_scale: float = 1.0
    mirrored: bool = False


# ----------------------------------------------------------------------------- helpers

def _uv_area(u: np.ndarray) -> np.ndarray:
    """(T,3,2) corner UVs -> (T,) float64 signed area."""
    u = u.astype(np.float64)
    e1 = u[:, 1] - u[:, 0]
    e2 = u[:, 2] - u[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _degenerate(scene) -> np.ndarray:
    """(T,) bool triangles of zero world area (same threshold as scene.validate)."""
    p = scene.triangle_positions()
    ext = float(np.ptp(scene.positions, axis=0).max()) if len(scene.positions) else 0.0
    return 2.0 * triangle_areas(p) <= 1e-12 * max(ext, 1e-6) ** 2


def _baked_objects(scene) -> list[int]:
    return [i for i, o in enumerate(scene.objects) if o.bake]


DENSITY_TEXELS = 256 ** 2  # surface texels of a scene up to DENSITY_AREA
DENSITY_AREA = 2000.0  # m^2 of baked surface (every bundled scene is below: the courtyard ~1000)


def default_texels_per_unit(scene) -> float:
    """The default texel density (texels per metre), from the baked surface area A (m^2):
    DENSITY_TEXELS (256 x 256) texels over the whole surface up to DENSITY_AREA, and beyond it
    a budget that grows as sqrt(A / DENSITY_AREA), i.e. with the scene's linear size:

        texels = 256^2 x max(1, sqrt(A / 2000 m^2)),   texels_per_unit = sqrt(texels / A)

    A 2 m box (24 m^2) gets ~52 texels/m (2 cm texels) and every bundled scene keeps its
    density; a 120 m building (~85 000 m^2) gets ~2.2 texels/m (45 cm texels, ~420k texels
    of surface: one 2048^2 atlas with its charts' padding); texels grow 10x from a 2000 m^2
    interior to a 0.2 km^2 city block. Holding the texel count fixed (256^2 for any scene) gave
    the building 1 m texels, less than one per window; growing it with the area (a fixed
    density) would give a city block minutes of tracing per sample."""
    baked = np.isin(scene.tri_object, _baked_objects(scene))
    area = float(triangle_areas(scene.triangle_positions()[baked]).sum())
    if not np.isfinite(area) or area <= 0:
        return 1.0
    if area <= DENSITY_AREA:
        return float(np.sqrt(DENSITY_TEXELS) / np.sqrt(area))
    return float(np.sqrt(DENSITY_TEXELS * float(np.sqrt(area / DENSITY_AREA)) / area))


def default_cache_dir() -> Path:
    """``charts/`` under `baker.io.cache_root` ($BAKER_CACHE_DIR, else ~/.cache/baker)."""
    from .io import cache_root

    return cache_root() / "charts"


def chart_options_for(num_triangles: int, area: float) -> dict:
    """xatlas ChartOptions for one object. Large meshes get bounded charts (xatlas' chart
    growing is super-linear in chart size): about 4000 triangles' worth of area each."""
    opts = {"max_chart_area": 0.0, "max_boundary_length": 0.0}
    if num_triangles > 8000 and area > 0:
        a = area * 4000.0 / num_triangles
        opts = {"max_chart_area": float(a), "max_boundary_length": float(8.0 * np.sqrt(a))}
    return opts


def _xatlas_chart_options(opts: dict):
    co = xatlas.ChartOptions()
    for k, v in opts.items():
        if k != UNWRAP_TPU:
            setattr(co, k, v)
    return co


def _own_density(area: float) -> float:
    """Texels per metre that put an object of ``area`` m^2 about UNWRAP_RESOLUTION across."""
    return float(UNWRAP_RESOLUTION / np.sqrt(area / 0.6)) if area > 0 else 1.0


def unwrap_density(area: float, texels_per_unit: float) -> float | None:
    """The texels per metre an object of ``area`` m^2 is unwrapped at, where the lightmap's
    density caps it (UNWRAP_OVERSAMPLE x ``texels_per_unit``), else None (the object's own
    `_own_density`; the options, and with them the cache key, stay as they were)."""
    if not area > 0:
        return None
    cap = UNWRAP_OVERSAMPLE * float(texels_per_unit)
    return float(cap) if _own_density(area) > cap else None


def cache_key(positions: np.ndarray, triangles: np.ndarray, options: dict) -> str:
    h = hashlib.sha256()
    h.update(f"baker-charts/{FORMAT}/xatlas-{xatlas.__version__}/{UNWRAP_RESOLUTION}".encode())
    h.update(json.dumps(options, sort_keys=True).encode())
    p = np.ascontiguousarray(positions, np.float32)
    t = np.ascontiguousarray(triangles, np.int32)
    h.update(np.array(p.shape + t.shape, np.int64).tobytes())
    h.update(p.tobytes())
    h.update(t.tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------- unwrap stage

UNWRAP_CALLS = 0  # in-process unwraps (tests count cache hits with it)


def unwrap_object(positions: np.ndarray, triangles: np.ndarray, options: dict) -> dict:
    """Charts of one mesh (local vertex indices), alone, packed at UNWRAP_RESOLUTION texels
    across (or at ``options[UNWRAP_TPU]`` texels per metre, if set: `unwrap_density`).

    Returns a dict of arrays:
      idx   (T,3) int32   chart-vertex indices of each triangle (same order as ``triangles``)
      xref  (C,) int32    input vertex of each chart vertex
      uv    (C,2) float64 chart-vertex UV in metres (each chart: UV area == world area), each
                          chart's own coordinates (its lower-left corner at the origin)
      chart (C,) int32    chart of each chart vertex, -1 for vertices of dropped faces
    A triangle is *dropped* (zero area: xatlas gives it no chart) when any corner has chart -1.
    Raises ChartError(E-XATLAS-INVARIANT) if xatlas' output breaks its contract.
    """
    global UNWRAP_CALLS
    UNWRAP_CALLS += 1
    p = np.ascontiguousarray(positions, np.float32)
    t = np.ascontiguousarray(triangles, np.uint32)
    T = len(t)
    area = float(triangle_areas(p[t.astype(np.int64)]).sum())
    a = _new_atlas()
    a.add_mesh(p, t)
    po = xatlas.PackOptions()
    po.texels_per_unit = float(options.get(UNWRAP_TPU) or _own_density(area))
    po.padding = 0
    po.bilinear = False
    po.blockAlign = False
    a.generate(chart_options=_xatlas_chart_options(options), pack_options=po)
    xref, idx, uv = a.get_mesh(0)
    if a.atlas_count > 0:
        _, chart = a.get_mesh_vertex_assignment(0)
    else:  # every face dropped
        chart = np.full(len(xref), _NO_CHART, np.uint32)
    _check(idx.shape == (T, 3), f"xatlas returned {idx.shape} indices for {T} triangles")
    _check(len(xref) == len(uv) == len(chart), "xatlas vertex arrays disagree in length")
    _check(len(xref) == 0 or int(xref.max()) < len(p), "xatlas vertex xref out of range")
    _check(len(xref) == 0 or int(idx.max()) < len(xref), "xatlas index out of range")
    _check(np.array_equal(xref[idx], t), "xatlas output triangles do not match the input")
    chart = np.where(chart == _NO_CHART, -1, chart.astype(np.int64)).astype(np.int32)
    idx = idx.astype(np.int32)
    live = chart >= 0
    _check(bool(np.isfinite(uv[live]).all()), "xatlas returned NaN UVs for a chart")
    uvm = np.zeros((len(xref), 2), np.float64)
    uvm[live] = uv[live].astype(np.float64) * [a.width, a.height]
    # each chart: UV area = world area (metres), scaled about its centroid
    tri_chart = chart[idx].min(axis=1)
    keep = tri_chart >= 0
    if keep.any():
        wa = triangle_areas(p[t[keep].astype(np.int64)])
        ua = np.abs(_uv_area(uvm[idx[keep]]))
        n = int(chart.max()) + 1
        sw = np.bincount(tri_chart[keep], wa, n)
        su = np.bincount(tri_chart[keep], ua, n)
        s = np.sqrt(np.where(su > 0, sw / np.where(su > 0, su, 1), 1.0))
        cnt = np.bincount(chart[live], minlength=n)
        cen = np.stack([np.bincount(chart[live], uvm[live, k], n) for k in range(2)], 1)
        cen /= np.maximum(cnt, 1)[:, None]
        c = chart[live]
        uvm[live] = (uvm[live] - cen[c]) * s[c][:, None]
        # each chart on its own, its lower-left corner at the origin: the pack stage lays them
        # out (`_shelf`) in lightmap texels, so a big object's grid of charts never reaches
        # the coordinates where float32 rounds small faces to zero area
        lo = np.full((n, 2), np.inf)
        np.minimum.at(lo, c, uvm[live])
        uvm[live] -= lo[c]
    return {"idx": idx, "xref": xref.astype(np.int32), "uv": uvm, "chart": chart}


def _check(ok: bool, what: str) -> None:
    if not ok:
        raise ChartError(what, subject="xatlas", code="E-XATLAS-INVARIANT",
                         fix="report this mesh as a bug; try --keep-uvs with your own UVs")


def _worker_target(positions, triangles, options):
    return unwrap_object(positions, triangles, options)


def _load_cached(path: Path | None):
    if path is None or not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in ("idx", "xref", "uv", "chart")}
    except (OSError, ValueError, KeyError):
        return None


def _store_cached(path: Path | None, res: dict) -> None:
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **res)
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache is not an error


@contextlib.contextmanager
def _no_main_reimport():
    """Start worker processes without re-running the caller's main script in them.

    forkserver / spawn children import ``__main__`` again from its file, so a script that
    calls `build_atlas` without an ``if __name__ == "__main__"`` guard would bake again in every
    worker (or fail, for code read from stdin). While the workers start, ``__main__`` is a
    bare module: the children only need baker's own importable functions."""
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__mp_main__")
    try:
        yield
    finally:
        if main is not None:
            sys.modules["__main__"] = main


def _mp_context():
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _kill_pool(ex: ProcessPoolExecutor) -> None:
    procs = list(getattr(ex, "_processes", {}).values())  # no public terminate in 3.11
    for pr in procs:
        try:
            pr.terminate()
        except Exception:
            pass
    ex.shutdown(wait=False, cancel_futures=True)
    for pr in procs:
        pr.join(timeout=2.0)


def _run_workers(jobs: dict, names: dict, workers: int, timeout: float, target=None) -> dict:
    """jobs: {object index: (positions, triangles, options)} -> {object index: result}
    (``target``: the function run in the workers, default `_worker_target`)."""
    target = target or _worker_target
    results: dict = {}
    if not jobs:
        return results
    deadline = time.monotonic() + timeout
    ex = ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs))), mp_context=_mp_context())
    with _no_main_reimport():  # the pool starts its processes on the first submit
        futs = {ex.submit(target, *args): i for i, args in jobs.items()}
    crashed: list[int] = []
    try:
        pending = set(futs)
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            done, pending = wait(pending, timeout=left, return_when=FIRST_EXCEPTION)
            for f in done:
                try:
                    results[futs[f]] = f.result()
                except BrokenProcessPool:
                    crashed.append(futs[f])
            if crashed:
                crashed += [futs[f] for f in pending]
                pending = set()
        if pending:
            i = min(futs[f] for f in pending)
            raise ChartError(f"xatlas did not finish unwrapping within {timeout:g} s",
                             subject=f'object "{names[i]}"', code="E-XATLAS-TIMEOUT",
                             fix="simplify the mesh (decimate), raise the timeout, or unwrap "
                                 "it yourself and bake with --keep-uvs")
    finally:
        _kill_pool(ex)
    if crashed:
        # the pool is broken for everyone: find the culprit by running each one alone
        for i in sorted(crashed):
            left = max(deadline - time.monotonic(), 1.0)
            if len(crashed) == 1:
                bad = True
            else:
                try:
                    results.update(_run_workers({i: jobs[i]}, names, 1, left, target))
                    bad = False
                except ChartError as e:
                    if e.code == "E-XATLAS-TIMEOUT":
                        raise
                    bad = True
            if bad:
                raise ChartError("xatlas crashed while unwrapping the mesh",
                                 subject=f'object "{names[i]}"', code="E-XATLAS-CRASH",
                                 fix="clean up the mesh (merge by distance, delete loose "
                                     "geometry) or unwrap it yourself and bake with --keep-uvs")
    return results


def split_pieces(positions: np.ndarray, triangles: np.ndarray,
                 max_triangles: int | None = None) -> list[np.ndarray]:
    """Pieces of one mesh that xatlas unwraps apart (in parallel): lists of triangle indices.

    positions (V,3), triangles (T,3) local indices -> [(n_k,) int64 ascending triangle
    indices], every triangle in exactly one piece, each piece at most ``max_triangles``
    (default PIECE_TRIANGLES) unless it is the whole mesh. Connected pieces (by shared
    vertices) are kept whole where they fit and grouped with their spatial neighbours (a k-d
    split of their centroids, weighted by triangle count); a connected piece larger than the
    limit is cut the same way, by its triangles' centroids (its charts then end at the cut).
    Deterministic: it depends on the mesh alone."""
    limit = PIECE_TRIANGLES if max_triangles is None else int(max_triangles)
    T = len(triangles)
    if T <= limit:
        return [np.arange(T, dtype=np.int64)]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = np.asarray(triangles, np.int64)
    V = len(positions)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]]])
    g = coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(V, V)).tocsr()
    n, lab = connected_components(g, directed=False)
    comp = lab[t[:, 0]]
    cen = np.asarray(positions, np.float64)[t].mean(axis=1)
    order = np.argsort(comp, kind="stable")
    bounds = np.searchsorted(comp[order], np.arange(n + 1))
    atoms = []
    for c in range(n):
        tri = order[bounds[c]:bounds[c + 1]]
        if len(tri) == 0:
            continue
        atoms += _kd_split(tri, cen[tri], np.ones(len(tri)), limit) if len(tri) > limit else [tri]
    sizes = np.array([len(x) for x in atoms], np.float64)
    acen = np.array([cen[x].mean(axis=0) for x in atoms])
    groups = _kd_split(np.arange(len(atoms)), acen, sizes, limit)
    return [np.sort(np.concatenate([atoms[k] for k in grp])) for grp in groups]


def _kd_split(items: np.ndarray, cen: np.ndarray, weight: np.ndarray, limit: int) -> list[np.ndarray]:
    """Split ``items`` (n,) with centroids (n,3) and weights (n,) by the weighted median along
    the widest axis until each group weighs at most ``limit`` (or is one item)."""
    out, stack = [], [(items, cen, weight)]
    while stack:
        it, c, w = stack.pop()
        if w.sum() <= limit or len(it) <= 1:
            out.append(it)
            continue
        ax = int(np.argmax(np.ptp(c, axis=0)))
        o = np.argsort(c[:, ax], kind="stable")
        cw = np.cumsum(w[o])
        k = int(np.clip(np.searchsorted(cw, cw[-1] / 2), 1, len(it) - 1))
        stack.append((it[o[k:]], c[o[k:]], w[o[k:]]))
        stack.append((it[o[:k]], c[o[:k]], w[o[:k]]))
    return out


def _object_mesh(scene, i: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions (V,3) float32, triangles (T,3) int64 local) of object ``i``."""
    o = scene.objects[i]
    tris = scene.triangles[scene.object_triangles(i)].astype(np.int64) - o.vert_start
    return scene.positions[o.vert_start:o.vert_start + o.vert_count], tris


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float]:
    """The similarity ``dst ~ s R src + t`` (R orthogonal, a mirror allowed) fitting (V,3)
    points best (Umeyama). Returns (s, R (3,3), t (3,), the largest residual in dst units)."""
    x = np.asarray(src, np.float64)
    y = np.asarray(dst, np.float64)
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    var = float((xc ** 2).sum() / len(x))
    if var <= 0:
        return 1.0, np.eye(3), my - mx, float(np.abs(yc).max())
    u, d, vt = np.linalg.svd(yc.T @ xc / len(x))
    r = u @ vt
    s = float(d.sum() / var)
    t = my - s * r @ mx
    res = float(np.linalg.norm(y - (s * x @ r.T + t), axis=1).max())
    return s, r, t, res


def _instances(scene, objs: list[int]) -> dict[int, tuple[int, float, bool]]:
    """Objects that share one unwrap: {object: (source object, scale, mirrored)} for every
    member of a group of 2 or more baked objects with the same non-empty ``mesh_key``, the
    same local triangles (corners 1 and 2 swapped where the instance is mirrored) and the
    source's shape up to a similarity (residual below 1e-5 of its size). The source is the
    group's first object; a member that does not match unwraps on its own."""
    groups: dict[str, list[int]] = {}
    for i in objs:
        k = getattr(scene.objects[i], "mesh_key", "")
        if k:
            groups.setdefault(k, []).append(i)
    out: dict = {}
    for members in groups.values():
        src = members[0]
        ps, ts = _object_mesh(scene, src)
        found = []
        for j in members[1:]:
            pj, tj = _object_mesh(scene, j)
            if pj.shape != ps.shape or tj.shape != ts.shape:
                continue
            if np.array_equal(tj, ts):
                mirrored = False
            elif np.array_equal(tj, ts[:, [0, 2, 1]]):
                mirrored = True
            else:
                continue
            sc, r, _, res = similarity(ps, pj)
            size = float(np.ptp(np.asarray(pj, np.float64), axis=0).max())
            if not (sc > 0 and res <= 1e-5 * max(size, 1e-9)):
                continue
            if (np.linalg.det(r) < 0) != mirrored:
                continue  # a mirror without the swapped corners (or the reverse) flips the faces
            found.append((j, sc, mirrored))
        if found:
            out[src] = (src, 1.0, False)
            out.update({j: (src, sc, m) for j, sc, m in found})
    return out


def _unwrap_all(scene, objs: list[int], cache_dir, workers, timeout, progress, tpu,
                sources: list[int] | None = None, unwrap_on=None) -> dict:
    """Charts of each object in ``sources`` (default ``objs``), unwrapped piece by piece
    (`split_pieces`) in worker processes (or on ``unwrap_on``, see `build_atlas`), cached per
    piece; the pieces' charts are merged back into one dict per object in the format of
    `unwrap_object` (chart ids numbered piece after piece, so the result is the same whatever
    the number of workers and wherever they run)."""
    sources = objs if sources is None else sources
    jobs: dict = {}
    paths: dict = {}
    got: dict = {}
    names: dict = {}
    plan: dict = {}
    for i in sources:
        o = scene.objects[i]
        pos, tris = _object_mesh(scene, i)
        pieces = split_pieces(pos, tris)
        plan[i] = []
        for k, sel in enumerate(pieces):
            pt = tris[sel]
            used, local = np.unique(pt, return_inverse=True)
            pp = pos[used]
            pl = local.reshape(-1, 3)
            plan[i].append((sel, used))
            area = float(triangle_areas(pp[pl]).sum())
            opts = chart_options_for(len(pl), area)
            capped = unwrap_density(area, tpu)
            if capped is not None:
                opts = {**opts, UNWRAP_TPU: capped}
            path = None
            if cache_dir is not None:
                key = cache_key(pp, pl, opts)
                path = Path(cache_dir) / key[:2] / f"{key}.npz"
            paths[(i, k)] = path
            names[(i, k)] = o.name
            hit = _load_cached(path)
            if hit is not None and hit["idx"].shape == (len(pl), 3):
                got[(i, k)] = hit
            else:
                jobs[(i, k)] = (np.ascontiguousarray(pp, np.float32), pl.astype(np.int32), opts)
    nw = workers if workers is not None else max(1, (os.cpu_count() or 1))
    inproc = {j: a for j, a in jobs.items()
              if (nw <= 0 and unwrap_on is None) or len(a[1]) <= INPROCESS_MAX_TRIANGLES}
    remote = {j: a for j, a in jobs.items() if j not in inproc}
    done = 0
    for j, args in inproc.items():
        try:
            got[j] = unwrap_object(*args)
        except ChartError as e:
            raise ChartError(e.message, subject=f'object "{names[j]}"', code=e.code, fix=e.fix) from None
        _store_cached(paths[j], got[j])
        done += 1
        if progress:
            progress(done / max(len(jobs), 1) * 0.8, f'unwrapped "{names[j]}"')
    if unwrap_on is None:
        ran, where = _run_workers(remote, names, nw, timeout), "in workers"
    else:  # the same unwrap_object on the same arrays, elsewhere: the same charts
        ran, where = unwrap_on.run(remote, names, timeout), "on the cluster"
    for j, res in ran.items():
        got[j] = res
        _store_cached(paths[j], res)
    if progress and remote:
        progress(0.8, f"unwrapped {len(remote)} pieces {where}")
    charts: dict = {}
    for i in sources:
        if len(plan[i]) == 1:
            r, used = got[(i, 0)], plan[i][0][1]
            charts[i] = {**r, "xref": used[r["xref"]].astype(np.int32)}  # object vertex ids
            continue
        T = scene.objects[i].tri_count
        idx = np.zeros((T, 3), np.int32)
        xr, uv, ch = [], [], []
        nv = nc = 0
        for k, (sel, used) in enumerate(plan[i]):
            r = got[(i, k)]
            idx[sel] = r["idx"] + nv
            xr.append(used[r["xref"]].astype(np.int32))
            uv.append(r["uv"])
            ch.append(np.where(r["chart"] >= 0, r["chart"] + nc, -1).astype(np.int32))
            nv += len(r["xref"])
            nc += max(int(r["chart"].max()) + 1, 0) if len(r["chart"]) else 0
        charts[i] = {"idx": idx, "xref": np.concatenate(xr), "uv": np.concatenate(uv),
                     "chart": np.concatenate(ch)}
    return charts


# ----------------------------------------------------------------------------- pack stage

class _Packed:
    """What `build_atlas` reads of a packed ``xatlas.Atlas``, as plain arrays (picklable, so
    packing can run in a worker process)."""

    def __init__(self, a, n_meshes: int):
        self.width, self.height = int(a.width), int(a.height)
        self.atlas_count, self.chart_count = int(a.atlas_count), int(a.chart_count)
        self.meshes = [tuple(np.asarray(x) for x in a.get_mesh(k)) for k in range(n_meshes)]
        self.assignments = [tuple(np.asarray(x) for x in a.get_mesh_vertex_assignment(k))
                            for k in range(n_meshes)]

    def get_mesh(self, k):
        return self.meshes[k]

    def get_mesh_vertex_assignment(self, k):
        return self.assignments[k]


def _pack_target(uv_meshes, tpu, padding, resolution, block_align=True) -> _Packed:
    return _Packed(_pack(uv_meshes, tpu, padding, resolution, block_align), len(uv_meshes))


def _pack_isolated(uv_meshes, tpu, padding, resolution, workers, timeout, block_align=True) -> _Packed:
    """Pack in a worker process (time limit, crash -> ChartError) unless workers == 0."""
    args = (uv_meshes, tpu, padding, resolution) + (() if block_align else (False,))
    if workers == 0:
        return _pack_target(*args)
    res = _run_workers({-1: args}, {-1: "all objects (packing)"}, 1, timeout, _pack_target)
    return res[-1]


def _new_atlas():
    """An ``xatlas.Atlas`` that is never destroyed. xatlas::Destroy can deadlock joining its
    task threads (seen in CI: the main thread stuck in TaskScheduler::~TaskScheduler ->
    std::thread::join, after the unwrap had finished), so the object gets one reference that is
    never released: its memory goes with the process. Worker processes are terminated, not shut
    down, so nothing waits on those threads; in-process use (``workers=0``) leaks a little."""
    a = xatlas.Atlas()
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(a))
    return a


def _pack(uv_meshes: list[tuple[np.ndarray, np.ndarray]], tpu: float, padding: int,
          resolution: int, block_align: bool = True):
    a = _new_atlas()
    # xatlas takes a mesh whose declaration (data pointers and counts) equals an earlier one's
    # for an instance of it: every array stays alive until generate() has copied them all
    alive = [(np.ascontiguousarray(uv, np.float32), np.ascontiguousarray(idx, np.uint32))
             for uv, idx in uv_meshes]
    for uv, idx in alive:
        a.add_uv_mesh(uv, idx)
    po = xatlas.PackOptions()
    po.texels_per_unit = float(tpu)
    po.padding = int(padding)
    po.bilinear = True
    po.blockAlign = bool(block_align)
    po.resolution = int(resolution)
    a.generate(pack_options=po)
    return a


def _check_settings(scene, tpu, max_size, padding, objs):
    if not isinstance(max_size, (int, np.integer)) or not 16 <= max_size <= 16384:
        raise SettingsError(f"atlas size {max_size!r} is out of range", subject="max_size",
                            fix="use a size between 16 and 16384 texels", code="E-ATLAS-SIZE")
    if not isinstance(padding, (int, np.integer)) or not 2 <= padding <= 64:
        raise SettingsError(f"padding {padding!r} is out of range (bilinear filtering needs "
                            f"at least 2 texels)", subject="padding",
                            fix="use a padding between 2 and 64 texels", code="E-PADDING")
    try:
        ok = np.isfinite(float(tpu)) and float(tpu) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise SettingsError(f"texel density {tpu!r} must be a positive number",
                            subject="texels_per_unit",
                            fix="set texels per unit (metre) above 0, e.g. 32", code="E-TEXEL-DENSITY")
    baked = np.isin(scene.tri_object, objs)
    area = float(triangle_areas(scene.triangle_positions()[baked]).sum())
    texels = area * float(tpu) ** 2
    n_atlas = texels / (0.5 * max_size * max_size)
    if texels > MAX_TEXELS or n_atlas > MAX_ATLASES:
        raise SettingsError(
            f"texel density {float(tpu):g}/m over {area:.3g} m^2 needs ~{texels:.3g} texels "
            f"(~{int(np.ceil(n_atlas))} atlases of {max_size}^2; limits {MAX_TEXELS} texels, "
            f"{MAX_ATLASES} atlases)", subject="texels_per_unit",
            fix=f"lower texels per unit to at most "
                f"{np.sqrt(min(MAX_TEXELS, MAX_ATLASES * 0.5 * max_size ** 2) / max(area, 1e-12)):.3g} "
                f"or raise max_size", code="E-ATLAS-TOO-BIG")


def build_atlas(scene, *, texels_per_unit: float | None = None, max_size: int = 2048,
                padding: int = 2, keep_uvs: bool = False, cache_dir: Path | None = _default,
                workers: int | None = None, timeout: float = 600.0, progress=None, unwrap_on=None) -> Atlas:
    """Lightmap UVs for every baked object of ``scene``.

    texels_per_unit: texels per metre (None: `default_texels_per_unit`)
    max_size:        largest atlas width/height; beyond it xatlas makes more atlases
    padding:         free texels around every chart (>= 2, bilinear-safe)
    keep_uvs:        use ``scene.lightmap_uvs`` / ``scene.lightmap_atlas`` as they are
    cache_dir:       per-object chart cache (default ``$BAKER_CACHE_DIR/charts``, else
                     ``~/.cache/baker/charts``; None: no cache)
    workers:         worker processes for large objects (None: CPU count; 0: all in-process)
    timeout:         seconds the worker unwraps may take in all (E-XATLAS-TIMEOUT)
    progress:        optional ``progress(fraction, message)``
    unwrap_on:       where the unwraps that miss the cache run instead of local worker
                     processes: an object whose ``run(jobs, names, timeout)`` returns
                     ``{job: unwrap_object(*jobs[job])}`` for ``jobs`` {job: (positions,
                     triangles, options)} (`baker.distributed.unwrap.ClusterUnwrap`: a Dask
                     cluster); None: here
    Raises SettingsError (E-TEXEL-DENSITY, E-ATLAS-TOO-BIG, E-ATLAS-SIZE, E-PADDING),
    InputError (E-NO-LIGHTMAP-UV, E-BAD-LIGHTMAP-UV), ChartError (E-XATLAS-*).
    """
    objs = _baked_objects(scene)
    if not objs:
        raise InputError("no object is marked for baking", subject="scene",
                         fix="enable lightmap baking on at least one object", code="E-NOTHING-TO-BAKE")
    tpu = default_texels_per_unit(scene) if texels_per_unit is None else texels_per_unit
    _check_settings(scene, tpu, max_size, padding, objs)
    tpu = float(tpu)
    if keep_uvs:
        return _keep_uvs(scene, objs, tpu, max_size, padding)
    if cache_dir is _default:
        cache_dir = default_cache_dir()
    inst = _instances(scene, objs)
    sources = [i for i in objs if inst.get(i, (i,))[0] == i]
    charts = _unwrap_all(scene, objs, cache_dir, workers, timeout, progress, tpu, sources, unwrap_on)

    # pack input: one uv mesh per object (its charts on shelves, in PACK_UNITS_PER_TEXEL units
    # per lightmap texel), one square per instance of a shared unwrap
    entries, kept, sheets, notes = [], {}, {}, []
    collapsed_total, collapsed_area = 0, 0.0
    smin: dict = {}
    for src, sc, _ in inst.values():
        smin[src] = min(smin.get(src, np.inf), sc)
    normal = [i for i in objs if i not in inst]
    grids = {i: _grid(charts[i]) for i in normal}
    legacy = _legacy_ok(grids, charts, tpu)
    scale = 1.0 if legacy else tpu * PACK_UNITS_PER_TEXEL  # metres -> the packer's units
    # charts under TINY_CHART texels across share a texel of the surface nearest to them
    # (`_share_tiny`) rather than take xatlas' smallest footprint, ~8 x 8 texels with padding
    # and block alignment (a 120 m building's 17k bolt and cap charts: a quarter of its atlas)
    tiny = {i: _chart_boxes(charts[i]).max(axis=1) * tpu < TINY_CHART for i in normal}
    if not any((~t).any() for t in tiny.values()) and not inst:
        tiny = {i: np.zeros_like(t) for i, t in tiny.items()}  # nothing to share with
    shared = {}
    for i in objs:
        src, sc, mirrored = inst.get(i, (i, 1.0, False))
        c = charts[src]
        keep = (c["chart"][c["idx"]] >= 0).all(axis=1)
        if i in tiny and tiny[i].any():
            shared[i] = keep & tiny[i][np.maximum(c["chart"][c["idx"][:, 0]], 0)]
            keep &= ~shared[i]
        if i in inst:
            if src not in sheets:
                sheets[src] = _sheet(c, (padding + 2.0) / (tpu * smin[src]))
            block_uv, side = sheets[src]
            L = side * sc * scale
            quad = np.array([[0, 0], [L, 0], [L, L], [0, L]], np.float32)
            entries.append(("proxy", i, quad, np.array([[0, 1, 2], [0, 2, 3]], np.uint32), None))
            kept[i] = keep
            continue
        if legacy:
            groups = [(np.flatnonzero(keep), np.arange(len(c["uv"])), grids[i].astype(np.float32))]
        else:
            groups = _chart_groups(c, keep, scale)
        for faces, verts, u32 in groups:
            remap = np.full(len(c["uv"]), -1, np.int64)
            remap[verts] = np.arange(len(verts))
            fidx = remap[c["idx"][faces]]
            # xatlas ignores UV faces of area <= FLT_EPSILON (in the units it is given) and drops
            # their lone vertices; such a face (< 2e-9 texel^2 here: collapsed by the unwrap)
            # covers no texel, so it is left out of the pack and gets a point UV like a
            # zero-area face
            collapsed = np.abs(_uv_area(u32[fidx])) <= 4.0 * _EPS32
            if collapsed.any():
                collapsed_total += int(collapsed.sum())
                rows = faces[collapsed] + scene.objects[i].tri_start
                collapsed_area += float(triangle_areas(scene.positions[scene.triangles[rows]]).sum())
                keep[faces[collapsed]] = False
                faces, fidx = faces[~collapsed], fidx[~collapsed]
            if len(faces):
                entries.append(("object", i, u32, fidx.astype(np.uint32), faces))
        kept[i] = keep
    if not entries:
        raise InputError("every baked face has zero area", subject="scene",
                         fix="fix the meshes or disable baking on them", code="E-DEGENERATE-MESH")
    uvm = [(uv, idx) for _, _, uv, idx, _ in entries]
    ptpu = tpu / scale
    # a scene whose charts clearly need several atlases packs once, at max_size (packing it
    # whole first, only to find it too big, doubled a big scene's packing time)
    foot = 0.0
    for i in objs:
        src, sc, _ = inst.get(i, (i, 1.0, False))
        box = np.array([[sheets[src][1]] * 2]) * sc if i in inst else _chart_boxes(charts[src])
        foot += float(((box[:, 0] * tpu + 2 * padding + 1) * (box[:, 1] * tpu + 2 * padding + 1)).sum())
    a = None
    if foot <= 2.0 * max_size * max_size:
        a = _pack_isolated(uvm, ptpu, padding, 0, workers, timeout, legacy or BLOCK_ALIGN)
    if a is None or max(a.width, a.height) > max_size:
        a = _pack_isolated(uvm, ptpu, padding, max_size, workers, timeout, legacy or BLOCK_ALIGN)
    if a.atlas_count > MAX_ATLASES:
        raise SettingsError(f"the charts need {a.atlas_count} atlases of {max_size}^2",
                            subject="texels_per_unit", code="E-ATLAS-TOO-BIG",
                            fix="lower texels per unit or raise max_size")
    W, H = a.width, a.height
    T = scene.num_triangles
    uvs = np.zeros((T, 3, 2), np.float64)
    tri_atlas = np.full(T, -1, np.int32)
    placements = {}
    for k, (kind, i, uv_in, idx_in, faces) in enumerate(entries):
        xref, idx, uv = a.get_mesh(k)
        at, ch = a.get_mesh_vertex_assignment(k)
        name = scene.objects[i].name
        try:
            _check_packed(xref, idx, uv, at, ch, uv_in, idx_in,
                          None if kind == "proxy" else charts[i]["chart"][charts[i]["idx"][faces, 0]],
                          (W, H, ptpu))
        except ChartError as e:
            raise ChartError(e.message, subject=f'object "{name}"', code=e.code, fix=e.fix) from None
        if kind == "object":
            rows = faces + scene.objects[i].tri_start
            uvs[rows] = uv[idx]
            tri_atlas[rows] = at[idx[:, 0]].astype(np.int64)
            continue
        rows = np.flatnonzero(kept[i]) + scene.objects[i].tri_start
        src, sc, mirrored = inst[i]
        block_uv, side = sheets[src]
        lo = uv[:4].astype(np.float64).min(axis=0) * [W, H]
        ext = uv[:4].astype(np.float64).max(axis=0) * [W, H] - lo
        want = side * sc * tpu
        Lt = want * min(1.0, float(ext.min()) / want)  # xatlas shrinks a chart wider than the atlas
        origin = lo + (ext - Lt) / 2
        cidx = charts[src]["idx"][kept[i]]
        if mirrored:
            cidx = cidx[:, [0, 2, 1]]
        uvs[rows] = (origin + block_uv[cidx] * Lt) / [W, H]
        tri_atlas[rows] = int(at[0])
        placements[i] = [int(at[0]), Lt / W, Lt / H, origin[0] / W, origin[1] / H]
    n_atlas = int(a.atlas_count)
    sizes = [(W, H)] * n_atlas
    if n_atlas > 1:  # crop each atlas to what it uses (the last one is often mostly empty)
        for j in range(n_atlas):
            m = tri_atlas == j
            if not m.any():
                continue
            ext = uvs[m].reshape(-1, 2).max(axis=0) * [W, H]
            w = int(min(W, -(-int(np.ceil(ext[0] - 1e-4) + padding) // 4) * 4))
            h = int(min(H, -(-int(np.ceil(ext[1] - 1e-4) + padding) // 4) * 4))
            uvs[m] *= [W / w, H / h]
            sizes[j] = (w, h)
            for p in placements.values():
                if p[0] == j:
                    p[1:] = [p[1] * W / w, p[2] * H / h, p[3] * W / w, p[4] * H / h]
    if collapsed_total:
        notes.append(f"{collapsed_total} faces that the unwrap collapsed to zero UV area (slivers and "
                     f"sub-millimetre faces, {collapsed_area:.3g} m^2 = {collapsed_area * tpu * tpu:.3g} "
                     f"texels in all) get a point UV, as zero-area faces do")
    instances = tuple(Instance(object=i, source=inst[i][0], atlas=p[0], scale=(p[1], p[2]),
                               offset=(p[3], p[4]), world_scale=float(inst[i][1]),
                               mirrored=bool(inst[i][2]))
                      for i, p in sorted(placements.items()))
    n_shared = _share_tiny(scene, objs, uvs, tri_atlas, kept, shared, tpu)
    if n_shared:
        n_charts = sum(len(np.unique(charts[i]["chart"][charts[i]["idx"][m, 0]])) for i, m in shared.items())
        notes.append(f"{n_charts} charts under {TINY_CHART:g} texel across ({n_shared} faces: bolts, caps, "
                     f"small parts) take the lightmap texel of the nearest packed surface")
    # dropped (zero-area) and degenerate triangles: collapse onto a neighbour's UV
    _place_degenerate(scene, objs, uvs, tri_atlas, kept)
    object_atlas = np.full(len(scene.objects), -1, np.int32)
    for i in objs:
        ta = tri_atlas[scene.object_triangles(i)]
        ta = ta[ta >= 0]
        object_atlas[i] = int(np.bincount(ta).argmax()) if len(ta) else 0
    for i in objs:
        sl = scene.object_triangles(i)
        tri_atlas[sl] = np.where(tri_atlas[sl] < 0, object_atlas[i], tri_atlas[sl])
    if progress:
        progress(1.0, f"packed {a.chart_count} charts into {n_atlas} atlas(es)")
    return Atlas(uvs=np.clip(uvs, 0.0, 1.0).astype(np.float32), tri_atlas=tri_atlas,
                 object_atlas=object_atlas, sizes=tuple(sizes), texels_per_unit=tpu,
                 padding=int(padding), instances=instances, notes=tuple(notes))


def _check_packed(xref, idx, uv, at, ch, uv_in, idx_in, in_chart, texels: tuple) -> None:
    """xatlas' packed output of one uv mesh against its input, face by face: every face comes
    back whole (no face dropped, each in one chart and one atlas), with UVs inside the atlas,
    no packed chart holds faces of two input charts (``in_chart`` (F,): the input chart of
    each face; None: a single-chart proxy), and no chart collapsed (packed area under 1e-3 of
    its input's in texels: ``texels`` = (W, H, texels per input unit)). A chart may come back
    split where a collapsed face was left out. Raises ChartError E-XATLAS-INVARIANT."""
    _check(idx.shape == idx_in.shape, "packed triangle count differs from the input")
    _check(len(xref) > 0 and int(xref.max()) < len(uv_in), "packed vertex xref out of range")
    _check(np.array_equal(xref[idx], idx_in.astype(np.int64)), "packed triangles do not match the input")
    fa = at[idx].astype(np.int64)
    lost = (fa == _NO_CHART).any(axis=1)
    _check(not lost.any(), f"xatlas dropped {int(lost.sum())} packed face(s) (e.g. face {int(np.argmax(lost))})")
    fc = ch[idx].astype(np.int64)
    _check(bool((fc == fc[:, :1]).all()), "a packed face spans two charts")
    _check(bool((fa == fa[:, :1]).all()), "a packed chart spans two atlases")
    used = np.unique(idx)
    _check(bool(np.isfinite(uv[used]).all() and (uv[used] >= 0).all() and (uv[used] <= 1).all()),
           "packed UVs outside the atlas")
    W, H, k = texels
    a_in = np.abs(_uv_area(np.asarray(uv_in, np.float64)[idx_in.astype(np.int64)])) * k * k
    a_out = np.abs(_uv_area(uv[idx].astype(np.float64) * [W, H]))
    cid = np.unique(fc[:, 0], return_inverse=True)[1]
    sin, sout = np.bincount(cid, a_in), np.bincount(cid, a_out)
    bad = (sout < 1e-3 * sin) & (sin > 1e-6)
    _check(not bad.any(), f"xatlas collapsed {int(bad.sum())} packed chart(s) to a point")
    if in_chart is None:
        _check(len(np.unique(fc[:, 0])) == 1, "packing split a proxy chart")
        return
    pairs = np.unique(np.c_[fc[:, 0], np.asarray(in_chart, np.int64)], axis=0)
    _check(len(np.unique(pairs[:, 0])) == len(pairs), "packing merged two charts")


GROUP_SPAN = 64.0  # a packer mesh spans at most this many times its smallest chart


def _chart_groups(c: dict, keep: np.ndarray, scale: float) -> list:
    """The kept faces of one unwrap as packer meshes: [(faces (F,) int64 of the object,
    vertices (V,) int64 chart-vertex ids, their UVs (V,2) float32 in the packer's units)].

    xatlas finds a UV-mesh chart's bounding box from a convex hull computed on absolute
    coordinates, so a chart far from the origin compared with its own size collapses to a
    point (a 1/16-texel chart at 1000 texels: one texel of nothing) -- and each `add_uv_mesh`
    costs time linear in the meshes before it. So charts go, largest first, onto shelves
    (`_shelf`) of meshes that span at most GROUP_SPAN x their smallest chart."""
    hi = _chart_boxes(c) * scale
    n = len(hi)
    tri_chart = c["chart"][c["idx"][:, 0]]
    used = np.zeros(n, bool)
    used[tri_chart[keep]] = True
    side = hi.max(axis=1) if n else np.zeros(0)
    order = [k for k in np.lexsort((np.arange(n), -side)).tolist() if used[k]]
    groups, cur, area = [], [], 0.0
    for k in order:
        sk = max(float(side[k]), 1e-3)
        a = float((hi[k, 0] + 0.25 * sk) * (hi[k, 1] + 0.25 * sk))
        if cur and 1.5 * np.sqrt(area + a) > GROUP_SPAN * sk:
            groups.append(cur)
            cur, area = [], 0.0
        cur.append(k)
        area += a
    if cur:
        groups.append(cur)
    gid = np.full(n, -1, np.int64)
    for g, ks in enumerate(groups):
        gid[ks] = g
    live = np.flatnonzero(c["chart"] >= 0)
    vg = gid[c["chart"][live]]
    vo = np.argsort(vg, kind="stable")
    vb = np.searchsorted(vg[vo], np.arange(len(groups) + 1))
    kf = np.flatnonzero(keep)
    fg = gid[tri_chart[kf]]
    fo = np.argsort(fg, kind="stable")
    fb = np.searchsorted(fg[fo], np.arange(len(groups) + 1))
    out = []
    for g, ks in enumerate(groups):
        ks = np.asarray(ks)
        gap = 0.25 * max(float(side[ks].min()), 1e-3)
        off = np.zeros((n, 2))
        off[ks] = _shelf(hi[ks], gap)
        verts = live[vo[vb[g]:vb[g + 1]]]
        u = c["uv"][verts].astype(np.float64) * scale + off[c["chart"][verts]]
        out.append((kf[fo[fb[g]:fb[g + 1]]], verts, u.astype(np.float32)))
    return out


def _chart_boxes(c: dict) -> np.ndarray:
    """(n_charts, 2) UV extent of each chart of an unwrap (chart-local, lower-left at 0)."""
    live = c["chart"] >= 0
    n = max(int(c["chart"].max()) + 1, 0) if len(c["chart"]) else 0
    hi = np.zeros((n, 2))
    if n:
        np.maximum.at(hi, c["chart"][live], c["uv"][live].astype(np.float64))
    return hi


def _shelf(sizes: np.ndarray, gap: float) -> np.ndarray:
    """Lower-left corners (n,2) of boxes of ``sizes`` (n,2) on shelves, ``gap`` apart, in a
    roughly square region (tallest first; ties by index)."""
    n = len(sizes)
    off = np.zeros((n, 2))
    if n == 0:
        return off
    w, h = sizes[:, 0] + gap, sizes[:, 1] + gap
    width = max(float(np.sqrt((w * h).sum())), float(w.max()))
    x = y = row = 0.0
    for k in np.lexsort((np.arange(n), -h)).tolist():
        if x > 0 and x + w[k] > width:
            x, y, row = 0.0, y + row, 0.0
        off[k] = (x, y)
        x += w[k]
        row = max(row, h[k])
    return off


def _grid(c: dict) -> np.ndarray:
    """(C,2) float64 chart-vertex UVs (metres) with the charts on a square grid of cells 1.25 x
    the largest chart (+1 mm), chart k in cell (k mod n, k div n): the layout of baker's earlier
    packer, kept for objects it lays out exactly (`_legacy_ok`), so their packing, and the
    bundled scenes' committed references, stay as they were."""
    live = c["chart"] >= 0
    hi = _chart_boxes(c)
    n = len(hi)
    out = np.zeros((len(c["uv"]), 2))
    if not n:
        return out
    step = float(hi.max()) * 1.25 + 1e-3
    k = int(np.ceil(np.sqrt(n)))
    cell = np.stack([np.arange(n) % k, np.arange(n) // k], 1) * step
    out[live] = c["uv"][live].astype(np.float64) + cell[c["chart"][live]]
    return out


def _legacy_ok(grids: dict, charts: dict, tpu: float) -> bool:
    """Whether every object's `_grid` layout in metres packs exactly: no kept face at or near
    xatlas' zero-area limit (FLT_EPSILON m^2) once rounded to float32, float32's spacing at
    the grid's far corner under 1e-3 texel, and no chart smaller than 1/256 of the grid's
    extent (xatlas' hull of a chart far from the origin for its size collapses: see
    `_chart_groups`). Small scenes (the bundled ones: at most 1/29) pass."""
    for i, g in grids.items():
        c = charts[i]
        keep = (c["chart"][c["idx"]] >= 0).all(axis=1)
        if not keep.any():
            continue
        g32 = g.astype(np.float32)
        far = float(np.abs(g32).max())
        if float(np.spacing(np.float32(far))) * tpu > 1e-3:
            return False
        side = _chart_boxes(c).max(axis=1)
        used = np.unique(c["chart"][c["idx"][keep, 0]])
        if far > 256.0 * float(side[used].min()):
            return False
        if (np.abs(_uv_area(g32[c["idx"][keep]])) <= 16.0 * _EPS32).any():
            return False
    return True


def _layout(c: dict, gap: float) -> np.ndarray:
    """(C,2) float64 chart-vertex UVs of an unwrap with its charts laid out side by side
    (`_shelf`, ``gap`` apart, same units as ``c["uv"]``); 0 for vertices of dropped faces."""
    live = c["chart"] >= 0
    out = np.zeros((len(c["uv"]), 2))
    off = _shelf(_chart_boxes(c), gap)
    out[live] = c["uv"][live].astype(np.float64) + off[c["chart"][live]]
    return out


def _sheet(c: dict, gap: float) -> tuple[np.ndarray, float]:
    """A shared unwrap laid out once for all its instances: (block UVs (C,2) float64 in [0,1]
    over a square, its side in metres at the source's scale). Charts sit ``gap`` metres apart
    and ``gap / 2`` inside the square's edges (``gap``: padding + 2 texels at the smallest
    instance's scale: a chart's covered texels reach at most one texel beyond it), so each
    instance's square can be packed as one chart."""
    uv = _layout(c, gap) + gap / 2
    live = c["chart"] >= 0
    side = float(uv[live].max()) + gap / 2 if live.any() else gap
    return np.where(live[:, None], uv / side, 0.0), side


def _share_tiny(scene, objs, uvs, tri_atlas, kept, shared, tpu) -> int:
    """Point UVs for the faces of tiny charts (``shared``: {object: (T_o,) bool}): each takes
    the UV (and atlas) of the nearest of a set of points spread over the packed faces (one per
    texel of each face's area, at least one; seeded, so deterministic), the lightmap texel of
    the surface it sits on. Marks them kept. Returns how many faces were given a texel."""
    if not any(m.any() for m in shared.values()):
        return 0
    from scipy.spatial import cKDTree

    packed = np.zeros(scene.num_triangles, bool)
    for i in objs:
        packed[np.flatnonzero(kept[i]) + scene.objects[i].tri_start] = True
    rows = np.flatnonzero(packed)
    if not len(rows):
        return 0
    P = scene.positions[scene.triangles[rows]].astype(np.float64)
    n = np.clip(np.ceil(triangle_areas(P) * tpu * tpu), 1, 4096).astype(np.int64)
    face = np.repeat(np.arange(len(rows)), n)
    rng = np.random.default_rng(0)
    r1, r2 = np.sqrt(rng.random(len(face))), rng.random(len(face))
    w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], 1)
    pts = np.einsum("nk,nkd->nd", w, P[face])
    tree = cKDTree(pts)
    count = 0
    for i in objs:
        m = shared.get(i)
        if m is None or not m.any():
            continue
        t = np.flatnonzero(m) + scene.objects[i].tri_start
        cen = scene.positions[scene.triangles[t]].astype(np.float64).mean(axis=1)
        _, k = tree.query(cen)
        src = rows[face[k]]
        uvs[t] = np.einsum("nk,nkd->nd", w[k], uvs[src])[:, None, :]
        tri_atlas[t] = tri_atlas[src]
        kept[i] = kept[i] | m
        count += len(t)
    return count


def _place_degenerate(scene, objs, uvs, tri_atlas, kept) -> None:
    """Give every dropped or zero-area triangle of a baked object a point UV (zero UV area,
    so it rasterises to nothing): the UV of a kept corner sharing one of its vertices, else
    the atlas corner (0, 0)."""
    bad = np.zeros(scene.num_triangles, bool)
    for i in objs:
        bad[np.flatnonzero(~kept[i]) + scene.objects[i].tri_start] = True
    bad |= _degenerate(scene) & np.isin(scene.tri_object, objs)
    if not bad.any():
        return
    good = np.isin(scene.tri_object, objs) & ~bad
    V = len(scene.positions)
    has = np.zeros(V, bool)
    vuv = np.zeros((V, 2))
    vat = np.full(V, -1, np.int32)
    gi = np.flatnonzero(good)
    vi = scene.triangles[gi].reshape(-1)
    vuv[vi] = uvs[gi].reshape(-1, 2)
    vat[vi] = np.repeat(tri_atlas[gi], 3)
    has[vi] = True
    for t in np.flatnonzero(bad):  # O(degenerate triangles), each O(1)
        src = [v for v in scene.triangles[t] if has[v]]
        if src:
            uvs[t] = vuv[src[0]]
            tri_atlas[t] = vat[src[0]]
        else:
            uvs[t] = 0.0
            tri_atlas[t] = -1  # filled with the object's atlas by the caller


def _keep_uvs(scene, objs, tpu, max_size, padding) -> Atlas:
    T = scene.num_triangles
    lm = scene.lightmap_uvs
    if lm is None or lm.shape != (T, 3, 2):
        raise InputError("the mesh has no LightmapUV layer", subject=f'object "{scene.objects[objs[0]].name}"',
                         fix="unwrap it or drop --keep-uvs", code="E-NO-LIGHTMAP-UV")
    lm = np.asarray(lm, np.float32)
    oa = scene.lightmap_atlas
    oa = np.zeros(len(scene.objects), np.int32) if oa is None else np.asarray(oa, np.int32)
    wa = triangle_areas(scene.triangle_positions())
    ua = np.abs(_uv_area(lm))
    for i in objs:
        sl = scene.object_triangles(i)
        name = scene.objects[i].name
        if ua[sl].sum() <= 0:
            raise InputError("the LightmapUV layer is empty (all UVs coincide)", subject=f'object "{name}"',
                             fix="unwrap it or drop --keep-uvs", code="E-NO-LIGHTMAP-UV")
        u = lm[sl]
        if not np.isfinite(u).all() or u.min() < -1e-4 or u.max() > 1 + 1e-4:
            raise InputError("the LightmapUV layer has UVs outside [0, 1] or NaN",
                             subject=f'object "{name}"', fix="unwrap it into the unit square or drop --keep-uvs",
                             code="E-BAD-LIGHTMAP-UV")
        if oa[i] < 0:
            raise InputError(f"lightmap atlas index {int(oa[i])} is negative", subject=f'object "{name}"',
                             fix="give the object an atlas index >= 0", code="E-BAD-LIGHTMAP-UV")
    n_atlas = int(max(oa[objs])) + 1
    sizes = []
    for j in range(n_atlas):
        m = np.isin(scene.tri_object, [i for i in objs if oa[i] == j])
        if not m.any() or ua[m].sum() <= 0:
            sizes.append((16, 16))
            continue
        side = float(np.sqrt(wa[m].sum() / ua[m].sum())) * tpu
        side = int(min(max_size, max(16, -(-int(np.ceil(side)) // 4) * 4)))
        sizes.append((side, side))
    tri_atlas = np.full(T, -1, np.int32)
    object_atlas = np.full(len(scene.objects), -1, np.int32)
    uvs = np.zeros((T, 3, 2), np.float32)
    for i in objs:
        sl = scene.object_triangles(i)
        tri_atlas[sl] = oa[i]
        object_atlas[i] = oa[i]
        uvs[sl] = np.clip(lm[sl], 0.0, 1.0)
    return Atlas(uvs=uvs, tri_atlas=tri_atlas, object_atlas=object_atlas, sizes=tuple(sizes),
                 texels_per_unit=float(tpu), padding=int(padding))
