"""The config loader: old names (the MLP generator's "anerf", the preset "chairs-tiny-silhouette"), config.json
files of earlier releases (keys added since), and a resumed run compared with such a file; the one
GanConfig.validate and the models' normalize on the command line."""

from __future__ import annotations

import json

import pytest

from anerf.cli import build_parser, main
from anerf.commands.train import config_from_args
from anerf.config import (FIT_PRESETS, GAN_PRESETS, GanConfig, config_from_dict, fit_preset, gan_config_from_dict,
                          gan_preset)
from anerf.train.run_folder import RunFolder, RunFolderError


def _train_args(*argv: str):
    return build_parser("train").parse_args(["train", "D", "--out", "R", *argv])


def _saved_run(tmp_path, config: dict, kind: str = "gan"):
    """A run folder as an earlier release left it: config.json with ``config``, no checkpoint."""
    out, data = tmp_path / "run", tmp_path / "data"
    out.mkdir()
    data.mkdir(exist_ok=True)
    (out / "config.json").write_text(json.dumps({"kind": kind, "config": config, "data": str(data)}))
    return out, data


def _without(d: dict, *keys: str) -> dict:
    """``d`` without the dotted ``keys`` (``"triplane.plane_tv"``, or a whole section)."""
    d = json.loads(json.dumps(d))
    for key in keys:
        *path, last = key.split(".")
        target = d
        for part in path:
            target = target[part]
        del target[last]
    return d


# ----------------------------------------------------------------------------- old names
def test_the_mlp_generator_is_mlp_and_anerf_still_loads(tmp_path):
    cfg = gan_preset("chairs-tiny-mlp")
    assert cfg.model == "mlp" and gan_preset("chairs64").model == "mlp" and GanConfig().model == "mlp"
    old = {**cfg.to_dict(), "model": "anerf"}  # a config.json written before the rename
    assert gan_config_from_dict(old) == cfg
    assert config_from_args(_train_args("--preset", "chairs-tiny-mlp", "--model", "anerf")).model == "mlp"
    assert config_from_args(_train_args("--preset", "chairs-tiny", "--set", "model=anerf")).model == "mlp"
    # the old run resumes: its config.json reads as "mlp" on the loaded side too
    out, data = _saved_run(tmp_path, old)
    new = config_from_args(_train_args("--preset", "chairs-tiny-mlp"))
    RunFolder(out, "gan", gan_config_from_dict).check(new, data)
    other = config_from_args(_train_args("--preset", "chairs-tiny-mlp", "--set", "lr_g=1e-3"))
    with pytest.raises(RunFolderError, match="differs in: lr_g"):  # a real difference is still refused
        RunFolder(out, "gan", gan_config_from_dict).check(other, data)


