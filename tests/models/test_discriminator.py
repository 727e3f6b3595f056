"""PatchDiscriminator: layer layout per resolution, batch 1, gradients, spectral norm ~ 1,
buffers (DDP), bad arguments, and one Adam step that separates real from fake."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from anerf.models.gan.discriminator import PatchDiscriminator
from anerf.models.gan.losses import d_loss_nonsaturating

SMALL = {"base_channels": 8, "max_channels": 32}
NORMS = ["spectral", "instance", "spectral+instance", "none"]


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _images(b: int, k: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(b, 3, k, k, generator=_gen(seed)) * 2 - 1


def _convs(d: nn.Module) -> list[nn.Conv2d]:
    return [m for m in d.modules() if isinstance(m, nn.Conv2d)]


@pytest.mark.parametrize("resolution", [4, 8, 16, 32, 64, 128])
@pytest.mark.parametrize("norm", NORMS)
def test_shapes_and_layout(resolution, norm):
    torch.manual_seed(0)
    d = PatchDiscriminator(resolution, norm=norm, **SMALL)
    convs = _convs(d)
    n_down = int(math.log2(resolution // 4))
    assert d.num_downsamplings == n_down and len(convs) == n_down + 1
    # Stride-2 4x4 convs with doubling, capped widths, then one 4x4 valid conv to 1 channel.
    expected = [3] + [min(8 * 2 ** i, 32) for i in range(n_down)]
    assert d.channels == expected
    for conv, c_in, c_out in zip(convs[:-1], expected[:-1], expected[1:]):
        assert (conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding) == \
            (c_in, c_out, (4, 4), (2, 2), (1, 1))
    last = convs[-1]
    assert (last.out_channels, last.kernel_size, last.stride, last.padding) == (1, (4, 4), (1, 1), (0, 0))
    n_in = sum(isinstance(m, nn.InstanceNorm2d) for m in d.modules())
    assert n_in == (max(n_down - 1, 0) if "instance" in norm else 0)
    for b in (1, 3):
        out = d(_images(b, resolution))
        assert out.shape == (b,) and out.dtype == torch.float32 and torch.isfinite(out).all()


def test_default_widths_match_graf_64():
    d = PatchDiscriminator(64)
    assert d.channels == [3, 64, 128, 256, 512]
    assert sum(p.numel() for p in d.parameters()) == 2_764_737  # the count in the module docstring


@pytest.mark.parametrize("norm", NORMS)
def test_gradients_reach_input_and_every_parameter(norm):
    torch.manual_seed(1)
    d = PatchDiscriminator(16, norm=norm, **SMALL)
    x = _images(1, 16).requires_grad_(True)  # batch 1: instance norm must still work
    d(x).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    for name, p in d.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_samples_are_independent():
    """No batch coupling (R1's summed-logit gradient needs per-sample outputs)."""
    torch.manual_seed(2)
    d = PatchDiscriminator(16, norm="spectral+instance", **SMALL).eval()
    x = _images(4, 16)
    full = d(x)
    single = torch.cat([d(x[i:i + 1]) for i in range(4)])
    torch.testing.assert_close(full, single, atol=1e-5, rtol=1e-5)


def test_spectral_norm_bounds_each_conv():
    torch.manual_seed(3)
    d = PatchDiscriminator(32, norm="spectral", **SMALL).train()
    for _ in range(20):  # power iterations: 15 at construction + one per training forward
        d(_images(2, 32))
    for conv in _convs(d):
        w = conv.weight.detach()  # the parametrised (normalised) weight
        sigma = torch.linalg.matrix_norm(w.reshape(w.shape[0], -1).double(), ord=2)
        assert abs(sigma.item() - 1.0) < 1e-2, sigma
        raw = conv.parametrizations.weight.original.detach()
        raw_sigma = torch.linalg.matrix_norm(raw.reshape(raw.shape[0], -1).double(), ord=2)
        torch.testing.assert_close(w.double() * raw_sigma, raw.double(), rtol=1e-2, atol=1e-5)


def test_no_norm_keeps_raw_weights():
    d = PatchDiscriminator(16, norm="none", **SMALL)
    assert not any(hasattr(c, "parametrizations") for c in _convs(d))
    assert list(d.buffers()) == []


@pytest.mark.parametrize("norm", NORMS)
def test_buffers_only_spectral_vectors(norm):
    """DDP: the only buffers are spectral norm's u/v, untouched by an eval-mode forward."""
    d = PatchDiscriminator(16, norm=norm, **SMALL)
    names = [n for n, _ in d.named_buffers()]
    if "spectral" in norm:
        assert names and all(".parametrizations.weight." in n for n in names)
    else:
        assert names == []
    before = {n: b.clone() for n, b in d.named_buffers()}
    d.eval()(_images(2, 16))
    for n, b in d.named_buffers():
        assert torch.equal(before[n], b), n


@pytest.mark.parametrize("bad", [0, 2, 3, 12, 48, 100, -8, 16.5, "64", True])
def test_bad_resolution(bad):
    with pytest.raises(ValueError, match="resolution"):
        PatchDiscriminator(bad)


def test_bad_arguments_and_input():
    with pytest.raises(ValueError, match="norm"):
        PatchDiscriminator(16, norm="batch")
    with pytest.raises(ValueError, match="base_channels"):
        PatchDiscriminator(16, base_channels=0)
    d = PatchDiscriminator(16, **SMALL)
    with pytest.raises(ValueError, match=r"\(B, 3, 16, 16\)"):
        d(_images(2, 32))
    with pytest.raises(ValueError, match=r"\(B, 3, 16, 16\)"):
        d(torch.zeros(3, 16, 16))


@pytest.mark.parametrize("norm", ["spectral", "spectral+instance"])
def test_one_adam_step_separates_real_from_fake(norm):
    torch.manual_seed(4)
    d = PatchDiscriminator(16, norm=norm, **SMALL)
    g = _gen(5)
    # Real: smooth horizontal ramps; fake: white noise -- clearly different distributions.
    ramp = torch.linspace(-1, 1, 16).expand(16, 16)
    real = (ramp * (0.5 + 0.5 * torch.rand(8, 1, 1, 1, generator=g))).expand(8, 3, 16, 16).contiguous()
    fake = torch.rand(8, 3, 16, 16, generator=g) * 2 - 1

    def margin() -> float:
        d.eval()
        with torch.no_grad():
            m = (d(real).mean() - d(fake).mean()).item()
        d.train()
        return m

    before = margin()
    opt = torch.optim.Adam(d.parameters(), lr=1e-3, betas=(0.0, 0.99))
    loss = d_loss_nonsaturating(d(real), d(fake))
    opt.zero_grad()
    loss.backward()
    opt.step()
    after = margin()
    assert after > before + 1e-3, (before, after)
    with torch.no_grad():
        assert d_loss_nonsaturating(d(real), d(fake)) < loss


def test_bf16_autocast_forward_and_r1():
    """Mixed precision: bf16 logits, yet the losses and R1 come out float32 and finite."""
    from anerf.models.gan.losses import r1_penalty

    torch.manual_seed(6)
    d = PatchDiscriminator(16, norm="spectral+instance", **SMALL)
    x = _images(2, 16).requires_grad_(True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits = d(x)
        r1 = r1_penalty(logits, x)
        loss = d_loss_nonsaturating(logits, -logits)
    assert logits.dtype == torch.bfloat16 and r1.dtype == loss.dtype == torch.float32
    (loss + 10.0 * r1).backward()
    assert all(torch.isfinite(p.grad).all() for p in d.parameters() if p.grad is not None)
    assert all(b.dtype == torch.float32 for b in d.buffers())  # u / v not downcast


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_forward_backward():
    d = PatchDiscriminator(32, norm="spectral+instance", **SMALL).cuda()
    x = _images(2, 32).cuda().requires_grad_(True)
    with torch.autocast("cuda", dtype=torch.bfloat16):
        out = d(x)
    assert out.device.type == "cuda" and out.shape == (2,)
    out.float().sum().backward()
    assert torch.isfinite(x.grad).all()
