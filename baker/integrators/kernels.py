"""Compiled (numba) kernels of the wavefront path tracer: one pass over all active paths per
stage, no temporaries, the GIL released so batches run on every core.

They compute exactly what the numpy reference in `path.PathIntegrator` computes (same
estimators, same sample dimensions); tests/test_kernels.py checks the two agree. The tables
they read are built once per bake by `Tables`: the light list (`LightSampler`), the world
(`Environment`) and the surface attributes (normals, materials, textures).

Stages per bounce (``u`` are the vertex's 8 uniforms: light select, light uv, world uv,
bounce uv, roulette):

1. `nee_rays`: one light sample and one world sample per path -> the shadow rays worth tracing
   (compacted) + their contributions
2. Embree ``occluded``; `nee_add` adds the unblocked contributions
3. `bounce_rays`: cosine-weighted bounce directions -> rays (on guided vertices
   `guide_bounce`: a cosine / bright-cell mixture, see `baker.integrators.guide`)
4. Embree ``intersect`` (and ``occluded`` for guided rays, then `guide_mix`: the mixture's
   density); `bounce_resolve` adds world / emission found (MIS), moves the path to the hit,
   multiplies the albedo, plays Russian roulette.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from ..lights import AREA, POINT, SPOT, SUN, TRIANGLE  # the light table's kinds
from ..sampling import SOLID_ANGLE_MIN, SOLID_ANGLE_NEAR

PI = math.pi
JIT = dict(nogil=True, cache=True, fastmath=False, error_model="numpy")
# per-vertex helpers and the stage loops (they allocate nothing: a stage's work arrays come
# from its wrapper): without numba's reference counting, since the count updates on every
# array passed to a helper cost more than most helpers' own work (a light selection is a few
# comparisons; with counting, most of its time would be the counts)
HELPER = dict(JIT, _nrt=False)


# ----------------------------------------------------------------------------- tables


def _f64(a, shape=None):
    a = np.asarray(a, np.float64)
    return np.ascontiguousarray(a.reshape(shape) if shape else a)


def _i64(a):
    return np.ascontiguousarray(np.asarray(a, np.int64))


# columns of the packed light table (one row per LightSampler entry): a few arrays, because
# every array passed to a helper is several machine words copied per call (and, with reference
# counting, a count round trip); with the sampler's thirty arrays that would cost more than
# the sampling itself
RAD, POS, AXIS, EX, EY = 0, 3, 6, 9, 12  # (3 columns each)
RADIUS, COS_HALF, SMOOTH_INV, SX, SY, AREA_, PMF, CDF, LUM, TPMF, TCDF = range(15, 26)
NF = 26
KIND, DISK, SOFT = 0, 1, 2  # integer columns
G_LOCAL, G_NA, G_TRI, G_TC, G_TR, G_TPOW = 0, 1, 2, 3, 6, 7  # the selection header
NG = 8


def _light_fields(lights) -> dict:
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
    return dict(l_f=np.ascontiguousarray(lf), l_i=np.ascontiguousarray(li), l_g=lg, l_count=int(k),
                entry_of_tri=_i64(lights.entry_of_triangle))


def _env_fields(env) -> dict:
    f = _f64
    mode = 0 if env.black else (1 if env.image is None else 2)
    if mode == 2:
        d = env.dist
        img, func, marg, cond = f(env.image), f(d.func), f(d.marginal_cdf), f(d.cond_cdf)
    else:
        img, func, marg, cond = np.zeros((1, 1, 3)), np.zeros((1, 1)), np.zeros(2), np.zeros((1, 2))
    return dict(env_mode=mode, env_color=f(env.color), env_img=img, env_func=func,
                env_marg=marg, env_cond=cond, env_to_map=f(env._to_map(np.eye(3))),
                env_from_map=f(env._from_map(np.eye(3))))


@dataclass
class Tables:
    """Flat arrays the kernels read (all float64 / int64, C-contiguous)."""

    # lights (packed: see _light_fields)
    l_f: np.ndarray
    l_i: np.ndarray
    l_g: np.ndarray
    l_count: int
    entry_of_tri: np.ndarray
    # world
    env_mode: int  # 0 black, 1 constant, 2 map
    env_color: np.ndarray
    env_img: np.ndarray  # (H,W,3)
    env_func: np.ndarray  # (H,W)
    env_marg: np.ndarray  # (H+1,)
    env_cond: np.ndarray  # (H,W+1)
    env_to_map: np.ndarray  # (3,3) X: map coordinate = d @ X (Environment._to_map)
    env_from_map: np.ndarray  # (3,3) Y: world direction = m @ Y (Environment._from_map)
    # surfaces
    geo_n: np.ndarray  # (T,3)
    corner_n: np.ndarray  # (T,3,3)
    corner_uv: np.ndarray  # (T,3,2)
    tri_mat: np.ndarray  # (T,)
    tri_emission: np.ndarray  # (T,3)
    mat_base: np.ndarray  # (M,3)
    mat_tex: np.ndarray  # (M,) texture index or -1
    tex_data: np.ndarray  # all textures, flattened
    tex_off: np.ndarray  # (K,) offsets into tex_data
    tex_h: np.ndarray
    tex_w: np.ndarray
    # ray offsets
    extent: float

    @classmethod
    def build(cls, scene, accel, lights, env) -> "Tables":
        f, i = _f64, _i64
        texs = scene.textures
        off = np.cumsum([0] + [t.size for t in texs])[:-1] if texs else np.zeros(0)
        data = np.concatenate([np.asarray(t, np.float64).ravel() for t in texs]) if texs else np.zeros(1)
        return cls(
            **_light_fields(lights), **_env_fields(env),
            geo_n=f(accel.geo_normals), corner_n=f(scene.corner_normals),
            corner_uv=f(scene.corner_uvs), tri_mat=i(scene.tri_material),
            tri_emission=f(scene.triangle_emission()),
            mat_base=f([m.base_color for m in scene.materials], (-1, 3)),
            mat_tex=i([m.base_color_texture for m in scene.materials]),
            tex_data=f(data), tex_off=i(off), tex_h=i([t.shape[0] for t in texs]),
            tex_w=i([t.shape[1] for t in texs]), extent=float(accel.extent),
        )

    def with_emitters(self, lights, env) -> "Tables":
        """These tables with other lights and world (the surfaces shared, not copied)."""
        return replace(self, **_light_fields(lights), **_env_fields(env))

    def light_args(self):
        return (self.l_f, self.l_i, self.l_g, self.l_count)

    def env_args(self):
        return (self.env_mode, self.env_color, self.env_img, self.env_func, self.env_marg,
                self.env_cond, self.env_to_map, self.env_from_map)

    def surface_args(self):
        return (self.geo_n, self.corner_n, self.corner_uv, self.tri_mat, self.tri_emission,
                self.mat_base, self.mat_tex, self.tex_data, self.tex_off, self.tex_h, self.tex_w)


# ----------------------------------------------------------------------------- small helpers


@njit(**HELPER)
def _onb(nx, ny, nz):
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx, b, sign + ny * ny * a, -ny)


@njit(**HELPER)
def _disk(u0, u1):
    a = 2.0 * u0 - 1.0
    b = 2.0 * u1 - 1.0
    if a == 0.0 and b == 0.0:
        return 0.0, 0.0
    if abs(a) > abs(b):
        r = a
        phi = (PI / 4.0) * (b / a)
    else:
        r = b
        phi = PI / 2.0 - (PI / 4.0) * (a / b)
    return r * math.cos(phi), r * math.sin(phi)


@njit(**HELPER)
def _cone(u0, u1, cos_max):
    ct = 1.0 - u0 * (1.0 - cos_max)
    st = math.sqrt(max(0.0, 1.0 - ct * ct))
    phi = 2.0 * PI * u1
    return st * math.cos(phi), st * math.sin(phi), ct


@njit(**HELPER)
def _to_world(lx, ly, lz, nx, ny, nz):
    tx, ty, tz, bx, by, bz = _onb(nx, ny, nz)
    return (lx * tx + ly * bx + lz * nx, lx * ty + ly * by + lz * ny, lx * tz + ly * bz + lz * nz)


@njit(**HELPER)
def _power(a, b):
    a2 = a * a
    s = a2 + b * b
    return a2 / s if s > 0.0 else 0.0


@njit(**HELPER)
def _smoothstep(x):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@njit(**HELPER)
def _eps(px, py, pz, extent):
    m = max(abs(np.float32(px)), abs(np.float32(py)), abs(np.float32(pz)))
    return np.float32(1e-5 * extent + 4e-6 * m + 1e-7)


@njit(**HELPER)
def _bilinear_taps(h, w, u, v):
    """The four texels and weights of a bilinear lookup at (u, v), repeat-wrapped, as
    baker.shading.bilinear: (x0, x1, y0, y1, fx, fy)."""
    x = u * w - 0.5
    y = (1.0 - v) * h - 0.5
    x0f = math.floor(x)
    y0f = math.floor(y)
    x0 = int(x0f) % w
    y0 = int(y0f) % h
    return x0, (x0 + 1) % w, y0, (y0 + 1) % h, x - x0f, y - y0f


@njit(**HELPER)
def _bilinear(data, off, h, w, u, v, out):
    """Bilinear RGB lookup in an (h, w, 3) image stored flat at data[off:]."""
    x0, x1, y0, y1, fx, fy = _bilinear_taps(h, w, u, v)
    for c in range(3):
        a = data[off + (y0 * w + x0) * 3 + c]
        b = data[off + (y0 * w + x1) * 3 + c]
        cc = data[off + (y1 * w + x0) * 3 + c]
        d = data[off + (y1 * w + x1) * 3 + c]
        out[c] = (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (cc * (1.0 - fx) + d * fx) * fy


# ----------------------------------------------------------------------------- world


@njit(**HELPER)
def _dir_to_uv(dx, dy, dz):
    u = (math.atan2(dy, dx) - PI) / (-2.0 * PI)
    v = 0.5 + math.asin(min(max(dz, -1.0), 1.0)) / PI
    return min(max(u, 0.0), 1.0), min(max(v, 0.0), 1.0)


@njit(**HELPER)
def _apply(x, dx, dy, dz):
    """Row vector d times the 3x3 matrix x."""
    return (dx * x[0, 0] + dy * x[1, 0] + dz * x[2, 0],
            dx * x[0, 1] + dy * x[1, 1] + dz * x[2, 1],
            dx * x[0, 2] + dy * x[1, 2] + dz * x[2, 2])


@njit(**HELPER)
def _env_lookup(mode, color, img, u, v, out):
    """out[:3] = the world's radiance at map coordinates (u, v): bilinear, as Environment.eval."""
    if mode == 1:
        out[0], out[1], out[2] = color[0], color[1], color[2]
        return
    x0, x1, y0, y1, fx, fy = _bilinear_taps(img.shape[0], img.shape[1], u, v)
    for c in range(3):
        top = img[y0, x0, c] * (1.0 - fx) + img[y0, x1, c] * fx
        bot = img[y1, x0, c] * (1.0 - fx) + img[y1, x1, c] * fx
        out[c] = top * (1.0 - fy) + bot * fy


