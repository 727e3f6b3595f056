"""``train_chunk_images``: G's training render in chunks of images gives the unchunked render and gradients
(the same computation on smaller tensors), for the tri-plane and the MLP generators, patches and frames."""

from __future__ import annotations

import math

import pytest
import torch

from anerf.config import GanConfig, TriplaneConfig
from anerf.models.gan import registry
from anerf.models.gan.settings import GanSettings
from anerf.train.gan_schedules import Schedules
from anerf.train.gan_steps import GanSteps


def _derived() -> GanSettings:
    return GanSettings.from_dict({"pose_prior": {"name": "sphere", "options": {"radius": 3.0}}, "fov_x": math.radians(40.0),
                                  "aabb": [[-1.0] * 3, [1.0] * 3], "background": [1.0, 1.0, 1.0], "coord_scale": 1.0,
                                  "pos_bands": 2, "view_dependent": False, "pose_bank_size": 0})


def _steps(config: GanConfig) -> GanSteps:
    torch.manual_seed(0)
    G = registry.build_generator(config, _derived())  # config.perturb False: deterministic sample positions
    return GanSteps(config, G, None, None, None, None, gen=torch.Generator().manual_seed(0),
                    render_gen=torch.Generator().manual_seed(1), mine=slice(None), info=None,
                    device=torch.device("cpu"), coverage_target=None)


@pytest.mark.parametrize("model,full_frames", [("triplane", True), ("triplane", False), ("mlp", False)])
def test_chunked_training_render_equals_the_whole_batch(model, full_frames):
    cfg = GanConfig(model=model, resolution=16, patch_size=16 if full_frames else 8, full_frames=full_frames,
                    shape_dim=4, appearance_dim=2, num_samples=8, perturb=False,
                    triplane=TriplaneConfig(features=4, base_channels=16, mapping_width=16, hidden=8, plane_tv=0.1),
                    disc_channels=8, disc_max_channels=16)
    steps = _steps(cfg)
    s = Schedules(progress=0.5, s_min=0.5, s_max=1.0, density_noise=0.0, blur_sigma=0.0, opacity_prior=0.0)
    zs, za, poses, grid = steps.fake_batch(s)
    whole = steps.render(zs, za, poses, grid, s)
    grads_whole = torch.autograd.grad(whole["rgb"].square().sum() + whole["opacity"].sum(),
                                      [p for p in steps.G.parameters() if p.requires_grad], allow_unused=True)
    cfg.train_chunk_images = 3  # 8 images: chunks of 3, 3, 2
    chunked = steps.render(zs, za, poses, grid, s)
    grads_chunked = torch.autograd.grad(chunked["rgb"].square().sum() + chunked["opacity"].sum(),
                                        [p for p in steps.G.parameters() if p.requires_grad], allow_unused=True)
    for key in ("rgb", "opacity", "depth"):
        torch.testing.assert_close(chunked[key], whole[key], rtol=1e-5, atol=1e-6)
    assert chunked["samples_evaluated"] == whole["samples_evaluated"]
    if "regularizer" in whole:  # a per-image mean: the chunks' means weighted by their images
        torch.testing.assert_close(chunked["regularizer"], whole["regularizer"], rtol=1e-5, atol=1e-7)
    for a, b in zip(grads_whole, grads_chunked):
        if a is not None:
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)


def test_train_chunk_images_is_checked():
    with pytest.raises(ValueError, match=r"GanConfig\.train_chunk_images"):
        GanConfig(train_chunk_images=-1).validate()
