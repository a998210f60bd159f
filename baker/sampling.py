"""Sample sequences and warps. Each warp has ``sample_x(u) -> x`` and ``x_pdf(x) -> pdf``.

Sequences: one Owen-scrambled Sobol sequence shared by all texels, decorrelated per texel by a
Cranley–Patterson rotation hashed from (seed, atlas, pixel). A texel's samples therefore depend
only on the seed, its atlas, its pixel and the sample index: never on threads, chunking or order.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

from .jit import HELPER, JIT

PI = math.pi

# ----------------------------------------------------------------------------- sequences


def _sobol_cache_dir():
    from .io import cache_root

    return cache_root() / "sobol"


@functools.lru_cache(maxsize=8)
def sobol_table(num_samples: int, dims: int, seed: int) -> np.ndarray:
    """(num_samples, dims) float64 Owen-scrambled Sobol points in [0, 1) (scipy.stats.qmc),
    kept on disk (``$BAKER_CACHE_DIR/sobol``), since importing scipy.stats alone takes 0.4 s."""
    path = _sobol_cache_dir() / f"{num_samples}x{dims}-{seed}.npy"
    try:
        pts = np.load(path, allow_pickle=False)
        if pts.shape != (num_samples, dims) or pts.dtype != np.float64:
            raise ValueError(path)
    except (OSError, ValueError):
        from scipy.stats import qmc

        m = max(0, int(np.ceil(np.log2(max(num_samples, 1)))))
        gen = qmc.Sobol(d=dims, scramble=True, seed=np.random.default_rng([seed, 0x50B0]))
        pts = np.ascontiguousarray(gen.random_base2(m)[:num_samples])
        try:
            from .io import atomic_path

            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, pts)
        except OSError:  # a read-only home: no cache, same numbers
            pass
    pts.setflags(write=False)
    return pts


def hash_uniform(keys: np.ndarray, stream: int, dims: int) -> np.ndarray:
    """(N, dims) float64 in [0, 1) from a 64-bit integer hash of ``keys`` (N,) and ``stream``.

    SplitMix64 finaliser: statistically good, stateless; compiled (`_splitmix`), the same
    numbers as `hash_uniform_numpy`.
    """
    k = np.ascontiguousarray(np.asarray(keys, np.int64)).view(np.uint64)
    out = np.empty((len(k), int(dims)))
    _splitmix(k, np.uint64(stream), out)
    return out


def hash_uniform_numpy(keys: np.ndarray, stream: int, dims: int) -> np.ndarray:
    """`hash_uniform` in numpy (the reference the tests compare the compiled one with)."""
    k = np.asarray(keys, np.uint64)[:, None]
    d = np.arange(dims, dtype=np.uint64)[None, :]
    with np.errstate(over="ignore"):
        x = (k * np.uint64(0x9E3779B97F4A7C15)
             + (d + np.uint64(stream) * np.uint64(0x100000001B3)) * np.uint64(0xBF58476D1CE4E5B9))
        x ^= x >> np.uint64(30)
        x *= np.uint64(0xBF58476D1CE4E5B9)
        x ^= x >> np.uint64(27)
        x *= np.uint64(0x94D049BB133111EB)
        x ^= x >> np.uint64(31)
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


@njit(nogil=True, cache=True)
def _splitmix(k, stream, out):
    """out[i, d] = the SplitMix64 uniform of key k[i] (uint64) in dimension d of ``stream``."""
    u = np.uint64
    add = np.empty(out.shape[1], np.uint64)
    for d in range(out.shape[1]):
        add[d] = (u(d) + stream * u(0x100000001B3)) * u(0xBF58476D1CE4E5B9)
    for i in range(k.shape[0]):
        ki = k[i] * u(0x9E3779B97F4A7C15)
        for d in range(out.shape[1]):
            x = ki + add[d]
            x ^= x >> u(30)
            x *= u(0xBF58476D1CE4E5B9)
            x ^= x >> u(27)
            x *= u(0x94D049BB133111EB)
            x ^= x >> u(31)
            out[i, d] = np.float64(np.int64(x >> u(11))) * (1.0 / 9007199254740992.0)




class TexelSampler:
    """Per-texel decorrelated QMC samples.

    keys: (N,) int64 stable identity of each texel (e.g. atlas * 2**32 + pixel)
    Dimension layout is the integrator's business; ``get`` returns (M, n) float64.
    Dimensions beyond the Sobol table fall back to hashed random numbers.
    """

    def __init__(self, keys: np.ndarray, num_samples: int, dims: int, seed: int):
        self.keys = np.asarray(keys, np.int64)
        self.dims = dims
        self.seed = int(seed)
        self.table = sobol_table(int(num_samples), int(dims), int(seed))
        self.rows: np.ndarray | None = None  # the texels whose shifts this one holds (None: all)
        self._shift: np.ndarray | None = None

    @property
    def shift(self) -> np.ndarray:
        """(R, dims) float64 Cranley-Patterson shift of each texel this sampler holds (R = N,
        or len(rows) for a `subset`), made on first use: N x dims x 8 bytes (1.1 KB a texel)
        is more than the rest of a bake keeps per texel, so batches take subsets."""
        if self._shift is None:
            keys = self.keys if self.rows is None else self.keys[self.rows]
            self._shift = hash_uniform(keys ^ np.int64(self.seed * 0x2545F491), 7, self.dims)
        return self._shift

    @shift.setter
    def shift(self, value: np.ndarray) -> None:
        self._shift = value

    def subset(self, rows: np.ndarray) -> "TexelSampler":
        """The same sampler for texels ``rows`` (sorted, unique (R,) int64) only: the same
        numbers for them, its shifts made for those R texels alone. ``get`` and ``local``
        still take texel indices of the whole set."""
        out = object.__new__(TexelSampler)
        out.keys, out.dims, out.seed, out.table = self.keys, self.dims, self.seed, self.table
        out.rows = np.asarray(rows, np.int64)
        out._shift = None if self._shift is None else self._shift[self.local(out.rows)]
        return out

    def local(self, texel: np.ndarray) -> np.ndarray:
        """(M,) int64 row of ``shift`` for each of the texels ``texel`` (M,) (indices into keys)."""
        if self.rows is None:
            return texel
        return np.searchsorted(self.rows, texel)

    def get(self, texel: np.ndarray, s: np.ndarray, d0: int, n: int) -> np.ndarray:
        """(M, n) uniforms for paths (texel[i], sample s[i]), dimensions d0 .. d0+n-1."""
        if d0 + n <= self.dims:
            u = self.table[s, d0:d0 + n] + self.shift[self.local(texel), d0:d0 + n]
            u -= np.floor(u)
            return np.minimum(u, 1.0 - 2.0 ** -53)
        mix = self.keys[texel] * np.int64(1_000_003) + np.asarray(s, np.int64)
        return hash_uniform(mix, 1000 + d0 + 977 * self.seed, n)


# ----------------------------------------------------------------------------- frames


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,3) unit normals -> tangents t, b (N,3) with (t, b, n) right-handed (Duff et al. 2017)."""
    n = np.asarray(n, np.float64)
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bb = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, bb


