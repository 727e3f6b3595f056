"""Packed marching and compositing (anerf.models.rendering.packed) against the padded reference: the
segmented scan, the compositing equations, extremes, the marched samples, and whole renders
(same image within 1e-5, fewer field evaluations than padded tensors hold)."""

from __future__ import annotations

import pytest
import torch

from anerf.geometry import intersect_aabb
from anerf.geometry.rays import RayBundle
from anerf.models.fields.grid_field import GridField
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.packed import composite_packed, march_packed, segment_cumsum
from anerf.models.rendering.volume_renderer import RenderSettings, VolumeRenderer, conditional_field, render_rays, render_rays_chunked
from anerf.models.rendering.samplers import PackedOccupancySampler
from anerf.models.rendering.compositing import composite

KEYS = ("rgb", "depth", "depth_sum", "depth_median", "opacity")


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _ragged(counts: list[int], seed: int = 0, dtype=torch.float64):
    """Random packed samples with the given per-ray counts (t increasing per ray) and their slots ``pos``."""
    g = _gen(seed)
    ray = torch.repeat_interleave(torch.arange(len(counts)), torch.tensor(counts))
    pos = torch.cat([torch.arange(c) for c in counts])
    n = ray.shape[0]
    sigma = torch.rand(n, generator=g, dtype=dtype) * 5
    rgb = torch.rand(n, 3, generator=g, dtype=dtype)
    deltas = torch.rand(n, generator=g, dtype=dtype) * 0.2 + 0.01
    t = torch.zeros(n, dtype=dtype)
    for i in range(len(counts)):
        sel = ray == i
        t[sel] = 1.0 + torch.cumsum(deltas[sel], 0)
    return ray, pos, len(counts), sigma, rgb, t, deltas


def _pad(v: torch.Tensor, ray: torch.Tensor, pos: torch.Tensor, r: int, s: int) -> torch.Tensor:
    """Packed ``(N, ...)`` -> padded ``(R, S, ...)`` with zeros in the absent slots (differentiable)."""
    return torch.zeros((r, s, *v.shape[1:]), dtype=v.dtype).index_put((ray, pos), v)


# ---------------------------------------------------------------- segmented scan


@pytest.mark.parametrize("exclusive", [False, True])
def test_segment_cumsum_matches_per_ray_cumsum(exclusive):
    counts = [0, 1, 5, 0, 3, 70, 2, 129, 0]  # empty rays, singletons, > 64 and > 128 (8 scan rounds)
    ray, _, r, sigma, *_ = _ragged(counts)
    got = segment_cumsum(sigma, ray, r, exclusive=exclusive)
    ref = []
    for i in range(r):
        v = sigma[ray == i]
        c = torch.cumsum(v, 0)
        ref.append(torch.cat([v.new_zeros(1), c[:-1]])[:len(v)] if exclusive else c)
    torch.testing.assert_close(got, torch.cat(ref), rtol=1e-12, atol=0)
    assert segment_cumsum(sigma[:0], ray[:0], r).shape == (0,)


def test_segment_cumsum_has_no_cross_ray_cancellation():
    # 1e30 of optical depth in ray 0 must not swamp ray 1 (a global cumsum minus the ray start would)
    values = torch.tensor([1e30, 1e30, 1e-3, 2e-3, 4e-3])
    ray = torch.tensor([0, 0, 1, 1, 1])
    out = segment_cumsum(values, ray, 2, exclusive=True)
    torch.testing.assert_close(out, torch.tensor([0.0, 1e30, 0.0, 1e-3, 3e-3]), rtol=1e-6, atol=0)


# ---------------------------------------------------------------- compositing


