"""FID, KID, MMD and precision / recall against closed forms and brute-force references."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.linalg
import torch
from scipy.spatial.distance import cdist, pdist

from anerf.eval.gan_metrics import (
    feature_statistics,
    fid,
    frechet_distance,
    generation_metrics,
    kid,
    median_pairwise_distance,
    mmd_gaussian,
    precision_recall,
)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _random_cov(d: int, g: torch.Generator, rank: int | None = None) -> torch.Tensor:
    a = torch.randn(d, rank or d, generator=g, dtype=torch.float64)
    s = a @ a.T / (rank or d)
    return s if rank is not None else s + 0.1 * torch.eye(d, dtype=torch.float64)


def _fd_scipy(mu1, s1, mu2, s2) -> float:
    """The textbook formula with scipy's (complex) sqrtm, as pytorch-fid."""
    covmean = scipy.linalg.sqrtm(np.asarray(s1) @ np.asarray(s2))
    covmean = np.real(covmean)
    diff = np.asarray(mu1) - np.asarray(mu2)
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean))


# ---------------------------------------------------------------------------------------------
# Fréchet distance
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frechet_distance_matches_scipy_sqrtm(seed):
    g = _gen(seed)
    d = 12
    mu1, mu2 = torch.randn(d, generator=g, dtype=torch.float64), torch.randn(d, generator=g, dtype=torch.float64)
    s1, s2 = _random_cov(d, g), _random_cov(d, g)
    assert frechet_distance(mu1, s1, mu2, s2) == pytest.approx(_fd_scipy(mu1, s1, mu2, s2), rel=1e-9, abs=1e-9)
    # symmetric in its two Gaussians
    assert frechet_distance(mu2, s2, mu1, s1) == pytest.approx(frechet_distance(mu1, s1, mu2, s2), rel=1e-10)


def test_frechet_distance_closed_forms():
    d = 5
    eye = torch.eye(d, dtype=torch.float64)
    mu = torch.arange(d, dtype=torch.float64)
    # same covariance: only the mean term remains
    assert frechet_distance(mu, 2 * eye, mu + 1.0, 2 * eye) == pytest.approx(d * 1.0, abs=1e-12)
    # commuting diagonal covariances: sum (sqrt(a) - sqrt(b))^2
    a = torch.tensor([1.0, 4.0, 9.0, 0.25, 2.0], dtype=torch.float64)
    b = torch.tensor([4.0, 1.0, 9.0, 1.0, 0.0], dtype=torch.float64)  # singular: one zero variance
    ref = float(((a.sqrt() - b.sqrt()) ** 2).sum())
    assert frechet_distance(mu, torch.diag(a), mu, torch.diag(b)) == pytest.approx(ref, abs=1e-12)
    # commuting non-diagonal: same eigenvectors Q, eigenvalues a and b
    q, _ = torch.linalg.qr(torch.randn(d, d, generator=_gen(3), dtype=torch.float64))
    s1, s2 = q @ torch.diag(a) @ q.T, q @ torch.diag(b) @ q.T
    # the zero eigenvalue is computed as +-eps |S|, and sqrt turns that into ~1e-8 (measured 1.7e-7
    # here): the square root's infinite slope at 0, not a flaw of the method (scipy: same order)
    assert frechet_distance(mu, s1, mu, s2) == pytest.approx(ref, abs=1e-6)
    assert _fd_scipy(mu, s1, mu, s2) == pytest.approx(ref, abs=1e-6)
    # against a point mass (sigma = 0): |mu1 - mu2|^2 + tr(S1)
    assert frechet_distance(mu, s1, mu, torch.zeros(d, d, dtype=torch.float64)) == pytest.approx(float(a.sum()), abs=1e-10)


