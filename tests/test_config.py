"""Configs: a JSON round trip that keeps every setting, validation that names the field, budgets
without sentinels, no behaviour keyed on a preset's name, and GRAF's CelebA camera in celeba64."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
import torch

from anerf.config import (FIT_PRESETS, GAN_PRESETS, FitConfig, GanConfig, apply_overrides, config_from_dict, fit_preset,
                          gan_config_from_dict, gan_preset)


def _changed(value):
    """A value of the same type that differs from ``value`` (for the round trip)."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 3
    if isinstance(value, float):
        return value * 2.0 + 0.25
    if isinstance(value, str):
        return value + "-x"
    if isinstance(value, tuple):
        return tuple(_changed(v) for v in value) + ((7,) if not value else ())
    if value is None:
        return 0.125
    if dataclasses.is_dataclass(value):
        return dataclasses.replace(value, **{f.name: _changed(getattr(value, f.name)) for f in dataclasses.fields(value)})
    if isinstance(value, dict):  # GanConfig.sections: the generators' sections, each changed
        return {k: _changed(v) for k, v in value.items()}
    raise TypeError(type(value))


@pytest.mark.parametrize("cls, from_dict", [(FitConfig, config_from_dict), (GanConfig, gan_config_from_dict)])
def test_json_round_trip_keeps_every_setting(cls, from_dict):
    """Every field (nested sections too) set away from its default survives to_dict -> JSON -> from_dict:
    a key the reader dropped, defaulted or mistyped (tuples read back as lists) fails here."""
    cfg = _changed(cls(preset="custom"))
    if cls is GanConfig:
        cfg.pose_prior = {"name": "grafprior", "options": {"u_range": [0.0, 0.5]}}
    back = from_dict(json.loads(json.dumps(cfg.to_dict())))
    for f in dataclasses.fields(cls):
        assert getattr(back, f.name) == getattr(cfg, f.name), f.name
        assert getattr(back, f.name) != getattr(cls(), f.name) or f.name == "preset", f.name
    assert back == cfg


def test_presets_validate_and_graf_chairs_sizes():
    for name in FIT_PRESETS:
        fit_preset(name).validate()
    for name in GAN_PRESETS:
        gan_preset(name).validate()
    c = gan_preset("chairs64")  # GRAF's configs/default.yaml
    assert (c.resolution, c.field.width, c.field.depth, c.field.pos_bands, c.field.dir_bands) == (64, 256, 8, 10, 4)
    assert (c.num_samples, c.patch_size, c.shape_dim, c.appearance_dim) == (64, 32, 128, 128)
    assert (c.lr_g, c.lr_d, c.r1_weight, c.batch_size, c.ema_decay) == (5e-4, 1e-4, 10.0, 8, 0.999)
    assert (c.min_scale, c.max_scale, c.scale_anneal, c.optimizer) == (0.25, 1.0, 0.0025, "rmsprop")


@pytest.mark.parametrize("field, value, message", [
    ("patch_size", 128, r"GanConfig\.patch_size: 128 is larger than the images"),
    ("optimizer", "sgd", r"GanConfig\.optimizer: must be one of 'rmsprop', 'adam', got 'sgd'"),
    ("pose_source", "dataset", r"GanConfig\.pose_source"),
    ("disc_norm", "batch", r"GanConfig\.disc_norm"),
    ("min_scale", 0.0, r"GanConfig\.min_scale"),
    ("batch_size", 0, r"GanConfig\.batch_size: must be an integer >= 1, got 0"),
    ("blur_fraction", 1.5, r"GanConfig\.blur_fraction: must lie in \[0, 1\]"),
    ("adam_betas", (0.5, 1.0), r"GanConfig\.adam_betas"),
    ("fov_deg", 0.0, r"GanConfig\.fov_deg"),
    ("pose_prior", {"name": "sphere"}, r"GanConfig\.pose_prior"),
    ("iters", -1, r"GanConfig\.iters: must be an integer >= 0"),
    ("d_accuracy_gate", "0.6", r"GanConfig\.d_accuracy_gate: must be a number or None"),
])
def test_gan_config_names_the_field_at_fault(field, value, message):
    cfg = gan_preset("chairs64")  # patches (chairs-tiny's full frames ignore patch_size)
    setattr(cfg, field, value)
    with pytest.raises(ValueError, match=message):
        cfg.validate()


@pytest.mark.parametrize("section, field, value, message", [
    ("field", "pos_bands", -1, r"GanConfig\.field\.pos_bands"),
    ("field", "view_dependent", "maybe", r"GanConfig\.field\.view_dependent"),
    ("field", "density_activation", "relu", r"GanConfig\.field\.density_activation"),
    ("triplane", "plane_resolution", 24, r"GanConfig\.triplane\.plane_resolution: must be a power of two"),
    ("platonic", "projection", "mip", r"GanConfig\.platonic\.projection"),
])
def test_gan_config_names_the_section_field_at_fault(section, field, value, message):
    cfg = gan_preset("chairs-tiny")
    setattr(getattr(cfg, section), field, value)
    with pytest.raises(ValueError, match=message):
        cfg.validate()


def test_a_run_needs_an_iteration_bound_or_a_time_budget():
    for cfg, where in ((gan_preset("chairs-tiny"), "GanConfig"), (fit_preset("fast"), "FitConfig")):
        cfg.iters = None
        with pytest.raises(ValueError, match=rf"{where}\.iters: None .* needs a time budget"):
            cfg.validate()
        cfg.minutes = 1.5
        cfg.validate()  # a time budget alone: no sentinel iteration count
        cfg.minutes = 0.0
        with pytest.raises(ValueError, match=rf"{where}\.minutes"):
            cfg.validate()


