"""The denoiser (baker/denoise.py): OIDN's lightmap filter, the raw texels it must not move,
the chart energy it must not lose, and its place in the bake's outputs."""

import numpy as np
import pytest
import baker
from baker.pipeline import BakeSettings
from baker.denoise import blend_by_error, chart_labels, denoise_atlas, keep_significant, restore_energy
from baker.io import read_exr

from _scenes import mat4
from test_pipeline import point_over_plane


def _two_charts(h=64, w=96):
    """(H,W) bool: two rectangles ("charts") with a 3-texel gutter round them."""
    filled = np.zeros((h, w), bool)
    filled[3:61, 3:45] = True
    filled[3:61, 50:93] = True
    return filled


def _truth(filled):
    h, w = filled.shape
    y, x = np.mgrid[0:h, 0:w]
    left = 0.4 + 0.6 * np.exp(-((x - 20) ** 2 + (y - 30) ** 2) / 300.0)  # a soft bright spot
    right = 2.0 + 0.02 * x  # a ramp
    t = np.where(x < 47, left, right)
    t = np.stack([t, 0.8 * t, 0.6 * t], -1)
    return np.where(filled[..., None], t, 0.0)


def test_chart_labels_are_the_connected_runs():
    filled = _two_charts()
    lab = chart_labels(filled)
    assert (lab[~filled] == -1).all()
    assert set(np.unique(lab[filled])) == {0, 1}
    assert lab[10, 10] != lab[10, 60]


def test_restore_energy_puts_back_what_the_filter_lost():
    rng = np.random.default_rng(1)
    filled = _two_charts()
    truth = _truth(filled)
    sd = 0.05 * truth
    raw = truth + rng.normal(size=truth.shape) * sd
    den = 0.97 * truth  # a filter 3 % too dark everywhere
    out = restore_energy(raw, den, chart_labels(filled), sd ** 2)
    for m in (filled & (np.arange(96) < 47), filled & (np.arange(96) > 47)):
        got, want = out[m].sum(0), raw[m].sum(0)
        se = np.sqrt((sd[m] ** 2).sum(0))
        assert np.all(np.abs(got - want) < 3 * se), (got, want, se)
        assert np.all(np.abs(got / truth[m].sum(0) - 1) < 0.005)
    # a region whose raw sum is mostly noise keeps the filter's values
    lab = chart_labels(filled)
    big_var = np.full_like(raw, 1e6)
    out2 = restore_energy(raw, den, lab, big_var)
    assert np.allclose(out2[filled], den[filled], rtol=1e-6)


def test_keep_significant_restores_clean_texels_and_keeps_filtered_noise():
    rng = np.random.default_rng(2)
    filled = _two_charts()
    truth = _truth(filled)
    sd = np.full(truth.shape, 1e-4)
    raw = truth + rng.normal(size=truth.shape) * sd
    den = truth * (1 + 0.02 * np.sin(np.arange(96) / 3.0))[:, None]  # filter errors of up to 2 %
    out = keep_significant(raw, den, sd ** 2, filled)
    err = np.abs(out - truth)[filled] / truth[filled]
    # the raw texels (0.005-0.04 % noise) are kept, to within a few of their standard deviations
    assert err.max() < 0.003
    # pure noise: the filter's smoother values stay (almost) everywhere
    sd = 0.1 * truth
    raw = truth + rng.normal(size=truth.shape) * sd
    out = keep_significant(raw, truth, sd ** 2, filled)
    moved = np.abs(out - truth)[filled] > 1e-9
    assert moved.mean() < 0.06  # |z| > 2 in ~4.6 % of texels, partly blended
    rms_out = np.sqrt(np.mean(((out - truth) / np.where(truth > 0, truth, 1))[filled] ** 2))
    assert rms_out < 0.02  # raw: 0.1