def to_world(local: np.ndarray, n: np.ndarray) -> np.ndarray:
    t, b = orthonormal_basis(n)
    return local[:, :1] * t + local[:, 1:2] * b + local[:, 2:3] * np.asarray(n, np.float64)


# ----------------------------------------------------------------------------- warps


def sample_concentric_disk(u: np.ndarray) -> np.ndarray:
    """(N,2) in [0,1)^2 -> (N,2) uniform on the unit disk (Shirley–Chiu)."""
    a = 2.0 * u[:, 0] - 1.0
    b = 2.0 * u[:, 1] - 1.0
    use_a = np.abs(a) > np.abs(b)
    safe_a = np.where(a == 0, 1.0, a)
    safe_b = np.where(b == 0, 1.0, b)
    r = np.where(use_a, a, b)
    phi = np.where(use_a, (np.pi / 4) * (b / safe_a), np.pi / 2 - (np.pi / 4) * (a / safe_b))
    r = np.where((a == 0) & (b == 0), 0.0, r)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def sample_cosine_hemisphere(u: np.ndarray) -> np.ndarray:
    """(N,2) -> (N,3) local directions about +Z with pdf cos(theta)/pi."""
    d = sample_concentric_disk(u)
    z = np.sqrt(np.maximum(0.0, 1.0 - (d ** 2).sum(axis=1)))
    return np.column_stack([d, z])


def cosine_hemisphere_pdf(local: np.ndarray) -> np.ndarray:
    return np.maximum(local[..., 2], 0.0) / np.pi


