"""Supervised fitting end to end on a tiny prepared dataset: it learns, logs, checkpoints,
resumes, refuses a changed config, and renders from the run."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from anerf.cli import main
from anerf.config import fit_preset
from anerf.data.prepare import MeshSource, PrepareOptions, prepare_object
from anerf.train.fit import fit


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("chair16")
    prepare_object(MeshSource("chair", chair_seed=3), out,
                   PrepareOptions(views=12, resolution=16, sampler="hemisphere", split=(0.75, 0.0, 0.25)))
    return out


def _tiny_config(iters: int = 30):
    cfg = fit_preset("fast")
    cfg.iters, cfg.rays_per_batch, cfg.eval_every, cfg.log_every, cfg.checkpoint_every = iters, 256, 15, 5, 15
    cfg.field.view_dependent = True  # skip the data-driven test here (tested separately)
    cfg.occupancy.warmup_steps = 8
    return cfg


def test_fit_learns_logs_and_resumes(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    summary = fit(tiny_dataset, run, _tiny_config(30), progress=False)
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["step"] == 30 and "test_psnr" in lines[-1] and "rays_per_s" in lines[-1]
    assert lines[-1]["train_loss"] < lines[0]["train_loss"]  # it learns
    assert summary["derived"]["pos_bands"] >= 1
    assert (run / "checkpoints/latest.pt").is_file() and (run / "checkpoints/best.pt").is_file()
    assert (run / "samples/orbit.gif").is_file() and (run / "renders/test_000.png").is_file()
    saved = json.loads((run / "config.json").read_text())  # the settings of this run, as written
    assert (saved["kind"], saved["config"]["preset"], saved["config"]["iters"]) == ("fit", "fast", 30)
    assert (saved["config"]["rays_per_batch"], saved["config"]["occupancy"]["warmup_steps"]) == (256, 8)
    assert saved["config"]["field"]["view_dependent"] is True and saved["config"]["adam_eps"] == 1e-15
    # Adam ran with the config's eps (it was keyed on the preset's name before)
    state = torch.load(run / "checkpoints/latest.pt", weights_only=False)
    assert [g["eps"] for g in state["optim"]["param_groups"]] == [1e-15]

    # resume: nothing left to do (no step, no new log line); another config is refused; a longer budget
    # extends the run
    log_before = (run / "metrics.jsonl").read_text()
    again = fit(tiny_dataset, run, _tiny_config(30), progress=False)
    assert again["step"] == 30 and (run / "metrics.jsonl").read_text() == log_before
    other = _tiny_config(30)
    other.lr = 1e-2
    with pytest.raises(ValueError, match="another config"):
        fit(tiny_dataset, run, other, progress=False)
    assert torch.load(run / "checkpoints/latest.pt", weights_only=False)["step"] == 30
    fit(tiny_dataset, run, _tiny_config(45), progress=False)
    assert torch.load(run / "checkpoints/latest.pt", weights_only=False)["step"] == 45
    steps = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(set(steps)) and steps[-1] == 45  # every step logged once
    assert json.loads((run / "config.json").read_text())["config"]["iters"] == 45


def test_same_seed_same_curve(tiny_dataset, tmp_path):
    a = fit(tiny_dataset, tmp_path / "a", _tiny_config(15), progress=False)
    b = fit(tiny_dataset, tmp_path / "b", _tiny_config(15), progress=False)
    assert a["test_psnr"] == b["test_psnr"] and a["train_loss"] == b["train_loss"]


def test_cli_fit_and_render(tiny_dataset, tmp_path, capsys):
    run = tmp_path / "cli"
    assert main(["fit", str(tiny_dataset), "--preset", "fast", "--out", str(run), "--iters", "10",
                 "--eval-every", "10", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["step"] == 10
    assert main(["render", str(run), "--orbit", "--frames", "3", "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r/orbit.gif").is_file() and (tmp_path / "r/depth_002.npy").is_file()
    assert main(["fit", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 2


def test_adversarially_regularised_fit_trains_and_checkpoints_its_discriminator(tiny_dataset, tmp_path):
    cfg = _tiny_config(6)
    cfg.adversarial_weight, cfg.adversarial_patch, cfg.final_renders = 0.05, 8, False
    run = tmp_path / "adv"
    summary = fit(tiny_dataset, run, cfg, progress=False)
    assert np.isfinite(summary["test_psnr"])
    state = torch.load(run / "checkpoints/latest.pt", weights_only=False)
    assert state["adversary"] is not None and "D" in state["adversary"]
    # a stopped adversarial fit resumes with its discriminator: 6 steps, then 3 more, end exactly where
    # 9 steps in one go end (the field and the discriminator, bit for bit)
    cfg9 = _tiny_config(9)
    cfg9.adversarial_weight, cfg9.adversarial_patch, cfg9.final_renders = 0.05, 8, False
    resumed = fit(tiny_dataset, run, cfg9, progress=False)
    whole = fit(tiny_dataset, tmp_path / "adv9", cfg9, progress=False)
    assert resumed["step"] == whole["step"] == 9
    a = torch.load(run / "checkpoints/latest.pt", weights_only=False)
    b = torch.load(tmp_path / "adv9" / "checkpoints/latest.pt", weights_only=False)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in b["model"])
    d_a, d_b = a["adversary"]["D"], b["adversary"]["D"]
    assert all(torch.equal(d_a[k], d_b[k]) for k in d_b)
    assert not all(torch.equal(d_b[k], state["adversary"]["D"][k]) for k in d_b)  # D moved after step 6


def test_a_time_budget_alone_ends_the_fit(tiny_dataset, tmp_path):
    cfg = _tiny_config(30)
    cfg.iters, cfg.minutes, cfg.final_renders = None, 0.5 / 60.0, False
    out = fit(tiny_dataset, tmp_path / "timed", cfg, progress=False)
    assert out["step"] >= 1 and out["seconds"] >= 0.5  # it stopped on the clock, after the budget
    saved = json.loads((tmp_path / "timed" / "config.json").read_text())
    assert saved["config"]["iters"] is None and saved["config"]["minutes"] == cfg.minutes


def test_compiled_field_follows_the_eager_run(tiny_dataset, tmp_path):
    """``compile``: torch.compile of the field reproduces the eager losses (up to float
    reassociation) and leaves the checkpoint's parameter names alone (loadable either way)."""
    cfg = _tiny_config(6)
    cfg.eval_every = cfg.checkpoint_every = 6
    fit(tiny_dataset, tmp_path / "eager", cfg, progress=False)
    cfg.compile = True
    fit(tiny_dataset, tmp_path / "compiled", cfg, progress=False)

    def losses(run):
        return [r["train_loss"] for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
                if "train_loss" in r]

    a, b = losses(tmp_path / "eager"), losses(tmp_path / "compiled")
    assert len(a) == len(b) >= 2
    np.testing.assert_allclose(b, a, rtol=1e-3)
    keys = {name: set(torch.load(tmp_path / name / "checkpoints/latest.pt", weights_only=False)["model"])
            for name in ("eager", "compiled")}
    assert keys["eager"] == keys["compiled"] and not any("_orig_mod" in k for k in keys["compiled"])