def test_blend_by_error_keeps_raw_detail_the_filter_smoothed_and_the_filter_elsewhere():
    """A shadow edge in each chart that the 'filter' blurred (biased next to it, exact
    elsewhere) and raw texels with 5 % noise: the blend is closer to the truth than either,
    the edges' texels come from the raw bake and the rest from the filter."""
    from scipy.ndimage import uniform_filter1d

    rng = np.random.default_rng(4)
    filled = _two_charts()
    x = np.arange(96)
    truth = np.where((x < 24) | ((x >= 50) & (x < 70)), 1.0, 0.2)[None, :, None] * np.ones((64, 1, 3))
    truth = np.where(filled[..., None], truth, 0.0)
    sd = 0.05 * np.maximum(truth, 0.2)
    raw = truth + rng.normal(size=truth.shape) * sd
    den = np.where(filled[..., None], uniform_filter1d(truth, 5, axis=1), 0.0)  # blurred edges
    den[:, 45:50] = den[:, 93:] = 0  # (nor across the gutters)
    out = blend_by_error(raw, den, sd ** 2, filled)
    mse = lambda img: np.mean((img - truth)[filled] ** 2)  # noqa: E731
    assert mse(out) < 0.5 * min(mse(raw), mse(den)), (mse(out), mse(raw), mse(den))
    edge = filled & ((np.abs(x - 23.5) < 2) | (np.abs(x - 69.5) < 2))[None, :]  # next to an edge
    flat = filled & ~edge & (np.abs(den - truth).max(-1) < 1e-9)
    assert np.mean(np.abs(out - raw)[edge]) < 0.2 * np.mean(np.abs(den - raw)[edge])
    # (a 3x3 estimate of b^2 is noisy: flat texels take about a quarter of the raw deviation
    # back on average)
    assert np.mean(np.abs(out - den)[flat]) < 0.3 * np.mean(np.abs(raw - den)[flat])
    # a filter that only removed noise is kept as it is, nearly
    out2 = blend_by_error(raw, truth, sd ** 2, filled)
    assert mse(out2) < 0.1 * mse(raw)


def test_denoise_atlas_cuts_the_noise_keeps_the_sums_and_fills_gutters():
    rng = np.random.default_rng(3)
    filled = _two_charts()
    truth = _truth(filled).astype(np.float32)
    sd = 0.15 * truth
    raw = (truth + rng.normal(size=truth.shape) * sd).clip(0).astype(np.float32)
    from baker.post import dilate

    raw_d, _ = dilate(raw, filled, 4)
    out = denoise_atlas(raw_d, filled, sd ** 2, rings=2)
    rel = lambda img: np.sqrt(np.mean((img[filled] / truth[filled] - 1) ** 2))  # noqa: E731
    assert rel(out) < 0.3 * rel(raw), (rel(out), rel(raw))
    for m in (filled & (np.arange(96) < 47), filled & (np.arange(96) > 47)):
        assert np.all(np.abs(out[m].sum(0) / truth[m].sum(0) - 1) < 0.01)
    assert (out[2, 10] > 0).all() and (out[0, 0] == 0).all()  # gutter filled, 2 rings only
    assert np.allclose(out[2, 10], out[3, 9:12].mean(0), rtol=1e-5)  # from its own chart
    # scale-equivariant (relighting relies on it) and black stays black
    out2 = denoise_atlas(2 * raw_d, filled, 4 * sd ** 2, rings=2)
    assert np.allclose(out2[filled], 2 * out[filled], rtol=2e-4, atol=1e-6)
    assert not denoise_atlas(np.zeros_like(raw_d), filled, None).any()


def test_bake_writes_the_raw_bake_beside_the_denoised_one(tmp_path):
    kw = dict(samples=16, bounces=1, texels_per_unit=32, seed=3)
    res = baker.bake(point_over_plane(), out=tmp_path / "d", **kw)
    plain = baker.bake(point_over_plane(), write=False, denoise=False, **kw)
    a = res.manifest["atlases"][0]
    assert a["raw"] == "lightmap_00_raw.exr" and res.manifest["settings"]["denoise"] is True
    assert np.array_equal(read_exr(tmp_path / "d" / a["raw"]), plain.lightmaps[0])
    assert np.array_equal(read_exr(tmp_path / "d" / a["file"]), res.lightmaps[0])
    assert "raw" not in plain.manifest["atlases"][0] and plain.raw == []
    assert res.manifest["denoiser"]["filter"].startswith("OpenImageDenoise")
    assert "denoiser" not in plain.manifest
    # direct light under a point light: the denoised texels stay within 1 % of the raw ones
    tx = res.texels[0]
    inside = tx.valid & tx.center_inside
    d = res.lightmaps[0].reshape(-1, 3)[tx.pixel[inside]]
    r = plain.lightmaps[0].reshape(-1, 3)[tx.pixel[inside]]
    assert np.abs(d / r - 1).max() < 0.01


