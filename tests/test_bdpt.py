"""Bidirectional path tracing (``--method bdpt``): closed forms, the MIS weights, each technique
alone, the path tracer and light tracing, a caustic, determinism and the bake's outputs.

Every Monte Carlo assertion is a Z-test at fixed seeds with its significance in the comment,
and a power guard (the standard error it can resolve). A bdpt texel's variance comes from
16 independent batches (`bdpt.BATCHES`): its Z is t-distributed with about 15 degrees of
freedom, so per-texel tail bounds allow P(|t_15| > 3) ~ 0.9 %.
"""

import dataclasses
import json

import numpy as np
import pytest

import baker
from baker.integrators import bdpt_bake
from baker.integrators.bdpt import delta_masks, mis_weight, technique_validity
from baker.scene import Light, Material, from_objects

from _scenes import box_inside, mat4, quad, rect_form_factor
from conftest import CORNELL_OBJ

P, SIZE, HEIGHT = 400.0, 0.5, 1.0  # the area light over a plane: power, side, height


def _rect_ff(px, py, x0, x1, y0, y1, d):
    """Form factor from points (px, py) of a plane to a parallel rectangle at height d."""
    def f(a, b):
        return np.sign(a) * np.sign(b) * rect_form_factor(np.abs(a), np.abs(b), d)

    return f(x1 - px, y1 - py) - f(x0 - px, y1 - py) - f(x1 - px, y0 - py) + f(x0 - px, y0 - py)


_SETTINGS = bdpt_bake.BDPTBake.settings


def _technique(monkeypatch, **kw):
    """Run the bdpt bakes that follow with these `BDPTSettings` fields changed (from the bake's)."""
    monkeypatch.setattr(bdpt_bake.BDPTBake, "settings", staticmethod(
        lambda cfg: dataclasses.replace(_SETTINGS(cfg), **kw)))


def _totals(film, rows=slice(None)):
    """(total (3,), its standard error (3,)) over a film's texels ``rows`` (independent texels)."""
    return film.mean()[rows].sum(axis=0), np.sqrt(film.variance_of_mean()[rows].sum(axis=0))


def _whole_footprints(res):
    """(V,) bool: valid texels whose whole footprint lies inside their own triangle, every cell
    visible -- where light tracing's deposits cover the texel's measure (elsewhere the jitter
    clamps points onto an edge, which only texel subpaths reach)."""
    from baker.raster import FULL_FOOTPRINT, TexelJitter

    tx = res.texels[0]
    rows = np.flatnonzero(tx.valid)
    p = np.asarray(res.scene.positions, float)[np.asarray(res.scene.triangles)]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    jit = TexelJitter(res.scene, res.atlas, n / np.linalg.norm(n, axis=1, keepdims=True), 1.0)
    inside = tx.visible[rows] == FULL_FOOTPRINT
    for corner in ((0, 0), (1, 0), (0, 1), (1, 1)):
        j = np.clip(np.tile(np.array(corner, float), (len(rows), 1)), 1e-6, 1 - 1e-6)
        _, _, bary = jit.points(tx, rows, j)
        inside &= np.column_stack([1 - bary.sum(axis=1), bary]).min(axis=1) > 1e-9
    return inside


# ----------------------------------------------------------------------------- MIS weights


def test_mis_weights_sum_to_one_on_random_paths():
    """For random paths of every length (random densities over 12 decades, delta vertices and
    lights, x_0 in or out of its region, hittable or not), the weights `mis_weight` gives the
    techniques that can make the path sum to 1 (to 1e-9), and those that cannot are not asked;
    exact, not statistical. The estimator computes every technique's weight with this function
    from the same per-vertex densities (the tests below check that it does: each technique
    alone and weighted estimate the same)."""
    rng = np.random.default_rng(0)
    for n in range(2, 8):
        m = 2000
        pf = 10.0 ** rng.uniform(-6, 6, (m, n))
        pr = 10.0 ** rng.uniform(-6, 6, (m, n))
        delta = rng.random((m, n)) < 0.3
        delta[:, 0] = delta[:, -1] = False
        light_delta = rng.random(m) < 0.3
        valid = technique_validity(delta, rng.random(m) < 0.7, ~light_delta & (rng.random(m) < 0.7))
        df, dr = delta_masks(delta, light_delta)
        w = np.column_stack([mis_weight(pf, pr, df, dr, valid, t, 64.0, 1e5) for t in range(n + 1)])
        total = np.where(valid, w, 0.0).sum(axis=1)
        some = valid.any(axis=1)
        assert np.allclose(total[some], 1.0, rtol=1e-9, atol=0), n
        assert (w[valid] > 0).mean() > 0.5  # the heuristic shares: not one technique everywhere
    # the power heuristic of two techniques, with the sample counts: (n_a p_a)^2 / sum
    pf, pr = np.array([[2.0, 3.0]]), np.array([[5.0, 7.0]])
    ok = np.ones((1, 3), bool)
    z = np.zeros((1, 2), bool)
    w1 = mis_weight(pf, pr, z, z, ok, 1, 4.0, 10.0)
    p = np.array([10 * 5 * 7, 4 * 2 * 7, 4 * 2 * 3], float)
    assert np.isclose(w1[0], p[1] ** 2 / (p ** 2).sum())


