"""Per-emitter views of the bake's lights and world: each sees one emitter only, so the first
bounce is kept separable for relighting."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np


@dataclass
class _Emitter:
    name: str
    kind: str          # light | material | world
    integ: object      # a PathIntegrator view whose direct() sees only this emitter
    sampler: object    # its LightSampler view (None for the world)
    material: int = -1


def _restricted(lights, mask: np.ndarray):
    """A view of ``lights`` that selects only the entries in ``mask`` (renormalised pmf)."""
    r = copy.copy(lights)
    p = np.where(mask, lights.pmf, 0.0)
    r.set_pmf(p / p.sum() if p.sum() > 0 else mask / mask.sum())
    return r


def build_emitters(scene, lights, env, integ) -> list[_Emitter]:
    """One entry per light, per emissive material, and the world (the manifest's order)."""
    no_lights = copy.copy(lights)
    no_lights.count = 0
    black = copy.copy(env)
    black.black = True
    out = []

    def view(ls, world):
        return integ.with_emitters(ls, env if world else black)

    for i in range(lights.num_analytic):
        mask = np.zeros(lights.count, bool)
        mask[i] = True
        ls = _restricted(lights, mask)
        out.append(_Emitter(lights.names[i], "light", view(ls, False), ls))
    tri_mat = scene.tri_material[lights.emissive_triangles]
    for m in np.unique(tri_mat):
        mask = np.zeros(lights.count, bool)
        mask[lights.num_analytic + np.flatnonzero(tri_mat == m)] = True
        ls = _restricted(lights, mask)
        out.append(_Emitter(scene.materials[int(m)].name, "material", view(ls, False), ls, int(m)))
    if not env.black:
        out.append(_Emitter("World", "world", view(no_lights, True), None))
    return out
