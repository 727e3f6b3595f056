"""The adversarial trainer: a tiny run end to end, exact resume, clear errors for bad data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from anerf.config import FieldConfig, GanConfig, gan_preset
from anerf.train.adversarial import train
from anerf.train.gan_schedules import density_noise_at, patch_scale_bounds
from anerf.train.gan_run import load_run


def _folder(path, n=6, size=20, seed=0):
    path.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        img = np.full((size, size, 3), 255, np.uint8)
        c = rng.integers(0, 200, 3)
        r = rng.integers(3, 7)
        img[size // 2 - r:size // 2 + r, size // 2 - r:size // 2 + r] = c
        Image.fromarray(img).save(path / f"img_{i:03d}.png")
    return path


def _tiny(**kw) -> GanConfig:
    cfg = GanConfig(preset="test", resolution=16,
                    field=FieldConfig(pos_bands=2, dir_bands=1, width=16, depth=2, skips=(), color_width=8,
                                      view_dependent=False),
                    shape_dim=4, appearance_dim=2, num_samples=6, patch_size=8, min_scale=0.5, scale_anneal=0.2,
                    density_noise=0.5, density_noise_steps=3, disc_channels=8, disc_max_channels=16, optimizer="adam",
                    lr_g=1e-3, lr_d=1e-3, r1_weight=1.0, r1_every=2, batch_size=2, ema_decay=0.9, iters=6,
                    log_every=1, sample_every=3, eval_every=3, eval_samples=6, checkpoint_every=2, render_chunk=512)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_tiny_run_writes_everything_and_resumes_exactly(tmp_path):
    data = _folder(tmp_path / "imgs")
    cfg = _tiny()
    full = train(data, tmp_path / "full", cfg, progress=False, feature_space="pixels")
    assert full["step"] == 6
    recs = _records(tmp_path / "full")
    assert recs[0]["step"] == 0 and "kid" in recs[0]  # distance at step 0, before training
    steps = [r["step"] for r in recs if "d_loss" in r]
    assert steps == [1, 2, 3, 4, 5, 6]
    for key in ("d_loss", "g_loss", "r1", "d_real", "d_fake", "it_per_s", "peak_memory_mb", "seconds"):
        assert all(np.isfinite(r[key]) for r in recs if "d_loss" in r), key
    assert (tmp_path / "full" / "samples" / "latest.png").is_file()
    assert (tmp_path / "full" / "checkpoints" / "latest.pt").is_file()
    assert (tmp_path / "full" / "checkpoints" / "best.pt").is_file()

    # stop after 4 steps, resume: steps 5 and 6 repeat the uninterrupted run exactly
    train(data, tmp_path / "split", cfg, progress=False, feature_space="pixels", max_steps=4)
    train(data, tmp_path / "split", cfg, progress=False, feature_space="pixels")
    a = {r["step"]: r for r in recs if "d_loss" in r}
    b = {r["step"]: r for r in _records(tmp_path / "split") if "d_loss" in r}
    for s in (5, 6):
        assert b[s]["last_d_loss"] == a[s]["last_d_loss"]
        assert b[s]["last_g_loss"] == a[s]["last_g_loss"]
    ra, _ = load_run(tmp_path / "full")
    rb, _ = load_run(tmp_path / "split")
    for (n1, p1), (_, p2) in zip(ra.G_ema.state_dict().items(), rb.G_ema.state_dict().items()):
        assert torch.equal(p1, p2), n1


def test_the_progress_lines_show_the_latest_kid_never_nan(tmp_path, capsys, monkeypatch):
    """Evaluations at steps 3 and 6 of 6, a line at every update: no line says "nan"; the lines between the
    evaluations carry step 3's KID, the last one step 6's."""
    monkeypatch.setenv("ANERF_PROGRESS_SECONDS", "0")
    train(_folder(tmp_path / "imgs"), tmp_path / "run", _tiny(), progress=True, feature_space="pixels")
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("train:")]
    kid = {r["step"]: r["kid"] for r in _records(tmp_path / "run") if "kid" in r and "d_loss" in r}
    assert sorted(kid) == [3, 6] and len(lines) >= 6 and not any("nan" in x for x in lines)
    shown = [x.split("kid=")[1] for x in lines if "kid=" in x]
    first, last = f"{kid[3]:.4f}", f"{kid[6]:.4f}"
    assert first != last and shown[0] == first and shown[-1] == last
    assert shown == [first] * shown.count(first) + [last] * shown.count(last)  # held until the next evaluation
    assert shown.count(first) >= 2


def test_resume_with_other_config_is_refused(tmp_path):
    data = _folder(tmp_path / "imgs")
    train(data, tmp_path / "run", _tiny(iters=1, eval_every=0), progress=False)
    with pytest.raises(ValueError, match="another config"):
        train(data, tmp_path / "run", _tiny(iters=1, eval_every=0, lr_g=0.5), progress=False)


def test_bad_data_gives_clear_errors(tmp_path, capsys):
    from anerf.cli import main

    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["train", str(empty), "--out", str(tmp_path / "r"), "--iters", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "empty" in err and "Traceback" not in err
    assert main(["train", str(tmp_path / "missing"), "--out", str(tmp_path / "r2"), "--iters", "1", "--quiet"]) == 2
    assert "missing" in capsys.readouterr().err
    gray = tmp_path / "gray"
    gray.mkdir()
    Image.fromarray(np.zeros((16, 16), np.uint8)).save(gray / "a.png")
    assert main(["train", str(gray), "--out", str(tmp_path / "r3"), "--iters", "1", "--quiet"]) == 2
    assert "a.png" in capsys.readouterr().err


def test_schedules_follow_graf():
    cfg = gan_preset("chairs64")
    assert patch_scale_bounds(cfg, 0) == (1.0, 1.0)
    s_min, _ = patch_scale_bounds(cfg, 10_000)  # k = 30: exp(-30 * 0.0025)
    assert s_min == pytest.approx(np.exp(-0.075))
    assert patch_scale_bounds(cfg, 10**7)[0] == cfg.min_scale
    assert density_noise_at(cfg, 0) == cfg.density_noise
    assert density_noise_at(cfg, cfg.density_noise_steps) == 0.0


def test_sample_and_eval_commands_on_a_tiny_run(tmp_path, capsys):
    from anerf.cli import main

    data = _folder(tmp_path / "imgs", n=8)
    train(data, tmp_path / "run", _tiny(iters=2, eval_every=0), progress=False)
    assert main(["sample", str(tmp_path / "run"), "--n", "4", "--out", str(tmp_path / "s"), "--frames", "4"]) == 0
    for name in ("identities.png", "depth.png", "swap.png", "orbits.gif", "orbit_00.gif", "summary.json"):
        assert (tmp_path / "s" / name).is_file(), name
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "run"), "--n", "8", "--features", "pixels"]) == 0
    report = json.loads((tmp_path / "run" / "eval_pixels.json").read_text())
    for key in ("fid", "kid_mean", "kid_std", "mmd", "precision", "recall"):
        assert np.isfinite(report[key]), key
    assert report["feature_space"] == "pixels" and report["n_fake"] == 8 and report["n_real"] == 8
    assert report["kid_std"] > 0  # random half-size subsets, not the whole set every time
    assert report["consistency"]["delta_deg"] == 15.0
    assert report["shape"] == {"skipped": "the image_folder collection records no meshes of its objects"}
    # the Inception network without weights: the instructive error, not a download
    assert main(["eval", str(tmp_path / "run"), "--n", "8", "--features", "inception"]) == 2
    assert "pt_inception-2015-12-05-6726825d.pth" in capsys.readouterr().err


def test_gan2d_baseline_trains_through_the_same_loop(tmp_path):
    from anerf.commands.train import config_from_args
    import argparse

    data = _folder(tmp_path / "imgs", n=8)
    cfg = _tiny(model="gan2d", patch_size=16, min_scale=1.0, max_scale=1.0, gan2d_channels=8, eval_every=2, iters=2)
    out = train(data, tmp_path / "run", cfg, progress=False, feature_space="pixels")
    assert out["step"] == 2 and np.isfinite(out["d_loss"]) and np.isfinite(out["kid"])
    args = argparse.Namespace(preset="chairs-tiny", minutes=None, iters=3, model="gan2d", batch_size=None,
                              resolution=None, max_images=None, precision=None, eval_every=None, seed=None,
                              no_positional_encoding=False, no_latent=False)
    c = config_from_args(args)
    assert c.patch_size == c.resolution and c.min_scale == c.max_scale == 1.0
    assert not c.disc_alpha  # the 2D baseline renders no silhouette for the demo preset's D


def test_gan2d_from_python_trains_on_whole_frames_as_on_the_command_line(tmp_path):
    """train() applies the model's normalize (registry) as config_from_args does: the 2D baseline's D sees
    whole images. (Before, only the command line rewrote these settings, so train() called from Python
    trained the 2D GAN on 8 x 8 patches of a 16 px image -- a bug.) Normalising again on resume is a no-op."""
    data = _folder(tmp_path / "imgs", n=4)
    cfg = _tiny(model="gan2d", gan2d_channels=8, eval_every=0, iters=1)
    assert (cfg.full_frames, cfg.patch_size, cfg.min_scale) == (False, 8, 0.5)  # asks for patches
    train(data, tmp_path / "run", cfg, progress=False)
    saved = json.loads((tmp_path / "run" / "config.json").read_text())["config"]
    assert (saved["full_frames"], saved["patch_size"], saved["min_scale"], saved["max_scale"]) == (True, 16, 1.0, 1.0)
    assert load_run(tmp_path / "run")[0].D.resolution == 16
    out = train(data, tmp_path / "run", _tiny(model="gan2d", gan2d_channels=8, eval_every=0, iters=2), progress=False)
    assert out["step"] == 2  # the same config before normalize: the resume is accepted


def test_ablations_run_and_no_adversarial_needs_poses(tmp_path):
    data = _folder(tmp_path / "imgs", n=4)
    with pytest.raises(ValueError, match="posed data"):
        train(data, tmp_path / "noadv", _tiny(adversarial=False, iters=1, eval_every=0), progress=False)
    out = train(data, tmp_path / "nope", _tiny(use_positional_encoding=False, use_latent=False, iters=2,
                                                eval_every=0), progress=False)
    assert out["derived"]["pos_bands"] == 0 and np.isfinite(out["g_loss"])
    r, _ = load_run(tmp_path / "nope")
    assert r.G.field.shape_dim == 0 and r.G.field.appearance_dim == 0


def test_sigterm_checkpoints_and_stops(tmp_path):
    import os
    import signal

    from anerf.train.checkpoints import load_checkpoint

    data = _folder(tmp_path / "imgs", n=4)

    def on_log(rec):
        if rec.get("step") == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # as `kill` or a cluster scheduler would

    out = train(data, tmp_path / "run", _tiny(iters=1000, eval_every=0, checkpoint_every=10**6), progress=False,
                on_log=on_log)
    assert out["interrupted"] and out["step"] == 2
    assert load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")["step"] == 2
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the previous handler is restored
