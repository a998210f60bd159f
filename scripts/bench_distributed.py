"""Benchmark of distributed baking (``--scheduler``, baker.distributed; not a test).

    python scripts/bench_distributed.py [--texels-per-unit F] [--samples N] [--workers 1,2]
                                        [--project 16,64] [--farm-texels N] [--bandwidth MB/s]
                                        [--json FILE]

The bundled Cornell box OBJ (no Blender needed), raw (``--no-denoise``: the denoiser runs on
the client either way), baked on a LocalCluster of N worker processes of one thread each for
every N of ``--workers``. Each cluster is started, warmed by a small bake (the workers import
baker and load the compiled kernels; that start-up is reported apart), then bakes the scene:
the time is the manifest's ``bake`` stage (every path, the chunks' transfers and the client's
work; not loading, unwrapping or denoising). The bakes must agree bit for bit (checked).

From the one-worker bake's own counts (`Farm.stats`: chunk compute seconds, chunks, rounds,
batches, bytes out and back, the client's own seconds) the closing note projects the bake
stage on W workers for each W of ``--project``:

    T(W) = client + W x bundle / bandwidth
                  + max(compute / min(W, batches per round) + rounds x chunk(W),
                        bytes / bandwidth, chunks(W) x 1 ms)

``compute / W``: the paths shared out; ``rounds x chunk(W)``: each round (the adaptive pilot's,
the guide's, the direct-light check's, every atlas's) ends on its last chunk, about one chunk
of idle per round, where a chunk holds fewer batches as W grows (`farm.MAX_BATCHES`,
`farm.CHUNKS_PER_THREAD`); the client's traffic (texel records out, films back) through a
``--bandwidth`` link (default 117 MB/s: 1 Gbit/s) and the Dask scheduler's ~1 ms per task bound
it from below; every worker fetches the scene bundle from the one worker that holds it (over
that worker's link, one after another at worst); the client's own work (cutting chunks, adding
films) counts in full, though it overlaps the workers' (an upper bound). ``--farm-texels``
scales every count to a bake of that many texels at the same samples, in ``--farm-atlases``
atlases (default 4 x 2048^2 x 0.7 in 4: four full atlases), with a scene bundle of
``--farm-bundle-mb`` (default 150: a million triangles at the ~150 bytes a triangle measured
on scripts/make_big_scene.py's building), the size a farm is for. The machine's load
(os.getloadavg) is printed before and after: on a shared machine the speed-up reads low.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import baker  # noqa: E402
from baker.integrators import batches  # noqa: E402
from baker.pipeline import BUNDLED  # noqa: E402

PATHS_PER_BATCH = batches.PATHS_PER_BATCH

SCENE = BUNDLED / "CornellBox-Original.obj"
TASK_SECONDS = 1e-3  # the Dask scheduler's cost per task (its docs: 200 us to 1 ms)


def bake(scheduler: str | None, **settings):
    return baker.bake(SCENE, write=False, denoise=False, scheduler=scheduler, **settings)


def films_equal(a, b) -> bool:
    return all(np.array_equal(x.sum, y.sum) and np.array_equal(x.sum_sq, y.sum_sq)
               and np.array_equal(x.count, y.count) for x, y in zip(a.films, b.films))


def _cpu_seconds() -> float:
    """This process's CPU time, user + system (run on each worker)."""
    t = os.times()
    return t.user + t.system


