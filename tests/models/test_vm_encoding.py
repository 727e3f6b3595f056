"""The vector-matrix encoding (anerf.models.fields.encodings.vector_matrix): a closed form (factors sampled from separable
polynomials that bilinear / linear interpolation reproduces exactly), the numba kernels against the
grid_sample path (features and factor gradients, coarse-to-fine weights, points outside the box), the
prepass reuse, and a GridField built on it."""

from __future__ import annotations

import pytest
import torch

from anerf.models.fields.grid_field import GridField
from anerf.models.fields.encodings.vector_matrix import PLANE_AXES, VMEncoding, vm_resolutions
from encoding_backends import features_and_grads_of_both_backends

LO, HI = torch.tensor([-1.0, -0.5, 0.0]), torch.tensor([1.0, 1.5, 3.0])


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _points(n: int = 2000) -> torch.Tensor:
    u = torch.rand(n, 3, generator=_gen(2)) * 1.2 - 0.1  # some outside the box: clamped to its border
    u[:40] = torch.tensor([1.0, 0.0, 1.0])  # the far corner belongs to the last interval
    return LO + u * (HI - LO)


def test_resolutions_halve_towards_the_coarse_scales():
    assert vm_resolutions(1, 291) == [291]
    assert vm_resolutions(3, 300) == [75, 150, 300]
    assert vm_resolutions(4, 5) == [2, 2, 2, 5]
    with pytest.raises(ValueError, match="num_scales"):
        vm_resolutions(0, 10)


@pytest.mark.parametrize("backend", ["auto", "torch"])
def test_features_are_plane_times_line_of_separable_polynomials(backend):
    # plane p holds M(a, b) = (1 + r) * (0.5 + a) * (2 - b) and line p holds v(c) = 1 + 3 (r + 1) c at the texels
    # (a, b, c the texel's box coordinates); bilinear / linear interpolation is exact for these, so the feature
    # of u is M(u_a, u_b) * v(u_c), with u the clamped box coordinate
    enc = VMEncoding(LO, HI, num_scales=1, components=3, finest_resolution=7)
    s = enc.resolutions[0] + 1
    t = torch.linspace(0, 1, s)
    r = torch.arange(3, dtype=torch.float32)
    with torch.no_grad():
        plane = (1 + r) * (0.5 + t[None, :, None]) * (2 - t[:, None, None])  # [b, a, r]
        enc.tables[0].copy_(plane.expand(3, s, s, 3))
        enc.tables[1].copy_((1 + 3 * (r + 1) * t[:, None]).expand(3, s, 3))
    enc.backend = backend
    x = _points()
    u = ((x - LO) / (HI - LO)).clamp(0, 1)
    out = enc(x).reshape(-1, 3, 3)
    for p, (a, b, c) in enumerate(PLANE_AXES):
        expect = (1 + r) * (0.5 + u[:, a, None]) * (2 - u[:, b, None]) * (1 + 3 * (r + 1) * u[:, c, None])
        torch.testing.assert_close(out[:, p], expect, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("scales,start_levels,progress,threads",
                         [(1, None, 1.0, 1), (1, None, 1.0, 2), (3, None, 1.0, 3), (3, 1, 0.3, 2), (1, None, 1.0, 4)])
def test_kernels_match_the_grid_sample_path(scales, start_levels, progress, threads):
    # threads: the serial kernels (1) and the parallel ones with their (plane, block of components) tasks:
    # 5 components in 2 uneven blocks (2 and 4 threads) or in 1 (3 threads)
    pytest.importorskip("numba", reason="numba is not installed: the PyTorch path is the only one")
    import numba

    if threads > numba.config.NUMBA_NUM_THREADS:
        pytest.skip(f"numba runs at most {numba.config.NUMBA_NUM_THREADS} threads here")
    enc = VMEncoding(LO, HI, num_scales=scales, components=5, finest_resolution=12, start_levels=start_levels,
                     generator=_gen(0))
    enc.set_progress(progress)
    x = _points()
    grad_out = torch.randn(x.shape[0], enc.out_dim, generator=_gen(3))
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        (fk, gk), (ft, gt) = features_and_grads_of_both_backends(enc, x, grad_out)
    finally:
        torch.set_num_threads(previous)
    torch.testing.assert_close(fk, ft, rtol=1e-5, atol=1e-6)
    for a, b in zip(gk, gt):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    if start_levels is not None:  # a scale not yet switched on gives 0 and gets no gradient
        weights = enc.level_weights()
        assert weights[-1] == 0.0 and float(fk[:, -15:].abs().max()) == 0.0 and float(gk[-1].abs().max()) == 0.0


def test_attach_gives_the_lookups_gradient_without_repeating_it():
    enc = VMEncoding(LO, HI, num_scales=2, components=4, finest_resolution=10, generator=_gen(0))
    x = _points(500)
    grad_out = torch.randn(500, enc.out_dim, generator=_gen(4))
    (enc(x) * grad_out).sum().backward()
    expect = [t.grad.clone() for t in enc.tables]
    for t in enc.tables:
        t.grad = None
    u, features = enc.lookup_detached(x)
    keep = torch.rand(500, generator=_gen(5)) < 0.6
    (enc.attach(x[keep], u[keep], features[keep]) * grad_out[keep]).sum().backward()
    for t in enc.tables:
        t.grad = None
    (enc.attach(x, u, features) * grad_out).sum().backward()
    for t, e in zip(enc.tables, expect):
        torch.testing.assert_close(t.grad, e, rtol=1e-5, atol=1e-6)


def test_positions_that_need_gradients_get_them():
    enc = VMEncoding(LO, HI, num_scales=1, components=2, finest_resolution=6, generator=_gen(0))
    x = _points(20).requires_grad_(True)
    enc(x).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()


def test_total_variation_is_zero_for_constant_factors_and_positive_otherwise():
    enc = VMEncoding(LO, HI, num_scales=2, components=3, finest_resolution=8, generator=_gen(0))
    assert float(enc.total_variation(64, generator=_gen(1)).detach()) > 0
    with torch.no_grad():
        for t in enc.tables:
            t.fill_(0.7)
    assert float(enc.total_variation(64, generator=_gen(1)).detach()) == 0.0


def test_grid_field_on_vm_factors_renders_and_learns():
    torch.manual_seed(0)
    field = GridField(LO, HI, num_levels=2, finest_resolution=16, encoding="vm", vm_components=4, init_scale=0.1,
                      hidden_width=16, color_width=16, generator=_gen(0))
    assert field.encoding.out_dim == 2 * 3 * 4 and field.finest_cell == pytest.approx(3.0 / 16)
    assert {id(p) for p in field.grid_parameters()} == {id(p) for p in field.encoding.tables}
    x = _points(256)
    target = torch.sigmoid(x.sum(-1, keepdim=True)).expand(-1, 3)  # a smooth colour to fit
    opt = torch.optim.Adam(field.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        sigma, rgb = field(x)
        loss = ((rgb - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sigma.shape == (256,) and (sigma >= 0).all()
    assert losses[-1] < 0.2 * losses[0]
    with pytest.raises(ValueError, match="encoding"):
        GridField(LO, HI, encoding="planes")
