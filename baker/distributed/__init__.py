"""Distributed baking on Dask (``--scheduler``): the same lightmap from a laptop or a farm.

``--scheduler local:N`` starts a `distributed.LocalCluster` of N worker processes (one thread
each) for the bake; ``--scheduler tcp://HOST:PORT`` uses a running cluster (``dask scheduler``
and ``dask worker``, docs/distributed.md). The path tracer's rounds (`batches.render`) go to
the cluster in chunks of whole batches, radiosity's first passes in blocks of form-factor rows
(`farm.Farm.form_factor_rows`), and the unwraps of a ``tcp://`` cluster's bake piece by piece
(`unwrap_on`); the result is the local bake's, bit for bit.

    __init__  `farm_for`, the bake's farm
    check     the setting's check (no Dask import)
    cluster   connecting: the LocalCluster or the running scheduler, the workers' fingerprint
    farm      the client side: the scene bundle, chunks out, films back, progress, cancel
    worker    the worker side: the scene cache (one Embree scene per worker), a chunk's paths,
              a block of form-factor rows, an object piece's unwrap
    unwrap    the client side of the unwrap: the pieces that miss the chart cache, as tasks

Imports nothing heavy: the settings' check reads it before numpy loads.
"""

from __future__ import annotations

from contextlib import contextmanager

from .check import INSTALL, LOCAL, check_scheduler, have_dask  # noqa: F401 (the package's names)


@contextmanager
def farm_for(ctx):
    """The bake's `farm.Farm` on the cluster ``ctx.cfg.scheduler`` names, closed (its cluster
    too, for ``local:N``) when the block ends; None without a scheduler."""
    address = getattr(ctx.cfg, "scheduler", None)
    if address is None:
        yield None
        return
    check_scheduler(address)
    from .farm import Farm

    farm = Farm.open(address, ctx)
    try:
        yield farm
    finally:
        farm.close()


@contextmanager
def unwrap_on(address: str | None):
    """Where the bake's charts stage unwraps (`charts.build_atlas`'s ``unwrap_on``): a
    `unwrap.ClusterUnwrap` on a running cluster (``tcp://``), disconnected when the block ends;
    None (the local worker processes) without a scheduler and for ``local:N``, whose workers
    would be this machine's cores, which the local processes use already without a cluster's
    start."""
    if address is None or LOCAL.fullmatch(address):
        yield None
        return
    check_scheduler(address)
    from .unwrap import ClusterUnwrap

    where = ClusterUnwrap(address)
    try:
        yield where
    finally:
        where.close()
