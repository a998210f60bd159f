"""Benchmark baker against raw Embree and against Cycles, scene by scene (not a test).

    python scripts/bench.py [--scenes cornell,room,courtyard,props] [--methods path,radiosity]
                            [--samples N] [--quick] [--ref-samples N] [--no-cycles] [--json FILE]
    python scripts/bench.py --scenes hard,bundled --methods all [--json FILE] [--markdown OUT.md]
    python scripts/bench.py --checks [--no-cycles] [--json FILE]
    python scripts/bench.py --table-from FILE.json [--markdown OUT.md]
    python scripts/bench.py --scaling [--texels N,N,..] [--triangles N,N,..] [--samples N] [--json FILE]

``--markdown OUT.md`` also writes the run's rows as the markdown table of docs/benchmarks.md
(scene, method, baker s, rel. RMSE, Cycles s to that error, speedup, ray rate / raw embreex);
``--table-from FILE.json`` renders that table from the ``--json`` output of an earlier run
(to stdout, or to ``--markdown``) without baking anything, so the docs' table is generated.

``--methods all`` runs every registered integrator but ``ao`` (`bench_methods`: methods
registered later are included), a method that fails gives a row with its error. ``--scenes``
takes names and the groups ``bundled`` (the four of blend_files/), ``interiors`` and ``hard``:
the hard-light scenes of issue 17 (`HARD`, make_blend_files.HARD_LIGHT), whose rows come from
scripts/check_hard_light.py (`hard_scene`: the same bakes at the scene's texel density, the
validator's bias and noise-corrected RMSE against its cached converged Cycles reference, and
Cycles' time to each method's error from its ladder of sample counts; see its docstring),
without the raw-Embree ratio.

``--scaling`` measures wall time, peak RSS and ray rates against texel count (64^2 to
4 x 2048^2, at 10k triangles) and triangle count (1k to 1M, at 256^2 texels) on
scripts/make_big_scene.py's building, each point a cold bake in its own process, and how far
each sweep's times fall from a line in texels / in log(triangles) (`scaling_main`).

``--checks`` measures, instead, the timings that once were asserted in the unit tests (a
wall-clock limit in a test fails on a loaded machine and passes on a fast one whatever the code
does, so they are printed measurements here, each against its target): unwrapping the Cornell
box with a cold chart cache (target 20 s), relighting its default-settings radiosity bake as a
share of that bake's time (target 5 %; the tests prove instead that relighting traces no ray),
and validating a 64-sample raw Cornell bake, Cycles reference included (target 180 s; needs bpy,
skipped with --no-cycles).

For each scene (blend_files/*.blend, built by scripts/make_blend_files.py), in one run:

1. **baker**: after an untimed warm-up bake of every method on a tiny scene (so that no timed
   bake compiles kernels; ``--no-warmup`` skips it), one full bake per method (path tracer,
   radiosity, or ``--methods``), default settings (or
   ``--samples``; denoised, as by default), written to a temporary folder with a fresh chart
   cache (a cold bake: xatlas unwraps every object; the Sobol tables, constants made once
   per machine like the compiled kernels, come from the user's cache): wall time of the
   ``baker.bake`` call (load, charts, texels, path tracing, denoising, writing the outputs),
   texels, rays (the manifest's count), rays/s over
   the whole bake and over the path-tracing stage alone. The Embree wrapper is instrumented
   (``Accel.intersect`` / ``Accel.occluded`` wrapped) to count closest-hit and shadow rays
   separately and the seconds spent inside those calls.
2. **raw Embree** (path tracer only): the same number of rays, in the same closest-hit / shadow
   proportion, on the same triangles, from a pool of pre-generated rays (cosine-distributed
   directions from baker's texel points and from the points those rays hit; shadow rays from
   the same points to light samples from baker's light and world samplers, finite lengths for
   lights, infinite for suns and the world). Timed two ways: straight ``EmbreeScene.run`` calls
   in batches of ``--batch`` rays from 2 threads (the ceiling), and through
   ``baker.accel.Accel`` (its thin wrapper, 2 threads). Ratio = baker's rays/s / raw rays/s
   (target >= 0.6).
3. **Cycles**: the Cycles Diffuse bake (Direct + Indirect, Color off, adaptive sampling off, no
   clamping, same bounce limit as baker) on baker's ``LightmapUV`` layer of the lightmapped
   .blend (every method bakes the same atlas). The reference: for the Cornell box the converged
   fixture of tests/fixtures/cornell_reference.npz (Cycles, 4 seeds x 2048 spp, when the UVs
   match), else two seeds at ``--ref-samples`` each, kept between runs (`reference_cache`: a
   scene's reference is computed once per UV layout). Errors are luminance RMSEs over the
   compared texels (those the two bakers rasterise alike, away from emitters: the validator's
   ``baker.validate.compared_texels``) with the reference's own noise variance subtracted from
   every mean squared error; a 2 x 128 spp reference cannot resolve errors of a few per cent (its
   own noise is 20-30 %), so away from the Cornell box the denoised bakes' errors are upper
   bounds. Cycles at two sample counts gives RMSE = k / sqrt(spp) (fitted with the slope fixed
   at -1/2; the free slope is printed as a check) and time = a + b spp; the spp and the time
   Cycles needs to reach baker's RMSE follow, and speedup = that time / baker's wall time
   (target >= 10).

Blender's C-level chatter (Fra:, Read blend:) is sent to /dev/null around every bpy call;
progress goes to stderr; the table is printed last.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from baker.blender.extract import quiet_stdout
from baker.color import LUMA

REPO = Path(__file__).resolve().parents[1]
SCENES = {"cornell": "cornell_box", "room": "room_door_ajar", "courtyard": "courtyard_hdri",
          "props": "props_floor"}
# interiors lit mostly by indirect light (make_blend_files.INTERIORS), built into the cache
INTERIORS = {"door": "two_rooms_door", "interior-window": "two_rooms_window",
             "window": "window_room", "uplit": "uplit_room"}
# the hard-light scenes of issue 17 (make_blend_files.HARD_LIGHT), by their own names; ``hard``
# is all of them. Their bakes and Cycles comparison are scripts/check_hard_light.py's
# (`hard_scene`): its cached converged reference and Cycles' error ladder
HARD = ("slit_2cm_area", "slit_5cm_point", "slit_10cm_area", "corner_area", "corner_point",
        "caustics_area", "caustics_point")
ALL_SCENES = {**SCENES, **INTERIORS, **{k: k for k in HARD}}
SCENE_GROUPS = {"hard": HARD, "interiors": tuple(INTERIORS), "bundled": tuple(SCENES)}


def bench_methods() -> tuple[str, ...]:
    """The methods ``--methods all`` runs: every registered integrator but ``ao`` (a different
    quantity), so that methods registered later are benchmarked too."""
    from baker.integrators import names

    return tuple(n for n in names() if n != "ao")


def log(msg: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)



# ----------------------------------------------------------------------------- instrumentation

class AccelMeter:
    """Wraps baker.accel.Accel.intersect / occluded: ray counts and seconds inside the calls
    (summed over the calling threads)."""

    def __init__(self):
        from baker import accel

        self.cls = accel.Accel
        self.orig = {n: getattr(self.cls, n) for n in ("intersect", "occluded")}
        self.lock = threading.Lock()
        self.rays = {"intersect": 0, "occluded": 0}
        self.seconds = {"intersect": 0.0, "occluded": 0.0}
        self.calls = 0

    def __enter__(self):
        meter = self

        def wrap(name):
            fn = meter.orig[name]

            def wrapped(self, origins, *a, **kw):
                t = time.perf_counter()
                try:
                    return fn(self, origins, *a, **kw)
                finally:
                    dt = time.perf_counter() - t
                    with meter.lock:
                        meter.rays[name] += len(origins)
                        meter.seconds[name] += dt
                        meter.calls += 1
            return wrapped

        for n in self.orig:
            setattr(self.cls, n, wrap(n))
        return self

    def __exit__(self, *exc):
        for n, fn in self.orig.items():
            setattr(self.cls, n, fn)


# ----------------------------------------------------------------------------- 1. baker

def cold_cache(root: Path) -> None:
    """Point $BAKER_CACHE_DIR at ``root``: no cached charts (a cold bake unwraps every
    object), but the Sobol tables of the user's cache copied in: those are constants of
    (samples, dimensions, seed), made once per machine like the compiled kernels."""
    import shutil

    from baker.io import cache_root

    global USER_SOBOL
    if USER_SOBOL is None:  # before the first override
        USER_SOBOL = cache_root() / "sobol"
    if USER_SOBOL.is_dir() and not (root / "sobol").exists():
        shutil.copytree(USER_SOBOL, root / "sobol")
    os.environ["BAKER_CACHE_DIR"] = str(root)


USER_SOBOL: Path | None = None


def run_baker(blend: Path, work: Path, samples: int | None, threads: int | None,
              method: str = "path"):
    import baker

    settings = {"method": method}
    if samples is not None:
        settings["samples"] = samples
    if threads is not None:
        settings["threads"] = threads
    cold_cache(work / f"cache-{method}")  # each method's bake unwraps its charts afresh
    with AccelMeter() as meter, quiet_stdout():
        t = time.perf_counter()
        res = baker.bake(blend, out=work / f"bake_{method}", **settings)
        wall = time.perf_counter() - t
    st = res.manifest["stats"]
    stages = st.get("stage_seconds") or {}
    trace_s = stages.get("bake")
    return res, {
        "method": method, "denoised": bool(res.manifest["settings"].get("denoise")),
        "wall_s": wall, "manifest_s": st.get("seconds"), "texels": int(st["texels"]),
        "samples": int(st.get("samples", samples or 0)), "rays": int(st["rays"]),
        "rays_per_s": st["rays"] / wall, "stage_s": stages,
        "trace_rays_per_s": st["rays"] / trace_s if trace_s else None,
        "accel_rays": dict(meter.rays), "accel_calls": meter.calls,
        "accel_thread_s": dict(meter.seconds),
        "atlases": [list(s) for s in res.atlas.sizes],
        "triangles": int(res.scene.num_triangles),
    }


# ----------------------------------------------------------------------------- 2. raw Embree

def cosine_dirs(n_: np.ndarray, rng) -> np.ndarray:
    """(N,3) cosine-distributed unit directions about unit normals n_."""
    u1, u2 = rng.random(len(n_)), rng.random(len(n_))
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    local = np.column_stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0, 1 - u1))])
    a = np.where(np.abs(n_[:, 0:1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(n_, a)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n_, t)
    return local[:, :1] * t + local[:, 1:2] * b + local[:, 2:3] * n_


def ray_pools(res, accel, n_pool: int, seed: int = 7):
    """Closest-hit rays (o, d) and shadow rays (o, d, tmax) like baker's: cosine rays from
    texel points and from their hit points; shadow rays from the same points to light and
    world samples. float32, contiguous."""
    rng = np.random.default_rng(seed)
    scene = res.scene
    pos, nrm = [], []
    for tx in res.texels:
        v = np.flatnonzero(tx.valid)
        pos.append(tx.position[v].astype(np.float64))
        nrm.append(tx.geo_normal[v].astype(np.float64))
    pos, nrm = np.concatenate(pos), np.concatenate(nrm)
    pick = rng.integers(0, len(pos), n_pool)
    p0, n0 = pos[pick], nrm[pick]
    d0 = cosine_dirs(n0, rng)
    o0 = accel.offset_origins(p0, n0, d0)
    tri, t, _, _ = accel.intersect(o0, d0)
    hit = tri >= 0
    # second generation: from the hit points, facing the incoming ray
    p1 = o0[hit].astype(np.float64) + d0[hit] * t[hit, None]
    n1 = accel.geo_normals[tri[hit]].astype(np.float64)
    n1 = np.where((np.einsum("ij,ij->i", n1, d0[hit]) > 0)[:, None], -n1, n1)
    pts = np.concatenate([p0, p1])
    nn = np.concatenate([n0, n1])
    sel = rng.permutation(len(pts))[:n_pool]
    pts, nn = pts[sel], nn[sel]
    d = cosine_dirs(nn, rng)
    io, idir = accel.offset_origins(pts, nn, d), d.astype(np.float32)

    # shadow rays: half to the lights, half to the world (where each exists)
    wi = cosine_dirs(nn, rng)
    dist = np.full(n_pool, np.inf)
    try:
        from baker.envmap import Environment
        from baker.lights import LightSampler

        lights, env = LightSampler(scene), Environment(scene)
        use_l = np.zeros(n_pool, bool)
        if not lights.empty:
            use_l = rng.random(n_pool) < (0.5 if not env.black else 1.0)
            if use_l.any():
                ls = lights.sample(pts[use_l], rng.random(use_l.sum()), rng.random((use_l.sum(), 2)))
                wi[use_l], dist[use_l] = ls.wi, ls.dist
        if not env.black and (~use_l).any():
            w, _ = env.sample(rng.random(((~use_l).sum(), 2)))
            wi[~use_l] = w
        shadow_kind = "light/world samples"
    except Exception as e:  # the samplers' API changed: keep going with cosine directions
        shadow_kind = f"cosine directions (light sampler failed: {type(e).__name__})"
    so = accel.offset_origins(pts, nn, wi)
    tmax = np.where(np.isfinite(dist), dist * (1 - 1e-5), 1e30).astype(np.float32)
    return (np.ascontiguousarray(io), np.ascontiguousarray(idir),
            np.ascontiguousarray(so), np.ascontiguousarray(wi, np.float32),
            np.ascontiguousarray(tmax)), shadow_kind


def run_raw(res, baker_stats, threads: int, batch: int, pool_max: int):
    from embreex import mesh_construction, rtcore_scene

    from baker.accel import Accel

    scene = res.scene
    n_i, n_s = baker_stats["accel_rays"]["intersect"], baker_stats["accel_rays"]["occluded"]
    total = baker_stats["rays"]
    if n_i + n_s == 0:
        n_i, n_s = total, 0
    frac_i = n_i / (n_i + n_s)
    want_i = int(round(total * frac_i))
    want_s = total - want_i
    accel = Accel(scene.positions, scene.triangles, threads=threads)
    try:
        pool = min(pool_max, max(want_i, want_s, 1))
        (io, idir, so, sdir, stmax), shadow_kind = ray_pools(res, accel, pool)

        # a fresh EmbreeScene, as Accel builds it
        t = time.perf_counter()
        es = rtcore_scene.EmbreeScene()
        tri_pos = np.ascontiguousarray(np.asarray(scene.positions, np.float32)[scene.triangles])
        mesh_construction.TriangleMesh(es, tri_pos)
        es.run(io[:1], idir[:1], output=1)  # the BVH is committed on the first query
        build_s = time.perf_counter() - t

        def jobs(want):
            out, done = [], 0
            while done < want:
                a = done % pool
                b = min(a + batch, pool, a + want - done)
                out.append((a, b))
                done += b - a
            return out

        ji, js = jobs(want_i), jobs(want_s)

        def isect(ab):
            a, b = ab
            es.run(io[a:b], idir[a:b], output=1)

        def occl(ab):
            a, b = ab
            es.run(so[a:b], sdir[a:b], dists=stmax[a:b].copy(), query="OCCLUDED")

        with ThreadPoolExecutor(threads) as ex:
            t = time.perf_counter()
            list(ex.map(isect, ji))
            t_i = time.perf_counter() - t
            t = time.perf_counter()
            list(ex.map(occl, js))
            t_s = time.perf_counter() - t
        run_s = t_i + t_s

        # the same rays through baker's Accel (whole pools per call; it chunks and threads)
        t_acc = 0.0
        for want, fn, args in ((want_i, accel.intersect, (io, idir)),
                               (want_s, accel.occluded, (so, sdir, stmax))):
            done = 0
            while done < want:
                k = min(pool, want - done)
                t = time.perf_counter()
                fn(*(x[:k] for x in args))
                t_acc += time.perf_counter() - t
                done += k
    finally:
        accel.close()
    rays = want_i + want_s
    return {
        "rays": rays, "closest_hit": want_i, "shadow": want_s, "pool": pool, "batch": batch,
        "threads": threads, "shadow_rays": shadow_kind, "bvh_build_s": build_s,
        "run_s": run_s, "run_rays_per_s": rays / run_s,
        "closest_hit_rays_per_s": want_i / t_i if t_i else None,
        "shadow_rays_per_s": want_s / t_s if t_s else None,
        "accel_s": t_acc, "accel_rays_per_s": rays / t_acc,
    }


# ----------------------------------------------------------------------------- 3. Cycles

def compared_mask(res):
    """The texels `baker validate` compares (`baker.validate.compared_texels`), so that the
    RMSE here is the validator's."""
    from baker.validate import compared_texels

    return compared_texels(res.scene, res.texels[0])


