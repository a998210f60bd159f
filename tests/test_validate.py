"""baker validate: metrics (pure, fast) and the validator on the Cornell box (slow: cycles).

The Cornell tests share one default bake and one Cycles reference (module fixtures); every
defect is a copy of the bake folder with an edited lightmap EXR, validated against the cached
reference, so only the lightmapped camera render runs again.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from baker import validate as V


# ----------------------------------------------------------------------------- pure metrics

def test_sidak_threshold():
    assert V.sidak_z(0.05, 1) == pytest.approx(1.95996, abs=1e-4)
    z = V.sidak_z(0.01, 60000)
    assert 5.0 < z < 5.5
    # the family-wise false alarm rate of n independent normal texels is alpha
    from scipy.stats import norm

    assert 1 - (1 - 2 * norm.sf(z)) ** 60000 == pytest.approx(0.01, rel=1e-6)


def test_group_stats_bias_and_noise_corrected_rmse():
    rng = np.random.default_rng(0)
    n = 200_000
    truth = rng.uniform(1, 2, n)
    var_c = np.full(n, 0.01)
    c = truth + rng.normal(0, 0.1, n)
    b = 1.1 * truth
    z = (b - c) / np.sqrt(var_c)
    st = V.group_stats(b, c, var_c, z, 5.0)
    assert st["bias"] == pytest.approx(0.1, abs=2e-3)
    # RMSE of b against the truth, not against the noisy reference
    want = np.sqrt(np.mean((b - truth) ** 2)) / truth.mean()
    assert st["rmse"] == pytest.approx(want, rel=0.02)


def test_z_statistics_of_an_unbiased_estimate():
    rng = np.random.default_rng(1)
    n = 100_000
    t = rng.uniform(0.5, 1, n)
    b, c = t + rng.normal(0, 0.05, n), t + rng.normal(0, 0.03, n)
    z = (b - c) / np.sqrt(0.05 ** 2 + 0.03 ** 2)
    st = V.group_stats(b, c, np.full(n, 0.03 ** 2), z, V.sidak_z(0.01, n))
    assert st["z_pass"] == 1.0 and st["mean_z2"] == pytest.approx(1.0, abs=0.02)
    assert abs(st["bias"]) < 0.002 and st["rmse"] == pytest.approx(0.05 / 0.75, rel=0.05)


def _ramp(h=64, w=64, noise=0.02, seed=0):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(float)
    truth = 1 + 0.5 * np.sin(x / 5) + 0.3 * np.cos(y / 7)
    return truth, (lambda: truth + rng.normal(0, noise, truth.shape))


def test_alignment_finds_a_one_texel_shift_and_nothing_when_aligned():
    truth, noisy = _ramp()
    mask = np.ones(truth.shape, bool)
    mask[:, :3] = False
    var = np.full(truth.shape, 2 * 0.02 ** 2)
    c = noisy()
    good = V.alignment(noisy(), c, var, mask)
    assert max(abs(t) for t in good["t"]) < 4
    moved = np.roll(noisy(), 1, axis=1)  # content moves +1 in x
    bad = V.alignment(moved, c, var, mask)
    assert abs(bad["t"][0]) > 10
    assert bad["shift"][0] == pytest.approx(1.0, abs=0.3)
    # a pure scale is a bias, not a shift
    scaled = V.alignment(1.3 * noisy(), c, var, mask)
    assert max(abs(t) for t in scaled["t"]) < 4


def _striped_bake(n_objects=3, h=32, stripe=12, spp_per_seed=8, seed=0):
    """A synthetic one-atlas bake and its Cycles reference (no files, no bpy): ``n_objects``
    vertical stripes of ``h`` x ``stripe`` texels, one triangle and one object each, all
    texels compared, the bake's variance saved (so its variance source reads "bake")."""
    from types import SimpleNamespace as NS

    truth, noisy = _ramp(h, n_objects * stripe, seed=seed)
    w = n_objects * stripe
    n = h * w
    pixel = np.arange(n)
    tri = (pixel % w) // stripe
    tx = NS(pixel=pixel, triangle=tri, height=h, width=w, valid=np.ones(n, bool),
            moved=np.zeros(n, bool), center_inside=np.ones(n, bool), coverage=np.ones(n),
            position=np.zeros((n, 3)), world_size=np.full(n, 0.01))
    scene = NS(objects=[NS(name=f"obj{k}") for k in range(n_objects)],
               tri_object=np.arange(n_objects), triangle_emission=lambda: np.zeros((n_objects, 3)))
    grey = lambda img: np.repeat(img[..., None], 3, axis=2).astype(np.float32)  # noqa: E731
    bake = V.Bake(out_dir=Path("."), manifest={"settings": {"samples": 64}, "stats": {}},
                  scene=scene, atlas=None, lightmaps=[grey(noisy())], texels=[tx],
                  variances=[np.full((h, w, 3), 0.02 ** 2, np.float32)], blend=None, raw=[None])
    seeds = np.stack([grey(noisy()) for _ in range(V.SEEDS)])
    ref = V.Reference([seeds], {}, {"spp_per_seed": spp_per_seed})
    return bake, ref


