"""What a bounce off a surface does to the light: the scattering of Cycles' Principled BSDF, as
the path kernels evaluate and sample it at path vertices after the texel's own.

A texel stores irradiance whatever its surface (vertex 0 is a white Lambertian: `Scene`'s
convention); a later vertex scatters with its material (`baker.scene.Material`):

- **diffuse**: base x (1 - metallic) x (1 - transmission) / pi, under the dielectric layer and
  scaled by what that layer does not reflect, 1 - E(cos_o), with E the layer's directional
  albedo at the outgoing angle (Cycles' albedo scaling; E by Karis' fit for GGX + Schlick);
- **dielectric reflection**: GGX (alpha = roughness^2), Schlick Fresnel from F0 =
  ((ior - 1) / (ior + 1))^2 x 2 x specular, tinted by specular_tint;
- **metal**: GGX, Schlick Fresnel from F0 = base colour (Cycles' F82 tint left out);
- **transmission**: a smooth dielectric interface at ``ior``: reflection with Fresnel's exact
  reflectance, refraction tinted by the square root of the base colour (so light through a
  pane, two interfaces, takes the base colour, as in Cycles). Transmission roughness is taken as 0
  (frosted glass scatters the same energy, into a narrower cone than Cycles').

Reflection lobes are GGX with the energy of multiple scattering added back (Turquin's
compensation over Karis' fit of the single-scattering albedo; Cycles' multiple-scattering GGX
keeps it too); GGX lobes with alpha below `DELTA_ALPHA` are
mirrors. Alpha (coverage) is not a lobe: a ray crosses a surface where alpha says so, before
any scattering (`alpha_at`).

One lobe is drawn per bounce (probabilities `_lobes`), the direction from its own sampler
(cosine, GGX's visible normals, Fresnel's choice between reflection and refraction); the
density the MIS weights use is the whole mixture's over the non-mirror lobes. All directions
are local: z is the shading normal, on the outgoing direction's side.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .color import LUMA
from .jit import HELPER, JIT, f64, i64
from .sampling import PI, concentric_disk

METALLIC, ROUGHNESS, IOR, SPECULAR, TINT, TRANSMISSION, ALPHA = 0, 1, 2, 3, 4, 7, 8  # TINT: 3 columns
NPAR = 9
DELTA_ALPHA = 1e-3  # GGX alpha below which a lobe is a mirror (its D no longer fits a float)
LR, LG, LB = (float(x) for x in LUMA)


class MaterialTable(NamedTuple):
    """The scene's materials as the kernels read them (`material_table`)."""

    par: np.ndarray  # (M, NPAR) float64: the columns METALLIC .. ALPHA
    alpha_tex: np.ndarray  # (M,) int64 texture whose channel 0 multiplies alpha, or -1
    lambert: np.ndarray  # (M,) bool: a Lambertian of its base colour, fully opaque


def is_lambertian(m) -> bool:
    """True where a `Material` scatters as a Lambertian of its base colour and hides what is
    behind it: the kernels' fast path (albedo at the hit, cosine bounces)."""
    return (m.metallic == 0 and m.transmission == 0 and m.specular == 0 and m.alpha >= 1
            and getattr(m, "alpha_texture", -1) < 0)


def material_table(materials) -> MaterialTable:
    """The `MaterialTable` of a sequence of `baker.scene.Material`."""
    par = np.zeros((max(len(materials), 1), NPAR))
    for k, m in enumerate(materials):
        par[k, [METALLIC, ROUGHNESS, IOR, SPECULAR, TRANSMISSION, ALPHA]] = (
            m.metallic, m.roughness, m.ior, m.specular, m.transmission, m.alpha)
        par[k, TINT:TINT + 3] = m.specular_tint
    alpha_tex = [getattr(m, "alpha_texture", -1) for m in materials] or [-1]
    lambert = np.array([is_lambertian(m) for m in materials] or [True])
    return MaterialTable(f64(par), i64(alpha_tex), np.ascontiguousarray(lambert))


# ----------------------------------------------------------------------------- compiled


