"""The integrators a bake can run, by name (``--method``, `BakeSettings.method`).

Each entry is a `baker.stages.Integrator` subclass, or "module:Class" naming one: names stay
strings until a bake asks for one, so listing them (``baker --help``, the settings table)
imports no numpy and no tracer. A new integrator is one module and one entry here.
"""

from __future__ import annotations

import importlib

REGISTRY: dict[str, object] = {
    "path": "baker.integrators.path_bake:PathBake",
    "radiosity": "baker.integrators.radiosity_bake:RadiosityBake",
    "ao": "baker.integrators.ao_bake:AOBake",  # --pass ao
    "light": "baker.integrators.light_bake:LightBake",  # light tracing (docs/light_tracing.md)
    "photon": "baker.integrators.photon_bake:PhotonBake",  # photon maps + final gather (docs/light_tracing.md)
    "path+caustics": "baker.integrators.photon_bake:CausticBake",  # path tracing + caustic photons
    "auto": "baker.integrators.auto_bake:AutoBake",  # chosen per scene, explained in the manifest
    "bdpt": "baker.integrators.bdpt_bake:BDPTBake",  # bidirectional (docs/bdpt.md)
}


def names() -> tuple[str, ...]:
    """The registered integrators' names, in registration order."""
    return tuple(REGISTRY)


def get(name: str):
    """The integrator class registered as ``name`` (imported on first use); KeyError if none."""
    entry = REGISTRY[name]
    if isinstance(entry, str):
        module, _, attr = entry.partition(":")
        entry = getattr(importlib.import_module(module), attr)
    return entry