def test_alignment_threshold_counts_the_objects_tested():
    """Sidak over the alignment t-tests: two per object, however long the variance source's
    name is (three objects, source "bake": 6 tests, not 2 x 4 letters)."""
    bake, ref = _striped_bake(n_objects=3)
    d = V.texel_metrics(bake, ref, alpha=0.01)
    objs = d["atlases"][0]["objects"]
    assert d["atlases"][0]["variance_source"] == "bake" and len(objs) == 3
    assert all("t" in st["alignment"] for st in objs.values())
    assert d["t_critical_alignment"] == pytest.approx(V.sidak_z(0.01, 2 * 3), rel=1e-12)
    assert d["alignment_tests"] == 6
    assert d["texels_compared"] == 32 * 36
    assert d["z_critical"] == pytest.approx(V.sidak_z(0.01, 32 * 36), rel=1e-12)


def test_reference_bounce_limit_of_null_missing_and_explicit_manifests():
    # null: unbounded, Cycles at its maximum; missing: an old manifest, baked at the old default
    assert V.bounce_cap({"bounces": None}) is None
    assert V.reference_bounces({"bounces": None}) == V.UNBOUNDED_BOUNCES == 1024
    assert V.bounce_cap({}) == V.reference_bounces({}) == V.OLD_DEFAULT_BOUNCES == 8
    for cap in (0, 1, 8, 1023):
        assert V.bounce_cap({"bounces": cap}) == V.reference_bounces({"bounces": cap}) == cap
    # a cap at the bake's own path length limit is no cap
    assert V.bounce_cap({"bounces": 1024}) is None and V.reference_bounces({"bounces": 1024}) == 1024


def test_reference_key_has_the_bounce_limit_and_old_keys_stay_valid(tmp_path):
    from types import SimpleNamespace as NS

    blend = tmp_path / "x.blend"
    blend.write_bytes(b"blend")

    def key(settings, **kw):
        bake = NS(blend=blend, atlas=NS(sizes=[(8, 8)]), manifest={"settings": settings})
        return V.reference_key(bake, 128, 256, **kw)

    assert key({"bounces": None})["bounces"] == 1024
    assert key({"bounces": 3})["bounces"] == 3
    # a manifest without "bounces" gets the key the validator always gave it
    assert key({}) == key({"bounces": 8}) and key({})["bounces"] == 8
    assert key({"bounces": 3}, bounces=1024) == key({"bounces": None})
    assert json.loads(json.dumps(key({"bounces": None}))) == key({"bounces": None})


def test_truncation_gap_is_the_relative_difference_of_the_means():
    bake, ref = _striped_bake(n_objects=2)
    capped = V.Reference([0.36 * ref.texel_seeds[0]], {}, {"bounces": 1, "spp_per_seed": 8})
    unbounded = V.Reference([ref.texel_seeds[0][:2]], {}, {"bounces": 1024, "spp_per_seed": 8})
    tr = V.truncation_gap(bake, capped, unbounded)
    # the capped mean over 4 seeds against the unbounded one over 2 of them
    want = 0.36 * ref.texel_seeds[0].mean() / ref.texel_seeds[0][:2].mean() - 1
    assert tr["gap"] == pytest.approx(want, rel=1e-6) and tr["gap"] == pytest.approx(-0.64, abs=0.01)
    assert tr["flagged"] and tr["seeds"] == 2 and tr["texels"] == 32 * 24
    assert tr["bake_bounces"] == 1 and tr["reference_bounces"] == 1024
    assert 0 < tr["gap_stderr"] < 0.01
    same = V.truncation_gap(bake, unbounded, unbounded)
    assert same["gap"] == 0 and not same["flagged"]