@njit(**HELPER)
def _schlick(f0, c):
    x = 1.0 - min(max(c, 0.0), 1.0)
    x2 = x * x
    return f0 + (1.0 - f0) * x2 * x2 * x


@njit(**HELPER)
def _layer_albedo(f0, c, r):
    """The dielectric layer's directional albedo E at cos_o = c, roughness r: GGX with Schlick's
    Fresnel from F0 = f0, by Karis' fit of its split-sum integral (Schlick's own reflectance
    for a mirror, r = 0). The diffuse below gets 1 - E of the light."""
    if r * r < DELTA_ALPHA:
        return _schlick(f0, c)
    r0, r1 = r * -1.0 + 1.0, r * -0.0275 + 0.0425
    r2, r3 = r * -0.572 + 1.04, r * 0.022 - 0.04
    a004 = min(r0 * r0, 2.0 ** (-9.28 * max(c, 0.0))) * r0 + r1
    return min(max(f0 * (-1.04 * a004 + r2) + (1.04 * a004 + r3), 0.0), 1.0)


@njit(**HELPER)
def fresnel_dielectric(cos_i, eta):
    """Unpolarised reflectance of a smooth interface, light arriving at cos_i (> 0) from the
    side of relative index eta = n_other / n_this; 1 under total internal reflection. Also
    returns cos of the refracted direction (0 under total internal reflection)."""
    s2 = (1.0 - cos_i * cos_i) / (eta * eta)
    if s2 >= 1.0:
        return 1.0, 0.0
    ct = math.sqrt(1.0 - s2)
    rs = (cos_i - eta * ct) / (cos_i + eta * ct)
    rp = (eta * cos_i - ct) / (eta * cos_i + ct)
    return 0.5 * (rs * rs + rp * rp), ct


@njit(**HELPER)
def _ggx_d(a2, hz):
    t = hz * hz * (a2 - 1.0) + 1.0
    return a2 / (PI * t * t)


@njit(**HELPER)
def _ggx_lambda(a2, wz):
    c2 = wz * wz
    if c2 <= 0.0:
        return 1e30
    t2 = (1.0 - c2) / c2
    return 0.5 * (-1.0 + math.sqrt(1.0 + a2 * t2))


@njit(**HELPER)
def _ggx_vndf(a, ox, oy, oz, u0, u1):
    """A microfacet normal drawn from GGX's visible normals seen from o (Heitz 2018)."""
    vx, vy, vz = a * ox, a * oy, oz
    ln = math.sqrt(vx * vx + vy * vy + vz * vz)
    vx, vy, vz = vx / ln, vy / ln, vz / ln
    lsq = vx * vx + vy * vy
    if lsq > 0.0:
        il = 1.0 / math.sqrt(lsq)
        t1x, t1y, t1z = -vy * il, vx * il, 0.0
    else:
        t1x, t1y, t1z = 1.0, 0.0, 0.0
    t2x, t2y, t2z = vy * t1z - vz * t1y, vz * t1x - vx * t1z, vx * t1y - vy * t1x
    r = math.sqrt(u0)
    phi = 2.0 * PI * u1
    p1 = r * math.cos(phi)
    p2 = r * math.sin(phi)
    s = 0.5 * (1.0 + vz)
    p2 = (1.0 - s) * math.sqrt(max(0.0, 1.0 - p1 * p1)) + s * p2
    p3 = math.sqrt(max(0.0, 1.0 - p1 * p1 - p2 * p2))
    nx = p1 * t1x + p2 * t2x + p3 * vx
    ny = p1 * t1y + p2 * t2y + p3 * vy
    nz = p1 * t1z + p2 * t2z + p3 * vz
    hx, hy, hz = a * nx, a * ny, max(nz, 0.0)
    ln = math.sqrt(hx * hx + hy * hy + hz * hz)
    return hx / ln, hy / ln, hz / ln


