"""Photons through cut-outs: a photon crosses a partly transparent surface unscattered with
probability 1 - alpha there, as the path tracer's rays and shadow rays do."""

import numpy as np

import baker
from baker.scene import Light, Material, from_objects

from _scenes import mat4, quad

ALPHA = 0.3
SUN = 2.0  # W/m^2


def _sheet_scene():
    """A black 1 x 1 m sheet of alpha 0.3, 0.5 m over a grey floor, under a sun at normal
    incidence: the floor under it gets (1 - alpha) S / pi (the sheet reflects nothing)."""
    mats = [Material("grey", (0.8, 0.8, 0.8)), Material("sheet", (0.0, 0.0, 0.0), alpha=ALPHA)]
    return from_objects([quad("floor", (0, 0, 0), 1.0), quad("sheet", (0, 0, 0.5), 0.5, material=1)], mats,
                        lights=(Light("sun", "SUN", (1, 1, 1), SUN, mat4([0, 0, 3])),))


def test_photons_cross_cut_outs_as_the_path_tracer_does():
    """Light tracing and the path tracer against the closed form under the sheet: the mean of
    the texels well inside it at |Z| < 4 (two-sided, ~6e-5 each), standard error below 2 % of
    the value (power: alpha ignored by the photons would be -100 %, alpha taken twice -30 %,
    Z > 15). The path tracer's estimate is exact here (a delta light, a black sheet)."""
    sc = _sheet_scene()
    kw = dict(write=False, bounces=1, texels_per_unit=16, denoise=False, seed=5)
    want = (1.0 - ALPHA) * SUN / np.pi
    for method, samples in (("path", 4), ("light", 256)):
        r = baker.bake(sc, method=method, samples=samples, **kw)
        tx = r.texels[0]
        v = tx.valid
        pos = tx.position[v]
        under = ((sc.tri_object[tx.triangle[v]] == 0) & (tx.coverage[v] > 0.999)
                 & (np.abs(pos[:, 0]) < 0.4) & (np.abs(pos[:, 1]) < 0.4))
        f = r.films[0]
        x = f.mean()[under, 0].mean()
        se = np.sqrt(f.variance_of_mean()[under, 0].sum()) / under.sum()
        assert under.sum() > 30 and se < 0.02 * want, (method, under.sum(), se)
        assert abs(x - want) < 4 * se + 1e-9, f"{method}: {x:.5f} vs {want:.5f} +- {se:.5f}"
