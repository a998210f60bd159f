"""Radiosity for lightmap texels: Monte Carlo form factors, a sparse linear solve, relighting.

Quantities (the texel convention of README.md, "How to read a lightmap"): a texel stores
t = E / pi, the outgoing radiance of a Lambertian surface is B = emission + albedo x t, and

    t_i = sum_j F_ij B_j + sky_i + direct_i

where F_ij is the form factor from patch i to patch j (the fraction of i's cosine-weighted
hemisphere that sees j).

Patches. Every texel of every atlas is a *source*: it shoots ``samples`` rays from points
jittered in its footprint (the path tracer's points: border texels clamp into their
triangle, leak-guarded texels keep the guard's point), each ray cosine-distributed about the
shading normal. Texels the leak guard marked invalid are sources too (they are not written):
a ray can still reach them -- e.g. the ceiling above a light hung 1 cm below it, which the
leak guard calls enclosed -- and mapping such hits to a neighbour loses that light. Sources
are grouped into *patches*: with ``patch_size`` k = 1 a patch is a
texel; with k > 1 a patch is a k x k block of texels of one atlas, one object and one major
normal axis, and its form-factor row is the area-weighted average of its texels' rays. A ray
hit (triangle, barycentrics) on the front of a baked triangle is mapped to texels through the
lightmap UVs (atlas.uvs at the hit -> image position -> the four texels around it, bilinear
weights, as an engine samples the lightmap; gutter texels are left out, and a hit with none
of the four takes the nearest texel within 2.5 texels) and so to their patches. Hits on unbaked geometry, on the
back of a baked triangle, or far from any texel go to per-(triangle, side) *fallback*
patches, created as they are found; they shoot rays of their own (uniform points on the
triangle) in further rounds until no new fallback patch appears.

F_ij = N_ij / N_i (variance F_ij (1 - F_ij) / N_i), stored as scipy CSR, float32.

First bounce, per emitter e (kept separable for relighting): the emission that reaches
source i directly -- analytic lights, emissive triangles, the world -- is estimated exactly as
the path tracer's first vertex: `PathIntegrator.direct` (next-event estimation, MIS against
the cosine ray) restricted to e, plus the cosine ray's own find (an emissive triangle of e, or
the world where it escapes), MIS-weighted the other way. So emission enters only through
these D_ie (B_j in the solve carries albedo x t_j only) and

    t = d + F (rho * t),   d_i = sum_e s_e D_ie        (the world is one emitter, "World")

which is linear in the emitter strengths s_e.

Solvers: Jacobi (t_0 = d; iteration k adds bounce k; it stops when the bounces left, estimated
as a geometric series from the last two, are below ``tolerance`` of the result -- the
infinite-bounce answer by default -- or after ``bounces`` iterations where a user caps them, so
a capped bake matches a path tracer with the same cap), Gauss-Seidel (triangular solves,
SuperLU) and progressive refinement (shoot the unshot power of the brightest patches first --
each step shoots the patches holding half the unshot power). Gauss-Seidel and progressive
solve the whole (infinite-bounce) system to ``tolerance``. Convergence: relative residual
||d + F(rho t) - t|| / ||t|| (area-weighted L1 of luminance) after each iteration, in the
manifest stats.

Texel values: t_texel = d_texel + g_texel + (u_p - g_p) of its patch (the first indirect
bounce g is gathered exactly at each ray's hit point, see `_first_pass`; bounces beyond it
come from the patches), so direct light and the first indirect bounce keep texel resolution
whatever the patch size.

Memory: the transport's size is estimated before tracing (upper bound: one non-zero per ray,
8 bytes each, twice while assembling, plus the per-emitter direct terms). Above
``memory_limit`` a larger patch size is tried (when patch_size is 0, automatic); if none fits,
the bake is matrix-free: each Jacobi iteration re-traces the same rays (same samples, so the
same result as the matrix) and gathers the previous iteration's texels; no transport is saved,
so such a bake cannot be relit (a manifest warning says so).

Relighting (`baker relight`, baker/relight.py): `Transport` holds F, patch albedo and area, the
per-emitter D (texel resolution), the source -> patch map and the texels' pixels, and the
solved texel values: the bake's, and (with more than one emitter) each emitter's alone
(`solver.solve_each`, after the combined solve). The light being linear in the strengths,
`Transport.relit_values(scales)` is a weighted sum of those -- no ray, no solve;
`Transport.texel_values(scales)` re-solves (for transports that hold no solutions, written
by an older baker). Cost to the bake (Cornell box, 1 emitter): no further solve, +0.83 MB on a 42.5 MB
transport.npz; per further emitter, one more right-hand side in the Jacobi products and
+12 bytes a texel.

Modules: `settings` (RadiositySettings), `solver` (solve, solve_each), `transport` (Transport,
the transport.npz file), `emitters` (per-emitter views), `tracing` (the bake). Relight imports
only `transport` (numpy; scipy and `solver` only for a transport it must solve); the package
imports each name's module on first use, so the tracer (Embree, numba) loads only for a bake.
"""

from __future__ import annotations

__all__ = ["SOLVERS", "RadiositySettings", "solve", "solve_each", "TRANSPORT_FILE", "TRANSPORT_FORMAT",
           "Transport", "build_emitters", "RadiosityIntegrator",
           "RadiosityResult", "bake_radiosity"]


def __getattr__(name: str):
    """Each public name from its module, imported on first use: importing the package (as
    relight does, for the transport) loads neither the tracer (Embree, numba) nor anything else
    it does not ask for."""
    if name in ("SOLVERS", "RadiositySettings"):
        from . import settings as module
    elif name in ("solve", "solve_each"):
        from . import solver as module
    elif name in ("TRANSPORT_FILE", "TRANSPORT_FORMAT", "Transport"):
        from . import transport as module
    elif name in ("build_emitters", "_restricted"):
        from . import emitters as module
    elif name in ("RadiosityIntegrator", "RadiosityResult", "bake_radiosity"):
        from . import tracing as module
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(module, name)