@njit(**HELPER)
def _lobes(par, mat, base, oz):
    """Lobe probabilities (diffuse, dielectric reflection, metal, transmission) at cos_o = oz,
    the layer's reflectance E there (luminance), and the GGX alpha."""
    p = par[mat]
    m, t = p[METALLIC], p[TRANSMISSION]
    r = p[ROUGHNESS]
    f0 = ((p[IOR] - 1.0) / (p[IOR] + 1.0)) ** 2 * 2.0 * p[SPECULAR]
    f0 = min(f0 * (LR * p[TINT] + LG * p[TINT + 1] + LB * p[TINT + 2]), 1.0)
    e = _layer_albedo(f0, oz, r) if p[SPECULAR] > 0.0 else 0.0
    lum_base = LR * base[0] + LG * base[1] + LB * base[2]
    wd = (1.0 - m) * (1.0 - t) * (1.0 - e) * lum_base
    ws = (1.0 - m) * (1.0 - t) * e
    fm = LR * _schlick(base[0], oz) + LG * _schlick(base[1], oz) + LB * _schlick(base[2], oz)
    wm = m * fm
    wt = (1.0 - m) * t
    tot = wd + ws + wm + wt
    if not tot > 0.0:
        return 0.0, 0.0, 0.0, 0.0, e, r * r
    return wd / tot, ws / tot, wm / tot, wt / tot, e, r * r


@njit(**HELPER)
def _reflect_f(par, mat, base, oz, ho, c):
    """Colour c (the Fresnel factor) of the reflection lobes at cos(h, o) = ho, dielectric and
    metal weighted: writes c[:3]. Each lobe is scaled by 1 + F0 (1 / E1 - 1), E1 the
    single-scattering albedo of GGX with F = 1 at cos_o = oz (Karis' fit): the light that
    scatters between microfacets more than once, which Cycles' multiple-scattering GGX keeps
    (Turquin's compensation; 1 for a mirror)."""
    p = par[mat]
    m, t = p[METALLIC], p[TRANSMISSION]
    f0 = ((p[IOR] - 1.0) / (p[IOR] + 1.0)) ** 2 * 2.0 * p[SPECULAR]
    ms = 1.0 / max(_layer_albedo(1.0, oz, p[ROUGHNESS]), 1e-3) - 1.0
    for k in range(3):
        fd = 0.0
        if p[SPECULAR] > 0.0:
            f0d = min(f0 * p[TINT + k], 1.0)
            fd = _schlick(f0d, ho) * (1.0 + f0d * ms)
        c[k] = (1.0 - m) * (1.0 - t) * fd + m * _schlick(base[k], ho) * (1.0 + base[k] * ms)


@njit(**HELPER)
def bsdf_eval(par, mat, base, ox, oy, oz, ix, iy, iz, out, tmp):
    """f(o, i) cos_i of material mat (base: its textured base colour (3,)) for local unit
    directions o (oz > 0) and i: writes out[:3]; returns the density with which `bsdf_sample`
    draws i (solid angle, mirror and refraction lobes left out: they never reach i by chance).
    tmp: (3,) work."""
    out[0] = out[1] = out[2] = 0.0
    if not (oz > 0.0 and iz > 0.0):
        return 0.0
    pd, ps, pm, pt, e, a2 = _lobes(par, mat, base, oz)
    p = par[mat]
    kd = (1.0 - p[METALLIC]) * (1.0 - p[TRANSMISSION]) * (1.0 - e) / PI * iz
    for k in range(3):
        out[k] = kd * base[k]
    pdf = pd * iz / PI
    if (ps + pm) > 0.0 and a2 >= DELTA_ALPHA:
        hx, hy, hz = ox + ix, oy + iy, oz + iz
        ln = math.sqrt(hx * hx + hy * hy + hz * hz)
        hx, hy, hz = hx / ln, hy / ln, hz / ln
        ho = ox * hx + oy * hy + oz * hz
        d = _ggx_d(a2, hz)
        lo, li = _ggx_lambda(a2, oz), _ggx_lambda(a2, iz)
        _reflect_f(par, mat, base, oz, ho, tmp)
        g = d / (4.0 * oz * (1.0 + lo + li))  # D G2 / (4 cos_o cos_i) x cos_i
        for k in range(3):
            out[k] += tmp[k] * g
        pdf += (ps + pm) * d / (4.0 * oz * (1.0 + lo))  # visible normals: G1(o) D / (4 cos_o)
    return pdf


