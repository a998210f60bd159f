"""The path tracer compiled: `FastPathIntegrator`, the default integrator, runs the estimator
of the numpy reference `path.PathIntegrator` (same estimators, same sample dimensions;
tests/test_kernels.py checks the two agree on Lambertian scenes) as numba kernels: one pass
over all active paths per stage, no temporaries, the GIL released so batches run on every core.
Beyond the reference it scatters off real materials (`baker.materials`: glossy, metal, glass)
and lets rays and shadows through partly transparent surfaces (alpha).

The kernels read named tables built once per bake (`Tables`): the lights
(`baker.lights_compiled.LightTable`), the world (`baker.envmap.EnvTable`) and the surfaces
(`baker.shading.SurfaceTable`, materials included); the per-point sampling they call lives
beside each concept (`baker.lights_compiled`, `baker.envmap`, `baker.sampling`,
`baker.shading`, `baker.materials`, the guide's in `baker.integrators.guide`). Per path they
pass named records of arrays: `Vertices`, `ShadowRays`, `Bounces`, `Hits`, `PathState`.

A vertex on a plain opaque Lambertian (the texel's own, and most surfaces) takes its albedo
into the path's throughput when the path arrives and bounces cosine-weighted; a vertex on any
other material keeps the material (`Vertices.mat`) and applies its BSDF at next-event
estimation and at its bounce.

Stages per bounce (``u`` are the vertex's 8 uniforms: light select, light uv, world uv,
bounce uv, roulette):

1. `nee_rays`: one light sample and one world sample per path -> the shadow rays worth tracing
   (compacted) + their contributions
2. Embree ``occluded`` (``intersect`` through partly transparent surfaces, `_occluded`);
   `nee_add` adds the unblocked contributions
3. `bounce_rays`: bounce directions (cosine-weighted, or drawn from the material) -> rays (on
   guided vertices `guide.guide_bounce`: a cosine / bright-cell mixture)
4. Embree ``intersect`` (crossing partly transparent surfaces by chance, `_intersect`; and
   ``occluded`` for guided rays, then `guide.guide_mix`: the mixture's density);
   `bounce_resolve` adds world / emission found (MIS), moves the path to the hit, multiplies
   the albedo or keeps the material, plays Russian roulette.

Directional bakes (`PathSettings.directional`) also estimate, per path, the L1 SH of the
incident radiance at the texel (`baker.sh`): L_lm = integral of L(w) Y_lm(w) dw over the
hemisphere above it. A path's estimate of the texel's E/pi is a sum of terms
f = (cos0 / pi) L(w0) W / p(w0) (MIS and roulette in W), each through the first segment
w0 that found it -- a shadow ray of the texel's own next-event estimation, or the first
bounce for everything after it (an emitter or the world the bounce hits, and all deeper
vertices). So f * pi Y_lm(w0) / cos0 = L(w0) Y_lm(w0) W / p(w0) is an unbiased estimate of
L_lm, term by term (`sh_weights`; cos0 = n . w0 with the texel's shading normal, > 0 for
every term). Since Y_1m(w) = C1 w_m, n . (L_11, L_1-1, L_10) / (pi C1) = f: the band-1
estimate gives back the plain lightmap's, sample by sample.
Directly sampled light is MIS-weighted against the cosine bounce, which keeps pi/cos0 bounded
near the horizon; the indirect light's 1/cos0 makes the second moment grow as log(samples)
(the variance is finite at any sample count, but only just).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numba import njit

from ..accel import Accel, ray_epsilon
from ..envmap import EnvTable, Environment, env_eval_pdf, env_lookup, env_sample
from ..jit import HELPER, JIT
from ..lights import LightSampler
from ..lights_compiled import G_NA, PMF, LightTable, entry_sample, light_sample, light_table, light_uv, triangle_pdf
from ..sampling import PI, TexelSampler, concentric_disk, local_to_world, power_weight, sobol_rotated
from ..scene import Scene
from ..materials import bsdf_eval, bsdf_sample
from ..sampling import onb
from ..sh import C1, Y00
from ..shading import SurfaceTable, albedo_at, alpha_at, hit_normals, surface_table
from .path import DIMS_PER_VERTEX, PathIntegrator, PathSettings, SurfacePoints


# ----------------------------------------------------------------------------- records


@dataclass
class Tables:
    """What the kernels read about the scene, built once per bake."""

    lights: LightTable
    env: EnvTable
    surf: SurfaceTable
    extent: float  # the scene's size, for ray offsets (Accel.extent)

    @classmethod
    def build(cls, scene: Scene, accel: Accel, lights: LightSampler, env: Environment) -> "Tables":
        return cls(light_table(lights), env.table(), surface_table(scene, accel.geo_normals),
                   float(accel.extent))

    def with_emitters(self, lights: LightSampler, env: Environment) -> "Tables":
        """These tables with other lights and world (the surfaces shared, not copied)."""
        return replace(self, lights=light_table(lights), env=env.table())


class Vertices(NamedTuple):
    """One vertex per path: (n,3) float64 positions, unit shading and geometric normals (both
    on the side the path arrived from), and how it scatters: mat (n,) int64 its material where
    that is not a plain Lambertian (-1: a Lambertian whose albedo the throughput already holds,
    the texel's own vertex included), base (n,3) the material's textured base colour, wo (n,3)
    the unit direction back along the path, enter (n,) bool the geometric normal faces wo."""

    P: np.ndarray
    Ns: np.ndarray
    Ng: np.ndarray
    mat: np.ndarray
    base: np.ndarray
    wo: np.ndarray
    enter: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "Vertices":
        return cls(np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty(n, np.int64),
                   np.empty((n, 3)), np.empty((n, 3)), np.empty(n, np.bool_))

    def head(self, c: int) -> "Vertices":
        """The first c vertices."""
        return Vertices(*(a[:c] for a in self))


def vertices_of(pts: SurfacePoints) -> Vertices:
    """The `Vertices` (float64, C-contiguous) of texel points: white Lambertians (mat -1)."""
    n = len(pts.position)
    P, Ns, Ng = (np.ascontiguousarray(a, np.float64) for a in (pts.position, pts.normal, pts.geo_normal))
    return Vertices(P, Ns, Ng, np.full(n, -1, np.int64), np.zeros((n, 3)), np.zeros((n, 3)), np.ones(n, np.bool_))


class ShadowRays(NamedTuple):
    """Rows of shadow rays (`nee_rays`): (R,3) float32 origins, (R,3) float32 directions,
    (R,) float32 lengths, (R,3) float64 contributions if unblocked, (R,) int64 the row of
    the path each belongs to, (R,3) float64 the direction the light or world was sampled in
    (``dirs`` is re-aimed from the offset origin; a directional bake's SH weigh by this one,
    whose cosine the contribution holds)."""

    org: np.ndarray
    dirs: np.ndarray
    tmax: np.ndarray
    contrib: np.ndarray
    src: np.ndarray
    wi: np.ndarray


class Bounces(NamedTuple):
    """One bounce ray per path: (n,3) float32 origins, (n,3) float64 directions, (n,) float64
    solid-angle density drawn with (inf: a mirror or refraction lobe), (n,) bool the ray is
    valid (it leaves on the side its lobe scatters to), (n,) float64 throughput scale ((cos/pi)
    / density of a cosine or guided bounce from a Lambertian vertex: 1 unguided), (n,3) float64
    f cos / density of a bounce from a material vertex (mat >= 0), (n,) bool its lobe was a
    mirror (no MIS for what it finds)."""

    org: np.ndarray
    dirs: np.ndarray
    pdf: np.ndarray
    above: np.ndarray
    scale: np.ndarray
    weight: np.ndarray
    mirror: np.ndarray

    @classmethod
    def empty(cls, n: int, scale: np.ndarray) -> "Bounces":
        return cls(np.empty((n, 3), np.float32), np.empty((n, 3)), np.empty(n), np.empty(n, np.bool_), scale,
                   np.ones((n, 3)), np.zeros(n, np.bool_))


class Hits(NamedTuple):
    """Embree's answer per bounce: (n,) int32 triangle (-1: none), float32 distance and
    barycentrics (b1, b2)."""

    tri: np.ndarray
    t: np.ndarray
    hu: np.ndarray
    hv: np.ndarray


class PathState(NamedTuple):
    """Per path (m paths of a batch): (m,3) float64 radiance so far and throughput, (m,) the
    product of the guide's throughput scales (Russian roulette divides it out)."""

    radiance: np.ndarray
    beta: np.ndarray
    g_scale: np.ndarray


# ----------------------------------------------------------------------------- kernels


@njit(**HELPER)
def _nee_rays(v, u, a_all, extent, alpha_v, has_lights, lt, et, st, sr, ls, le, scratch, fc, tmp):
    """Shadow rays of each path at its vertex v (`Vertices`) towards a light and the world,
    only those that need tracing, in path order: row k of sr (`ShadowRays`) is a ray of path
    sr.src[k]. Returns the number of rows.
    alpha_v (m,): the share of each path's bounce drawn by cosine sampling (1 unless guided):
    the MIS weights use alpha * cos/pi, the bounce's density towards lights and the world,
    which the guide never picks.
    a_all > 0: each of the first a_all (analytic) lights is sampled too, light j at
    `light_uv`(u[:, 1:3], j), and the selected sample then only counts where it chose an
    emissive triangle (what the analytic lights would have given it is theirs now).
    A vertex with a material (v.mat >= 0) weighs each sample by its BSDF (`bsdf_eval`) and
    its MIS weight by the BSDF's density; fc, tmp: (3,) work."""
    P, Ns, Ng = v.P, v.Ns, v.Ng
    org, dirs, tmax, contrib, src, wi = sr.org, sr.dirs, sr.tmax, sr.contrib, sr.src, sr.wi
    lf = lt.f
    m = P.shape[0]
    k = 0
    for i in range(m):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        gx, gy, gz = Ng[i, 0], Ng[i, 1], Ng[i, 2]
        eps = ray_epsilon(px, py, pz, extent)
        alpha = alpha_v[i]
        mat = v.mat[i]
        e1x = e1y = e1z = e2x = e2y = e2z = ox = oy = oz = 0.0
        if mat >= 0:  # the material's frame (z: the shading normal) and o in it
            e1x, e1y, e1z, e2x, e2y, e2z = onb(nx, ny, nz)
            wox, woy, woz = v.wo[i, 0], v.wo[i, 1], v.wo[i, 2]
            ox = wox * e1x + woy * e1y + woz * e1z
            oy = wox * e2x + woy * e2y + woz * e2z
            oz = wox * nx + woy * ny + woz * nz
        for r in range(2 + a_all):
            if r != 1:
                if not has_lights:
                    continue
                if r == 0:
                    light_sample(px, py, pz, nx, ny, nz, u[i, 0], u[i, 1], u[i, 2], lt, scratch, ls)
                    if ls[9] < a_all:
                        continue
                else:
                    j = r - 2
                    if not lf[j, PMF] > 0.0:
                        continue
                    v0, v1 = light_uv(u[i, 1], u[i, 2], j)
                    entry_sample(j, 1.0, px, py, pz, v0, v1, lt, ls)
                wx, wy, wz, dist = ls[0], ls[1], ls[2], ls[3]
                cos = nx * wx + ny * wy + nz * wz
                if not (cos > 0.0 and gx * wx + gy * wy + gz * wz > 0.0):
                    continue
                if max(ls[4], ls[5], ls[6]) <= 0.0:
                    continue
                if mat < 0:
                    c = cos / PI
                    w = power_weight(ls[7], alpha * c) if ls[8] > 0.0 else 1.0
                    val0, val1, val2 = ls[4] * c * w, ls[5] * c * w, ls[6] * c * w
                else:
                    pb = bsdf_eval(st.mat_par, mat, v.base[i], ox, oy, oz, wx * e1x + wy * e1y + wz * e1z,
                                   wx * e2x + wy * e2y + wz * e2z, cos, fc, tmp)
                    if max(fc[0], fc[1], fc[2]) <= 0.0:
                        continue
                    w = power_weight(ls[7], pb) if ls[8] > 0.0 else 1.0
                    val0, val1, val2 = ls[4] * fc[0] * w, ls[5] * fc[1] * w, ls[6] * fc[2] * w
            else:
                if et.mode == 0:
                    continue
                wx, wy, wz, pdf, mu, mv = env_sample(et, u[i, 3], u[i, 4])
                dist = math.inf
                cos = nx * wx + ny * wy + nz * wz
                if not (cos > 0.0 and pdf > 0.0 and gx * wx + gy * wy + gz * wz > 0.0):
                    continue
                env_lookup(et, mu, mv, le)  # where it was sampled
                if mat < 0:
                    c = cos / PI
                    w = power_weight(pdf, alpha * c) * c / pdf
                    val0, val1, val2 = le[0] * w, le[1] * w, le[2] * w
                else:
                    pb = bsdf_eval(st.mat_par, mat, v.base[i], ox, oy, oz, wx * e1x + wy * e1y + wz * e1z,
                                   wx * e2x + wy * e2y + wz * e2z, cos, fc, tmp)
                    if max(fc[0], fc[1], fc[2]) <= 0.0:
                        continue
                    w = power_weight(pdf, pb) / pdf
                    val0, val1, val2 = le[0] * fc[0] * w, le[1] * fc[1] * w, le[2] * fc[2] * w
            side = 1.0 if gx * wx + gy * wy + gz * wz >= 0.0 else -1.0
            wi[k, 0], wi[k, 1], wi[k, 2] = wx, wy, wz  # row k's, if it is kept below
            ox, oy, oz = px + gx * side * eps, py + gy * side * eps, pz + gz * side * eps
            ox, oy, oz = np.float32(ox), np.float32(oy), np.float32(oz)
            if math.isfinite(dist):
                # aim from the offset origin at the light point itself (grazing angles)
                qx, qy, qz = px + wx * dist, py + wy * dist, pz + wz * dist
                sxx, syy, szz = qx - ox, qy - oy, qz - oz
                sl = math.sqrt(sxx * sxx + syy * syy + szz * szz)
                sm = max(sl, 1e-30)
                wx, wy, wz = sxx / sm, syy / sm, szz / sm
                t = sl * (1.0 - 1e-5) - 4.0 * eps
            else:
                t = 1e30
            if t <= 0.0:
                continue
            org[k, 0], org[k, 1], org[k, 2] = ox, oy, oz
            dirs[k, 0], dirs[k, 1], dirs[k, 2] = wx, wy, wz
            tmax[k] = t
            contrib[k, 0], contrib[k, 1], contrib[k, 2] = val0, val1, val2
            src[k] = i
            k += 1
    return k


@njit(**JIT)
def nee_rays(v, u, a_all, extent, alpha_v, has_lights, lt, et, st, sr):
    """`_nee_rays` with its work arrays (which it, compiled without reference counting, cannot
    allocate). Returns the number of shadow rays."""
    ls, le, scratch = np.empty(10), np.empty(3), np.empty(int(lt.g[G_NA]) + 1)
    return _nee_rays(v, u, a_all, extent, alpha_v, has_lights, lt, et, st, sr, ls, le, scratch, np.empty(3),
                     np.empty(3))


@njit(**JIT)
def nee_add(radiance, beta, alive, contrib, blocked, src, count):
    """radiance[alive[src[k]]] += beta[...] * contrib[k] where shadow ray k (< count) is clear."""
    for k in range(count):
        if not blocked[k]:
            a = alive[src[k]]
            for c in range(3):
                radiance[a, c] += beta[a, c] * contrib[k, c]


@njit(**JIT)
def sh_weights(dirs, Ns, rows, out):
    """out[k, l] = pi Y_l(w) / (n . w) for w = dirs[k] from the vertex with shading normal
    Ns[rows[k]] (`baker.sh` ACN order: Y00, Y1-1 ~ y, Y10 ~ z, Y11 ~ x; 0 where n . w <= 0):
    the factor turning a term of the texel's E/pi estimate found through w into its L1 SH."""
    for k in range(dirs.shape[0]):
        i = rows[k]
        wx, wy, wz = float(dirs[k, 0]), float(dirs[k, 1]), float(dirs[k, 2])
        cos = Ns[i, 0] * wx + Ns[i, 1] * wy + Ns[i, 2] * wz
        if not cos > 0.0:
            for j in range(4):
                out[k, j] = 0.0
            continue
        f = PI / cos
        out[k, 0] = f * Y00
        out[k, 1] = f * C1 * wy
        out[k, 2] = f * C1 * wz
        out[k, 3] = f * C1 * wx


@njit(**JIT)
def nee_add_sh(sh, beta, alive, contrib, blocked, src, weight, count):
    """sh[alive[src[k]], 3 l + c] += beta x contrib[k, c] x weight[k, l] where shadow ray k
    (< count) is clear: `nee_add`'s terms, each through its own shadow ray (`sh_weights`)."""
    for k in range(count):
        if not blocked[k]:
            a = alive[src[k]]
            for j in range(4):
                for c in range(3):
                    sh[a, 3 * j + c] += beta[a, c] * contrib[k, c] * weight[k, j]


@njit(**JIT)
def add_sh(sh, radiance, before, weight):
    """sh[a, 3 l + c] += (radiance - before)[a, c] x weight[a, l]: what each path found after
    its first vertex's next-event estimates, all through its first bounce (`sh_weights`)."""
    for a in range(sh.shape[0]):
        for j in range(4):
            for c in range(3):
                sh[a, 3 * j + c] += (radiance[a, c] - before[a, c]) * weight[a, j]


@njit(**JIT)
def bounce_rays(v, u, extent, b, mat_par):
    """Bounces from the vertices v (`Vertices`) into b (`Bounces`): cosine-weighted from
    Lambertian vertices, drawn from the material (`bsdf_sample`, mat_par: the materials'
    `MaterialTable.par`) elsewhere. b.above: the ray leaves on the side its lobe scatters to
    (a refraction crosses the surface). The lobe is chosen with frac(u0 + u3 + 1/2): the
    vertex's light and world dimensions, whose next-event estimates do not depend on it,
    so every dimension keeps its place in the path's layout."""
    P, Ns, Ng = v.P, v.Ns, v.Ng
    org, dirs, pdf_bsdf, above = b.org, b.dirs, b.pdf, b.above
    out, tmp = np.empty(6), np.empty(3)
    m = P.shape[0]
    for i in range(m):
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        mat = v.mat[i]
        if mat < 0:
            dx, dy = concentric_disk(u[i, 5], u[i, 6])
            dz = math.sqrt(max(0.0, 1.0 - dx * dx - dy * dy))
            wx, wy, wz = local_to_world(dx, dy, dz, nx, ny, nz)
            pdf_bsdf[i] = max(wx * nx + wy * ny + wz * nz, 0.0) / PI
            gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
            above[i] = gd > 0.0
        else:
            e1x, e1y, e1z, e2x, e2y, e2z = onb(nx, ny, nz)
            wox, woy, woz = v.wo[i, 0], v.wo[i, 1], v.wo[i, 2]
            ox = wox * e1x + woy * e1y + woz * e1z
            oy = wox * e2x + woy * e2y + woz * e2z
            oz = wox * nx + woy * ny + woz * nz
            ul = u[i, 0] + u[i, 3] + 0.5
            pdf, mirror = bsdf_sample(mat_par, mat, v.base[i], ox, oy, oz, v.enter[i], u[i, 5], u[i, 6],
                                      ul - math.floor(ul), out, tmp)
            wx, wy, wz = local_to_world(out[0], out[1], out[2], nx, ny, nz)
            pdf_bsdf[i] = pdf
            b.mirror[i] = mirror
            for c in range(3):
                b.weight[i, c] = out[3 + c]
            gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
            above[i] = pdf > 0.0 and (gd > 0.0 if out[2] > 0.0 else gd < 0.0)
        side = 1.0 if gd >= 0.0 else -1.0
        eps = ray_epsilon(P[i, 0], P[i, 1], P[i, 2], extent)
        for c in range(3):
            org[i, c] = np.float32(P[i, c] + Ng[i, c] * side * eps)
        dirs[i, 0], dirs[i, 1], dirs[i, 2] = wx, wy, wz


@njit(**HELPER)
def _bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, rr_depth, last, has_emissive, lt, et, st,
                    le, alb, scratch):
    """World / emission found by the bounces b (`Bounces`, MIS), then each path moves to its
    hit (`Hits`), takes the albedo there (a Lambertian) or keeps its material for the next
    bounce (`Vertices.mat`), and plays Russian roulette. Row i is path alive[i]
    of paths (`PathState`), at vertex v[i] (`Vertices`). b.pdf[i]: the solid-angle density
    the bounce was drawn with (cos/pi, or the guide's mixture); b.scale[i]: (cos/pi) /
    b.pdf[i], which the throughput takes with the albedo; paths.g_scale[alive[i]]: the
    product of a path's scales so far (roulette ignores them).
    Returns the number c of paths that go on: path kept[j] (j < c) has its new vertex at
    nxt[j]."""
    org, dirs, pdf_bsdf, above, scale = b.org, b.dirs, b.pdf, b.above, b.scale
    tri, t, hu, hv = hit.tri, hit.t, hit.hu, hit.hv
    radiance, beta, g_scale = paths.radiance, paths.beta, paths.g_scale
    P, Ns = v.P, v.Ns
    P_new, Ns_new, Ng_new = nxt.P, nxt.Ns, nxt.Ng
    m = alive.shape[0]
    n_kept = 0
    for i in range(m):
        a = alive[i]
        wx, wy, wz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        if not above[i]:
            continue
        if v.mat[i] >= 0:  # the material's f cos / density
            for c in range(3):
                beta[a, c] *= b.weight[i, c]
        mirror = b.mirror[i]
        h = tri[i]
        if h < 0:
            if et.mode != 0:
                pe = env_eval_pdf(et, wx, wy, wz, le)
                # scale: cos/pi over the density drawn with (1 without a guide)
                w = scale[i] if mirror else power_weight(pdf_bsdf[i], pe) * scale[i]
                for c in range(3):
                    radiance[a, c] += beta[a, c] * le[c] * w
            continue
        th = float(t[i])
        if has_emissive and lt.entry_of_tri[h] >= 0:
            pl = triangle_pdf(h, P[i, 0], P[i, 1], P[i, 2], Ns[i, 0], Ns[i, 1], Ns[i, 2], wx, wy,
                              wz, th, lt, scratch)
            w = scale[i] if mirror else power_weight(pdf_bsdf[i], pl) * scale[i]
            for c in range(3):
                radiance[a, c] += beta[a, c] * st.tri_emission[h, c] * w
        if last:
            continue
        hx = float(org[i, 0]) + wx * th
        hy = float(org[i, 1]) + wy * th
        hz = float(org[i, 2]) + wz * th
        b1 = float(hu[i])
        b2 = float(hv[i])
        gx, gy, gz, sx_, sy_, sz_ = hit_normals(st, h, b1, b2, wx, wy, wz)
        albedo_at(st, h, b1, b2, alb, le)
        if not scale[i] > 0.0:
            continue
        hm = st.tri_mat[h]
        lambert = st.mat_lambert[hm]
        if lambert:
            for c in range(3):
                beta[a, c] *= alb[c] * scale[i]
        else:  # its BSDF applies at its bounce
            for c in range(3):
                beta[a, c] *= scale[i]
        # roulette on the throughput without the guide's scales (g_scale): a path the guide
        # weighted down must go on with its small weight, not be boosted back to full weight
        g_scale[a] *= scale[i]
        q = min(max(beta[a, 0], beta[a, 1], beta[a, 2]) / g_scale[a], 0.95)
        if depth + 1 >= rr_depth:
            if not (u[i, 7] < q):
                continue
            for c in range(3):
                beta[a, c] /= q
        j = n_kept
        kept[j] = i
        P_new[j, 0], P_new[j, 1], P_new[j, 2] = hx, hy, hz
        Ns_new[j, 0], Ns_new[j, 1], Ns_new[j, 2] = sx_, sy_, sz_
        Ng_new[j, 0], Ng_new[j, 1], Ng_new[j, 2] = gx, gy, gz
        nxt.mat[j] = -1 if lambert else hm
        for c in range(3):
            nxt.base[j, c] = alb[c]
        nxt.wo[j, 0], nxt.wo[j, 1], nxt.wo[j, 2] = -wx, -wy, -wz
        nxt.enter[j] = st.geo_n[h, 0] * wx + st.geo_n[h, 1] * wy + st.geo_n[h, 2] * wz < 0.0
        n_kept += 1
    return n_kept


