"""Distances between two sets of image features: FID, KID, Gaussian-kernel MMD, precision / recall.

Every function takes feature tensors ``(N, D)`` (one row per image, from one of the extractors of
:mod:`anerf.eval.features`, or any other embedding; numpy arrays are accepted too) and computes
in float64 whatever the input dtype, on the device of the first input.

* :func:`frechet_distance` / :func:`fid` -- Fréchet distance between Gaussians fitted to the two
  sets (Heusel et al. 2017). The matrix square root is taken through symmetric eigen
  decompositions only (no complex numbers, no ``scipy.linalg.sqrtm``); it stays finite for
  singular covariances, e.g. fewer samples than feature dimensions.
* :func:`kid` -- kernel inception distance (Bińkowski et al. 2018): the unbiased MMD^2 with the
  cubic polynomial kernel ``(x.y / D + 1)^3``, averaged over random subsets, as torch-fidelity.
* :func:`mmd_gaussian` -- MMD^2 with a Gaussian kernel, median-heuristic bandwidth.
* :func:`precision_recall` -- improved precision and recall (Kynkäänniemi et al. 2019): k-NN balls
  around each sample approximate the support of each distribution.
* :func:`generation_metrics` -- all of the above as one JSON-able dict.

Numbers are comparable only within one feature space: an FID on the ``random-conv`` or
``pixels`` features of :mod:`anerf.eval.features` is not comparable with published (Inception)
FIDs, which is why :func:`generation_metrics` records ``feature_space``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from anerf.geometry.random import randperm

__all__ = [
    "feature_statistics",
    "fid",
    "frechet_distance",
    "generation_metrics",
    "kid",
    "median_pairwise_distance",
    "mmd_gaussian",
    "precision_recall",
]

# entries of a pairwise-distance / kernel block computed at once (2^25 doubles = 256 MiB)
_BLOCK_ENTRIES = 2**25


def _block_rows(n_cols: int) -> int:
    return max(1, _BLOCK_ENTRIES // max(1, n_cols))


# ---------------------------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------------------------
def _as_float64(x: Any, name: str, device: torch.device | None = None) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    elif not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(x)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise ValueError(f"{name} must be a tensor or array, got {type(x).__name__}") from exc
    if x.is_complex():
        raise ValueError(f"{name} must be real, got dtype {x.dtype}")
    x = x.detach().to(dtype=torch.float64, device=device if device is not None else x.device)
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return x


def _features_pair(a: Any, b: Any, min_samples: int, what: str,
                   names: tuple[str, str] = ("features_a", "features_b")) -> tuple[torch.Tensor, torch.Tensor]:
    """Both sets as float64 ``(N, D)`` on ``a``'s device, checked for shape and size."""
    fa = _as_float64(a, names[0])
    fb = _as_float64(b, names[1], fa.device)
    for name, f in zip(names, (fa, fb)):
        if f.dim() != 2:
            raise ValueError(f"{name} must be 2-D (N, D) features, got shape {tuple(f.shape)}")
        if f.shape[1] < 1:
            raise ValueError(f"{name} has no feature dimensions (shape {tuple(f.shape)})")
    if fa.shape[1] != fb.shape[1]:
        raise ValueError(f"feature dimensions differ: {names[0]} has D={fa.shape[1]}, {names[1]} has D={fb.shape[1]}")
    for name, f in zip(names, (fa, fb)):
        if f.shape[0] < min_samples:
            raise ValueError(f"{what} needs at least {min_samples} samples per set, {name} has {f.shape[0]}")
    return fa, fb


# ---------------------------------------------------------------------------------------------
# Fréchet distance
# ---------------------------------------------------------------------------------------------
def _sym(m: torch.Tensor) -> torch.Tensor:
    return 0.5 * (m + m.T)


def _psd_sqrt(m: torch.Tensor) -> torch.Tensor:
    """Symmetric PSD square root ``V diag(sqrt(max(l, 0))) V^T`` of a symmetric matrix."""
    evals, evecs = torch.linalg.eigh(_sym(m))
    return (evecs * evals.clamp_min(0.0).sqrt()) @ evecs.T