def test_every_techniques_densities_are_the_paths_own(monkeypatch):
    """The weights of one path agree across techniques only if every technique hands
    `mis_weight` the same densities for it. In a box of Lambertian walls lit by its emissive
    ceiling, every weight the estimator computes (every technique, paths up to 5 edges) is
    checked against the densities recomputed here from the path's vertices alone: pf_i =
    |n_{i-1} . w| / pi x |n_i . w| / d^2 (the texel side's cosine bounce), pr_i the same seen from
    x_{i+1}, the emitter's pr_k = next-event estimation's area density and pr_{k-1} = selection
    by power / area x |cos_k| / (2 pi) x |cos_{k-1}| / d^2 over it, pf_0 the texel's jitter
    density. Exact up to the rays' offset origins: on paths whose edges are all longer than 2 cm
    |rel| < 1e-2 on 99.9 % of the entries (the walks measure an edge from the offset origin;
    within a centimetre of a corner that moves a density by up to ~10 %). Swapping one
    density for its reverse in one technique (the mutations listed in docs/bdpt.md) fails here
    on most paths. And light tracing counts as a technique for a texel subpath's x_0 exactly
    where it can land there: inside the texel's region, never on the triangle edge the jitter
    clamps points onto."""
    from baker.integrators import bdpt

    inst = []
    orig = bdpt.BDPT.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        self.record = []
        inst.append(self)

    monkeypatch.setattr(bdpt.BDPT, "__init__", init)
    sc = _lit_box()
    baker.bake(sc, method="bdpt", samples=2, texels_per_unit=4, denoise=False, write=False, seed=2, bounces=3)
    est = inst[0]
    ls, em = est.lights, est.emitters
    corners = np.asarray(sc.positions, float)[np.asarray(sc.triangles)]
    nrm = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    tri_area = 0.5 * np.linalg.norm(nrm, axis=1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    seen, bad, count, regions = set(), 0, 0, []
    for rec in est.record:
        pf, pr, tri, pos, t = rec["pf"], rec["pr"], rec["tri"], rec["pos"], rec["t"]
        m, n = pf.shape
        seen.add((t, n))
        v = pos[:, 1:] - pos[:, :-1]
        d2 = np.einsum("mij,mij->mi", v, v)
        w = v / np.sqrt(d2)[..., None]
        cos_next = [np.abs(np.einsum("mj,mj->m", nrm[tri[:, i]], w[:, i - 1])) for i in range(1, n)]
        ref_f = np.full((m, n), np.nan)
        ref_r = np.full((m, n), np.nan)
        ref_f[:, 0] = est.p_jit[rec["row"]]
        for i in range(1, n):  # x_i from x_{i-1}: its cosine about x_{i-1}'s normal, the area factor at x_i
            c_from = np.abs(np.einsum("mj,mj->m", nrm[tri[:, i - 1]], w[:, i - 1]))
            ref_f[:, i] = c_from / np.pi * cos_next[i - 1] / d2[:, i - 1]
        for i in range(n - 2):  # x_i from x_{i+1}
            ref_r[:, i] = cos_next[i] / np.pi * np.abs(np.einsum("mj,mj->m", nrm[tri[:, i]], w[:, i])) / d2[:, i]
        k = n - 1
        entry = ls.entry_of_triangle[tri[:, k]]
        p_nee = (ls.triangle_pdf(tri[:, k], pos[:, k - 1], w[:, k - 1], np.sqrt(d2[:, k - 1]), None)
                 * cos_next[k - 1] / d2[:, k - 1])
        ref_r[:, k] = p_nee
        ref_r[:, k - 1] = (em.pmf[entry] / tri_area[tri[:, k]] * cos_next[k - 1] / (2 * np.pi)
                           * np.abs(np.einsum("mj,mj->m", nrm[tri[:, k - 1]], w[:, k - 1])) / d2[:, k - 1] / p_nee)
        long = (d2 > 0.02 ** 2).all(axis=1)  # every edge over 2 cm (see the docstring)
        for got, ref in ((pf, ref_f), (pr, ref_r)):
            ok = np.isfinite(ref) & (ref > 1e-12) & long[:, None]
            rel = np.abs(got[ok] / ref[ok] - 1)
            bad += int((rel > 1e-2).sum())
            count += int(ok.sum())
        if t >= 1:  # x_0 from the jitter: light tracing makes the path only inside the texel's region
            b = _barycentric(corners[tri[:, 0]], pos[:, 0])
            inside = est.regions.locate(est.atlas, tri[:, 0], b[:, 1:]) == rec["row"]
            edge, clear = b.min(axis=1) < 1e-4, b.min(axis=1) > 1e-3
            regions += [(rec["region"][edge].sum(), edge.sum(), (rec["region"] != inside)[clear].sum(), clear.sum())]
    # a point the jitter clamped onto an edge (its inset moves it < 1e-4 off it): texel side only
    # (the few at region True are interior points that close to an edge)
    assert sum(r[1] for r in regions) > 100 and sum(r[0] for r in regions) < 0.05 * sum(r[1] for r in regions)
    assert sum(r[2] for r in regions) <= 0.01 * sum(r[3] for r in regions)  # (cell borders: the inset)
    assert {0, 1} <= {t for t, _ in seen} and max(n for _, n in seen) >= 5, sorted(seen)
    assert {n + 1 for _, n in seen} & {t for t, _ in seen}  # s = 0 hits recorded too
    assert count > 10000 and bad < 1e-3 * count, f"{bad} of {count} densities differ from the path's"


def _barycentric(c, p):
    """(M,3) barycentrics of points p (M,3) in triangles of corners c (M,3,3)."""
    e1, e2, q = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0], p - c[:, 0]
    d11, d12, d22 = (np.einsum("ij,ij->i", a, b) for a, b in ((e1, e1), (e1, e2), (e2, e2)))
    q1, q2 = np.einsum("ij,ij->i", q, e1), np.einsum("ij,ij->i", q, e2)
    det = d11 * d22 - d12 * d12
    b1, b2 = (d22 * q1 - d12 * q2) / det, (d11 * q2 - d12 * q1) / det
    return np.column_stack([1 - b1 - b2, b1, b2])