@njit(**JIT)
def bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, rr_depth, last, has_emissive, lt, et, st):
    """`_bounce_resolve` with its work arrays. Returns the number of paths that go on."""
    le, alb, scratch = np.empty(3), np.empty(3), np.empty(int(lt.g[G_NA]) + 1)
    return _bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, rr_depth, last, has_emissive, lt, et,
                           st, le, alb, scratch)


@njit(**JIT)
def alpha_values(tri, hu, hv, st, out):
    """out[k] = the coverage (alpha) of the surface each ray k hit (tri >= 0), else 1."""
    tmp = np.empty(3)
    for k in range(tri.shape[0]):
        h = tri[k]
        out[k] = alpha_at(st, h, float(hu[k]), float(hv[k]), tmp) if h >= 0 else 1.0


@njit(**JIT)
def past_hits(org, dirs, t, tri, st, extent, out):
    """out[k] = the hit point org[k] + t[k] dirs[k], moved one ray offset through its surface
    (triangle tri[k]) to the side the ray goes on: the origin that continues the ray."""
    for k in range(tri.shape[0]):
        h = tri[k]
        px = float(org[k, 0]) + float(dirs[k, 0]) * float(t[k])
        py = float(org[k, 1]) + float(dirs[k, 1]) * float(t[k])
        pz = float(org[k, 2]) + float(dirs[k, 2]) * float(t[k])
        gd = st.geo_n[h, 0] * dirs[k, 0] + st.geo_n[h, 1] * dirs[k, 1] + st.geo_n[h, 2] * dirs[k, 2]
        side = 1.0 if gd >= 0.0 else -1.0
        eps = ray_epsilon(px, py, pz, extent)
        out[k, 0] = np.float32(px + st.geo_n[h, 0] * side * eps)
        out[k, 1] = np.float32(py + st.geo_n[h, 1] * side * eps)
        out[k, 2] = np.float32(pz + st.geo_n[h, 2] * side * eps)


