"""The ``scheduler`` setting's check: the address, the method, Dask installed. Imports no Dask
and no baker module but the errors (`BakeSettings.check` reads it before numpy loads)."""

from __future__ import annotations

import importlib.util
import re

from ..errors import SettingsError

INSTALL = "pip install 'baker[dist]'"
LOCAL = re.compile(r"local:(\d+)")
REMOTE = re.compile(r"(tcp|tls)://\S+:\d+")
METHODS = ("path", "auto", "radiosity")  # the integrators that run on a cluster (auto: the path tracer there)


def have_dask() -> bool:
    """dask.distributed is installed (the ``dist`` extra)."""
    return importlib.util.find_spec("distributed") is not None


def check_scheduler(value: str | None, integrator: str = "path") -> None:
    """SettingsError unless ``value`` is None, ``local:N`` (N >= 1) or ``tcp://HOST:PORT`` (or
    ``tls://``), for an integrator that runs on a cluster, with Dask installed."""
    if value is None:
        return
    m = LOCAL.fullmatch(value)
    if not (m and int(m.group(1)) >= 1) and not REMOTE.fullmatch(value):
        raise SettingsError(f"unknown scheduler {value!r}", subject="scheduler", code="E-SCHEDULER",
                            fix="use local:N (N worker processes here) or tcp://HOST:PORT (a running "
                                "`dask scheduler`)")
    if integrator not in METHODS:
        raise SettingsError(f"a bake on a cluster runs the path tracer or radiosity, not {integrator!r}",
                            subject="scheduler", code="E-SCHEDULER",
                            fix="use --method path or radiosity (and --pass light), or bake without --scheduler")
    if not have_dask():
        raise SettingsError("--scheduler needs Dask (dask.distributed), which is not installed",
                            subject="scheduler", code="E-NO-DASK", fix=f"install it: {INSTALL}")