def run_cluster(n: int, settings: dict) -> dict:
    """Start a LocalCluster of n one-thread workers, warm it, bake; its numbers."""
    from distributed import Client, LocalCluster

    t = time.perf_counter()
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    client = Client(cluster)
    started = time.perf_counter() - t
    try:
        t = time.perf_counter()
        for _ in range(3):  # small batches: chunks for every worker, each loads its kernels
            batches.PATHS_PER_BATCH = 1 << 10
            try:
                warm = bake(cluster.scheduler_address, samples=4, texels_per_unit=8, bounces=1)
            finally:
                batches.PATHS_PER_BATCH = PATHS_PER_BATCH
            if warm.stats["distributed"]["workers_used"] == n:
                break
        warmed = time.perf_counter() - t
        t = time.perf_counter()
        load0 = os.getloadavg()
        cpu0 = client.run(_cpu_seconds)
        result = bake(cluster.scheduler_address, **settings)
        wall = time.perf_counter() - t
        cpu = sum(v - cpu0.get(w, 0.0) for w, v in client.run(_cpu_seconds).items())
        d = result.stats["distributed"]
        return {"workers": n, "cluster_start_s": round(started, 2), "warm_bake_s": round(warmed, 2),
                "warm_workers_used": warm.stats["distributed"]["workers_used"],
                "bake_s": result.stats["stage_seconds"]["bake"], "wall_s": round(wall, 2),
                "worker_cpu_s": round(cpu, 2), "cores_got": round(cpu / result.stats["stage_seconds"]["bake"], 2),
                "load_before": [round(x, 2) for x in load0], "load_after": [round(x, 2) for x in os.getloadavg()],
                "texels": result.stats["texels"], "rays": result.stats["rays"], "distributed": d,
                "_result": result}
    finally:
        client.close()
        cluster.close()


