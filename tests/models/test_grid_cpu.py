"""numba kernels of the grid encoding (anerf.models.kernels.grid_cpu) against the PyTorch path: the same
features and the same table gradients on dense and hashed levels, with coarse-to-fine weights, the
box border and points outside it; positions that need gradients take the PyTorch path; checkpoints
of the old channel-first dense layout load transposed."""

from __future__ import annotations

import pytest
import torch

from anerf.models.kernels import grid_cpu
from anerf.models.fields.grid_field import GridEncoding
from encoding_backends import features_and_grads_of_both_backends

pytest.importorskip("numba", reason="numba is not installed: the PyTorch path is the only one")

LO, HI = torch.tensor([-1.0, -0.5, 0.0]), torch.tensor([1.0, 1.5, 3.0])


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _encoding(f: int = 2, levels: int = 5, log2_t: int = 10, start_levels: int | None = None) -> GridEncoding:
    # levels 4..40 with T = 1024: the first two are dense (5^3, 8^3 vertices), the rest hashed
    enc = GridEncoding(LO, HI, num_levels=levels, features_per_level=f, log2_table_size=log2_t,
                       base_resolution=4, finest_resolution=40, start_levels=start_levels, generator=_gen(0))
    assert any(enc.dense) and not all(enc.dense)
    with torch.no_grad():
        for table in enc.tables:
            table.copy_(torch.randn(table.shape, generator=_gen(1)))
    return enc


def _points(n: int = 3000) -> torch.Tensor:
    u = torch.rand(n, 3, generator=_gen(2)) * 1.2 - 0.1  # some outside the box: clamped to its border
    u[:50] = torch.tensor([1.0, 0.0, 1.0])  # the far corner belongs to the last cell
    u[50:100, 1] = 1.0
    return LO + u * (HI - LO)


@pytest.mark.parametrize("f,start_levels,progress", [(2, None, 1.0), (3, None, 1.0), (2, 2, 0.4)])
def test_kernels_match_the_pytorch_path(f, start_levels, progress):
    assert grid_cpu.available()
    enc = _encoding(f=f, start_levels=start_levels)
    enc.set_progress(progress)
    x = _points()
    g = torch.randn(x.shape[0], enc.out_dim, generator=_gen(3))
    assert enc._use_kernels(x)
    (fast, fast_grads), (ref, ref_grads) = features_and_grads_of_both_backends(enc, x, g)
    torch.testing.assert_close(fast, ref, atol=1e-5, rtol=1e-5)
    for lvl, (a, b) in enumerate(zip(fast_grads, ref_grads)):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-5, msg=f"level {lvl}")
    if progress < 1.0:  # a level that is off gives 0 and gets no gradient
        off = [lvl for lvl, w in enumerate(enc.level_weights()) if w == 0.0]
        assert off and all(float(fast_grads[lvl].abs().max()) == 0.0 for lvl in off)
        assert float(fast[:, off[0] * f:(off[0] + 1) * f].abs().max()) == 0.0


def test_kernels_follow_torch_threads():
    enc = _encoding()
    x = _points(5000)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = enc(x)
    finally:
        torch.set_num_threads(threads)
    torch.testing.assert_close(enc(x), one, atol=0, rtol=0)  # each sample's sum runs in one order


def test_positions_that_need_gradients_take_the_pytorch_path():
    enc = _encoding()
    x = _points(200).requires_grad_(True)
    out = enc(x)
    out.sum().backward()
    assert x.grad is not None and float(x.grad.abs().sum()) > 0
    with torch.no_grad():
        torch.testing.assert_close(enc(x.detach()), out.detach(), atol=1e-5, rtol=1e-5)


def test_nan_positions_do_not_read_outside_the_tables():
    enc = _encoding()
    x = _points(100)
    x[::7] = float("nan")
    with torch.no_grad():
        out = enc(x)
    assert out.shape == (100, enc.out_dim) and bool(torch.isfinite(out[1::7]).all())


def test_old_channel_first_checkpoints_load_transposed():
    enc = _encoding()
    state = enc.state_dict()
    old = {k: (v.permute(3, 0, 1, 2).contiguous() if k.startswith("tables.") and v.dim() == 4 else v)
           for k, v in state.items()}
    other = GridEncoding(LO, HI, num_levels=5, features_per_level=2, log2_table_size=10,
                         base_resolution=4, finest_resolution=40, generator=_gen(9))
    other.load_state_dict(old)
    x = _points(500)
    with torch.no_grad():
        torch.testing.assert_close(other(x), enc(x))


def test_double_backward_through_the_kernels_is_an_error():
    enc = _encoding()
    out = enc(_points(50))
    (g,) = torch.autograd.grad(out.square().sum(), enc.tables[0], create_graph=True)
    with pytest.raises(RuntimeError, match="once_differentiable|double backward|differentiable"):
        g.sum().backward()


@pytest.mark.parametrize("start_levels,progress", [(None, 1.0), (2, 0.4)])
def test_sparse_gradients_equal_the_dense_ones(start_levels, progress):
    """sparse_grad: the table gradients of the PyTorch path as sparse COO tensors; added to a dense lookup's
    gradient they give the dense sum; a level that is off gets none."""
    enc = _encoding(start_levels=start_levels)
    enc.set_progress(progress)
    weights = enc.level_weights()
    few, many = _points(300), _points(3000).flip(0).contiguous()
    g_few = torch.randn(300, enc.out_dim, generator=_gen(4))

    def table_grads(backend, sparse, with_many):
        enc.backend = backend
        for t in enc.tables:
            t.grad = None
        loss = (enc(few, sparse_grad=sparse) * g_few).sum()
        if with_many:
            loss = loss + enc(many).square().sum()
        loss.backward()
        enc.backend = "auto"
        return [t.grad for t in enc.tables]

    alone_ref = table_grads("torch", False, False)
    alone = table_grads("auto", True, False)
    for lvl, (a, ref, w) in enumerate(zip(alone, alone_ref, weights)):
        if w == 0.0:
            assert a is None
            continue
        assert a.is_sparse and a.shape == enc.tables[lvl].shape
        torch.testing.assert_close(a.to_dense(), ref, atol=1e-5, rtol=1e-5, msg=f"level {lvl}")
    summed_ref = table_grads("auto", False, True)
    summed = table_grads("auto", True, True)
    for lvl, (a, ref) in enumerate(zip(summed, summed_ref)):
        assert a.layout == torch.strided  # the dense lookup's gradient absorbed the sparse one
        torch.testing.assert_close(a, ref, atol=1e-5, rtol=1e-5, msg=f"level {lvl}")
