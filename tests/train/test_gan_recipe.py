"""The short-run recipe of anerf train: schedules sized to the run (EMA ramp, planned images, blur,
density noise, opacity prior), the tri-plane generator end to end on posed data (full frames, the
data's poses, silhouettes in the log, exact resume), and a model that plugs in through the registry."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from anerf.config import GanConfig, TriplaneConfig, apply_overrides, gan_preset
from anerf.train.adversarial import train
from anerf.train.gan_schedules import (blur_sigma_at, density_noise_at, ema_decay_at, opacity_prior_at, pe_progress_at,
                                       planned_images)
from anerf.train.gan_run import load_run
from tiny_configs import tiny_triplane


def test_ema_half_life_ramps_with_images_seen_and_caps_at_ema_kimg():
    cfg = GanConfig(batch_size=16, ema_kimg=5.0, ema_rampup=0.05)
    # 1000 images seen: half-life 0.05 * 1000 = 50 images -> decay 0.5 ** (16 / 50)
    assert ema_decay_at(cfg, 1000) == pytest.approx(0.5 ** (16 / 50))
    # a 10-minute CPU run (~30k images): half-life 1500 images, ~94 steps
    assert ema_decay_at(cfg, 30_000) == pytest.approx(0.5 ** (16 / 1500))
    # a 3-day GPU run (25M images): the full 5000-image half-life
    assert ema_decay_at(cfg, 25_000_000) == pytest.approx(0.5 ** (16 / 5000))
    assert ema_decay_at(GanConfig(ema_decay=0.99), 10**6) == 0.99  # without ema_kimg: the fixed decay


def test_planned_images_from_iterations_or_the_time_budget():
    assert planned_images(GanConfig(iters=100, batch_size=8)) == 800
    timed = GanConfig(iters=None, minutes=10.0, batch_size=16)
    assert planned_images(timed) is None  # not measured yet
    assert planned_images(timed, seconds_per_step=0.5) == 10 * 60 * 2 * 16
    both = GanConfig(iters=100, minutes=10.0, batch_size=16)
    assert planned_images(both, seconds_per_step=0.5) == 1600  # the iteration cap comes first


def test_schedules_are_fractions_of_the_run():
    cfg = GanConfig(blur_sigma=2.0, blur_fraction=0.25, density_noise=0.5, density_noise_fraction=0.1,
                    opacity_prior=1.0, opacity_prior_fraction=0.5, pe_warmup_fraction=0.5)
    assert blur_sigma_at(cfg, 0.0) == 2.0 and blur_sigma_at(cfg, 0.125) == 1.0 and blur_sigma_at(cfg, 0.3) == 0.0
    assert density_noise_at(cfg, 10**6, 0.05) == pytest.approx(0.25)  # the step count no longer matters
    assert density_noise_at(cfg, 0, 0.2) == 0.0
    assert opacity_prior_at(cfg, 0.25) == 0.5 and opacity_prior_at(cfg, 0.9) == 1.0
    assert pe_progress_at(cfg, 10**6, 0.25) == 0.5
    # without the fractions the step-based schedules of the GRAF presets still hold
    graf = gan_preset("chairs64")
    assert density_noise_at(graf, graf.density_noise_steps // 2) == pytest.approx(graf.density_noise / 2)


def test_overrides_parse_types_and_name_bad_keys():
    cfg = gan_preset("chairs-tiny")
    apply_overrides(cfg, ["triplane.solid_start=false", "blur_sigma=0", "ema_kimg=none", "adam_betas=0,0.99"])
    assert cfg.triplane.solid_start is False and cfg.blur_sigma == 0.0 and cfg.ema_kimg is None
    assert cfg.adam_betas == (0.0, 0.99)
    # a word-valued setting keeps the word "none" (no normalisation), "null" is None everywhere
    apply_overrides(cfg, ["disc_norm=none", "density_noise_fraction=null"])
    assert cfg.disc_norm == "none" and cfg.density_noise_fraction is None
    with pytest.raises(ValueError, match="unknown key 'triplane.nope'"):
        apply_overrides(cfg, ["triplane.nope=1"])
    with pytest.raises(ValueError, match="expected a boolean"):
        apply_overrides(cfg, ["full_frames=maybe"])


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    from tiny_data import prepare_posed_chairs  # here: torchrun children import this module without tests/ on the path

    return prepare_posed_chairs(tmp_path_factory.mktemp("chairs"), objects=3, views=6, resolution=32)


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_triplane_trains_on_posed_data_logs_silhouettes_and_resumes_exactly(chairs, tmp_path):
    cfg = tiny_triplane()
    full = train(chairs, tmp_path / "full", cfg, progress=False, feature_space="pixels")
    assert full["step"] == 6
    recs = _records(tmp_path / "full")
    evals = [r for r in recs if "kid" in r]
    assert [r["step"] for r in evals] == [0, 3, 6]
    for r in evals:  # the silhouette curve, from step 0 on
        for k in ("fake_semi_transparent", "real_semi_transparent", "fake_nn_iou", "real_nn_iou", "coverage"):
            assert 0.0 <= r[f"sil_{k}"] <= 1.0, k
    steps = [r for r in recs if "d_loss" in r]
    assert steps[-1]["planned_images"] == 12 and steps[0]["blur_sigma"] == pytest.approx(1.0 * (1 - 0.0 / 0.5))
    assert steps[-1]["blur_sigma"] == 0.0  # faded out after half the run
    assert all(np.isfinite(r["d_loss"]) and np.isfinite(r["g_loss"]) for r in steps)
    from anerf.data.collections import load_collection

    poses = load_collection(chairs, 16).poses
    r, saved = load_run(tmp_path / "full")
    assert saved["derived"]["pose_bank_size"] == len(poses) and r.G.pose_bank.shape == (len(poses), 4, 4)
    # every training pose is a real one
    drawn = r.G.sample_poses(8, torch.Generator().manual_seed(0))
    assert all((poses - d).abs().amax((1, 2)).min() == 0 for d in drawn)

    train(chairs, tmp_path / "split", cfg, progress=False, feature_space="pixels", max_steps=4)
    train(chairs, tmp_path / "split", cfg, progress=False, feature_space="pixels")
    a = {r["step"]: r for r in recs if "d_loss" in r}
    b = {r["step"]: r for r in _records(tmp_path / "split") if "d_loss" in r}
    for s in (5, 6):
        assert b[s]["last_d_loss"] == a[s]["last_d_loss"] and b[s]["last_g_loss"] == a[s]["last_g_loss"]
    rb, _ = load_run(tmp_path / "split")
    for (n1, p1), (_, p2) in zip(r.G_ema.state_dict().items(), rb.G_ema.state_dict().items()):
        assert torch.equal(p1, p2), n1


def test_pose_conditioned_discriminator_and_patches_train(chairs, tmp_path):
    out = train(chairs, tmp_path / "pc", tiny_triplane(d_pose_conditioned=True, iters=2, eval_every=0),
                progress=False)
    assert np.isfinite(out["d_loss"])
    out = train(chairs, tmp_path / "patch", tiny_triplane(full_frames=False, patch_size=8, min_scale=0.5, iters=2,
                                                           eval_every=0, pose_source="prior"), progress=False)
    assert np.isfinite(out["g_loss"])


def test_a_registered_model_trains_without_touching_the_trainer(chairs, tmp_path):
    """A new generator plugs in through anerf.models.gan.registry alone (here: tri-planes with a frozen blob)."""
    from anerf.models.gan import registry

    def build(config, derived):
        G = registry.model_spec("triplane").build_generator(config, derived)
        G.decoder.blob_weight.requires_grad_(False)
        G.frozen_blob = True
        return G

    registry.register_model("test-frozen-blob", registry.ModelSpec(build, registry.model_spec("triplane").build_discriminator,
                                                                   "test"), overwrite=True)
    try:
        cfg = tiny_triplane(model="test-frozen-blob", iters=2, eval_every=0)
        out = train(chairs, tmp_path / "custom", cfg, progress=False)
        assert out["step"] == 2
        r, _ = load_run(tmp_path / "custom")
        assert getattr(r.G, "frozen_blob", False) and r.G.decoder.blob_weight.item() == 1.0
    finally:
        registry.unregister_model("test-frozen-blob")


def test_eval_reports_silhouettes_for_the_triplane(chairs, tmp_path, capsys):
    from anerf.cli import main

    train(chairs, tmp_path / "run", tiny_triplane(iters=2, eval_every=0), progress=False)
    assert main(["eval", str(tmp_path / "run"), "--n", "8", "--features", "pixels"]) == 0
    rep = json.loads((tmp_path / "run" / "eval_pixels.json").read_text())
    assert set(rep["silhouette"]) == {"fake_semi_transparent", "real_semi_transparent", "fake_nn_iou",
                                      "real_nn_iou", "coverage"}
    assert math.isfinite(rep["consistency"]["psnr"])
    capsys.readouterr()
    assert main(["sample", str(tmp_path / "run"), "--n", "4", "--out", str(tmp_path / "s"), "--frames", "4"]) == 0
    assert (tmp_path / "s" / "real_poses.png").is_file() or (tmp_path / "s" / "identities.png").is_file()


def test_generator_terms_mode_seeking_and_plane_tv_enter_g_loss(chairs, tmp_path):
    # one step from the same seed: the D step is identical, G's loss gains each term
    base = tiny_triplane(iters=1, eval_every=0, density_noise=0.0)
    plain = train(chairs, tmp_path / "plain", base, progress=False)
    ms = train(chairs, tmp_path / "ms", tiny_triplane(iters=1, eval_every=0, density_noise=0.0, mode_seeking=1.0),
               progress=False)
    tv_cfg = tiny_triplane(iters=1, eval_every=0, density_noise=0.0)
    tv_cfg.triplane = TriplaneConfig(features=4, base_channels=16, mapping_width=16, hidden=8, plane_tv=10.0,
                                     bounded_planes=True)
    tv = train(chairs, tmp_path / "tv", tv_cfg, progress=False)
    assert plain["last_d_loss"] == ms["last_d_loss"]
    # the mode-seeking term is positive (1 / ratio): it can only raise the loss
    assert ms["last_g_loss"] > plain["last_g_loss"]
    assert np.isfinite(tv["last_g_loss"]) and tv["last_g_loss"] != plain["last_g_loss"]
    r, _ = load_run(tmp_path / "tv")
    planes = r.G.synthesis(torch.randn(3, 4) * 10)
    assert planes.abs().max() <= 1.0 and r.G.synthesis.bounded  # bounded planes (tanh)