def test_frechet_distance_rank_deficient():
    """Covariances of fewer samples than dimensions: finite, real, matches a regularised limit."""
    g = _gen(4)
    d = 16
    s1, s2 = _random_cov(d, g, rank=5), _random_cov(d, g, rank=7)
    mu1 = torch.zeros(d, dtype=torch.float64)
    mu2 = torch.full((d,), 0.1, dtype=torch.float64)
    ours = frechet_distance(mu1, s1, mu2, s2)
    assert math.isfinite(ours) and ours > 0
    # a 40-digit reference of the same formula (mpmath ships with torch's sympy); measured error
    # 2e-7 on 22.05, the same as scipy.linalg.sqrtm's (whose result has imaginary parts of 6e-8)
    mpmath = pytest.importorskip("mpmath")
    with mpmath.workdps(40):
        e1, q1 = mpmath.eigsy(mpmath.matrix(s1.tolist()))
        r1 = q1 * mpmath.diag([mpmath.sqrt(max(e, 0)) for e in e1]) * q1.T
        e2, _ = mpmath.eigsy(r1 * mpmath.matrix(s2.tolist()) * r1)
        tr_covmean = float(sum(mpmath.sqrt(max(e, 0)) for e in e2))
    ref = float((mu1 - mu2) @ (mu1 - mu2) + s1.trace() + s2.trace()) - 2 * tr_covmean
    assert ours == pytest.approx(ref, abs=1e-6)
    # the distance is continuous in the covariances: S + eps I -> S
    eps = 1e-10 * torch.eye(d, dtype=torch.float64)
    assert ours == pytest.approx(_fd_scipy(mu1, s1 + eps, mu2, s2 + eps), abs=1e-4)
    # identical singular covariances: 0 (not NaN, not negative)
    assert frechet_distance(mu1, s1, mu1, s1) == pytest.approx(0.0, abs=1e-6)
    assert frechet_distance(mu1, s1, mu1, s1) >= 0.0


def test_fid_of_two_gaussians_vs_closed_form():
    g = _gen(5)
    d, n = 8, 20000
    s1, s2 = _random_cov(d, g), _random_cov(d, g)
    mu1 = torch.zeros(d, dtype=torch.float64)
    mu2 = torch.full((d,), 0.3, dtype=torch.float64)
    x = mu1 + torch.randn(n, d, generator=g, dtype=torch.float64) @ torch.linalg.cholesky(s1).T
    y = mu2 + torch.randn(n, d, generator=g, dtype=torch.float64) @ torch.linalg.cholesky(s2).T
    ref = _fd_scipy(mu1, s1, mu2, s2)  # 4.66 for this seed
    # measured sampling error at n = 20000, d = 8: about -0.007 +- 0.02 over seeds
    assert fid(x, y) == pytest.approx(ref, abs=0.1)
    assert fid(x, y) == pytest.approx(fid(y, x), rel=1e-10)
    # the same set against itself: 0
    assert fid(x, x) == pytest.approx(0.0, abs=1e-9)
    # float32 input gives the same (computed in float64)
    assert fid(x.float(), y.float()) == pytest.approx(fid(x, y), rel=1e-5)


def test_fid_fewer_samples_than_dims_and_numpy_input():
    g = _gen(6)
    x = torch.randn(10, 64, generator=g)
    y = torch.randn(10, 64, generator=g) + 1.0
    value = fid(x.numpy(), y.numpy())
    assert math.isfinite(value)
    assert value == pytest.approx(fid(x, y), rel=1e-12)
    # mean term dominates: |mu_x - mu_y|^2 is about 64
    mu_x, _ = feature_statistics(x)
    mu_y, _ = feature_statistics(y)
    assert value > float(((mu_x - mu_y) ** 2).sum()) * 0.5


def test_feature_statistics_match_numpy():
    x = torch.randn(50, 6, generator=_gen(7), dtype=torch.float64)
    mu, sigma = feature_statistics(x)
    np.testing.assert_allclose(mu.numpy(), x.numpy().mean(0), rtol=1e-12)
    np.testing.assert_allclose(sigma.numpy(), np.cov(x.numpy(), rowvar=False), rtol=1e-10)


