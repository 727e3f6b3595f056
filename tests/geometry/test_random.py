"""Seeded draws across devices: a CPU generator may drive tensors on any device."""

from __future__ import annotations

import pytest
import torch

from anerf.geometry import random as grandom


@pytest.mark.parametrize("name", ["rand", "randn"])
def test_cpu_draws_equal_the_plain_torch_call(name):
    a = getattr(grandom, name)((4, 5), torch.Generator().manual_seed(3), None, torch.float64)
    b = getattr(torch, name)((4, 5), generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    assert torch.equal(a, b) and a.dtype == torch.float64


def test_integer_draws_equal_the_plain_torch_call():
    g1, g2 = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    assert torch.equal(grandom.randint(2, 9, 7, g1), torch.randint(2, 9, (7,), generator=g2))
    assert torch.equal(grandom.randperm(11, g1), torch.randperm(11, generator=g2))


def test_result_lands_on_the_requested_device_from_a_cpu_generator():
    # "meta" stands in for an accelerator here: the draw happens on the generator's CPU, then moves
    out = grandom.rand((2, 3), torch.Generator().manual_seed(0), "meta")
    assert out.device.type == "meta" and out.shape == (2, 3)
    assert grandom.rand(3).device.type == "cpu"  # no generator, no device: CPU


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_tensors_from_a_cpu_generator_match_the_cpu_draw():
    from anerf.geometry.rays import sample_patch_grid
    from anerf.models.rendering.samplers import stratified_samples

    near = torch.full((8,), 1.0, device="cuda")
    t = stratified_samples(near, near + 2, 16, perturb=True, generator=torch.Generator().manual_seed(4))
    t_cpu = stratified_samples(near.cpu(), near.cpu() + 2, 16, perturb=True, generator=torch.Generator().manual_seed(4))
    assert t.is_cuda and torch.allclose(t.cpu(), t_cpu)
    grid = sample_patch_grid(2, 4, 0.25, 1.0, generator=torch.Generator().manual_seed(0), device="cuda")
    assert grid.is_cuda
