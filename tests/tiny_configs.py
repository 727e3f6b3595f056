"""Tiny generator settings the trainers' and models' tests share (importable: conftest puts tests/ on sys.path)."""

from __future__ import annotations

import math


def sphere_settings():
    """:class:`~anerf.models.gan.settings.GanSettings` of a sphere prior at radius 3, 40 degrees across, the box
    ``[-1, 1]^3`` on white: what a run would derive, for building models without a collection."""
    from anerf.models.gan.settings import GanSettings

    return GanSettings.from_dict({"pose_prior": {"name": "sphere", "options": {"radius": 3.0}}, "fov_x": math.radians(40.0),
                                  "aabb": [[-1.0] * 3, [1.0] * 3], "background": [1.0, 1.0, 1.0], "coord_scale": 1.0,
                                  "pos_bands": 2, "view_dependent": False, "pose_bank_size": 0})


def tiny_chairs_tiny(**kw):
    """The ``chairs-tiny`` preset shrunk to 16 px tri-planes (the solid start's blob is a ball, so every identity has
    a surface from step 0), 2 iterations of batch 2; ``kw`` overrides any setting."""
    from anerf.config import TriplaneConfig, gan_preset

    cfg = gan_preset("chairs-tiny")
    cfg.resolution = cfg.patch_size = 16
    cfg.triplane = TriplaneConfig(features=4, base_channels=8, mapping_width=8, hidden=8, bounded_planes=True,
                                  plane_resolution=16)
    for k, v in dict(shape_dim=4, appearance_dim=2, num_samples=8, disc_channels=8, disc_max_channels=16,
                     disc_minibatch_std=0, batch_size=2, iters=2, log_every=1, sample_every=100,
                     checkpoint_every=100, render_chunk=1024).items():
        setattr(cfg, k, v)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def tiny_triplane(**kw):
    """A 16 px full-frame tri-plane run of batch 2 (4-channel planes, 8 samples a ray, an 8-channel D), 6
    iterations with samples, evaluations and checkpoints every few, the schedules sized to the run; ``kw``
    overrides any setting. torchrun children of the distributed tests import it too (tests/ on their path)."""
    from anerf.config import GanConfig, TriplaneConfig

    cfg = GanConfig(preset="test", model="triplane", resolution=16, full_frames=True, patch_size=16,
                    min_scale=1.0, max_scale=1.0, shape_dim=4, appearance_dim=2, num_samples=8,
                    triplane=TriplaneConfig(features=4, base_channels=16, mapping_width=16, hidden=8),
                    density_noise=0.5, density_noise_fraction=0.5, blur_sigma=1.0, blur_fraction=0.5,
                    pose_source="data", opacity_prior=0.5, disc_channels=8, disc_max_channels=16, disc_norm="none",
                    optimizer="adam", adam_betas=(0.5, 0.999), lr_g=1e-3, lr_d=1e-3, r1_weight=1.0, batch_size=2,
                    ema_kimg=0.01, iters=6, log_every=1, sample_every=3, eval_every=3, eval_samples=8,
                    checkpoint_every=2, render_chunk=512)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg
