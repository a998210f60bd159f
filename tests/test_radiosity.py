"""Radiosity (issue 5): Monte Carlo form factors against closed forms, reciprocity, closure,
the furnace, the three solvers, matrix-free gathering, relighting.

Statistical assertions use fixed seeds and |Z| < 4 (two-sided ~6e-5) unless said otherwise.
A form factor estimated from N rays has variance F (1 - F) / N.
"""

import json

import numpy as np
import pytest

import baker
from baker.color import LUMA
from baker.integrators.radiosity import solve
from baker.relight import relight
from baker.scene import Light, Material, from_objects
from baker.validate import compared_texels

from _scenes import box_inside, mat4, quad
from conftest import CORNELL_OBJ, z_within


def bake(scene, **kw):
    kw.setdefault("samples", 64)
    kw.setdefault("bounces", 1)
    return baker.bake(scene, write=False, method="radiosity", **kw)


def patch_objects(res) -> np.ndarray:
    """(P,) object of every texel patch (-1: fallback patches)."""
    T = res.transport
    obj = np.concatenate([res.scene.tri_object[tx.triangle] for tx in res.texels])
    out = np.full(T.num_patches, -1)
    out[T.source_patch[:len(T.texel_pixel)]] = obj
    return out


def object_ff(res, a, b):
    """Area-weighted form factor from object a to object b, and the rays it rests on."""
    T = res.transport
    po = patch_objects(res)
    rows = T.F.astype(np.float64) @ (po == b).astype(float)
    w = T.area * (po == a)
    f = float(w @ rows / w.sum())
    n = int((T.source_patch[:len(T.texel_pixel)] >= 0)[po[T.source_patch[:len(T.texel_pixel)]] == a].sum())
    return f, n * res.manifest["settings"]["samples"]


def two_parallel_squares():
    return from_objects([quad("A", (0.5, 0.5, 0), 0.5), quad("B", (0.5, 0.5, 1.0), 0.5, normal_z=-1)],
                        [Material("g")])


def perpendicular_squares():
    a = quad("A", (0.5, 0.5, 0), 0.5)
    b = dict(name="B", positions=[[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1]],
             triangles=[[0, 1, 2], [0, 2, 3]], material=[0, 0])
    return from_objects([a, b], [Material("g")])


def disk(name, r, z, up, n=96):
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    p = np.vstack([[0, 0, z], np.column_stack([r * np.cos(ang), r * np.sin(ang), np.full(n, z)])])
    t = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])
    if not up:
        t = t[:, ::-1]
    return dict(name=name, positions=p, triangles=t, material=[0] * n)


def test_parallel_unit_squares():
    """Two unit squares one unit apart, facing each other: F = 0.1998 (Howell C-11)."""
    res = bake(two_parallel_squares(), texels_per_unit=32)
    f, n = object_ff(res, 0, 1)
    z_within(f, np.sqrt(f * (1 - f) / n), 0.19982)


def test_perpendicular_squares_sharing_an_edge():
    """Unit squares at a right angle sharing an edge: F = 0.20004 (Howell C-14)."""
    res = bake(perpendicular_squares(), texels_per_unit=32)
    f, n = object_ff(res, 0, 1)
    z_within(f, np.sqrt(f * (1 - f) / n), 0.20004)


def test_coaxial_disks():
    """Coaxial parallel disks r1 = 0.5 (receiving from) r2 = 0.3 at distance h = 0.8:
    F = (X - sqrt(X^2 - 4 (R2/R1)^2)) / 2, X = 1 + (1 + R2^2) / R1^2 (Howell C-41)."""
    r1, r2, h = 0.5, 0.3, 0.8
    sc = from_objects([disk("D1", r1, 0.0, True), disk("D2", r2, h, False)], [Material("g")])
    res = bake(sc, texels_per_unit=40)
    R1, R2 = r1 / h, r2 / h
    X = 1 + (1 + R2 ** 2) / R1 ** 2
    expected = 0.5 * (X - np.sqrt(X * X - 4 * (R2 / R1) ** 2))
    f, n = object_ff(res, 0, 1)
    # the 96-gon's area is 0.07 % short of the disk's: well inside the tolerance
    z_within(f, np.sqrt(f * (1 - f) / n), expected)
    f21, n21 = object_ff(res, 1, 0)
    z_within(f21, np.sqrt(f21 * (1 - f21) / n21), expected * r1 ** 2 / r2 ** 2)