def texel_values(res, images, mask):
    """(M,) float64 luminance of the compared texels."""
    tx = res.texels[0]
    return images[0].reshape(-1, 3)[tx.pixel[mask]].astype(np.float64) @ LUMA


FIXTURE = REPO / "tests" / "fixtures" / "cornell_reference.npz"


def converged_reference(res, blend: Path, mask):
    """The Cornell fixture (Cycles, 4 x 2048 spp on the default bake's UVs), when this bake
    has those UVs and its bounce limit: (reference (M,), variance of its mean (M,)); else None."""
    import hashlib

    from baker.validate import reference_bounces

    if not FIXTURE.is_file() or blend.name != "cornell_box.blend":
        return None
    with np.load(FIXTURE) as z:
        if int(z["bounces"]) != reference_bounces(res.manifest["settings"]):
            return None
        if str(z["blend_sha256"]) != hashlib.sha256(blend.read_bytes()).hexdigest():
            return None
        if z["uvs"].shape != res.atlas.uvs.shape or not np.allclose(z["uvs"], res.atlas.uvs, atol=1e-6):
            return None
        lum = z["lum"].astype(np.float64)
    pix = res.texels[0].pixel[mask]
    seeds = lum.reshape(lum.shape[0], -1)[:, pix]
    return seeds.mean(0), seeds.var(0, ddof=1) / seeds.shape[0]