@njit(**HELPER)
def _env_map_pdf(func, u, v, lz):
    """Solid-angle density of `_env_sample` at map coordinates (u, v), lz = sin(elevation)."""
    st = math.sqrt(max(0.0, 1.0 - lz * lz))
    if st <= 0.0:
        return 0.0
    h, w = func.shape[0], func.shape[1]
    col = min(max(int(u * w), 0), w - 1)
    row = min(max(int((1.0 - v) * h), 0), h - 1)
    return func[row, col] / (2.0 * PI * PI * max(st, 1e-12))


@njit(**HELPER)
def _env_eval_pdf(mode, color, img, func, to_map, dx, dy, dz, out):
    """out[:3] = the world's radiance in direction d (mode 1 or 2); returns the density
    `_env_sample` draws d with: Environment.eval and .pdf, the map lookup done once."""
    if mode == 1:
        _env_lookup(mode, color, img, 0.0, 0.0, out)
        return 1.0 / (4.0 * PI)
    lx, ly, lz = _apply(to_map, dx, dy, dz)
    u, v = _dir_to_uv(lx, ly, lz)
    _env_lookup(mode, color, img, u, v, out)
    return _env_map_pdf(func, u, v, lz)


@njit(**HELPER)
def _invert(cdf, lo_i, n, u):
    """Bin k in [0, n) of cdf[lo_i : lo_i + n + 1] containing u, and the offset in the bin."""
    lo, hi = 0, n  # search the last k with cdf[k] <= u
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if cdf[lo_i + mid] <= u:
            lo = mid
        else:
            hi = mid
    k = lo
    a = cdf[lo_i + k]
    b = cdf[lo_i + k + 1]
    off = (u - a) / (b - a) if b > a else 0.5
    return k, min(max(off, 0.0), 1.0 - 1e-12)