def test_reciprocity():
    """A_I F_IJ = A_J F_JI, between the two disks' objects and between blocks of patches: each
    disk split into its inner disk and outer ring of equal area (r < R / sqrt 2), for the four
    block pairs across the gap. The two sides are independent estimates (rays from I, rays from
    J): Z on their difference, with a power guard (standard errors below 1.5 % of A F for the
    objects, 4 % for the blocks, so a 10 % / 20 % asymmetry shows at Z > 4). A hit assigned to
    the wrong patch (say the wrong texel row) moves light between the blocks one way only, and
    breaks it; a form factor of an area-weighted row with cosine rays cannot."""
    r1, r2, h = 0.5, 0.3, 0.8
    sc = from_objects([disk("D1", r1, 0.0, True), disk("D2", r2, h, False)], [Material("g")])
    res = bake(sc, texels_per_unit=40)
    po = patch_objects(res)
    T = res.transport
    a1, a2 = T.area[po == 0].sum(), T.area[po == 1].sum()
    f12, n12 = object_ff(res, 0, 1)
    f21, n21 = object_ff(res, 1, 0)
    diff = a1 * f12 - a2 * f21
    se = np.hypot(a1 * np.sqrt(f12 * (1 - f12) / n12), a2 * np.sqrt(f21 * (1 - f21) / n21))
    assert se < 0.015 * a1 * f12, (se, a1 * f12)
    z_within(diff, se, 0.0)
    # blocks of patches: inner disk (2 o) and outer ring (2 o + 1) of object o
    S = len(T.texel_pixel)
    src = T.source_patch[:S]
    pos = np.concatenate([tx.position for tx in res.texels]).astype(np.float64)
    n_src = np.bincount(src, minlength=T.num_patches)
    radius = np.bincount(src, np.hypot(pos[:, 0], pos[:, 1]), minlength=T.num_patches) / np.maximum(n_src, 1)
    block = np.where(po >= 0, 2 * po + (radius >= np.where(po == 0, r1, r2) / np.sqrt(2)), -1)
    F = T.F.astype(np.float64).tocsr()
    spp = res.manifest["settings"]["samples"]

    def af(i, j):
        """A_I F_IJ and its standard error (F_IJ from n_I rays)."""
        w = T.area * (block == i)
        f = float(w @ (F @ (block == j).astype(np.float64)) / w.sum())
        return w.sum() * f, w.sum() * np.sqrt(f * (1 - f) / (n_src[block == i].sum() * spp))

    pairs = [(i, j) for i in (0, 1) for j in (2, 3)]
    fwd, back = np.array([af(i, j) for i, j in pairs]), np.array([af(j, i) for i, j in pairs])
    se = np.hypot(fwd[:, 1], back[:, 1])
    assert (se < 0.04 * fwd[:, 0]).all(), se / fwd[:, 0]
    z_within(fwd[:, 0] - back[:, 0], se, 0.0)


def test_closure_in_a_closed_box():
    """Inside a closed box every ray lands on a patch: each row of F sums to 1."""
    sc = from_objects([box_inside("box")], [Material("g")])
    res = bake(sc, texels_per_unit=8, samples=32)
    rows = np.asarray(res.transport.F.sum(axis=1)).ravel()
    assert res.stats["radiosity"]["fallback_patches"] == 0
    assert np.allclose(rows, 1.0, atol=1e-5), (rows.min(), rows.max())


@pytest.mark.parametrize("solver", ["jacobi", "gauss-seidel", "progressive"])
def test_furnace(solver):
    """Closed box of albedo rho emitting Le everywhere: every texel = Le / (1 - rho), with the
    leak guard on (texel points sit inside their triangles, so none is moved out of the box)."""
    rho, Le = 0.5, 1.0
    sc = from_objects([box_inside("box")], [Material("glow", (rho,) * 3, emission=(Le,) * 3)])
    res = bake(sc, texels_per_unit=12, samples=16, bounces=64, tolerance=1e-8, solver=solver)
    assert not any(tx.moved.any() for tx in res.texels)
    v = np.concatenate([img.reshape(-1, 3)[tx.pixel[tx.valid]] for img, tx in zip(res.lightmaps, res.texels)])
    T = res.transport
    D, G = T.D[0][:, 0].astype(np.float64), T.G[0][:, 0].astype(np.float64)
    # t = D + u, u = G + rho F u: the mean texel is ~ mean(D) + mean(G) / (1 - rho), and the
    # per-texel estimates are independent
    se = np.sqrt(D.var() + G.var() / (1 - rho) ** 2) / np.sqrt(len(D))
    z_within(v[:, 0].mean(), se, Le / (1 - rho))
    assert np.all(np.abs(v[:, 0] / (Le / (1 - rho)) - 1) < 0.2)  # 16 samples per texel
    r = res.stats["radiosity"]["residuals"]
    assert r[-1] < 1e-8 and len(r) == res.stats["radiosity"]["iterations"]