@njit(**HELPER)
def bsdf_sample(par, mat, base, ox, oy, oz, entering, u0, u1, u2, out, tmp):
    """A direction i drawn from material mat seen from local o (oz > 0; entering: o is on the
    side the geometric normal faces, so refraction goes into the material). Writes out[0:3] =
    i and out[3:6] = f cos_i / density (the throughput factor); returns (density, mirror):
    mirror is True for the mirror and refraction lobes (density inf), False where the mixture
    density of `bsdf_eval` applies; density 0: the path ends."""
    pd, ps, pm, pt, e, a2 = _lobes(par, mat, base, oz)
    p = par[mat]
    if u2 < pd:  # diffuse: cosine-weighted
        dx, dy = concentric_disk(u0, u1)
        dz = math.sqrt(max(0.0, 1.0 - dx * dx - dy * dy))
        out[0], out[1], out[2] = dx, dy, dz
    elif u2 < pd + ps + pm:  # reflection, dielectric or metal
        if a2 < DELTA_ALPHA:
            out[0], out[1], out[2] = -ox, -oy, oz
            _reflect_f(par, mat, base, oz, oz, tmp)
            w = ps + pm
            for k in range(3):
                out[3 + k] = tmp[k] / w
            return math.inf, True
        hx, hy, hz = _ggx_vndf(math.sqrt(a2), ox, oy, oz, u0, u1)
        ho = ox * hx + oy * hy + oz * hz
        out[0], out[1], out[2] = 2.0 * ho * hx - ox, 2.0 * ho * hy - oy, 2.0 * ho * hz - oz
    elif pt > 0.0:  # the glass interface: Fresnel chooses reflection or refraction
        eta = p[IOR] if entering else 1.0 / p[IOR]
        fr, ct = fresnel_dielectric(oz, eta)
        tint = 1.0
        if u0 < fr:
            out[0], out[1], out[2] = -ox, -oy, oz
        else:
            out[0], out[1], out[2] = -ox / eta, -oy / eta, -ct
            tint = 0.0
        # the lobe's share of the light over the chance of choosing it (Fresnel's cancels)
        w = (1.0 - p[METALLIC]) * p[TRANSMISSION] / pt
        for k in range(3):  # Cycles tints by sqrt(base) at each interface: base through a pane
            out[3 + k] = w * (1.0 if tint > 0.0 else math.sqrt(base[k]))
        return math.inf, True
    else:
        return 0.0, False
    ix, iy, iz = out[0], out[1], out[2]
    pdf = bsdf_eval(par, mat, base, ox, oy, oz, ix, iy, iz, out[3:6], tmp)
    if not pdf > 0.0:
        return 0.0, False
    for k in range(3):
        out[3 + k] /= pdf
    return pdf, False


# ----------------------------------------------------------------------------- batches


@njit(**JIT)
def sample_many(par, mat, base, o, entering, u, dirs, weight, pdf, mirror):
    """`bsdf_sample` for rows of local o (N,3) and uniforms u (N,3) (for tests and tools):
    dirs, weight (N,3), pdf (N,), mirror (N,) bool."""
    out, tmp = np.empty(6), np.empty(3)
    for i in range(o.shape[0]):
        pdf[i], mirror[i] = bsdf_sample(par, mat, base, o[i, 0], o[i, 1], o[i, 2], entering, u[i, 0],
                                        u[i, 1], u[i, 2], out, tmp)
        for k in range(3):
            dirs[i, k] = out[k]
            weight[i, k] = out[3 + k]


@njit(**JIT)
def eval_many(par, mat, base, o, i_dirs, f, pdf):
    """`bsdf_eval` for one local o (3,) and rows of i (N,3): f cos_i (N,3), pdf (N,)."""
    out, tmp = np.empty(3), np.empty(3)
    for i in range(i_dirs.shape[0]):
        pdf[i] = bsdf_eval(par, mat, base, o[0], o[1], o[2], i_dirs[i, 0], i_dirs[i, 1], i_dirs[i, 2],
                           out, tmp)
        for k in range(3):
            f[i, k] = out[k]
