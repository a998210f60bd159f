"""baker against Cycles on the bundled Cornell box, same LightmapUV layer (slow: marked cycles).

Compared texels: valid (not buried), not moved by the leak guard, centre inside a triangle and
fully covered (what Cycles' rasteriser bakes the same way), and farther than five texel widths
from an emitter (`_cycles_ref.compared_texels` says why: there the irradiance changes by orders
of magnitude inside one texel; a quadrature of the texels 1-30 mm from the light put baker
within 1.5 % of it and Cycles at 128 spp 8 % low).
"""

import numpy as np
import pytest

pytest.importorskip("bpy")

import baker  # noqa: E402
from baker.blender.cycles import bake_diffuse  # noqa: E402

from _cycles_ref import compared_texels, per_object, texel_values  # noqa: E402
from conftest import CORNELL_BLEND  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.cycles]


@pytest.fixture(scope="module")
def direct_only(tmp_path_factory):
    out = tmp_path_factory.mktemp("cornell_direct") / "bake"
    res = baker.bake(CORNELL_BLEND, out=out, samples=64, bounces=0, seed=0)
    ref = bake_diffuse(out / "lightmapped.blend", res.atlas.sizes, direct=True, indirect=False,
                       samples=128, seed=1)
    return res, ref


def test_direct_light_matches_cycles(direct_only):
    """Issue 2: direct light within 2 % of Cycles' Diffuse Direct bake, object by object."""
    res, ref = direct_only
    stats = per_object(res, ref)
    assert len(stats) >= 7, stats
    for name, (bias, rmse, n) in stats.items():
        assert abs(bias) < 0.02, f"{name}: bias {bias:+.4f} over {n} texels (rel. RMSE {rmse:.3f})"
    tx = res.texels[0]
    ok = compared_texels(res)
    assert ok.sum() > 0.8 * len(tx)


def test_direct_light_noise_is_reasonable(direct_only):
    """The per-texel difference is the noise of two 64 / 128 spp estimates, not structure:
    the median texel differs by a few percent (an RMSE would be ruled by the few texels next
    to the light's bright patch on the ceiling)."""
    res, ref = direct_only
    tx = res.texels[0]
    ok = compared_texels(res)
    b, c = texel_values(res, ref)
    obj = res.scene.tri_object[tx.triangle]
    for i, o in enumerate(res.scene.objects):
        m = ok & (obj == i) & (c > 0)
        if m.sum() > 100:
            med = float(np.median(np.abs(b[m] / c[m] - 1)))
            assert med < 0.05, f"{o.name}: median relative difference {med:.3f}"
