"""Bidirectional path tracing for texels: texel subpaths and light subpaths connected at every
pair of vertices, each technique weighted by multiple importance sampling (power heuristic).

A transport path has vertices x_0 (the texel's surface point), x_1, ..., x_k (on an emitter).
Technique t takes x_0 .. x_{t-1} from a *texel subpath* and x_t .. x_k from a *light subpath*
(s = k + 1 - t light vertices) and joins them by one edge:

- t = k + 1 (s = 0): the texel subpath hits an emissive triangle or escapes to the world;
- t = k (s = 1): next-event estimation, the path tracer's (`baker.lights.LightSampler.sample`,
  the world by its importance map);
- 1 <= t <= k - 1: the texel subpath's vertex x_{t-1} (x_0 itself for t = 1) joined to the
  light subpath's vertex x_t by a shadow ray;
- t = 0 (s = k + 1): light tracing -- the light subpath lands in a texel's footprint region
  (`light_trace.TexelRegions`) on the texel's own triangle and deposits there, its flux x the
  jitter's density p_jit / pi: the texel's measure is the jitter's, so that bdpt estimates the
  path tracer's quantity exactly (a point the jitter clamps onto an edge is the texel
  subpaths' alone; a neighbouring triangle's deposit is dropped).

The texel is the camera: x_0 is drawn by the path tracer's footprint jitter
(`raster.TexelJitter`) with density p_jit = 1 / (the visible footprint's area on the owner
triangle), the first direction cosine-weighted about the shading normal (importance cos_s / pi:
the texel stores E / pi); each texel subpath has a light subpath of its own (`Emitters.sample`,
the light tracer's emitters, selection by power), which also serves as one of the photons
every texel's t = 0 technique counts: N_t samples per texel and N_p = N_t x (valid texels)
photons in all.

MIS. For a path, P_t is technique t's density (area measure, sample counts included:
P_t = N_t Prod_{i<t} pf_i Prod_{i>=t} pr_i for t >= 1 and N_p Prod pr_i for t = 0), pf_i the
density of x_i from the texel side, pr_i from the light side. The weight of t is
P_t^2 / Sum_t' P_t'^2 over the techniques t' that can make the path (`mis_weight`, the ratio
chain of pbrt's BDPT): the power heuristic, as the path tracer weighs next-event estimation
against its bounces, so that where only those two find the light bdpt is the path tracer.
Delta vertices (mirror and refraction lobes) cannot be joined: a technique whose joining edge
touches one is left out, and their delta densities cancel (`remap`). Delta lights (point,
spot, a sun of angle 0) cannot be hit (no s = 0); their positions' delta is common to every
other technique. The light vertex's density: next-event estimation's (pr_k = p_nee), and for
x_{k-1} the light subpath's (selection by power x position x direction) over p_nee
(`_light_lead`), so the chain's ratios are those of the true densities.

Estimates. A texel sample adds the weighted contributions of every technique t >= 1 it made;
every light vertex deposits its weighted flux (t = 0) into the texel it lands in. Samples are
traced in `BATCHES` independent batches (one film sample per batch, the light_bake way), so
every texel gets a variance. Numpy over whole arrays of paths, Embree for the rays, the random
numbers from a generator per (seed, atlas, chunk), each path's its own, so the batches are
independent and the bytes the same whatever the threads.

Every density a weight needs is computed by one function (`_pair_eval` for the surfaces,
`_light_lead` for the lights, `_conv` for the area measure) wherever the walk
or a join needs it, so that the weights of one path agree across techniques and sum to 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..jit import JIT
from ..lights import AREA, POINT, SPOT, SUN, TRIANGLE
from ..materials import bsdf_eval, bsdf_sample
from ..raster import CELLS, FOOTPRINT
from ..sampling import orthonormal_basis, sample_cosine_hemisphere, sample_discrete, to_world
from .light_trace import WORLD, Emitters, TexelRegions, Tracer, bounding_sphere

BATCHES = 16  # independent batches: the film's samples per texel
CHUNK = 1 << 14  # texel subpaths (and as many light subpaths) traced together
STREAM = 0xBD97  # the generator's stream for bdpt
POWER = 2.0  # the MIS heuristic's exponent (power heuristic)


@dataclass(frozen=True)
class BDPTSettings:
    """samples: texel subpaths per texel (each with a light subpath); bounces: the cap on
    scatterings (0: direct light only); rr_depth: scatterings after which Russian roulette
    ends subpaths; batches: independent batches (the film's samples per texel).
    only: count only technique s = only (light vertices), unweighted (with ``mis`` False) or
    weighted; length: count only paths of this many edges k (both for tests)."""

    samples: int = 64
    bounces: int = 1024
    seed: int = 0
    rr_depth: int = 3
    batches: int = BATCHES
    mis: bool = True
    only: int | None = None
    length: int | None = None


# ----------------------------------------------------------------------------- MIS


def mis_weight(pf: np.ndarray, pr: np.ndarray, df: np.ndarray, dr: np.ndarray, valid: np.ndarray, t: int,
               n_t: float, n_p: float, power: float = POWER) -> np.ndarray:
    """(M,) weight of technique t for paths of n vertices.

    pf, pr (M,n) float64: each vertex's density from the texel side and from the light side
    (area measure; solid angle for a vertex at infinity), x_0's without the sample counts;
    df, dr (M,n) bool: that density is a delta (a mirror or refraction vertex next to it, a
    delta light): it cancels (taken as 1); valid (M,n+1) bool: which techniques can make the
    path; n_t, n_p: texel samples per texel, photons in all (the counts of techniques t >= 1
    and t = 0)."""
    pf = np.where(df, 1.0, pf).astype(np.float64)
    pr = np.where(dr, 1.0, pr).astype(np.float64)
    pf[:, 0] *= n_t
    pr[:, 0] *= n_p
    n = pf.shape[1]
    total = np.ones(len(pf))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r = np.ones(len(pf))
        for i in range(t - 1, -1, -1):  # x_i moves to the light side: technique i
            r = r * pr[:, i] / pf[:, i]
            total += np.where(valid[:, i] & np.isfinite(r), r ** power, 0.0)
        r = np.ones(len(pf))
        for i in range(t, n):  # x_i moves to the texel side: technique i + 1
            r = r * pf[:, i] / pr[:, i]
            total += np.where(valid[:, i + 1] & np.isfinite(r), r ** power, 0.0)
    return np.where(np.isfinite(total), 1.0 / total, 0.0)


def technique_validity(delta: np.ndarray, region_ok: np.ndarray, hittable: np.ndarray) -> np.ndarray:
    """(M,n+1) bool: which techniques t = 0 .. n can make a path of n = k + 1 vertices whose
    vertex i scattered by a delta lobe where delta[:, i] (M,n) (x_0 and x_k never do): t = 0
    where x_0 lies in its texel's region (region_ok (M,)); 1 <= t <= k - 1 where neither end of
    the edge x_{t-1} x_t is a delta vertex; t = k (next-event estimation) where x_{k-1} is not;
    t = k + 1 where the emitter can be hit (hittable (M,))."""
    m, n = delta.shape
    k = n - 1
    valid = np.zeros((m, n + 1), bool)
    valid[:, 0] = region_ok
    for t in range(1, k):
        valid[:, t] = ~delta[:, t - 1] & ~delta[:, t]
    valid[:, k] = ~delta[:, k - 1]
    valid[:, k + 1] = hittable
    return valid


def delta_masks(delta: np.ndarray, light_delta: np.ndarray):
    """(df, dr) (M,n) bool for `mis_weight` from the vertices' delta flags (M,n) and the
    light's (M,): a delta vertex x_i makes pf_{i+1} and pr_{i-1} deltas."""
    df = np.zeros_like(delta)
    dr = np.zeros_like(delta)
    df[:, 1:] = delta[:, :-1]
    dr[:, :-1] = delta[:, 1:]
    dr[:, -1] |= light_delta
    return df, dr


# ----------------------------------------------------------------------------- surfaces


@njit(**JIT)
def _pair_eval(par, mat, base, o, i, f, p_tex, p_light):
    """Rows of local o, i (N,3) (z the shading normal on o's side; o towards the texel side,
    i towards the light): f (N,3) = f(o, i) cos_i, p_tex (N,) the density with which a texel
    subpath arriving along o draws i, p_light (N,) with which a photon arriving along i draws
    o (`materials.bsdf_eval` both ways round; delta lobes left out)."""
    out, tmp, out2 = np.empty(3), np.empty(3), np.empty(3)
    for r in range(o.shape[0]):
        p_tex[r] = bsdf_eval(par, mat[r], base[r], o[r, 0], o[r, 1], o[r, 2], i[r, 0], i[r, 1], i[r, 2], out, tmp)
        p_light[r] = bsdf_eval(par, mat[r], base[r], i[r, 0], i[r, 1], i[r, 2], o[r, 0], o[r, 1], o[r, 2],
                               out2, tmp)
        for c in range(3):
            f[r, c] = out[c]


@njit(**JIT)
def _sample_rows(par, mat, base, o, entering, u, dirs, weight, pdf, mirror):
    """`materials.bsdf_sample` per row: local o (N,3), entering (N,) bool, u (N,3) ->
    dirs (N,3) local, weight (N,3) f cos_i / pdf, pdf (N,), mirror (N,) bool."""
    out, tmp = np.empty(6), np.empty(3)
    for r in range(o.shape[0]):
        pdf[r], mirror[r] = bsdf_sample(par, mat[r], base[r], o[r, 0], o[r, 1], o[r, 2], entering[r],
                                        u[r, 0], u[r, 1], u[r, 2], out, tmp)
        for c in range(3):
            dirs[r, c] = out[c]
            weight[r, c] = out[3 + c]


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def _local(n, *dirs):
    """The directions (N,3) in the frame (t, b, n) of unit normals n (N,3)."""
    t, b = orthonormal_basis(n)
    return [np.column_stack([_dot(d, t), _dot(d, b), _dot(d, n)]) for d in dirs]


def _conv(ng_b, w, d2):
    """(M,) the factor turning a solid-angle density at a into an area density at b:
    |ng_b . w| / d^2 (w the unit direction a -> b, d2 the squared distance)."""
    return np.abs(_dot(ng_b, w)) / np.maximum(d2, 1e-30)


class Surfaces:
    """The scene's materials at path vertices: `evaluate` (f cos and both densities of a pair
    of directions) and `sample` (a texel subpath's bounce)."""

    def __init__(self, tracer: Tracer):
        self.tracer = tracer
        self.par = tracer.table.par

    def base(self, tri, bary):
        return np.ascontiguousarray(self.tracer.albedo(tri, bary))

    def evaluate(self, mat, base, ns, ng, o, i):
        """At vertices with materials mat (M,), base colours (M,3), shading / geometric normals
        ns, ng (M,3) (ng towards o), world directions o, i (M,3) (o towards the texel side):
        (f cos_s(i) (M,3), p_tex (M,), p_light (M,)), 0 where i is not on o's side of both
        normals (only reflection lobes are not deltas)."""
        n = np.where((_dot(ns, o) < 0)[:, None], -ns, ns)
        lo, li = _local(n, o, i)
        m = len(mat)
        f, pt, pl = np.zeros((m, 3)), np.zeros(m), np.zeros(m)
        if m:
            _pair_eval(self.par, np.ascontiguousarray(mat, np.int64), base, np.ascontiguousarray(lo),
                       np.ascontiguousarray(li), f, pt, pl)
        ok = (_dot(ng, o) > 0) & (_dot(ng, i) > 0)
        return f * ok[:, None], pt * ok, pl * ok

    def sample(self, mat, base, ns, ng, front, o, u):
        """A texel subpath's bounce at vertices arriving along o (M,3) (ng towards o; front: o on
        the winding side): (direction (M,3), weight f cos_s / pdf (M,3), pdf (M,), mirror (M,)
        bool, through (M,) bool refracted)."""
        n = np.where((_dot(ns, o) < 0)[:, None], -ns, ns)
        (lo,) = _local(n, o)
        m = len(mat)
        dirs, w, pdf, mirror = np.zeros((m, 3)), np.zeros((m, 3)), np.zeros(m), np.zeros(m, bool)
        if m:
            _sample_rows(self.par, np.ascontiguousarray(mat, np.int64), base, np.ascontiguousarray(lo),
                         np.ascontiguousarray(front), np.ascontiguousarray(u), dirs, w, pdf, mirror)
        t, b = orthonormal_basis(n)
        d = dirs[:, :1] * t + dirs[:, 1:2] * b + dirs[:, 2:3] * n
        through = dirs[:, 2] < 0
        side_ok = (_dot(d, ng) > 0) != through  # the geometric side agrees with the lobe's
        w = np.where((side_ok & (pdf > 0))[:, None], w, 0.0)
        return d, np.where(np.isfinite(w), w, 0.0), pdf, mirror, through


# ----------------------------------------------------------------------------- vertices


class Verts:
    """One depth of a chunk's subpaths, full-size arrays over the chunk's P paths (rows of
    dead paths are stale; ``alive`` (P,) bool says which hold a vertex).

    pos, ng, ns (P,3) float64 position and normals (ng towards the arrival, ns on its side);
    tri (P,) int64, bary (P,2), mat (P,) int64, base (P,3) the base colour; front (P,) bool the
    arrival is on the winding side; wdir (P,3) unit direction towards the previous vertex;
    beta (P,3) throughput (texel side: W f cos / pdf so far; light side: the photon's flux);
    pf, pr (P,) densities from the texel and the light side (area measure); conv_prev (P,)
    the area factor from this vertex to the previous one (`_conv`); delta (P,) bool this vertex
    scattered by a delta lobe."""

    FIELDS3 = ("pos", "ng", "ns", "base", "wdir", "beta")
    FIELDS1 = ("pf", "pr", "conv_prev")

    def __init__(self, p: int):
        self.alive = np.zeros(p, bool)
        for f in self.FIELDS3:
            setattr(self, f, np.zeros((p, 3)))
        self.bary = np.zeros((p, 2))
        for f in self.FIELDS1:
            setattr(self, f, np.zeros(p))
        self.tri = np.zeros(p, np.int64)
        self.mat = np.zeros(p, np.int64)
        self.front = np.zeros(p, bool)
        self.delta = np.zeros(p, bool)


@dataclass
class LightStarts:
    """Light subpaths' first vertices (P,): entry (emitter entry, `Emitters`), kind, pos (P,3)
    (the disc point for distant sources), normal (P,3) (the emitting surface's, zeros for a
    point or a distant source), dir (P,3) the emitted direction, delta (P,) bool (a delta
    light: position or direction), distant (P,) bool, hittable (P,) bool (an emissive triangle
    or the world)."""

    entry: np.ndarray
    kind: np.ndarray
    pos: np.ndarray
    normal: np.ndarray
    dir: np.ndarray
    delta: np.ndarray
    distant: np.ndarray
    hittable: np.ndarray


# ----------------------------------------------------------------------------- the estimator


class BDPT:
    """The estimator over a scene: texel subpaths (`texel_walk`), light subpaths (`light_walk`),
    their joins (`connect`), next-event estimation (`nee`), the texel subpath's emitter hits
    and the light subpath's deposits (`deposit`); `run` drives one chunk.

    scene, accel, lights (`baker.lights.LightSampler`), env (`baker.envmap.Environment`),
    atlas and texel_sets (per atlas raster.Texels): the bake's."""

    def __init__(self, scene, accel, lights, env, atlas, texel_sets, settings: BDPTSettings):
        from ..raster import TexelJitter

        self.scene, self.accel, self.lights, self.env = scene, accel, lights, env
        self.atlas, self.texel_sets, self.cfg = atlas, texel_sets, settings
        self.tracer = Tracer(scene, accel)
        self.surf = Surfaces(self.tracer)
        self.emitters = Emitters(scene, lights, env, *bounding_sphere(scene))
        self.regions = TexelRegions.build(scene, atlas, texel_sets)
        self.jitter = TexelJitter(scene, atlas, accel.geo_normals, accel.extent)
        self.geo = self.tracer.geo_normals
        self.emission = scene.triangle_emission().astype(np.float64)
        self.owner, self.p_jit = self._jitter_density()
        valid = sum(int(tx.valid.sum()) for tx in texel_sets)
        self.n_t = float(settings.samples)
        self.n_p = float(settings.samples) * valid
        self.rays = 0
        self.record = None  # a list: every weight's inputs are appended to it (`_record`; tests)

    # ------------------------------------------------------------------ texel density

    def _jitter_density(self):
        """Per global texel row (`TexelRegions` rows): its owner triangle (R,) int64 and the
        jitter's density on it (R,) float64 (1 / world area of the visible footprint on the
        owner's plane; 0 where the texel keeps one fixed point)."""
        owners, dens = [], []
        tri_pos = self.scene.positions[self.scene.triangles].astype(np.float64)
        warea = 0.5 * np.linalg.norm(np.cross(tri_pos[:, 1] - tri_pos[:, 0], tri_pos[:, 2] - tri_pos[:, 0]), axis=1)
        for i, tx in enumerate(self.texel_sets):
            W, H = self.atlas.sizes[i]
            tri = tx.triangle.astype(np.int64)
            uv = self.atlas.uvs[tri].astype(np.float64)
            q = np.stack([uv[..., 0] * W, (1.0 - uv[..., 1]) * H], axis=-1)
            e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
            iarea = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            scale = warea[tri] / np.maximum(iarea, 1e-300)  # world area per image area
            vis = tx.visible.astype(np.int64)
            cells = np.array([bin(v).count("1") for v in range(1 << (CELLS * CELLS))])[vis]
            img = FOOTPRINT ** 2 * cells / (CELLS * CELLS)
            dens.append(np.where((cells > 0) & (iarea > 0), 1.0 / np.maximum(img * scale, 1e-300), 0.0))
            owners.append(tri)
        def cat(xs, dt):
            return np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)

        return cat(owners, np.int64), cat(dens, np.float64)

    # ------------------------------------------------------------------ light densities

    def _nee_selection(self, entry, p, n):
        """(M,) the probability that next-event estimation at p (M,3), normal n, selects entry."""
        ls = self.lights
        if not ls.local:
            return ls.pmf[entry]
        a = ls.num_analytic
        g = ls.group_probs(p, n)
        out = np.zeros(len(entry))
        an = entry < a
        out[an] = g[np.flatnonzero(an), entry[an]]
        tr = ~an
        out[tr] = g[np.flatnonzero(tr), a] * ls.tri_pmf[entry[tr] - a]
        return out

    def _light_lead(self, entry, q, nq, w, d2, r_pos, r_ng, r_ns):
        """Light vertices x_k of emitter entry (M,) (WORLD's index for the world) at q (M,3)
        (emitting surface normal nq (M,3)), the unit direction w (M,3) from x_k to the receiver
        x_{k-1} at r_pos (M,3) (distant sources: w their travel direction), d2 (M,) squared
        distance (ignored for distant sources), receiver normals r_ng, r_ns (M,3) towards x_k:

        -> (lead (M,), p_nee (M,)): p_nee the density with which next-event estimation at x_{k-1}
        picks x_k (area measure; solid angle for distant sources; selection included; the delta
        of a delta light left out), lead the light subpath's density of (x_k, x_{k-1}) over it:
        selection by power x position x direction x the area factor at x_{k-1}."""
        em, ls = self.emitters, self.lights
        m = len(entry)
        lead, p_nee = np.zeros(m), np.ones(m)
        kind = em.kind[entry]
        cg = np.abs(_dot(r_ng, w))
        world = kind == WORLD
        if world.any():
            k = np.flatnonzero(world)
            p_nee[k] = self.env.pdf(-w[k])
            lead[k] = em.pmf[entry[k]] * cg[k] / (np.pi * em.radius ** 2)
        lit = np.flatnonzero(~world)
        if not lit.size:
            return lead, p_nee
        e, kk = entry[lit], kind[lit]
        sel = self._nee_selection(e, r_pos[lit], r_ns[lit])
        pmf = em.pmf[e]
        conv = cg[lit] / np.maximum(d2[lit], 1e-30)
        ld, pn = np.zeros(lit.size), np.ones(lit.size)
        ww, nn = w[lit], nq[lit]
        sphere = np.isin(kk, (POINT, SPOT)) & (ls.radius[np.minimum(e, ls.count - 1)] > 0) & ~ls.soft[
            np.minimum(e, ls.count - 1)]
        pt = np.isin(kk, (POINT, SPOT)) & ~sphere
        if pt.any():
            j = np.flatnonzero(pt)
            ch = np.where(kk[j] == SPOT, ls.cos_half[e[j]], -1.0)
            inside = (kk[j] != SPOT) | (_dot(ww[j], ls.axis[e[j]]) > ch)
            ld[j] = np.where(inside, 1.0 / (2 * np.pi * (1 - ch)), 0.0) * conv[j] * pmf[j] / np.maximum(sel[j], 1e-300)
            pn[j] = sel[j]
        if sphere.any():
            j = np.flatnonzero(sphere)
            r = ls.radius[e[j]]
            dc2 = np.einsum("ij,ij->i", r_pos[lit[j]] - ls.pos[e[j]], r_pos[lit[j]] - ls.pos[e[j]])
            cos_max = np.where(dc2 > r * r, np.sqrt(np.maximum(0.0, 1 - r * r / np.maximum(dc2, 1e-30))), -1.0)
            p_cone = 1.0 / (2 * np.pi * (1 - cos_max))
            cos_l = np.abs(_dot(nn[j], ww[j]))
            pn[j] = sel[j] * p_cone * cos_l / np.maximum(d2[lit[j]], 1e-30)
            ld[j] = pmf[j] / (4 * np.pi * r * r) * np.maximum(_dot(nn[j], ww[j]), 0.0) / np.pi * conv[j] / np.maximum(
                pn[j], 1e-300)
        sun = kk == SUN
        if sun.any():
            j = np.flatnonzero(sun)
            ch = ls.cos_half[e[j]]
            pn[j] = sel[j] * np.where(ch >= 1.0, 1.0, 1.0 / (2 * np.pi * np.maximum(1 - ch, 1e-300)))
            ld[j] = pmf[j] / np.maximum(sel[j], 1e-300) * cg[lit[j]] / (np.pi * em.radius ** 2)
        area = kk == AREA
        if area.any():
            j = np.flatnonzero(area)
            pn[j] = sel[j] / np.maximum(ls.area[e[j]], 1e-300)
            ld[j] = pmf[j] / np.maximum(sel[j], 1e-300) * np.maximum(_dot(ls.axis[e[j]], ww[j]), 0.0) / np.pi * conv[j]
        tri = kk == TRIANGLE
        if tri.any():
            j = np.flatnonzero(tri)
            stri = ls.emissive_triangles[e[j] - ls.num_analytic]
            d = np.sqrt(np.maximum(d2[lit[j]], 1e-30))
            cos_l = np.abs(_dot(ls.axis[e[j]], ww[j]))
            pn[j] = ls.triangle_pdf(stri, r_pos[lit[j]], -ww[j], d, r_ns[lit[j]]) * cos_l / np.maximum(
                d2[lit[j]], 1e-30)
            ld[j] = pmf[j] / ls.area[e[j]] * 0.5 * cos_l / np.pi * conv[j] / np.maximum(pn[j], 1e-300)
        lead[lit], p_nee[lit] = ld, pn
        return lead, p_nee

    def _is_delta_light(self, entry):
        em, ls = self.emitters, self.lights
        kind = em.kind[entry]
        e = np.minimum(entry, max(ls.count - 1, 0))
        if not ls.count:
            return np.zeros(len(entry), bool)
        sphere = (ls.radius[e] > 0) & ~ls.soft[e]
        return (np.isin(kind, (POINT, SPOT)) & ~sphere) | ((kind == SUN) & (ls.cos_half[e] >= 1.0))

    def _emitter_conv(self, entry, q_normal, w, d2):
        """(M,) the factor turning a texel subpath's solid-angle density at x_{k-1} into x_k's
        density on emitter entry (M,): |n . w| / d^2 on an emissive triangle, 1 for the world
        (a direction), 0 where rays cannot hit the emitter. w (M,3) x_{k-1} -> x_k."""
        kind = self.emitters.kind[entry]
        out = np.zeros(len(entry))
        tri = kind == TRIANGLE
        out[tri] = _conv(q_normal[tri], w[tri], d2[tri])
        out[kind == WORLD] = 1.0
        return out

    # ------------------------------------------------------------------ walks

    def _hit(self, org, d, alive_rows, verts: Verts, prev_pos, prev_ng, distant_prev=None):
        """Trace rays org, d (A,3) of rows alive_rows (A,) and fill ``verts`` where they hit.
        Returns (hit rows (H,) into the A rays, t (A,), tri (A,))."""
        o32 = self.accel.offset_origins(org, prev_ng, d) if prev_ng is not None else org.astype(np.float32)
        tri, t, hu, hv = self.accel.intersect(o32, d.astype(np.float32))
        self.rays += len(org)
        h = np.flatnonzero(tri >= 0)
        rows = alive_rows[h]
        tri_h = tri[h].astype(np.int64)
        pos = o32[h].astype(np.float64) + d[h] * t[h, None].astype(np.float64)
        bary = np.column_stack([hu[h], hv[h]]).astype(np.float64)
        ng_w = self.geo[tri_h]
        wi = -d[h]
        cg = _dot(ng_w, wi)
        ng = np.where((cg < 0)[:, None], -ng_w, ng_w)
        ns = self.tracer.shading_normal(tri_h, bary)
        ns = np.where((_dot(ns, ng) < 0)[:, None], -ns, ns)
        verts.alive[rows] = True
        verts.pos[rows], verts.ng[rows], verts.ns[rows] = pos, ng, ns
        verts.tri[rows], verts.bary[rows] = tri_h, bary
        verts.mat[rows] = self.scene.tri_material[tri_h]
        verts.base[rows] = self.surf.base(tri_h, bary)
        verts.front[rows] = cg > 0
        verts.wdir[rows] = wi
        if distant_prev is None:
            dist2 = np.einsum("ij,ij->i", pos - prev_pos[h], pos - prev_pos[h])
            verts.conv_prev[rows] = _conv(prev_ng[h], d[h], dist2) if prev_ng is not None else 0.0
        return h, t, tri

    def texel_walk(self, x0, rng, max_depth):
        """Texel subpaths from x0 (a `Verts` of depth 0) -> ([Verts per depth], escapes): escapes a
        list of (k, rows (E,), direction (E,3), beta (E,3), pdf (E,), mirror (E,)) for the
        subpaths that left the scene from x_{k-1} (the world's s = 0 technique)."""
        P = len(x0.alive)
        path = [x0]
        escapes = []  # (depth k, rows, direction) of subpaths that left the scene
        cur = x0
        rows = np.flatnonzero(x0.alive)
        for depth in range(max_depth + 1):
            if not rows.size:
                break
            u = rng.random((rows.size, 4))
            if depth == 0:
                d = to_world(sample_cosine_hemisphere(u[:, :2]), cur.ns[rows])
                cs = np.maximum(_dot(d, cur.ns[rows]), 0.0)
                pdf = cs / np.pi
                w = np.ones((rows.size, 3))
                mirror = np.zeros(rows.size, bool)
                ok = (_dot(d, cur.ng[rows]) > 0) & (pdf > 0)
            else:
                d, w, pdf, mirror, through = self.surf.sample(cur.mat[rows], cur.base[rows], cur.ns[rows],
                                                              cur.ng[rows], cur.front[rows], cur.wdir[rows],
                                                              u[:, :3])
                ok = (w.max(axis=1) > 0) & (pdf > 0)
                cur.delta[rows] = mirror
                # the previous vertex's density from the light side, through this one
                nm = np.flatnonzero(ok & ~mirror)
                if nm.size:
                    r = rows[nm]
                    _, _, pl = self.surf.evaluate(cur.mat[r], cur.base[r], cur.ns[r], cur.ng[r], cur.wdir[r], d[nm])
                    path[depth - 1].pr[r] = pl * cur.conv_prev[r]
            # Russian roulette on the texel side
            beta = cur.beta[rows] * w
            if depth + 1 >= self.cfg.rr_depth and depth >= 1:
                q = np.minimum(beta.max(axis=1), 0.95)
                survive = u[:, 3] < q
                beta = beta / np.where(survive, np.maximum(q, 1e-300), 1.0)[:, None]
                ok &= survive
            k = np.flatnonzero(ok)
            rows, d, pdf, mirror, beta = rows[k], d[k], pdf[k], mirror[k], beta[k]
            nxt = Verts(P)
            h, t, tri = self._hit(cur.pos[rows], d, rows, nxt, cur.pos[rows], cur.ng[rows])
            miss = np.setdiff1d(np.arange(rows.size), h)
            if miss.size and not self.env.black:
                escapes.append((depth + 1, rows[miss], d[miss], beta[miss], np.where(mirror[miss], 0.0, pdf[miss]),
                                mirror[miss]))
            hr = rows[h]
            dist2 = t[h].astype(np.float64) ** 2
            nxt.beta[hr] = beta[h]
            nxt.pf[hr] = np.where(mirror[h], 0.0, pdf[h] * _conv(nxt.ng[hr], d[h], dist2))
            path.append(nxt)
            cur = nxt
            rows = hr if depth + 1 <= max_depth else np.zeros(0, np.int64)
        return path, escapes

    def light_walk(self, u0, rng, max_depth):
        """Light subpaths from uniforms u0 (P,5) -> (LightStarts, [Verts per depth], with [0] a
        placeholder for the emitter: its pr = p_nee and pf = the texel side's hitting density)."""
        em = self.emitters
        P = len(u0)
        ph = em.sample(u0)
        entry = sample_discrete(em.cdf, u0[:, 0]) if not em.empty else np.zeros(P, np.int64)
        kind = em.kind[entry]
        distant = np.isin(kind, (SUN, WORLD))
        nrm = ph.normal.copy()
        ls = self.lights
        if ls.count:
            e = np.minimum(entry, ls.count - 1)
            sphere = np.isin(kind, (POINT, SPOT)) & (ls.radius[e] > 0) & ~ls.soft[e]
            nrm[sphere] = (ph.origin[sphere] - ls.pos[e[sphere]]) / ls.radius[e[sphere], None]
            area = kind == AREA
            nrm[area] = ls.axis[e[area]]
        starts = LightStarts(entry, kind, ph.origin.astype(np.float64), nrm, ph.direction.astype(np.float64),
                             self._is_delta_light(entry), distant, np.isin(kind, (TRIANGLE, WORLD)))
        y0 = Verts(P)
        y0.pos[:] = starts.pos
        y0.ng[:] = nrm
        path = [y0]
        rows = np.flatnonzero(ph.flux.max(axis=1) > 0)
        y0.alive[rows] = True
        on_surface = np.abs(nrm[rows]).sum(axis=1) > 0
        org = starts.pos[rows].copy()
        s = np.flatnonzero(on_surface)
        if s.size:
            org[s] = self.accel.offset_origins(org[s], nrm[rows[s]], starts.dir[rows[s]]).astype(np.float64)
        d = starts.dir[rows]
        alpha = ph.flux[rows].astype(np.float64)
        thr = np.ones(rows.size)
        soft = ph.soft_r2[rows]
        cur = y0
        pending = np.zeros(rows.size)  # the next vertex's light-side density (solid angle)
        for depth in range(max_depth + 1):
            if not rows.size:
                break
            nxt = Verts(P)
            h, t, tri = self._hit(org, d, rows, nxt, cur.pos[rows], None, distant_prev=True)
            hr = rows[h]
            th = t[h].astype(np.float64)
            a = alpha[h]
            if depth == 0:
                sf = soft[h] > 0
                a[sf] *= (th[sf] ** 2 / (th[sf] ** 2 + soft[h][sf]))[:, None]
                # the emitter's densities at the first vertex
                dist2 = th ** 2
                w = d[h]
                lead, p_nee = self._light_lead(entry[hr], starts.pos[hr], nrm[hr], w, dist2, nxt.pos[hr], nxt.ng[hr],
                                               nxt.ns[hr])
                nxt.pr[hr] = lead
                y0.pr[hr] = p_nee
                nxt.conv_prev[hr] = self._emitter_conv(entry[hr], nrm[hr], -w, dist2)
            else:
                dist2 = th ** 2
                nxt.pr[hr] = pending[h] * _conv(nxt.ng[hr], d[h], dist2)
                nxt.conv_prev[hr] = _conv(cur.ng[hr], -d[h], dist2)
            nxt.beta[hr] = a
            path.append(nxt)
            if depth + 1 > max_depth:
                break
            # scatter at the new vertex
            rows, thr = hr, thr[h]
            wi = nxt.wdir[rows]
            u = rng.random((rows.size, 4))
            new_d, wgt, is_spec, through = self.tracer.scatter(nxt.tri[rows], nxt.bary[rows], wi, nxt.ng[rows],
                                                               nxt.ns[rows], nxt.front[rows], u[:, :3], True)
            arrive = (np.abs(_dot(nxt.ns[rows], wi)) / np.maximum(np.abs(_dot(nxt.ng[rows], wi)), 1e-30))
            cs_ok = _dot(nxt.ns[rows], wi) > 0
            beta = a * np.where(cs_ok, arrive, 0.0)[:, None] * wgt
            tk = thr * np.max(np.where(cs_ok, arrive, 0.0)[:, None] * wgt, axis=1)
            nxt.delta[rows] = is_spec
            # densities through this vertex: of the next one (light side) and the previous (texel side)
            _, p_tex, p_light = self.surf.evaluate(nxt.mat[rows], nxt.base[rows], nxt.ns[rows], nxt.ng[rows], new_d,
                                                   wi)
            p_tex = np.where(is_spec, 0.0, p_tex)
            p_light = np.where(is_spec, 0.0, p_light)
            path[depth].pf[rows] = p_tex * nxt.conv_prev[rows]
            ok = beta.max(axis=1) > 0
            if depth + 1 >= self.cfg.rr_depth:
                q = np.minimum(tk, 0.95)
                survive = u[:, 3] < q
                beta = beta / np.where(survive, np.maximum(q, 1e-300), 1.0)[:, None]
                tk = tk / np.where(survive, np.maximum(q, 1e-300), 1.0)
                ok &= survive
            k = np.flatnonzero(ok)
            side = nxt.ng[rows[k]] * np.where(through[k], -1.0, 1.0)[:, None]
            org = self.accel.offset_origins(nxt.pos[rows[k]], side, new_d[k]).astype(np.float64)
            rows, d, alpha, thr = rows[k], new_d[k], beta[k], tk[k]
            pending = p_light[k]
            cur = nxt
        return starts, path

    # ------------------------------------------------------------------ texel points

    def texel_starts(self, i: int, tx, rows: np.ndarray, jit: np.ndarray) -> Verts:
        """Vertex 0 of texel subpaths: texel rows (P,) of atlas i (``tx``), jitter (P,2) ->
        `Verts` with ``row`` (P,) the global texel row and ``region_ok`` (P,) bool: light
        tracing can land there (the point lies inside its texel's region, not on an edge the
        jitter clamped it to)."""
        P = len(rows)
        v = Verts(P)
        pos, nrm, bary = self.jitter.points(tx, rows, jit)
        ng = tx.geo_normal[rows].astype(np.float64)
        ns = np.where((_dot(nrm, ng) < 0)[:, None], -nrm, nrm)
        tri = tx.triangle[rows].astype(np.int64)
        g = self.regions.offset[i] + rows
        b3 = np.column_stack([1.0 - bary.sum(axis=1), bary])
        v.alive[:] = True
        v.pos, v.ng, v.ns, v.tri, v.bary = pos, ng, ns, tri, bary
        v.beta[:] = 1.0
        v.pf = self.p_jit[g].copy()
        v.front[:] = True
        v.row = g
        v.region_ok = (self.regions.locate(self.atlas, tri, bary) == g) & (b3.min(axis=1) > 1e-9)
        return v

    # ------------------------------------------------------------------ techniques

    def _keep(self, s: int, k: int) -> bool:
        cfg = self.cfg
        return (cfg.only is None or cfg.only == s) and (cfg.length is None or cfg.length == k)

    def _record(self, t, pf, pr, delta, tri, pos, row, region):
        """With ``record`` a list, append one technique's weight inputs for its paths: t, pf,
        pr (M,n), delta (M,n), and the paths' vertices: tri (M,n) int64 (the emitter's triangle
        or -1), pos (M,n,3), row (M,) the texel's global row, region (M,) bool light tracing can
        make the path. Tests check the densities against the vertices'."""
        if self.record is not None:
            self.record.append(dict(t=t, pf=pf.copy(), pr=pr.copy(), delta=delta.copy(), row=row, region=region,
                                    tri=np.column_stack(tri), pos=np.stack(pos, axis=1)))

    def _emitter_tri(self, entry):
        """(M,) the scene triangle of emitter entries (-1 where not an emissive triangle)."""
        ls = self.lights
        a = ls.num_analytic
        tri = self.emitters.kind[entry] == TRIANGLE
        return np.where(tri, ls.emissive_triangles[np.clip(entry - a, 0, max(len(ls.emissive_triangles) - 1, 0))]
                        if len(ls.emissive_triangles) else -1, -1)

    def _weight(self, pf, pr, delta, light_delta, region_ok, hittable, t):
        if not self.cfg.mis:
            return np.ones(len(pf))
        valid = technique_validity(delta, region_ok, hittable)
        df, dr = delta_masks(delta, light_delta)
        return mis_weight(pf, pr, df, dr, valid, t, self.n_t, self.n_p)

    def _texel_eval(self, z: Verts, depth: int, rows, w):
        """At texel vertices z (depth) rows (M,) towards unit w (M,3): (f cos (M,3), p_tex (M,),
        p_light (M,)); x_0 is the texel: cos_s / pi on its front side."""
        if depth == 0:
            cs = _dot(z.ns[rows], w)
            ok = (cs > 0) & (_dot(z.ng[rows], w) > 0)
            c = np.where(ok, cs, 0.0) / np.pi
            return np.repeat(c[:, None], 3, axis=1), c, np.zeros(len(rows))
        return self.surf.evaluate(z.mat[rows], z.base[rows], z.ns[rows], z.ng[rows], z.wdir[rows], w)

    def _visible(self, a_pos, a_ng, b_pos, b_ng):
        """(M,) bool: nothing between surface points a and b (M,3) (normals for the offsets)."""
        w = b_pos - a_pos
        oa = self.accel.offset_origins(a_pos, a_ng, w).astype(np.float64)
        ob = self.accel.offset_origins(b_pos, b_ng, -w).astype(np.float64)
        seg = ob - oa
        dist = np.linalg.norm(seg, axis=1)
        dirs = seg / np.maximum(dist, 1e-30)[:, None]
        self.rays += len(oa)
        return ~self.accel.occluded(oa, dirs, np.maximum(dist * (1 - 1e-5), 0).astype(np.float32)) & (dist > 0)

    def _texel_part(self, T, rows, t):
        """Texel vertices 0 .. t-1 of rows: pf (M,t), pr (M,t) (the last two to be replaced by
        the join), delta (M,t)."""
        pf = np.column_stack([T[i].pf[rows] for i in range(t)])
        pr = np.column_stack([T[i].pr[rows] for i in range(t)])
        dl = np.column_stack([T[i].delta[rows] for i in range(t)])
        dl[:, 0] = False
        return pf, pr, dl

    def nee(self, T, out, rng):
        """s = 1: next-event estimation at every texel vertex (a light sample and a world
        sample, the path tracer's): adds to out (P,3)."""
        ls, env = self.lights, self.env
        for j in range(min(len(T), self.cfg.bounces + 1)):
            z = T[j]
            rows = np.flatnonzero(z.alive)
            t = j + 1
            u = rng.random((rows.size, 5))  # drawn whichever techniques count: the same paths
            if not rows.size or not self._keep(1, t):
                continue
            samples = []
            if not ls.empty:
                smp = ls.sample(z.pos[rows], u[:, 0], u[:, 1:3], z.ns[rows])
                samples.append((smp.wi, smp.dist, smp.weight, smp.entry))
            if not env.black:
                wi, pdf = env.sample(u[:, 3:5])
                val = env.eval(wi) / np.where(pdf > 0, pdf, np.inf)[:, None]
                samples.append((wi, np.full(rows.size, np.inf), val, np.full(rows.size, len(self.emitters.kind) - 1)))
            for wi, dist, weight, entry in samples:
                f, p_tex, p_light = self._texel_eval(z, j, rows, wi)
                ok = np.flatnonzero((weight.max(axis=1) > 0) & (f.max(axis=1) > 0))
                if not ok.size:
                    continue
                r = rows[ok]
                wi_, dist_, e = wi[ok], dist[ok], entry[ok]
                finite = np.isfinite(dist_)
                q = z.pos[r] + wi_ * np.where(finite, dist_, 0.0)[:, None]
                vis = self._shadow(z.pos[r], z.ng[r], wi_, dist_)
                kind = self.emitters.kind[e]
                nq = np.zeros((ok.size, 3))
                if ls.count:
                    ee = np.minimum(e, ls.count - 1)
                    nq = np.where(np.isin(kind, (TRIANGLE, AREA))[:, None], ls.axis[ee], 0.0)
                    sph = np.isin(kind, (POINT, SPOT)) & (ls.radius[ee] > 0) & ~ls.soft[ee]
                    nq[sph] = (q[sph] - ls.pos[ee[sph]]) / ls.radius[ee[sph], None]
                d2 = np.where(finite, dist_ ** 2, np.inf)
                lead, p_nee = self._light_lead(e, q, nq, -wi_, d2, z.pos[r], z.ng[r], z.ns[r])
                pf, pr, dl = self._texel_part(T, r, t)
                if j >= 1:
                    pr[:, j - 1] = p_light[ok] * z.conv_prev[r]
                pr[:, j] = lead
                pf = np.column_stack([pf, p_tex[ok] * self._emitter_conv(e, nq, wi_, d2)])
                pr = np.column_stack([pr, p_nee])
                dl = np.column_stack([dl, np.zeros(ok.size, bool)])
                dl[:, j] = False
                self._record(t, pf, pr, dl, [T[m].tri[r] for m in range(t)] + [self._emitter_tri(e)],
                             [T[m].pos[r] for m in range(t)] + [q], T[0].row[r], T[0].region_ok[r])
                w = self._weight(pf, pr, dl, self._is_delta_light(e), T[0].region_ok[r],
                                 np.isin(kind, (TRIANGLE, WORLD)), t)
                out[r] += z.beta[r] * f[ok] * weight[ok] * (vis * w)[:, None]

    def _shadow(self, p, ng, wi, dist):
        """(M,) bool: the light at distance dist (inf: a direction) along wi is visible from p."""
        self.rays += len(p)
        return self.accel.visible(p, ng, wi, dist)

    def hits(self, T, escapes, out):
        """s = 0: texel subpaths that hit an emissive triangle or escaped to the world."""
        ls = self.lights
        world_entry = len(self.emitters.kind) - 1
        for k in range(1, len(T)):
            x = T[k]
            if not self._keep(0, k):
                continue
            rows = np.flatnonzero(x.alive)
            if not rows.size or not len(ls.emissive_triangles):
                continue
            e = ls.entry_of_triangle[x.tri[rows]]
            r = rows[e >= 0]
            e = e[e >= 0]
            if not r.size:
                continue
            prev = T[k - 1]
            wv = prev.pos[r] - x.pos[r]
            d2 = np.einsum("ij,ij->i", wv, wv)
            w = wv / np.sqrt(np.maximum(d2, 1e-60))[:, None]
            lead, p_nee = self._light_lead(e, x.pos[r], ls.axis[e], w, d2, prev.pos[r], prev.ng[r], prev.ns[r])
            pf, pr, dl = self._texel_part(T, r, k + 1)
            pr[:, k - 1] = lead
            pr[:, k] = p_nee
            dl[:, k] = False
            self._record(k + 1, pf, pr, dl, [T[m].tri[r] for m in range(k + 1)], [T[m].pos[r] for m in range(k + 1)],
                         T[0].row[r], T[0].region_ok[r])
            wt = self._weight(pf, pr, dl, np.zeros(r.size, bool), T[0].region_ok[r], np.ones(r.size, bool), k + 1)
            out[r] += x.beta[r] * self.emission[x.tri[r]] * wt[:, None]
        for k, rows, d, beta, pdf, _ in escapes:
            if not self._keep(0, k):
                continue
            prev = T[k - 1]
            e = np.full(rows.size, world_entry)
            lead, p_nee = self._light_lead(e, prev.pos[rows], np.zeros((rows.size, 3)), -d, np.ones(rows.size),
                                           prev.pos[rows], prev.ng[rows], prev.ns[rows])
            pf, pr, dl = self._texel_part(T, rows, k)
            pr[:, k - 1] = lead
            pf = np.column_stack([pf, pdf])
            pr = np.column_stack([pr, p_nee])
            dl = np.column_stack([dl, np.zeros(rows.size, bool)])
            wt = self._weight(pf, pr, dl, np.zeros(rows.size, bool), T[0].region_ok[rows], np.ones(rows.size, bool),
                              k + 1)
            out[rows] += beta * self.env.eval(d) * wt[:, None]

    def _light_part(self, L, rows, j):
        """Light vertices y_j .. y_0 of rows, in path order: pf, pr (M,j+1), delta (M,j+1)."""
        pf = np.column_stack([L[m].pf[rows] for m in range(j, -1, -1)])
        pr = np.column_stack([L[m].pr[rows] for m in range(j, -1, -1)])
        dl = np.column_stack([L[m].delta[rows] for m in range(j, -1, -1)])
        dl[:, -1] = False
        return pf, pr, dl

    def connect(self, T, starts, L, out):
        """1 <= t, s >= 2: every texel vertex joined to every light vertex after the emitter."""
        for i in range(len(T)):
            z = T[i]
            for j in range(1, len(L)):
                k = i + j + 1
                if k - 1 > self.cfg.bounces or not self._keep(j + 1, k):
                    continue
                y = L[j]
                rows = np.flatnonzero(z.alive & y.alive)
                if not rows.size:
                    continue
                v = y.pos[rows] - z.pos[rows]
                d2 = np.einsum("ij,ij->i", v, v)
                w = v / np.sqrt(np.maximum(d2, 1e-60))[:, None]
                fz, ptz, plz = self._texel_eval(z, i, rows, w)
                fy, pty, ply = self.surf.evaluate(y.mat[rows], y.base[rows], y.ns[rows], y.ng[rows], -w, y.wdir[rows])
                cg_in = np.abs(_dot(y.ng[rows], y.wdir[rows]))
                value = z.beta[rows] * fz * y.beta[rows] * fy / np.maximum(cg_in, 1e-30)[:, None]
                value *= (_conv(y.ng[rows], w, d2))[:, None]
                ok = np.flatnonzero(value.max(axis=1) > 0)
                if not ok.size:
                    continue
                r = rows[ok]
                vis = self._visible(z.pos[r], z.ng[r], y.pos[r], y.ng[r])
                pf_t, pr_t, dl_t = self._texel_part(T, r, i + 1)
                if i >= 1:
                    pr_t[:, i - 1] = plz[ok] * z.conv_prev[r]
                pr_t[:, i] = ply[ok] * _conv(z.ng[r], w[ok], d2[ok])
                dl_t[:, i] = False
                pf_l, pr_l, dl_l = self._light_part(L, r, j)
                pf_l[:, 0] = ptz[ok] * _conv(y.ng[r], w[ok], d2[ok])
                pf_l[:, 1] = pty[ok] * y.conv_prev[r]
                dl_l[:, 0] = False
                self._record(i + 1, np.column_stack([pf_t, pf_l]), np.column_stack([pr_t, pr_l]),
                             np.column_stack([dl_t, dl_l]),
                             [T[m].tri[r] for m in range(i + 1)] + [L[m].tri[r] for m in range(j, 0, -1)]
                             + [self._emitter_tri(starts.entry[r])],
                             [T[m].pos[r] for m in range(i + 1)] + [L[m].pos[r] for m in range(j, -1, -1)], T[0].row[r],
                             T[0].region_ok[r])
                wt = self._weight(np.column_stack([pf_t, pf_l]), np.column_stack([pr_t, pr_l]),
                                  np.column_stack([dl_t, dl_l]), starts.delta[r], T[0].region_ok[r],
                                  starts.hittable[r], i + 1)
                out[r] += value[ok] * (vis * wt)[:, None]

    def deposit(self, starts, L, sums, base):
        """t = 0: every light vertex landing in a texel's region on its own triangle adds its
        weighted flux x the texel's jitter density / pi to sums (.., 3) at row base (P,) +
        the texel row (to be divided by the photons traced)."""
        from .light_trace import arrival_value

        reg = self.regions
        for j in range(1, len(L)):
            if not self._keep(j + 1, j):
                continue
            y = L[j]
            rows = np.flatnonzero(y.alive)
            if not rows.size:
                continue
            tri, bary = y.tri[rows], y.bary[rows]
            idx, dt, db = reg.duplicates(tri, bary)
            src = np.concatenate([np.arange(rows.size), idx])
            tri, bary = np.concatenate([tri, dt]), np.concatenate([bary, db])
            g = reg.locate(self.atlas, tri, bary)
            ok = np.flatnonzero(g >= 0)
            if not ok.size:
                continue
            ok = ok[tri[ok] == self.owner[g[ok]]]  # the texel's measure: its jitter's, on its own triangle
            src, tri, bary, g = src[ok], tri[ok], bary[ok], g[ok]
            r = rows[src]
            value = arrival_value(self.tracer, tri, bary, y.beta[r], y.wdir[r])
            value *= (self.p_jit[g] / np.pi)[:, None]
            pos = value.max(axis=1) > 0
            src, tri, bary, g, r, value = src[pos], tri[pos], bary[pos], g[pos], r[pos], value[pos]
            if not r.size:
                continue
            pf, pr, dl = self._light_part(L, r, j)
            dl[:, 0] = False
            ns0 = self.tracer.shading_normal(tri, bary)
            pf[:, 0] = self.p_jit[g]
            pf[:, 1] = np.maximum(_dot(ns0, y.wdir[r]), 0.0) / np.pi * y.conv_prev[r]
            if j >= 2:
                yp = L[j - 1]
                _, pt, _ = self.surf.evaluate(yp.mat[r], yp.base[r], yp.ns[r], yp.ng[r], -y.wdir[r], yp.wdir[r])
                pf[:, 2] = pt * yp.conv_prev[r]
            self._record(0, pf, pr, dl, [tri] + [L[m].tri[r] for m in range(j - 1, 0, -1)]
                         + [self._emitter_tri(starts.entry[r])],
                         [y.pos[r]] + [L[m].pos[r] for m in range(j - 1, -1, -1)], g, np.ones(r.size, bool))
            wt = self._weight(pf, pr, dl, starts.delta[r], np.ones(r.size, bool), starts.hittable[r], 0)
            key = base[r] + g
            for c in range(3):
                sums[:, c] += np.bincount(key, weights=value[:, c] * wt, minlength=len(sums))

    # ------------------------------------------------------------------ driver

    def chunk(self, i: int, tx, rows: np.ndarray, batch: np.ndarray, rng, deposits: np.ndarray) -> np.ndarray:
        """One chunk: texel subpaths from texel rows (P,) of atlas i, of batches batch (P,), and
        as many light subpaths -> (P,3) each texel sample's estimate (techniques t >= 1); the
        light subpaths' deposits (t = 0) are added to deposits (batches x R, 3) at row
        batch x R + texel row."""
        P = len(rows)
        x0 = self.texel_starts(i, tx, rows, rng.random((P, 2)))
        T, escapes = self.texel_walk(x0, rng, self.cfg.bounces)
        out = np.zeros((P, 3))
        self.nee(T, out, rng)
        self.hits(T, escapes, out)
        if not self.emitters.empty:
            starts, L = self.light_walk(rng.random((P, 5)), rng, self.cfg.bounces)
            self.connect(T, starts, L, out)
            self.deposit(starts, L, deposits, batch * self.regions.rows)
        return np.where(np.isfinite(out), out, 0.0)

    def render(self, cancel=None, tick=None):
        """Every batch over every atlas -> per atlas a film.Film of its valid texels (one sample
        per batch: the batch's texel samples' mean plus its photons' deposits over their count).
        The batches' paths are traced together, chunk by chunk (each path's random numbers its
        own: the batches stay independent)."""
        from ..errors import Cancelled
        from ..film import Film

        cfg = self.cfg
        B = max(1, min(int(cfg.batches), int(cfg.samples)))
        per = np.full(B, int(cfg.samples) // B, np.int64)
        per[: int(cfg.samples) % B] += 1
        R = self.regions.rows
        texel_sum = np.zeros((B * R, 3))
        dep = np.zeros((B * R, 3))
        valid_total = sum(int(tx.valid.sum()) for tx in self.texel_sets)
        done = 0
        for i, tx in enumerate(self.texel_sets):
            valid = np.flatnonzero(tx.valid)
            rows_all = np.concatenate([np.repeat(valid, int(per[b])) for b in range(B)])
            batch_all = np.repeat(np.arange(B), per * len(valid))
            for c, a in enumerate(range(0, len(rows_all), CHUNK)):
                if cancel is not None and cancel():
                    raise Cancelled("cancelled", fix="earlier outputs are unchanged")
                rows, batch = rows_all[a:a + CHUNK], batch_all[a:a + CHUNK]
                rng = np.random.default_rng([int(cfg.seed), STREAM, i, c])
                est = self.chunk(i, tx, rows, batch, rng, dep)
                key = batch * R + self.regions.offset[i] + rows
                for ch in range(3):
                    texel_sum[:, ch] += np.bincount(key, weights=est[:, ch], minlength=B * R)
                done += len(rows)
                if tick is not None:
                    tick(done / max(valid_total * int(cfg.samples), 1))
        films = []
        for i, tx in enumerate(self.texel_sets):
            g = self.regions.offset[i] + np.flatnonzero(tx.valid)
            film = Film.zeros(len(g))
            for b in range(B):
                photons = float(per[b]) * valid_total
                film.add(np.arange(len(g)), texel_sum[b * R + g] / per[b] + dep[b * R + g] / max(photons, 1.0))
            films.append(film)
        return films