@njit(**HELPER)
def _env_sample(mode, func, marg, cond, from_map, u0, u1):
    """-> (dx, dy, dz, pdf, u, v): the direction, its density and (maps) its map coordinates."""
    if mode == 1:
        z = 1.0 - 2.0 * u0
        r = math.sqrt(max(0.0, 1.0 - z * z))
        phi = 2.0 * PI * u1
        return r * math.cos(phi), r * math.sin(phi), z, 1.0 / (4.0 * PI), 0.0, 0.0
    h, w = func.shape[0], func.shape[1]
    row, fy = _invert(marg, 0, h, u1)
    condrow = cond[row]
    col, fx = _invert(condrow, 0, w, u0)
    u = (col + fx) / w
    v = 1.0 - (row + fy) / h
    phi = PI - 2.0 * PI * u
    elev = (v - 0.5) * PI
    c = math.cos(elev)
    lx, ly, lz = c * math.cos(phi), c * math.sin(phi), math.sin(elev)
    st = math.sqrt(max(0.0, 1.0 - lz * lz))
    pdf = func[row, col] / (2.0 * PI * PI * max(st, 1e-12)) if st > 0.0 else 0.0
    dx, dy, dz = _apply(from_map, lx, ly, lz)
    return dx, dy, dz, pdf, u, v


# ----------------------------------------------------------------------------- lights


@njit(**HELPER)
def _near(e, px, py, pz, lf):
    """Emissive-triangle entry e is near p: a candidate for solid-angle sampling (lights.py
    _by_angle)."""
    cx = lf[e, POS] + (lf[e, EX] + lf[e, EY]) / 3.0 - px
    cy = lf[e, POS + 1] + (lf[e, EX + 1] + lf[e, EY + 1]) / 3.0 - py
    cz = lf[e, POS + 2] + (lf[e, EX + 2] + lf[e, EY + 2]) / 3.0 - pz
    return cx * cx + cy * cy + cz * cz < SOLID_ANGLE_NEAR * lf[e, AREA_]


@njit(**HELPER)
def _norm3(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    n = max(n, 1e-30)
    return x / n, y / n, z / n


@njit(**HELPER)
def _tri_dirs(e, px, py, pz, lf):
    ax, ay, az = lf[e, POS] - px, lf[e, POS + 1] - py, lf[e, POS + 2] - pz
    bx, by, bz = ax + lf[e, EX], ay + lf[e, EX + 1], az + lf[e, EX + 2]
    cx, cy, cz = ax + lf[e, EY], ay + lf[e, EY + 1], az + lf[e, EY + 2]
    ax, ay, az = _norm3(ax, ay, az)
    bx, by, bz = _norm3(bx, by, bz)
    cx, cy, cz = _norm3(cx, cy, cz)
    return ax, ay, az, bx, by, bz, cx, cy, cz


@njit(**HELPER)
def _sph_area(ax, ay, az, bx, by, bz, cx, cy, cz):
    num = abs(ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx))
    den = 1.0 + (ax * bx + ay * by + az * bz) + (bx * cx + by * cy + bz * cz) + (cx * ax + cy * ay + cz * az)
    return 2.0 * math.atan2(num, den)


