"""The client side of a distributed bake: the scene goes to the cluster once, each round's
chunks go out and their films come back.

`Farm.open` connects (`cluster.connect`) and publishes the scene bundle (the pickled scene,
atlas, lights and world: everything a worker builds its tracer from, no texels) on the cluster
as one task's data, which each worker fetches once and builds from once (`worker.built`). A round
(`Farm.round`, called by `batches._round`) is cut into chunks of whole batches; each chunk
carries its texels' records and sampler keys, and a window of them is in flight at a time.
A finished chunk's film is added at its texels' rows: rows of a round are each one chunk's
and zero before it, so the film is the local one bit for bit in whatever order chunks finish
(`merge`). A worker that dies has its chunks run again elsewhere (Dask reschedules them and
gives a new worker the bundle again); cancel() between chunks cancels the futures in flight.
Radiosity (`Farm.form_factor_rows`, called by `RadiosityIntegrator._first_pass`) sends each
chunk of sources of a round, a block of form-factor rows, as a task and hands the blocks back
in their order, for the local reduction.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import pickle
import time
import uuid
import warnings
from collections import Counter

import numpy as np

from ..errors import BakeError, Cancelled
from ..film import Film
from ..integrators.texel_points import TexelPoints
from . import worker
from .worker import ChunkSpec

CHUNKS_PER_THREAD = 8  # a round gets at least this many chunks per worker thread (balance) ...
MAX_BATCHES = 4  # ... of at most this many batches each (fewer, larger tasks: less overhead)
WINDOW_PER_THREAD = 3  # chunks in flight per worker thread: none idles while results travel
POLL_SECONDS = 0.1  # how often cancel() is asked while chunks run
STALL_SECONDS = 120  # no chunk finished and no worker left for this long: the bake fails


class Farm:
    """A bake's connection to a cluster: the client, the LocalCluster it started (or None), the
    scene bundle's future and what the rounds sent and got (`stats`)."""

    def __init__(self, client, cluster, address: str, ctx):
        self.client, self.cluster, self.address = client, cluster, address
        bundle = pickle.dumps({"scene": ctx.scene, "atlas": ctx.atlas, "lights": ctx.lights,
                               "env": ctx.env}, protocol=5)
        self.tag = uuid.uuid4().hex[:12]  # this bake's keys and dataset names
        self.digest = hashlib.sha256(bundle).hexdigest()[:24]
        self.scene = f"baker-scene-{self.tag}"
        self.published: list[str] = []
        self.bundle = self.publish(bundle, self.scene)
        self.guide = (None, None, None, None)  # (guide.Guide, its digest, its name, its future)
        self.radiosity = (None, None, None, None)  # (RadiosityIntegrator, bundle digest, name, future)
        self.counts: Counter = Counter(bundle_bytes=len(bundle))
        self.chunk_seconds: list[float] = []
        self.client_seconds = 0.0  # the client's own work: chunks cut and sent, films added
        self.workers_used: set[int] = set()

    @classmethod
    def open(cls, address: str, ctx) -> "Farm":
        from .cluster import connect

        client, cluster = connect(address)
        try:
            return cls(client, cluster, address, ctx)
        except BaseException:
            client.close()
            if cluster is not None:
                cluster.close()
            raise

    def publish(self, data: bytes, name: str):
        """A future holding ``data`` on the cluster (`worker.hold`), published as dataset
        ``name`` (`worker.fetch`): a worker fetches it from whichever worker has it, and the
        scheduler keeps the bytes in the task to run it again if every copy dies."""
        with warnings.catch_warnings():  # the bundle is meant to be in the task: see hold
            warnings.filterwarnings("ignore", message="Sending large graph")
            future = self.client.submit(worker.hold, data, key=name, pure=False)
        self.client.publish_dataset(future, name=name)
        self.published.append(name)
        return future

    def serves(self, points) -> bool:
        """The farm can run a round over ``points``: texel points it can cut into chunks."""
        return isinstance(points, TexelPoints) and isinstance(points.idx, np.ndarray)

    def _guide_for(self, guide):
        """(name, digest) of ``guide`` published on the cluster ((None, None): unguided),
        sent once."""
        if guide is None:
            return None, None
        if self.guide[0] is not guide:
            data = pickle.dumps(guide, protocol=5)
            digest = hashlib.sha256(data).hexdigest()[:24]
            name = f"baker-guide-{self.tag}-{digest}"
            self.guide = (guide, digest, name, self.publish(data, name))
            self.counts["guide_bytes"] += len(data)
        return self.guide[2], self.guide[1]

    def threads(self) -> int:
        """Worker threads on the cluster now (at least 1)."""
        return max(1, sum(self.client.nthreads().values()))

    def round(self, integ, film: Film, texels: np.ndarray, s0: int, n: int, sampler, points: TexelPoints,
              settings, progress, cancel, per_batch: int) -> None:
        """`batches._round` on the cluster: samples s0 .. s0+n-1 of ``texels`` (M,) render
        indices into ``film``, ``per_batch`` texels a batch, chunks of whole batches."""
        guide, guide_digest = self._guide_for(integ.guide)
        texels = np.asarray(texels, np.int64)
        threads = self.threads()
        batches = -(-len(texels) // per_batch)
        step = per_batch * int(np.clip(batches // (CHUNKS_PER_THREAD * threads), 1, MAX_BATCHES))
        common = dict(digest=self.digest, guide_digest=guide_digest, scene=self.scene, guide=guide,
                      num_texels=len(sampler.keys),
                      num_samples=len(sampler.table), dims=int(sampler.dims), seed=int(sampler.seed),
                      s0=int(s0), n=int(n), per_batch=int(per_batch), settings=settings,
                      split=film.direct is not None)
        starts = iter(range(0, len(texels), step))
        self.counts["rounds"] += 1
        self.counts["batches"] += batches

        def submit():
            c0 = next(starts, None)
            if c0 is None:
                return None
            t = time.perf_counter()
            tex = texels[c0:c0 + step]
            spec = ChunkSpec(tex=tex, keys=sampler.keys[tex], texels=points.texels(tex), **common)
            key = f"baker-chunk-{self.tag}-{self.counts['chunks']}"
            self.counts["chunks"] += 1
            self.counts["sent_bytes"] += spec.nbytes()
            future = self.client.submit(worker.run_chunk, spec, key=key, pure=False)
            self.client_seconds += time.perf_counter() - t
            return future, tex

        with contextlib.closing(self._completed(submit, cancel, WINDOW_PER_THREAD * threads)) as finished:
            for tex, part in finished:
                t = time.perf_counter()
                merge(film, tex, part.film)
                integ._count(part.rays)
                self.counts["received_bytes"] += part.nbytes()
                self.chunk_seconds.append(part.seconds)
                self.workers_used.add(part.pid)
                self.client_seconds += time.perf_counter() - t
                if progress is not None:
                    progress(len(tex) * n)

    def _radiosity_for(self, integ) -> tuple[str, str]:
        """(digest, name) of the radiosity bundle (texel sets, settings, patch size: what a
        worker builds the client's patches from, and the integrator's class, pickled by name:
        the worker imports it when it loads the bundle) published on the cluster, sent once."""
        if self.radiosity[0] is not integ:
            data = pickle.dumps({"kind": type(integ), "texel_sets": integ.texel_sets, "settings": integ.cfg,
                                 "dilate": integ.dilate, "patch_size": int(integ.patch_size)}, protocol=5)
            digest = hashlib.sha256(data).hexdigest()[:24]
            name = f"baker-radiosity-{self.tag}-{digest}"
            self.radiosity = (integ, digest, name, self.publish(data, name))
            self.counts["radiosity_bytes"] += len(data)
        return self.radiosity[1], self.radiosity[2]

    def form_factor_rows(self, integ, chunks: list, sampler, offset: int, cancel):
        """`RadiosityIntegrator._first_pass` on the cluster: each chunk (lo, hi) of sources (a
        block of form-factor rows) one task (`worker.run_rows`), a window of them in flight;
        yields their parts in chunk order (the reduction is the local one, in the same order,
        whatever finishes first)."""
        digest, name = self._radiosity_for(integ)
        fb_key = np.asarray(integ.fb_key, np.int64)
        threads = self.threads()
        todo = iter(enumerate(chunks))
        ready: dict = {}
        nxt = 0
        self.counts["rounds"] += 1

        def submit():
            item = next(todo, None)
            if item is None:
                return None
            i, (lo, hi) = item
            spec = worker.RowsSpec(digest=self.digest, scene=self.scene, radiosity=digest, name=name,
                                   fb_key=fb_key, keys=np.asarray(sampler.keys[lo:hi], np.int64),
                                   lo=int(lo), hi=int(hi), offset=int(offset))
            key = f"baker-rows-{self.tag}-{self.counts['chunks']}"
            self.counts["chunks"] += 1
            self.counts["sent_bytes"] += spec.nbytes()
            return self.client.submit(worker.run_rows, spec, key=key, pure=False), i

        with contextlib.closing(self._completed(submit, cancel, WINDOW_PER_THREAD * threads)) as finished:
            for i, part in finished:
                self.counts["radiosity_rays"] += part.pop("rays_traced")
                self.chunk_seconds.append(part.pop("seconds"))
                self.workers_used.add(part.pop("pid"))
                self.counts["received_bytes"] += sum(a.nbytes for a in _arrays(part))
                ready[i] = part
                while nxt in ready:
                    yield ready.pop(nxt)
                    nxt += 1

    def _completed(self, submit, cancel, window: int):
        """Run the tasks ``submit()`` makes (each call -> (future, tag), or None when none is
        left), ``window`` of them in flight; yield (tag, result) as each finishes, in finishing
        order, and submit the next. cancel() is asked every POLL_SECONDS; on an error, a cancel
        or the caller closing this generator, the tasks in flight are cancelled."""
        pending: dict = {}

        def more() -> bool:
            item = submit()
            if item is not None:
                pending[item[0]] = item[1]
            return item is not None

        try:
            while len(pending) < window and more():
                pass
            last = time.monotonic()
            while pending:
                if cancel is not None and cancel():
                    raise Cancelled("the bake was cancelled", fix="earlier outputs are unchanged")
                done = self._finished(pending)
                if not done:
                    last = self._check_stalled(last)
                    continue
                last = time.monotonic()
                for f in done:
                    tag = pending.pop(f)
                    result = self._result(f)
                    f.release()
                    yield tag, result
                    more()
        except BaseException:
            self.client.cancel(list(pending))
            raise

    def _finished(self, pending: dict) -> list:
        """The futures of ``pending`` done within POLL_SECONDS (in submission order)."""
        from distributed import wait

        try:
            # this bake's client, not the process's default one (a caller may have its own)
            with self.client.as_current():
                done, _ = wait(list(pending), timeout=POLL_SECONDS, return_when="FIRST_COMPLETED")
        except TimeoutError:
            return []
        return [f for f in pending if f in done]

    def _result(self, future):
        try:
            return future.result()
        except Exception as e:
            if type(e).__name__ == "KilledWorker":  # its workers died under it, again and again
                raise BakeError(f"a chunk's workers died {e}", subject=f"scheduler {self.address}",
                                code="E-WORKER-LOST",
                                fix="check the workers' memory (dask worker --memory-limit) and logs") from e
            raise

    def _check_stalled(self, last: float) -> float:
        if time.monotonic() - last < STALL_SECONDS:
            return last
        if not self.client.nthreads():
            raise BakeError(f"no worker left for {STALL_SECONDS} s", subject=f"scheduler {self.address}",
                            code="E-WORKER-LOST", fix=f"start workers: dask worker {self.address} --nthreads 1")
        return time.monotonic()

    def stats(self) -> dict:
        """What the bake sent and got, for the manifest's ``stats.distributed``: workers, chunks,
        rounds, the scene's builds on each worker that built it (1 each: built once), bytes
        (bundle, guide, chunks out, films back) and seconds of chunk work."""
        done = list(self.client.run(worker.stats).values())
        builds = [s["builds"].get(self.digest, 0) for s in done]
        fetches = [s["fetches"].get(self.digest, 0) for s in done]
        secs = self.chunk_seconds or [0.0]
        return {"scheduler": "local" if self.cluster is not None else "remote", "bundle": self.digest,
                "workers": len(self.client.nthreads()), "workers_used": len(self.workers_used),
                "threads": self.threads(), "scene_builds": [b for b in builds if b],
                "scene_fetches": [f for f in fetches if f],
                **{k: int(v) for k, v in self.counts.items()},
                "chunk_seconds": {"total": round(float(np.sum(secs)), 3), "mean": round(float(np.mean(secs)), 4),
                                  "max": round(float(np.max(secs)), 4)},
                "client_seconds": round(self.client_seconds, 3)}

    def close(self) -> None:
        """Release the bake's data on the cluster and disconnect (a LocalCluster stops)."""
        try:
            if self.cluster is None:  # a running cluster serves other bakes: free what this one used
                try:
                    self.client.run(worker.forget, self.digest)
                    for name in self.published:
                        self.client.unpublish_dataset(name)
                except Exception:  # a closing cluster: nothing left to free
                    pass
        finally:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()


def merge(film: Film, rows: np.ndarray, part: Film) -> None:
    """Add a chunk's film ``part`` (one row per texel of the chunk) into ``film`` at ``rows``
    (its texels' rows there), every per-texel array of it (split parts, extra channels) too.
    A row that is zero before (each texel's samples of a round come in one chunk) gets the
    chunk's sums exactly: 0 + x == x."""
    for f in dataclasses.fields(part):
        a = getattr(part, f.name)
        if a is None:
            continue
        dst = getattr(film, f.name)
        if isinstance(a, Film):
            if dst is None:
                raise ValueError(f"a chunk brought a {f.name} film the bake's film has not")
            merge(dst, rows, a)
        elif isinstance(a, np.ndarray):
            if dst is None:
                dst = np.zeros((len(film.count),) + a.shape[1:], a.dtype)
                setattr(film, f.name, dst)
            dst[rows] += a


def _arrays(part: dict):
    """The numpy arrays of a radiosity chunk's part (its hits' too)."""
    for v in part.values():
        if isinstance(v, np.ndarray):
            yield v
        elif isinstance(v, tuple):
            yield from (a for a in v if isinstance(a, np.ndarray))