# ----------------------------------------------------------------------------- closed forms


def _area_light_plane():
    return from_objects([quad("plane", (0, 0, 0), 1.0)], [Material("grey", (0.8, 0.8, 0.8))],
                        lights=(Light("panel", "AREA", (1, 1, 1), P, mat4([0.2, -0.1, HEIGHT]), size=SIZE),))


def test_area_light_over_plane_closed_form():
    """A square area light over a plane, direct light: bdpt's texels (next-event estimation and
    light tracing, MIS-weighted) against L F, F the rectangle's form factor, on the texels whose
    footprint lies inside one triangle. The mean relative error at |Z| < 4 (two-sided, 6e-5)
    with its standard error below 0.5 % (power); per texel, |z| > 3 for under 3 % (t_15: 0.9 %;
    light tracing counted twice where the jitter cannot reach gives +1.7 % in the mean)."""
    sc = _area_light_plane()
    r = baker.bake(sc, method="bdpt", samples=32, seed=3, write=False, bounces=0, texels_per_unit=16, denoise=False)
    tx, f = r.texels[0], r.films[0]
    v = tx.valid
    inner = (tx.coverage[v] > 0.999) & tx.center_inside[v]
    pos = tx.position[v].astype(np.float64)
    h = SIZE / 2
    e = (P / (np.pi * SIZE ** 2) * _rect_ff(pos[:, 0], pos[:, 1], 0.2 - h, 0.2 + h, -0.1 - h, -0.1 + h, HEIGHT))[inner]
    m, var = f.mean()[inner, 0], f.variance_of_mean()[inner, 0]
    rel = m / e - 1
    se = np.sqrt(np.sum(var / e ** 2)) / len(e)
    assert inner.sum() > 800
    assert se < 0.005, f"power: {se:.4f}"
    assert abs(rel.mean()) < 4 * se, f"bdpt vs closed form: {rel.mean():+.4f} +- {se:.4f}"
    z = (m - e) / np.sqrt(np.maximum(var, 1e-30))
    assert np.mean(np.abs(z) > 3) < 0.03