def test_smooth_masked_does_not_mix_objects():
    img = np.zeros((8, 8))
    img[:, 4:] = 10.0
    labels = np.zeros((8, 8), int)
    labels[:, 4:] = 1
    out = V.smooth_masked(img, np.ones((8, 8), bool), labels, 5)
    assert np.all(out[:, :4] == 0) and np.allclose(out[:, 4:], 10)


def test_delta_e_and_flip_maps():
    pytest.importorskip("flip_evaluator")
    a = np.full((32, 32, 3), 0.5, np.float32)
    assert V.delta_e_map(a, a).max() == pytest.approx(0, abs=1e-9)
    b = a.copy()
    b[..., 0] = 0.6
    de = V.delta_e_map(a, b)
    assert 3 < de.mean() < 15
    fl = V.flip_map(a, b)
    assert fl.shape == (32, 32) and 0 < fl.mean() < 1
    assert V.flip_map(a, a).max() == pytest.approx(0, abs=1e-6)


def test_colormap_and_html_escaping():
    rgb = V.colormap(np.array([0.0, 1.0, np.nan]))
    assert rgb.dtype == np.uint8 and tuple(rgb[2]) == (40, 40, 40)
    d = {"bake": "<x>", "passed": False, "failures": ['object "<b>": bias +30.0 %'], "warnings": [],
         "thresholds": V.asdict(V.Thresholds()),
         "settings": {"spp": 128, "seeds": 4, "spp_per_seed": 32, "bounces": 8, "resolution": 256,
                      "reference_reused": False},
         "texel": {"z_critical": 5.2, "texels_compared": 0, "bake_samples": 64, "atlases": [],
                   "worst_texels": []},
         "camera": None, "timing": {"seconds": 1.0}}
    page = V.render_html(d)
    assert "&lt;b&gt;" in page and "<b>\"" not in page and "FAIL" in page


def test_verdict_lists_each_failed_check():
    th = V.Thresholds()
    ok_obj = {"texels": 1000, "bias": 0.001, "rmse": 0.3, "z_pass": 0.9995, "mean_z2": 0.95,
              "judged": True, "alignment": {"t": [0.5, -1.0], "shift": [0.0, 0.0], "aligned": True}}
    bad_obj = dict(ok_obj, bias=-1.0, z_pass=0.5)
    atlas = dict(ok_obj, index=0, variance_from_bake=True, objects={"floor": ok_obj, "box": bad_obj})
    texel = {"atlases": [atlas], "z_critical": 5.2, "t_critical_alignment": 3.4}
    fails = V.verdict(texel, None, th)
    assert all('"box"' in f for f in fails) and len(fails) == 2
    cam = {"cameras": [{"name": "Camera", "delta_e": {"mean": 5.0}}]}
    assert any("Camera" in f for f in V.verdict(texel, cam, th))


def test_cli_validate_missing_folder_exits_2(tmp_path, capsys):
    from baker.cli import main

    assert main(["validate", str(tmp_path / "nope"), "--quiet"]) == 2
    assert "E-NO-BAKE" in capsys.readouterr().err


def test_cli_has_validate_and_bake_validate():
    from baker.cli import _parser

    p = _parser()
    a = p.parse_args(["validate", "out", "--spp", "64", "--fail-bias", "0.05", "--time-budget", "60"])
    assert a.spp == 64 and a.fail_bias == 0.05 and a.time_budget == 60
    assert p.parse_args(["bake", "--validate"]).validate is True


def test_package_re_exports_every_public_name():
    """``from baker import validate as V; V.name`` works for every name of the package's
    ``__all__`` (loaded from its module on first use), ``__all__`` is the defaults plus the
    lazily loaded names, and each comes from the module that holds it."""
    from baker.validate import defaults

    assert len(V.__all__) == len(set(V.__all__))
    light = [n for n in V.__all__ if n not in V._MODULE_OF]
    assert all(getattr(V, n) is getattr(defaults, n) for n in light)
    assert set(V.__all__) == set(light) | set(V._MODULE_OF)
    for name, module in V._MODULE_OF.items():
        assert getattr(V, name) is getattr(__import__(f"baker.validate.{module}", fromlist=["_"]), name)
    assert V.asdict(V.Thresholds())["bias"] == V.FAIL_BIAS  # dataclasses.asdict, as before
    with pytest.raises(AttributeError):
        V.no_such_name  # noqa: B018