@njit(**HELPER)
def _cross_unit(ax, ay, az, bx, by, bz):
    return _norm3(ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


@njit(**HELPER)
def _sph_sample(ax, ay, az, bx, by, bz, cx, cy, cz, area, u0, u1):
    """Arvo's map, as baker.sampling.sample_spherical_triangle (area: the triangle's solid
    angle, `_sph_area`)."""
    nabx, naby, nabz = _cross_unit(ax, ay, az, bx, by, bz)
    nacx, nacy, nacz = _cross_unit(ax, ay, az, cx, cy, cz)
    cos_a = min(max(nabx * nacx + naby * nacy + nabz * nacz, -1.0), 1.0)
    alpha = math.acos(cos_a)
    sin_a = math.sqrt(max(0.0, 1.0 - cos_a * cos_a))
    sub = u0 * area
    s = math.sin(sub - alpha)
    t = math.cos(sub - alpha)
    cos_c = ax * bx + ay * by + az * bz
    uu = t - cos_a
    vv = s + sin_a * cos_c
    den = (vv * s + uu * t) * sin_a
    q = ((vv * t - uu * s) * cos_a - vv) / den if den != 0.0 else 1.0
    q = min(max(q, -1.0), 1.0)
    ca = cx * ax + cy * ay + cz * az
    px_, py_, pz_ = _norm3(cx - ca * ax, cy - ca * ay, cz - ca * az)
    sq = math.sqrt(max(0.0, 1.0 - q * q))
    c2x, c2y, c2z = q * ax + sq * px_, q * ay + sq * py_, q * az + sq * pz_
    z = 1.0 - u1 * (1.0 - (c2x * bx + c2y * by + c2z * bz))
    cb = c2x * bx + c2y * by + c2z * bz
    qx, qy, qz = _norm3(c2x - cb * bx, c2y - cb * by, c2z - cb * bz)
    sz = math.sqrt(max(0.0, 1.0 - z * z))
    return _norm3(z * bx + sz * qx, z * by + sz * qy, z * bz + sz * qz)


DEFENSIVE = 0.1  # as baker.lights.DEFENSIVE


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
def _group_probs(px, py, pz, nx, ny, nz, lf, li, lg, out):
    """out[:A+1] = LightSampler.group_probs at p with normal n."""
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
def _select(px, py, pz, nx, ny, nz, us, lf, li, lg, count, scratch):
    """LightSampler.select: (entry, its selection probability)."""
    if lg[G_LOCAL] == 0.0:
        e = _search(lf, CDF, 0, count, us)
        return e, lf[e, PMF]
    _group_probs(px, py, pz, nx, ny, nz, lf, li, lg, scratch)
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
def _light_sample(px, py, pz, nx, ny, nz, us, u0, u1, lf, li, lg, count, scratch, out):
    """One emitter sample at p (shading normal n). out[0:3] wi, out[3] dist, out[4:7] L/pdf,
    out[7] pdf (for hittable emitters), out[8] 1 if hittable, out[9] the entry chosen.
    scratch: (A+1,) work space. Mirrors LightSampler.sample."""
    e, p_sel = _select(px, py, pz, nx, ny, nz, us, lf, li, lg, count, scratch)
    _entry_sample(e, p_sel, px, py, pz, u0, u1, lf, li, out)
    out[9] = e


@njit(**HELPER)
def _entry_sample(e, p_sel, px, py, pz, u0, u1, lf, li, out):
    """A point on emitter entry e (chosen with probability p_sel) seen from p: out[0:9] as
    `_light_sample`. Mirrors LightSampler.sample_entries."""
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
            t0, t1, t2, b0, b1, b2 = _onb(ax, ay, az)
            qx, qy = _disk(u0, u1)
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
            lx, ly, lz = _cone(u0, u1, cos_max)
            wx, wy, wz = _to_world(lx, ly, lz, -ax, -ay, -az)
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
            lx, ly, lz = _cone(u0, u1, ch)
            wx, wy, wz = _to_world(lx, ly, lz, tsx, tsy, tsz)
            f = 2.0 * PI * (1.0 - ch)
    elif k == AREA:
        if li[e, DISK] != 0:
            a0, a1 = _disk(u0, u1)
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
        omega = _sph_area(ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_)
    if k == TRIANGLE and omega > SOLID_ANGLE_MIN:
        wx, wy, wz = _sph_sample(ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_, omega, u0, u1)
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
def _triangle_pdf(tri, px, py, pz, nx, ny, nz, wx, wy, wz, dist, entry_of_tri, lf, li, lg, count,
                  scratch):
    """LightSampler.triangle_pdf for one point p (normal n)."""
    e = entry_of_tri[tri]
    if e < 0:
        return 0.0
    if lg[G_LOCAL] != 0.0:
        _group_probs(px, py, pz, nx, ny, nz, lf, li, lg, scratch)
        p_sel = scratch[int(lg[G_NA])] * lf[e, TPMF]
    else:
        p_sel = lf[e, PMF]
    if _near(e, px, py, pz, lf):
        ax, ay, az, bx, by, bz, cx, cy, cz = _tri_dirs(e, px, py, pz, lf)
        omega = _sph_area(ax, ay, az, bx, by, bz, cx, cy, cz)
        if omega > SOLID_ANGLE_MIN:
            return p_sel / max(omega, 1e-300)
    cos_l = abs(lf[e, AXIS] * wx + lf[e, AXIS + 1] * wy + lf[e, AXIS + 2] * wz)
    if cos_l <= 0.0:
        return math.inf
    return p_sel / lf[e, AREA_] * dist * dist / cos_l


# ----------------------------------------------------------------------------- stages


R2_X, R2_Y = 0.7548776662466927, 0.5698402909980532  # the R2 sequence's step (1/g, 1/g^2)


@njit(**HELPER)
def _light_uv(u0, u1, j):
    """The uniforms light j is sampled with when every light is: the vertex's light pair
    (u0, u1) rotated by j + 1 steps of the R2 sequence. A rotation keeps the pair's
    stratification (each light gets the best stratified dimensions) while no two lights
    take the same point."""
    v0 = u0 + (j + 1) * R2_X
    v1 = u1 + (j + 1) * R2_Y
    return v0 - math.floor(v0), v1 - math.floor(v1)


@njit(**HELPER)
def _nee_rays(P, Ns, Ng, u, a_all, extent, alpha_v, has_lights, lf, li, lg, count, env_mode,
              env_color, env_img, env_func, env_marg, env_cond, env_to_map, env_from_map, org, dirs,
              tmax, contrib, src, ls, le, scratch):
    """Shadow rays of each path (a light, the world), only those that need tracing, in path
    order: row k of org/dirs/tmax/contrib is a ray of path src[k]. Returns the number of rows.
    alpha_v (m,): the share of each path's bounce drawn by cosine sampling (1 unless guided):
    the MIS weights use alpha * cos/pi, the bounce's density towards lights and the world,
    which the guide never picks.
    a_all > 0: each of the first a_all (analytic) lights is sampled too, light j at
    `_light_uv`(u[:, 1:3], j), and the selected sample then only counts where it chose an
    emissive triangle (what the analytic lights would have given it is theirs now)."""
    m = P.shape[0]
    k = 0
    for i in range(m):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        gx, gy, gz = Ng[i, 0], Ng[i, 1], Ng[i, 2]
        eps = _eps(px, py, pz, extent)
        alpha = alpha_v[i]
        for r in range(2 + a_all):
            if r != 1:
                if not has_lights:
                    continue
                if r == 0:
                    _light_sample(px, py, pz, nx, ny, nz, u[i, 0], u[i, 1], u[i, 2], lf, li, lg,
                                  count, scratch, ls)
                    if ls[9] < a_all:
                        continue
                else:
                    j = r - 2
                    if not lf[j, PMF] > 0.0:
                        continue
                    v0, v1 = _light_uv(u[i, 1], u[i, 2], j)
                    _entry_sample(j, 1.0, px, py, pz, v0, v1, lf, li, ls)
                wx, wy, wz, dist = ls[0], ls[1], ls[2], ls[3]
                cos = nx * wx + ny * wy + nz * wz
                if not (cos > 0.0 and gx * wx + gy * wy + gz * wz > 0.0):
                    continue
                if max(ls[4], ls[5], ls[6]) <= 0.0:
                    continue
                c = cos / PI
                w = _power(ls[7], alpha * c) if ls[8] > 0.0 else 1.0
                val0, val1, val2 = ls[4] * c * w, ls[5] * c * w, ls[6] * c * w
            else:
                if env_mode == 0:
                    continue
                wx, wy, wz, pdf, mu, mv = _env_sample(env_mode, env_func, env_marg, env_cond,
                                                      env_from_map, u[i, 3], u[i, 4])
                dist = math.inf
                cos = nx * wx + ny * wy + nz * wz
                if not (cos > 0.0 and pdf > 0.0 and gx * wx + gy * wy + gz * wz > 0.0):
                    continue
                c = cos / PI
                _env_lookup(env_mode, env_color, env_img, mu, mv, le)  # where it was sampled
                w = _power(pdf, alpha * c) * c / pdf
                val0, val1, val2 = le[0] * w, le[1] * w, le[2] * w
            side = 1.0 if gx * wx + gy * wy + gz * wz >= 0.0 else -1.0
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
def nee_rays(P, Ns, Ng, u, a_all, extent, alpha_v, has_lights, lf, li, lg, count, env_mode, env_color,
             env_img, env_func, env_marg, env_cond, env_to_map, env_from_map, org, dirs, tmax, contrib,
             src):
    """`_nee_rays` with its work arrays (which it, compiled without reference counting, cannot
    allocate). Returns the number of shadow rays."""
    ls, le, scratch = np.empty(10), np.empty(3), np.empty(int(lg[G_NA]) + 1)
    return _nee_rays(P, Ns, Ng, u, a_all, extent, alpha_v, has_lights, lf, li, lg, count, env_mode,
                     env_color, env_img, env_func, env_marg, env_cond, env_to_map, env_from_map,
                     org, dirs, tmax, contrib, src, ls, le, scratch)


@njit(**JIT)
def nee_add(radiance, beta, alive, contrib, blocked, src, count):
    """radiance[alive[src[k]]] += beta[...] * contrib[k] where shadow ray k (< count) is clear."""
    for k in range(count):
        if not blocked[k]:
            a = alive[src[k]]
            for c in range(3):
                radiance[a, c] += beta[a, c] * contrib[k, c]


@njit(**JIT)
def bounce_rays(P, Ns, Ng, u, extent, org, dirs, pdf_bsdf, above):
    m = P.shape[0]
    for i in range(m):
        dx, dy = _disk(u[i, 5], u[i, 6])
        dz = math.sqrt(max(0.0, 1.0 - dx * dx - dy * dy))
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        wx, wy, wz = _to_world(dx, dy, dz, nx, ny, nz)
        pdf_bsdf[i] = max(wx * nx + wy * ny + wz * nz, 0.0) / PI
        gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
        above[i] = gd > 0.0
        side = 1.0 if gd >= 0.0 else -1.0
        eps = _eps(P[i, 0], P[i, 1], P[i, 2], extent)
        for c in range(3):
            org[i, c] = np.float32(P[i, c] + Ng[i, c] * side * eps)
        dirs[i, 0], dirs[i, 1], dirs[i, 2] = wx, wy, wz


@njit(**HELPER)
def _bounce_resolve(alive, u, org, dirs, pdf_bsdf, above, tri, t, hu, hv, radiance, beta, scale,
                    g_scale, P, Ns, Ng, P_new, Ns_new, Ng_new, kept, depth, rr_depth, last,
                    has_emissive, entry_of_tri, lf, li, lg, count, env_mode, env_color, env_img,
                    env_func, env_to_map, geo_n, corner_n, corner_uv, tri_mat, tri_emission,
                    mat_base, mat_tex, tex_data, tex_off, tex_h, tex_w, le, alb, scratch):
    """World / emission found by the bounce (MIS), then move to the hit, albedo, roulette.
    pdf_bsdf[i]: the solid-angle density the bounce was drawn with (cos/pi, or the guide's
    mixture); scale[i]: (cos/pi) / pdf_bsdf[i], which the throughput takes with the albedo;
    g_scale[alive[i]]: the product of a path's scales so far (roulette ignores them).
    Returns the number c of paths that go on: path kept[j] (j < c) has its new vertex at
    P_new[j], Ns_new[j], Ng_new[j]."""
    m = alive.shape[0]
    n_kept = 0
    for i in range(m):
        a = alive[i]
        wx, wy, wz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        if not above[i]:
            continue
        h = tri[i]
        if h < 0:
            if env_mode != 0:
                pe = _env_eval_pdf(env_mode, env_color, env_img, env_func, env_to_map, wx, wy, wz, le)
                # scale: cos/pi over the density drawn with (1 without a guide)
                w = _power(pdf_bsdf[i], pe) * scale[i]
                for c in range(3):
                    radiance[a, c] += beta[a, c] * le[c] * w
            continue
        th = float(t[i])
        if has_emissive and entry_of_tri[h] >= 0:
            pl = _triangle_pdf(h, P[i, 0], P[i, 1], P[i, 2], Ns[i, 0], Ns[i, 1], Ns[i, 2], wx, wy,
                               wz, th, entry_of_tri, lf, li, lg, count, scratch)
            w = _power(pdf_bsdf[i], pl) * scale[i]
            for c in range(3):
                radiance[a, c] += beta[a, c] * tri_emission[h, c] * w
        if last:
            continue
        hx = float(org[i, 0]) + wx * th
        hy = float(org[i, 1]) + wy * th
        hz = float(org[i, 2]) + wz * th
        b1 = float(hu[i])
        b2 = float(hv[i])
        b0 = 1.0 - b1 - b2
        gx, gy, gz = geo_n[h, 0], geo_n[h, 1], geo_n[h, 2]
        if gx * wx + gy * wy + gz * wz > 0.0:
            gx, gy, gz = -gx, -gy, -gz
        sx_ = b0 * corner_n[h, 0, 0] + b1 * corner_n[h, 1, 0] + b2 * corner_n[h, 2, 0]
        sy_ = b0 * corner_n[h, 0, 1] + b1 * corner_n[h, 1, 1] + b2 * corner_n[h, 2, 1]
        sz_ = b0 * corner_n[h, 0, 2] + b1 * corner_n[h, 1, 2] + b2 * corner_n[h, 2, 2]
        ln = math.sqrt(sx_ * sx_ + sy_ * sy_ + sz_ * sz_)
        if ln > 0.0:
            sx_, sy_, sz_ = sx_ / ln, sy_ / ln, sz_ / ln
        if sx_ * gx + sy_ * gy + sz_ * gz < 0.0:
            sx_, sy_, sz_ = -sx_, -sy_, -sz_
        mat = tri_mat[h]
        alb[0], alb[1], alb[2] = mat_base[mat, 0], mat_base[mat, 1], mat_base[mat, 2]
        tx = mat_tex[mat]
        if tx >= 0:
            uu = b0 * corner_uv[h, 0, 0] + b1 * corner_uv[h, 1, 0] + b2 * corner_uv[h, 2, 0]
            vv = b0 * corner_uv[h, 0, 1] + b1 * corner_uv[h, 1, 1] + b2 * corner_uv[h, 2, 1]
            _bilinear(tex_data, tex_off[tx], tex_h[tx], tex_w[tx], uu, vv, le)
            for c in range(3):
                alb[c] *= le[c]
        if not scale[i] > 0.0:
            continue
        for c in range(3):
            beta[a, c] *= alb[c] * scale[i]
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
        n_kept += 1
    return n_kept


@njit(**JIT)
def bounce_resolve(alive, u, org, dirs, pdf_bsdf, above, tri, t, hu, hv, radiance, beta, scale, g_scale,
                   P, Ns, Ng, P_new, Ns_new, Ng_new, kept, depth, rr_depth, last,
                   has_emissive, entry_of_tri, lf, li, lg, count, env_mode, env_color, env_img,
                   env_func, env_to_map,
                   geo_n, corner_n, corner_uv, tri_mat, tri_emission, mat_base, mat_tex,
                   tex_data, tex_off, tex_h, tex_w):
    """`_bounce_resolve` with its work arrays. Returns the number of paths that go on."""
    le, alb, scratch = np.empty(3), np.empty(3), np.empty(int(lg[G_NA]) + 1)
    return _bounce_resolve(alive, u, org, dirs, pdf_bsdf, above, tri, t, hu, hv, radiance, beta,
                           scale, g_scale, P, Ns, Ng, P_new, Ns_new, Ng_new, kept, depth,
                           rr_depth, last, has_emissive, entry_of_tri, lf, li, lg, count,
                           env_mode, env_color, env_img, env_func, env_to_map, geo_n, corner_n,
                           corner_uv, tri_mat, tri_emission, mat_base, mat_tex, tex_data,
                           tex_off, tex_h, tex_w, le, alb, scratch)


# ----------------------------------------------------------------------------- texel points


INSET = 8.0  # as baker.accel.INSET
FOOTPRINT = 0.5  # as baker.raster.FOOTPRINT


@njit(**JIT)
def jitter_points(x, y, tri, jit, q, P, N, G, extent, pos, nrm, bary):
    """Points inside texels' footprints (x[i] + 0.5 + FOOTPRINT (jit[i,0] - 0.5), ...) in image
    coordinates, mapped into triangle tri[i] (nearest point in UV space when outside), as
    raster.sample_points does.

    q (T,3,2) image coordinates of triangle corners in this atlas; P (T,3,3) corner positions;
    N (T,3,3) corner normals; G (T,3) geometric normals (used where the normal vanishes);
    extent: the scene's size (for the inset).
    Writes pos (M,3), nrm (M,3) and bary (M,2) = (b1, b2) of the point before the inset,
    float64."""
    m = x.shape[0]
    b = np.empty(3)
    for i in range(m):
        t = tri[i]
        px = x[i] + 0.5 + FOOTPRINT * (jit[i, 0] - 0.5)
        py = y[i] + 0.5 + FOOTPRINT * (jit[i, 1] - 0.5)
        ax, ay = q[t, 0, 0], q[t, 0, 1]
        bx, by = q[t, 1, 0], q[t, 1, 1]
        cx, cy = q[t, 2, 0], q[t, 2, 1]
        area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        inside = False
        if area2 != 0.0:
            b[0] = ((cx - bx) * (py - by) - (cy - by) * (px - bx)) / area2
            b[1] = ((ax - cx) * (py - cy) - (ay - cy) * (px - cx)) / area2
            b[2] = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) / area2
            inside = b[0] >= 0.0 and b[1] >= 0.0 and b[2] >= 0.0
        if not inside:  # nearest point of the triangle: on one of its edges
            best = math.inf
            for e in range(3):
                s0, s1 = q[t, e, 0], q[t, e, 1]
                f = (e + 1) % 3
                d0, d1 = q[t, f, 0] - s0, q[t, f, 1] - s1
                L = d0 * d0 + d1 * d1
                u = ((px - s0) * d0 + (py - s1) * d1) / L if L > 0.0 else 0.0
                u = min(max(u, 0.0), 1.0)
                ex, ey = s0 + u * d0 - px, s1 + u * d1 - py
                dist = ex * ex + ey * ey
                if dist < best:
                    best = dist
                    b[0] = b[1] = b[2] = 0.0
                    b[e] = 1.0 - u
                    b[f] += u
        bary[i, 0], bary[i, 1] = b[1], b[2]
        for c in range(3):
            pos[i, c] = b[0] * P[t, 0, c] + b[1] * P[t, 1, c] + b[2] * P[t, 2, c]
            nrm[i, c] = b[0] * N[t, 0, c] + b[1] * N[t, 1, c] + b[2] * N[t, 2, c]
        # pulled a few offset epsilons towards the centroid (baker.accel.inset_points)
        vx = (P[t, 0, 0] + P[t, 1, 0] + P[t, 2, 0]) / 3.0 - pos[i, 0]
        vy = (P[t, 0, 1] + P[t, 1, 1] + P[t, 2, 1]) / 3.0 - pos[i, 1]
        vz = (P[t, 0, 2] + P[t, 1, 2] + P[t, 2, 2]) / 3.0 - pos[i, 2]
        L = math.sqrt(vx * vx + vy * vy + vz * vz)
        if L > 0.0:
            step = min(INSET * float(_eps(pos[i, 0], pos[i, 1], pos[i, 2], extent)), 0.5 * L) / L
            pos[i, 0] += vx * step
            pos[i, 1] += vy * step
            pos[i, 2] += vz * step
        ln = math.sqrt(nrm[i, 0] ** 2 + nrm[i, 1] ** 2 + nrm[i, 2] ** 2)
        for c in range(3):
            nrm[i, c] = nrm[i, c] / ln if ln > 1e-12 else G[t, c]


