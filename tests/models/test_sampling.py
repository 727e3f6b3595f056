"""Stratified and hierarchical sampling along rays (anerf.models.rendering.samplers)."""

from __future__ import annotations

import pytest
import torch

from anerf.models.rendering.samplers import sample_edges, sample_pdf, stratified_samples


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _bounds(num_rays: int = 16, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = _gen(seed)
    near = torch.rand(num_rays, generator=g) * 2.0
    far = near + 0.1 + torch.rand(num_rays, generator=g) * 5.0
    return near, far


def _is_sorted(t: torch.Tensor) -> bool:
    return bool((t[..., 1:] >= t[..., :-1]).all())


# ---------------------------------------------------------------- stratified


@pytest.mark.parametrize("perturb", [True, False])
def test_stratified_within_bounds_sorted_and_in_own_bin(perturb):
    near, far = _bounds(64)
    S = 32
    t = stratified_samples(near, far, S, perturb=perturb, generator=_gen(1))
    assert t.shape == (64, S) and t.dtype == torch.float32
    assert _is_sorted(t)
    assert (t >= near[:, None]).all() and (t <= far[:, None]).all()
    # Sample i lies in bin i of the equal split of [near, far].
    edges = near[:, None] + torch.linspace(0, 1, S + 1) * (far - near)[:, None]
    assert (t >= edges[:, :-1] - 1e-5).all() and (t <= edges[:, 1:] + 1e-5).all()


def test_stratified_deterministic_gives_bin_midpoints():
    near, far = torch.tensor([0.0, 2.0]), torch.tensor([1.0, 6.0])
    t = stratified_samples(near, far, 4, perturb=False)
    expected = torch.tensor([[0.125, 0.375, 0.625, 0.875], [2.5, 3.5, 4.5, 5.5]])
    torch.testing.assert_close(t, expected)
    # Midpoints and sample_edges give back the stratification bins exactly.
    torch.testing.assert_close(sample_edges(t, near, far), torch.tensor([[0, 0.25, 0.5, 0.75, 1.0], [2.0, 3, 4, 5, 6]]))


def test_stratified_perturbed_reproducible_and_unbiased():
    near, far = torch.zeros(4096), torch.ones(4096)
    a = stratified_samples(near, far, 8, generator=_gen(3))
    b = stratified_samples(near, far, 8, generator=_gen(3))
    c = stratified_samples(near, far, 8, generator=_gen(4))
    assert torch.equal(a, b) and not torch.equal(a, c)
    # The mean of each perturbed sample is the deterministic midpoint.
    torch.testing.assert_close(a.mean(0), stratified_samples(near[:1], far[:1], 8, perturb=False)[0], atol=0.01, rtol=0)


def test_stratified_degenerate_and_extreme_bounds():
    # near == far (rays that miss the bounds) gives every sample at near; huge bounds stay finite.
    near = torch.tensor([1.0, 0.0, 1e-6])
    far = torch.tensor([1.0, 1e10, 1e-6 + 1e-12])
    t = stratified_samples(near, far, 16, generator=_gen())
    assert torch.isfinite(t).all() and _is_sorted(t)
    assert (t[0] == 1.0).all()
    assert (t >= near[:, None]).all() and (t <= far[:, None]).all()


# ---------------------------------------------------------------- edges


def test_sample_edges_midpoints_and_ends():
    t = torch.tensor([[1.0, 2.0, 4.0]])
    edges = sample_edges(t, torch.tensor([0.5]), torch.tensor([5.0]))
    torch.testing.assert_close(edges, torch.tensor([[0.5, 1.5, 3.0, 5.0]]))
    near, far = _bounds(8)
    t = stratified_samples(near, far, 16, generator=_gen(2))
    edges = sample_edges(t, near, far)
    assert edges.shape == (8, 17) and _is_sorted(edges)
    # Each sample lies inside its edge interval.
    assert (edges[:, :-1] <= t).all() and (t <= edges[:, 1:]).all()


# ---------------------------------------------------------------- sample_pdf


def _piecewise_cdf(x: torch.Tensor, edges: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:
    """Analytic CDF (float64) of a piecewise-constant pdf with bin probabilities ``probs``."""
    cdf_edges = torch.cat([torch.zeros(1, dtype=torch.float64), probs.cumsum(0)])
    k = (torch.searchsorted(edges, x, right=True) - 1).clamp(0, len(probs) - 1)
    frac = ((x - edges[k]) / (edges[k + 1] - edges[k])).clamp(0, 1)
    return cdf_edges[k] + frac * probs[k]


def _ks(samples: torch.Tensor, edges: torch.Tensor, probs: torch.Tensor) -> float:
    """Kolmogorov-Smirnov distance between the empirical CDF of ``samples`` and the analytic one."""
    x = samples.double().flatten().sort().values
    n = x.numel()
    f = _piecewise_cdf(x, edges.double(), probs.double())
    i = torch.arange(1, n + 1, dtype=torch.float64)
    return float(torch.maximum(i / n - f, f - (i - 1) / n).max())


def test_sample_pdf_reproduces_piecewise_constant_cdf():
    edges = torch.tensor([0.0, 0.5, 1.0, 2.0, 2.25, 4.0])  # unequal bins
    w = torch.tensor([1.0, 0.0, 3.0, 2.0, 0.5])
    probs = (w.double() + 1e-5) / (w.double() + 1e-5).sum()
    # Many rays with the same histogram, pooled (random stratified u).
    R, N = 256, 64
    t = sample_pdf(edges.expand(R, -1), w.expand(R, -1), N, generator=_gen(5))
    assert t.shape == (R, N) and _is_sorted(t)
    # 1.36 / sqrt(n) is the 5% KS critical value for iid samples; stratified u is tighter still.
    assert _ks(t, edges, probs) < 1.36 / (R * N) ** 0.5
    # Deterministic: the evenly spaced quantiles, so the KS distance is at most 1/N.
    N = 2000
    t_det = sample_pdf(edges[None], w[None], N, deterministic=True)
    assert _ks(t_det, edges, probs) <= 1.0 / N + 1e-6
    # The empty bin [0.5, 1.0] gets (almost) nothing.
    assert ((t_det > 0.5) & (t_det < 1.0)).sum() <= 1


def test_sample_pdf_all_zero_weights_gives_uniform():
    bins = torch.tensor([[0.0, 1.0, 2.0, 3.0, 4.0], [1.0, 1.5, 2.0, 2.5, 3.0]])
    w = torch.zeros(2, 4)
    for eps in (1e-5, 0.0):  # uniform also without the padding
        t = sample_pdf(bins, w, 8, deterministic=True, eps=eps)
        assert torch.isfinite(t).all()
        expected = bins[:, :1] + (torch.arange(8) + 0.5) / 8 * (bins[:, -1:] - bins[:, :1])
        torch.testing.assert_close(t, expected)
        t = sample_pdf(bins, w, 64, generator=_gen(6), eps=eps)
        assert torch.isfinite(t).all() and _is_sorted(t)
        assert (t >= bins[:, :1]).all() and (t <= bins[:, -1:]).all()


def test_sample_pdf_spike_concentrates_samples():
    S = 64
    bins = torch.linspace(2.0, 6.0, S + 1).expand(3, -1)
    w = torch.zeros(3, S)
    spikes = torch.tensor([0, 17, S - 1])
    w[torch.arange(3), spikes] = 1.0
    for det in (True, False):
        t = sample_pdf(bins, w, 128, deterministic=det, generator=_gen(7))
        lo = bins[torch.arange(3), spikes][:, None]
        hi = bins[torch.arange(3), spikes + 1][:, None]
        inside = ((t >= lo) & (t <= hi)).float().mean()
        assert inside >= 0.99  # the eps padding leaves ~S * 1e-5 outside
    # Huge and tiny weights stay finite too.
    for scale in (1e30, 1e-30):
        t = sample_pdf(bins, w * scale, 32, generator=_gen(8))
        assert torch.isfinite(t).all() and _is_sorted(t)


def test_sample_pdf_detached_sorted_and_dtypes():
    near, far = _bounds(32)
    t = stratified_samples(near, far, 16, generator=_gen(9))
    bins = sample_edges(t, near, far).requires_grad_()
    w = torch.rand(32, 16, generator=_gen(10)).requires_grad_()
    fine = sample_pdf(bins, w, 48, generator=_gen(11))
    assert not fine.requires_grad  # proposal positions carry no gradient
    assert fine.shape == (32, 48) and _is_sorted(fine)
    assert (fine >= near[:, None]).all() and (fine <= far[:, None]).all()
    # Reproducible from the generator.
    assert torch.equal(fine, sample_pdf(bins, w, 48, generator=_gen(11)))
    # bf16 weights: the CDF is built in float32, output follows the bins' dtype.
    fine16 = sample_pdf(bins.detach(), w.detach().bfloat16(), 48, deterministic=True)
    assert fine16.dtype == torch.float32 and torch.isfinite(fine16).all() and _is_sorted(fine16)
    fine64 = sample_pdf(bins.detach().double(), w.detach().double(), 48, deterministic=True)
    assert fine64.dtype == torch.float64
    torch.testing.assert_close(fine16.double(), fine64, atol=0.05, rtol=0)


def test_sample_pdf_rejects_mismatched_shapes():
    with pytest.raises(ValueError):
        sample_pdf(torch.zeros(2, 5), torch.zeros(2, 5), 4)