# ----------------------------------------------------------------------------- Cornell box



def _needs_bpy():
    try:
        import bpy  # noqa: F401
    except ImportError:
        pytest.skip("bpy (Blender as a Python module) is not installed")


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """The bundled Cornell box baked raw (denoising off, 64 samples: the per-texel checks see
    the estimator itself) with its per-texel variance, and validated."""
    _needs_bpy()
    import baker

    from conftest import CORNELL_BLEND

    root = tmp_path_factory.mktemp("validate")
    out = root / "bake"
    res = baker.bake(CORNELL_BLEND, out=out, samples=64, denoise=False)
    assert (out / "variance_00.exr").is_file() and not (out / "lightmap_00_raw.exr").exists()
    t0 = time.perf_counter()
    rep = V.validate(out, root / "report_good")
    seconds = time.perf_counter() - t0
    return {"root": root, "bake": out, "report": rep, "seconds": seconds, "res": res}


@pytest.fixture(scope="module")
def denoised(good):
    """The bundled Cornell box at default settings (denoised), validated against the same
    Cycles reference."""
    import baker

    from conftest import CORNELL_BLEND

    out = good["root"] / "bake_default"
    res = baker.bake(CORNELL_BLEND, out=out)
    # same scene, same atlas settings: the same UVs, so the same Cycles reference. Its key is the
    # lightmapped .blend's hash, and Blender's files differ byte-wise between writes (pointers)
    assert np.array_equal(res.atlas.uvs, good["res"].atlas.uvs)
    shutil.copy2(good["bake"] / "lightmapped.blend", out / "lightmapped.blend")
    rep = V.validate(out, good["root"] / "report_default", reference=good["root"] / "report_good")
    return {"bake": out, "report": rep, "res": res}


def _defect(good, name, edit):
    """Copy the good bake, edit its lightmap, validate against the cached reference."""
    from baker.io import read_exr, write_exr

    src, dst = good["bake"], good["root"] / f"bake_{name}"
    if not dst.exists():
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("validation"))
        img = read_exr(dst / "lightmap_00.exr")
        write_exr(dst / "lightmap_00.exr", edit(img).astype(np.float32))
    rep = V.validate(dst, good["root"] / f"report_{name}", reference=good["root"] / "report_good")
    assert rep.data["settings"]["reference_reused"]
    return rep


def _object_mask(good, name):
    res = good["res"]
    tx = res.texels[0]
    o = [i for i, ob in enumerate(res.scene.objects) if ob.name == name][0]
    m = np.zeros(tx.height * tx.width, bool)
    m[tx.pixel[res.scene.tri_object[tx.triangle] == o]] = True
    return m.reshape(tx.height, tx.width)


def _worst_among_changed(rep, before, after, top=0.1):
    """Fraction of the report's worst texels that lie among the ``top`` most changed texels."""
    diff = np.abs(after - before).sum(axis=2)
    cut = np.quantile(diff[diff > 0], 1 - top)
    w = rep.data["texel"]["worst_texels"]
    return np.mean([diff[r["y"], r["x"]] >= cut for r in w])


@pytest.mark.blender
@pytest.mark.cycles
def test_good_cornell_bake_passes(good):
    rep = good["report"]
    d = rep.data
    print(json.dumps({"seconds": good["seconds"], "failures": rep.failures,
                      "atlas": {k: v for k, v in d["texel"]["atlases"][0].items()
                                if k not in ("objects", "images", "_images")},
                      "camera": d["camera"]["cameras"]}, indent=1, default=str))
    assert rep.passed, rep.failures
    a = d["texel"]["atlases"][0]
    assert a["variance_from_bake"] and a["texels"] > 50_000
    assert abs(a["bias"]) < V.FAIL_BIAS / 2
    for name, st in a["objects"].items():
        if st["judged"]:
            assert abs(st["bias"]) < V.FAIL_BIAS, name
    assert d["camera"]["view_transform"]["view"] == "AgX"
    assert d["camera"]["cameras"][0]["delta_e"]["mean"] < V.FAIL_DELTA_E * 0.8
    # the time it takes (budget: 3 minutes) is measured by scripts/bench.py --checks, not here
    folder = rep.report_dir
    for f in ("report.html", "report.json", V.REFERENCE_FILE):
        assert (folder / f).is_file()
    on_disk = json.loads((folder / "report.json").read_text())
    assert on_disk["passed"] is True and on_disk["texel"]["atlases"][0]["images"]
    assert not list(folder.parent.glob(".report_good.*"))  # no staging left behind