def reference_cache(res, blend: Path, bounces: int) -> Path:
    """Where the Cycles reference of this scene, these UVs and bounces is kept between runs
    ($BAKER_BENCH_CACHE, else ~/.cache/baker/bench): luminance images of each seed."""
    import hashlib

    h = hashlib.sha256(blend.read_bytes())
    h.update(np.ascontiguousarray(res.atlas.uvs, np.float32).tobytes())
    h.update(str(bounces).encode())
    root = Path(os.environ.get("BAKER_BENCH_CACHE", Path.home() / ".cache" / "baker" / "bench"))
    return root / f"{blend.stem}-{h.hexdigest()[:16]}.npz"


def run_cycles(res, blend_in: Path, work: Path, bounces: int, spp_pair, ref_spp: int,
               threads: int | None):
    """Cycles on ``res``'s UVs: the reference (the Cornell fixture when it applies, else two
    seeds of ``ref_spp``) and bakes at the two counts of ``spp_pair``. Returns what
    `time_to_error` needs."""
    from baker.blender.cycles import bake_diffuse

    blend = work / "lightmapped.blend"
    sizes = res.atlas.sizes
    if len(sizes) != 1:
        raise RuntimeError("the benchmark compares single-atlas bakes")
    mask = compared_mask(res)

    def cyc(spp, seed):
        with quiet_stdout():
            t = time.perf_counter()
            img = bake_diffuse(blend, sizes, samples=spp, seed=seed, max_bounces=bounces,
                               threads=threads)
            return img, time.perf_counter() - t

    conv = converged_reference(res, blend_in, mask)
    cache = reference_cache(res, blend_in, bounces)
    if conv is not None:
        log("  reference: the converged Cornell fixture (Cycles 4 x 2048 spp)")
        ref, ref_var = conv
        out = {"reference": "fixture 4 x 2048 spp", "ref_seconds": []}
    else:
        seeds, per_seed = None, ref_spp
        if cache.is_file():
            with np.load(cache) as z:
                if int(z["spp_per_seed"]) * len(z["lum"]) >= 2 * ref_spp:
                    seeds, per_seed = z["lum"].astype(np.float64), int(z["spp_per_seed"])
        if seeds is None:
            log(f"  Cycles reference 2 x {ref_spp} spp (kept in {cache})")
            r1, _ = cyc(ref_spp, 101)
            r2, _ = cyc(ref_spp, 102)
            seeds = np.stack([r1[0] @ LUMA, r2[0] @ LUMA])
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(cache, lum=seeds.astype(np.float32), spp_per_seed=ref_spp)
        else:
            log(f"  reference: {len(seeds)} x {per_seed} spp from {cache}")
        pix = res.texels[0].pixel[mask]
        vals = seeds.reshape(len(seeds), -1)[:, pix]
        ref, ref_var = vals.mean(0), vals.var(0, ddof=1) / len(vals)  # mean, variance of the mean
        out = {"reference": f"{len(seeds)} x {per_seed} spp", "ref_seconds": []}
    ref_noise = float(np.mean(ref_var))
    scale = float(ref.mean())
    out.update(mask=mask, ref=ref, ref_noise=ref_noise, scale=scale, compared_texels=int(mask.sum()),
               ref_noise_rel=float(np.sqrt(ref_noise)) / scale, ref_mean=scale, cycles=[])
    for i, spp in enumerate(spp_pair):
        log(f"  Cycles {spp} spp")
        img, secs = cyc(spp, 1 + i)
        out["cycles"].append({"samples": spp, "seconds": secs,
                              **error(out, texel_values(res, img, mask))})
    return out