def frechet_distance(mu1: Any, sigma1: Any, mu2: Any, sigma2: Any) -> float:
    """Fréchet (2-Wasserstein) distance between ``N(mu1, sigma1)`` and ``N(mu2, sigma2)``.

    ``d^2 = |mu1 - mu2|^2 + tr(S1) + tr(S2) - 2 tr((S1 S2)^(1/2))``.

    ``tr((S1 S2)^(1/2))`` is the sum of the square roots of the eigenvalues of ``S1 S2``. Those
    are the eigenvalues of the *symmetric* PSD matrix ``M = S1^(1/2) S2 S1^(1/2)`` (``AB`` and
    ``BA`` share their non-zero eigenvalues, with ``A = S1^(1/2)``, ``B = S1^(1/2) S2``), so two
    symmetric eigen decompositions (``eigh``) suffice: no complex arithmetic, and no need for
    ``S1`` to be invertible. ``S1`` and ``M`` are PSD in exact arithmetic, but rounding leaves
    eigenvalues of order ``-eps |M|`` where the true ones are 0 (always the case for
    rank-deficient covariances, N < D); clamping them at 0 before the square root is their
    exact value up to rounding, where ``sqrt`` of a negative number would give NaN (or the
    spurious imaginary parts that ``scipy.linalg.sqrtm`` returns). The result is clamped at 0
    for the same reason (identical inputs give ``0`` rather than ``-1e-13``).

    Args:
        mu1, mu2: ``(D,)`` means.
        sigma1, sigma2: ``(D, D)`` symmetric PSD covariances.

    Returns:
        The squared distance ``d^2`` (the usual "FID" value), a Python float.
    """
    m1 = _as_float64(mu1, "mu1")
    dev = m1.device
    m2, s1, s2 = _as_float64(mu2, "mu2", dev), _as_float64(sigma1, "sigma1", dev), _as_float64(sigma2, "sigma2", dev)
    for name, mu in (("mu1", m1), ("mu2", m2)):
        if mu.dim() != 1:
            raise ValueError(f"{name} must be a vector (D,), got shape {tuple(mu.shape)}")
    d = m1.shape[0]
    if m2.shape[0] != d:
        raise ValueError(f"mu1 has D={d} but mu2 has D={m2.shape[0]}")
    for name, s in (("sigma1", s1), ("sigma2", s2)):
        if s.shape != (d, d):
            raise ValueError(f"{name} must be ({d}, {d}) to match the means, got {tuple(s.shape)}")
    r1 = _psd_sqrt(s1)
    evals = torch.linalg.eigvalsh(_sym(r1 @ s2 @ r1))
    tr_covmean = evals.clamp_min(0.0).sqrt().sum()
    diff = m1 - m2
    value = diff @ diff + torch.trace(s1) + torch.trace(s2) - 2.0 * tr_covmean
    return max(float(value), 0.0)


def feature_statistics(features: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mu (D,), sigma (D, D))`` of ``(N, D)`` features, float64, unbiased (``N - 1``) covariance
    as pytorch-fid's ``numpy.cov``. Needs ``N >= 2``."""
    f = _as_float64(features, "features")
    if f.dim() != 2:
        raise ValueError(f"features must be 2-D (N, D), got shape {tuple(f.shape)}")
    if f.shape[0] < 2:
        raise ValueError(f"feature statistics need at least 2 samples, got {f.shape[0]}")
    mu = f.mean(0)
    c = f - mu
    return mu, _sym(c.T @ c / (f.shape[0] - 1))


def fid(features_a: Any, features_b: Any) -> float:
    """Fréchet distance between Gaussians fitted to two feature sets ``(N_a, D)``, ``(N_b, D)``.

    Means and unbiased covariances (at least 2 samples per set; with fewer than ``D`` samples
    the covariance is singular, which :func:`frechet_distance` handles, but the estimate is
    strongly biased upwards -- published FIDs use 10k-50k images).
    """
    fa, fb = _features_pair(features_a, features_b, 2, "FID")
    mu_a, s_a = feature_statistics(fa)
    mu_b, s_b = feature_statistics(fb)
    return frechet_distance(mu_a, s_a, mu_b, s_b)


# ---------------------------------------------------------------------------------------------
# kernel distances
# ---------------------------------------------------------------------------------------------
def _default_generator(generator: torch.Generator | None) -> torch.Generator:
    # a fixed seed rather than global state: the same inputs give the same subsets
    return generator if generator is not None else torch.Generator().manual_seed(0)