def sample_uniform_cone(u: np.ndarray, cos_max: np.ndarray | float) -> np.ndarray:
    """(N,2) -> (N,3) local directions uniform in the cone about +Z with cos(theta) >= cos_max;
    pdf = 1 / (2 pi (1 - cos_max))."""
    cos_max = np.broadcast_to(np.asarray(cos_max, np.float64), u[:, 0].shape)
    cos_t = 1.0 - u[:, 0] * (1.0 - cos_max)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t ** 2))
    phi = 2.0 * np.pi * u[:, 1]
    return np.column_stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t])


def uniform_cone_pdf(cos_max: np.ndarray | float) -> np.ndarray:
    return 1.0 / (2.0 * np.pi * (1.0 - np.asarray(cos_max, np.float64)))


def sample_triangle(u: np.ndarray) -> np.ndarray:
    """(N,2) -> (N,2) barycentrics (b1, b2), uniform over the triangle (Heitz's low-distortion map)."""
    u0, u1 = u[:, 0].copy(), u[:, 1].copy()
    swap = u1 > u0
    b0 = np.where(swap, u0 / 2, u0 - u1 / 2)
    b1 = np.where(swap, u1 - u0 / 2, u1 / 2)
    # (b0, b1) are weights of corners 0 and 1 of Heitz's layout; return weights of corners 1, 2
    return np.column_stack([b1, 1.0 - b0 - b1])


