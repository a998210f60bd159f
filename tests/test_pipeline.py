"""The whole bake from a scene to files: outputs, conventions, analytic direct light, errors."""

import json

import numpy as np
import pytest

import baker
from baker.color import LUMA
from baker.errors import BakeError, InputError, SettingsError, OutputError
from baker.io import read_exr
from baker.scene import Light, Material, from_objects

from _scenes import mat4, quad
from conftest import CORNELL_OBJ

P = 1000.0


def point_over_plane(h=1.0):
    return from_objects([quad("plane", (0, 0, 0), 1.0)], [Material("grey")],
                        lights=(Light("bulb", "POINT", (1, 1, 1), P, mat4([0.3, -0.2, h])),))


def test_point_light_over_plane_pipeline(tmp_path):
    """E = I cos(theta) / d^2 at every texel (I = P / 4 pi), through charts, raster and files."""
    res = baker.bake(point_over_plane(), out=tmp_path / "o", samples=16, bounces=0,
                     texels_per_unit=32)
    tx = res.texels[0]
    img = read_exr(tmp_path / "o" / "lightmap_00.exr")
    assert np.array_equal(img, res.lightmaps[0])
    val = img.reshape(-1, 3)[tx.pixel]
    # the jittered texel is an average over its footprint; compare to the centre value
    inside = tx.center_inside & (tx.coverage > 0.999)
    d = tx.position.astype(np.float64) - [0.3, -0.2, 1.0]
    dist = np.linalg.norm(d, axis=1)
    expected = P / (4 * np.pi) * (1.0 / dist) / dist ** 2 / np.pi
    rel = val[inside, 0] / expected[inside] - 1
    # 16 jittered points per texel: the within-texel gradient leaves < 1 % noise, no bias
    assert np.abs(rel).max() < 1e-2
    assert abs(rel.mean()) < 3e-4
    assert inside.sum() > 0.8 * len(tx)


def test_outputs_and_manifest(tmp_path):
    out = tmp_path / "cb"
    res = baker.bake(CORNELL_OBJ, out=out, samples=2, bounces=1)
    m = json.loads((out / "manifest.json").read_text())
    assert m["format"] == "baker-lightmaps" and m["version"] == 1
    assert m["uv_layer"] == "LightmapUV" and m["blend"] is None
    assert [o["name"] for o in m["objects"]][:2] == ["floor", "ceiling"]
    assert {"name": "light", "kind": "material"} in m["emitters"]
    a = m["atlases"][0]
    assert (out / a["file"]).is_file() and (out / a["preview"]).is_file()
    img = read_exr(out / a["file"])
    assert img.shape == (a["height"], a["width"], 3) and img.dtype == np.float32
    for k in ("seconds", "rays", "texels", "samples"):
        assert k in m["stats"]
    assert m["stats"]["rays"] > 0 and m["stats"]["texels"] == int(res.texels[0].valid.sum())
    assert m["settings"]["samples"] == 2
    # per-texel variance of the mean, beside the lightmap (0 in gutters)
    var = read_exr(out / a["variance"])
    tx = res.texels[0]
    assert var.shape == img.shape and (var >= 0).all()
    assert np.allclose(var.reshape(-1, 3)[tx.pixel[tx.valid]], res.films[0].variance_of_mean(), rtol=1e-6)
    # the scene bundle carries the lightmap UVs
    sc = baker.scene.load(out / "scene.npz")
    assert np.array_equal(sc.lightmap_uvs, res.atlas.uvs)


