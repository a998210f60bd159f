"""Lightmap atlases: xatlas charts per object, then one packing of every baked object.

Two stages, so that the slow one is parallel, isolated and cached:

1. **Unwrap** (`unwrap_object`): xatlas segments one object into charts and parametrises
   them. Each object runs alone in a worker process (``forkserver``/``spawn`` context, started
   without re-running the caller's script), so a freeze or crash inside xatlas becomes a
   `ChartError` naming the object instead of a hung or dead bake. Each chart is rescaled so
   its UV area equals its world area (UV unit = metre), and the result is cached on disk under
   a sha256 of the object's geometry, the chart options and the xatlas version.
2. **Pack**: the cached charts of every baked object are added to one ``xatlas.Atlas`` with
   ``add_uv_mesh`` (charts are kept as they are; xatlas scales metres to texels by
   ``texels_per_unit``) and packed with padding, bilinear-safe borders and block alignment.
   When the packed atlas would exceed ``max_size``, it is packed again at ``resolution =
   max_size`` and xatlas spreads the charts over several atlases, each cropped to what it uses.
   Packing runs in a worker process too. ``workers=0`` runs everything in-process.

What xatlas 0.0.11's Python binding does (checked, see tests/test_charts.py):

- ``get_mesh`` returns ``(xref, indices, uvs)`` with uvs normalised by the atlas width and
  height; ``get_mesh_vertex_assignment`` returns ``(atlas, chart)`` per output vertex,
  ``0xFFFFFFFF`` for vertices of dropped (zero-area) faces, whose UVs may be NaN.
- ``add_uv_mesh`` may be called once per object; every output vertex keeps its index
  (``xref`` is the identity) and a chart never spans two atlases. ``use_input_mesh_uvs``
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

FORMAT = 2  # bump when the cached chart format or the unwrap policy changes
INPROCESS_MAX_TRIANGLES = 0  # objects up to this size unwrap in-process (0: every one in a worker)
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
    """

    uvs: np.ndarray
    tri_atlas: np.ndarray
    object_atlas: np.ndarray
    sizes: tuple[tuple[int, int], ...]
    texels_per_unit: float
    padding: int

    @property
    def count(self) -> int:
        return len(self.sizes)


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


