"""Pictures of ``anerf sample``: the depth picture against a scene whose depth is known in closed form."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from anerf.geometry import Intrinsics, look_at, make_pose_sampler
from anerf.models.rendering.volume_renderer import RenderSettings
from anerf.models.gan.triplane import TriplaneGenerator, TriplaneSynthesis
from anerf.train.samples import render_batch

RATE = math.log(4.0)  # density of the cube: a unit-length crossing leaves opacity 1 - 1/4 = 0.75


class _Cube(nn.Module):
    """Decoder stand-in: density RATE inside |x|_inf < 0.5 (box units), white everywhere."""

    def forward(self, feats, x, z_app, raw_noise_std=0.0, generator=None):  # noqa: ARG002
        inside = (x.abs() < 0.5).all(-1)
        return RATE * inside.to(x.dtype), torch.ones(*x.shape[:-1], 3)


def test_depth_picture_is_the_renderers_depth_not_divided_again():
    syn = TriplaneSynthesis(2, features=2, plane_resolution=8, base_channels=8, mapping_width=8)
    res = 16
    G = TriplaneGenerator(syn, _Cube(), Intrinsics.from_fov(math.radians(40.0), res, res),
                          make_pose_sampler("sphere", radius=3.0), torch.tensor([[-1.0] * 3, [1.0] * 3]),
                          RenderSettings(num_samples=2048, perturb=False), background=torch.ones(3),
                          shape_dim=2, appearance_dim=0)
    c2w = look_at(torch.tensor([[0.0, -3.0, 0.0]]), torch.zeros(1, 3), up=torch.tensor([0.0, 0.0, 1.0]))
    out = render_batch(G, torch.zeros(1, 2), torch.zeros(1, 0), c2w, chunk=1 << 16)
    # the near-axis rays cross the cube from z-depth 2.5 to 3.5 with opacity 0.75: the expected
    # depth is 2.5 + E[s | s < 1] for s ~ Exp(RATE); dividing by the opacity again gave 3.85
    mean_inside = 1.0 / RATE - math.exp(-RATE) / (1.0 - math.exp(-RATE))
    centre = out["depth"][0, res // 2 - 1:res // 2 + 1, res // 2 - 1:res // 2 + 1]
    assert centre.numpy() == pytest.approx(2.5 + mean_inside, rel=1e-2)
    assert out["depth"][0, 0, 0].item() == 0.0  # background rays: no depth