def test_first_scanline_is_the_top(tmp_path):
    """A sun lights only the half of the plane with the larger v (an unbaked occluder shades the
    rest, whichever way the chart lies in the atlas). Read back from the EXR, the lit texels are
    the upper rows (v = 1 is row 0): texel row y, v in [1 - (y+1)/H, 1 - y/H], is file row y."""
    sun = Light("sun", "SUN", (1, 1, 1), 1.0, mat4([0, 0, 1]))
    kw = dict(samples=1, bounces=0, texels_per_unit=16, denoise=False)
    plane = quad("plane", (0, 0, 0), 1.0)
    probe = baker.bake(from_objects([plane], [Material("grey")], lights=(sun,)), write=False, **kw)
    uv = probe.atlas.uvs[:2].astype(np.float64)  # (2, 3, 2)
    xy = np.asarray(plane["positions"], float)[np.asarray(plane["triangles"])][..., :2]
    # v(x, y) = g . (x, y) + c on the plane (its map is affine there)
    A = np.column_stack([xy.reshape(-1, 2), np.ones(6)])
    (gx, gy, c), *_ = np.linalg.lstsq(A, uv[..., 1].reshape(-1), rcond=None)
    g = np.array([gx, gy]) / np.hypot(gx, gy)
    t = np.array([-g[1], g[0]])
    v_mid = c  # v at the plane's centre (0, 0)
    # the occluder: a 6 x 3 m rectangle at z = 0.5 over the half where v < v_mid
    corners = [3 * t, -3 * t, -3 * t - 3 * g, 3 * t - 3 * g]
    occ = dict(name="occluder", positions=[[x, y, 0.5] for x, y in corners],
               triangles=[[0, 1, 2], [0, 2, 3]], material=[0, 0], bake=False)
    res = baker.bake(from_objects([plane, occ], [Material("grey")], lights=(sun,)),
                     out=tmp_path / "o", **kw)
    assert np.array_equal(res.atlas.uvs[:2], probe.atlas.uvs[:2])  # the same chart
    img = read_exr(tmp_path / "o" / "lightmap_00.exr")
    tx = res.texels[0]
    assert img.shape == (tx.height, tx.width, 3)
    ok = tx.valid & tx.center_inside
    b = tx.bary.astype(np.float64)
    v = (res.atlas.uvs[tx.triangle, :, 1] * np.column_stack([1 - b.sum(1), b])).sum(1)  # texel centre
    assert np.allclose(v[ok], 1.0 - (tx.y[ok] + 0.5) / tx.height, atol=1e-4)  # the convention
    # the file, row by row: texels more than two texels above v_mid are lit (sun of irradiance
    # 1 straight down: 1 / pi), those more than two below are dark
    val = img[tx.y, tx.x, 0]
    top, bottom = ok & (v > v_mid + 2 / tx.height), ok & (v < v_mid - 2 / tx.height)
    assert top.sum() > 100 and bottom.sum() > 100
    assert np.allclose(val[top], 1 / np.pi, rtol=1e-4), val[top].min()
    assert (val[bottom] == 0).all(), val[bottom].max()
    # ... so the lit half's rows come first in the file
    assert tx.y[top].max() < tx.y[bottom].min()


def test_deterministic_across_threads(tmp_path):
    a = baker.bake(CORNELL_OBJ, write=False, samples=4, bounces=2, threads=1)
    b = baker.bake(CORNELL_OBJ, write=False, samples=4, bounces=2, threads=2)
    assert np.array_equal(a.lightmaps[0], b.lightmaps[0])
    c = baker.bake(CORNELL_OBJ, write=False, samples=4, bounces=2, seed=1)
    assert not np.array_equal(a.lightmaps[0], c.lightmaps[0])


def test_no_light_warns_and_bakes_black(tmp_path):
    sc = from_objects([quad("plane", (0, 0, 0), 1.0)], [Material("grey")])
    res = baker.bake(sc, out=tmp_path / "o", samples=1)
    assert res.manifest["warnings"] and "no light" in res.manifest["warnings"][0]
    assert not res.lightmaps[0].any()


@pytest.mark.parametrize("settings,code", [
    ({"texels_per_unit": 0}, "E-TEXEL-DENSITY"),
    ({"texels_per_unit": -3}, "E-TEXEL-DENSITY"),
    ({"texels_per_unit": float("nan")}, "E-TEXEL-DENSITY"),
    ({"texels_per_unit": 1e7}, "E-ATLAS-TOO-BIG"),
    ({"samples": -1}, "E-SAMPLES"),
    ({"samples": 0}, "E-SAMPLES"),
    ({"bounces": -2}, "E-BOUNCES"),
    ({"threads": 0}, "E-THREADS"),
    ({"adaptive_error": 0}, "E-ADAPTIVE"),
    ({"adaptive_error": 2.0}, "E-ADAPTIVE"),
])
def test_bad_settings(tmp_path, settings, code):
    with pytest.raises(SettingsError) as e:
        baker.bake(CORNELL_OBJ, out=tmp_path / "o", **settings)
    assert e.value.code == code
    assert not (tmp_path / "o").exists()