def default_texels_per_unit(scene) -> float:
    """Texel density that gives the scene's baked surfaces about 256 x 256 texels in all
    (the Cornell box: ~26 m^2 -> ~50 texels/m). Returns texels per metre."""
    baked = np.isin(scene.tri_object, _baked_objects(scene))
    area = float(triangle_areas(scene.triangle_positions()[baked]).sum())
    if not np.isfinite(area) or area <= 0:
        return 1.0
    return 256.0 / float(np.sqrt(area))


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
      uv    (C,2) float32 chart-vertex UV in metres (each chart: UV area == world area)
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
        # charts side by side on a grid: the packer must never see two charts overlap
        # (xatlas' UV-mesh import welds coincident UVs into one chart)
        lo = np.full((n, 2), np.inf)
        hi = np.full((n, 2), -np.inf)
        np.minimum.at(lo, c, uvm[live])
        np.maximum.at(hi, c, uvm[live])
        ok = np.isfinite(lo).all(1)
        step = float((hi - lo)[ok].max()) * 1.25 + 1e-3 if ok.any() else 1.0
        k = int(np.ceil(np.sqrt(n)))
        cell = np.stack([np.arange(n) % k, np.arange(n) // k], 1) * step
        uvm[live] += (cell - np.where(ok[:, None], lo, 0.0))[c]
    return {"idx": idx, "xref": xref.astype(np.int32), "uv": uvm.astype(np.float32),
            "chart": chart}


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


def _unwrap_all(scene, objs: list[int], cache_dir, workers, timeout, progress, tpu) -> dict:
    charts: dict = {}
    jobs: dict = {}
    paths: dict = {}
    names = {i: scene.objects[i].name for i in objs}
    for i in objs:
        o = scene.objects[i]
        tris = scene.triangles[scene.object_triangles(i)].astype(np.int64) - o.vert_start
        pos = scene.positions[o.vert_start:o.vert_start + o.vert_count]
        area = float(triangle_areas(pos[tris]).sum())
        opts = chart_options_for(o.tri_count, area)
        capped = unwrap_density(area, tpu)
        if capped is not None:
            opts = {**opts, UNWRAP_TPU: capped}
        path = None
        if cache_dir is not None:
            key = cache_key(pos, tris, opts)
            path = Path(cache_dir) / key[:2] / f"{key}.npz"
        paths[i] = path
        hit = _load_cached(path)
        if hit is not None and hit["idx"].shape == (o.tri_count, 3):
            charts[i] = hit
        else:
            jobs[i] = (np.ascontiguousarray(pos, np.float32), tris.astype(np.int32), opts)
    nw = workers if workers is not None else max(1, (os.cpu_count() or 1))
    inproc = {i: a for i, a in jobs.items() if nw <= 0 or len(a[1]) <= INPROCESS_MAX_TRIANGLES}
    remote = {i: a for i, a in jobs.items() if i not in inproc}
    done = 0
    for i, args in inproc.items():
        try:
            charts[i] = unwrap_object(*args)
        except ChartError as e:
            e.subject = f'object "{names[i]}"'
            raise ChartError(e.message, subject=e.subject, code=e.code, fix=e.fix) from None
        _store_cached(paths[i], charts[i])
        done += 1
        if progress:
            progress(done / max(len(jobs), 1) * 0.8, f'unwrapped "{names[i]}"')
    for i, res in _run_workers(remote, names, nw, timeout).items():
        charts[i] = res
        _store_cached(paths[i], res)
    if progress and remote:
        progress(0.8, f"unwrapped {len(remote)} objects in workers")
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


def _pack_target(uv_meshes, tpu, padding, resolution) -> _Packed:
    return _Packed(_pack(uv_meshes, tpu, padding, resolution), len(uv_meshes))


def _pack_isolated(uv_meshes, tpu, padding, resolution, workers, timeout) -> _Packed:
    """Pack in a worker process (time limit, crash -> ChartError) unless workers == 0."""
    if workers == 0:
        return _pack_target(uv_meshes, tpu, padding, resolution)
    res = _run_workers({-1: (uv_meshes, tpu, padding, resolution)}, {-1: "all objects (packing)"},
                       1, timeout, _pack_target)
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
          resolution: int):
    a = _new_atlas()
    for uv, idx in uv_meshes:
        a.add_uv_mesh(np.ascontiguousarray(uv, np.float32), np.ascontiguousarray(idx, np.uint32))
    po = xatlas.PackOptions()
    po.texels_per_unit = float(tpu)
    po.padding = int(padding)
    po.bilinear = True
    po.blockAlign = True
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
                workers: int | None = None, timeout: float = 600.0, progress=None) -> Atlas:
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
    charts = _unwrap_all(scene, objs, cache_dir, workers, timeout, progress, tpu)

    # pack: one uv mesh per object with its non-dropped triangles
    meshes, kept = [], {}
    for i in objs:
        c = charts[i]
        keep = (c["chart"][c["idx"]] >= 0).all(axis=1)
        kept[i] = keep
        if keep.any():
            meshes.append((i, c["uv"], c["idx"][keep]))
    if not meshes:
        raise InputError("every baked face has zero area", subject="scene",
                         fix="fix the meshes or disable baking on them", code="E-DEGENERATE-MESH")
    uvm = [(uv, idx) for _, uv, idx in meshes]
    a = _pack_isolated(uvm, tpu, padding, 0, workers, timeout)
    if max(a.width, a.height) > max_size:
        a = _pack_isolated(uvm, tpu, padding, max_size, workers, timeout)
    if a.atlas_count > MAX_ATLASES:
        raise SettingsError(f"the charts need {a.atlas_count} atlases of {max_size}^2",
                            subject="texels_per_unit", code="E-ATLAS-TOO-BIG",
                            fix="lower texels per unit or raise max_size")
    W, H = a.width, a.height
    T = scene.num_triangles
    uvs = np.zeros((T, 3, 2), np.float64)
    tri_atlas = np.full(T, -1, np.int32)
    for k, (i, uv_in, idx_in) in enumerate(meshes):
        xref, idx, uv = a.get_mesh(k)
        at, ch = a.get_mesh_vertex_assignment(k)
        name = scene.objects[i].name
        try:
            _check(idx.shape == idx_in.shape, "packed triangle count differs from the input")
            _check(int(xref.max()) < len(uv_in), "packed vertex xref out of range")
            _check(np.array_equal(xref[idx], idx_in), "packed triangles do not match the input")
            used = np.unique(idx)
            _check(bool((at[used] != _NO_CHART).all()), "xatlas dropped a packed face")
            _check(bool(np.isfinite(uv[used]).all() and (uv[used] >= 0).all()
                        and (uv[used] <= 1).all()), "packed UVs outside the atlas")
            _check(len(np.unique(ch[used])) == len(np.unique(
                charts[i]["chart"][idx_in[:, 0]])), "packing merged or split charts")
            ta = at[idx].astype(np.int64)
            _check(bool((ta == ta[:, :1]).all()), "a packed chart spans two atlases")
        except ChartError as e:
            raise ChartError(e.message, subject=f'object "{name}"', code=e.code, fix=e.fix) from None
        rows = np.flatnonzero(kept[i]) + scene.objects[i].tri_start
        uvs[rows] = uv[idx]
        tri_atlas[rows] = ta[:, 0]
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
                 padding=int(padding))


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
