"""Every GPU-sized preset starts: two steps of each on the CPU at a reduced size (resolution, batch, samples,
the evaluation off), so a preset that no CPU run exercises cannot rot into one that crashes at step 0."""

from __future__ import annotations

import math

import pytest

from anerf.config import gan_preset
from anerf.config.gan_presets import GAN_PRESETS
from anerf.train.adversarial import train

GPU_PRESETS = sorted(name for name in GAN_PRESETS if name.startswith(("chairs64", "celeba64")))


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    from tiny_data import prepare_posed_chairs

    return prepare_posed_chairs(tmp_path_factory.mktemp("chairs"), objects=2, views=4, resolution=16)


def test_the_gpu_presets_are_the_ones_named():
    assert {"chairs64", "chairs64-triplane", "celeba64", "chairs64-platonicgan", "chairs64-hologan"} <= set(GPU_PRESETS)


@pytest.mark.parametrize("name", GPU_PRESETS)
def test_gpu_preset_takes_two_steps_on_the_cpu(name, chairs, tmp_path):
    cfg = gan_preset(name)
    # the preset's recipe (model, losses, optimiser, schedules, discriminator) at a size a CPU test affords
    cfg.resolution, cfg.patch_size, cfg.batch_size = 16, 16, 2
    cfg.num_samples = min(cfg.num_samples, 8)
    cfg.num_importance = min(cfg.num_importance, 4)
    cfg.iters, cfg.log_every, cfg.eval_every, cfg.sample_every, cfg.checkpoint_every = 2, 1, 0, 100, 100
    cfg.render_chunk = 4096
    cfg.hologan.volume_resolution = min(cfg.hologan.volume_resolution, 8)  # HoloGAN upsamples it to the image
    out = train(chairs, tmp_path / name, cfg, progress=False)
    assert out["step"] == 2
    assert math.isfinite(out["g_loss"]) and math.isfinite(out["d_loss"])
    assert (tmp_path / name / "checkpoints" / "latest.pt").is_file()
