"""2D GAN baseline (GAN_stability ResNet): shapes, output range, widths, parameter counts,
the 0.1-scaled residual block, gradients to every parameter, bad arguments."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from anerf.models.gan.gan2d import ResBlock, ResNetDiscriminator, ResNetGenerator

SMALL = {"base_channels": 8, "max_channels": 32}


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _count(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


@pytest.mark.parametrize("resolution", [8, 16, 32, 64])
def test_shapes_and_range(resolution):
    torch.manual_seed(0)
    g = ResNetGenerator(latent_dim=16, resolution=resolution, **SMALL)
    d = ResNetDiscriminator(resolution=resolution, **SMALL)
    for b in (1, 3):
        z = torch.randn(b, 16, generator=_gen(b)) * 10  # large z: tanh still bounds the output
        x = g(z)
        assert x.shape == (b, 3, resolution, resolution)
        assert x.abs().max() <= 1.0 and torch.isfinite(x).all()
        logits = d(x)
        assert logits.shape == (b,) and torch.isfinite(logits).all()


@pytest.mark.parametrize("resolution", [32, 64])
def test_default_sizes_and_parameter_counts(resolution):
    """Defaults (nf 64, nf_max 512, latent 256): the widths and counts of the module docstring."""
    g, d = ResNetGenerator(resolution=resolution), ResNetDiscriminator(resolution=resolution)
    counts = {32: (4_676_291, 2_579_649), 64: (9_395_907, 7_299_265)}[resolution]
    assert (_count(g), _count(d)) == counts
    if resolution == 64:
        assert g.channels == [512, 512, 256, 128, 64] and d.channels == [64, 128, 256, 512, 512]
    else:
        assert g.channels == [512, 256, 128, 64] and d.channels == [64, 128, 256, 512]
    # Independent count of the generator's first layer and to_rgb from the formulas.
    assert _count(g.fc) == 256 * g.channels[0] * 16 + g.channels[0] * 16
    assert _count(g.to_rgb) == 64 * 3 * 9 + 3
    with torch.no_grad():
        x = g(torch.randn(2, 256, generator=_gen(7)))
        assert x.shape == (2, 3, resolution, resolution) and d(x).shape == (2,)


def test_resblock_residual_scaling_and_shortcut():
    torch.manual_seed(1)
    x = torch.randn(2, 6, 5, 5, generator=_gen(1))
    same = ResBlock(6, 6)
    branch = same.conv_1(F.leaky_relu(same.conv_0(F.leaky_relu(x, 0.2)), 0.2))
    torch.testing.assert_close(same(x), x + 0.1 * branch)
    assert isinstance(same.shortcut, nn.Identity) and same.conv_0.out_channels == 6
    grow = ResBlock(6, 10)
    assert grow.conv_0.out_channels == 6 and grow.shortcut.bias is None  # hidden = min(in, out)
    branch = grow.conv_1(F.leaky_relu(grow.conv_0(F.leaky_relu(x, 0.2)), 0.2))
    torch.testing.assert_close(grow(x), grow.shortcut(x) + 0.1 * branch)


def test_spatial_layout():
    """Generator upsamples with nearest neighbour, discriminator downsamples by 3x3 average pooling."""
    g = ResNetGenerator(latent_dim=4, resolution=16, **SMALL)
    d = ResNetDiscriminator(resolution=16, **SMALL)
    ups = [m for m in g.modules() if isinstance(m, nn.Upsample)]
    assert len(ups) == 2 and all(u.mode == "nearest" and u.scale_factor == 2 for u in ups)
    pools = [m for m in d.modules() if isinstance(m, nn.AvgPool2d)]
    assert len(pools) == 2 and all((p.kernel_size, p.stride, p.padding) == (3, 2, 1) for p in pools)
    assert d.fc.in_features == d.channels[-1] * 16


def test_gradients_reach_every_parameter():
    torch.manual_seed(2)
    g = ResNetGenerator(latent_dim=8, resolution=16, **SMALL)
    d = ResNetDiscriminator(resolution=16, **SMALL)
    z = torch.randn(2, 8, generator=_gen(2))
    d(g(z)).sum().backward()
    for name, p in [*g.named_parameters(), *d.named_parameters()]:
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("bad", [4, 12, 0, 96, 33.0])
def test_bad_resolution(bad):
    with pytest.raises(ValueError, match="resolution"):
        ResNetGenerator(resolution=bad)
    with pytest.raises(ValueError, match="resolution"):
        ResNetDiscriminator(resolution=bad)


def test_bad_inputs():
    g = ResNetGenerator(latent_dim=8, resolution=8, **SMALL)
    with pytest.raises(ValueError, match=r"\(B, 8\)"):
        g(torch.zeros(2, 9))
    d = ResNetDiscriminator(resolution=8, **SMALL)
    with pytest.raises(ValueError, match=r"\(B, 3, 8, 8\)"):
        d(torch.zeros(2, 3, 16, 16))
    with pytest.raises(ValueError, match="latent_dim"):
        ResNetGenerator(latent_dim=0)