def test_denoise_setting_and_flag():
    from baker.cli import _parser

    assert _parser().parse_args(["bake", "--no-denoise"]).denoise is False
    assert _parser().parse_args(["bake"]).denoise is True
    assert BakeSettings().denoise is True


def test_split_film_keeps_the_direct_and_indirect_parts_of_the_same_samples():
    from baker.film import Film

    rng = np.random.default_rng(5)
    texel = rng.integers(0, 7, 500)
    direct, rest = rng.random((500, 3)), rng.random((500, 3)) ** 3
    f, whole = Film.zeros(7, split=True), Film.zeros(7)
    f.add(texel[:200], direct[:200] + rest[:200], direct[:200])
    f.add(texel[200:], direct[200:] + rest[200:], direct[200:])
    whole.add(texel, direct + rest)
    assert np.allclose(f.sum, whole.sum) and np.array_equal(f.count, whole.count)
    assert np.allclose(f.direct.mean() + f.indirect.mean(), f.mean())
    for part, vals in ((f.direct, direct), (f.indirect, rest)):
        t = 3
        assert np.allclose(part.variance_of_mean()[t], vals[texel == t].var(0, ddof=1) / (texel == t).sum())
    assert whole.direct is None
    with pytest.raises(ValueError, match="direct part"):
        f.add(texel, direct)


def test_direct_gain_is_the_stratification_s_measured_advantage():
    """pipeline._direct_gain (the factor by which the direct part's sample variance over-states
    its error, from a second independent estimate of a sixteenth of the texels) agrees with
    the factor measured against a 32x longer bake, over every texel; and the soft shadows of
    an area light are much cleaner than their sample variance says (here 19 measured, 17 true)."""
    from _scenes import plane_scene, quad
    from baker.scene import Light

    blocker = quad("blocker", (0.3, 0.0, 0.6), 0.4, normal_z=-1.0)
    sc = plane_scene([Light("panel", "AREA", (1, 1, 1), 200.0, mat4([0.0, 0.0, 2.0]), shape="SQUARE",
                            size=1.5)], extra=[blocker], half=2.0)
    a = baker.bake(sc, write=False, samples=64, bounces=0, texels_per_unit=10)
    ref = baker.bake(sc, write=False, samples=2048, bounces=0, texels_per_unit=10, seed=9,
                     denoise=False)
    gain = a.manifest["stats"]["direct_variance_gain"][0]
    f = a.films[0].direct
    true = f.variance_of_mean().sum() / ((f.mean() - ref.films[0].mean()) ** 2).sum()
    assert 2.0 < gain < 64 and abs(np.log(gain / true)) < np.log(1.5), (gain, true)


def test_denoise_split_keeps_the_direct_detail_one_filter_blurs():
    """Thin contact shadows in a clean direct part and a smooth, noisy indirect part (the
    floor of props): filtering the parts apart keeps the shadows, filtering their sum blurs
    them (OIDN takes the lines for noise) -- the split is closer to the truth (3.5 % vs 5.6 %,
    raw 12 %), and the
    chart sums hold."""
    from baker.denoise import denoise_split
    from baker.post import dilate

    rng = np.random.default_rng(6)
    filled = _two_charts()
    x = np.arange(96)
    lines = np.where((x % 9 < 2)[None, :, None], 0.15, 1.0) * np.ones((64, 1, 3))  # 2-texel shadows
    d_true = np.where(filled[..., None], lines, 0.0)
    i_true = 0.3 * _truth(filled)
    d_sd, i_sd = 0.02 * d_true, 0.25 * i_true + 0.01
    d_raw = (d_true + rng.normal(size=d_true.shape) * d_sd).clip(0)
    i_raw = (i_true + rng.normal(size=i_true.shape) * i_sd).clip(0)
    grow = lambda img: dilate(img.astype(np.float32), filled, 4)[0]  # noqa: E731
    split = denoise_split(grow(d_raw), d_sd ** 2, grow(i_raw), i_sd ** 2, filled, rings=2)
    one = denoise_atlas(grow(d_raw + i_raw), filled, d_sd ** 2 + i_sd ** 2, rings=2)
    truth = d_true + i_true
    rel = lambda img: np.sqrt(np.mean((img[filled] / truth[filled] - 1) ** 2))  # noqa: E731
    assert rel(split) < 0.75 * min(rel(one), rel(d_raw + i_raw)), (rel(split), rel(one), rel(d_raw + i_raw))
    for m in (filled & (x < 47), filled & (x > 47)):
        assert np.all(np.abs(split[m].sum(0) / truth[m].sum(0) - 1) < 0.01)
    assert (split[2, 10] > 0).all() and (split[0, 0] == 0).all()