def test_adam_eps_is_a_setting_and_old_files_read_it_from_their_preset():
    """The eps of Adam was keyed on the preset's name; now it is ``adam_eps``. A config.json written
    before the setting existed reads the value its run used: 1e-15 for fast and grid, 1e-8 for vanilla."""
    assert (fit_preset("fast").adam_eps, fit_preset("grid").adam_eps, fit_preset("vanilla").adam_eps) == (
        1e-15, 1e-15, 1e-8)
    for name, eps in (("fast", 1e-15), ("grid", 1e-15), ("vanilla", 1e-8)):
        old = fit_preset(name).to_dict()
        del old["adam_eps"]
        assert config_from_dict(old).adam_eps == eps
    renamed = fit_preset("fast")
    renamed.preset = "my-fast"  # a renamed copy keeps its eps: nothing looks at the name any more
    assert config_from_dict(renamed.to_dict()).adam_eps == 1e-15


def test_celeba64_has_grafs_celeba_camera(tmp_path):
    """GRAF's configs/celebA.yaml: 64 px, fov 10 deg, radius 9.5..10.5, u in [0, 0.25] (azimuth 0..90
    deg) and v in [0.329, 0.456] (its comments: polar 70..85 deg, i.e. 5..20 deg above the horizon)."""
    import numpy as np
    from PIL import Image

    from anerf.data.collections import load_collection
    from anerf.geometry import make_pose_sampler, pose_angles
    from anerf.train.adversarial import derive_settings

    cfg = gan_preset("celeba64")
    assert (cfg.resolution, cfg.model, cfg.fov_deg) == (64, "mlp", 10.0)  # the GRAF-like MLP (once "anerf")
    faces = tmp_path / "faces"
    faces.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (70, 70, 3), dtype=np.uint8)).save(faces / f"{i}.png")
    derived = derive_settings(cfg, load_collection(faces, 64))
    assert derived.fov_x == pytest.approx(math.radians(10.0))
    prior = derived.pose_prior
    c2w = make_pose_sampler(prior["name"], **prior["options"]).sample(4000, torch.Generator().manual_seed(0))
    az, el, r = pose_angles(c2w.double())
    az, el = torch.rad2deg(az) % 360.0, torch.rad2deg(el)
    assert 0.0 <= float(az.min()) < 1.0 and 89.0 < float(az.max()) <= 90.0
    assert 5.0 - 1e-6 <= float(el.min()) < 5.5 and 19.5 < float(el.max()) <= 20.0 + 1e-6
    assert 9.5 - 1e-6 <= float(r.min()) < 9.55 and 10.45 < float(r.max()) <= 10.5 + 1e-6


def test_overrides_of_auto_settings_parse_numbers():
    """A setting that is "auto" in a preset takes a number from --set as a number, and "auto" back."""
    cfg = fit_preset("grid")
    apply_overrides(cfg, ["occupancy.resolution=48", "grid.finest_resolution=128", "adam_betas=0.9,0.99"])
    assert (cfg.occupancy.resolution, cfg.grid.finest_resolution, cfg.adam_betas) == (48, 128, (0.9, 0.99))
    cfg.validate()
    apply_overrides(cfg, ["occupancy.resolution=auto"])
    assert cfg.occupancy.resolution == "auto"
    cfg.adam_betas = (0.9, 1.0)
    with pytest.raises(ValueError, match="adam_betas"):
        cfg.validate()


def test_grid_features_per_level_is_a_count_or_auto():
    cfg = fit_preset("grid")
    apply_overrides(cfg, ["grid.features_per_level=4", "alpha_background=random"])
    assert (cfg.grid.features_per_level, cfg.alpha_background) == (4, "random")
    cfg.validate()
    for bad, field in (("grid.features_per_level=0", "features_per_level"), ("alpha_background=none", "alpha_background")):
        cfg = fit_preset("grid")
        apply_overrides(cfg, [bad])
        with pytest.raises(ValueError, match=field):
            cfg.validate()


def test_grid_sparsity_weight_is_a_nonnegative_number_or_auto():
    cfg = fit_preset("grid")
    assert cfg.grid.sparsity_weight == "auto"
    cfg.validate()
    apply_overrides(cfg, ["grid.sparsity_weight=0.002"])
    assert cfg.grid.sparsity_weight == 0.002
    cfg.validate()
    for bad in ("-1", "some"):
        cfg = fit_preset("grid")
        apply_overrides(cfg, [f"grid.sparsity_weight={bad}"])
        with pytest.raises(ValueError, match="sparsity_weight"):
            cfg.validate()


def test_ray_region_and_lr_decay_rate_are_checked():
    cfg = fit_preset("grid")
    assert (cfg.ray_region, cfg.lr_decay_rate, cfg.pixel_jitter, cfg.eval_supersample) == ("all", 0.1, False, 1)
    apply_overrides(cfg, ["ray_region=prior", "lr_decay_rate=0.3", "pixel_jitter=true", "eval_supersample=2"])
    assert (cfg.ray_region, cfg.lr_decay_rate, cfg.pixel_jitter, cfg.eval_supersample) == ("prior", 0.3, True, 2)
    cfg.validate()
    for bad, field in (("ray_region=hull", "ray_region"), ("lr_decay_rate=0", "lr_decay_rate"),
                       ("lr_decay_rate=2", "lr_decay_rate")):
        cfg = fit_preset("grid")
        apply_overrides(cfg, [bad])
        with pytest.raises(ValueError, match=field):
            cfg.validate()
