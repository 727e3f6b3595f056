"""Volume compositing (anerf.models.rendering.compositing): analytic media, extremes, gradients, precision."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.models.rendering.compositing import composite, deltas_from_t
from anerf.models.rendering.samplers import sample_edges, stratified_samples

KEYS = ("rgb", "depth", "depth_sum", "depth_median", "opacity", "weights", "transmittance")


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _midpoint_rays(near: torch.Tensor, far: torch.Tensor, num_samples: int, dtype=torch.float32):
    """Bin-midpoint samples and their bin widths (the quadrature the analytic tests use)."""
    near, far = near.to(dtype), far.to(dtype)
    t = stratified_samples(near, far, num_samples, perturb=False)
    return t, sample_edges(t, near, far).diff(dim=-1)


# ---------------------------------------------------------------- deltas


def test_deltas_from_t_last_interval():
    t = torch.tensor([[1.0, 1.5, 3.0], [0.0, 0.25, 0.5]])
    torch.testing.assert_close(deltas_from_t(t), torch.tensor([[0.5, 1.5, 1e10], [0.25, 0.25, 1e10]]))
    d = deltas_from_t(t, far=torch.tensor([4.0, 0.4]))  # t beyond far clamps at 0
    torch.testing.assert_close(d, torch.tensor([[0.5, 1.5, 1.0], [0.25, 0.25, 0.0]]))
    torch.testing.assert_close(deltas_from_t(t, last=2.0)[:, -1], torch.tensor([2.0, 2.0]))


# ---------------------------------------------------------------- transmittance


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_constant_slab_exit_transmittance(dtype):
    # Slab [a, a + L] of density sigma; one sample with sigma 0 after it reads the exit T.
    S, a, L = 200, 0.7, 1.3
    sigmas = torch.tensor([0.05, 1.0, 2.7, 9.0], dtype=dtype)
    near = torch.full((4,), a, dtype=dtype)
    t_in, d_in = _midpoint_rays(near, near + L, S, dtype)
    t = torch.cat([t_in, torch.full((4, 1), a + L + 0.1, dtype=dtype)], dim=1)
    deltas = torch.cat([d_in, torch.full((4, 1), 0.1, dtype=dtype)], dim=1)
    sigma = torch.cat([sigmas[:, None].expand(4, S), torch.zeros(4, 1, dtype=dtype)], dim=1)
    out = composite(sigma, torch.rand(4, S + 1, 3, dtype=dtype, generator=_gen()), t, deltas)
    expected = torch.exp(-sigmas.double() * (near + L - near).double()[0])  # L as represented in dtype
    rtol = 1e-6 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(out["transmittance"][:, -1].double(), expected, rtol=rtol, atol=0)
    # Opacity is 1 - T_exit (absolute, sum of the weights).
    torch.testing.assert_close(out["opacity"].double(), 1 - expected, rtol=0, atol=10 * torch.finfo(dtype).eps)


def test_two_slabs_compose():
    # sigma1 on [0, L1], empty gap, sigma2 on [g, g + L2], then one probe sample.
    s1, L1, s2, L2, gap = 1.7, 0.4, 0.6, 1.1, 0.5
    S = 100
    t1, d1 = _midpoint_rays(torch.tensor([0.0]), torch.tensor([L1]), S)
    tg, dg = _midpoint_rays(torch.tensor([L1]), torch.tensor([L1 + gap]), 10)
    t2, d2 = _midpoint_rays(torch.tensor([L1 + gap]), torch.tensor([L1 + gap + L2]), S)
    t = torch.cat([t1, tg, t2, torch.tensor([[3.0]])], dim=1)
    deltas = torch.cat([d1, dg, d2, torch.tensor([[1.0]])], dim=1)
    sigma = torch.cat([torch.full((1, S), s1), torch.zeros(1, 10), torch.full((1, S), s2), torch.zeros(1, 1)], dim=1)
    out = composite(sigma, torch.ones(1, t.shape[1], 3), t, deltas)
    T = out["transmittance"][0]
    exact = torch.tensor([math.exp(-s1 * L1), math.exp(-(s1 * L1 + s2 * L2))], dtype=torch.float64)
    torch.testing.assert_close(T[S].double(), exact[0], rtol=1e-6, atol=0)
    # Transmittance is flat across the gap and the two slabs multiply.
    assert torch.equal(T[S : S + 11], T[S].expand(11))
    torch.testing.assert_close(T[-1].double(), exact[1], rtol=1e-6, atol=0)


# ---------------------------------------------------------------- analytic medium


def test_uniform_medium_colour_and_depths_match_closed_form():
    near, far = 2.0, 4.0
    L = far - near
    sig = torch.tensor([0.1, 1.0, 5.0, 20.0], dtype=torch.float64)
    c = torch.tensor([0.9, 0.3, 0.1])
    bg = torch.tensor([0.2, 0.5, 1.0])
    S = 4096
    t, deltas = _midpoint_rays(torch.full((4,), near), torch.full((4,), far), S)
    out = composite(sig.float()[:, None].expand(4, S), c.expand(4, S, 3), t, deltas, background=bg)
    e = torch.exp(-sig * L)[:, None]
    rgb = c.double() * (1 - e) + bg.double() * e
    torch.testing.assert_close(out["rgb"].double(), rgb, atol=1e-5, rtol=0)
    torch.testing.assert_close(out["opacity"].double(), 1 - e[:, 0], atol=1e-5, rtol=0)
    depth = near + 1 / sig - L * e[:, 0] / (1 - e[:, 0])
    torch.testing.assert_close(out["depth"].double(), depth, atol=1e-3, rtol=0)
    torch.testing.assert_close(out["depth_sum"], out["depth"] * out["opacity"], rtol=1e-5, atol=0)
    # Median of the normalised weights: 1 - exp(-sig (m - near)) = (1 - exp(-sig L)) / 2.
    median = near - torch.log1p(-0.5 * (1 - e[:, 0])) / sig
    torch.testing.assert_close(out["depth_median"].double(), median, atol=L / S, rtol=0)


def test_colour_exact_for_any_sample_count():
    # Per-bin alphas are exact for piecewise-constant media, so even 8 samples match.
    t, deltas = _midpoint_rays(torch.tensor([0.0]), torch.tensor([3.0]), 8)
    out = composite(torch.full((1, 8), 0.8), torch.full((1, 8, 3), 0.5), t, deltas, background=torch.zeros(3))
    torch.testing.assert_close(out["rgb"], torch.full((1, 3), 0.5 * (1 - math.exp(-2.4))), atol=1e-6, rtol=0)


# ---------------------------------------------------------------- extremes


def test_zero_density_gives_background_bit_for_bit():
    R, S = 8, 32
    g = _gen(1)
    near, far = torch.rand(R, generator=g), 2 + torch.rand(R, generator=g)
    t = stratified_samples(near, far, S, generator=g)
    rgb = torch.rand(R, S, 3, generator=g)
    for bg in (torch.rand(R, 3, generator=g), torch.rand(3, generator=g), torch.ones(R, 3)):
        for deltas in (deltas_from_t(t), deltas_from_t(t, far)):
            out = composite(torch.zeros(R, S), rgb, t, deltas, background=bg)
            assert torch.equal(out["rgb"], bg.expand(R, 3))
            assert torch.equal(out["opacity"], torch.zeros(R))
            assert torch.equal(out["weights"], torch.zeros(R, S))
            assert torch.equal(out["transmittance"], torch.ones(R, S))
            assert torch.equal(out["depth"], torch.zeros(R)) and torch.equal(out["depth_median"], torch.zeros(R))
    assert torch.equal(composite(torch.zeros(R, S), rgb, t, deltas_from_t(t))["rgb"], torch.zeros(R, 3))


def test_hard_surface_depth_is_entry_sample():
    R, S = 5, 64
    near, far = torch.full((R,), 1.0), torch.full((R,), 5.0)
    t = stratified_samples(near, far, S, generator=_gen(2))
    surface = torch.tensor([1.0, 1.9, 3.33, 4.5, 4.9])
    entry = (t < surface[:, None]).sum(1)  # first sample inside
    sigma = torch.where(t >= surface[:, None], 1e10, 0.0)
    rgb = torch.rand(R, S, 3, generator=_gen(3))
    for deltas in (deltas_from_t(t), deltas_from_t(t, far)):
        out = composite(sigma, rgb, t, deltas, background=torch.ones(3))
        t_entry = t[torch.arange(R), entry]
        torch.testing.assert_close(out["depth"], t_entry, rtol=1e-6, atol=0)
        torch.testing.assert_close(out["depth_median"], t_entry, rtol=0, atol=0)
        torch.testing.assert_close(out["opacity"], torch.ones(R))
        torch.testing.assert_close(out["rgb"], rgb[torch.arange(R), entry])


@pytest.mark.parametrize("sigma_value", [0.0, 1.0, 1e10])
@pytest.mark.parametrize("delta_value", [1e-30, 1e10])
def test_extremes_finite_values_and_gradients(sigma_value, delta_value):
    R, S = 3, 16
    sigma = torch.full((R, S), sigma_value)
    sigma[1, ::2] = 0.0  # mixtures of the extreme with empty space
    sigma[2, 5:] = 1e10
    sigma.requires_grad_()
    t = (torch.cumsum(torch.full((R, S), 0.1), 1)).requires_grad_()
    deltas = torch.full((R, S), delta_value).requires_grad_()
    rgb = torch.rand(R, S, 3, generator=_gen(4)).requires_grad_()
    bg = torch.rand(3, generator=_gen(5)).requires_grad_()
    out = composite(sigma, rgb, t, deltas, background=bg)
    for k in KEYS:
        assert torch.isfinite(out[k]).all(), k
    assert ((out["opacity"] >= 0) & (out["opacity"] <= 1 + 1e-6)).all()
    sum(out[k].sum() for k in KEYS).backward()
    for name, x in {"sigma": sigma, "t": t, "deltas": deltas, "rgb": rgb, "bg": bg}.items():
        assert x.grad is not None and torch.isfinite(x.grad).all(), name


def test_tiny_delta_keeps_alpha_accurate():
    # -expm1 keeps alpha = sigma * delta when 1 - exp(-sigma delta) would round to 0.
    out = composite(torch.ones(1, 4), torch.ones(1, 4, 3), torch.arange(4.0)[None], torch.full((1, 4), 1e-30))
    torch.testing.assert_close(out["weights"], torch.full((1, 4), 1e-30), rtol=1e-6, atol=0)
    torch.testing.assert_close(out["depth_sum"], torch.tensor([6e-30]), rtol=1e-6, atol=0)
    # Opacity 4e-30 counts as "nothing hit" (<= 1e-10): the normalised depths are 0, finite gradients.
    assert out["depth"].item() == 0.0 and out["depth_median"].item() == 0.0


def test_gradcheck_float64():
    R, S = 2, 5
    g = _gen(6)
    sigma = (torch.rand(R, S, generator=g, dtype=torch.float64) * 2).requires_grad_()
    with torch.no_grad():
        # near-empty, not 0: negative densities count as 0, so sigma = 0 is a one-sided kink that
        # gradcheck's central differences would halve (the right derivative is tested below)
        sigma[0, 1] = 1e-3
    rgb = torch.rand(R, S, 3, generator=g, dtype=torch.float64).requires_grad_()
    t = torch.cumsum(0.2 + torch.rand(R, S, generator=g, dtype=torch.float64), 1).requires_grad_()
    deltas = (0.1 + torch.rand(R, S, generator=g, dtype=torch.float64)).requires_grad_()
    bg = torch.rand(3, generator=g, dtype=torch.float64).requires_grad_()
    mask = torch.zeros(R, S, dtype=torch.bool)
    mask[1, 2] = True

    def fn(sigma, rgb, t, deltas, bg):
        out = composite(sigma, rgb, t, deltas, background=bg, mask=mask)
        return tuple(out[k] for k in KEYS)

    assert torch.autograd.gradcheck(fn, (sigma, rgb, t, deltas, bg))


# ---------------------------------------------------------------- mask


def test_mask_equals_zero_density_and_ignores_garbage():
    R, S = 4, 12
    g = _gen(7)
    sigma = (torch.rand(R, S, generator=g) * 3).requires_grad_()
    rgb = torch.rand(R, S, 3, generator=g)
    t = stratified_samples(torch.zeros(R), torch.full((R,), 2.0), S, generator=g)
    deltas = deltas_from_t(t, torch.full((R,), 2.0))
    mask = torch.rand(R, S, generator=g) < 0.4
    mask[0] = True
    garbage_sigma = torch.where(mask, torch.nan, sigma)
    garbage_rgb = torch.where(mask[..., None], torch.inf, rgb)
    out = composite(garbage_sigma, garbage_rgb, t, deltas, background=torch.ones(3), mask=mask)
    ref = composite(torch.where(mask, 0.0, sigma.detach()), rgb, t, deltas, background=torch.ones(3))
    for k in KEYS:
        torch.testing.assert_close(out[k], ref[k])
    assert torch.equal(out["rgb"][0], torch.ones(3))
    out["rgb"].sum().backward()
    assert torch.isfinite(sigma.grad).all() and (sigma.grad[mask] == 0).all()


# ---------------------------------------------------------------- precision


def test_bf16_inputs_accumulate_in_float32():
    R, S = 4, 1000
    g = _gen(8)
    sigma = (0.5 + torch.rand(R, S, generator=g)).bfloat16()
    deltas = torch.full((R, S), 2.0 / S).bfloat16()
    t = torch.cumsum(deltas.float(), 1).bfloat16()
    rgb = torch.rand(R, S, 3, generator=g).bfloat16()
    out = composite(sigma, rgb, t, deltas)
    ref = composite(sigma.double(), rgb.double(), t.double(), deltas.double())  # same (rounded) inputs
    assert all(out[k].dtype == torch.float32 for k in KEYS)
    err = (out["transmittance"].double() - ref["transmittance"]).abs().max()
    assert err < 1e-3

    # A naive bf16 pipeline misses by more than 1e-3: torch's bf16 cumsum rounds every partial
    # sum to 8 bits, and an explicitly sequential bf16 accumulation stalls once x + dx == x.
    sd = sigma * deltas
    naive = torch.exp(-torch.cat([torch.zeros(R, 1, dtype=sd.dtype), torch.cumsum(sd, 1)[:, :-1]], 1))
    assert (naive.double() - ref["transmittance"]).abs().max() > 1e-3
    acc = torch.zeros(R, dtype=torch.bfloat16)
    sequential = []
    for i in range(S):
        sequential.append(acc)
        acc = acc + sd[:, i]
    naive_seq = torch.exp(-torch.stack(sequential, 1).double())
    assert (naive_seq - ref["transmittance"]).abs().max() > 1e-2
    # Colour too: float32 accumulation keeps it to bf16 input resolution.
    torch.testing.assert_close(out["rgb"].double(), ref["rgb"], atol=1e-5, rtol=0)


def test_half_and_autocast_inputs_give_float32():
    R, S = 2, 64
    g = _gen(9)
    sigma, rgb = torch.rand(R, S, generator=g), torch.rand(R, S, 3, generator=g)
    t, deltas = _midpoint_rays(torch.zeros(R), torch.ones(R), S)
    ref = composite(sigma, rgb, t, deltas)
    out = composite(sigma.half(), rgb.half(), t.half(), deltas.half())
    assert out["rgb"].dtype == torch.float32
    torch.testing.assert_close(out["rgb"], ref["rgb"], atol=2e-3, rtol=0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = composite(sigma, rgb, t, deltas)
    assert all(out[k].dtype == torch.float32 for k in KEYS)
    torch.testing.assert_close(out["rgb"], ref["rgb"])


# ---------------------------------------------------------------- median depth


def test_median_depth_relative_to_total_weight():
    # Weights 0.1, 0.1, 0.2 on t = 1, 2, 3 (opacity 0.4): the median of the normalised weights
    # is t = 2 (cumulative 0.2 = half of 0.4), although the ray never reaches 0.5 absolute.
    t = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    w = torch.tensor([0.1, 0.1, 0.2, 0.0])
    T = torch.cat([torch.ones(1), 1 - w.cumsum(0)[:-1]])
    alpha = w / T
    sigma = -torch.log1p(-alpha)[None]  # with deltas 1
    out = composite(sigma, torch.zeros(1, 4, 3), t, torch.ones(1, 4))
    torch.testing.assert_close(out["weights"], w[None])
    assert out["depth_median"].item() == 2.0
    torch.testing.assert_close(out["depth"], torch.tensor([(0.1 + 0.2 + 0.6) / 0.4]))


# ---------------------------------------------------------------- background


def test_learned_background_receives_gradient():
    learned = torch.nn.Parameter(torch.tensor([0.2, 0.4, 0.6]))
    R, S = 3, 8
    t, deltas = _midpoint_rays(torch.zeros(R), torch.ones(R), S)
    sigma = torch.full((R, S), 0.5)
    bg = learned.expand(R, 3)  # a caller-owned learned colour, per ray
    assert bg.shape == (R, 3)
    out = composite(sigma, torch.zeros(R, S, 3), t, deltas, background=bg)
    torch.testing.assert_close(out["rgb"], composite(sigma, torch.zeros(R, S, 3), t, deltas, background=learned)["rgb"])
    out["rgb"].sum().backward()
    torch.testing.assert_close(learned.grad, (1 - out["opacity"].detach()).sum().expand(3))


def test_no_background_is_premultiplied():
    R, S = 3, 8
    g = _gen(11)
    sigma, rgb = torch.rand(R, S, generator=g), torch.rand(R, S, 3, generator=g)
    t, deltas = _midpoint_rays(torch.zeros(R), torch.ones(R), S)
    out = composite(sigma, rgb, t, deltas, background=None)
    torch.testing.assert_close(out["rgb"], (out["weights"][..., None] * rgb).sum(1))
    white = composite(sigma, rgb, t, deltas, background=torch.ones(R, 3))
    torch.testing.assert_close(white["rgb"], out["rgb"] + (1 - out["opacity"])[:, None])


def test_composite_rejects_bad_shapes():
    with pytest.raises(ValueError):
        composite(torch.zeros(2, 4), torch.zeros(2, 4), torch.zeros(2, 4), torch.zeros(2, 4))
    with pytest.raises(ValueError):
        composite(torch.zeros(2, 4), torch.zeros(2, 4, 3), torch.zeros(2, 5), torch.zeros(2, 4))


def test_composite_infinite_density_over_zero_interval_is_finite():
    # trunc_exp overflows to inf above ~88 and the last interval can have length 0: inf * 0 = NaN before
    t = torch.tensor([[0.0, 1.0, 2.0, 3.0]])
    deltas = torch.tensor([[1.0, 1.0, 1.0, 0.0]])
    sigma = torch.tensor([[0.0, 0.0, 0.0, float("inf")]], requires_grad=True)
    out = composite(sigma, torch.ones(1, 4, 3), t, deltas, background=torch.zeros(3))
    for k in ("rgb", "depth", "opacity", "weights", "transmittance"):
        assert torch.isfinite(out[k]).all(), k
    assert out["opacity"].item() == 0.0  # a zero-length interval holds nothing
    out["rgb"].sum().backward()
    assert torch.isfinite(sigma.grad).all()
    # an infinite density over a real interval is an opaque wall: all the weight there
    sigma2 = torch.tensor([[0.0, float("inf"), 5.0, float("inf")]])
    out2 = composite(sigma2, torch.ones(1, 4, 3), t, deltas)
    torch.testing.assert_close(out2["weights"], torch.tensor([[0.0, 1.0, 0.0, 0.0]]))
    assert out2["depth"].item() == 1.0


def test_composite_negative_density_counts_as_empty():
    # before: sigma = -60 gave weights summing to about -1e26
    t = torch.arange(4.0)[None]
    deltas = torch.ones(1, 4)
    out = composite(torch.tensor([[-60.0, 1.0, -1.0, 2.0]]), torch.ones(1, 4, 3), t, deltas)
    ref = composite(torch.tensor([[0.0, 1.0, 0.0, 2.0]]), torch.ones(1, 4, 3), t, deltas)
    torch.testing.assert_close(out["weights"], ref["weights"])
    assert 0.0 <= out["opacity"].item() <= 1.0


def test_gradient_at_zero_density_is_the_right_derivative():
    # an empty sample must be able to fill: at sigma = 0 the gradient is the one-sided slope towards sigma > 0
    t = torch.arange(3.0, dtype=torch.float64)[None]
    deltas = torch.ones(1, 3, dtype=torch.float64)
    rgb = torch.rand(1, 3, 3, generator=_gen(3), dtype=torch.float64)
    sigma = torch.tensor([[0.5, 0.0, 0.7]], dtype=torch.float64, requires_grad=True)
    composite(sigma, rgb, t, deltas)["rgb"].sum().backward()
    h = 1e-7
    bumped = sigma.detach().clone()
    bumped[0, 1] = h
    forward = (composite(bumped, rgb, t, deltas)["rgb"].sum() - composite(sigma.detach(), rgb, t, deltas)["rgb"].sum()) / h
    assert sigma.grad[0, 1].item() == pytest.approx(forward.item(), rel=1e-5)