def test_denoised_path_bake_filters_its_direct_and_indirect_parts_apart():
    """The path tracer's denoised bake keeps a split film (its parts add up to the raw bake)
    and its lightmap is denoise_split of the parts, the direct variance divided by the
    measured gain."""
    from baker.denoise import denoise_split
    from baker.stages import atlas_image as _atlas_image

    from _scenes import box_inside
    from baker.scene import Light, from_objects

    box = from_objects([box_inside("room")], [baker.scene.Material("grey", (0.7, 0.7, 0.7))],
                       lights=(Light("bulb", "POINT", (1, 1, 1), 50.0, mat4([0.2, -0.1, 0.3])),))
    res = baker.bake(box, write=False, samples=32, texels_per_unit=12)
    f, tx = res.films[0], res.texels[0]
    assert f.direct is not None and f.direct.count.min() == 32
    assert np.allclose(f.direct.mean() + f.indirect.mean(), f.mean())
    assert f.indirect.mean().sum() > 0.5 * f.direct.mean().sum()  # albedo 0.7: mostly bounced
    d, i = f.direct, f.indirect
    gain = res.manifest["stats"]["direct_variance_gain"][0]
    again = denoise_split(_atlas_image(tx, d.mean(), 4), _atlas_image(tx, d.variance_of_mean() / gain),
                          _atlas_image(tx, i.mean(), 4), _atlas_image(tx, i.variance_of_mean()),
                          tx.valid_mask(), 4)
    assert np.allclose(again, res.lightmaps[0], rtol=1e-6, atol=1e-7)
    raw = baker.bake(point_over_plane(), write=False, samples=32, denoise=False)
    assert raw.films[0].direct is None


def test_dilate_fills_each_ring_from_the_texels_filled_before_it():
    """post.dilate: ring by ring, an empty texel takes the mean of its filled 8-neighbours
    (those filled before the ring: brute force here); filled texels never change."""
    from baker.post import dilate

    rng = np.random.default_rng(8)
    filled = rng.random((12, 17)) > 0.8
    img = rng.random((12, 17, 3)).astype(np.float32)
    out, grown = dilate(img, filled, 2)
    ref, mask = img.astype(np.float64).copy(), filled.copy()
    for _ in range(2):
        new, new_mask = ref.copy(), mask.copy()
        for y in range(12):
            for x in range(17):
                if mask[y, x]:
                    continue
                nb = [(yy, xx) for yy in range(y - 1, y + 2) for xx in range(x - 1, x + 2)
                      if 0 <= yy < 12 and 0 <= xx < 17 and (yy, xx) != (y, x) and mask[yy, xx]]
                if nb:
                    new[y, x] = np.mean([ref[p] for p in nb], axis=0)
                    new_mask[y, x] = True
        ref, mask = new, new_mask
    assert np.array_equal(grown, mask) and not mask.all()
    assert np.allclose(out, ref, rtol=1e-6) and np.array_equal(out[filled], img[filled])
    flat, _ = dilate(img[..., 0], filled, 2)  # one channel, (H,W)
    assert np.allclose(flat, out[..., 0])


def test_dilate_numpy_and_compiled_give_the_same_bits():
    """post.dilate_numpy (no numba: what relight uses) and post.dilate_compiled (the numba loop)
    fill the same gutters with the same bits, on random masks, shapes, channels and rings."""
    from baker.post import dilate_compiled, dilate_numpy

    rng = np.random.default_rng(11)
    for trial in range(60):
        h, w = (int(v) for v in rng.integers(1, 30, 2))
        filled = rng.random((h, w)) > rng.random()
        img = (rng.standard_normal((h, w, int(rng.integers(1, 5)))) * 10.0 ** rng.uniform(-3, 3))
        img = img.astype(np.float32 if trial % 3 else np.float64)
        if trial % 4 == 0:
            img = img[..., 0]  # (H,W)
        rings = int(rng.integers(0, 7))
        a, ma = dilate_numpy(img, filled, rings)
        b, mb = dilate_compiled(img, filled, rings)
        assert a.dtype == b.dtype == np.float32 and a.shape == b.shape == img.shape
        assert np.array_equal(ma, mb) and a.tobytes() == b.tobytes(), trial
