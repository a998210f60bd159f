"""The unwrap of many objects on a Dask cluster: `charts.build_atlas(..., unwrap_on=ClusterUnwrap(address))`.

`charts._unwrap_all` cuts the baked objects into pieces (`charts.split_pieces`) and looks each
piece up in the local chart cache; the pieces that miss it are the jobs `ClusterUnwrap.run`
gets, where the local bake would start its own worker processes (`charts._run_workers`). Each
job is one task (`worker.unwrap`: `charts.unwrap_object` on the worker, on the job's arrays),
so the pieces unwrap on every worker thread of the cluster at once; the charts come back to
the client, which stores them in its cache and merges them in piece order, as locally: xatlas
is deterministic, the workers run the client's code and xatlas (`worker.fingerprint`), so
the atlas is the local one bit for bit. The cluster is reached only when a piece misses the
cache (a rebake of the same scene connects to nothing).

Errors are the local pool's: the unwraps not done within ``timeout`` seconds (all of them
together) are ``E-XATLAS-TIMEOUT`` naming the first such object, their tasks cancelled (a
worker thread inside a hung xatlas stays busy until the worker is restarted); a piece whose
workers died under it (Dask runs a task again on another worker when its worker dies, and
gives up after ``distributed.scheduler.allowed-failures`` deaths) is ``E-XATLAS-CRASH``.
"""

from __future__ import annotations

import uuid
from collections import Counter

from ..errors import ChartError
from . import worker


class ClusterUnwrap:
    """Where `build_atlas` runs its unwraps: the cluster at ``address`` (``tcp://HOST:PORT``),
    connected on the first `run` that has jobs (`cluster.connect`: first worker, same code) and
    disconnected by `close`. ``counts``: tasks sent, their arrays' bytes out and back."""

    def __init__(self, address: str):
        self.address = address
        self.client = self.cluster = None
        self.tag = uuid.uuid4().hex[:12]
        self.counts: Counter = Counter()

    def run(self, jobs: dict, names: dict, timeout: float) -> dict:
        """jobs: {job: (positions (P,3) float32, triangles (T,3) int32, options)} ->
        {job: `charts.unwrap_object` result}, every job a task on the cluster."""
        if not jobs:
            return {}
        if self.client is None:
            from .cluster import connect

            self.client, self.cluster = connect(self.address)
        from distributed import wait

        futures = {}
        for job, args in jobs.items():
            key = f"baker-unwrap-{self.tag}-{self.counts['tasks']}"
            self.counts["tasks"] += 1
            self.counts["sent_bytes"] += args[0].nbytes + args[1].nbytes
            futures[self.client.submit(worker.unwrap, *args, key=key, pure=False)] = job
        try:
            with self.client.as_current():  # this bake's client, not a caller's default one
                try:
                    _, late = wait(list(futures), timeout=timeout)
                except TimeoutError:
                    late = [f for f in futures if not f.done()]
            if late:
                first = min((futures[f] for f in late), key=list(jobs).index)
                raise ChartError(f"xatlas did not finish unwrapping within {timeout:g} s on the cluster",
                                 subject=f'object "{names[first]}"', code="E-XATLAS-TIMEOUT",
                                 fix="simplify the mesh (decimate), raise the timeout, or unwrap "
                                     "it yourself and bake with --keep-uvs")
            results = {}
            for f, job in futures.items():
                results[job] = self._result(f, names[job])
                self.counts["received_bytes"] += sum(a.nbytes for a in results[job].values())
            return results
        finally:
            self.client.cancel(list(futures))

    def _result(self, future, name: str) -> dict:
        try:
            return future.result()
        except Exception as e:
            if type(e).__name__ == "KilledWorker":  # its workers died under it, again and again
                raise ChartError(f"xatlas crashed the workers unwrapping the mesh ({e})",
                                 subject=f'object "{name}"', code="E-XATLAS-CRASH",
                                 fix="clean up the mesh (merge by distance, delete loose "
                                     "geometry) or unwrap it yourself and bake with --keep-uvs") from e
            raise

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
            self.client = self.cluster = None
