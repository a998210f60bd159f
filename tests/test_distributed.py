"""Bakes on a Dask cluster (``--scheduler``, baker.distributed): the local bake's lightmap bit
for bit on one worker and on two, and with a worker killed mid-bake; the scene built once on
each worker; cancel keeps the earlier output; ``local:N`` starts and stops its own cluster; the
setting's errors."""

from __future__ import annotations

import logging
import os
import signal
import time

import numpy as np
import pytest

import baker
from baker.distributed import check, cluster as dist_cluster, worker
from baker.errors import BakeError, SettingsError
from baker.film import Film
from baker.integrators import batches
from baker.sampling import TexelSampler

from conftest import CORNELL_OBJ

# every way a bake goes through batches.render: the guide's pilot, adaptive sampling's pilot
# and rounds, the split film of a denoised bake and direct_gain's second estimate
BAKE = dict(write=False, samples=16, texels_per_unit=10, guide_depth=1, adaptive_error=0.2, min_samples=4)
SMALL_BATCH = 1 << 11  # paths per batch in these tests: dozens of chunks from a small bake


@pytest.fixture(scope="module")
def small_batches(tmp_path_factory):
    """Small batches, so that a small bake makes many chunks (the workers get the batch size
    from the client: the local and the distributed bakes batch alike); the tests' cache folder
    (conftest's) for the module's fixtures and the workers too."""
    mp = pytest.MonkeyPatch()
    mp.setattr(batches, "PATHS_PER_BATCH", SMALL_BATCH)
    mp.setenv("BAKER_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "chart-cache"))
    yield
    mp.undo()


@pytest.fixture(scope="module")
def reference(small_batches):
    """The local bake (threads here) every distributed bake must equal."""
    return baker.bake(CORNELL_OBJ, **BAKE)


@pytest.fixture(scope="module")
def cluster(small_batches):
    """A LocalCluster of one worker process (one thread), grown to two by the first test."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as c, Client(c) as client:
        yield c, client


def film_arrays(film: Film, name: str = "film") -> dict:
    """{path: array} of every array of a film, its split parts' and extra channels' too."""
    out = {}
    for key, v in vars(film).items():
        if isinstance(v, np.ndarray):
            out[f"{name}.{key}"] = v
        elif isinstance(v, Film):
            out.update(film_arrays(v, f"{name}.{key}"))
    return out


def assert_identical(a, b) -> None:
    """Two bakes alike bit for bit: every film array, raw and denoised lightmap, variance; rays."""
    assert a.stats["rays"] == b.stats["rays"]
    for fa, fb in zip(a.films, b.films, strict=True):
        xa, xb = film_arrays(fa), film_arrays(fb)
        assert xa.keys() == xb.keys()
        for k in xa:
            assert xa[k].dtype == xb[k].dtype and np.array_equal(xa[k], xb[k]), k
    for name in ("raw", "lightmaps", "variances"):
        for x, y in zip(getattr(a, name), getattr(b, name), strict=True):
            assert np.array_equal(x, y), name


def test_one_and_two_workers_bake_the_local_lightmap_each_building_the_scene_once(reference, cluster):
    c, client = cluster
    one = baker.bake(CORNELL_OBJ, scheduler=c.scheduler_address, **BAKE)
    assert_identical(one, reference)
    d = one.stats["distributed"]
    assert d["workers_used"] == 1 and d["scene_fetches"] == d["scene_builds"] == [1] and d["rounds"] > 5, d

    c.scale(2)
    client.wait_for_workers(2)
    two = baker.bake(CORNELL_OBJ, scheduler=c.scheduler_address, **BAKE)
    assert_identical(two, reference)
    d = two.stats["distributed"]
    assert d["workers"] == 2 and d["workers_used"] == 2 and d["chunks"] > 20, d
    # the scene: sent to each worker once (the chunks name it, a worker fetches it on its
    # first) and built there once (its cache), for chunks in every round
    assert d["scene_fetches"] == [1, 1] and d["scene_builds"] == [1, 1], d
    # the workers never import Blender; the bake's scene is dropped from their caches after it
    assert [s["bpy"] for s in client.run(worker.stats).values()] == [False, False]
    assert [s["cached"] for s in client.run(worker.stats).values()] == [[], []]


def test_a_worker_killed_mid_bake_changes_nothing(reference, cluster):
    c, client = cluster
    c.scale(2)
    client.wait_for_workers(2)
    pids = sorted(client.run(os.getpid).values())
    killed = []

    def progress(stage, fraction):
        # after the first chunk of the bake proper: the others run or wait on both workers
        if stage == "bake" and fraction > 0 and not killed:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(fraction)

    result = baker.bake(CORNELL_OBJ, scheduler=c.scheduler_address, progress=progress, **BAKE)
    assert killed and killed[0] < 0.5, killed
    assert_identical(result, reference)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it
    assert pids[0] not in client.run(os.getpid).values()


def test_cancel_stops_the_chunks_and_keeps_the_earlier_output(tmp_path, cluster):
    c, client = cluster
    out = tmp_path / "o"
    baker.bake(CORNELL_OBJ, out=out, samples=1, bounces=0, texels_per_unit=10, denoise=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    ticks = []

    def progress(stage, fraction):
        if stage == "bake" and fraction > 0:
            ticks.append(fraction)

    t = time.monotonic()
    with pytest.raises(BakeError) as e:
        baker.bake(CORNELL_OBJ, out=out, samples=256, texels_per_unit=10, scheduler=c.scheduler_address,
                   progress=progress, cancel=lambda: bool(ticks))
    assert e.value.code == "E-CANCELLED"
    assert ticks and ticks[-1] < 0.1  # it stopped with the first chunks back, not at the end
    assert time.monotonic() - t < 60
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["o"]


def test_local_n_starts_its_own_cluster_and_stops_it(tmp_path, small_batches):
    from baker.cli import main

    assert main(["bake", str(CORNELL_OBJ), "--out", str(tmp_path / "o"), "--scheduler", "local:1",
                 "--samples", "2", "--bounces", "1", "--texels-per-unit", "8", "--no-denoise", "--quiet"]) == 0
    import json

    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["settings"]["scheduler"] == "local:1"
    d = manifest["stats"]["distributed"]
    assert d["scheduler"] == "local" and d["workers"] == 1 and d["scene_builds"] == [1], d


def worker_unwraps(client) -> list[int]:
    """Object pieces each worker of ``client``'s cluster has unwrapped so far (`worker.unwrap`)."""
    return [s["unwraps"] for _, s in sorted(client.run(worker.stats).items())]


def test_the_unwrap_of_many_objects_runs_on_the_cluster_and_gives_the_local_atlas(cluster, tmp_path, monkeypatch):
    """Every piece of every object (the Cornell box's boxes cut into pieces of 4 triangles) is
    one task on the workers, both of them; the atlas is the in-process one bit for bit; a
    second unwrap finds every piece in the local cache and reaches no cluster."""
    from baker import charts
    from baker.distributed.unwrap import ClusterUnwrap
    from baker.pipeline import load_scene

    c, client = cluster
    c.scale(2)
    client.wait_for_workers(2)
    monkeypatch.setattr(charts, "PIECE_TRIANGLES", 4)  # pieces: cut and merged on the client
    scene = load_scene(CORNELL_OBJ)
    local = charts.build_atlas(scene, texels_per_unit=10, cache_dir=None, workers=0)
    before, calls = worker_unwraps(client), charts.UNWRAP_CALLS
    where = ClusterUnwrap(c.scheduler_address)
    try:
        dist = charts.build_atlas(scene, texels_per_unit=10, cache_dir=tmp_path, unwrap_on=where)
    finally:
        where.close()
    ran = [b - a for a, b in zip(before, worker_unwraps(client), strict=True)]
    pieces = len(list(tmp_path.rglob("*.npz")))  # each computed piece stored in the local cache
    assert pieces > len(scene.objects) and where.counts["tasks"] == sum(ran) == pieces, (ran, pieces)
    assert min(ran) > 0 and charts.UNWRAP_CALLS == calls  # on both workers, none here
    for name in ("uvs", "tri_atlas", "object_atlas"):
        assert np.array_equal(getattr(dist, name), getattr(local, name)), name
    assert dist.sizes == local.sizes
    # the charts themselves, before packing (which rounds to float32 texels): bit for bit
    objs = charts._baked_objects(scene)
    here = charts._unwrap_all(scene, objs, None, 0, 600.0, None, 10.0)
    where = ClusterUnwrap(c.scheduler_address)
    try:
        there = charts._unwrap_all(scene, objs, None, 0, 600.0, None, 10.0, unwrap_on=where)
    finally:
        where.close()
    assert where.counts["tasks"] == pieces and here.keys() == there.keys()
    for i in here:
        for k, v in here[i].items():
            assert v.dtype == there[i][k].dtype and np.array_equal(v, there[i][k]), (i, k)
    before = worker_unwraps(client)

    again = ClusterUnwrap(c.scheduler_address)
    cached = charts.build_atlas(scene, texels_per_unit=10, cache_dir=tmp_path, unwrap_on=again)
    assert again.client is None and again.counts["tasks"] == 0
    assert worker_unwraps(client) == before
    assert np.array_equal(cached.uvs, local.uvs)


def test_the_bakes_charts_stage_unwraps_on_a_running_cluster(cluster, tmp_path, monkeypatch):
    """The bake's charts stage (pipeline.charts) sends its unwraps to the --scheduler's cluster:
    with an empty chart cache, one task per object, and the atlas of a bake without it; with
    ``local:N`` it unwraps in local worker processes (no cluster started for it)."""
    from baker import charts, pipeline
    from baker.settings import BakeSettings

    c, client = cluster
    monkeypatch.setenv("BAKER_CACHE_DIR", str(tmp_path / "cache"))
    cfg = BakeSettings(scheduler=c.scheduler_address, texels_per_unit=10).resolved().check()
    loaded = pipeline.load(CORNELL_OBJ, cfg)
    before = sum(worker_unwraps(client))
    charted = pipeline.charts(loaded, cfg)
    assert sum(worker_unwraps(client)) - before == len(loaded.scene.objects)  # each object one task
    local = charts.build_atlas(loaded.scene, texels_per_unit=10, cache_dir=None, workers=0)
    assert np.array_equal(charted.atlas.uvs, local.uvs) and charted.atlas.sizes == local.sizes
    monkeypatch.setattr(dist_cluster, "connect", None)  # local:N: not called
    monkeypatch.setenv("BAKER_CACHE_DIR", str(tmp_path / "cache2"))
    cfg = BakeSettings(scheduler="local:2", texels_per_unit=10).resolved().check()
    assert np.array_equal(pipeline.charts(loaded, cfg).atlas.uvs, local.uvs)


def test_radiosity_on_two_workers_is_the_local_transport_and_lightmap(cluster, monkeypatch):
    """--method radiosity with --scheduler: the first passes' blocks of form-factor rows (small
    here: dozens of blocks) run on both workers, each building the patches once; F, D, G, the
    solved values, the lightmaps and the ray count are the local bake's bit for bit."""
    from baker.integrators.radiosity import tracing

    c, client = cluster
    c.scale(2)
    client.wait_for_workers(2)
    monkeypatch.setattr(tracing, "RAYS_PER_CHUNK", 1 << 11)  # blocks are cut on the client
    kw = dict(write=False, method="radiosity", samples=8, texels_per_unit=6, denoise=False)
    here = baker.bake(CORNELL_OBJ, **kw)
    before = client.run(worker.stats)
    there = baker.bake(CORNELL_OBJ, scheduler=c.scheduler_address, **kw)
    after = client.run(worker.stats)
    a, b = here.transport, there.transport
    assert a.F.nnz > 1000
    assert all(np.array_equal(getattr(a.F, k), getattr(b.F, k)) for k in ("data", "indices", "indptr"))
    for name in ("D", "G", "values", "albedo", "area", "source_patch"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    for x, y in zip(here.lightmaps, there.lightmaps, strict=True):
        assert np.array_equal(x, y)
    assert here.stats["rays"] == there.stats["rays"] > 0
    d = there.stats["distributed"]
    blocks = [after[w]["row_blocks"] - before[w]["row_blocks"] for w in sorted(after)]
    assert d["workers_used"] == 2 and min(blocks) > 0 and sum(blocks) == d["chunks"] > 10, (blocks, d)
    assert [after[w]["radiosity_builds"] - before[w]["radiosity_builds"] for w in sorted(after)] == [1, 1]


def test_the_chunk_sampler_is_the_round_sampler_on_the_chunk():
    """A worker's sampler over a chunk's keys alone gives the round sampler's numbers at the
    chunk's render indices, in the Sobol table's dimensions and beyond (hashed)."""
    rng = np.random.default_rng(5)
    keys = (np.int64(1) << np.int64(32)) + np.sort(rng.choice(1 << 20, 500, replace=False)).astype(np.int64)
    full = TexelSampler(keys, 32, 12, seed=3)
    tex = np.sort(rng.choice(500, 60, replace=False)).astype(np.int64)
    spec = worker.ChunkSpec(digest="", guide_digest=None, scene="", guide=None, tex=tex, keys=keys[tex],
                            texels=None, num_texels=500, num_samples=32, dims=12, seed=3, s0=0, n=4, per_batch=8,
                            settings=None, split=False)
    part = worker.chunk_sampler(spec)
    texel, s = np.repeat(tex, 4), np.tile(np.arange(4, 8), len(tex))
    for d0, n in ((0, 2), (2, 10), (10, 6)):  # the last beyond the table: hashed from the keys
        assert np.array_equal(part.get(texel, s, d0, n), full.get(texel, s, d0, n))
    assert np.array_equal(part.shift, full.shift[tex]) and np.array_equal(part.table, full.table)


@pytest.mark.parametrize("scheduler, settings, code", [
    ("farm:8", {}, "E-SCHEDULER"),
    ("local:0", {}, "E-SCHEDULER"),
    ("local:2", {"bake_pass": "ao"}, "E-SCHEDULER"),
])
def test_bad_schedulers_are_refused_before_the_scene_loads(tmp_path, scheduler, settings, code):
    with pytest.raises(SettingsError) as e:
        baker.bake(tmp_path / "missing.obj", out=tmp_path / "o", scheduler=scheduler, **settings)
    assert e.value.code == code and e.value.subject == "scheduler"


def test_without_dask_the_option_says_how_to_install_it(monkeypatch, tmp_path, capsys):
    from baker.cli import main

    monkeypatch.setattr(check, "have_dask", lambda: False)
    assert main(["bake", str(CORNELL_OBJ), "--out", str(tmp_path / "o"), "--scheduler", "local:2"]) == 2
    err = capsys.readouterr().err
    assert "error[E-NO-DASK]" in err and "pip install 'baker[dist]'" in err
    assert not (tmp_path / "o").exists()


def test_an_unreachable_scheduler_is_a_coded_error(monkeypatch, tmp_path):
    monkeypatch.setattr(dist_cluster, "CONNECT_SECONDS", 1)
    with pytest.raises(SettingsError) as e:
        baker.bake(CORNELL_OBJ, out=tmp_path / "o", samples=1, texels_per_unit=4, scheduler="tcp://127.0.0.1:9")
    assert e.value.code == "E-SCHEDULER" and "dask scheduler" in e.value.fix
    assert not (tmp_path / "o").exists()


def test_workers_running_other_code_are_refused():
    """A worker with other baker sources (or numeric libraries) would bake other numbers: the
    bake refuses it, naming the worker and what differs."""
    mine = worker.fingerprint()

    class Client:  # answers client.run(fingerprint) as a cluster with one stale worker would
        def run(self, fn, workers=None):
            return {"tcp://a:1": dict(mine), "tcp://b:2": dict(mine, sources="0123456789abcdef")}

    with pytest.raises(SettingsError) as e:
        dist_cluster.check_workers(Client(), "tcp://s:8786", tries=1)
    assert e.value.code == "E-WORKER-CODE" and "tcp://b:2" in e.value.message and "sources" in e.value.message
    dist_cluster.check_workers(type("Same", (), {"run": lambda self, fn, workers=None: {"tcp://a:1": mine}})(),
                               "tcp://s:8786", tries=1)