def test_failed_bake_keeps_previous_output(tmp_path):
    out = tmp_path / "o"
    baker.bake(CORNELL_OBJ, out=out, samples=1, bounces=0)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    calls = [0]

    def cancel():
        calls[0] += 1
        return calls[0] > 1

    with pytest.raises(BakeError) as e:
        baker.bake(CORNELL_OBJ, out=out, samples=64, cancel=cancel)
    assert e.value.code == "E-CANCELLED"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["o"]  # no staging folder left behind


def test_output_path_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError) as e:
        baker.bake(CORNELL_OBJ, out=f, samples=1)
    assert e.value.code == "E-OUT-NOT-DIR"
    assert f.read_text() == "x"


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError) as e:
        baker.bake(tmp_path / "nope.blend", out=tmp_path / "o")
    assert e.value.code == "E-NO-FILE"
    t = tmp_path / "scene.txt"
    t.write_text("hello")
    with pytest.raises(InputError) as e:
        baker.bake(t, out=tmp_path / "o")
    assert e.value.code == "E-FILE-TYPE"


def test_adaptive_sampling_spends_samples_where_noise_is(tmp_path):
    kw = dict(write=False, bounces=2, texels_per_unit=24)
    a = baker.bake(CORNELL_OBJ, adaptive_error=0.05, min_samples=16, samples=256, **kw)
    f = a.films[0]
    assert f.count.min() >= 16 and f.count.max() == 256
    assert len(np.unique(f.count)) > 2  # 16, 32, 64, 128, 256 paths
    assert f.count.sum() < 0.8 * 256 * len(f.count)  # cheaper than the full bake
    # texels reach the target, give or take the noise of the 16-path pilot's variance estimate
    err = f.relative_error()
    judged = (f.count < 256) & np.isfinite(err)
    assert np.median(err[judged]) <= 0.05 * 1.25
    assert np.mean(err[judged] <= 0.05 * 1.5) > 0.8
    # unbiased: the atlas total agrees with a fixed-sample bake, within the noise of both
    full = baker.bake(CORNELL_OBJ, samples=256, **kw)
    ta, tf = a.films[0].mean() @ LUMA, full.films[0].mean() @ LUMA
    se = np.sqrt((a.films[0].variance_of_mean() @ LUMA ** 2).sum()
                 + (full.films[0].variance_of_mean() @ LUMA ** 2).sum())
    assert abs(ta.sum() - tf.sum()) < 4 * se, (ta.sum(), tf.sum(), se)
    b = baker.bake(CORNELL_OBJ, adaptive_error=0.05, min_samples=16, samples=256, threads=1, **kw)
    assert np.array_equal(a.lightmaps[0], b.lightmaps[0])


def test_preflight_refuses_what_would_not_fit(tmp_path):
    out = tmp_path / "o"
    baker.bake(CORNELL_OBJ, out=out, samples=1, bounces=0)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(SettingsError) as e:
        baker.bake(CORNELL_OBJ, out=out, samples=1, max_memory=1e6)
    assert e.value.code == "E-MEMORY" and "--texels-per-unit" in e.value.fix
    with pytest.raises(SettingsError) as e:
        baker.bake(CORNELL_OBJ, out=out, samples=100000, max_seconds=10)
    assert e.value.code == "E-TIME" and "--samples" in e.value.fix
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    stats = baker.bake(CORNELL_OBJ, write=False, samples=4, bounces=8).stats
    assert 0.5 < stats["rays"] / stats["estimate"]["rays"] < 2  # the estimate is in the right range


