"""Platonic GAN and HoloGAN in the shared loop: their recipe options, exact resume, eval / sample, torchrun."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from anerf.config import GanConfig, HologanConfig, PlatonicConfig, gan_config_from_dict, gan_preset
from anerf.train.adversarial import train
from anerf.train.gan_run import load_run


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    from tiny_data import prepare_posed_chairs  # here: torchrun children import this module without tests/ on the path

    return prepare_posed_chairs(tmp_path_factory.mktemp("chairs"), objects=2, views=4, resolution=16)


def _tiny_baseline(model: str = "platonicgan", **kw) -> GanConfig:
    cfg = GanConfig(preset="test", model=model, resolution=16, full_frames=True, patch_size=16, min_scale=1.0,
                    max_scale=1.0, shape_dim=4, appearance_dim=2, num_samples=8, perturb=False,
                    platonic=PlatonicConfig(grid_resolution=8, base_channels=16),
                    hologan=HologanConfig(base_channels=16, volume_resolution=8, volume_channels=8,
                                          projection_channels=16, image_channels=8),
                    density_noise=0.0, pose_source="prior", disc_channels=8, disc_max_channels=16,
                    disc_norm="spectral+instance" if model == "hologan" else "none", optimizer="adam",
                    adam_betas=(0.5, 0.9), lr_g=1e-3, lr_d=1e-3, r1_weight=0.0, batch_size=2, ema_kimg=0.01,
                    iters=4, log_every=1, sample_every=100, eval_every=0, eval_samples=8, checkpoint_every=100,
                    render_chunk=512)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _steps_taken(opt_state) -> int:
    return int(next(iter(opt_state["state"].values()))["step"])


def test_presets_carry_the_papers_recipes_and_round_trip():
    p, h = gan_preset("chairs-tiny-platonicgan"), gan_preset("chairs-tiny-hologan")
    assert (p.model, p.adam_betas, p.lr_g, p.lr_d, p.d_accuracy_gate, p.g_steps) == (
        "platonicgan", (0.5, 0.9), 2.5e-3, 1e-5, 0.6, 1)
    assert (h.model, h.adam_betas, h.lr_g, h.lr_d, h.g_steps, h.disc_norm, h.pose_source) == (
        "hologan", (0.5, 0.999), 1e-4, 1e-4, 2, "spectral+instance", "prior")
    for cfg in (p, h, gan_preset("chairs64-platonicgan"), gan_preset("chairs64-hologan")):
        assert gan_config_from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    from anerf.commands.train import add_arguments, config_from_args
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert config_from_args(parser.parse_args(["d", "--out", "o", "--model", "hologan"])).preset == "chairs-tiny-hologan"
    assert config_from_args(parser.parse_args(["d", "--out", "o"])).preset == "chairs-tiny"


@pytest.mark.parametrize("model", ["platonicgan", "hologan"])
def test_one_step_changes_the_weights_and_a_resumed_run_is_exact(chairs, tmp_path, model):
    from anerf.models.gan import registry

    assert model in registry.available_models() and registry.model_spec(model).posed
    cfg = _tiny_baseline(model, iters=5)
    train(chairs, tmp_path / "full", cfg, progress=False)
    r0 = load_run(tmp_path / "full")[0]
    train(chairs, tmp_path / "zero", _tiny_baseline(model, iters=0), progress=False)  # the initial weights
    train(chairs, tmp_path / "one", _tiny_baseline(model, iters=1), progress=False)
    r_init, r1 = load_run(tmp_path / "zero")[0], load_run(tmp_path / "one")[0]
    for mod in ("G", "D"):
        before, after = getattr(r_init, mod).state_dict(), getattr(r1, mod).state_dict()
        assert before.keys() == after.keys()
        changed = {k for k in before if before[k].is_floating_point() and not torch.equal(before[k], after[k])}
        params = {k for k, _ in getattr(r1, mod).named_parameters()}
        assert params <= changed, (mod, sorted(params - changed))  # one step moves every parameter
    recs = [r for r in _records(tmp_path / "full") if "d_loss" in r]
    assert all(np.isfinite(r["d_loss"]) and np.isfinite(r["g_loss"]) for r in recs)

    train(chairs, tmp_path / "split", cfg, progress=False, max_steps=3)
    train(chairs, tmp_path / "split", cfg, progress=False)
    a = {r["step"]: r for r in recs}
    b = {r["step"]: r for r in _records(tmp_path / "split") if "d_loss" in r}
    for s in (4, 5):
        assert b[s]["last_d_loss"] == a[s]["last_d_loss"] and b[s]["last_g_loss"] == a[s]["last_g_loss"]
    rb = load_run(tmp_path / "split")[0]
    for mod in ("G", "D", "G_ema"):
        for (name, p1), (_, p2) in zip(getattr(r0, mod).state_dict().items(), getattr(rb, mod).state_dict().items()):
            assert torch.equal(p1, p2), (mod, name)


def test_the_accuracy_gate_steps_d_only_while_it_is_not_winning(chairs, tmp_path):
    # gate below any accuracy: D never steps; gate 1: D steps every time; gate 0.5: as the logged accuracy says
    train(chairs, tmp_path / "never", _tiny_baseline(d_accuracy_gate=-1.0), progress=False)
    train(chairs, tmp_path / "always", _tiny_baseline(d_accuracy_gate=1.0), progress=False)
    train(chairs, tmp_path / "half", _tiny_baseline(d_accuracy_gate=0.5, iters=8, lr_d=1e-2), progress=False)
    never = torch.load(tmp_path / "never" / "checkpoints" / "latest.pt", weights_only=False)
    always = torch.load(tmp_path / "always" / "checkpoints" / "latest.pt", weights_only=False)
    assert never["opt_d"]["state"] == {} and _steps_taken(always["opt_d"]) == 4
    assert _steps_taken(never["opt_g"]) == _steps_taken(always["opt_g"]) == 4
    assert all(r["d_updated"] == 0.0 for r in _records(tmp_path / "never") if "d_loss" in r)
    assert all(r["d_updated"] == 1.0 for r in _records(tmp_path / "always") if "d_loss" in r)
    half = [r for r in _records(tmp_path / "half") if "d_loss" in r]
    for r in half:
        assert r["d_updated"] == float(r["d_accuracy"] <= 0.5)
    state = torch.load(tmp_path / "half" / "checkpoints" / "latest.pt", weights_only=False)
    steps_d = _steps_taken(state["opt_d"]) if state["opt_d"]["state"] else 0
    assert steps_d == sum(r["d_updated"] for r in half)


def test_g_steps_takes_that_many_generator_steps_per_discriminator_step(chairs, tmp_path):
    train(chairs, tmp_path / "two", _tiny_baseline("hologan", g_steps=2, iters=3), progress=False)
    state = torch.load(tmp_path / "two" / "checkpoints" / "latest.pt", weights_only=False)
    assert _steps_taken(state["opt_d"]) == 3 and _steps_taken(state["opt_g"]) == 6
    assert state["step"] == 3


def test_eval_and_sample_report_what_each_model_has(chairs, tmp_path, capsys):
    """Platonic GAN has opacity and depth: silhouettes and consistency; HoloGAN has neither: null."""
    from anerf.cli import main

    for model in ("platonicgan", "hologan"):
        run = tmp_path / model
        train(chairs, run, _tiny_baseline(model, iters=2), progress=False)
        assert main(["eval", str(run), "--n", "8", "--features", "pixels"]) == 0
        rep = json.loads((run / "eval_pixels.json").read_text())
        assert rep["model"] == model and math.isfinite(rep["fid"])
        if model == "platonicgan":
            assert set(rep["silhouette"]) >= {"fake_nn_iou", "fake_semi_transparent", "coverage"}
            assert math.isfinite(rep["consistency"]["psnr"])
        else:
            assert rep["silhouette"] is None and rep["consistency"] is None
            assert "opacity" in rep["silhouette_setup"]["skipped"]
        capsys.readouterr()
        out = tmp_path / f"{model}_samples"
        assert main(["sample", str(run), "--n", "4", "--out", str(out), "--frames", "3"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert "orbits" in summary and (("depth" in summary) == (model == "platonicgan"))


def test_baselines_under_torchrun_match_one_process(chairs, tmp_path):
    from test_distributed import _assert_same_losses_and_weights, _one_and_two_ranks

    for model, extra in (("platonicgan", {"d_accuracy_gate": 0.6}), ("hologan", {"g_steps": 2})):
        kwargs = dict(model=model, iters=3, batch_size=4, **extra)
        one, two = _one_and_two_ranks(chairs, tmp_path / model, "_tiny_baseline", "test_baselines", kwargs)
        assert all(r["world_size"] == 2 for r in two)
        _assert_same_losses_and_weights(one, two, tmp_path / model, ("last_d_loss", "last_g_loss"), modules=("G", "D"))