def test_solvers_agree_and_jacobi_counts_bounces():
    """On a random contraction the three solvers reach the same solution; Jacobi with a
    bounce cap n is exactly the Neumann series d + M d + ... + M^n d."""
    import scipy.sparse as sp

    rng = np.random.default_rng(0)
    P = 400
    F = sp.random(P, P, density=0.05, random_state=1, format="csr")
    F = sp.diags(1.0 / np.asarray(F.sum(1)).ravel()) @ F * 0.9
    rho = rng.uniform(0.2, 0.8, (P, 3))
    d = rng.uniform(0, 1, (P, 3))
    area = rng.uniform(0.5, 1.5, P)
    ref = np.column_stack([sp.linalg.spsolve((sp.identity(P) - F @ sp.diags(rho[:, c])).tocsc(), d[:, c])
                           for c in range(3)])
    for s in ("jacobi", "gauss-seidel", "progressive"):
        t, res = solve(F, rho, d, area, solver=s, bounces=1000, tolerance=1e-10)
        assert np.allclose(t, ref, rtol=1e-7), s
        assert res[-1] < 1e-10
    t, _ = solve(F, rho, d, area, solver="jacobi", bounces=2, tolerance=0)
    m = lambda x: F @ (rho * x)  # noqa: E731
    assert np.allclose(t, d + m(d) + m(m(d)))


def two_lights():
    return from_objects([quad("floor", (0, 0, 0), 1.0), quad("wall", (0, 1, 0.5), 0.5)],
                        [Material("grey", (0.7, 0.7, 0.7))],
                        lights=(Light("A", "POINT", (1, 1, 1), 500.0, mat4([0.3, -0.2, 1.0])),
                                Light("B", "POINT", (1, 0.5, 0.2), 300.0, mat4([-0.4, 0.4, 0.7]))))


def test_matrix_free_matches_the_matrix():
    """Above the memory limit the bake re-traces the same rays each bounce: same texels,
    a warning, no transport."""
    sc = two_lights()
    a = bake(sc, texels_per_unit=16, samples=16, bounces=4, tolerance=1e-12)
    b = bake(sc, texels_per_unit=16, samples=16, bounces=4, tolerance=1e-12, memory_limit=1e3)
    assert b.transport is None and b.stats["radiosity"]["matrix_free"]
    assert any("matrix-free" in w for w in b.manifest["warnings"])
    assert np.allclose(a.lightmaps[0], b.lightmaps[0], rtol=1e-4, atol=1e-6)


def test_patches_of_texel_blocks():
    """2 x 2 texel patches: fewer patches, the same light within noise (the first bounce keeps
    texel resolution; only bounces beyond it come from the blocks)."""
    sc = two_lights()
    a = bake(sc, texels_per_unit=16, samples=32, bounces=4)
    b = bake(sc, texels_per_unit=16, samples=32, bounces=4, patch_size=2)
    ra, rb = a.stats["radiosity"], b.stats["radiosity"]
    assert rb["patch_size"] == 2 and rb["texel_patches"] < 0.4 * ra["texel_patches"]
    ma, mb = a.lightmaps[0].mean(), b.lightmaps[0].mean()
    assert abs(mb / ma - 1) < 0.01


def forbid_ray_queries(monkeypatch) -> None:
    """Make every ray query (and building the Embree scene) raise: what runs now traces no ray."""
    from baker.accel import Accel

    def traced(*a, **kw):
        raise AssertionError("a ray was traced (or an Embree scene built) where none may be")

    for name in ("__init__", "intersect", "occluded"):
        monkeypatch.setattr(Accel, name, traced)