@njit(**JIT)
def sobol_rotated(table, shift, texel, s, d0, n, out):
    """out[i, k] = frac(table[s[i], d0+k] + shift[texel[i], d0+k]), as TexelSampler.get."""
    top = 1.0 - 2.0 ** -53
    for i in range(texel.shape[0]):
        si, ti = s[i], texel[i]
        for k in range(n):
            x = table[si, d0 + k] + shift[ti, d0 + k]
            x -= math.floor(x)
            out[i, k] = min(x, top)


# ----------------------------------------------------------------------------- guiding


@njit(**HELPER)
def _guide_pdf(o, h, b1, b2, g_base, g_w, g_h, g_q, g_jac, g_owner, g_cand, g_prob):
    """Area density (1/m^2) with which `guide_bounce` picks the point (b1, b2) of triangle h
    for a vertex on object o."""
    base = g_base[h]
    if base < 0:
        return 0.0
    b0 = 1.0 - b1 - b2
    x = b0 * g_q[h, 0, 0] + b1 * g_q[h, 1, 0] + b2 * g_q[h, 2, 0]
    y = b0 * g_q[h, 0, 1] + b1 * g_q[h, 1, 1] + b2 * g_q[h, 2, 1]
    ix, iy = int(math.floor(x)), int(math.floor(y))
    if ix < 0 or iy < 0 or ix >= g_w[h] or iy >= g_h[h]:
        return 0.0
    c = base + iy * g_w[h] + ix
    k = g_cand[c]
    if g_owner[c] != h or k < 0:
        return 0.0
    return g_prob[o, k] * g_jac[h]


