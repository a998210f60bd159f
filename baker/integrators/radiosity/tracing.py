"""The radiosity bake: trace form factors and first-bounce terms for the texels, solve, and
keep the transport for relighting (`bake_radiosity`, the pipeline's entry point)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ...errors import Cancelled
from ...film import Film
from ...post import texel_image
from ...raster import TexelJitter
from ...sampling import TexelSampler, power_heuristic, sample_triangle
from ...scene import triangle_areas
from ...shading import interpolate, shading_normal
from ..fast_path import FastPathIntegrator
from ..path import SurfacePoints
from .emitters import build_emitters
from .settings import RadiositySettings
from .solver import _norm, _series_rest
from .transport import Transport, _indirect

DIMS = 16  # jitter (2), then at the source and at the hit: light select + uv (3), world uv (2), cosine ray (2)
RAYS_PER_CHUNK = 1 << 17
MAX_FALLBACK_ROUNDS = 8
BILINEAR = False  # bilinear hit lookup: smoother, but leaks light across sharp edges (a
# ceiling next to a light hung just under it reads +0.7 % brighter than with nearest)
NEAREST_TEXEL = 2.5  # texels: a hit pixel with no texel takes the nearest one this close
PATCH_SIZES = (1, 2, 4, 8, 16)


@dataclass
class RadiosityResult:
    values: list        # per atlas: (n_valid, 3) float32 texel values of the valid texels
    images: list        # per atlas (H,W,3) float32, dilated
    films: list         # per atlas Film of the valid texels (variance: first bounce only)
    transport: Transport | None
    stats: dict
    warnings: list
    rays: int


class RadiosityIntegrator:
    """Form factors and first-bounce terms for the texels of ``texel_sets``; with a ``farm``
    (`baker.distributed.farm.Farm`, ``--scheduler``) the first passes' chunks of sources
    (form-factor row blocks) run on the cluster's workers."""

    farm = None

    def __init__(self, scene, atlas, accel, lights, env, integ, texel_sets, settings: RadiositySettings,
                 dilate_rings: int = 4):
        self.scene, self.atlas, self.accel = scene, atlas, accel
        self.lights, self.env, self.integ = lights, env, integ
        self.cfg = settings
        self.dilate = int(dilate_rings)
        self.texel_sets = texel_sets
        self.emitters = build_emitters(scene, lights, env, integ)
        self.world = next((i for i, e in enumerate(self.emitters) if e.kind == "world"), -1)
        mats = [e for e in self.emitters if e.kind == "material"]
        self.emitter_of_material = np.full(len(scene.materials), -1, np.int64)
        for i, e in enumerate(self.emitters):
            if e.kind == "material":
                self.emitter_of_material[e.material] = i
        self.has_emissive_tris = bool(mats)
        self.emission = scene.triangle_emission().astype(np.float64)
        self.geo = accel.geo_normals.astype(np.float64)
        self.jitter = TexelJitter(scene, atlas, accel.geo_normals, accel.extent)
        self.tri_area = triangle_areas(scene.triangle_positions())
        self._texel_sources()

    # ------------------------------------------------------------------ sources and patches

    def _texel_sources(self) -> None:
        atl, row, pix, tri, area, keys, val = [], [], [], [], [], [], []
        for a, tx in enumerate(self.texel_sets):
            idx = np.arange(len(tx))
            val.append(tx.valid)
            atl.append(np.full(len(idx), a, np.int32))
            row.append(idx)
            pix.append(tx.pixel[idx])
            tri.append(tx.triangle[idx].astype(np.int64))
            ws = tx.world_size[idx].astype(np.float64)
            area.append(ws * ws * np.maximum(tx.coverage[idx].astype(np.float64), 1e-3))
            keys.append((np.int64(a) << np.int64(32)) + tx.pixel[idx].astype(np.int64))
        cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
        self.t_atlas = cat(atl, np.int32)
        self.t_row = cat(row, np.int64)
        self.t_pixel = cat(pix, np.int64)
        self.t_tri = cat(tri, np.int64)
        self.t_area = cat(area, np.float64)
        self.t_key = cat(keys, np.int64)
        self.t_valid = cat(val, bool)
        self.num_texels = len(self.t_pixel)

    def _patch_ids(self, k: int) -> np.ndarray:
        """(N,) patch of each texel source for k x k blocks (0 .. P_texel-1)."""
        if k <= 1 or self.num_texels == 0:
            return np.arange(self.num_texels, dtype=np.int64)
        w = np.array([self.texel_sets[a].width for a in range(len(self.texel_sets))], np.int64)[self.t_atlas]
        x, y = self.t_pixel % w, self.t_pixel // w
        g = self.geo[self.t_tri]
        ax = np.argmax(np.abs(g), axis=1)
        major = ax * 2 + (g[np.arange(len(g)), ax] < 0)
        key = np.column_stack([self.t_atlas, self.scene.tri_object[self.t_tri], major, y // k, x // k])
        _, inv = np.unique(key, axis=0, return_inverse=True)
        return inv.reshape(-1).astype(np.int64)

    def _lookup_tables(self, patch_of_texel: np.ndarray) -> None:
        """Per-atlas pixel -> patch tables: ``lut_exact`` (the pixel's own texel), ``lut``
        (nearest texel within NEAREST_TEXEL) and ``lut_texel`` (the same, texel index)."""
        from scipy.ndimage import distance_transform_edt

        texel_luts = []
        self.lut_offset = np.zeros(len(self.texel_sets) + 1, np.int64)
        luts, exact = [], []
        for a, tx in enumerate(self.texel_sets):
            w, h = tx.width, tx.height
            grid = np.full(h * w, -1, np.int64)
            m = self.t_atlas == a
            grid[self.t_pixel[m]] = patch_of_texel[m]
            grid = grid.reshape(h, w)
            exact.append(grid.reshape(-1).copy())
            tgrid = np.full(h * w, -1, np.int64)
            tgrid[self.t_pixel[m]] = np.flatnonzero(m)
            tgrid = tgrid.reshape(h, w)
            if (grid >= 0).any() and (grid < 0).any():
                dist, (iy, ix) = distance_transform_edt(grid < 0, return_indices=True)
                grid = np.where(dist <= NEAREST_TEXEL, grid[iy, ix], -1)
                tgrid = np.where(dist <= NEAREST_TEXEL, tgrid[iy, ix], -1)
            luts.append(grid.reshape(-1))
            texel_luts.append(tgrid.reshape(-1))
            self.lut_offset[a + 1] = self.lut_offset[a] + h * w
        self.lut = np.concatenate(luts) if luts else np.zeros(0, np.int64)
        self.lut_exact = np.concatenate(exact) if exact else np.zeros(0, np.int64)
        self.lut_texel = np.concatenate(texel_luts) if texel_luts else np.zeros(0, np.int64)
        self.sizes = [(tx.width, tx.height) for tx in self.texel_sets]

    # ------------------------------------------------------------------ memory

    def estimate_bytes(self, k: int) -> int:
        """Upper bound on the transport's memory for patch size k (before tracing)."""
        n, R, E = self.num_texels, int(self.cfg.samples), max(len(self.emitters), 1)
        P = n if k <= 1 else max(1, int(np.ceil(n / (k * k) * 1.3)))  # blocks cut by charts
        nnz = n * R if k <= 1 else P * min(R * k * k, P)
        fallback = 2 * self.scene.num_triangles * 8
        solved = (E + 1 if E > 1 else 1) * n * 3 * 4  # the stored solutions (relighting)
        return int(2 * 8 * nnz + 8 * P + E * n * 3 * 4 + n * 80 + fallback + solved)

    # ------------------------------------------------------------------ sampling

    def _source_points(self, src: np.ndarray, u: np.ndarray):
        """SurfacePoints, triangle and barycentrics at jitter u (M,2) of sources ``src``."""
        pos = np.zeros((len(src), 3))
        ns = np.zeros((len(src), 3))
        ng = np.zeros((len(src), 3))
        tri = np.zeros(len(src), np.int64)
        bary = np.zeros((len(src), 2))
        tex = src < self.num_texels
        fbk = self.fb_key[np.maximum(src - self.num_texels, 0)] if len(self.fb_key) else np.zeros(len(src), np.int64)
        back = ~tex & (fbk >= 2 * self.scene.num_triangles)  # the back of a texel
        texel = np.where(tex, src, np.where(back, fbk - 2 * self.scene.num_triangles, 0))
        if (tex | back).any():
            ii = np.flatnonzero(tex | back)
            s = texel[ii]
            for a in np.unique(self.t_atlas[s]):
                jj = ii[self.t_atlas[s] == a]
                rows = self.t_row[texel[jj]]
                tx = self.texel_sets[int(a)]
                p, n, b = self.jitter.points(tx, rows, u[jj])
                pos[jj], ns[jj], bary[jj] = p, n, b
                ng[jj] = tx.geo_normal[rows]
                tri[jj] = tx.triangle[rows]
        if back.any():
            ns[back], ng[back] = -ns[back], -ng[back]
        fb = np.flatnonzero(~tex & ~back)
        if fb.size:
            k = fbk[fb]
            t = k // 2
            side = np.where(k % 2 == 0, 1.0, -1.0)[:, None]
            b = sample_triangle(u[fb])
            tp = self.scene.triangle_positions()[t].astype(np.float64)
            pos[fb] = tp[:, 0] + b[:, :1] * (tp[:, 1] - tp[:, 0]) + b[:, 1:] * (tp[:, 2] - tp[:, 0])
            g = self.geo[t] * side
            n = shading_normal(self.scene, t, b)
            n = np.where((np.einsum("ij,ij->i", n, g) < 0)[:, None], -n, n)
            pos[fb], ns[fb], ng[fb], tri[fb], bary[fb] = pos[fb], n, g, t, b
        return SurfacePoints(pos, ns, ng), tri, bary

    def _sampler(self, keys: np.ndarray) -> TexelSampler:
        return TexelSampler(keys, int(self.cfg.samples), DIMS, int(self.cfg.seed))

    def _chunks(self, n_src: int):
        per = max(1, RAYS_PER_CHUNK // max(int(self.cfg.samples), 1))
        return [(a, min(a + per, n_src)) for a in range(0, n_src, per)]

    def _rays(self, sampler, lo, hi, src_offset=0):
        R = int(self.cfg.samples)
        local = np.repeat(np.arange(lo, hi), R)
        s = np.tile(np.arange(R), hi - lo)
        u = FastPathIntegrator._uniforms(sampler, local, s, 0, DIMS)  # compiled where it can
        return local + src_offset, u

    def _cosine(self, pts: SurfacePoints, u: np.ndarray):
        """Cosine rays at u (M,2) from ``pts``, traced: (wi, above, tri, t, bary)."""
        from ...materials import NPAR
        from ..fast_path import Bounces, bounce_rays, vertices_of

        m = len(u)
        uu = np.zeros((m, 7))
        uu[:, 5:7] = u  # the kernel reads a path vertex's bounce dimensions
        b = Bounces.empty(m, np.ones(m))
        bounce_rays(vertices_of(pts), uu, self.accel.extent, b, np.zeros((1, NPAR)))  # Lambertian points
        tri, t, hu, hv = self.accel.intersect(b.org, b.dirs)
        return b.dirs, b.above, tri.astype(np.int64), t, np.column_stack([hu, hv]).astype(np.float64)

    def _hit_patch(self, wi, tri, bary):
        """Patches that the hits (tri >= 0) land on, with weights.

        A hit on the front of a baked triangle is looked up in its atlas bilinearly, as an
        engine samples a lightmap: the (up to) four texels around it, weighted, the missing
        ones (gutters) left out; with none of the four, the nearest texel; with none within
        NEAREST_TEXEL (or on a back face, or unbaked geometry), its fallback patch.
        Returns (hit (K,), patch (K,) with -1 where the fallback patch is not made yet,
        weight (K,), fallback key (K,) = 2 * triangle + back); weights of one hit sum to 1."""
        front = np.einsum("ij,ij->i", wi, self.geo[tri]) < 0
        key = 2 * tri + (~front)
        a = self.atlas.tri_atlas[tri]
        to_fallback = ~(front & (a >= 0))
        parts = []
        bk = np.flatnonzero(~front & (a >= 0))
        if bk.size:  # the back of a baked triangle: the back of its texel
            uv = interpolate(self.atlas.uvs, tri[bk], bary[bk])
            sz = np.array(self.sizes, np.int64).reshape(-1, 2)[a[bk]]
            x = np.clip(np.floor(uv[:, 0] * sz[:, 0]).astype(np.int64), 0, sz[:, 0] - 1)
            y = np.clip(np.floor((1.0 - uv[:, 1]) * sz[:, 1]).astype(np.int64), 0, sz[:, 1] - 1)
            tex = self.lut_texel[self.lut_offset[a[bk]] + y * sz[:, 0] + x]
            key[bk] = np.where(tex >= 0, 2 * self.scene.num_triangles + tex, key[bk])
        i = np.flatnonzero(~to_fallback)
        if i.size and not BILINEAR:
            uv = interpolate(self.atlas.uvs, tri[i], bary[i])
            sz = np.array(self.sizes, np.int64).reshape(-1, 2)[a[i]]
            x = np.clip(np.floor(uv[:, 0] * sz[:, 0]).astype(np.int64), 0, sz[:, 0] - 1)
            y = np.clip(np.floor((1.0 - uv[:, 1]) * sz[:, 1]).astype(np.int64), 0, sz[:, 1] - 1)
            p = self.lut[self.lut_offset[a[i]] + y * sz[:, 0] + x]
            to_fallback[i[p < 0]] = True
            parts.append((i[p >= 0], p[p >= 0], np.ones(int((p >= 0).sum()))))
        elif i.size:
            uv = interpolate(self.atlas.uvs, tri[i], bary[i])
            sz = np.array(self.sizes, np.int64).reshape(-1, 2)[a[i]]
            W, H = sz[:, 0], sz[:, 1]
            base = self.lut_offset[a[i]]
            fx = uv[:, 0] * W - 0.5
            fy = (1.0 - uv[:, 1]) * H - 0.5
            x0, y0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
            ax, ay = fx - x0, fy - y0
            pat = np.full((i.size, 4), -1, np.int64)
            wt = np.zeros((i.size, 4))
            for c, (dx, dy) in enumerate(((0, 0), (1, 0), (0, 1), (1, 1))):
                x, y = x0 + dx, y0 + dy
                inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
                p = np.where(inside, self.lut_exact[base + np.clip(y, 0, H - 1) * W + np.clip(x, 0, W - 1)], -1)
                pat[:, c] = p
                wt[:, c] = np.where(p >= 0, (ax if dx else 1 - ax) * (ay if dy else 1 - ay), 0.0)
            tot = wt.sum(1)
            good = tot > 1e-9
            wt[good] /= tot[good, None]
            bad = np.flatnonzero(~good)
            if bad.size:
                x = np.clip(np.floor(uv[bad, 0] * W[bad]).astype(np.int64), 0, W[bad] - 1)
                y = np.clip(np.floor((1.0 - uv[bad, 1]) * H[bad]).astype(np.int64), 0, H[bad] - 1)
                p = self.lut[base[bad] + y * W[bad] + x]
                pat[bad] = -1
                wt[bad] = 0.0
                pat[bad, 0] = p
                wt[bad, 0] = (p >= 0).astype(np.float64)
                to_fallback[i[bad[p < 0]]] = True
            k_i, k_c = np.nonzero(wt > 0)
            parts.append((i[k_i], pat[k_i, k_c], wt[k_i, k_c]))
        j = np.flatnonzero(to_fallback)
        if j.size:
            parts.append((j, self.fb_patch[key[j]], np.ones(j.size)))
        if not parts:
            z = np.zeros(0, np.int64)
            return z, z, np.zeros(0), z
        hit = np.concatenate([p[0] for p in parts])
        patch = np.concatenate([p[1] for p in parts])
        weight = np.concatenate([p[2] for p in parts])
        return hit, patch, weight, key[hit]

    # ------------------------------------------------------------------ first pass

    def _first_bounce(self, pts: SurfacePoints, u_nee: np.ndarray, u_cos: np.ndarray):
        """Emission reaching ``pts`` directly, per emitter: the path tracer's first vertex
        (next-event estimation plus the cosine ray's own find, MIS-weighted).
        Returns (d_e (E,M,3), wi, above, tri, t, bary) of the cosine ray."""
        E = len(self.emitters)
        d_e = np.zeros((E, len(u_nee), 3))
        for e, em in enumerate(self.emitters):
            d_e[e] = em.integ.direct(pts, u_nee)
        wi, above, tri, t, bary = self._cosine(pts, u_cos)
        pdf_bsdf = np.maximum(np.einsum("ij,ij->i", wi, pts.normal), 0.0) / np.pi
        miss = np.flatnonzero((tri < 0) & above)
        if self.world >= 0 and miss.size:
            w = power_heuristic(pdf_bsdf[miss], self.env.pdf(wi[miss]))
            d_e[self.world, miss] += self.env.eval(wi[miss]) * w[:, None]
        hit = np.flatnonzero((tri >= 0) & above)
        if self.has_emissive_tris and hit.size:
            em_of = self.emitter_of_material[self.scene.tri_material[tri[hit]]]
            glow = (em_of >= 0) & (self.lights.entry_of_triangle[tri[hit]] >= 0)
            for e in np.unique(em_of[glow]):
                j = hit[glow & (em_of == e)]
                pl = self.emitters[e].sampler.triangle_pdf(tri[j], pts.position[j], wi[j],
                                                           t[j].astype(np.float64), pts.normal[j])
                d_e[e, j] += self.emission[tri[j]] * power_heuristic(pdf_bsdf[j], pl)[:, None]
        return d_e, wi, above, tri, t, bary

    def _hit_points(self, pts: SurfacePoints, wi, tri, t, bary) -> SurfacePoints:
        """Surface points where cosine rays from ``pts`` hit (normals facing the ray)."""
        org = self.accel.offset_origins(pts.position, pts.geo_normal, wi).astype(np.float64)
        pos = org + wi * t[:, None].astype(np.float64)
        ng = self.geo[tri]
        ng = np.where((np.einsum("ij,ij->i", ng, wi) > 0)[:, None], -ng, ng)
        ns = shading_normal(self.scene, tri, bary)
        ns = np.where((np.einsum("ij,ij->i", ns, ng) < 0)[:, None], -ns, ns)
        return SurfacePoints(pos, ns, ng)

    def _first_pass(self, src_lo, src_hi, sampler, offset, acc, record, tick, cancel):
        """Trace sources [src_lo, src_hi) (local indices into ``sampler``'s keys; global =
        local + offset): first-bounce terms into ``acc``, hit pairs into ``record``, chunk by
        chunk (`_trace_chunk`: here, or on the cluster's workers with a ``farm``; the chunks
        are reduced in their order either way, `_reduce_chunk`)."""
        chunks = [(src_lo + lo, src_lo + hi) for lo, hi in self._chunks(src_hi - src_lo)]
        if self.farm is not None:
            parts = self.farm.form_factor_rows(self, chunks, sampler, offset, cancel)
        else:
            parts = self._local_chunks(chunks, sampler, offset, cancel)
        for part in parts:
            self._reduce_chunk(part, acc, record, tick)

    def _local_chunks(self, chunks, sampler, offset, cancel):
        for lo, hi in chunks:
            if cancel is not None and cancel():
                raise Cancelled("the bake was cancelled", fix="earlier outputs are unchanged")
            yield self._trace_chunk(sampler, lo, hi, offset)

    def _trace_chunk(self, sampler, lo: int, hi: int, offset: int, first: int = 0) -> dict:
        """One chunk: sources [lo, hi) of a round (local indices; global = local + offset;
        ``sampler`` holds the round's keys from local index ``first`` on). A source's rays are
        all in its chunk, so the chunk's rows are the whole rows.

        D: the first bounce at the source. G: the first *indirect* bounce, gathered exactly:
        albedo x first bounce at each cosine ray's hit point (not the hit patch's average,
        which is wrong where the irradiance changes by orders of magnitude inside a texel,
        e.g. a ceiling next to a light). Bounces beyond it come from the patches.
        Returns {"row": first global source, "n": hi - lo, "alb", "sum", "sq": (n,3) float64
        per-source sums, "D", "G": (E,n,3) float64 (G None without bounces), "hits": (source,
        patch, weight, fallback key) of the hits (`_hit_patch`) or None, "rays": sources' rays}."""
        E = len(self.emitters)
        gather = int(self.cfg.bounces) > 0
        local, u = self._rays(sampler, lo - first, hi - first)
        local = local + first
        src = local + offset
        pts, stri, sbary = self._source_points(src, u[:, 0:2])
        row = src - (offset + lo)
        alb = self.integ.albedo(stri, sbary)
        d_e, wi, above, tri, t, bary = self._first_bounce(pts, u[:, 2:7], u[:, 7:9])
        hit = np.flatnonzero((tri >= 0) & above)
        g_e = np.zeros_like(d_e)
        if gather and hit.size:
            hp = self._hit_points(SurfacePoints(pts.position[hit], pts.normal[hit],
                                                pts.geo_normal[hit]), wi[hit], tri[hit],
                                  t[hit], bary[hit])
            d2, *_ = self._first_bounce(hp, u[hit, 9:14], u[hit, 14:16])
            g_e[:, hit] = d2 * self.integ.albedo(tri[hit], bary[hit])[None]
        per_ray = d_e.sum(axis=0) + g_e.sum(axis=0)
        n = hi - lo
        part = {"row": offset + lo, "n": n, "alb": np.zeros((n, 3)), "sum": np.zeros((n, 3)),
                "sq": np.zeros((n, 3)), "D": np.zeros((E, n, 3)), "G": np.zeros((E, n, 3)) if gather else None,
                "hits": None, "rays": len(src)}
        for c in range(3):  # bincount sums each row's rays in order: the rows as one pass over all
            part["alb"][:, c] = np.bincount(row, alb[:, c], minlength=n)
            part["sum"][:, c] = np.bincount(row, per_ray[:, c], minlength=n)
            part["sq"][:, c] = np.bincount(row, per_ray[:, c] ** 2, minlength=n)
            for e in range(E):
                part["D"][e, :, c] = np.bincount(row, d_e[e, :, c], minlength=n)
                if gather:
                    part["G"][e, :, c] = np.bincount(row, g_e[e, :, c], minlength=n)
        if hit.size:
            h, patch, weight, key = self._hit_patch(wi[hit], tri[hit], bary[hit])
            part["hits"] = (src[hit[h]], patch, weight, key)
        return part

    @staticmethod
    def _reduce_chunk(part: dict, acc: dict, record, tick) -> None:
        """A chunk's rows into ``acc`` (zero there before: 0 + x == x) and its hits into
        ``record``; chunks reduced in order give the same transport wherever they ran."""
        r0 = part["row"] - acc["base"]
        r1 = r0 + part["n"]
        for name in ("alb", "sum", "sq"):
            acc[name][r0:r1] += part[name]
        acc["D"][:, r0:r1] += part["D"]
        if part["G"] is not None:
            acc["G"][:, r0:r1] += part["G"]
        if part["hits"] is not None:
            record(*part["hits"])
        tick(part["rays"])

    # ------------------------------------------------------------------ driver

    def run(self, progress: Callable[[str, float], None] | None = None,
            cancel: Callable[[], bool] | None = None) -> RadiosityResult:
        t0 = time.perf_counter()
        cfg = self.cfg
        say = progress or (lambda stage, frac: None)
        warnings: list[str] = []
        R, E, N = int(cfg.samples), len(self.emitters), self.num_texels
        # ---- patch size from the memory estimate
        limit = float(cfg.memory_limit)
        sizes = [int(cfg.patch_size)] if cfg.patch_size else list(PATCH_SIZES)
        k = next((s for s in sizes if self.estimate_bytes(s) <= limit), None)
        matrix_free = k is None
        if matrix_free:
            k = 1
            warnings.append(
                f"radiosity: the transport would need about {self.estimate_bytes(k) / 1e9:.2f} GB "
                f"(limit {limit / 1e9:.2f} GB): matrix-free gathering (every bounce re-traces its "
                f"rays), no transport.npz, so this bake cannot be relit")
        estimate = self.estimate_bytes(k)
        self.patch_size = k  # a farm's workers build the same patches
        patch_of_texel = self._patch_ids(k)
        P_tex = int(patch_of_texel.max()) + 1 if N else 0
        self._lookup_tables(patch_of_texel)
        T = self.scene.num_triangles
        self.fb_patch = np.full(2 * T + N, -1, np.int64)
        self.fb_key = np.zeros(0, np.int64)
        # ---- accumulators (grow as fallback patches appear)
        acc = {"base": 0, "alb": np.zeros((N, 3)), "sum": np.zeros((N, 3)), "sq": np.zeros((N, 3)),
               "D": np.zeros((E, N, 3)), "G": np.zeros((E, N, 3))}
        pending_keys: list[np.ndarray] = []
        src_patch = [patch_of_texel]
        done = [0]
        expected = [N * R]

        def tick(n):
            done[0] += n
            say("bake", min(done[0] / max(expected[0], 1), 1.0))

        triplets: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (source, patch, count)
        unresolved: list[tuple[np.ndarray, np.ndarray]] = []  # (source, fallback key)

        def record(src, patch, weight, key):
            new = patch < 0
            if new.any():
                pending_keys.append(np.unique(key[new]))
                if not matrix_free:
                    unresolved.append((src[new].astype(np.int64), key[new], weight[new]))
            if matrix_free:
                return
            ok = ~new
            comb = (src[ok].astype(np.int64) << np.int64(32)) | patch[ok]
            uq, inv = np.unique(comb, return_inverse=True)
            triplets.append(((uq >> np.int64(32)).astype(np.int32),
                             (uq & np.int64(0xFFFFFFFF)).astype(np.int32),
                             np.bincount(inv.reshape(-1), weight[ok]).astype(np.float32)))

        # ---- round 0: the texels
        texel_sampler = self._sampler(self.t_key)
        self._first_pass(0, N, texel_sampler, 0, acc, record, tick, cancel)
        # ---- fallback rounds
        n_src = N
        fb_samplers = []
        for _ in range(MAX_FALLBACK_ROUNDS):
            if not pending_keys:
                break
            keys = np.unique(np.concatenate(pending_keys))
            pending_keys.clear()
            keys = keys[self.fb_patch[keys] < 0]
            if not keys.size:
                break
            first = n_src - N
            self.fb_patch[keys] = P_tex + first + np.arange(len(keys))
            self.fb_key = np.concatenate([self.fb_key, keys])
            src_patch.append(P_tex + first + np.arange(len(keys)))
            grow = len(keys)
            for name in ("alb", "sum", "sq"):
                acc[name] = np.concatenate([acc[name], np.zeros((grow, 3))])
            for name in ("D", "G"):
                acc[name] = np.concatenate([acc[name], np.zeros((E, grow, 3))], axis=1)
            expected[0] += grow * R
            fkeys = (np.int64(1) << np.int64(48)) + keys.astype(np.int64)
            smp = self._sampler(fkeys)
            fb_samplers.append((n_src, smp))
            self._first_pass(0, grow, smp, n_src, acc, record, tick, cancel)
            n_src += grow
        if pending_keys:
            left = int(np.unique(np.concatenate(pending_keys)).size)
            warnings.append(f"radiosity: {left} surface(s) still unseen after "
                            f"{MAX_FALLBACK_ROUNDS} fallback rounds: their light is dropped")
        source_patch = np.concatenate(src_patch)
        P = P_tex + (n_src - N)
        fk = self.fb_key
        source_area = np.concatenate([self.t_area, np.where(
            fk >= 2 * T, self.t_area[np.clip(fk - 2 * T, 0, max(N - 1, 0))] if N else 0.0,
            self.tri_area[np.minimum(fk // 2, T - 1)])])
        albedo_src = acc["alb"] / R
        D = (acc["D"] / R).astype(np.float32)
        G = (acc["G"] / R).astype(np.float32)
        # ---- the transport
        patch_w = np.bincount(source_patch, source_area, minlength=P)
        patch_albedo = np.column_stack([np.bincount(source_patch, source_area * albedo_src[:, c], minlength=P)
                                        for c in range(3)]) / np.where(patch_w > 0, patch_w, 1)[:, None]
        tp = Transport(F=sp.csr_matrix((P, P), dtype=np.float32), albedo=patch_albedo.astype(np.float32),
                       area=patch_w, D=D, G=G, source_patch=source_patch, source_area=source_area,
                       texel_atlas=self.t_atlas, texel_pixel=self.t_pixel, texel_valid=self.t_valid,
                       emitters=[(e.name, e.kind) for e in self.emitters], sizes=self.sizes,
                       dilate=self.dilate, solver=cfg.solver, bounces=int(cfg.bounces),
                       tolerance=float(cfg.tolerance), patch_size=k)
        say("solve", 0.0)
        t_solve = time.perf_counter()
        if not matrix_free:
            for s_, k_, w_ in unresolved:
                pcol = self.fb_patch[k_]
                ok = pcol >= 0
                triplets.append((s_[ok].astype(np.int32), pcol[ok].astype(np.int32),
                                 w_[ok].astype(np.float32)))
            unresolved.clear()
            if triplets:
                r = np.concatenate([x[0] for x in triplets])
                c = np.concatenate([x[1] for x in triplets])
                n = np.concatenate([x[2] for x in triplets])
                triplets.clear()
                wgt = n * (source_area[r] / (R * patch_w[source_patch[r]]))
                F = sp.coo_matrix((wgt, (source_patch[r], c)), shape=(P, P)).tocsr()
                F.sum_duplicates()
                tp.F = F.astype(np.float32)
                del r, c, n, wgt, F
            values, res = tp.texel_values()
            # relighting sums these, no solve: the bake's values and (E > 1) each emitter's own
            # solution (transport.py)
            tp.values = values.astype(np.float32)
            t_each = time.perf_counter()
            emitter_iterations = tp.solve_emitters(len(res))
            t_each = time.perf_counter() - t_each
            transport = tp
        else:
            values, res = self._matrix_free(tp, texel_sampler, fb_samplers, n_src, cancel)
            transport = None
            t_each, emitter_iterations = 0.0, []
        t_solve = time.perf_counter() - t_solve - t_each
        values = values.astype(np.float32)
        # ---- images and films
        images, films, per_atlas = [], [], []
        for a, tx in enumerate(self.texel_sets):
            m = (self.t_atlas == a) & self.t_valid
            v = values[m]
            per_atlas.append(v)
            images.append(texel_image(self.t_pixel[m], v, tx.width, tx.height, self.dilate))
            idx = np.flatnonzero(m)
            film = Film.zeros(len(idx))
            # first-bounce statistics, shifted by the (noise-free given F) indirect part
            shift = values[idx].astype(np.float64) - acc["sum"][idx] / R
            film.sum[:] = values[idx].astype(np.float64) * R
            film.sum_sq[:] = acc["sq"][idx] + 2 * shift * acc["sum"][idx] + R * shift ** 2
            film.count[:] = R
            films.append(film)
        nnz = int(tp.F.nnz) if not matrix_free else 0
        stats = {"radiosity": {
            "solver": cfg.solver, "patch_size": int(k), "patches": int(P), "texel_patches": int(P_tex),
            "fallback_patches": int(n_src - N), "emitters": [e.name for e in self.emitters],
            "matrix_free": bool(matrix_free), "estimated_bytes": int(estimate),
            "transport_bytes": int(nnz * 8 + (P + 1) * 8 + D.nbytes + tp.values.nbytes
                                   + (tp.emitter_values.nbytes if tp.emitter_values is not None else 0))
            if not matrix_free else 0,
            "form_factor_nonzeros": nnz, "iterations": len(res),
            "residuals": [float(f"{x:.4g}") for x in res],
            "solve_seconds": round(t_solve, 4), "emitter_iterations": emitter_iterations,
            "emitter_solve_seconds": round(t_each, 4),
            "seconds": round(time.perf_counter() - t0, 3)}}
        farm_rays = self.farm.counts["radiosity_rays"] if self.farm is not None else 0  # traced there
        return RadiosityResult(per_atlas, images, films, transport, stats, warnings,
                               int(self.accel.rays_traced) + int(farm_rays))

    # ------------------------------------------------------------------ matrix-free

    def _matrix_free(self, tp: Transport, texel_sampler, fb_samplers, n_src, cancel):
        """Jacobi gathering without F: every iteration re-traces the same rays from every
        source and gathers albedo x the last bounce of the patch each ray hits (residuals:
        the relative size of the bounce just added)."""
        R = int(self.cfg.samples)
        d_src = tp.direct()
        if self.cfg.bounces <= 0:
            return d_src[:self.num_texels], []
        g_src = tp.direct(which="G")
        g_p = tp.patch_mean(g_src)
        u_p = g_p.copy()
        step_p = g_p
        res = []
        groups = [(0, self.num_texels, texel_sampler, 0)] + [
            (0, (fb_samplers[i + 1][0] if i + 1 < len(fb_samplers) else n_src) - off, smp, off)
            for i, (off, smp) in enumerate(fb_samplers)]
        for _ in range(int(self.cfg.bounces) - 1):
            radiosity = tp.albedo.astype(np.float64) * step_p
            gathered = np.zeros((n_src, 3))
            for lo_all, hi_all, smp, off in groups:
                for lo, hi in self._chunks(hi_all - lo_all):
                    if cancel is not None and cancel():
                        raise Cancelled("the bake was cancelled", fix="earlier outputs are unchanged")
                    local, u = self._rays(smp, lo, hi)
                    src = local + off
                    pts, _, _ = self._source_points(src, u[:, 0:2])
                    wi, above, tri, t, bary = self._cosine(pts, u[:, 7:9])
                    hit = np.flatnonzero((tri >= 0) & above)
                    if not hit.size:
                        continue
                    h, patch, weight, key = self._hit_patch(wi[hit], tri[hit], bary[hit])
                    bad = patch < 0
                    patch[bad] = self.fb_patch[key[bad]]
                    ok = patch >= 0
                    s, p, w = src[hit[h[ok]]], patch[ok], weight[ok]
                    for c in range(3):
                        gathered[:, c] += np.bincount(s, radiosity[p, c] * w, minlength=n_src)
            step_p = tp.patch_mean(gathered / R)
            u_p = u_p + step_p
            res.append(_norm(step_p, tp.area) / max(_norm(u_p, tp.area), 1e-300))
            if _series_rest(res) < self.cfg.tolerance:
                break
        vals = d_src + _indirect(g_src, g_p, u_p, tp.source_patch, tp.patch_size)
        return vals[:self.num_texels], res


def bake_radiosity(scene, atlas, accel, lights, env, integ, texel_sets, cfg,
                   progress=None, cancel=None) -> RadiosityResult:
    """The pipeline's entry point (cfg: BakeSettings)."""
    settings = RadiositySettings.from_bake(cfg)
    from types import SimpleNamespace

    from ...distributed import farm_for

    r = RadiosityIntegrator(scene, atlas, accel, lights, env, integ, texel_sets, settings,
                            dilate_rings=int(cfg.dilate))
    # --scheduler: the first passes' row blocks run on the cluster (None: here)
    with farm_for(SimpleNamespace(cfg=cfg, scene=scene, atlas=atlas, lights=lights, env=env)) as farm:
        r.farm = farm
        result = r.run(progress, cancel)
        if farm is not None:
            result.stats["distributed"] = farm.stats()
    return result