def error(cy, x):
    """rRMSE (the reference's noise removed), raw rRMSE and bias of texel values x (M,)."""
    mse = float(np.mean((x - cy["ref"]) ** 2))
    return {"rmse": float(np.sqrt(max(mse - cy["ref_noise"], 0.0))) / cy["scale"],
            "rmse_raw": float(np.sqrt(mse)) / cy["scale"],
            "bias": float(x.sum() / cy["ref"].sum() - 1.0)}


def time_to_error(cy, res, wall_s: float) -> dict:
    """baker's error against the reference, and the Cycles time to the same error: RMSE =
    k / sqrt(spp) fitted through Cycles' two counts, time = a + b spp."""
    out = {"baker": error(cy, texel_values(res, res.lightmaps, cy["mask"]))}
    (c1, c2) = cy["cycles"]
    n = np.array([c1["samples"], c2["samples"]], float)
    e = np.array([c1["rmse"], c2["rmse"]])
    tt = np.array([c1["seconds"], c2["seconds"]])
    eb = out["baker"]["rmse"]
    if (e > 0).all() and eb > 0:
        k = float(np.exp(np.mean(np.log(e) + 0.5 * np.log(n))))
        slope = float(np.diff(np.log(e))[0] / np.diff(np.log(n))[0])
        spp_needed = (k / eb) ** 2
        b_t = float(np.diff(tt)[0] / np.diff(n)[0])
        a_t = float(tt[0] - b_t * n[0])
        t_needed = max(a_t + b_t * spp_needed, 0.0)
        out.update(k=k, free_slope=slope, spp_needed=spp_needed, seconds_per_spp=b_t,
                   overhead_s=a_t, seconds_needed=t_needed, speedup=t_needed / wall_s)
    return out


# ----------------------------------------------------------------------------- driver

def scene_blend(key: str) -> Path:
    """The .blend of a bench scene: blend_files/ for SCENES, built once into the bench cache
    for INTERIORS."""
    if key in INTERIORS:
        import make_blend_files  # scripts/ is this script's path

        root = Path(os.environ.get("BAKER_BENCH_CACHE", Path.home() / ".cache" / "baker" / "bench"))
        blend = root / "scenes" / f"{INTERIORS[key]}.blend"
        if not blend.is_file():
            with quiet_stdout():
                make_blend_files.INTERIORS[INTERIORS[key]](blend)
        return blend
    blend = REPO / "blend_files" / f"{SCENES[key]}.blend"
    if not blend.is_file():
        raise SystemExit(f"bench: {blend} is missing: run scripts/make_blend_files.py")
    return blend


def hard_scene(key: str, args) -> list[dict]:
    """The rows of a hard-light scene: scripts/check_hard_light.py's `evaluate_scene` (every
    method at default settings and the scene's texel density, the validator's bias and RMSE
    against its cached converged Cycles reference, Cycles' time to each method's error from its
    ladder), without the camera renders; rows in this script's format."""
    import check_hard_light as chl  # scripts/ is this script's path

    if args.no_cycles:
        log(f"{key}: --no-cycles: the hard-light scenes need their Cycles reference, skipped")
        return []
    with tempfile.TemporaryDirectory(prefix=f"bench-{key}-") as tmp:
        res = chl.evaluate_scene(key, list(args.methods), chl.cache_root(), Path(tmp),
                                 ref_spp=args.hard_ref_spp, ref_seconds=args.hard_ref_seconds,
                                 threads=args.threads, cameras=False)
    for row in res["rows"]:
        b = row["baker"]
        if b.get("wall_s"):
            b["rays_per_s"] = b["rays"] / b["wall_s"]
            b["trace_rays_per_s"] = b["rays"] / b["stage_s"]["bake"] if b["stage_s"].get("bake") else None
    return res["rows"]


