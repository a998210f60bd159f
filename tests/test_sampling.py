"""Chi-square tests of every warp (fixed seeds, significance 1e-4) and sequence properties."""

import numpy as np
from scipy import stats

from baker import sampling as S

ALPHA = 1e-4


def chi2_pvalue(observed, expected, n):
    """Pearson's chi-square p-value of ``observed`` bin counts out of ``n`` draws against
    ``expected`` counts computed from the distribution itself (n x its integral over each bin).
    The expected counts are never rescaled to the observed total, so a pdf or pmf off by a
    constant factor fails: what the bins leave out (draws outside them; probability the
    distribution puts outside them) is one more cell, and a distribution that puts more than
    n draws into the bins is refused outright. Bins expecting <= 5 draws join that cell."""
    observed = np.asarray(observed, np.float64).ravel()
    expected = np.asarray(expected, np.float64).ravel()
    assert observed.sum() <= n
    rest = n - expected.sum()
    assert rest > -1e-6 * n, f"the expected counts add up to {expected.sum():.6g} > n = {n}: pdf too large"
    keep = expected > 5
    obs = np.append(observed[keep], n - observed[keep].sum())
    exp = np.append(expected[keep], n - expected[keep].sum())
    if exp[-1] <= 1e-6 * n and obs[-1] == 0:
        obs, exp = obs[:-1], exp[:-1]
    exp *= n / exp.sum()  # float rounding only (at most 1e-6 relative, checked above)
    return stats.chisquare(obs, exp).pvalue


def direction_histogram(dirs, n_theta=10, n_phi=20, theta_max=np.pi):
    theta = np.arccos(np.clip(dirs[:, 2], -1, 1))
    phi = np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]), 2 * np.pi)
    h, te, pe = np.histogram2d(theta, phi, bins=[n_theta, n_phi], range=[[0, theta_max], [0, 2 * np.pi]])
    return h, te, pe


def expected_counts(pdf_of_dir, te, pe, n, sub=8):
    """n x the integral of a solid-angle pdf over each (theta, phi) bin: Gauss-Legendre with
    ``sub`` x ``sub`` nodes per bin (exact to ~1e-12 for smooth pdfs; a midpoint rule is off by
    ~1e-4, which the unscaled chi-square of 2e5 draws would notice)."""
    x, w = np.polynomial.legendre.leggauss(sub)
    out = np.zeros((len(te) - 1, len(pe) - 1))
    for i in range(len(te) - 1):
        ht = 0.5 * (te[i + 1] - te[i])
        tc, wt = te[i] + ht * (x + 1), ht * w
        for j in range(len(pe) - 1):
            hp = 0.5 * (pe[j + 1] - pe[j])
            pc, wp = pe[j] + hp * (x + 1), hp * w
            T, P = np.meshgrid(tc, pc, indexing="ij")
            d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
            dA = (wt[:, None] * wp[None, :] * np.sin(T)).reshape(-1)
            out[i, j] = (pdf_of_dir(d) * dA).sum() * n
    return out


def test_cosine_hemisphere_chi2():
    rng = np.random.default_rng(1)
    n = 200_000
    d = S.sample_cosine_hemisphere(rng.random((n, 2)))
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    h, te, pe = direction_histogram(d)
    exp = expected_counts(lambda x: S.cosine_hemisphere_pdf(x), te, pe, n)
    assert chi2_pvalue(h.ravel(), exp.ravel(), n) > ALPHA


def test_uniform_cone_chi2_and_pdf():
    rng = np.random.default_rng(2)
    n = 200_000
    cos_max = np.cos(0.7)
    d = S.sample_uniform_cone(rng.random((n, 2)), cos_max)
    assert (d[:, 2] >= cos_max - 1e-12).all()
    h, te, pe = direction_histogram(d, n_theta=10, theta_max=0.7)
    pdf = float(S.uniform_cone_pdf(cos_max))
    exp = expected_counts(lambda x: np.where(x[:, 2] >= cos_max, pdf, 0.0), te, pe, n)
    assert chi2_pvalue(h.ravel(), exp.ravel(), n) > ALPHA


def test_concentric_disk_uniform_chi2():
    rng = np.random.default_rng(3)
    n = 200_000
    p = S.sample_concentric_disk(rng.random((n, 2)))
    r2 = (p ** 2).sum(1)
    assert (r2 <= 1 + 1e-12).all()
    # uniform on the disk <=> r^2 uniform and angle uniform, independent
    h, _, _ = np.histogram2d(r2, np.arctan2(p[:, 1], p[:, 0]), bins=[10, 16], range=[[0, 1], [-np.pi, np.pi]])
    assert chi2_pvalue(h.ravel(), np.full(h.size, n / h.size), n) > ALPHA