def test_relight_double_and_zero(tmp_path, monkeypatch):
    """Doubling one emitter's strength doubles its part of every texel, without tracing a ray
    (ray queries raise during the relight); strength 0 gives the bake of the scene without it;
    the relit folder has the bake's format. (How long relighting takes against the bake is
    measured by scripts/bench.py --checks.)"""
    sc = two_lights()
    out = tmp_path / "bake"
    baker.bake(sc, out=out, method="radiosity", samples=32, bounces=4, texels_per_unit=16)
    m = json.loads((out / "manifest.json").read_text())
    assert m["transport"] == "transport.npz" and (out / "transport.npz").is_file()
    assert [e["name"] for e in m["emitters"]] == ["A", "B"]
    # both doubled: every texel doubles, and no ray is traced for it
    forbid_ray_queries(monkeypatch)
    relight(out, {"A": 2.0, "B": 2.0}, out=tmp_path / "x2")
    monkeypatch.undo()
    from baker.io import read_exr

    base = read_exr(out / "lightmap_00.exr")
    x2 = read_exr(tmp_path / "x2" / "lightmap_00.exr")
    lit = base > 1e-6
    assert np.allclose(x2[lit] / base[lit], 2.0, rtol=1e-3)
    # A off: the lightmap of B alone
    relight(out, {"A": 0.0}, out=tmp_path / "b_only")
    only_b = from_objects([quad("floor", (0, 0, 0), 1.0), quad("wall", (0, 1, 0.5), 0.5)],
                          [Material("grey", (0.7, 0.7, 0.7))], lights=(sc.lights[1],))
    ref = baker.bake(only_b, write=False, method="radiosity", samples=32, bounces=4, texels_per_unit=16)
    got = read_exr(tmp_path / "b_only" / "lightmap_00.exr")
    assert np.allclose(got, ref.lightmaps[0], rtol=1e-4, atol=1e-7)
    m2 = json.loads((tmp_path / "b_only" / "manifest.json").read_text())
    assert m2["relight"]["scales"] == {"A": 0.0, "B": 1.0}
    assert (tmp_path / "b_only" / "transport.npz").is_file()
    # in place, scale 1 again: the bake, bit for bit
    relight(out, {"A": 1.0})
    assert np.array_equal(read_exr(out / "lightmap_00.exr"), base)


def test_relight_by_one_factor_scales_the_finished_lightmaps(tmp_path, monkeypatch):
    """Every strength times one factor c: the relit lightmaps are the folder's own times c
    (no denoiser runs: it raises here), and they equal what denoising, dilating and stitching
    the relit texels gives (the finishing's scale-equivariance), to float rounding; a chain of
    relights scales from what the folder holds. A half-float bake is finished again (its
    rounded EXR is not scaled). Mutations caught: scaling by s instead of s / now (the chain
    gives 4x), skipping the fast path's ratio check (A=2, B=1 would come out 2x everywhere)."""
    import baker.denoise as D
    from baker.io import read_exr
    from baker.relight import _finished
    from baker.integrators.radiosity import Transport

    sc = two_lights()
    out = tmp_path / "bake"
    baker.bake(sc, out=out, method="radiosity", samples=16, bounces=3, texels_per_unit=12)
    base = read_exr(out / "lightmap_00.exr")

    def no_denoise(*a, **kw):
        raise AssertionError("relight by one factor ran the denoiser")

    monkeypatch.setattr(D, "denoise_atlas", no_denoise)
    m = relight(out, {"A": 3.0, "B": 3.0}, out=tmp_path / "x3")
    monkeypatch.undo()
    assert m["relight"]["images"] == "scaled"
    x3 = read_exr(tmp_path / "x3" / "lightmap_00.exr")
    assert np.allclose(x3, 3.0 * base, rtol=1e-6, atol=0)
    # what the long way gives: the relit texels denoised, dilated, stitched
    tp = Transport.load(out / "transport.npz", form_factors=False)
    manifest = json.loads((out / "manifest.json").read_text())
    values, _ = tp.relit_values(np.array([3.0, 3.0]))
    ref = _finished(tp, manifest, out, tp.images(values), True)[0]
    assert np.abs(x3 - ref).max() <= 1e-5 * np.abs(ref).max()
    # a chain: x3, then A=6 B=6 (x2 of what the folder holds), then A=6 B=3 (not one factor)
    m = relight(tmp_path / "x3", {"A": 6.0, "B": 6.0}, out=tmp_path / "x6")
    assert m["relight"]["images"] == "scaled"
    assert np.allclose(read_exr(tmp_path / "x6" / "lightmap_00.exr"), 6.0 * base, rtol=1e-6)
    m = relight(tmp_path / "x6", {"B": 3.0}, out=tmp_path / "mixed")
    assert m["relight"]["images"] == "finished" and m["relight"]["scales"] == {"A": 6.0, "B": 3.0}
    mixed = read_exr(tmp_path / "mixed" / "lightmap_00.exr")
    ref = _finished(tp, manifest, out, tp.images(tp.relit_values(np.array([6.0, 3.0]))[0]), True)[0]
    assert np.array_equal(mixed, ref)
    # half floats: finished again, not scaled from the rounded file
    half = tmp_path / "half"
    baker.bake(sc, out=half, method="radiosity", samples=16, bounces=3, texels_per_unit=12, exr_half=True)
    m = relight(half, {"A": 2.0, "B": 2.0}, out=tmp_path / "half2")
    assert m["relight"]["images"] == "finished"


def test_relight_cli_and_errors(tmp_path):
    from baker.cli import main

    out = tmp_path / "b"
    baker.bake(two_lights(), out=out, method="radiosity", samples=8, bounces=2, texels_per_unit=8)
    assert main(["relight", str(out), "--emitter", "B=3", "--out", str(tmp_path / "c"), "--quiet"]) == 0
    assert main(["relight", str(out), "--emitter", "nope=1", "--quiet"]) == 2
    assert main(["relight", str(out), "--emitter", "A=-1", "--quiet"]) == 2
    path = tmp_path / "p"
    baker.bake(two_lights(), out=path, samples=4, bounces=1, texels_per_unit=8)
    assert main(["relight", str(path), "--emitter", "A=2", "--quiet"]) == 2  # a path-traced bake


def test_bad_radiosity_settings():
    from baker.errors import SettingsError

    with pytest.raises(SettingsError):
        bake(two_lights(), solver="conjugate")


# ----------------------------------------------------------------------------- Cornell box

def _per_object(res, ref, ref_var=None):
    """{object: (bias, relative RMSE corrected for the reference's noise, n)}."""
    tx = res.texels[0]
    ok = compared_texels(res.scene, tx)  # the validator's texels
    b = res.lightmaps[0].reshape(-1, 3)[tx.pixel].astype(np.float64) @ LUMA
    c = ref.reshape(-1, 3)[tx.pixel].astype(np.float64) @ LUMA
    v = np.zeros_like(c) if ref_var is None else ref_var.reshape(-1)[tx.pixel]
    obj = res.scene.tri_object[tx.triangle]
    out = {}
    for i, o in enumerate(res.scene.objects):
        m = ok & (obj == i)
        if m.sum() > 100 and c[m].sum() > 0:
            mse = max(float(np.mean((b[m] - c[m]) ** 2) - np.mean(v[m])), 0.0)
            out[o.name] = (b[m].sum() / c[m].sum() - 1.0, np.sqrt(mse) / c[m].mean(), int(m.sum()))
    return out


@pytest.mark.cycles
def test_cornell_radiosity_matches_the_path_tracer(tmp_path):
    """Same scene, same texels, at a coarse 24 texels/m: radiosity vs the path tracer (512
    paths per texel), the two solvers' raw estimates (the denoiser is the same for both), within
    1 % per object (measured +0.1..+0.9 %; with the full-texel footprint baker had before,
    up to +1.6 %: texels straddling the edge of the light's 1 cm gap). Slow (about a minute on 2
    cores), so marked with the slow comparisons; also relights it."""
    import dataclasses

    rad = baker.bake(CORNELL_OBJ, out=tmp_path / "r", method="radiosity", samples=64, bounces=8,
                     texels_per_unit=24)
    pt = baker.bake(CORNELL_OBJ, write=False, samples=512, bounces=8, texels_per_unit=24, seed=1)
    assert rad.raw and pt.raw
    rad = dataclasses.replace(rad, lightmaps=rad.raw)
    stats = _per_object(rad, pt.raw[0])
    assert len(stats) >= 7, stats
    for name, (bias, rmse, n) in stats.items():
        assert abs(bias) < 0.01, f"{name}: bias {bias:+.4f} over {n} texels (rel. RMSE {rmse:.3f})"
    # relighting (its share of the bake's time: scripts/bench.py --checks)
    assert_light_doubled(tmp_path / "r", tmp_path / "r2")


def assert_light_doubled(folder, out) -> None:
    """Relight the radiosity bake in ``folder`` with its "light" doubled into ``out``: every lit
    texel doubles (to 1e-3). (How long it takes against the bake: scripts/bench.py --checks.)"""
    from baker.io import read_exr

    relight(folder, {"light": 2.0}, out=out)
    a, b = read_exr(folder / "lightmap_00.exr"), read_exr(out / "lightmap_00.exr")
    lit = a > 1e-6
    assert np.allclose(b[lit] / a[lit], 2.0, rtol=1e-3)


def test_default_solve_reaches_the_infinite_bounce_answer():
    """Furnace of albedo 0.9 at default settings (no bounce cap, default tolerance): Jacobi
    runs until the bounces left are below the tolerance, not until the last bounce is (at
    albedo 0.9 those differ 10x), so the mean texel is Le / (1 - rho) = 10 within its noise
    and ~1e-3 (one bounce of 1e-4 would stop 0.1 % short)."""
    rho, Le = 0.9, 1.0
    sc = from_objects([box_inside("box")], [Material("glow", (rho,) * 3, emission=(Le,) * 3)])
    res = baker.bake(sc, write=False, method="radiosity", texels_per_unit=8, samples=16,
                     denoise=False)
    assert res.manifest["settings"]["bounces"] is None
    v = np.concatenate([img.reshape(-1, 3)[tx.pixel[tx.valid]] for img, tx in zip(res.lightmaps, res.texels)])
    T = res.transport
    D, G = T.D[0][:, 0].astype(np.float64), T.G[0][:, 0].astype(np.float64)
    se = np.sqrt(D.var() + G.var() / (1 - rho) ** 2) / np.sqrt(len(D))
    assert se < 0.01 * Le / (1 - rho)
    z_within(v[:, 0].mean(), np.hypot(se, 1e-3 * Le / (1 - rho)), Le / (1 - rho))
    r = res.stats["radiosity"]["residuals"]
    assert 1e-6 < r[-1] < 1e-4 * 0.15, r[-1]  # stopped on the series' rest, r[-1] / (1 - 0.9)


def test_relight_is_a_sum_of_the_stored_per_emitter_solutions(tmp_path, monkeypatch):
    """A bake stores each emitter's solution (transport.npz): relighting sums them -- no solve
    (the solvers raise during the relight) -- and the sum is the re-solve's answer up to
    float32 rounding; the bake's own values come back bit for bit at strengths 1. A transport
    without them (version 1) is still relit, by a solve."""
    from baker.integrators.radiosity import solver as S
    from baker.integrators.radiosity import Transport

    sc = two_lights()
    out = tmp_path / "bake"
    baker.bake(sc, out=out, method="radiosity", samples=16, bounces=6, texels_per_unit=12,
               tolerance=1e-12)  # no early stop: a re-solve runs the same iterations
    full = Transport.load(out / "transport.npz")
    assert full.values is not None and full.emitter_values.shape == (2, len(full.texel_pixel), 3)
    lean = Transport.load(out / "transport.npz", form_factors=False)
    assert lean.F is None and lean.G is None and lean.D is None and lean.solves_by_sum()
    assert np.array_equal(lean.relit_values([1.0, 1.0])[0], full.values)
    for s in ([2.0, 0.5], [0.0, 3.0], [1.0, 0.0]):
        got, res = lean.relit_values(s)
        ref, _ = full.texel_values(s)
        assert res == [] and np.allclose(got, ref, rtol=1e-5, atol=1e-7 * np.abs(ref).max()), s

    def no_solve(*a, **kw):
        raise AssertionError("relight solved where the stored solutions add up")

    monkeypatch.setattr(S, "solve", no_solve)
    monkeypatch.setattr(S, "solve_each", no_solve)
    m = relight(out, {"A": 2.0, "B": 0.5}, out=tmp_path / "sum")
    monkeypatch.undo()
    assert m["relight"]["solved"] is False and m["relight"]["iterations"] == 0
    # an old transport (no stored solutions) is solved again, to the same light
    old = tmp_path / "old"
    old.mkdir()
    for f in out.iterdir():
        if f.name != "transport.npz":
            (old / f.name).write_bytes(f.read_bytes())
    z = dict(np.load(out / "transport.npz"))
    for k in ("values", "emitter_values"):
        z.pop(k)
    z["version"] = np.array(1)
    np.savez(old / "transport.npz", **z)
    m = relight(old, {"A": 2.0, "B": 0.5}, out=tmp_path / "old2")
    assert m["relight"]["solved"] is True and m["relight"]["iterations"] > 0
    from baker.io import read_exr

    a, b = read_exr(tmp_path / "sum" / "lightmap_00.exr"), read_exr(tmp_path / "old2" / "lightmap_00.exr")
    assert np.allclose(a, b, rtol=1e-4, atol=1e-6 * a.max())