def test_preflight_memory_is_within_a_quarter_of_the_peak():
    """The pre-flight memory estimate against the peak resident memory of the same bake, in a
    fresh process, on an atlas of 0.76 Mpx (600k texels), where the bake's and the denoiser's
    terms are most of the peak. Measured: 1.06 on the development machine, 1.22 in a CI run
    (the same estimate terms, ~300 MB less peak there: allocator and thread pools differ), so
    the bound here is a regression guard, wider than the 25 % the larger scenes hold
    (docs/benchmarks.md: +5 % on a 1M-triangle city, +11 % on a 125k-triangle building). The
    process first bakes a tiny atlas (the compiled kernels load, or compile once per install:
    ~0.6 GB of compiler memory the estimate leaves out), then resets its peak (clear_refs)."""
    import os
    import subprocess
    import sys

    import numba

    code = ("import baker, json, re\n"
            f"baker.bake({str(CORNELL_OBJ)!r}, write=False, samples=1, texels_per_unit=10)\n"
            "open('/proc/self/clear_refs', 'w').write('5')\n"
            f"r = baker.bake({str(CORNELL_OBJ)!r}, write=False, samples=1, texels_per_unit=150)\n"
            "hwm = int(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1))\n"
            "print(json.dumps([r.stats['estimate']['memory_bytes'], hwm * 1024]))")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(numba.config.CACHE_DIR))  # this session's kernels
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         timeout=600, env=env)
    estimate, peak = json.loads(out.stdout.strip().splitlines()[-1])
    assert 0.7 < estimate / peak < 1.4, (estimate / 2 ** 20, peak / 2 ** 20)


def test_killed_write_is_recovered(tmp_path):
    """A process killed between moving the old output aside and moving the new one in leaves
    ``.o.old-PID``; the next bake puts it back before anything else (and tidies staging)."""
    import os
    from baker.io import recover_interrupted

    out = tmp_path / "o"
    baker.bake(CORNELL_OBJ, out=out, samples=1, bounces=0)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    dead = 2 ** 22 + 12345  # no such process
    os.replace(out, tmp_path / f".o.old-{dead}")
    (tmp_path / f".o.{dead}.abc.staging").mkdir()
    recover_interrupted(out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_furnace_through_the_whole_pipeline():
    """A closed box of albedo 0.5 emitting 1 everywhere: every texel, border texels on the
    creases included, is 2 (= Le / (1 - rho)). Sample points on a crease must not leak through
    the other surface, and the leak guard must not move any of them out of the box."""
    from _scenes import box_inside

    sc = from_objects([box_inside("box")], [Material("m", (0.5, 0.5, 0.5), emission=(1, 1, 1))])
    r = baker.bake(sc, write=False, samples=64, bounces=64, texels_per_unit=16)
    tx, f = r.texels[0], r.films[0]
    assert not tx.moved.any() and tx.valid.all()
    m = f.mean()[:, 0]
    se = np.sqrt(f.variance_of_mean()[:, 0])
    z = (m - 2.0) / se
    # Sidak over 7776 texels
    assert np.abs(z).max() < 5.5, f"worst texel {m[np.abs(z).argmax()]:.3f} (|z| = {np.abs(z).max():.1f})"
    assert abs(m.mean() - 2.0) < 4 * np.sqrt((se ** 2).sum()) / len(m) + 2e-3


def test_default_bake_is_unbounded():
    """A closed furnace of albedo 0.9 emitting 1 everywhere: every texel is Le / (1 - rho) = 10.
    The default bake (no --bounces) gets it, within a standard error below 0.2 %; a capped bake
    gets exactly the bounces it keeps, (1 - rho^(N+1)) / (1 - rho): the cap is the only
    truncation, so the default's safety cap (settings.MAX_BOUNCES) leaves out rho^1025 ~ 1e-47."""
    from _scenes import box_inside
    from baker.settings import MAX_BOUNCES

    rho = 0.9
    assert rho ** (MAX_BOUNCES + 1) < 1e-3 * 1e-40
    sc = from_objects([box_inside("box")], [Material("m", (rho,) * 3, emission=(1, 1, 1))])
    for bounces, spp in ((None, 256), (8, 64), (32, 128)):
        r = baker.bake(sc, write=False, samples=spp, bounces=bounces, texels_per_unit=6, denoise=False)
        assert r.manifest["settings"]["bounces"] == bounces
        f = r.films[0]
        m, var = f.mean()[:, 0], f.variance_of_mean()[:, 0]
        se = np.sqrt(var.sum()) / len(m)  # independent texels
        n = MAX_BOUNCES if bounces is None else bounces
        expected = (1 - rho ** (n + 1)) / (1 - rho)
        assert se < 0.002 * expected  # power: a 0.8 % error would show at Z > 4
        assert abs(m.mean() - expected) < 4 * se, (bounces, m.mean(), expected, se)