@pytest.mark.parametrize("background", [None, "fixed", "per_ray"])
def test_composite_packed_equals_padded_composite(background):
    counts = [4, 0, 7, 1, 12, 3]
    ray, pos, r, sigma, rgb, t, deltas = _ragged(counts, seed=1)
    s = max(counts)
    bg = {None: None, "fixed": torch.tensor([1.0, 0.5, 0.0], dtype=torch.float64),
          "per_ray": torch.rand(r, 3, generator=_gen(2), dtype=torch.float64)}[background]
    sigma.requires_grad_(True)
    rgb.requires_grad_(True)
    ours = composite_packed(sigma, rgb, t, deltas, ray, r, background=bg)
    mask = ~_pad(torch.ones_like(t, dtype=torch.bool), ray, pos, r, s)
    # absent slots: t keeps increasing past the ray's samples (sorted), delta 0 and masked out
    t_pad = _pad(t, ray, pos, r, s) + mask * (10.0 + torch.arange(s, dtype=torch.float64))
    ref = composite(_pad(sigma, ray, pos, r, s), _pad(rgb, ray, pos, r, s), t_pad, _pad(deltas, ray, pos, r, s),
                    background=bg, mask=mask)
    for k in KEYS:
        torch.testing.assert_close(ours[k], ref[k], rtol=1e-12, atol=1e-12, msg=k)
    torch.testing.assert_close(ours["weights"], ref["weights"][~mask], rtol=1e-12, atol=1e-12)
    # gradients through the packed path equal the padded ones
    w = torch.rand(r, 3, generator=_gen(3), dtype=torch.float64)
    g_ours = torch.autograd.grad((ours["rgb"] * w).sum() + ours["depth"].sum(), (sigma, rgb))
    g_ref = torch.autograd.grad((ref["rgb"] * w).sum() + ref["depth"].sum(), (sigma, rgb))
    for a, b in zip(g_ours, g_ref):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    assert float(ours["opacity"][1].detach()) == 0.0 and float(ours["depth"][1].detach()) == 0.0  # the empty ray


def test_composite_packed_analytic_slab_and_extremes():
    # one ray, constant sigma over n steps of delta: opacity 1 - exp(-sigma n delta)
    n, delta, s = 50, 0.02, 3.0
    ray = torch.zeros(n, dtype=torch.long)
    t = (torch.arange(n) + 0.5) * delta
    out = composite_packed(torch.full((n,), s), torch.full((n, 3), 0.25), t, torch.full((n,), delta), ray, 1)
    torch.testing.assert_close(out["opacity"], torch.tensor([1 - torch.exp(torch.tensor(-s * n * delta)).item()]))
    torch.testing.assert_close(out["rgb"], 0.25 * out["opacity"][:, None].expand(1, 3))
    # sigma 0, 1e10 and 1e30 with tiny and huge deltas: everything finite, gradients too
    sigma = torch.tensor([0.0, 1e10, 1e30, 5.0, 0.0, 1e-3], requires_grad=True)
    deltas = torch.tensor([1e-30, 1e10, 1.0, 1e-30, 1e10, 0.1])
    ray = torch.tensor([0, 0, 0, 1, 1, 2])
    out = composite_packed(sigma, torch.rand(6, 3, generator=_gen(4)), torch.arange(6.0), deltas, ray, 3,
                           background=torch.ones(3))
    assert all(bool(torch.isfinite(out[k]).all()) for k in KEYS)
    out["rgb"].sum().backward()
    assert bool(torch.isfinite(sigma.grad).all())
    assert float(out["opacity"][0].detach()) == pytest.approx(1.0)
    assert float(out["depth_median"][0].detach()) == 1.0  # the first sample that carries half the weight


# ---------------------------------------------------------------- marching and rendering


