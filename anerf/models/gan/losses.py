"""GAN losses on discriminator logits, the R1 gradient penalty and logging statistics.

Everything takes raw logits ``l = D(x)`` (docs/architecture.md "Numerics": softplus, never
``log(sigmoid)``). With ``softplus(t) = log(1 + e^t)``::

    -log sigmoid(l)     = softplus(-l)        (a "real" target)
    -log(1 - sigmoid(l)) = softplus(l)         (a "fake" target)

``torch.nn.functional.softplus`` returns ``t`` itself past ``t > 20`` and its gradient is
``sigmoid(t)`` in ``[0, 1]``, so values and gradients stay finite for any finite logit
(checked at ``+-1e4`` and ``+-1e30``). Half-precision logits (bf16 / fp16 from autocast) are
promoted to float32 before any arithmetic; every loss is a float32 (or float64) scalar.

R1 weighting convention (Mescheder, Geiger, Nowozin 2018)
    The paper writes ``R1 = (gamma / 2) E_real ||grad_x D(x)||^2``. :func:`r1_penalty` returns
    the bare ``E_real ||grad_x D(x)||^2`` (squared gradient summed over all pixels and
    channels of a sample, averaged over the batch) and the trainer adds
    ``weight * r1_penalty(...)``, exactly GAN_stability's / GRAF's ``reg_param``:
    ``weight = gamma / 2``, so their ``reg_param = 10`` is ``gamma = 20``. Lazy regularisation
    (StyleGAN2, Karras et al. 2020): computing the penalty only every ``k``-th D step and
    adding ``k * weight * r1_penalty(...)`` on those steps keeps the same expected strength.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "opacity_binary_prior", "mode_seeking_loss",
    "gaussian_blur",
    "d_loss_nonsaturating", "g_loss_nonsaturating", "r1_penalty", "reconstruction_loss", "logit_stats",
]


def _fp32(name: str, x: Tensor) -> Tensor:
    """``x`` in at least float32 precision (half types promoted; float64 kept)."""
    if not isinstance(x, Tensor) or not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got "
                         f"{x.dtype if isinstance(x, Tensor) else type(x).__name__}")
    if x.numel() == 0:
        raise ValueError(f"{name} is empty (shape {tuple(x.shape)})")
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def d_loss_nonsaturating(real_logits: Tensor, fake_logits: Tensor) -> Tensor:
    """Discriminator loss ``mean softplus(-D(real)) + mean softplus(D(fake))``.

    Equal to ``BCE_with_logits(real, 1) + BCE_with_logits(fake, 0)`` (Goodfellow et al. 2014).
    For fixed densities its minimiser is ``D*(x) = log(p_real(x) / p_fake(x))`` with value
    ``log 4 - 2 JSD(p_real || p_fake)``.

    Args:
        real_logits: ``(B_r,)`` (any shape) logits of real samples.
        fake_logits: ``(B_f,)`` (any shape) logits of generated samples.

    Returns:
        ``()`` scalar loss.
    """
    real = _fp32("real_logits", real_logits)
    fake = _fp32("fake_logits", fake_logits)
    return F.softplus(-real).mean() + F.softplus(fake).mean()


def g_loss_nonsaturating(fake_logits: Tensor) -> Tensor:
    """Non-saturating generator loss ``mean softplus(-D(G(z)))`` (``-log D``, Goodfellow et al. 2014).

    Args:
        fake_logits: ``(B,)`` (any shape) logits of generated samples.

    Returns:
        ``()`` scalar loss.
    """
    return F.softplus(-_fp32("fake_logits", fake_logits)).mean()


def r1_penalty(real_logits: Tensor, real_images: Tensor) -> Tensor:
    """``E_x ||grad_x D(x)||^2`` on real samples (module docstring: the ``gamma / 2`` convention).

    The gradient is taken with ``create_graph=True`` so the penalty can be back-propagated into
    the discriminator's parameters. Gradients of the summed logits are per-sample gradients only
    when samples do not interact inside ``D`` (no batch norm; instance norm is fine).

    Args:
        real_logits: ``(B,)`` logits ``D(real_images)``.
        real_images: ``(B, ...)`` the discriminator's input; it must require grad *before*
            ``D`` is applied (``real_images.requires_grad_(True)``).

    Returns:
        ``()`` scalar: the squared gradient norm, summed over each sample's elements and
        averaged over the ``B`` samples.

    Raises:
        ValueError: when ``real_images`` does not require grad or ``real_logits`` does not depend on it.
    """
    logits = _fp32("real_logits", real_logits)
    if not isinstance(real_images, Tensor) or not real_images.requires_grad:
        raise ValueError("r1_penalty: real_images must require grad before the discriminator is applied "
                         "(call real_images.requires_grad_(True) first)")
    if not logits.requires_grad:
        raise ValueError("r1_penalty: real_logits carries no graph (computed under torch.no_grad()?)")
    (grad,) = torch.autograd.grad(logits.sum(), real_images, create_graph=True, allow_unused=True)
    if grad is None:
        raise ValueError("r1_penalty: real_logits does not depend on real_images")
    grad = _fp32("grad", grad)
    return grad.square().reshape(grad.shape[0], -1).sum(dim=1).mean()


def reconstruction_loss(pred: Tensor, target: Tensor) -> Tensor:
    """Mean squared error ``mean((pred - target)^2)``, computed in float32.

    Args:
        pred: ``(...)`` predictions.
        target: ``(...)`` targets of the same shape.

    Returns:
        ``()`` scalar loss.
    """
    p, t = _fp32("pred", pred), _fp32("target", target)
    if p.shape != t.shape:
        raise ValueError(f"reconstruction_loss: pred has shape {tuple(p.shape)} but target {tuple(t.shape)}")
    return F.mse_loss(p, t.to(p.dtype))


@torch.no_grad()
def logit_stats(real_logits: Tensor, fake_logits: Tensor) -> dict[str, float]:
    """Discriminator statistics for logging (one device sync).

    Args:
        real_logits: ``(B_r,)`` logits of real samples.
        fake_logits: ``(B_f,)`` logits of generated samples.

    Returns:
        ``{"d_real", "d_fake"}``: mean ``sigmoid`` probabilities (``sigmoid`` saturates to exactly
        0 / 1 without overflow); ``{"logit_real", "logit_fake"}``: mean logits;
        ``"accuracy"``: fraction of samples on the correct side of 0 (real ``> 0``, fake ``< 0``).
    """
    real = _fp32("real_logits", real_logits).detach().reshape(-1).float()
    fake = _fp32("fake_logits", fake_logits).detach().reshape(-1).float()
    correct = (real > 0).sum() + (fake < 0).sum()
    values = torch.stack([
        torch.sigmoid(real).mean(), torch.sigmoid(fake).mean(), real.mean(), fake.mean(),
        correct.to(real.dtype) / (real.numel() + fake.numel()),
    ]).tolist()
    return dict(zip(("d_real", "d_fake", "logit_real", "logit_fake", "accuracy"), values))


def opacity_binary_prior(opacity: Tensor) -> Tensor:
    """Mean ``4 o (1 - o)`` over pixels: 0 for opacity exactly 0 or 1, 1 at ``o = 0.5``.

    Pushes each ray to be either empty or opaque (fog costs most). Its gradient ``4 (1 - 2 o)``
    vanishes only at ``o = 0.5``, an unstable point, so pixels are driven apart from it.

    Args:
        opacity: ``(B, H, W)`` (any shape) accumulated opacity in ``[0, 1]``.

    Returns:
        ``()`` scalar.
    """
    o = _fp32("opacity", opacity)
    return (4.0 * o * (1.0 - o)).mean()


def mode_seeking_loss(images: Tensor, codes: Tensor, eps: float = 1e-2) -> Tensor:
    """Mode-seeking regulariser (MSGAN, Mao et al. 2019): small when distinct codes give distinct images.

    The batch is split into halves paired ``i <-> i + B/2``; for each pair the ratio
    ``r = mean |x_i - x_j| / mean |z_i - z_j|`` measures how far the images move per unit of
    latent distance, and the loss is ``1 / (mean r + eps)``. A generator that maps every code to
    the same image (mode collapse) has ``r = 0`` and the largest loss, so minimising it spreads the
    samples; the reciprocal saturates once images differ, so it cannot drive them apart without bound.

    Args:
        images: ``(B, ...)`` generated images (any channels, e.g. RGB and opacity), ``B >= 2``.
        codes: ``(B, D)`` the latent codes that made them.
        eps: bounds the loss (at ``1 / eps``) and its gradient for a fully collapsed batch (MSGAN uses
            1e-5; a collapsed batch then has gradients of 1e10).

    Returns:
        ``()`` float32 scalar; 0 for a batch of one (nothing to compare).
    """
    x, z = _fp32("images", images), _fp32("codes", codes)
    half = x.shape[0] // 2
    if half == 0:
        return x.sum() * 0.0
    dx = (x[:half] - x[half:2 * half]).abs().reshape(half, -1).mean(1)
    dz = (z[:half] - z[half:2 * half]).abs().reshape(half, -1).mean(1)
    return 1.0 / ((dx / dz.clamp_min(eps)).mean() + eps)


def gaussian_blur(images: Tensor, sigma: float) -> Tensor:
    """Separable Gaussian blur of ``(B, C, H, W)`` images, reflected borders; ``sigma <= 0``: unchanged.

    The kernel has radius ``ceil(3 sigma)`` (capped so it fits the image) and sums to 1, so a
    constant image stays constant. Used on the discriminator's inputs early in training (EG3D).
    """
    if sigma <= 0:
        return images
    h, w = images.shape[-2:]
    radius = max(1, min(int(math.ceil(3.0 * sigma)), (min(h, w) - 1)))
    x = torch.arange(-radius, radius + 1, dtype=images.dtype, device=images.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    c = images.shape[1]
    out = F.pad(images, (radius, radius, 0, 0), mode="reflect")
    out = F.conv2d(out, k.reshape(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    out = F.pad(out, (0, 0, radius, radius), mode="reflect")
    return F.conv2d(out, k.reshape(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)