def chunk_count(batches_per_round: float, w: int) -> tuple[float, float]:
    """(chunks per round, batches per chunk) the farm cuts a round of that many batches into
    on w one-thread workers (as `Farm.round` does)."""
    from baker.distributed.farm import CHUNKS_PER_THREAD, MAX_BATCHES

    k = int(np.clip(batches_per_round // (CHUNKS_PER_THREAD * w), 1, MAX_BATCHES))
    return max(1.0, batches_per_round / k), k


def project(one: dict, workers: list[int], scale: float, bandwidth: float, atlases: int,
            bundle: float | None = None) -> list[dict]:
    """The bake stage on W workers (module docstring's model), from the one-worker bake's counts
    scaled by ``scale`` (texels of the projected bake / the measured one's), its rounds by the
    number of ``atlases`` (each has its own)."""
    d = one["distributed"]
    compute = d["chunk_seconds"]["total"] * scale
    rounds = d["rounds"] * atlases / len(one["_result"].films)
    batches = d["batches"] * scale
    per_batch_s = compute / max(batches, 1)
    traffic = (d["sent_bytes"] + d["received_bytes"]) * scale
    client = d["client_seconds"] * scale
    bundle = d["bundle_bytes"] if bundle is None else bundle
    out = []
    for w in workers:
        chunks_per_round, k = chunk_count(batches / rounds, w)
        busy = min(w, chunks_per_round)
        t_work = compute / busy + rounds * k * per_batch_s
        t_net = traffic / bandwidth
        t_sched = chunks_per_round * rounds * TASK_SECONDS
        t_bundle = w * bundle / bandwidth
        t = client + t_bundle + max(t_work, t_net, t_sched)
        out.append({"workers": w, "seconds": t, "chunks": chunks_per_round * rounds, "batches_per_chunk": k,
                    "work_s": t_work, "net_s": t_net, "sched_s": t_sched, "client_s": client,
                    "bundle_s": t_bundle})
    base = out[0]["seconds"] if out and out[0]["workers"] == 1 else None
    for row in out:
        row["speedup"] = (base / row["seconds"]) if base else None
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--texels-per-unit", type=float, default=40.0)
    p.add_argument("--samples", type=int, default=192)
    p.add_argument("--workers", default="1,2")
    p.add_argument("--project", default="1,2,16,64")
    p.add_argument("--farm-texels", type=float, default=4 * 2048 ** 2 * 0.7)
    p.add_argument("--farm-atlases", type=int, default=4)
    p.add_argument("--farm-bundle-mb", type=float, default=150.0)
    p.add_argument("--bandwidth", type=float, default=117.0, help="the client's link, MB/s")
    p.add_argument("--json", help="write the numbers here")
    args = p.parse_args(argv)
    settings = dict(samples=args.samples, texels_per_unit=args.texels_per_unit)
    print(f"cpus {os.cpu_count()}, load {os.getloadavg()}; scene {SCENE.name} {settings}", flush=True)
    runs = []
    for n in [int(x) for x in args.workers.split(",")]:
        r = run_cluster(n, settings)
        runs.append(r)
        d = r["distributed"]
        print(f"{n} worker(s): bake {r['bake_s']:.2f} s, the workers using {r['worker_cpu_s']:.1f} CPU s "
              f"({r['cores_got']:.2f} cores) (wall {r['wall_s']:.2f} s; cluster start "
              f"{r['cluster_start_s']:.1f} s, warm-up bake {r['warm_bake_s']:.1f} s); {r['texels']} texels, "
              f"{r['rays'] / 1e6:.1f} M rays; {d['chunks']} chunks in {d['rounds']} rounds, "
              f"{d['workers_used']} workers used, {d['chunk_seconds']['total'] / r['bake_s']:.2f} busy on average "
              f"(chunk seconds / bake seconds); load {r['load_before']} -> {r['load_after']}", flush=True)
    ok = all(films_equal(runs[0]["_result"], r["_result"]) for r in runs[1:])
    print(f"bit-identical across worker counts: {ok}")
    one = next((r for r in runs if r["workers"] == 1), runs[0])
    for r in runs:
        if r is not one:
            print(f"speed-up {r['workers']} workers vs {one['workers']}: {one['bake_s'] / r['bake_s']:.2f}x "
                  f"(with {r['cores_got']:.2f} cores vs {one['cores_got']:.2f}: per core obtained "
                  f"{(one['bake_s'] / r['bake_s']) * one['cores_got'] / r['cores_got']:.2f})")
    d = one["distributed"]
    paths = one["texels"] * args.samples
    print(f"per chunk (1 worker): {d['chunk_seconds']['mean'] * 1e3:.0f} ms compute, "
          f"{d['sent_bytes'] / d['chunks'] / 1e3:.1f} kB out, {d['received_bytes'] / d['chunks'] / 1e3:.1f} kB back "
          f"({d['batches'] / d['chunks']:.1f} batches); per path {d['chunk_seconds']['total'] / paths * 1e6:.2f} us, "
          f"{(d['sent_bytes'] + d['received_bytes']) / paths:.2f} B; scene bundle {d['bundle_bytes'] / 1e3:.1f} kB "
          f"once per worker; client's own work {d['client_seconds']:.2f} s")
    workers = [int(x) for x in args.project.split(",")]
    bandwidth = args.bandwidth * 1e6
    tables = {"this bake": project(one, workers, 1.0, bandwidth, len(one["_result"].films)),
              f"{args.farm_texels / 1e6:.1f} M texels in {args.farm_atlases} atlases":
                  project(one, workers, args.farm_texels / one["texels"], bandwidth, args.farm_atlases,
                          args.farm_bundle_mb * 1e6)}
    for name, rows in tables.items():
        print(f"projected bake stage, {name} at {args.samples} samples ({args.bandwidth:.0f} MB/s client link):")
        for row in rows:
            print(f"  {row['workers']:>3} workers: {row['seconds']:9.1f} s  speed-up {row['speedup']:6.1f}x  "
                  f"({row['chunks']:.0f} chunks of {row['batches_per_chunk']} batches; work {row['work_s']:.1f} s, "
                  f"network {row['net_s']:.1f} s, scheduler {row['sched_s']:.1f} s, client {row['client_s']:.1f} s, "
                  f"scene to workers {row['bundle_s']:.1f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": [{k: v for k, v in r.items() if k != "_result"} for r in runs],
                                               "identical": ok, "projection": tables}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