def bench_scene(key: str, args) -> list[dict]:
    """One row per method: baker, raw Embree on the same rays (path tracer), Cycles."""
    if key in HARD:
        return hard_scene(key, args)
    blend = scene_blend(key)
    rows, bakes, failed = [], [], []
    with tempfile.TemporaryDirectory(prefix=f"bench-{key}-") as tmp:
        work = Path(tmp)
        for method in args.methods:
            log(f"{ALL_SCENES[key]}: baker bake --method {method}")
            try:
                res, bs = run_baker(blend, work, args.samples, args.threads, method)
            except Exception as e:  # a method under construction: a failed row, the others go on
                log(f"  failed: {type(e).__name__}: {e}")
                failed.append({"scene": ALL_SCENES[key], "method": method, "baker": {"wall_s": None},
                               "error": f"{type(e).__name__}: {e}"[:500]})
                continue
            row = {"scene": ALL_SCENES[key], "method": method, "baker": bs}
            log(f"  {bs['wall_s']:.1f} s, {bs['rays'] / 1e6:.1f} M rays")
            if method == "path":
                log("  raw Embree, same rays")
                row["raw"] = raw = run_raw(res, bs, args.raw_threads, args.batch, args.pool)
                row["ratio_full"] = bs["rays_per_s"] / raw["run_rays_per_s"]
                row["ratio_trace"] = (bs["trace_rays_per_s"] / raw["run_rays_per_s"]
                                      if bs["trace_rays_per_s"] else None)
            rows.append(row)
            bakes.append(res)
        if not args.no_cycles and bakes:
            first = bakes[0]
            for res in bakes[1:]:  # one atlas for all methods, so one Cycles reference
                assert np.array_equal(res.atlas.uvs, first.atlas.uvs)
            spp = rows[0]["baker"]["samples"]
            pair = args.cycles_samples or (max(4, spp // 4), spp)
            from baker.validate import reference_bounces

            bounces = reference_bounces(first.manifest["settings"])  # 1024 for unbounded bakes
            cy = run_cycles(first, blend, work / f"bake_{rows[0]['method']}", bounces, pair,
                            args.ref_samples, args.threads)
            public = {k: v for k, v in cy.items() if k not in ("mask", "ref")}
            for row, res in zip(rows, bakes):
                row["cycles"] = dict(public, **time_to_error(cy, res, row["baker"]["wall_s"]))
                row["speedup"] = row["cycles"].get("speedup")
    return rows + failed


def fmt(x, spec=".2f", none="-"):
    return none if x is None else format(x, spec)


def table(rows) -> str:
    head = ("scene", "method", "tex", "spp", "rays M", "baker s", "trace s", "Mray/s", "raw Mray/s",
            "Accel", "ratio", "(trace)", "rRMSE b", "bias b", "cyc spp", "cyc rRMSE",
            "slope", "cyc spp@b", "cyc s@b", "speedup")
    lines = []
    for r in rows:
        if r.get("error"):
            lines.append((r["scene"], r["method"], *["-"] * (len(head) - 3), "failed: " + r["error"][:40]))
            continue
        b, w, c = r["baker"], r.get("raw") or {}, r.get("cycles") or {}
        cc = c.get("cycles") or []
        raw_rate = w.get("run_rays_per_s")
        lines.append((
            r["scene"], r["method"] + ("+dn" if b.get("denoised") else ""),
            f"{b['texels'] // 1000}k", str(b["samples"]), fmt(b["rays"] / 1e6, ".1f"),
            fmt(b["wall_s"], ".1f"), fmt(b["stage_s"].get("bake"), ".1f"),
            fmt(b["rays_per_s"] / 1e6), fmt(raw_rate / 1e6 if raw_rate else None),
            fmt(w["accel_rays_per_s"] / 1e6 if w else None), fmt(r.get("ratio_full")),
            fmt(r.get("ratio_trace")),
            fmt(c.get("baker", {}).get("rmse"), ".4f"), fmt(c.get("baker", {}).get("bias"), "+.3f"),
            "/".join(str(x["samples"]) for x in cc) or "-",
            "/".join(fmt(x["rmse"], ".4f") for x in cc) or "-",
            fmt(c.get("free_slope")), fmt(c.get("spp_needed"), ".0f"),
            fmt(c.get("seconds_needed"), ".1f"), fmt(r.get("speedup"), ".2f")))
    widths = [max(len(h), *(len(x[i]) for x in lines)) for i, h in enumerate(head)]
    out = ["  ".join(h.rjust(wd) for h, wd in zip(head, widths))]
    out += ["  ".join(v.rjust(wd) for v, wd in zip(x, widths)) for x in lines]
    return "\n".join(out)


SCENE_LABELS = {"cornell_box": "Cornell box", "room_door_ajar": "room, door ajar",
                "courtyard_hdri": "courtyard (HDRI)", "props_floor": "120 props",
                "two_rooms_door": "two rooms, door", "two_rooms_window": "two rooms, window",
                "window_room": "room, window", "uplit_room": "room, uplit",
                "slit_2cm_area": "slit 2 cm, area lamp", "slit_5cm_point": "slit 5 cm, point lamp",
                "slit_10cm_area": "slit 10 cm, area lamp", "corner_area": "round a corner, area lamp",
                "corner_point": "round a corner, point lamp", "caustics_area": "glass ball + mirror, area lamp",
                "caustics_point": "glass ball + mirror, point lamp"}
SPEEDUP_TARGET = 10.0  # speedups at or above it are bold in the markdown table


def hard_markdown_table(rows) -> str:
    """Rows of the hard-light scenes (scripts/check_hard_light.py's, with ``hard``) as a markdown
    table: time, bias, RMSE (``<`` the reference's resolution where it does not resolve it),
    Cycles' time to that error and the speed-up (``>=``: lower bounds; ``*``: extrapolated
    beyond Cycles' ladder), camera mean CIEDE2000, the caustic ratio and the targets met."""
    out = ["| scene | method | baker s | bias | rel. RMSE | Cycles s to that error | speedup | camera ΔE "
           "| caustic | targets met |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        label = SCENE_LABELS.get(r["scene"], r["scene"])
        if r.get("error"):
            out.append(f"| {label} | {r['method']} | failed: {r['error'][:80].replace('|', '/')} | | | | | | | |")
            continue
        h = r.get("hard") or {}
        lb = "≥ " if h.get("lower_bound") else ""
        rmse = h.get("rmse")
        rmse_s = "-" if rmse is None else (f"< {100 * h['rmse_resolution']:.1f} %" if h.get("lower_bound")
                                           else f"{100 * rmse:.1f} %")
        s = h.get("speedup")
        speed = "-" if s is None else f"{lb}{s:.{0 if s >= 10 else 1}f}x"
        if s is not None and s >= SPEEDUP_TARGET:
            speed = f"**{speed}**"
        secs = "-" if h.get("cycles_seconds") is None else \
            f"{lb}{h['cycles_seconds']:.0f}{'*' if h.get('extrapolated') else ''}"
        met = ", ".join(k for k, v in (h.get("meets") or {}).items() if v) or "none"
        out.append(f"| {label} | {r['method']} | {fmt(r['baker'].get('wall_s'), '.1f')} "
                   f"| {fmt(None if h.get('bias') is None else 100 * h['bias'], '+.1f')} % | {rmse_s} | {secs} "
                   f"| {speed} | {fmt(h.get('delta_e'), '.2f')} | {fmt(h.get('caustic_ratio'), '.2f')} | {met} |")
    return "\n".join(out) + "\n"


def markdown_table(rows) -> str:
    """The rows of a run (``--json``'s ``scenes``) as docs/benchmarks.md's markdown table (the
    hard-light scenes' rows as `hard_markdown_table`, after the others)."""
    hard = [r for r in rows if "hard" in r or (r.get("error") and r["scene"] in HARD)]
    rest = [r for r in rows if not any(r is h for h in hard)]
    if hard:
        return (_markdown_table(rest) + "\n" if rest else "") + hard_markdown_table(hard)
    return _markdown_table(rows)


def _markdown_table(rows) -> str:
    out = ["| scene | method | baker s | rel. RMSE | Cycles s to that error | speedup "
           "| ray rate / raw embreex (tracing) |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("error"):
            out.append(f"| {SCENE_LABELS.get(r['scene'], r['scene'])} | {r['method']} | failed: "
                       f"{r['error'][:80].replace('|', '/')} | | | | |")
            continue
        b, c = r["baker"], r.get("cycles") or {}
        method = r["method"] + ("" if b.get("denoised", True) else " (raw)")
        rmse = (c.get("baker") or {}).get("rmse")
        rmse_s = "-" if rmse is None else f"{100 * rmse:.{2 if 100 * rmse < 2 else 1}f} %"
        s = r.get("speedup")
        speed = "-" if s is None else f"{s:.{0 if s >= 10 else 1}f}x"
        if s is not None and s >= SPEEDUP_TARGET:
            speed = f"**{speed}**"
        rate = ""
        if r.get("ratio_full") is not None:
            rate = fmt(r["ratio_full"])
            if r.get("ratio_trace") is not None:
                rate += f" ({fmt(r['ratio_trace'])})"
        out.append(f"| {SCENE_LABELS.get(r['scene'], r['scene'])} | {method} | {fmt(b['wall_s'], '.1f')} "
                   f"| {rmse_s} | {fmt(c.get('seconds_needed'), '.0f')} | {speed} | {rate} |")
    return "\n".join(out) + "\n"


def write_markdown(path: Path | None, rows) -> None:
    """`markdown_table` of ``rows`` at ``path`` (nothing without one)."""
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(markdown_table(rows))


CHECK_TARGETS = {"unwrap_s": 20.0, "relight_share": 0.05, "validate_s": 180.0}


def timing_checks(args) -> dict:
    """The measurements of ``--checks`` (see the module's docstring), each with its target."""
    import shutil

    import baker
    from baker.charts import build_atlas
    from baker.pipeline import load_scene
    from baker.relight import relight

    cornell_obj = REPO / "baker" / "data" / "CornellBox-Original.obj"
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="bench_checks_") as tmp:
        tmp = Path(tmp)
        # 1. unwrap: xatlas on every object (no cached charts), packing
        scene = load_scene(cornell_obj)
        t0 = time.perf_counter()
        build_atlas(scene, cache_dir=None)
        out["unwrap_s"] = time.perf_counter() - t0
        log(f"checks: unwrap {out['unwrap_s']:.2f} s")
        # 2. relight share: default-settings radiosity bake, then its light doubled (the better
        # of two relights: the first in a process also pays for imports and the first denoise)
        cold_cache(tmp / "cache")
        t0 = time.perf_counter()
        baker.bake(cornell_obj, out=tmp / "rad", method="radiosity", threads=args.threads)
        bake_s = time.perf_counter() - t0
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            relight(tmp / "rad", {"light": 2.0}, out=tmp / "rad2")
            times.append(time.perf_counter() - t0)
        out.update(radiosity_bake_s=bake_s, relight_s=min(times), relight_share=min(times) / bake_s)
        log(f"checks: radiosity bake {bake_s:.1f} s, relight {min(times):.2f} s")
        # 3. validate: a raw 64-sample bake of the bundled .blend against Cycles
        blend = REPO / "blend_files" / "cornell_box.blend"
        if not args.no_cycles and blend.is_file():
            try:
                import bpy  # noqa: F401
            except ImportError:
                log("checks: no bpy, validate not measured")
            else:
                from baker import validate as V

                with quiet_stdout():
                    baker.bake(blend, out=tmp / "val", samples=64, denoise=False, threads=args.threads)
                    t0 = time.perf_counter()
                    rep = V.validate(tmp / "val", tmp / "report")
                    out["validate_s"] = time.perf_counter() - t0
                out["validate_passed"] = bool(rep.passed)
                log(f"checks: validate {out['validate_s']:.1f} s")
        shutil.rmtree(tmp / "cache", ignore_errors=True)
    return out


def checks_table(m: dict) -> str:
    rows = []
    for key, target in CHECK_TARGETS.items():
        if key not in m:
            tgt = f"{100 * target:.0f} %" if key.endswith("share") else f"{target:g} s"
            rows.append(f"{key:<14} {'-':>10}   target < {tgt:<6} (not measured)")
            continue
        v = m[key]
        val = f"{100 * v:.1f} %" if key.endswith("share") else f"{v:.2f} s"
        tgt = f"{100 * target:.0f} %" if key.endswith("share") else f"{target:g} s"
        rows.append(f"{key:<14} {val:>10}   target < {tgt:<6} {'ok' if v < target else 'OVER'}")
    return "\n".join(rows)


def write_json(path: Path | None, data: dict) -> None:
    """``data`` as JSON at ``path`` (nothing without one)."""
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1, default=float))


# ----------------------------------------------------------------------------- --scaling

SCALING_TEXELS = (64 ** 2, 128 ** 2, 256 ** 2, 512 ** 2, 1024 ** 2, 2048 ** 2, 2 * 2048 ** 2, 4 * 2048 ** 2)
SCALING_TRIANGLES = (1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000)


def scaling_scene(triangles: int, seed: int = 0):
    """The --scaling scene: scripts/make_big_scene.py's building (one object, 80 materials,
    a sun and a sky) of about ``triangles`` triangles; below 25k triangles (one 120 m storey)
    the building is shorter than 120 m, so every count is one storey or more."""
    sys.path.insert(0, str(REPO / "scripts"))
    import make_big_scene as mbs
    from baker.scene import from_objects

    extent = float(min(120.0, max(6.0, 120.0 * triangles / 25_000)))
    p, t, m = mbs.building(triangles, 80, seed, extent=extent)
    lights, world = mbs._sun_and_sky(extent * 1.5)
    return from_objects([{"name": "Building", "positions": p, "triangles": t, "material": m}],
                        mbs._materials(80, seed), lights=lights, world=world, source="bench:scaling")


def scaling_point(spec: dict) -> dict:
    """One --scaling measurement, in this (fresh) process: bake the scaling scene of
    spec["triangles"] at the density giving spec["texels"] texels of surface, spec["samples"]
    spp, a cold chart cache; returns wall time, stage seconds, rays, ray rates and peak RSS."""
    import resource

    import baker
    from baker.scene import triangle_areas

    sc = scaling_scene(int(spec["triangles"]))
    area = float(triangle_areas(sc.triangle_positions()).sum())
    tpu = float(np.sqrt(spec["texels"] / area))
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["BAKER_CACHE_DIR"] = tmp
        t0 = time.perf_counter()
        res = baker.bake(sc, write=False, samples=int(spec["samples"]), texels_per_unit=tpu,
                         denoise=bool(spec.get("denoise", False)))
        wall = time.perf_counter() - t0
    st = res.manifest["stats"]
    stage = st.get("stage_seconds", {})
    rays = int(st.get("rays", 0))
    return {"triangles": sc.num_triangles, "texels_asked": int(spec["texels"]), "texels": int(st.get("texels", 0)),
            "atlases": [list(x) for x in res.atlas.sizes], "texels_per_unit": tpu, "samples": int(spec["samples"]),
            "wall_s": wall, "stage_seconds": stage, "rays": rays,
            "rays_per_s": rays / wall if wall > 0 else None,
            "trace_rays_per_s": rays / stage["bake"] if stage.get("bake") else None,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _fit_deviation(x, y, log_x: bool) -> float | None:
    """Largest |y - fit| / fit (%) of the least-squares line y = a + b x (or a + b ln x)."""
    if len(x) < 3:
        return None
    X = np.log(np.asarray(x, float)) if log_x else np.asarray(x, float)
    A = np.c_[np.ones(len(X)), X]
    coef, *_ = np.linalg.lstsq(A, np.asarray(y, float), rcond=None)
    fit = A @ coef
    return float(np.max(np.abs(np.asarray(y) - fit) / np.abs(fit)) * 100)


def scaling_main(argv) -> int:
    """``bench.py --scaling``: wall time, peak RSS and ray rates against texel count (at a
    fixed triangle count) and against triangle count (at a fixed texel count), each point
    baked in its own process (so peak RSS is that bake's), with the largest deviation from a
    line in texels and from a line in log(triangles) (the issue's target: within 20 %)."""
    import subprocess

    ap = argparse.ArgumentParser(prog="bench.py --scaling", description=scaling_main.__doc__.split("\n")[0])
    ap.add_argument("--scaling", action="store_true")
    ap.add_argument("--texels", default=",".join(str(t) for t in SCALING_TEXELS),
                    help="texel counts of the texel sweep (default 64^2 ... 4 x 2048^2)")
    ap.add_argument("--triangles", default=",".join(str(t) for t in SCALING_TRIANGLES),
                    help="triangle counts of the triangle sweep (default 1k ... 1M)")
    ap.add_argument("--at-triangles", type=int, default=10_000, help="the texel sweep's triangles")
    ap.add_argument("--at-texels", type=int, default=256 ** 2, help="the triangle sweep's texels")
    ap.add_argument("--samples", type=int, default=16, help="spp of every point (16)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    pts = [("texels", {"triangles": a.at_triangles, "texels": int(t), "samples": a.samples})
           for t in a.texels.split(",") if t.strip()]
    pts += [("triangles", {"triangles": int(t), "texels": a.at_texels, "samples": a.samples})
            for t in a.triangles.split(",") if t.strip()]
    rows = []
    for sweep, spec in pts:
        log(f"--scaling {sweep}: {spec}")
        r = subprocess.run([sys.executable, __file__, "--scaling-point", json.dumps(spec)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            log(f"failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
            rows.append({"sweep": sweep, **spec, "error": r.stderr[-2000:]})
            continue
        rows.append({"sweep": sweep, **json.loads(r.stdout.strip().splitlines()[-1])})
    print(f"{'sweep':9} {'triangles':>9} {'texels':>9} {'atlases':>18} {'wall s':>7} {'charts s':>8} "
          f"{'bake s':>7} {'Mrays/s':>7} {'trace':>7} {'RSS MB':>7}")
    for r in rows:
        if "error" in r:
            print(f"{r['sweep']:9} {r['triangles']:>9} {r['texels']:>9}  failed")
            continue
        ss = r["stage_seconds"]
        print(f"{r['sweep']:9} {r['triangles']:>9} {r['texels']:>9} "
              f"{'+'.join(f'{w}x{h}' for w, h in r['atlases']):>18} {r['wall_s']:7.2f} "
              f"{ss.get('charts', 0):8.2f} {ss.get('bake', 0):7.2f} {(r['rays_per_s'] or 0) / 1e6:7.2f} "
              f"{(r['trace_rays_per_s'] or 0) / 1e6:7.2f} {r['peak_rss_mb']:7.0f}")
    ok = [r for r in rows if "error" not in r]
    fits = {}
    tx = [r for r in ok if r["sweep"] == "texels"]
    tr = [r for r in ok if r["sweep"] == "triangles"]
    fits["texels_linear_max_dev_pct"] = _fit_deviation([r["texels"] for r in tx], [r["wall_s"] for r in tx], False)
    fits["triangles_log_max_dev_pct"] = _fit_deviation([r["triangles"] for r in tr], [r["wall_s"] for r in tr], True)
    print(f"wall time vs texels: largest deviation from a line {fits['texels_linear_max_dev_pct']}; "
          f"vs triangles: from a line in log(triangles) {fits['triangles_log_max_dev_pct']} (%, target <= 20)")
    print(f"on {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    write_json(a.json, {"scaling": rows, "fits": fits, "cpus": os.cpu_count()})
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--scaling-point" in argv:  # one --scaling bake, in its own process
        print(json.dumps(scaling_point(json.loads(argv[argv.index("--scaling-point") + 1]))))
        return 0
    if "--scaling" in argv:
        return scaling_main(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENES),
                    help=f"comma-separated, of {', '.join(ALL_SCENES)} or the groups "
                         f"{', '.join(SCENE_GROUPS)} (hard: the hard-light scenes; default: {', '.join(SCENES)})")
    ap.add_argument("--samples", type=int, default=None, help="baker spp (default: baker's)")
    ap.add_argument("--methods", default="path,radiosity",
                    help="baker methods, comma-separated, or all (every registered method but ao; "
                         "default path,radiosity)")
    ap.add_argument("--hard-ref-spp", type=int, default=1024,
                    help="hard-light scenes: Cycles spp per reference seed (check_hard_light's --ref-spp)")
    ap.add_argument("--hard-ref-seconds", type=float, default=300.0,
                    help="hard-light scenes: Cycles seconds per reference (check_hard_light's --ref-seconds)")
    ap.add_argument("--quick", action="store_true",
                    help="small sample counts (baker 16, Cycles 4/16, reference 2 x 32)")
    ap.add_argument("--ref-samples", type=int, default=None,
                    help="Cycles reference spp per seed (default 128; --quick 32)")
    ap.add_argument("--cycles-samples", default=None,
                    help="two Cycles spp, e.g. 16,64 (default: baker spp / 4 and baker spp)")
    ap.add_argument("--no-cycles", action="store_true", help="skip the Cycles comparison")
    ap.add_argument("--no-warmup", action="store_true",
                    help="no warm-up bake per method first (check_hard_light.warm_up): the first bake "
                         "of each method then includes compiling its kernels when baker/ changed")
    ap.add_argument("--threads", type=int, default=None, help="baker and Cycles threads")
    ap.add_argument("--raw-threads", type=int, default=2, help="raw Embree threads (2)")
    ap.add_argument("--batch", type=int, default=1 << 16, help="rays per raw EmbreeScene.run")
    ap.add_argument("--pool", type=int, default=1 << 20, help="pre-generated rays per kind")
    ap.add_argument("--json", type=Path, default=None, help="write the numbers here")
    ap.add_argument("--markdown", type=Path, default=None,
                    help="write the rows as docs/benchmarks.md's markdown table here")
    ap.add_argument("--table-from", type=Path, default=None, metavar="JSON",
                    help="bake nothing: render the markdown table of an earlier run's --json "
                         "output (to stdout, or to --markdown)")
    ap.add_argument("--checks", action="store_true",
                    help="measure only the timing targets once asserted by the tests "
                         "(unwrap, relight share, validate) and print them")
    args = ap.parse_args(argv)
    if args.table_from:
        data = json.loads(args.table_from.read_text())
        if "scenes" not in data:
            ap.error(f"--table-from: {args.table_from} holds no scene rows (a --checks run?)")
        if args.markdown:
            write_markdown(args.markdown, data["scenes"])
        else:
            print(markdown_table(data["scenes"]), end="")
        return 0
    if args.checks:
        m = timing_checks(args)
        write_json(args.json, {"checks": m, "targets": CHECK_TARGETS})
        print(checks_table(m))
        print(f"on {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} (above the CPU "
              f"count: timings shared the CPUs)")
        return 0
    keys = [g for k in args.scenes.split(",") if k.strip() for g in SCENE_GROUPS.get(k.strip(), (k.strip(),))]
    for k in keys:
        if k not in ALL_SCENES:
            ap.error(f"unknown scene {k!r}: choose from {', '.join(ALL_SCENES)} or {', '.join(SCENE_GROUPS)}")
    known = bench_methods()
    args.methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.methods == ["all"]:
        args.methods = list(known)
    if not args.methods or any(m not in known for m in args.methods):
        ap.error(f"--methods: all, or some of {', '.join(known)}")
    if args.quick and args.samples is None:
        args.samples = 16
    if args.ref_samples is None:
        args.ref_samples = 32 if args.quick else 128
    if args.cycles_samples:
        args.cycles_samples = tuple(int(x) for x in args.cycles_samples.split(","))
        if len(args.cycles_samples) != 2:
            ap.error("--cycles-samples takes two counts")
    import embreex

    if not args.no_warmup:  # compiling the kernels (after any edit of baker/) is in no timed bake
        import check_hard_light as chl  # scripts/ is this script's path

        with tempfile.TemporaryDirectory(prefix="bench-warm-") as tmp:
            chl.warm_up(list(args.methods), Path(tmp))
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    rows = [row for k in keys for row in bench_scene(k, args)]
    total = time.perf_counter() - t0
    load1 = os.getloadavg()
    info = {"loadavg_start": load0, "loadavg_end": load1, "python": sys.version.split()[0], "numpy": np.__version__,
            "embreex": getattr(embreex, "__version__", "?"), "cpus": os.cpu_count(),
            "total_s": total, "argv": sys.argv[1:]}
    try:
        import bpy
        info["bpy"] = bpy.app.version_string
    except ImportError:
        pass
    write_json(args.json, {"info": info, "scenes": rows})
    write_markdown(args.markdown, rows)
    print(table(rows))
    print(f"total {total:.0f} s on {os.cpu_count()} CPUs, load average {load0[0]:.1f} at the start, "
          f"{load1[0]:.1f} at the end (above the CPU count: timings shared the CPUs)")
    print(f"ratio = baker rays/s (whole bake; (trace): path-tracing stage) "
          f"/ raw EmbreeScene.run rays/s, {args.raw_threads} threads, batches of {args.batch}; "
          f"rRMSE = luminance RMSE / mean vs Cycles (the Cornell fixture, 4 x 2048 spp, where "
          f"the UVs match; else a kept reference of at least 2 x {args.ref_samples} spp: "
          f"{', '.join(sorted({r['cycles']['reference'] for r in rows if 'cycles' in r}))}), "
          f"its noise removed; +dn: denoised; "
          f"speedup = Cycles seconds to baker's rRMSE / baker seconds (Cycles' first-call "
          f"start-up is in the reference bakes, not in the fit)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