def _polynomial_mmd2(x: torch.Tensor, y: torch.Tensor, degree: int, gamma: float, coef0: float) -> torch.Tensor:
    """Unbiased MMD^2 of equal-size sets ``x, y (S, m, D)`` (``S`` pairs at once) with the kernel
    ``k(a, b) = (gamma a.b + coef0)^degree`` -> ``(S,)``.

    Within-set terms leave out the diagonal (``m (m - 1)`` pairs), the cross term averages all
    ``m^2`` pairs -- Bińkowski et al.'s unbiased estimator, as torch-fidelity's ``mmd2``.
    """
    m = x.shape[-2]

    def off_diagonal_sum(k: torch.Tensor) -> torch.Tensor:
        return k.sum((-2, -1)) - k.diagonal(dim1=-2, dim2=-1).sum(-1)

    k_xx = (gamma * (x @ x.mT) + coef0) ** degree
    k_yy = (gamma * (y @ y.mT) + coef0) ** degree
    k_xy = (gamma * (x @ y.mT) + coef0) ** degree
    return (off_diagonal_sum(k_xx) + off_diagonal_sum(k_yy)) / (m * (m - 1)) - 2.0 * k_xy.sum((-2, -1)) / (m * m)


def _random_subsets(n: int, m: int, count: int, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    """``(count, m)`` row indices, each row a uniform random ``m``-subset of ``range(n)``."""
    keys = torch.rand(count, n, generator=generator, device=generator.device)
    return keys.argsort(dim=1)[:, :m].to(device)


def kid(
    features_a: Any,
    features_b: Any,
    num_subsets: int = 100,
    subset_size: int = 1000,
    degree: int = 3,
    gamma: float | None = None,
    coef0: float = 1.0,
    generator: torch.Generator | None = None,
) -> tuple[float, float]:
    """Kernel inception distance: mean and standard deviation of the unbiased polynomial-kernel
    MMD^2 over ``num_subsets`` random subsets (Bińkowski et al. 2018; torch-fidelity's
    ``kid_subset_size`` / ``kid_subsets``).

    Each subset draws ``m`` rows of each set without replacement (independently per set and
    per subset), where ``m = min(subset_size, N_a, N_b)``: asking for more than a set holds uses
    all of the smaller set (torch-fidelity raises instead). When ``m`` equals both set sizes
    every subset is the whole set and the std is 0. The std is the population std over subsets
    (``numpy.std``, as torch-fidelity); subsets overlap, so it is a spread, not a standard error.

    Args:
        features_a, features_b: ``(N_a, D)``, ``(N_b, D)``; ``m >= 2`` rows needed.
        num_subsets: number of random subsets (>= 1).
        subset_size: rows per subset before clipping.
        degree, gamma, coef0: kernel ``(gamma x.y + coef0)^degree``; ``gamma`` defaults to ``1 / D``.
        generator: drives the subsets; ``None`` uses a fresh generator seeded with 0
            (reproducible). A CUDA generator draws on the GPU.

    Returns:
        ``(mean, std)`` as Python floats. Unbiased: the mean is 0 in expectation (and can be
        negative) when both sets come from one distribution.
    """
    fa, fb = _features_pair(features_a, features_b, 2, "KID")
    if int(num_subsets) < 1:
        raise ValueError(f"num_subsets must be at least 1, got {num_subsets}")
    if int(subset_size) < 2:
        raise ValueError(f"subset_size must be at least 2, got {subset_size}")
    if int(degree) < 1:
        raise ValueError(f"degree must be a positive integer, got {degree}")
    m = min(int(subset_size), fa.shape[0], fb.shape[0])
    g = float(gamma) if gamma is not None else 1.0 / fa.shape[1]
    gen = _default_generator(generator)
    idx_a = _random_subsets(fa.shape[0], m, int(num_subsets), gen, fa.device)
    idx_b = _random_subsets(fb.shape[0], m, int(num_subsets), gen, fb.device)
    # several subsets per batched matmul (few large ops); 2^22 kernel entries (32 MiB) per batch and
    # kernel matrix, as three kernels and their temporaries are alive at once
    per_batch = max(1, (_BLOCK_ENTRIES // 8) // (m * m))
    values = torch.cat([
        _polynomial_mmd2(fa[idx_a[s:s + per_batch]], fb[idx_b[s:s + per_batch]], int(degree), g, float(coef0))
        for s in range(0, int(num_subsets), per_batch)
    ])
    return float(values.mean()), float(values.std(correction=0))


def _pairwise_sq_dists(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``(n, m)`` squared Euclidean distances, clamped at 0 (the expansion can round below)."""
    d = (x * x).sum(-1)[:, None] + (y * y).sum(-1)[None, :] - 2.0 * (x @ y.T)
    return d.clamp_min(0.0)


def median_pairwise_distance(
    features: Any, max_samples: int = 4096, generator: torch.Generator | None = None
) -> float:
    """Median Euclidean distance over the distinct pairs ``i < j`` of ``(N, D)`` features.

    The median of an even count is the mean of the two middle values (``numpy.median``). Above
    ``max_samples`` rows a random subset of that many rows is used (``generator``; ``None``:
    seeded with 0), which bounds the ``O(N^2)`` pair list.
    """
    f = _as_float64(features, "features")
    if f.dim() != 2 or f.shape[0] < 2:
        raise ValueError(f"the median heuristic needs (N, D) features with N >= 2, got shape {tuple(f.shape)}")
    if f.shape[0] > max_samples:
        f = f[randperm(f.shape[0], _default_generator(generator), f.device)[:max_samples]]
    n = f.shape[0]
    iu = torch.triu_indices(n, n, offset=1, device=f.device)
    d = _pairwise_sq_dists(f, f)[iu[0], iu[1]].sqrt()
    return float(np.median(d.cpu().numpy()))


def _kernel_sum(x: torch.Tensor, y: torch.Tensor, scale: float) -> tuple[float, float]:
    """``(sum_ij exp(-|x_i - y_j|^2 scale), sum of the block diagonals)`` in row blocks.

    The diagonal sum is meaningful only when ``x is y`` (it is then ``n`` up to rounding)."""
    total, diag = 0.0, 0.0
    rows = _block_rows(y.shape[0])
    for start in range(0, x.shape[0], rows):
        k = torch.exp(-_pairwise_sq_dists(x[start:start + rows], y) * scale)
        total += float(k.sum())
        if x is y:
            r = torch.arange(k.shape[0], device=k.device)
            diag += float(k[r, r + start].sum())
    return total, diag


def mmd_gaussian(
    features_a: Any,
    features_b: Any,
    bandwidth: float | None = None,
    unbiased: bool = True,
    generator: torch.Generator | None = None,
) -> tuple[float, float]:
    """Squared maximum mean discrepancy with the Gaussian kernel ``exp(-|x - y|^2 / (2 s^2))``.

    Args:
        features_a, features_b: ``(N_a, D)``, ``(N_b, D)``, at least 2 rows each.
        bandwidth: the kernel width ``s``; ``None`` uses the median heuristic: the median
            distance over all distinct pairs of the *pooled* sets
            (:func:`median_pairwise_distance`, exact up to 4096 pooled rows).
        unbiased: the U-statistic (within-set means over ``i != j``; unbiased, may be negative)
            instead of the V-statistic (all pairs; biased upwards, always >= 0).
        generator: only for the median heuristic's subset of more than 4096 pooled rows.

    Returns:
        ``(mmd2, bandwidth)``.
    """
    fa, fb = _features_pair(features_a, features_b, 2, "MMD")
    if bandwidth is None:
        bandwidth = median_pairwise_distance(torch.cat([fa, fb]), generator=generator)
        if bandwidth <= 0:  # more than half the pairs coincide: fall back to the mean distance
            n = fa.shape[0] + fb.shape[0]
            pooled = torch.cat([fa, fb])
            bandwidth = float(_pairwise_sq_dists(pooled, pooled).sqrt().sum() / (n * (n - 1)))
    bandwidth = float(bandwidth)
    if not (bandwidth > 0 and math.isfinite(bandwidth)):
        raise ValueError(f"bandwidth must be positive and finite, got {bandwidth} "
                         "(all samples identical?)")
    scale = 1.0 / (2.0 * bandwidth * bandwidth)
    na, nb = fa.shape[0], fb.shape[0]
    s_aa, d_aa = _kernel_sum(fa, fa, scale)
    s_bb, d_bb = _kernel_sum(fb, fb, scale)
    s_ab, _ = _kernel_sum(fa, fb, scale)
    if unbiased:
        value = (s_aa - d_aa) / (na * (na - 1)) + (s_bb - d_bb) / (nb * (nb - 1)) - 2.0 * s_ab / (na * nb)
    else:
        value = s_aa / na**2 + s_bb / nb**2 - 2.0 * s_ab / (na * nb)
    return float(value), bandwidth


# ---------------------------------------------------------------------------------------------
# precision and recall
# ---------------------------------------------------------------------------------------------
def _kth_nn_radius(x: torch.Tensor, k: int) -> torch.Tensor:
    """``(N,)`` distance of each row to its ``k``-th nearest other row."""
    out = torch.empty(x.shape[0], dtype=x.dtype, device=x.device)
    rows = _block_rows(x.shape[0])
    for start in range(0, x.shape[0], rows):
        d = _pairwise_sq_dists(x[start:start + rows], x)
        r = torch.arange(d.shape[0], device=d.device)
        d[r, r + start] = float("inf")  # a sample is not its own neighbour
        out[start:start + d.shape[0]] = d.kthvalue(k, dim=1).values.sqrt()
    return out


def _covered(queries: torch.Tensor, centres: torch.Tensor, radii: torch.Tensor) -> torch.Tensor:
    """``(Q,)`` bool: query inside at least one ball ``|q - c_i| <= r_i``."""
    out = torch.empty(queries.shape[0], dtype=torch.bool, device=queries.device)
    r2 = radii * radii
    rows = _block_rows(centres.shape[0])
    for start in range(0, queries.shape[0], rows):
        d = _pairwise_sq_dists(queries[start:start + rows], centres)
        out[start:start + d.shape[0]] = (d <= r2[None, :]).any(1)
    return out


def precision_recall(real: Any, fake: Any, k: int = 3) -> tuple[float, float]:
    """Improved precision and recall of Kynkäänniemi et al. (2019).

    Each sample's ball reaches its ``k``-th nearest neighbour within its own set; the union of
    the balls approximates that set's manifold. Precision is the fraction of fake samples inside
    the real manifold (fidelity), recall the fraction of real samples inside the fake manifold
    (coverage).

    Args:
        real: ``(N_r, D)``; fake: ``(N_f, D)``; each needs more than ``k`` rows.
        k: neighbourhood size (the paper uses 3).

    Returns:
        ``(precision, recall)`` in ``[0, 1]``.
    """
    if int(k) < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    k = int(k)
    fr, ff = _features_pair(real, fake, k + 1, f"precision/recall with k={k}", names=("real", "fake"))
    precision = float(_covered(ff, fr, _kth_nn_radius(fr, k)).double().mean())
    recall = float(_covered(fr, ff, _kth_nn_radius(ff, k)).double().mean())
    return precision, recall


# ---------------------------------------------------------------------------------------------
# everything at once
# ---------------------------------------------------------------------------------------------
def generation_metrics(
    real_features: Any,
    fake_features: Any,
    *,
    feature_space: str,
    kid_subsets: int = 100,
    kid_subset_size: int = 1000,
    pr_k: int = 3,
    mmd_bandwidth: float | None = None,
    generator: torch.Generator | None = None,
) -> dict[str, Any]:
    """FID, KID, Gaussian MMD and precision / recall of ``fake`` against ``real`` features.

    Args:
        real_features, fake_features: ``(N_r, D)``, ``(N_f, D)``; at least ``max(2, pr_k + 1)``
            rows each.
        feature_space: the extractor's name (``"inception"``, ``"random-conv"``, ...), recorded
            because the numbers compare only within one feature space.
        kid_subsets, kid_subset_size: see :func:`kid`.
        pr_k: ``k`` of :func:`precision_recall`.
        mmd_bandwidth: see :func:`mmd_gaussian` (median heuristic by default).
        generator: drives the KID subsets (``None``: seeded with 0).

    Returns:
        JSON-able dict: ``fid, kid_mean, kid_std, mmd, mmd_bandwidth, precision, recall,
        n_real, n_fake, feature_space, feature_dim``.
    """
    if not isinstance(feature_space, str) or not feature_space:
        raise ValueError(f"feature_space must be a non-empty string naming the features, got {feature_space!r}")
    fr, ff = _features_pair(real_features, fake_features, max(2, int(pr_k) + 1), "generation metrics",
                            names=("real_features", "fake_features"))
    kid_mean, kid_std = kid(fr, ff, num_subsets=kid_subsets, subset_size=kid_subset_size, generator=generator)
    mmd, bw = mmd_gaussian(fr, ff, bandwidth=mmd_bandwidth, generator=generator)
    precision, recall = precision_recall(fr, ff, k=pr_k)
    return {
        "fid": fid(fr, ff),
        "kid_mean": kid_mean,
        "kid_std": kid_std,
        "mmd": mmd,
        "mmd_bandwidth": bw,
        "precision": precision,
        "recall": recall,
        "n_real": int(fr.shape[0]),
        "n_fake": int(ff.shape[0]),
        "feature_space": feature_space,
        "feature_dim": int(fr.shape[1]),
    }