def sample_discrete(cdf: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse-CDF selection. cdf: (K,) increasing, last = 1. u: (N,) -> (N,) int64 in [0, K)."""
    return np.minimum(np.searchsorted(cdf, u, side="right"), len(cdf) - 1)


def sample_uniform_sphere(u: np.ndarray) -> np.ndarray:
    """(N,2) -> (N,3) uniform directions on the unit sphere; pdf 1 / (4 pi)."""
    z = 1.0 - 2.0 * u[:, 0]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def uniform_sphere_pdf() -> float:
    return 1.0 / (4.0 * np.pi)


def power_heuristic(pdf_a: np.ndarray, pdf_b: np.ndarray) -> np.ndarray:
    """MIS weight of strategy a against b (Veach's power heuristic, beta = 2)."""
    a2 = np.asarray(pdf_a, np.float64) ** 2
    b2 = np.asarray(pdf_b, np.float64) ** 2
    s = a2 + b2
    return np.where(s > 0, a2 / np.where(s > 0, s, 1.0), 0.0)


SOLID_ANGLE_MIN = 1e-4  # below this a triangle is sampled by area: Arvo's map loses precision
# ... and beyond this many times its area (squared distance to its centroid), where area
# sampling's weight varies by a few per cent over the triangle, for a fifth of the cost
SOLID_ANGLE_NEAR = 16.0


def spherical_triangle_area(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Solid angle (N,) of the triangles with corners at unit vectors a, b, c (N,3)
    (Van Oosterom & Strackee)."""
    num = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c)))
    den = 1.0 + np.einsum("ij,ij->i", a, b) + np.einsum("ij,ij->i", b, c) + np.einsum("ij,ij->i", c, a)
    return 2.0 * np.arctan2(num, den)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def sample_spherical_triangle(a: np.ndarray, b: np.ndarray, c: np.ndarray, u: np.ndarray):
    """Uniform directions inside the spherical triangle (a, b, c) of unit vectors (N,3)
    (Arvo 1995). Returns (directions (N,3), solid angle (N,)); pdf = 1 / solid angle."""
    area = spherical_triangle_area(a, b, c)
    n_ab, n_ac = _unit(np.cross(a, b)), _unit(np.cross(a, c))
    # the angle at a; the area from the (better conditioned) Van Oosterom-Strackee formula
    # rather than as alpha + beta + gamma - pi
    cos_a = np.clip(np.einsum("ij,ij->i", n_ab, n_ac), -1, 1)
    alpha = np.arccos(cos_a)
    sin_a = np.sqrt(np.maximum(0.0, 1.0 - cos_a * cos_a))
    sub = u[:, 0] * area
    s, t = np.sin(sub - alpha), np.cos(sub - alpha)
    cos_c = np.einsum("ij,ij->i", a, b)
    uu = t - cos_a
    vv = s + sin_a * cos_c
    den = (vv * s + uu * t) * sin_a
    q = np.clip(np.where(den != 0, ((vv * t - uu * s) * cos_a - vv) / np.where(den != 0, den, 1), 1.0), -1, 1)
    c_perp = _unit(c - np.einsum("ij,ij->i", c, a)[:, None] * a)
    c2 = q[:, None] * a + np.sqrt(np.maximum(0.0, 1 - q * q))[:, None] * c_perp
    z = 1.0 - u[:, 1] * (1.0 - np.einsum("ij,ij->i", c2, b))
    c2_perp = _unit(c2 - np.einsum("ij,ij->i", c2, b)[:, None] * b)
    d = z[:, None] * b + np.sqrt(np.maximum(0.0, 1 - z * z))[:, None] * c2_perp
    return _unit(d), area


# ----------------------------------------------------------------------------- compiled warps
# The kernels' scalar versions of the warps above (one point per call, inside numba loops);
# tests/test_kernels.py checks them against the numpy ones.

R2_X, R2_Y = 0.7548776662466927, 0.5698402909980532  # the R2 sequence's step (1/g, 1/g^2)


@njit(**HELPER)
def onb(nx, ny, nz):
    """Tangent and bitangent (tx, ty, tz, bx, by, bz) of unit n: as `orthonormal_basis`."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx, b, sign + ny * ny * a, -ny)


@njit(**HELPER)
def concentric_disk(u0, u1):
    """A point of the unit disk: as `sample_concentric_disk`."""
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
def uniform_cone(u0, u1, cos_max):
    """A local direction uniform in the cone cos(theta) >= cos_max: as `sample_uniform_cone`."""
    ct = 1.0 - u0 * (1.0 - cos_max)
    st = math.sqrt(max(0.0, 1.0 - ct * ct))
    phi = 2.0 * PI * u1
    return st * math.cos(phi), st * math.sin(phi), ct


@njit(**HELPER)
def local_to_world(lx, ly, lz, nx, ny, nz):
    """A local direction (z along n) in world space: as `to_world`."""
    tx, ty, tz, bx, by, bz = onb(nx, ny, nz)
    return (lx * tx + ly * bx + lz * nx, lx * ty + ly * by + lz * ny, lx * tz + ly * bz + lz * nz)


@njit(**HELPER)
def power_weight(a, b):
    """MIS weight of the strategy with density a against b: as `power_heuristic`."""
    a2 = a * a
    s = a2 + b * b
    return a2 / s if s > 0.0 else 0.0


@njit(**HELPER)
def normalize3(x, y, z):
    """(x, y, z) / |(x, y, z)| (the length floored at 1e-30)."""
    n = math.sqrt(x * x + y * y + z * z)
    n = max(n, 1e-30)
    return x / n, y / n, z / n


@njit(**HELPER)
def cross_unit(ax, ay, az, bx, by, bz):
    """The unit cross product a x b."""
    return normalize3(ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


@njit(**HELPER)
def spherical_triangle_omega(ax, ay, az, bx, by, bz, cx, cy, cz):
    """The solid angle of the spherical triangle of unit vectors a, b, c: as `spherical_triangle_area`."""
    num = abs(ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx))
    den = 1.0 + (ax * bx + ay * by + az * bz) + (bx * cx + by * cy + bz * cz) + (cx * ax + cy * ay + cz * az)
    return 2.0 * math.atan2(num, den)


@njit(**HELPER)
def spherical_triangle_dir(ax, ay, az, bx, by, bz, cx, cy, cz, area, u0, u1):
    """Arvo's map, as baker.sampling.sample_spherical_triangle (area: the triangle's solid
    angle, `spherical_triangle_omega`)."""
    nabx, naby, nabz = cross_unit(ax, ay, az, bx, by, bz)
    nacx, nacy, nacz = cross_unit(ax, ay, az, cx, cy, cz)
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
    px_, py_, pz_ = normalize3(cx - ca * ax, cy - ca * ay, cz - ca * az)
    sq = math.sqrt(max(0.0, 1.0 - q * q))
    c2x, c2y, c2z = q * ax + sq * px_, q * ay + sq * py_, q * az + sq * pz_
    z = 1.0 - u1 * (1.0 - (c2x * bx + c2y * by + c2z * bz))
    cb = c2x * bx + c2y * by + c2z * bz
    qx, qy, qz = normalize3(c2x - cb * bx, c2y - cb * by, c2z - cb * bz)
    sz = math.sqrt(max(0.0, 1.0 - z * z))
    return normalize3(z * bx + sz * qx, z * by + sz * qy, z * bz + sz * qz)


@njit(**HELPER)
def invert_cdf(cdf, lo_i, n, u):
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
