"""Connecting a bake to a Dask cluster: ``local:N`` starts a `distributed.LocalCluster` of N
worker processes (one thread each) for this bake alone; ``tcp://HOST:PORT`` connects to a
running scheduler. Either way the bake waits for a first worker and checks that every worker
runs the client's code (`worker.fingerprint`): the same lightmap, bit for bit, needs the same
baker and the same numeric libraries everywhere."""

from __future__ import annotations

import logging
import signal
import threading
from contextlib import contextmanager

from ..errors import SettingsError
from .check import INSTALL, LOCAL

CONNECT_SECONDS = 30  # to reach a running scheduler
WORKER_SECONDS = 120  # for its first worker to join (a LocalCluster's start included)


def connect(address: str):
    """(distributed.Client, the LocalCluster it started or None) for ``address``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise SettingsError("--scheduler needs Dask (dask.distributed), which is not installed",
                            subject="scheduler", code="E-NO-DASK", fix=f"install it: {INSTALL}") from e
    m = LOCAL.fullmatch(address)
    cluster = None
    try:
        if m:
            with _sigint_ignored():
                cluster = LocalCluster(n_workers=int(m.group(1)), threads_per_worker=1, processes=True,
                                       dashboard_address=":0", silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            client = Client(address, timeout=CONNECT_SECONDS)
    except (OSError, TimeoutError) as e:
        if cluster is not None:
            cluster.close()
        raise SettingsError(f"cannot reach the Dask scheduler ({e})", subject=f"scheduler {address}",
                            code="E-SCHEDULER", fix="start it (`dask scheduler`) or check the address") from e
    try:
        client.wait_for_workers(1, timeout=WORKER_SECONDS)
        check_workers(client, address)
    except BaseException as e:
        client.close()
        if cluster is not None:
            cluster.close()
        if isinstance(e, TimeoutError):
            raise SettingsError(f"no worker joined in {WORKER_SECONDS} s", subject=f"scheduler {address}",
                                code="E-SCHEDULER",
                                fix=f"start workers: dask worker {address} --nthreads 1") from e
        raise
    return client, cluster


def check_workers(client, address: str, tries: int = 3) -> None:
    """SettingsError unless every worker runs the client's code (`worker.fingerprint`, each
    side reading its files now: asked again after a second when they differ, in case a file
    changed between the two readings)."""
    import time

    from .worker import fingerprint

    for attempt in range(tries):
        mine = fingerprint()
        differ = {w: sorted(k for k in mine if theirs.get(k) != mine[k])
                  for w, theirs in client.run(fingerprint).items()}
        differ = {w: keys for w, keys in differ.items() if keys}
        if not differ:
            return
        if attempt + 1 < tries:
            time.sleep(1.0)
    worker, keys = next(iter(differ.items()))
    theirs = client.run(fingerprint, workers=[worker])[worker]
    raise SettingsError(
        f"worker {worker} runs other code than this bake ("
        + ", ".join(f"{k}: {theirs.get(k)} there, {mine[k]} here" for k in keys) + ")",
        subject=f"scheduler {address}", code="E-WORKER-CODE",
        fix="install the same baker (and numpy, numba, embreex) on every worker")


@contextmanager
def _sigint_ignored():
    """SIGINT ignored while a LocalCluster starts its processes, which inherit that: Ctrl-C on a
    terminal reaches the whole process group, and the bake (`progress.CtrlC`) stops them
    itself after cancelling their tasks, instead of their dying under it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