@njit(**JIT)
def guide_bounce(P, Ns, Ng, obj, u, ug, extent, g_base, g_w, g_h, g_q, g_jac, g_owner, g_cand,
                 g_prob, g_cdf, g_alpha, g_tri, g_x, g_y, corner_pos, geo_n, org, dirs, pdf_cos,
                 above, tmax, g_hit, g_b1, g_b2, g_t):
    """Guided bounces from vertices on objects obj (m,): a share g_alpha[obj] of the paths
    bounce cosine-weighted (as `bounce_rays`,
    tmax = inf, g_hit = -1); the others aim at a point y of a bright cell (`_guide_pdf`):
    their ray is a shadow ray p -> y (tmax), and y (triangle g_hit, barycentrics g_b1, g_b2,
    at distance g_t along dirs) becomes the next vertex if nothing blocks it. ug: (m, 2) technique and cell uniforms;
    u[:, 5:7] place the cosine direction or the point in the cell. pdf_cos: cos/pi of the
    direction taken; above: it leaves on the geometric normal's side (False: the path ends)."""
    m = P.shape[0]
    n = g_cdf.shape[1]
    for i in range(m):
        o = obj[i]
        g_hit[i] = -1
        g_b1[i] = g_b2[i] = 0.0
        tyx = tyy = tyz = 0.0
        tmax[i] = np.float32(1e30)
        nx, ny, nz = Ns[i, 0], Ns[i, 1], Ns[i, 2]
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        if ug[i, 0] < g_alpha[o]:
            dx, dy = _disk(u[i, 5], u[i, 6])
            dz = math.sqrt(max(0.0, 1.0 - dx * dx - dy * dy))
            wx, wy, wz = _to_world(dx, dy, dz, nx, ny, nz)
        else:
            above[i] = False
            pdf_cos[i] = 0.0
            dirs[i, 0], dirs[i, 1], dirs[i, 2] = 0.0, 0.0, 1.0
            for c in range(3):
                org[i, c] = np.float32(P[i, c])
            lo, hi = 0, n
            while lo < hi:
                mid = (lo + hi) // 2
                if g_cdf[o, mid] <= ug[i, 1]:
                    lo = mid + 1
                else:
                    hi = mid
            k = min(lo, n - 1)
            h = g_tri[k]
            qx, qy = g_x[k] + u[i, 5], g_y[k] + u[i, 6]
            ax, ay = g_q[h, 0, 0], g_q[h, 0, 1]
            bx, by = g_q[h, 1, 0], g_q[h, 1, 1]
            cx, cy = g_q[h, 2, 0], g_q[h, 2, 1]
            area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            if area2 == 0.0:
                continue
            b0 = ((cx - bx) * (qy - by) - (cy - by) * (qx - bx)) / area2
            b1 = ((ax - cx) * (qy - cy) - (ay - cy) * (qx - cx)) / area2
            b2 = 1.0 - b0 - b1
            if b0 < 0.0 or b1 < 0.0 or b2 < 0.0:
                continue  # outside the cell's triangle: this path ends here
            yx = b0 * corner_pos[h, 0, 0] + b1 * corner_pos[h, 1, 0] + b2 * corner_pos[h, 2, 0]
            yy = b0 * corner_pos[h, 0, 1] + b1 * corner_pos[h, 1, 1] + b2 * corner_pos[h, 2, 1]
            yz = b0 * corner_pos[h, 0, 2] + b1 * corner_pos[h, 1, 2] + b2 * corner_pos[h, 2, 2]
            vx, vy, vz = yx - px, yy - py, yz - pz
            d = math.sqrt(vx * vx + vy * vy + vz * vz)
            if not d > 0.0:
                continue
            wx, wy, wz = vx / d, vy / d, vz / d
            gx, gy, gz = geo_n[h, 0], geo_n[h, 1], geo_n[h, 2]
            if gx * wx + gy * wy + gz * wz > 0.0:
                gx, gy, gz = -gx, -gy, -gz
            eps_y = _eps(yx, yy, yz, extent)
            g_hit[i], g_b1[i], g_b2[i] = h, b1, b2
            tmax[i] = np.float32(-1.0)  # set below once the origin is known
            tyx, tyy, tyz = yx + gx * eps_y, yy + gy * eps_y, yz + gz * eps_y
        gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
        side = 1.0 if gd >= 0.0 else -1.0
        eps = _eps(px, py, pz, extent)
        for c in range(3):
            org[i, c] = np.float32(P[i, c] + Ng[i, c] * side * eps)
        if g_hit[i] >= 0:  # aim from the offset origin at y lifted towards p
            sx_, sy_, sz_ = tyx - org[i, 0], tyy - org[i, 1], tyz - org[i, 2]
            sl = math.sqrt(sx_ * sx_ + sy_ * sy_ + sz_ * sz_)
            if not sl > 0.0:
                g_hit[i] = -1
                continue
            wx, wy, wz = sx_ / sl, sy_ / sl, sz_ / sl
            tmax[i] = np.float32(sl * (1.0 - 1e-5) - 4.0 * eps_y)
            g_t[i] = sl  # the next vertex: y, lifted by one offset towards p
            gd = Ng[i, 0] * wx + Ng[i, 1] * wy + Ng[i, 2] * wz
        pdf_cos[i] = max(wx * nx + wy * ny + wz * nz, 0.0) / PI
        above[i] = gd > 0.0 and pdf_cos[i] > 0.0
        dirs[i, 0], dirs[i, 1], dirs[i, 2] = wx, wy, wz


