"""The AO pass (``--pass ao``, baker/integrators/ao_bake.py) against Cycles' own AO bake on the
same lightmap UVs (baker/blender/ao.py): per object and overall within 2 %."""

from __future__ import annotations

import numpy as np
import pytest

import baker

DISTANCE = 0.5


@pytest.mark.blender
@pytest.mark.cycles
def test_ao_matches_cycles_ao_bake(tmp_path):
    from conftest import CORNELL_BLEND

    from baker.blender.ao import bake_ao

    res = baker.bake(CORNELL_BLEND, out=tmp_path / "o", bake_pass="ao", ao_distance=DISTANCE,
                     samples=64, denoise=False, texels_per_unit=20, seams=False)
    assert res.manifest["pass"] == "ao" and res.manifest["ao_distance"] == DISTANCE
    ref = bake_ao(tmp_path / "o" / "lightmapped.blend",
                  [(a["width"], a["height"]) for a in res.manifest["atlases"]], distance=DISTANCE,
                  samples=64)
    for i, tx in enumerate(res.texels):
        # the texels Cycles bakes: centre inside a triangle (baker also bakes partly covered
        # ones), and written (> 0: Cycles leaves a few of those unbaked; open ones are >= 0.5)
        keep = tx.valid & tx.center_inside
        keep[keep] = ref[i].reshape(-1, 3)[tx.pixel[keep], 0] > 0
        pix = tx.pixel[keep]
        ours = res.lightmaps[i].reshape(-1, 3)[pix, 0].astype(np.float64)
        theirs = ref[i].reshape(-1, 3)[pix, 0].astype(np.float64)
        assert abs(ours.mean() / theirs.mean() - 1) < 0.02
        obj = res.scene.tri_object[tx.triangle[keep]]
        for o in np.unique(obj):
            m = obj == o
            assert abs(ours[m].mean() / theirs[m].mean() - 1) < 0.02, res.scene.objects[o].name
        assert 0 <= ours.min() and ours.max() <= 1


def test_ao_of_an_open_plane_is_one_and_a_wall_closes_half(tmp_path):
    """A plane alone sees the whole sky (AO 1); under a wide ceiling at height h the open
    fraction is the closed form (h / D)^2 for an AO distance D > h, 1 for D < h (|Z| < 4)."""
    from _meshes import quad, scene_from_parts

    floor = quad("floor", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
    ceiling = quad("ceiling", [(-20, -20, 0.3), (-20, 20, 0.3), (20, 20, 0.3), (20, -20, 0.3)])
    alone = baker.bake(scene_from_parts([floor]), write=False, bake_pass="ao", samples=16,
                       denoise=False, texels_per_unit=8, seams=False)
    tx = alone.texels[0]
    assert np.all(alone.lightmaps[0].reshape(-1, 3)[tx.pixel[tx.valid]] == 1.0)
    sc = scene_from_parts([floor, ceiling], bake=[True, False])
    # open fraction under a ceiling at h = 0.3 with AO distance D > h: the cosine-weighted
    # directions with h / cos(theta) > D, P(cos < h / D) = (h / D)^2 (the ceiling's edge at 20 m
    # adds below 3e-4)
    for dist, expect in ((0.2, 1.0), (5.0, (0.3 / 5.0) ** 2), (0.6, 0.25)):
        r = baker.bake(sc, write=False, bake_pass="ao", samples=16, ao_distance=dist, denoise=False,
                       texels_per_unit=8, seams=False)
        tx = r.texels[0]
        v = r.lightmaps[0].reshape(-1, 3)[tx.pixel[tx.valid]]
        n = v.shape[0] * 16  # Bernoulli samples (stratified: the binomial error is an upper bound)
        se = max(np.sqrt(expect * (1 - expect) / n), 1e-9)
        assert abs(v.mean() - expect) <= 4 * se + 3e-4, (dist, v.mean(), expect)