class BlobField(torch.nn.Module):
    """Smooth analytic density (a Gaussian blob) and position-dependent colour; counts evaluations."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def density(self, x, z_shape=None):
        return 40.0 * torch.exp(-((x - torch.tensor([0.1, 0.0, -0.1])) ** 2).sum(-1) / (2 * 0.25**2))

    def forward(self, x, d=None, z_shape=None, z_app=None):
        self.calls += x.reshape(-1, 3).shape[0]
        return self.density(x), torch.sigmoid(3 * x + (0 if d is None else d))


def _rays(n: int = 300, seed: int = 0):
    g = _gen(seed)
    target = (torch.rand(n, 3, generator=g) - 0.5) * 1.6
    origins = torch.tensor([0.3, -3.0, 0.8]).expand(n, 3).clone()
    dirs = torch.nn.functional.normalize(target - origins, dim=-1)
    dirs[:5] = torch.tensor([0.0, 1.0, 0.0]) * -1  # some rays point away and miss the box
    near, far, _ = intersect_aabb(origins, dirs, (-1, -1, -1), (1, 1, 1), min_near=0.0)
    return origins, dirs, near, far


def _grid(field, step):
    grid = OccupancyGrid(resolution=24, warmup_steps=10)
    for s in range(0, 64, 16):
        grid.update(lambda x: field.density(x) * step, s, generator=_gen(s))
    assert 0.02 < grid.fraction_occupied() < 0.5
    return grid


@pytest.mark.parametrize("stratified", [False, True])
def test_march_packed_gives_the_samples_march_keeps(stratified):
    o, d, n, f = _rays()
    field, step = BlobField(), 0.02
    grid = _grid(field, step)
    t, skip = grid.march(o, d, n, f, step, stratified=stratified, generator=_gen(9))
    packed = march_packed(grid, o, d, n, f, step, stratified=stratified, generator=_gen(9))
    ray, col = (~skip).nonzero(as_tuple=True)
    assert torch.equal(packed.ray_indices, ray) and torch.equal(packed.steps, col)
    assert torch.equal(packed.t, t[ray, col])
    assert bool((packed.deltas == step).all()) and packed.num_rays == o.shape[0]
    assert len(packed) < skip.numel() / 3  # far fewer than the padded (R, S) slots


@pytest.mark.parametrize("training,perturb", [(True, True), (True, False), (False, False)])
def test_packed_render_equals_padded_render_with_fewer_evaluations(training, perturb):
    o, d, n, f = _rays()
    field, step = BlobField(), 0.02
    grid = _grid(field, step)
    bg = torch.tensor([1.0, 1.0, 1.0])
    outs = {}
    for packed in (False, True):
        settings = RenderSettings(occupancy=True, step_size=step, perturb=perturb, packed=packed, segment=8,
                                  early_stop_eps=1e-3)
        field.calls = 0
        outs[packed] = render_rays(field, o, d, n, f, settings, occupancy=grid, background=bg,
                                   generator=_gen(5), training=training)
        outs[packed]["calls"] = field.calls
    padded, packed = outs[False], outs[True]
    for k in ("rgb", "depth", "depth_median", "opacity"):
        torch.testing.assert_close(packed[k], padded[k], rtol=1e-5, atol=1e-5, msg=k)
    assert float(packed["samples_evaluated"]) == float(padded["samples_evaluated"]) == packed["calls"]
    t, _ = grid.march(o, d, n, f, step)
    assert packed["calls"] < t.numel() / 3  # the padded tensors would hold 3x more slots
    assert bool((packed["opacity"][:5] == 0).all()) and torch.equal(packed["rgb"][:5], bg.expand(5, 3))
    if not training:  # early termination evaluated fewer samples than a full march
        full = render_rays(field, o, d, n, f, RenderSettings(occupancy=True, step_size=step, perturb=False,
                                                             packed=True), occupancy=grid, background=bg,
                           training=True)
        assert float(packed["samples_evaluated"]) < float(full["samples_evaluated"])
        assert float((packed["rgb"] - full["rgb"]).abs().max()) < 2e-3


def test_packed_gradients_equal_padded_on_a_grid_field():
    o, d, n, f = _rays(120)
    torch.manual_seed(0)
    field = GridField(num_levels=3, base_resolution=4, finest_resolution=16, log2_table_size=12, hidden_width=16,
                      color_width=16, generator=_gen(1))
    with torch.no_grad():
        for tb in field.grid_parameters():
            tb.normal_(0, 0.5, generator=_gen(2))
    grid = OccupancyGrid(resolution=16)
    grid.binaries.fill_(True)
    grads = {}
    for packed in (False, True):
        field.zero_grad()
        out = render_rays(field, o, d, n, f, RenderSettings(occupancy=True, step_size=0.05, perturb=False, packed=packed),
                          occupancy=grid, background=torch.ones(3), training=True)
        out["rgb"].square().sum().backward()
        grads[packed] = [p.grad.clone() for p in field.parameters()]
    for a, b in zip(grads[False], grads[True]):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)


def test_chunked_and_empty_batches():
    o, d, n, f = _rays(64)
    field, step = BlobField(), 0.02
    grid = _grid(field, step)
    s = RenderSettings(occupancy=True, step_size=step, perturb=False, packed=True)
    whole = render_rays(field, o, d, n, f, s, occupancy=grid, training=False)
    chunked = render_rays_chunked(field, o, d, n, f, s, chunk=10, occupancy=grid, training=False)
    for k in ("rgb", "depth", "depth_median", "opacity"):
        torch.testing.assert_close(chunked[k], whole[k], rtol=1e-6, atol=1e-6)
    assert float(chunked["samples_evaluated"]) == float(whole["samples_evaluated"])
    # nothing occupied: background only, zero samples, and a differentiable (zero) loss
    grid.binaries.fill_(False)
    torch.manual_seed(0)
    gf = GridField(num_levels=2, base_resolution=4, finest_resolution=8, log2_table_size=10, hidden_width=8,
                   color_width=8)
    renderer = VolumeRenderer(PackedOccupancySampler(grid, step, perturb=False))
    out = renderer.render(RayBundle(o, d, near=n, far=f), conditional_field(gf), background=torch.ones(3), training=True)
    assert float(out["samples_evaluated"]) == 0.0 and torch.equal(out["rgb"], torch.ones(64, 3))
    with pytest.raises(ValueError, match="OccupancyGrid"):
        render_rays(field, o, d, n, f, s, occupancy=None)


@pytest.mark.parametrize("stratified", [False, True])
def test_march_packed_clipped_to_the_occupied_box_keeps_march_samples(stratified):
    """Candidates start and end at the box of the occupied cells; the kept samples stay exactly
    march's, for rays from outside and inside the grid, grazing the occupied box's faces too."""
    grid = OccupancyGrid(resolution=24)
    g = _gen(3)
    grid.binaries[3:9, 14:20, 0:5] = torch.rand(6, 6, 5, generator=g) < 0.3
    lo, hi = grid.occupied_box(pad_cells=0.0)
    cell = 2.0 / 24
    first = [3, 14, 0]
    torch.testing.assert_close(lo, torch.tensor([-1.0 + c * cell for c in first]))  # the occupied cells' bounds
    assert bool((hi <= torch.tensor([-1.0 + 9 * cell, -1.0 + 20 * cell, -1.0 + 5 * cell]) + 1e-6).all())
    n = 400
    origins = torch.cat([(torch.rand(n // 2, 3, generator=g) - 0.5) * 1.8,  # inside the grid
                         torch.nn.functional.normalize(torch.randn(n // 2, 3, generator=g), dim=-1) * 3.0])
    target = lo + (hi - lo) * torch.rand(n, 3, generator=g) * 1.4 - 0.2 * (hi - lo)  # around the occupied box
    dirs = torch.nn.functional.normalize(target - origins, dim=-1)
    dirs[:10, 1:] = 0.0  # axis-parallel rays
    dirs[:10, 0] = 1.0
    near, far, _ = intersect_aabb(origins, dirs, (-1, -1, -1), (1, 1, 1), min_near=0.0)
    step = 0.013
    t, skip = grid.march(origins, dirs, near, far, step, stratified=stratified, generator=_gen(9))
    packed = march_packed(grid, origins, dirs, near, far, step, stratified=stratified, generator=_gen(9))
    ray, col = (~skip).nonzero(as_tuple=True)
    assert len(ray) > 200
    assert torch.equal(packed.ray_indices, ray) and torch.equal(packed.steps, col)
    assert torch.equal(packed.t, t[ray, col])
    grid.binaries.fill_(False)
    assert grid.occupied_box() is None and len(march_packed(grid, origins, dirs, near, far, step)) == 0


def test_distortion_loss_packed_equals_the_double_sum():
    """The O(N log S) form equals mip-NeRF 360's double sum per ray (float64), empty rays count 0,
    and weight gathered at one point costs less than the same weight spread along the ray."""
    from anerf.models.rendering.packed import distortion_loss_packed

    g = _gen(4)
    counts = torch.tensor([3, 0, 7, 1, 12])
    ray = torch.repeat_interleave(torch.arange(len(counts)), counts)
    w = torch.rand(len(ray), generator=g, dtype=torch.float64)
    deltas = torch.rand(len(ray), generator=g, dtype=torch.float64) * 0.1
    t = torch.cat([torch.sort(torch.rand(int(c), generator=g, dtype=torch.float64)).values for c in counts])
    ref = 0.0
    for r in range(len(counts)):
        m = ray == r
        wr, tr = w[m], t[m]
        ref += float((wr[:, None] * wr[None, :] * (tr[:, None] - tr[None, :]).abs()).sum() + (wr**2 * deltas[m]).sum() / 3)
    got = distortion_loss_packed(w, t, deltas, ray, len(counts))
    assert float(got) == pytest.approx(ref / len(counts), rel=1e-12)
    one = torch.zeros(10, dtype=torch.long)
    tt = torch.linspace(0.05, 0.95, 10, dtype=torch.float64)
    dd = torch.full((10,), 0.1, dtype=torch.float64)
    spread = distortion_loss_packed(torch.full((10,), 0.1, dtype=torch.float64), tt, dd, one, 1)
    peak = distortion_loss_packed(torch.eye(10, dtype=torch.float64)[4], tt, dd, one, 1)
    assert float(peak) == pytest.approx(0.1 / 3) and float(spread) > 10 * float(peak)
    assert float(distortion_loss_packed(w[:0], t[:0], deltas[:0], ray[:0], 3)) == 0.0


@pytest.mark.parametrize("backend", ["auto", "torch"])
def test_training_termination_drops_only_what_rays_no_longer_see(backend):
    """train_stop_eps: the samples behind T < eps are not evaluated with gradients; the pixels, opacities and
    gradients stay those of the full render within what the dropped samples could add (< eps per ray)."""
    o, d, n, f = _rays(200)
    torch.manual_seed(0)
    field = GridField(num_levels=3, base_resolution=4, finest_resolution=16, log2_table_size=12, hidden_width=16,
                      color_width=16, view_dependent=True, dir_bands=1, generator=_gen(1))
    field.encoding.backend = backend
    with torch.no_grad():
        for tb in field.grid_parameters():
            tb.normal_(0, 0.5, generator=_gen(2))
        field.density_out.bias[0] += 5.0  # dense: most rays turn opaque halfway
    grid = OccupancyGrid(resolution=16)
    grid.binaries.fill_(True)
    eps = 1e-4
    outs, grads = {}, {}
    for stop in (0.0, eps):
        field.zero_grad()
        settings = RenderSettings(occupancy=True, step_size=0.02, perturb=False, packed=True, train_stop_eps=stop)
        out = render_rays(field, o, d, n, f, settings, occupancy=grid, background=torch.ones(3), training=True)
        (out["rgb"].sum() + out["opacity"].sum()).backward()
        outs[stop], grads[stop] = out, [p.grad.clone() for p in field.parameters()]
    full, cut = outs[0.0], outs[eps]
    assert len(cut["weights"]) < 0.7 * len(full["weights"])  # a third or more of the samples were occluded
    assert float(cut["samples_evaluated"]) == float(full["samples_evaluated"])  # all passed the prepass
    torch.testing.assert_close(cut["rgb"], full["rgb"], atol=2 * eps, rtol=0)
    torch.testing.assert_close(cut["opacity"], full["opacity"], atol=2 * eps, rtol=0)
    # the dropped samples' share of each gradient: per ray ~ T sigma delta summed behind the cut, i.e. a few eps
    # per ray in the logits (trunc_exp multiplies by sigma), measured 0.5 % of the decoder's bias gradient here
    for a, b in zip(grads[0.0], grads[eps]):
        assert float((b - a).norm()) <= 2e-2 * float(a.norm()) + 1e-9
    with pytest.raises(ValueError, match="train_stop_eps"):
        VolumeRenderer(PackedOccupancySampler(grid, 0.02), train_stop_eps=1.0)


def test_fused_compositing_equals_the_tensor_ops(monkeypatch):
    """The numba compositing (float32 on the CPU) gives what the tensor ops give, outputs and gradients, also
    through the per-sample weights and transmittance; empty rays and a ray longer than 128 samples included."""
    pytest.importorskip("numba", reason="numba is not installed: the tensor ops are the only path")
    from anerf.models.rendering import packed

    counts = [0, 3, 1, 0, 140, 9, 25, 0]
    ray, _, r, sigma, rgb, t, deltas = _ragged(counts, seed=5, dtype=torch.float32)
    sigma[5:9] = torch.tensor([0.0, 1e6, 1e-6, 40.0])
    g = _gen(6)
    up = {"rgb": torch.rand(r, 3, generator=g), "opacity": torch.rand(r, generator=g),
          "depth_sum": torch.rand(r, generator=g), "weights": torch.rand(len(t), generator=g),
          "transmittance": torch.rand(len(t), generator=g)}
    bg = torch.rand(r, 3, generator=g)
    results = []
    for fused in (True, False):
        if not fused:
            monkeypatch.setattr(packed, "_packed_kernels", lambda *a: None)
        s, c = sigma.clone().requires_grad_(True), rgb.clone().requires_grad_(True)
        out = composite_packed(s, c, t, deltas, ray, r, background=bg)
        loss = sum((out[k] * w).sum() for k, w in up.items())
        results.append((out, torch.autograd.grad(loss, (s, c))))
    (fast, fast_g), (ref, ref_g) = results
    assert fast["weights"].grad_fn is not None and "Fused" in type(fast["weights"].grad_fn).__name__
    for k in (*KEYS, "weights", "transmittance"):
        torch.testing.assert_close(fast[k], ref[k], rtol=1e-5, atol=1e-6, msg=k)
    for a, b in zip(fast_g, ref_g):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    monkeypatch.undo()
    with pytest.raises(ValueError, match="ray_indices"):  # the kernels would write past the last ray
        composite_packed(sigma, rgb, t, deltas, ray, int(ray.max()))


def test_fused_distortion_equals_the_double_sum_and_its_gradient(monkeypatch):
    """The numba distortion loss (float32 on the CPU) gives the float64 double sum, and its gradient in the
    weights is ``(2 sum_j w_j |s_i - s_j| + 2/3 w_i delta_i) / R``, the closed form; empty rays and a ray of
    140 samples included. The tensor ops agree with it."""
    pytest.importorskip("numba", reason="numba is not installed: the tensor ops are the only path")
    from anerf.models.rendering import packed
    from anerf.models.rendering.packed import distortion_loss_packed

    counts = [0, 3, 1, 0, 140, 9, 25, 0]
    ray, _, r, _, _, t, deltas = _ragged(counts, seed=7, dtype=torch.float32)
    w = torch.rand(len(t), generator=_gen(8)) * 0.2
    ref, ref_grad = 0.0, torch.zeros(len(t), dtype=torch.float64)
    for k in range(r):
        m = ray == k
        wr, tr, dr = w[m].double(), t[m].double(), deltas[m].double()
        spread = (tr[:, None] - tr[None, :]).abs()
        ref += float((wr[:, None] * wr[None, :] * spread).sum() + (wr**2 * dr).sum() / 3)
        ref_grad[m] = (2 * (spread * wr[None, :]).sum(1) + 2 / 3 * wr * dr) / r
    ww = w.clone().requires_grad_(True)
    fast = distortion_loss_packed(ww, t, deltas, ray, r)
    (fast_g,) = torch.autograd.grad(3.0 * fast, ww)
    assert fast.grad_fn is not None and "Fused" in type(fast.grad_fn).__name__
    assert fast.dtype == torch.float32 and float(fast) == pytest.approx(ref / r, rel=1e-6)
    torch.testing.assert_close(fast_g.double(), 3.0 * ref_grad, rtol=1e-5, atol=1e-9)
    monkeypatch.setattr(packed, "_packed_kernels", lambda *a: None)
    ww = w.clone().requires_grad_(True)
    ops = distortion_loss_packed(ww, t, deltas, ray, r)
    (ops_g,) = torch.autograd.grad(3.0 * ops, ww)
    assert "Fused" not in type(ops.grad_fn).__name__
    torch.testing.assert_close(ops, fast, rtol=1e-5, atol=0)
    torch.testing.assert_close(ops_g, fast_g, rtol=1e-4, atol=1e-7)
