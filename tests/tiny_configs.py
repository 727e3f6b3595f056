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