def test_furnace():
    """A closed box of albedo 0.5 emitting 1 everywhere (every surface an emitter, hit by texel
    subpaths: s = 0 weighs against next-event estimation and the light subpaths): every texel
    is Le / (1 - rho) = 2. The mean at |Z| < 4 with its standard error below 0.5 % (power), and
    per texel |z| > 3 for under 3 %."""
    sc = from_objects([box_inside("box")], [Material("m", (0.5, 0.5, 0.5), emission=(1, 1, 1))])
    r = baker.bake(sc, write=False, method="bdpt", samples=16, texels_per_unit=4, denoise=False, seed=5)
    m, var = r.films[0].mean()[:, 0], r.films[0].variance_of_mean()[:, 0]
    se = np.sqrt(var.sum()) / len(m)
    assert se < 0.005 * 2.0
    assert abs(m.mean() - 2.0) < 4 * se, f"furnace: {m.mean():.4f} +- {se:.4f}"
    z = (m - 2.0) / np.sqrt(np.maximum(var, 1e-30))
    assert np.mean(np.abs(z) > 3) < 0.03, f"{np.mean(np.abs(z) > 3):.3f} of texels at |Z| > 3"


# ----------------------------------------------------------------------------- each technique


def _lit_box():
    """A 1 m box, grey inside, its ceiling an emitter (two triangles; rays hit it)."""
    b = box_inside("box", half=0.5)
    p = np.asarray(b["positions"], float)[np.asarray(b["triangles"])]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    mat = [1 if nz < -1e-9 else 0 for nz in n[:, 2]]
    b = dict(b, material=mat)
    return from_objects([b], [Material("grey", (0.7, 0.7, 0.7)), Material("lamp", (0.5, 0.5, 0.5),
                                                                          emission=(4, 4, 4))])


def test_each_technique_alone_estimates_the_same(monkeypatch):
    """Paths of exactly two edges (x_0, one scattering x_1, the emitter x_2) in a box lit by its
    ceiling, where all four techniques can make every path: s = 0 (the texel subpath hits the
    ceiling), s = 1 (next-event estimation from x_1), s = 2 (x_0 joined to the light subpath's
    first vertex), s = 3 (light tracing's deposits). Each alone, unweighted, and all of them
    MIS-weighted estimate the same total over the texels: |Z| < 4 for each against the weighted
    one (two-sided, 6e-5 each), the standard errors below 3 % (weighted) and 10 % (alone;
    power). The weighted parts of the same paths add up to the weighted total (the same random
    numbers) and each is a real share (above 2 %). This checks each technique's throughput; a
    density wrong in one technique's weight shows in the weighted total only where it moves
    much of the weight (`test_every_techniques_densities_are_the_paths_own` checks them)."""
    sc = _lit_box()
    kw = dict(write=False, samples=32, texels_per_unit=6, denoise=False, seed=21, bounces=1)
    _technique(monkeypatch, length=2)
    res = baker.bake(sc, method="bdpt", **kw)
    inner = _whole_footprints(res)
    assert inner.sum() > 50
    total, se = _totals(res.films[0], inner)
    assert np.all(se < 0.03 * total)
    parts = np.zeros(3)
    for s in range(4):
        _technique(monkeypatch, length=2, only=s)
        part = _totals(baker.bake(sc, method="bdpt", **kw).films[0], inner)[0]
        assert np.all(part > 0.02 * total), (s, part / total)
        parts += part
        _technique(monkeypatch, length=2, only=s, mis=False)
        alone, se_s = _totals(baker.bake(sc, method="bdpt", **dict(kw, seed=30 + s)).films[0], inner)
        assert np.all(se_s < 0.1 * total), (s, se_s / total)
        z = (alone - total) / np.hypot(se, se_s)
        assert np.all(np.abs(z) < 4), f"s = {s} alone: {alone / total - 1} (z {z})"
    assert np.allclose(parts, total, rtol=1e-9)


# ----------------------------------------------------------------------------- agreement


def _agree(fa, fb, share=0.02, chi2=1.5, power=0.015):
    """Texel for texel: z = (a - b) / sqrt(var_a + var_b); the share with |z| > 3 below
    ``share``, mean z^2 below ``chi2``, the totals at |Z| < 4 with a standard error below
    ``power`` of the total."""
    d = fa.mean() - fb.mean()
    s2 = fa.variance_of_mean() + fb.variance_of_mean()
    ok = (s2 > 0).all(axis=1)
    z = d[ok] / np.sqrt(s2[ok])
    assert ok.mean() > 0.98
    assert np.mean(np.abs(z) > 3) < share, f"{np.mean(np.abs(z) > 3):.4f} of texels at |z| > 3"
    assert np.mean(z ** 2) < chi2
    total, se = fb.mean().sum(axis=0), np.sqrt(s2.sum(axis=0))
    assert np.all(se < power * total)
    assert np.all(np.abs(d.sum(axis=0)) < 4 * se), f"totals: {d.sum(axis=0) / total}"


def test_cornell_box_agrees_with_the_path_tracer_and_light_tracing():
    """The bundled Cornell box (every bounce), 4 texels/m: bdpt against the path tracer and
    against light tracing texel for texel (`_agree`: under 2 % of texels at |z| > 3, where t_15
    gives ~0.9 % and a 10 % bias in either ~9 %; chi^2 / n below 1.5; totals at |Z| < 4 with
    standard errors below 1.5 %)."""
    kw = dict(write=False, texels_per_unit=4, denoise=False)
    bd = baker.bake(CORNELL_OBJ, method="bdpt", samples=16, seed=1, **kw).films[0]
    pt = baker.bake(CORNELL_OBJ, method="path", samples=64, seed=2, **kw).films[0]
    lt = baker.bake(CORNELL_OBJ, method="light", samples=256, seed=3, **kw).films[0]
    _agree(bd, pt)
    _agree(bd, lt)


def test_hdri_world_agrees_with_the_path_tracer():
    """An HDRI world (a dim sky with one bright patch, importance-sampled) over a plane with a
    block, one bounce: the world is hit by texel subpaths (s = 0), sampled by next-event
    estimation (s = 1) and emits light subpaths from a disc across the scene (s >= 2, t = 0).
    Against the path tracer texel for texel (`_agree`: the block's shadow and the light it
    throws back)."""
    from baker.scene import World

    from _scenes import plane_scene

    img = np.full((32, 64, 3), 0.2, np.float32)
    img[4:8, 10:16] = 40.0
    b = box_inside("block", half=0.2)
    block = dict(name="block", positions=np.asarray(b["positions"]) + [0, 0, 0.2],
                 triangles=np.asarray(b["triangles"])[:, ::-1], material=[0] * 12)
    sc = plane_scene(world=World(texture=0), textures=(img,), extra=[block], half=1.0)
    kw = dict(write=False, bounces=1, texels_per_unit=6, denoise=False)
    fb = baker.bake(sc, method="bdpt", samples=32, seed=7, **kw).films[0]
    fp = baker.bake(sc, method="path", samples=64, seed=8, **kw).films[0]
    _agree(fb, fp)


# ----------------------------------------------------------------------------- specular


def test_mirror_caustic_found_by_light_tracing():
    """A point light under a small mirror over a floor, one bounce: the floor's caustic (the
    bulb's mirror image seen through the mirror, a closed form) is light that only the light
    subpaths' deposits reach (a point light through a delta vertex: no other technique can make
    those paths, so their weight is 1). The path tracer alone: -100 %; bdpt over the texels well
    inside the caustic: within 4 standard errors of the closed form (standard error below 12 %),
    the direct light elsewhere within 4 standard errors (below 1 %)."""
    from test_light_tracing import _mirror_closed_form, _mirror_scene

    sc = _mirror_scene()
    kw = dict(write=False, bounces=1, texels_per_unit=12, denoise=False, seed=11)
    out = {}
    for method, samples in (("path", 8), ("bdpt", 32)):
        r = baker.bake(sc, method=method, samples=samples, **kw)
        tx, f = r.texels[0], r.films[0]
        v = tx.valid
        floor = (sc.tri_object[tx.triangle[v]] == 0) & (tx.coverage[v] > 0.999) & tx.center_inside[v]
        direct, caustic, edge = _mirror_closed_form(tx.position[v].astype(np.float64))
        inside = floor & (3 * edge > 1.5 / 12)
        dark = floor & (caustic == 0) & (3 * edge < -1.5 / 12)
        err, var = f.mean()[:, 0] - direct - caustic, f.variance_of_mean()[:, 0]
        out[method] = (err[inside].sum() / caustic[inside].sum(), np.sqrt(var[inside].sum()) / caustic[inside].sum(),
                       err[dark].sum() / direct[dark].sum(), np.sqrt(var[dark].sum()) / direct[dark].sum())
    assert out["path"][0] < -0.95
    c, sc_, d, sd = out["bdpt"]
    assert sc_ < 0.12 and sd < 0.01, out["bdpt"]
    assert abs(c) < 4 * sc_, f"caustic: {c:+.3f} +- {sc_:.3f}"
    assert abs(d) < 4 * sd, f"direct: {d:+.4f} +- {sd:.4f}"


# ----------------------------------------------------------------------------- the bake


def test_same_bytes_whatever_the_threads():
    """Deterministic per seed, whatever --threads; another seed differs."""
    from test_light_tracing import _mirror_scene

    kw = dict(write=False, method="bdpt", samples=4, texels_per_unit=6, denoise=False)
    a = baker.bake(_mirror_scene(), threads=1, **kw)
    b = baker.bake(_mirror_scene(), threads=2, **kw)
    c = baker.bake(_mirror_scene(), threads=2, seed=1, **kw)
    assert np.array_equal(a.lightmaps[0], b.lightmaps[0])
    assert not np.array_equal(a.lightmaps[0], c.lightmaps[0])


def test_bake_writes_the_lightmap_variance_and_manifest(tmp_path):
    """``baker.bake(method="bdpt")`` end to end, denoised: the lightmap, the raw one, the
    per-texel variance and a manifest naming the method and its stats."""
    from baker.io import read_exr

    out = tmp_path / "bake"
    baker.bake(CORNELL_OBJ, out=out, method="bdpt", samples=4, texels_per_unit=2, denoise=True)
    for name in ("lightmap_00.exr", "lightmap_00_raw.exr", "variance_00.exr", "manifest.json"):
        assert (out / name).is_file(), name
    man = json.loads((out / "manifest.json").read_text())
    assert json.dumps(man).count("bdpt") >= 1
    assert man["stats"]["light_subpaths"] > 0
    var = read_exr(out / "variance_00.exr")
    assert np.isfinite(var).all() and var.max() > 0
    assert np.isfinite(read_exr(out / "lightmap_00.exr")).all()


@pytest.mark.parametrize("bounces", [0])
def test_sun_and_spot_over_a_plane_agree_with_the_path_tracer(bounces):
    """Delta lights (a sun of angle 0, a spot of radius 0): no texel subpath can hit them, next-
    event estimation and light tracing share their paths: bdpt's total direct light over a plane
    against the path tracer's at |Z| < 4 (standard error below 1.5 %)."""
    lights = (Light("s", "SUN", (1, 1, 1), 2.0, mat4([0, 0, 3], _tilt(0.4)), angle=0.0),
              Light("p", "SPOT", (1, 1, 1), 300.0, mat4([0.2, 0, 0.8], _tilt(0.3)), radius=0.0,
                    spot_size=1.2, spot_blend=0.3))
    sc = from_objects([quad("plane", (0, 0, 0), 1.0)], [Material("grey")], lights=lights)
    kw = dict(write=False, bounces=bounces, texels_per_unit=8, denoise=False)
    fb = baker.bake(sc, method="bdpt", samples=32, seed=7, **kw).films[0]
    fp = baker.bake(sc, method="path", samples=16, seed=8, **kw).films[0]
    d = fb.mean()[:, 0] - fp.mean()[:, 0]
    se = np.sqrt((fb.variance_of_mean()[:, 0] + fp.variance_of_mean()[:, 0]).sum())
    total = fp.mean()[:, 0].sum()
    assert se < 0.015 * total
    assert abs(d.sum()) < 4 * se, f"bdpt - path = {d.sum() / total:+.4f} (+- {se / total:.4f})"


def _tilt(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
