"""The light sampler (`baker.lights.LightSampler`) as the compiled kernels run it: one packed
table of every emitter entry (`LightTable`, `light_table`) and the per-point selection and
sampling that `LightSampler.select`, `.sample` and `.triangle_pdf` do for whole arrays
(tests/test_kernels.py checks the two agree entry for entry).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .jit import HELPER, i64
from .lights import AREA, DEFENSIVE, POINT, SPOT, SUN, TRIANGLE
from .sampling import (PI, R2_X, R2_Y, SOLID_ANGLE_MIN, SOLID_ANGLE_NEAR, concentric_disk, local_to_world,
                       normalize3, onb, spherical_triangle_dir, spherical_triangle_omega, uniform_cone)

# every array passed to a helper is several machine words copied per call (and, with reference
# counting, a count round trip); with the sampler's thirty arrays that would cost more than
# the sampling itself
RAD, POS, AXIS, EX, EY = 0, 3, 6, 9, 12  # (3 columns each)
RADIUS, COS_HALF, SMOOTH_INV, SX, SY, AREA_, PMF, CDF, LUM, TPMF, TCDF = range(15, 26)
NF = 26
KIND, DISK, SOFT = 0, 1, 2  # integer columns
G_LOCAL, G_NA, G_TRI, G_TC, G_TR, G_TPOW = 0, 1, 2, 3, 6, 7  # the selection header
NG = 8


def light_table(lights) -> "LightTable":
    """The packed light table of a LightSampler: l_f (K, NF) float64, l_i (K, 3) int64 and
    the selection header l_g (NG,) float64 (local selection: on, analytic count, the
    triangles' group pmf, their bounding sphere and power)."""
    k, a = lights.count, lights.num_analytic
    lf = np.zeros((max(k, 1), NF))
    li = np.zeros((max(k, 1), 3), np.int64)
    if k:
        for col, arr in ((RAD, lights.radiance), (POS, lights.pos), (AXIS, lights.axis),
                         (EX, lights.ex), (EY, lights.ey)):
            lf[:k, col:col + 3] = np.asarray(arr, np.float64).reshape(-1, 3)
        for col, arr in ((RADIUS, lights.radius), (COS_HALF, lights.cos_half),
                         (SMOOTH_INV, lights.smooth_inv), (SX, lights.size_x),
                         (SY, lights.size_y), (AREA_, lights.area), (PMF, lights.pmf),
                         (CDF, lights.cdf)):
            lf[:k, col] = arr
        lf[:a, LUM] = lights.lum
        lf[a:k, TPMF] = lights.tri_pmf
        lf[a:k, TCDF] = lights.tri_cdf
        li[:k, KIND], li[:k, DISK], li[:k, SOFT] = lights.kind, lights.disk, lights.soft
    lg = np.zeros(NG)
    lg[G_LOCAL], lg[G_NA] = float(lights.local), a
    lg[G_TRI] = lights.group_pmf[a] if len(lights.group_pmf) > a else 0.0
    lg[G_TC:G_TC + 3], lg[G_TR], lg[G_TPOW] = lights.tri_group[:3], lights.tri_group[3], lights.tri_group[4]
    return LightTable(f=np.ascontiguousarray(lf), i=np.ascontiguousarray(li), g=lg, count=int(k),
                      entry_of_tri=i64(lights.entry_of_triangle))


class LightTable(NamedTuple):
    """Every emitter entry of a LightSampler, packed (`light_table`)."""

    f: np.ndarray  # (K, NF) float64: the columns RAD .. TCDF
    i: np.ndarray  # (K, 3) int64: KIND, DISK, SOFT
    g: np.ndarray  # (NG,) float64: the selection header
    count: int  # K
    entry_of_tri: np.ndarray  # (T,) int64: the entry of each emissive triangle, else -1


@njit(**HELPER)
def _smoothstep(x):
    """As `baker.lights.smoothstep`."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@njit(**HELPER)
def _near(e, px, py, pz, lf):
    """Emissive-triangle entry e is near p: a candidate for solid-angle sampling (lights.py
    _by_angle)."""
    cx = lf[e, POS] + (lf[e, EX] + lf[e, EY]) / 3.0 - px
    cy = lf[e, POS + 1] + (lf[e, EX + 1] + lf[e, EY + 1]) / 3.0 - py
    cz = lf[e, POS + 2] + (lf[e, EX + 2] + lf[e, EY + 2]) / 3.0 - pz
    return cx * cx + cy * cy + cz * cz < SOLID_ANGLE_NEAR * lf[e, AREA_]


@njit(**HELPER)
def _tri_dirs(e, px, py, pz, lf):
    ax, ay, az = lf[e, POS] - px, lf[e, POS + 1] - py, lf[e, POS + 2] - pz
    bx, by, bz = ax + lf[e, EX], ay + lf[e, EX + 1], az + lf[e, EX + 2]
    cx, cy, cz = ax + lf[e, EY], ay + lf[e, EY + 1], az + lf[e, EY + 2]
    ax, ay, az = normalize3(ax, ay, az)
    bx, by, bz = normalize3(bx, by, bz)
    cx, cy, cz = normalize3(cx, cy, cz)
    return ax, ay, az, bx, by, bz, cx, cy, cz


@njit(**HELPER)
def _search(lf, col, lo, hi, u):
    """searchsorted(lf[lo:hi, col], u, side="right") + lo, clamped to hi - 1."""
    top = hi
    while lo < hi:
        mid = (lo + hi) // 2
        if lf[mid, col] <= u:
            lo = mid + 1
        else:
            hi = mid
    return min(lo, top - 1)


@njit(**HELPER)
def _group_probs(px, py, pz, nx, ny, nz, lt, out):
    """out[:A+1] = LightSampler.group_probs at p with normal n."""
    lf, li, lg = lt.f, lt.i, lt.g
    a = int(lg[G_NA])
    tot = 0.0
    for j in range(a):
        e = 0.0
        if lf[j, PMF] > 0.0:
            k = li[j, KIND]
            if k == SUN:
                wx, wy, wz = -lf[j, AXIS], -lf[j, AXIS + 1], -lf[j, AXIS + 2]
                margin = math.sqrt(max(0.0, 1.0 - lf[j, COS_HALF] * lf[j, COS_HALF]))
                e = lf[j, LUM]
            else:
                vx, vy, vz = lf[j, POS] - px, lf[j, POS + 1] - py, lf[j, POS + 2] - pz
                d2 = vx * vx + vy * vy + vz * vz
                d = math.sqrt(max(d2, 1e-24))
                wx, wy, wz = vx / d, vy / d, vz / d
                cos_a = -(wx * lf[j, AXIS] + wy * lf[j, AXIS + 1] + wz * lf[j, AXIS + 2])
                if k == AREA:
                    s = 0.5 * math.sqrt(lf[j, SX] * lf[j, SX] + lf[j, SY] * lf[j, SY])
                    cl = min(max(cos_a + s / d, 0.0), 1.0)
                    e = lf[j, LUM] * cl / (PI * max(d2, lf[j, AREA_] / PI))
                else:
                    s = lf[j, RADIUS]
                    e = lf[j, LUM] / (4.0 * PI * max(d2 + s * s, 1e-24))
                    if k == SPOT:
                        x = cos_a + s / d
                        si = lf[j, SMOOTH_INV]
                        if math.isinf(si):
                            e *= 1.0 if x > lf[j, COS_HALF] else 0.0
                        else:
                            e *= _smoothstep((x - lf[j, COS_HALF]) * si)
                margin = s / d
            e *= min(max(nx * wx + ny * wy + nz * wz + margin, 0.0), 1.0)
        out[j] = e
        tot += e
    e = 0.0
    if lg[G_TRI] > 0.0:
        vx, vy, vz = lg[G_TC] - px, lg[G_TC + 1] - py, lg[G_TC + 2] - pz
        e = lg[G_TPOW] / (2.0 * PI * max(vx * vx + vy * vy + vz * vz, lg[G_TR] * lg[G_TR]))
    out[a] = e
    tot += e
    ok = math.isfinite(tot) and tot > 0.0
    for j in range(a + 1):
        g = lf[j, PMF] if j < a else lg[G_TRI]
        out[j] = (1.0 - DEFENSIVE) * out[j] / tot + DEFENSIVE * g if ok else g


@njit(**HELPER)
def _select(px, py, pz, nx, ny, nz, us, lt, scratch):
    """LightSampler.select: (entry, its selection probability)."""
    lf, lg, count = lt.f, lt.g, lt.count
    if lg[G_LOCAL] == 0.0:
        e = _search(lf, CDF, 0, count, us)
        return e, lf[e, PMF]
    _group_probs(px, py, pz, nx, ny, nz, lt, scratch)
    a = int(lg[G_NA])
    acc = 0.0
    g = -1
    last = 0
    for j in range(a + 1):
        if (lf[j, PMF] if j < a else lg[G_TRI]) > 0.0:
            last = j
        if g < 0 and acc + scratch[j] > us:
            g = j
        elif g < 0:
            acc += scratch[j]
    if g < 0:
        g = last
        acc -= scratch[g]
    if g < a:
        return g, scratch[g]
    ut = min(max((us - acc) / scratch[a], 0.0), 1.0 - 1e-16)
    e = _search(lf, TCDF, a, count, ut)
    return e, scratch[a] * lf[e, TPMF]


@njit(**HELPER)
def light_sample(px, py, pz, nx, ny, nz, us, u0, u1, lt, scratch, out):
    """One emitter sample at p (shading normal n). out[0:3] wi, out[3] dist, out[4:7] L/pdf,
    out[7] pdf (for hittable emitters), out[8] 1 if hittable, out[9] the entry chosen.
    scratch: (A+1,) work space. Mirrors LightSampler.sample."""
    e, p_sel = _select(px, py, pz, nx, ny, nz, us, lt, scratch)
    entry_sample(e, p_sel, px, py, pz, u0, u1, lt, out)
    out[9] = e


@njit(**HELPER)
def entry_sample(e, p_sel, px, py, pz, u0, u1, lt, out):
    """A point on emitter entry e (chosen with probability p_sel) seen from p: out[0:9] as
    `light_sample`. Mirrors LightSampler.sample_entries."""
    lf, li = lt.f, lt.i
    k = li[e, KIND]
    wx, wy, wz, dist = 0.0, 0.0, 1.0, 0.0
    f = 0.0  # scalar factor times the radiance
    hittable = 0.0
    pdf_sa = 0.0
    omega = 0.0
    ax_ = ay_ = az_ = bx_ = by_ = bz_ = cx_ = cy_ = cz_ = 0.0
    lpx, lpy, lpz = lf[e, POS], lf[e, POS + 1], lf[e, POS + 2]
    nlx, nly, nlz = lf[e, AXIS], lf[e, AXIS + 1], lf[e, AXIS + 2]
    if k == POINT or k == SPOT:
        tx_, ty_, tz_ = px - lpx, py - lpy, pz - lpz
        d = math.sqrt(tx_ * tx_ + ty_ * ty_ + tz_ * tz_)
        ds = max(d, 1e-12)
        ax, ay, az = tx_ / ds, ty_ / ds, tz_ / ds
        r = lf[e, RADIUS]
        wx, wy, wz, dist = -ax, -ay, -az, d
        f = 1.0 / (ds * ds)
        if r > 0.0 and li[e, SOFT] != 0:
            t0, t1, t2, b0, b1, b2 = onb(ax, ay, az)
            qx, qy = concentric_disk(u0, u1)
            qx *= r
            qy *= r
            vx = lpx + qx * t0 + qy * b0 - px
            vy = lpy + qx * t1 + qy * b1 - py
            vz = lpz + qx * t2 + qy * b2 - pz
            dd = math.sqrt(vx * vx + vy * vy + vz * vz)
            dm = max(dd, 1e-12)
            wx, wy, wz = vx / dm, vy / dm, vz / dm
            cos_l = max(-(ax * wx + ay * wy + az * wz), 0.0)
            dist = dd
            f = cos_l * PI * r * r / (dm * dm)
        elif r > 0.0:
            if ds > r:
                cos_max = math.sqrt(max(0.0, 1.0 - (r / ds) ** 2))
            else:
                cos_max = -1.0
            lx, ly, lz = uniform_cone(u0, u1, cos_max)
            wx, wy, wz = local_to_world(lx, ly, lz, -ax, -ay, -az)
            disc = math.sqrt(max(0.0, r * r - ds * ds * (1.0 - lz * lz)))
            dist = ds * lz - disc if ds > r else ds * lz + disc
            f = 2.0 * PI * (1.0 - cos_max)
        if k == SPOT and not (r > 0.0 and li[e, SOFT] == 0 and d <= r):
            # the cone is evaluated on the sampled ray (light point -> p); none inside a sphere
            cos_a = -(nlx * wx + nly * wy + nlz * wz)
            ch = lf[e, COS_HALF]
            si = lf[e, SMOOTH_INV]
            if math.isinf(si):
                att = 1.0 if cos_a > ch else 0.0
            else:
                att = _smoothstep((cos_a - ch) * si)
            f *= att
    elif k == SUN:
        ch = lf[e, COS_HALF]
        tsx, tsy, tsz = -nlx, -nly, -nlz
        dist = math.inf
        if ch >= 1.0:
            wx, wy, wz = tsx, tsy, tsz
            f = 1.0
        else:
            lx, ly, lz = uniform_cone(u0, u1, ch)
            wx, wy, wz = local_to_world(lx, ly, lz, tsx, tsy, tsz)
            f = 2.0 * PI * (1.0 - ch)
    elif k == AREA:
        if li[e, DISK] != 0:
            a0, a1 = concentric_disk(u0, u1)
            a0 *= 0.5
            a1 *= 0.5
        else:
            a0, a1 = u0 - 0.5, u1 - 0.5
        a0 *= lf[e, SX]
        a1 *= lf[e, SY]
        vx = lpx + a0 * lf[e, EX] + a1 * lf[e, EY] - px
        vy = lpy + a0 * lf[e, EX + 1] + a1 * lf[e, EY + 1] - py
        vz = lpz + a0 * lf[e, EX + 2] + a1 * lf[e, EY + 2] - pz
        dd = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-12)
        wx, wy, wz, dist = vx / dd, vy / dd, vz / dd, dd
        cos_l = -(nlx * wx + nly * wy + nlz * wz)
        f = max(cos_l, 0.0) * lf[e, AREA_] / (dd * dd)
    elif _near(e, px, py, pz, lf):  # TRIANGLE: by solid angle where near and big enough, else by area
        ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_ = _tri_dirs(e, px, py, pz, lf)
        omega = spherical_triangle_omega(ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_)
    if k == TRIANGLE and omega > SOLID_ANGLE_MIN:
        wx, wy, wz = spherical_triangle_dir(ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_, omega, u0, u1)
        denom = nlx * wx + nly * wy + nlz * wz
        if denom == 0.0:
            denom = 1e-30
        tt = (nlx * (lpx - px) + nly * (lpy - py) + nlz * (lpz - pz)) / denom
        dist = max(tt, 0.0)
        f = omega if tt > 0.0 else 0.0
        hittable = 1.0
        pdf_sa = p_sel / max(omega, 1e-300)
    elif k == TRIANGLE:
        if u1 > u0:
            b0 = u0 / 2.0
            b1 = u1 - b0
        else:
            b1 = u1 / 2.0
            b0 = u0 - b1
        c1 = b1
        c2 = 1.0 - b0 - b1
        vx = lpx + c1 * lf[e, EX] + c2 * lf[e, EY] - px
        vy = lpy + c1 * lf[e, EX + 1] + c2 * lf[e, EY + 1] - py
        vz = lpz + c1 * lf[e, EX + 2] + c2 * lf[e, EY + 2] - pz
        dd = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-12)
        wx, wy, wz, dist = vx / dd, vy / dd, vz / dd, dd
        cos_l = abs(nlx * wx + nly * wy + nlz * wz)
        f = cos_l * lf[e, AREA_] / (dd * dd)
        hittable = 1.0
        pdf_sa = p_sel / lf[e, AREA_] * dd * dd / cos_l if cos_l > 0.0 else math.inf
    out[0], out[1], out[2], out[3] = wx, wy, wz, dist
    for c in range(3):
        v = lf[e, RAD + c] * f / p_sel
        out[4 + c] = v if math.isfinite(v) else 0.0
    out[7] = pdf_sa
    out[8] = hittable


@njit(**HELPER)
def triangle_pdf(tri, px, py, pz, nx, ny, nz, wx, wy, wz, dist, lt, scratch):
    """LightSampler.triangle_pdf for one point p (normal n)."""
    lf, lg = lt.f, lt.g
    e = lt.entry_of_tri[tri]
    if e < 0:
        return 0.0
    if lg[G_LOCAL] != 0.0:
        _group_probs(px, py, pz, nx, ny, nz, lt, scratch)
        p_sel = scratch[int(lg[G_NA])] * lf[e, TPMF]
    else:
        p_sel = lf[e, PMF]
    if _near(e, px, py, pz, lf):
        ax, ay, az, bx, by, bz, cx, cy, cz = _tri_dirs(e, px, py, pz, lf)
        omega = spherical_triangle_omega(ax, ay, az, bx, by, bz, cx, cy, cz)
        if omega > SOLID_ANGLE_MIN:
            return p_sel / max(omega, 1e-300)
    cos_l = abs(lf[e, AXIS] * wx + lf[e, AXIS + 1] * wy + lf[e, AXIS + 2] * wz)
    if cos_l <= 0.0:
        return math.inf
    return p_sel / lf[e, AREA_] * dist * dist / cos_l


@njit(**HELPER)
def light_uv(u0, u1, j):
    """The uniforms light j is sampled with when every light is: the vertex's light pair
    (u0, u1) rotated by j + 1 steps of the R2 sequence. A rotation keeps the pair's
    stratification (each light gets the best stratified dimensions) while no two lights
    take the same point."""
    v0 = u0 + (j + 1) * R2_X
    v1 = u1 + (j + 1) * R2_Y
    return v0 - math.floor(v0), v1 - math.floor(v1)
