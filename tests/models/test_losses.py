"""GAN losses against BCE-with-logits, finiteness at huge logits (fp32 / bf16), the optimal
discriminator, R1 against analytic gradients (linear and quadratic D), logging statistics."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from anerf.models.gan.discriminator import PatchDiscriminator
from anerf.models.gan.losses import (
    d_loss_nonsaturating,
    g_loss_nonsaturating,
    logit_stats,
    r1_penalty,
    reconstruction_loss,
)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---------------------------------------------------------------------- BCE references
@pytest.mark.parametrize("n_real,n_fake", [(1, 1), (7, 3), (64, 64)])
def test_losses_equal_bce_with_logits(n_real, n_fake):
    g = _gen(n_real)
    real = torch.randn(n_real, generator=g) * 3
    fake = torch.randn(n_fake, generator=g) * 3
    ref_d = (F.binary_cross_entropy_with_logits(real, torch.ones_like(real))
             + F.binary_cross_entropy_with_logits(fake, torch.zeros_like(fake)))
    torch.testing.assert_close(d_loss_nonsaturating(real, fake), ref_d)
    ref_g = F.binary_cross_entropy_with_logits(fake, torch.ones_like(fake))
    torch.testing.assert_close(g_loss_nonsaturating(fake), ref_g)
    # and against the textbook probability form (fine for moderate logits)
    p_r, p_f = torch.sigmoid(real.double()), torch.sigmoid(fake.double())
    textbook = -(torch.log(p_r).mean() + torch.log1p(-p_f).mean())
    torch.testing.assert_close(d_loss_nonsaturating(real.double(), fake.double()), textbook)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("big", [1e4, 1e30])
def test_finite_values_and_gradients_at_huge_logits(dtype, big):
    logits = torch.tensor([big, -big, 0.0, big, -big], dtype=dtype)
    real = logits.clone().requires_grad_(True)
    fake = logits.flip(0).clone().requires_grad_(True)
    d = d_loss_nonsaturating(real, fake)
    gl = g_loss_nonsaturating(fake)
    assert d.dtype == torch.float32 and gl.dtype == torch.float32
    assert torch.isfinite(d) and torch.isfinite(gl)
    (d + gl).backward()
    assert torch.isfinite(real.grad.float()).all() and torch.isfinite(fake.grad.float()).all()
    # Exact values: softplus(-l) is |l| for l = -big, 0 for l = +big, log 2 at 0.
    b = float(torch.tensor(big, dtype=dtype))
    expected_d = (2 * b + math.log(2)) / 5 + (2 * b + math.log(2)) / 5
    assert d.item() == pytest.approx(expected_d, rel=1e-6)
    # d/dl softplus(-l) = -sigmoid(-l): -1 at -big, 0 at +big, -1/2 at 0 (divided by the batch size).
    tol = 1e-6 if dtype == torch.float32 else 4e-3  # the gradient is cast back to the input's dtype
    torch.testing.assert_close(real.grad.float(), torch.tensor([0.0, -1.0, -0.5, 0.0, -1.0]) / 5, rtol=tol, atol=0)


def test_confident_correct_discriminator_has_zero_loss():
    real = torch.full((4,), 1e4)
    assert d_loss_nonsaturating(real, -real).item() == 0.0
    assert g_loss_nonsaturating(real).item() == 0.0


def test_bad_inputs():
    with pytest.raises(ValueError, match="real_logits"):
        d_loss_nonsaturating(torch.ones(3, dtype=torch.long), torch.ones(3))
    with pytest.raises(ValueError, match="fake_logits"):
        g_loss_nonsaturating(torch.empty(0))
    with pytest.raises(ValueError, match="shape"):
        reconstruction_loss(torch.zeros(2, 3), torch.zeros(3, 2))


# ---------------------------------------------------------------------- optimal discriminator
def test_optimal_discriminator_closed_form():
    """Two points x1, x2; real puts mass p on x1, fake q. D free per point: the minimiser is
    l_i = log(p_i / q_i) and the minimum log 4 - 2 JSD (Goodfellow et al. 2014, Prop. 1)."""
    p, q = torch.tensor([0.75, 0.25], dtype=torch.float64), torch.tensor([0.25, 0.75], dtype=torch.float64)
    n = 8  # batches with the exact proportions: 6 x1 + 2 x2 real, 2 x1 + 6 x2 fake
    idx_real = torch.tensor([0] * 6 + [1] * 2)
    idx_fake = torch.tensor([0] * 2 + [1] * 6)

    def loss(l: torch.Tensor) -> torch.Tensor:
        return d_loss_nonsaturating(l[idx_real], l[idx_fake])

    l_star = torch.log(p / q).requires_grad_(True)
    value = loss(l_star)
    m = (p + q) / 2
    jsd = 0.5 * (p * torch.log(p / m)).sum() + 0.5 * (q * torch.log(q / m)).sum()
    assert value.item() == pytest.approx(math.log(4) - 2 * jsd.item(), abs=1e-12)
    (grad,) = torch.autograd.grad(value, l_star)
    assert grad.abs().max() < 1e-12
    g = _gen(0)
    for _ in range(10):  # any perturbation increases the loss (strictly convex in l)
        assert loss(l_star.detach() + 0.1 * torch.randn(2, generator=g, dtype=torch.float64)) > value
    assert len(idx_real) == len(idx_fake) == n
    # Equal distributions: D* = 0 everywhere, loss log 4.
    assert d_loss_nonsaturating(torch.zeros(5), torch.zeros(3)).item() == pytest.approx(math.log(4))


# ---------------------------------------------------------------------- R1
def test_r1_of_linear_discriminator_is_squared_weight_norm():
    g = _gen(1)
    w = torch.randn(3, 5, 6, generator=g)
    x = torch.randn(4, 3, 5, 6, generator=g).requires_grad_(True)
    logits = (x * w).sum(dim=(1, 2, 3)) + 0.3
    r1 = r1_penalty(logits, x)
    torch.testing.assert_close(r1, w.square().sum(), rtol=1e-6, atol=0)


def test_r1_of_quadratic_discriminator_and_its_gradient():
    """D(x) = x^T A x / 2 + b^T x (flattened): grad = A_s x + b with A_s = (A + A^T) / 2.
    R1 = mean_i ||A_s x_i + b||^2 and dR1/db = mean_i 2 (A_s x_i + b) (create_graph works)."""
    g = _gen(2)
    n = 2 * 3 * 3
    a = torch.randn(n, n, generator=g, dtype=torch.float64)
    b = torch.randn(n, generator=g, dtype=torch.float64).requires_grad_(True)
    x = torch.randn(5, 2, 3, 3, generator=g, dtype=torch.float64).requires_grad_(True)
    flat = x.reshape(5, n)
    logits = 0.5 * torch.einsum("bi,ij,bj->b", flat, a, flat) + flat @ b
    r1 = r1_penalty(logits, x)
    a_s = 0.5 * (a + a.T)
    grad_ref = flat.detach() @ a_s.T + b.detach()
    torch.testing.assert_close(r1, grad_ref.square().sum(1).mean(), rtol=1e-12, atol=0)
    (db,) = torch.autograd.grad(r1, b)
    torch.testing.assert_close(db, 2 * grad_ref.mean(0), rtol=1e-12, atol=1e-12)


def test_r1_backpropagates_through_patch_discriminator():
    torch.manual_seed(3)
    d = PatchDiscriminator(16, base_channels=8, max_channels=32, norm="spectral+instance")
    x = (torch.rand(2, 3, 16, 16, generator=_gen(3)) * 2 - 1).requires_grad_(True)
    r1 = r1_penalty(d(x), x)
    assert r1.ndim == 0 and torch.isfinite(r1) and r1 > 0
    r1.backward()
    last_bias = d.head.bias  # grad_x D does not depend on the output bias
    for name, p in d.named_parameters():
        if p is last_bias:
            assert p.grad is None
            continue
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    # Equals a per-sample brute force (eval mode: spectral norm's u / v stay fixed between calls).
    d.eval()
    per = []
    for i in range(2):
        xi = x[i:i + 1].detach().clone().requires_grad_(True)
        (gi,) = torch.autograd.grad(d(xi).sum(), xi)
        per.append(gi.square().sum())
    xe = x.detach().clone().requires_grad_(True)
    torch.testing.assert_close(r1_penalty(d(xe), xe), torch.stack(per).mean(), rtol=1e-5, atol=1e-8)


def test_r1_errors():
    x = torch.randn(2, 3)
    with pytest.raises(ValueError, match="requires_grad"):
        r1_penalty((x * 2).sum(1).requires_grad_(True), x)
    x.requires_grad_(True)
    with torch.no_grad():
        detached = x.sum(1)
    with pytest.raises(ValueError, match="no graph"):
        r1_penalty(detached, x)
    other = torch.randn(2, 3, requires_grad=True)
    with pytest.raises(ValueError, match="does not depend"):
        r1_penalty(other.sum(1), x)


def test_r1_bf16_logits_fp32_result():
    w = torch.randn(3, 4, 4, generator=_gen(4))
    x = torch.randn(2, 3, 4, 4, generator=_gen(5)).requires_grad_(True)
    logits = (x * w).sum(dim=(1, 2, 3)).to(torch.bfloat16)
    r1 = r1_penalty(logits, x)
    assert r1.dtype == torch.float32
    torch.testing.assert_close(r1, w.square().sum(), rtol=1e-6, atol=0)


# ---------------------------------------------------------------------- others
def test_reconstruction_loss_is_mse():
    g = _gen(6)
    pred, target = torch.rand(2, 8, 8, 3, generator=g), torch.rand(2, 8, 8, 3, generator=g)
    torch.testing.assert_close(reconstruction_loss(pred, target), ((pred - target) ** 2).mean())
    out = reconstruction_loss(pred.bfloat16(), target)
    assert out.dtype == torch.float32


def test_logit_stats():
    real = torch.tensor([2.0, -1.0, 1e30, 0.5])
    fake = torch.tensor([-3.0, 1.0, -1e30])
    s = logit_stats(real, fake)
    sig = lambda t: 1 / (1 + math.exp(-t))  # noqa: E731
    assert s["d_real"] == pytest.approx((sig(2) + sig(-1) + 1.0 + sig(0.5)) / 4)
    assert s["d_fake"] == pytest.approx((sig(-3) + sig(1) + 0.0) / 3)
    assert s["accuracy"] == pytest.approx(5 / 7)
    assert s["logit_fake"] == pytest.approx(-1e30 / 3, rel=1e-6)
    assert all(isinstance(v, float) and math.isfinite(v) for v in s.values())
    s16 = logit_stats(torch.full((3,), 1e30).bfloat16(), torch.full((2,), -1e30).bfloat16())
    assert s16["d_real"] == 1.0 and s16["d_fake"] == 0.0 and s16["accuracy"] == 1.0


def test_mode_seeking_loss_closed_form():
    # pairs (0, 2) and (1, 3): image L1 distances 0.5 and 0.25, code L1 distances 1 and 0.5 -> ratios 0.5, 0.5
    images = torch.zeros(4, 1, 2, 2)
    images[2] += 0.5
    images[3] += 0.25
    codes = torch.zeros(4, 2)
    codes[2] += 1.0
    codes[3] += 0.5
    from anerf.models.gan.losses import mode_seeking_loss

    assert mode_seeking_loss(images, codes, eps=0.0).item() == pytest.approx(2.0)
    # a collapsed batch costs the most, bounded by 1 / eps; a batch of one has nothing to compare
    assert mode_seeking_loss(torch.ones(4, 1, 2, 2), codes, eps=1e-2).item() == pytest.approx(100.0)
    assert mode_seeking_loss(images[:1], codes[:1]).item() == 0.0


def test_mode_seeking_loss_gradient_spreads_images():
    from anerf.models.gan.losses import mode_seeking_loss

    g = torch.Generator().manual_seed(0)
    images = (0.5 + 0.01 * torch.randn(6, 3, 4, 4, generator=g)).requires_grad_(True)
    codes = torch.randn(6, 8, generator=g)
    loss = mode_seeking_loss(images, codes)
    loss.backward()
    with torch.no_grad():
        stepped = images - 1e-4 * images.grad
    spread = lambda x: (x[:3] - x[3:]).abs().mean().item()  # noqa: E731
    assert torch.isfinite(images.grad).all()
    assert spread(stepped) > spread(images)
    assert mode_seeking_loss(stepped, codes).item() < loss.item()
