"""Encodings (baker/encode.py): half EXR, RGBM, LogLuv round-trip within their stated errors,
the written files decode to the lightmap, and the settings' encodings are the encoders."""

from __future__ import annotations

import numpy as np
import pytest

from baker import encode
from baker.color import LUMA


def _hdr(n, seed=0):
    rng = np.random.default_rng(seed)
    y = np.exp(rng.uniform(np.log(1e-4), np.log(1e4), (n, 1, 1)))
    c = rng.uniform(0.05, 1.0, (n, 1, 3))
    return (y * c / (c @ LUMA)[..., None]).astype(np.float32)


def test_rgbm_round_trip_within_its_bound():
    v = np.clip(_hdr(100_000), 0, encode.RGBM_RANGE)
    d = encode.rgbm_decode(encode.rgbm_encode(v))
    assert np.all(np.abs(d - v) <= encode.rgbm_error_bound(v) + 1e-7)
    big = v.max(-1, keepdims=True) > 0.1  # bright texels: within 0.25 % of the brightest channel
    assert np.all((np.abs(d - v) <= 0.0025 * v.max(-1, keepdims=True) + 1e-7)[big[..., 0]])


def test_logluv_round_trip_within_its_stated_error():
    v = _hdr(200_000, seed=1)
    d = encode.logluv_decode(encode.logluv_encode(v))
    y = v @ LUMA
    assert np.max(np.abs(d @ LUMA - y) / y) <= 0.01
    assert np.max(np.abs(d - v).max(-1) / y) <= 0.08


def test_half_within_half_precision_and_clamped():
    v = _hdr(100_000, seed=2)
    h = encode.to_half(v).astype(np.float32)
    normal = (np.abs(v) >= 6.1e-5) & (np.abs(v) <= encode.HALF_MAX)
    assert np.all(np.abs(h - v)[normal] <= 2.0 ** -11 * np.abs(v)[normal])
    assert np.all(np.abs(h - v)[np.abs(v) < 6.1e-5] <= 2.0 ** -25)
    assert np.all(h[v > encode.HALF_MAX] == encode.HALF_MAX)
    assert np.isfinite(encode.to_half(np.array([1e6], np.float32))).all()


@pytest.mark.parametrize("compression", encode.EXR_COMPRESSION)
def test_exr_writes_half_and_float_with_each_compression(tmp_path, compression):
    from baker.io import read_exr, write_exr

    v = _hdr(64 * 48, seed=3).reshape(48, 64, 3)
    lossy = compression in ("pxr24", "b44", "b44a", "dwaa", "dwab")
    for half in (False, True):
        write_exr(tmp_path / "x.exr", v, half=half, compression=compression)
        r = read_exr(tmp_path / "x.exr")
        if not lossy:
            ref = encode.to_half(v).astype(np.float32) if half else v
            np.testing.assert_array_equal(r, ref)
        else:  # lossy codecs (made for pictures, not noise): a smooth image comes back close
            yy, xx = np.mgrid[0:48, 0:64] / 64.0
            s = (0.5 + np.stack([xx, yy, xx * yy], -1)).astype(np.float32)
            write_exr(tmp_path / "s.exr", s, half=half, compression=compression)
            assert np.max(np.abs(read_exr(tmp_path / "s.exr") - s) / s) < 0.02


def test_settings_encodings_are_the_encoders_and_a_bake_writes_them(tmp_path):
    import baker
    from PIL import Image

    from baker.settings import ENCODINGS

    assert set(ENCODINGS) == set(encode.ENCODERS) == set(encode.DECODERS)
    from baker.settings import FIELDS

    assert FIELDS["exr_compression"].allowed() == encode.EXR_COMPRESSION
    from conftest import CORNELL_OBJ

    res = baker.bake(CORNELL_OBJ, out=tmp_path / "o", samples=2, denoise=False, texels_per_unit=6,
                     encodings="rgbm,logluv", exr_half=True, exr_compression="piz")
    a = res.manifest["atlases"][0]
    img = res.lightmaps[0]
    from baker.io import read_exr

    np.testing.assert_array_equal(read_exr(tmp_path / "o" / a["file"]), encode.to_half(img).astype(np.float32))
    for name in ENCODINGS:
        px = np.asarray(Image.open(tmp_path / "o" / a[name]))
        assert px.shape == img.shape[:2] + (4,)
        d = encode.DECODERS[name](px)
        lit = (img @ LUMA) > 1e-3
        rel = np.abs(d - img).max(-1)[lit] / (img @ LUMA)[lit]
        assert np.percentile(rel, 99) < 0.1, name
    with pytest.raises(baker.BakeError, match="unknown encoding"):
        baker.bake(CORNELL_OBJ, write=False, encodings="jpeg")