# ---------------------------------------------------------------------------------------------
# KID
# ---------------------------------------------------------------------------------------------
def _poly_mmd2_bruteforce(x: np.ndarray, y: np.ndarray, degree=3, coef0=1.0) -> float:
    m, d = x.shape
    gamma = 1.0 / d
    k = lambda a, b: (gamma * float(a @ b) + coef0) ** degree
    xx = sum(k(x[i], x[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
    yy = sum(k(y[i], y[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
    xy = sum(k(x[i], y[j]) for i in range(m) for j in range(m)) / (m * m)
    return xx + yy - 2 * xy


def test_kid_whole_set_matches_bruteforce():
    g = _gen(8)
    x = torch.randn(30, 5, generator=g, dtype=torch.float64)
    y = torch.randn(30, 5, generator=g, dtype=torch.float64) * 1.3 + 0.2
    # subset_size >= N: every subset is the whole set (permuted): the value is exact, std 0
    mean, std = kid(x, y, num_subsets=3, subset_size=1000)
    assert mean == pytest.approx(_poly_mmd2_bruteforce(x.numpy(), y.numpy()), rel=1e-10)
    assert std == pytest.approx(0.0, abs=1e-12)


def test_kid_unbiased_under_the_null():
    """Mean over many independent pairs of small samples of one distribution is 0 within 3
    standard errors, while the same data are clearly separated after a shift."""
    g = _gen(9)
    values = []
    for _ in range(200):
        x = torch.randn(40, 4, generator=g, dtype=torch.float64)
        y = torch.randn(40, 4, generator=g, dtype=torch.float64)
        values.append(kid(x, y, num_subsets=1, subset_size=40)[0])
    v = np.array(values)
    stderr = v.std(ddof=1) / math.sqrt(len(v))
    assert abs(v.mean()) < 3 * stderr, (v.mean(), stderr)
    # the biased V-statistic would be positive by about (E k(x,x) - E k(x,y)) / m: far above that
    x = torch.randn(40, 4, generator=g, dtype=torch.float64)
    xx = ((x @ x.T) / 4 + 1) ** 3
    assert float(xx.diagonal().mean() - xx.mean()) / 40 > 5 * stderr


def test_kid_null_and_shift_with_subsets():
    g = _gen(10)
    x = torch.randn(1000, 16, generator=g)
    y = torch.randn(1000, 16, generator=g)
    mean0, std0 = kid(x, y, num_subsets=30, subset_size=200, generator=_gen(0))
    assert abs(mean0) < 2 * std0, (mean0, std0)
    mean1, std1 = kid(x, y + 0.3, num_subsets=30, subset_size=200, generator=_gen(0))
    assert mean1 > 10 * std0 and mean1 > 5 * std1
    # reproducible through the generator (None: seeded with 0)
    assert kid(x, y, num_subsets=5, subset_size=100) == kid(x, y, num_subsets=5, subset_size=100, generator=_gen(0))


def test_kid_subset_size_clipped_to_smaller_set():
    g = _gen(11)
    x = torch.randn(20, 3, generator=g, dtype=torch.float64)
    y = torch.randn(50, 3, generator=g, dtype=torch.float64)
    mean, std = kid(x, y, num_subsets=4, subset_size=1000, generator=_gen(1))
    assert math.isfinite(mean) and std > 0  # m = 20; y's subsets differ


# ---------------------------------------------------------------------------------------------
# MMD with the Gaussian kernel
# ---------------------------------------------------------------------------------------------
def _gauss_mmd_bruteforce(x: np.ndarray, y: np.ndarray, s: float, unbiased: bool) -> float:
    kxx = np.exp(-cdist(x, x, "sqeuclidean") / (2 * s * s))
    kyy = np.exp(-cdist(y, y, "sqeuclidean") / (2 * s * s))
    kxy = np.exp(-cdist(x, y, "sqeuclidean") / (2 * s * s))
    n, m = len(x), len(y)
    if unbiased:
        return ((kxx.sum() - n) / (n * (n - 1)) + (kyy.sum() - m) / (m * (m - 1)) - 2 * kxy.mean())
    return kxx.mean() + kyy.mean() - 2 * kxy.mean()


def test_mmd_matches_bruteforce_and_median_heuristic():
    g = _gen(12)
    x = torch.randn(60, 7, generator=g, dtype=torch.float64)
    y = torch.randn(45, 7, generator=g, dtype=torch.float64) + 0.4
    value, bw = mmd_gaussian(x, y)
    ref_bw = float(np.median(pdist(np.concatenate([x.numpy(), y.numpy()]))))
    assert bw == pytest.approx(ref_bw, rel=1e-10)
    assert value == pytest.approx(_gauss_mmd_bruteforce(x.numpy(), y.numpy(), ref_bw, True), rel=1e-9)
    biased, _ = mmd_gaussian(x, y, bandwidth=1.5, unbiased=False)
    assert biased == pytest.approx(_gauss_mmd_bruteforce(x.numpy(), y.numpy(), 1.5, False), rel=1e-9)
    assert median_pairwise_distance(x) == pytest.approx(float(np.median(pdist(x.numpy()))), rel=1e-10)


def test_mmd_increases_with_mean_shift():
    g = _gen(13)
    x = torch.randn(200, 8, generator=g, dtype=torch.float64)
    y = torch.randn(200, 8, generator=g, dtype=torch.float64)
    shifts = [0.0, 0.25, 0.5, 1.0, 2.0]
    fixed = [mmd_gaussian(x, y + s, bandwidth=3.0)[0] for s in shifts]
    median = [mmd_gaussian(x, y + s)[0] for s in shifts]
    assert all(a < b for a, b in itertools.pairwise(fixed)), fixed
    assert all(a < b for a, b in itertools.pairwise(median)), median
    assert abs(fixed[0]) < 0.1 * fixed[1]  # ~0 under the null


# ---------------------------------------------------------------------------------------------
# precision / recall
# ---------------------------------------------------------------------------------------------
def _pr_bruteforce(real: np.ndarray, fake: np.ndarray, k: int) -> tuple[float, float]:
    def radii(a):
        d = cdist(a, a)
        np.fill_diagonal(d, np.inf)
        return np.sort(d, axis=1)[:, k - 1]

    def covered(q, c, r):
        return np.mean([(np.linalg.norm(c - qi, axis=1) <= r).any() for qi in q])

    return covered(fake, real, radii(real)), covered(real, fake, radii(fake))


@pytest.mark.parametrize("k", [1, 3, 5])
def test_precision_recall_matches_bruteforce(k):
    g = _gen(14)
    real = torch.randn(80, 4, generator=g, dtype=torch.float64)
    fake = torch.randn(70, 4, generator=g, dtype=torch.float64) * 0.6 + 0.8  # narrower, shifted
    p, r = precision_recall(real, fake, k=k)
    rp, rr = _pr_bruteforce(real.numpy(), fake.numpy(), k)
    assert (p, r) == (pytest.approx(rp, abs=1e-12), pytest.approx(rr, abs=1e-12))
    assert 0 < r < p < 1  # a narrow fake set: high fidelity, low coverage


def test_precision_recall_extremes():
    g = _gen(15)
    x = torch.randn(100, 6, generator=g)
    assert precision_recall(x, x.clone()) == (1.0, 1.0)
    assert precision_recall(x, x + 100.0) == (0.0, 0.0)


# ---------------------------------------------------------------------------------------------
# all together, errors
# ---------------------------------------------------------------------------------------------
def test_generation_metrics_dict():
    g = _gen(16)
    real = torch.randn(200, 10, generator=g)
    fake = torch.randn(150, 10, generator=g) + 0.5
    out = generation_metrics(real, fake, feature_space="pixels", kid_subsets=10, kid_subset_size=100)
    assert set(out) == {"fid", "kid_mean", "kid_std", "mmd", "mmd_bandwidth", "precision", "recall",
                        "n_real", "n_fake", "feature_space", "feature_dim"}
    assert (out["n_real"], out["n_fake"], out["feature_dim"], out["feature_space"]) == (200, 150, 10, "pixels")
    assert out["fid"] == pytest.approx(fid(real, fake))
    assert out["mmd"] == pytest.approx(mmd_gaussian(real, fake)[0])
    assert (out["precision"], out["recall"]) == precision_recall(real, fake)
    assert out["kid_mean"] > 0 and out["fid"] > 1.0
    import json

    json.dumps(out)  # JSON-able


def test_clear_errors():
    x = torch.randn(10, 4)
    with pytest.raises(ValueError, match="feature dimensions differ: features_a has D=4, features_b has D=5"):
        fid(x, torch.randn(10, 5))
    with pytest.raises(ValueError, match="must be 2-D"):
        kid(x.flatten(), x)
    with pytest.raises(ValueError, match="needs at least 2 samples per set, features_b has 1"):
        fid(x, x[:1])
    with pytest.raises(ValueError, match="at least 4 samples per set, fake has 3"):
        precision_recall(x, x[:3], k=3)
    with pytest.raises(ValueError, match="NaN"):
        mmd_gaussian(x, torch.full((10, 4), float("nan")))
    with pytest.raises(ValueError, match="sigma2 must be"):
        frechet_distance(torch.zeros(3), torch.eye(3), torch.zeros(3), torch.eye(4))
    with pytest.raises(ValueError, match="mu2 has D=4"):
        frechet_distance(torch.zeros(3), torch.eye(3), torch.zeros(4), torch.eye(3))
    with pytest.raises(ValueError, match="feature_space"):
        generation_metrics(x, x, feature_space="")
    with pytest.raises(ValueError, match="bandwidth must be positive"):
        mmd_gaussian(x, x, bandwidth=0.0)


def test_blocked_computation_matches_one_block(monkeypatch):
    """The row blocks that bound memory (and their diagonal offsets) do not change the results."""
    import anerf.eval.gan_metrics as gm

    g = _gen(17)
    x = torch.randn(37, 5, generator=g, dtype=torch.float64)
    y = torch.randn(29, 5, generator=g, dtype=torch.float64) + 0.3
    whole = (mmd_gaussian(x, y), mmd_gaussian(x, y, unbiased=False), precision_recall(x, y, k=2))
    monkeypatch.setattr(gm, "_BLOCK_ENTRIES", 100)  # 2-3 rows per block
    blocked = (mmd_gaussian(x, y), mmd_gaussian(x, y, unbiased=False), precision_recall(x, y, k=2))
    assert blocked[0] == pytest.approx(whole[0], rel=1e-12)
    assert blocked[1] == pytest.approx(whole[1], rel=1e-12)
    assert blocked[2] == whole[2]
