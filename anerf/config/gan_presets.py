"""The named recipes of ``anerf train`` (``--preset``), as data: the settings each changes from
:class:`~anerf.config.GanConfig`'s defaults (GRAF's); a section lists only the keys it changes. Built
by :func:`anerf.config.gan_preset`; the measurements behind the values are in ``bench/results/``
(``gan_quality*/``, ``gan_screen_v3/``, ``presets.md``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["GAN_PRESETS", "MODEL_PRESETS"]

_EVERY_TINY = {"log_every": 20, "sample_every": 200, "eval_every": 250, "eval_samples": 128, "checkpoint_every": 200}
_EVERY_GPU = {"iters": 200_000, "eval_every": 2000, "sample_every": 1000, "checkpoint_every": 1000,
              "eval_samples": 1000}
_FULL_FRAMES_32 = {"resolution": 32, "full_frames": True, "patch_size": 32, "min_scale": 1.0, "max_scale": 1.0}
_EG3D_EMA = {"ema_kimg": 5.0, "ema_rampup": 0.05}  # the loop's EMA generator (EG3D's ramp) for samples and metrics

# Tri-planes at 32 px on CPU minutes, D sees RGB only (trains on image folders too)
_CHAIRS_TINY_RGB: dict[str, Any] = {
    "model": "triplane", **_FULL_FRAMES_32, "shape_dim": 64, "appearance_dim": 16, "num_samples": 24,
    # tanh-bounded planes: unbounded features grow without limit into saturated colour bands
    "triplane": {"features": 16, "base_channels": 128, "mapping_width": 128, "hidden": 32, "bounded_planes": True},
    "disc_minibatch_std": 4,
    # schedules sized to the run; no blur of D's inputs (EG3D's fading blur is for long runs)
    "density_noise": 0.5, "density_noise_fraction": 0.1, "blur_sigma": 0.0, "blur_fraction": 0.33,
    # the data's poses; the opacity prior against fog, the coverage prior (the data's foreground fraction)
    # against a box emptied or filled with background-coloured density
    "pose_source": "data", "opacity_prior": 0.3, "opacity_prior_fraction": 0.1, "coverage_prior": 10.0,
    # spectral norm and R1 10 keep this small D from collapsing G; batch 8 for iterations per minute
    "disc_channels": 64, "disc_max_channels": 256, "disc_norm": "spectral",
    "optimizer": "adam", "adam_betas": (0.5, 0.999), "lr_g": 5e-4, "lr_d": 5e-4, "r1_weight": 10.0, "batch_size": 8,
    **_EG3D_EMA, **_EVERY_TINY,
}

# The demo's preset: chairs-tiny-rgb with D judging the silhouette (RGB + alpha, GET3D), R1 alone on D (as
# StyleGAN2 / EG3D) and a stronger opacity prior against the fog the alpha channel lets in; needs object masks
_CHAIRS_TINY: dict[str, Any] = {**_CHAIRS_TINY_RGB, "disc_alpha": True, "disc_norm": "none", "opacity_prior": 1.0}

# Platonic GAN (Henzler et al. 2019) at CPU size. The paper's: 3D transposed convs, emission-absorption rendering, a
# DCGAN-like D, Adam (0.5, 0.9), lr_g 2.5e-3 / lr_d 1e-5, D stepped only while its accuracy is <= 0.6. Adapted (the
# reasons in platonicgan.py's docstring): 32 px and 32^3 voxels from a 4^3 x 128 start, pinhole rays, pixel norm in G,
# no norm in D, batch 8, one 64 + 16-d code instead of 200, the collection's pose prior, no R1 / density noise / priors
_CHAIRS_TINY_PLATONICGAN: dict[str, Any] = {
    "model": "platonicgan", **_FULL_FRAMES_32, "shape_dim": 64, "appearance_dim": 16,
    "num_samples": 48,  # ~1 sample per voxel
    "platonic": {"grid_resolution": 32, "base_channels": 128}, "density_noise": 0.0, "pose_source": "prior",
    "disc_channels": 64, "disc_max_channels": 256, "disc_norm": "none",
    "optimizer": "adam", "adam_betas": (0.5, 0.9), "lr_g": 2.5e-3, "lr_d": 1e-5, "r1_weight": 0.0,
    "d_accuracy_gate": 0.6, "batch_size": 8, **_EG3D_EMA, **_EVERY_TINY,
}

# HoloGAN (Nguyen-Phuoc et al. 2019) at CPU size. The paper's: a learned 4^3 constant, 3D deconvs with AdaIN, the
# volume rotated by the camera, the projection unit, 2D deconvs, a spectral + instance norm D, Adam 1e-4 (0.5, 0.999),
# two G steps per D step. Adapted: 32 px (sizes in HologanConfig), batch 8, one 64 + 16-d code, the collection's pose
# prior; no style discriminator, no identity loss, no R1
_CHAIRS_TINY_HOLOGAN: dict[str, Any] = {
    "model": "hologan", **_FULL_FRAMES_32, "shape_dim": 64, "appearance_dim": 16, "density_noise": 0.0,
    "pose_source": "prior", "disc_channels": 64, "disc_max_channels": 256, "disc_norm": "spectral+instance",
    "optimizer": "adam", "adam_betas": (0.5, 0.999), "lr_g": 1e-4, "lr_d": 1e-4, "r1_weight": 0.0, "g_steps": 2,
    "batch_size": 8, **_EG3D_EMA, **_EVERY_TINY,
}

GAN_PRESETS: dict[str, dict[str, Any]] = {
    # GRAF's chairs setting: 64 px, 8 x 256, L 10 / 4, 64 samples, 32 x 32 patches, 128 + 128 latent (the defaults)
    "chairs64": {},
    # the tri-plane generator at GRAF's chairs size for GPUs: 64 px full frames, 64 samples, 32-channel planes,
    # the silhouette D of chairs-tiny, EG3D's blur, optimiser and batch (not tuned on a GPU)
    "chairs64-triplane": {
        **_CHAIRS_TINY, "resolution": 64, "patch_size": 64, "num_samples": 64, "shape_dim": 128, "appearance_dim": 128,
        "triplane": {"features": 32, "base_channels": 256, "mapping_width": 256, "hidden": 64, "bounded_planes": True},
        "disc_max_channels": 512, "batch_size": 32, "blur_sigma": 4.0, "lr_g": 2.5e-3, "lr_d": 2e-3,
        "adam_betas": (0.0, 0.99), **_EVERY_GPU,
    },
    "chairs-tiny": _CHAIRS_TINY,
    "chairs-tiny-rgb": _CHAIRS_TINY_RGB,
    # 64 px on the CPU in 30 minutes: chairs-tiny plus a local D on 32 x 32 patches spanning half the image (64 px
    # pixel density, real patches from the images at 64 px); it trains at 32 px and is rendered at 64 (anerf sample /
    # eval --resolution 64). Twice chairs-tiny's step; ahead of chairs-tiny rendered at 64 px only past ~10 minutes
    # (bench/results/gan_budget)
    "chairs-tiny-local64": {**_CHAIRS_TINY, "disc_local_scale": 0.5},
    # The GRAF-like MLP at CPU size (the reproduction tables, bench/gan_quality.py): 32 px, a 4 x 64 field, 24 samples
    "chairs-tiny-mlp": {
        "resolution": 32,
        # CAD renders are Lambertian (fixed world lights): no view dependence
        "field": {"pos_bands": 5, "dir_bands": 0, "width": 64, "depth": 4, "skips": (), "color_width": 64,
                  "view_dependent": False},
        # 16 x 16 patches whose scale reaches [0.5, 1] quickly, so every pixel row is seen (GRAF's slow anneal
        # keeps D on a fixed every-other-pixel lattice for a short run)
        "shape_dim": 32, "appearance_dim": 16, "num_samples": 24, "patch_size": 16, "min_scale": 0.5,
        "scale_anneal": 1.0, "density_noise": 0.5, "density_noise_steps": 500,
        # a DCGAN-like D without spectral norm (this small D barely separates real from fake with it), a light R1
        "disc_channels": 64, "disc_max_channels": 256, "disc_norm": "none",
        "optimizer": "adam", "adam_betas": (0.5, 0.999), "lr_g": 4e-4, "lr_d": 1e-3, "r1_weight": 0.1, "batch_size": 16,
        "pe_warmup_steps": 2500,  # coarse-to-fine PE: solid, smooth shapes first instead of speckled fog
        "ema_decay": 0.99, **_EVERY_TINY,
    },
    # GRAF's CelebA setting (configs/celebA.yaml): its camera on a sphere of radius 9.5..10.5, 10 deg field of view,
    # azimuth u in [0, 0.25] (0..90 deg), v in [0.3290, 0.4564] (5..20 deg above the horizon); the rest is chairs64.
    # Rays are bounded by the object box [-1, 1]^3 instead of GRAF's near / far 7.5 / 12.5
    "celeba64": {"fov_deg": 10.0, "pose_prior": {"name": "grafprior", "options": {
        "radius": [9.5, 10.5], "u_range": [0.0, 0.25], "v_range": [0.32898992833716556, 0.45642212862617093]}}},
    "chairs-tiny-platonicgan": _CHAIRS_TINY_PLATONICGAN,
    "chairs-tiny-hologan": _CHAIRS_TINY_HOLOGAN,
    # the Platonic GAN paper's size for GPUs: 64 px, 64^3 voxels, 96 samples per ray (not run here)
    "chairs64-platonicgan": {
        **_CHAIRS_TINY_PLATONICGAN, "resolution": 64, "patch_size": 64, "num_samples": 96,
        "platonic": {"grid_resolution": 64, "base_channels": 256}, "disc_max_channels": 512, "batch_size": 32,
        **_EVERY_GPU,
    },
    # HoloGAN's paper size for GPUs: 64 px, a 4^3 x 512 constant, a 16^3 x 64 volume, 1024 projection channels
    "chairs64-hologan": {
        **_CHAIRS_TINY_HOLOGAN, "resolution": 64, "patch_size": 64,
        "hologan": {"base_channels": 512, "volume_resolution": 16, "volume_channels": 64, "projection_channels": 1024,
                    "image_channels": 64},
        "shape_dim": 128, "appearance_dim": 0, "disc_max_channels": 512, "batch_size": 32, **_EVERY_GPU,
    },
}

#: the preset ``anerf train --model NAME`` uses when no ``--preset`` is given (models with a recipe of their own)
MODEL_PRESETS = {"platonicgan": "chairs-tiny-platonicgan", "hologan": "chairs-tiny-hologan"}
