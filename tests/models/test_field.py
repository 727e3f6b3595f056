"""Radiance field: shapes, ranges, the latent split (z_app never changes sigma), view dependence,
truncated exp, a live initial density, and a tiny overfitting run."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from anerf.models.fields.mlp_field import RadianceField, SplitLinear, trunc_exp

SMALL = {"pos_bands": 4, "dir_bands": 2, "width": 32, "depth": 4, "skips": (1,), "color_width": 16}


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _points(*lead, seed=0, scale=1.0):
    g = _gen(seed)
    x = (torch.rand(*lead, 3, generator=g) * 2 - 1) * scale
    d = F.normalize(torch.randn(*lead, 3, generator=g), dim=-1)
    return x, d


def _field(seed=0, **kwargs) -> RadianceField:
    torch.manual_seed(seed)
    return RadianceField(**{**SMALL, **kwargs})


# ---------------------------------------------------------------------- shapes and ranges
@pytest.mark.parametrize("shape_dim,appearance_dim", [(0, 0), (8, 0), (0, 5), (8, 5)])
@pytest.mark.parametrize("view_dependent", [True, False])
def test_shapes_and_ranges(shape_dim, appearance_dim, view_dependent):
    field = _field(shape_dim=shape_dim, appearance_dim=appearance_dim, view_dependent=view_dependent)
    x, d = _points(2, 5, 7, scale=3.0)
    zs = torch.randn(2, 1, 1, shape_dim) if shape_dim else None  # one code per object, broadcast
    za = torch.randn(2, 5, 7, appearance_dim) if appearance_dim else None  # full shape
    sigma, rgb = field(x, d if view_dependent else None, zs, za)
    assert sigma.shape == (2, 5, 7) and rgb.shape == (2, 5, 7, 3)
    assert (sigma >= 0).all() and torch.isfinite(sigma).all()
    assert (rgb >= 0).all() and (rgb <= 1).all()
    assert torch.equal(field.density(x, zs), sigma)
    # flat and scalar-lead inputs
    s_flat, rgb_flat = field(x.reshape(-1, 3), d.reshape(-1, 3) if view_dependent else None,
                             None if zs is None else zs[0, 0], None if za is None else za.reshape(-1, appearance_dim))
    assert s_flat.shape == (70,) and rgb_flat.shape == (70, 3)
    s0, rgb0 = field(x[0, 0, 0], d[0, 0, 0] if view_dependent else None,
                     None if zs is None else zs[0, 0, 0], None if za is None else za[0, 0, 0])
    assert s0.shape == () and rgb0.shape == (3,)


def test_broadcast_inputs_equal_expanded_inputs():
    field = _field(shape_dim=6, appearance_dim=4)
    x, _ = _points(3, 8)
    d = F.normalize(torch.randn(3, 1, 3, generator=_gen(1)), dim=-1)  # one direction per ray
    zs, za = torch.randn(6, generator=_gen(2)), torch.randn(3, 1, 4, generator=_gen(3))
    sigma, rgb = field(x, d, zs, za)
    sigma_e, rgb_e = field(x, d.expand(3, 8, 3), zs.expand(3, 8, 6), za.expand(3, 8, 4))
    torch.testing.assert_close(sigma, sigma_e)
    torch.testing.assert_close(rgb, rgb_e)


def test_split_linear_equals_linear_on_concatenation():
    layer = SplitLinear((5, 3, 2), 7)
    a, b, c = torch.randn(4, 6, 5), torch.randn(4, 1, 3), torch.randn(2)
    full = torch.cat([a, b.expand(4, 6, 3), c.expand(4, 6, 2)], -1)
    torch.testing.assert_close(layer([a, b, c]), layer.linear(full))


def test_skip_layer_widths_follow_nerf():
    field = RadianceField()  # 8 x 256, skips=(4,): the input re-enters after the fifth layer
    in_dims = [layer.linear.in_features for layer in field.trunk]
    assert in_dims == [63, 256, 256, 256, 256, 256 + 63, 256, 256]
    assert field.color_hidden.linear.in_features == 256 + 27
    conditioned = RadianceField(shape_dim=128, appearance_dim=64, view_dependent=False)
    assert [layer.linear.in_features for layer in conditioned.trunk][::5] == [63 + 128, 256 + 63 + 128]
    assert conditioned.color_hidden.linear.in_features == 256 + 64


def test_rejects_bad_configuration_and_inputs():
    with pytest.raises(ValueError, match="skips"):
        RadianceField(depth=4, skips=(3,))
    with pytest.raises(ValueError, match="density_activation"):
        RadianceField(density_activation="relu")
    field = _field(shape_dim=4)
    x, d = _points(5)
    with pytest.raises(ValueError, match="z_shape"):
        field(x, d)  # code missing
    with pytest.raises(ValueError, match="z_app"):
        field(x, d, torch.zeros(4), torch.zeros(3))  # no appearance code in this field
    with pytest.raises(ValueError, match="broadcast"):
        field(x, d, torch.zeros(2, 5, 4))  # would enlarge the points' shape
    with pytest.raises(ValueError, match="directions"):
        field(x, None, torch.zeros(4))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        field(x[:, :2], d, torch.zeros(4))


# ---------------------------------------------------------------------- the latent split
def test_appearance_code_never_changes_density():
    field = _field(shape_dim=8, appearance_dim=8)
    x, d = _points(64)
    zs = torch.randn(8, generator=_gen(1))
    za1, za2 = torch.randn(64, 8, generator=_gen(2)), 10 * torch.randn(64, 8, generator=_gen(3))
    s1, rgb1 = field(x, d, zs, za1)
    s2, rgb2 = field(x, d, zs, za2)
    assert torch.equal(s1, s2)
    assert (rgb1 - rgb2).abs().max() > 1e-3
    # and no gradient path from z_app to sigma
    za = za1.clone().requires_grad_(True)
    s, _ = field(x, d, zs, za)
    assert not s.requires_grad or torch.autograd.grad(s.sum(), za, allow_unused=True)[0] is None


def test_shape_code_changes_density():
    field = _field(shape_dim=8, appearance_dim=8)
    x, d = _points(64)
    za = torch.randn(8, generator=_gen(1))
    s1, _ = field(x, d, torch.randn(8, generator=_gen(2)), za)
    s2, _ = field(x, d, torch.randn(8, generator=_gen(3)), za)
    assert (s1 - s2).abs().max() > 1e-4


def test_view_independent_field_ignores_directions_exactly():
    field = _field(view_dependent=False, appearance_dim=3)
    x, d = _points(32)
    za = torch.randn(3)
    s_none, rgb_none = field(x, None, z_app=za)
    s_d, rgb_d = field(x, d, z_app=za)
    s_other, rgb_other = field(x, -d, z_app=za)
    assert torch.equal(s_none, s_d) and torch.equal(s_d, s_other)
    assert torch.equal(rgb_none, rgb_d) and torch.equal(rgb_d, rgb_other)
    assert field.dir_encoding is None


def test_view_dependent_field_uses_directions_for_colour_only():
    field = _field()
    x, d = _points(32)
    s1, rgb1 = field(x, d)
    s2, rgb2 = field(x, -d)
    assert torch.equal(s1, s2)
    assert (rgb1 - rgb2).abs().max() > 1e-4


# ---------------------------------------------------------------------- density activation
def test_trunc_exp_forward_is_exp_and_gradient_is_clamped():
    x = torch.linspace(-30.0, 80.0, 221)
    assert torch.equal(trunc_exp(x), torch.exp(x))
    x = torch.tensor([-5.0, 0.0, 3.0, 15.0, 20.0, 100.0], requires_grad=True)
    y = trunc_exp(x)
    assert torch.isinf(y[-1])  # exp(100) overflows float32, like torch.exp
    (grad,) = torch.autograd.grad(y.sum(), x)
    assert torch.isfinite(grad).all()
    expected = torch.exp(torch.tensor([-5.0, 0.0, 3.0, 15.0, 15.0, 15.0]))
    torch.testing.assert_close(grad, expected)


def test_trunc_exp_double_backward():
    x = torch.tensor([-2.0, 0.5, 3.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(trunc_exp, (x,))
    assert torch.autograd.gradgradcheck(trunc_exp, (x,))


@pytest.mark.parametrize("activation", ["trunc_exp", "softplus"])
def test_gradients_finite_at_huge_pre_activations(activation):
    field = _field(density_activation=activation, density_bias=100.0)  # raw + bias ~ 100
    x, _ = _points(16)
    sigma = field.density(x)
    assert (sigma > 50).all()  # trunc_exp: exp(100) is inf in float32, softplus: ~100
    sigma.mean().backward()
    grads = [p.grad for p in field.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert field.density_head.weight.grad.abs().sum() > 0


@pytest.mark.parametrize("activation,level", [("softplus", math.log1p(math.exp(-1.0))), ("trunc_exp", math.exp(-1.0))])
def test_initial_density_is_alive(activation, level):
    field = _field(density_activation=activation, width=64, depth=4, skips=(2,), pos_bands=6)
    x, d = _points(512)
    sigma, rgb = field(x, d)
    assert (sigma > 0).all()
    assert sigma.mean().item() == pytest.approx(level, abs=0.05)  # density_bias = -1, documented level
    (sigma.mean() + rgb.mean()).backward()
    for name in ("density_head.weight", "trunk.0.linear.weight", "trunk.3.linear.weight", "color_out.weight"):
        grad = dict(field.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0, name


def test_density_bias_is_the_initial_level():
    field = _field()
    assert torch.count_nonzero(field.density_head.bias) == 0


# ---------------------------------------------------------------------- learning sanity
def test_tiny_field_overfits_a_3d_toy_target():
    field = _field(pos_bands=3, width=32, depth=2, skips=(), view_dependent=False, color_width=16)
    x, _ = _points(256, seed=5)
    target_sigma = 2.0 + torch.sin(math.pi * x[:, 0]) * torch.cos(math.pi * x[:, 1])
    target_rgb = torch.stack([0.5 + 0.4 * torch.sin(math.pi * x[:, 0]), 0.5 + 0.4 * torch.cos(math.pi * x[:, 1]),
                              0.5 + 0.4 * x[:, 2]], -1)
    opt = torch.optim.Adam(field.parameters(), lr=1e-2)

    def loss_fn():
        sigma, rgb = field(x)
        return F.mse_loss(sigma, target_sigma) + F.mse_loss(rgb, target_rgb)

    initial = loss_fn().item()
    for _ in range(300):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        opt.step()
    final = loss_fn().item()
    assert final < 5e-3 and final < initial / 300, (initial, final)  # measured ~1.4e-3 from ~3