def test_triangle_uniform_chi2():
    rng = np.random.default_rng(4)
    n = 200_000
    b = S.sample_triangle(rng.random((n, 2)))
    assert (b >= -1e-12).all() and (b.sum(1) <= 1 + 1e-12).all()
    # map to the unit right triangle and bin on a grid; cells cut by the hypotenuse weigh by area
    k = 10
    h, _, _ = np.histogram2d(b[:, 0], b[:, 1], bins=[k, k], range=[[0, 1], [0, 1]])
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    area = np.where(i + j < k - 1, 1.0, np.where(i + j == k - 1, 0.5, 0.0)) / k ** 2
    exp = area / area.sum() * n
    m = exp > 0
    assert h[~m].sum() == 0
    assert chi2_pvalue(h[m], exp[m], n) > ALPHA


def test_discrete_selection_chi2():
    pmf = np.array([0.5, 0.0, 0.2, 0.3])
    cdf = np.cumsum(pmf)
    rng = np.random.default_rng(5)
    idx = S.sample_discrete(cdf, rng.random(100_000))
    counts = np.bincount(idx, minlength=4)
    assert counts[1] == 0
    assert chi2_pvalue(counts[pmf > 0].astype(float), pmf[pmf > 0] * 100_000, 100_000) > ALPHA


def test_orthonormal_basis():
    rng = np.random.default_rng(6)
    n = rng.normal(size=(1000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[0] = [0, 0, -1]
    n[1] = [0, 0, 1]
    t, b = S.orthonormal_basis(n)
    for x in (t, b):
        assert np.allclose(np.linalg.norm(x, axis=1), 1, atol=1e-9)
    assert np.allclose(np.einsum("ij,ij->i", t, n), 0, atol=1e-9)
    assert np.allclose(np.einsum("ij,ij->i", b, n), 0, atol=1e-9)
    assert np.allclose(np.cross(t, b), n, atol=1e-9)


def test_texel_sampler_independent_of_order_and_uniform():
    keys = np.arange(1000, dtype=np.int64) * 7919
    a = S.TexelSampler(keys, 16, 8, seed=3)
    texel = np.repeat(np.arange(1000), 16)
    s = np.tile(np.arange(16), 1000)
    u = a.get(texel, s, 0, 8)
    perm = np.random.default_rng(0).permutation(len(texel))
    b = S.TexelSampler(keys, 16, 8, seed=3)
    assert np.array_equal(b.get(texel[perm], s[perm], 0, 8), u[perm])
    assert (u >= 0).all() and (u < 1).all()
    # each dimension uniform
    for d in range(8):
        h, _ = np.histogram(u[:, d], bins=20, range=(0, 1))
        assert chi2_pvalue(h.astype(float), np.full(20, len(u) / 20), len(u)) > ALPHA
    # a different seed changes the numbers; dimensions beyond the table still work
    c = S.TexelSampler(keys, 16, 8, seed=4).get(texel, s, 0, 8)
    assert not np.allclose(c, u)
    far = a.get(texel, s, 100, 3)
    assert far.shape == (len(texel), 3) and (far >= 0).all() and (far < 1).all()


def test_hash_uniform_stable():
    x = S.hash_uniform(np.arange(5), 1, 2)
    assert np.array_equal(x, S.hash_uniform(np.arange(5), 1, 2))
    assert x.shape == (5, 2)


def test_compiled_hash_is_the_numpy_splitmix_and_uniform():
    keys = np.concatenate([np.arange(-50, 50), [2 ** 62, -(2 ** 63), 2 ** 63 - 1]]).astype(np.int64)
    for stream in (0, 7, 1000 + 977 * 3):
        assert np.array_equal(S.hash_uniform(keys, stream, 9), S.hash_uniform_numpy(keys, stream, 9))
    u = S.hash_uniform(np.arange(200_000), 3, 1)[:, 0]
    assert (u >= 0).all() and (u < 1).all()
    assert stats.kstest(u, "uniform").pvalue > 1e-4


def test_sobol_table_is_kept_on_disk_and_rebuilt_when_damaged(tmp_path, monkeypatch):
    monkeypatch.setenv("BAKER_CACHE_DIR", str(tmp_path))
    S.sobol_table.cache_clear()
    a = S.sobol_table(64, 5, 3).copy()
    (f,) = (tmp_path / "sobol").glob("*.npy")
    S.sobol_table.cache_clear()
    assert np.array_equal(S.sobol_table(64, 5, 3), a)  # read back
    f.write_bytes(b"not a table")
    S.sobol_table.cache_clear()
    assert np.array_equal(S.sobol_table(64, 5, 3), a)  # rebuilt, the same numbers
    assert np.load(f).shape == (64, 5)
    S.sobol_table.cache_clear()