def test_model_help_names_mlp(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "'anerf' is its old name" in text and "{gan2d,hologan,mlp,platonicgan,triplane}" in text


def test_chairs_tiny_silhouette_is_an_alias_only_the_loader_knows(tmp_path, capsys):
    assert "chairs-tiny-silhouette" not in GAN_PRESETS
    with pytest.raises(ValueError) as exc:
        gan_preset("nope")
    assert "chairs-tiny-silhouette" not in str(exc.value) and "chairs-tiny-rgb" in str(exc.value)
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    assert "chairs-tiny-silhouette" not in capsys.readouterr().out
    assert gan_preset("chairs-tiny-silhouette") == gan_preset("chairs-tiny")  # --preset still takes it
    # a run of 2026-12-16 says "chairs-tiny-silhouette": it loads, and resumes under either name
    old = {**gan_preset("chairs-tiny").to_dict(), "preset": "chairs-tiny-silhouette"}
    assert gan_config_from_dict(old) == gan_preset("chairs-tiny")
    out, data = _saved_run(tmp_path, old)
    for name in ("chairs-tiny", "chairs-tiny-silhouette"):
        RunFolder(out, "gan", gan_config_from_dict).check(config_from_args(_train_args("--preset", name)), data)


# ----------------------------------------------------------------------------- config.json of earlier releases
#: keys added after a run could have been written, whose value in every preset is the default they replaced
LATER_GAN_KEYS = ("triplane.plane_tv", "mode_seeking", "platonic", "hologan", "disc_local_start", "disc_local_ramp")
LATER_FIT_KEYS = ("grid.vm_scales", "grid.vm_components", "grid.vm_init_scale", "grid.train_stop_eps", "ray_region")


@pytest.mark.parametrize("name", sorted(GAN_PRESETS))
def test_old_gan_config_json_without_later_keys_loads_as_the_preset(name, tmp_path):
    from anerf.models.gan.registry import model_spec

    cfg = gan_preset(name)
    own = (model_spec(cfg.model).config_section or ("",))[0]  # a run of that model always wrote its section
    later = [k for k in LATER_GAN_KEYS if k != own]
    old = _without(cfg.to_dict(), *later)
    assert gan_config_from_dict(old) == cfg, later
    out, data = _saved_run(tmp_path, old)
    RunFolder(out, "gan", gan_config_from_dict).check(cfg, data)  # resumes


@pytest.mark.parametrize("name", sorted(FIT_PRESETS))
def test_old_fit_config_json_without_later_keys_loads_as_the_preset(name, tmp_path):
    cfg = fit_preset(name)
    old = _without(cfg.to_dict(), *LATER_FIT_KEYS, "adam_eps")  # adam_eps: the preset's (it was keyed on the name)
    assert config_from_dict(old) == cfg
    out, data = _saved_run(tmp_path, old, kind="fit")
    RunFolder(out, "fit", config_from_dict).check(cfg, data)


def test_a_missing_key_whose_preset_value_came_later_reads_as_the_run_ran(tmp_path):
    """A setting's default is what the code did before the setting existed; an older run ran that, not the value a
    preset took later: chairs-tiny's bounded planes (tanh) came after its first runs, the grid preset's "auto"
    encoding (VM factors in a box) after its hash-grid runs. Such a run loads as it ran, and resuming it under
    today's preset is refused (its weights are of another model), not silently continued."""
    old = _without(gan_preset("chairs-tiny").to_dict(), "triplane.bounded_planes")
    assert gan_config_from_dict(old).triplane.bounded_planes is False
    out, data = _saved_run(tmp_path, old)
    with pytest.raises(RunFolderError, match=r"differs in: triplane\.bounded_planes"):
        RunFolder(out, "gan", gan_config_from_dict).check(gan_preset("chairs-tiny"), data)
    old_grid = config_from_dict(_without(fit_preset("grid").to_dict(), "grid.encoding", "grid.features_per_level"))
    assert (old_grid.grid.encoding, old_grid.grid.features_per_level) == ("hash", 2)


def test_a_gan_section_missing_keys_takes_ganconfigs_own_defaults():
    """GanConfig's field differs from FieldConfig's defaults (no skip connection): a field section without a key
    takes GanConfig's value, not FieldConfig's."""
    cfg = gan_preset("chairs64")
    assert gan_config_from_dict(_without(cfg.to_dict(), "field.skips", "field.width")) == cfg
    assert gan_config_from_dict(_without(cfg.to_dict(), "field")).field == cfg.field


# ----------------------------------------------------------------------------- validate and normalize
@pytest.mark.parametrize("field, value, message", [
    ("eval_samples", 1, r"GanConfig\.eval_samples: must be an integer >= 2"),  # the CLI's bound, now everyone's
    ("lr_g", float("inf"), r"GanConfig\.lr_g: must be a finite number > 0"),
    ("minutes", float("inf"), r"GanConfig\.minutes: must be a finite number > 0"),
])
def test_one_validate_holds_the_command_lines_bounds(field, value, message):
    cfg = gan_preset("chairs-tiny")
    setattr(cfg, field, value)
    with pytest.raises(ValueError, match=message):
        cfg.validate()


def test_full_frames_ignore_patch_size_and_iters_zero_is_an_api_run():
    cfg = gan_preset("chairs-tiny")  # full frames: D sees whole images, patch_size does not matter
    cfg.patch_size = 128
    cfg.validate()
    cfg.full_frames = False
    with pytest.raises(ValueError, match=r"GanConfig\.patch_size: 128 is larger than the images"):
        cfg.validate()
    cfg = gan_preset("chairs-tiny")
    cfg.iters = 0  # train(): a run that writes its initial state; the command line asks for one step
    cfg.validate()
    with pytest.raises(ValueError, match=r"GanConfig\.iters: must be an integer >= 1"):
        cfg.validate(min_iters=1)


def test_gan2d_normalize_on_the_command_line_is_idempotent():
    from anerf.models.gan.registry import model_spec

    cfg = config_from_args(_train_args("--preset", "chairs-tiny-mlp", "--model", "gan2d"))
    assert (cfg.full_frames, cfg.patch_size, cfg.min_scale, cfg.pose_source, cfg.disc_alpha) == (
        True, cfg.resolution, 1.0, "prior", False)
    before = cfg.to_dict()
    assert model_spec("gan2d").normalize(gan_config_from_dict(before)).to_dict() == before  # a saved run's config
