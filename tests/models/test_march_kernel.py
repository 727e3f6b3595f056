"""The numba march (anerf.models.kernels.march_numba) against the PyTorch path of march_packed: the
same samples, bit for bit, on rays from inside and outside the box, grazing its faces, with NaN
directions and on an empty grid; float64 rays and ANERF_GRID_BACKEND=torch take the PyTorch path."""

from __future__ import annotations

import pytest
import torch

from anerf.geometry import intersect_aabb
from anerf.models.kernels import grid_cpu
from anerf.models.rendering.occupancy import OccupancyGrid
from anerf.models.rendering.packed import march_packed

pytest.importorskip("numba", reason="numba is not installed: the PyTorch path is the only one")


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _scene(n: int = 3000):
    grid = OccupancyGrid((-1.0, -0.5, 0.0), (1.0, 1.5, 3.0), resolution=37)
    g = _gen(0)
    grid.binaries.copy_(torch.rand(37, 37, 37, generator=g) < 0.15)
    origins = torch.cat([torch.rand(n // 2, 3, generator=g) * torch.tensor([2.0, 2.0, 3.0]) - torch.tensor([1.0, 0.5, 0.0]),
                         torch.nn.functional.normalize(torch.randn(n - n // 2, 3, generator=g), dim=-1) * 5.0
                         + torch.tensor([0.0, 0.5, 1.5])])
    target = torch.rand(n, 3, generator=g) * torch.tensor([2.4, 2.4, 3.6]) - torch.tensor([1.2, 0.7, 0.3])
    dirs = torch.nn.functional.normalize(target - origins, dim=-1)
    dirs[:20] = torch.tensor([1.0, 0.0, 0.0])  # axis-parallel
    origins[:20, 1] = 1.5  # on the box's face: grazing
    dirs[20:25] = float("nan")
    near, far, _ = intersect_aabb(origins, dirs, grid.aabb_min, grid.aabb_max, min_near=0.0)
    return grid, origins, dirs, near, far


def _march(backend: str, monkeypatch, *args, **kwargs):
    monkeypatch.setenv("ANERF_GRID_BACKEND", backend)
    return march_packed(*args, **kwargs)


@pytest.mark.parametrize("stratified", [False, True])
def test_kernel_keeps_the_samples_of_the_pytorch_path(stratified, monkeypatch):
    grid, o, d, n, f = _scene()
    assert grid_cpu.kernel_module("march_numba") is not None
    step = 0.011
    fast = _march("auto", monkeypatch, grid, o, d, n, f, step, stratified=stratified, generator=_gen(5))
    ref = _march("torch", monkeypatch, grid, o, d, n, f, step, stratified=stratified, generator=_gen(5))
    assert len(ref) > 5000
    assert torch.equal(fast.ray_indices, ref.ray_indices) and torch.equal(fast.steps, ref.steps)
    assert torch.equal(fast.t, ref.t) and torch.equal(fast.deltas, ref.deltas)
    assert fast.num_rays == ref.num_rays and fast.t.dtype == torch.float32
    assert not bool(torch.isin(torch.arange(20, 25), fast.ray_indices).any())  # NaN rays keep nothing

    grid.binaries.fill_(False)
    assert len(_march("auto", monkeypatch, grid, o, d, n, f, step)) == 0
    grid.binaries.fill_(True)  # every candidate inside the box is kept
    fast = _march("auto", monkeypatch, grid, o, d, n, f, step)
    ref = _march("torch", monkeypatch, grid, o, d, n, f, step)
    assert torch.equal(fast.t, ref.t) and torch.equal(fast.ray_indices, ref.ray_indices)


def test_kernel_is_used_only_where_it_applies(monkeypatch):
    grid, o, d, n, f = _scene(200)
    calls = []
    kernels = grid_cpu.kernel_module("march_numba")
    original = kernels.march_kept
    monkeypatch.setattr(kernels, "march_kept", lambda *a: calls.append(1) or original(*a))
    march_packed(grid, o, d, n, f, 0.02)
    assert calls == [1]
    march_packed(grid, o.double(), d.double(), n.double(), f.double(), 0.02)  # float64: the PyTorch path
    _march("torch", monkeypatch, grid, o, d, n, f, 0.02)
    assert calls == [1]
