"""The radiosity transport (transport.npz): what `baker relight` needs to re-solve for new
emitter strengths without tracing a ray. Imports no Embree, xatlas or the tracer, so relight
loads only this, the solver and the writers (numba comes with `baker.post.dilate`, for the
gutters)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ...errors import InputError
from .solver import solve

TRANSPORT_FILE = "transport.npz"
TRANSPORT_FORMAT = "baker-radiosity-transport"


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
    """

    F: sp.csr_matrix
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

    @property
    def num_patches(self) -> int:
        return int(self.F.shape[0])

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
        g_src = self.direct(scales, "G")
        g_p = self.patch_mean(g_src)
        # indirect light u = g + F (rho u): bounce 1 is g, each Jacobi iteration one more
        u_p, res = solve(self.F, self.albedo, g_p, self.area, solver=self.solver,
                         bounces=self.bounces - 1, tolerance=self.tolerance)
        vals = d_src + _indirect(g_src, g_p, u_p, self.source_patch, self.patch_size)
        return vals[:len(self.texel_pixel)], res

    def valid_mask(self, atlas: int) -> np.ndarray:
        """(H, W) bool: the texels of atlas ``atlas`` that the bake wrote."""
        w, h = self.sizes[atlas]
        out = np.zeros(h * w, bool)
        out[self.texel_pixel[(self.texel_atlas == atlas) & self.texel_valid]] = True
        return out.reshape(h, w)

    def images(self, values: np.ndarray) -> list[np.ndarray]:
        """(N,3) texel values -> one dilated (H,W,3) float32 image per atlas."""
        out = []
        for a, (w, h) in enumerate(self.sizes):
            m = (self.texel_atlas == a) & self.texel_valid
            out.append(texel_image(self.texel_pixel[m], values[m], w, h, self.dilate))
        return out

    # ------------------------------------------------------------------ files

    def save(self, path) -> None:
        F = self.F.tocsr()
        np.savez(path, format=np.array(TRANSPORT_FORMAT), version=np.array(1),
                 F_data=F.data.astype(np.float32), F_indices=F.indices.astype(np.int32),
                 F_indptr=F.indptr.astype(np.int64), F_shape=np.array(F.shape, np.int64),
                 albedo=self.albedo.astype(np.float32), area=self.area.astype(np.float64),
                 D=self.D.astype(np.float32), G=self.G.astype(np.float32), source_patch=self.source_patch.astype(np.int64),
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
    def load(cls, path) -> "Transport":
        try:
            z = np.load(path, allow_pickle=False)
            if str(z["format"]) != TRANSPORT_FORMAT:
                raise ValueError("not a baker transport file")
            F = sp.csr_matrix((z["F_data"], z["F_indices"], z["F_indptr"]), shape=tuple(z["F_shape"]))
            names = [str(x) for x in z["emitter_names"]]
            kinds = [str(x) for x in z["emitter_kinds"]]
            return cls(F=F, albedo=z["albedo"], area=z["area"], D=z["D"], G=z["G"],
                       source_patch=z["source_patch"], source_area=z["source_area"],
                       texel_atlas=z["texel_atlas"], texel_pixel=z["texel_pixel"],
                       texel_valid=z["texel_valid"],
                       emitters=list(zip(names, kinds)),
                       sizes=[tuple(map(int, s)) for s in z["sizes"]], dilate=int(z["dilate"]),
                       solver=str(z["solver"]), bounces=int(z["bounces"]),
                       tolerance=float(z["tolerance"]), patch_size=int(z["patch_size"]))
        except FileNotFoundError:
            raise InputError("no radiosity transport here", subject=f'file "{path}"',
                             fix="bake with --method radiosity (under the memory limit)",
                             code="E-NO-TRANSPORT") from None
        except (KeyError, ValueError, OSError) as e:
            raise InputError(f"cannot read the transport ({e})", subject=f'file "{path}"',
                             fix="re-bake with --method radiosity", code="E-BAD-TRANSPORT") from None


def texel_image(pixel: np.ndarray, values: np.ndarray, w: int, h: int, rings: int) -> np.ndarray:
    """Scatter texel values into an (h,w,3) float32 image and dilate the gutters (as the
    path-traced bake does)."""
    from ...post import dilate  # loads numba: only where gutters are dilated

    img = np.zeros((h * w, 3), np.float32)
    img[pixel] = values
    filled = np.zeros(h * w, bool)
    filled[pixel] = True
    img, filled = img.reshape(h, w, 3), filled.reshape(h, w)
    if rings:
        img, _ = dilate(img, filled, rings)
    return img


def _indirect(g_src, g_p, u_p, source_patch, k):
    """Indirect light per source: the texel's own first indirect bounce plus the rest from its
    patch, whatever the patch size k. (Taking a k x k block's whole indirect, u_p, is k^2 times
    less noisy but measured 6-9 % bright on the Cornell box with k = 4: the block next to the
    light averages over the light's 1 cm gap.)"""
    return g_src + (u_p - g_p)[source_patch]