@njit(**JIT)
def crossing_uniforms(texel, s, salt, out):
    """out[k] = a uniform in [0, 1) hashed from (texel[k], s[k], salt) (SplitMix64): the draw
    that decides whether path k's ray crosses a partly transparent surface, the same whatever
    the batch or thread the path runs in."""
    for k in range(texel.shape[0]):
        x = np.uint64(texel[k]) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(s[k]) * np.uint64(0xBF58476D1CE4E5B9)
        x += np.uint64(salt) * np.uint64(0x94D049BB133111EB)
        x ^= x >> np.uint64(30)
        x *= np.uint64(0xBF58476D1CE4E5B9)
        x ^= x >> np.uint64(27)
        x *= np.uint64(0x94D049BB133111EB)
        x ^= x >> np.uint64(31)
        out[k] = np.float64(np.int64(x >> np.uint64(11))) * (1.0 / 9007199254740992.0)


MAX_CROSSINGS = 64  # partly transparent surfaces a ray crosses at most (then it stops at the next)


# ----------------------------------------------------------------------------- driver


class FastPathIntegrator(PathIntegrator):
    """The same estimator as `PathIntegrator`, with every per-path stage compiled (the kernels
    above) so that batches run without the GIL on all cores. The default integrator."""

    def __init__(self, scene: Scene, accel: Accel, lights: LightSampler, env: Environment):
        super().__init__(scene, accel, lights, env)
        self.tables = Tables.build(scene, accel, lights, env)
        self.guide = None  # a guide.Guide: light paths to bright surfaces sampled directly too

    def with_emitters(self, lights: LightSampler, env: Environment) -> "FastPathIntegrator":
        v = super().with_emitters(lights, env)
        v.guide = None
        v.tables = self.tables.with_emitters(lights, env)
        return v

    def direct(self, pts: SurfacePoints, u: np.ndarray, every_light: int = 0) -> np.ndarray:
        """`PathIntegrator.direct`, compiled: the light and world samples of `nee_rays`
        (u[:, 0:5]; every_light: that many lights each sampled too), their shadow rays, the
        unblocked contributions summed. (M,3)."""
        m = len(u)
        out = np.zeros((m, 3))
        tb = self.tables
        if not m or (self.lights.empty and tb.env.mode == 0):
            return out
        uu = np.zeros((m, max(u.shape[1], 5)))
        uu[:, :u.shape[1]] = u
        v = vertices_of(pts)
        self._nee(v, uu, np.ones(m), PathState(out, np.ones((m, 3)), np.ones(m)), np.arange(m), every_light)
        return out

    def _nee(self, v: Vertices, u, alpha, paths: PathState, alive, every_light=0, sh=None) -> None:
        """Next-event estimation at the vertices v (n) of paths alive (n,): the light and world
        samples of `nee_rays` (u[:, 0:5], MIS shares alpha (n,); every_light: that many lights
        each sampled too), their shadow rays, radiance[alive] += beta[alive] x the unblocked
        contributions; sh (m,12), if given, gets their L1 SH too (`nee_add_sh`)."""
        n = len(v.P)
        rows = (2 + every_light) * n
        sr = ShadowRays(np.empty((rows, 3), np.float32), np.empty((rows, 3), np.float32),
                        np.empty(rows, np.float32), np.empty((rows, 3)), np.empty(rows, np.int64),
                        np.empty((rows, 3)))
        tb = self.tables
        k = nee_rays(v, u, every_light, tb.extent, alpha, not self.lights.empty, tb.lights, tb.env, tb.surf, sr)
        blocked = self._occluded(sr, k)
        nee_add(paths.radiance, paths.beta, alive, sr.contrib, blocked, sr.src, k)
        if sh is not None:
            w = np.empty((k, 4))
            sh_weights(sr.wi[:k], v.Ns, sr.src[:k], w)
            nee_add_sh(sh, paths.beta, alive, sr.contrib, blocked, sr.src, w, k)

    def _occluded(self, sr: ShadowRays, k: int) -> np.ndarray:
        """(k,) bool: shadow ray j < k is blocked. Partly transparent surfaces (alpha) let
        their share of the light through: sr.contrib[j] is multiplied by 1 - alpha of each
        one crossed (Cycles' transparent shadows); opaque ones block."""
        surf = self.tables.surf
        if not surf.has_alpha:
            self._count(k)
            return self.accel.occluded(sr.org[:k], sr.dirs[:k], sr.tmax[:k])
        org, dirs, tmax = sr.org[:k].copy(), sr.dirs[:k], sr.tmax[:k].copy()
        blocked = np.zeros(k, np.bool_)
        rows = np.arange(k)
        for _ in range(MAX_CROSSINGS):
            tri, t, hu, hv = self.accel.intersect(org[rows], dirs[rows], tmax[rows])
            self._count(len(rows))
            hit = tri >= 0
            alpha = np.empty(len(rows))
            alpha_values(tri, hu, hv, surf, alpha)
            opaque = hit & (alpha >= 1.0)
            blocked[rows[opaque]] = True
            part = np.flatnonzero(hit & ~opaque)
            rows, tri, t = rows[part], tri[part], t[part]
            if not rows.size:
                return blocked
            sr.contrib[rows] *= (1.0 - alpha[part])[:, None]
            new = np.empty((len(rows), 3), np.float32)
            past_hits(org[rows], dirs[rows], t, tri, surf, self.tables.extent, new)
            org[rows] = new
            tmax[rows] -= t
        blocked[rows] = True
        return blocked

    def _intersect(self, b: Bounces, texel: np.ndarray, s: np.ndarray, depth: int) -> Hits:
        """The bounces' hits. A ray crosses a partly transparent surface with probability
        1 - alpha there (a uniform of its path's own, `crossing_uniforms`) and goes on to
        the next; its distance t stays measured from b.org."""
        surf = self.tables.surf
        tri, t, hu, hv = self.accel.intersect(b.org, b.dirs)
        self._count(len(b.org))
        if not surf.has_alpha:
            return Hits(tri, t, hu, hv)
        rows = np.flatnonzero(tri >= 0)
        org = b.org.copy()
        for crossing in range(MAX_CROSSINGS):
            if not rows.size:
                break
            alpha, draw = np.empty(len(rows)), np.empty(len(rows))
            alpha_values(tri[rows], hu[rows], hv[rows], surf, alpha)
            crossing_uniforms(texel[rows], s[rows], depth * MAX_CROSSINGS + crossing, draw)
            rows = rows[draw >= alpha]
            if not rows.size:
                break
            new = np.empty((len(rows), 3), np.float32)
            past_hits(org[rows], b.dirs[rows], t[rows] - self._travelled(org[rows], b.org[rows], b.dirs[rows]),
                      tri[rows], surf, self.tables.extent, new)
            org[rows] = new
            tri2, t2, hu2, hv2 = self.accel.intersect(new, b.dirs[rows])
            self._count(len(rows))
            t2 = t2 + self._travelled(new, b.org[rows], b.dirs[rows])
            tri[rows], t[rows], hu[rows], hv[rows] = tri2, t2, hu2, hv2
            rows = rows[tri2 >= 0]
        return Hits(tri, t, hu, hv)

    @staticmethod
    def _travelled(p: np.ndarray, org: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(n,) float32 distance from org to p along the unit dirs."""
        return np.einsum("ij,ij->i", p.astype(np.float64) - org, dirs).astype(np.float32)

    def _dims(self, settings: PathSettings) -> int:
        from .guide import DIMS

        depth = 0 if self.guide is None else min(self.guide.depth, settings.bounces)
        return super()._dims(settings) + DIMS * depth

    @staticmethod
    def _uniforms(sampler: TexelSampler, texel: np.ndarray, s: np.ndarray, d0: int,
                  n: int = DIMS_PER_VERTEX) -> np.ndarray:
        """sampler.get(texel, s, d0, n), compiled where the Sobol table reaches."""
        if d0 + n > sampler.dims:
            return np.ascontiguousarray(sampler.get(texel, s, d0, n))
        out = np.empty((len(texel), n))
        sobol_rotated(sampler.table, sampler.shift, sampler.local(texel), s, d0, n, out)
        return out

    def trace(self, pts: SurfacePoints, sampler: TexelSampler, texel: np.ndarray, s: np.ndarray,
              settings: PathSettings, direct_out: np.ndarray | None = None) -> np.ndarray:
        from .guide import DIMS

        tb = self.tables
        m = len(texel)
        paths = PathState(np.zeros((m, 3)), np.ones((m, 3)), np.ones(m))
        alive = np.arange(m)
        v = vertices_of(pts)
        has_lights = not self.lights.empty
        has_emissive = len(self.lights.emissive_triangles) > 0
        g = self.guide if pts.triangle is not None else None
        g_depth = 0 if g is None else min(g.depth, settings.bounces)  # guided: depth < g_depth
        if not tb.surf.mat_lambert.all():
            # the guide's mixture is a cosine one (texel vertices only) and its rays see
            # every surface as opaque (none where some are not)
            g_depth = 0 if tb.surf.has_alpha else min(g_depth, 1)
        obj = g.tri_object[pts.triangle] if g is not None else None  # each vertex's object
        ones = np.ones(m)
        g_d0 = super()._dims(settings)
        n_all = self.all_lights()
        if direct_out is not None:
            direct_out[:] = 0.0
        # directional: the SH (m,12), the radiance after the first vertex's next-event
        # estimates, and each path's first-bounce weights (`sh_weights`; 0 until it bounces)
        sh = np.zeros((m, 12)) if settings.directional else None
        sh_before, sh_w0 = None, np.zeros((m, 4)) if settings.directional else None
        for depth in range(settings.bounces + 1):
            if depth == 1 and direct_out is not None:
                direct_out[:] = paths.radiance
            n = len(alive)
            guided = depth < g_depth
            alpha = g.alpha[obj] if guided else ones[:n]
            u = self._uniforms(sampler, texel[alive], s[alive], self._vertex_dim(depth))
            if has_lights or tb.env.mode:
                self._nee(v, u, alpha, paths, alive, n_all if depth == 0 else 0, sh if depth == 0 else None)
            if sh is not None and depth == 0:
                sh_before = paths.radiance.copy()
            last = depth == settings.bounces
            if last and tb.env.mode == 0 and not has_emissive:
                break
            if guided:
                ug = self._uniforms(sampler, texel[alive], s[alive], g_d0 + DIMS * depth, DIMS)
                b, hit = self._guided_bounce(g, v, obj, u, ug)
            else:
                b = Bounces.empty(n, ones[:n])
                bounce_rays(v, u, tb.extent, b, tb.surf.mat_par)
                hit = self._intersect(b, texel[alive], s[alive], depth)
            if sh is not None and depth == 0:
                sh_weights(b.dirs, v.Ns, alive, sh_w0)  # depth 0: alive is every path, in order
            kept = np.empty(n, np.int64)
            nxt = Vertices.empty(n)
            c = bounce_resolve(alive, u, b, hit, paths, v, nxt, kept, depth, settings.rr_depth, last,
                               has_emissive, tb.lights, tb.env, tb.surf)
            if last or not c:
                break
            k = kept[:c]
            alive = alive[k]
            v = nxt.head(c)
            if depth + 1 < g_depth:
                obj = g.tri_object[hit.tri[k]]
        if direct_out is not None and depth == 0:
            direct_out[:] = paths.radiance
        if sh is None:
            return paths.radiance
        if sh_before is not None:
            add_sh(sh, paths.radiance, sh_before, sh_w0)
        return np.concatenate([paths.radiance, sh], axis=1)

    def _guided_bounce(self, g, v: Vertices, obj, u, ug) -> tuple[Bounces, Hits]:
        """Bounces drawn from the guide's mixture (`guide.guide_bounce`): cosine rays are
        intersected, guided ones are shadow rays to their chosen point. Returns the bounces
        (with the mixture's density and throughput scale) and their hits."""
        from .guide import guide_bounce, guide_mix

        tb = self.tables
        gt = g.table
        n = len(v.P)
        org, dirs = np.empty((n, 3), np.float32), np.empty((n, 3), np.float64)
        pdf_cos, above = np.empty(n), np.empty(n, np.bool_)
        tmax = np.empty(n, np.float32)
        g_hit = np.empty(n, np.int64)
        g_b1, g_b2, g_t = np.empty(n), np.empty(n), np.empty(n)
        guide_bounce(v.P, v.Ns, v.Ng, obj, u, ug, tb.extent, gt, tb.surf.geo_n, org, dirs, pdf_cos, above,
                     tmax, g_hit, g_b1, g_b2, g_t)
        tri = np.full(n, -1, np.int32)
        t = np.zeros(n, np.float32)
        hu, hv = np.zeros(n, np.float32), np.zeros(n, np.float32)
        cos_rows = np.flatnonzero((g_hit < 0) & above)
        if cos_rows.size:
            tri[cos_rows], t[cos_rows], hu[cos_rows], hv[cos_rows] = self.accel.intersect(
                org[cos_rows], dirs[cos_rows])
        g_rows = np.flatnonzero((g_hit >= 0) & above & (tmax > 0))
        if g_rows.size:
            blocked = self.accel.occluded(org[g_rows], dirs[g_rows], tmax[g_rows])
            above[g_rows[blocked]] = False  # the chosen point is hidden: the path ends
            ok = g_rows[~blocked]
            tri[ok], t[ok], hu[ok], hv[ok] = g_hit[ok], g_t[ok], g_b1[ok], g_b2[ok]
        above[(g_hit >= 0) & ~(tmax > 0)] = False
        self._count(int(cos_rows.size + g_rows.size))
        pdf_mix, scale = np.empty(n), np.empty(n)
        guide_mix(obj, gt, dirs, pdf_cos, above, tri, t, hu, hv, tb.surf.geo_n, pdf_mix, scale)
        return Bounces(org, dirs, pdf_mix, above, scale, np.ones((n, 3)), np.zeros(n, np.bool_)), Hits(tri, t, hu, hv)
