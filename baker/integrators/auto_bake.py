"""``--method auto``: the method chosen per scene (`choose`), and the choice explained in the
manifest: ``manifest["method"] = {"requested": "auto", "chosen": ..., "why": ...}`` (the
manifest's ``settings.method`` stays what was asked, ``auto``). The chosen integrator runs on
the same context and settings, so an ``auto`` bake that chose ``path`` is ``--method path``'s,
byte for byte.
"""

from __future__ import annotations

import numpy as np

from ..stages import Context, Integrated, Integrator


def delta_materials(scene) -> list[str]:
    """Names of the materials some triangle uses that have a delta lobe: a mirror or glass
    interface the path tracer's next-event estimation cannot see a light through
    (`baker.materials`: transmission > 0, always a smooth interface; a reflection lobe of GGX
    alpha below `DELTA_ALPHA`: metallic or specular > 0 at roughness < ~0.03)."""
    from ..materials import DELTA_ALPHA

    used = set(np.unique(np.asarray(scene.tri_material)).tolist()) if len(scene.tri_material) else set()
    out = []
    for i, m in enumerate(scene.materials):
        if i not in used:
            continue
        glass = m.transmission > 0 and m.metallic < 1
        mirror = m.roughness ** 2 < DELTA_ALPHA and (m.metallic > 0 or (m.specular > 0 and m.transmission < 1))
        if glass or mirror:
            out.append(m.name)
    return out


def choose(scene, lights, cfg) -> tuple[str, str]:
    """The method ``auto`` runs on this scene, and why (a sentence for the manifest).

    The rule, and the measurements it rests on (docs/light_tracing.md):

    - ``path`` wherever no analytic light (point, spot, sun, area) can reach a surface through a
      delta lobe: the path tracer finds every other path (emissive triangles and the world by
      bounces, through any specular chain), and on such scenes the caustic photons add nothing
      but time (their map is empty). Also ``path`` where the bake asks for what only the path
      tracer gives (``--directional``, ``--scheduler``, ``--adaptive-error``, ``--guide-depth``).
      The photon method with final gathering is not chosen: on the Cornell box it has a lower
      per-texel noise at equal samples but a density-estimation bias of its own (its table in
      docs/light_tracing.md), and the Cycles comparisons that would decide where it wins
      (door ajar, corridor, glass sphere) are another measurement's;
    - ``path+caustics`` where the scene has both a material with a delta lobe (`delta_materials`)
      and an analytic light: a point light under a small mirror puts 10.3 % of the floor's light
      in paths the path tracer never counts (light tracing against it, +10.3 % +- 0.7 %); under a
      glass ball the path tracer has 1/75 of the light; a sun through a glass pane is all caustic.
      The photons cost about as much as the path tracer's paths at equal ``--samples``.

    The test is on the material table and the light list (no ray): cheap, and conservative
    (a mirror no light reaches still gets the photons)."""
    if getattr(cfg, "directional", False) or getattr(cfg, "scheduler", None) or \
            getattr(cfg, "adaptive_error", None) is not None or int(getattr(cfg, "guide_depth", 0)) > 0:
        return "path", "the bake asks for what only the path tracer gives (directional, cluster, adaptive or guided)"
    analytic = int(lights.num_analytic)
    delta = delta_materials(scene)
    if not delta:
        return "path", "no material with a delta (mirror or glass) lobe: the path tracer finds every path"
    if analytic == 0:
        return "path", (f"delta-lobe materials ({', '.join(delta[:4])}) but no point, spot, sun or area "
                        "light: the path tracer finds emissive surfaces and the world through them")
    return "path+caustics", (f"delta-lobe materials ({', '.join(delta[:4])}) and {analytic} point, spot, sun "
                             "or area light(s): caustic photons for the light the path tracer cannot "
                             "find through mirrors and glass")


class AutoBake(Integrator):
    """``--method auto``: `choose`, then the chosen integrator."""

    def integrate(self, ctx: Context) -> Integrated:
        from . import get

        chosen, why = choose(ctx.scene, ctx.lights, ctx.cfg)
        result = get(chosen)().integrate(ctx)
        result.manifest = dict(result.manifest, method={"requested": "auto", "chosen": chosen, "why": why})
        return result