@pytest.mark.blender
@pytest.mark.cycles
def test_default_denoised_bake_passes(denoised):
    """The default bake (128 paths, denoised) passes: bias and RMSE judged on the denoised
    lightmap, the Z-test on the raw one beside it. (Against this 512-spp reference its RMSE
    reads 2.7-3.5 %; the converged reference of tests/test_cornell_reference.py says 2.5 %.)"""
    rep = denoised["report"]
    a = rep.data["texel"]["atlases"][0]
    print(json.dumps({k: v for k, v in a.items() if k not in ("objects", "_images", "images")},
                     default=str))
    assert rep.data["settings"]["reference_reused"]
    assert rep.passed, rep.failures
    assert a["denoised"] and a["variance_from_bake"]
    assert abs(a["bias"]) < 0.01, a["bias"]
    assert a["rmse"] < 0.05, a["rmse"]
    assert a["raw"]["rmse"] > 4 * a["rmse"]  # what the denoiser took away
    assert rep.data["thresholds"]["rmse"] == V.FAIL_RMSE_DENOISED
    for name, st in a["objects"].items():
        if st["judged"]:
            assert abs(st["bias"]) < 0.015, (name, st["bias"])
    assert all("raw" in w for w in rep.data["texel"]["worst_texels"])


@pytest.mark.blender
@pytest.mark.cycles
def test_shifted_denoised_lightmap_fails(denoised, good):
    """What ships is the denoised lightmap: a one-texel shift of it fails (the raw one beside it
    is untouched)."""
    from scipy.ndimage import shift

    from baker.io import read_exr, write_exr

    dst = good["root"] / "bake_default_shifted"
    shutil.copytree(denoised["bake"], dst, ignore=shutil.ignore_patterns("validation"))
    img = read_exr(dst / "lightmap_00.exr")
    write_exr(dst / "lightmap_00.exr", shift(img, (0, 1, 0), order=0, mode="nearest").astype(np.float32))
    rep = V.validate(dst, good["root"] / "report_default_shifted", reference=good["root"] / "report_good")
    assert not rep.passed
    assert any("offset" in f or "RMSE" in f for f in rep.failures), rep.failures


@pytest.mark.blender
@pytest.mark.cycles
def test_good_bake_without_saved_variance_passes(good):
    """Bakes that do not save their variance: the Z-test is reported, not judged."""
    dst = good["root"] / "bake_novar"
    shutil.copytree(good["bake"], dst, ignore=shutil.ignore_patterns("validation", "variance_*"))
    rep = V.validate(dst, good["root"] / "report_novar", reference=good["report"].report_dir)
    a = rep.data["texel"]["atlases"][0]
    assert not a["variance_from_bake"] and "estimated" in a["variance_source"]
    assert rep.passed, rep.failures


@pytest.mark.blender
@pytest.mark.cycles
def test_scaled_lightmap_fails_on_bias(good):
    rep = _defect(good, "scaled", lambda im: im * 1.3)
    assert not rep.passed
    a = rep.data["texel"]["atlases"][0]
    assert a["bias"] == pytest.approx(0.3, abs=0.02)
    judged = [n for n, st in a["objects"].items() if st["judged"]]
    for n in judged:
        assert any(f'object "{n}": bias +' in f for f in rep.failures), (n, rep.failures)
    assert rep.data["camera"]["cameras"][0]["delta_e"]["mean"] > V.FAIL_DELTA_E