@njit(**JIT)
def guide_mix(obj, g_alpha, dirs, pdf_cos, above, tri, t, hu, hv, geo_n, g_base, g_w, g_h, g_q,
              g_jac, g_owner, g_cand, g_prob, pdf_mix, scale):
    """The mixture's solid-angle density of each bounce, alpha cos/pi + (1 - alpha) x the
    guide's density of the point hit (area density x t^2 / |cos|), and scale = cos/pi / it."""
    for i in range(tri.shape[0]):
        o = obj[i]
        alpha = g_alpha[o]
        p = alpha * pdf_cos[i]
        h = tri[i]
        if above[i] and h >= 0 and alpha < 1.0:
            pg = _guide_pdf(o, h, float(hu[i]), float(hv[i]), g_base, g_w, g_h, g_q, g_jac,
                            g_owner, g_cand, g_prob)
            if pg > 0.0:
                cos_y = abs(geo_n[h, 0] * dirs[i, 0] + geo_n[h, 1] * dirs[i, 1]
                            + geo_n[h, 2] * dirs[i, 2])
                th = float(t[i])
                p += (1.0 - alpha) * pg * th * th / cos_y if cos_y > 0.0 else math.inf
        pdf_mix[i] = p
        scale[i] = pdf_cos[i] / p if p > 0.0 else 0.0
