"""The radiosity transport (transport.npz): what `baker relight` needs for new emitter
strengths without tracing a ray. Imports no Embree, xatlas, numba or the tracer, so relight
loads only this, the solver and the writers.

The light is linear in the emitter strengths s: the texels are t(s) = sum_e s_e X_e, X_e the
solution with emitter e alone (its direct term D_e plus its solved indirect light). A bake
stores them (format version 2): ``values``, the bake's own texel values (s = 1), and, with more
than one emitter, ``emitter_values``, each X_e (`solve_each`: with Jacobi the combined solve's
iterations and on until each emitter is within the tolerance itself), so relighting is a
weighted sum, no solve: c x values when every strength is scaled alike (bit for bit the bake
at c = 1), else sum_e s_e X_e. Both are float32 texel values, rounded as a bake rounds its
own: X_e is bit for bit what a bake of emitter e alone would give (the denoiser is not
indifferent to the last bit of its input). A transport without them (version 1) is solved
again (`texel_values`).

Cost: (E + 1) x N x 3 float32 (one emitter: N x 3, its solution is the bake's values): the
Cornell box, 1 emitter, N = 69 380 texels: +0.83 MB on 42.5 MB (+2 %); per further emitter
+0.83 MB.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...errors import InputError
from ...texels import scatter

# scipy (the form factors, the solver) loads only where a transport is solved or read whole:
# relighting a transport that sums its stored solutions needs numpy alone

TRANSPORT_FILE = "transport.npz"
TRANSPORT_FORMAT = "baker-radiosity-transport"
TRANSPORT_VERSION = 2  # 2: + values, emitter_values (relighting by sums); 1 is read, and solved


@dataclass
class Transport:
    """What relighting needs (saved as transport.npz beside the lightmaps).

    F:             (P,P) CSR float32 form factors between patches
    albedo:        (P,3) float32 patch reflectance; area: (P,) float64 patch area (m^2)
    D:             (E,S,3) float32 first-bounce term of each emitter at each source, at the
                   strengths of the bake (the world is an emitter)
    G:             (E,S,3) float32 first indirect bounce of each emitter, gathered at the
                   sources' ray hits (albedo x first bounce at the hit point)
    source_patch:  (S,) int64 patch of each source; source_area: (S,) float64 its area
    texel_atlas, texel_pixel, texel_valid: (N,) atlas, flat pixel and written-or-not (the
                   leak guard's verdict) of the N texel sources (the first N of the S
                   sources; the rest are fallback patches)
    emitters:      [(name, kind)] in D's order; sizes: atlas (width, height); dilate: rings
    solver, bounces, tolerance: how the bake solved it
    values:        (N,3) float32 the bake's texel values (all strengths 1), or None (a
                   version 1 file)
    emitter_values: (E,N,3) float32 each emitter's solved texel values alone, or None (one
                   emitter: ``values`` is its; or a version 1 file)
    F, G, D, albedo, area, source_patch and source_area are None when loaded with
    ``form_factors=False`` from a file that does not need them (`relit_values` sums the
    stored solutions).
    """

    F: object  # scipy.sparse.csr_matrix (None: see below)
    albedo: np.ndarray
    area: np.ndarray
    D: np.ndarray
    G: np.ndarray
    source_patch: np.ndarray
    source_area: np.ndarray
    texel_atlas: np.ndarray
    texel_pixel: np.ndarray
    texel_valid: np.ndarray
    emitters: list
    sizes: list
    dilate: int
    solver: str
    bounces: int
    tolerance: float
    patch_size: int = 1
    residuals: list = field(default_factory=list)
    values: np.ndarray | None = None
    emitter_values: np.ndarray | None = None

    @property
    def num_patches(self) -> int:
        return int(len(self.area))

    def solves_by_sum(self) -> bool:
        """Whether `relit_values` needs no solve for any strengths."""
        return self.values is not None and (len(self.emitters) <= 1 or self.emitter_values is not None)

    def direct(self, scales: np.ndarray | None = None, which: str = "D") -> np.ndarray:
        """(S,3) float64 sum_e s_e D_e (or G_e)."""
        s = np.ones(len(self.emitters)) if scales is None else np.asarray(scales, np.float64)
        terms = getattr(self, which)
        out = np.zeros(terms.shape[1:], np.float64)
        for e in range(len(s)):
            if s[e] != 0:
                out += s[e] * terms[e].astype(np.float64)
        return out

    def patch_mean(self, x: np.ndarray) -> np.ndarray:
        """(S,3) per source -> (P,3) area-weighted mean per patch."""
        P = self.num_patches
        w = np.bincount(self.source_patch, self.source_area, minlength=P)
        out = np.column_stack([np.bincount(self.source_patch, self.source_area * x[:, c], minlength=P)
                               for c in range(x.shape[1])])
        return out / np.where(w > 0, w, 1.0)[:, None]

    def texel_values(self, scales: np.ndarray | None = None) -> tuple[np.ndarray, list[float]]:
        """Re-solve for emitter strengths ``scales`` (E,) (1 = as baked): (N,3) texel values
        of the texel sources, and the solver's residuals."""
        d_src = self.direct(scales)
        if self.bounces <= 0:
            return d_src[:len(self.texel_pixel)], []
        from .solver import solve

        g_src = self.direct(scales, "G")
        g_p = self.patch_mean(g_src)
        # indirect light u = g + F (rho u): bounce 1 is g, each Jacobi iteration one more
        u_p, res = solve(self.F, self.albedo, g_p, self.area, solver=self.solver,
                         bounces=self.bounces - 1, tolerance=self.tolerance)
        vals = d_src + _indirect(g_src, g_p, u_p, self.source_patch, self.patch_size)
        return vals[:len(self.texel_pixel)], res

    def relit_values(self, scales: np.ndarray | None = None) -> tuple[np.ndarray, list[float]]:
        """(N,3) texel values for emitter strengths ``scales`` (E,) (1 = as baked), and the
        residuals of the solve if one was needed (none where the stored per-emitter solutions
        add up to it: see the module's docstring)."""
        E = len(self.emitters)
        s = np.ones(E) if scales is None else np.asarray(scales, np.float64)
        if not self.solves_by_sum():
            return self.texel_values(s)
        if E == 0 or np.all(s == s[0]):  # every strength alike: the bake's values, scaled
            return self.values.astype(np.float64) * (float(s[0]) if E else 1.0), []
        out = np.zeros(self.values.shape)
        for e in range(E):
            if s[e] != 0:
                out += s[e] * self.emitter_values[e].astype(np.float64)
        return out, []

    def solve_emitters(self, iterations: int = 0) -> list[int]:
        """Store each emitter's solved texel values alone (``emitter_values``, with more than
        one emitter; see `solve_each`: ``iterations``, the combined solve's, is the least each
        gets), computed as `texel_values` computes them for that emitter alone. Returns the
        iterations each got."""
        from .solver import solve_each

        E, N = len(self.emitters), len(self.texel_pixel)
        if E <= 1:
            self.emitter_values = None
            return []
        out = np.empty((E, N, 3), np.float32)
        if self.bounces <= 0:
            out[:] = self.D[:, :N]
            self.emitter_values = out
            return [0] * E
        g_src = [self.G[e].astype(np.float64) for e in range(E)]
        g_p = np.stack([self.patch_mean(g) for g in g_src])
        u_p, its = solve_each(self.F, self.albedo, g_p, self.area, solver=self.solver,
                              bounces=self.bounces - 1, tolerance=self.tolerance,
                              at_least=iterations)
        for e in range(E):
            ind = _indirect(g_src[e], g_p[e], u_p[e], self.source_patch, self.patch_size)
            out[e] = (self.D[e].astype(np.float64) + ind)[:N]
        self.emitter_values = out
        return its

    def valid_mask(self, atlas: int) -> np.ndarray:
        """(H, W) bool: the texels of atlas ``atlas`` that the bake wrote."""
        w, h = self.sizes[atlas]
        return scatter(self.texel_pixel[(self.texel_atlas == atlas) & self.texel_valid], True, w, h,
                       False, bool)

    def images(self, values: np.ndarray) -> list[np.ndarray]:
        """(N,3) texel values -> one dilated (H,W,3) float32 image per atlas."""
        from ...post import texel_image  # numpy only (numba's loop where a bake has numba loaded)

        out = []
        for a, (w, h) in enumerate(self.sizes):
            m = (self.texel_atlas == a) & self.texel_valid
            out.append(texel_image(self.texel_pixel[m], values[m], w, h, self.dilate))
        return out

    # ------------------------------------------------------------------ files

    def save(self, path) -> None:
        F = self.F.tocsr()
        extra = {}
        if self.values is not None:
            extra["values"] = np.asarray(self.values, np.float32)
        if self.emitter_values is not None:
            extra["emitter_values"] = np.asarray(self.emitter_values, np.float32)
        np.savez(path, format=np.array(TRANSPORT_FORMAT), version=np.array(TRANSPORT_VERSION), **extra,
                 F_data=F.data.astype(np.float32), F_indices=F.indices.astype(np.int32),
                 F_indptr=F.indptr.astype(np.int64), F_shape=np.array(F.shape, np.int64),
                 albedo=self.albedo.astype(np.float32), area=self.area.astype(np.float64),
                 D=self.D.astype(np.float32), G=self.G.astype(np.float32),
                 source_patch=self.source_patch.astype(np.int64),
                 source_area=self.source_area.astype(np.float64),
                 texel_atlas=self.texel_atlas.astype(np.int32),
                 texel_pixel=self.texel_pixel.astype(np.int64),
                 texel_valid=self.texel_valid.astype(bool),
                 emitter_names=np.array([e[0] for e in self.emitters], dtype=object).astype(str),
                 emitter_kinds=np.array([e[1] for e in self.emitters], dtype=object).astype(str),
                 sizes=np.array(self.sizes, np.int64).reshape(-1, 2), dilate=np.array(self.dilate),
                 solver=np.array(self.solver), bounces=np.array(self.bounces),
                 tolerance=np.array(self.tolerance), patch_size=np.array(self.patch_size))

    @classmethod
    def load(cls, path, form_factors: bool = True) -> "Transport":
        """Read transport.npz. ``form_factors=False``: leave F, G, D and the patches unread (None) where
        the file's stored solutions make any relighting a sum (F is 95 % of the file)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls._from_npz(z, form_factors)
        except FileNotFoundError:
            raise InputError("no radiosity transport here", subject=f'file "{path}"',
                             fix="bake with --method radiosity (under the memory limit)",
                             code="E-NO-TRANSPORT") from None
        except (KeyError, ValueError, OSError) as e:
            raise InputError(f"cannot read the transport ({e})", subject=f'file "{path}"',
                             fix="re-bake with --method radiosity", code="E-BAD-TRANSPORT") from None

    @classmethod
    def _from_npz(cls, z, form_factors: bool) -> "Transport":
        if str(z["format"]) != TRANSPORT_FORMAT:
            raise ValueError("not a baker transport file")
        names = [str(x) for x in z["emitter_names"]]
        kinds = [str(x) for x in z["emitter_kinds"]]
        values = z["values"] if "values" in z.files else None
        each = z["emitter_values"] if "emitter_values" in z.files else None
        by_sum = values is not None and (len(names) <= 1 or each is not None)
        D = z["D"] if form_factors or not by_sum else None
        whole = form_factors or not by_sum
        if whole:
            import scipy.sparse as sp

            F = sp.csr_matrix((z["F_data"], z["F_indices"], z["F_indptr"]), shape=tuple(z["F_shape"]))
            G = z["G"]
        else:
            F = G = None

        def part(key):  # the patches' arrays serve a solve only
            return z[key] if whole else None

        return cls(F=F, albedo=part("albedo"), area=part("area"), D=D, G=G,
                       source_patch=part("source_patch"), source_area=part("source_area"),
                       texel_atlas=z["texel_atlas"], texel_pixel=z["texel_pixel"],
                       texel_valid=z["texel_valid"],
                       emitters=list(zip(names, kinds)),
                       sizes=[tuple(map(int, s)) for s in z["sizes"]], dilate=int(z["dilate"]),
                       solver=str(z["solver"]), bounces=int(z["bounces"]),
                       tolerance=float(z["tolerance"]), patch_size=int(z["patch_size"]),
                       values=values, emitter_values=each)


def _indirect(g_src, g_p, u_p, source_patch, k):
    """Indirect light per source: the texel's own first indirect bounce plus the rest from its
    patch, whatever the patch size k. (Taking a k x k block's whole indirect, u_p, is k^2 times
    less noisy but reads 6-9 % bright on the Cornell box with k = 4: the block next to the
    light averages over the light's 1 cm gap.)"""
    return g_src + (u_p - g_p)[source_patch]