@pytest.mark.blender
@pytest.mark.cycles
@pytest.mark.parametrize("scale,fails", [(1.04, True), (1.005, False)])
def test_small_scale_defects_either_side_of_the_bias_threshold(good, scale, fails):
    """The bias check's threshold (V.FAIL_BIAS, 2 %) is where it should be: a lightmap 4 % too
    bright fails on bias, one 0.5 % too bright passes (the good bake's bias is within 0.9 %).
    The same cached Cycles reference as the x1.3 defect: only the validation itself is paid."""
    rep = _defect(good, f"scaled_{scale}", lambda im: im * scale)
    a = rep.data["texel"]["atlases"][0]
    base = good["report"].data["texel"]["atlases"][0]["bias"]
    assert a["bias"] == pytest.approx((1 + base) * scale - 1, abs=2e-3)
    if fails:
        assert not rep.passed
        assert any("bias +" in f for f in rep.failures), rep.failures
    else:
        assert rep.passed, rep.failures


@pytest.mark.blender
@pytest.mark.cycles
def test_blurred_lightmap_fails_and_points_at_the_blurred_texels(good):
    from scipy.ndimage import gaussian_filter

    from baker.io import read_exr

    before = read_exr(good["bake"] / "lightmap_00.exr")
    rep = _defect(good, "blurred", lambda im: gaussian_filter(im, (1.5, 1.5, 0)))
    after = read_exr(good["root"] / "bake_blurred" / "lightmap_00.exr")
    assert not rep.passed
    assert any("smoother than its own sample variance" in f for f in rep.failures), rep.failures
    assert _worst_among_changed(rep, before, after) >= 0.5


@pytest.mark.blender
@pytest.mark.cycles
def test_shifted_lightmap_fails_and_says_offset(good):
    from scipy.ndimage import shift

    from baker.io import read_exr

    before = read_exr(good["bake"] / "lightmap_00.exr")
    rep = _defect(good, "shifted", lambda im: shift(im, (0, 1, 0), order=0, mode="nearest"))
    after = read_exr(good["root"] / "bake_shifted" / "lightmap_00.exr")
    assert not rep.passed
    off = [f for f in rep.failures if "offset" in f]
    assert off and any("along +x" in f for f in off), rep.failures
    moved = [st["alignment"]["shift"][0] for st in rep.data["texel"]["atlases"][0]["objects"].values()
             if st.get("alignment", {}).get("aligned") is False]
    assert moved and all(s > 0 for s in moved)  # the right direction: +x
    assert _worst_among_changed(rep, before, after) >= 0.5


@pytest.mark.blender
@pytest.mark.cycles
def test_blacked_out_object_fails_and_is_named(good):
    m = _object_mask(good, "shortBox")

    def black(im):
        im = im.copy()
        im[m] = 0
        return im

    rep = _defect(good, "black", black)
    assert not rep.passed
    a = rep.data["texel"]["atlases"][0]
    assert a["objects"]["shortBox"]["bias"] == pytest.approx(-1.0)
    named = {f.split('"')[1] for f in rep.failures if f.startswith("object")}
    assert named == {"shortBox"}, rep.failures
    worst = rep.data["texel"]["worst_texels"]
    assert all(w["object"] == "shortBox" for w in worst)
    assert all(m[w["y"], w["x"]] for w in worst)
    x0, y0, x1, y1 = a["objects"]["shortBox"]["failing_box"]
    ys, xs = np.nonzero(m)
    assert xs.min() <= x0 <= x1 <= xs.max() and ys.min() <= y0 <= y1 <= ys.max()


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


@pytest.mark.blender
@pytest.mark.cycles
def test_report_opens_in_headless_chromium(good, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install chromium; .ci/run installs it)")
    folder = good["report"].report_dir
    page = (folder / "report.html").read_text()
    probe = folder / "_probe.html"  # same folder: the images resolve as in the report
    probe.write_text(page.replace("</body>", "<script>window.addEventListener('load',()=>{"
                                  "for(const i of document.images)i.setAttribute('data-ok',"
                                  "(i.complete&&i.naturalWidth>0)?'yes':'no');"
                                  "document.body.setAttribute('data-probe','done');});</script></body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000"]
    try:
        dom = subprocess.run([exe, *flags, "--dump-dom", probe.as_uri()], capture_output=True,
                             text=True, timeout=120).stdout
        shot = tmp_path / "report.png"
        subprocess.run([exe, *flags, f"--screenshot={shot}", "--window-size=1400,1000",
                        (folder / "report.html").as_uri()], capture_output=True, timeout=120)
    finally:
        probe.unlink()
    assert 'data-probe="done"' in dom
    n_ok, n_bad = dom.count('data-ok="yes"'), dom.count('data-ok="no"')
    assert n_ok >= 8 and n_bad == 0, (n_ok, n_bad)
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"), np.float64)
    assert img.std() > 10  # not blank


# ----------------------------------------------------------------------------- bounce limits

@pytest.fixture(scope="module")
def bright_box(tmp_path_factory):
    """A closed cube (2 m, normals inwards, albedo 0.8) lit by a point light inside, baked with
    one bounce and unbounded (16 samples, 12 texels/m: 4056 compared texels)."""
    _needs_bpy()
    import bmesh
    import bpy

    import baker
    from _cycles_ref import add_light, principled, save

    root = tmp_path_factory.mktemp("bounces")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bright = principled(bpy, "bright", base=(0.8, 0.8, 0.8))
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    box = bpy.context.object
    box.name = "Box"
    bm = bmesh.new()
    bm.from_mesh(box.data)
    bmesh.ops.reverse_faces(bm, faces=bm.faces)
    bm.to_mesh(box.data)
    bm.free()
    box.data.materials.append(bright)
    add_light(bpy, "POINT", (0.2, -0.1, 0.3), energy=50.0)
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
    bpy.context.scene.world = world
    src = save(bpy, root / "box.blend")
    for name, bounces in (("capped", 1), ("unbounded", None)):
        baker.bake(src, out=root / name, samples=16, bounces=bounces, texels_per_unit=12,
                   denoise=False)
    return root


@pytest.mark.blender
@pytest.mark.cycles
def test_capped_bake_reports_its_truncation_gap_and_unbounded_none(bright_box):
    """In a closed box of albedo rho every reflected photon lands on the box again, so the
    area-mean irradiance of bounce n is rho^n times the direct one: one bounce gets (1 + rho),
    unbounded 1 / (1 - rho), and the capped bake is 1 - rho^2 = 36 % of the light, a gap of
    -64 %. It is judged at its own cap (bias ~0, not -64 %)."""
    rho = 0.8
    capped = V.validate(bright_box / "capped", spp=16, cameras=False, time_budget=None)
    d = capped.data
    tr = d["truncation"]
    print(json.dumps({"truncation": tr, "bias": d["texel"]["atlases"][0]["bias"]}))
    assert d["settings"]["bounces"] == 1 and d["settings"]["bake_bounces"] == 1
    assert abs(d["texel"]["atlases"][0]["bias"]) < 0.02
    assert tr["bake_bounces"] == 1 and tr["reference_bounces"] == V.UNBOUNDED_BOUNCES
    assert tr["gap"] == pytest.approx(-rho ** 2, abs=0.02) and tr["flagged"]
    assert tr["seeds"] == V.TRUNCATION_SEEDS and not tr["reference_reused"]
    assert any("truncation gap -6" in w for w in d["warnings"]), d["warnings"]
    assert capped.passed, capped.failures  # information, not a failure
    folder = capped.report_dir
    assert (folder / V.REFERENCE_UNBOUNDED_FILE).is_file()
    assert "id='truncation'" in (folder / "report.html").read_text()
    assert json.loads((folder / "report.json").read_text())["truncation"]["flagged"] is True
    # both references are cached, each under its own key
    again = V.validate(bright_box / "capped", spp=16, cameras=False, time_budget=None)
    assert again.data["settings"]["reference_reused"] and again.data["truncation"]["reference_reused"]
    assert again.data["truncation"]["gap"] == pytest.approx(tr["gap"], abs=1e-12)

    free = V.validate(bright_box / "unbounded", spp=16, cameras=False, time_budget=None)
    d = free.data
    assert d["truncation"] is None and d["settings"]["bake_bounces"] is None
    assert d["settings"]["bounces"] == V.UNBOUNDED_BOUNCES
    assert abs(d["texel"]["atlases"][0]["bias"]) < 0.02
    assert not any("truncation" in w for w in d["warnings"])
    assert not (free.report_dir / V.REFERENCE_UNBOUNDED_FILE).exists()
    assert free.passed, free.failures
